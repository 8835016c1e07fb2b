#!/usr/bin/env python3
"""Run every ``bench/bench_*.py``, then print one summary table (``make bench``).

Each bench is its own process, run with this interpreter from the repository root; it prints
its own report (passed through as it runs) and exits non-zero when it misses a target. This
script exits non-zero if any bench failed, timed out or could not start.

    .venv/bin/python bench/run_all.py [-k NAME ...] [--timeout S] [--list]

``-k`` keeps the benches whose name contains one of the given words (``-k sim`` runs
bench_sim.py). The report also goes to ``out/bench/<name>.log``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def discover(keep: list[str] | None = None) -> list[Path]:
    benches = sorted(HERE.glob("bench_*.py"))
    if keep:
        benches = [b for b in benches if any(k in b.stem for k in keep)]
    return benches


def run_one(bench: Path, timeout: float, log_dir: Path) -> tuple[str, float, str]:
    """Run one bench, echoing its output; return (status, seconds, last line of output)."""
    log_dir.mkdir(parents=True, exist_ok=True)
    log_path = log_dir / f"{bench.stem}.log"
    print(f"\n=== {bench.name} " + "=" * max(3, 70 - len(bench.name)), flush=True)
    t0 = time.monotonic()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    try:
        proc = subprocess.Popen([sys.executable, str(bench)], cwd=ROOT, env=env, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    except OSError as e:
        return "ERROR", 0.0, f"could not start: {e}"
    lines: list[str] = []

    def pump():   # the bench's own report, live, and into its log
        with open(log_path, "w") as log:
            for line in proc.stdout:
                sys.stdout.write(line)
                sys.stdout.flush()
                log.write(line)
                if line.strip():
                    lines.append(line.strip())

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    try:
        code = proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        reader.join(5)
        return "TIMEOUT", time.monotonic() - t0, f"killed after {timeout:g} s"
    reader.join(5)
    last = lines[-1] if lines else ""
    took = time.monotonic() - t0
    if code < 0:
        return "ERROR", took, f"killed by signal {-code}"
    return ("ok" if code == 0 else "FAILED"), took, last if code == 0 else f"exit {code}: {last}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("-k", dest="keep", action="append", help="run only benches whose name contains this")
    ap.add_argument("--timeout", type=float, default=1800.0, help="per bench, s (default 1800)")
    ap.add_argument("--list", action="store_true", help="list the benches and exit")
    ap.add_argument("--log-dir", type=Path, default=ROOT / "out" / "bench")
    a = ap.parse_args(argv)
    benches = discover(a.keep)
    if a.list:
        for b in benches:
            print(b.name)
        return 0
    if not benches:
        print("run_all: no bench matched", file=sys.stderr)
        return 2
    rows = [(b.name, *run_one(b, a.timeout, a.log_dir)) for b in benches]
    width = max(len(r[0]) for r in rows)
    print("\n" + "=" * 78)
    print(f"{'bench':{width}s}  {'result':7s}  {'time':>7s}  last line / reason")
    for name, status, took, note in rows:
        print(f"{name:{width}s}  {status:7s}  {took:6.1f}s  {note[:78 - width - 22]}")
    bad = [r for r in rows if r[1] != "ok"]
    print(f"{len(rows) - len(bad)} of {len(rows)} benches met their targets; reports in {a.log_dir}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
