#!/usr/bin/env python3
"""A campaign at scale: 1,000 moves of the bench spec on 2 Dask workers against 1, in one run.

The moves are ``config/campaigns/bench.yaml``'s (half of them from each seed), the fast law at
one joint_states rate (``--rate``, default 500 Hz), each task one lock-step closed-loop run on
the full dynamics. 1,000 of them on 1 worker would take as long as the whole bench, so the
1-worker run is a stated subset: the first ``--subset`` moves (default 200, the first 100 of
each seed: the same draws, hence the same tasks and keys, as in the big run). Throughput is
tasks per second of wall time, each run from its cluster's start to its last row (so the
embedded cluster's start is in both); the target is a ratio of at least 1.8, 2 workers over 1.
The rows the two runs share must be identical (the same spec gives the same table at any number
of workers), and every task must end with an outcome.

    .venv/bin/python bench/bench_campaign_scale.py [--moves 1000] [--subset 200] [--rate 500]

Prints the time per task, both throughputs and their ratio (with how busy the workers were and
the share of a core their tasks got: a loaded machine shows there, not as Dask's overhead), and
the fast law's measures of the big run (docs/fast.md's); exits 1 on a missed target.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from gravsnake_sim.campaign.runner import comparable, read_table, run_campaign  # noqa: E402
from gravsnake_sim.campaign.report import verdicts  # noqa: E402
from gravsnake_sim.campaign.spec import load_spec  # noqa: E402
from gravsnake_control.units import DEG  # noqa: E402

TARGET = 1.8        # throughput on 2 workers over that on 1


def scaled(moves: int, rate: float):
    """The bench spec, fast law at ``rate``, ``moves`` moves over its seeds."""
    spec = load_spec("bench").only(laws=["fast"], rates=[rate])
    per_seed, extra = divmod(moves, len(spec.seeds))
    if extra:
        raise SystemExit(f"--moves {moves} must be a multiple of the {len(spec.seeds)} seeds")
    return spec.with_moves(per_seed)


def run(spec, folder: Path, workers: int):
    shutil.rmtree(folder, ignore_errors=True)
    r = run_campaign(spec, folder, workers=workers)
    rows = read_table(folder)
    wall = sum(x["wall_s"] for x in rows)
    # busy: the workers' time in tasks over theirs in all (Dask's overhead and idle time lower it);
    # CPU share: the tasks' CPU time over their wall time (below 1: other processes took the cores)
    print(f"{workers} worker(s): {r.total} tasks in {r.wall:.1f} s, {r.total / r.wall:.3f} tasks/s "
          f"({r.errors} errors, {r.lost} lost); workers busy {wall / (r.wall * workers):.2f}, "
          f"CPU share {sum(x['cpu_s'] for x in rows) / wall:.2f}", flush=True)
    return r, rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--moves", type=int, default=1000)
    ap.add_argument("--subset", type=int, default=200, help="moves of the 1-worker run")
    ap.add_argument("--rate", type=float, default=500.0, help="joint_states rate of the fast law, Hz")
    ap.add_argument("--out", default=str(ROOT / "out" / "bench"))
    a = ap.parse_args(argv)
    out = Path(a.out)
    big, small = scaled(a.moves, a.rate), scaled(a.subset, a.rate)
    one, rows1 = run(small, out / "campaign_scale_1", 1)
    two, rows2 = run(big, out / "campaign_scale_2", 2)
    wall = np.asarray([r["wall_s"] for r in rows2], float)
    ratio = (two.total / two.wall) / (one.total / one.wall)
    shared = {r["key"] for r in rows1}
    same = comparable(rows1) == comparable([r for r in rows2 if r["key"] in shared])
    vs = verdicts(replace(big, targets={"fast": big.targets["fast"]}), rows2)
    ok_rows = [r for r in rows2 if r["status"] == "done" and not r["rejected"]]
    x = np.asarray([r["ratio"] for r in ok_rows], float)
    x = np.where(np.isnan(x), np.inf, x)
    err = np.asarray([abs(r["final_error"]) for r in ok_rows]) / DEG
    print(f"time per task (on its worker): median {np.median(wall):.3f} s, mean {wall.mean():.3f} s, max {wall.max():.2f} s")
    print(f"fast law at {a.rate:g} Hz, {len(rows2)} moves, perturbed plant (docs/fast.md's measures): move time / bound "
          f"median {np.median(x):.3f}, p95 {np.percentile(x, 95):.3f}, max {np.max(x):.3f}; |error| max {err.max():.3f} deg, "
          f"{int((err <= 0.1).sum())} / {len(err)} within 0.1 deg; {len(rows2) - len(ok_rows)} refused or without outcome")
    for v in vs:
        print(f"  {'pass' if v.passed else 'MISS'}  {v.target:24s} {v.value:8.4g}  limit {v.limit:.4g}")
    print(f"the {len(shared)} tasks of the 1-worker run: {'the same rows' if same else 'ROWS DIFFER'} in both runs")
    # not the target, a reading of a loaded machine: the ratio had each worker had a core of its own
    share = [sum(x["cpu_s"] for x in rs) / sum(x["wall_s"] for x in rs) for rs in (rows1, rows2)]
    print(f"per core the tasks got (CPU share {share[0]:.2f} on 1 worker, {share[1]:.2f} each on 2): "
          f"2 workers would give {ratio * share[0] / share[1]:.2f}x on two free cores")
    bad = []
    if ratio < TARGET:
        bad.append(f"ratio {ratio:.2f} < {TARGET:g}")
    if not same:
        bad.append("rows differ between 1 and 2 workers")
    if two.errors or two.lost or one.errors or one.lost:
        bad.append("tasks without an outcome")
    print(f"{'FAIL' if bad else 'PASS'}: 2 workers {ratio:.2f}x the throughput of 1 (target >= {TARGET:g}; "
          f"{two.total} tasks on 2, the first {one.total} on 1), {np.median(wall):.2f} s a task"
          + (f"; {'; '.join(bad)}" if bad else ""))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
