"""Benchmark of the arc-based ellipse detector (vision.ellipse) against OpenCV contrib's detectors.

Sets (seeded, regenerated each run):
- ``synthetic_patches``: 200x200 marker patches (tilt 0-60 deg, rope occlusion, blur, noise, JPEG,
  textured ground, capsule-shaped bird body) plus marker-free patches;
- ``rendered_patches``: 200x200 crops around the markers of frames from fgloc.sim.render (when the
  renderer is importable), truth conics mapped to raw patch pixels;
- ``full_synthetic`` and ``rendered_full``: full 676x380 frames;
- ``real_photographs`` (with ``--data DIR``): real 1024x768 photographs of printed disc and ring
  patterns with published ground truth (evaluation/ellipse_dataset.py reads them), every truth
  ellipse a target; the ring photographs also score ring pairing (the truth's concentric outer and
  inner edges found as one detected pair).
A ring counts as a target when at least 40 % of it is visible (not under the rope), its
semi-minor axis is >= 3 px and, in crops, at least 60 % of it is inside; others are "don't care". Scores: precision / recall / F at IoU >= 0.8, centre error of matches,
time per image (wall and process CPU, one thread for OpenCV and BLAS; the machine is shared, wall
times are noisy).

The patch sets are saved to ``.peers/ellipse_patchset.npz`` for ``benchmarks/peers_ellipse.py``
(run by ``make peers`` in its own environment); ``--score-peers`` scores the detections it wrote
and merges them into ``benchmarks/results/ellipse.json``.

    .venv/bin/python benchmarks/bench_ellipse.py [--quick] [--stages] [--data DIR]
    make peers [ELSDC_DATA=DIR]

``--stages`` also prints the detector's CPU time per stage (mean ms per image) on the patch sets
and, with ``--data``, of the general preset on the real photographs (stored in the JSON).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from evaluation.ellipse_dataset import load_truth_images, truth_rings  # noqa: E402
from evaluation.ellipse_metrics import DetectionScore, ellipse_overlap, score_image  # noqa: E402
from evaluation.ellipse_synth import PatchSettings, random_full_image, random_marker_patch  # noqa: E402
from fgloc.base.geometry.conics import conic_to_ellipse, fit_ellipse, sample_ellipse  # noqa: E402
from vision import DetectorConfig, Preset, detect_ellipses, pair_rings  # noqa: E402
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

RESULTS = ROOT / "benchmarks" / "results" / "ellipse.json"
PATCHSET = ROOT / ".peers" / "ellipse_patchset.npz"
PEER_DETECTIONS = ROOT / ".peers" / "ellipse_peer_detections.npz"
MIN_VISIBLE = 0.4
MIN_SEMI_MINOR = 3.0
MIN_INSIDE = 0.6  # of a ring's perimeter inside a crop (DetectorConfig.min_inside_fraction)


def _care(conic: np.ndarray, visible: float) -> bool:
    return visible >= MIN_VISIBLE and conic_to_ellipse(conic).minor >= MIN_SEMI_MINOR


def synthetic_sets(quick: bool) -> dict[str, list[dict]]:
    rng = np.random.default_rng(2026)
    n_patches, n_empty, n_full = (40, 10, 4) if quick else (150, 30, 15)
    patches = []
    for k in range(n_patches + n_empty):
        p = random_marker_patch(rng, PatchSettings(marker=k < n_patches))
        patches.append({"image": p.image, "truth": [t.conic for t in p.truth], "care": [_care(t.conic, t.visible) for t in p.truth]})
    full = []
    for _ in range(n_full):
        f = random_full_image(rng)
        full.append({"image": f.image, "truth": [t.conic for t in f.truth], "care": [_care(t.conic, t.visible) for t in f.truth]})
    return {"synthetic_patches": patches, "full_synthetic": full}


def _raw_conic(conic_undistorted: np.ndarray, camera, scale: float, dx: float, dy: float) -> np.ndarray:
    """A truth conic (undistorted full-image px) as a conic in raw pixels of a crop / rescaled image:
    distort points of it and refit (the distorted image of a small ellipse is an ellipse to far below
    0.01 px)."""
    points = sample_ellipse(conic_to_ellipse(conic_undistorted), np.linspace(0, 2 * np.pi, 256, endpoint=False))
    raw = camera.distort_pixels(points)
    raw = (raw + 0.5) * scale - 0.5 - np.array([dx, dy])
    return fit_ellipse(raw)


def _inside_fraction(conic: np.ndarray, width: int, height: int) -> float:
    points = sample_ellipse(conic_to_ellipse(conic), np.linspace(0, 2 * np.pi, 360, endpoint=False))
    inside = (points[:, 0] >= 1) & (points[:, 0] <= width - 2) & (points[:, 1] >= 1) & (points[:, 1] <= height - 2)
    return float(np.mean(inside))


def rendered_sets(quick: bool) -> dict[str, list[dict]]:
    """Marker patches and downscaled full frames from the project's renderer, when it is there."""
    try:
        from fgloc.sim import simulate
        from fgloc.sim.render import Scene, render_frame
    except ImportError as error:  # the renderer has not landed in this checkout
        print(f"rendered sets skipped: {error}")
        return {}
    patches, full, undistorted = [], [], []
    runs = [("flight1", 11), ("flight2", 12), ("flight3", 13)]
    frames_per_run = 2 if quick else 5
    for name, seed in runs:
        simulation = simulate(name, seed=seed, duration=12.0)
        scene = Scene.from_seed(seed)
        camera = simulation.world.config.camera.model
        times = simulation.flight.frames.t
        for t in np.linspace(times[20], times[-20], frames_per_run):
            frame = render_frame(simulation.world, scene, float(t))
            gray = frame.image if frame.image.ndim == 2 else cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY)
            h, w = gray.shape
            for marker in sorted({r.marker for r in frame.rings}):
                rings = [r for r in frame.rings if r.marker == marker]
                cu, cv = rings[0].center_raw
                x0 = int(np.clip(round(cu) - 100, 0, w - 200))
                y0 = int(np.clip(round(cv) - 100, 0, h - 200))
                patch = gray[y0 : y0 + 200, x0 : x0 + 200].copy()
                # every ring in the crop is truth (a neighbour marker too), its visibility including
                # the part cut off by the crop
                truth = [_raw_conic(r.conic, camera, 1.0, x0, y0) for r in frame.rings]
                care = [_care(c, r.score) and _inside_fraction(c, 200, 200) >= MIN_INSIDE for c, r in zip(truth, frame.rings)]
                patches.append({"image": patch, "truth": truth, "care": care})
                undistorted.append({"frame": gray, "roi": (x0, y0, 200, 200), "camera": camera, "truth": [r.conic for r in frame.rings], "care": care})
            small = cv2.resize(gray, (676, 380), interpolation=cv2.INTER_AREA)
            scale = 676.0 / w
            truth = [_raw_conic(r.conic, camera, scale, 0.0, 0.0) for r in frame.rings]
            full.append({"image": small, "truth": truth, "care": [_care(c, r.score) for c, r in zip(truth, frame.rings)]})
    return {"rendered_patches": patches, "rendered_full": full, "rendered_roi_camera": undistorted}


def real_sets(data: Path) -> dict[str, list[dict]]:
    """The real photographs of ``data`` (every truth ellipse a target)."""
    items = []
    for photo in load_truth_images(data):
        items.append({"image": photo.image, "truth": photo.truth, "care": [True] * len(photo.truth), "name": photo.name})
    return {"real_photographs": items}


def _matches(detections: list[np.ndarray], truths: list[np.ndarray]) -> dict[int, int]:
    """Truth index -> detection index, one-to-one, greedy by overlap >= 0.8 (as score_image)."""
    overlaps = np.array([[ellipse_overlap(d, t) for t in truths] for d in detections]).reshape(len(detections), len(truths))
    used_d, found = set(), {}
    for flat in np.argsort(-overlaps, axis=None):
        i, j = np.unravel_index(flat, overlaps.shape)
        if overlaps[i, j] < 0.8:
            break
        if i not in used_d and j not in found:
            used_d.add(int(i))
            found[int(j)] = int(i)
    return found


def ring_pairing(items: list[dict], config: DetectorConfig) -> dict:
    """Rings of the truth (concentric outer/inner truth ellipses, :func:`truth_rings`) found as one
    pair of :func:`vision.pair_rings`: both edges matched and paired with each other. Also the
    centre agreement of the detected pairs (outer to inner centre, px) and how far the pair's
    mean centre is from the truth's."""
    rings = paired = 0
    agreement, offset = [], []
    for item in items:
        found = detect_ellipses(item["image"], config=config)
        match = _matches([e.conic for e in found], list(item["truth"]))
        partner = {}
        for pair in pair_rings(found):
            partner[id(pair.outer)] = pair.inner
            agreement.append(pair.center_distance)
        for outer, inner in truth_rings(list(item["truth"])):
            rings += 1
            if outer in match and inner in match and partner.get(id(found[match[outer]])) is found[match[inner]]:
                paired += 1
                o, n = found[match[outer]], found[match[inner]]
                truth_centre = np.mean([conic_to_ellipse(item["truth"][k]).center for k in (outer, inner)], axis=0)
                offset.append(float(np.hypot(*(0.5 * (np.array(o.center) + np.array(n.center)) - truth_centre))))
    return {
        "truth_rings": rings, "found_as_pairs": paired, "share": paired / rings if rings else float("nan"),
        "pairs_detected": len(agreement),
        "center_agreement_median": float(np.median(agreement)) if agreement else float("nan"),
        "center_agreement_p90": float(np.percentile(agreement, 90)) if agreement else float("nan"),
        "pair_center_error_median": float(np.median(offset)) if offset else float("nan"),
    }


GENERAL = DetectorConfig.preset(Preset.GENERAL)


def run_fgloc(items: list[dict], config: DetectorConfig = DetectorConfig()) -> dict:
    score = DetectionScore()
    cpu = []
    for k, item in enumerate([items[0], *items]):  # (the first image twice: numba's first call loads or compiles)
        start, start_cpu = time.perf_counter(), time.process_time()
        if "frame" in item:
            found = detect_ellipses(item["frame"], roi=item["roi"], camera=item["camera"], config=config)
        else:
            found = detect_ellipses(item["image"], config=config)
        seconds = time.perf_counter() - start
        if k == 0:
            continue
        cpu.append(time.process_time() - start_cpu)
        score_image(score, [e.conic for e in found], item["truth"], item["care"], seconds)
    summary = score.summary()
    summary["cpu_median_ms"] = float(np.median(cpu) * 1e3)
    summary["images"] = len(items)
    return summary


# Stages of vision.ellipse.detector.detect_ellipses, timed where the detector calls them.
STAGES = (
    "prepare_image", "edge_segments", "analyse_segments", "link_arcs", "group_and_fit", "cluster_candidates", "quick_supports",
    "refine_ellipses", "validate_all", "search_partners", "_outputs", "_ring_filter",
)


def stage_profile(items: list[dict], config: DetectorConfig = DetectorConfig()) -> dict[str, float]:
    """Mean process CPU time (ms per image) of each detector stage, and of the whole call
    (``total``; ``other`` is what no stage covers), each image's fastest of three runs (the
    machine is shared: the minimum is the least disturbed). The stage functions are wrapped in the
    detector's namespace for the measurement only."""
    from vision.ellipse import detector

    spent: dict[str, float] = {}

    def timed(name: str, function):
        def wrapper(*args, **kwargs):
            start = time.process_time()
            try:
                return function(*args, **kwargs)
            finally:
                spent[name] = spent.get(name, 0.0) + time.process_time() - start

        return wrapper

    originals = {name: getattr(detector, name) for name in STAGES}
    sums = dict.fromkeys((*STAGES, "other", "total"), 0.0)
    try:
        for name, function in originals.items():
            setattr(detector, name, timed(name, function))
        for item in items:
            best: tuple[float, dict[str, float]] | None = None
            for _ in range(3):
                spent.clear()
                start = time.process_time()
                if "frame" in item:
                    detector.detect_ellipses(item["frame"], roi=item["roi"], camera=item["camera"], config=config)
                else:
                    detector.detect_ellipses(item["image"], config=config)
                total = time.process_time() - start
                if best is None or total < best[0]:
                    best = (total, dict(spent))
            for name in STAGES:
                sums[name] += best[1].get(name, 0.0)
            sums["total"] += best[0]
            sums["other"] += best[0] - sum(best[1].values())
    finally:
        for name, function in originals.items():
            setattr(detector, name, function)
    return {name: 1e3 * value / max(len(items), 1) for name, value in sums.items()}


def save_patchset(sets: dict[str, list[dict]]) -> None:
    arrays = {}
    for name, items in sets.items():
        if items and "frame" in items[0]:
            continue  # the peers have no camera model: raw images only
        for k, item in enumerate(items):
            arrays[f"{name}/{k:04d}/image"] = item["image"]
            arrays[f"{name}/{k:04d}/truth"] = np.array(item["truth"]).reshape(-1, 3, 3)
            arrays[f"{name}/{k:04d}/care"] = np.array(item["care"], bool)
    PATCHSET.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(PATCHSET, **arrays)


def load_patchset() -> dict[str, list[dict]]:
    data = np.load(PATCHSET)
    sets: dict[str, dict[int, dict]] = {}
    for key in data.files:
        name, index, field = key.split("/")
        sets.setdefault(name, {}).setdefault(int(index), {})[field] = data[key]
    return {name: [items[k] for k in sorted(items)] for name, items in sets.items()}


def score_peers(data: Path | None = None) -> dict:
    """Score the detections peers_ellipse.py wrote (conics per image, times) with the same metrics
    (the real photographs of ``data`` too, which the peers read from there)."""
    sets = load_patchset()
    if data is not None:
        sets.update(real_sets(data))
    detections = np.load(PEER_DETECTIONS)
    results: dict[str, dict] = {}
    for name, items in sets.items():
        for peer in ("edge_drawing", "find_ellipses"):
            if f"{peer}/{name}/0000/conics" not in detections.files:
                continue
            score = DetectionScore()
            cpu = []
            for k, item in enumerate(items):
                conics = detections[f"{peer}/{name}/{k:04d}/conics"].reshape(-1, 3, 3)
                wall, cpu_s = detections[f"{peer}/{name}/{k:04d}/time"]
                cpu.append(cpu_s)
                score_image(score, list(conics), list(item["truth"]), list(item["care"]), float(wall))
            summary = score.summary()
            summary["cpu_median_ms"] = float(np.median(cpu) * 1e3)
            summary["images"] = len(items)
            results.setdefault(name, {})[peer] = summary
    return results


def print_table(results: dict) -> None:
    header = f"{'set':22s} {'detector':16s} {'imgs':>5s} {'P':>6s} {'R':>6s} {'F':>6s} {'ctr med px':>10s} {'ctr p90':>8s} {'ms wall':>8s} {'ms cpu':>7s}"
    print(header)
    print("-" * len(header))
    for name, by_detector in results.items():
        for detector, s in by_detector.items():
            print(
                f"{name:22s} {detector:16s} {s['images']:5d} {s['precision']:6.3f} {s['recall']:6.3f} {s['f_measure']:6.3f} "
                f"{s['center_error_median']:10.3f} {s['center_error_p90']:8.3f} {s['time_median_ms']:8.1f} {s['cpu_median_ms']:7.1f}"
            )


def _write(results: dict, previous: dict | None = None, extra: dict | None = None, record: dict | None = None) -> None:
    """Write the results JSON (``record``: the provenance taken when the measurement started, so a
    long run names the code it measured)."""
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    tmp = RESULTS.with_suffix(".json.tmp")
    meta = {"overlap_threshold": 0.8, "min_visible": MIN_VISIBLE, "min_semi_minor": MIN_SEMI_MINOR, "min_inside": MIN_INSIDE}
    tmp.write_text(json.dumps({"sets": results, **meta, **(extra or {}), "provenance": record or provenance(previous)}, indent=2))
    tmp.replace(RESULTS)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer images")
    parser.add_argument("--score-peers", action="store_true", help="merge the peers' detections into the results")
    parser.add_argument("--stages", action="store_true", help="also print the CPU time per detector stage on the patch sets")
    parser.add_argument("--data", type=Path, default=None, help="folder of real photographs with ground truth (images/, ground_truth/)")
    args = parser.parse_args()
    # CPU time of one thread (OpenCV and BLAS would otherwise spread work over the shared cores)
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(1)
    threadpool_limits(1)
    if args.score_peers:
        earlier = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
        results = earlier.get("sets", {})
        for name, peers in score_peers(args.data).items():
            results.setdefault(name, {}).update(peers)
        kept = {k: v for k, v in earlier.items() if k in ("ring_pairing", "stages_cpu_ms", "load_average")}
        _write(results, earlier.get("provenance"), extra=kept)  # fgloc's rows were measured at the earlier write
        print_table(results)
        return
    started = provenance()
    load_at_start = os.getloadavg()  # (the CPU times below grow with the machine's load: recorded beside them)
    sets = synthetic_sets(args.quick)
    sets.update(rendered_sets(args.quick))
    save_patchset(sets)
    if args.data is not None:
        sets.update(real_sets(args.data))
    results = {}
    extra: dict[str, dict] = {}
    for name, items in sets.items():
        if items:
            results[name] = {"fgloc": run_fgloc(items)}
            if "full" in name:  # whole frames: markers only ~5 px across, LSD on the 2x image
                results[name]["fgloc_upsample2"] = run_fgloc(items, DetectorConfig(lsd_upsample=2, min_segment_length=1.75))
            if "full" in name or name == "real_photographs":
                results[name]["fgloc_general"] = run_fgloc(items, GENERAL)
            if "full" in name:
                results[name]["fgloc_frame"] = run_fgloc(items, DetectorConfig.preset(Preset.FRAME))
    if args.data is not None:
        rings = [item for item in sets["real_photographs"] if item["name"].startswith("ring")]
        extra["ring_pairing"] = {"images": len(rings), "fgloc_general": ring_pairing(rings, GENERAL), "fgloc": ring_pairing(rings, DetectorConfig())}
    if RESULTS.exists():  # keep the peers' rows of an earlier `make peers`
        old = json.loads(RESULTS.read_text()).get("sets", {})
        for name in results:
            for detector, summary in old.get(name, {}).items():
                if not detector.startswith("fgloc"):
                    results[name].setdefault(detector, summary)
    if args.stages:
        print("\nCPU ms per image by stage (mean over images of each one's fastest of 3 runs)")
        profiles = {}
        for name, preset in (("rendered_patches", Preset.MARKER), ("synthetic_patches", Preset.MARKER), ("real_photographs", Preset.GENERAL),
                             ("rendered_full", Preset.FRAME)):
            if sets.get(name):
                profiles[f"{name}/{preset.value}"] = profile = stage_profile(sets[name], DetectorConfig.preset(preset))
                print(f"{name} ({preset.value}): " + "  ".join(f"{stage} {ms:.2f}" for stage, ms in profile.items()))
        extra["stages_cpu_ms"] = profiles
    extra["load_average"] = {"start": list(load_at_start), "end": list(os.getloadavg()), "cores": os.cpu_count()}
    _write(results, extra=extra, record=started)
    print_table(results)
    if "ring_pairing" in extra:
        for detector, r in extra["ring_pairing"].items():
            if isinstance(r, dict):
                print(f"ring photographs, {detector}: {r['found_as_pairs']}/{r['truth_rings']} rings found as pairs ({100 * r['share']:.1f} %), "
                      f"outer/inner centre agreement median {r['center_agreement_median']:.3f} px, p90 {r['center_agreement_p90']:.3f} px")
    print(f"wrote {RESULTS.relative_to(ROOT)}; patch set for the peers in {PATCHSET.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
