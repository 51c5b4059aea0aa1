"""Campaigns on Dask: the spec, the runs it expands to, a small campaign end to end on a local
cluster, resuming, a failing run, a worker killed mid-campaign, and a separately started
dask-scheduler / dask-worker pair."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from evaluation.campaign import Paired, efficiency, method_means, paired_differences, z_calibration
from fgloc.app.campaign import CampaignSpecError, load_spec, read_rows, run_campaign, spec_from_dict
from fgloc.base.errors import OutputExistsError

SMALL = {"scenarios": ["flight2"], "seeds": [1, 2], "duration": 6, "methods": ["ukf", "batch"], "bound": True}


def _write(path: Path, data) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


# ---------------------------------------------------------------------------------------------
# The spec


def test_minimal_spec_expands_to_every_run(tmp_path: Path) -> None:
    spec = load_spec(_write(tmp_path / "c.yaml", {"scenarios": ["flight1", "flight2"], "seeds": {"start": 1, "count": 3},
                                                 "duration": 60, "methods": ["ukf", "fixed-lag", "batch"]}))
    runs = spec.runs()
    assert len(runs) == 2 * 3 * 3
    assert {r.flight.seed for r in runs} == {1, 2, 3}
    assert len({r.run_id for r in runs}) == len(runs)
    assert spec.name == "c"
    # The runs of one flight are neighbours (a worker that simulated it gets its next method).
    assert [r.flight.flight_id for r in runs[:3]] == [runs[0].flight.flight_id] * 3


def test_run_ids_follow_what_a_run_computes() -> None:
    base = spec_from_dict(SMALL)
    more_seeds = spec_from_dict({**SMALL, "seeds": [1, 2, 3]})
    other_lag = spec_from_dict({**SMALL, "methods": [{"method": "fixed-lag", "lag": 5.0}]})
    same_lag = spec_from_dict({**SMALL, "methods": [{"method": "fixed-lag", "lag": 5.0, "name": "fl5"}]})
    assert {r.run_id for r in base.runs()} <= {r.run_id for r in more_seeds.runs()}
    assert {r.run_id for r in other_lag.runs()} == {r.run_id for r in same_lag.runs()}  # a label is not content
    default_lag = spec_from_dict({**SMALL, "methods": ["fixed-lag"]})
    estimators = lambda spec: {r.run_id for r in spec.runs() if r.method.name != "bound"}  # noqa: E731
    assert not estimators(default_lag) & estimators(other_lag)
    bounds = lambda spec: {r.run_id for r in spec.runs() if r.method.name == "bound"}  # noqa: E731
    assert bounds(default_lag) == bounds(other_lag)  # one bound per flight, whatever the methods


def test_runs_are_submitted_so_that_workers_start_on_different_flights() -> None:
    from fgloc.app.campaign.runner import submission_order

    runs = spec_from_dict({**SMALL, "seeds": [1, 2, 3]}).runs()  # 3 flights x (ukf, batch, bound)
    order = submission_order(runs, workers=2)
    assert sorted(r.run_id for r in order) == sorted(r.run_id for r in runs)
    flights = [r.flight.seed for r in order]
    assert flights[:2] == [1, 2] and flights[2:6] == [1, 2, 1, 2] and flights[6:] == [3, 3, 3]
    assert [r.run_id for r in submission_order(runs, workers=1)] == [r.run_id for r in runs]


def test_scenario_overrides_and_options(tmp_path: Path) -> None:
    agile = {"name": "agile", "base": "flight3", "path": {"line_length": 40.0, "hover": 1.0, "smoothing": 1.0}}
    spec = spec_from_dict({"scenarios": [agile], "seeds": [4], "methods": [{"method": "fixed-lag", "lag": 5}],
                           "options": {"smoother": {"max_iterations": 12}}})
    (run,) = spec.runs()
    assert run.flight.scenario.load().path.line_length == 40.0
    options = run.method.smoother_options()
    assert options.lag == 5.0 and options.max_iterations == 12


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({**SMALL, "colour": 1}, None),
        ({**SMALL, "methods": ["kalman"]}, "methods[0]"),
        ({**SMALL, "seeds": "many"}, "seeds"),
        ({**SMALL, "seeds": {"start": 1}}, "seeds"),
        ({**SMALL, "duration": -3}, "duration"),
        ({**SMALL, "methods": [{"method": "batch", "lagg": 2}]}, "batch.lagg"),
        ({**SMALL, "methods": [{"method": "fixed-lag", "lag": "long"}]}, "fixed-lag.lag"),
        ({**SMALL, "scenarios": ["no-such-flight"]}, "scenarios[0]"),
        ({**SMALL, "scenarios": [{"name": "x", "path": {"speeed": 3}}]}, "scenarios[0]"),
        ({**SMALL, "methods": ["ukf", "ukf"]}, "methods"),
        ({k: v for k, v in SMALL.items() if k != "seeds"}, "seeds"),
    ],
)
def test_bad_specs_name_the_file_and_key(tmp_path: Path, data, key) -> None:
    path = _write(tmp_path / "bad.yaml", data)
    with pytest.raises(CampaignSpecError) as raised:
        load_spec(path)
    assert str(path) in str(raised.value)
    if key is not None:
        assert repr(key) in str(raised.value)


def test_a_spec_that_is_not_yaml(tmp_path: Path) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text("scenarios: [flight2\n")
    with pytest.raises(CampaignSpecError, match="not valid YAML"):
        load_spec(path)


# ---------------------------------------------------------------------------------------------
# The statistics, on a table made by hand


def _table() -> pd.DataFrame:
    rng = np.random.default_rng(3)
    rows = []
    for scenario in ("a", "b"):
        for seed in range(8):
            for method, offset in (("ukf", 0.010), ("batch", 0.008)):
                rows.append({"scenario": scenario, "seed": seed, "duration": 30.0, "method": method, "status": "ok", "cpu_s": 1.0,
                             "nees": 3.0, **{f"rmse_{a}": offset + 0.001 * rng.normal() for a in ("east", "north", "up")},
                             "z_rope_length": rng.normal()})
            rows.append({"scenario": scenario, "seed": seed, "duration": 30.0, "method": "bound", "status": "ok", "cpu_s": 1.0,
                         **{f"crb_{a}": 0.008 for a in ("east", "north", "up")}})
    return pd.DataFrame(rows)


def test_paired_differences_are_paired_by_flight() -> None:
    table = _table()
    pairs = {(p.scenario, p.later, p.earlier): p for p in paired_differences(table, ["ukf", "batch"])}
    overall = pairs[("all", "batch", "ukf")]
    assert isinstance(overall, Paired) and overall.cases == 16
    ukf = table[table.method == "ukf"].set_index(["scenario", "seed"])["rmse_east"]
    batch = table[table.method == "batch"].set_index(["scenario", "seed"])["rmse_east"]
    difference = (batch - ukf).to_numpy()
    assert overall.mean[0] == pytest.approx(difference.mean())
    assert overall.standard_error[0] == pytest.approx(difference.std(ddof=1) / 4.0)
    assert overall.holds[0] == (difference <= 0).sum()
    assert overall.below_zero().all()  # -2 mm with a standard error of ~0.35 mm
    assert pairs[("a", "batch", "ukf")].cases == 8


def test_efficiency_and_means_and_z() -> None:
    table = _table()
    ratio = efficiency(table).set_index(["scenario", "method"])
    assert ratio.loc[("a", "batch"), "ratio_east"] == pytest.approx(1.0, abs=0.2)
    means = method_means(table).set_index(["scenario", "method"])
    assert means.loc[("all", "ukf"), "runs"] == 16 and "bound" not in means.index.get_level_values("method")
    z = z_calibration(table).set_index(["method", "parameter"])
    assert 0.5 < z.loc[("ukf", "rope_length"), "rms_z"] < 1.6


# ---------------------------------------------------------------------------------------------
# Campaigns on Dask


@pytest.fixture(scope="module")
def small_campaign(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("campaign") / "out"
    spec = _write(out.parent / "small.yaml", SMALL)
    result = run_campaign(load_spec(spec), out, workers=2, spec_file=spec)
    assert result.ran == 6 and result.reused == 0 and result.failed == 0, result.table.get("error")
    return out


@pytest.mark.slow
def test_small_campaign_writes_the_table(small_campaign: Path) -> None:
    table = pd.read_parquet(small_campaign / "runs.parquet")
    assert len(table) == 6
    for column in ("scenario", "seed", "duration", "method", "status", "cpu_s", "rmse_east", "rmse_north", "rmse_up",
                   "me_east", "me_north", "me_up", "nees", "err_rope_length", "z_dt_z", "crb_up"):
        assert column in table.columns, column
    estimators = table[table.method != "bound"]
    assert (estimators[["rmse_east", "rmse_north", "rmse_up"]] < 0.5).all().all()
    assert np.isfinite(estimators["z_rope_length"]).all()
    csv = pd.read_csv(small_campaign / "runs.csv")
    np.testing.assert_allclose(csv["rmse_up"].to_numpy(float), table["rmse_up"].to_numpy(float), rtol=0, atol=0, equal_nan=True)
    summary = (small_campaign / "summary.md").read_text()
    assert "Paired differences" in summary and "Efficiency" in summary and "batch - ukf" in summary
    assert (small_campaign / "summary.html").read_text().count("data:image/png;base64,") == 2
    assert (small_campaign / "spec.yaml").is_file()
    assert table["code"].nunique() == 1 and "Code: " in summary  # every row says which code made it


@pytest.mark.slow
def test_a_rerun_skips_finished_runs_and_resumes_lost_ones(small_campaign: Path) -> None:
    before = pd.read_parquet(small_campaign / "runs.parquet")
    spec = load_spec(small_campaign / "spec.yaml")
    again = run_campaign(spec, small_campaign, workers=1, summary=False)
    assert again.ran == 0 and again.reused == 6
    lost = sorted((small_campaign / "runs").glob("*.json"))[0]
    lost.unlink()
    resumed = run_campaign(spec, small_campaign, workers=1, summary=False)
    assert resumed.ran == 1
    after = pd.read_parquet(small_campaign / "runs.parquet")
    numbers = [c for c in before.columns if c.startswith(("rmse_", "me_", "err_", "z_", "crb_"))]
    pd.testing.assert_frame_equal(before[numbers], after[numbers])  # the same flights, the same estimates


@pytest.mark.slow
def test_a_failing_run_is_a_row_and_the_campaign_goes_on(tmp_path: Path) -> None:
    # Fault injection: the cached flight of one run is damaged, so that run cannot read its flight.
    spec = spec_from_dict({"scenarios": ["flight2"], "seeds": [1, 2], "duration": 5, "methods": ["ukf"]})
    run_campaign(spec_from_dict({"scenarios": ["flight2"], "seeds": [1], "duration": 5, "methods": ["ukf"]}), tmp_path / "out",
                 workers=1, summary=False)
    cache = tmp_path / "out" / "cache" / spec.runs()[1].flight.flight_id
    cache.mkdir(parents=True)
    (cache / "flight.yaml").write_text("camera: [not, a, camera]\n")
    result = run_campaign(spec, tmp_path / "out", workers=1)
    table = result.table.set_index("seed")
    assert table.loc[1, "status"] == "ok"
    assert table.loc[2, "status"] == "failed" and "flight.yaml" in table.loc[2, "error"]
    assert result.failed == 1
    assert "Failed runs" in (tmp_path / "out" / "summary.md").read_text()


@pytest.mark.slow
def test_a_worker_killed_mid_campaign_loses_nothing(tmp_path: Path) -> None:
    import psutil

    spec = spec_from_dict({"scenarios": ["flight2"], "seeds": [1, 2, 3, 4], "duration": 5, "methods": ["ukf"]})
    out = tmp_path / "out"
    outcome: dict = {}
    thread = threading.Thread(target=lambda: outcome.setdefault("result", run_campaign(spec, out, workers=2, summary=False)))
    thread.start()
    deadline = time.monotonic() + 120
    while not list((out / "runs").glob("*.json")) and time.monotonic() < deadline:
        time.sleep(0.2)
    workers = [p for p in psutil.Process().children(recursive=True) if "spawn_main" in " ".join(p.cmdline())]
    assert workers, "no worker process to kill"
    os.kill(workers[0].pid, signal.SIGKILL)
    thread.join(timeout=300)
    result = outcome["result"]
    assert len(result.table) == 4 and result.failed == 0, result.table.get("error")


def test_an_out_folder_that_is_not_a_campaign_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "notes"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    with pytest.raises(OutputExistsError):
        run_campaign(spec_from_dict(SMALL), out, workers=1)
    assert (out / "mine.txt").read_text() == "keep me"


@pytest.mark.slow
def test_the_same_campaign_on_a_separately_started_scheduler(tmp_path: Path) -> None:
    bin_dir = Path(sys.executable).parent
    scheduler_file = tmp_path / "scheduler.json"
    env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON="False")
    scheduler = subprocess.Popen([str(bin_dir / "dask"), "scheduler", "--scheduler-file", str(scheduler_file), "--port", "0",
                                  "--no-dashboard", "--host", "127.0.0.1"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        deadline = time.monotonic() + 60
        while not scheduler_file.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(scheduler_file.read_text())["address"]
        worker = subprocess.Popen([str(bin_dir / "dask"), "worker", address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard"],
                                  env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        spec = spec_from_dict({"scenarios": ["flight2"], "seeds": [1], "duration": 6, "methods": ["ukf"]})
        result = run_campaign(spec, tmp_path / "out", scheduler=address)
        assert result.failed == 0 and len(result.table) == 1
        local = run_campaign(spec, tmp_path / "local", workers=1, summary=False)
        columns = ["rmse_east", "rmse_north", "rmse_up", "err_rope_length"]
        pd.testing.assert_frame_equal(result.table[columns], local.table[columns])
        assert read_rows(tmp_path / "out")
    finally:
        for process in (worker, scheduler):
            if process is not None:
                process.terminate()
                try:
                    process.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    process.kill()
