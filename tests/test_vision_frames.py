"""Grey conversion where read (vision.frames) and the reader's reused buffers (vision.video): the
same pixels as converting whole frames, the same conics on a rendered video clip, bounded buffers."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vision.frames import LUMA_TO_GRAY, TILE, LumaFrame, full_array, luma_area_downscale, pair_table, pixels_in
from vision.pipeline import PipelineConfig, run_vision
from vision.video import iterate_frames
from vision_sequences import images_to_video, render_sequence


def _reference_small(raw: np.ndarray, downscale: float) -> np.ndarray:
    size = (int(round(raw.shape[1] / downscale)), int(round(raw.shape[0] / downscale)))
    return cv2.resize(cv2.LUT(raw, LUMA_TO_GRAY), size, interpolation=cv2.INTER_AREA)


@settings(max_examples=60, deadline=None)
@given(blocks=st.tuples(st.integers(1, 40), st.integers(1, 40)), factor=st.sampled_from([2, 4, 6, 8]), seed=st.integers(0, 2**31 - 1),
       levels=st.sampled_from([256, 3]))
def test_fused_downscale_equals_opencv_lut_then_area(blocks, factor, seed, levels):
    rng = np.random.default_rng(seed)
    # (three levels put many block sums exactly half-way between two grey values: the rounding)
    raw = (rng.integers(0, 256, (blocks[0] * factor, blocks[1] * factor)) if levels == 256
           else 100 + 8 * rng.integers(0, levels, (blocks[0] * factor, blocks[1] * factor))).astype(np.uint8)
    np.testing.assert_array_equal(luma_area_downscale(raw, float(factor)), _reference_small(raw, factor))


@pytest.mark.parametrize("shape, downscale", [((1521, 2704), 4.0), ((1520, 2703), 4.0), ((90, 120), 3.0), ((64, 64), 2.5)])
def test_downscale_outside_the_fused_case_is_opencvs(shape, downscale):
    raw = np.random.default_rng(1).integers(0, 256, shape).astype(np.uint8)
    np.testing.assert_array_equal(luma_area_downscale(raw, downscale), _reference_small(raw, downscale))


def test_pair_table_adds_both_pixels_of_a_word():
    pairs = pair_table(LUMA_TO_GRAY)
    words = np.array([[17, 235], [0, 255], [128, 16]], np.uint8)
    np.testing.assert_array_equal(pairs[words.view(np.uint16)[:, 0]], LUMA_TO_GRAY[words[:, 0]].astype(int) + LUMA_TO_GRAY[words[:, 1]])


@settings(max_examples=40, deadline=None)
@given(rects=st.lists(st.tuples(st.integers(-20, 300), st.integers(-20, 200), st.integers(1, 150), st.integers(1, 150)), min_size=1, max_size=4),
       seed=st.integers(0, 2**31 - 1))
def test_luma_frame_converts_exactly_where_asked_and_only_there(rects, seed):
    raw = np.random.default_rng(seed).integers(0, 256, (200, 300)).astype(np.uint8)
    reference = cv2.LUT(raw, LUMA_TO_GRAY)
    frame = LumaFrame(raw, out=np.zeros_like(raw))  # a reused buffer's old content must not show

    def clamped(x, y, w, h):  # (a rectangle beside the image: the edge pixels a replicated border reads)
        x0, y0 = min(max(x, 0), 299), min(max(y, 0), 199)
        return x0, y0, max(min(x + w, 300), x0 + 1), max(min(y + h, 200), y0 + 1)

    for x, y, w, h in rects:
        image = pixels_in(frame, x, y, x + w, y + h)
        x0, y0, x1, y1 = clamped(x, y, w, h)
        np.testing.assert_array_equal(image[y0:y1, x0:x1], reference[y0:y1, x0:x1])
    # only the tiles the rectangles touch were converted
    touched = np.zeros_like(frame.done)
    for x, y, w, h in rects:
        x0, y0, x1, y1 = clamped(x, y, w, h)
        touched[y0 // TILE:(y1 - 1) // TILE + 1, x0 // TILE:(x1 - 1) // TILE + 1] = True
    np.testing.assert_array_equal(frame.done, touched)
    np.testing.assert_array_equal(full_array(frame), reference)


def test_search_lines_beside_the_image_read_converted_edge_pixels():
    """remap with BORDER_REPLICATE returns the edge pixels for samples outside the image: a LumaFrame
    asked for such samples' box must hold those pixels converted."""
    raw = np.random.default_rng(3).integers(0, 256, (130, 150)).astype(np.uint8)
    map_x = np.full((4, 5), -7.3, np.float32)  # all left of the image
    map_y = np.linspace(10.0, 100.0, 20, dtype=np.float32).reshape(4, 5)
    image = pixels_in(LumaFrame(raw, out=np.zeros_like(raw)), float(map_x.min()) - 1, float(map_y.min()) - 1, float(map_x.max()) + 2, float(map_y.max()) + 2)
    expected = cv2.remap(cv2.LUT(raw, LUMA_TO_GRAY), map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    np.testing.assert_array_equal(cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE), expected)


def test_plain_arrays_pass_through():
    image = np.arange(12, dtype=np.uint8).reshape(3, 4)
    assert pixels_in(image, 0, 0, 2, 2) is image and full_array(image) is image


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    base = tmp_path_factory.mktemp("frames")
    images = render_sequence(base / "images", scenario="flight2", seed=5, start=3.0, count=14, duration=5.0)
    return images_to_video(images, base / "video")


def test_reader_reuses_a_bounded_ring_of_buffers(clip):
    prefetch = 2
    seen, reference = [], iterate_frames(clip, 4.0, prefetch=prefetch, roi_conversion=False)
    for fast, slow in zip(iterate_frames(clip, 4.0, prefetch=prefetch), reference):
        assert isinstance(fast.full, LumaFrame)  # the clip decodes to luma: the lazy path is the one tested
        np.testing.assert_array_equal(fast.small, slow.small)
        np.testing.assert_array_equal(full_array(fast.full), slow.full)
        seen.append(fast.full.out.__array_interface__["data"][0])
    assert len(seen) == 14 and len(set(seen)) == prefetch + 2


def test_roi_conversion_gives_the_same_conics_as_whole_frames(clip):
    lazy, lazy_stats = run_vision(clip)
    whole, whole_stats = run_vision(clip, settings=PipelineConfig(roi_conversion=False))
    assert len(lazy) >= 40 and lazy_stats.tracked_markers >= 20  # the clip is tracked, not only detected
    np.testing.assert_array_equal(lazy.frame, whole.frame)
    np.testing.assert_array_equal(lazy.marker, whole.marker)
    np.testing.assert_array_equal(lazy.ring, whole.ring)
    np.testing.assert_array_equal(lazy.source, whole.source)
    np.testing.assert_allclose(lazy.coefficients, whole.coefficients, rtol=0, atol=1e-12)
    np.testing.assert_allclose(lazy.score, whole.score, rtol=0, atol=1e-12)
    assert lazy_stats.cpu_seconds > 0 and 0 < lazy_stats.cores_used < 8
    assert set(lazy_stats.stage_cpu_seconds) == set(whole_stats.stage_cpu_seconds)
    assert lazy_stats.stage_cpu_seconds["refine"] > 0 and lazy_stats.stage_cpu_seconds["convert"] > 0


@settings(max_examples=200, deadline=None)
@given(values=st.lists(st.floats(-1e6, 1e6, allow_nan=False, width=32), min_size=1, max_size=60), double=st.booleans())
def test_refine_median_is_numpys_to_the_bit(values, double):
    from vision.tracking.refine import _median

    array = np.asarray(values, np.float64 if double else np.float32)
    assert _median(array) == float(np.median(array))


def test_without_records_the_conics_are_the_same(clip):
    kept, kept_stats = run_vision(clip, rows=range(6))
    lean, lean_stats = run_vision(clip, rows=range(6), settings=PipelineConfig(keep_records=False))
    assert len(kept_stats.records) == 6 and lean_stats.records == []
    np.testing.assert_array_equal(kept.coefficients, lean.coefficients)
    assert (kept_stats.tracked_markers, kept_stats.detection_frames) == (lean_stats.tracked_markers, lean_stats.detection_frames)
