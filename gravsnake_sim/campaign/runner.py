"""A campaign's tasks on dask.distributed, their rows in Parquet as they finish.

:func:`run_campaign` submits every task of a spec that has no row yet in the results folder to a
Dask cluster (its own :class:`~distributed.LocalCluster`, one single-threaded worker process a
core, or an existing scheduler's), and writes the rows the client receives into
``parts/part-*.parquet`` at most ``flush_every`` seconds apart: an interrupted run loses at most
that, and a rerun skips every task already done (a task's row carries its key, a hash of its
inputs). A task whose worker dies is retried on another (the scheduler's ``allowed-failures``:
1 on the embedded cluster); one that kills its worker again gets a row with status ``lost``, and
a rerun tries it anew. At the end the rows of the spec's tasks are merged into
``results.parquet``, sorted by key: the same spec gives the same table at any number of workers
(every column but :data:`~gravsnake_sim.campaign.task.RUN_COLUMNS`).

Parquet: columnar and typed (a float column stays float64, a NaN stays a NaN), a part file a
batch (appending is writing a new file, never rewriting one), compressed, and read by pyarrow,
pandas, polars or DuckDB alike without this package.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from .spec import Spec, expand
from .task import RUN_COLUMNS, inputs, run_task

ALLOWED_FAILURES = 1     # worker deaths a task survives: retried once elsewhere, then 'lost'
_S, _F, _I, _B = pa.string(), pa.float64(), pa.int64(), pa.bool_()
SCHEMA = pa.schema([
    ("key", _S), ("campaign", _S), ("seed", _I), ("index", _I), ("law", _S), ("rate", _F), ("joint", _S),
    ("start", _F), ("target", _F), ("friction", _F), ("noise", _F), ("dA", _F), ("dalpha", _F),
    ("plant_seed", _I), ("perturbed", _B), ("fault", _S), ("fault_kind", _S),
    ("status", _S), ("error", _S), ("code", _I), ("outcome", _S), ("message", _S), ("success", _B), ("rejected", _B),
    ("final_error", _F), ("measured_error", _F), ("max_tilt", _F), ("max_setpoint", _F), ("elapsed", _F),
    ("move_time", _F), ("bound", _F), ("ratio", _F), ("last_motion", _F), ("breakaways", _I), ("level", _I),
    ("handover", _S), ("safe", _B), ("until_safe", _F), ("excursion", _F), ("tilt_after", _F), ("ended", _S),
    ("wall_s", _F), ("cpu_s", _F), ("worker", _S),
])
_FLOATS = {f.name for f in SCHEMA if f.type == _F}


@dataclass
class CampaignRun:
    """What one :func:`run_campaign` did.

    Attributes
    ----------
    total : int
        Tasks of the spec.
    skipped : int
        Already done in the results folder (not run again).
    executed : int
        Rows received from the workers in this run.
    errors, lost : int
        Rows of this run with status ``error`` (the task raised) / ``lost`` (its worker died twice).
    wall : float
        s.
    table : Path
        ``results.parquet`` (written when every task has a row).
    """

    total: int
    skipped: int
    executed: int
    errors: int
    lost: int
    wall: float
    table: Path


class Progress:
    """A progress line on ``stream`` (stderr): tasks done of the total, failures and an ETA;
    rewritten in place on a terminal, else a line at most every ``period`` s."""

    def __init__(self, total: int, done: int = 0, stream=None, period: float = 10.0):
        self.total, self.done, self.failed = total, done, 0
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.period, self.t0, self._printed, self._first = period, time.monotonic(), -math.inf, done

    def line(self) -> str:
        ran = self.done - self._first
        took = time.monotonic() - self.t0
        eta = took / ran * (self.total - self.done) if ran else math.nan
        width = 30
        fill = int(width * self.done / max(self.total, 1))
        eta_s = "--:--" if math.isnan(eta) else f"{int(eta // 60):d}:{int(eta % 60):02d}"
        return (f"[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} done, {self.failed} failed, "
                f"ETA {eta_s}")

    def update(self, row: dict | None = None) -> None:
        if row is not None:
            self.done += 1
            self.failed += row["status"] != "done"
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + self.line())
        elif now - self._printed >= self.period or self.done == self.total:
            self.stream.write(self.line() + "\n")
            self._printed = now
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _table(rows: list[dict]) -> pa.Table:
    cols = {}
    for f in SCHEMA:
        vals = [r.get(f.name) for r in rows]
        if f.name in _FLOATS:
            vals = [math.nan if v is None else float(v) for v in vals]
        cols[f.name] = pa.array(vals, f.type)
    return pa.table(cols, schema=SCHEMA)


def write_part(results: Path, rows: list[dict]) -> Path:
    """Write ``rows`` as a new part file (written aside, then renamed: never half a file)."""
    parts = results / "parts"
    parts.mkdir(parents=True, exist_ok=True)
    name = f"part-{time.time_ns():020d}-{uuid.uuid4().hex[:8]}.parquet"
    tmp = parts / f".{name}.tmp"
    pq.write_table(_table(rows), tmp)
    os.replace(tmp, parts / name)
    return parts / name


def read_rows(results: Path) -> dict[str, dict]:
    """Every row in the results folder's parts, by key (a later row of a key replaces a lost one)."""
    parts = sorted((Path(results) / "parts").glob("part-*.parquet"))
    rows: dict[str, dict] = {}
    for p in parts:
        for r in pq.read_table(p, schema=SCHEMA).to_pylist():
            if r["key"] not in rows or rows[r["key"]]["status"] == "lost":
                rows[r["key"]] = r
    return rows


def _lost_row(task: dict, error: str) -> dict:
    return {**inputs(task), "status": "lost", "error": error}


def _cluster(workers: int | None):
    import dask
    from distributed import Client, LocalCluster
    n = workers or len(os.sched_getaffinity(0))
    # one task at a time on a one-thread worker, none moved onto a busy one (no work stealing): a
    # worker that dies takes only its running task with it (no queued one counts the death)
    with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
                          "distributed.scheduler.worker-saturation": 1.0,
                          "distributed.scheduler.work-stealing": False}):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                               worker_dashboard_address=None, host="127.0.0.1",
                               silence_logs=logging.ERROR)
    return cluster, Client(cluster)


def run_campaign(spec: Spec, results, *, scheduler: str | None = None, workers: int | None = None, client=None,
                 progress: bool = True, flush_every: float = 1.0, on_row=None, task_fn=run_task) -> CampaignRun:
    """Run every task of ``spec`` that has no row in ``results`` yet; merge the table.

    Parameters
    ----------
    spec : Spec
    results : path
        The results folder (created): ``parts/`` and, at the end, ``results.parquet``.
    scheduler : str, optional
        ``tcp://HOST:8786``: run on that cluster. Default: an embedded LocalCluster.
    workers : int, optional
        The LocalCluster's worker processes (default: the cores this process may use).
    client : distributed.Client, optional
        An open client to use (then ``scheduler`` and ``workers`` are ignored).
    progress : bool
        The progress line on stderr.
    flush_every : float
        Longest time a finished row waits to be written, s.
    on_row : callable, optional
        Called with each row as it arrives (after it is buffered).
    task_fn : callable
        What a worker runs on a task (default :func:`~gravsnake_sim.campaign.task.run_task`).

    Returns
    -------
    CampaignRun
    """
    from distributed import Client, as_completed
    t0 = time.monotonic()
    results = Path(results)
    tasks = expand(spec)             # (a spec no move fits fails here, before the folder exists)
    results.mkdir(parents=True, exist_ok=True)
    if Path(spec.path).is_file():     # the spec beside its rows: --report DIR needs only DIR
        (results / "spec.yaml").write_text(Path(spec.path).read_text())
    have = read_rows(results)
    todo = [t for t in tasks if have.get(t["key"], {}).get("status", "lost") == "lost"]
    own = None
    if not todo:
        return CampaignRun(len(tasks), len(tasks), 0, 0, 0, time.monotonic() - t0, merge(spec, results, tasks))
    if client is None:
        if scheduler:
            client = own = Client(scheduler)
        else:
            cluster, client = _cluster(workers)
            own = (client, cluster)
    bar = Progress(len(tasks), len(tasks) - len(todo)) if progress else None
    buffer: list[dict] = []
    executed = errors = lost = 0
    last_flush = time.monotonic()
    run_id = uuid.uuid4().hex[:8]
    futures = {client.submit(task_fn, t, key=f"gravsnake-campaign-{t['key']}-{run_id}", pure=False): t
               for t in todo}
    try:
        done = as_completed(list(futures))
        for fut in done:
            task = futures[fut]
            if fut.status == "error":    # the scheduler gave up on it: its worker died once more than allowed
                e = fut.exception()
                row = _lost_row(task, f"{type(e).__name__}: {e}")
            elif fut.status != "finished":
                done.add(fut)            # its result was lost with its worker before it was fetched: again
                continue
            else:
                try:
                    row = fut.result()
                except Exception:        # lost in between: it is pending again
                    done.add(fut)
                    continue
            fut.release()
            buffer.append(row)
            executed += 1
            errors += row["status"] == "error"
            lost += row["status"] == "lost"
            if bar is not None:
                bar.update(row)
            if time.monotonic() - last_flush >= flush_every:
                write_part(results, buffer)
                buffer, last_flush = [], time.monotonic()
            if on_row is not None:
                on_row(row)
    finally:
        if buffer:
            write_part(results, buffer)
        pending = [f for f in futures if f.status == "pending"]
        if pending:
            client.cancel(pending)
        if bar is not None:
            bar.close()
        if isinstance(own, tuple):
            own[0].close()
            own[1].close()
        elif own is not None:
            own.close()
    table = merge(spec, results, tasks)
    return CampaignRun(len(tasks), len(tasks) - len(todo), executed, errors, lost, time.monotonic() - t0, table)


def merge(spec: Spec, results, tasks: list[dict] | None = None) -> Path:
    """Write ``results.parquet``: the row of every task of ``spec``, sorted by key."""
    results = Path(results)
    tasks = expand(spec) if tasks is None else tasks
    have = read_rows(results)
    rows = [have[k] for k in sorted(t["key"] for t in tasks) if k in have]
    path = results / "results.parquet"
    tmp = results / ".results.parquet.tmp"
    pq.write_table(_table(rows), tmp)
    os.replace(tmp, path)
    return path


def read_table(results) -> list[dict]:
    """The rows of ``results.parquet`` (sorted by key)."""
    return pq.read_table(Path(results) / "results.parquet", schema=SCHEMA).to_pylist()


def comparable(rows: list[dict]) -> list[dict]:
    """The rows without :data:`~gravsnake_sim.campaign.task.RUN_COLUMNS` (where and how long a
    task ran), in the table's columns and types, NaN as None (so that rows compare equal): what
    the same spec reproduces at any number of workers. ``rows``: read from a table or fresh from
    :func:`~gravsnake_sim.campaign.task.run_task`."""
    return [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items() if k not in RUN_COLUMNS}
            for r in _table(rows).to_pylist()]
