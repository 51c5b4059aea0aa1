"""fgloc.estimation.measurements: circle poses in batch, fixes, rolling shutter, covariance model."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.base.flight import Ring
from fgloc.base.geometry import so3
from fgloc.base.geometry.conics import circle_poses_batch, circle_poses_from_conic, circle_to_normalized_conic, conic_to_theta, theta_to_conic
from fgloc.estimation.measurements.fixes import (
    MeasurementOptions,
    NormalResolution,
    RingConflict,
    attach_point,
    calibrate_edge_noise,
    camera_pose,
    fiducial_fixes,
    fiducial_to_global,
    predict_fiducial,
)
from synthetic_flight import conic_series, make_config, marker_circles, minimal_flight, ring_conic

DOWN = np.diag([1.0, -1.0, -1.0])


def _frames(config, poses, noise_px=0.0, seed=0, inner_offset=None):
    rng = np.random.default_rng(seed)
    K = config.camera.model.K
    rows = []
    for frame, (R_CL, p_CL) in enumerate(poses):
        for marker, ring, c, n, r in marker_circles(config, R_CL, p_CL):
            if inner_offset is not None and ring is Ring.INNER and frame in inner_offset:
                c = c + inner_offset[frame]
            rows.append((frame / 30.0, frame, marker, ring, ring_conic(c, n, r, K, noise_px, rng)))
    return rows


@settings(max_examples=40, deadline=None)
@given(
    st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-0.4, 0.4),
    st.floats(-1.5, 1.5), st.floats(-1.0, 1.0), st.floats(4.0, 12.0),
)
def test_circle_poses_batch_matches_single(rx, ry, rz, x, y, z):
    R = so3.exp(np.array([rx, ry, rz])) @ DOWN
    center, normal = np.array([x, y, z]), R[:, 2]
    Q = circle_to_normalized_conic(center, normal, 0.13)
    single = circle_poses_from_conic(Q, 0.13)
    centers, normals = circle_poses_batch(Q[None], np.array([0.13]))
    for k in range(2):
        match = np.argmin([np.linalg.norm(s.center - centers[0, k]) for s in single])
        # Seen head-on (l1 = l2) the closed form's sqrt((l1 - l2) / (l1 - l3)) turns the eigenvalues'
        # rounding (eps) into sqrt(eps) ~ 1.5e-8 in the normal, differently for the two eigensolvers.
        np.testing.assert_allclose(centers[0, k], single[match].center, atol=2e-7)
        np.testing.assert_allclose(normals[0, k], single[match].normal, atol=3e-8)
    # One of the two solutions is the truth.
    assert min(np.linalg.norm(centers[0, k] - center) for k in range(2)) < 1e-8


def test_theta_roundtrip():
    config = make_config()
    C = ring_conic(np.array([0.3, -0.2, 7.0]), so3.exp(np.array([0.3, 0.1, 0.0])) @ np.array([0, 0, -1.0]), 0.13, config.camera.model.K)
    theta = conic_to_theta(C[None])
    back = theta_to_conic(theta)[0]
    np.testing.assert_allclose(back / np.linalg.norm(back) * np.sign(back[0, 0]), C / np.linalg.norm(C) * np.sign(C[0, 0]), atol=1e-12)


def test_noise_free_fixes_exact_and_rolling_shutter():
    config = make_config(readout=0.03)
    poses = [(so3.exp(np.array([0.25, -0.15, 0.4])) @ DOWN, np.array([0.4, -0.8, 7.0])),
             (so3.exp(np.array([-0.1, 0.3, 1.0])) @ DOWN, np.array([-1.0, 0.5, 6.5]))]
    flight = minimal_flight(config, conic_series(_frames(config, poses)))
    fixes = fiducial_fixes(flight, MeasurementOptions(edge_noise_px=0.3))
    assert len(fixes) == 4
    assert [f.t for f in fixes] == sorted(f.t for f in fixes)
    K = config.camera.model.K
    for fix in fixes:
        R_CL, p_CL = poses[fix.frame]
        truth = p_CL + R_CL @ config.marker(fix.marker).t_LF
        np.testing.assert_allclose(fix.position_C, truth, atol=1e-8)
        np.testing.assert_allclose(fix.normal_C, R_CL[:, 2], atol=1e-8)
        assert fix.resolution is NormalResolution.TWO_MARKERS
        assert fix.rings == (Ring.OUTER, Ring.INNER)
        # Rolling shutter: the row of the (projected) centre, exposure t + readout (v/(H-1) - 0.5).
        v = conic_to_theta(fix.conics[Ring.OUTER][None])[0, 1]
        assert abs(v - (K @ truth / truth[2])[1]) < 2.0  # ellipse centre ~ projected centre
        assert fix.t == pytest.approx(fix.t_frame + 0.03 * (v / 1519 - 0.5), abs=1e-12)
        assert np.all(np.linalg.eigvalsh(fix.covariance_C) > 0)


def _trace_for(config, R_CL, p_CL):
    rows = _frames(config, [(R_CL, p_CL)])
    fixes = fiducial_fixes(minimal_flight(config, conic_series(rows)), MeasurementOptions(edge_noise_px=0.5))
    return np.mean([np.trace(f.covariance_C) for f in fixes]), fixes


def test_covariance_grows_with_range_and_obliquity():
    config = make_config()
    traces = [_trace_for(config, DOWN, np.array([0.0, 0.0, z]))[0] for z in (4.0, 7.0, 10.0, 14.0)]
    assert np.all(np.diff(traces) > 0), traces
    # Roughly the expected power law: depth sigma ~ z^2 / (f r sqrt(N)), N ~ 1/z -> trace ~ z^3 .. z^5.
    assert 2.5 < np.log(traces[-1] / traces[0]) / np.log(14.0 / 4.0) < 5.5
    tilts = [_trace_for(config, so3.exp(np.array([a, 0.0, 0.0])) @ DOWN, np.array([0.0, 0.0, 7.0]))[0]
             for a in np.radians([0.0, 20.0, 40.0, 60.0])]
    assert np.all(np.diff(tilts[1:]) > 0), tilts
    assert tilts[-1] > 1.5 * tilts[0]


def test_covariance_matches_monte_carlo():
    """Predicted covariance vs the scatter of fixes from noisy edge-point fits (the model's claim)."""
    config = make_config()
    sigma = 0.5
    R_CL, p_CL = so3.exp(np.array([0.35, 0.1, 0.2])) @ DOWN, np.array([0.5, -0.3, 7.0])
    rows = []
    rng = np.random.default_rng(3)
    K = config.camera.model.K
    for frame in range(150):
        for marker, ring, c, n, r in marker_circles(config, R_CL, p_CL):
            rows.append((frame / 30.0, frame, marker, ring, ring_conic(c, n, r, K, sigma, rng)))
    fixes = fiducial_fixes(minimal_flight(config, conic_series(rows), 6.0), MeasurementOptions(edge_noise_px=sigma))
    for marker in (1, 2):
        mine = [f for f in fixes if f.marker == marker]
        positions = np.array([f.position_C for f in mine])
        empirical = np.cov(positions.T)
        predicted = np.mean([f.covariance_C for f in mine], axis=0)
        ratio = np.trace(empirical) / np.trace(predicted)
        assert 0.6 < ratio < 1.6, ratio
        # NEES of the fixes against truth is chi-square(3): mean near 3.
        truth = p_CL + R_CL @ config.marker(marker).t_LF
        nees = np.mean([(f.position_C - truth) @ np.linalg.solve(f.covariance_C, f.position_C - truth) for f in mine])
        assert 1.5 < nees < 5.0, nees
    # Self-calibration of the edge noise from ring disagreement recovers sigma.
    estimated = calibrate_edge_noise(minimal_flight(config, conic_series(rows), 6.0))
    assert estimated == pytest.approx(sigma, rel=0.3)


def test_disagreeing_rings_are_not_fused():
    config = make_config()
    poses = [(DOWN, np.array([0.0, 0.0, 7.0]))] * 3
    rows = _frames(config, poses, inner_offset={1: np.array([0.05, 0.0, 0.0])})
    fixes = fiducial_fixes(minimal_flight(config, conic_series(rows)), MeasurementOptions(edge_noise_px=0.3))
    bad = [f for f in fixes if f.frame == 1]
    good = [f for f in fixes if f.frame != 1]
    assert all(f.ring_agreement > 100 and f.covariance_C[0, 0] > 0.25 * 0.05**2 for f in bad)
    outer = fiducial_fixes(minimal_flight(config, conic_series(rows)), MeasurementOptions(edge_noise_px=0.3, ring_conflict=RingConflict.OUTER))
    assert all(f.rings == (Ring.OUTER,) for f in outer if f.frame == 1)
    dropped = fiducial_fixes(minimal_flight(config, conic_series(rows)), MeasurementOptions(edge_noise_px=0.3, ring_conflict=RingConflict.DROP))
    assert {f.frame for f in dropped} == {0, 2}
    assert all(f.rings == (Ring.OUTER, Ring.INNER) for f in good)


def test_single_marker_temporal_and_unresolved():
    config = make_config()
    R_CL, p_CL = so3.exp(np.array([0.4, 0.0, 0.0])) @ DOWN, np.array([0.0, 0.0, 7.0])
    rows = [r for r in _frames(config, [(R_CL, p_CL)] * 3) if not (r[1] > 0 and r[2] == 2)]
    fixes = fiducial_fixes(minimal_flight(config, conic_series(rows)), MeasurementOptions(edge_noise_px=0.3))
    by_frame = {(f.frame, f.marker): f for f in fixes}
    assert by_frame[(1, 1)].resolution is NormalResolution.TEMPORAL
    np.testing.assert_allclose(by_frame[(1, 1)].normal_C, R_CL[:, 2], atol=1e-8)
    # A lone marker with no history: averaged solutions, the ambiguity enters the covariance.
    lone = [r for r in _frames(config, [(R_CL, p_CL)]) if r[2] == 1]
    fix, = fiducial_fixes(minimal_flight(config, conic_series(lone)), MeasurementOptions(edge_noise_px=0.3))
    assert fix.resolution is NormalResolution.UNRESOLVED
    truth = p_CL + R_CL @ config.marker(1).t_LF
    error = fix.position_C - truth
    assert error @ np.linalg.solve(fix.covariance_C, error) < 3.0


def test_shared_geometry_roundtrip():
    config = make_config()
    rng = np.random.default_rng(1)
    R_GB = so3.exp(rng.normal(0, 0.2, 3))
    p_B = rng.normal(0, 5, 3)
    R_GL = so3.exp(rng.normal(0, 0.5, 3))
    p_L = p_B + np.array([0.3, -0.2, -7.0])
    R_CG, t_CB = camera_pose(config, R_GB)
    np.testing.assert_allclose(R_CG, config.extrinsics.R_BC.T @ R_GB.T, atol=1e-14)
    t_LF = config.marker(1).t_LF
    y = predict_fiducial(R_CG, t_CB, p_B, R_GL, p_L, t_LF)
    # Equals the marker centre seen from the camera centre p_C = p_B + R_GB p_BC.
    p_C = p_B + R_GB @ config.extrinsics.p_BC
    np.testing.assert_allclose(y, R_CG @ (p_L + R_GL @ t_LF - p_C), atol=1e-12)
    np.testing.assert_allclose(fiducial_to_global(R_CG, t_CB, p_B, y), p_L + R_GL @ t_LF, atol=1e-12)
    np.testing.assert_allclose(attach_point(config, R_GB, p_B), p_B + R_GB @ config.rope.p_BA)
    # Batches broadcast.
    batch = attach_point(config, np.stack([R_GB, R_GB]), np.stack([p_B, p_B]))
    assert batch.shape == (2, 3)


def test_ring_geometry_in_chunks_gives_the_same_fixes(monkeypatch):
    """The rings' geometry is computed in chunks of conics to bound its temporaries (a 30-minute
    flight's at once took ~2 GB): chunk boundaries inside the flight change no number."""
    import fgloc.estimation.measurements.fixes as fixes_module

    config = make_config(readout=0.03)
    rng = np.random.default_rng(3)
    poses = [(so3.exp(rng.normal(0, 0.2, 3)) @ DOWN, np.array([0.4, -0.8, 7.0]) + rng.normal(0, 0.3, 3)) for _ in range(40)]
    flight = minimal_flight(config, conic_series(_frames(config, poses, noise_px=0.3, seed=5)), duration=2.0)
    whole = fiducial_fixes(flight)
    monkeypatch.setattr(fixes_module, "_GEOMETRY_CHUNK", 7)  # ~23 chunks, splitting frames and markers
    chunked = fiducial_fixes(flight)
    assert len(whole) == len(chunked) > 0
    for a, b in zip(whole, chunked):
        assert (a.t, a.frame, a.marker) == (b.t, b.frame, b.marker)
        assert np.array_equal(a.position_C, b.position_C) and np.array_equal(a.covariance_C, b.covariance_C)
