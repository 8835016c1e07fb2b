"""Experiment 1 on the emulated CANopen bench, run after run (a printed report; exit 1 if a run
misses its target; not a test).

    .venv/bin/python bench/bench_canopen_exp1.py [--runs N]

Each run is test/test_canopen.py's experiment 1 at the description's SYNC rate (500 Hz on the
prototype): ``sim interface:=canopen homed:=true`` at experiment_1, ``controller``,
``sequencer``, then ``hardware`` (autostart), the bus's processes at nice -10 and the controller
at nice -5; then a DeployLink of joint_2 35 -> 50 deg with the default (fast) law. The error is
the plant's truth (``sim/truth/joint_states``) after the lock; the ratio is the move's time over
its bang-bang bound, both from the goal's report.

Target (issue 23): every run within 0.1 deg of the target and within 1.3x its bound.
``test_canopen.py`` checks one run in the suite; this runs it again and again, so that a rare
miss shows with its neighbours. On a 2-core machine the bench's processes (the emulated
devices, the master, the hardware node, the controller and the sequencer at 500 Hz) take most
of both cores during a move; a sample or a command late by tens of ms shows as a slow landing.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "test"))      # test_canopen: the bench the tests start

DEG = math.pi / 180
TARGET = 50 * DEG
ERROR_BOUND = 0.1 * DEG
RATIO_BOUND = 1.3


def one_run(tmp: Path) -> tuple[float, float, str]:
    """(error rad, ratio, outcome) of one experiment 1 on a fresh bench in ``tmp``."""
    from test_canopen import experiment_1

    done, error = experiment_1(tmp)
    if not done.success:
        return math.nan, math.nan, done.outcome.message
    return error, done.report.move_time / done.report.minimum_time, "ok"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10, help="runs of experiment 1 (default 10)")
    args = ap.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    reservation = None      # held until the end: dropped, it frees the id for another session
    if "ROS_DOMAIN_ID" not in os.environ:
        from domain_coordinator import domain_id
        reservation = domain_id()
        os.environ["ROS_DOMAIN_ID"] = str(reservation.__enter__())
    tmp = Path(tempfile.mkdtemp(prefix="gravsnake-canopen-exp1-"))
    print(f"experiment 1 on the emulated CANopen bench, {args.runs} runs ({os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}; logs in {tmp})", flush=True)
    print(f"{'run':>4s} {'error [deg]':>12s} {'x bound':>8s}  outcome")
    misses = 0
    for k in range(args.runs):
        t0 = time.monotonic()
        try:
            error, ratio, outcome = one_run(tmp / f"run{k}")
        except Exception as e:  # noqa: BLE001 - a failed run is a result; the next still runs
            error, ratio, outcome = math.nan, math.nan, f"FAILED: {type(e).__name__}: {e}"
        ok = abs(error) < ERROR_BOUND and ratio <= RATIO_BOUND
        misses += not ok
        print(f"{k:4d} {error / DEG:+12.3f} {ratio:8.2f}  {outcome}{'' if ok else '  MISSED'} "
              f"({time.monotonic() - t0:.0f} s)", flush=True)
    print(f"target: every run within {ERROR_BOUND / DEG:g} deg and {RATIO_BOUND:g}x its bound: "
          f"{args.runs - misses} of {args.runs}")
    print(f"bench_canopen_exp1: {'all targets met' if not misses else f'MISSED: {misses} of {args.runs} runs'}")
    return 1 if misses else 0


if __name__ == "__main__":
    raise SystemExit(main())
