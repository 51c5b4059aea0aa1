"""The ellipse detector's speed, an older revision against this tree, run alternately in the same minutes.

On a shared machine a CPU time measured an hour apart says more about the neighbours than about the
code, so a speed-up is quoted as the ratio of two trees measured in turns: each round runs the old
tree and this one (the order alternating between rounds) in fresh processes on the same images.
Sets: the real photographs of ``--data`` (general preset), rendered whole frames shrunk to 676x380
(frame preset; two per flight) and the synthetic marker patches (marker preset), built once by
bench_ellipse.py's own set builders and handed to both trees. Per tree and set: CPU ms per image
(median over images, single runs after a warm-up that loads or compiles numba's kernels), minor
page faults per image, the stage table of bench_ellipse.py's ``stage_profile`` (each image's
fastest of 3), and the detections themselves, compared between the trees and scored.

    .venv/bin/python benchmarks/ellipse_interleaved.py --data DIR --old REV [--rounds 3]

Writes ``benchmarks/results/ellipse_interleaved.json`` (docs/results.md, "Ellipse detector: old
against new").
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "ellipse_interleaved.json"
SETS = (("real_photographs", "general"), ("rendered_full", "frame"), ("synthetic_patches", "marker"))
PACKAGES = ("fgloc", "vision", "evaluation", "factors")


def child(root: Path, sets_file: Path, out: Path) -> None:
    """Measure the tree at ``root`` (its packages imported first, so the bench helpers imported
    after them run on that tree's detector)."""
    sys.path.insert(0, str(root))
    import importlib

    for name in PACKAGES:
        importlib.import_module(name)
    import resource
    import time

    import cv2
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(1)
    threadpool_limits(1)
    from vision import DetectorConfig, Preset, detect_ellipses

    sys.path.insert(1, str(ROOT / "benchmarks"))
    from bench_ellipse import stage_profile  # noqa: E402  (on the packages imported above)

    data = np.load(sets_file)
    report, detections = {}, {}
    for name, preset in SETS:
        images = [data[k] for k in sorted(k for k in data.files if k.startswith(f"{name}/"))]
        if not images:
            continue
        config = DetectorConfig.preset(Preset(preset))
        detect_ellipses(images[0], config=config)  # (numba's first call loads or compiles)
        cpu, faults = [], []
        for k, image in enumerate(images):
            before, start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt, time.process_time()
            found = detect_ellipses(image, config=config)
            cpu.append(time.process_time() - start)
            faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
            detections[f"{name}/{k:04d}"] = np.array([e.conic for e in found]).reshape(-1, 3, 3)
        report[name] = {"preset": preset, "images": len(images), "cpu_median_ms": 1e3 * float(np.median(cpu)), "cpu_mean_ms": 1e3 * float(np.mean(cpu)),
                        "minor_faults_per_image": float(np.mean(faults)), "stages_cpu_ms": stage_profile([{"image": i} for i in images], config)}
    np.savez(out.with_suffix(".npz"), **detections)
    out.write_text(json.dumps(report))


def _build_sets(data: Path, path: Path) -> dict[str, list[dict]]:
    from bench_ellipse import real_sets, rendered_sets, synthetic_sets

    # (the rendered frames of bench_ellipse.py's quick run: two per flight)
    sets = {**real_sets(data), **rendered_sets(True), **synthetic_sets(False)}
    arrays = {f"{name}/{k:04d}": item["image"] for name, _ in SETS for k, item in enumerate(sets.get(name, []))}
    np.savez(path, **arrays)
    return sets


def _score(items: list[dict], conics: list[np.ndarray]) -> dict:
    from evaluation.ellipse_metrics import DetectionScore, score_image

    score = DetectionScore()
    for item, found in zip(items, conics):
        score_image(score, list(found), list(item["truth"]), list(item["care"]), 0.0)
    s = score.summary()
    return {"precision": s["precision"], "recall": s["recall"], "f_measure": s["f_measure"], "center_error_median": s["center_error_median"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="folder of real photographs with ground truth (images/, ground_truth/)")
    parser.add_argument("--old", required=True, help="git revision of the older tree")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--child", nargs=3, metavar=("ROOT", "SETS", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(*(Path(a) for a in args.child))
        return
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from provenance import provenance

    started = provenance()
    old_commit = subprocess.run(["git", "rev-parse", "--short", args.old], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    runs: dict[str, list[dict]] = {"old": [], "new": []}
    loads = []
    # (the old tree is exported once per commit under the system's temporary folder and kept, with
    # numba's cache of its kernels: a fresh export would compile them in every run)
    old_root = Path(tempfile.gettempdir()) / f"fgloc-ellipse-old-{old_commit}"
    if not (old_root / "vision").is_dir():
        old_root.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "archive", args.old], cwd=ROOT, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(old_root)], input=archive, check=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sets = _build_sets(args.data, tmp / "sets.npz")
        roots = {"old": old_root, "new": ROOT}
        detections: dict[str, dict] = {}
        for r in range(args.rounds):
            for tree in (("old", "new") if r % 2 == 0 else ("new", "old")):
                out = tmp / f"{tree}{r}.json"
                loads.append(os.getloadavg()[0])
                subprocess.run([sys.executable, __file__, "--data", str(args.data), "--old", args.old, "--child", str(roots[tree]), str(tmp / "sets.npz"), str(out)],
                               check=True)
                runs[tree].append(json.loads(out.read_text()))
                with np.load(out.with_suffix(".npz")) as found:
                    detections[tree] = {k: found[k] for k in found.files}
                print(f"round {r + 1} {tree}: " + "  ".join(f"{s} {v['cpu_median_ms']:.1f} ms" for s, v in runs[tree][-1].items()), flush=True)
    result: dict = {"old_commit": old_commit, "rounds": args.rounds, "load_average_at_each_run": loads, "cores": os.cpu_count(), "sets": {}}
    for name, preset in SETS:
        if name not in runs["new"][0]:
            continue
        keys = sorted(k for k in detections["new"] if k.startswith(f"{name}/"))
        same = sum(np.array_equal(detections["old"][k], detections["new"][k]) for k in keys)
        entry = {"preset": preset, "images": runs["new"][0][name]["images"], "identical_images": int(same),
                 "score": {tree: _score(sets[name], [detections[tree][k] for k in keys]) for tree in ("old", "new")}}
        for tree in ("old", "new"):
            per_round = [run[name] for run in runs[tree]]
            entry[tree] = {"cpu_median_ms": [p["cpu_median_ms"] for p in per_round], "minor_faults_per_image": [p["minor_faults_per_image"] for p in per_round],
                           "stages_cpu_ms": {stage: float(np.mean([p["stages_cpu_ms"][stage] for p in per_round])) for stage in per_round[0]["stages_cpu_ms"]}}
        entry["ratio_cpu_median"] = float(np.median(entry["new"]["cpu_median_ms"]) / np.median(entry["old"]["cpu_median_ms"]))
        entry["ratio_stage_total"] = entry["new"]["stages_cpu_ms"]["total"] / entry["old"]["stages_cpu_ms"]["total"]
        result["sets"][name] = entry
        print(f"{name} ({preset}): old {np.median(entry['old']['cpu_median_ms']):.1f} ms, new {np.median(entry['new']['cpu_median_ms']):.1f} ms "
              f"(x{entry['ratio_cpu_median']:.2f}); stage totals {entry['old']['stages_cpu_ms']['total']:.1f} -> {entry['new']['stages_cpu_ms']['total']:.1f} ms; "
              f"identical detections on {same}/{len(keys)} images; F old {entry['score']['old']['f_measure']:.3f} new {entry['score']['new']['f_measure']:.3f}")
    result["provenance"] = started
    from fgloc.base.atomic import atomic_write_text  # here, not at the top: children import another tree's fgloc

    atomic_write_text(RESULTS, json.dumps(result, indent=2) + "\n")
    print(f"wrote {RESULTS.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
