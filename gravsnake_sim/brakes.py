"""The pneumatic brakes of the passive joints, as the plants see them (:class:`BrakeBank`).

``True`` = engaged. All brakes start engaged. A commanded change takes effect ``engage_delay`` /
``release_delay`` after the command (a command back to the current state cancels a pending
change). If no brake command (any mapping, also an empty one, counts as a keep-alive) arrives
for the watchdog's timeout, every brake is commanded engaged. A brake listed in
``Faults.brake_fails_release`` / ``brake_fails_engage`` does not make that transition when it
falls due; the command stays unfulfilled (:meth:`BrakeBank.diagnostics`) and the next command
retries it. Time is the plant's step counter; delays are whole steps
(:func:`~gravsnake_sim.plant.steps_for`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from gravsnake_control.errors import PlantInputError
from gravsnake_control.robot.description import RobotDescription

__all__ = ["BrakeBank"]


class BrakeBank:
    """Commanded and actual states of the passive joints' brakes, their delays and watchdog.

    Parameters
    ----------
    desc : RobotDescription
    engage_steps, release_steps : dict of str to int
        Each brake's delays, steps.
    timeout_steps : int
        The watchdog: steps without a command after which every brake is commanded engaged.

    Attributes
    ----------
    index : dict of str to int
        Brake joint -> its index in the joint vector.
    commanded, actual : dict of str to bool
        What each brake is commanded to (after the watchdog) and what it does (after delays and
        faults). The plants read ``actual``; it changes only in :meth:`due`.
    timed_out : bool
        No command for the timeout (also before the first command).
    """

    def __init__(self, desc: RobotDescription, engage_steps: dict[str, int], release_steps: dict[str, int],
                 timeout_steps: int):
        self.index = {link.joint: i for i, link in enumerate(desc.links) if link.passive}
        self.commanded = {j: True for j in self.index}
        self.actual = {j: True for j in self.index}
        self._pending: dict[str, tuple[bool, int] | None] = {j: None for j in self.index}
        self._failed: dict[str, bool] = {}     # joint -> the transition that failed (its target state)
        self._engage, self._release = engage_steps, release_steps
        self._timeout = timeout_steps
        self._last: int | None = None          # step of the last command; None before the first
        self.timed_out = True
        self._failsafe = False                 # the watchdog fired on a command stream

    def command(self, k: int, engaged: Mapping[str, bool], keepalive: bool = True) -> int:
        """Command the named brakes at step ``k`` (others keep their command); the step of the
        next event this command makes (a transition falling due, the watchdog). A command that
        is not a ``keepalive`` (a stale one's engagements) leaves the watchdog running."""
        if not isinstance(engaged, Mapping):
            raise PlantInputError(f"brake command must be a mapping joint -> bool, got {type(engaged).__name__}")
        for j, v in engaged.items():
            if j not in self.index:
                raise PlantInputError(
                    f"brake command: unknown brake joint {j!r}; braked joints are {', '.join(self.index)}"
                )
            if not isinstance(v, (bool, np.bool_)):
                raise PlantInputError(f"brake command: {j} = {v!r} is not a bool")
        if not keepalive:
            nxt = self._last + self._timeout if self._last is not None and not self.timed_out else k + self._timeout
        else:
            if self.timed_out:
                # after the fail-safe every brake is commanded engaged until told otherwise
                self.commanded = {j: True for j in self.index}
            self.timed_out = False
            self._failsafe = False
            self._last = k
            nxt = k + self._timeout
        for j, v in engaged.items():
            self._set(k, j, bool(v))
            pend = self._pending[j]
            if pend is not None and pend[1] < nxt:
                nxt = pend[1]
        return nxt

    def due(self, k: int, faults) -> bool:
        """Apply the watchdog and the transitions due at step ``k`` (``faults``: the plant's
        :class:`~gravsnake_sim.plant.Faults`); True if an actual state changed."""
        changed = False
        if not self.timed_out and self._last is not None and k >= self._last + self._timeout:
            self.timed_out = True
            self._failsafe = True
            for j in self.index:
                self._set(k, j, True)
        for j, pend in self._pending.items():
            if pend is not None and pend[1] <= k:
                target = pend[0]
                self._pending[j] = None
                blocked = (j in faults.brake_fails_release) if not target else (j in faults.brake_fails_engage)
                if blocked:
                    self._failed[j] = target
                else:
                    self._failed.pop(j, None)
                    if self.actual[j] != target:
                        self.actual[j] = target
                        changed = True
        return changed

    def events(self) -> list[int]:
        """The steps of the events to come: pending transitions and the watchdog."""
        nxt = [pend[1] for pend in self._pending.values() if pend is not None]
        if not self.timed_out and self._last is not None:
            nxt.append(self._last + self._timeout)
        return nxt

    def diagnostics(self, cmd_timeout: float) -> list[str]:
        """The brakes' problems, one sentence each: the watchdog fired, a transition failed."""
        out = []
        if self._failsafe:
            out.append(f"brakes: no command for {cmd_timeout:g} s, all commanded engaged")
        for j, target in self._failed.items():
            if self.commanded[j] == target and self.actual[j] != target:
                out.append(f"brake {j}: failed to {'engage' if target else 'release'}")
        return out

    def _set(self, k: int, j: str, v: bool) -> None:
        self.commanded[j] = v
        if v == self.actual[j]:
            self._pending[j] = None
            return
        pend = self._pending[j]
        if pend is None or pend[0] != v:
            delay = self._engage[j] if v else self._release[j]
            self._pending[j] = (v, k + delay)
