"""Ring-guided search for a marker's missing edge.

Arcs of a ring's smaller or fainter edge (a tilted inner circle a few pixels across, an edge cut by
the rope into short pieces) may never form a group, while its partner is found. The partner lies
inside (or around) the found edge, nearly concentric and with nearly the same shape. For each
found edge without a partner, scaled copies of it are scored by the mean gradient of the opposite
polarity along their normals; the best scale seeds the usual subpixel refinement and validation.
"""

from __future__ import annotations

import math

import numpy as np

from fgloc.base.errors import GeometryError
from fgloc.base.geometry.conics import EllipseParameters, conic_to_ellipse, ellipse_to_conic
from vision.ellipse.kernels import scaled_ellipse_responses
from vision.ellipse.refine import RefinedEllipse, refine_ellipses
from vision.ellipse.sampling import ImageData
from vision.ellipse.types import DetectorConfig, Polarity
from vision.ellipse.validation import validate_all

_INNER_SCALES = np.linspace(0.2, 0.85, 40)  # inner/outer radius ratios searched
_OUTER_SCALES = 1.0 / _INNER_SCALES[::-1]
_POINTS = 64


def _opposite(polarity: Polarity) -> Polarity:
    return Polarity.BRIGHT_INSIDE if polarity is Polarity.DARK_INSIDE else Polarity.DARK_INSIDE


def has_partner(ellipse: EllipseParameters, polarity: Polarity, others: list[tuple[EllipseParameters, Polarity]]) -> bool:
    """True when a concentric edge of the opposite polarity is among ``others``."""
    for other, other_polarity in others:
        if other_polarity is polarity:
            continue
        small, big = (other, ellipse) if other.major < ellipse.major else (ellipse, other)
        distance = math.hypot(small.center[0] - big.center[0], small.center[1] - big.center[1])  # (math: Python floats)
        if distance <= 0.15 * big.minor + 1.0 and 0.15 <= small.major / big.major <= 0.9:
            return True
    return False


def scale_response(data: ImageData, ellipse: EllipseParameters, scales: np.ndarray, polarity: Polarity) -> np.ndarray:
    """Mean gradient (gray levels / px) of ``polarity`` along the normals of the ellipse scaled about
    its centre by each of ``scales`` (0 where a scaled ellipse leaves the image)."""
    return scale_responses(data, [(ellipse, scales, polarity)])[0]


def scale_responses(data: ImageData, requests: list[tuple[EllipseParameters, np.ndarray, Polarity]]) -> list[np.ndarray]:
    """:func:`scale_response` of several (ellipse, scales, polarity): one compiled call for all
    (its oracle, one request at a time in numpy, is tests/oracles/ellipse.py)."""
    if not requests:
        return []
    params = np.array([[e.center[0], e.center[1], e.major, e.minor, e.angle] for e, _, _ in requests], dtype=float)
    offsets = np.concatenate([[0], np.cumsum([len(s) for _, s, _ in requests])]).astype(np.int64)
    signs = np.array([1.0 if p is Polarity.DARK_INSIDE else -1.0 for _, _, p in requests])
    out = scaled_ellipse_responses(data.gx, data.gy, params, np.concatenate([np.asarray(s, dtype=float) for _, s, _ in requests]), offsets, signs, _POINTS)
    return [out[offsets[k] : offsets[k + 1]] for k in range(len(requests))]


def search_partner(
    data: ImageData, found: RefinedEllipse, polarity: Polarity, config: DetectorConfig, contrast_threshold: float
) -> tuple[float, RefinedEllipse, Polarity] | None:
    """Look for the other edge of the ring whose one edge ``found`` is; (score, refined, polarity)
    when it is there and validates, else None."""
    return search_partners(data, [(found, polarity)], config, contrast_threshold)[0]


def search_partners(
    data: ImageData, founds: list[tuple[RefinedEllipse, Polarity]], config: DetectorConfig, contrast_threshold: float
) -> list[tuple[float, RefinedEllipse, Polarity] | None]:
    """:func:`search_partner` of several found edges, their seeds refined together (each exactly as
    alone)."""
    results: list[tuple[float, RefinedEllipse, Polarity] | None] = [None] * len(founds)
    seeds, searched = [], []
    requests = []
    for k, (found, polarity) in enumerate(founds):
        ellipse = found.ellipse
        scales = _INNER_SCALES if polarity is Polarity.DARK_INSIDE else _OUTER_SCALES
        scales = scales[(scales * ellipse.minor >= config.min_semi_minor) & (scales * ellipse.major <= 1.5 * np.hypot(*data.shape))]
        if len(scales) > 0:
            requests.append((k, (ellipse, scales, _opposite(polarity))))
    responses = scale_responses(data, [r for _, r in requests])
    for (k, (ellipse, scales, target)), response in zip(requests, responses):
        best = int(np.argmax(response))
        if response[best] < 0.15 * contrast_threshold:
            continue
        s = float(scales[best])
        seed = EllipseParameters(ellipse.center, s * ellipse.major, s * ellipse.minor, ellipse.angle)
        # (the parameters of the seed conic as refine_ellipse would convert them)
        conic = ellipse_to_conic(seed)
        try:
            parameters = conic_to_ellipse(conic)
        except GeometryError:
            continue
        seeds.append((conic, parameters, target))
        searched.append((k, target, len(scales)))
    refined = refine_ellipses(data, seeds, config, contrast_threshold)
    kept = [(k, target, tests, r) for (k, target, tests), r in zip(searched, refined) if r is not None]
    # The search tried one family of ellipses (the scales), not every ellipse of the patch.
    verdicts = validate_all([r for *_, r in kept], data.shape, config, data.noise, log10_tests=[float(np.log10(tests)) for _, _, tests, _ in kept])
    for (k, target, _, r), verdict in zip(kept, verdicts):
        if verdict.accepted:
            results[k] = (verdict.support, r, target)
    return results
