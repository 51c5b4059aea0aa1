"""The fix front end's systematic radial edge offset (fgloc.estimation.measurements.fixes): both
rings' edges drawn a known number of px inside their true outline (a detector's or renderer's
edge model); the offset is recovered from the rings' disagreement and removed from the fixes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fgloc.base.geometry import so3
from fgloc.base.geometry.conics import fit_ellipse
from fgloc.estimation.measurements.fixes import CALIBRATED_FIXES, MeasurementOptions, fiducial_fixes
from synthetic_flight import conic_series, make_config, marker_circles, minimal_flight, ring_points

DOWN = np.diag([1.0, -1.0, -1.0])


def _offset_conic(center, normal, radius, K, offset_px, noise_px, rng):
    """Conic fitted to the ring's edge points moved ``offset_px`` along the outward image normal
    (negative: inward), with isotropic noise."""
    points = ring_points(center, normal, radius, K)
    exact = fit_ellipse(points)
    gradient = points @ exact[:2, :2].T + exact[:2, 2]
    outward = gradient / np.linalg.norm(gradient, axis=1, keepdims=True)
    centroid = points.mean(axis=0)
    outward *= np.sign(np.einsum("ij,ij->i", outward, points - centroid))[:, None]
    return fit_ellipse(points + offset_px * outward + rng.normal(0.0, noise_px, points.shape))


def _flight(offset_px: float, noise_px: float = 0.1, frames: int = 80, seed: int = 4):
    config = make_config()
    K = config.camera.model.K
    rng = np.random.default_rng(seed)
    rows, truth = [], {}
    for frame in range(frames):
        R_CL = so3.exp(np.array([0.15 * np.sin(0.2 * frame), 0.1 * np.cos(0.15 * frame), 0.3])) @ DOWN
        p_CL = np.array([0.4 * np.sin(0.1 * frame), 0.3 * np.cos(0.13 * frame), 7.0 + 0.5 * np.sin(0.07 * frame)])
        for marker, ring, c, n, r in marker_circles(config, R_CL, p_CL):
            truth[(frame, marker)] = c
            rows.append((frame / 30.0, frame, marker, ring, _offset_conic(c, n, r, K, offset_px, noise_px, rng)))
    return minimal_flight(config, conic_series(rows), frames / 30.0 + 0.5), truth


def _range_error(fixes, truth) -> float:
    """Mean error (m) of the fixes along their line of sight."""
    return float(np.mean([(f.position_C - truth[(f.frame, f.marker)]) @ f.position_C / f.range for f in fixes]))


@pytest.mark.parametrize("offset", [-0.05, 0.03])
def test_edge_offset_is_recovered_and_removed(offset):
    flight, truth = _flight(offset)
    options = replace(MeasurementOptions(), edge_offset_px=None)
    fixes = fiducial_fixes(flight, options)
    assert fixes[0].edge_offset_px == pytest.approx(offset, abs=0.01)
    kept = fiducial_fixes(flight, MeasurementOptions())
    assert kept[0].edge_offset_px == 0.0
    # An inward offset (rings too small) puts the markers too far: removing it takes most of that away.
    before, after = _range_error(kept, truth), _range_error(fixes, truth)
    assert abs(before) > 3e-3 and np.sign(before) == -np.sign(offset)
    assert abs(after) < 0.25 * abs(before)


def test_no_offset_on_exact_edges_and_given_offset_is_used():
    flight, _ = _flight(0.0)
    assert abs(fiducial_fixes(flight, replace(MeasurementOptions(), edge_offset_px=None))[0].edge_offset_px) < 0.01
    assert fiducial_fixes(flight, replace(MeasurementOptions(), edge_offset_px=0.02))[0].edge_offset_px == 0.02
    assert CALIBRATED_FIXES.edge_offset_px is None
