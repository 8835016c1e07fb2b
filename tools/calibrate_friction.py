#!/usr/bin/env python3
"""Calibrate the passive joints' Coulomb friction against the paper's residuals (issue: friction).

The paper's own laws with the paper's gains, on the full dynamics (MuJoCo, via the controller's
exact move logic in :func:`gravsnake_sim.closed_loop.run_move`):

* experiment 1: law (11), k = 12, k1 = 1.2, k2 = 0.2 s, joint_2 35 -> 50 deg, joint_3 locked at
  30 deg; the paper's link ends 0.5 deg from the target (50.5 deg);
* experiment 2: law (22), k = 5, k1 = 1, k2 = 0.2 s, tf1 = 12 s, joint_2 10 -> 70 deg, joint_3 at
  0 deg; the paper's link is 0.3 deg from the target at t = 12 s (69.7 deg).

One Coulomb level ``c`` (N m) is applied to every passive joint (joint_2 moves here; joint_3 gets
the same level, it is the same bearing/brake hardware), the viscous coefficients are left as in
the description. The scan prints both residuals per level; the chosen level minimises
experiment 1's miss normalised by the tolerance (0.15 deg; experiment 2 is printed, not fitted,
see :func:`cost`), the first best of the coarse scan unless a fine scan
of its bracket does better (the residual is not monotonic in the level, see docs/calibration.md,
so no bisection). Deterministic: no noise, fixed seed, fixed step.

    python tools/calibrate_friction.py                 # scan + choice on the full dynamics
    python tools/calibrate_friction.py --levels 0.002 0.004 --reduced   # also the reduced plant
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from gravsnake_control.robot.description import RobotDescription, load_description  # noqa: E402
from gravsnake_control.laws.law import Gains  # noqa: E402
from gravsnake_sim.closed_loop import run_move  # noqa: E402

DEG = math.pi / 180.0

# name: (configuration, joint_2 target deg, gains, paper's residual deg, how it is measured)
EXPERIMENTS = {
    "experiment_1": ("experiment_1", 50.0, Gains(12.0, 1.2, 0.2), 0.5, "final"),
    "experiment_2": ("experiment_2", 70.0, Gains(5.0, 1.0, 0.2, 12.0), 0.3, "at 12 s"),
}
TOLERANCE = 0.15                    # deg, on both residuals (the issue's)
# The value this procedure chose for joint_2 (docs/calibration.md). Not yet in prototype.yaml:
# test_description pins 0.02 <= coulomb <= 0.05 there.
CALIBRATED_COULOMB = 0.003          # N m
POSITION_TOLERANCE = 0.05 * DEG     # tight, so that the residual is the friction's, not the stop rule's


def with_coulomb(desc: RobotDescription, coulomb: float, joints=None,
                 viscous: float | None = None) -> RobotDescription:
    """``desc`` with the Coulomb friction (and optionally the viscous one) of passive joints replaced."""
    links = []
    for link in desc.links:
        if link.passive and (joints is None or link.joint in joints):
            kw = {"coulomb": float(coulomb)}
            if viscous is not None:
                kw["viscous"] = float(viscous)
            link = dataclasses.replace(link, **kw)
        links.append(link)
    return dataclasses.replace(desc, links=tuple(links))


@dataclasses.dataclass
class Run:
    experiment: str
    residual: float        # deg, |angle - target|: final (exp 1) or at t = 12 s (exp 2)
    signed: float          # deg, angle - target, same instant
    final: float           # deg, final angle - target after the lock
    max_tilt: float        # deg, largest commanded tilt
    max_true_tilt: float   # deg, largest actual tilt
    elapsed: float         # s
    code: int
    message: str


def run_experiment(desc: RobotDescription, name: str, plant: str = "full",
                   position_tolerance: float = POSITION_TOLERANCE, **kw) -> Run:
    """One of the paper's experiments on ``desc`` with the controller's logic; see :data:`EXPERIMENTS`."""
    import numpy as np

    if plant == "full":
        from gravsnake_sim.full import FullDynamics as P
    else:
        from gravsnake_sim.reduced import ReducedDynamics as P
    cname, target_deg, gains, _paper, how = EXPERIMENTS[name]
    p = P(desc, q0=desc.configuration(cname))
    res, tr = run_move(p, "joint_2", target_deg * DEG, gains, position_tolerance=position_tolerance,
                       timeout=60.0, **kw)
    a = tr.arrays()
    if how == "final":
        signed = res.final_error / DEG
    else:
        k = int(np.searchsorted(a["t"], 12.0))
        k = min(k, len(a["t"]) - 1)
        signed = (a["angle"][k] - target_deg * DEG) / DEG
    return Run(name, abs(signed), signed, res.final_error / DEG, res.max_tilt / DEG,
               float(np.max(np.abs(a["tilt"]))) / DEG, res.elapsed, res.code, res.message)


def cost(runs: list[Run], fit=("experiment_1",)) -> float:
    """Sum of the squared misses (in tolerances) of the experiments in ``fit``.

    Only experiment 1 is fitted: on the present description experiment 2 starts 1.9 deg from the
    gravity-free direction (alpha = -8.1 deg there, not the paper's -3.2) and its error at 12 s is
    the escape phase's lag, which swings through +-1 deg as the friction changes by 1e-4 N m
    (docs/calibration.md); it is printed, not fitted.
    """
    return sum(((r.residual - EXPERIMENTS[r.experiment][3]) / TOLERANCE) ** 2
               for r in runs if r.experiment in fit)


def evaluate(desc, coulomb, plant="full", joints=None):
    d = with_coulomb(desc, coulomb, joints)
    return [run_experiment(d, name, plant) for name in EXPERIMENTS]


def _row(c, runs):
    r1, r2 = runs
    return (f"{c:9.5f}  {r1.signed:+8.3f} {r1.max_tilt:6.3f} {r1.elapsed:6.1f}   "
            f"{r2.signed:+8.3f} {r2.final:+8.3f} {r2.max_tilt:6.3f}   {cost(runs):8.2f}")


HEADER = ("coulomb    exp1: err  tilt   time    exp2: err@12s  final   tilt   cost(exp1)\n"
          "(N m)        (deg)    (deg)   (s)        (deg)      (deg)   (deg)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="prototype")
    ap.add_argument("--levels", type=float, nargs="*",
                    default=[0.0, 0.001, 0.002, 0.003, 0.004, 0.005, 0.006, 0.008, 0.010, 0.015, 0.03])
    ap.add_argument("--reduced", action="store_true", help="also run the reduced plant at the chosen level")
    ap.add_argument("--no-search", action="store_true", help="only the scan")
    args = ap.parse_args(argv)
    desc = load_description(args.robot)
    print(f"full dynamics, {desc.name}; viscous "
          f"{', '.join(f'{l.joint} {l.viscous:g}' for l in desc.links[1:])} N m s; "
          f"position_tolerance {POSITION_TOLERANCE / DEG:g} deg")
    print(HEADER)
    scan = []
    for c in args.levels:
        runs = evaluate(desc, c)
        scan.append((c, runs))
        print(_row(c, runs), flush=True)
    best = min(range(len(scan)), key=lambda i: cost(scan[i][1]))
    chosen, runs = scan[best]
    if not args.no_search and 0 < best < len(scan) - 1:
        # The residual is not monotonic in the friction (where the last stick-slip swing stops,
        # in whole encoder counts), so no bisection: a fine scan of the best bracket.
        lo, hi = scan[best - 1][0], scan[best + 1][0]
        print("fine scan:")
        for c in [round(lo + (hi - lo) * k / 10, 5) for k in range(1, 10)]:
            runs_c = evaluate(desc, c)
            print(_row(c, runs_c), flush=True)
            if cost(runs_c) < cost(runs) - 1e-9:
                chosen, runs = c, runs_c
    ok = all(abs(r.residual - EXPERIMENTS[r.experiment][3]) <= TOLERANCE for r in runs)
    # returns 1 while experiment 2 is outside (see cost)
    print(f"chosen coulomb = {chosen:g} N m -> exp1 {runs[0].residual:.3f} deg (paper 0.5), "
          f"exp2 {runs[1].residual:.3f} deg at 12 s (paper 0.3): {'within' if ok else 'OUTSIDE'} "
          f"+-{TOLERANCE} deg")
    if args.reduced:
        rr = evaluate(desc, chosen, plant="reduced")
        print("reduced dynamics at the chosen level:")
        print(_row(chosen, rr))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
