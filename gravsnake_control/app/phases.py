"""Where a deployment's time goes: the phase times of its links as a table.

The rows are LinkReport messages or :class:`~gravsnake_control.core.sequencer.LinkOutcome`
objects (the same field names): a link's ``elapsed`` is the sum of its ``check_time``,
``release_time``, ``move_time``, ``lock_time``, ``settle_time`` and ``verify_time``, and its move
compares with ``minimum_time``, the bang-bang bound (``docs/fast.md``).
"""

from __future__ import annotations

import math
from typing import Iterable

# (column, field), in the order a link goes through them
PHASES = (("check", "check_time"), ("release", "release_time"), ("move", "move_time"),
          ("lock", "lock_time"), ("settle", "settle_time"), ("verify", "verify_time"))


def _value(row, name: str) -> float:
    v = float(getattr(row, name, math.nan))
    return v if math.isfinite(v) else math.nan


def moved(rows: Iterable) -> list:
    """The rows of links that moved (not skipped, a finite move time and bound)."""
    return [r for r in rows if not r.skipped and math.isfinite(_value(r, "move_time"))
            and _value(r, "minimum_time") > 0]


def phase_table(rows: Iterable, whole: float | None = None, indent: str = "  ") -> list[str]:
    """Lines of a table: one row per link that moved with its phase times (s), its elapsed time
    and bound; a row of sums; and, given ``whole`` (s, the goal's time from acceptance to
    result), that against the sum of the bounds."""
    rows = moved(rows)
    if not rows:
        return []
    head = f"{indent}{'joint':<8}" + "".join(f"{c:>8}" for c, _ in PHASES) + f"{'elapsed':>9}{'bound':>7}{'ratio':>7}"
    lines = [head]
    sums = {f: 0.0 for _, f in PHASES}
    elapsed = bound = 0.0
    for r in rows:
        values = [_value(r, f) for _, f in PHASES]
        for (_, f), v in zip(PHASES, values):
            sums[f] += v if math.isfinite(v) else 0.0
        e, b = _value(r, "elapsed"), _value(r, "minimum_time")
        elapsed, bound = elapsed + e, bound + b
        lines.append(f"{indent}{r.joint:<8}" + "".join(f"{v:8.3f}" for v in values) + f"{e:9.2f}{b:7.2f}{e / b:7.2f}")
    lines.append(f"{indent}{'all':<8}" + "".join(f"{sums[f]:8.3f}" for _, f in PHASES)
                 + f"{elapsed:9.2f}{bound:7.2f}{elapsed / bound:7.2f}")
    if whole is not None:
        lines.append(f"{indent}whole goal: {whole:.2f} s against {bound:.2f} s of bounds ({whole / bound:.2f}x); "
                     f"moves {sums['move_time']:.2f} s ({sums['move_time'] / bound:.2f}x), the rest "
                     f"{whole - sums['move_time']:.2f} s")
    return lines
