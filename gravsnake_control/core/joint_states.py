"""The newest joint_states sample as the controller keeps it, and whether it is stale.

Pure Python (no rclpy). What the controller does when joint_states stop is its own
(:meth:`gravsnake_control.core.controller.Controller.check_stale`); :class:`LatestSample` says
when that is.
"""

from __future__ import annotations

import math
from typing import Sequence


class LatestSample:
    """The newest joint_states sample: every joint's position and velocity (the description's
    order), its stamp, and when it came on the node's clock.

    Parameters
    ----------
    n : int
        Number of joints. Positions are nan until the first sample.
    """

    def __init__(self, n: int):
        self.positions = [math.nan] * n
        self.velocities = [0.0] * n
        self.stamp = -1                      # ns, of the newest sample
        self.received: int | None = None     # node clock ns at its reception
        self._stale_seen = False

    def take(self, now: int, stamp: int, positions: Sequence[float], velocities: Sequence[float]) -> int:
        """A new sample, received at ``now`` (ns); returns the gap since the previous one (ns, 0
        for the first)."""
        self.positions[:] = positions
        self.velocities[:] = velocities
        self.stamp = stamp
        gap = 0 if self.received is None else now - self.received
        self.received = now
        return gap

    def fresh(self, now: int, timeout: float) -> bool:
        """True if the newest sample arrived within ``timeout`` (s) of ``now`` (ns)."""
        return self.received is not None and now - self.received <= timeout * 1e9

    def stale(self, now: int, timeout: float, late: bool = False) -> str | None:
        """How old joint_states are, for a message, once they are stale (older than ``timeout``,
        s); None while they are fresh. A tick that comes ``late`` (the controller itself was not
        scheduled) may run before the samples that queued up meanwhile are taken: its first
        look only notes the silence (None), and the next judges it."""
        if self.fresh(now, timeout):
            self._stale_seen = False
            return None
        if late and not self._stale_seen:
            self._stale_seen = True
            return None
        self._stale_seen = False
        return "never received" if self.received is None else f"last {(now - self.received) * 1e-9:.3f} s ago"
