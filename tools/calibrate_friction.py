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
the description. The scan prints both residuals per level; the chosen level minimises the sum
of the squared misses normalised by the tolerance (0.15 deg), found by a golden-section search
on the scan's best bracket. Deterministic: no noise, fixed seed, fixed step.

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

from gravsnake_control.description import RobotDescription, load_description  # noqa: E402
from gravsnake_control.law import Gains  # noqa: E402
from gravsnake_sim.closed_loop import run_move  # noqa: E402

DEG = math.pi / 180.0

# name: (configuration, joint_2 target deg, gains, paper's residual deg, how it is measured)
EXPERIMENTS = {
    "experiment_1": ("experiment_1", 50.0, Gains(12.0, 1.2, 0.2), 0.5, "final"),
    "experiment_2": ("experiment_2", 70.0, Gains(5.0, 1.0, 0.2, 12.0), 0.3, "at 12 s"),
}
TOLERANCE = 0.15                    # deg, on both residuals (the issue's)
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


def cost(runs: list[Run]) -> float:
    return sum(((r.residual - EXPERIMENTS[r.experiment][3]) / TOLERANCE) ** 2 for r in runs)


def evaluate(desc, coulomb, plant="full", joints=None):
    d = with_coulomb(desc, coulomb, joints)
    return [run_experiment(d, name, plant) for name in EXPERIMENTS]


def _row(c, runs):
    r1, r2 = runs
    return (f"{c:9.4f}  {r1.signed:+8.3f} {r1.max_tilt:6.3f} {r1.elapsed:6.1f}   "
            f"{r2.signed:+8.3f} {r2.final:+8.3f} {r2.max_tilt:6.3f}   {cost(runs):8.2f}")


HEADER = ("coulomb    exp1: err  tilt   time    exp2: err@12s  final   tilt    cost\n"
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
        lo, hi = scan[best - 1][0], scan[best + 1][0]
        g = (math.sqrt(5) - 1) / 2
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        fa, fb = cost(evaluate(desc, a)), cost(evaluate(desc, b))
        for _ in range(8):
            if fa < fb:
                hi, b, fb = b, a, fa
                a = hi - g * (hi - lo)
                fa = cost(evaluate(desc, a))
            else:
                lo, a, fa = a, b, fb
                b = lo + g * (hi - lo)
                fb = cost(evaluate(desc, b))
        chosen = round(0.5 * (lo + hi), 4)
        runs = evaluate(desc, chosen)
        print("search:")
        print(_row(chosen, runs))
    ok = all(abs(r.residual - EXPERIMENTS[r.experiment][3]) <= TOLERANCE for r in runs)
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
