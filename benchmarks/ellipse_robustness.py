"""The general preset, untuned, on degraded versions of the real photographs (issue 15: "it works on
their photographs without tuning").

Each of the real photographs of ``--data`` is degraded in one way at a time (Gaussian blur, additive
Gaussian noise, contrast reduced about the mean gray, JPEG compression, the image halved), the truth
mapped where the geometry changes (halving: pixel-centre coordinates u' = (u + 0.5) / 2 - 0.5), and
detected with ``DetectorConfig.preset(Preset.GENERAL)`` as it is. Scores as bench_ellipse.py's
(area IoU >= 0.8, every truth ellipse a target); the noise is seeded.

    .venv/bin/python benchmarks/ellipse_robustness.py --data DIR

Writes ``benchmarks/results/ellipse_robustness.json`` (docs/results.md, "Ellipse detector on
degraded photographs").
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_ellipse import real_sets  # noqa: E402
from evaluation.ellipse_metrics import DetectionScore, score_image  # noqa: E402
from fgloc.base.atomic import atomic_write_text  # noqa: E402
from fgloc.base.geometry.conics import EllipseParameters, conic_to_ellipse, ellipse_to_conic  # noqa: E402
from provenance import provenance  # noqa: E402
from vision import DetectorConfig, Preset, detect_ellipses  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "ellipse_robustness.json"


@dataclass(frozen=True)
class Degradation:
    """One way of degrading a photograph: ``kind`` and its strength ``level`` (its unit in ``unit``)."""

    kind: str
    level: float
    unit: str

    @property
    def label(self) -> str:
        return "original" if self.kind == "none" else f"{self.kind} {self.level:g}{self.unit}"


DEGRADATIONS = (
    Degradation("none", 0, ""),
    Degradation("blur", 1.0, " px"), Degradation("blur", 2.0, " px"), Degradation("blur", 3.0, " px"),
    Degradation("noise", 5.0, " gray levels"), Degradation("noise", 10.0, " gray levels"), Degradation("noise", 20.0, " gray levels"),
    Degradation("contrast", 0.5, "x"), Degradation("contrast", 0.25, "x"), Degradation("contrast", 0.1, "x"),
    Degradation("jpeg", 50, " quality"), Degradation("jpeg", 20, " quality"),
    Degradation("halved", 0.5, "x"),
)


def degrade(image: np.ndarray, truth: list[np.ndarray], d: Degradation, rng: np.random.Generator) -> tuple[np.ndarray, list[np.ndarray]]:
    """The degraded 8-bit image and its truth conics."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if d.kind == "none":
        return gray, truth
    if d.kind == "blur":
        return cv2.GaussianBlur(gray, (0, 0), d.level), truth
    if d.kind == "noise":
        return np.clip(np.round(gray + rng.normal(0.0, d.level, gray.shape)), 0, 255).astype(np.uint8), truth
    if d.kind == "contrast":
        mean = float(gray.mean())
        return np.clip(np.round(mean + d.level * (gray.astype(np.float64) - mean)), 0, 255).astype(np.uint8), truth
    if d.kind == "jpeg":
        ok, encoded = cv2.imencode(".jpg", gray, [cv2.IMWRITE_JPEG_QUALITY, int(d.level)])
        return cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE), truth
    if d.kind == "halved":
        small = cv2.resize(gray, None, fx=d.level, fy=d.level, interpolation=cv2.INTER_AREA)
        mapped = []
        for conic in truth:
            e = conic_to_ellipse(conic)
            center = ((e.center[0] + 0.5) * d.level - 0.5, (e.center[1] + 0.5) * d.level - 0.5)
            mapped.append(ellipse_to_conic(EllipseParameters(center, e.major * d.level, e.minor * d.level, e.angle)))
        return small, mapped
    raise ValueError(f"unknown degradation {d.kind!r}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="folder of real photographs with ground truth (images/, ground_truth/)")
    args = parser.parse_args()
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(1)
    threadpool_limits(1)
    started = provenance()
    load_at_start = os.getloadavg()
    items = real_sets(args.data)["real_photographs"]
    config = DetectorConfig.preset(Preset.GENERAL)
    detect_ellipses(items[0]["image"], config=config)  # (numba's first call loads or compiles)
    rows = []
    for d in DEGRADATIONS:
        rng = np.random.default_rng(15)
        by_kind = {"all": DetectionScore(), "circle": DetectionScore(), "ring": DetectionScore()}
        cpu = []
        for item in items:
            image, truth = degrade(item["image"], list(item["truth"]), d, rng)
            start = time.process_time()
            found = detect_ellipses(image, config=config)
            cpu.append(time.process_time() - start)
            for key in ("all", "ring" if item["name"].startswith("ring") else "circle"):
                score_image(by_kind[key], [e.conic for e in found], truth, [True] * len(truth), 0.0)
        row = {"degradation": d.label, "kind": d.kind, "level": d.level, "cpu_median_ms": 1e3 * float(np.median(cpu)), "images": len(items)}
        for key, score in by_kind.items():
            s = score.summary()
            row[key] = {k: s[k] for k in ("precision", "recall", "f_measure", "center_error_median")}
        rows.append(row)
        print(f"{d.label:26s} F {row['all']['f_measure']:.3f} (P {row['all']['precision']:.3f} R {row['all']['recall']:.3f}; discs {row['circle']['f_measure']:.3f}, "
              f"rings {row['ring']['f_measure']:.3f}) centre err {row['all']['center_error_median']:.3f} px, {row['cpu_median_ms']:.1f} ms", flush=True)
    out = {"rows": rows, "load_average": {"start": list(load_at_start), "end": list(os.getloadavg()), "cores": os.cpu_count()}, "provenance": started}
    atomic_write_text(RESULTS, json.dumps(out, indent=2) + "\n")
    print(f"wrote {RESULTS.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
