"""Correlation trackers, PSR and marker identities on synthetic ring sequences."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.base.flight import AttitudeSeries, PoseSeries, config_from_dict
from vision.tracking import (
    TRACKER_NAMES,
    LayoutPredictor,
    MarkerTracks,
    assign_identities,
    make_tracker,
    peak_to_sidelobe_ratio,
)
from vision.tracking.correlation import gaussian_label


def ring_image(centers, radius, shape=(240, 320), noise=4.0, rng=None):
    """Grey image with black annuli (inner radius 0.41 outer) on white, anti-aliased, noisy."""
    rng = rng or np.random.default_rng(0)
    image = np.full(shape, 210, np.uint8)
    shift = 4
    for cx, cy in centers:
        c = (int(round(cx * 16)), int(round(cy * 16)))
        cv2.circle(image, c, int(round(radius * 16)), 25, -1, cv2.LINE_AA, shift)
        cv2.circle(image, c, int(round(0.41 * radius * 16)), 210, -1, cv2.LINE_AA, shift)
    noisy = image.astype(np.float32) + rng.normal(0.0, noise, shape)
    return np.clip(noisy, 0, 255).astype(np.uint8)


def test_gaussian_label_peaks_at_origin():
    label = gaussian_label((32, 32), 2.0)
    assert np.unravel_index(np.argmax(label), label.shape) == (0, 0)
    assert label[0, 1] == pytest.approx(label[0, -1])


def test_psr_of_sharp_peak_is_high_and_of_noise_low():
    rng = np.random.default_rng(1)
    noise = rng.normal(0.0, 1.0, (32, 32))
    peaked = noise.copy()
    peaked[10, 20] = 40.0
    assert peak_to_sidelobe_ratio(peaked) > 25
    assert peak_to_sidelobe_ratio(noise) < 6


def test_psr_excludes_11x11_window_around_peak():
    response = np.zeros((32, 32))
    response[::2, ::2] = 1.0  # texture so that the sidelobe has a spread
    response[16, 16] = 10.0
    # Values inside the 11 x 11 window must not change the PSR; one just outside must.
    inside = response.copy()
    inside[16 - 5, 16 + 5] = 9.0
    outside = response.copy()
    outside[16 - 6, 16] = 9.0
    assert peak_to_sidelobe_ratio(inside, (16, 16)) == pytest.approx(peak_to_sidelobe_ratio(response, (16, 16)))
    assert peak_to_sidelobe_ratio(outside, (16, 16)) < peak_to_sidelobe_ratio(response, (16, 16))


@settings(max_examples=30, deadline=None)
@given(st.floats(0.1, 100.0), st.floats(-50.0, 50.0), st.integers(0, 1000))
def test_psr_is_invariant_to_affine_response_changes(scale, offset, seed):
    response = np.random.default_rng(seed).normal(size=(24, 24))
    assert peak_to_sidelobe_ratio(scale * response + offset) == pytest.approx(peak_to_sidelobe_ratio(response), rel=1e-6)


def _trajectory(k):
    return 160 + 50 * np.sin(k / 18.0), 120 + 35 * np.cos(k / 13.0)


@pytest.mark.parametrize("name", TRACKER_NAMES)
def test_trackers_follow_a_moving_ring_pair(name):
    rng = np.random.default_rng(2)
    radius, gap = 7.0, 20.0
    cx, cy = _trajectory(0)
    tracker = make_tracker(name)
    tracker.init(ring_image([(cx, cy), (cx + gap, cy)], radius, rng=rng), (cx, cy), (2 * radius, 2 * radius))
    errors = []
    for k in range(1, 150):
        cx, cy = _trajectory(k)
        state = tracker.update(ring_image([(cx, cy), (cx + gap, cy)], radius, rng=rng))
        assert state.ok, f"{name} lost the ring at frame {k} (PSR {state.psr:.1f})"
        errors.append(np.hypot(state.center[0] - cx, state.center[1] - cy))
    assert np.max(errors) < 3.0 and np.mean(errors) < 1.5


@pytest.mark.parametrize("name", ["dsst", "kcf-dsst"])
def test_scale_adaptive_trackers_follow_a_growing_ring(name):
    rng = np.random.default_rng(3)
    tracker = make_tracker(name)
    tracker.init(ring_image([(160, 120)], 8.0, rng=rng), (160, 120), (16, 16))
    for k in range(1, 80):
        radius = 8.0 * (1.0 + 0.5 * k / 80)
        state = tracker.update(ring_image([(160 + 0.3 * k, 120)], radius, rng=rng))
    assert state.size[0] / (2 * radius) == pytest.approx(1.0, abs=0.15)
    fixed = make_tracker(name.replace("dsst", "").strip("-") or "mosse")
    assert fixed.config.scale_adaptive is False


@pytest.mark.parametrize("name", TRACKER_NAMES)
def test_psr_drops_and_learning_stops_when_the_target_vanishes(name):
    rng = np.random.default_rng(4)
    tracker = make_tracker(name)
    tracker.init(ring_image([(160, 120)], 7.0, rng=rng), (160, 120), (14, 14))
    for _ in range(5):
        assert tracker.update(ring_image([(160, 120)], 7.0, rng=rng)).ok
    model = [np.copy(v) for k, v in sorted(vars(tracker).items()) if k.startswith(("_numerator", "_alpha_f"))]
    state = tracker.update(ring_image([], 7.0, rng=rng))
    assert not state.ok and state.psr < tracker.config.psr_threshold
    after = [v for k, v in sorted(vars(tracker).items()) if k.startswith(("_numerator", "_alpha_f"))]
    assert all(np.array_equal(a, b) for a, b in zip(model, after))
    assert state.center == pytest.approx((160, 120), abs=1.0)


def test_marker_tracks_drop_lost_markers_and_keep_ids():
    rng = np.random.default_rng(5)
    tracks = MarkerTracks("kcf")
    image = ring_image([(100, 120), (200, 120)], 7.0, rng=rng)
    tracks.start(1, image, (100, 120), (14, 14))
    tracks.start(2, image, (200, 120), (14, 14))
    states = tracks.update(ring_image([(103, 121), (203, 121)], 7.0, rng=rng))
    assert set(states) == {1, 2} and states[1].center[0] < states[2].center[0]
    states = tracks.update(ring_image([(106, 122)], 7.0, rng=rng))  # marker 2 occluded
    assert set(states) == {1} and 2 not in tracks
    tracks.correct(1, (107.0, 122.0), (15, 15))
    assert tracks.positions()[1] == pytest.approx([107.0, 122.0])


def test_identities_follow_the_predicted_layout_under_a_common_shift():
    predicted = {1: np.array([500.0, 400.0]), 2: np.array([580.0, 400.0])}
    swing = np.array([-150.0, 90.0])  # the bird swung: all markers moved together
    points = np.array([predicted[2] + swing, predicted[1] + swing])
    assert assign_identities(points, [1, 2], predicted) == {0: 2, 1: 1}
    # One visible marker next to a tracked one: the layout decides.
    assert assign_identities(points[:1], [2], predicted, fixed={1: predicted[1] + swing}) == {0: 2}
    # A single marker alone: nearest prediction.
    assert assign_identities(np.array([[585.0, 395.0]]), [1, 2], predicted) == {0: 2}
    assert assign_identities(np.zeros((0, 2)), [1, 2], predicted) == {}


def _config(yaw_deg=0.0):
    return config_from_dict(
        {
            "schema_version": 1,
            "origin": {"lat": 45.0, "lon": -75.0, "h": 100.0},
            "camera": {"K": [[1352, 0, 1351.5], [0, 1352, 759.5], [0, 0, 1]], "width": 2704, "height": 1520, "fps": 30},
            # Camera looking straight down: z_C = -z_B, x_C = x_B.
            "extrinsics": {"R_BC": [[1, 0, 0], [0, -1, 0], [0, 0, -1]], "p_BC": [0, 0, 0]},
            "markers": [
                {"id": 1, "outer_d": 0.2684, "inner_d": 0.11, "t_LF": [-0.25, 0.0, 0.0]},
                {"id": 2, "outer_d": 0.2684, "inner_d": 0.11, "t_LF": [0.25, 0.0, 0.0]},
            ],
            "rope": {"length": 7.0, "p_BA": [0, 0, 0]},
            "imu": {"gyro_noise_density": 1e-4, "gyro_bias_random_walk": 1e-5, "accel_noise_density": 1e-3, "accel_bias_random_walk": 1e-4, "rate": 200},
            "ahrs": {"roll_pitch_sigma": 0.003, "heading_sigma": 0.017, "rate": 100},
            "gnss": {"position_sigma": 0.02, "roll_pitch_sigma": 0.0003, "heading_sigma": 0.001, "rate": 100},
        }
    )


@pytest.mark.parametrize("bird_yaw", [0.0, 180.0, 90.0])
def test_layout_predictor_places_markers_by_bird_attitude(bird_yaw):
    t = np.array([0.0, 1.0])
    identity = np.tile([1.0, 0.0, 0.0, 0.0], (2, 1))
    master = PoseSeries(t, np.zeros((2, 3)), identity)
    half = np.radians(bird_yaw) / 2
    ahrs = AttitudeSeries(t, np.tile([np.cos(half), 0.0, 0.0, np.sin(half)], (2, 1)))
    predicted = LayoutPredictor(_config(), master, ahrs).predict(0.5)
    offset = predicted[2] - predicted[1]
    # 0.5 m at 7 m with f = 1352 px: 96.6 px along the bird's x axis (image u; v flips y).
    expected = 1352 * 0.5 / 7.0 * np.array([np.cos(np.radians(bird_yaw)), -np.sin(np.radians(bird_yaw))])
    assert offset == pytest.approx(expected, abs=0.5)
    assert (predicted[1] + predicted[2]) / 2 == pytest.approx([1351.5, 759.5], abs=0.5)


def test_a_lone_marker_at_the_image_edge_is_the_one_whose_partner_is_outside():
    predicted = {1: np.array([1300.0, 760.0]), 2: np.array([1400.0, 760.0])}
    # The bird swung far left: one marker is seen near the left border. Were it marker 2, marker 1
    # would be 100 px further left, outside the image: consistent. Were it marker 1, marker 2 would
    # be inside the image and seen.
    point = np.array([[60.0, 700.0]])
    assert assign_identities(point, [1, 2], predicted, bounds=(2704.0, 1520.0, 20.0)) == {0: 2}
    point = np.array([[2650.0, 700.0]])
    assert assign_identities(point, [1, 2], predicted, bounds=(2704.0, 1520.0, 20.0)) == {0: 1}
