"""The report that needs no truth, measured as a user meets it: a simulated flight2 with its
truth.csv removed is compared (UKF, fixed lag, batch), the same flight once more with every fix
sigma x0.3 (UKF), and both reports are opened offline in headless Chromium.

Records the report's size and the time to write it, the page's load-to-drawn time, console errors,
network requests, figures drawn, the innovation table of both runs (the miscalibrated one must be
flagged), and keeps a screenshot of each section of the nominal report in
``benchmarks/results/report_screenshots/`` (and the miscalibrated run's innovation section).

    .venv/bin/python benchmarks/bench_report.py [--duration 20] [--seed 2]

Writes ``benchmarks/results/report.json``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from evaluation.browser import check_page  # noqa: E402
from evaluation.report import innovation_table  # noqa: E402
from fgloc.app.pipeline import compare  # noqa: E402
from fgloc.base.flight import load_flight  # noqa: E402
from fgloc.estimation.measurements import CALIBRATED_FIXES, fiducial_fixes  # noqa: E402
from fgloc.estimation.ukf import FilterOptions  # noqa: E402
from fgloc.sim import simulate  # noqa: E402
from provenance import provenance  # noqa: E402  (benchmarks/provenance.py: commit, machine, date)

RESULTS = ROOT / "benchmarks" / "results" / "report.json"
SCREENSHOTS = ROOT / "benchmarks" / "results" / "report_screenshots"


def page_record(html: Path) -> dict:
    check = check_page(html)
    return {"chromium": check.version, "load_to_drawn_s": check.seconds, "console_errors": check.console_errors, "exceptions": check.exceptions,
            "requests": check.requests, "images": check.images, "images_rendered": check.images_rendered, "plots": check.plots,
            "plots_rendered": check.plots_rendered, "sections": check.sections}, check.screenshots


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--seed", type=int, default=2)
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_report_"))
    flight_dir = work / "flight"
    simulate("flight2", seed=args.seed, duration=args.duration).save(flight_dir)
    for name in ("truth.csv", "truth_conics.csv"):
        (flight_dir / name).unlink(missing_ok=True)
    start = time.perf_counter()
    nominal = compare(flight_dir, work / "report", use_video=False)
    nominal_s = time.perf_counter() - start
    calibrated = fiducial_fixes(load_flight(flight_dir), CALIBRATED_FIXES)[0]
    options = FilterOptions(measurements=replace(CALIBRATED_FIXES, edge_noise_px=0.3 * calibrated.edge_noise_px, edge_bias_px=0.3 * calibrated.edge_bias_px))
    miscalibrated = compare(flight_dir, work / "miscalibrated", methods=("ukf",), use_video=False, filter_options=options)
    record, shots = page_record(nominal.report.html)
    miscalibrated_record, miscalibrated_shots = page_record(miscalibrated.report.html)
    if SCREENSHOTS.exists():
        shutil.rmtree(SCREENSHOTS)
    SCREENSHOTS.mkdir(parents=True)
    for name, png in shots.items():
        (SCREENSHOTS / f"{name}.png").write_bytes(png)
    (SCREENSHOTS / "miscalibrated_innovations.png").write_bytes(miscalibrated_shots["innovations"])
    header, rows = innovation_table(nominal.comparison)
    _, bad_rows = innovation_table(miscalibrated.comparison)
    report = {
        "flight": {"scenario": "flight2", "seed": args.seed, "duration_s": args.duration, "truth": False},
        "compare_seconds": nominal_s,
        "html_bytes": nominal.report.html.stat().st_size,
        "runtimes_s": {run.name: run.runtime for run in nominal.comparison.runs},
        "browser": record,
        "miscalibrated_browser": miscalibrated_record,
        "innovation_header": header,
        "innovations": rows,
        "miscalibrated_innovations": bad_rows,
        "miscalibration": {"edge_noise_px": 0.3 * calibrated.edge_noise_px, "edge_bias_px": 0.3 * calibrated.edge_bias_px,
                           "calibrated_edge_noise_px": calibrated.edge_noise_px, "calibrated_edge_bias_px": calibrated.edge_bias_px},
        "screenshots": sorted(p.name for p in SCREENSHOTS.iterdir()),
        "provenance": provenance(),
    }
    RESULTS.write_text(json.dumps(report, indent=2) + "\n")
    print(f"report {report['html_bytes'] / 1e6:.1f} MB, compare {nominal_s:.0f} s; Chromium {record['chromium']}: drawn in {record['load_to_drawn_s']:.1f} s, "
          f"{len(record['console_errors'])} console errors, {len(record['requests'])} requests, images {record['images_rendered']}/{record['images']}, "
          f"plots {record['plots_rendered']}/{record['plots']}")
    for title, table in (("nominal", rows), ("fix sigmas x0.3", bad_rows)):
        print(title)
        for row in table:
            print("  " + " | ".join(row))
    print(f"wrote {RESULTS} and {len(report['screenshots'])} screenshots in {SCREENSHOTS}")


if __name__ == "__main__":
    main()
