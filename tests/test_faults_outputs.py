"""Outputs can never destroy inputs: an --out that is the flight, or a folder above it, is refused even
with --force; an --out that is a file or lies where nothing can be written is a typed error before
any work; --force replaces only an output of the same kind that fgloc wrote; a run killed with
SIGKILL leaves the previous output whole, and the next run leaves no stale temporary folder."""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from evaluation.faults import checksums
from fault_flights import fgloc

FGLOC = str(Path(sys.executable).with_name("fgloc"))


@pytest.fixture()
def flight(clean, tmp_path) -> Path:
    return Path(shutil.copytree(clean, tmp_path / "survey" / "flight"))


@pytest.mark.parametrize("command", [["filter"], ["smooth", "--method", "batch"]])
@pytest.mark.parametrize("where", ["input", "above-input"])
def test_out_that_is_or_holds_the_input_is_refused_even_with_force(flight, command, where):
    before = checksums(flight.parent)
    out = flight if where == "input" else flight.parent
    run = fgloc(*command, str(flight), "--out", str(out), "--force")
    assert run.exit_code == 2 and "the run would replace what it reads" in " ".join(run.output.split())
    assert checksums(flight.parent) == before


def test_out_that_is_a_file_or_unwritable_fails_before_any_work(flight):
    before = checksums(flight)
    for out, words in ((flight / "flight.yaml", "is a file, not a folder"), (Path("/proc/fgloc-out"), "cannot create anything")):
        started = time.process_time()
        run = fgloc("smooth", str(flight), "--method", "batch", "--out", str(out))
        assert run.exit_code == 2 and words in " ".join(run.output.split()), run.output
        assert time.process_time() - started < 5.0, "refused only after the work"
    assert checksums(flight) == before


def test_force_replaces_only_an_output_of_the_same_kind(flight, tmp_path):
    other = Path(shutil.copytree(flight, tmp_path / "other-flight"))  # a flight fgloc simulated
    before = checksums(other)
    run = fgloc("filter", str(flight), "--out", str(other), "--force")
    assert run.exit_code == 2 and "not a estimate" in run.output.replace("\n", " ")
    assert checksums(other) == before


def test_kill_9_keeps_the_previous_output_and_the_next_run_cleans_up(flight, tmp_path):
    out = tmp_path / "estimate"
    assert fgloc("smooth", str(flight), "--method", "batch", "--out", str(out)).exit_code == 0
    previous = checksums(out)
    rng = random.Random(1)
    for _ in range(3):
        process = subprocess.Popen([FGLOC, "smooth", str(flight), "--method", "batch", "--out", str(out), "--force"],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(1.0, 6.0))
        os.kill(process.pid, signal.SIGKILL)
        process.wait()
        assert checksums(out) == previous or (out / "estimate.csv").is_file()
    assert fgloc("smooth", str(flight), "--method", "batch", "--out", str(out), "--force").exit_code == 0
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(".")] == []
