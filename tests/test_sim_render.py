"""Rendered frames: ring edges on their truth conics, rope occlusion, no annulus elsewhere,
determinism, marker patches, and the video / image-folder round trip of render_flight.

Built on a hand-made hovering world (fgloc.sim.render_demo) so that the renderer is tested on its
own; tests/test_sim_render_flight.py repeats the key checks on a simulated flight.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
from scipy.ndimage import map_coordinates, spline_filter

from fgloc.base.flight import Flight, FrameIndex, Ring, read_conics, read_frames
from fgloc.base.geometry.camera import Camera, LensModel
from fgloc.base.geometry.conics import conic_to_ellipse, is_ellipse, sample_ellipse, sampson_distances
from fgloc.sim.render import ColorMode, RenderedFrame, RingTruth, Scene, render_flight, render_frame, render_marker_patch
from fgloc.sim.render_demo import DemoMotion, demo_config, demo_frames, demo_world
from vision_sequences import decoded_gray_frames


def ring_edge_points(image: np.ndarray, truth_conic: np.ndarray, camera: Camera | None, rays: int = 120, window: float = 3.0) -> np.ndarray:
    """Edge points of one ring found independently of the renderer: the image is smoothed (sigma 1
    px) and, along rays from the ring's centre, the sub-pixel maximum of the intensity gradient
    within +-``window`` px of the predicted edge is taken (parabola through the peak). Returned in
    the image's pixel coordinates (raw when ``camera`` is given: the conic is then distorted to
    predict the edge; pass ``camera=None`` for an undistorted patch)."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    predicted = sample_ellipse(conic_to_ellipse(truth_conic), np.linspace(0, 2 * np.pi, 2000, endpoint=False))
    if camera is not None:
        predicted = camera.distort_pixels(predicted)
    # Work on a crop around the ring: smoothing and the cubic spline coefficients once.
    x0, y0 = np.maximum(np.floor(predicted.min(axis=0)).astype(int) - 12, 0)
    x1, y1 = np.ceil(predicted.max(axis=0)).astype(int) + 13
    crop = gray[y0:y1, x0:x1].astype(np.float32)
    coefficients = spline_filter(cv2.GaussianBlur(crop, (0, 0), 1.0), order=3)
    center = predicted.mean(axis=0)
    angle = np.arctan2(predicted[:, 1] - center[1], predicted[:, 0] - center[0])
    radius = np.hypot(predicted[:, 0] - center[0], predicted[:, 1] - center[1])
    order = np.argsort(angle)
    step = 0.05
    theta = np.linspace(-np.pi, np.pi, rays, endpoint=False)
    r0 = np.interp(theta, angle[order], radius[order], period=2 * np.pi)
    r = r0[:, None] + np.arange(-window, window + 1e-9, step)[None, :]
    xs = center[0] + r * np.cos(theta)[:, None] - x0
    ys = center[1] + r * np.sin(theta)[:, None] - y0
    profile = map_coordinates(coefficients, [ys.ravel(), xs.ravel()], order=3, prefilter=False).reshape(r.shape)
    gradient = np.abs(np.gradient(profile, axis=1))
    k = np.argmax(gradient[:, 1:-1], axis=1) + 1
    rows = np.arange(rays)
    a, b, c = gradient[rows, k - 1], gradient[rows, k], gradient[rows, k + 1]
    curvature = a - 2 * b + c
    shift = np.where(curvature != 0, 0.5 * (a - c) / np.where(curvature != 0, curvature, 1.0), 0.0)
    rk = r[rows, k] + shift * step
    return np.column_stack([center[0] + rk * np.cos(theta), center[1] + rk * np.sin(theta)])


def rope_distance(points: np.ndarray, frame: RenderedFrame) -> np.ndarray:
    """Distance (px) of raw points to the rope's centreline minus its half-width (inf: no rope)."""
    line, widths = frame.rope
    if len(line) < 2:
        return np.full(len(points), np.inf)
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(np.einsum("nmk,mk->nm", points[:, None, :] - a[None], ab) / np.maximum(np.sum(ab * ab, axis=1), 1e-12), 0.0, 1.0)
    distance = np.linalg.norm(points[:, None, :] - (a[None] + t[..., None] * ab[None]), axis=2)
    nearest = np.argmin(distance, axis=1)
    width = widths[:-1][nearest] + t[np.arange(len(points)), nearest] * (widths[1:][nearest] - widths[:-1][nearest])
    return distance[np.arange(len(points)), nearest] - 0.5 * width


def edge_errors(frame: RenderedFrame, truth: RingTruth, camera: Camera) -> np.ndarray:
    """Sampson distances (px) of the undistorted edge points of one ring to its truth conic, for
    rays whose edge is at least 3 px clear of the rope."""
    edges = ring_edge_points(frame.image, truth.conic, camera)
    clear = rope_distance(edges, frame) > 3.0
    return sampson_distances(truth.conic, camera.undistort_pixels(edges[clear]))


@pytest.fixture(scope="module")
def world():
    return demo_world(duration=3.0)


@pytest.fixture(scope="module")
def scene():
    # A smaller texture keeps the one-time asset cost of the tests low; appearance is otherwise
    # the default (noise, blur, vignetting, illumination all on).
    return Scene(seed=5, texture_size=1024)


@pytest.fixture(scope="module")
def frames(world, scene):
    return {t: render_frame(world, scene, t) for t in (0.5, 1.9)}


def test_image_format_and_visible_rings(world, frames):
    camera = world.config.camera.model
    for frame in frames.values():
        assert frame.image.shape == (camera.height, camera.width)
        assert frame.image.dtype == np.uint8
        assert {(r.marker, r.ring) for r in frame.rings} == {(m, ring) for m in (1, 2) for ring in Ring}
        for truth in frame.rings:
            assert is_ellipse(truth.conic)
            assert 0.0 <= truth.score <= 1.0


def test_ring_edges_lie_on_truth_conics(world, frames):
    """Independent sub-pixel edges (noise, blur, rolling shutter, distortion all on) are within
    0.5 px of the truth conic after undistortion; typically ~0.05 px."""
    camera = world.config.camera.model
    for frame in frames.values():
        for truth in frame.rings:
            errors = edge_errors(frame, truth, camera)
            assert len(errors) > 80, (truth.marker, truth.ring)
            assert np.max(errors) < 0.5, (frame.t, truth.marker, truth.ring, np.max(errors))
            assert np.median(errors) < 0.15


def test_fisheye_ring_edges_lie_on_truth_conics(scene):
    """Through an equidistant fisheye (the pinhole's K, camera turned 35 deg so that the rings are
    seen some 30 deg off axis, where the lens stretches them) the rendered edges, undistorted,
    lie on the truth conics as closely as through the pinhole."""
    config = demo_config()
    pinhole = config.camera.model
    fisheye = Camera(pinhole.K, np.array([0.05, -0.02, 0.004, -0.001]), pinhole.width, pinhole.height, LensModel.FISHEYE_EQUIDISTANT)
    a = np.radians(35.0)
    R_y = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    config = replace(config, camera=replace(config.camera, model=fisheye), extrinsics=replace(config.extrinsics, R_BC=config.extrinsics.R_BC @ R_y))
    frame = render_frame(demo_world(duration=2.0, config=config), scene, 0.5)
    assert {(r.marker, r.ring) for r in frame.rings} == {(m, ring) for m in (1, 2) for ring in Ring}
    for truth in frame.rings:
        centre = np.asarray(conic_to_ellipse(truth.conic).center)
        ray = np.append(pinhole.pixels_to_normalized(centre[None])[0], 1.0)
        assert np.degrees(np.arccos(1.0 / np.linalg.norm(ray))) > 25.0
        errors = edge_errors(frame, truth, fisheye)
        assert len(errors) > 80 and np.max(errors) < 0.5 and np.median(errors) < 0.15, (truth.marker, truth.ring, np.max(errors))
        # The raw image is the fisheye's: the edges are far from where the pinhole would put them.
        raw = ring_edge_points(frame.image, truth.conic, fisheye)
        assert np.median(sampson_distances(truth.conic, pinhole.undistort_pixels(raw))) > 5.0


def test_edges_follow_rolling_shutter_and_motion(scene):
    """A fast swing (bird ~1.6 m/s) with a 30 ms readout and the camera tilted 20 deg so that the
    bird is imaged ~500 rows from the centre row: the rings are exposed ~10 ms off the centre-row
    time and sit px away from where a global shutter would put them, yet their edges follow the
    truth conics, which are taken at the exposure time of the marker's row."""
    fast = demo_world(duration=2.0, motion=DemoMotion(swing_east=0.2, swing_north=0.2, heading_amplitude=0.6))
    tilt = cv2.Rodrigues(np.array([np.radians(20.0), 0.0, 0.0]))[0]
    fast = replace(fast, R_BC=fast.R_BC @ tilt, config=replace(fast.config, camera=replace(fast.config.camera, readout=0.03)))
    frame = render_frame(fast, replace(scene, exposure=0.0005), 1.0)
    assert len(frame.rings) == 4
    camera = fast.config.camera.model
    for truth in frame.rings:
        errors = edge_errors(frame, truth, camera)
        assert np.max(errors) < 0.5, (truth.marker, truth.ring, np.max(errors))
    # Where a global shutter at the centre-row time would have put marker 1.
    truth = frame.ring(1, Ring.OUTER)
    assert abs(truth.center_raw[1] - 0.5 * (camera.height - 1)) > 300
    R_GC, p_C = fast.camera_pose(fast.exposure_time(1.0))
    R_GL, p_L = fast.bird_pose(fast.exposure_time(1.0))
    global_shutter = camera.project(R_GC.T @ (p_L + R_GL @ fast.t_LF[1] - p_C))[0]
    assert np.linalg.norm(global_shutter - truth.center_raw) > 1.5
    # The truth's exposure time is the rolling-shutter fixed point of the marker centre's row.
    t = fast.exposure_time(1.0)
    for _ in range(6):
        R_GC, p_C = fast.camera_pose(t)
        R_GL, p_L = fast.bird_pose(t)
        row = camera.project(R_GC.T @ (p_L + R_GL @ fast.t_LF[1] - p_C))[0, 1]
        t = fast.exposure_time(1.0, row)
    assert truth.time == pytest.approx(t, abs=1e-6)
    # The truth times differ by the readout time between the two markers' rows.
    rows = {t.marker: t.center_raw[1] for t in frame.rings}
    times = {t.marker: t.time for t in frame.rings}
    assert times[2] - times[1] == pytest.approx(0.03 * (rows[2] - rows[1]) / (camera.height - 1), abs=1e-4)


def quiet(scene: Scene, **changes) -> Scene:
    """The scene without noise and photometric variation (gain exactly 1), for pixel-value checks."""
    return replace(scene, noise_sigma=0.0, shot_noise=0.0, vignetting=0.0, brightness=1.0, brightness_variation=0.0, flicker=0.0, cloud_shadow=0.0, **changes)


def test_rope_occludes_the_marker_it_crosses(scene):
    """Heading the bird's marker axis along the rope's image direction puts the rope over marker 2:
    its pixels there have the rope's colour instead of the black annulus, its truth score drops
    below 1, and marker 1 (away from the rope) stays unoccluded."""
    crossing = demo_world(duration=2.0, motion=DemoMotion(heading=0.0, heading_amplitude=0.0, swing_east=0.01, swing_north=0.01))
    with_rope = quiet(scene)
    frame = render_frame(crossing, with_rope, 1.0)
    bare = render_frame(crossing, replace(with_rope, rope_diameter=0.0), 1.0)
    camera = crossing.config.camera.model
    outer, inner = frame.ring(2, Ring.OUTER), frame.ring(2, Ring.INNER)
    assert outer.score < 0.98 and frame.ring(1, Ring.OUTER).score == 1.0
    line, widths = frame.rope
    dense = np.concatenate([np.linspace(line[i], line[i + 1], 50) for i in range(len(line) - 1)])
    h = np.column_stack([camera.undistort_pixels(dense), np.ones(len(dense))])
    value = lambda C: np.einsum("ni,ij,nj->n", h, C, h)  # noqa: E731
    # On the annulus: inside the outer circle, outside the inner one (conics have a + c > 0).
    on_annulus = (value(outer.conic) < 0) & (value(inner.conic) > 0)
    assert on_annulus.sum() > 20
    pixels = np.rint(dense[on_annulus]).astype(int)
    rope_gray = with_rope.paint(with_rope.rope_color)[0]
    ring_gray = with_rope.paint(with_rope.ring_color)[0]
    covered = frame.image[pixels[:, 1], pixels[:, 0]].astype(float)
    uncovered = bare.image[pixels[:, 1], pixels[:, 0]].astype(float)
    assert np.median(np.abs(uncovered - ring_gray)) < 15  # annulus there without the rope
    assert np.median(np.abs(covered - rope_gray)) < 25  # rope in front of it
    # Away from the rope the two renders are the same image.
    far = rope_distance(np.array([[frame.ring(1, Ring.OUTER).center_raw[0], frame.ring(1, Ring.OUTER).center_raw[1]]]), frame)
    assert far[0] > 20
    c = np.rint(frame.ring(1, Ring.OUTER).center_raw).astype(int)
    patch = (slice(c[1] - 30, c[1] + 30), slice(c[0] - 30, c[0] + 30))
    assert np.array_equal(frame.image[patch], bare.image[patch])


def annulus_contrast(image: np.ndarray, truth_outer: RingTruth, truth_inner: RingTruth, camera: Camera, shift=(0.0, 0.0)) -> float:
    """Mean brightness of the centre disk and of a band just outside the outer ring, minus the mean
    of the annulus, with the ring pattern's geometry moved by ``shift`` (raw px)."""

    def sample(conic: np.ndarray, scale: float) -> np.ndarray:
        e = conic_to_ellipse(conic)
        e = type(e)(e.center, e.major * scale, e.minor * scale, e.angle)
        return camera.distort_pixels(sample_ellipse(e, np.linspace(0, 2 * np.pi, 200, endpoint=False))) + np.asarray(shift)

    def mean(points: np.ndarray) -> float:
        return float(np.mean(map_coordinates(image.astype(float), [points[:, 1], points[:, 0]], order=1)))

    r_outer = conic_to_ellipse(truth_outer.conic).major
    r_inner = conic_to_ellipse(truth_inner.conic).major
    annulus = mean(sample(truth_outer.conic, 0.5 * (1 + r_inner / r_outer)))
    inside = mean(sample(truth_inner.conic, 0.5))
    outside = mean(sample(truth_outer.conic, 1.08))
    return 0.5 * (inside + outside) - annulus


def test_no_annulus_outside_the_markers(world, scene, frames):
    """The ring pattern (bright centre, dark annulus, bright surround) is strong at each marker and
    absent from the ground; a frame without the bird in view reports no rings and draws none."""
    camera = world.config.camera.model
    frame = frames[0.5]
    rng = np.random.default_rng(0)
    for marker in (1, 2):
        outer, inner = frame.ring(marker, Ring.OUTER), frame.ring(marker, Ring.INNER)
        assert annulus_contrast(frame.image, outer, inner, camera) > 120
        x0, y0, x1, y1 = frame.bird_box
        for _ in range(10):
            while True:
                shift = rng.uniform([-1000, -500], [1000, 500])
                moved = outer.center_raw + shift
                if not (x0 - 60 < moved[0] < x1 + 60 and y0 - 60 < moved[1] < y1 + 60) and 80 < moved[0] < 2620 and 80 < moved[1] < 1440:
                    if rope_distance(moved[None, :], frame)[0] > 60:
                        break
            assert abs(annulus_contrast(frame.image, outer, inner, camera, shift)) < 40
    # Tilt the camera 50 degrees: the bird leaves the field of view.
    tilt = cv2.Rodrigues(np.array([np.radians(50.0), 0.0, 0.0]))[0]
    away = replace(world, R_BC=world.R_BC @ tilt)
    empty = render_frame(away, scene, 0.5)
    assert empty.rings == [] and empty.bird_box is None


def test_deterministic_and_seeded(world, scene):
    a = render_frame(world, scene, 1.0)
    b = render_frame(world, scene, 1.0)
    assert np.array_equal(a.image, b.image)
    other = render_frame(world, Scene(seed=6, texture_size=1024), 1.0)
    assert np.mean(np.abs(a.image.astype(int) - other.image.astype(int))) > 5
    drawn = Scene.from_seed(11, texture_size=512)
    assert drawn == Scene.from_seed(11, texture_size=512) and drawn != Scene.from_seed(12, texture_size=512)


def test_bgr_frames(world):
    frame = render_frame(world, Scene.from_seed(3, color=ColorMode.BGR, texture_size=512), 1.2)
    assert frame.image.shape == (1520, 2704, 3)
    ground = frame.image[:200, :200].reshape(-1, 3).mean(axis=0)
    assert ground[1] > ground[0]  # grass/soil: more green than blue
    camera = world.config.camera.model
    for truth in frame.rings:
        assert np.max(edge_errors(frame, truth, camera)) < 0.5


def test_marker_patch_conics_match_patch_pixels(world, frames):
    camera = world.config.camera.model
    frame = frames[1.9]
    patch = render_marker_patch(frame, camera, 1)
    assert patch is not None and patch.undistorted and set(patch.conics) == set(Ring)
    for ring, conic in patch.conics.items():
        edges = ring_edge_points(patch.image, conic, None)
        assert np.max(sampson_distances(conic, edges)) < 0.5, ring
    raw = render_marker_patch(frame, camera, 2, undistorted=False)
    dx, dy = raw.offset
    assert np.array_equal(raw.image, frame.image[dy : dy + raw.image.shape[0], dx : dx + raw.image.shape[1]])
    assert render_marker_patch(frame, camera, 99) is None


def flight_of(world, frames: FrameIndex) -> Flight:
    """A Flight carrying only what render_flight reads (config and frames)."""
    return Flight(config=world.config, master=None, imu=None, ahrs=None, frames=frames)


def test_video_round_trip(world, scene, tmp_path):
    frames = demo_frames(world, start=0.4, count=3)
    fractions = []
    summary = render_flight(world, flight_of(world, frames), tmp_path, progress=fractions.append, scene=scene)
    assert summary.video == tmp_path / "video.mp4" and summary.images is None and summary.frames == 3
    assert fractions[-1] == 1.0
    decoded = decoded_gray_frames(summary.video)
    assert len(decoded) == 3
    for image, t in zip(decoded, frames.t):
        original = render_frame(world, scene, float(t)).image
        assert image.shape == original.shape
        assert np.mean(np.abs(image.astype(float) - original)) < 4.0  # lossy MPEG-4
    conics = read_conics(tmp_path / "truth_conics.csv", world.config.marker_ids)
    assert len(conics) == 12 and set(conics.source) == {"render-truth"}
    assert np.allclose(np.unique(conics.t), frames.t)
    index = read_frames(tmp_path / "frames.csv")
    assert index.file is None and np.allclose(index.t, frames.t)


def test_image_folder_fallback(world, scene, tmp_path):
    frames = demo_frames(world, start=0.6, count=2)
    summary = render_flight(world, flight_of(world, frames), tmp_path, scene=scene, video=False)
    assert summary.video is None and summary.images == tmp_path / "images"
    index = read_frames(tmp_path / "frames.csv")
    assert index.file == ["000000.png", "000001.png"]
    for name, t in zip(index.file, frames.t):
        stored = cv2.imread(str(tmp_path / "images" / name), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(stored, render_frame(world, scene, float(t)).image)  # lossless
    assert not (tmp_path / "video.mp4").exists()


def test_rerendering_replaces_the_other_format(world, scene, tmp_path):
    """Switching between video and image folder leaves no stale copy of the other format."""
    frames = demo_frames(world, start=0.8, count=1)
    render_flight(world, flight_of(world, frames), tmp_path, scene=scene, video=False)
    assert (tmp_path / "images" / "000000.png").is_file()
    render_flight(world, flight_of(world, frames), tmp_path, scene=scene)
    assert (tmp_path / "video.mp4").is_file() and not (tmp_path / "images").exists()
    assert read_frames(tmp_path / "frames.csv").file is None
    render_flight(world, flight_of(world, frames), tmp_path, scene=scene, video=False)
    assert not (tmp_path / "video.mp4").exists() and read_frames(tmp_path / "frames.csv").file == ["000000.png"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary leftovers
