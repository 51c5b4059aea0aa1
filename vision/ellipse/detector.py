"""The arc-based ellipse detector (paper III-A-2): stages chained, with subpixel refinement and output.

image -> (roi crop) -> LSD segments + PCA straightness -> arcs (linking) -> span ranking ->
grouping / fitting / on-the-fly pruning -> mean-shift clustering -> fast validation -> subpixel
refinement (all candidates together) -> validation -> ring-guided search for a missing partner edge
-> duplicate suppression and ring filter -> conics in full-image (undistorted) pixel coordinates.
"""

from __future__ import annotations

import math

import numpy as np

from fgloc.base.errors import GeometryError
from fgloc.base.geometry.camera import Camera
from fgloc.base.geometry.conics import EllipseParameters, conic_to_ellipse, fit_ellipse, normalize_conic, normalize_conics, sampson_distances, translate_conic
from vision.ellipse.arcs import link_arcs
from vision.ellipse.clustering import cluster_candidates
from vision.ellipse.grouping import group_and_fit
from vision.ellipse.kernels import squared_sampson
from vision.ellipse.partner import has_partner, search_partners
from vision.ellipse.refine import RefinedEllipse, refine_ellipses
from vision.ellipse.rings import pair_rings
from vision.ellipse.sampling import prepare_image, thread_workspace, to_gray_u8
from vision.ellipse.segments import analyse_segments, edge_segments
from vision.ellipse.types import DetectedEllipse, DetectorConfig, Polarity
from vision.ellipse.validation import quick_supports, validate_all


class _NearCentres:
    """Items filed by ellipse centre on a grid, so that the detector's tests against everything
    accepted so far (a duplicate, an enclosing surround, a ring partner: all need centres within a
    small multiple of the ellipse's size) look only at nearby items: with hundreds of ellipses in a
    whole image the all-pairs loops were most of the time. The tests themselves are unchanged."""

    def __init__(self, cell: float = 16.0):
        self.cell = cell
        self.cells: dict[tuple[int, int], list] = {}

    def add(self, center: tuple[float, float], item) -> None:
        key = (int(center[0] // self.cell), int(center[1] // self.cell))
        self.cells.setdefault(key, []).append(item)

    def near(self, center: tuple[float, float], radius: float) -> list:
        """Every item whose centre may lie within ``radius`` of ``center`` (a superset)."""
        c, cells = self.cell, self.cells
        if not cells:
            return []
        i0, i1 = int((center[0] - radius) // c), int((center[0] + radius) // c)
        j0, j1 = int((center[1] - radius) // c), int((center[1] + radius) // c)
        out: list = []
        if (i1 - i0 + 1) * (j1 - j0 + 1) > len(cells):
            # (a wide query, as the partner test's, over fewer filled cells than it spans: the
            # filled cells in range, in filing order; every caller asks whether any item passes)
            for (i, j), items in cells.items():
                if i0 <= i <= i1 and j0 <= j <= j1:
                    out += items
            return out
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                items = cells.get((i, j))
                if items:
                    out += items
        return out


def _crop(image: np.ndarray, roi: tuple[int, int, int, int] | None) -> tuple[np.ndarray, int, int]:
    h, w = image.shape[:2]
    if roi is None:
        return image, 0, 0
    x, y, rw, rh = (int(round(v)) for v in roi)
    x0, y0 = max(x, 0), max(y, 0)
    x1, y1 = min(x + rw, w), min(y + rh, h)
    if x1 - x0 < 8 or y1 - y0 < 8:
        raise GeometryError(f"roi {tuple(roi)} leaves less than 8x8 pixels inside the {w}x{h} image")
    return image[y0:y1, x0:x1], x0, y0


def _same_ellipse(a: EllipseParameters, b: EllipseParameters, center_rel: float = 0.15, axis_log: float = 0.1) -> bool:
    # (math, not numpy, on these Python floats: numpy's scalar call costs ~3 us, and the tests run
    # hundreds of times per whole image; math.hypot may differ from numpy's in the last bit)
    distance = math.hypot(a.center[0] - b.center[0], a.center[1] - b.center[1])
    if distance > center_rel * min(a.minor, b.minor) + 0.5:
        return False
    return abs(math.log(a.major / b.major)) < axis_log and abs(math.log(a.minor / b.minor)) < axis_log


def _parameters(e: DetectedEllipse) -> EllipseParameters:
    return EllipseParameters(e.center, e.axes[0], e.axes[1], e.angle)


def _is_duplicate(a: DetectedEllipse, b: DetectedEllipse, config: DetectorConfig) -> bool:
    return a.polarity is b.polarity and _same_ellipse(_parameters(a), _parameters(b), config.duplicate_center_rel)


def _encloses(big: EllipseParameters, small: EllipseParameters) -> bool:
    """``big`` is concentric with ``small`` and larger along both axes (a marker's white surround
    around its outer edge)."""
    distance = math.hypot(big.center[0] - small.center[0], big.center[1] - small.center[1])
    return distance <= 0.15 * small.minor + 1.0 and big.major > small.major and big.minor > small.minor


def _ring_filter(results: list[DetectedEllipse], config: DetectorConfig) -> list[DetectedEllipse]:
    """Keep strong edges and weak edges confirmed by their ring partner (a lone half ellipse is as
    likely the round end of the bird's body); drop the white surround of a marker (a bright-inside
    ellipse concentric with and enclosing a dark-inside one: the plate around the ring), which is
    no ring edge."""
    # Two weak edges confirm each other only when tightly concentric (perspective moves the two
    # centres by a small fraction of a pixel at these sizes); a strong partner confirms loosely.
    paired = set()
    for pair in pair_rings(results):
        strong = max(pair.outer.score, pair.inner.score) >= config.min_support_unpaired
        if strong or pair.center_distance <= 0.03 * pair.outer.axes[1] + 1.0:
            paired.update((id(pair.outer), id(pair.inner)))
    outers = _NearCentres()
    for e in results:
        if e.polarity is Polarity.DARK_INSIDE:
            outers.add(e.center, e)

    def surround(e: DetectedEllipse) -> bool:
        return e.polarity is Polarity.BRIGHT_INSIDE and any(
            _encloses(_parameters(e), _parameters(o)) for o in outers.near(e.center, 0.15 * e.axes[1] + 1.0)
        )

    return [e for e in results if (e.score >= config.min_support_unpaired or id(e) in paired) and not surround(e)]


def _output(refined: RefinedEllipse, polarity: Polarity, score: float, dx: int, dy: int, camera: Camera | None) -> DetectedEllipse | None:
    """Express a refined ellipse in full-image pixel coordinates, undistorting its edge points and
    refitting when a camera is given."""
    if camera is None:
        conic = normalize_conic(translate_conic(refined.conic, dx, dy))
        points = refined.points + np.array([dx, dy])
    else:
        points = camera.undistort_pixels(refined.points + np.array([dx, dy]))
        try:
            conic = fit_ellipse(points)
        except GeometryError:
            return None
    try:
        ellipse = conic_to_ellipse(conic)
    except GeometryError:
        return None
    rms = float(np.sqrt(np.mean(sampson_distances(conic, points) ** 2)))
    return DetectedEllipse(
        conic=conic,
        center=ellipse.center,
        axes=(ellipse.major, ellipse.minor),
        angle=ellipse.angle,
        score=float(score),
        polarity=polarity,
        rms=rms,
        n_points=len(points),
    )


def _outputs(accepted: list[tuple[float, RefinedEllipse, Polarity]], dx: int, dy: int, camera: Camera | None) -> list[DetectedEllipse | None]:
    """:func:`_output` of every accepted ellipse. Without a camera all at once (the translated
    conics, their parameters and residuals as stacked arrays: the same values to rounding, a
    fraction of the time for the hundreds of ellipses of a whole image); with one, each refitted."""
    if camera is not None or len(accepted) <= 2:
        return [_output(refined, polarity, score, dx, dy, camera) for score, refined, polarity in accepted]
    T = np.array([[1.0, 0.0, -dx], [0.0, 1.0, -dy], [0.0, 0.0, 1.0]])
    conics, ok = normalize_conics(T.T @ np.array([r.conic for _, r, _ in accepted], dtype=float) @ T)
    A = conics[:, :2, :2]
    with np.errstate(invalid="ignore"):
        ok &= (A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] ** 2 > 0.0) & (np.linalg.det(np.where(ok[:, None, None], conics, np.eye(3))) * (A[:, 0, 0] + A[:, 1, 1]) < 0.0)
    safe = np.where(ok[:, None, None], conics, np.diag([1.0, 1.0, -1.0]))
    A = safe[:, :2, :2]
    center = -np.linalg.solve(A, safe[:, :2, 2:3])[:, :, 0]
    f_center = safe[:, 2, 2] + np.einsum("ki,ki->k", safe[:, :2, 2], center)
    eigenvalues, eigenvectors = np.linalg.eigh(A)
    with np.errstate(invalid="ignore"):
        semi = np.sqrt(-f_center[:, None] / eigenvalues)
    angle = np.arctan2(eigenvectors[:, 1, 0], eigenvectors[:, 0, 0]) % np.pi
    counts = [len(r.points) for _, r, _ in accepted]
    points = np.concatenate([r.points for _, r, _ in accepted]) + np.array([dx, dy])
    owner = np.repeat(np.arange(len(accepted)), counts)
    squared = np.add.reduceat(squared_sampson(points, owner, safe), np.concatenate([[0], np.cumsum(counts)[:-1]])) if len(points) else np.zeros(len(accepted))
    # (the per-ellipse values as Python floats in one conversion each, not element by element)
    good = (ok & (np.array(counts) > 0) & np.all(np.isfinite(semi), axis=1)).tolist()
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(squared / np.maximum(counts, 1)).tolist()
    centers, semis, angles = center.tolist(), semi.tolist(), angle.tolist()
    out: list[DetectedEllipse | None] = []
    for k, (score, refined, polarity) in enumerate(accepted):
        if not good[k]:
            out.append(None)
            continue
        out.append(DetectedEllipse(
            conic=conics[k], center=(centers[k][0], centers[k][1]), axes=(semis[k][0], semis[k][1]),
            angle=angles[k], score=float(score), polarity=polarity, rms=rms[k], n_points=counts[k],
        ))
    return out


def detect_ellipses(
    image: np.ndarray,
    roi: tuple[int, int, int, int] | None = None,
    camera: Camera | None = None,
    config: DetectorConfig = DetectorConfig(),
) -> list[DetectedEllipse]:
    """Detect ellipses (e.g. ring-marker edges) in a grayscale or BGR image, optionally inside
    ``roi = (x, y, w, h)`` (raw image pixels, clipped to the image).

    Returns the validated ellipses, best score first, as conics in full-image pixel coordinates;
    when ``camera`` is given the edge points are undistorted before the final fit, so the conics
    are in undistorted pixels of ``camera.K`` (docs/design.md). Each ellipse carries its polarity, which
    :func:`vision.ellipse.rings.pair_rings` uses to pair a marker's outer and inner edges.
    """
    gray_u8, dx, dy = _crop(to_gray_u8(image), roi)
    # (the whole-image arrays in this thread's reusable buffers: nothing of them outlives the call)
    workspace = thread_workspace()
    data = prepare_image(gray_u8, workspace)
    shape = data.shape
    contrast_threshold = max(config.min_contrast, config.relative_contrast * data.intensity_range, 4.0 * data.noise)
    # A step of height h blurred by sigma ~ 1-2 px peaks at h / (2.5 sigma): a loose floor that
    # keeps marker edges and drops most ground texture before any grouping.
    gradient_threshold = 0.15 * contrast_threshold
    # (segments too weak to be linked are dropped inside the analysis, before their shape statistics)
    min_strength = config.segment_strength * contrast_threshold
    segments = analyse_segments(edge_segments(gray_u8, config, config.lsd_gradient_floor * min_strength, workspace), data, config, min_strength=min_strength)
    arcs = link_arcs(segments, config, min_strength=min_strength)
    candidates = cluster_candidates(group_and_fit(arcs, config, shape), config)
    accepted: list[tuple[float, RefinedEllipse, Polarity]] = []
    tried: list[tuple[EllipseParameters, Polarity]] = []
    queue = sorted(candidates, key=lambda c: -c.coverage)[: config.caps(shape)[1]]
    # Fast validation and refinement depend on the candidate alone: done for all candidates at once
    # (the refinement's profiles sampled together), used below in the order of the queue. The few
    # the loop skips (duplicates, a marker's white surround) are refined in vain, which costs far
    # less than one refinement at a time.
    supported = [support >= config.min_support for support in quick_supports(data, queue, config, gradient_threshold)]
    seeds = [(c.conic, c.ellipse, c.polarity) for c, ok in zip(queue, supported) if ok]
    refined_all = refine_ellipses(data, seeds, config, contrast_threshold, config.min_inside_fraction)
    # (validation, too, depends on the refined ellipse alone: all at once)
    verdicts = iter(validate_all([r for r in refined_all if r is not None], shape, config, data.noise))
    refinements = iter([(r, None if r is None else next(verdicts)) for r in refined_all])
    # (tried and accepted filed by centre: _same_ellipse and _encloses need centres within
    # 0.15 of the smaller semi-minor axis plus 1 px)
    tried_near, accepted_near = _NearCentres(), _NearCentres()

    def reach(ellipse: EllipseParameters) -> float:
        return 0.15 * ellipse.minor + 1.0

    for candidate, ok in zip(queue, supported):
        refined, verdict = next(refinements) if ok else (None, None)
        if any(polarity is candidate.polarity and _same_ellipse(e, candidate.ellipse)
               for e, polarity in tried_near.near(candidate.ellipse.center, reach(candidate.ellipse))):
            continue  # refining it again would converge to the same ellipse
        tried_near.add(candidate.ellipse.center, (candidate.ellipse, candidate.polarity))
        if candidate.polarity is Polarity.BRIGHT_INSIDE and any(
            p is Polarity.DARK_INSIDE and _encloses(candidate.ellipse, r.ellipse)
            for _, r, p in accepted_near.near(candidate.ellipse.center, reach(candidate.ellipse))
        ):
            continue  # the white surround of a marker already found: the ring filter drops it anyway
        if not ok:
            continue
        if refined is None:
            continue
        tried_near.add(refined.ellipse.center, (refined.ellipse, candidate.polarity))
        if verdict.accepted:
            accepted.append((verdict.support, refined, candidate.polarity))
            accepted_near.add(refined.ellipse.center, accepted[-1])
    # A marker edge found without its partner: look for the partner where the ring puts it. The
    # searches depend on the found edge alone: those wanted before any partner is added (a superset
    # of those wanted below, as partners only ever satisfy the test) are run together.
    def partner_among(near: _NearCentres, refined: RefinedEllipse, polarity: Polarity) -> bool:
        # (a partner's centre lies within the larger edge's 0.15 semi-minor + 1 px, and the larger
        # is at most 1 / 0.15 times this one)
        return has_partner(refined.ellipse, polarity, [(r.ellipse, p) for _, r, p in near.near(refined.ellipse.center, refined.ellipse.major + 1.0)])

    def wants_search(score: float, refined: RefinedEllipse, polarity: Polarity) -> bool:
        # (only from an edge seen nearly whole: a border-cut edge's geometry is too loose a guide)
        seen_whole = refined.samples >= 0.9 * refined.profiles
        return score >= config.partner_search_support and seen_whole and not partner_among(accepted_near, refined, polarity)

    wanted = [k for k, item in enumerate(accepted) if wants_search(*item)]
    searches = search_partners(data, [(accepted[k][1], accepted[k][2]) for k in wanted], config, contrast_threshold)
    # The edges are visited in order and each wants its search still: none of the edges found above
    # is its partner (tested), so only the partners added before it can be.
    added = _NearCentres()
    for k, partner in zip(wanted, searches):
        _, refined, polarity = accepted[k]
        if partner_among(added, refined, polarity):
            continue
        if partner is not None and not any(
            p is partner[2] and _same_ellipse(r.ellipse, partner[1].ellipse)
            for _, r, p in accepted_near.near(partner[1].ellipse.center, reach(partner[1].ellipse))
        ):
            accepted.append(partner)
            accepted_near.add(partner[1].ellipse.center, partner)
            added.add(partner[1].ellipse.center, partner)
    accepted.sort(key=lambda item: -item[0])
    results: list[DetectedEllipse] = []
    kept_near = _NearCentres()
    for detected in _outputs(accepted, dx, dy, camera):
        if detected is None or any(
            _is_duplicate(detected, kept, config) for kept in kept_near.near(detected.center, config.duplicate_center_rel * detected.axes[1] + 0.5)
        ):
            continue
        results.append(detected)
        kept_near.add(detected.center, detected)
    return _ring_filter(results, config)
