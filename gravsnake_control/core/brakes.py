"""The passive joints' brakes as the controller holds them: commanded and reported, the SetBrakes
requests waiting to be confirmed, and the lease of a released brake.

Pure Python (no rclpy). The decisions that look at the rest of the arm (whether a release may
happen now, the safe state when a request is not confirmed or a lease runs out) are the
controller's (:meth:`gravsnake_control.core.controller.Controller.request_brakes`,
:meth:`~gravsnake_control.core.controller.Controller.check_release`,
:meth:`~gravsnake_control.core.controller.Controller.check_lease`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterator, Sequence

from gravsnake_control.errors import GoalRejected, OutcomeCode


@dataclass
class BrakesAnswered:
    """A brake request confirmed by /brakes/state, or not within its timeout."""

    ticket: int
    ok: bool
    code: OutcomeCode
    message: str


def brake_word(state: bool | None) -> str:
    """What /brakes/state says of a brake (its report, or None for none), as words."""
    return {True: "is engaged", False: "is released", None: "reports nothing"}[state]


class BrakeTickets:
    """The accepted SetBrakes requests that wait for /brakes/state: a ticket each (1, 2, ...),
    with a deadline on the node's clock."""

    def __init__(self):
        # (ticket, deadline ns, timeout s, the brakes it asked for: joint -> engaged)
        self._waiting: list[tuple[int, int, float, dict]] = []
        self._count = 0

    def __bool__(self) -> bool:
        return bool(self._waiting)

    def issue(self, now: int, timeout: float, asked: dict[str, bool] | None = None) -> int:
        """A new ticket for the brakes ``asked`` (joint -> engaged; None: none in particular),
        answered within ``timeout`` (s) from ``now`` (ns)."""
        self._count += 1
        self._waiting.append((self._count, now + int(timeout * 1e9), timeout, dict(asked or {})))
        return self._count

    def due(self, now: int, confirmed: bool) -> list[tuple[int, float, dict]]:
        """The requests to answer now, (ticket, timeout, asked) each in the order they came:
        every one when /brakes/state ``confirmed`` the commands, else those past their deadline.
        The others wait on."""
        if confirmed:
            due, self._waiting = self._waiting, []
        else:
            due = [w for w in self._waiting if now > w[1]]
            self._waiting = [w for w in self._waiting if not now > w[1]]
        return [(ticket, timeout, asked) for ticket, _, timeout, asked in due]


class ReleaseLease:
    """The lease of a brake released with SetBrakes: it runs out once a span has passed on the
    node's clock and on the wall clock both (under a lock-stepped simulator simulated time can
    run far ahead of a process that waits on the wall clock, or stop)."""

    __slots__ = ("_since",)

    def __init__(self):
        self._since: tuple[int, float] | None = None    # (node clock ns, wall clock s)

    def start(self, now: int, wall: float) -> None:
        self._since = (now, wall)

    def end(self) -> None:
        self._since = None

    def expired(self, now: int, wall: float, seconds: float) -> bool:
        """True if a lease runs and ``seconds`` have passed since it started, on both clocks."""
        if self._since is None:
            return False
        node_ns, since_wall = self._since
        return now - node_ns > seconds * 1e9 and wall - since_wall > seconds


class Brakes:
    """The brakes of the passive joints: engaged or released as commanded (:attr:`cmd`, True =
    engaged, in the description's order) and as /brakes/state reports (:attr:`state`), the
    SetBrakes requests waiting for that report (:attr:`tickets`) and the lease of a release
    (:attr:`lease`).

    Parameters
    ----------
    passive : list of str
        The braked joints, in the description's order; every one starts commanded engaged.
    """

    def __init__(self, passive: list[str]):
        self.passive = passive
        self.cmd = {j: True for j in passive}
        self.state: dict[str, bool] = {}
        self.tickets = BrakeTickets()
        self.lease = ReleaseLease()

    def all_engaged(self) -> bool:
        return all(self.cmd.values())

    def released(self) -> list[str]:
        """The joints commanded released."""
        return [j for j, e in self.cmd.items() if not e]

    def word(self, joint: str) -> str:
        """What /brakes/state says of ``joint``'s brake, as words."""
        return brake_word(self.state.get(joint))

    def check_released(self, joint: str) -> None:
        """``joint`` is the one joint commanded released, and /brakes/state confirms it (what a
        MoveLink goal without ``release`` needs); raises GoalRejected (NOT_READY)."""
        released, state = self.released(), self.state.get(joint)
        if released != [joint] or state is not False:
            raise GoalRejected(OutcomeCode.NOT_READY, (
                f"{joint} must be the one released joint (commanded released: {released or 'none'}, "
                f"its brake reports {'released' if state is False else 'engaged'}); "
                "release it first with /controller/set_brakes"))

    def engage_all(self) -> None:
        """Every brake commanded engaged; no lease runs."""
        for j in self.cmd:
            self.cmd[j] = True
        self.lease.end()

    def request_problem(self, names: Sequence[str], engaged: Sequence[bool],
                        timeout: float) -> tuple[OutcomeCode, str] | None:
        """What is wrong with a SetBrakes request's own values (code, reason), or None."""
        if len(names) != len(engaged) or not names:
            return OutcomeCode.INVALID_GOAL, (
                f"give one engaged flag per joint name ({len(names)} names, {len(engaged)} flags), "
                "or engage_all")
        unknown = [n for n in names if n not in self.cmd]
        if unknown:
            return OutcomeCode.INVALID_JOINTS, f"unknown joint(s) {unknown}; the braked joints are {self.passive}"
        if not (timeout == 0 or (math.isfinite(timeout) and timeout > 0)):
            return OutcomeCode.INVALID_GOAL, f"timeout {timeout} must be positive or 0"
        return None

    def wanted(self, names: Sequence[str], engaged: Sequence[bool]) -> dict[str, bool]:
        """The commands a request asks for: these joints changed, the others as they are."""
        wanted = dict(self.cmd)
        wanted.update(zip(names, (bool(e) for e in engaged)))
        return wanted

    def command(self, wanted: dict[str, bool], now: int, wall: float) -> None:
        """Take the commands ``wanted`` (checked); a new release starts the lease, every brake
        engaged ends it."""
        if any(not e and self.cmd[j] for j, e in wanted.items()):
            self.lease.start(now, wall)
        self.cmd = wanted
        if all(wanted.values()):
            self.lease.end()

    def answers(self, now: int, last_safe_state: str | None = None) -> Iterator[tuple[int, OutcomeCode, str]]:
        """The tickets to answer now, (ticket, code, message) each: all of them once
        /brakes/state reports what is commanded (SUCCESSFUL; NOT_SAFE for one whose brakes were
        commanded otherwise meanwhile, by a later request or the safe state, whose
        ``last_safe_state`` reason the message names), else those past their deadline
        (BRAKE_FAULT). Lazily: the message of each is made as the commands stand when it is
        taken (the caller's safe state after an unconfirmed one changes them)."""
        if not self.tickets:
            return
        confirmed = all(self.state.get(j) == e for j, e in self.cmd.items())
        for ticket, timeout, asked in self.tickets.due(now, confirmed):
            if confirmed:
                now_is = ", ".join(f"{j} {'engaged' if e else 'released'}" for j, e in self.cmd.items())
                other = [j for j, e in asked.items() if self.cmd.get(j) != e]
                if other:
                    yield ticket, OutcomeCode.NOT_SAFE, (
                        f"not as asked: {', '.join(other)} commanded {'engaged' if self.cmd[other[0]] else 'released'} "
                        f"again before /brakes/state confirmed the request (by a later request or the safe "
                        f"state; the last safe state: {last_safe_state or 'none'}); confirmed: {now_is}")
                else:
                    yield ticket, OutcomeCode.SUCCESSFUL, "confirmed: " + now_is
                continue
            wrong = [j for j, e in self.cmd.items() if self.state.get(j) != e]
            yield ticket, OutcomeCode.BRAKE_FAULT, (f"/brakes/state did not confirm within {timeout:g} s: " + ", ".join(
                f"{j} commanded {'engaged' if self.cmd[j] else 'released'} but {self.word(j)}"
                for j in wrong) + "; all brakes commanded engaged")
