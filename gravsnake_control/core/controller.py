"""The controller's core: every interlock, the brake commands, goal admission and the running move.

Pure Python (no rclpy). :class:`Controller` is stepped like a ros2_control controller: the caller
hands it the time and the measurements and gets back the commands to send and the events to
act on. The ROS node (:mod:`gravsnake_control.ros.controller_node`) translates messages to these
calls; the closed-loop runner (:mod:`gravsnake_sim.closed_loop`) steps the same object against
a simulated plant.

Inputs
    :meth:`Controller.on_joint_states` (every sample; answered with commands),
    :meth:`Controller.on_brake_state`, :meth:`Controller.tick` (the timer: watchdogs, repeats),
    :meth:`Controller.request_brakes`, :meth:`Controller.admission_request` /
    :meth:`Controller.start_move` (a MoveLink goal), :meth:`Controller.cancel`,
    :meth:`Controller.start_azimuth` / :meth:`Controller.cancel_azimuth` (a RotateAzimuth goal).
Outputs
    :class:`Output`: the :class:`Commands` to publish now (or None) and a list of events,
    :class:`MoveFeedback`, :class:`MoveFinished`, :class:`BrakesAnswered`, :class:`SafeState`,
    :class:`AzimuthFeedback`, :class:`AzimuthFinished`.

Its parts, each a module of this package: the brakes with the SetBrakes requests and the release
lease (:class:`~gravsnake_control.core.brakes.Brakes`), the MoveLink goal and its running move
(:class:`~gravsnake_control.core.link_goal.LinkGoal`), the azimuth and a turn's state machine
(:class:`~gravsnake_control.core.azimuth.AzimuthAxis`), the writers watch
(:class:`~gravsnake_control.core.writers.WritersWatch`) and when commands go out
(:class:`~gravsnake_control.core.schedule.CommandSchedule`). The interlocks between them and the
safe state are the controller's. The settings are one table (:mod:`gravsnake_control.core.settings`):
:class:`ControllerConfig`, whose fields' metadata make :data:`PARAMETERS` and :data:`SETTINGS`.

Time: ``now`` is the node's clock in ns (simulated time under ``use_sim_time``), ``wall`` the
monotonic wall clock in s. Joint-state ages and brake timeouts count on the node's clock; the
release lease counts on both (under a lock-stepped simulator simulated time can run far ahead
of a process that waits on the wall clock, and on the robot the two agree).

Interlocks (each a method below, or of the part it guards): one passive brake released at most,
and only with the tilt setpoint at 0 and fresh joint_states (:meth:`Controller.check_release`); no
brake change while a move is admitted or running (BUSY, same method); goal validation and the
certificate (:meth:`Controller.check_goal`, :func:`gravsnake_control.laws.move.admit`); stale
joint_states (:meth:`Controller.check_stale`); the release lease (:meth:`Controller.check_lease`); a
slipping brake (:meth:`~gravsnake_control.core.link_goal.LinkGoal.slip`); the tilt limit and
non-finite setpoints (:meth:`Controller.limit_tilt`); a goal's own release
(:meth:`Controller.check_arming`); another node writing the actuator topics
(:meth:`Controller.check_writers`); a turn of the azimuth only with every brake engaged, the tilt
at 0 and nothing else running (:meth:`Controller.check_azimuth`), and while it turns no release and
no move (BUSY, :meth:`Controller.check_release`, :meth:`Controller.check_goal`), a brake reported
released ends it (:meth:`Controller.check_turn`). Every fault ends in
:meth:`Controller.safe_state`: tilt 0, every brake engaged, and the azimuth stopped where it is
(:meth:`~gravsnake_control.core.azimuth.AzimuthAxis.halt`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, fields, replace
from typing import Callable, Sequence

from gravsnake_control.core import settings
# The parts' data and events, re-exported: the node, the closed-loop runner and the tests take
# them from here with the controller's own.
from gravsnake_control.core.azimuth import (  # noqa: F401 - re-exported
    AzimuthAxis, AzimuthFeedback, AzimuthFinished, AzimuthGoal, AzimuthResult)
from gravsnake_control.core.brakes import Brakes, BrakesAnswered
from gravsnake_control.core.joint_states import LatestSample
from gravsnake_control.core.link_goal import LinkGoal, MoveFeedback, MoveFinished  # noqa: F401 - re-exported
from gravsnake_control.core.schedule import CommandSchedule
from gravsnake_control.core.settings import PARAMETERS, SETTINGS, ControllerConfig  # noqa: F401 - re-exported
from gravsnake_control.core.writers import WritersWatch
from gravsnake_control.laws import LAWS
from gravsnake_control.laws import move as mv
from gravsnake_control.robot.calibration import model_for
from gravsnake_control.robot.description import RobotDescription
from gravsnake_control.errors import GoalRejected, OutcomeCode
from gravsnake_control.laws.law import Gains
from gravsnake_control.laws.move import MovePhase
from gravsnake_control.robot.model import centrifugal_coefficients, friction_acceleration, reduced_parameters
from gravsnake_control.units import DEG

REFERENCE_STEP, REFERENCE_SIGMOID = 0, 1      # MoveLink.Goal.REFERENCE_*


@dataclass
class MoveGoal:
    """A MoveLink goal as plain data (0 or empty = the controller's setting)."""

    joint: str
    target: float
    reference: int = REFERENCE_STEP
    duration: float = 0.0
    position_tolerance: float = 0.0
    velocity_tolerance: float = 0.0
    auto_k: bool = False
    law: str = ""
    k: float = 0.0
    k1: float = 0.0
    k2: float = 0.0
    timeout: float = 0.0
    release: bool = False      # release the joint's brake once the goal is admitted

    @classmethod
    def from_msg(cls, msg) -> "MoveGoal":
        """From any object with the goal's fields (a MoveLink.Goal)."""
        return cls(**{f.name: getattr(msg, f.name) for f in fields(cls) if hasattr(msg, f.name)})


@dataclass(frozen=True)
class AdmissionRequest:
    """What :func:`gravsnake_control.core.admission.make_move` needs to admit a goal and build its move."""

    args: tuple
    kwargs: dict
    law: str
    resolution: float


@dataclass
class Commands:
    """The actuator commands: the tilt setpoint with its feed-forward, every brake, and the
    azimuth setpoint with its feed-forward (None: "hold where you are", until the first turn:
    a setpoint taken from the encoder would move the arm by up to a count)."""

    stamp: int                       # ns: the joint_states sample they answer, or the clock
    tilt: tuple[float, float, float]  # rad, rad/s, rad/s^2
    brakes: list[bool]               # engaged, in the description's passive-joint order
    azimuth: tuple[float, float, float] | None = None   # rad, rad/s, rad/s^2
    send: tuple[bool, bool, bool] = (True, True, True)   # which to send: tilt, brakes, azimuth


@dataclass
class SafeState:
    reason: str


@dataclass
class Output:
    commands: Commands | None = None
    events: list = field(default_factory=list)


@dataclass
class Stats:
    """What the controller has seen, for diagnostics: the largest joint_states gap (node clock),
    the largest gap between its own timer ticks (wall clock: its own stalls), the safe states."""

    joint_states_gap_ns: int = 0
    tick_gap: float = 0.0
    safe_states: int = 0
    last_safe_reason: str = ""
    last_tick: float | None = None     # wall clock s of the last tick

    def tick(self, wall: float, late_after: float) -> bool:
        """A timer tick at ``wall`` (s): the gap since the last one counted; True if it came
        more than ``late_after`` (s) after it."""
        last, self.last_tick = self.last_tick, wall
        if last is None:
            return False
        self.tick_gap = max(self.tick_gap, wall - last)
        return wall - last > late_after

    def values(self) -> dict:
        """For /diagnostics: the gaps in s, the safe states."""
        return {"joint_states_gap": self.joint_states_gap_ns * 1e-9, "tick_gap": self.tick_gap,
                "safe_states": self.safe_states, "last_safe_reason": self.last_safe_reason}


def limit_tilt(tilt: tuple[float, float, float], limit: float) -> tuple[float, float, float]:
    """A tilt setpoint (rad, rad/s, rad/s^2) the servo may get: a non-finite one becomes 0; one
    at or beyond ``limit`` (rad) is held at the limit with no feed-forward."""
    pos, vel, acc = tilt
    if not (math.isfinite(pos) and math.isfinite(vel) and math.isfinite(acc)):
        return 0.0, 0.0, 0.0
    if abs(pos) >= limit:
        return math.copysign(limit, pos), 0.0, 0.0
    return pos, vel, acc


def _check_goal_values(desc: RobotDescription, goal: MoveGoal) -> None:
    """A MoveLink goal's own values: a known passive joint, finite numbers, the target within the
    joint's limits, a valid reference and law; raises GoalRejected."""
    joint = goal.joint
    if joint not in desc.passive_joint_names:
        raise GoalRejected(OutcomeCode.INVALID_JOINTS, (
            f"unknown joint '{joint}'; the passive joints are {list(desc.passive_joint_names)}"))
    for name in ("target", "duration", "position_tolerance", "velocity_tolerance", "timeout",
                 "k", "k1", "k2"):
        v = getattr(goal, name)
        if not math.isfinite(v) or (name != "target" and v < 0):
            raise GoalRejected(OutcomeCode.INVALID_GOAL, f"goal {name} {v} must be a finite number"
                               + ("" if name == "target" else " >= 0"))
    link = desc.links[desc.joint_index(joint)]
    if not link.lower <= goal.target <= link.upper:
        raise GoalRejected(OutcomeCode.INVALID_GOAL, (
            f"target {goal.target / DEG:.2f} deg is outside {joint}'s limits "
            f"[{link.lower / DEG:.2f}, {link.upper / DEG:.2f}] deg"))
    if goal.reference not in (REFERENCE_STEP, REFERENCE_SIGMOID):
        raise GoalRejected(OutcomeCode.INVALID_GOAL,
                           f"reference {goal.reference} must be 0 (step) or 1 (sigmoid)")
    if goal.law and goal.law not in LAWS:
        raise GoalRejected(OutcomeCode.INVALID_GOAL, f"law '{goal.law}' must be one of "
                           f"{sorted(LAWS)} (or empty for the parameter 'law')")


def _admission_request(desc: RobotDescription, c: ControllerConfig, model: Callable, goal: MoveGoal,
                       q: list[float], start: float) -> AdmissionRequest:
    """The admission's arguments of a checked goal: the arm at ``q`` (the passive joints), its
    joint at ``start``; the goal's own values where given, else the settings ``c``. Raises
    GoalRejected (NOT_READY) while a position is not known."""
    if not all(math.isfinite(x) for x in q):
        raise GoalRejected(OutcomeCode.NOT_READY, "joint positions are not known yet")
    joint = goal.joint
    A, _alpha, offset = model(desc, q, joint)
    tf1 = c.tf1
    if goal.reference == REFERENCE_SIGMOID:
        tf1 = goal.duration or tf1
        if tf1 <= 0:
            raise GoalRejected(OutcomeCode.INVALID_GOAL, "sigmoid reference needs a duration > 0 "
                               "(goal duration or parameter tf1)")
    else:
        tf1 = 0.0
    # the goal's own gains where given (0 = the setting); mv.admit validates them
    gains = Gains(goal.k or c.k, goal.k1 or c.k1, goal.k2 or c.k2, tf1)
    args = (joint, start, goal.target, A, offset, gains, c.tilt_limit, goal.auto_k)
    kwargs = dict(
        position_tolerance=goal.position_tolerance or c.position_tolerance,
        velocity_tolerance=goal.velocity_tolerance or c.velocity_tolerance,
        settle_time=c.settle_time, rest_time=c.rest_time, timeout=goal.timeout or c.move_timeout,
        tilt_return_rate=c.tilt_return_rate, locked_return_rate=c.locked_return_rate,
        lock_timeout=c.brake_timeout, escape_angle=c.escape_angle,
        centrifugal=centrifugal_coefficients(desc, q, joint), friction=friction_acceleration(desc, q, joint))
    return AdmissionRequest(args, kwargs, goal.law or c.law, desc.encoder.resolution)


def prepared_admission(desc: RobotDescription, c: ControllerConfig, model: Callable, goal: MoveGoal,
                       positions: Sequence[float]) -> AdmissionRequest:
    """The admission of ``goal`` at the passive ``positions`` (rad, the description's order) it is
    expected to start from: a Deploy's next link, asked for while the link before moves, so that
    its admission is done when it comes (:func:`reuses_admission`). Only the goal's values are
    checked: nothing moves on it. Raises GoalRejected (INVALID_GOAL)."""
    _check_goal_values(desc, goal)
    passive = desc.passive_joint_names
    q = [float(x) for x in positions]
    if len(q) != len(passive) or not all(math.isfinite(x) for x in q):
        raise GoalRejected(OutcomeCode.INVALID_GOAL, f"positions must be {len(passive)} finite angles "
                           f"({', '.join(passive)}), got {list(positions)}")
    return _admission_request(desc, c, model, goal, q, q[passive.index(goal.joint)])


def reuses_admission(desc: RobotDescription, prepared: AdmissionRequest, request: AdmissionRequest,
                     positions: Sequence[float], measured: Sequence[float]) -> bool:
    """Whether the admission ``prepared`` (at ``positions``) stands for a checked goal's ``request``
    with the arm at ``measured``: the same goal with the same settings, and every passive joint
    within one encoder count of where it was prepared (every brake has held since: the same
    physical start, read again)."""
    count = desc.encoder.resolution * (1.0 + 1e-6)
    if len(measured) != len(positions) or any(abs(m - x) > count for m, x in zip(measured, positions)):
        return False

    def fixed(r: AdmissionRequest) -> tuple:       # what does not come from the configuration
        joint, _start, target, _A, _offset, gains, tilt_limit, auto_k = r.args
        kw = {k: v for k, v in r.kwargs.items() if k not in ("centrifugal", "friction")}
        return joint, target, gains, tilt_limit, auto_k, sorted(kw.items()), r.law, r.resolution
    return fixed(prepared) == fixed(request)


class Controller:
    """The controller of one arm: stepped with measurements, it returns commands and events.

    It holds the tilt setpoint and its parts (the module's docstring): :attr:`js` (the newest
    joint_states), :attr:`brakes`, :attr:`goal` (the MoveLink goal), :attr:`axis` (the azimuth
    and its turn), :attr:`writers` and :attr:`schedule`.

    Parameters
    ----------
    desc : RobotDescription
        The arm.
    config : ControllerConfig
        Settings; :meth:`configure` changes them (a running move keeps the values it was
        admitted with).
    log : logging.Logger-like, optional
        Gets ``info``, ``warning`` and ``error`` lines.
    model : callable, optional
        ``model(desc, q_passive, joint) -> (A, alpha, offset)``, the reduced parameters a goal
        is admitted with; default :func:`gravsnake_control.robot.model.reduced_parameters`. A
        ``config.calibration`` file replaces it (:func:`gravsnake_control.robot.calibration.model_for`).
    """

    def __init__(self, desc: RobotDescription, config: ControllerConfig | None = None, log=None,
                 model: Callable = reduced_parameters):
        self.desc = desc
        self.config = config or ControllerConfig()
        self.log = log or logging.getLogger("gravsnake.controller")
        self._own_model = model
        self.model = model_for(desc, self.config.calibration) if self.config.calibration else model
        tilt = desc.links[0]
        self.servo_reach = min(-tilt.lower, tilt.upper)
        self.passive = list(desc.passive_joint_names)
        self._index = {n: i for i, n in enumerate(desc.joint_names)}
        self.tilt = (0.0, 0.0, 0.0)      # the setpoint before limit_tilt
        self.stats = Stats()
        self.js = LatestSample(desc.n)
        self.brakes = Brakes(self.passive)
        self.goal = LinkGoal(self._index, self.brakes, self.log)
        self.axis = AzimuthAxis(desc, self.log)
        self.writers = WritersWatch(self.log)
        self.schedule = CommandSchedule(self.config.command_rate, desc.servo)

    # the parts' state under the names the node, the closed-loop runner and the tests read
    positions = property(lambda self: self.js.positions, doc="The newest sample's positions, rad.")
    velocities = property(lambda self: self.js.velocities, doc="The newest sample's velocities, rad/s.")
    brake_cmd = property(lambda self: self.brakes.cmd, doc="The brakes as commanded: joint -> engaged.")
    brake_state = property(lambda self: self.brakes.state, doc="The brakes as /brakes/state reports them.")
    move = property(lambda self: self.goal.move, lambda self, move: self.goal.adopt(move),
                    doc="The MoveLink goal's move (a LinkMove), or None; set: LinkGoal.adopt.")
    admitting = property(lambda self: self.goal.admitting, doc="The joint of the goal being admitted, or None.")
    azimuth = property(lambda self: self.axis.angle, doc="The azimuth as last measured, rad (nan: not yet).")
    turn = property(lambda self: self.axis.turn, doc="The turn of the azimuth running, or None.")
    writers_problem = property(lambda self: self.writers.problem, doc="Who else writes the actuator topics.")

    # ---------------------------------------------------------------- settings
    def parameter_range(self, name: str) -> tuple[float, float]:
        """The range a numeric parameter's descriptor states (:func:`.settings.parameter_range`)."""
        return settings.parameter_range(name, self.servo_reach)

    def check_parameter(self, name: str, value) -> str | None:
        """Why a new value of a setting is refused, None if accepted (:func:`.settings.check_parameter`)."""
        return settings.check_parameter(self.desc, self.servo_reach, name, value)

    def configure(self, **changes) -> None:
        """Take new settings (already checked); say what they apply to."""
        self.config = replace(self.config, **changes)
        if "calibration" in changes:    # admissions from now on; a running move keeps its A
            path = self.config.calibration
            self.model = model_for(self.desc, path) if path else self._own_model
            self.log.info(f"calibration '{path}': its A and alpha admit the next goals" if path else
                          "no calibration: the description's A and alpha admit the next goals")
        said = self.goal.applies(changes, self.config.tilt_limit)
        if said:
            self.log.info(said)

    # ------------------------------------------------------------ measurements
    def position(self, joint: str) -> float:
        return self.positions[self._index[joint]]

    def running(self) -> bool:
        return self.goal.running()

    def on_joint_states(self, now: int, stamp: int, positions: Sequence[float],
                        velocities: Sequence[float], t: float | None = None,
                        azimuth: tuple[float, float] | None = None) -> Output:
        """A joint_states sample (every joint, the description's order): run the move, answer.

        ``stamp`` (ns) is the sample's; the commands carry it, so that the drive can tell
        which sample they answer. ``t`` is the sample's time for the law, s (default: since the
        move's first sample, from the stamps' integer ns, :meth:`LinkGoal.law_time`; a simulated
        plant gives its own clock). ``azimuth``: the sample's
        (position, velocity) of the azimuth, if it carries one.

        With ``config.answer_every_sample`` every sample gets all three commands; in real time
        only what it needs (:meth:`~gravsnake_control.core.schedule.CommandSchedule.answer`).
        """
        # The 500 Hz path: plain floats and lists, the parts called only when they have work,
        # and a Commands built only for a sample that sends one (docs/controller.md, CPU).
        gap = self.js.take(now, stamp, positions, velocities)
        stats = self.stats
        if gap > stats.joint_states_gap_ns:
            stats.joint_states_gap_ns = gap
        axis, goal, config = self.axis, self.goal, self.config
        if azimuth is not None:
            axis.angle, axis.velocity = azimuth
        out = Output()
        if goal.running():
            # how late the sample reaches the law (0 in lock-step: the plant waits for the answer)
            goal.move.sample_age = max(now - stamp, 0) * 1e-9
            self._run_move(stamp, t, out)
        if axis.turn is not None:           # AzimuthAxis.on_sample acts only on a turn
            axis.on_sample(stamp * 1e-9, config, out.events)
        parts = self._parts(stamp)
        send = self.schedule.answer(parts, stamp, now, config.answer_every_sample, axis.turn is not None)
        if send is not None:
            out.commands = Commands(stamp, *parts, send)
        return out

    def _run_move(self, stamp: int, t: float | None, out: Output) -> None:
        """A sample for the running move: the slip check, the law (:meth:`LinkGoal.step`); then
        its end or its feedback."""
        goal, move = self.goal, self.goal.move
        i = self._index[move.spec.joint]
        # Python floats: the law's scalar arithmetic on numpy scalars costs a third more
        x, v = float(self.positions[i]), float(self.velocities[i])
        fault = goal.slip(self.positions, self.config.slip_tolerance)
        if not fault and (tilt := goal.step(stamp, t, x, v)) is not None:
            self.tilt = tilt
            fault = goal.stalled(stamp, x, tilt[0], self.desc.encoder.resolution, self.config.stall_counts)
        if fault:
            self.log.error(fault)
            self.safe_state(fault, out)
            move.abort(goal.law_time(stamp), OutcomeCode.BRAKE_FAULT, fault)
        if move.phase == MovePhase.DONE:
            self._end_move(out)
        else:
            goal.feedback(stamp * 1e-9, x, v, out.events)

    def on_brake_state(self, now: int, states: dict[str, bool]) -> Output:
        """What /brakes/state reports; answers the brake requests it confirms."""
        self.brakes.state.update(states)
        out = Output()
        self._answer_brake_requests(now, out)
        self.check_arming(now, out)
        self.check_turn(out)
        return out

    def tick(self, now: int, wall: float) -> Output:
        """The timer (``command_rate``): the watchdogs, and a repeat of the commands when due.

        The drive and the fail-safe brakes treat silence as loss of command, so the commands
        are repeated whenever a period of the node's clock passed without one. Silence counts
        on the node's clock: under use_sim_time a lock-stepped simulator that is merely slow
        stops its clock too, and a repeat would make the run depend on the machine's load.
        """
        out = Output()
        late = self.stats.tick(wall, 2.5 / self.config.command_rate)
        self._answer_brake_requests(now, out)
        self.goal.admission_feedback(wall, self.positions, self.velocities, out.events)
        self.check_stale(now, out, late)
        self.check_lease(now, wall, out)
        self.check_arming(now, out)
        self.axis.emit(out.events)
        if self.schedule.repeat_due(now):
            # Stamped with the clock (simulated time under use_sim_time: a running simulator takes
            # it as fresh); the tilt as the drive has followed it since the last sample
            stamp = max(self.js.stamp, now)
            out.commands = self.commands(stamp, self.desc.servo.follow(self.tilt, (stamp - self.js.stamp) * 1e-9))
            self.schedule.whole(out.commands, now)
        self.schedule.say_now = False
        return out

    # --------------------------------------------------------------- interlocks
    def fresh(self, now: int) -> bool:
        """True if the newest joint_states sample arrived within ``joint_state_timeout``."""
        return self.js.fresh(now, self.config.joint_state_timeout)

    def check_stale(self, now: int, out: Output, late: bool = False) -> None:
        """Guards against acting on old data: joint_states silent for ``joint_state_timeout``.

        During a move: safe state, the goal aborted (STALE_JOINT_STATES). Idle with a brake
        released: safe state (nothing watches the released link). During a turn: the azimuth
        stopped (STALE_JOINT_STATES). A ``late`` tick defers to the next
        (:meth:`~gravsnake_control.core.joint_states.LatestSample.stale`).
        """
        move, timeout = self.move, self.config.joint_state_timeout
        age = self.js.stale(now, timeout, late)
        if age is None:
            return
        if self.running():
            self.log.error(f"joint_states stale ({age}) during the move of {move.spec.joint}: "
                           "tilt 0, brakes engaged, goal aborted")
            self.schedule.say_now = True      # say it now, not at the next repeat
            self._abort_move(f"joint_states stale ({age})", OutcomeCode.STALE_JOINT_STATES, (
                f"joint_states stopped ({age}, joint_state_timeout {timeout:g} s) with "
                f"{move.spec.joint} at {move.angle / DEG:.3f} deg: tilt 0, brakes engaged"),
                self.goal.law_time(self.js.stamp if move.started else now), out)
        elif not self.brakes.all_engaged():
            self.log.error("joint_states stale with a brake released: engaging all brakes")
            self.safe_state(f"joint_states stale ({age}) with a brake released", out)
            self.schedule.say_now = True
        if self.axis.running():
            msg = (f"joint_states stopped ({age}, joint_state_timeout {timeout:g} s) during the turn "
                   f"of the azimuth: stopped at {self.azimuth / DEG:.3f} deg (last measured)")
            self.log.error(msg)
            self.axis.halt(OutcomeCode.STALE_JOINT_STATES, msg)
            self.schedule.say_now = True
            self.axis.emit(out.events)

    def on_hardware_fault(self, now: int, reason: str) -> Output:
        """The hardware reports a fault (``hardware/fault``): the safe state, and a running move
        or turn aborted with ``reason`` (HARDWARE_FAULT)."""
        out = Output()
        self.log.error(f"hardware fault: {reason}: tilt 0, brakes engaged")
        self.schedule.say_now = True
        if self.running():
            move = self.move
            self._abort_move(f"hardware fault: {reason}", OutcomeCode.HARDWARE_FAULT,
                             f"hardware fault: {reason}", self.goal.law_time(self.js.stamp if move.started else now),
                             out)
        else:
            self.safe_state(f"hardware fault: {reason}", out)
        if self.axis.running():
            self.axis.halt(OutcomeCode.HARDWARE_FAULT, f"hardware fault: {reason}")
            self.axis.emit(out.events)
        return out

    def check_lease(self, now: int, wall: float, out: Output) -> None:
        """Guards against a brake left released: with no move running, a released brake is
        engaged again after ``release_timeout`` on the node clock and the wall clock both."""
        timeout = self.config.release_timeout
        if self.running() or self.brakes.all_engaged() or not self.brakes.lease.expired(now, wall, timeout):
            return
        self.log.warning(f"released brake not used for {timeout:g} s: engaging all brakes")
        self.safe_state(f"released brake not used for {timeout:g} s", out)
        self.schedule.say_now = True

    def check_arming(self, now: int, out: Output) -> None:
        """Guards a goal that releases its own brake: the move starts once /brakes/state
        confirms the release; unconfirmed after ``brake_timeout``, it ends (BRAKE_FAULT) in the
        safe state (:meth:`LinkGoal.arming_fault`)."""
        msg = self.goal.arming_fault(now, self.config.brake_timeout)
        if msg:
            self.log.error(msg)
            self._abort_move(msg, OutcomeCode.BRAKE_FAULT, msg, self.goal.law_time(now), out)

    def limit_tilt(self, tilt: tuple[float, float, float]) -> tuple[float, float, float]:
        """Guards the servo: the setpoint within ``tilt_limit`` (:func:`limit_tilt`)."""
        return limit_tilt(tilt, self.config.tilt_limit)

    def check_release(self, now: int, wanted: dict[str, bool]) -> tuple[OutcomeCode, str] | None:
        """Guards a brake change: at most one passive joint released; a new release only with
        no second writer, fresh joint_states, no move admitted or running and the azimuth not
        turning (BUSY), and the tilt setpoint at 0.
        Returns (code, reason) of a refusal, or None."""
        released = [j for j, e in wanted.items() if not e]
        if len(released) > 1:
            return OutcomeCode.NOT_SAFE, (
                f"at most one passive joint may be released at a time; asked for {released}")
        if any(self.brakes.cmd[j] for j in released):
            if self.writers.problem:
                return OutcomeCode.NOT_SAFE, f"{self.writers.problem}: no release"
            if self.axis.turning():
                return OutcomeCode.BUSY, "the azimuth is turning: every brake stays engaged"
            if not self.fresh(now):
                return OutcomeCode.STALE_JOINT_STATES, "joint_states are not fresh: no release"
            if busy := self.goal.blocks_release():
                return OutcomeCode.BUSY, busy
            if abs(self.tilt[0]) > 1e-9:
                return OutcomeCode.NOT_SAFE, f"tilt setpoint is {self.tilt[0] / DEG:.3f} deg, not 0: no release"
        return None

    def check_goal(self, goal: MoveGoal, now: int) -> AdmissionRequest:
        """Guards a MoveLink goal's start: a known passive joint, finite values, the target in
        the joint's limits, a valid reference and law, the azimuth not turning (BUSY), fresh
        joint_states, and its joint the one released joint (as /brakes/state confirms), or
        with ``release`` every brake engaged and a release allowed (:meth:`check_release`).
        Returns the admission's arguments (the certificate is checked by
        :func:`gravsnake_control.laws.move.admit` with them), or raises GoalRejected."""
        _check_goal_values(self.desc, goal)
        if self.axis.turning():
            raise GoalRejected(OutcomeCode.BUSY, "the azimuth is turning: no move until it has stopped")
        if not self.fresh(now):
            raise GoalRejected(OutcomeCode.STALE_JOINT_STATES, "joint_states are not arriving: cannot move")
        if goal.release and not self.brakes.released() and self.goal.arming is None:
            # every brake engaged: this goal releases its joint itself, once admitted
            refused = self.check_release(now, {**self.brakes.cmd, goal.joint: False})
            if refused is not None:
                raise GoalRejected(*refused)
        else:
            self.brakes.check_released(goal.joint)
        return _admission_request(self.desc, self.config, self.model, goal,
                                  [self.position(j) for j in self.passive], self.position(goal.joint))

    def check_azimuth(self, goal: AzimuthGoal, now: int) -> float:
        """Guards a turn of the azimuth: the goal's own values and no turn already running
        (:meth:`AzimuthAxis.check_goal`); no MoveLink goal accepted, admitted or moving (BUSY);
        no second writer; fresh joint_states; every brake engaged and the tilt at 0
        (:meth:`AzimuthAxis.check_arm`). Returns the ramp's speed (rad/s), or raises GoalRejected."""
        speed = self.axis.check_goal(goal)
        if busy := self.goal.blocks_turn():
            raise GoalRejected(OutcomeCode.BUSY, busy)
        if self.writers.problem:
            raise GoalRejected(OutcomeCode.NOT_SAFE, f"{self.writers.problem}: no turn")
        if not self.fresh(now):
            raise GoalRejected(OutcomeCode.STALE_JOINT_STATES, "joint_states are not arriving: cannot turn")
        self.axis.check_arm(self.brakes, self.tilt[0], self.positions[0])
        return speed

    def check_turn(self, out: Output) -> None:
        """Guards a running turn: every brake stays engaged as /brakes/state reports. One that
        reports anything else ends the turn (BRAKE_FAULT) in the safe state, the azimuth stopped."""
        msg = self.axis.brake_fault(self.brakes)
        if msg:
            self.log.error(msg)
            self.axis.halt(OutcomeCode.BRAKE_FAULT, msg)
            self.safe_state(msg, out)
            self.schedule.say_now = True

    def check_writers(self, writers: dict[str, list[str]], own_name: str) -> Output:
        """Guards the actuator topics against a second writer: ``writers`` has, per topic, the
        distinct names of the nodes that publish it (the node's graph watch, at 2 Hz;
        :class:`~gravsnake_control.core.writers.WritersWatch`). A node other than ``own_name``
        aborts a running move (NOT_SAFE) into the safe state, engages a brake left released,
        stops a turn, and refuses releases and turns while it lasts (:meth:`check_release`,
        :meth:`check_azimuth`)."""
        out = Output()
        problem = self.writers.update(writers, own_name)
        move = self.move
        if problem and self.running():
            msg = (f"{problem}: the move of {move.spec.joint} aborted at {move.angle / DEG:.3f} deg, "
                   "tilt 0, brakes engaged")
            self.log.error(msg)
            self.schedule.say_now = True
            self._abort_move(problem, OutcomeCode.NOT_SAFE, msg, move.last, out)
        elif problem and not self.brakes.all_engaged():
            self.safe_state(f"{problem} with a brake released", out)
            self.schedule.say_now = True
        elif problem and self.axis.turn is not None:
            self.safe_state(f"{problem} during the turn of the azimuth", out)
            self.schedule.say_now = True
        return out

    def writers_status(self) -> tuple[str, dict]:
        """The graph watch's status for /diagnostics: (problem or "", values from :attr:`stats`)."""
        return self.writers.problem, self.stats.values()

    # --------------------------------------------------------------- MoveLink
    def accept_goal(self) -> bool:
        """One MoveLink goal at a time: True (and reserved) if none is running."""
        return self.goal.accept()

    def admission_request(self, goal: MoveGoal, now: int) -> AdmissionRequest:
        """Check a goal (:meth:`check_goal`) and mark its admission as running (brake changes
        are BUSY until :meth:`start_move` or :meth:`admission_ended`)."""
        request = self.check_goal(goal, now)
        self.goal.admission_started(goal.joint)
        return request

    def admission_ended(self) -> None:
        self.goal.admitting = None

    def prepare(self, goal: MoveGoal, positions: Sequence[float]) -> AdmissionRequest:
        """:func:`prepared_admission` of ``goal`` at ``positions`` with this controller's settings."""
        return prepared_admission(self.desc, self.config, self.model, goal, positions)

    def reuses(self, prepared: AdmissionRequest, request: AdmissionRequest, positions: Sequence[float]) -> bool:
        """:func:`reuses_admission` with the arm as this controller measures it now."""
        return reuses_admission(self.desc, prepared, request, positions, [self.position(j) for j in self.passive])

    def start_move(self, goal: MoveGoal, move: mv.LinkMove, now: int) -> None:
        """Run an admitted move, after checking the goal once more (brakes or joint_states may
        have changed while it was admitted); raises GoalRejected. A goal with ``release``
        releases its joint's brake now (:meth:`LinkGoal.start`)."""
        self.goal.admitting = None
        self.check_goal(goal, now)
        self.goal.start(move, now, self.config.brake_timeout, self.positions)

    def goal_ended(self) -> Output:
        """The MoveLink goal is over (answered, or its coroutine failed): a move still running
        is aborted into the safe state, and the next goal may come."""
        out = Output()
        if self.running():
            self.move.abort(self.move.last, OutcomeCode.INTERNAL_ERROR, "the move's goal ended")
            self.safe_state("the move's goal ended", out)
        self.goal.ended()
        return out

    def cancel(self, now: int = 0) -> Output:
        """Cancel the running move: brake first (it stops the link), then the tilt returns to 0
        within the servo's limits. A move still waiting for its release ends at once."""
        out = Output()
        if self.goal.cancel(now):
            self._end_move(out)
        return out

    def _abort_move(self, reason: str, code: OutcomeCode, message: str, t: float, out: Output) -> None:
        """A fault during the move: the safe state (``reason``), the move aborted at ``t`` (s)."""
        self.safe_state(reason, out)
        self.move.abort(t, code, message)
        self._end_move(out)

    def _end_move(self, out: Output) -> None:
        """The move reached DONE: after a success its brake is already locked (at arrival); a
        failure ends in the safe state."""
        result = self.move.result
        if result is None or not result.success:
            self.safe_state(result.message if result else "move ended", out)
        out.events.append(self.goal.finished())

    # --------------------------------------------------------------- SetBrakes
    def request_brakes(self, now: int, wall: float, names: Sequence[str], engaged: Sequence[bool],
                       engage_all: bool = False, timeout: float = 0.0) -> BrakesAnswered | int:
        """A brake change. Refused at once (a :class:`BrakesAnswered`), or accepted: then a ticket,
        answered by a later :class:`BrakesAnswered` event when /brakes/state confirms or after
        ``timeout`` (0 = ``brake_timeout``) in the safe state."""
        if engage_all and self.running():
            # brakes now; the tilt ramps to 0 with the move's stop (no step to 0)
            self.goal.stop_for_brake("set_brakes engaged every brake during the move")
            self.brakes.engage_all()
        elif engage_all:
            self.safe_state("set_brakes engage_all", None)
        else:
            refused = self.brakes.request_problem(names, engaged, timeout)
            if refused is None:
                wanted = self.brakes.wanted(names, engaged)
                refused = self.check_release(now, wanted)
            if refused is not None:
                self.log.error(f"set_brakes: {refused[1]}")
                return BrakesAnswered(-1, False, *refused)
            move = self.move
            if self.running() and wanted.get(move.spec.joint):
                self.goal.stop_for_brake(f"set_brakes engaged {move.spec.joint}'s brake during the move")
            self.brakes.command(wanted, now, wall)
        asked = dict.fromkeys(self.brakes.passive, True) if engage_all else dict(zip(names, map(bool, engaged)))
        return self.brakes.tickets.issue(now, timeout or self.config.brake_timeout, asked)

    def _answer_brake_requests(self, now: int, out: Output) -> None:
        """The tickets /brakes/state confirms now, and those it did not confirm in time: these in
        the safe state (every brake commanded engaged)."""
        for ticket, code, message in self.brakes.answers(now, self.stats.last_safe_reason):
            if code == OutcomeCode.BRAKE_FAULT:
                self.safe_state("brakes not confirmed", out)
            if code != OutcomeCode.SUCCESSFUL:
                self.log.error(f"set_brakes: {message}")
            out.events.append(BrakesAnswered(ticket, code == OutcomeCode.SUCCESSFUL, code, message))

    # --------------------------------------------------------------- RotateAzimuth
    def accept_azimuth(self) -> bool:
        """One RotateAzimuth goal at a time: True (and reserved) if none is running."""
        return self.axis.accept()

    def start_azimuth(self, goal: AzimuthGoal, now: int) -> None:
        """Start a turn (after :meth:`check_azimuth`, which raises GoalRejected): the setpoint
        ramps from where it holds to the target at the goal's speed and ``max_accel``, from the
        next joint_states sample on; :class:`AzimuthFeedback` at 10 Hz, then one
        :class:`AzimuthFinished`."""
        self.axis.start(goal, self.check_azimuth(goal, now))

    def cancel_azimuth(self) -> Output:
        """Cancel the turn: the azimuth stops where it is (decelerating at ``max_accel``) and holds;
        the goal ends (CANCELED) once the setpoint is at rest."""
        return Output(events=self.axis.cancel())

    def azimuth_goal_ended(self) -> Output:
        """The RotateAzimuth goal is over (answered, or its coroutine failed): a turn still
        running stops where it is, and the next goal may come."""
        self.axis.goal_ended()
        return Output()

    # --------------------------------------------------------------- the safe state
    def safe_state(self, reason: str, out: Output | None) -> None:
        """Tilt 0 and every brake engaged, the azimuth stopped where it is; ``reason`` goes out
        as a :class:`SafeState` event."""
        if self.tilt[0] != 0.0 or not self.brakes.all_engaged():   # a change into it: counted
            self.stats.safe_states += 1
            self.stats.last_safe_reason = reason
        self.tilt = (0.0, 0.0, 0.0)
        self.brakes.engage_all()
        self.axis.halt(OutcomeCode.NOT_SAFE, reason)
        if out is not None:
            self.axis.emit(out.events)
            out.events.append(SafeState(reason))

    def shutdown(self, now: int) -> Commands:
        """On the way out: the safe state, and the commands that say it."""
        if self.running():
            self.move.abort(self.move.last, OutcomeCode.CANCELED, "controller shut down")
            self._end_move(Output())
        self.safe_state("shutdown", None)
        return self.commands(max(self.js.stamp, now))

    def commands(self, stamp: int, tilt: tuple[float, float, float] | None = None) -> Commands:
        """The commands as they stand (the tilt ``tilt`` if given), stamped ``stamp`` (ns)."""
        return Commands(stamp, *self._parts(stamp, tilt))

    def _parts(self, stamp: int, tilt: tuple[float, float, float] | None = None) -> tuple:
        """The tilt (default the setpoint) within its limit, the brakes, the azimuth at ``stamp`` (ns)."""
        tilt, cmd = self.limit_tilt(self.tilt if tilt is None else tilt), self.brakes.cmd
        return tilt, [cmd[j] for j in self.passive], self.axis.setpoint(stamp * 1e-9)
