"""Reach planning times against the number of links (a printed report; exit 1 if a target is
missed; not a test).

Run from the repository root::

    .venv/bin/python bench/bench_reach.py [--points N] [--long-points N]

Seeded work points around the base (within 0.3-1.0 of the arm's reach, bearing +-90 deg, in
the box) are planned from the fold at azimuth 0 with the fast law, one ``ReachPlanner`` per arm
and box as the reach node keeps it (the first plan, which imports scipy for the sequencer's
certificate, is made before the timing). Arms: the prototype (3 links) in both boxes, the 6-link
``long_arm`` and a generated 8-link arm (``long_arm``'s links, two more, the span kept) in the
large box. Per arm: plan time median and max, the configurations the search expanded, the
moves, the refusals by code; the targets are the issue's (prototype: median <= 1 s, max <= 5 s;
6-link: median <= 5 s, max <= 30 s); the 8-link arm is reported, and its ratio to the 6-link
arm shows how the time grows with n.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from collections import Counter

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from gravsnake_control.core.reach import ArmState, ReachPlanner  # noqa: E402
from gravsnake_control.geometry.wing_box import ReachRefused, load_wing_box  # noqa: E402
from gravsnake_control.robot.description import (description_path, load_description,  # noqa: E402
                                                 parse_description, read_yaml)

DEG = math.pi / 180
TARGETS = {"prototype": (1.0, 5.0), "long_arm": (5.0, 30.0)}     # s: median, max


def generated_arm(passive: int = 7):
    """``long_arm`` with ``passive`` passive links: its five, then copies of its last, every passive
    link's length, mass and inertia scaled so that the span stays that of long_arm."""
    data = read_yaml(description_path("long_arm"), "robot description")
    links = data["links"]
    base = links[1:]
    chosen = [dict(base[min(i, len(base) - 1)]) for i in range(passive)]
    scale = sum(l["dh"]["a"] for l in base) / sum(l["dh"]["a"] for l in chosen)
    out = [links[0]]
    for i, l in enumerate(chosen, start=2):
        l = {**l, "name": f"link_{i}", "joint": f"joint_{i}"}
        l["dh"] = {**l["dh"], "a": l["dh"]["a"] * scale}
        l["size"] = {**l["size"], "length": l["size"]["length"] * scale}
        l["mass"] = l["mass"] * scale
        l["com"] = [l["com"][0] * scale, *l["com"][1:]]
        l["inertia"] = {k: v * scale ** 3 if k in ("iyy", "izz") else v * scale for k, v in l["inertia"].items()}
        out.append(l)
    fold = [178.0 if i % 2 == 0 else -178.0 for i in range(passive)]
    working = [50.0] + [-95.0 if i % 2 == 0 else 95.0 for i in range(passive - 1)]
    data = {**{k: v for k, v in data.items() if k != "canopen"}, "name": f"generated_{passive + 1}_link",
            "links": out, "configurations": {"folded": {"deg": fold, "tolerance_deg": 4.0},
                                             "straight": {"deg": [0.0] * passive},
                                             "working": {"deg": working}}}
    return parse_description(data, f"<long_arm with {passive} passive links>")


def points(desc, box, n: int, seed: int):
    reach = math.hypot(desc.links[0].a, desc.links[0].d) + sum(l.a for l in desc.links[1:])
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        r, b = rng.uniform(0.3, 1.0) * reach, rng.uniform(-90, 90) * DEG
        x, y = box.base[0] + r * math.cos(b), box.base[1] + r * math.sin(b)
        if box.inside(x, y):
            out.append((x, y))
    return out


def run(desc, box, n: int, seed: int):
    planner = ReachPlanner(desc, box)
    start = ArmState(0.0, tuple(desc.configuration("folded")))
    warm = points(desc, box, 1, seed + 1000)[0]
    try:
        planner.plan(*warm, start=start)
    except ReachRefused:
        pass
    times, searched, moves, codes, planned = [], [], [], Counter(), []
    for x, y in points(desc, box, n, seed):
        t0 = time.perf_counter()
        try:
            plan = planner.plan(x, y, start=start)
            codes["planned"] += 1
            planned.append(True)
            searched.append(plan.searched)
            moves.append(len(plan.steps))
        except ReachRefused as e:
            codes[e.code.name] += 1
            planned.append(False)
        times.append(time.perf_counter() - t0)
        print(f"  {desc.name} ({x:.3f}, {y:.3f}) m: {times[-1]:.2f} s", flush=True)
    return times, searched, moves, codes, planned


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", type=int, default=12, help="points per box for the prototype (default 12)")
    ap.add_argument("--long-points", type=int, default=6, help="points for the 6- and 8-link arms (default 6)")
    ap.add_argument("--only", help="run only the arms whose name contains this")
    a = ap.parse_args(argv)
    large, small = load_wing_box("large_wing"), load_wing_box("small_wing")
    proto, long_arm, eight = load_description("prototype"), load_description("long_arm"), generated_arm()
    cases = [(proto, small, 1, a.points), (proto, large, 2, a.points), (long_arm, large, 3, a.long_points),
             (eight, large, 4, a.long_points)]
    print(f"{'arm':22s} {'box':10s} {'n':>2s} {'median':>8s} {'max':>8s} {'expanded':>14s} {'moves':>6s}  "
          "refusals / target")
    missed, medians = [], {}
    for desc, box, seed, n in cases:
        if a.only and a.only not in desc.name:
            continue
        times, searched, moves, codes, ok_ = run(desc, box, n, seed)
        med, worst = statistics.median(times), max(times)
        planned = [t for t, ok in zip(times, ok_) if ok]
        if planned:
            medians[desc.n] = statistics.median(planned)
        exp = f"{statistics.median(searched):.0f}/{max(searched)}" if searched else "-"
        mv = f"{statistics.median(moves):.0f}" if moves else "-"
        note = ", ".join(f"{k} {v}" for k, v in sorted(codes.items()))
        target = TARGETS.get(desc.name)
        if target:
            ok = med <= target[0] and worst <= target[1]
            note += (f"; median/target {med / target[0]:.2f}, max/target {worst / target[1]:.2f} "
                     f"{'ok' if ok else 'MISSED'}")
            if not ok:
                missed.append(f"{desc.name} in {box.name}")
        print(f"{desc.name:22s} {box.name:10s} {desc.n:2d} {med:7.2f}s {worst:7.2f}s {exp:>14s} {mv:>6s}  {note}",
              flush=True)
    if medians:
        print("median time of the planned points: " + ", ".join(f"{n} links {t:.2f} s" for n, t in sorted(medians.items())))
    print(f"\nbench_reach: {'all targets met' if not missed else 'MISSED: ' + ', '.join(missed)}")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
