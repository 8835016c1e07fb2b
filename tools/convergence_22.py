#!/usr/bin/env python3
"""Numerical convergence check of the sigmoidal law (22) on the reduced model (10).

The paper proves (Lyapunov + La Salle) that law (11) converges from its domain Omega_l0, and leaves
the non-autonomous law (22) (the sigmoidal reference (21)) open. This tool checks it numerically:
a grid of start states (th0, th0'), targets thf and reference durations tf1 (tf1 = 0 is law (11)),
each trajectory of

    th'' = A sin(th) sin(theta1),  sin(theta1) = sin(k1 (thref(t) - th) - k2 th') sin(th) / k

integrated with RK4 (:func:`gravsnake_control.laws.law.simulate_reduced`, vectorised over the grid) to
``tf1 + settle`` and classified:

* ``converged``: ``|th - thf| <= tol_th`` and ``|th'| <= tol_dth`` at the end (and at the previous
  recorded sample);
* ``other band``: at rest at ``thf + m pi``, m != 0 (the law is pi-periodic: it went over
  a band boundary th = +-90 deg and converged to the target's image);
* ``gravity-free``: at rest near ``th = 0 (mod pi)`` (the unstable equilibrium set of (12));
* ``not settled``: anything else at the end.

    .venv/bin/python tools/convergence_22.py [--gains 5 1 0.2] [--A 32.8] [--clip]
           [--out out/convergence_22]

``--clip`` also clips the tilt at 1.5 deg (the controller's limit) -- then the law is not (22)
any more but what the controller runs. Prints the fractions (overall, per tf1, per thf) as
Markdown and writes ``convergence_22.png`` (the (th0, th0') map per thf and tf1, non-converging
starts coloured by class) and ``convergence_22.md``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from gravsnake_control.laws.law import Gains, simulate_reduced  # noqa: E402

DEG = math.pi / 180.0
CLASSES = ("converged", "other band", "gravity-free", "not settled")


def classify(th, dth, th_prev, dth_prev, thf, tol_th, tol_dth):
    """Class index per trajectory (see the module docstring)."""
    rest = (np.abs(dth) <= tol_dth) & (np.abs(dth_prev) <= tol_dth)
    d = th - thf
    m = np.rint(d / math.pi)
    near_image = np.abs(d - m * math.pi) <= tol_th
    conv = rest & near_image & (m == 0) & (np.abs(th_prev - thf) <= tol_th)
    other = rest & near_image & (m != 0)
    gfree = rest & ~near_image & (np.abs(np.sin(th)) <= math.sin(3 * DEG))
    out = np.full(th.shape, 3, dtype=int)
    out[gfree] = 2
    out[other] = 1
    out[conv] = 0
    return out


def run(gains: Gains, A: float, th0s, dth0s, thfs, tf1s, *, settle: float, dt: float,
        tol_th: float, tol_dth: float, tilt_limit):
    """Classes, shape (len(tf1s), len(thfs), len(th0s), len(dth0s))."""
    TH0, DTH0 = np.meshgrid(th0s, dth0s, indexing="ij")
    res = np.empty((len(tf1s), len(thfs), len(th0s), len(dth0s)), dtype=int)
    for j, thf in enumerate(thfs):
        # simulate long enough for the linearisation (13) at the target to decay 8 time constants
        b = A * math.sin(thf) ** 2 / gains.k
        a, c = b * gains.k2, b * gains.k1
        disc = a * a - 4.0 * c
        sigma = 0.5 * a if disc < 0 else 0.5 * (a - math.sqrt(disc))
        t_settle = min(max(settle, 8.0 / sigma), 600.0)
        for i, tf1 in enumerate(tf1s):
            g = Gains(gains.k, gains.k1, gains.k2, float(tf1))
            rec = max(1, int(round(1.0 / dt)))
            sim = simulate_reduced(TH0, DTH0, thf, g, A, tf1 + t_settle, dt, tilt_limit=tilt_limit,
                                   record_every=rec)
            res[i, j] = classify(sim.th[-1], sim.dth[-1], sim.th[-2], sim.dth[-2], thf, tol_th, tol_dth)
    return res


def report(res, th0s, dth0s, thfs, tf1s, gains, A, clip) -> str:
    n = res.size
    lines = [f"Law (22) on (10), A = {A:g} s^-2, k = {gains.k:g}, k1 = {gains.k1:g}, k2 = {gains.k2:g} s"
             f"{', tilt clipped at 1.5 deg' if clip else ', unclipped'}: {n} trajectories "
             f"({len(th0s)} th0 in [{th0s[0] / DEG:.0f}, {th0s[-1] / DEG:.0f}] deg x {len(dth0s)} th0' in "
             f"[{dth0s[0]:.2f}, {dth0s[-1]:.2f}] rad/s x {len(thfs)} thf x {len(tf1s)} tf1).", "",
             "| tf1 (s) | " + " | ".join(CLASSES) + " |", "|---|" + "---|" * len(CLASSES)]
    for i, tf1 in enumerate(tf1s):
        fr = [np.mean(res[i] == c) for c in range(len(CLASSES))]
        name = f"{tf1:g}" + (" (law 11)" if tf1 == 0 else "")
        lines.append(f"| {name} | " + " | ".join(f"{f:.3f}" for f in fr) + " |")
    fr = [np.mean(res == c) for c in range(len(CLASSES))]
    lines.append("| all | " + " | ".join(f"**{f:.3f}**" for f in fr) + " |")
    lines += ["", "| thf (deg) | converged | converged, starts at rest | converged, starts at rest in thf's half-band |",
              "|---|---|---|---|"]
    j0 = int(np.argmin(np.abs(dth0s)))
    for j, thf in enumerate(thfs):
        same = np.sign(th0s) == np.sign(thf)
        lines.append(f"| {thf / DEG:g} | {np.mean(res[:, j] == 0):.3f} | {np.mean(res[:, j, :, j0] == 0):.3f} | "
                     f"{np.mean(res[:, j, same, j0] == 0):.3f} |")
    return "\n".join(lines)


def figure(res, th0s, dth0s, thfs, tf1s, path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    cmap = ListedColormap(["#e8f0e8", "#1f77b4", "#d62728", "#ff7f0e"])
    fig, axs = plt.subplots(len(thfs), len(tf1s), figsize=(2.6 * len(tf1s), 2.2 * len(thfs)),
                            sharex=True, sharey=True, squeeze=False)
    ext = [th0s[0] / DEG, th0s[-1] / DEG, dth0s[0], dth0s[-1]]
    for j, thf in enumerate(thfs):
        for i, tf1 in enumerate(tf1s):
            ax = axs[j, i]
            ax.imshow(res[i, j].T, origin="lower", extent=ext, aspect="auto", cmap=cmap, vmin=-0.5, vmax=3.5,
                      interpolation="nearest")
            ax.axvline(thf / DEG, color="k", lw=0.8, ls=":")
            if j == 0:
                ax.set_title(f"tf1 = {tf1:g} s" + (" (11)" if tf1 == 0 else ""), fontsize=9)
            if i == 0:
                ax.set_ylabel(f"thf {thf / DEG:g} deg\nth0' (rad/s)", fontsize=8)
            if j == len(thfs) - 1:
                ax.set_xlabel("th0 (deg)", fontsize=8)
    handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(c)) for c in range(len(CLASSES))]
    fig.legend(handles, CLASSES, loc="upper center", ncol=4, fontsize=9, bbox_to_anchor=(0.5, 0.965))
    fig.suptitle(title, y=0.995, fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--gains", type=float, nargs=3, default=[5.0, 1.0, 0.2], metavar=("K", "K1", "K2"))
    ap.add_argument("--A", type=float, default=32.8)
    ap.add_argument("--thf", type=float, nargs="*", default=[10.0, 30.0, 50.0, 70.0, -40.0], help="deg")
    ap.add_argument("--tf1", type=float, nargs="*", default=[0.0, 2.0, 5.0, 12.0, 20.0], help="s")
    ap.add_argument("--n-th0", type=int, default=69)
    ap.add_argument("--n-dth0", type=int, default=21)
    ap.add_argument("--dth0-max", type=float, default=0.5, help="rad/s")
    ap.add_argument("--settle", type=float, default=60.0,
                    help="s simulated after tf1, at least (8 time constants of (13) at thf, at most 600 s)")
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--tol", type=float, default=0.1, help="deg (and deg/s) of the convergence test")
    ap.add_argument("--clip", action="store_true", help="clip the tilt at 1.5 deg")
    ap.add_argument("--out", default=str(ROOT / "out" / "convergence_22"))
    args = ap.parse_args(argv)
    gains = Gains(*args.gains)
    th0s = np.linspace(-88.0, 88.0, args.n_th0) * DEG
    th0s = th0s[np.abs(th0s) > 1e-9]          # th0 = 0 is an equilibrium (no authority)
    dth0s = np.linspace(-args.dth0_max, args.dth0_max, args.n_dth0)
    thfs = np.array(args.thf) * DEG
    tf1s = np.array(args.tf1)
    t = time.monotonic()
    res = run(gains, args.A, th0s, dth0s, thfs, tf1s, settle=args.settle, dt=args.dt,
              tol_th=args.tol * DEG, tol_dth=args.tol * DEG, tilt_limit=1.5 * DEG if args.clip else None)
    text = report(res, th0s, dth0s, thfs, tf1s, gains, args.A, args.clip)
    print(text)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    suffix = "_clipped" if args.clip else ""
    (out / f"convergence_22{suffix}.md").write_text(text + "\n")
    figure(res, th0s, dth0s, thfs, tf1s, out / f"convergence_22{suffix}.png",
           text.split("\n")[0])
    print(f"wrote {out / f'convergence_22{suffix}.png'} ({time.monotonic() - t:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
