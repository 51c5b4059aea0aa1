"""Why rendered rings measure small: the radius the tracker's refinement finds on rendered frames
against the truth conic of the same ring, per rendering choice.

Frames of a simulated flight are rendered without motion blur and sensor noise (the bias, not the
noise, is measured) and every unoccluded ring is re-measured by
:func:`vision.tracking.refine.refine_ring` seeded with its truth conic; the mean of
``sqrt(a b)`` measured minus true (px) per ring, with its standard error, and the rendering CPU per
frame. Cases: the renderer's ring polygons with chords of ``--chords`` px (0.75 px was the
renderer's up to the sixth session of 2026-12-18, 0.1 px since).

    .venv/bin/python benchmarks/ring_edge_bias.py [--scenario flight2] [--seed 8887] [--frames 20] [--chords 0.75 0.1]

Writes ``benchmarks/results/ring_edge_bias.json`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from provenance import provenance  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "ring_edge_bias.json"


def measure(scenario: str, seed: int, frames: int, chord: float) -> dict:
    from fgloc.base.geometry.conics import conic_to_ellipse
    from fgloc.sim import render, simulate
    from vision.tracking.refine import refine_ring

    simulation = simulate(scenario, seed=seed, duration=2.0 + frames / 30.0)
    camera = simulation.world.config.camera.model
    scene = render.Scene.from_seed(seed, exposure=0.0, noise_sigma=0.0)
    saved, render._CHORD_PX = render._CHORD_PX, chord
    errors: dict[str, list[float]] = {"outer": [], "inner": []}
    cpu = 0.0
    try:
        for t in simulation.flight.frames.t[30 : 30 + frames]:
            start = time.process_time()
            frame = render.render_frame(simulation.world, scene, float(t))
            cpu += time.process_time() - start
            for ring in frame.rings:
                if ring.score < 0.999:  # the rope covers it
                    continue
                found = refine_ring(frame.image, ring.conic, (0.0, 0.0), ring.ring.value == "outer", camera)
                if found is None:
                    continue
                a, b = conic_to_ellipse(ring.conic), conic_to_ellipse(found.conic)
                errors[ring.ring.value].append(float(np.sqrt(b.major * b.minor) - np.sqrt(a.major * a.minor)))
    finally:
        render._CHORD_PX = saved
    out = {"chord_px": chord, "frames": frames, "render_cpu_ms": 1e3 * cpu / frames}
    for name, values in errors.items():
        v = np.array(values)
        out[name] = {"n": len(v), "radius_error_px": float(v.mean()), "stderr_px": float(v.std(ddof=1) / np.sqrt(len(v)))}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="flight2")
    parser.add_argument("--seed", type=int, default=8887)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--chords", nargs="+", type=float, default=[0.75, 0.1])
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    rows = [measure(args.scenario, args.seed, args.frames, c) for c in args.chords]
    print("| ring polygon chord (px) | outer radius error (px) | inner radius error (px) | render CPU (ms/frame) |")
    print("|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['chord_px']:g} | {r['outer']['radius_error_px']:+.4f} +- {r['outer']['stderr_px']:.4f} | "
              f"{r['inner']['radius_error_px']:+.4f} +- {r['inner']['stderr_px']:.4f} | {r['render_cpu_ms']:.0f} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"scenario": args.scenario, "seed": args.seed, "rows": rows, "provenance": provenance()}, indent=1))
    tmp.replace(args.out)
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
