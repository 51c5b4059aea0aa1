"""The report that needs no truth, on the shared simulated flight with truth.csv removed: every
section filled, no word of a truth, a deliberately miscalibrated run (fix sigmas x0.3) flagged by
the innovation section, and the page as a user sees it in headless Chromium (offline, no console
error, every figure drawn, a screenshot of each section)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from evaluation.browser import check_page, find_chromium
from evaluation.health import RING_AGREEMENT, Verdict, consistency, Statistic
from fgloc.app.pipeline import compare
from fgloc.base.flight import load_flight
from fgloc.estimation.measurements import CALIBRATED_FIXES, fiducial_fixes
from fgloc.estimation.ukf import FilterOptions

SECTIONS = ["summary", "paths", "innovations", "gating", "visibility", "uncertainty", "differences", "swing", "parameters", "runtime", "map"]
PNG = b"\x89PNG\r\n\x1a\n"


def visible_text(page: str) -> str:
    """A page without its inline scripts (plotly.js) and image data: what a reader reads."""
    return re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "", re.sub(r"<script[^>]*>.*?</script>", "", page, flags=re.S))


@pytest.fixture(scope="module")
def real_flight(clean: Path, tmp_path_factory) -> Path:
    """The shared simulated flight as a real one arrives: no truth."""
    flight = tmp_path_factory.mktemp("health") / "flight"
    shutil.copytree(clean, flight)
    for name in ("truth.csv", "truth_conics.csv"):
        (flight / name).unlink(missing_ok=True)
    return flight


@pytest.fixture(scope="module")
def report(real_flight: Path):
    return compare(real_flight, real_flight.parent / "report", use_video=False)


@pytest.fixture(scope="module")
def miscalibrated(real_flight: Path):
    """The UKF with every fix sigma x0.3: edge noise and edge bias fixed at 0.3 x the calibrated."""
    calibrated = fiducial_fixes(load_flight(real_flight), CALIBRATED_FIXES)[0]
    options = FilterOptions(measurements=replace(CALIBRATED_FIXES, edge_noise_px=0.3 * calibrated.edge_noise_px,
                                                 edge_bias_px=0.3 * calibrated.edge_bias_px))
    return compare(real_flight, real_flight.parent / "miscalibrated", methods=("ukf",), use_video=False, filter_options=options)


def test_every_section_is_filled_without_truth_wording(report) -> None:
    comparison = report.comparison
    assert not comparison.has_truth and all(run.ok for run in comparison.runs)
    page = (report.out / "report.html").read_text()
    sections = re.findall(r'<section id="([^"]+)">(.*?)</section>', page, flags=re.S)
    assert [name for name, _ in sections] == SECTIONS
    for name, body in sections:
        has_content = "<img" in body or "<table" in body or "plotly-graph-div" in body
        assert has_content, name
    for name in ("report.md", "report.html"):
        assert "truth" not in visible_text((report.out / name).read_text()).lower(), name
    for figure in report.report.figures:
        assert figure.read_bytes().startswith(PNG) and figure.stat().st_size > 10_000, figure.name
    markdown = (report.out / "report.md").read_text()
    assert "| ukf | fiducial | innovation (NIS) |" in markdown and "| batch | fiducial | post-fit residual |" in markdown
    assert "| fixed-lag - batch |" in markdown and "marker 1 outer" in markdown


def test_a_nominal_run_is_not_flagged_overconfident(report) -> None:
    markdown = (report.out / "report.md").read_text()
    table = [line for line in markdown.splitlines() if line.startswith("| ") and any(
        statistic.value in line for statistic in Statistic)]
    assert len(table) >= 6
    assert not any("OVERCONFIDENT" in line for line in table), table


def ring_row(result) -> str:
    markdown = (result.out / "report.md").read_text()
    [rings] = [line for line in markdown.splitlines() if line.startswith("| ") and f"| {RING_AGREEMENT} |" in line]
    return rings


def test_fix_sigmas_times_point_three_are_flagged(miscalibrated, report) -> None:
    rings = ring_row(miscalibrated)
    assert rings.rstrip(" |").endswith("OVERCONFIDENT"), rings
    # Variances x0.09 would make it 11 times the calibrated run's; the fixes' outlier check drops
    # the worst of the now 'improbable' fixes, which takes it down to a few times.
    assert float(rings.split("|")[6]) > 2.5 * float(ring_row(report).split("|")[6])
    page = (miscalibrated.out / "report.html").read_text()
    assert '<td class="flag">OVERCONFIDENT</td>' in page


def test_consistency_verdicts_follow_the_chi_square() -> None:
    rng = np.random.default_rng(4)
    draws = rng.chisquare(3, 5000)
    assert consistency("x", "k", Statistic.NIS, draws, 3).verdict is Verdict.CONSISTENT
    assert consistency("x", "k", Statistic.NIS, draws / 0.09, 3).verdict is Verdict.OVERCONFIDENT
    assert consistency("x", "k", Statistic.NIS, draws * 0.1, 3).verdict is Verdict.CONSERVATIVE
    assert consistency("x", "k", Statistic.NIS, draws, 3).above_95 == pytest.approx(0.05, abs=0.01)


@pytest.fixture(scope="session")
def chromium() -> str:
    """Debian's chromium, installed with apt-get where it is missing (a fresh CI machine)."""
    path = find_chromium()
    if path is not None:
        return path
    if shutil.which("apt-get") is None:
        pytest.skip("no Chromium on PATH and no apt-get to install Debian's chromium package")
    environment = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    for command in (["apt-get", "update", "-qq"], ["apt-get", "install", "-y", "-qq", "chromium"]):
        result = subprocess.run(command, capture_output=True, text=True, env=environment, timeout=900)
        assert result.returncode == 0, f"{' '.join(command)} failed: {result.stderr[-2000:]}"
    path = find_chromium()
    assert path is not None, "apt-get install chromium left no chromium on PATH"
    return path


def test_the_report_in_a_real_browser(report, chromium: str, tmp_path: Path) -> None:
    page = report.out / "report.html"
    offline = tmp_path / "report.html"  # alone in a folder: nothing beside it to load
    shutil.copy(page, offline)
    check = check_page(offline, chromium)
    assert check.console_errors == [] and check.exceptions == [], (check.console_errors, check.exceptions)
    assert check.requests == [], check.requests
    assert check.images == len(report.report.figures) and check.images_rendered == check.images
    assert check.plots == 1 and check.plots_rendered == 1
    assert check.sections == SECTIONS
    for name in SECTIONS:
        shot = check.screenshots[name]
        assert shot.startswith(PNG) and len(shot) > 5_000, name


def test_visibility_section_shows_minutes_and_the_overlay(report) -> None:
    from evaluation.report import build_sections

    sheet = (report.out / "visibility.png").read_bytes()  # any PNG stands in for a contact sheet
    comparison = replace(report.comparison, contact_sheet=sheet, overlay_video="/flight/vision_overlay.mp4")
    [section] = [s for s in build_sections(comparison) if s.id == "visibility"]
    assert [f.name for f in section.figures] == ["visibility.png", "vision_contact_sheet.jpg"]
    assert "vision_overlay.mp4" in section.text
    header, rows = section.tables[1]
    assert header[0] == "Minute" and rows[0][0] == "1" and int(rows[0][1]) == len(comparison.visibility["t"])
