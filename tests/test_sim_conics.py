"""Conic-level camera simulation: exact truth conics, detector-like noise, visibility rules."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.base.flight import FrameIndex, PoseSeries, Ring
from fgloc.base.geometry.conics import (
    circle_poses_from_conic,
    circle_to_pixel_conic,
    coefficients_to_matrix,
    normalize_conic,
    pixel_to_normalized_conic,
    sampson_distances,
)
from fgloc.sim import simulate
from fgloc.sim.conic_sim import ConicNoiseSpec, circles_to_pixel_conics, simulate_conics
from fgloc.sim.scenarios import load_scenario
from fgloc.sim.simulator import build_config, draw_hidden_errors
from fgloc.base.geometry.so3 import matrix_to_quaternion
from fgloc.sim.world import World, circles_in_camera


@pytest.fixture(scope="module")
def flight():
    return simulate("flight2", duration=10.0, seed=3)


def _exposure_for(world: World, stamp: float, marker_id: int) -> float:
    """The simulator's rule: exposure time at the marker centre's raw image row (two iterations)."""
    camera = world.config.camera.model
    t = world.exposure_time(stamp)
    for _ in range(2):
        circles = [c for c in circles_in_camera(world, t) if c.marker == marker_id]
        row = camera.project(circles[0].center, distorted=True)[0, 1]
        t = world.exposure_time(stamp, row)
    return t


@settings(max_examples=40, deadline=None)
@given(
    st.floats(-1.5, 1.5), st.floats(-1.0, 1.0), st.floats(5.0, 9.0), st.floats(-0.9, 0.9), st.floats(-0.9, 0.9), st.floats(0.04, 0.2)
)
def test_vectorized_circle_conic_matches_geometry(x, y, z, nx, ny, radius):
    normal = np.array([nx, ny, -1.0])
    K = np.array([[1352.0, 0.0, 1351.5], [0.0, 1352.0, 759.5], [0.0, 0.0, 1.0]])
    expected = circle_to_pixel_conic(np.array([x, y, z]), normal, radius, K)
    got = circles_to_pixel_conics(np.array([[x, y, z]]), normal[None], np.array([radius]), K)[0]
    assert np.allclose(got, expected, atol=1e-12)


def test_truth_conics_pass_through_projected_circles(flight):
    world, truth = flight.world, flight.truth_conics
    camera = world.config.camera.model
    rows = np.linspace(0, len(truth) - 1, 25).astype(int)
    worst = 0.0
    for r in rows:
        marker_id, ring = int(truth.marker[r]), Ring(truth.ring[r])
        t = _exposure_for(world, float(truth.t[r]), marker_id)
        circle = next(c for c in circles_in_camera(world, t) if c.marker == marker_id and c.ring is ring)
        helper = np.cross(circle.normal, [1.0, 0.0, 0.0])
        e1 = helper / np.linalg.norm(helper)
        e2 = np.cross(circle.normal, e1)
        phi = np.linspace(0, 2 * np.pi, 60, endpoint=False)
        points = circle.center + circle.radius * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
        pixels = camera.project(points, distorted=False)
        C = normalize_conic(coefficients_to_matrix(truth.coefficients[r]))
        worst = max(worst, sampson_distances(C, pixels).max())
    assert worst < 1e-6


def test_measured_conics_give_circle_poses_within_centimetres(flight):
    """Noise at a plausible level: circle centre from one simulated outer conic within a few cm at
    ~7 m, but not exact (there is noise)."""
    world, conics = flight.world, flight.flight.conics
    K = world.config.camera.model.K
    errors = []
    for r in np.flatnonzero(conics.ring == Ring.OUTER.value)[::7]:
        marker_id = int(conics.marker[r])
        t = _exposure_for(world, float(conics.t[r]), marker_id)
        circle = next(c for c in circles_in_camera(world, t) if c.marker == marker_id and c.ring is Ring.OUTER)
        Q = pixel_to_normalized_conic(coefficients_to_matrix(conics.coefficients[r]), K)
        poses = circle_poses_from_conic(Q, circle.radius)
        errors.append(min(np.linalg.norm(p.center - circle.center) for p in poses))
    errors = np.array(errors)
    assert len(errors) > 50
    assert np.median(errors) < 0.03
    assert np.percentile(errors, 95) < 0.10
    assert np.median(errors) > 1e-4


def test_conic_table_is_well_formed(flight):
    conics, frames = flight.flight.conics, flight.flight.frames
    assert set(np.unique(conics.source)) == {"sim"}
    assert np.all((conics.score >= 0) & (conics.score <= 1))
    assert np.all(np.isin(conics.t, frames.t))
    assert set(np.unique(conics.marker)) <= {1, 2}
    # Every measured ring is geometrically visible, so it has an exact conic; the detector misses a few.
    truth = flight.truth_conics
    measured = set(zip(conics.frame.tolist(), conics.marker.tolist(), conics.ring.tolist()))
    exact = set(zip(truth.frame.tolist(), truth.marker.tolist(), truth.ring.tolist()))
    assert measured <= exact
    assert 0.9 * len(exact) < len(measured) < len(exact)


def test_viewing_angle_limit(flight):
    world, conics = flight.world, flight.flight.conics
    limit = np.radians(load_scenario("flight2").conics.max_view_angle_deg)
    for r in range(0, len(conics), 97):
        t = _exposure_for(world, float(conics.t[r]), int(conics.marker[r]))
        circle = next(c for c in circles_in_camera(world, t) if c.marker == conics.marker[r])
        angle = np.arccos(-circle.normal @ circle.center / np.linalg.norm(circle.center))
        assert angle <= limit


def _static_world(heading: float, tilt: float = 0.0, altitude: float = 30.0) -> World:
    """A hovering UAV and a bird hanging straight below, with bird heading (rad) and an extra tilt
    of the bird about its x axis (rad, rope direction unchanged: only used to test the view limit)."""
    scenario = load_scenario("flight2")
    hidden = draw_hidden_errors(scenario, np.random.default_rng(0), perfect=True)
    config = build_config(scenario, 0, True, hidden)
    t = np.array([-1.0, 10.0])
    p_BA = config.rope.p_BA
    p_B = np.array([[0.0, 0.0, altitude]] * 2)
    p_L = p_B + p_BA + np.array([0.0, 0.0, -config.rope.length])
    # forward axis y_L at heading from East: R = Rz(heading - 90 deg)
    yaw = heading - np.pi / 2
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    q_L = matrix_to_quaternion(Rz @ Rx)
    return World(
        config=config,
        uav=PoseSeries(t, p_B, np.array([[1.0, 0, 0, 0]] * 2)),
        bird=PoseSeries(t, p_L, np.array([q_L] * 2)),
        R_BC=config.extrinsics.R_BC,
        p_BC=config.extrinsics.p_BC,
        time_offset=0.0,
        t_LF={m.id: np.asarray(m.t_LF, float) for m in scenario.markers},
        rope_length=config.rope.length,
        p_BA=p_BA,
    )


def test_rope_hides_edge_points_of_a_ring_it_crosses():
    frames = FrameIndex(np.arange(3), np.array([1.0, 1.1, 1.2]))
    perfect = ConicNoiseSpec()
    # Markers along the bird (y_L), bird heading East while the UAV faces North: the rope (which
    # enters the image from the attach point's side, behind the camera along -y_B) misses both rings.
    clear = simulate_conics(_static_world(0.0), frames, perfect, np.random.default_rng(0), perfect=True)
    assert np.all(clear.conics.score == 1.0)
    # Bird heading North like the UAV: the markers lie along the rope's image line; the rear one
    # loses the edge points under the rope, the other stays whole.
    crossed = simulate_conics(_static_world(np.pi / 2), frames, perfect, np.random.default_rng(0), perfect=True)
    scores = {(int(m), r): s for m, r, s in zip(crossed.conics.marker, crossed.conics.ring, crossed.conics.score)}
    assert min(scores.values()) < 0.99
    assert scores[(1, "outer")] < 0.99 and scores[(2, "outer")] == 1.0
    # A rope as wide as the marker hides most of it: the rings are dropped.
    wide = dataclasses.replace(perfect, rope_diameter=0.3)
    dropped = simulate_conics(_static_world(np.pi / 2), frames, wide, np.random.default_rng(0), perfect=True)
    assert len(dropped.conics) < len(crossed.conics)


def test_oblique_markers_are_dropped():
    frames = FrameIndex(np.arange(2), np.array([1.0, 1.1]))
    settings_ = ConicNoiseSpec(max_view_angle_deg=65.0)
    upright = simulate_conics(_static_world(np.pi / 2, tilt=0.0), frames, settings_, np.random.default_rng(0), perfect=True)
    oblique = simulate_conics(_static_world(np.pi / 2, tilt=np.radians(75.0)), frames, settings_, np.random.default_rng(0), perfect=True)
    assert len(upright.conics) == 8
    assert len(oblique.conics) == 0


def test_exact_conics_agree_with_the_design_measurement_model(flight):
    """docs/design.md: y_p = R_CG (p_L + R_GL t_LF - p_B) + t_CB + dt_CB with t_CB = -R_CB p_BC (nominal)
    and the truth columns dt_* and tf*_*: evaluated with the true poses at the exposure time, it
    must equal the circle centre recovered from the exact conic."""
    world, truth_conics, flight_ = flight.world, flight.truth_conics, flight.flight
    config, truth = flight_.config, flight_.truth
    K = config.camera.model.K
    R_CB = config.extrinsics.R_BC.T
    t_CB = -R_CB @ config.extrinsics.p_BC
    dt_CB = np.array([truth.columns[f"dt_{a}"][0] for a in "xyz"])
    worst = 0.0
    for r in np.flatnonzero(truth_conics.ring == Ring.OUTER.value)[::11]:
        marker_id = int(truth_conics.marker[r])
        t = _exposure_for(world, float(truth_conics.t[r]), marker_id)
        R_GB, p_B = world.uav.interpolate(t)
        R_GL, p_L = world.bird_pose(t)
        t_LF = np.array([truth.columns[f"tf{marker_id}_{a}"][0] for a in "xyz"])
        y_p = R_CB @ R_GB[0].T @ (p_L + R_GL @ t_LF - p_B[0]) + t_CB + dt_CB
        Q = pixel_to_normalized_conic(coefficients_to_matrix(truth_conics.coefficients[r]), K)
        radius = config.marker(marker_id).radius(Ring.OUTER)
        centre = min((p.center for p in circle_poses_from_conic(Q, radius)), key=lambda c: np.linalg.norm(c - y_p))
        worst = max(worst, np.linalg.norm(centre - y_p))
    assert worst < 1e-6
