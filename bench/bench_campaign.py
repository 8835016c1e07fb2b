#!/usr/bin/env python3
"""Seeded campaign: the paper's law, the precise law and the fast law, on the full dynamics.

Moves of joint_2 and joint_3 of the prototype, spread over the workspace (start and target in the
same band of the law's coordinate ``th = angle + offset``, at least 12 deg from a gravity-free
direction and 10 deg from a band boundary th = +-90 deg mod 180), with the friction scale drawn
from U[0, 2] (x the calibrated Coulomb friction), the model's A and alpha off by U[-10 %, +10 %]
(the plant keeps the true ones), encoder quantisation and noise (U[0.05, 0.3] counts) on. Every
move is run twice from the same state, plant seed and faults: with
:class:`~gravsnake_control.laws.move.LinkMove` (the paper's law) and with
:class:`~gravsnake_control.laws.precise.PreciseLinkMove`.

Goal of a move (the same for both laws): law (11), k1 = 1.2, k2 = 0.2 s, smallest k for the tilt
limit (auto_k), if the start is certified for it; otherwise law (22), k1 = 1, k2 = 0.2 s,
tf1 = max(4 s, 0.2 s/deg x the step), auto_k. position_tolerance 0.1 deg.

Times: the precise law's is its elapsed time to DONE. The paper's is LinkMove's own, except that
LinkMove's rest detection (|velocity estimate| <= 0.5 deg/s for rest_time) rarely fires with encoder
noise, so its move runs into the timeout; the paper's time is taken as the smaller of LinkMove's and
(the time the true link last moved + the stop rule LinkMove applies then: settle_time inside the
tolerance, rest_time outside), i.e. LinkMove's ending with a noise-proof rest detector.

The fast law (:class:`~gravsnake_control.laws.fast.FastLinkMove`) runs every move a third time, on a
plant that is not the controller's description: the plant is built from
:func:`~gravsnake_control.laws.fast.perturbed_description` (every link's mass x U[0.9, 1.1], its centre
of mass moved by U[-1, 1] cm per axis, seeded by the move's seed), the friction scale and encoder
noise as above, while the controller admits and runs with the nominal description (no further A or
alpha error), at every joint_states rate of ``--rate`` (default 500, 250 and 100 Hz: what a real
encoder bus gives). Its targets, at each rate and seed: every move within 0.1 deg of the target
(true angle), the tilt setpoint never above tilt_limit, the true tilt never above it by more than
one encoder count, and the move time (first non-zero tilt setpoint to the lock command) over
:func:`~gravsnake_control.laws.bound.minimum_time` (of the plant's own reduced parameters) at most
``RATIO_TARGETS[rate]`` (median, max): 1.1 / 1.3 at 500 Hz, 1.2 / 1.5 at 250 Hz, 1.3 / 2 at 100 Hz (a
rate between takes the next lower one's). The paper's and the precise law run at 500 Hz on their
plant (unperturbed, model error as above); ``--perturb-all`` runs them on the perturbed plant as
well (their columns then differ from the default run).

    .venv/bin/python bench/bench_campaign.py [--moves 50] [--seed 2024 7] [--rate 500 250 100]
                                             [--out out/bench] [--fast-only] [--perturb-all] [--workers N]

With no arguments (``make bench``): seeds 2024 and 7, the fast law at 500, 250 and 100 Hz.

The campaign is the spec ``config/campaigns/bench.yaml`` (its moves, plants and targets; the
options above change its seeds, moves, rates and laws), run by ``gravsnake campaign``'s runner
(:mod:`gravsnake_sim.campaign`) on an embedded Dask cluster of ``--workers`` processes (default:
the cores), its rows in ``out/bench/campaign/`` (made anew each run). The tables below are built
from those rows. Each law's time is over the bound of its own plant (the paper's and the precise
law's: the nominal plant).

Prints a table, the three laws side by side (median / p95 / max of |final error| (true), largest
tilt (true), time to the end, move time (the controller's ``move_time``; the paper's law: its time
above) and move time over minimum_time; fractions within 0.1 deg and no later), per seed, and the
fast law's table, rate x seed; writes ``campaign.csv`` (every seed's rows), ``campaign_fast.csv``
(the fast law's, every rate), ``campaign.md`` and ``campaign.png`` (the first seed's).
Exits 1 if the fast law misses a target at any rate and seed, if the precise law misses 0.1 deg (true final error) or 1.5 deg (true tilt) on any move,
or the time of the paper's law on a move where the paper's law ends within ``COMPARABLE`` (1 deg)
of the target. Where the paper's law sticks farther away it has not done the move, and its early
end is no time to beat: those moves are reported (``no later`` column and the table's first
"no later" row), not counted as misses.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from gravsnake_sim.closed_loop import simulate_move  # noqa: E402
from gravsnake_control.robot.description import load_description  # noqa: E402
from gravsnake_control.laws.bound import minimum_time_of  # noqa: E402
from gravsnake_control.robot.description import perturbed_description  # noqa: E402
from gravsnake_sim.campaign import spec as campaign_spec  # noqa: E402
from gravsnake_sim.campaign.runner import read_table, run_campaign  # noqa: E402
from gravsnake_sim.campaign.task import goal_gains as task_gains  # noqa: E402
from gravsnake_control.laws.law import Gains  # noqa: E402

SPEC = campaign_spec.load_spec("bench")
DEG = math.pi / 180.0
TILT_LIMIT = SPEC.controller["tilt_limit"]
TOL = SPEC.controller["position_tolerance"]
GOAL_ERROR = 0.1 * DEG
COMPARABLE = 1.0   # deg: the time comparison counts where the paper's law ends this close
# fast law: move time / minimum time, (median, max) by joint_states rate (Hz): the spec's targets
RATIO_TARGETS = {r: (SPEC.targets["fast"]["ratio_median"][r], SPEC.targets["fast"]["ratio_max"][r])
                 for r in SPEC.targets["fast"]["ratio_median"]}
RATES = SPEC.laws["fast"].rates
MASS, COM = SPEC.plant["mass"], SPEC.plant["com"]     # the fast law's plant
FAST_KWARGS: dict = {}               # FastLinkMove settings of fast_row (tests, tuning)


@dataclass
class Move:
    index: int
    joint: str
    q0: tuple          # passive angles, rad
    target: float      # rad
    friction: float    # scale
    dA: float
    dalpha: float
    noise: float       # counts
    seed: int


def draw_moves(desc, n: int, seed: int) -> list[Move]:
    """n seeded moves over the workspace: the bench spec's (:func:`gravsnake_sim.campaign.spec.draw_moves`)."""
    return [Move(k, d["joint"], tuple(d["q0"]), d["target"], d["friction"], d["dA"], d["dalpha"], d["noise"],
                 d["plant_seed"])
            for k, d in enumerate(campaign_spec.draw_moves(desc, SPEC.moves, SPEC.plant, n, seed))]


def goal_gains(desc, m: Move) -> tuple[Gains, str]:
    """The goal's gains (:func:`gravsnake_sim.campaign.task.goal_gains`) and its law, "11" or "22"."""
    g = task_gains(desc, m.q0, m.joint, m.target, m.dA, m.dalpha, TILT_LIMIT)
    return g, "22" if g.tf1 > 0 else "11"


def run_one(desc, m: Move, law_name: str, gains: Gains, perturb: bool = False, **kw):
    """One move; ``perturb``: on the perturbed plant, the controller with the nominal description."""
    from gravsnake_sim.full import FullDynamics
    from gravsnake_sim.plant import Faults
    plant_desc = perturbed_description(desc, m.seed, MASS, COM) if perturb else desc
    plant = FullDynamics(plant_desc, q0=list(m.q0), seed=m.seed,
                         faults=Faults(friction_scale=m.friction, encoder_noise=m.noise))
    if perturb:
        return simulate_move(plant, m.joint, m.target, gains, law=law_name, tilt_limit=TILT_LIMIT,
                             position_tolerance=TOL, auto_k=True, timeout=60.0, controller_desc=desc, **kw)
    return simulate_move(plant, m.joint, m.target, gains, law=law_name, tilt_limit=TILT_LIMIT,
                         position_tolerance=TOL, auto_k=True, timeout=60.0,
                         model_error=(m.dA, m.dalpha), **kw)


def arrival(out) -> float:
    """Move time of a run, as the controller reports it: first non-zero tilt setpoint to the lock
    command (NaN if the move did not succeed)."""
    return out.result.move_time if out.result.success else math.nan


def ratio_targets(rate: float) -> tuple[float, float]:
    """The fast law's (median, max) ratio targets at a joint_states rate: those of the highest
    tabulated rate not above it (a slower bus is held to no stricter target than the next one)."""
    known = [r for r in sorted(RATIO_TARGETS) if r <= rate + 1e-9]
    if not known:
        raise ValueError(f"no ratio target at {rate:g} Hz (targets from {min(RATIO_TARGETS):g} Hz)")
    return RATIO_TARGETS[known[-1]]


def fast_row(desc, m: Move, perturb: bool = True, rate: float = 500.0) -> dict:
    """The fast law's run of a move at joint_states ``rate`` (Hz) and its measures (true angle,
    true tilt, times)."""
    nominal = Move(**{**m.__dict__, "dA": 0.0, "dalpha": 0.0}) if perturb else m
    gains, _ = goal_gains(desc, nominal)
    f = run_one(desc, m, "fast", gains, perturb, js_rate=rate, **FAST_KWARGS)
    plant_desc = perturbed_description(desc, m.seed, MASS, COM) if perturb else desc
    i = desc.joint_index(m.joint)
    T = minimum_time_of(plant_desc, list(m.q0), m.joint, m.target, TILT_LIMIT)
    mt = arrival(f)
    res = desc.encoder.resolution
    row = dict(fast_err=f.true_final_error / DEG, fast_meas=f.result.final_error / DEG,
               fast_tilt=f.max_true_tilt / DEG,
               fast_setpoint=float(np.max(np.abs(f.trace["tilt_setpoint"]))) / DEG,
               fast_time=f.result.elapsed, fast_move_time=mt, fast_min_time=T, fast_ratio=mt / T,
               fast_code=f.result.code, fast_pulses=f.move.breakaways, fast_handover=f.move.handover_reason,
               fast_rate=rate)
    row["fast_ok"] = bool(abs(row["fast_err"]) <= 0.1 and row["fast_setpoint"] <= TILT_LIMIT / DEG + 1e-9
                          and row["fast_tilt"] <= (TILT_LIMIT + res) / DEG
                          and row["fast_ratio"] <= ratio_targets(rate)[1])
    _ = i
    return row


def paper_time(out, settle_time=0.3, rest_time=2.0) -> float:
    """LinkMove's time, or its ending with a noise-proof rest detector if that is sooner."""
    r = out.result
    extra = settle_time if abs(out.true_final_error) <= TOL else rest_time
    return min(r.elapsed, out.last_motion + extra)


def stats(x) -> tuple[float, float, float]:
    x = np.asarray(x, float)
    return float(np.median(x)), float(np.percentile(x, 95)), float(np.max(x))


def campaign_spec_of(args):
    """The bench spec with the command line's seeds, moves, rates and laws."""
    fast = campaign_spec.LawRuns(tuple(args.rate), "perturbed")
    laws = {"fast": fast}
    if not args.fast_only:
        other = campaign_spec.LawRuns((args.rate[0],), "perturbed" if args.perturb_all else "model_error")
        laws = {"paper": other, "precise": other, "fast": fast}
    return replace(SPEC.with_moves(args.moves), laws=laws, seeds=tuple(args.seed))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--moves", type=int, default=50)
    ap.add_argument("--seed", type=int, nargs="+", default=[2024, 7])
    ap.add_argument("--rate", type=float, nargs="+", default=list(RATES), metavar="HZ",
                    help="joint_states rates the fast law runs at (default 500 250 100)")
    ap.add_argument("--out", default=str(ROOT / "out" / "bench"))
    ap.add_argument("--fast-only", action="store_true", help="run only the fast law (tuning)")
    ap.add_argument("--perturb-all", action="store_true",
                    help="run the paper's and the precise law on the perturbed plant as well")
    ap.add_argument("--workers", type=int, help="Dask worker processes (default: the cores)")
    args = ap.parse_args(argv)
    for r in args.rate:
        ratio_targets(r)              # refuse a rate without a target before any move runs
    desc = load_description(SPEC.description)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    t_wall = time.monotonic()
    spec = campaign_spec_of(args)
    results = out_dir / "campaign"
    shutil.rmtree(results, ignore_errors=True)     # a bench measures: every task runs again
    run = run_campaign(spec, results, workers=args.workers)
    by = {(r["seed"], r["index"], r["law"], r["rate"]): r for r in read_table(results)}
    lost = [r["key"] for r in by.values() if r["status"] != "done"]
    print(f"{run.total} tasks on {args.workers or len(os.sched_getaffinity(0))} workers in {run.wall:.0f} s "
          f"({run.errors} errors, {run.lost} lost); rows in {results}")
    fast: dict[tuple[int, float], list] = {}
    failed = bool(lost)
    for k, seed in enumerate(args.seed):
        moves = draw_moves(desc, args.moves, seed)
        if not args.fast_only:
            rows, ok = all_laws(desc, moves, by, args, seed, out_dir, first=k == 0)
            failed |= not ok
            for r in rows:
                r["seed"] = seed
            for rate in args.rate[1:]:
                fast[seed, rate] = fast_only(desc, moves, by, seed, rate)
            fast[seed, args.rate[0]] = [r for r in rows if not r["rejected"]]
            _write_csv(out_dir / ("campaign.csv" if k == 0 else f"campaign_{seed}.csv"), rows)
        else:
            for rate in args.rate:
                fast[seed, rate] = fast_only(desc, moves, by, seed, rate)
    table = fast_table(fast, args.seed, args.rate)
    print(table)
    fast_rows = [dict(seed=sd, **{kk: v for kk, v in r.items() if kk.startswith("fast") or kk == "index"})
                 for (sd, _), rows in fast.items() for r in rows]
    _write_csv(out_dir / "campaign_fast.csv", fast_rows)
    md = out_dir / "campaign.md"
    md.write_text((md.read_text() + "\n" if md.exists() and not args.fast_only else "") + table + "\n")
    fail = []
    for (seed, rate), rows in fast.items():
        if fast_verdict(rows, rate, f"seed {seed}, {rate:g} Hz"):
            fail.append((seed, rate))
    print(f"campaign: {len(args.seed)} seeds, fast law at {', '.join(f'{r:g}' for r in args.rate)} Hz "
          f"({time.monotonic() - t_wall:.0f} s)")
    if lost:
        print(f"FAIL: {len(lost)} tasks without an outcome: {lost[:10]}")
    if fail:
        print("FAIL (fast law) at " + ", ".join(f"seed {s} {r:g} Hz" for s, r in fail))
    return 1 if fail or failed else 0


def _write_csv(path: Path, rows: list) -> None:
    keys: list = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow(r)


def row_paper_time(r: dict, settle_time=0.3, rest_time=2.0) -> float:
    """:func:`paper_time` of a campaign row."""
    extra = settle_time if abs(r["final_error"]) <= TOL else rest_time
    return min(r["elapsed"], r["last_motion"] + extra)


def fast_fields(r: dict, rate: float) -> dict:
    """The fast law's columns (``fast_*``, degrees) of its campaign row at ``rate``."""
    res = load_description(SPEC.description).encoder.resolution
    row = dict(fast_err=r["final_error"] / DEG, fast_meas=r["measured_error"] / DEG, fast_tilt=r["max_tilt"] / DEG,
               fast_setpoint=r["max_setpoint"] / DEG, fast_time=r["elapsed"], fast_move_time=r["move_time"],
               fast_min_time=r["bound"], fast_ratio=r["ratio"], fast_code=r["code"], fast_pulses=r["breakaways"],
               fast_handover=r["handover"], fast_rate=rate)
    row["fast_ok"] = bool(abs(row["fast_err"]) <= 0.1 and row["fast_setpoint"] <= TILT_LIMIT / DEG + 1e-9
                          and row["fast_tilt"] <= (TILT_LIMIT + res) / DEG
                          and row["fast_ratio"] <= ratio_targets(rate)[1])
    return row


def all_laws(desc, moves, by: dict, args, seed: int, out_dir: Path, first: bool) -> tuple[list, bool]:
    """The three laws on every move of one seed (the fast law at the first rate), from the campaign's
    rows ``by`` (seed, move, law, rate); the rows and whether the precise law met its targets.
    Writes campaign.md (and .png for the ``first`` seed)."""
    rows = []
    rate = args.rate[0]
    print(f"seed {seed}: paper and precise law at {rate:g} Hz, fast law at {rate:g} Hz")
    print(" #  joint    start  target  fric   dA     dal  noise law | paper: err   tilt   time | "
          "precise: err  tilt   time  pulses | fast: err  tilt   time  T_min ratio | ok", flush=True)
    for m in moves:
        i = desc.joint_index(m.joint)
        _, which = goal_gains(desc, Move(**{**m.__dict__, "dA": 0.0, "dalpha": 0.0}) if args.perturb_all else m)
        p, q, f = (by[seed, m.index, law, rate] for law in ("paper", "precise", "fast"))
        bad = [r for r in (p, q, f) if r["status"] != "done" or r["rejected"]]
        if bad:
            print(f"{m.index:2d} rejected: {bad[0]['message'] or bad[0]['error']}", flush=True)
            rows.append(dict(index=m.index, rejected=bad[0]["message"] or bad[0]["error"]))
            continue
        fr = fast_fields(f, rate)
        tp = row_paper_time(p)
        row = dict(index=m.index, joint=m.joint, start=m.q0[i - 1] / DEG, target=m.target / DEG,
                   friction=m.friction, dA=m.dA, dalpha=m.dalpha, noise=m.noise, law=which,
                   paper_err=p["final_error"] / DEG, paper_meas=p["measured_error"] / DEG,
                   paper_tilt=p["max_tilt"] / DEG, paper_time=tp, paper_elapsed=p["elapsed"],
                   paper_code=p["code"], precise_err=q["final_error"] / DEG,
                   precise_meas=q["measured_error"] / DEG, precise_tilt=q["max_tilt"] / DEG,
                   precise_time=q["elapsed"], precise_code=q["code"],
                   pulses=q["breakaways"], rung=q["level"], rejected="")
        T = fr["fast_min_time"]
        row.update(paper_setpoint=p["max_setpoint"] / DEG, precise_setpoint=q["max_setpoint"] / DEG,
                   paper_move_time=p["move_time"], precise_move_time=q["move_time"])
        # the paper's law rarely passes its rest test with encoder noise (module docstring): its
        # ratio uses its noise-proof time (paper_time) instead
        row["paper_ratio"] = tp / p["bound"]
        row["precise_ratio"] = row["precise_move_time"] / q["bound"]
        row.update(fr)
        row["no_later"] = row["precise_time"] <= tp + 1e-9
        row["ok"] = (abs(row["precise_err"]) <= 0.1 and row["precise_tilt"] <= 1.5
                     and (row["no_later"] or abs(row["paper_err"]) > COMPARABLE))
        rows.append(row)
        print(f"{m.index:2d} {m.joint} {row['start']:7.1f} {row['target']:7.1f} {m.friction:5.2f} "
              f"{m.dA:+.2f} {m.dalpha:+.2f} {m.noise:4.2f}  {which} | {row['paper_err']:+6.3f} "
              f"{row['paper_tilt']:5.2f} {tp:6.1f} | {row['precise_err']:+6.3f} {row['precise_tilt']:5.2f} "
              f"{row['precise_time']:6.1f} {row['pulses']:4d}   | {row['fast_err']:+6.3f} {row['fast_tilt']:5.2f} "
              f"{row['fast_move_time']:5.2f} {T:5.2f} {row['fast_ratio']:5.2f} | "
              f"{('ok' if row['no_later'] else 'ok (later; paper short)') if row['ok'] else 'MISS'}"
              f"{'' if row['fast_ok'] else ' FAST MISS'}", flush=True)
    done = [r for r in rows if not r["rejected"]]
    table = summary_table(done, len(rows) - len(done))
    print(table)
    md = out_dir / "campaign.md"
    md.write_text(("" if first else md.read_text() + "\n") + f"seed {seed}\n\n" + table + "\n")
    if first:
        figure(done, out_dir / "campaign.png")
    misses = [r["index"] for r in done if not r["ok"]]
    if misses or len(done) < len(rows):
        print(f"FAIL: the precise law misses on moves {misses} ({len(rows) - len(done)} rejected)")
        return rows, False
    later = [r["index"] for r in done if not r["no_later"]]
    print(f"PASS: all {len(done)} moves within 0.1 deg and 1.5 deg, no later than the paper's law where "
          f"it ends within {COMPARABLE:g} deg" + (f" (later on {later}, where it stops short)" if later else ""))
    return rows, True


def fast_verdict(rows, rate: float, name: str = "") -> list:
    """Print the fast law's verdict at joint_states ``rate``; the failed targets (empty: all met)."""
    fail = []
    r_med, r_max = ratio_targets(rate)
    bad = [r["index"] for r in rows if not r["fast_ok"]]
    if bad:
        fail.append(f"moves {bad} miss 0.1 deg, the tilt limit or the ratio {r_max:g}")
    x = np.asarray([r["fast_ratio"] for r in rows], float)
    x = np.where(np.isfinite(x), x, np.inf)
    med = float(np.median(x)) if len(x) else math.nan
    if not med <= r_med:
        fail.append(f"median ratio {med:.3f} > {r_med:g}")
    head = f" ({name})" if name else ""
    if fail:
        print(f"FAIL (fast law{head}): " + "; ".join(fail))
    else:
        print(f"PASS (fast law{head}): all {len(rows)} moves within 0.1 deg, setpoint <= the limit, tilt <= the "
              f"limit + 1 count, ratio median {med:.3f} <= {r_med:g}, max {np.max(x):.3f} <= {r_max:g}")
    return fail


def fast_only(desc, moves, by: dict, seed: int, rate: float) -> list:
    """The fast law's rows at joint_states ``rate`` (from the campaign's rows ``by``): a line per move."""
    print(f"fast law, seed {seed}, {rate:g} Hz", flush=True)
    print(" #  joint    start  target  fric  noise | err     meas  tilt   sp    time  T_min ratio pulses handover",
          flush=True)
    rows = []
    for m in moves:
        i = desc.joint_index(m.joint)
        f = by[seed, m.index, "fast", rate]
        if f["status"] != "done" or f["rejected"]:
            print(f"{m.index:2d} rejected: {f['message'] or f['error']}", flush=True)
            continue
        r = fast_fields(f, rate)
        r["index"] = m.index
        rows.append(r)
        print(f"{m.index:2d} {m.joint} {m.q0[i - 1] / DEG:7.1f} {m.target / DEG:7.1f} {m.friction:5.2f} {m.noise:4.2f} | "
              f"{r['fast_err']:+6.3f} {r['fast_meas']:+6.3f} {r['fast_tilt']:5.3f} {r['fast_setpoint']:5.3f} "
              f"{r['fast_move_time']:5.2f} {r['fast_min_time']:5.2f} {r['fast_ratio']:5.2f} {r['fast_pulses']:3d} "
              f"{r['fast_handover']}{'' if r['fast_ok'] else '  MISS'}", flush=True)
    return rows


def fast_table(fast: dict, seeds, rates) -> str:
    """The fast law's measures, rate x seed: ratio median / p95 / max, largest |error|, largest
    tilt setpoint, moves within 0.1 deg, against the rate's targets."""
    lines = ["fast law (FastLinkMove), perturbed plant: move time / minimum time of the plant's own reduced "
             "parameters; true final error after the lock",
             "",
             "| rate (Hz) | seed | ratio median / p95 / max | target (median, max) | largest \\|error\\| (deg) | "
             "largest tilt setpoint (deg) | within 0.1 deg |",
             "|---|---|---|---|---|---|---|"]
    for rate in rates:
        for seed in seeds:
            rows = fast.get((seed, rate), [])
            if not rows:
                continue
            x = np.asarray([r["fast_ratio"] for r in rows], float)
            md, p95, mx = stats(np.where(np.isfinite(x), x, np.inf))
            tm, tx = ratio_targets(rate)
            err = max(abs(r["fast_err"]) for r in rows)
            sp = max(r["fast_setpoint"] for r in rows)
            within = sum(abs(r["fast_err"]) <= 0.1 for r in rows)
            lines.append(f"| {rate:g} | {seed} | {md:.2f} / {p95:.2f} / {mx:.2f} | {tm:g}, {tx:g} | {err:.3f} | "
                         f"{sp:.3f} | {within} / {len(rows)} |")
    return "\n".join(lines)


def summary_table(rows, rejected: int) -> str:
    """The three laws side by side: error, tilt, times and time over the bound (median / p95 / max)."""
    n = len(rows)
    laws = ("paper", "precise", "fast")
    lines = [f"{n} moves on the full dynamics ({rejected} rejected by admission); true final error, true "
             "largest tilt; move time = first non-zero tilt setpoint to the lock command (the paper's law: "
             "its noise-proof time), over minimum_time of the plant's own reduced parameters",
             "",
             "| median / p95 / max | paper's law (LinkMove) | precise law (PreciseLinkMove) | "
             "fast law (FastLinkMove, perturbed plant) |",
             "|---|---|---|---|"]

    def cell(x, fmt):
        x = np.asarray(x, float)
        bad = int((~np.isfinite(x)).sum())
        md, p95, mx = stats(np.where(np.isfinite(x), x, np.inf))
        return " / ".join(fmt.format(v) for v in (md, p95, mx)) + (f" ({bad} not arrived)" if bad else "")

    for name, key, fmt in (("abs final error (deg)", "err", "{:.3f}"), ("largest tilt (deg)", "tilt", "{:.3f}"),
                           ("time to the end (s)", "time", "{:.2f}"),
                           ("move time (s)", "move_time", "{:.2f}"),
                           ("move time / minimum time", "ratio", "{:.2f}")):
        cells = []
        for law in laws:
            k = "paper_time" if (law, key) == ("paper", "move_time") else f"{law}_{key}"
            vals = [abs(r[k]) if key == "err" else r[k] for r in rows]
            cells.append(cell(vals, fmt))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    frac = {law: (np.mean([abs(r[f"{law}_err"]) <= 0.1 for r in rows]),
                  np.mean([r[f"{law}_tilt"] <= 1.5 for r in rows]),
                  max(r[f"{law}_setpoint"] for r in rows)) for law in laws}
    lines.append("| fraction within 0.1 deg | " + " | ".join(f"{frac[law][0]:.2f}" for law in laws) + " |")
    lines.append("| fraction with tilt <= 1.5 deg | " + " | ".join(f"{frac[law][1]:.2f}" for law in laws) + " |")
    lines.append("| largest tilt setpoint (deg) | " + " | ".join(f"{frac[law][2]:.3f}" for law in laws) + " |")
    nl = np.mean([r["precise_time"] <= r["paper_time"] + 1e-9 for r in rows])
    lines.append(f"| fraction finishing no later than the paper's law | - | {nl:.2f} | - |")
    for lim in (COMPARABLE, 0.1):
        comp = [r for r in rows if abs(r["paper_err"]) <= lim]
        if comp:
            nlc = np.mean([r["precise_time"] <= r["paper_time"] + 1e-9 for r in comp])
            lines.append(f"| same, among the {len(comp)} moves the paper's law ends within {lim:g} deg | - | {nlc:.2f} | - |")
    ratio = np.median([r["precise_time"] / max(r["paper_time"], 1e-9) for r in rows])
    lines.append(f"| median time ratio precise / paper | - | {ratio:.2f} | - |")
    return "\n".join(lines)


def figure(rows, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(13, 4))
    for law, c in (("paper", "tab:orange"), ("precise", "tab:blue")):
        ax[0].hist([abs(r[f"{law}_err"]) for r in rows], bins=np.linspace(0, max(1.0, max(abs(r["paper_err"]) for r in rows)), 30),
                   alpha=0.6, color=c, label=law)
        ax[1].hist([r[f"{law}_tilt"] for r in rows], bins=np.linspace(0, 1.6, 33), alpha=0.6, color=c, label=law)
    ax[0].axvline(0.1, color="k", ls="--", lw=1)
    ax[0].set(xlabel="|true final error| (deg)", ylabel="moves", title="final error")
    ax[1].axvline(1.5, color="k", ls="--", lw=1)
    ax[1].set(xlabel="largest true tilt (deg)", title="largest tilt")
    tp = [r["paper_time"] for r in rows]
    tq = [r["precise_time"] for r in rows]
    sc = ax[2].scatter(tp, tq, c=[r["friction"] for r in rows], cmap="viridis", s=18)
    hi = max(max(tp), max(tq)) * 1.05
    ax[2].plot([0, hi], [0, hi], "k--", lw=1)
    ax[2].set(xlabel="paper's law time (s)", ylabel="precise law time (s)", title="time (colour: friction scale)")
    fig.colorbar(sc, ax=ax[2])
    for a in ax[:2]:
        a.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
