"""Running a campaign on Dask: every run a task, the rows written as they arrive, resumable.

The folder ``OUT`` of a campaign holds::

    spec.yaml          the spec as given (the first run's; a rerun with another spec adds its runs)
    runs/<run_id>.json one row per finished run, written atomically by the client as results arrive
    cache/<flight_id>/ the simulated flights (flight directories), made by the workers that needed them
    runs.parquet, runs.csv   the table of this spec's runs, in the spec's order
    summary.md, summary.html and the figures   (evaluation.campaign)

A rerun skips every run whose row exists (``retry_failed`` runs failed ones again), so a campaign
stopped for any reason resumes where it stopped. A run that raises records its error in its row
and the others go on; a worker that dies takes its current run with it and Dask runs that run
again on another worker (a run that kills its workers repeatedly ends as failed, ``KilledWorker``).
The same code runs on a LocalCluster of processes (``workers``) or on any Dask cluster
(``scheduler``: the scheduler's address; its workers must import fgloc and reach ``OUT/cache``).
"""

from __future__ import annotations

import io
import json
import logging
import shutil
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import pandas as pd

from evaluation.campaign import write_summary
from fgloc.app.campaign.spec import CampaignSpec, RunSpec
from fgloc.app.campaign.task import RunStatus, execute
from fgloc.app.outputs import check_output
from fgloc.app.pipeline import error_text
from fgloc.base.atomic import OutputKind, atomic_write_bytes, atomic_write_csv, atomic_write_text, mark_output

SPEC_COPY = "spec.yaml"
RUNS = "runs"
CACHE = "cache"
TABLE_PARQUET = "runs.parquet"
TABLE_CSV = "runs.csv"

Progress = Callable[[int, int, dict | None], None]  # (done, total, the row just finished or None)


@dataclass
class CampaignResult:
    """What :func:`run_campaign` did: the folder, this spec's table, and how many runs were run now,
    taken from an earlier run of the campaign, and failed (of all in the table)."""

    out: Path
    table: pd.DataFrame
    ran: int
    reused: int
    failed: int
    wall_s: float

    @property
    def code_versions(self) -> list[str]:
        """The code versions that made the rows (more than one: a resumed campaign mixes code)."""
        return sorted(self.table["code"].dropna().unique()) if "code" in self.table else []


def read_rows(out: Path) -> dict[str, dict]:
    """The rows of finished runs in a campaign folder, by run id (unreadable files are skipped: a
    row is written atomically, so one that does not parse was not written by fgloc)."""
    rows = {}
    for path in sorted((out / RUNS).glob("*.json")):
        try:
            row = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(row, dict) and row.get("run_id") == path.stem:
            rows[path.stem] = row
    return rows


def campaign_table(runs: list[RunSpec], rows: dict[str, dict]) -> pd.DataFrame:
    """One row per run of ``runs`` that has finished, in the spec's order; the labels first."""
    found = [rows[r.run_id] for r in runs if r.run_id in rows]
    table = pd.DataFrame(found)
    if table.empty:
        return table
    first = ["scenario", "seed", "duration", "method", "status", "cpu_s", "wall_s"]
    rest = [c for c in table.columns if c not in first]
    return table[[c for c in first if c in table.columns] + rest]


def _write_table(out: Path, table: pd.DataFrame) -> None:
    buffer = io.BytesIO()
    table.to_parquet(buffer, index=False)
    atomic_write_bytes(out / TABLE_PARQUET, buffer.getvalue())
    atomic_write_csv(out / TABLE_CSV, table)


def submission_order(runs: list[RunSpec], workers: int) -> list[RunSpec]:
    """The runs in the order they are submitted: flights in blocks of ``workers``, and within a block
    method by method, so that the workers start on different flights (one simulates a flight while
    the others would otherwise wait for it under the cache's lock) and a flight's later methods
    find it cached."""
    flights: dict[str, list[RunSpec]] = {}
    for run in runs:
        flights.setdefault(run.flight.flight_id, []).append(run)
    groups = list(flights.values())
    order = []
    for start in range(0, len(groups), workers):
        block = groups[start:start + workers]
        for k in range(max(len(g) for g in block)):
            order.extend(g[k] for g in block if k < len(g))
    return order


@contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None) -> Iterator:
    """A Dask client: on an existing scheduler, or on a LocalCluster of ``workers`` single-threaded
    processes (default: one per core). Numerical libraries run single-threaded in each worker
    (Dask's nanny sets OMP/MKL/OpenBLAS threads to 1), so workers, not threads, use the cores."""
    from distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler, timeout="30s") as client:
            yield client
        return
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client


def prepare_folder(out: Path, spec_file: Path | None, inputs: list[Path]) -> Path:
    """Check ``out`` (a new folder, or an earlier campaign's to resume) and mark it as a campaign."""
    out = check_output(out, OutputKind.CAMPAIGN, inputs, force=True)
    (out / RUNS).mkdir(parents=True, exist_ok=True)
    mark_output(out, OutputKind.CAMPAIGN)
    if spec_file is not None and not (out / SPEC_COPY).exists():
        atomic_write_text(out / SPEC_COPY, Path(spec_file).read_text())
    return out


def run_campaign(spec: CampaignSpec, out: Path | str, workers: int | None = None, scheduler: str | None = None,
                 retry_failed: bool = False, spec_file: Path | None = None, progress: Progress | None = None,
                 summary: bool = True) -> CampaignResult:
    """Run every run of ``spec`` not yet in ``out`` on Dask and write the table (and the summary).
    See the module docstring."""
    start = time.perf_counter()
    runs = spec.runs()
    inputs = [Path(spec_file)] if spec_file else []
    inputs += [Path(s.definition) for s in spec.scenarios if isinstance(s.definition, str) and Path(s.definition).is_file()]
    out = prepare_folder(Path(out), spec_file, inputs)
    rows = read_rows(out)
    pending = [r for r in runs if r.run_id not in rows or (retry_failed and rows[r.run_id].get("status") != RunStatus.OK.value)]
    report = progress or (lambda done, total, row: None)
    done = len(runs) - len(pending)
    report(done, len(runs), None)
    if pending:
        from distributed import as_completed

        with dask_client(workers, scheduler) as client:
            order = submission_order(pending, max(1, len(client.scheduler_info().get("workers", {}))))
            futures = {client.submit(execute, run, str(out / CACHE), key=f"fgloc-run-{run.run_id}-{uuid.uuid4().hex[:8]}",
                                     pure=False): run for run in order}
            for future in as_completed(futures):
                run = futures[future]
                try:
                    row = future.result()
                except Exception as error:  # noqa: BLE001  KilledWorker, a lost scheduler: this run's row says so
                    row = {**run.labels(), "status": RunStatus.FAILED.value, "error": error_text(error)}
                finally:
                    future.release()
                atomic_write_text(out / RUNS / f"{run.run_id}.json", json.dumps(row, default=float) + "\n")
                rows[run.run_id] = row
                done += 1
                report(done, len(runs), row)
    table = campaign_table(runs, rows)
    _write_table(out, table)
    if summary:
        write_summary(table, out, [m.name for m in spec.methods], title=spec.name)
    failed = int((table["status"] != RunStatus.OK.value).sum()) if not table.empty else 0
    return CampaignResult(out, table, len(pending), len(runs) - len(pending), failed, time.perf_counter() - start)


def clear_cache(out: Path | str) -> None:
    """Remove the cached flights of a campaign (the rows stay; a rerun simulates what it needs)."""
    shutil.rmtree(Path(out) / CACHE, ignore_errors=True)
