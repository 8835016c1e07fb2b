"""Micro-benchmark of the control core (no ROS).

Run from the repository root::

    .venv/bin/python bench/bench_core.py

Prints the median time per call of the per-message law path (what the controller does on
every joint_states message) and of the heavier admission / map functions.  Numbers only; no
assertion on wall-clock time.
"""

from __future__ import annotations

import math
import os
import statistics
import sys
import timeit

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from gravsnake_control.laws import lyapunov as lyap  # noqa: E402
from gravsnake_control.laws.law import (  # noqa: E402
    Gains,
    clip_desired_tilt,
    desired_tilt,
    desired_tilt_at,
    simulate_reduced,
    tilt_command,
)

DEG = math.pi / 180.0
A = 32.8
TH0, THF = 6.8 * DEG, 66.8 * DEG


def per_call(fn, number, repeat=7):
    """Median seconds per call over ``repeat`` runs of ``number`` calls."""
    return statistics.median(t / number for t in timeit.repeat(fn, number=number, repeat=repeat))


def main():
    step = Gains(12.0, 1.2, 0.2)
    sig = Gains(5.0, 1.0, 0.2, 12.0)
    lim = 1.5 * DEG
    rows = [
        ("tilt_command (11)", lambda: tilt_command(0.6, 0.05, THF, step), 100_000),
        ("desired_tilt (step)", lambda: desired_tilt(0.6, 0.05, THF, step, A), 100_000),
        ("desired_tilt_at, sigmoid (21)+(22)",
         lambda: desired_tilt_at(5.0, 0.6, 0.05, TH0, THF, sig, A), 100_000),
        ("desired_tilt_at + clip_desired_tilt",
         lambda: clip_desired_tilt(desired_tilt_at(5.0, 0.6, 0.05, TH0, THF, sig, A), lim), 100_000),
        ("initial_tilt (20)", lambda: lyap.initial_tilt(TH0, THF, step), 100_000),
    ]
    print(f"{'function':45s} {'median per call':>16s}")
    for name, fn, n in rows:
        print(f"{name:45s} {per_call(fn, n) * 1e6:13.2f} us")

    def fresh_domain():
        lyap._domain_region_cached.cache_clear()
        return lyap.domain_region(30 * DEG, 1.0, 1.0, 32.0)

    heavy = [
        ("domain_region (401x401 grid, uncached)", fresh_domain, 3),
        ("domain_region (cached)", lambda: lyap.domain_region(30 * DEG, 1.0, 1.0, 32.0), 1000),
        ("lyapunov_map 241x241 (Fig. 5)", lambda: lyap.lyapunov_map(30 * DEG, 1.0, 1.0, 32.0), 5),
        ("phase_portrait 41x41 (Fig. 6)", lambda: lyap.phase_portrait(30 * DEG, 1.0, 1.0, 32.0), 50),
        ("is_certified, experiment 1 (cached region)",
         lambda: lyap.is_certified(31.8 * DEG, 0.0, 46.8 * DEG, step, A), 200),
        ("max_tilt_nominal, experiment 2",
         lambda: lyap.max_tilt_nominal(TH0, THF, sig, A), 3),
        ("smallest_k, experiment 1, 1.5 deg",
         lambda: lyap.smallest_k(31.8 * DEG, 46.8 * DEG, 1.2, 0.2, A, lim), 1),
        ("simulate_reduced 900 starts, 30 s, dt 0.01",
         lambda: simulate_reduced([0.1] * 900, [0.0] * 900, 30 * DEG, Gains(1.0, 1.0, 1.0), 32.0,
                                  30.0, 0.01, record_every=10**9), 1),
    ]
    for name, fn, n in heavy:
        print(f"{name:45s} {per_call(fn, n, repeat=3) * 1e3:13.2f} ms")


if __name__ == "__main__":
    main()
