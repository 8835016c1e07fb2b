"""Units and angles, once: SI and radians inside (REP 103), degrees only at the edges for people.

Pure Python; imports nothing of ours, so every layer may use it.
"""

from __future__ import annotations

import math

DEG = math.pi / 180.0          # rad in a degree: ``x * DEG`` is radians, ``x / DEG`` degrees
TILT_LIMIT = 1.5 * DEG         # rad: the default largest |tilt| of link 1 (the paper's 1.5 deg)


def wrap(x: float) -> float:
    """The angle ``x`` (rad) wrapped into [-pi, pi)."""
    return (x + math.pi) % (2 * math.pi) - math.pi
