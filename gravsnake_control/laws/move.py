"""One link move, as the controller runs it: admission, the law per sample, settling, stopping.

Pure Python (no rclpy): the controller node feeds :meth:`LinkMove.update` with every
joint_states sample of the moving joint and publishes the tilt setpoint it returns.

Phases
------
ESCAPE    only when the link starts within ``escape_angle`` of a gravity-free direction
          (th = 0 mod pi, e.g. out of the fold): law (11) has almost no authority there (its
          acceleration goes with sin^2 th), so the tilt is held at a constant value whose sign
          makes the link an *inverted* pendulum in the modulated field, th'' = A sin th sin
          theta1, which leaves th = 0 (mod pi) exponentially, at the rate sqrt(A sin|theta1|).
          The gravity torque there is small (it goes with sin th); if Coulomb friction holds
          the link at rest for ``rest_time`` the move ends where it is (GOAL_TOLERANCE_VIOLATED,
          "did not leave the gravity-free direction") instead of waiting for the timeout.
MOVING    law (11) (step reference) or (22) (sigmoid reference (21)).
SETTLING  within the position and velocity tolerances; the move is done after ``settle_time``.
STOPPING  the tilt returns to 0 at ``tilt_return_rate`` (gravity off), then DONE.
DONE      ``result`` is set.

Time: ``t0`` is the time of the first sample (``LinkMove(spec)`` takes it from the first
:meth:`LinkMove.update`), so a move's elapsed time and its sigmoid reference start with the
first joint_states sample it acts on, in the node as in :func:`gravsnake_sim.closed_loop.run_move`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import Enum

from gravsnake_control.laws import law
from gravsnake_control.laws.bound import minimum_time_of_spec
from gravsnake_control.laws.law import DesiredTilt, Gains
from gravsnake_control.laws.lyapunov import initial_tilt, is_certified, max_tilt_nominal, smallest_k

from gravsnake_control.errors import GoalRejected, OutcomeCode  # noqa: F401 - re-exported
from gravsnake_control.units import DEG



class MovePhase(str, Enum):
    """The phase of a move (see the module docstring); the value is what MoveLink feedback sends.

    A ``str``, so ``phase == "DONE"`` holds; send ``phase.value`` where a plain string is wanted.
    """

    ADMISSION = "ADMISSION"    # the goal is being admitted; the move has not started
    RELEASE = "RELEASE"        # admitted; waiting for /brakes/state to confirm its release
    ESCAPE = "ESCAPE"
    MOVING = "MOVING"
    SETTLING = "SETTLING"
    APPROACH = "APPROACH"      # the precise law's final approach (PreciseLinkMove)
    STOPPING = "STOPPING"
    DONE = "DONE"

    def __str__(self) -> str:
        # the name alone in messages and logs (a str mixin's own str() is 'MovePhase.DONE')
        return self.value


@dataclass(frozen=True)
class MoveSpec:
    """Everything a move is admitted with; it keeps these for its whole life.

    The goal and the paper law's settings: what is fixed for a move (the laws with tuning of
    their own keep it in a settings object beside it: ``PreciseSettings``, ``FastSettings``).
    Angles are joint angles (rad) except where named ``th``: ``th = angle + offset`` is the
    law's coordinate (the composite's angle in link 1's plane, plus alpha).

    Attributes
    ----------
    joint : str
        The free passive joint.
    start, target : float
        Its angle at admission and its target, rad.
    A : float
        The model's gravity coefficient of (10), s^-2.
    offset : float
        ``th - angle``, rad.
    gains : Gains
        The law's gains (``tf1 > 0``: the sigmoid law (22)).
    tilt_limit : float
        Largest tilt setpoint, rad.
    position_tolerance, velocity_tolerance : float
        A move has arrived within these, rad and rad/s.
    settle_time : float
        Time within both tolerances before the move is done, s.
    timeout : float
        Longest move, s; 0: none.
    rest_time : float
        Time at rest outside the position tolerance after which the move ends there (friction
        holds the link), s.
    tilt_return_rate : float
        Rate at which a stopping move's tilt returns to 0, rad/s.
    lock_hold : float
        Longest time the tilt is held after an arrival while the brake engages, s: the hold
        ends earlier once the controller confirms the lock (:meth:`LinkMove.lock_confirmed`).
    locked_return_rate : float
        Rate at which the tilt returns to 0 once the lock is confirmed, rad/s: every brake then
        holds, so gravity moves nothing and only the servo limits the return.
    lock_timeout : float
        Longest wait from an arrival's lock command for the controller to confirm the brake
        engaged, s: unconfirmed by then, the move ends BRAKE_FAULT (its tilt already back at 0).
        0: no wait (a law run without a controller, which confirms nothing).
    escape_angle : float
        Starts within this of a gravity-free direction begin with ESCAPE, rad. Within 5 deg,
        sin^2 th, which law (11)'s authority goes with, is under 1 % of its largest.
    escape_tilt : float
        The tilt held in ESCAPE, rad; 0: 0.8 of ``tilt_limit``.
    centrifugal : tuple
        The free link's centrifugal coupling to the tilt rate, (a1, b1, a2, b2) of
        :func:`gravsnake_control.robot.model.centrifugal_coefficients`; empty: not known.
    friction : float
        The free joint's Coulomb friction in the description, as an acceleration, rad/s^2
        (:func:`gravsnake_control.robot.model.friction_acceleration`); 0: not known.
    minimum_time : float
        The move's bang-bang bound (:func:`gravsnake_control.laws.bound.minimum_time`), s; NaN:
        none. Computed at admission: off the controller's thread, like the certificate.
    """

    joint: str
    start: float
    target: float
    A: float
    offset: float
    gains: Gains
    tilt_limit: float
    position_tolerance: float
    velocity_tolerance: float
    settle_time: float
    timeout: float = 0.0
    rest_time: float = 2.0
    tilt_return_rate: float = 0.05
    lock_hold: float = 0.1
    locked_return_rate: float = 0.5
    lock_timeout: float = 0.0
    escape_angle: float = 5.0 * DEG
    escape_tilt: float = 0.0
    centrifugal: tuple = ()
    friction: float = 0.0
    minimum_time: float = math.nan

    @property
    def th0(self) -> float:
        """The start in the law's coordinate, rad."""
        return self.start + self.offset

    @property
    def thf(self) -> float:
        """The target in the law's coordinate, rad."""
        return self.target + self.offset


@dataclass
class MoveResult:
    """How a move ended.

    Attributes
    ----------
    code : int
        Its :class:`~gravsnake_control.errors.OutcomeCode`.
    message : str
        Why, for people.
    final_angle, final_error : float
        The angle it ended at and that minus the target, rad.
    max_tilt : float
        Largest tilt setpoint, rad.
    elapsed : float
        First sample to the end, s.
    move_time : float
        First non-zero tilt setpoint to the lock command, s; NaN: no lock.
    minimum_time : float
        The move's bang-bang bound on the controller's model, s.
    release_time, lock_time, stop_time : float
        The controller's phases around the move, s (NaN: not reached): the release command to
        the first tilt; the lock command to /brakes/state confirming it (to the move's end if
        that comes first); from there to the move's end (the tilt back at 0).
    """

    code: int
    message: str
    final_angle: float
    final_error: float
    max_tilt: float
    elapsed: float
    move_time: float = math.nan
    minimum_time: float = math.nan
    release_time: float = math.nan
    lock_time: float = math.nan
    stop_time: float = math.nan

    @property
    def success(self) -> bool:
        return self.code == OutcomeCode.SUCCESSFUL


# rad/s^2 of the tilt's return once the lock is confirmed: the servo follows it with no lag
# (the fast law's tilt reversals use as much), so the tilt stops at 0 instead of overshooting
LOCKED_RETURN_ACCEL = 10.0


def return_profile(tilt: float, t: float, rate: float, accel: float) -> DesiredTilt | None:
    """The tilt ``t`` s into its quickest return from ``tilt`` (at rest) to 0 under ``rate`` and
    ``accel``: a smooth setpoint the servo can follow; None once it is there."""
    d, sign = abs(tilt), math.copysign(1.0, tilt)
    t_acc = min(rate / accel, math.sqrt(d / accel))
    peak, d_acc = accel * t_acc, 0.5 * accel * t_acc ** 2
    cruise = (d - 2.0 * d_acc) / peak if peak > 0 else 0.0
    total = 2.0 * t_acc + cruise
    if t >= total or d == 0.0:
        return None
    if t < t_acc:
        gone, v, a = 0.5 * accel * t ** 2, accel * t, accel
    elif t < t_acc + cruise:
        gone, v, a = d_acc + peak * (t - t_acc), peak, 0.0
    else:
        left = total - t
        gone, v, a = d - 0.5 * accel * left ** 2, accel * left, -accel
    return DesiredTilt(sign * (d - gone), -sign * v, -sign * a)


def _near_gravity_free(th: float, angle: float) -> bool:
    return abs(math.sin(th)) < math.sin(angle)


def admit(joint: str, start: float, target: float, A: float, offset: float, gains: Gains,
          tilt_limit: float, auto_k: bool, **spec_kwargs) -> MoveSpec:
    """Check a move before anything moves; return its :class:`MoveSpec` or raise GoalRejected.

    Checks: finite numbers; the target not at a gravity-free direction (sin th_f ~ 0); for a
    step reference the start certified by the paper's Lyapunov estimate and the initial tilt (20)
    under the limit; the largest nominal tilt (reduced model) under the limit. With ``auto_k``
    the smallest k that keeps the nominal tilt under the limit replaces ``gains.k``.
    Starts near a gravity-free direction are not certifiable (the certificate needs
    sin th != 0); they are admitted for the sigmoid law with an ESCAPE phase first.
    """
    for name, v in (("target", target), ("start", start), ("A", A), ("offset", offset)):
        if not math.isfinite(v):
            raise GoalRejected(OutcomeCode.INVALID_GOAL, f"{name} {v} is not a finite number")
    try:
        gains.validate()
    except law.GainError as e:
        raise GoalRejected(OutcomeCode.INVALID_GOAL, str(e)) from None
    thf, th0 = target + offset, start + offset
    if abs(math.sin(thf)) < math.sin(2.0 * DEG):
        raise GoalRejected(OutcomeCode.INVALID_GOAL, (
            f"target {math.degrees(target):.2f} deg puts {joint} within 2 deg of a gravity-free "
            f"direction (th = {math.degrees(thf):.2f} deg, sin th = {math.sin(thf):.3f}): gravity can "
            f"neither move nor hold the link there"))
    escape_angle = spec_kwargs.get("escape_angle", MoveSpec.escape_angle)
    escape = _near_gravity_free(th0, escape_angle)
    if escape and gains.is_step:
        raise GoalRejected(OutcomeCode.NOT_CERTIFIED, (
            f"{joint} starts at {math.degrees(start):.2f} deg, within {math.degrees(escape_angle):.1f} "
            f"deg of a gravity-free direction where law (11) has no authority; use the sigmoid "
            f"reference (which begins with an escape phase)"))
    if not escape:
        if auto_k:
            found = smallest_k(th0, thf, gains.k1, gains.k2, A, 0.95 * tilt_limit, gains.tf1)
            if not found.found:
                raise GoalRejected(OutcomeCode.TILT_LIMIT, f"no k keeps the tilt under the limit: {found.reason}")
            gains = Gains(max(found.k, 1.0), gains.k1, gains.k2, gains.tf1)
        cert = is_certified(th0, 0.0, thf, gains, A)
        if not cert.certified:
            raise GoalRejected(OutcomeCode.NOT_CERTIFIED, f"start of {joint} is not certified: {cert.reason}")
        tilt = max_tilt_nominal(th0, thf, gains, A)
        if tilt > tilt_limit:
            first = abs(initial_tilt(th0, thf, gains))
            raise GoalRejected(OutcomeCode.TILT_LIMIT, (
                f"predicted largest tilt {math.degrees(tilt):.3f} deg (initial tilt (20) "
                f"{math.degrees(first):.3f} deg) exceeds tilt_limit {math.degrees(tilt_limit):.3f} deg "
                f"with k = {gains.k:g}; raise k (smallest that fits: ask with auto_k) or use a sigmoid"))
    spec = MoveSpec(joint=joint, start=start, target=target, A=A, offset=offset, gains=gains,
                    tilt_limit=tilt_limit, **spec_kwargs)
    return replace(spec, minimum_time=minimum_time_of_spec(spec))


@dataclass
class SigmoidState:
    """The reference a move tracks: the sigmoid (21) from where it starts, or a step.

    Attributes
    ----------
    t0 : float
        Its start time, s: the move's first sample, or the end of ESCAPE.
    th0 : float
        Its start in the law's coordinate, rad.
    tf1 : float
        Its duration, s; 0: a step (law (11)).
    """

    t0: float = 0.0
    th0: float = 0.0
    tf1: float = 0.0


@dataclass
class Ending:
    """How a stopping move ends (:meth:`LinkMove.stop`).

    Attributes
    ----------
    t : float
        Time of the stop, s.
    tilt : float
        The tilt it returns to 0 from, rad.
    code : int
        The result's outcome code.
    message : str
        The result's message.
    """

    t: float = 0.0
    tilt: float = 0.0
    code: int = OutcomeCode.SUCCESSFUL
    message: str = ""


@dataclass
class LinkMove:
    """The running move of the paper's law. Feed it samples; read ``phase`` and, once DONE, ``result``.

    Its settings are its ``spec``'s; the fields below are its running state.

    Attributes
    ----------
    spec : MoveSpec
        What the move was admitted with.
    t0 : float or None
        Time of its first sample, s; None until then (or given).
    phase : MovePhase
    result : MoveResult or None
        Set once DONE.
    max_tilt : float
        Largest tilt setpoint so far, rad.
    angle, velocity : float
        The last sample, rad and rad/s.
    reference : float
        The reference of the last sample, joint angle, rad.
    tilt : float
        The last tilt setpoint, rad.
    sigmoid : SigmoidState
        The reference's start and duration.
    ending : Ending
        When, from which tilt and how the move stops (once STOPPING).
    last : float
        Time of the last sample, s.
    samples : int
        Samples so far.
    locked_at : float or None
        Time the controller confirmed the arrived link's lock, s (:meth:`lock_confirmed`).
    sample_age : float
        How late the sample of the next :meth:`update` reaches the law, s: the controller's clock
        minus its stamp in real time, 0 in lock-step (the plant waits for the answer). This law
        does not use it; :class:`~gravsnake_control.laws.fast.FastLinkMove` leads its switch by it.
    """

    spec: MoveSpec
    t0: float | None = None
    phase: MovePhase = MovePhase.MOVING
    result: MoveResult | None = None
    max_tilt: float = 0.0
    angle: float = float("nan")
    velocity: float = 0.0
    reference: float = float("nan")
    tilt: float = 0.0
    sigmoid: SigmoidState = field(default_factory=SigmoidState)
    ending: Ending = field(default_factory=Ending)
    _settle_since: float | None = None
    _rest_since: float | None = None
    _escape_sign: float = 0.0
    last: float = 0.0
    samples: int = 0
    locked_at: float | None = None
    sample_age: float = 0.0

    def __post_init__(self):
        s = self.spec
        self.sigmoid.th0, self.sigmoid.tf1 = s.th0, s.gains.tf1
        if self.t0 is not None:
            self.sigmoid.t0 = self.last = self.t0
        if _near_gravity_free(s.th0, s.escape_angle):
            self.phase = MovePhase.ESCAPE
            # inverted pendulum: sign(th'') = sign(thf - th) needs sign(theta1) = that x sign(sin th)
            sin_th = math.sin(s.th0) or 1e-9
            self._escape_sign = math.copysign(1.0, (s.thf - s.th0) * sin_th)

    @property
    def started(self) -> bool:
        """True once the move has a time origin (its first sample, or ``t0`` given)."""
        return self.t0 is not None

    @property
    def arrived(self) -> bool:
        """True once the move has ended at rest as a success (its tilt may still be returning to 0):
        the moment to lock the link, before gravity is switched off."""
        return self.phase in (MovePhase.STOPPING, MovePhase.DONE) and self.ending.code == OutcomeCode.SUCCESSFUL and \
            (self.result is None or self.result.success)

    @property
    def elapsed(self) -> float:
        """Time from the first sample to the last, s (0 before the first)."""
        return self.last - self.t0 if self.t0 is not None else 0.0

    def fraction_done(self) -> float:
        """How far the angle has come from the start to the target, in [0, 1]."""
        s = self.spec
        span = s.target - s.start
        if span == 0 or not math.isfinite(self.angle):
            return 1.0 if self.phase == MovePhase.DONE else 0.0
        return min(max((self.angle - s.start) / span, 0.0), 1.0)

    def update(self, t: float, angle: float, velocity: float) -> DesiredTilt:
        """One sample of the moving joint (time s, angle rad, rate rad/s) -> the tilt setpoint."""
        s, sg = self.spec, self.sigmoid
        if self.t0 is None:
            self.t0 = sg.t0 = t
        self.last, self.angle, self.velocity = t, angle, velocity
        self.samples += 1
        if self.phase in (MovePhase.STOPPING, MovePhase.DONE):
            out = self._stopping(t)
        elif s.timeout > 0 and t - self.t0 > s.timeout:
            self.stop(t, OutcomeCode.TIMEOUT, f"{s.joint} did not settle within the timeout of {s.timeout:g} s")
            out = self._stopping(t)
        else:
            th, th_f = angle + s.offset, s.thf
            if self.phase == MovePhase.ESCAPE:
                if not _near_gravity_free(th, s.escape_angle):
                    # Hand over to the sigmoid law from here, at the goal's average speed.
                    self.phase = MovePhase.MOVING
                    frac = abs(th_f - th) / max(abs(s.thf - s.th0), 1e-9)
                    sg.t0, sg.th0 = t, th
                    sg.tf1 = max(s.gains.tf1 * frac, 1.0)
                    self._rest_since = None
                else:
                    lim = s.escape_tilt or 0.8 * s.tilt_limit
                    self.reference = s.start
                    out = DesiredTilt(self._escape_sign * lim, 0.0, 0.0)
                    at_rest = abs(velocity) <= s.velocity_tolerance
                    self._rest_since = (self._rest_since if self._rest_since is not None else t) \
                        if at_rest else None
                    if at_rest and t - self._rest_since >= s.rest_time:
                        # Friction holds the link where gravity (~ sin th) is too weak to move it.
                        self.tilt = out.theta1d
                        self.stop(t, OutcomeCode.GOAL_TOLERANCE_VIOLATED, (
                            f"{s.joint} did not leave the gravity-free direction: at rest at "
                            f"{math.degrees(angle):.3f} deg (th = {math.degrees(th):.2f} deg) for "
                            f"{s.rest_time:g} s with the escape tilt {math.degrees(lim):.2f} deg "
                            f"(friction holds it); ended {math.degrees(angle - s.target):+.3f} deg "
                            f"from the target"))
                        out = self._stopping(t)
            if self.phase in (MovePhase.MOVING, MovePhase.SETTLING):
                ref, dref, ddref = law.sigmoid_reference(t - sg.t0, sg.th0, th_f, sg.tf1) \
                    if sg.tf1 > 0 else (th_f, 0.0, 0.0)
                ref, dref, ddref = float(ref), float(dref), float(ddref)
                self.reference = ref - s.offset
                out, _ = law.clip_desired_tilt(law.desired_tilt(th, velocity, ref, s.gains, s.A, dref, ddref),
                                               s.tilt_limit)
                reference_done = sg.tf1 == 0 or t - sg.t0 >= sg.tf1
                at_rest = abs(velocity) <= s.velocity_tolerance and reference_done
                inside = at_rest and abs(angle - s.target) <= s.position_tolerance
                self._settle_since = (self._settle_since if self._settle_since is not None else t) \
                    if inside else None
                self._rest_since = (self._rest_since if self._rest_since is not None else t) \
                    if at_rest else None
                self.phase = MovePhase.SETTLING if inside else MovePhase.MOVING
                if inside and t - self._settle_since >= s.settle_time:
                    self.stop(t, OutcomeCode.SUCCESSFUL, f"{s.joint} settled at {math.degrees(angle):.3f} deg "
                              f"(error {math.degrees(angle - s.target):+.3f} deg)")
                elif at_rest and not inside and t - self._rest_since >= s.rest_time:
                    # Stuck (Coulomb friction against a weak virtual spring): end here and say so.
                    self.stop(t, OutcomeCode.SUCCESSFUL, "")
                if self.phase == MovePhase.STOPPING:
                    self.tilt = out.theta1d
                    out = self._stopping(t)
        self.tilt = out.theta1d
        self.max_tilt = max(self.max_tilt, abs(out.theta1d))
        return out

    def stop(self, t: float, code: int, message: str) -> None:
        """End the move: the tilt returns to 0 from where it is; the result gets ``code``."""
        if self.phase in (MovePhase.STOPPING, MovePhase.DONE):
            return
        self.phase = MovePhase.STOPPING
        self.ending = Ending(t, self.tilt, code, message)

    def lock_confirmed(self, t: float) -> None:
        """/brakes/state confirms the arrived link's brake engaged at ``t`` (s): the tilt that held
        it returns to 0 from now, at ``locked_return_rate``."""
        if self.locked_at is None and self.arrived:
            self.locked_at = t
            if self.phase == MovePhase.STOPPING:
                self.ending.t, self.ending.tilt = t, self.tilt

    def _stopping(self, t: float) -> DesiredTilt:
        rate = self.spec.tilt_return_rate
        end = self.ending
        since = t - end.t
        if end.code == OutcomeCode.SUCCESSFUL:
            # Arrived: the controller locks the link now; keep the tilt that holds it there
            # until the brake has engaged, then switch gravity off.
            if self.locked_at is not None:
                out = return_profile(end.tilt, since, self.spec.locked_return_rate, LOCKED_RETURN_ACCEL)
                if out is not None:
                    return out
            elif since < self.spec.lock_hold:
                return DesiredTilt(end.tilt, 0.0, 0.0)
            else:
                since -= self.spec.lock_hold
        left = abs(end.tilt) - rate * since if self.locked_at is None else 0.0
        if left > 0:
            return DesiredTilt(math.copysign(left, end.tilt), -math.copysign(rate, end.tilt), 0.0)
        s = self.spec
        unlocked = end.code == OutcomeCode.SUCCESSFUL and self.locked_at is None and s.lock_timeout > 0
        if unlocked and t - end.t < s.lock_timeout and self.phase != MovePhase.DONE:
            # gravity off (tilt 0) and the link still free: the move is not done before its brake holds
            return DesiredTilt(0.0, 0.0, 0.0)
        if self.phase != MovePhase.DONE:
            self.phase = MovePhase.DONE
            code, msg = end.code, end.message
            err = self.angle - s.target
            if unlocked:
                code = OutcomeCode.BRAKE_FAULT
                msg = (f"{s.joint}'s brake not confirmed engaged {s.lock_timeout:g} s after the lock command "
                       f"(it arrived at {math.degrees(self.angle):.3f} deg)")
            elif code == OutcomeCode.SUCCESSFUL and abs(err) > s.position_tolerance:
                code = OutcomeCode.GOAL_TOLERANCE_VIOLATED
                msg = (f"{s.joint} ended at {math.degrees(self.angle):.3f} deg, "
                       f"{math.degrees(err):+.3f} deg from the target (tolerance "
                       f"{math.degrees(s.position_tolerance):.3f} deg)")
            self.result = MoveResult(code, msg, self.angle, err, self.max_tilt, t - self.t0)
        return DesiredTilt(0.0, 0.0, 0.0)

    def abort(self, t: float, code: int, message: str) -> None:
        """End the move at once (a fault: no feedback to ramp with); the tilt goes to 0 now."""
        if self.phase == MovePhase.DONE:
            return
        self.phase = MovePhase.DONE
        self.tilt = 0.0
        s = self.spec
        if self.t0 is None:      # no sample yet: it ends where it started
            self.t0 = self.last = t
            self.angle = s.start if not math.isfinite(self.angle) else self.angle
        self.result = MoveResult(code, message, self.angle, self.angle - s.target, self.max_tilt,
                                 t - self.t0)
