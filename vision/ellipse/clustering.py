"""Duplicate removal by mean-shift clustering (Cheng 1995), first in (centre, semi-axes), then in angle.

The ellipse parameter space is not a vector space because of the orientation, so (paper III-A-2)
candidates are clustered in 4D (u, v, log a, log b, each scaled by its bandwidth so one flat kernel
of radius 1 applies) and each 4D cluster is split in the 1D circular orientation space (period pi)
unless the ellipse is nearly a circle, where the angle means nothing. The representative of a cluster is its member with the widest angular coverage.
"""

from __future__ import annotations

import numpy as np

from vision.ellipse.grouping import Candidate
from vision.ellipse.kernels import mean_shift_labels
from vision.ellipse.types import DetectorConfig

_MAX_ITERATIONS = 30


def mean_shift(points: np.ndarray, bandwidth: float = 1.0) -> np.ndarray:
    """Flat-kernel mean shift: every point climbs to the mean of the original points within
    ``bandwidth`` until it stops moving; modes closer than half a bandwidth merge. Returns a label
    per point, 0, 1, ... in the order of each label's first point. (One compiled call,
    :func:`vision.ellipse.kernels.mean_shift_labels`; its oracle with numpy and a KD-tree is
    tests/oracles/ellipse.py.)"""
    points = np.ascontiguousarray(points, dtype=float)
    if len(points) == 0:
        return np.zeros(0, int)
    return mean_shift_labels(points, float(bandwidth), _MAX_ITERATIONS)


def _circular_mean_shift(angles: np.ndarray, bandwidth: float) -> np.ndarray:
    """Mean shift on angles of period pi, embedded on the unit circle as (cos 2a, sin 2a)."""
    chord = 2.0 * np.sin(min(bandwidth, np.pi / 2))  # chord length of an angular distance 2*bandwidth/2
    return mean_shift(np.column_stack([np.cos(2 * angles), np.sin(2 * angles)]), chord)


def cluster_candidates(candidates: list[Candidate], config: DetectorConfig) -> list[Candidate]:
    """One representative per cluster of near-identical candidates (same polarity)."""
    if len(candidates) <= 1:
        return list(candidates)
    result: list[Candidate] = []
    polarities = [c.polarity.value for c in candidates]
    for polarity in sorted(set(polarities)):  # (np.unique's order, without its cost)
        members = [c for c, p in zip(candidates, polarities) if p == polarity]
        features = np.array(
            [
                [
                    c.ellipse.center[0] / config.cluster_bandwidth_px,
                    c.ellipse.center[1] / config.cluster_bandwidth_px,
                    np.log(c.ellipse.major) / config.cluster_bandwidth_rel,
                    np.log(c.ellipse.minor) / config.cluster_bandwidth_rel,
                ]
                for c in members
            ]
        )
        labels = mean_shift(features, 1.0)
        by_label = np.argsort(labels, kind="stable")  # each label's members in index order
        bounds = np.searchsorted(labels[by_label], np.arange(int(labels.max()) + 2)).tolist()
        for label in range(int(labels.max()) + 1):  # mean_shift labels 0, 1, ... in order
            group = [members[i] for i in by_label[bounds[label] : bounds[label + 1]].tolist()]
            if len(group) == 1:
                result.append(group[0])
                continue
            roundish = np.array([c.ellipse.minor / c.ellipse.major > 0.92 for c in group])
            if len(group) > 1 and not np.all(roundish):
                angle_labels = _circular_mean_shift(np.array([c.ellipse.angle for c in group]), config.cluster_bandwidth_angle)
                subgroups = [[group[i] for i in np.flatnonzero(angle_labels == a)] for a in range(int(angle_labels.max()) + 1)]
            else:
                subgroups = [group]
            for sub in subgroups:
                result.append(max(sub, key=lambda c: (c.coverage, -c.rms)))
    return result
