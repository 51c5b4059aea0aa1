"""Real photographs with published ground-truth ellipses (ELSDc's calibration-pattern set layout).

A data directory holds ``images/<name>.png`` and ``ground_truth/<name>.txt``, one ellipse per line as
``xc,yc,a,b,theta``: centre with the origin at the *corner* of the top-left pixel (0.5 px from
OpenCV's pixel-centre convention the detector uses), semi-axes a, b (px) and theta of axis a (rad).
The directory is given by the caller (``--data DIR``); nothing of it lives in the repository.

Rings: a black annulus appears in the ground truth as two concentric ellipses (outer and inner
edge). :func:`truth_rings` recovers them from the truth alone, so the share of rings a detector
finds as outer/inner pairs can be scored.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from fgloc.base.errors import FlightFormatError
from fgloc.base.geometry.conics import EllipseParameters, conic_to_ellipse, ellipse_to_conic

PIXEL_CORNER_TO_CENTRE = -0.5  # the truth's origin is a pixel corner; OpenCV's a pixel centre
_FIELDS = ("xc", "yc", "a", "b", "theta")


@dataclass(frozen=True)
class TruthImage:
    """One photograph: its name (file stem), gray image and truth conics (pixel-centre coordinates)."""

    name: str
    image: np.ndarray
    truth: list[np.ndarray]


def read_truth(path: Path) -> list[np.ndarray]:
    """Truth conics of one ground-truth file, shifted to OpenCV's pixel-centre convention. A line that
    is not five finite numbers with positive semi-axes raises :class:`FlightFormatError` naming the
    file, row and field."""
    conics = []
    for row, line in enumerate(Path(path).read_text().splitlines(), start=1):
        if not line.strip():
            continue
        parts = [p.strip() for p in line.split(",")]
        if len(parts) != len(_FIELDS):
            raise FlightFormatError(f"expected {len(_FIELDS)} comma-separated values {','.join(_FIELDS)}, got {len(parts)}", file=str(path), row=row)
        values = []
        for name, text in zip(_FIELDS, parts):
            try:
                value = float(text)
            except ValueError:
                raise FlightFormatError(f"not a number: {text!r}", file=str(path), row=row, column=name) from None
            if not np.isfinite(value) or (name in ("a", "b") and value <= 0):
                raise FlightFormatError(f"invalid value {text!r}", file=str(path), row=row, column=name)
            values.append(value)
        xc, yc, a, b, theta = values
        centre = (xc + PIXEL_CORNER_TO_CENTRE, yc + PIXEL_CORNER_TO_CENTRE)
        conics.append(ellipse_to_conic(EllipseParameters(centre, a, b, theta)))
    return conics


def load_truth_images(directory: Path | str, prefix: str = "") -> list[TruthImage]:
    """All photographs of ``directory`` (``images/*.png`` with ``ground_truth/<stem>.txt``) whose name
    starts with ``prefix``, sorted by name."""
    directory = Path(directory)
    images = sorted((directory / "images").glob(f"{prefix}*.png"))
    if not images:
        raise FlightFormatError("no images/*.png here (expected images/ and ground_truth/)", file=str(directory))
    out = []
    for path in images:
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise FlightFormatError("cannot read the image", file=str(path))
        truth_file = directory / "ground_truth" / f"{path.stem}.txt"
        if not truth_file.is_file():
            raise FlightFormatError("no ground-truth file for this image", file=str(truth_file))
        out.append(TruthImage(path.stem, gray, read_truth(truth_file)))
    return out


def truth_rings(truth: list[np.ndarray], max_offset: float = 0.15, ratio_range: tuple[float, float] = (0.2, 0.9)) -> list[tuple[int, int]]:
    """(outer, inner) index pairs of concentric truth ellipses: the inner one smaller by a ratio in
    ``ratio_range`` on both axes, centres closer than ``max_offset`` times the outer semi-minor axis
    (the two edges of one annulus); each ellipse in at most one pair, closest centres first."""
    params = [conic_to_ellipse(c) for c in truth]
    options = []
    for i, outer in enumerate(params):
        for j, inner in enumerate(params):
            if i == j:
                continue
            ra, rb = inner.major / outer.major, inner.minor / outer.minor
            if not (ratio_range[0] <= ra <= ratio_range[1] and ratio_range[0] <= rb <= ratio_range[1]):
                continue
            distance = float(np.hypot(outer.center[0] - inner.center[0], outer.center[1] - inner.center[1]))
            if distance <= max_offset * outer.minor:
                options.append((distance, i, j))
    used: set[int] = set()
    pairs = []
    for _, i, j in sorted(options):
        if i in used or j in used:
            continue
        used.update((i, j))
        pairs.append((i, j))
    return pairs
