"""The azimuth: a turn's setpoint profile (a speed- and acceleration-limited ramp, and its stop)
and :class:`AzimuthAxis`, the RotateAzimuth goal's state machine.

Pure Python (no rclpy). The controller (:mod:`gravsnake_control.core.controller`) streams the
axis's setpoint (position, velocity, acceleration) to the azimuth drive at every command it
sends and calls on the axis's guards (``Controller.check_azimuth``, ``Controller.check_turn``):
what a turn needs of the arm is the axis's (:meth:`AzimuthAxis.check_arm`,
:meth:`AzimuthAxis.brake_fault`), as are the goal's own values, its ramp, its timeout, its
arrival and its feedback; what else runs, and the safe state, are the controller's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gravsnake_control.core.brakes import Brakes
from gravsnake_control.errors import GoalRejected, OutcomeCode
from gravsnake_control.units import DEG


@dataclass(frozen=True)
class Piece:
    """``p(t) = p + v (t - t0) + a (t - t0)^2 / 2`` from ``t0`` (s from the profile's start)."""

    t0: float
    p: float
    v: float
    a: float


class Profile:
    """A setpoint made of constant-acceleration pieces; after the last piece's ``end`` it holds.

    Parameters
    ----------
    pieces : list of Piece
        In time order, the first at ``t0 = 0``.
    end : float
        Duration, s; from then on the setpoint is ``final`` at rest.
    """

    def __init__(self, pieces: list[Piece], end: float):
        self.pieces, self.end = pieces, end
        last = pieces[-1]
        dt = end - last.t0
        self.final = last.p + last.v * dt + 0.5 * last.a * dt * dt

    def at(self, t: float) -> tuple[float, float, float]:
        """Position (rad), velocity (rad/s), acceleration (rad/s^2) at ``t`` s from the start."""
        if t >= self.end:
            return self.final, 0.0, 0.0
        t = max(t, 0.0)
        piece = self.pieces[0]
        for nxt in self.pieces[1:]:
            if nxt.t0 > t:
                break
            piece = nxt
        dt = t - piece.t0
        return piece.p + piece.v * dt + 0.5 * piece.a * dt * dt, piece.v + piece.a * dt, piece.a


def ramp(start: float, target: float, speed: float, accel: float) -> Profile:
    """From rest at ``start`` to rest at ``target``: accelerate at ``accel``, cruise at ``speed``
    (if the distance leaves room for it), decelerate at ``accel``.

    Parameters
    ----------
    start, target : float
        rad.
    speed, accel : float
        Largest speed (rad/s) and acceleration (rad/s^2), both > 0.
    """
    if not (speed > 0 and accel > 0 and math.isfinite(speed) and math.isfinite(accel)):
        raise ValueError(f"speed {speed} and accel {accel} must be finite and > 0")
    d = target - start
    s = math.copysign(1.0, d)
    dist = abs(d)
    if dist == 0.0:
        return Profile([Piece(0.0, start, 0.0, 0.0)], 0.0)
    ta = speed / accel
    if dist < speed * ta:               # no room to reach the speed: a triangle
        ta = math.sqrt(dist / accel)
        tc = 0.0
    else:
        tc = (dist - speed * ta) / speed
    vp = accel * ta
    p1 = start + s * 0.5 * accel * ta * ta
    p2 = p1 + s * vp * tc
    pieces = [Piece(0.0, start, 0.0, s * accel)]
    if tc > 0:
        pieces.append(Piece(ta, p1, s * vp, 0.0))
    pieces.append(Piece(ta + tc, p2, s * vp, -s * accel))
    profile = Profile(pieces, 2 * ta + tc)
    profile.final = target            # exactly (the pieces' sum rounds)
    return profile


def stop(position: float, velocity: float, accel: float) -> Profile:
    """From ``position`` at ``velocity`` to rest as soon as ``accel`` allows; holds there."""
    a = -math.copysign(accel, velocity)
    return Profile([Piece(0.0, position, velocity, a)], abs(velocity) / accel)


@dataclass
class AzimuthGoal:
    """A RotateAzimuth goal as plain data (0 = the default)."""

    target: float                    # rad
    speed: float = 0.0               # rad/s; 0 = the description's max_speed
    timeout: float = 0.0             # s; 0 = none


@dataclass
class AzimuthResult:
    success: bool
    code: OutcomeCode
    message: str
    final_angle: float               # rad, measured
    error: float                     # final_angle - target, rad
    elapsed: float                   # s


@dataclass
class AzimuthFeedback:
    angle: float                     # rad, measured
    elapsed: float


@dataclass
class AzimuthFinished:
    result: AzimuthResult


@dataclass
class Turn:
    """A running turn of the azimuth: its goal, when it started (s, stamp time; None until the
    first sample), and once it is being stopped, why (code, message)."""

    goal: AzimuthGoal
    t0: float | None = None
    stopping: tuple[OutcomeCode, str] | None = None
    result: AzimuthResult | None = None
    feedback_due: float = 0.0


class AzimuthAxis:
    """The azimuth as the controller commands it: its measurement, its setpoint and the
    RotateAzimuth goal that turns it.

    The setpoint is None ("hold where you are") until the first turn: one taken from the encoder
    would move the arm by up to a count. A turn's ramp starts with the first joint_states sample
    it acts on; a stop (cancel, timeout, fault) decelerates at ``max_accel`` from where the
    setpoint is and holds there.

    Parameters
    ----------
    desc : RobotDescription
        The arm: its ``azimuth`` (limits, ``max_speed``, ``max_accel``) and its encoder.
    log : logging.Logger-like
        Gets an ``info`` line for each turn.
    """

    def __init__(self, desc, log):
        self.spec, self.resolution, self.log = desc.azimuth, desc.encoder.resolution, log
        self.angle, self.velocity = math.nan, 0.0   # measured: nan until a sample carries it
        self._profile: Profile | None = None         # the setpoint's, from _t0 (s of stamp time)
        self._t0: float | None = None
        self._t = 0.0                                # the time of the setpoint last taken
        self.turn: Turn | None = None
        self.busy = False                # a RotateAzimuth goal is accepted (one at a time)

    def accept(self) -> bool:
        """One RotateAzimuth goal at a time: True (and reserved) if none is running."""
        if self.busy:
            return False
        self.busy = True
        return True

    def check_goal(self, goal: AzimuthGoal) -> float:
        """A goal's own values: finite, the target within the azimuth's limits, the speed within
        its ``max_speed``; and no turn already running or stopping (BUSY). Returns the ramp's
        speed (rad/s), or raises GoalRejected."""
        A = self.spec
        for name in ("target", "speed", "timeout"):
            v = getattr(goal, name)
            if not math.isfinite(v) or (name != "target" and v < 0):
                raise GoalRejected(OutcomeCode.INVALID_GOAL, f"goal {name} {v} must be a finite number"
                                   + ("" if name == "target" else " >= 0"))
        if not A.lower <= goal.target <= A.upper:
            raise GoalRejected(OutcomeCode.INVALID_GOAL, (
                f"target {goal.target / DEG:.2f} deg is outside the azimuth's limits "
                f"[{A.lower / DEG:.2f}, {A.upper / DEG:.2f}] deg"))
        if goal.speed > A.max_speed:
            raise GoalRejected(OutcomeCode.INVALID_GOAL, (
                f"speed {goal.speed:g} rad/s is above the azimuth's max_speed {A.max_speed:g} rad/s"))
        if self.turning():
            raise GoalRejected(OutcomeCode.BUSY, "the azimuth is already turning or stopping")
        return goal.speed or A.max_speed

    def check_arm(self, brakes: Brakes, tilt_setpoint: float, tilt: float) -> None:
        """The arm as a turn needs it: the azimuth measured, every passive brake commanded
        engaged and reported engaged by /brakes/state, the tilt at 0 (``tilt_setpoint``
        exactly, the measured ``tilt`` within one encoder count); raises GoalRejected."""
        if not math.isfinite(self.angle):
            raise GoalRejected(OutcomeCode.NOT_READY, (
                f"joint_states carry no '{self.spec.joint}' joint: where the azimuth is is not known"))
        cmd = brakes.cmd
        loose = [j for j in brakes.passive if not (cmd[j] and brakes.state.get(j) is True)]
        if loose:
            raise GoalRejected(OutcomeCode.NOT_SAFE, "the azimuth turns only with every passive brake engaged: "
                               + ", ".join(f"{j}'s brake {brakes.word(j)} (/brakes/state)"
                                           + ("" if cmd[j] else ", commanded released") for j in loose))
        if tilt_setpoint != 0.0:
            raise GoalRejected(OutcomeCode.NOT_SAFE, (
                f"tilt setpoint is {tilt_setpoint / DEG:.3f} deg, not 0: the azimuth turns only at tilt 0"))
        res = self.resolution
        if not abs(tilt) <= res:
            raise GoalRejected(OutcomeCode.NOT_SAFE, (
                f"the tilt measures {tilt / DEG:.3f} deg, more than one encoder count "
                f"({res / DEG:.3f} deg) from 0: the azimuth turns only at tilt 0"))

    def brake_fault(self, brakes: Brakes) -> str | None:
        """During a turn: why it must end, a brake that /brakes/state does not report engaged
        (else None)."""
        if not self.running():
            return None
        loose = [j for j in brakes.passive if brakes.state.get(j) is not True]
        if not loose:
            return None
        return (f"during the turn of the azimuth {', '.join(loose)}'s brake {brakes.word(loose[0])} "
                f"(/brakes/state): azimuth stopped at {self.angle / DEG:.3f} deg, tilt 0, brakes engaged")

    def start(self, goal: AzimuthGoal, speed: float) -> None:
        """Start a checked goal: the setpoint ramps from where it holds to the target at
        ``speed`` and ``max_accel``, from the next joint_states sample on."""
        if self._profile is not None:
            start = self.setpoint(self._t)[0]
        else:   # the drive holds where it is: the centre of the encoder's count
            A = self.spec
            start = min(max(self.angle + 0.5 * self.resolution, A.lower), A.upper)
        self._profile = ramp(start, goal.target, speed, self.spec.max_accel)
        self._t0 = None                     # its time starts with the first sample it acts on
        self.turn = Turn(goal)
        self.log.info(f"turning the azimuth {start / DEG:.2f} -> {goal.target / DEG:.2f} deg at "
                      f"{speed:g} rad/s ({self._profile.end:.2f} s)")

    def cancel(self) -> list:
        """Cancel the turn: the azimuth stops where it is and holds; the goal ends (CANCELED)
        once the setpoint is at rest, at once if its ramp has not started (then its event is in
        the list returned)."""
        events: list = []
        turn = self.turn
        if turn is not None and turn.result is None and turn.stopping is None:
            if turn.t0 is None:
                self.halt(OutcomeCode.CANCELED, "canceled before the turn started")
            else:
                self.halt(OutcomeCode.CANCELED, f"canceled at {self.angle / DEG:.3f} deg", wait=True)
        self.emit(events)
        return events

    def halt(self, code: OutcomeCode, message: str, wait: bool = False) -> None:
        """Stop the azimuth where it is: its setpoint decelerates at ``max_accel`` from where it
        is now and holds there. A running turn ends with ``code`` and ``message``, at once or
        (``wait``) once the setpoint is at rest."""
        if self._profile is not None:
            p, v, _ = self.setpoint(self._t)
            self._profile = stop(p, v, self.spec.max_accel)
            self._t0 = self._t
        turn = self.turn
        if turn is not None and turn.result is None and turn.stopping is None:
            if wait:
                turn.stopping = (code, message)
            else:
                self._finish(code, message)

    def goal_ended(self) -> None:
        """The RotateAzimuth goal is over: a turn still running stops where it is, and the next
        goal may come."""
        if self.running():
            self.halt(OutcomeCode.INTERNAL_ERROR, "the turn's goal ended")
        self.turn, self.busy = None, False

    def running(self) -> bool:
        """A turn has not ended yet (it may be stopping)."""
        return self.turn is not None and self.turn.result is None

    def turning(self) -> bool:
        """A turn is there (running, or ended and not yet reported) or the setpoint still moves."""
        return self.turn is not None or self.moving()

    def moving(self) -> bool:
        """The setpoint is still on its way (a ramp or a stop not yet at rest)."""
        return (self._profile is not None and self._t0 is not None
                and self._t - self._t0 < self._profile.end)

    def setpoint(self, t: float) -> tuple[float, float, float] | None:
        """The setpoint at ``t`` (s, stamp time); None: hold where you are."""
        self._t = t
        if self._profile is None:
            return None
        return self._profile.at(0.0 if self._t0 is None else t - self._t0)

    def on_sample(self, t: float, config, events: list) -> None:
        """A joint_states sample (``t``: its time, s) during a turn: start the ramp, end the turn
        (``config``: the controller's ``azimuth_tolerance``, ``velocity_tolerance`` and
        ``rest_time``); its feedback at 10 Hz and its end go to ``events``."""
        turn = self.turn
        if turn is None:
            return
        if turn.result is None:
            self._t = t
            if turn.t0 is None and turn.stopping is None:
                turn.t0 = self._t0 = t
            ramp_over = t - self._t0 >= self._profile.end
            if turn.stopping is not None:
                if ramp_over:
                    self._finish(*turn.stopping)
            elif turn.goal.timeout > 0 and t - turn.t0 > turn.goal.timeout:
                self.halt(OutcomeCode.TIMEOUT, f"not there within the timeout {turn.goal.timeout:g} s "
                          f"(at {self.angle / DEG:.3f} deg)", wait=True)
            elif ramp_over:
                err = self.angle - turn.goal.target
                tolerance = config.azimuth_tolerance
                if abs(err) <= tolerance and abs(self.velocity) <= config.velocity_tolerance:
                    self._finish(OutcomeCode.SUCCESSFUL, f"at {self.angle / DEG:.3f} deg")
                elif t - self._t0 - self._profile.end > config.rest_time:
                    self._finish(OutcomeCode.GOAL_TOLERANCE_VIOLATED, (
                        f"at {self.angle / DEG:.3f} deg, {err / DEG:+.3f} deg from the target "
                        f"(azimuth_tolerance {tolerance / DEG:.2f} deg) {config.rest_time:g} s "
                        "after the ramp ended"))
            if turn.result is None and turn.t0 is not None and t >= turn.feedback_due:
                turn.feedback_due = t + 0.1
                events.append(AzimuthFeedback(self.angle, t - turn.t0))
        self.emit(events)

    def emit(self, events: list) -> None:
        """A turn that has ended: its :class:`AzimuthFinished` to ``events``, and it is gone."""
        if self.turn is not None and self.turn.result is not None:
            events.append(AzimuthFinished(self.turn.result))
            self.turn = None

    def _finish(self, code: OutcomeCode, message: str) -> None:
        turn = self.turn
        x = self.angle
        elapsed = 0.0 if turn.t0 is None else max(0.0, self._t - turn.t0)
        turn.result = AzimuthResult(code == OutcomeCode.SUCCESSFUL, code, message, x,
                                    x - turn.goal.target, elapsed)
