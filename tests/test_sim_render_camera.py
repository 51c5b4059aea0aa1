"""The camera realism of rendered video (fgloc.sim.render_camera): motion-blur and defocus kernels
keep the light, the sensor's noise follows its photon and read noise through the sRGB curve, and
H.264 written through PyAV decodes to the same frames, count and presentation times."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fgloc.base.flight import Flight, read_frames
from fgloc.importers.sources import read_video_times
from fgloc.importers.spec import SourceFormat, SourceSpec
from fgloc.sim.render import Scene, render_flight, render_frame
from fgloc.sim.render_camera import (
    H264Writer,
    VideoCodec,
    VideoPreset,
    VideoRealism,
    apply_defocus,
    defocus_kernel,
    apply_sensor,
    apply_sensor_table,
    sensor_table,
    sensor_sigma,
    srgb_decode,
    srgb_encode,
)
from fgloc.sim.render_demo import demo_frames, demo_world
from fgloc.sim.render_geometry import blur_kernel
from vision_sequences import decoded_gray_frames


@settings(max_examples=60, deadline=None)
@given(st.floats(-40, 40), st.floats(-40, 40))
def test_motion_blur_kernel_integrates_to_one_and_is_centred(dx, dy):
    kernel = blur_kernel(np.array([dx, dy]))
    if np.hypot(dx, dy) < 0.25:
        assert kernel is None
        return
    assert kernel.sum() == pytest.approx(1.0, abs=1e-5)
    assert (kernel >= 0).all()
    radius = kernel.shape[0] // 2
    ys, xs = np.mgrid[: kernel.shape[0], : kernel.shape[1]] - radius
    # Centred (edges stay at the mid-exposure position) and as long as the motion: a uniform
    # segment of length L has second moment L^2 / 12 along it; sampled at N >= 33 points with the
    # ends included it is (N + 1) / (N - 1) of that, and the bilinear splat adds at most 1/4 px^2.
    assert np.sum(kernel * xs) == pytest.approx(0.0, abs=1e-3) and np.sum(kernel * ys) == pytest.approx(0.0, abs=1e-3)
    along = np.sum(kernel * (xs * dx + ys * dy) ** 2) / (dx * dx + dy * dy)
    segment = (dx * dx + dy * dy) / 12.0
    assert segment * (1 - 1e-4) <= along <= segment * 34 / 32 + 0.25 + 1e-6


@pytest.mark.parametrize("sigma", [0.1, 0.3, 0.5, 1.5])
def test_defocus_keeps_the_light_and_spreads_an_edge_by_sigma(sigma):
    kernel = defocus_kernel(sigma)
    assert kernel.sum() == pytest.approx(1.0) and (kernel >= 0).all()
    image = np.zeros((64, 64), np.float32)
    image[:, 32:] = 200.0
    blurred = apply_defocus(image, sigma).astype(float)
    assert blurred[:, 8:-8].mean() == pytest.approx(image[:, 8:-8].mean(), rel=1e-5)
    # Across a step the derivative of the blurred profile is the kernel: its std is sigma.
    profile = np.diff(blurred[32]) / 200.0
    x = np.arange(len(profile))
    mean = np.sum(profile * x)
    assert mean == pytest.approx(31.0, abs=1e-4)  # no shift of the edge
    assert np.sqrt(np.sum(profile * (x - mean) ** 2)) == pytest.approx(sigma, rel=1e-3)
    assert apply_defocus(image, 0.0) is image


@given(st.floats(0.0, 1.0))
def test_srgb_curve_round_trip(x):
    # The standard's two branches meet only to 3e-8 at the break (0.04045 / 12.92 > 0.0031308).
    assert srgb_encode(srgb_decode(x)) == pytest.approx(x, abs=1e-7)


@pytest.mark.parametrize("level", [20, 60, 128, 235])
def test_sensor_noise_follows_photon_and_read_noise_through_the_gamma_curve(level):
    realism = VideoRealism()
    rng = np.random.default_rng(level)
    image = np.full((200, 200), level, np.uint8)
    noisy = apply_sensor(image, realism, rng.standard_normal(image.shape).astype(np.float32)).astype(float)
    expected = float(sensor_sigma(level, realism))
    assert noisy.mean() == pytest.approx(level, abs=0.15 + 0.05 * expected)
    # 8-bit quantization adds 1/12 DN^2.
    assert noisy.std() == pytest.approx(np.sqrt(expected**2 + 1 / 12), rel=0.1)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([VideoRealism(), VideoRealism(full_well=900.0, read_noise=7.0)]))
def test_sensor_table_is_the_sensor_bit_for_bit(seed, realism):
    # The renderer's one-gather sensor must give exactly apply_sensor's frame for every
    # (grey, noise-bank byte) it can meet; the bank's bytes map to normals as (b - 128) / sigma.
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (37, 53), dtype=np.uint8)
    bank = rng.integers(0, 256, (37, 53), dtype=np.uint8)
    normal = (bank.astype(np.float32) - np.float32(128.0)) * np.float32(1.0 / 32.0)
    expected = apply_sensor(image, realism, normal)
    assert np.array_equal(apply_sensor_table(image, bank, sensor_table(realism, 32.0)), expected)


def test_sensor_noise_is_largest_in_the_dark_in_encoded_values():
    realism = VideoRealism()
    sigmas = sensor_sigma(np.array([20.0, 128.0, 235.0]), realism)
    assert sigmas[0] > sigmas[1] > sigmas[2] > 0


def test_h264_round_trip_same_frames_count_and_times(tmp_path):
    fps = 30.0
    rng = np.random.default_rng(3)
    base = cv2.resize((rng.random((30, 40)) * 255).astype(np.uint8), (320, 240), interpolation=cv2.INTER_CUBIC)
    frames = [np.roll(base, 2 * k, axis=1) for k in range(17)]
    path = tmp_path / "video.mp4"
    writer = H264Writer(path, 320, 240, fps, VideoRealism(bitrate=8e6))
    for image in frames:
        writer.write(image)
    writer.release()
    decoded = decoded_gray_frames(path)
    assert len(decoded) == len(frames)
    errors = [np.mean(np.abs(d.astype(float) - f)) for d, f in zip(decoded, frames)]
    assert max(errors) < 3.0  # lossy, limited range, but the same pictures in the same order
    assert np.argmin([np.mean(np.abs(decoded[5].astype(float) - f)) for f in frames]) == 5
    times = read_video_times(SourceSpec("video", SourceFormat.VIDEO, (path,))).columns["pts"]
    assert np.allclose(times, np.arange(len(frames)) / fps, atol=1e-9)


def test_render_flight_writes_h264_with_realism(tmp_path):
    world = demo_world(duration=2.0)
    frames = demo_frames(world, start=0.4, count=4)
    scene = Scene(seed=5, texture_size=512, realism=VideoRealism())
    summary = render_flight(world, Flight(config=world.config, master=None, imu=None, ahrs=None, frames=frames), tmp_path, scene=scene)
    times = read_video_times(SourceSpec("video", SourceFormat.VIDEO, (summary.video,))).columns["pts"]
    assert len(times) == 4 and np.allclose(times, np.arange(4) / world.config.camera.fps, atol=1e-9)
    assert np.allclose(read_frames(tmp_path / "frames.csv").t, frames.t)
    capture = cv2.VideoCapture(str(summary.video))
    ok, first = capture.read()
    capture.release()
    original = render_frame(world, scene, float(frames.t[0])).image
    assert ok and np.mean(np.abs(cv2.cvtColor(first, cv2.COLOR_BGR2GRAY).astype(float) - original)) < 4.0


def test_realism_is_off_able_and_changes_the_frame():
    world = demo_world(duration=2.0)
    t = float(demo_frames(world, start=0.5, count=1).t[0])
    clean = Scene(seed=5, texture_size=512)
    assert clean.realism == VideoRealism.off() == VideoRealism.preset_named(VideoPreset.CLEAN)
    assert clean.realism.codec is VideoCodec.MP4V
    explicit = render_frame(world, Scene(seed=5, texture_size=512, realism=VideoRealism.off()), t).image
    assert np.array_equal(render_frame(world, clean, t).image, explicit)
    real = render_frame(world, Scene(seed=5, texture_size=512, realism=VideoRealism.preset_named(VideoPreset.GOPRO)), t).image
    assert np.mean(np.abs(real.astype(float) - explicit)) > 0.5
    # Each knob alone changes the frame.
    for knob in (dict(defocus_sigma=0.0), dict(gamma_sensor=False)):
        alone = render_frame(world, Scene(seed=5, texture_size=512, realism=VideoRealism().with_(**knob)), t).image
        assert not np.array_equal(alone, real)


def test_cli_refuses_an_unknown_video_preset(tmp_path):
    from typer.testing import CliRunner

    from fgloc.app.cli import app

    result = CliRunner().invoke(app, ["simulate", "--duration", "2", "--render", "--video", "vhs", "--out", str(tmp_path / "f")])
    assert result.exit_code == 2 and "--video 'vhs' is not one of gopro, clean" in result.output
    assert not (tmp_path / "f").exists()
