"""The ellipse detector's compiled kernels against their oracles (tests/oracles/ellipse.py)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evaluation.ellipse_synth import PatchSettings, random_marker_patch
from fgloc.base.errors import GeometryError
from fgloc.base.geometry.conics import EllipseParameters, conic_to_ellipse, ellipse_to_conic, fit_ellipse, sample_ellipse
from vision.ellipse import kernels
from vision.ellipse.arcs import link_arcs
from vision.ellipse.grouping import group_and_fit
from vision.ellipse.refine import refine_ellipses
from vision.ellipse.sampling import bilinear, prepare_image
from vision.ellipse.segments import analyse_segments, run_lsd
from vision.ellipse.types import DetectorConfig, Polarity

from oracles import ellipse as oracle


def test_bilinear_is_cv2_remap_to_the_bit():
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (37, 53)).astype(np.float32)
    # inside, on the border, outside (replicated), on integer and half-integer positions
    x = np.concatenate([rng.uniform(-4, 57, 3000), np.arange(-2, 55, 0.5)])
    y = np.concatenate([rng.uniform(-4, 41, 3000), np.linspace(-2, 39, len(np.arange(-2, 55, 0.5)))])
    np.testing.assert_array_equal(kernels.bilinear_points(image, x, y), bilinear(image, x, y))


@settings(max_examples=80, deadline=None)
@given(
    x0=st.floats(1.0, 51.0), y0=st.floats(1.0, 35.0), x1=st.floats(1.0, 51.0), y1=st.floats(1.0, 35.0),
    snap=st.sampled_from([None, 1.0, 51.0]), seed=st.integers(0, 2**16),
)
def test_interior_samplers_are_bilinear_at(x0, y0, x1, y1, snap, seed):
    """On a segment that _segment_interior accepts (ends at the 1 px margins included), every
    float32-rounded point between the ends gives the clamping samplers' values to the bit."""
    rng = np.random.default_rng(seed)
    image, second = rng.normal(0.0, 50.0, (2, 37, 53)).astype(np.float32)
    if snap is not None:
        x0 = snap
    h, w = image.shape
    assert kernels._segment_interior(x0, y0, x1, y1, h, w)
    for t in np.linspace(0.0, 1.0, 41):
        x, y = np.float32(x0 + t * (x1 - x0)), np.float32(y0 + t * (y1 - y0))
        assert kernels.bilinear_interior(image, x, y) == kernels.bilinear_at(image, x, y)
        assert kernels.bilinear_pair_interior(image, second, x, y) == kernels.bilinear_pair(image, second, x, y)
    assert not kernels._segment_interior(0.5, y0, x1, y1, h, w) and not kernels._segment_interior(x0, y0, x1, h - 1.5, h, w)


@settings(max_examples=80, deadline=None)
@given(cx=st.floats(-40, 140), cy=st.floats(-40, 110), major=st.floats(3, 80), ratio=st.floats(0.15, 1.0), angle=st.floats(0, np.pi))
def test_inside_fraction_kernel_is_the_oracle(cx, cy, major, ratio, angle):
    """The kernel's shortcut (a circumscribed circle inside the image: all points inside) and its
    loop give the oracle's fraction."""
    ellipse = EllipseParameters((cx, cy), major, ratio * major, angle)
    params = np.array([cx, cy, major, ratio * major, angle])
    assert kernels.inside_fraction(params, 90, 120, oracle.MAX_PROFILES) == oracle._inside_fraction(ellipse, (90, 120))


@settings(max_examples=60, deadline=None)
@given(
    cx=st.floats(-50, 250), cy=st.floats(-50, 250), major=st.floats(3, 150), ratio=st.floats(0.15, 1.0),
    angle=st.floats(0, np.pi), first=st.floats(0, 2 * np.pi), extent=st.floats(1.0, 2 * np.pi),
    count=st.integers(6, 300), noise=st.floats(0, 0.5), seed=st.integers(0, 2**16),
)
def test_halir_flusser_kernel_matches_fit_ellipse(cx, cy, major, ratio, angle, first, extent, count, noise, seed):
    ellipse = EllipseParameters((cx, cy), major, major * ratio, angle)
    points = sample_ellipse(ellipse, first + np.linspace(0, extent, count))
    points = points + np.random.default_rng(seed).normal(0, noise, points.shape)
    conic, ok = kernels.fit_ellipse_hf(points)
    try:
        expected = fit_ellipse(points)
    except GeometryError:
        assert not ok
        return
    assert ok
    np.testing.assert_allclose(conic, expected, atol=1e-8)
    params, ok = kernels.conic_parameters(conic)
    reference = conic_to_ellipse(expected)
    if ok:
        np.testing.assert_allclose(params[:4], [*reference.center, reference.major, reference.minor], rtol=1e-7, atol=1e-7)
        if reference.major > 1.001 * reference.minor:  # (a circle's axis angle is arbitrary)
            turn = abs(params[4] - reference.angle) % np.pi
            assert min(turn, np.pi - turn) < 1e-6


def test_halir_flusser_kernel_rejects_what_fit_ellipse_rejects():
    line = np.column_stack([np.arange(20.0), 2.0 * np.arange(20.0) + 1.0])
    with pytest.raises(GeometryError):
        fit_ellipse(line)
    assert not kernels.fit_ellipse_hf(line)[1]
    assert not kernels.fit_ellipse_hf(np.zeros((4, 2)))[1]
    hyperbola = np.column_stack([np.linspace(1, 5, 30), 1.0 / np.linspace(1, 5, 30)])
    conic, ok = kernels.fit_ellipse_hf(hyperbola)  # the direct fit is ellipse-specific: still an ellipse
    assert ok and kernels.is_ellipse_conic(conic)
    np.testing.assert_allclose(conic, fit_ellipse(hyperbola), atol=1e-8)


def test_conic_parameters_of_a_known_ellipse():
    ellipse = EllipseParameters((40.25, -7.5), 12.0, 5.0, 2.0)
    params, ok = kernels.conic_parameters(ellipse_to_conic(ellipse))
    assert ok
    np.testing.assert_allclose(params, [40.25, -7.5, 12.0, 5.0, 2.0], atol=1e-10)
    assert not kernels.conic_parameters(np.diag([1.0, 1.0, 1.0]))[1]  # imaginary
    assert not kernels.conic_parameters(np.diag([1.0, -1.0, 1.0]))[1]  # hyperbola


def test_median_of_is_numpy_median():
    rng = np.random.default_rng(5)
    for n in (1, 2, 3, 10, 11, 32, 33, 34, 400, 401):  # (both sides of the switch to a selection)
        values = rng.normal(size=n)
        assert kernels.median_of(values) == np.median(values)
        ties = np.round(values * 2.0)  # repeated values
        assert kernels.median_of(ties) == np.median(ties)


def _patches(count: int) -> list[np.ndarray]:
    rng = np.random.default_rng(11)
    return [random_marker_patch(rng, PatchSettings(marker=True)).image for _ in range(count)]


def _stages(image: np.ndarray, config: DetectorConfig):
    data = prepare_image(image)
    contrast = max(config.min_contrast, config.relative_contrast * data.intensity_range, 4.0 * data.noise)
    strength = config.segment_strength * contrast
    segments = analyse_segments(run_lsd(image, config, config.lsd_gradient_floor * strength), data, config, min_strength=strength)
    return data, contrast, link_arcs(segments, config, min_strength=strength)


@pytest.mark.parametrize("min_strength", [0.0, 12.0])
def test_segment_kernel_matches_the_oracle(min_strength):
    config = DetectorConfig()
    for image in _patches(4):
        data = prepare_image(image)
        lines = run_lsd(image, config)
        fast = analyse_segments(lines, data, config, min_strength=min_strength)
        slow = oracle.analyse_segments(lines, data, config, min_strength=min_strength)
        assert len(fast) == len(slow) > 10
        for field in ("curved", "side", "owner", "first", "p0", "p1", "direction", "length"):
            np.testing.assert_array_equal(getattr(fast, field), getattr(slow, field), err_msg=field)
        for field in ("points", "ratio", "ratio_limit", "curvature", "tangent0", "tangent1", "strength"):
            np.testing.assert_allclose(getattr(fast, field), getattr(slow, field), rtol=1e-12, atol=1e-12, err_msg=field)


def test_grouping_kernel_gives_the_oracle_groups():
    config = DetectorConfig()
    found = 0
    for image in _patches(6):
        data, _, arcs = _stages(image, config)
        fast, slow = group_and_fit(arcs, config, data.shape), oracle.group_and_fit(arcs, config, data.shape)
        assert [c.arcs for c in fast] == [c.arcs for c in slow]
        for a, b in zip(fast, slow):
            assert a.polarity is b.polarity
            np.testing.assert_allclose(a.conic, b.conic, atol=1e-9)
            np.testing.assert_array_equal(a.points, b.points)
            assert a.coverage == pytest.approx(b.coverage, abs=1e-12) and a.rms == pytest.approx(b.rms, rel=1e-8)
        found += len(fast)
    assert found >= 6


def test_refinement_kernel_matches_the_oracle():
    """The same edge points, inliers and fits (to rounding) for every seed of a few patches."""
    config = DetectorConfig()
    compared = 0
    for image in _patches(6):
        data, contrast, arcs = _stages(image, config)
        seeds = [(c.conic, c.ellipse, c.polarity) for c in group_and_fit(arcs, config, data.shape)]
        fast = refine_ellipses(data, seeds, config, contrast, config.min_inside_fraction)
        slow = oracle.refine_ellipses(data, seeds, config, contrast, config.min_inside_fraction)
        for a, b in zip(fast, slow):
            assert (a is None) == (b is None)
            if a is None:
                continue
            assert len(a.points) == len(b.points) and a.samples == b.samples and a.profiles == b.profiles
            np.testing.assert_allclose(a.points, b.points, atol=1e-9)
            np.testing.assert_allclose(a.conic, b.conic, atol=1e-9)
            np.testing.assert_allclose(a.inlier_angles, b.inlier_angles, atol=1e-12)
            assert a.rms == pytest.approx(b.rms, rel=1e-6, abs=1e-12)
            assert a.contrast == pytest.approx(b.contrast, abs=1e-9) and a.peak_gradient == pytest.approx(b.peak_gradient, abs=1e-9)
            compared += 1
    assert compared >= 10


def test_refinement_kernel_polarity_and_failure():
    """A dark disc refines as dark-inside and fails as bright-inside (the derivative has the wrong
    sign along every profile)."""
    image = np.full((100, 100), 200.0)
    cv2.circle(image, (50, 48), 25, 40, -1, cv2.LINE_AA)
    image = cv2.GaussianBlur(image, (0, 0), 1.2).astype(np.uint8)
    data = prepare_image(image)
    seed = EllipseParameters((50.6, 47.5), 25.8, 24.9, 0.4)
    seeds = [(ellipse_to_conic(seed), seed, Polarity.DARK_INSIDE), (ellipse_to_conic(seed), seed, Polarity.BRIGHT_INSIDE)]
    dark, bright = refine_ellipses(data, seeds, DetectorConfig(), 20.0)
    assert bright is None and dark is not None
    assert np.hypot(dark.ellipse.center[0] - 50.0, dark.ellipse.center[1] - 48.0) < 0.1
    assert abs(dark.ellipse.major - 25.0) < 0.3 and dark.samples == dark.profiles


def test_partner_response_kernel_matches_the_oracle():
    """The scaled-ellipse responses of the partner search: the oracle's values to rounding, for
    ellipses inside, across the border (the half-outside rule) and both polarities."""
    from vision.ellipse.partner import scale_responses

    image = _patches(1)[0]
    data = prepare_image(image)
    rng = np.random.default_rng(5)
    requests = []
    for k in range(12):
        ellipse = EllipseParameters((float(rng.uniform(-20, 220)), float(rng.uniform(-20, 220))), float(rng.uniform(8, 60)),
                                    float(rng.uniform(4, 8)), float(rng.uniform(0, np.pi)))
        scales = np.sort(rng.uniform(0.2, 5.0, int(rng.integers(1, 40))))
        requests.append((ellipse, scales, Polarity.DARK_INSIDE if k % 2 else Polarity.BRIGHT_INSIDE))
    fast, slow = scale_responses(data, requests), oracle.scale_responses(data, requests)
    assert any(np.any(f == 0.0) for f in fast) and any(np.any(f > 1.0) for f in fast)  # both regimes met
    for f, s in zip(fast, slow):
        np.testing.assert_allclose(f, s, rtol=1e-9, atol=1e-9)


def test_linking_kernels_match_a_plain_greedy_loop():
    """link_greedy and split_chains against the loops they replace: greedy links cheapest first,
    no cycle, each chain split before its turn exceeds the limit."""
    rng = np.random.default_rng(8)
    for _ in range(20):
        n = int(rng.integers(2, 40))
        i = rng.integers(0, n, 3 * n)
        j = rng.integers(0, n, 3 * n)
        successor, predecessor = kernels.link_greedy(i, j, n)
        succ, pred, root = [-1] * n, [-1] * n, list(range(n))

        def find(k):
            while root[k] != k:
                k = root[k]
            return k

        for a, b in zip(i.tolist(), j.tolist()):
            if succ[a] >= 0 or pred[b] >= 0 or find(a) == find(b):
                continue
            succ[a], pred[b] = b, a
            root[find(b)] = find(a)
        assert successor.tolist() == succ and predecessor.tolist() == pred
        steps = rng.uniform(0, 2.0, n)
        order, starts = kernels.split_chains(successor, predecessor, steps, 3.0)
        pieces = []
        for head in (k for k in range(n) if pred[k] < 0):
            piece, total, k = [head], 0.0, head
            while succ[k] >= 0:
                if total + steps[k] > 3.0:
                    pieces.append(piece)
                    piece, total = [], 0.0
                else:
                    total += steps[k]
                k = succ[k]
                piece.append(k)
            pieces.append(piece)
        assert [order[a:b].tolist() for a, b in zip(starts[:-1], starts[1:])] == pieces
        assert sorted(order.tolist()) == list(range(n))


@settings(max_examples=80, deadline=None)
@given(major=st.floats(3, 200), ratio=st.floats(0.1, 1.0), angle=st.floats(0, np.pi), distance=st.floats(0.5, 5.0),
       seed=st.integers(0, 2**16))
def test_sampson_reach_bounds_the_distance_of_far_points(major, ratio, angle, distance, seed):
    """Every point beyond _sampson_reach of the centre is farther than ``distance`` from the ellipse
    in Sampson distance (what lets the salient absorption skip far arcs unmeasured), and the
    reach is not loose for a circle (within a few ``distance`` of the radius)."""
    ellipse = EllipseParameters((40.0, -12.0), major, ratio * major, angle)
    conic = ellipse_to_conic(ellipse)
    reach = kernels._sampson_reach(ellipse.major, ellipse.minor, distance)
    rng = np.random.default_rng(seed)
    phi = rng.uniform(0, 2 * np.pi, 400)
    r = reach * (1.0 + rng.exponential(0.5, 400) * (rng.uniform(size=400) < 0.5))
    points = np.array(ellipse.center) + np.column_stack([r * np.cos(phi), r * np.sin(phi)])
    d = np.array([kernels.sampson_distance(conic, x, y) for x, y in points])
    assert np.all(d >= distance)
    if ratio == 1.0:
        assert reach <= major + 2.0 * distance + 1e-6


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 12), seed=st.integers(0, 2**16))
def test_profile_points_kernel_is_the_numpy_expression(n, seed):
    """profile_points (compiled) against numpy's element-wise points and per-ellipse 2 x 2 products:
    the points to the bit, the normals to rounding (numpy's product may fuse multiply-adds) and
    of unit length."""
    from fgloc.base.geometry.conics import normalize_conic
    from vision.ellipse.refine import profile_angles, profile_points

    rng = np.random.default_rng(seed)
    seeds, counts = [], []
    for _ in range(n):
        major = rng.uniform(3, 80)
        ellipse = EllipseParameters((rng.uniform(-20, 300), rng.uniform(-20, 200)), major, major * rng.uniform(0.15, 1.0), rng.uniform(0, np.pi))
        conic = ellipse_to_conic(ellipse) * rng.uniform(0.1, 10.0)
        seeds.append((conic, conic_to_ellipse(conic), Polarity.DARK_INSIDE))
        counts.append(int(rng.integers(16, 97)))
    base, normal = profile_points(seeds, counts)
    at = 0
    for (conic, e, _), count in zip(seeds, counts):
        theta = profile_angles(count)
        x, y = e.major * np.cos(theta), e.minor * np.sin(theta)
        ca, sa = np.cos(e.angle), np.sin(e.angle)
        expected = np.column_stack([e.center[0] + ca * x - sa * y, e.center[1] + sa * x + ca * y])
        C = normalize_conic(conic)
        gradient = expected @ C[:2, :2].T + C[:2, 2]
        np.testing.assert_array_equal(base[at : at + count], expected)
        np.testing.assert_allclose(normal[at : at + count], gradient / np.linalg.norm(gradient, axis=1)[:, None], rtol=0, atol=1e-12)
        at += count
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-14)
    assert at == len(base)


def test_quick_support_kernel_matches_the_oracle():
    """The fast validation's supports, kernel against numpy, on the candidates of a few patches and
    on seeds moved off their edges (supports between 0 and 1, both polarities), at two thresholds."""
    from vision.ellipse.grouping import Candidate
    from vision.ellipse.validation import quick_supports

    config = DetectorConfig()
    rng = np.random.default_rng(21)
    values = []
    for image in _patches(4):
        data, contrast, arcs = _stages(image, config)
        candidates = group_and_fit(arcs, config, data.shape)
        moved = []
        for c in candidates:
            e = c.ellipse
            shifted = EllipseParameters((e.center[0] + float(rng.normal(0, 2)), e.center[1] + float(rng.normal(0, 2))), e.major, e.minor, e.angle)
            polarity = Polarity.BRIGHT_INSIDE if c.polarity is Polarity.DARK_INSIDE else Polarity.DARK_INSIDE
            moved.append(Candidate(ellipse_to_conic(shifted), shifted, polarity if rng.uniform() < 0.3 else c.polarity, c.arcs, c.points, c.coverage, c.rms))
        for threshold in (0.15 * contrast, 0.5 * contrast):
            fast = quick_supports(data, candidates + moved, config, threshold)
            assert fast == oracle.quick_supports(data, candidates + moved, config, threshold)
            values += fast
    assert min(values) < 0.5 and max(values) == 1.0


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**16), noise=st.floats(0.0, 0.5), n=st.integers(1, 60))
def test_span_kernel_matches_the_oracle(seed, noise, n):
    """Yuen's span of arcs of random ellipses (extents 5-350 deg, points and tangents perturbed,
    some inward normals flipped: the turn fallback too), kernel against plain Python floats."""
    from vision.ellipse.span import span_angles

    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(n):
        a, b = rng.uniform(3, 80), rng.uniform(2, 80)
        start, extent = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(5, 350))
        theta = start + np.array([0.0, 0.5, 1.0]) * extent
        points = np.column_stack([a * np.cos(theta), b * np.sin(theta)]) + rng.normal(0, noise, (3, 2))
        tangents = np.column_stack([-a * np.sin(theta), b * np.cos(theta)]) + rng.normal(0, noise / 10, (3, 2))
        tangents /= np.linalg.norm(tangents, axis=1)[:, None]
        inward = -points[1] / np.linalg.norm(points[1]) * (1 if rng.uniform() < 0.8 else -1)
        rows.append((points, tangents, inward))
    first, middle, last = (np.array([r[0][k] for r in rows]) for k in range(3))
    tangents = tuple(np.array([r[1][k] for r in rows]) for k in range(3))
    inward = np.array([r[2] for r in rows])
    assert span_angles(first, middle, last, tangents, inward) == oracle.span_angles(first, middle, last, tangents, inward)


def test_squared_sampson_kernel_is_the_einsum_formulation():
    """The detector's output residuals: the kernel against the stacked einsum it replaced (equal to
    the bit with this numpy; the tolerance allows another summation order of einsum's dot)."""
    rng = np.random.default_rng(13)
    counts = rng.integers(0, 300, 60)
    points = rng.uniform(-10, 1100, (int(counts.sum()), 2))
    owner = np.repeat(np.arange(len(counts)), counts)
    conics = np.array([ellipse_to_conic(EllipseParameters((float(rng.uniform(0, 1000)), float(rng.uniform(0, 700))), float(a), float(a * rng.uniform(0.2, 1)),
                                                          float(rng.uniform(0, np.pi)))) for a in rng.uniform(3, 200, len(counts))])
    h = np.column_stack([points, np.ones(len(points))])
    hC = np.einsum("ni,nij->nj", h, conics[owner])
    expected = (np.einsum("nj,nj->n", hC, h) / np.maximum(2.0 * np.hypot(hC[:, 0], hC[:, 1]), 1e-300)) ** 2
    np.testing.assert_allclose(kernels.squared_sampson(points, owner, conics), expected, rtol=1e-13, atol=0)


def test_chain_kernel_matches_raster_scans():
    """chain_segments (edge pixels listed once) gives the segments of two raster scans of the map,
    in the same order, on Canny maps of patches and on random sparse and dense maps."""
    rng = np.random.default_rng(17)
    maps = [cv2.Canny(image, 40, 80, L2gradient=True) for image in _patches(3)]
    maps += [(rng.uniform(size=(int(rng.integers(3, 60)), int(rng.integers(3, 60)))) < rng.uniform(0.02, 0.5)).astype(np.uint8) * 255 for _ in range(12)]
    for edges in maps:
        for tolerance in (0.5, 1.0, 2.0):
            np.testing.assert_array_equal(kernels.chain_segments(edges, tolerance), oracle.chain_segments(edges, tolerance))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16), n=st.integers(0, 300), m=st.integers(0, 300), spread=st.floats(5.0, 400.0))
def test_pairs_within_is_the_kd_tree_query(seed, n, m, spread):
    """The linking's candidate pairs: every (end, start) within the end's own reach, in (i, j)
    order, as a KD-tree's query ball gives them (reaches from 4 px to a quarter of long segments,
    points on and off the grid's cells)."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    ends, starts = rng.uniform(-1, spread, (n, 2)), rng.uniform(-1, spread, (m, 2))
    if n and m and rng.uniform() < 0.5:  # a few starts exactly on ends, or at exactly the reach
        k = min(n, m, 5)
        starts[:k] = ends[:k] + np.array([4.0, 0.0]) * (rng.uniform() < 0.5)
    reach = np.maximum(4.0, 0.25 * rng.exponential(10.0, n))
    i, j = kernels.pairs_within(ends, starts, reach, 4.0)
    expected = []
    if n and m:
        tree = cKDTree(starts)
        expected = [(a, b) for a in range(n) for b in sorted(tree.query_ball_point(ends[a], reach[a]))]
    assert list(zip(i.tolist(), j.tolist())) == expected


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**16), n=st.sampled_from([1, 2, 5, 40, 64, 65, 150, 260]), dim=st.sampled_from([2, 4]),
    clusters=st.integers(1, 12), spread=st.floats(0.05, 1.5), bandwidth=st.floats(0.3, 2.0),
)
def test_mean_shift_kernel_gives_the_oracle_labels(seed, n, dim, clusters, spread, bandwidth):
    """The compiled mean shift labels as the numpy/KD-tree oracle, on clustered clouds of both
    sides of the oracle's switch from all distances to a KD-tree (64 points), with ties: repeated
    points and points on a grid one bandwidth apart."""
    from vision.ellipse.clustering import mean_shift

    rng = np.random.default_rng(seed)
    centres = rng.uniform(-5.0, 5.0, (clusters, dim))
    points = centres[rng.integers(0, clusters, n)] + rng.normal(0.0, spread, (n, dim))
    points[: n // 5] = np.round(points[: n // 5] / bandwidth) * bandwidth  # exact grid distances
    points[n // 5 : n // 4] = points[: n // 4 - n // 5]  # duplicates
    labels = mean_shift(points, bandwidth)
    np.testing.assert_array_equal(labels, oracle.mean_shift(points, bandwidth))
    assert labels.dtype.kind == "i" and len(labels) == n
