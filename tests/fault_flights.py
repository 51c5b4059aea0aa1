"""Shared pieces of the fault tests (tests/test_faults_*.py): one clean simulated flight, the faults
of :mod:`evaluation.faults` applied to copies of it, and the CLI run in-process as a user runs it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from typer.testing import CliRunner

from evaluation import metrics
from evaluation.faults import FAULTS_BY_NAME, SURVIVABLE_RATIO, checksums, inject
from fgloc.app.cli import app
from fgloc.base.flight import read_trajectory

SCENARIO, SEED, DURATION = "flight2", 5, 20.0
SETTLE = 3.0  # s after the start before errors count
COMMANDS = {
    "ukf": ["filter", "{flight}", "--out", "{out}"],
    "batch": ["smooth", "{flight}", "--method", "batch", "--out", "{out}"],
    "fixed-lag": ["smooth", "{flight}", "--method", "fixed-lag", "--out", "{out}"],
}
runner = CliRunner()


@dataclass
class Run:
    exit_code: int
    output: str
    exception: BaseException | None
    out: Path


def fgloc(*args: str) -> Run:
    result = runner.invoke(app, list(args))
    out = Path(args[args.index("--out") + 1]) if "--out" in args else Path()
    return Run(result.exit_code, result.output, result.exception, out)


def estimate(method: str, flight: Path, out: Path, *extra: str) -> Run:
    return fgloc(*[part.format(flight=flight, out=out) for part in COMMANDS[method]], *extra)


def rmse_3d(out: Path, truth_flight: Path) -> float:
    truth = read_trajectory(truth_flight / "truth.csv")
    return float(metrics.rmse_3d(read_trajectory(out / "estimate.csv"), truth, t_min=float(truth.t[0]) + SETTLE))


def clean_flight(tmp_path_factory) -> Path:
    directory = tmp_path_factory.getbasetemp() / "fault-clean-flight"
    if not (directory / "flight.yaml").exists():
        result = fgloc("simulate", "--scenario", SCENARIO, "--seed", str(SEED), "--duration", str(DURATION), "--out", str(directory))
        assert result.exit_code == 0, result.output
    return directory


def faulty(clean: Path, name: str, tmp_path: Path) -> tuple[Path, dict[str, str]]:
    """A copy of the clean flight with fault ``name`` applied, and its checksums."""
    directory = inject(FAULTS_BY_NAME[name], clean, tmp_path / name)
    return directory, checksums(directory)


def assert_survives(clean: Path, name: str, method: str, tmp_path: Path, clean_rmse: float) -> float:
    """The fault's run exits 0 without touching its input, within SURVIVABLE_RATIO of the clean run."""
    flight, before = faulty(clean, name, tmp_path)
    run = estimate(method, flight, tmp_path / f"{name}-{method}")
    assert run.exit_code == 0, f"{name} / {method}: exit {run.exit_code}: {run.output[-400:]} {run.exception!r}"
    assert checksums(flight) == before, "input changed"
    value = rmse_3d(run.out, clean)
    assert value <= SURVIVABLE_RATIO * clean_rmse, f"{name} / {method}: 3D RMSE {value:.3f} m vs clean {clean_rmse:.3f} m"
    return value


def assert_refused(clean: Path, name: str, method: str, tmp_path: Path) -> str:
    """The fault's run is a typed error (exit 2, no traceback) naming its cause, inputs intact."""
    fault = FAULTS_BY_NAME[name]
    flight, before = faulty(clean, name, tmp_path)
    run = estimate(method, flight, tmp_path / f"{name}-{method}")
    assert run.exit_code == 2, f"{name}: exit {run.exit_code} {run.exception!r}: {run.output[-400:]}"
    message = " ".join(run.output.split())
    assert fault.cause is None or fault.cause.lower() in message.lower(), message
    assert len(message) <= 420, len(message)
    assert checksums(flight) == before
    assert not (tmp_path / f"{name}-{method}").exists(), "a refused run left an output"
    return message
