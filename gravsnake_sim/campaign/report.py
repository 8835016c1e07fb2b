"""A campaign's verdict against its spec's targets, its summary and its figures.

:func:`verdicts` holds the rows to the spec's targets (``TARGETS`` of
:mod:`~gravsnake_sim.campaign.spec`; every task must also have a row with status ``done``);
:func:`write_report` writes ``summary.md`` (the targets passed or failed, the statistics by law
and rate, the worst cases with their seeds and the command that replays each, a fault's time
until safe and excursion) and the figures: time over the bound per law, the final error against
the one-count line, the largest tilt. Degrees and percentages here only: the rows are radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gravsnake_control.robot.description import load_description
from gravsnake_control.units import DEG

from .spec import Spec, expand


@dataclass
class Verdict:
    """One target held against a group of rows."""

    target: str
    group: str          # a law, 'all', or 'tasks' (every task has a done row)
    value: float        # what the rows give
    limit: float
    passed: bool
    detail: str = ""    # the rows that miss it (keys), or how many


def _ratio_limit(v, rate: float) -> float:
    """A ratio target at a rate: a number, or that of the highest tabulated rate not above it."""
    if not isinstance(v, dict):
        return float(v)
    known = [r for r in sorted(v) if r <= rate + 1e-9]
    return float(v[known[-1]]) if known else math.nan


def _finite_max(x) -> float:
    x = np.asarray(x, float)
    x = np.where(np.isnan(x), np.inf, x)
    return float(np.max(x)) if x.size else math.nan


def verdicts(spec: Spec, rows: list[dict]) -> list[Verdict]:
    """Every target of ``spec`` held against ``rows``, law by law and rate by rate.

    Parameters
    ----------
    spec : Spec
    rows : list of dict
        The campaign's rows (:func:`~gravsnake_sim.campaign.runner.read_table`).

    Returns
    -------
    list of Verdict
        First "every task done" (each task of the spec has a row with status ``done``), then one
        a target, law and rate (``all``: every law of the spec).
    """
    tasks = expand(spec)
    by_key = {r["key"]: r for r in rows}
    missing = [t["key"] for t in tasks if by_key.get(t["key"], {}).get("status") != "done"]
    out = [Verdict("every task done", "tasks", len(tasks) - len(missing), len(tasks), not missing,
                   ", ".join(f"{k} ({by_key[k]['status'] if k in by_key else 'no row'})" for k in missing[:10]))]
    res = load_description(spec.description).encoder.resolution
    limit = spec.controller["tilt_limit"]
    done = [r for r in rows if r["status"] == "done"]
    for group, targets in spec.targets.items():
        laws = list(spec.laws) if group == "all" else [group]
        for law in laws:
            for rate in spec.laws[law].rates:
                sel = [r for r in done if r["law"] == law and r["rate"] == rate]
                name = f"{law} {rate:g} Hz"
                for target, v in targets.items():
                    out.append(_verdict(target, v, sel, name, rate, limit, res))
    return out


def _verdict(target: str, v, sel: list[dict], name: str, rate: float, limit: float, res: float) -> Verdict:
    def every(values, lim, scale=1.0):
        vals = np.asarray(values, float)
        bad = [r["key"] for r, x in zip(sel, vals) if not x <= lim]
        return Verdict(target, name, _finite_max(vals) / scale, lim / scale, not bad,
                       f"{len(bad)} miss: {', '.join(bad[:5])}" if bad else "")

    if target == "final_error_deg":
        return every([abs(r["final_error"]) for r in sel], v * DEG, DEG)
    if target == "max_tilt_deg":
        return every([r["max_tilt"] for r in sel], v * DEG, DEG)
    if target == "tilt_over_limit_counts":
        return every([r["max_tilt"] for r in sel], limit + v * res, DEG)
    if target == "setpoint_within_limit":
        return every([r["max_setpoint"] for r in sel], limit + 1e-12, DEG)
    if target == "ratio_max":
        return every([r["ratio"] for r in sel], _ratio_limit(v, rate))
    if target == "ratio_median":
        x = np.asarray([r["ratio"] for r in sel], float)
        med = float(np.median(np.where(np.isnan(x), np.inf, x))) if x.size else math.nan
        lim = _ratio_limit(v, rate)
        return Verdict(target, name, med, lim, med <= lim)
    if target == "until_safe_s":
        return every([r["until_safe"] for r in sel], float(v))
    if target == "safe":
        bad = [r["key"] for r in sel if not r["safe"]]
        return Verdict(target, name, len(sel) - len(bad), len(sel), not bad, ", ".join(bad[:5]))
    if target == "arrived":
        bad = [r["key"] for r in sel if not r["success"]]
        return Verdict(target, name, len(sel) - len(bad), len(sel), not bad, ", ".join(bad[:5]))
    raise ValueError(f"unknown target {target!r}")


def replay_command(spec: Spec, results, key: str) -> str:
    """The command that runs one task again and compares it with its stored row."""
    return f"gravsnake campaign {spec.path} --results {results} --replay {key}"


def _stats(x) -> str:
    x = np.asarray([v for v in x if v is not None], float)
    ok = x[np.isfinite(x)]
    bad = x.size - ok.size
    if not ok.size:
        return f"- ({bad} not arrived)" if bad else "-"
    return (f"{np.median(ok):.3f} / {np.percentile(ok, 95):.3f} / {np.max(ok):.3f}"
            + (f" (of {ok.size}; {bad} not arrived)" if bad else ""))


def summary(spec: Spec, rows: list[dict], results, worst: int = 5) -> tuple[str, bool]:
    """The report's text and the verdict.

    Parameters
    ----------
    spec : Spec
    rows : list of dict
    results : path
        The results folder (named in the replay commands).
    worst : int
        Rows listed by largest |final error| and by largest time over the bound.

    Returns
    -------
    text : str
        Markdown: the targets passed or failed, the statistics by law and rate, the faults' times
        until safe and excursions, the worst cases with their replay commands, time per task.
    passed : bool
        Every target met.
    """
    vs = verdicts(spec, rows)
    ok = all(v.passed for v in vs)
    lines = [f"# Campaign {spec.name}: {'PASS' if ok else 'FAIL'}", "",
             f"{len(rows)} rows of {spec.path} ({spec.dynamics} dynamics, {spec.description}); results {results}", "",
             "| target | group | value | limit | result |", "|---|---|---|---|---|"]
    for v in vs:
        lines.append(f"| {v.target} | {v.group} | {v.value:.4g} | {v.limit:.4g} | "
                     f"{'pass' if v.passed else 'FAIL ' + v.detail} |")
    lines += ["", "median / p95 / max by law and rate (degrees; ratio = move time / minimum_time of the plant)", "",
              "| law | rate (Hz) | rows | \\|final error\\| (deg) | largest tilt (deg) | move time / bound | outcomes |",
              "|---|---|---|---|---|---|---|"]
    for law, runs in spec.laws.items():
        for rate in runs.rates:
            sel = [r for r in rows if r["law"] == law and r["rate"] == rate and r["status"] == "done"]
            outcomes: dict = {}
            for r in sel:
                outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
            lines.append(f"| {law} | {rate:g} | {len(sel)} | {_stats([abs(r['final_error']) / DEG for r in sel])} | "
                         f"{_stats([r['max_tilt'] / DEG for r in sel])} | {_stats([r['ratio'] for r in sel])} | "
                         + ", ".join(f"{k} {n}" for k, n in sorted(outcomes.items())) + " |")
    faults = [r for r in rows if r["fault"]]
    if faults:
        lines += ["", "| scenario | law, rate | until safe (s) | excursion after (deg) | largest tilt after (deg) | "
                  "final error (deg) | how it ended |", "|---|---|---|---|---|---|---|"]
        for r in sorted(faults, key=lambda r: (r["fault"], r["law"], r["rate"], r["seed"])):
            lines.append(f"| {r['fault']} | {r['law']} {r['rate']:g} Hz | {r['until_safe']:.3f} | "
                         f"{r['excursion'] / DEG:+.3f} | {r['tilt_after'] / DEG:.3f} | {r['final_error'] / DEG:+.3f} | "
                         f"{(r['ended'] or r['error']).replace('|', '/')} |")
    lines += ["", f"worst {worst} by |final error| and by time over the bound, with the command that replays each", "",
              "| by | key | law | rate | seed | move | joint | start -> target (deg) | \\|error\\| (deg) | ratio | replay |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    done = [r for r in rows if r["status"] == "done"]
    for by, key in (("error", lambda r: abs(r["final_error"])), ("ratio", lambda r: r["ratio"])):
        ranked = sorted((r for r in done if not math.isnan(key(r))), key=lambda r: -key(r))[:worst]
        for r in ranked:
            lines.append(f"| {by} | {r['key']} | {r['law']} | {r['rate']:g} | {r['seed']} | {r['index']} | {r['joint']} | "
                         f"{r['start'] / DEG:.1f} -> {r['target'] / DEG:.1f} | {abs(r['final_error']) / DEG:.3f} | "
                         f"{r['ratio']:.3f} | `{replay_command(spec, results, r['key'])}` |")
    bad = [r for r in rows if r["status"] != "done"]
    if bad:
        lines += ["", "rows that did not run to an outcome:", ""]
        lines += [f"- {r['key']} ({r['status']}): {r['error']}" for r in bad]
    wall = np.asarray([r["wall_s"] for r in rows if r["wall_s"] is not None], float)
    if wall.size:
        lines += ["", f"time per task (wall, on its worker): median {np.median(wall):.2f} s, max {np.max(wall):.2f} s, "
                      f"sum {np.sum(wall):.0f} s"]
    return "\n".join(lines) + "\n", ok


def figures(spec: Spec, rows: list[dict], out: Path) -> list[Path]:
    """The figures (PNG, matplotlib's Agg): time over the bound per law, |final error| against the
    one-count line, the largest tilt against the limit."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    res = load_description(spec.description).encoder.resolution
    done = [r for r in rows if r["status"] == "done"]
    laws = list(spec.laws)
    paths = []
    for name, draw in (("ratio", _ratio_axes), ("error", _error_axes), ("tilt", _tilt_axes)):
        fig, axes = plt.subplots(1, len(laws), figsize=(4.2 * len(laws), 3.4), squeeze=False)
        for ax, law in zip(axes[0], laws):
            for rate in spec.laws[law].rates:
                draw(ax, [r for r in done if r["law"] == law and r["rate"] == rate], f"{rate:g} Hz", res,
                     spec.controller["tilt_limit"])
            ax.set_title(law)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=8)
        fig.tight_layout()
        path = out / f"{name}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths


def _ratio_axes(ax, rows, label, res, limit):
    x = np.asarray([r["ratio"] for r in rows], float)
    x = x[np.isfinite(x)]
    if x.size:
        ax.hist(x, bins=np.linspace(1.0, max(2.0, float(x.max())), 40), alpha=0.6, label=label)
    ax.set(xlabel="move time / minimum time", ylabel="moves")


def _error_axes(ax, rows, label, res, limit):
    x = np.asarray([abs(r["final_error"]) / DEG for r in rows], float)
    x = x[np.isfinite(x)]
    if x.size:
        ax.hist(x, bins=np.linspace(0.0, max(2 * res / DEG, float(x.max())), 40), alpha=0.6, label=label)
    ax.axvline(res / DEG, color="k", ls="--", lw=1)
    ax.set(xlabel="|true final error| (deg); dashed: one count", ylabel="moves")


def _tilt_axes(ax, rows, label, res, limit):
    x = np.asarray([r["max_tilt"] / DEG for r in rows], float)
    x = x[np.isfinite(x)]
    if x.size:
        ax.hist(x, bins=np.linspace(0.0, (limit + 2 * res) / DEG, 40), alpha=0.6, label=label)
    ax.axvline(limit / DEG, color="k", ls="--", lw=1)
    ax.set(xlabel="largest true tilt (deg); dashed: the limit", ylabel="moves")


def write_report(spec: Spec, rows: list[dict], results, out) -> tuple[Path, bool]:
    """Write ``summary.md`` and the figures into ``out``; the summary's path and the verdict."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    text, ok = summary(spec, rows, results)
    path = out / "summary.md"
    path.write_text(text + "\n" + "\n".join(f"![{p.stem}]({p.name})" for p in figures(spec, rows, out)) + "\n")
    return path, ok
