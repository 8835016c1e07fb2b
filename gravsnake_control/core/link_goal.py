"""The MoveLink goal as the controller runs it: one at a time, from its acceptance to its move's end.

Pure Python (no rclpy). :class:`LinkGoal` holds the goal's state (accepted, its admission
running, its move waiting for its own brake's release, moving) and what the controller adds to
the law's move (:class:`gravsnake_control.laws.move.LinkMove`): its joint's brake (released at
the start, locked at the arrival or a cancel), where the locked joints were at its start (a
brake that slips), when its tilt started and its link locked, its feedback. The interlocks that
look at the rest of the arm, and the safe state, are the controller's
(:mod:`gravsnake_control.core.controller`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gravsnake_control.core.brakes import Brakes
from gravsnake_control.errors import OutcomeCode
from gravsnake_control.laws import move as mv
from gravsnake_control.laws.move import MovePhase
from gravsnake_control.units import DEG

ADMISSION_FEEDBACK_PERIOD = 0.1               # s of wall time
STALL_TIME = 0.25          # s with no count change before the stall check judges
STALL_TILT = 0.3           # of the tilt limit: under it friction may hold a link (a creep)


@dataclass
class MoveFeedback:
    phase: str
    angle: float
    velocity: float
    reference: float
    tilt: float = 0.0
    elapsed: float = 0.0


@dataclass
class MoveFinished:
    result: mv.MoveResult


class LinkGoal:
    """The MoveLink goal, one at a time: accepted (:attr:`busy`), its admission running
    (:attr:`admitting`), its move (:attr:`move`) waiting for its own brake's release
    (:attr:`arming`) or running, ended.

    Parameters
    ----------
    index : dict
        Joint name -> its index in the joint_states order.
    brakes : Brakes
        The arm's brakes: the goal commands its own joint's.
    log : logging.Logger-like
        Gets an ``info`` line for each move that starts, a ``warning`` for each stopped by a brake.
    """

    def __init__(self, index: dict[str, int], brakes: Brakes, log):
        self._index, self.brakes, self.log = index, brakes, log
        self.busy = False                # accepted (one at a time)
        self.admitting: str | None = None   # joint of the goal whose admission runs
        self._admission_said = -math.inf
        self.adopt(None)                 # the move's own state: move, arming, timing, law time

    def accept(self) -> bool:
        """True (and reserved) if no goal is accepted yet."""
        if self.busy:
            return False
        self.busy = True
        return True

    def running(self) -> bool:
        """A move is there and not DONE."""
        return self.move is not None and self.move.phase != MovePhase.DONE

    def blocks_turn(self) -> str | None:
        """Why a turn of the azimuth must wait (BUSY): a goal accepted, admitted or moving; or None."""
        if not (self.busy or self.admitting is not None or self.running()):
            return None
        joint = self.move.spec.joint if self.running() else self.admitting
        return ("a MoveLink goal" + (f" of {joint}" if joint else "")
                + " is running: the azimuth turns only with every link locked")

    def blocks_release(self) -> str | None:
        """Why no new release may come (BUSY): a move running or being admitted; or None."""
        if self.running():
            return f"a move of {self.move.spec.joint} is running"
        if self.admitting is not None:
            return f"a move of {self.admitting} is being admitted"
        return None

    def admission_started(self, joint: str) -> None:
        """The admission of a goal of ``joint`` runs (off the controller's thread)."""
        self.admitting = joint
        self._admission_said = -math.inf

    def admission_feedback(self, wall: float, positions, velocities, events: list) -> None:
        """While an admission runs: ADMISSION feedback every ``ADMISSION_FEEDBACK_PERIOD`` of
        ``wall`` time (s), so a slow admission is told from a dead controller."""
        if self.admitting is not None and wall - self._admission_said >= ADMISSION_FEEDBACK_PERIOD:
            self._admission_said = wall
            i = self._index[self.admitting]
            x, v = positions[i], velocities[i]
            events.append(MoveFeedback(MovePhase.ADMISSION.value, x, v, x))

    def start(self, move: mv.LinkMove, now: int, brake_timeout: float, positions) -> None:
        """Run an admitted and checked move. Its joint's brake, if engaged, is released now: the
        move waits for /brakes/state to confirm within ``brake_timeout`` (s; :meth:`arming_fault`).
        The other passive joints are locked where they are."""
        spec = move.spec
        self.adopt(move)
        self._stamps["start"] = now
        if self.brakes.cmd[spec.joint]:
            # release it now (nothing waits released on the admission); the move takes its
            # first sample once /brakes/state confirms
            self.brakes.cmd[spec.joint] = False
            self.arming = now + int(brake_timeout * 1e9)
        move.angle = spec.start           # its time starts with the first sample it acts on
        # where the locked joints are: a brake that lets one move (slip) ends the move
        self._locked_at = {j: positions[self._index[j]] for j in self.brakes.passive if j != spec.joint}
        self.brakes.lease.end()
        self.log.info(
            f"moving {spec.joint} {spec.start / DEG:.2f} -> {spec.target / DEG:.2f} deg "
            f"(th {spec.th0 / DEG:.2f} -> {spec.thf / DEG:.2f} deg, A = {spec.A:.2f} s^-2) with "
            f"k={spec.gains.k:g} k1={spec.gains.k1:g} k2={spec.gains.k2:g} tf1={spec.gains.tf1:g}, "
            f"law '{type(move).__name__}'")

    def adopt(self, move: mv.LinkMove | None) -> None:
        """Hold ``move`` as the running move, its per-move state afresh (no release awaited, no
        locked joints watched, its timing and law time to come). :meth:`start` begins with it; a
        benchmark that feeds the node a move of its own calls it alone and sets the brakes itself."""
        bound = move.spec.minimum_time if move is not None else math.nan
        self.move = move
        self.arming: int | None = None   # deadline (ns) of the release a starting move waits for
        self._locked_at: dict[str, float] = {}   # the locked joints' angles at the start
        self._timing = [math.nan, math.nan, bound]   # first tilt, lock (law time, s), bound
        # ns stamps of the phases around the move: its start (the release command), first tilt,
        # lock command, lock confirmed, last sample (MoveResult's release/lock/stop times)
        self._stamps: dict[str, int] = {}
        self._epoch: int | None = None   # ns: the stamp of the move's first sample, its law time 0
        self._feedback_due = 0.0
        # the stall check: the moving joint's reading, when it last changed and since when the tilt
        # is over STALL_TILT (ns), the least tilt since either
        self._reading, self._moved_at, self._pushed_since, self._least = math.nan, 0, None, math.inf

    def slip(self, positions, tolerance: float) -> str | None:
        """Why the move must end: the locked joint that moved most beyond ``tolerance`` (rad)
        since the move started (its brake slips); None if none did."""
        worst = None
        for j, ref in self._locked_at.items():
            d = positions[self._index[j]] - ref
            if abs(d) > tolerance and (worst is None or abs(d) > abs(worst[1])):
                worst = (j, d)
        if worst is None:
            return None
        move = self.move
        return (f"{worst[0]}'s brake slipped {worst[1] / DEG:+.3f} deg (slip_tolerance "
                f"{tolerance / DEG:.2f} deg) during the move of {move.spec.joint}, at "
                f"{move.angle / DEG:.3f} deg: tilt 0, brakes engaged")

    def stalled(self, stamp: int, x: float, tilt: float, resolution: float, counts: float) -> str | None:
        """Why the move must end: the moving joint's reading ``x`` has not changed for at least
        ``STALL_TIME`` under a tilt (setpoint ``tilt``) of at least ``STALL_TILT`` of its limit that
        the reduced model says moves it ``counts`` counts from rest in that time, at the smallest
        tilt since (its encoder is stuck or its brake holds; friction leaves it most of that);
        None while it moves, and outside the phases that move it (not ESCAPE, not STOPPING). Near
        sin th = 0 the model gives little travel, and the check waits."""
        if x != self._reading:
            self._reading, self._moved_at, self._least = x, stamp, math.inf
        spec = self.move.spec
        if abs(tilt) < STALL_TILT * spec.tilt_limit or self.move.phase not in (MovePhase.MOVING, MovePhase.APPROACH):
            self._pushed_since = None
            return None
        if self._pushed_since is None:
            self._pushed_since, self._least = stamp, math.inf
        self._least = min(self._least, abs(tilt))
        T = (stamp - max(self._pushed_since, self._moved_at)) * 1e-9
        if T < STALL_TIME:         # the 500 Hz path: no trigonometry while the link moves
            return None
        travel = 0.5 * spec.A * abs(math.sin(x + spec.offset)) * math.sin(self._least) * T * T
        if travel < counts * resolution:
            return None
        return (f"{spec.joint} still at {x / DEG:.3f} deg after {T:.2f} s at a tilt of {self._least / DEG:.2f} deg "
                f"or more, where the model gives {travel / resolution:.0f} counts of travel (stall_counts "
                f"{counts:g}): its encoder is stuck or its brake holds; tilt 0, brakes engaged")

    def law_time(self, ns: int) -> float:
        """A stamp or clock reading (ns) as the running move's law time, s: since the move's
        first sample, from integer nanoseconds, so that a move computes the same at any start
        time (float seconds since the epoch of the clock round its timers' comparisons one way or
        the other, by where the move happens to start). Before that first sample, ``ns`` in s."""
        return (ns - self._epoch) * 1e-9 if self._epoch is not None else ns * 1e-9

    def step(self, stamp: int, t: float | None, x: float, v: float) -> tuple[float, float, float] | None:
        """A sample of the moving joint (``stamp`` ns; ``t``: the law's time, s, where the
        caller's plant gives its own, else :meth:`law_time`): the law's tilt setpoint, and at
        the arrival the joint's brake locked. None: no sample for the move (its brake is not
        released yet, or the sample is not finite)."""
        move = self.move
        if self.arming is not None or not (math.isfinite(x) and math.isfinite(v)):
            return None
        if t is None:
            if self._epoch is None:
                self._epoch = stamp
            t = self.law_time(stamp)
        joint, stamps = move.spec.joint, self._stamps
        stamps["last"] = stamp
        if "lock" in stamps and "locked" not in stamps and self.brakes.state.get(joint) is True:
            stamps["locked"] = stamp     # /brakes/state confirms the lock: gravity off now
            move.lock_confirmed(t)
        tilt = tuple(move.update(t, x, v))
        if tilt[0] != 0.0 and math.isnan(self._timing[0]):
            self._timing[0] = t          # the move's time starts with its first tilt
            stamps["tilt"] = stamp
        if move.arrived and not self.brakes.cmd[joint]:
            # At rest at the target: lock it now, while the tilt still holds it, and only then
            # let the tilt return to 0 (gravity off).
            self.brakes.cmd[joint] = True
            self._timing[1] = t
            stamps["lock"] = stamp
        return tilt

    def feedback(self, t: float, x: float, v: float, events: list) -> None:
        """MoveFeedback at 10 Hz of stamp time ``t`` (s); RELEASE while the move waits for its
        brake's release."""
        if t >= self._feedback_due:
            self._feedback_due = t + 0.1
            move = self.move
            if self.arming is not None:
                events.append(MoveFeedback(MovePhase.RELEASE.value, x, v, x))
                return
            ref = move.reference if math.isfinite(move.reference) else move.spec.start
            events.append(MoveFeedback(move.phase.value, move.angle, move.velocity, ref, move.tilt,
                                       move.elapsed))

    def arming_fault(self, now: int, brake_timeout: float) -> str | None:
        """While the move waits for its brake's release: it starts once /brakes/state confirms;
        unconfirmed at its deadline, why the move must end (else None)."""
        move = self.move
        if self.arming is None or move is None:
            return None
        joint = move.spec.joint
        if self.brakes.state.get(joint) is False:
            self.arming = None
        elif now > self.arming:
            self.arming = None
            return (f"/brakes/state did not confirm the release of {joint} within "
                    f"{brake_timeout:g} s ({joint} {self.brakes.word(joint)})")
        return None

    def cancel(self, now: int) -> bool:
        """Cancel the move: its brake engaged (it stops the link), the tilt returns to 0. True if
        it ended at once (it still waited for its release: aborted CANCELED)."""
        move = self.move
        if move is not None and self.arming is not None:
            self.arming = None
            move.abort(self.law_time(now), OutcomeCode.CANCELED, "canceled before the move started")
            return True
        if move is not None and move.phase not in (MovePhase.STOPPING, MovePhase.DONE):
            self.brakes.cmd[move.spec.joint] = True
            move.stop(move.last, OutcomeCode.CANCELED, f"canceled at {move.angle / DEG:.3f} deg")
        return False

    def stop_for_brake(self, why: str) -> None:
        """The moving link's brake was engaged by request: the move stops (tilt ramps to 0)."""
        move = self.move
        if move is not None and move.phase not in (MovePhase.STOPPING, MovePhase.DONE):
            self.log.warning(f"{why}: stopping the move of {move.spec.joint}")
            move.stop(move.last, OutcomeCode.NOT_SAFE, f"{why} at {move.angle / DEG:.3f} deg")

    def finished(self) -> MoveFinished:
        """The move reached DONE: its result, with its move time and bound."""
        result = self.move.result
        if result is not None:
            result.move_time = self._timing[1] - self._timing[0]
            result.minimum_time = self._timing[2]
            result.release_time = self._span("start", "tilt")
            # unconfirmed by the end: the lock's time runs to the end (the sequencer confirms it)
            confirmed = "locked" if "locked" in self._stamps else "last"
            result.lock_time = self._span("lock", confirmed)
            result.stop_time = self._span(confirmed, "last")
        return MoveFinished(result)

    def _span(self, first: str, then: str) -> float:
        """Seconds from stamp ``first`` to stamp ``then`` (NaN if either was not reached)."""
        st = self._stamps
        return (st[then] - st[first]) * 1e-9 if first in st and then in st else math.nan

    def applies(self, changes: dict, tilt_limit: float) -> str:
        """What new settings apply to, for the log: the next move, not the one running or being
        admitted (the lower ``tilt_limit`` bounds the published setpoint at once)."""
        said = ", ".join(f"{n} = {v:g}" for n, v in changes.items() if isinstance(v, float))
        move = self.move
        if move is not None and move.phase != MovePhase.DONE and said:
            g = move.spec.gains
            note = ""
            if "tilt_limit" in changes and tilt_limit < move.spec.tilt_limit:
                note = (f"; the lower tilt_limit {tilt_limit / DEG:.2f} deg already bounds "
                        "the published setpoint")
            return (f"{said} applies from the next move; the running move of {move.spec.joint} keeps "
                    f"k={g.k:g} k1={g.k1:g} k2={g.k2:g} tf1={g.tf1:g} and tilt_limit "
                    f"{move.spec.tilt_limit / DEG:.2f} deg{note}")
        if self.admitting and said:
            return (f"{said} applies from the next move; the move of {self.admitting} being "
                    "admitted keeps the values it was sent with")
        return said

    def ended(self) -> None:
        """The goal is over: the next may come."""
        self.move, self.admitting, self.busy, self.arming = None, None, False, None
