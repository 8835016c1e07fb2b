"""The deployment sequencer's state machine: one link at a time, lock / unlock / move.

Pure Python (no rclpy). The procedure is a coroutine, :func:`deploy_link`, written against a
:class:`RobotPort` (what the sequencer can observe and ask for). The ROS node implements the
port with the controller's actions and topics; :class:`gravsnake_sim.closed_loop` can
implement it on a simulated plant directly. Per link::

    CHECK    joint_states fresh, tilt at 0, every brake engaged (as /brakes/state reports)
      |
    RELEASE  one MoveLink goal (``release``): the controller admits the move with every brake
      |      engaged, then releases the link's brake and waits for the confirmation
    MOVE     ... and moves it (law (11) or (22), the precise or the fast law); its feedback is relayed.
      |      A move that stale joint_states ended is taken up again from where the link
      |      locked, once they are back (``move_retries``)
    SETTLE   speed under tolerance for settle_time; at once when /brakes/state already
      |      shows the link locked (the controller locks it at its arrival)
    LOCK     the link's brake, through the controller, unless /brakes/state confirms it
      |
    VERIFY   the link's encoder stays in its count (the others within tolerance) for
      |      verify_time and until the tilt is back at 0
    DONE

Any failure (or a cancel) goes to SAFE: every brake engaged and the tilt at 0, and the
report names the phase that failed and why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Awaitable, Callable, NamedTuple, Protocol, Sequence

from gravsnake_control.laws import LAWS
from gravsnake_control.laws import move as mv
from gravsnake_control.robot.description import RobotDescription
from gravsnake_control.errors import GoalRejected, OutcomeCode
from gravsnake_control.core.settings import setting
from gravsnake_control.laws.law import DEFAULT_GAINS, Gains, convergence_time
from gravsnake_control.robot.model import reduced_parameters
from gravsnake_control.laws.move import MovePhase
from gravsnake_control.units import DEG, TILT_LIMIT


class SequencerPhase(str, Enum):
    """A link's phase (see the module docstring), in order; SAFE after any failure or cancel.

    A ``str``, so ``phase == "DONE"`` holds; send ``phase.value`` where a plain string is wanted
    (the actions' feedback and LinkReport).
    """

    CHECK = "CHECK"
    RELEASE = "RELEASE"
    MOVE = "MOVE"
    SETTLE = "SETTLE"
    LOCK = "LOCK"
    VERIFY = "VERIFY"
    DONE = "DONE"
    SAFE = "SAFE"

    def __str__(self) -> str:
        # the name alone in messages and logs (a str mixin's own str() is 'SequencerPhase.DONE')
        return self.value


AUTO, STEP, SIGMOID = 0, 1, 2       # DeployLink.Goal.REFERENCE_*
PRECISE_TOLERANCE = 0.1 * math.pi / 180   # the precise law's promise: about one encoder count


@dataclass(frozen=True)
class SequencerParams:
    """The sequencer's settings: the node's ROS parameters, same names and units.

    The one table of them: a field made with :func:`~gravsnake_control.core.settings.setting`
    is a parameter (its metadata has its description and range; the node declares it from
    there); the others are the sequencer's own. config/params/sequencer.yaml holds the defaults
    (test_bringup compares it with the node's declarations).
    """

    k: float = setting(DEFAULT_GAINS.k, "k of step moves (law (11)); >= 1", 1.0, 1e4)
    k1: float = setting(DEFAULT_GAINS.k1, "k1 of step moves; > 0", 1e-6, 100.0)
    k2: float = setting(DEFAULT_GAINS.k2, "k2 of all moves, s; > 0", 1e-6, 100.0, "s")
    sigmoid_k: float = setting(5.0, "k of sigmoid moves (law (22)); >= 1", 1.0, 1e4)  # the paper's experiment 2
    sigmoid_k1: float = setting(1.0, "k1 of sigmoid moves; > 0", 1e-6, 100.0)
    nominal_speed: float = setting(5.0 * DEG, "Average speed of sigmoid moves, rad/s (tf1 = distance / "
                                   "nominal_speed)", 1e-3, 1.0, "rad/s")   # the paper's experiment 2
    tilt_limit: float = setting(TILT_LIMIT, "Largest tilt a planned move may ask for, rad", 1e-4, 0.5, "rad")
    # the paper's law leaves about 0.5 deg to friction
    position_tolerance: float = setting(1.0 * DEG, "A link within this of its target is done (and skipped "
                                        "if it starts there), rad", 1e-5, 0.5, "rad")
    velocity_tolerance: float = setting(0.5 * DEG, "SETTLE: speed under this, rad/s", 1e-5, 1.0, "rad/s")
    settle_time: float = setting(0.3, "SETTLE (a link not locked at the move's end): speed under "
                                 "velocity_tolerance for this long, s", 0.0, 10.0, "s")
    verify_time: float = setting(0.05, "VERIFY: the locked link's encoder stays in its count this long "
                                 "(and until the tilt is back at 0), s", 0.0, 60.0, "s")
    joint_state_timeout: float = setting(0.1, "joint_states older than this are stale, s", 0.001, 5.0, "s")
    brake_timeout: float = setting(1.0, "Wait this long for a brake confirmation, s", 0.01, 30.0, "s")
    move_timeout: float = setting(120.0, "Longest move of one link, s", 1.0, 3600.0, "s")
    move_retries: int = setting(3, "Moves of one link that stale joint_states ended, taken up again from "
                                "where the link locked", 0, 10)
    retry_wait: float = setting(5.0, "Wait this long for joint_states to come back before a retry, s",
                                0.1, 60.0, "s")
    law: str = setting("fast", "The controller's law for the moves: 'fast' (the default), 'paper', "
                       "'precise' or '' (the controller's parameter)", constraints="'' | paper | precise | fast")
    controller_timeout: float = setting(5.0, "Wait this long for the controller's actions to answer, s "
                                        "(wall clock)", 0.1, 60.0, "s")
    ready_timeout: float = setting(15.0, "A goal sent before fresh joint_states and the brake state arrive "
                                   "(start-up) waits this long for them, s (wall clock)", 0.1, 300.0, "s")
    controller_silence: float = setting(1.0, "A move whose feedback (10 Hz) stops this long while "
                                        "joint_states keep coming has lost its controller, s", 0.2, 60.0, "s")
    calibration: str = setting("", "Calibration file (gravsnake identify): its A and alpha replace the "
                               "description's in the planning, and Identify goals with no output write "
                               "to it; '' = none")
    tilt_zero_tolerance: float = 0.15 * DEG   # > one encoder count (0.09 deg): the count floors
    escape_angle: float = 5.0 * DEG
    encoder_resolution: float = 0.0    # rad per count (from the robot description)


@dataclass
class Plan:
    """One link's admitted move."""

    joint: str
    start: float
    target: float
    reference: int          # STEP or SIGMOID
    tf1: float
    gains: Gains
    tolerance: float
    auto_k: bool
    expected_time: float
    skip: bool = False
    law: str = ""
    velocity_tolerance: float = 0.0   # of the MoveLink goal; 0 = the controller's parameter
    timeout: float = 0.0              # of the MoveLink goal; 0 = the sequencer's move_timeout


@dataclass
class LinkOutcome:
    """What happened to one link (the LinkReport of the actions)."""

    joint: str
    target: float
    phase: SequencerPhase = SequencerPhase.CHECK
    code: int = OutcomeCode.SUCCESSFUL
    message: str = ""
    skipped: bool = False
    final_angle: float = math.nan
    error: float = math.nan
    max_tilt: float = 0.0
    elapsed: float = 0.0
    retries: int = 0            # moves taken up again after joint_states stopped
    move_time: float = math.nan     # s, of its (last) move: first tilt to the lock command
    minimum_time: float = math.nan  # s, that move's bang-bang bound (docs/fast.md)
    # s, the other phases (LinkReport); with move_time they add up to elapsed
    check_time: float = math.nan    # start to the release command: CHECK, the controller's admission
    release_time: float = math.nan  # the release command to the first tilt
    lock_time: float = math.nan     # the lock command to its confirmation
    settle_time: float = math.nan   # the confirmation to the link at rest with the tilt at 0
    verify_time: float = math.nan   # VERIFY

    @property
    def success(self) -> bool:
        return self.code == OutcomeCode.SUCCESSFUL


@dataclass
class Snapshot:
    """The robot as the sequencer sees it."""

    age: float                          # s since the last joint_states message
    positions: dict[str, float]
    velocities: dict[str, float]
    brakes: dict[str, bool]             # /brakes/state, True = engaged
    tilt_setpoint: float | None


class MoveAnswer(NamedTuple):
    """The end of a port's move (the MoveLink result's fields)."""

    code: int
    message: str
    final_angle: float
    final_error: float
    max_tilt: float = 0.0
    elapsed: float = 0.0
    move_time: float = math.nan
    minimum_time: float = math.nan
    release_time: float = math.nan   # the controller's phases (MoveResult)
    lock_time: float = math.nan
    stop_time: float = math.nan


class RobotPort(Protocol):
    """What the sequencer needs from the robot (ROS node or simulator)."""

    def now(self) -> float: ...
    def snapshot(self) -> Snapshot | None: ...
    def cancel_requested(self) -> bool: ...
    def feedback(self, phase: SequencerPhase, joint: str, angle: float, reference: float, tilt: float,
                 fraction: float, time_left: float, retries: int = 0) -> None: ...
    def warn(self, text: str) -> None: ...
    def sleep(self, seconds: float) -> Awaitable[None]: ...
    def settle(self, done: Callable[[], bool], seconds: float) -> Awaitable[bool]:
        """Until ``done()``, for at most ``seconds`` of the port's time and, where messages travel
        (ROS), of the wall clock as well: whether it came."""
    def set_brakes(self, joints: dict[str, bool] | None, timeout: float) -> Awaitable[tuple[bool, int, str]]: ...
    def move(self, plan: Plan, on_feedback: Callable) -> Awaitable[MoveAnswer]:
        """A MoveLink goal that releases the link's brake once admitted (every brake engaged
        before); ``on_feedback(phase, angle, reference, tilt)`` with the controller's phase."""
    def record(self, recorder) -> None:
        """From now on hand every joint_states sample to ``recorder.sample(t, positions,
        velocities)`` and every tilt setpoint to ``recorder.setpoint(t, p, v, a)`` (stamps: int ns,
        or float s);
        None stops (:class:`gravsnake_control.core.identify.Recorder`)."""
    def rotate_azimuth(self, target: float) -> Awaitable[tuple[int, str]]:
        """The controller's RotateAzimuth to ``target`` (rad): its (outcome code, message)."""
    def prepare(self, plan: Plan, positions: Sequence[float]) -> None:
        """Have the controller admit ``plan``'s move ahead of time, at the passive ``positions``
        (rad) it will start from; no answer (a move nobody prepared is admitted when it comes)."""


# ------------------------------------------------------------------------------ planning
def check_reference(reference: int, law: str, params: SequencerParams) -> None:
    """A goal's requested reference against its law (``law``, else the parameter's): law ``fast``
    follows no reference, so a DeployLink or Deploy goal that asks it for the sigmoid is refused
    (GoalRejected, INVALID_GOAL) before anything moves, not run as a bang-bang in silence. A
    plan's own reference, chosen by :func:`plan_link` for the certificate, is no request: a
    re-plan with it (the reach planner's) is not checked."""
    if (law or params.law) == "fast" and reference == SIGMOID:
        raise GoalRejected(OutcomeCode.INVALID_GOAL, "law 'fast' runs bang-bang to the target and follows "
                           "no reference: the goal's sigmoid reference needs law 'paper' or 'precise'")


def plan_link(desc: RobotDescription, q: Sequence[float], joint: str, target: float, params: SequencerParams,
              reference: int = AUTO, duration: float = 0.0, tolerance: float = 0.0,
              auto_k: bool = False, law: str = "", model: Callable = reduced_parameters) -> Plan:
    """Validate one link's goal (see below) and choose its reference; the plan keeps ``law``.

    ``model(desc, q, joint) -> (A, alpha, offset)`` is the reduced model the goal is admitted
    with (:func:`gravsnake_control.robot.calibration.model_for`: a calibration's, or the description's)."""
    law = law or params.law
    if law and law not in LAWS:
        raise GoalRejected(OutcomeCode.INVALID_GOAL, f"law '{law}' must be one of {sorted(LAWS)}")
    if law == "precise" and not tolerance:
        tolerance = PRECISE_TOLERANCE
    plan = _plan_link(desc, q, joint, target, params, reference, duration, tolerance, auto_k, model)
    plan.law = law
    return plan


def _plan_link(desc: RobotDescription, q: Sequence[float], joint: str, target: float, params: SequencerParams,
               reference: int, duration: float, tolerance: float, auto_k: bool,
               model: Callable = reduced_parameters) -> Plan:
    """Validate one link's goal at passive configuration ``q`` and choose its law.

    Raises :class:`~gravsnake_control.errors.GoalRejected` with a message a person can act on:
    unknown joint, non-finite target, outside the joint limits, at a gravity-free direction, not
    certified / tilt over the limit with no admissible gains (with the code of the last refusal).
    """
    if joint not in desc.passive_joint_names:
        raise GoalRejected(OutcomeCode.INVALID_JOINTS, f"unknown joint '{joint}'; the passive joints are "
                           f"{', '.join(desc.passive_joint_names)}")
    if not math.isfinite(target):
        raise GoalRejected(OutcomeCode.INVALID_GOAL, f"target of {joint} is {target}: not a finite number")
    for name, v in (("duration", duration), ("tolerance", tolerance)):
        if not math.isfinite(v) or v < 0:
            raise GoalRejected(OutcomeCode.INVALID_GOAL, f"{name} {v} must be a finite number >= 0")
    link = desc.links[desc.joint_index(joint)]
    if not link.lower <= target <= link.upper:
        raise GoalRejected(OutcomeCode.INVALID_GOAL, (
            f"target {target / DEG:.2f} deg of {joint} is outside its limits "
            f"[{link.lower / DEG:.2f}, {link.upper / DEG:.2f}] deg"))
    if reference not in (AUTO, STEP, SIGMOID):
        raise GoalRejected(OutcomeCode.INVALID_GOAL,
                           f"reference {reference} must be 0 (auto), 1 (step) or 2 (sigmoid)")
    i = desc.passive_joint_names.index(joint)
    start = float(q[i])
    tol = tolerance or params.position_tolerance
    A, _alpha, offset = model(desc, q, joint)
    if abs(target - start) <= tol:
        return Plan(joint, start, target, STEP, 0.0, Gains(params.k, params.k1, params.k2), tol, auto_k,
                    0.0, skip=True)
    common = dict(position_tolerance=tol, velocity_tolerance=params.velocity_tolerance,
                  settle_time=params.settle_time, escape_angle=params.escape_angle)
    step_gains = Gains(params.k, params.k1, params.k2)
    reasons = []
    last_code = OutcomeCode.NOT_CERTIFIED    # the goal is refused with the last refusal's code
    if reference in (AUTO, STEP):
        try:
            spec = mv.admit(joint, start, target, A, offset, step_gains, params.tilt_limit, auto_k, **common)
            return Plan(joint, start, target, STEP, 0.0, spec.gains, tol, auto_k,
                        _expected_time(spec.gains, A, offset + target))
        except GoalRejected as e:
            if reference == STEP:
                raise
            reasons.append(f"step: {e}")
            last_code = e.code
    tf1 = duration or max(abs(target - start) / params.nominal_speed, 2.0)
    for attempt in range(4):     # a slower sigmoid asks for less tilt
        gains = Gains(params.sigmoid_k, params.sigmoid_k1, params.k2, tf1)
        try:
            spec = mv.admit(joint, start, target, A, offset, gains, params.tilt_limit, auto_k, **common)
            return Plan(joint, start, target, SIGMOID, tf1, spec.gains, tol, auto_k,
                        tf1 + _expected_time(spec.gains, A, offset + target))
        except GoalRejected as e:
            reasons.append(f"sigmoid tf1 = {tf1:.1f} s: {e}")
            last_code = e.code
            if duration or e.code not in (OutcomeCode.TILT_LIMIT, OutcomeCode.NOT_CERTIFIED):
                break
            tf1 *= 1.6
    raise GoalRejected(last_code,
                       f"no admissible gains for {joint} {start / DEG:.2f} -> {target / DEG:.2f} deg: "
                       + "; ".join(reasons))


def _expected_time(gains: Gains, A: float, thf: float) -> float:
    """About five time constants of the linearisation (13) at the target, s (feedback's time left)."""
    return convergence_time(thf, gains, A, 5.0, longest=120.0, no_gravity=60.0)


def deploy_order(desc: RobotDescription, joints: Sequence[str], order: Sequence[str] = (),
                 fold: bool = False) -> list[str]:
    """Proximal to distal, or distal to proximal when folding, unless ``order`` is given."""
    if order:
        unknown = [j for j in order if j not in joints]
        missing = [j for j in joints if j not in order]
        if unknown or missing or len(set(order)) != len(order):
            raise GoalRejected(OutcomeCode.INVALID_GOAL, f"order {list(order)} must list each joint of the goal "
                               f"({list(joints)}) once")
        return list(order)
    idx = sorted(joints, key=desc.passive_joint_names.index)
    return idx[::-1] if fold else idx


def plan_deploy(desc: RobotDescription, q: Sequence[float], joints: Sequence[str], targets: Sequence[float],
                params: SequencerParams, order: Sequence[str] = (), fold: bool = False, **options) -> list[Plan]:
    """Validate a whole deployment before anything moves: each link at the configuration the
    previous links will have left (their targets)."""
    if len(joints) != len(targets) or not joints:
        raise GoalRejected(OutcomeCode.INVALID_GOAL, f"give one target per joint ({len(joints)} joints, "
                           f"{len(targets)} targets), or a configuration name")
    if len(set(joints)) != len(joints):
        raise GoalRejected(OutcomeCode.INVALID_GOAL, f"joints repeat: {list(joints)}")
    goal = dict(zip(joints, targets))
    q = list(q)
    plans = []
    for joint in deploy_order(desc, list(joints), order, fold):
        plan = plan_link(desc, q, joint, goal[joint], params, **options)
        plans.append(plan)
        q[desc.passive_joint_names.index(joint)] = plan.target
    return plans


def after_move(params: SequencerParams) -> float:
    """What a link's phases after its move take by estimate, s: the lock's confirmation and
    VERIFY (the controller locks the link at its arrival, so SETTLE passes at once)."""
    return Progress.LOCK_TIME + params.verify_time


class Progress:
    """``fraction_done`` and ``time_left`` of one link: time_left never grows, fraction_done never
    shrinks, and DONE is 1 done and 0 left.

    time_left is what the phases still to come take by the plan's own estimate: the move's
    (``plan.expected_time``, from the linearised law) less the time it has run, then the lock
    and ``verify_time`` (:func:`after_move`; SETTLE only when the move ends unlocked, for
    ``settle_time``). A move that runs longer than its estimate holds time_left at what the later
    phases take. fraction_done = elapsed / (elapsed + time_left).
    """

    LOCK_TIME = 0.1      # s: a brake's confirmation, nominally

    def __init__(self, plan: Plan, params: SequencerParams, t0: float):
        self.plan, self.params, self.t0 = plan, params, t0
        self.left, self.done = math.inf, 0.0
        self._since: dict[SequencerPhase, float] = {}

    def update(self, phase: SequencerPhase, now: float) -> tuple[float, float]:
        p = self.params
        since = self._since.setdefault(phase, now)
        later = {SequencerPhase.VERIFY: 0.0, SequencerPhase.LOCK: p.verify_time}
        later[SequencerPhase.SETTLE] = later[SequencerPhase.MOVE] = after_move(p)
        own = {SequencerPhase.MOVE: self.plan.expected_time, SequencerPhase.SETTLE: p.settle_time,
               SequencerPhase.LOCK: self.LOCK_TIME, SequencerPhase.VERIFY: p.verify_time}
        if phase in (SequencerPhase.DONE, SequencerPhase.SAFE):
            self.left, self.done = 0.0, 1.0 if phase == SequencerPhase.DONE else self.done
            return self.done, self.left
        if phase in own:
            est = max(own[phase] - (now - since), 0.0) + later[phase]
        else:                              # CHECK, RELEASE: the whole move is still to come
            est = self.plan.expected_time + later[SequencerPhase.MOVE]
        self.left = min(self.left, est)
        elapsed = now - self.t0
        if elapsed + self.left > 0:
            self.done = max(self.done, min(elapsed / (elapsed + self.left), 1.0))
        return self.done, self.left


# ------------------------------------------------------------------------ the state machine
async def deploy_link(port: RobotPort, plan: Plan, params: SequencerParams,
                      desc: RobotDescription | None = None, model: Callable = reduced_parameters,
                      started: float | None = None, then: Plan | None = None) -> LinkOutcome:
    """Run CHECK -> RELEASE -> MOVE -> SETTLE -> LOCK -> VERIFY -> DONE for one link.

    RELEASE and MOVE are one MoveLink goal: the controller admits the move with every brake
    engaged, then releases the link and moves it, so no brake waits released on the admission.
    A move that stale joint_states ended (the controller's safe state locks the link where it
    is) is taken up again once joint_states are back, from where the link is (planned again
    with ``desc`` and ``model``), up to ``params.move_retries`` times.

    ``started`` (``port.now()`` time, default now): when the goal began, if earlier (the node's
    wait for the robot and its planning); the link's ``elapsed`` and ``check_time`` count from it.
    ``then``: the next link's plan (a Deploy's), which the controller admits while this link
    moves (:meth:`RobotPort.prepare`), at the configuration this link leaves.
    """
    out = LinkOutcome(plan.joint, plan.target)
    t0 = port.now() if started is None else min(started, port.now())
    joint = plan.joint

    def fail(code: int, message: str) -> LinkOutcome:
        out.code, out.message = code, f"{out.phase.value}: {message}"
        return out

    def angle() -> float:
        snap = port.snapshot()
        return snap.positions.get(joint, math.nan) if snap else math.nan

    progress = Progress(plan, params, t0)

    def report(phase: SequencerPhase, reference: float, tilt: float, fraction: float = 0.0) -> None:
        done, left = progress.update(phase, port.now())
        port.feedback(phase, joint, angle(), reference, tilt, done, left, out.retries)

    try:
        # CHECK
        out.phase = SequencerPhase.CHECK
        report(SequencerPhase.CHECK, plan.start, 0.0)
        # planning (or a loaded machine) may have kept joint_states from this node for a while
        snap0 = await _snapshot_or_wait(port, params) or port.snapshot()
        problem = not_safe(snap0, params)
        if problem:
            return await safe_stop(port, params, fail(OutcomeCode.NOT_SAFE, problem))
        # every other joint must stay where CHECK found it (VERIFY checks: no brake slipped)
        held = {j: x for j, x in snap0.positions.items() if j != joint and j in snap0.brakes}
        if plan.skip:
            out.phase, out.skipped = SequencerPhase.DONE, True
            out.final_angle = angle()
            out.error = out.final_angle - plan.target
            out.message = (f"{joint} already at {out.final_angle / DEG:.3f} deg, within "
                           f"{plan.tolerance / DEG:.3f} deg of the target: skipped")
            report(SequencerPhase.DONE, plan.target, 0.0)
            return out
        # RELEASE, MOVE
        out.phase = SequencerPhase.RELEASE
        report(SequencerPhase.RELEASE, plan.start, 0.0)
        if port.cancel_requested():
            return await safe_stop(port, params, fail(OutcomeCode.CANCELED, "canceled before the move"))
        def on_move_feedback(phase, angle_, reference, tilt):
            if phase not in (MovePhase.ADMISSION, MovePhase.RELEASE):
                if out.phase != SequencerPhase.MOVE and then is not None and not then.skip and not out.retries:
                    # the next link starts where this one leaves the arm: admitted meanwhile
                    ahead = {**snap0.positions, joint: plan.target}
                    port.prepare(then, [ahead[j] for j in desc.passive_joint_names])
                out.phase = SequencerPhase.MOVE
            done, left = progress.update(out.phase, port.now())
            port.feedback(out.phase, joint, angle_, reference, tilt, done, left, out.retries)

        move_plan = plan
        while True:
            answer = await port.move(move_plan, on_move_feedback)
            code, msg = answer.code, answer.message
            out.max_tilt = max(out.max_tilt, answer.max_tilt)
            out.final_angle, out.error = answer.final_angle, answer.final_error
            out.move_time, out.minimum_time = answer.move_time, answer.minimum_time
            out.release_time, out.lock_time = answer.release_time, answer.lock_time
            out.settle_time = answer.stop_time
            # everything before the (last) move's release command: CHECK, admission, answers
            moved_for = sum(x for x in (answer.release_time, answer.move_time, answer.lock_time,
                                        answer.stop_time) if math.isfinite(x))
            out.check_time = max(port.now() - t0 - moved_for, 0.0)
            if code == OutcomeCode.SUCCESSFUL:
                break
            if code != OutcomeCode.STALE_JOINT_STATES or out.retries >= params.move_retries \
                    or port.cancel_requested():
                return await safe_stop(port, params, fail(code, msg))
            out.retries += 1
            port.warn(f"{joint}: {msg}; retry {out.retries} of {params.move_retries} once "
                      "joint_states are back")
            # a pause that grows with the retries: a controller whose joint_states reader has not
            # matched the driver's writer yet (just started) needs time, not a quick repeat
            await port.sleep(0.5 * out.retries)
            snap = await _fresh_snapshot(port, params, params.retry_wait)
            if snap is None:
                return await safe_stop(port, params, fail(code, f"{msg}; joint_states did not come back "
                                                      f"within {params.retry_wait:g} s"))
            if desc is not None:
                try:
                    move_plan = plan_link(desc, [snap.positions[j] for j in desc.passive_joint_names], joint,
                                          plan.target, params, tolerance=plan.tolerance, auto_k=plan.auto_k,
                                          law=plan.law, model=model)
                except GoalRejected as e:
                    return await safe_stop(port, params, fail(e.code, f"{msg}; the move from "
                                                          f"{snap.positions[joint] / DEG:.3f} deg is not "
                                                          f"admissible: {e}"))
                if move_plan.skip:       # locked within the tolerance: nothing left to move
                    break
            out.phase = SequencerPhase.RELEASE
        # SETTLE: a link its brake already holds (the controller locks it at its arrival, and
        # /brakes/state confirms) is at rest; another must come to rest before it is locked
        out.phase = SequencerPhase.SETTLE
        report(SequencerPhase.SETTLE, plan.target, 0.0)
        since = port.now()
        still_since, deadline = None, port.now() + max(5.0, 10 * params.settle_time)
        while not _locked(port.snapshot(), joint):
            snap = await _snapshot_or_wait(port, params)
            if snap is None:
                return await safe_stop(port, params, fail(OutcomeCode.STALE_JOINT_STATES, (
                    f"joint_states stopped for more than retry_wait ({params.retry_wait:g} s)")))
            if abs(snap.velocities.get(joint, 0.0)) <= params.velocity_tolerance:
                still_since = port.now() if still_since is None else still_since
                if port.now() - still_since >= params.settle_time:
                    break
            else:
                still_since = None
            if port.now() > deadline:
                return await safe_stop(port, params, fail(OutcomeCode.TIMEOUT, (
                    f"{joint} still moving at {snap.velocities.get(joint, 0.0) / DEG:.3f} deg/s")))
            if port.cancel_requested():
                return await safe_stop(port, params, fail(OutcomeCode.CANCELED, "canceled while settling"))
            report(SequencerPhase.SETTLE, plan.target, snap.tilt_setpoint or 0.0)
            await port.sleep(0.02)
        out.settle_time = _add(out.settle_time, port.now() - since)
        # LOCK (a link not locked yet, or whose lock /brakes/state has not confirmed)
        out.phase = SequencerPhase.LOCK
        report(SequencerPhase.LOCK, plan.target, 0.0)
        since = port.now()
        if not _locked(port.snapshot(), joint):
            ok, code, msg = await port.set_brakes({joint: True}, params.brake_timeout)
            if not ok:
                return await safe_stop(port, params, fail(code, msg))
        out.lock_time = _add(out.lock_time, port.now() - since)
        # VERIFY: the lock holds if the link's encoder stays in its count, first while the
        # tilt still loads the brake, then for verify_time with the tilt back at 0
        out.phase = SequencerPhase.VERIFY
        since = port.now()
        snap = await _snapshot_or_wait(port, params)
        locked = snap.positions.get(joint, math.nan) if snap else math.nan
        # a count's edge may flicker under noise; without a known count, the tolerance
        in_count = params.encoder_resolution * (1.0 + 1e-6) or plan.tolerance
        level_deadline = since + params.verify_time + params.brake_timeout
        while True:
            if snap is None:
                return await safe_stop(port, params, fail(OutcomeCode.STALE_JOINT_STATES, (
                    f"joint_states stopped for more than retry_wait ({params.retry_wait:g} s)")))
            problem = not_safe(snap, params)
            # every brake holds: a tilt still on its way back to 0 is waited for, not a fault
            if problem and (not _level_only(snap, params) or port.now() > level_deadline):
                return await safe_stop(port, params, fail(OutcomeCode.NOT_SAFE, problem))
            drift = snap.positions[joint] - locked
            if abs(drift) > in_count:
                return await safe_stop(port, params, fail(OutcomeCode.BRAKE_FAULT, (
                    f"{joint} drifted {drift / DEG:+.3f} deg after locking (more than one encoder "
                    f"count, {in_count / DEG:.3f} deg): the brake slips")))
            for other, x0 in held.items():
                drift = snap.positions.get(other, x0) - x0
                if abs(drift) > plan.tolerance:
                    return await safe_stop(port, params, fail(OutcomeCode.BRAKE_FAULT, (
                        f"{other} moved {drift / DEG:+.3f} deg while {joint} was deployed (tolerance "
                        f"{plan.tolerance / DEG:.3f} deg): its brake slips")))
            # evidence is samples: the newest must be verify_time younger than VERIFY's start
            if not problem and port.now() - snap.age - since >= params.verify_time:
                break
            report(SequencerPhase.VERIFY, plan.target, 0.0)
            await port.sleep(0.01)
            snap = await _snapshot_or_wait(port, params)
        out.verify_time = port.now() - since
        out.final_angle = angle()
        out.error = out.final_angle - plan.target
        out.phase, out.elapsed = SequencerPhase.DONE, port.now() - t0
        out.message = f"{joint} at {out.final_angle / DEG:.3f} deg (error {out.error / DEG:+.3f} deg)"
        # joint_states come from a counter that floors: the true angle is up to one count above
        if not -plan.tolerance - params.encoder_resolution <= out.error <= plan.tolerance:
            out.code = OutcomeCode.GOAL_TOLERANCE_VIOLATED
            out.message += f", outside the tolerance {plan.tolerance / DEG:.3f} deg"
        report(SequencerPhase.DONE, plan.target, 0.0)
        return out
    except Exception as e:  # noqa: BLE001 - any surprise still ends in the safe state
        return await safe_stop(port, params, fail(OutcomeCode.INTERNAL_ERROR, f"{type(e).__name__}: {e}"))
    finally:
        out.elapsed = port.now() - t0


def _locked(snap: Snapshot | None, joint: str) -> bool:
    """/brakes/state reports ``joint``'s brake engaged."""
    return snap is not None and snap.brakes.get(joint) is True


def _level_only(snap: Snapshot, params: SequencerParams) -> bool:
    """Every brake engaged and joint_states fresh: what stops ``snap`` being safe is only the tilt
    (and its setpoint) on the way back to 0."""
    return bool(snap.brakes) and all(snap.brakes.values()) and snap.age <= params.joint_state_timeout


async def level_problem(port: RobotPort, params: SequencerParams) -> str:
    """Why the robot is not in the state a move may start from ('' if it is, :func:`not_safe`),
    after waiting up to ``brake_timeout`` while every brake holds and only the tilt is still on
    its way back to 0: a MoveLink's result comes when the setpoint is back at 0, the servo's
    tilt follows it a few tens of ms later."""
    deadline = port.now() + params.brake_timeout
    while True:
        snap = port.snapshot()
        problem = not_safe(snap, params)
        if not problem or not _level_only(snap, params) or port.now() > deadline:
            return problem
        await port.sleep(0.02)


def _add(a: float, b: float) -> float:
    """``a + b``, where a NaN ``a`` (a phase the controller did not report) counts as 0."""
    return (a if math.isfinite(a) else 0.0) + b


async def _snapshot_or_wait(port: RobotPort, params: SequencerParams) -> Snapshot | None:
    """A fresh snapshot; after a gap in joint_states (every brake is engaged in SETTLE and VERIFY,
    so a gap endangers nothing), the first newer one within ``retry_wait``, or None."""
    snap = port.snapshot()
    if snap is not None and snap.age <= params.joint_state_timeout:
        return snap
    port.warn(f"joint_states {'not received' if snap is None else f'{snap.age:.3f} s old'}: "
              f"waiting up to retry_wait ({params.retry_wait:g} s) for them")
    return await _fresh_snapshot(port, params, params.retry_wait)


async def _fresh_snapshot(port: RobotPort, params: SequencerParams, wait: float) -> Snapshot | None:
    """The first snapshot with a joint_states sample newer than now, within ``wait`` s, or None."""
    since = port.now()
    deadline = since + wait
    while True:
        snap = port.snapshot()
        if snap is not None and snap.age <= params.joint_state_timeout and port.now() - snap.age > since:
            return snap
        if port.now() >= deadline:
            return None
        await port.sleep(0.02)


def not_safe(snap: Snapshot | None, params: SequencerParams) -> str:
    """Why the robot is not in the state a link may start from ('' if it is)."""
    if snap is None:
        return "no joint_states received yet"
    if snap.age > params.joint_state_timeout:
        return f"joint_states are {snap.age:.3f} s old (timeout {params.joint_state_timeout:g} s)"
    tilt = snap.positions.get("joint_1", math.nan)
    if not abs(tilt) <= params.tilt_zero_tolerance:
        return f"tilt is {tilt / DEG:.3f} deg, not 0"
    if snap.tilt_setpoint is not None and abs(snap.tilt_setpoint) > 1e-9:
        return f"tilt setpoint is {snap.tilt_setpoint / DEG:.3f} deg, not 0"
    released = [j for j, e in snap.brakes.items() if not e]
    if released:
        return f"brake(s) of {', '.join(released)} not engaged"
    if not snap.brakes:
        return "no /brakes/state received yet"
    return ""


SAFE_WAIT = 2.0   # s beyond brake_timeout: the drive's command timeout (0.1 s) and its ramp to 0


async def safe_stop(port: RobotPort, params: SequencerParams, out: LinkOutcome) -> LinkOutcome:
    """SAFE: every brake engaged (the controller also returns the tilt to 0)."""
    failed_phase = out.phase
    ok, code, msg = await port.set_brakes(None, params.brake_timeout)
    out.phase = failed_phase
    if not ok:
        # The controller did not confirm (it may be gone): the drive's command timeout and the
        # fail-safe brakes still act on their own. Say whether the arm got there.
        end = port.now() + params.brake_timeout + SAFE_WAIT
        while port.now() < end and not_safe(port.snapshot(), params):
            await port.sleep(0.05)
        problem = not_safe(port.snapshot(), params)
        out.message += f"; the controller did not confirm the safe state ({msg})"
        out.message += (f", and the arm is not safe: {problem}" if problem else
                        ": the arm reached it on its own (tilt 0, all brakes engaged)")
    snap = port.snapshot()
    if snap is not None:
        out.final_angle = snap.positions.get(out.joint, out.final_angle)
        out.error = out.final_angle - out.target
    port.feedback(SequencerPhase.SAFE, out.joint, out.final_angle, out.target, 0.0, 0.0, 0.0, out.retries)
    return out


async def deploy(port: RobotPort, plans: Sequence[Plan], params: SequencerParams,
                 desc: RobotDescription | None = None, model: Callable = reduced_parameters,
                 started: float | None = None) -> list[LinkOutcome]:
    """Deploy link by link; stop at the first link that fails (the arm is then SAFE). The first
    link's time counts from ``started`` (see :func:`deploy_link`), each next one's from the end
    of the one before."""
    outcomes = []
    for i, plan in enumerate(plans):
        then = plans[i + 1] if i + 1 < len(plans) and desc is not None else None
        out = await deploy_link(port, plan, params, desc, model, started, then)
        started = None
        outcomes.append(out)
        if not out.success or port.cancel_requested():
            break
    return outcomes


def run_sync(coro):
    """Run a coroutine whose awaits never really suspend (a port on a simulator)."""
    try:
        while True:
            coro.send(None)
    except StopIteration as stop:
        return stop.value
