"""Realtime soak of the three nodes beside a CPU burner (a printed report; exit 1 if a goal failed).

    .venv/bin/python bench/bench_soak.py [--links 20] [--minutes 10] [--no-burner] [--quick]

The sim in real time (full dynamics, no ``use_sim_time`` anywhere), the controller and the
sequencer as processes, and one process spinning on a core beside them (of two):

(a) ``--links`` consecutive DeployLink goals (joint_2 between 40 and 50 deg, the precise law),
(b) the prototype's deployment folded -> working -> folded, repeated for ``--minutes``.

It reports the goals run, failed and retried (a move that stale joint_states ended and the
sequencer took up again), the largest joint_states gap the controller saw and the largest
publishing gap of the sim (wall clock; from their /diagnostics), and the controller's safe-state events with their causes (its log). Target: no goal failed.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "test"))      # rostools: System, cpu_burner, wait_until

DEG = math.pi / 180


def diag_values(msgs, prefix: str) -> dict[str, list[str]]:
    """Every KeyValue of the /diagnostics statuses whose name contains ``prefix``."""
    out: dict[str, list[str]] = {}
    for m in msgs:
        for st in m.status:
            if prefix in st.name:
                for kv in st.values:
                    out.setdefault(kv.key, []).append(kv.value)
    return out


def largest(values: list[str]) -> float:
    nums = [float(v) for v in values if re.fullmatch(r"[-+0-9.eE]+", v)]
    return max(nums) if nums else math.nan


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--links", type=int, default=20)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--no-burner", action="store_true")
    ap.add_argument("--quick", action="store_true", help="4 links and one deployment")
    a = ap.parse_args()
    if a.quick:
        a.links, a.minutes = 4, 0.0
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if "ROS_DOMAIN_ID" not in os.environ:
        from domain_coordinator import domain_id
        # the reservation is held for the whole run: a dropped one frees the id for another session
        global _RESERVATION
        _RESERVATION = domain_id()
        os.environ["ROS_DOMAIN_ID"] = str(_RESERVATION.__enter__())
    from diagnostic_msgs.msg import DiagnosticArray
    from gravsnake_interfaces.action import Deploy, DeployLink
    from rostools import System, cpu_burner

    print(f"gravsnake realtime soak (ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}): {a.links} DeployLink goals, then folded -> working -> folded "
          f"for {a.minutes:g} min, {'no burner' if a.no_burner else 'one CPU burner beside the nodes'}")
    burner = None if a.no_burner else cpu_burner()
    tmp = Path(tempfile.mkdtemp(prefix="gravsnake-soak-"))
    goals = failed = retried = links = 0
    failures: list[str] = []
    s = None
    try:
        s = System(tmp, fast=False)
        s.client.record(DiagnosticArray, "/diagnostics", keep=100000)

        def run(ac, goal, what: str):
            nonlocal goals, failed, retried, links
            status, res = s.run(ac, goal, timeout=600)
            goals += 1
            reports = res.links if hasattr(res, "links") else [res.report]
            links += sum(1 for r in reports if not r.skipped)
            retried += sum(r.retries for r in reports)
            if not res.success:
                failed += 1
                failures.append(f"{what}: {res.outcome.message}")
            print(f"  {what}: {'ok' if res.success else 'FAILED'} "
                  f"({', '.join(f'{r.joint} {r.error / DEG:+.3f} deg, {r.retries} retries' for r in reports)})",
                  flush=True)
            return res

        t0 = time.monotonic()
        run(s.deploy, Deploy.Goal(configuration="working"), "deploy working")
        for i in range(a.links):
            run(s.link, DeployLink.Goal(joint="joint_2", target=(40 if i % 2 == 0 else 50) * DEG, law="precise"),
                f"DeployLink {i + 1}/{a.links} joint_2 -> {40 if i % 2 == 0 else 50} deg")
        t_links = time.monotonic() - t0
        cycles = 0
        end = time.monotonic() + 60 * a.minutes
        while cycles == 0 or time.monotonic() < end:
            for config in ("folded", "working"):
                run(s.deploy, Deploy.Goal(configuration=config), f"deploy {config}")
            cycles += 1
            if a.minutes == 0:
                break
        run(s.deploy, Deploy.Goal(configuration="folded"), "deploy folded")
        took = time.monotonic() - t0
        diags = s.client.messages("/diagnostics")
        ctl, sim = diag_values(diags, "controller"), diag_values(diags, "sim")
        log = s.proc("controller").output()
        safe = [line for line in log.splitlines() if "[ERROR]" in line]
    finally:
        if burner is not None:
            burner.kill()
            burner.wait(5)
        if s is not None:
            s.close()
    print(f"{goals} goals in {took:.0f} s ({a.links} DeployLink goals in {t_links:.0f} s, {cycles} deploy cycles; "
          f"{links} link moves): {failed} failed, {retried} moves retried")
    print(f"largest joint_states gap seen by the controller: {largest(ctl.get('joint_states_gap', [])) * 1e3:.1f} ms; "
          f"its largest timer gap (its own stalls): {largest(ctl.get('tick_gap', [])) * 1e3:.1f} ms")
    print(f"largest publishing gap of the sim (wall clock): {largest(sim.get('publish_gap', [])) * 1e3:.1f} ms")
    print(f"controller safe-state events and errors: {len(safe)}")
    for line in safe[:20]:
        print(f"    {line[:200]}")
    for f in failures:
        print(f"  failed: {f}")
    hit = failed == 0 and goals > 0
    print(f"target no goal failed: {'ok' if hit else 'MISSED'}")
    return 0 if hit else 1


if __name__ == "__main__":
    raise SystemExit(main())
