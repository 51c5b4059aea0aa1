"""``fgloc detect-ellipses``: the ellipse detector over a set of images, into one output folder.

Inputs are image files, folders (their image files) or glob patterns, resolved to a sorted list
of distinct files before any work. The output folder gets ``detections.csv`` (one row per ellipse
of every image, :data:`COLUMNS`) and an overlay per image (``<stem>.ellipses.png``: dark-inside
edges red, bright-inside green, ring pairs numbered), written aside and swapped in whole
(:func:`fgloc.base.atomic.atomic_directory`), never over an input.
"""

from __future__ import annotations

import glob
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import cv2
import numpy as np
import pandas as pd

from fgloc.app.outputs import check_output
from fgloc.base.atomic import OutputKind, atomic_directory
from fgloc.base.errors import FlightFormatError

COLUMNS = ("image", "xc", "yc", "a", "b", "theta", "score", "polarity", "pair")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".pbm", ".webp")
CSV_NAME = "detections.csv"
_GLOB_CHARACTERS = set("*?[")


@dataclass(frozen=True)
class ImageDetections:
    """One image's outcome: its file, the number of ellipses and of ring pairs."""

    path: Path
    ellipses: int
    pairs: int


def resolve_images(sources: Iterable[str | Path]) -> list[Path]:
    """The image files named by ``sources`` (files, folders of images, glob patterns), sorted, each
    once. A source that names nothing, or a set without images, raises :class:`FlightFormatError`;
    two files of the same name from different folders too (the CSV names images by file name)."""
    found: set[Path] = set()
    for source in sources:
        text = str(source)
        if _GLOB_CHARACTERS & set(text):
            matches = [Path(m) for m in glob.glob(text, recursive=True)]
            files = [m for m in matches if m.is_file() and m.suffix.lower() in IMAGE_SUFFIXES]
            if not files:
                raise FlightFormatError(f"the pattern matches no image file ({', '.join(IMAGE_SUFFIXES)})", file=text)
        else:
            path = Path(text)
            if path.is_dir():
                files = [p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
                if not files:
                    raise FlightFormatError(f"the folder holds no image file ({', '.join(IMAGE_SUFFIXES)})", file=text)
            elif path.is_file():
                files = [path]
            else:
                raise FlightFormatError("no such file or folder", file=text)
        found.update(p.resolve() for p in files)
    if not found:
        raise FlightFormatError("no image given")
    images = sorted(found)
    names: dict[str, Path] = {}
    for path in images:
        if path.name in names:
            raise FlightFormatError(f"two images are named {path.name!r} ({names[path.name]} and {path}): the CSV names images by file name", file=str(path))
        names[path.name] = path
    return images


def read_image(path: Path) -> np.ndarray:
    """The image as OpenCV reads it (any depth, gray or colour); :class:`FlightFormatError` naming the
    file when it cannot be decoded."""
    try:
        data = np.fromfile(str(path), dtype=np.uint8)
    except OSError as error:
        raise FlightFormatError(f"cannot read the file ({error.strerror or error})", file=str(path)) from error
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None or image.size == 0:
        raise FlightFormatError("not a readable image", file=str(path))
    if image.ndim == 2 and min(image.shape) < 8 or image.ndim == 3 and min(image.shape[:2]) < 8:
        raise FlightFormatError(f"image of {image.shape[1]}x{image.shape[0]} px is too small (at least 8x8)", file=str(path))
    return image


def detection_rows(name: str, ellipses: list, pairs: list) -> list[dict]:
    """CSV rows of one image: every ellipse with its pair id (the index of its ring pair in
    ``pairs``, None when unpaired)."""
    pair_of = {id(e): k for k, pair in enumerate(pairs) for e in (pair.outer, pair.inner)}
    rows = []
    for e in ellipses:
        rows.append({
            "image": name, "xc": e.center[0], "yc": e.center[1], "a": e.axes[0], "b": e.axes[1], "theta": e.angle,
            "score": e.score, "polarity": e.polarity.value, "pair": pair_of.get(id(e)),
        })
    return rows


def draw_overlay(image: np.ndarray, ellipses: list, pairs: list) -> np.ndarray:
    """An 8-bit BGR copy of ``image`` with the ellipses drawn (dark-inside red, bright-inside green)
    and each ring pair's id at its outer edge."""
    from vision.ellipse import Polarity

    from vision.ellipse.sampling import to_gray_u8

    canvas = image if image.ndim == 3 and image.dtype == np.uint8 else None
    if canvas is None:
        canvas = cv2.cvtColor(to_gray_u8(image), cv2.COLOR_GRAY2BGR)
    canvas = np.ascontiguousarray(canvas[:, :, :3]).copy()
    for e in ellipses:
        colour = (0, 0, 255) if e.polarity is Polarity.DARK_INSIDE else (0, 200, 0)
        box = ((e.center[0], e.center[1]), (2 * e.axes[0], 2 * e.axes[1]), float(np.degrees(e.angle)))
        cv2.ellipse(canvas, box, colour, 1, cv2.LINE_AA)
    for k, pair in enumerate(pairs):
        u, v = pair.outer.center
        cv2.putText(canvas, str(k), (int(round(u + pair.outer.axes[0])), int(round(v))), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 128, 0), 1, cv2.LINE_AA)
    return canvas


def detect_images(
    sources: Iterable[str | Path], out: Path, preset: str = "general", force: bool = False,
    progress: Callable[[ImageDetections], None] | None = None,
) -> list[ImageDetections]:
    """Detect ellipses in every image of ``sources`` with the ``preset`` settings and write ``out``
    (see the module docstring). Inputs are resolved and ``out`` checked before any detection."""
    from vision.ellipse import DetectorConfig, detect_ellipses, pair_rings

    config = DetectorConfig.preset(preset)
    images = resolve_images(sources)
    out = check_output(out, OutputKind.DETECTIONS, images, force)
    rows: list[dict] = []
    done: list[ImageDetections] = []
    with atomic_directory(out, OutputKind.DETECTIONS, force=force) as temporary:
        for path in images:
            image = read_image(path)
            ellipses = detect_ellipses(image, config=config)
            pairs = pair_rings(ellipses)
            rows += detection_rows(path.name, ellipses, pairs)
            ok, png = cv2.imencode(".png", draw_overlay(image, ellipses, pairs))
            if not ok:
                raise FlightFormatError("cannot encode the overlay", file=str(path))
            (temporary / f"{path.name}.overlay.png").write_bytes(png.tobytes())
            done.append(ImageDetections(path, len(ellipses), len(pairs)))
            if progress is not None:
                progress(done[-1])
        frame = pd.DataFrame(rows, columns=list(COLUMNS))
        frame["pair"] = frame["pair"].astype("Int64")  # empty when unpaired
        frame.to_csv(temporary / CSV_NAME, index=False, float_format="%.6f")
    return done
