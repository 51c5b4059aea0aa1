"""Why rendered rings measure small: the radius the tracker's refinement finds on rendered frames
against the truth conic of the same ring, per rendering choice and edge model.

Frames of a simulated flight are rendered without motion blur and sensor noise (the bias, not the
noise, is measured) and every unoccluded ring is re-measured by
:func:`vision.tracking.refine.refine_ring` seeded with its truth conic; the mean of
``sqrt(a b)`` measured minus true (px) per ring, with its standard error, and the rendering CPU per
frame. Cases: the renderer's ring polygons with chords of ``--chords`` px (0.75 px was the
renderer's up to the sixth session of 2026-12-18, 0.1 px since), the lens blur ``--defocus`` (px,
:class:`fgloc.sim.render_camera.VideoRealism`), and the refinement with and without its
curvature correction (``RefineConfig.curvature``). A blurred curved edge's derivative maximum lies
s^2 / (2 R) inside it: the error times 2R is the same for both rings and grows with the blur.

    .venv/bin/python benchmarks/ring_edge_bias.py [--scenario flight2] [--seed 8887] [--frames 20]
        [--chords 0.75 0.1] [--defocus 0 0.5 1.0]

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

from fgloc.base.atomic import atomic_write_text  # noqa: E402
from provenance import provenance  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "ring_edge_bias.json"


def measure(scenario: str, seed: int, frames: int, chord: float, defocus: float = 0.0, curvature: bool = False) -> dict:
    from fgloc.base.geometry.conics import conic_to_ellipse
    from fgloc.sim import render, simulate
    from fgloc.sim.render_camera import VideoRealism
    from vision.tracking.refine import RefineConfig, refine_ring

    simulation = simulate(scenario, seed=seed, duration=2.0 + frames / 30.0)
    camera = simulation.world.config.camera.model
    scene = render.Scene.from_seed(seed, exposure=0.0, noise_sigma=0.0, shot_noise=0.0,
                                   realism=VideoRealism.off().with_(defocus_sigma=defocus))
    config = RefineConfig(curvature=curvature)
    saved, render._CHORD_PX = render._CHORD_PX, chord
    errors: dict[str, list[float]] = {"outer": [], "inner": []}
    radii: dict[str, list[float]] = {"outer": [], "inner": []}
    cpu = 0.0
    try:
        for t in simulation.flight.frames.t[30 : 30 + frames]:
            start = time.process_time()
            frame = render.render_frame(simulation.world, scene, float(t))
            cpu += time.process_time() - start
            for ring in frame.rings:
                if ring.score < 0.999:  # the rope covers it
                    continue
                found = refine_ring(frame.image, ring.conic, (0.0, 0.0), ring.ring.value == "outer", camera, config)
                if found is None:
                    continue
                a, b = conic_to_ellipse(ring.conic), conic_to_ellipse(found.conic)
                errors[ring.ring.value].append(float(np.sqrt(b.major * b.minor) - np.sqrt(a.major * a.minor)))
                radii[ring.ring.value].append(float(np.sqrt(a.major * a.minor)))
    finally:
        render._CHORD_PX = saved
    out = {"chord_px": chord, "defocus_px": defocus, "curvature": curvature, "frames": frames, "render_cpu_ms": 1e3 * cpu / frames}
    for name, values in errors.items():
        v, r = np.array(values), np.array(radii[name])
        out[name] = {"n": len(v), "radius_error_px": float(v.mean()), "stderr_px": float(v.std(ddof=1) / np.sqrt(len(v))),
                     "radius_px": float(r.mean()), "error_times_2r_px2": float(np.mean(2.0 * r * v))}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="flight2")
    parser.add_argument("--seed", type=int, default=8887)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--chords", nargs="+", type=float, default=[0.75, 0.1])
    parser.add_argument("--defocus", nargs="+", type=float, default=[0.0, 0.5, 1.0],
                        help="lens blur sigmas (px) measured at the last chord, without and with the curvature correction")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    rows = [measure(args.scenario, args.seed, args.frames, c) for c in args.chords[:-1]]
    rows += [measure(args.scenario, args.seed, args.frames, args.chords[-1], d, corrected) for d in args.defocus for corrected in (False, True)]
    print("| chord (px) | defocus (px) | curvature correction | outer radius error (px) | inner radius error (px) | error x 2R outer / inner (px^2) | render CPU (ms/frame) |")
    print("|---:|---:|---|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['chord_px']:g} | {r['defocus_px']:g} | {'on' if r['curvature'] else 'off'} | "
              f"{r['outer']['radius_error_px']:+.4f} +- {r['outer']['stderr_px']:.4f} | "
              f"{r['inner']['radius_error_px']:+.4f} +- {r['inner']['stderr_px']:.4f} | "
              f"{r['outer']['error_times_2r_px2']:+.2f} / {r['inner']['error_times_2r_px2']:+.2f} | {r['render_cpu_ms']:.0f} |")
    atomic_write_text(args.out, json.dumps({"scenario": args.scenario, "seed": args.seed, "rows": rows, "provenance": provenance()}, indent=1))
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
