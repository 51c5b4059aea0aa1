"""Ring-guided search for a marker's missing edge.

Arcs of a ring's smaller or fainter edge (a tilted inner circle a few pixels across, an edge cut by
the rope into short pieces) may never form a group, while its partner is found. The partner lies
inside (or around) the found edge, nearly concentric and with nearly the same shape. For each
found edge without a partner, scaled copies of it are scored by the mean gradient of the opposite
polarity along their normals; the best scale seeds the usual subpixel refinement and validation.
"""

from __future__ import annotations

import numpy as np

from fgloc.base.errors import GeometryError
from fgloc.base.geometry.conics import EllipseParameters, conic_to_ellipse, ellipse_to_conic, normalize_conic, sample_ellipse
from vision.ellipse.refine import RefinedEllipse, refine_ellipses
from vision.ellipse.sampling import ImageData, bilinear_many
from vision.ellipse.types import DetectorConfig, Polarity
from vision.ellipse.validation import validate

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
        distance = np.hypot(small.center[0] - big.center[0], small.center[1] - big.center[1])
        if distance <= 0.15 * big.minor + 1.0 and 0.15 <= small.major / big.major <= 0.9:
            return True
    return False


def scale_response(data: ImageData, ellipse: EllipseParameters, scales: np.ndarray, polarity: Polarity) -> np.ndarray:
    """Mean gradient (gray levels / px) of ``polarity`` along the normals of the ellipse scaled about
    its centre by each of ``scales`` (0 where a scaled ellipse leaves the image)."""
    return scale_responses(data, [(ellipse, scales, polarity)])[0]


def scale_responses(data: ImageData, requests: list[tuple[EllipseParameters, np.ndarray, Polarity]]) -> list[np.ndarray]:
    """:func:`scale_response` of several (ellipse, scales, polarity), the image sampled once for all
    (each the same values as alone)."""
    theta = np.linspace(0.0, 2 * np.pi, _POINTS, endpoint=False)
    geometry = []
    for ellipse, scales, polarity in requests:
        unit = sample_ellipse(EllipseParameters((0.0, 0.0), ellipse.major, ellipse.minor, ellipse.angle), theta)
        # normal of the scaled ellipse at the same parametric angle: the gradient of the unit quadratic
        C = ellipse_to_conic(EllipseParameters((0.0, 0.0), ellipse.major, ellipse.minor, ellipse.angle))
        normal = unit @ normalize_conic(C)[:2, :2].T
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        points = np.array(ellipse.center)[None, None, :] + scales[:, None, None] * unit[None, :, :]
        geometry.append((normal, points, 1.0 if polarity is Polarity.DARK_INSIDE else -1.0))
    if not geometry:
        return []
    gx_all, gy_all = bilinear_many(
        (data.gx, data.gy), np.concatenate([p[..., 0].ravel() for _, p, _ in geometry]), np.concatenate([p[..., 1].ravel() for _, p, _ in geometry])
    )
    h, w = data.shape
    out, at = [], 0
    for normal, points, sign in geometry:
        size = points.shape[0] * points.shape[1]
        gx = gx_all[at : at + size].reshape(points.shape[:2])
        gy = gy_all[at : at + size].reshape(points.shape[:2])
        at += size
        along = sign * (gx * normal[None, :, 0] + gy * normal[None, :, 1])
        inside = (points[..., 0] >= 0) & (points[..., 0] <= w - 1) & (points[..., 1] >= 0) & (points[..., 1] <= h - 1)
        out.append(np.where(inside.mean(axis=1) > 0.5, np.mean(np.maximum(along, 0.0) * inside, axis=1), 0.0))
    return out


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
    for (k, target, tests), refined in zip(searched, refine_ellipses(data, seeds, config, contrast_threshold)):
        if refined is None:
            continue
        # The search tried one family of ellipses (the scales), not every ellipse of the patch.
        verdict = validate(refined, data.shape, config, data.noise, log10_tests=float(np.log10(tests)))
        if verdict.accepted:
            results[k] = (verdict.support, refined, target)
    return results
