"""Stage tests of the ellipse detector: straightness, span, region constraint, clustering, metrics."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from evaluation.ellipse_metrics import DetectionScore, ellipse_overlap, score_image
from fgloc.base.geometry.conics import EllipseParameters, ellipse_to_conic
from vision.ellipse import DetectedEllipse, Polarity, pair_rings
from vision.ellipse.arcs import link_arcs
from vision.ellipse.clustering import mean_shift
from vision.ellipse.grouping import mutual_region_matrix
from vision.ellipse.sampling import prepare_image
from vision.ellipse.segments import analyse_segments, run_lsd
from vision.ellipse.span import span_angle
from vision.ellipse.types import DetectorConfig


def _segments(image: np.ndarray):
    config = DetectorConfig()
    return analyse_segments(run_lsd(image, config), prepare_image(image), config)


def test_pca_indicator_separates_lines_from_arcs():
    rng = np.random.default_rng(0)
    image = np.full((200, 200), 200.0)
    cv2.rectangle(image, (20, 30), (180, 80), 40, -1)  # straight edges
    cv2.circle(image, (100, 145), 35, 40, -1, cv2.LINE_AA)  # curved edge
    image = np.clip(cv2.GaussianBlur(image, (0, 0), 1.0) + rng.normal(0, 2, image.shape), 0, 255).astype(np.uint8)
    segments = _segments(image)
    mid = 0.5 * (segments.p0 + segments.p1)
    on_circle = np.abs(np.linalg.norm(mid - [100, 145], axis=1) - 35) < 3
    on_box = (mid[:, 1] < 90) & (segments.length > 20)
    assert on_circle.sum() >= 4 and on_box.sum() >= 2
    assert np.all(segments.ratio[on_box] > segments.ratio_limit[on_box])  # straight
    assert np.mean(segments.curved[on_circle]) > 0.8
    # dark disc: the centre of curvature is on the left (gradient on the right points outward)
    assert np.all(segments.side[on_circle & segments.curved] == 1)


def test_arcs_of_a_circle_link_and_span():
    image = np.full((200, 200), 210, np.uint8)
    cv2.circle(image, (100, 100), 50, 30, -1, cv2.LINE_AA)
    image[:, 100:] = 210  # half a disc: one arc of about 180 degrees on the left
    image = cv2.GaussianBlur(image, (0, 0), 0.8)
    arcs = link_arcs(_segments(image), DetectorConfig())
    best = max(arcs, key=lambda a: len(a.segments))
    assert len(best.segments) >= 3  # consecutive segments were linked
    # Yuen's span is a rough estimate (for ranking): the longest arc covers most of the half circle
    # and all arcs together about all of it; all bend toward the dark disc.
    assert 100.0 <= np.rad2deg(best.span) <= 215.0
    assert np.rad2deg(sum(a.span for a in arcs)) >= 150.0
    assert all(a.side == 1 for a in arcs)


def test_yuen_span_on_exact_circle_arc():
    theta = np.linspace(0.0, np.deg2rad(120.0), 50)
    points = np.column_stack([10 * np.cos(theta), 10 * np.sin(theta)])
    tangent = lambda t: np.array([-np.sin(t), np.cos(t)])  # noqa: E731
    span = span_angle(points, (tangent(theta[0]), tangent(theta[25]), tangent(theta[-1])), -points[25] / 10)
    assert np.rad2deg(span) == pytest.approx(120.0, abs=1.0)


def test_mutual_region_constraint():
    from vision.ellipse.arcs import Arc, ArcSet

    def arc(t0: float, t1: float, center=(0.0, 0.0), radius=10.0) -> Arc:
        theta = np.linspace(t0, t1, 20)
        pts = np.column_stack([center[0] + radius * np.cos(theta), center[1] + radius * np.sin(theta)])
        inward = lambda t: -np.array([np.cos(t), np.sin(t)])  # noqa: E731
        tangent = lambda t: np.array([-np.sin(t), np.cos(t)])  # noqa: E731
        return Arc((0,), 1, pts, pts[0], pts[-1], tangent(t0), tangent(t1), inward(t0), inward(t1), t1 - t0, radius * (t1 - t0))

    same_a, same_b = arc(0.0, 1.0), arc(2.5, 3.5)
    far = arc(2.5, 3.5, center=(40.0, 0.0))  # an arc of another circle, outside both regions
    ok = mutual_region_matrix(ArcSet.of([same_a, same_b, far]))
    assert ok[0, 1] and ok[1, 0]
    assert not ok[0, 2] and not ok[1, 2]


def test_mean_shift_finds_modes():
    rng = np.random.default_rng(1)
    points = np.vstack([rng.normal(0, 0.1, (20, 4)), rng.normal(5, 0.1, (15, 4))])
    labels = mean_shift(points, 1.0)
    assert len(np.unique(labels)) == 2
    assert len(np.unique(labels[:20])) == 1 and len(np.unique(labels[20:])) == 1


def test_overlap_of_concentric_circles_is_area_ratio():
    small = ellipse_to_conic(EllipseParameters((0.0, 0.0), 9.0, 9.0, 0.0))
    big = ellipse_to_conic(EllipseParameters((0.0, 0.0), 10.0, 10.0, 0.0))
    assert ellipse_overlap(small, big) == pytest.approx(0.81, abs=0.01)
    assert ellipse_overlap(big, big) == pytest.approx(1.0)
    far = ellipse_to_conic(EllipseParameters((50.0, 0.0), 10.0, 10.0, 0.0))
    assert ellipse_overlap(big, far) == 0.0
    score = DetectionScore()
    score_image(score, [small, far], [big], [True])
    assert (score.true_positives, score.false_positives, score.false_negatives) == (1, 1, 0)
    assert score.f_measure == pytest.approx(2 / 3)


def _detected(center, axes, polarity) -> DetectedEllipse:
    e = EllipseParameters(center, axes[0], axes[1], 0.3)
    return DetectedEllipse(ellipse_to_conic(e), center, axes, 0.3, 1.0, polarity)


def test_pair_rings_pairs_concentric_opposite_polarity():
    outer = _detected((50.0, 50.0), (20.0, 15.0), Polarity.DARK_INSIDE)
    inner = _detected((50.3, 49.9), (8.2, 6.1), Polarity.BRIGHT_INSIDE)
    stray = _detected((120.0, 50.0), (8.0, 6.0), Polarity.BRIGHT_INSIDE)
    same = _detected((50.0, 50.0), (8.0, 6.0), Polarity.DARK_INSIDE)
    pairs = pair_rings([outer, stray, inner, same])
    assert len(pairs) == 1 and pairs[0].outer is outer and pairs[0].inner is inner
    assert pairs[0].ratio == pytest.approx(0.41, abs=0.01)


def _reference_fit(points):
    """Halir-Flusser written plainly (column_stack), the form the in-place fit must reproduce."""
    from fgloc.base.errors import GeometryError
    from fgloc.base.geometry.conics import normalize_conic

    if len(points) < 5:
        raise GeometryError("too few points")
    mean = points.mean(axis=0)
    scale = np.sqrt(2.0) / max(np.sqrt(np.mean(np.sum((points - mean) ** 2, axis=1))), 1e-12)
    x = (points[:, 0] - mean[0]) * scale
    y = (points[:, 1] - mean[1]) * scale
    D1 = np.column_stack([x * x, x * y, y * y])
    D2 = np.column_stack([x, y, np.ones_like(x)])
    S1, S2, S3 = D1.T @ D1, D1.T @ D2, D2.T @ D2
    try:
        T = -np.linalg.solve(S3, S2.T)
    except np.linalg.LinAlgError as error:
        raise GeometryError("degenerate") from error
    M = S1 + S2 @ T
    M = np.array([M[2] / 2.0, -M[1], M[0] / 2.0])
    eigenvalues, eigenvectors = np.linalg.eig(M)
    eigenvectors = np.real(eigenvectors)
    valid = np.flatnonzero(4.0 * eigenvectors[0] * eigenvectors[2] - eigenvectors[1] ** 2 > 0.0)
    if len(valid) == 0:
        raise GeometryError("no ellipse")
    a1 = eigenvectors[:, valid[np.argmin(np.abs(np.real(eigenvalues[valid])))]]
    A, B, Cc = a1
    D, E, F = T @ a1
    conic = np.array([[A, B / 2.0, D / 2.0], [B / 2.0, Cc, E / 2.0], [D / 2.0, E / 2.0, F]])
    H = np.array([[scale, 0.0, -scale * mean[0]], [0.0, scale, -scale * mean[1]], [0.0, 0.0, 1.0]])
    return normalize_conic(H.T @ conic @ H)


def _reference_sampson(C, points):
    h = np.column_stack([points, np.ones(len(points))])
    value = np.einsum("ni,ij,nj->n", h, C, h)
    return np.abs(value) / np.maximum(np.linalg.norm(2.0 * (h @ C)[:, :2], axis=1), 1e-300)


def test_fast_fit_and_counting_statistics_match_the_reference():
    """The in-place fit and Sampson distances of fgloc.base.geometry.conics (which the detector calls
    ~40 and ~80 times per patch) and the detector's counting median / percentiles are speed-ups
    only: they must return what the plain formulations and np.median / np.percentile return."""
    from fgloc.base.errors import GeometryError
    from fgloc.base.geometry.conics import fit_ellipse, sampson_distances
    from vision.ellipse.sampling import _median_of_integers, _percentiles_of_integers

    reference_fit, reference_sampson = _reference_fit, _reference_sampson

    rng = np.random.default_rng(7)
    for k in range(300):
        n = int(rng.integers(5, 300))
        t = np.sort(rng.uniform(0.0, rng.uniform(0.5, 2 * np.pi), n))
        a, b = rng.uniform(2.0, 120.0, 2)
        points = np.column_stack([rng.uniform(0, 200) + a * np.cos(t), rng.uniform(0, 200) + b * np.sin(t)])
        points = points + rng.normal(0.0, rng.uniform(0.0, 2.0), points.shape)
        if k % 10 == 0:
            points = rng.uniform(0, 200, (n, 2))  # often no ellipse
        try:
            expected = reference_fit(points)
        except GeometryError:
            with pytest.raises(GeometryError):
                fit_ellipse(points)
            continue
        np.testing.assert_allclose(fit_ellipse(points), expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(sampson_distances(expected, points), reference_sampson(expected, points), rtol=1e-12, atol=1e-15)
    for n in (1, 2, 9, 64, 1000, 40000):
        values = rng.integers(0, 256, n).astype(np.float32)
        assert _median_of_integers(values) == float(np.median(values))
        assert np.array_equal(_percentiles_of_integers(values, (1.0, 99.0)), np.percentile(values, [1.0, 99.0]))


def test_noise_level_is_the_median_of_immerkaers_mask():
    """Speed-up only: prepare_image's noise (separable int16 filter, counted saturated to 8 bits,
    the exact 16-bit count when the median reaches 255) is np.median of |Immerkaer's 3x3 mask|
    inside a one-pixel border, for 8-bit and float images, quiet and saturated alike."""
    rng = np.random.default_rng(9)
    mask = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float64)
    saturated = 0
    for k in range(60):
        h, w = int(rng.integers(4, 90)), int(rng.integers(4, 90))
        if k % 3 == 0:
            image = rng.integers(0, 256, (h, w)).astype(np.uint8)
        elif k % 3 == 1:
            image = (rng.integers(0, 2, (h, w)) * 255).astype(np.uint8)  # median of |mask| >= 255
        else:
            image = np.clip(rng.normal(128, rng.uniform(0, 20), (h, w)), 0, 255).astype(np.uint8)
        response = cv2.filter2D(image.astype(np.float64), cv2.CV_64F, mask)[1:-1, 1:-1]
        expected = float(np.median(np.abs(response))) / 0.6745 / 6.0
        saturated += expected * 6.0 * 0.6745 >= 255
        assert prepare_image(image).noise == expected
        assert prepare_image(image.astype(np.float32)).noise == expected
    assert saturated >= 5


def test_fast_statistics_of_validation_match_scipy():
    """Speed-up only: the validation's binomial tail is scipy's binom.logsf, value for value (the
    refinement's medians are the kernel's median_of, checked against np.median with the kernels)."""
    from scipy.stats import binom

    from vision.ellipse.validation import _log_binomial_tails

    rng = np.random.default_rng(8)
    for _ in range(50):
        n = rng.integers(0, 400, 10)
        k = np.array([int(rng.integers(-1, m + 3)) for m in n])
        p = float(rng.uniform(0.05, 0.5))
        np.testing.assert_array_equal(_log_binomial_tails(k, n, p), binom.logsf(k - 1, n, p))


def test_lsd_gradient_floor_drops_texture_keeps_the_edge():
    """Pixels below the floor grow no LSD region: weak texture yields (almost) no segments, while a
    strong disc edge is still covered by curved segments."""
    rng = np.random.default_rng(3)
    image = np.full((200, 200), 128.0)
    cv2.circle(image, (100, 100), 40, 30, -1, cv2.LINE_AA)
    texture = cv2.GaussianBlur(rng.normal(0, 40, image.shape), (0, 0), 1.5)  # gradients up to ~8 / px
    image = np.clip(cv2.GaussianBlur(image, (0, 0), 1.0) + texture, 0, 255).astype(np.uint8)
    config = DetectorConfig()
    data = prepare_image(image)
    plain, floored = run_lsd(image, config), run_lsd(image, config, 12.0)
    def on_circle(lines: np.ndarray) -> np.ndarray:
        mid = 0.5 * (lines[:, :2] + lines[:, 2:])
        return np.abs(np.linalg.norm(mid - [100, 100], axis=1) - 40) < 2.5

    assert np.count_nonzero(~on_circle(plain)) >= 20 and np.count_nonzero(~on_circle(floored)) <= 3
    kept = analyse_segments(floored, data, config)
    mid = 0.5 * (kept.p0 + kept.p1)
    ring = np.abs(np.linalg.norm(mid - [100, 100], axis=1) - 40) < 2.5
    assert kept.length[ring].sum() >= 0.8 * 2 * np.pi * 40  # the edge is still covered


def test_refinement_gives_up_on_an_ellipse_mostly_outside():
    """A disc mostly outside the patch: refined in full it fails validation's visibility test; with
    that fraction given, the refinement stops early (None). A disc inside is refined either way."""
    from vision.ellipse.refine import refine_ellipses
    from vision.ellipse.validation import validate

    image = np.full((120, 120), 210.0)
    cv2.circle(image, (60, 60), 20, 30, -1, cv2.LINE_AA)
    cv2.circle(image, (128, 30), 22, 30, -1, cv2.LINE_AA)  # ~60 % of its edge outside the patch
    image = cv2.GaussianBlur(image, (0, 0), 1.0).astype(np.uint8)
    data = prepare_image(image)
    config = DetectorConfig()
    seeds = []
    for (u, v), r in (((60.4, 59.7), 20.5), ((127.6, 30.3), 21.6)):
        e = EllipseParameters((u, v), r, r * 0.98, 0.3)
        seeds.append((ellipse_to_conic(e), e, Polarity.DARK_INSIDE))
    full = refine_ellipses(data, seeds, config, 20.0)
    early = refine_ellipses(data, seeds, config, 20.0, config.min_inside_fraction)
    assert full[0] is not None and early[0] is not None
    np.testing.assert_array_equal(full[0].conic, early[0].conic)
    assert validate(full[0], data.shape, config, data.noise).accepted
    assert full[1] is not None and not validate(full[1], data.shape, config, data.noise).accepted
    assert early[1] is None


def test_validation_coverage_counts_the_distinct_bins_held():
    """validate_all's angular coverage (a table of held bins) is, per ellipse, the number of
    distinct bins its inliers' angles fall in over the bins used (at most one per profile)."""
    from fgloc.base.geometry.conics import EllipseParameters
    from vision.ellipse.refine import RefinedEllipse
    from vision.ellipse.validation import validate_all

    rng = np.random.default_rng(12)
    refined, expected = [], []
    for _ in range(40):
        profiles = int(rng.integers(1, 300))
        k = int(rng.integers(0, profiles + 1))
        angles = rng.uniform(-1.0, 2 * np.pi + 1.0, k) * (rng.uniform() < 0.9)  # some all at 0
        bins = min(72, profiles)
        expected.append(len({int((a % (2 * np.pi)) / (2 * np.pi) * bins) % bins for a in angles}) / bins)
        refined.append(RefinedEllipse(np.eye(3), EllipseParameters((0.0, 0.0), 5.0, 4.0, 0.0), np.zeros((k, 2)), profiles, profiles, angles, 0.1, 30.0, 10.0))
    assert [v.coverage for v in validate_all(refined, (100, 100), DetectorConfig())] == expected


def test_workspace_buffers_give_the_same_image_data_and_edges():
    """prepare_image / edge_segments with a reused Workspace (sizes growing and shrinking, a
    non-contiguous crop, float input) return what fresh arrays give; each thread has its own."""
    import threading

    from vision.ellipse.sampling import Workspace, thread_workspace
    from vision.ellipse.segments import edge_segments
    from vision.ellipse.types import Preset

    rng = np.random.default_rng(4)
    workspace = Workspace()
    config = DetectorConfig.preset(Preset.GENERAL)
    big = cv2.GaussianBlur(rng.integers(0, 256, (240, 320)).astype(np.uint8), (0, 0), 2.0)
    for image in (big, big[10:200:1, 30:250], big[:60, :90].copy(), big.astype(np.float32)[5:100, 7:150], big):
        fresh, reused = prepare_image(image), prepare_image(image, workspace)
        for field in ("gray", "gx", "gy"):
            np.testing.assert_array_equal(getattr(reused, field), getattr(fresh, field))
        assert (reused.noise, reused.intensity_range) == (fresh.noise, fresh.intensity_range)
        if image.dtype == np.uint8:
            np.testing.assert_array_equal(edge_segments(image, config, 2.0, workspace), edge_segments(image, config, 2.0))
    seen = []
    thread = threading.Thread(target=lambda: seen.append(thread_workspace()))
    thread.start()
    thread.join()
    assert seen[0] is not thread_workspace() and thread_workspace() is thread_workspace()


def test_arc_set_rows_are_the_arcs():
    """The arrays of link_arcs' ArcSet and its per-arc records say the same: an arc's points are its
    segments' ridge points in chain order, its ends their first and last; records -> set -> records
    is exact; no curved segment gives an empty set that grouping accepts."""
    from vision.ellipse.arcs import ArcSet
    from vision.ellipse.grouping import group_and_fit

    image = np.full((200, 200), 210, np.uint8)
    cv2.circle(image, (70, 100), 40, 30, -1, cv2.LINE_AA)
    cv2.circle(image, (150, 60), 25, 30, 3, cv2.LINE_AA)
    image = cv2.GaussianBlur(image, (0, 0), 0.8)
    segments = _segments(image)
    arcs = link_arcs(segments, DetectorConfig())
    assert len(arcs) >= 4
    for arc in arcs:
        np.testing.assert_array_equal(arc.points, np.concatenate([segments.points[segments.first[s] : segments.first[s + 1]] for s in arc.segments]))
        np.testing.assert_array_equal(arc.start, arc.points[0])
        np.testing.assert_array_equal(arc.end, arc.points[-1])
        assert arc.side == segments.side[arc.segments[0]]
    again = ArcSet.of(list(arcs))
    for field in ArcSet.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(again, field), getattr(arcs, field), err_msg=field)
    np.testing.assert_array_equal(arcs.ends[:, 1], np.array([a.end for a in arcs]))
    with pytest.raises(IndexError):
        arcs[len(arcs)]
    none = link_arcs(segments, DetectorConfig(), min_strength=np.inf)
    assert len(none) == 0 and list(none) == [] and group_and_fit(none, DetectorConfig(), image.shape) == []
