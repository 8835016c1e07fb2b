#!/usr/bin/env python3
"""Headless speed of the simulators, as multiples of real time, beside bare ``mj_step``.

Scenario: the prototype (3 links) in experiment 1's configuration, joint_2 released, a smooth
open-loop tilt pulse (+-1.3 deg) commanded at ``--rate`` Hz with ``step(dt_cmd / dt)`` between
commands (the way the ROS sim node drives the plant), 10 s of simulated time.  MuJoCo's bare
``mj_step`` on the same model (no servo, no Python per step beyond the call) is measured in the
same run, so the ratios are meaningful on any machine.  Targets: full >= 50x real time,
reduced >= 500x.

    .venv/bin/python bench/bench_sim.py [--desc prototype] [--seconds 10] [--rate 100]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import mujoco  # noqa: E402

from gravsnake_control.robot.description import load_description  # noqa: E402
from gravsnake_sim.full import FullDynamics  # noqa: E402
from gravsnake_sim.reduced import ReducedDynamics  # noqa: E402


def tilt_pulse(t: float, amp: float = math.radians(1.3), T: float = 2.5) -> tuple[float, float]:
    """amp sin^3 on [0, T], -amp sin^3 on [T, 2T], 0 after; (position, velocity)."""
    if t < 0 or t >= 2 * T:
        return 0.0, 0.0
    w = math.pi / T
    s, c = math.sin(w * t), math.cos(w * t)
    sign = 1.0 if t < T else -1.0
    return sign * amp * abs(s) ** 3, sign * amp * 3 * s * abs(s) * c * w


def start(desc):
    """experiment 1's configuration, or the description's first one."""
    if "experiment_1" in desc.configurations:
        return desc.configuration("experiment_1")
    return next(iter(desc.configurations.values()), None)


def run_plant(cls, desc, seconds: float, rate: float, dt: float, repeats: int) -> float:
    chunk = max(1, int(round(1.0 / (rate * dt))))
    n = int(round(seconds / dt))
    best = math.inf
    for _ in range(repeats):
        p = cls(desc, dt=dt, q0=start(desc))
        t0 = time.perf_counter()
        k = 0
        while k < n:
            pos, vel = tilt_pulse(k * dt - 0.2)
            p.command_tilt(pos, vel)
            p.command_brakes({"joint_2": False})
            p.step(chunk)
            p.measure()
            k += chunk
        best = min(best, time.perf_counter() - t0)
    return seconds / best


def run_bare(desc, seconds: float, dt: float, repeats: int) -> float:
    p = FullDynamics(desc, dt=dt, q0=start(desc))
    m, d = p.model, mujoco.MjData(p.model)
    d.qpos[:] = p.data.qpos
    n = int(round(seconds / dt))
    best = math.inf
    step = mujoco.mj_step
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            step(m, d)
        best = min(best, time.perf_counter() - t0)
    return seconds / best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--desc", default="prototype")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=100.0, help="command rate, Hz")
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    desc = load_description(a.desc)
    bare = run_bare(desc, a.seconds, a.dt, a.repeats)
    full = run_plant(FullDynamics, desc, a.seconds, a.rate, a.dt, a.repeats)
    red = run_plant(ReducedDynamics, desc, a.seconds, a.rate, a.dt, a.repeats)
    print(f"{desc.name}: {desc.n} links, dt = {a.dt * 1e3:g} ms, commands at {a.rate:g} Hz, {a.seconds:g} s simulated")
    print(f"  bare mj_step      {bare:9.0f} x real time")
    print(f"  full  (MuJoCo)    {full:9.0f} x real time  = {full / bare:5.2f} x bare mj_step  (target >= 50x rt)")
    print(f"  reduced           {red:9.0f} x real time  = {red / bare:5.2f} x bare mj_step  (target >= 500x rt)")
    ok = full >= 50 and red >= 500
    print("  targets met" if ok else "  TARGETS MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
