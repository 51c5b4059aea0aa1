"""fgloc.estimation.measurements: circle centre given the plane normal, attitude-normal fixes, edge-bias model."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.base.flight import AttitudeSeries, Ring
from fgloc.base.geometry import so3
from fgloc.base.geometry.conics import circle_centre_given_normal, circle_poses_batch, circle_to_normalized_conic
from fgloc.estimation.measurements.fixes import (
    MeasurementOptions,
    NormalResolution,
    NormalSource,
    fiducial_fixes,
)
from synthetic_flight import conic_series, make_config, marker_circles, minimal_flight, ring_conic

DOWN = np.diag([1.0, -1.0, -1.0])
ATTITUDE = MeasurementOptions(normal_source=NormalSource.ATTITUDE, edge_noise_px=0.3)


@settings(max_examples=40, deadline=None)
@given(
    st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-0.4, 0.4),
    st.floats(-1.5, 1.5), st.floats(-1.0, 1.0), st.floats(4.0, 12.0), st.floats(0.03, 0.2),
)
def test_centre_given_true_normal_is_exact(rx, ry, rz, x, y, z, radius):
    R = so3.exp(np.array([rx, ry, rz])) @ DOWN
    center, normal = np.array([x, y, z]), R[:, 2]
    Q = circle_to_normalized_conic(center, normal, radius)
    scaled = -3.7 * Q  # scale and sign of the conic do not matter
    got = circle_centre_given_normal(scaled[None], normal[None], np.array([radius]))[0]
    np.testing.assert_allclose(got, center, atol=1e-8 * z)
    # The same centre as the Kanatani solution with that normal.
    centers, normals = circle_poses_batch(Q[None], np.array([radius]))
    k = int(np.argmax(normals[0] @ normal))
    np.testing.assert_allclose(got, centers[0, k], atol=1e-8 * z)


def test_centre_given_slightly_wrong_normal_moves_little_and_symmetrically():
    R = so3.exp(np.array([0.1, -0.05, 0.3])) @ DOWN
    center, normal = np.array([0.2, -0.1, 7.0]), R[:, 2]
    Q = circle_to_normalized_conic(center, normal, 0.134)
    for axis in np.eye(3):
        angle = 3.5e-3  # 0.2 deg: the AHRS tilt sigma
        plus, minus = (circle_centre_given_normal(Q[None], (so3.exp(s * angle * axis) @ normal)[None], np.array([0.134]))[0]
                       for s in (1.0, -1.0))
        # A few mm at 7 m, and odd in the error: a zero-mean normal error gives no mean shift.
        assert np.linalg.norm(plus - center) < 5e-3
        assert np.linalg.norm(plus + minus - 2 * center) < 0.1 * np.linalg.norm(plus - center) + 1e-9


def _flight_with_attitude(config, R_CL, rows, duration=1.0):
    """minimal_flight (level, hovering UAV at identity attitude) with an AHRS saying R_GL."""
    flight = minimal_flight(config, conic_series(rows), duration)
    R_GL = config.extrinsics.R_BC @ R_CL  # R_CG = R_CB R_BG = R_BC^T for R_GB = I
    q = so3.matrix_to_quaternion(R_GL)
    return replace(flight, ahrs=AttitudeSeries(flight.ahrs.t, np.tile(q, (len(flight.ahrs.t), 1))))


def test_noise_free_attitude_fixes_exact_single_marker_resolved():
    config = make_config()
    R_CL, p_CL = so3.exp(np.array([0.3, -0.2, 0.5])) @ DOWN, np.array([0.4, -0.6, 7.0])
    rows = []
    for frame in range(3):
        for marker, ring, c, n, r in marker_circles(config, R_CL, p_CL):
            if frame > 0 and marker == 2:
                continue  # lone marker: no sign ambiguity with the attitude's normal
            rows.append((frame / 30.0, frame, marker, ring, ring_conic(c, n, r, config.camera.model.K)))
    fixes = fiducial_fixes(_flight_with_attitude(config, R_CL, rows), ATTITUDE)
    assert len(fixes) == 4
    for fix in fixes:
        truth = p_CL + R_CL @ config.marker(fix.marker).t_LF
        np.testing.assert_allclose(fix.position_C, truth, atol=1e-8)
        np.testing.assert_allclose(fix.normal_C, R_CL[:, 2], atol=1e-8)
        assert fix.resolution is NormalResolution.ATTITUDE
        assert np.all(np.linalg.eigvalsh(fix.covariance_C) > 0)


def _biased_rows(config, R_CL, p_CL, frames, noise_px, bias_px, seed):
    """Rings fitted to noisy edge points of circles whose radius is off by a radial edge shift of
    ``bias_px`` (one sigma, per ring and frame): the detector-like systematic size error."""
    rng = np.random.default_rng(seed)
    K = config.camera.model.K
    focal = 0.5 * (K[0, 0] + K[1, 1])
    rows = []
    for frame in range(frames):
        for marker, ring, c, n, r in marker_circles(config, R_CL, p_CL):
            rho = focal * r / c[2]
            r_seen = r * (1.0 + rng.normal(0.0, bias_px) / rho)
            rows.append((frame / 30.0, frame, marker, ring, ring_conic(c, n, r_seen, K, noise_px, rng)))
    return rows


def test_edge_bias_calibrated_fixes_consistent_and_attitude_normal_less_biased():
    """Near-frontal view (where the conic's own normal shortens the range): the edge bias is
    recovered from the rings' disagreement and the fixes' NEES is chi-square(3) with it (too small
    without it), for both normal sources; the attitude normal at least halves the range bias."""
    config = make_config()
    R_CL, p_CL = so3.exp(np.array([0.05, 0.03, 0.2])) @ DOWN, np.array([0.3, -0.2, 7.0])
    rows = _biased_rows(config, R_CL, p_CL, 200, 0.2, 0.15, seed=5)
    flight = _flight_with_attitude(config, R_CL, rows, 7.0)
    range_bias = {}
    for source in NormalSource:
        medians = {}
        for bias in (0.0, None):
            fixes = fiducial_fixes(flight, MeasurementOptions(normal_source=source, edge_bias_px=bias))
            errors = np.array([f.position_C - (p_CL + R_CL @ config.marker(f.marker).t_LF) for f in fixes])
            medians[bias] = np.median([e @ np.linalg.solve(f.covariance_C, e) for e, f in zip(errors, fixes)])
        assert fixes[0].edge_bias_px == pytest.approx(0.15, rel=0.35)
        assert fixes[0].edge_noise_px == pytest.approx(0.2, rel=0.35)
        assert 1.6 < medians[None] < 3.3  # chi-square(3) median 2.37
        assert medians[0.0] > 1.5 * medians[None]  # without the bias term the fixes claim too much
        truth = [np.linalg.norm(p_CL + R_CL @ config.marker(f.marker).t_LF) for f in fixes]
        range_bias[source] = np.mean([np.linalg.norm(f.position_C) for f in fixes]) - np.mean(truth)
    assert range_bias[NormalSource.CONIC] < -5e-3, range_bias
    assert abs(range_bias[NormalSource.ATTITUDE]) < 0.5 * abs(range_bias[NormalSource.CONIC]), range_bias
