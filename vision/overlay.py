"""A picture of what the vision stage saw: every n-th frame with its regions of interest
(proposals in orange, tracker regions in green, rejected ones in red), the fitted ring ellipses
(drawn through the camera's distortion onto the raw image), the marker ids and scores, written as a
decimated video and a contact sheet of evenly spaced frames. A tracker's region carries the
peak-to-sidelobe ratio (PSR) of its correlation response, written under its box: the number the
tracker's failure detection compares with its threshold.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from fgloc.base.errors import EstimationError, GeometryError
from fgloc.base.geometry.camera import Camera
from fgloc.base.geometry.conics import conic_to_ellipse
from vision.types import FrameResult, Source

OVERLAY_VIDEO = "vision_overlay.mp4"
CONTACT_SHEET = "vision_contact_sheet.jpg"  # JPEG: rendered and real frames are noise to PNG (6 MB for 12 tiles)
OVERLAY_WIDTH = 1280  # px of the overlay frames (the camera's 2704 halved, about)
SHEET_TILES = (4, 3)  # columns, rows
COLORS = {Source.DETECT: (0, 140, 255), Source.TRACK: (0, 200, 0)}  # BGR: proposal orange, tracker green
REJECTED = (0, 0, 230)
RING_COLORS = ((255, 0, 255), (255, 255, 0))  # outer magenta, inner cyan


@dataclass
class OverlayStats:
    """What the overlay wrote: frames, file sizes (bytes) and the wall time it added (s)."""

    frames: int = 0
    video_bytes: int = 0
    sheet_bytes: int = 0
    seconds: float = 0.0
    paths: tuple[Path, ...] = field(default_factory=tuple)


def ellipse_polyline(conic: np.ndarray, camera: Camera, points: int = 72) -> np.ndarray:
    """Raw (distorted) pixel points (points, 2) along an ellipse conic given in undistorted pixels."""
    e = conic_to_ellipse(conic)
    phi = np.linspace(0.0, 2.0 * np.pi, points, endpoint=False)
    c, s = np.cos(e.angle), np.sin(e.angle)
    u = e.center[0] + e.major * np.cos(phi) * c - e.minor * np.sin(phi) * s
    v = e.center[1] + e.major * np.cos(phi) * s + e.minor * np.sin(phi) * c
    return camera.distort_pixels(np.column_stack([u, v]))


def draw_overlay(image: np.ndarray, result: FrameResult, camera: Camera, t: float, frame: int, width: int = OVERLAY_WIDTH) -> np.ndarray:
    """A BGR picture of one frame at ``width`` px with its regions, ellipses, ids and scores."""
    scale = width / image.shape[1]
    canvas = cv2.resize(image, (width, int(round(image.shape[0] * scale))), interpolation=cv2.INTER_AREA)
    if canvas.ndim == 2:
        canvas = cv2.cvtColor(canvas, cv2.COLOR_GRAY2BGR)
    for region in result.regions:
        colour = COLORS.get(region.source, (200, 200, 200)) if region.verified else REJECTED
        (u, v), h = region.center, region.half_size
        cv2.rectangle(canvas, (int((u - h) * scale), int((v - h) * scale)), (int((u + h) * scale), int((v + h) * scale)), colour, 2 if region.verified else 1)
        if region.psr is not None:
            corner = (int((u - h) * scale), int((v + h) * scale) + 16)
            cv2.putText(canvas, f"PSR {region.psr:.1f}", corner, cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 2, cv2.LINE_AA)
            cv2.putText(canvas, f"PSR {region.psr:.1f}", corner, cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
    for marker, fix in sorted(result.fixes.items()):
        detection = fix.detection
        for conic, colour in zip((detection.outer, detection.inner), RING_COLORS):
            if conic is None:
                continue
            try:
                points = ellipse_polyline(conic, camera) * scale
            except GeometryError:
                continue
            cv2.polylines(canvas, [np.round(points).astype(np.int32)], True, colour, 2, cv2.LINE_AA)
        u, v = detection.raw_center
        label = f"m{marker} {fix.source.value} {detection.score:.2f}"
        cv2.putText(canvas, label, (int(u * scale) + 8, int(v * scale) - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 2, cv2.LINE_AA)
        cv2.putText(canvas, label, (int(u * scale) + 8, int(v * scale) - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5, COLORS.get(fix.source, (0, 0, 0)), 1, cv2.LINE_AA)
    stamp = f"frame {frame}  t {t:.3f} s  markers {len(result.fixes)}  regions {len(result.regions)}"
    cv2.putText(canvas, stamp, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
    cv2.putText(canvas, stamp, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    return canvas


class OverlayWriter:
    """Writes every ``every``-th frame's overlay into DIR/vision_overlay.mp4 and, at :meth:`close`,
    the contact sheet DIR/vision_contact_sheet.jpg; both appear only when complete (written under a
    temporary name, then renamed)."""

    def __init__(self, directory: Path, camera: Camera, fps: float, total_frames: int, every: int = 10):
        if every < 1:
            raise EstimationError(f"--overlay-every must be at least 1, got {every}")
        self.directory, self.camera, self.every = Path(directory), camera, every
        self.fps = max(fps / every, 1.0)
        self.video_path = self.directory / f".{OVERLAY_VIDEO}.partial.mp4"
        self.writer: cv2.VideoWriter | None = None
        self.count = 0
        self.seen = 0
        tiles = SHEET_TILES[0] * SHEET_TILES[1]
        expected = max(1, (total_frames + every - 1) // every)
        self.sheet_every = max(1, expected // tiles)
        self.tiles: list[np.ndarray] = []
        self.stats = OverlayStats()

    def add(self, image: np.ndarray, t: float, frame: int, result: FrameResult) -> None:
        """Consider one processed frame (every ``every``-th is drawn)."""
        start = time.perf_counter()
        self.seen += 1
        if (self.seen - 1) % self.every:
            return
        canvas = draw_overlay(image, result, self.camera, t, frame)
        if self.writer is None:
            self.writer = cv2.VideoWriter(str(self.video_path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (canvas.shape[1], canvas.shape[0]))
            if not self.writer.isOpened():
                raise EstimationError(f"cannot write the overlay video {self.video_path} (no mp4v encoder in this OpenCV)")
        self.writer.write(canvas)
        if self.count % self.sheet_every == 0 and len(self.tiles) < SHEET_TILES[0] * SHEET_TILES[1]:
            self.tiles.append(cv2.resize(canvas, (canvas.shape[1] // 2, canvas.shape[0] // 2), interpolation=cv2.INTER_AREA))
        self.count += 1
        self.stats.seconds += time.perf_counter() - start

    def close(self) -> OverlayStats:
        """Finish the video and write the contact sheet; returns what was written."""
        start = time.perf_counter()
        paths = []
        if self.writer is not None:
            self.writer.release()
            final = self.directory / OVERLAY_VIDEO
            os.replace(self.video_path, final)
            paths.append(final)
            self.stats.video_bytes = final.stat().st_size
        if self.tiles:
            from fgloc.base.atomic import atomic_write_bytes

            h, w = self.tiles[0].shape[:2]
            columns, rows = SHEET_TILES
            sheet = np.zeros((rows * h, columns * w, 3), np.uint8)
            for k, tile in enumerate(self.tiles):
                r, c = divmod(k, columns)
                sheet[r * h:(r + 1) * h, c * w:(c + 1) * w] = tile
            ok, jpeg = cv2.imencode(".jpg", sheet, [cv2.IMWRITE_JPEG_QUALITY, 90])
            if ok:
                atomic_write_bytes(self.directory / CONTACT_SHEET, jpeg.tobytes())
                paths.append(self.directory / CONTACT_SHEET)
                self.stats.sheet_bytes = len(jpeg)
        self.stats.frames = self.count
        self.stats.seconds += time.perf_counter() - start
        self.stats.paths = tuple(paths)
        return self.stats
