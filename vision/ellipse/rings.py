"""Pairing the concentric outer and inner edges of ring markers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vision.ellipse.types import DetectedEllipse, Polarity


@dataclass(frozen=True)
class RingPair:
    """One marker: its outer edge (dark inside) and inner edge (bright inside), with the distance of
    their centres (px) and the inner/outer size ratio (mean of the two axis ratios)."""

    outer: DetectedEllipse
    inner: DetectedEllipse
    center_distance: float
    ratio: float


def pair_rings(
    ellipses: list[DetectedEllipse],
    ratio_range: tuple[float, float] = (0.15, 0.9),
    max_center_offset: float = 0.15,
    max_shape_mismatch: float = 0.25,
) -> list[RingPair]:
    """Pair each outer ring edge with the concentric inner edge of the same marker.

    A pair needs opposite polarities (outer: dark inside, inner: bright inside), centres closer than
    ``max_center_offset`` times the outer semi-minor axis (plus 1 px; perspective moves the two
    centres apart slightly), an inner/outer axis ratio in ``ratio_range`` for both axes, the two
    axis ratios agreeing within ``max_shape_mismatch`` in log (the same circle plane gives nearly
    the same eccentricity) and the inner ellipse inside the outer. Pairs are chosen greedily, the
    closest centres first, each ellipse used once.
    """
    outers = [e for e in ellipses if e.polarity is Polarity.DARK_INSIDE]
    inners = [e for e in ellipses if e.polarity is Polarity.BRIGHT_INSIDE]
    if not outers or not inners:
        return []
    # all outer x inner combinations at once (hundreds of edges in a whole image), the tests as
    # written per pair: the same options, in the same order
    o = np.array([[e.center[0], e.center[1], e.axes[0], e.axes[1]] for e in outers])[:, None, :]
    n = np.array([[e.center[0], e.center[1], e.axes[0], e.axes[1]] for e in inners])[None, :, :]
    distance = np.hypot(o[..., 0] - n[..., 0], o[..., 1] - n[..., 1])
    r_major, r_minor = n[..., 2] / o[..., 2], n[..., 3] / o[..., 3]
    ok = (
        (distance <= max_center_offset * o[..., 3] + 1.0)
        & (ratio_range[0] <= r_major) & (r_major <= ratio_range[1]) & (ratio_range[0] <= r_minor) & (r_minor <= ratio_range[1])
        & (np.abs(np.log(r_major / r_minor)) <= max_shape_mismatch)
        # inside: the inner centre and its extent fit in the outer ellipse
        & (distance + n[..., 2] <= o[..., 2] + 1.0)
    )
    options = [
        (float(distance[i, j]), int(i), int(j), 0.5 * (float(r_major[i, j]) + float(r_minor[i, j]))) for i, j in zip(*np.nonzero(ok))
    ]
    options.sort()
    used_outer, used_inner, pairs = set(), set(), []
    for distance, i, j, ratio in options:
        if i in used_outer or j in used_inner:
            continue
        used_outer.add(i)
        used_inner.add(j)
        pairs.append(RingPair(outers[i], inners[j], distance, ratio))
    return pairs
