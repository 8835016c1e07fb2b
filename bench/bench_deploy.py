#!/usr/bin/env python3
"""The whole deployment against the physical bound: where the time between moves goes
(a printed report; exit 1 if a target is missed; not a test).

    .venv/bin/python bench/bench_deploy.py [--skip-nodes] [--goals 6]

1. **Lock-step** (the sequencer's state machine through the controller's core on the full
   dynamics, :class:`gravsnake_sim.closed_loop.PlantPort`; the same code the nodes run, the
   same trajectory at any load): folded -> working -> folded of the prototype and of the 6-link
   arm, each configuration one Deploy. The whole time (every Deploy from its start to its result)
   against the sum of its moves' bounds (``minimum_time``): at most 1.25x for each arm.
2. **Through the nodes in real time** (sim, controller and sequencer as processes, as on the
   robot): ``--goals`` DeployLink goals of joint_2 between 35 and 50 deg, then a Deploy of the
   prototype to ``working`` and back. The first tilt after each goal (its LinkReport's
   ``check_time + release_time``: the goal's acceptance, or the link before's end, to the first
   tilt): at most 0.3 s for a Deploy's link admitted while the link before moved, at most 1 s
   for a DeployLink goal (admitted when it comes). The client also times each DeployLink goal
   from its acceptance to the first non-zero ``/tilt/setpoint`` it receives.

Prints each arm's phase table (:func:`gravsnake_control.app.phases.phase_table`).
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
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "test"))      # rostools

DEG = math.pi / 180
WHOLE_TARGET = 1.25          # whole deployment / sum of its moves' bounds (lock-step)
ADMITTED_FIRST_TILT = 0.3    # s: a Deploy's link admitted while the link before moved
FIRST_TILT = 1.0             # s: a DeployLink goal
STAGES = ("working", "folded")
DEPLOYS = ((50.0, -60.0), (35.0, -80.0))    # deg: joint_2 and joint_3 both move in each


def lock_step(name: str):
    """folded -> working -> folded of ``name`` on the full dynamics, lock-step; (outcomes, whole s)."""
    from gravsnake_control.core import sequencer as sq
    from gravsnake_control.robot.description import load_description
    from gravsnake_sim.closed_loop import PlantPort
    from gravsnake_sim.full import FullDynamics

    desc = load_description(name)
    params = sq.SequencerParams(encoder_resolution=desc.encoder.resolution)
    port = PlantPort(FullDynamics(desc, q0=desc.configuration("folded")))
    outcomes, whole = [], 0.0
    for stage in STAGES:
        t0 = port.now()      # the Deploy's acceptance: planning takes no plant time
        q = port.plant.measure()[0][1:]
        plans = sq.plan_deploy(desc, q, desc.passive_joint_names, list(desc.configuration(stage)), params,
                               fold=stage == "folded", tolerance=desc.configuration_tolerances.get(stage, 0.0))
        outs = sq.run_sync(sq.deploy(port, plans, params, desc, started=t0))
        whole += port.now() - t0
        outcomes += outs
        failed = [o for o in outs if not o.success]
        if failed:
            raise SystemExit(f"{name} -> {stage}: {failed[0].joint}: {failed[0].message}")
    return outcomes, whole


def through_nodes(goals: int):
    """DeployLink goals and a Deploy through the real-time nodes: (DeployLink reports, client's
    first-tilt times, Deploy reports)."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if "ROS_DOMAIN_ID" not in os.environ:
        from domain_coordinator import domain_id
        global _RESERVATION       # held for the whole run: a dropped one frees the id for another
        _RESERVATION = domain_id()
        os.environ["ROS_DOMAIN_ID"] = str(_RESERVATION.__enter__())
    from gravsnake_interfaces.action import Deploy, DeployLink
    from rostools import System

    # the nodes' defaults, which rostools changes for the tests: the readers linger, the warm-up runs
    s = System(Path(tempfile.mkdtemp(prefix="gravsnake-deploy-")), [35 * DEG, -80 * DEG], fast=False,
               sequencer_params={"watch_linger": 60.0, "warm_up": True}, controller_params={"warm_up": True})
    links, client_tilt, deployed = [], [], []
    try:
        for i in range(goals):
            target = 50 * DEG if i % 2 == 0 else 35 * DEG
            seen = len(s.client.records["/tilt/setpoint"])
            gh = s.client.send_goal(s.link, DeployLink.Goal(joint="joint_2", target=target))
            accepted = time.monotonic()
            assert gh.accepted
            _status, res = s.client.result(gh, 120)
            if not res.success:
                raise SystemExit(f"DeployLink {i}: {res.outcome.message}")
            links.append(res.report)
            first = next((t for t, m in s.client.records["/tilt/setpoint"][seen:] if m.position != 0.0), math.nan)
            client_tilt.append(first - accepted)
        for targets in DEPLOYS:
            goal = Deploy.Goal(joints=["joint_2", "joint_3"], targets=[x * DEG for x in targets])
            _status, res = s.run(s.deploy, goal, timeout=240)
            if not res.success:
                raise SystemExit(f"Deploy to {targets} deg: {res.outcome.message}")
            deployed.append(list(res.links))
    finally:
        s.close()
    return links, client_tilt, deployed


def first_tilt(r) -> float:
    return r.check_time + r.release_time


def main() -> int:
    from gravsnake_control.app.phases import moved, phase_table

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goals", type=int, default=6, help="DeployLink goals through the nodes")
    ap.add_argument("--skip-nodes", action="store_true", help="the lock-step part only")
    a = ap.parse_args()
    missed = []
    print(f"gravsnake deployment bench ({os.cpu_count()} cores, load {os.getloadavg()[0]:.1f})")
    for name in ("prototype", "long_arm"):
        w0 = time.perf_counter()
        outs, whole = lock_step(name)
        bound = sum(o.minimum_time for o in moved(outs))
        print(f"\n{name}, lock-step, folded -> working -> folded ({time.perf_counter() - w0:.1f} s wall); "
              "phase times, s:")
        print("\n".join(phase_table(outs, whole)))
        ok = whole / bound <= WHOLE_TARGET
        print(f"  whole / bounds {whole / bound:.3f} (target <= {WHOLE_TARGET}) {'ok' if ok else 'MISSED'}")
        if not ok:
            missed.append(f"{name} whole deployment")
    if not a.skip_nodes:
        links, client_tilt, deployed = through_nodes(a.goals)
        print(f"\nthrough the nodes in real time: {len(links)} DeployLink goals of joint_2 (35 <-> 50 deg); "
              "phase times, s:")
        print("\n".join(phase_table(links)))
        worst = max(first_tilt(r) for r in links)
        print(f"  first tilt after the goal: sequencer {', '.join(f'{first_tilt(r):.3f}' for r in links)}; "
              f"client {', '.join(f'{t:.3f}' for t in client_tilt)}")
        ok = worst <= FIRST_TILT
        print(f"  largest {worst:.3f} s (target <= {FIRST_TILT}) {'ok' if ok else 'MISSED'}")
        if not ok:
            missed.append("DeployLink first tilt")
        print(f"\nDeploys of joint_2 and joint_3 to {' and back to '.join(map(str, DEPLOYS))} deg, "
              "through the nodes in real time:")
        print("\n".join(phase_table([r for d in deployed for r in d])))
        # each Deploy's first link waits for the robot and plans; the next ones were admitted
        # while the link before them moved
        later = [r for d in deployed for r in d[1:] if not r.skipped]
        worst = max((first_tilt(r) for r in later), default=math.nan)
        print(f"  first tilt of each next link: {', '.join(f'{first_tilt(r):.3f}' for r in later)} s")
        ok = worst <= ADMITTED_FIRST_TILT
        print(f"  largest {worst:.3f} s (target <= {ADMITTED_FIRST_TILT}) {'ok' if ok else 'MISSED'}")
        if not ok:
            missed.append("Deploy next-link first tilt")
    print(f"\nbench_deploy: {'all targets met' if not missed else 'MISSED: ' + ', '.join(missed)}")
    return 1 if missed else 0


if __name__ == "__main__":
    raise SystemExit(main())
