"""Each conic's own uncertainty: the first-order covariance of an ellipse fit from its edge points
(fgloc.base.geometry.conics.theta_fit_covariance), the seeded refinement's estimate on images
(vision.tracking.refine), conics.csv's optional cov_* columns, and the fix front end using them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.base.errors import FlightFormatError, GeometryError
from fgloc.base.flight import CONIC_COVARIANCE_COLUMNS, Ring, conics_frame, read_conics
from fgloc.base.geometry import so3
from fgloc.base.geometry.conics import (
    EllipseParameters,
    conic_to_ellipse,
    conic_to_theta,
    ellipse_to_conic,
    fit_ellipse,
    theta_fit_covariance,
)
from fgloc.estimation.measurements.fixes import MeasurementOptions, _ring_geometry, fiducial_fixes
from synthetic_flight import conic_series, make_config, marker_circles, minimal_flight, ring_points
from test_vision_tracking_refine import CAMERA, circle, ring_image
from vision.tracking.refine import refine_ring


def _points(ellipse: EllipseParameters, n: int, arc: float = 2 * np.pi, start: float = 0.0) -> np.ndarray:
    s = start + np.linspace(0.0, arc, n, endpoint=arc < 2 * np.pi)
    c, d = np.cos(ellipse.angle), np.sin(ellipse.angle)
    local = np.column_stack([ellipse.major * np.cos(s), ellipse.minor * np.sin(s)])
    return local @ np.array([[c, d], [-d, c]]) + np.asarray(ellipse.center)


@settings(max_examples=8, deadline=None)
@given(st.floats(10.0, 40.0), st.floats(0.7, 1.0), st.floats(0.0, np.pi), st.floats(0.002, 0.01), st.integers(0, 10_000))
def test_fit_covariance_is_the_fits_scatter(major, aspect, angle, relative_noise, seed):
    """Monte Carlo: theta's error against the covariance stated from the same points is chi-square(5),
    on ellipses of 10-40 px with a minor/major ratio of 0.7-1 (the rings seen from the UAV: 10.7
    and 26 px, near nadir) and edge noise up to 1 % of the semi-minor axis. It is a first-order
    value of the geometric fit while the direct fit is algebraic: on a 10 x 7.2 px ellipse it was
    15 % optimistic (mean NEES 5.76), on 8 x 4 px 16 % (5.8), at 3 % noise (0.25 px on 8 px) 18 %."""
    noise = relative_noise * aspect * major
    rng = np.random.default_rng(seed)
    ellipse = EllipseParameters((100.0, 80.0), major, aspect * major, angle)
    true = conic_to_theta(ellipse_to_conic(ellipse)[None])[0]
    clean = _points(ellipse, 64)
    nees, sigmas = [], []
    for _ in range(300):
        points = clean + rng.normal(0.0, noise, clean.shape)
        C = fit_ellipse(points)
        covariance, rms = theta_fit_covariance(C, points)
        e = conic_to_theta(C[None])[0] - true
        nees.append(e @ np.linalg.solve(covariance, e))
        sigmas.append(rms)
    # 300 draws: the mean of chi-square(5) is 5 +- 0.18 (1 sigma). The stated covariance is the
    # geometric fit's first-order one; the direct (algebraic) fit used is slightly less efficient,
    # up to ~15 % in NEES on the smaller, eccentric ellipses (5.76 at 10 x 7.2 px): [4.3, 6.1].
    assert 4.3 <= np.mean(nees) <= 6.1
    assert np.median(sigmas) == pytest.approx(noise, rel=0.1)


def test_partial_arc_and_fewer_points_are_less_certain():
    ellipse = EllipseParameters((50.0, 50.0), 20.0, 15.0, 0.3)
    rng = np.random.default_rng(1)
    full = _points(ellipse, 64)
    noise = rng.normal(0.0, 0.1, full.shape)
    C_full = fit_ellipse(full + noise)
    cov_full, _ = theta_fit_covariance(C_full, full + noise)
    half = _points(ellipse, 64, arc=np.pi)
    C_half = fit_ellipse(half + noise)
    cov_half, _ = theta_fit_covariance(C_half, half + noise)
    few = full[::4] + noise[::4]
    cov_few, _ = theta_fit_covariance(fit_ellipse(few), few)
    assert np.all(np.diag(cov_half)[:2] > 2.0 * np.diag(cov_full)[:2])
    assert np.all(np.diag(cov_few) > 2.0 * np.diag(cov_full))
    with pytest.raises(GeometryError):
        theta_fit_covariance(C_full, full[:5])


def test_refined_ring_states_its_own_precision():
    """On images of a ring at random sub-pixel centres with sensor noise, the refinement's stated
    centre sigma is the scatter of its centres."""
    rng = np.random.default_rng(5)
    errors, sigmas = [], []
    for _ in range(40):
        cx, cy = 64.0 + rng.uniform(-0.5, 0.5), 64.0 + rng.uniform(-0.5, 0.5)
        image = ring_image([(cx, cy)], 26.0, rng=rng)
        refined = refine_ring(image, circle(cx + 0.4, cy - 0.3, 26.5), (0.0, 0.0), True, CAMERA)
        assert refined is not None and refined.covariance is not None
        assert np.all(np.linalg.eigvalsh(refined.covariance) > 0)
        errors.append(np.asarray(conic_to_ellipse(refined.conic).center) - (cx, cy))
        sigmas.append(np.sqrt(np.diag(refined.covariance)[:2]))
    ratio = np.sqrt(np.mean(np.square(errors), axis=0)) / np.sqrt(np.mean(np.square(sigmas), axis=0))
    # 40 draws: a ratio of 1 lands in [0.78, 1.22] (95 %); the sub-pixel edge model adds a little.
    assert np.all((ratio > 0.7) & (ratio < 1.5)), ratio


def _conics_with_covariance(tmp_path, covariance):
    config = make_config()
    R_CL = np.diag([1.0, -1.0, -1.0])
    rows = [(0.0, 0, marker, ring, fit_ellipse(ring_points(c, n, r, config.camera.model.K)))
            for marker, ring, c, n, r in marker_circles(config, R_CL, np.array([0.1, 0.2, 7.0]))]
    series = replace(conic_series(rows), covariance=covariance(len(rows)))
    path = tmp_path / "conics.csv"
    conics_frame(series).to_csv(path, index=False)
    return series, path


def test_conics_csv_round_trip_of_covariance_and_older_files(tmp_path):
    def some(n):
        out = np.stack([np.diag([1e-3, 2e-3, 1e-9, 1e-10, 2e-9]) * (k + 1) for k in range(n)])
        out[1] = np.nan  # a row without an estimate of its own
        return out

    series, path = _conics_with_covariance(tmp_path, some)
    read = read_conics(path)
    assert read.covariance.shape == (len(series), 5, 5)
    assert np.allclose(read.covariance[0], series.covariance[0], rtol=1e-12, atol=0)
    assert np.isnan(read.covariance[1]).all() and np.isfinite(read.covariance[2]).all()
    table = pd.read_csv(path)
    keep = np.arange(len(series)) != 1
    assert read.select(keep).covariance.shape[0] == len(series) - 1
    # An older file (no cov_* columns) reads as before: no covariances.
    table.drop(columns=CONIC_COVARIANCE_COLUMNS).to_csv(path, index=False)
    assert read_conics(path).covariance is None


@pytest.mark.parametrize("damage, message, column", [
    (lambda t: t.drop(columns=["cov_cv_a22"]), "some conic covariance columns", "cov_cv_a22"),
    (lambda t: t.assign(cov_cu_cv=["x"] + [0.0] * (len(t) - 1)), "not a number", "cov_cu_cv"),
    (lambda t: t.assign(cov_cu_cu=[-1.0] + [1e-3] * (len(t) - 1)), "positive semi-definite", "cov_cu_cu"),
])
def test_bad_covariance_columns_are_typed_errors(tmp_path, damage, message, column):
    _, path = _conics_with_covariance(tmp_path, lambda n: np.stack([np.diag([1e-3, 1e-3, 1e-9, 1e-9, 1e-9])] * n))
    damage(pd.read_csv(path)).to_csv(path, index=False)
    with pytest.raises(FlightFormatError) as error:
        read_conics(path)
    assert message in str(error.value) and column in str(error.value)


def test_partly_empty_covariance_row_names_its_row(tmp_path):
    _, path = _conics_with_covariance(tmp_path, lambda n: np.stack([np.diag([1e-3, 1e-3, 1e-9, 1e-9, 1e-9])] * n))
    table = pd.read_csv(path)
    table.loc[2, "cov_a11_a11"] = np.nan
    table.to_csv(path, index=False)
    with pytest.raises(FlightFormatError) as error:
        read_conics(path)
    assert "partly empty" in str(error.value) and "row 3" in str(error.value) and "cov_a11_a11" in str(error.value)


def _flight(noise_px: float = 0.1, frames: int = 40, seed: int = 2):
    config = make_config()
    K = config.camera.model.K
    rng = np.random.default_rng(seed)
    rows = []
    for frame in range(frames):
        R_CL = so3.exp(np.array([0.15 * np.sin(0.2 * frame), 0.1 * np.cos(0.15 * frame), 0.3])) @ np.diag([1.0, -1.0, -1.0])
        p_CL = np.array([0.4 * np.sin(0.1 * frame), 0.3 * np.cos(0.13 * frame), 7.0])
        for marker, ring, c, n, r in marker_circles(config, R_CL, p_CL):
            points = ring_points(c, n, r, K)
            rows.append((frame / 30.0, frame, marker, ring, fit_ellipse(points + rng.normal(0.0, noise_px, points.shape))))
    return config, conic_series(rows), frames / 30.0 + 0.5


def test_front_end_uses_the_conics_own_covariance():
    """Own covariances equal to the edge model's (sigma^2 times its unit covariance) give the edge
    model's fixes; four times them give four times the noise; ignoring them gives the edge model."""
    config, series, end = _flight()
    sigma = 0.25
    # No floor: it is added before the rings are fused, so it would break the exact scaling.
    options = MeasurementOptions(edge_noise_px=sigma, outlier_window=None, covariance_floor=0.0)
    matrices = series.matrices() / np.linalg.norm(series.matrices(), axis=(1, 2), keepdims=True)
    radius_of = {(m.id, r.value): m.radius(r) for m in config.markers for r in Ring}
    radii = np.array([radius_of[(int(k), str(g))] for k, g in zip(series.marker, series.ring)])
    unit = _ring_geometry(matrices, radii, config.camera.model, options.edge_spacing_px)[4]
    model = fiducial_fixes(minimal_flight(config, series, end), options)
    same = fiducial_fixes(minimal_flight(config, replace(series, covariance=sigma**2 * unit), end), options)
    four = fiducial_fixes(minimal_flight(config, replace(series, covariance=4 * sigma**2 * unit), end), options)
    ignored = fiducial_fixes(minimal_flight(config, replace(series, covariance=4 * sigma**2 * unit), end), replace(options, conic_covariance=False))
    assert len(model) == len(same) == len(four) == len(ignored) > 0
    for a, b, c, d in zip(model, same, four, ignored):
        assert a.own_covariance == 0 and b.own_covariance == len(b.conics) and d.own_covariance == 0
        assert np.allclose(b.covariance_C, a.covariance_C, rtol=1e-6, atol=1e-15)
        assert np.allclose(d.covariance_C, a.covariance_C, rtol=1e-12, atol=0)
        assert np.allclose(c.covariance_C, 4 * a.covariance_C, rtol=1e-6, atol=1e-15)
        assert np.allclose(c.position_C, a.position_C, atol=1e-12)
