"""Frames of a flight directory: where they come from, how many there are, and their decoding.

A flight's frames are either image files named in frames.csv (``images/``) or the frames of
``video.mp4`` in frames.csv order. Decoding runs in a background thread (OpenCV releases the GIL),
so it overlaps the processing; a video decoded to its luma plane is converted to grey only where
it is looked at (:mod:`vision.frames`), into buffers reused from frame to frame (a bounded pool:
memory does not grow with the video). The number of frames the source holds is checked against
frames.csv before any frame is processed: a video or image folder that lost frames would otherwise
give conics for part of the flight without a word.
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Iterator, NamedTuple, Sequence

import cv2
import numpy as np

from fgloc.base.errors import FlightFormatError, InconsistentFlightError
from fgloc.base.flight import FRAMES_CSV, FrameIndex, read_frames
from vision.frames import LUMA_TO_GRAY, LumaFrame, downscaled_size, luma_area_downscale

IMAGES_DIR = "images"
VIDEO_FILE = "video.mp4"
_PREFETCH = 4  # decoded frames held ahead of the processing


class FrameSource(str, Enum):
    """Where a flight's frames are stored."""

    IMAGES = "images"  # one file per frames.csv row, named in its ``file`` column
    VIDEO = "video"  # video.mp4, its frames in frames.csv order


class DecodedFrame(NamedTuple):
    """One decoded frame: its frames.csv row, the full-resolution grey image (an array, or a
    :class:`vision.frames.LumaFrame` converted where it is read; valid until the next frame is
    requested, its buffers are then reused), the downscaled grey image (the consumer's to keep),
    and the reader thread's wall and CPU times (s) in decoding and in converting (grey conversion
    and downscaling)."""

    row: int
    full: np.ndarray | LumaFrame
    small: np.ndarray
    decode_seconds: float
    convert_seconds: float = 0.0
    decode_cpu: float = 0.0
    convert_cpu: float = 0.0


@dataclass(frozen=True)
class FrameInventory:
    """How many frames frames.csv lists and the source holds. ``available``: the frames.csv rows the
    source can deliver (all of them when the counts agree; the first ``held`` rows of a short video;
    the rows whose image file exists)."""

    source: FrameSource
    listed: int
    held: int
    frames_file: Path
    source_path: Path
    available: tuple[int, ...]

    @property
    def consistent(self) -> bool:
        return self.held == self.listed and len(self.available) == self.listed

    def error(self) -> InconsistentFlightError:
        """The typed error a disagreement is (names both counts and both files)."""
        if self.source is FrameSource.IMAGES:
            found, cause = f"only {self.held} of their image files are in {self.source_path}", "deleted or renamed images"
        else:
            found, cause = f"{self.source_path} holds {self.held}", "a truncated or re-encoded video"
        return InconsistentFlightError(
            f"{self.frames_file} lists {self.listed} frames but {found} ({cause}, or another flight's frames.csv?); "
            "--allow-frame-mismatch processes the frames both have",
            files=(str(self.frames_file), str(self.source_path)),
        )

    def warning(self, processed: Sequence[int], frames: FrameIndex) -> str:
        """The message of a disagreement accepted by option, listing the frames processed."""
        numbers = [int(frames.frame[r]) for r in processed]
        return (
            f"{self.frames_file} lists {self.listed} frames but {self.source_path} holds {self.held}: "
            f"processed {len(numbers)} frames ({_ranges(numbers)})"
        )


def _ranges(numbers: Sequence[int]) -> str:
    """``0-21, 30, 32-40``: a list of frame numbers in a few characters (messages stay short)."""
    if not numbers:
        return "none"
    parts, start, previous = [], numbers[0], numbers[0]
    for n in list(numbers[1:]) + [None]:
        if n is not None and n == previous + 1:
            previous = n
            continue
        parts.append(f"{start}-{previous}" if previous != start else f"{start}")
        if n is not None:
            start = previous = n
    text = ", ".join(parts)
    return text if len(text) <= 200 else text[:200].rsplit(",", 1)[0] + ", ..."


def frame_source(frames: FrameIndex) -> FrameSource:
    """Image files when frames.csv names them, else the video."""
    return FrameSource.IMAGES if frames.file is not None else FrameSource.VIDEO


def take_inventory(directory: Path, frames: FrameIndex) -> FrameInventory:
    """Count the frames the flight's source holds against frames.csv. The video is counted by its
    container's frame count and, only when that disagrees, by decoding it (the container's count is
    metadata and may be wrong either way)."""
    directory = Path(directory)
    listed = len(frames)
    frames_file = directory / FRAMES_CSV
    if frame_source(frames) is FrameSource.IMAGES:
        images = directory / IMAGES_DIR
        available = tuple(r for r in range(listed) if (images / frames.file[r]).is_file())
        return FrameInventory(FrameSource.IMAGES, listed, len(available), frames_file, images, available)
    video = directory / VIDEO_FILE
    held = _container_frame_count(video)
    if held != listed:
        held = _decoded_frame_count(video)
    return FrameInventory(FrameSource.VIDEO, listed, held, frames_file, video, tuple(range(min(held, listed))))


def _open_capture(video: Path) -> cv2.VideoCapture:
    capture = cv2.VideoCapture(str(video))
    if not capture.isOpened():
        raise FlightFormatError("video cannot be opened (and frames.csv names no image files)", file=str(video))
    return capture


def _container_frame_count(video: Path) -> int:
    capture = _open_capture(video)
    try:
        return int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        capture.release()


def _decoded_frame_count(video: Path) -> int:
    capture = _open_capture(video)
    try:
        count = 0
        while capture.grab():
            count += 1
        return count
    finally:
        capture.release()


class GrayMode(str, Enum):
    """What a capture opened by :func:`open_gray_video` delivers."""

    LUMA = "luma"  # the video-range luma plane (uint8, rows x cols): grey through vision.frames.LUMA_TO_GRAY
    BGR = "bgr"  # BGR frames (or grey ones), made grey by cv2.cvtColor


def open_gray_video(path: Path) -> tuple[cv2.VideoCapture, GrayMode]:
    """Open a video for grey frames, as cheaply as this OpenCV build allows.

    Decoding straight to the luma plane (FFmpeg with ``CAP_PROP_CONVERT_RGB`` off) skips the
    YUV->BGR conversion and the BGR->grey one, about half of the decode time of a 2704 x 1520
    frame. OpenCV documents that mode as format-dependent, so it is used only when the first frame,
    mapped from video range to full range, agrees with the BGR decode made grey (mean difference
    below 1.5 grey levels); otherwise the video is decoded to BGR and converted."""
    video = str(path)
    reference = _open_capture(path)
    ok, first = reference.read()
    reference.release()
    if ok:
        # OpenCV warns that the raw mode is untested for planar formats: that is what the check
        # below is for, so the warning is silenced while probing (the reader silences its own).
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
        try:
            raw = cv2.VideoCapture(video, cv2.CAP_FFMPEG, [cv2.CAP_PROP_CONVERT_RGB, 0])
            good, luma = raw.read() if raw.isOpened() else (False, None)
            raw.release()
            expected = _bgr_to_gray(first)
            if good and luma is not None and luma.ndim == 2 and luma.shape == expected.shape and luma.dtype == np.uint8:
                if float(np.mean(np.abs(cv2.LUT(luma, LUMA_TO_GRAY).astype(np.int16) - expected))) < 1.5:
                    capture = cv2.VideoCapture(video, cv2.CAP_FFMPEG, [cv2.CAP_PROP_CONVERT_RGB, 0])
                    if capture.isOpened():
                        return capture, GrayMode.LUMA
        finally:
            cv2.utils.logging.setLogLevel(level)
    return _open_capture(path), GrayMode.BGR


def _bgr_to_gray(frame: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame


class _Buffers:
    """A ring of full-size frame buffers, ``size`` deep, handed out in turn: the reader decodes
    (and converts) into them instead of allocating two 4 MB arrays per frame. With ``size`` equal to
    the prefetch queue's depth + 2, a buffer comes round again only after its frame was queued,
    taken and followed by the next request of the consumer."""

    def __init__(self, size: int):
        self.size = size
        self.slots: list[dict[str, np.ndarray]] = [{} for _ in range(size)]
        self.turn = 0

    def next(self) -> dict[str, np.ndarray]:
        slot = self.slots[self.turn]
        self.turn = (self.turn + 1) % self.size
        return slot


def _slot_array(slot: dict[str, np.ndarray], name: str, shape: tuple[int, ...]) -> np.ndarray | None:
    array = slot.get(name)
    return array if array is not None and array.shape == shape else None


class _Decoded(NamedTuple):
    """A frame as read: row, image (grey, or luma in :attr:`GrayMode.LUMA`), wall and CPU seconds,
    and the buffer slot it was decoded into (None: a new array)."""

    row: int
    image: np.ndarray
    mode: GrayMode
    seconds: float
    cpu: float
    slot: dict | None


def _read_images(directory: Path, frames: FrameIndex, wanted: Sequence[int]) -> Iterator[_Decoded]:
    """The wanted rows' image files, grey."""
    for row in wanted:
        start, cpu = time.perf_counter(), time.thread_time()
        path = directory / IMAGES_DIR / frames.file[row]
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise FlightFormatError("image cannot be read", file=str(path))
        yield _Decoded(row, gray, GrayMode.BGR, time.perf_counter() - start, time.thread_time() - cpu, None)


def _read_video(video: Path, wanted: Sequence[int], buffers: _Buffers | None = None) -> Iterator[_Decoded]:
    """The wanted rows (ascending) of a video, skipping the others by grabbing them undecoded,
    decoded into the ``buffers`` given (else into new arrays). Raises when the video ends before
    the last wanted row (the inventory counted it, so only a video that changed or lied about its
    length gets here)."""
    capture, mode = open_gray_video(video)
    # OpenCV logs the raw-mode warning at the first decode of every capture, and counts it only
    # once actually printed: keep it quiet while this reader runs.
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(min(level, cv2.utils.logging.LOG_LEVEL_ERROR))
    shape: tuple[int, ...] | None = None
    try:
        position = 0
        for target in wanted:
            start, cpu = time.perf_counter(), time.thread_time()
            while position < target:
                if not capture.grab():
                    raise _ended(video, position, target)
                position += 1
            slot = buffers.next() if buffers is not None else None
            into = None if slot is None or shape is None else _slot_array(slot, "decoded", shape)
            ok, frame = capture.read(into) if into is not None else capture.read()
            position += 1
            if not ok:
                raise _ended(video, position - 1, target)
            if slot is not None:
                slot["decoded"] = frame  # (the same array when it was decoded into)
            shape = frame.shape
            image = frame if mode is GrayMode.LUMA else _bgr_to_gray(frame)
            yield _Decoded(target, image, mode, time.perf_counter() - start, time.thread_time() - cpu, slot)
    finally:
        capture.release()
        cv2.utils.logging.setLogLevel(level)


def _ended(video: Path, position: int, target: int) -> InconsistentFlightError:
    return InconsistentFlightError(f"{video} ended after {position} frames, before frames.csv row {target}", files=(str(video),))


def iterate_frames(directory: Path, downscale: float, rows: Sequence[int] | None = None, prefetch: int = _PREFETCH,
                   roi_conversion: bool = True) -> Iterator[DecodedFrame]:
    """The decoded frames of the frames.csv rows ``rows`` (default all), from ``images/`` or
    ``video.mp4``, decoded in a background thread. ``roi_conversion``: a luma-decoded video's
    frames come as :class:`vision.frames.LumaFrame` (grey where read) in reused buffers; False
    converts every frame whole into a new array (the reference the lazy path equals)."""
    directory = Path(directory)
    frames = read_frames(directory / FRAMES_CSV)
    wanted = list(range(len(frames))) if rows is None else sorted(int(r) for r in rows)
    buffers = _Buffers(prefetch + 2) if roi_conversion else None
    if frame_source(frames) is FrameSource.IMAGES:
        decoded = _read_images(directory, frames, wanted)
    else:
        decoded = _read_video(directory / VIDEO_FILE, wanted, buffers)

    def convert(item: _Decoded) -> tuple[np.ndarray | LumaFrame, np.ndarray]:
        if item.mode is GrayMode.LUMA and item.slot is not None:
            full = LumaFrame(item.image, out=_slot_array(item.slot, "gray", item.image.shape))
            item.slot["gray"] = full.out
            return full, luma_area_downscale(item.image, downscale)
        gray = cv2.LUT(item.image, LUMA_TO_GRAY) if item.mode is GrayMode.LUMA else item.image
        return gray, cv2.resize(gray, downscaled_size(gray.shape, downscale), interpolation=cv2.INTER_AREA)

    def frames_in_order() -> Iterator[DecodedFrame]:
        for item in decoded:
            start, cpu = time.perf_counter(), time.thread_time()
            full, small = convert(item)
            yield DecodedFrame(item.row, full, small, item.seconds, time.perf_counter() - start, item.cpu, time.thread_time() - cpu)

    return _prefetched(frames_in_order(), prefetch)


def _prefetched(items: Iterator, size: int) -> Iterator:
    """``items`` produced in a background thread, up to ``size`` ahead of the consumer; an exception
    of the producer is raised in the consumer."""
    slots: queue.Queue = queue.Queue(maxsize=size)
    stop = threading.Event()
    done = object()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                slots.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def producer() -> None:
        try:
            for item in items:
                if not put(item):
                    return
            put(done)
        except BaseException as error:  # handed to the consumer, which re-raises it
            put(error)

    thread = threading.Thread(target=producer, daemon=True)
    thread.start()
    try:
        while True:
            item = slots.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        thread.join(timeout=5)


__all__ = [
    "DecodedFrame",
    "FrameInventory",
    "FrameSource",
    "GrayMode",
    "frame_source",
    "iterate_frames",
    "open_gray_video",
    "take_inventory",
]
