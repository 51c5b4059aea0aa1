"""Ellipse-detection metrics as the ellipse-detection literature scores them.

A detection matches a truth ellipse when the area overlap of their regions (intersection over union,
rasterized finely over the union's bounding box) is at least 0.8 (Fornaciari et al. 2014, Lu et al.
2019). Matching is one-to-one, greedy by overlap. Precision, recall and F-measure are summed over a
data set; matched pairs also give centre and semi-axis errors (px). Truth ellipses can be marked
"don't care" (mostly hidden or too small to be a target): they are not counted as misses, and a
detection matching one is not counted as a false positive.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fgloc.base.geometry.conics import conic_to_ellipse, normalize_conic

OVERLAP_THRESHOLD = 0.8
_GRID = 160


def _inside(C: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    C = normalize_conic(C)
    value = C[0, 0] * u * u + 2 * C[0, 1] * u * v + C[1, 1] * v * v + 2 * C[0, 2] * u + 2 * C[1, 2] * v + C[2, 2]
    return value < 0.0


def _bounding_box(C: np.ndarray) -> tuple[float, float, float, float]:
    e = conic_to_ellipse(C)
    ca, sa = np.cos(e.angle), np.sin(e.angle)
    hu = np.hypot(e.major * ca, e.minor * sa)
    hv = np.hypot(e.major * sa, e.minor * ca)
    return e.center[0] - hu, e.center[0] + hu, e.center[1] - hv, e.center[1] + hv


def ellipse_overlap(C1: np.ndarray, C2: np.ndarray, grid: int = _GRID) -> float:
    """Intersection over union of the regions of two ellipse conics (rasterized on a ``grid`` x
    ``grid`` lattice over the union of their bounding boxes; 0 when they do not overlap)."""
    b1, b2 = _bounding_box(C1), _bounding_box(C2)
    if b1[1] < b2[0] or b2[1] < b1[0] or b1[3] < b2[2] or b2[3] < b1[2]:
        return 0.0
    u0, u1 = min(b1[0], b2[0]), max(b1[1], b2[1])
    v0, v1 = min(b1[2], b2[2]), max(b1[3], b2[3])
    u = u0 + (np.arange(grid) + 0.5) * (u1 - u0) / grid
    v = v0 + (np.arange(grid) + 0.5) * (v1 - v0) / grid
    uu, vv = np.meshgrid(u, v)
    a, b = _inside(C1, uu, vv), _inside(C2, uu, vv)
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 0.0


@dataclass(frozen=True)
class MatchedPair:
    """A detection matched to a truth ellipse: overlap, centre error and semi-axis errors (px)."""

    overlap: float
    center_error: float
    major_error: float
    minor_error: float


@dataclass
class DetectionScore:
    """Accumulated counts and matched-pair errors over a data set, plus time per image (s)."""

    true_positives: int = 0
    false_positives: int = 0
    false_negatives: int = 0
    pairs: list[MatchedPair] = field(default_factory=list)
    times: list[float] = field(default_factory=list)

    @property
    def precision(self) -> float:
        n = self.true_positives + self.false_positives
        return self.true_positives / n if n else 1.0

    @property
    def recall(self) -> float:
        n = self.true_positives + self.false_negatives
        return self.true_positives / n if n else 1.0

    @property
    def f_measure(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r > 0 else 0.0

    def summary(self) -> dict:
        """Plain-number summary (JSON-ready)."""
        centre = np.array([p.center_error for p in self.pairs]) if self.pairs else np.array([np.nan])
        axes = np.array([[p.major_error, p.minor_error] for p in self.pairs]) if self.pairs else np.full((1, 2), np.nan)
        times = np.array(self.times) if self.times else np.array([np.nan])
        return {
            "precision": self.precision,
            "recall": self.recall,
            "f_measure": self.f_measure,
            "tp": self.true_positives,
            "fp": self.false_positives,
            "fn": self.false_negatives,
            "center_error_median": float(np.median(centre)),
            "center_error_mean": float(np.mean(centre)),
            "center_error_p90": float(np.percentile(centre, 90)),
            "axis_error_median": float(np.median(np.abs(axes))),
            "time_median_ms": float(np.median(times) * 1e3),
            "time_mean_ms": float(np.mean(times) * 1e3),
        }


def score_image(
    score: DetectionScore,
    detections: list[np.ndarray],
    truths: list[np.ndarray],
    care: list[bool] | None = None,
    seconds: float | None = None,
    threshold: float = OVERLAP_THRESHOLD,
) -> None:
    """Match one image's detected conics to its truth conics and add the outcome to ``score``."""
    care = [True] * len(truths) if care is None else list(care)
    if seconds is not None:
        score.times.append(float(seconds))
    # (only pairs whose bounding boxes meet are rasterized: the rest overlap 0, as ellipse_overlap says)
    boxes_d = np.array([_bounding_box(d) for d in detections]).reshape(-1, 4)
    boxes_t = np.array([_bounding_box(t) for t in truths]).reshape(-1, 4)
    meet = ~((boxes_d[:, None, 1] < boxes_t[None, :, 0]) | (boxes_t[None, :, 1] < boxes_d[:, None, 0])
             | (boxes_d[:, None, 3] < boxes_t[None, :, 2]) | (boxes_t[None, :, 3] < boxes_d[:, None, 2]))
    overlaps = np.zeros((len(detections), len(truths)))
    for i, j in zip(*np.nonzero(meet)):
        overlaps[i, j] = ellipse_overlap(detections[i], truths[j])
    used_d, used_t = set(), set()
    for flat in np.argsort(-overlaps, axis=None):
        i, j = np.unravel_index(flat, overlaps.shape)
        if overlaps[i, j] < threshold:
            break
        if i in used_d or j in used_t:
            continue
        used_d.add(i)
        used_t.add(j)
        if care[j]:
            score.true_positives += 1
            d, t = conic_to_ellipse(detections[i]), conic_to_ellipse(truths[j])
            score.pairs.append(
                MatchedPair(
                    float(overlaps[i, j]),
                    float(np.hypot(d.center[0] - t.center[0], d.center[1] - t.center[1])),
                    float(d.major - t.major),
                    float(d.minor - t.minor),
                )
            )
    score.false_positives += len(detections) - len(used_d)
    score.false_negatives += sum(1 for j in range(len(truths)) if care[j] and j not in used_t)
