"""Duplicate removal by mean-shift clustering (Cheng 1995), first in (centre, semi-axes), then in angle.

The ellipse parameter space is not a vector space because of the orientation, so (paper III-A-2)
candidates are clustered in 4D (u, v, log a, log b, each scaled by its bandwidth so one flat kernel
of radius 1 applies) and each 4D cluster is split in the 1D circular orientation space (period pi)
unless the ellipse is nearly a circle, where the angle means nothing. Neighbour queries use scipy's
cKDTree. The representative of a cluster is its member with the widest angular coverage.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from vision.ellipse.grouping import Candidate
from vision.ellipse.types import DetectorConfig

_MAX_ITERATIONS = 30
_DENSE_UP_TO = 64  # points for which mean_shift compares all distances instead of querying a KD-tree


def mean_shift(points: np.ndarray, bandwidth: float = 1.0) -> np.ndarray:
    """Flat-kernel mean shift: every point climbs to the mean of the original points within
    ``bandwidth`` until it stops moving; modes closer than half a bandwidth merge. Returns a label
    per point."""
    points = np.asarray(points, dtype=float)
    if len(points) == 0:
        return np.zeros(0, int)
    tree = cKDTree(points) if len(points) > _DENSE_UP_TO else None
    modes = points.copy()
    # A point with no other point within the bandwidth is its own mode from the start (the mean of
    # itself): only the others climb (in a whole image most candidates are alone), the same modes.
    if tree is None:
        moving = np.arange(len(points))
    else:
        moving = np.flatnonzero(tree.query_ball_point(points, bandwidth, return_length=True) > 1)
    for _ in range(_MAX_ITERATIONS):
        if len(moving) == 0:
            break
        if tree is None:  # a handful of candidates: all distances at once beat the tree's queries (same sets, sorted)
            difference = modes[:, None, :] - points[None, :, :]
            within = np.sum(difference * difference, axis=2) <= bandwidth * bandwidth
            neighbours = [np.flatnonzero(row).tolist() for row in within]
        else:
            neighbours = tree.query_ball_point(modes[moving], bandwidth)
        shifted = np.array([points[idx].mean(axis=0) if idx else m for idx, m in zip(neighbours, modes[moving])])
        moved = np.max(np.linalg.norm(shifted - modes[moving], axis=1))
        modes[moving] = shifted
        if moved < 1e-3 * bandwidth:
            break
    labels = -np.ones(len(points), int)
    # modes closer than half a bandwidth: the pairs from a tree (a margin over its rounding), the
    # distance itself as before
    close_to = [[] for _ in range(len(points))]
    if len(points) > _DENSE_UP_TO:
        for i, j in cKDTree(modes).query_pairs(0.5 * bandwidth * (1.0 + 1e-9) + 1e-12, output_type="ndarray").tolist():
            close_to[i].append(j)
            close_to[j].append(i)
    next_label = 0
    for i in range(len(points)):
        if labels[i] >= 0:
            continue
        if len(points) > _DENSE_UP_TO:
            others = np.array(sorted(close_to[i]), dtype=int)
            members = others[np.linalg.norm(modes[others] - modes[i], axis=1) < 0.5 * bandwidth] if len(others) else others
            members = np.concatenate([[i], members[labels[members] < 0]]).astype(int)
            labels[members] = next_label
        else:
            close = np.linalg.norm(modes - modes[i], axis=1) < 0.5 * bandwidth
            labels[close & (labels < 0)] = next_label
        next_label += 1
    return labels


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
