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

Time: ``now`` is the node's clock in ns (simulated time under ``use_sim_time``), ``wall`` the
monotonic wall clock in s. Joint-state ages and brake timeouts count on the node's clock; the
release lease counts on both (under a lock-stepped simulator simulated time can run far ahead
of a process that waits on the wall clock, and on the robot the two agree).

Interlocks (each a method below): one passive brake released at most, and only with the tilt
setpoint at 0 and fresh joint_states (:meth:`Controller.check_release`); no brake change while a
move is admitted or running (BUSY, same method); goal validation and the certificate
(:meth:`Controller.check_goal`, :func:`gravsnake_control.laws.move.admit`); stale joint_states
(:meth:`Controller.check_stale`); the release lease (:meth:`Controller.check_lease`); a slipping
brake (:meth:`Controller.check_slip`); the tilt limit and non-finite setpoints
(:meth:`Controller.limit_tilt`); a goal's own release (:meth:`Controller.check_arming`); another
node writing the actuator topics (:meth:`Controller.check_writers`); a turn of the azimuth only
with every brake engaged, the tilt at 0 and nothing else running (:meth:`Controller.check_azimuth`),
and while it turns no release and no move (BUSY, :meth:`Controller.check_release`,
:meth:`Controller.check_goal`), a brake reported released ends it (:meth:`Controller.check_turn`).
Every fault ends in :meth:`Controller.safe_state`: tilt 0, every brake engaged, and the azimuth
stopped where it is (:meth:`Controller.halt_azimuth`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, fields, replace
from typing import Callable, Sequence

from gravsnake_control.core import azimuth as az
from gravsnake_control.laws import move as mv
from gravsnake_control.laws import LAWS
from gravsnake_control.robot.calibration import CalibrationError, model_for
from gravsnake_control.robot.description import RobotDescription
from gravsnake_control.errors import GoalRejected, OutcomeCode
from gravsnake_control.laws.law import Gains
from gravsnake_control.laws.move import MovePhase
from gravsnake_control.robot.model import centrifugal_coefficients, reduced_parameters
from gravsnake_control.units import DEG

REFERENCE_STEP, REFERENCE_SIGMOID = 0, 1      # MoveLink.Goal.REFERENCE_*
ADMISSION_FEEDBACK_PERIOD = 0.1               # s of wall time
GOAL_ANSWER_LINGER = 1.0   # s (node clock) after a goal that every sample still gets the tilt: an
                           # identification records each sample with its setpoint until it has the result


@dataclass
class ControllerConfig:
    """The controller's settings (the node's ROS parameters, same names and units)."""

    k: float = 12.0
    k1: float = 1.2
    k2: float = 0.2
    tf1: float = 0.0
    tilt_limit: float = 1.5 * DEG
    position_tolerance: float = 1.0 * DEG
    velocity_tolerance: float = 0.5 * DEG
    settle_time: float = 0.3
    rest_time: float = 2.0
    move_timeout: float = 120.0
    joint_state_timeout: float = 0.05
    brake_timeout: float = 1.0
    release_timeout: float = 30.0
    tilt_return_rate: float = 0.05
    escape_angle: float = 5.0 * DEG
    slip_tolerance: float = 1.0 * DEG
    law: str = "paper"
    command_rate: float = 50.0
    calibration: str = ""      # a calibration file: its A and alpha admit the goals ("" = the model's)
    azimuth_tolerance: float = 0.2 * DEG
    # Answer every joint_states sample with all three commands (a lock-stepped simulator waits
    # for each answer: the node sets it under use_sim_time). False: see Controller.on_joint_states.
    answer_every_sample: bool = True


# The numeric settings as ROS parameters: name, description, range (defaults: ControllerConfig).
SETTINGS = (
    ("k", "Scale factor of law (11)/(22): |sin tilt| <= 1/k, so k bounds the tilt. Must be at "
     "least 1", 1.0, 1e4),
    ("k1", "Stiffness gain (the virtual spring is k1/k). Must be > 0", 1e-6, 100.0),
    ("k2", "Damping gain, s (the virtual damper is k2/k). Must be > 0", 1e-6, 100.0),
    ("tf1", "Duration of the sigmoidal reference (21), s; 0 = step reference (law (11))", 0.0, 600.0),
    ("tilt_limit", "Largest tilt setpoint, rad (default 1.5 deg); at most the servo's reach (the "
     "range's top, from the description)", 1e-6, math.pi / 2),
    ("position_tolerance", "A move has arrived within this, rad (the paper's law leaves about "
     "0.5 deg to friction)", 1e-5, 0.5),
    ("velocity_tolerance", "... and below this speed, rad/s", 1e-5, 1.0),
    ("settle_time", "... for this long, s", 0.0, 10.0),
    ("rest_time", "At rest outside the tolerance this long: the move ends there (reported as "
     "GOAL_TOLERANCE_VIOLATED), s", 0.1, 60.0),
    ("move_timeout", "Longest move, s (0 = none)", 0.0, 3600.0),
    ("joint_state_timeout", "joint_states older than this during a move -> tilt 0, brakes on, "
     "goal aborted, s", 0.001, 5.0),
    ("brake_timeout", "Wait this long for /brakes/state to confirm, s", 0.01, 30.0),
    ("release_timeout", "A released brake with no move running is engaged again after this long "
     "(on the node clock and the wall clock both), s", 0.1, 3600.0),
    ("tilt_return_rate", "Rate at which the tilt returns to 0 after a move or a cancel, rad/s",
     1e-3, 3.0),
    ("escape_angle", "Starts closer than this to a gravity-free direction (sin th ~ 0, e.g. "
     "folded) begin with an escape phase, rad", 0.0, 0.5),
    ("slip_tolerance", "A locked joint that moves more than this during a move has a slipping "
     "brake: the move ends in the safe state, rad", 0.1 * DEG, 0.5),
    ("azimuth_tolerance", "A turn of the azimuth has arrived within this (and below "
     "velocity_tolerance), rad", 1e-4, 0.1),
)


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
    speed: float
    t0: float | None = None
    stopping: tuple[OutcomeCode, str] | None = None
    result: AzimuthResult | None = None
    feedback_due: float = 0.0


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


@dataclass
class BrakesAnswered:
    """A brake request confirmed by /brakes/state, or not within its timeout."""

    ticket: int
    ok: bool
    code: OutcomeCode
    message: str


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


class Since:
    """A moment on the node's clock and on the wall clock; whether a span has passed on both."""

    __slots__ = ("node_ns", "wall")

    def __init__(self, node_ns: int, wall: float):
        self.node_ns, self.wall = node_ns, wall

    def passed(self, now: int, wall: float, seconds: float) -> bool:
        return now - self.node_ns > seconds * 1e9 and wall - self.wall > seconds


def _brake_word(state) -> str:
    return {True: "is engaged", False: "is released", None: "reports nothing"}[state]


class Controller:
    """The controller of one arm: stepped with measurements, it returns commands and events.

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
        self.positions = [math.nan] * desc.n
        self.velocities = [0.0] * desc.n
        self.brake_cmd = {j: True for j in self.passive}
        self.brake_state: dict[str, bool] = {}
        self.tilt = (0.0, 0.0, 0.0)      # the setpoint before limit_tilt
        self.move: mv.LinkMove | None = None
        self.admitting: str | None = None   # joint of the goal whose admission runs
        self.busy = False                # a MoveLink goal is accepted (one at a time)
        self._js_stamp = -1              # ns, of the newest sample
        self._js_received: int | None = None  # node clock ns at its reception
        self._released_since: Since | None = None
        self._locked_at: dict[str, float] = {}
        self._feedback_due = 0.0
        self._admission_said = -math.inf
        self._brake_waiters: list[tuple[int, int, float]] = []   # (ticket, deadline ns, timeout s)
        self._tickets = 0
        self._last_cmd_ns: int | None = None
        self._say_now = False
        self._sent: list | None = None       # the tilt, brakes and azimuth last sent
        self._all_sent_ns: int | None = None  # when all three last went out
        self._goal_seen_ns: int | None = None  # the last sample with a MoveLink goal accepted
        self._repeat_ns = int(0.95e9 / self.config.command_rate)   # tick jitter
        self._last_tick_wall: float | None = None
        self._arming: int | None = None      # deadline (ns) of the release a starting move waits for
        self._stale_seen = False
        self._timing = [math.nan] * 3        # the running move's first tilt, lock (law time, s), bound
        self.stats = Stats()
        # the azimuth: measured (nan until a sample carries it), its setpoint profile (starting
        # at _az_t0, s of stamp time), the time of the setpoint last sent, the turn running
        self.azimuth, self.azimuth_velocity = math.nan, 0.0
        self._az_profile: az.Profile | None = None
        self._az_t0: float | None = None
        self._az_t = 0.0
        self.turn: Turn | None = None
        self.turn_busy = False           # a RotateAzimuth goal is accepted (one at a time)

    # ---------------------------------------------------------------- settings
    def parameter_range(self, name: str) -> tuple[float, float]:
        """The range a setting's descriptor states: exactly what :meth:`check_parameter` accepts."""
        lo, hi = next((lo, hi) for n, _, lo, hi in SETTINGS if n == name)
        return (lo, self.servo_reach) if name == "tilt_limit" else (lo, hi)

    def check_parameter(self, name: str, value) -> str | None:
        """Why a new value of a setting is refused (None: accepted)."""
        if isinstance(value, float) and not math.isfinite(value):
            return f"Parameter '{name}' with the value {value} must be finite"
        if name == "k" and value < 1.0:
            return f"Parameter 'k' with the value {value} must be at least 1 (|sin tilt| <= 1/k)"
        if name == "law" and value not in LAWS:
            return f"Parameter 'law' with the value '{value}' must be one of {sorted(LAWS)}"
        if name == "calibration":
            try:
                model_for(self.desc, value)
            except CalibrationError as e:
                return f"Parameter 'calibration': {e}"
        if name in ("k1", "k2") and not 1e-6 <= value <= 100.0:
            return f"Parameter '{name}' with the value {value} must be in [1e-06, 100] (greater than 0)"
        if name == "tilt_limit" and not 1e-6 <= value <= self.servo_reach:
            return (f"Parameter 'tilt_limit' with the value {value} rad ({value / DEG:.2f} deg) must "
                    f"be in (0, {self.servo_reach:.4f}] rad: the tilt servo cannot reach beyond "
                    f"{self.servo_reach / DEG:.2f} deg")
        if isinstance(value, (int, float)) and any(n == name for n, *_ in SETTINGS):
            lo, hi = self.parameter_range(name)
            if not lo <= value <= hi:
                return f"Parameter '{name}' with the value {value} must be in [{lo:g}, {hi:g}]"
        return None

    def configure(self, **changes) -> None:
        """Take new settings (already checked); say what they apply to."""
        self.config = replace(self.config, **changes)
        if "calibration" in changes:    # admissions from now on; a running move keeps its A
            path = self.config.calibration
            self.model = model_for(self.desc, path) if path else self._own_model
            self.log.info(f"calibration '{path}': its A and alpha admit the next goals" if path else
                          "no calibration: the description's A and alpha admit the next goals")
        said = ", ".join(f"{n} = {v:g}" for n, v in changes.items() if isinstance(v, float))
        move = self.move
        if move is not None and move.phase != MovePhase.DONE and said:
            g = move.spec.gains
            note = ""
            if "tilt_limit" in changes and self.config.tilt_limit < move.spec.tilt_limit:
                note = (f"; the lower tilt_limit {self.config.tilt_limit / DEG:.2f} deg already bounds "
                        "the published setpoint")
            self.log.info(
                f"{said} applies from the next move; the running move of {move.spec.joint} keeps "
                f"k={g.k:g} k1={g.k1:g} k2={g.k2:g} tf1={g.tf1:g} and tilt_limit "
                f"{move.spec.tilt_limit / DEG:.2f} deg{note}")
        elif self.admitting and said:
            self.log.info(f"{said} applies from the next move; the move of {self.admitting} being "
                          "admitted keeps the values it was sent with")
        elif said:
            self.log.info(said)

    # ------------------------------------------------------------ measurements
    def position(self, joint: str) -> float:
        return self.positions[self._index[joint]]

    def running(self) -> bool:
        return self.move is not None and self.move.phase != MovePhase.DONE

    def on_joint_states(self, now: int, stamp: int, positions: Sequence[float],
                        velocities: Sequence[float], t: float | None = None,
                        azimuth: tuple[float, float] | None = None) -> Output:
        """A joint_states sample (every joint, the description's order): run the move, answer.

        ``stamp`` (ns) is the sample's; the commands carry it, so that the drive can tell
        which sample they answer. ``t`` is the sample's time for the law, s (default
        ``stamp * 1e-9``; a simulated plant gives its own clock). ``azimuth``: the sample's
        (position, velocity) of the azimuth, if it carries one.

        With ``config.answer_every_sample`` every sample gets all three commands. Without it
        (real time: three publishes a sample are most of the node's CPU) a sample gets the tilt
        from a MoveLink goal's acceptance to ``GOAL_ANSWER_LINGER`` after its end (admission,
        arming, the move), the azimuth while a turn runs, any command that changed, and all
        three once ``command_rate``'s period has passed since they last went out together;
        else no commands (``Commands.send`` says which).
        """
        self.positions[:] = positions
        self.velocities[:] = velocities
        if azimuth is not None:
            self.azimuth, self.azimuth_velocity = azimuth
        self._js_stamp = stamp
        if self._js_received is not None and now - self._js_received > self.stats.joint_states_gap_ns:
            self.stats.joint_states_gap_ns = now - self._js_received
        self._js_received = self._last_cmd_ns = now
        out = Output()
        move = self.move
        if move is not None and move.phase != MovePhase.DONE:
            i = self._index[move.spec.joint]
            # Python floats: the law's scalar arithmetic on numpy scalars costs a third more
            x, v = float(self.positions[i]), float(self.velocities[i])
            slip = self.check_slip()
            if slip:
                self._abort_for_slip(move, stamp, *slip, out)
            elif self._arming is not None:
                pass                         # its brake is not released yet: no sample for it
            elif math.isfinite(x) and math.isfinite(v):
                t_law = stamp * 1e-9 if t is None else t
                self.tilt = tuple(move.update(t_law, x, v))
                if self.tilt[0] != 0.0 and math.isnan(self._timing[0]):
                    self._timing[0] = t_law          # the move's time starts with its first tilt
                if move.arrived and not self.brake_cmd[move.spec.joint]:
                    # At rest at the target: lock it now, while the tilt still holds it, and
                    # only then let the tilt return to 0 (gravity off).
                    self.brake_cmd[move.spec.joint] = True
                    self._timing[1] = t_law
            if move.phase == MovePhase.DONE:
                self._end_move(move, now, out)
            elif stamp * 1e-9 >= self._feedback_due:
                self._feedback_due = stamp * 1e-9 + 0.1
                out.events.append(MoveFeedback(MovePhase.RELEASE.value, x, v, x) if self._arming is not None
                                  else self._feedback(move))
        if self.turn is not None:
            self._run_turn(stamp * 1e-9, out)
        out.commands = self._answer(self._commands(stamp), now)
        return out

    def _answer(self, c: Commands, now: int) -> Commands | None:
        """The commands of a sample, with what to send of them (see :meth:`on_joint_states`)."""
        last = self._sent
        if self.busy or self.running():
            self._goal_seen_ns = now
        if self.config.answer_every_sample or last is None or now - self._all_sent_ns >= self._repeat_ns:
            return self._sending(c, now)
        goal = self._goal_seen_ns is not None and now - self._goal_seen_ns <= GOAL_ANSWER_LINGER * 1e9
        c.send = (goal or c.tilt != last[0], c.brakes != last[1], self.turn is not None or c.azimuth != last[2])
        if not any(c.send):
            return None
        for i, part in enumerate((c.tilt, c.brakes, c.azimuth)):
            if c.send[i]:
                last[i] = part
        return c

    def _sending(self, c: Commands, now: int) -> Commands:
        """``c`` goes out whole."""
        self._sent, self._all_sent_ns = [c.tilt, c.brakes, c.azimuth], now
        return c

    def on_brake_state(self, now: int, states: dict[str, bool]) -> Output:
        """What /brakes/state reports; answers the brake requests it confirms."""
        self.brake_state.update(states)
        out = Output()
        self._answer_brake_waiters(now, out)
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
        late = self._last_tick_wall is not None and wall - self._last_tick_wall > 2.5 / self.config.command_rate
        if self._last_tick_wall is not None:
            self.stats.tick_gap = max(self.stats.tick_gap, wall - self._last_tick_wall)
        self._last_tick_wall = wall
        self._answer_brake_waiters(now, out)
        if self.admitting is not None and wall - self._admission_said >= ADMISSION_FEEDBACK_PERIOD:
            self._admission_said = wall
            x, v = self.position(self.admitting), self.velocities[self._index[self.admitting]]
            out.events.append(MoveFeedback(MovePhase.ADMISSION.value, x, v, x))
        self.check_stale(now, out, late)
        self.check_lease(now, wall, out)
        self.check_arming(now, out)
        self._emit_turn(out)
        if self._say_now or self._last_cmd_ns is None or now - self._last_cmd_ns >= self._repeat_ns:
            # Stamped with the clock (simulated time under use_sim_time), so a simulator that
            # still runs takes the command as fresh.
            out.commands = self._sending(self._commands(max(self._js_stamp, now)), now)
            self._last_cmd_ns = now
        self._say_now = False
        return out

    # --------------------------------------------------------------- interlocks
    def fresh(self, now: int) -> bool:
        """True if the newest joint_states sample arrived within ``joint_state_timeout``."""
        return self._js_received is not None and \
            now - self._js_received <= self.config.joint_state_timeout * 1e9

    def check_stale(self, now: int, out: Output, late: bool = False) -> None:
        """Guards against acting on old data: joint_states silent for ``joint_state_timeout``.

        During a move: safe state, the goal aborted (STALE_JOINT_STATES). Idle with a brake
        released: safe state (nothing watches the released link). A tick that comes ``late``
        (the controller itself was not scheduled) may run before the samples that queued up
        meanwhile are taken: it only notes the silence, and the next tick judges it.
        """
        if self.fresh(now):
            self._stale_seen = False
            return
        if late and not self._stale_seen:
            self._stale_seen = True
            return
        self._stale_seen = False
        move = self.move
        age = "never received" if self._js_received is None else \
            f"last {(now - self._js_received) * 1e-9:.3f} s ago"
        if move is not None and move.phase != MovePhase.DONE:
            self.log.error(f"joint_states stale ({age}) during the move of {move.spec.joint}: "
                           "tilt 0, brakes engaged, goal aborted")
            self.safe_state(f"joint_states stale ({age})", out)
            self._say_now = True              # say it now, not at the next repeat
            t_abort = (self._js_stamp if move.started else now) * 1e-9
            move.abort(t_abort, OutcomeCode.STALE_JOINT_STATES,
                       f"joint_states stopped ({age}, joint_state_timeout "
                       f"{self.config.joint_state_timeout:g} s) with {move.spec.joint} at "
                       f"{move.angle / DEG:.3f} deg: tilt 0, brakes engaged")
            self._end_move(move, now, out)
        elif any(not e for e in self.brake_cmd.values()):
            self.log.error("joint_states stale with a brake released: engaging all brakes")
            self.safe_state(f"joint_states stale ({age}) with a brake released", out)
            self._say_now = True
        if self.turn is not None and self.turn.result is None:
            msg = (f"joint_states stopped ({age}, joint_state_timeout {self.config.joint_state_timeout:g} s) "
                   f"during the turn of the azimuth: stopped at {self.azimuth / DEG:.3f} deg (last measured)")
            self.log.error(msg)
            self.halt_azimuth(OutcomeCode.STALE_JOINT_STATES, msg)
            self._say_now = True
            self._emit_turn(out)

    def check_lease(self, now: int, wall: float, out: Output) -> None:
        """Guards against a brake left released: with no move running, a released brake is
        engaged again after ``release_timeout`` on the node clock and the wall clock both."""
        if self._released_since is None or self.running() or all(self.brake_cmd.values()):
            return
        if self._released_since.passed(now, wall, self.config.release_timeout):
            self.log.warning(f"released brake not used for {self.config.release_timeout:g} s: "
                             "engaging all brakes")
            self.safe_state(f"released brake not used for {self.config.release_timeout:g} s", out)
            self._say_now = True

    def check_arming(self, now: int, out: Output) -> None:
        """Guards a goal that releases its own brake: the move starts once /brakes/state
        confirms the release; unconfirmed after ``brake_timeout``, it ends (BRAKE_FAULT) in the
        safe state."""
        move = self.move
        if self._arming is None or move is None:
            return
        joint = move.spec.joint
        if self.brake_state.get(joint) is False:
            self._arming = None
        elif now > self._arming:
            self._arming = None
            msg = (f"/brakes/state did not confirm the release of {joint} within "
                   f"{self.config.brake_timeout:g} s ({joint} {_brake_word(self.brake_state.get(joint))})")
            self.log.error(msg)
            self.safe_state(msg, out)
            move.abort(now * 1e-9, OutcomeCode.BRAKE_FAULT, msg)
            self._end_move(move, now, out)

    def check_slip(self) -> tuple[str, float] | None:
        """Guards the locked joints during a move: (joint, drift) of the one that moved most
        beyond ``slip_tolerance`` since the move started (its brake slips), or None."""
        worst = None
        tol = self.config.slip_tolerance
        for j, ref in self._locked_at.items():
            d = self.positions[self._index[j]] - ref
            if abs(d) > tol and (worst is None or abs(d) > abs(worst[1])):
                worst = (j, d)
        return worst

    def limit_tilt(self, tilt: tuple[float, float, float]) -> tuple[float, float, float]:
        """Guards the servo: a non-finite setpoint becomes 0; one at or beyond ``tilt_limit``
        is held at the limit with no feed-forward."""
        pos, vel, acc = tilt
        if not (math.isfinite(pos) and math.isfinite(vel) and math.isfinite(acc)):
            return 0.0, 0.0, 0.0
        limit = self.config.tilt_limit
        if abs(pos) >= limit:
            return math.copysign(limit, pos), 0.0, 0.0
        return pos, vel, acc

    def check_release(self, now: int, wanted: dict[str, bool]) -> tuple[OutcomeCode, str] | None:
        """Guards a brake change: at most one passive joint released; a new release only with
        fresh joint_states, no move admitted or running and the azimuth not turning (BUSY), and
        the tilt setpoint at 0.
        Returns (code, reason) of a refusal, or None."""
        released = [j for j, e in wanted.items() if not e]
        if len(released) > 1:
            return OutcomeCode.NOT_SAFE, (
                f"at most one passive joint may be released at a time; asked for {released}")
        if any(self.brake_cmd[j] for j in released):
            if self.writers_problem:
                return OutcomeCode.NOT_SAFE, f"{self.writers_problem}: no release"
            if self.turn is not None or self._az_moving():
                return OutcomeCode.BUSY, "the azimuth is turning: every brake stays engaged"
            if not self.fresh(now):
                return OutcomeCode.STALE_JOINT_STATES, "joint_states are not fresh: no release"
            if self.running():
                return OutcomeCode.BUSY, f"a move of {self.move.spec.joint} is running"
            if self.admitting is not None:
                return OutcomeCode.BUSY, f"a move of {self.admitting} is being admitted"
            if abs(self.tilt[0]) > 1e-9:
                return OutcomeCode.NOT_SAFE, f"tilt setpoint is {self.tilt[0] / DEG:.3f} deg, not 0: no release"
        return None

    def check_goal(self, goal: MoveGoal, now: int) -> AdmissionRequest:
        """Guards a MoveLink goal's start: a known passive joint, finite values, the target in
        the joint's limits, a valid reference and law, the azimuth not turning (BUSY), fresh
        joint_states, and its joint the one
        released joint (as /brakes/state confirms). Returns the admission's arguments
        (the certificate is checked by :func:`gravsnake_control.laws.move.admit` with them), or
        raises GoalRejected."""
        c = self.config
        joint = goal.joint
        if joint not in self.brake_cmd:
            raise GoalRejected(OutcomeCode.INVALID_JOINTS, (
                f"unknown joint '{joint}'; the passive joints are {self.passive}"))
        for name in ("target", "duration", "position_tolerance", "velocity_tolerance", "timeout",
                     "k", "k1", "k2"):
            v = getattr(goal, name)
            if not math.isfinite(v) or (name != "target" and v < 0):
                raise GoalRejected(OutcomeCode.INVALID_GOAL, f"goal {name} {v} must be a finite number"
                                   + ("" if name == "target" else " >= 0"))
        link = self.desc.links[self._index[joint]]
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
        if self.turn is not None or self._az_moving():
            raise GoalRejected(OutcomeCode.BUSY, "the azimuth is turning: no move until it has stopped")
        if not self.fresh(now):
            raise GoalRejected(OutcomeCode.STALE_JOINT_STATES, "joint_states are not arriving: cannot move")
        released = [j for j, e in self.brake_cmd.items() if not e]
        if goal.release and not released and self._arming is None:
            # every brake engaged: this goal releases its joint itself, once admitted
            refused = self.check_release(now, {**self.brake_cmd, joint: False})
            if refused is not None:
                raise GoalRejected(*refused)
        elif released != [joint] or self.brake_state.get(joint) is not False:
            raise GoalRejected(OutcomeCode.NOT_READY, (
                f"{joint} must be the one released joint (commanded released: {released or 'none'}, "
                f"its brake reports {'released' if self.brake_state.get(joint) is False else 'engaged'}); "
                "release it first with /controller/set_brakes"))
        q = [self.position(j) for j in self.passive]
        if not all(math.isfinite(x) for x in q):
            raise GoalRejected(OutcomeCode.NOT_READY, "joint positions are not known yet")
        A, _alpha, offset = self.model(self.desc, q, joint)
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
        args = (joint, self.position(joint), goal.target, A, offset, gains, c.tilt_limit, goal.auto_k)
        kwargs = dict(
            position_tolerance=goal.position_tolerance or c.position_tolerance,
            velocity_tolerance=goal.velocity_tolerance or c.velocity_tolerance,
            settle_time=c.settle_time, rest_time=c.rest_time, timeout=goal.timeout or c.move_timeout,
            tilt_return_rate=c.tilt_return_rate, escape_angle=c.escape_angle,
            centrifugal=centrifugal_coefficients(self.desc, q, joint))
        return AdmissionRequest(args, kwargs, goal.law or c.law, self.desc.encoder.resolution)

    # --------------------------------------------------------------- requests
    def accept_goal(self) -> bool:
        """One MoveLink goal at a time: True (and reserved) if none is running."""
        if self.busy:
            return False
        self.busy = True
        return True

    def admission_request(self, goal: MoveGoal, now: int) -> AdmissionRequest:
        """Check a goal (:meth:`check_goal`) and mark its admission as running (brake changes
        are BUSY until :meth:`start_move` or :meth:`admission_ended`)."""
        request = self.check_goal(goal, now)
        self.admitting = goal.joint
        self._admission_said = -math.inf
        return request

    def admission_ended(self) -> None:
        self.admitting = None

    def start_move(self, goal: MoveGoal, move: mv.LinkMove, now: int) -> None:
        """Run an admitted move, after checking the goal once more (brakes or joint_states may
        have changed while it was admitted); raises GoalRejected."""
        self.admitting = None
        self.check_goal(goal, now)
        spec = move.spec
        if self.brake_cmd[spec.joint]:
            # release it now (nothing waits released on the admission); the move takes its
            # first sample once /brakes/state confirms
            self.brake_cmd[spec.joint] = False
            self._arming = now + int(self.config.brake_timeout * 1e9)
        move.angle = spec.start           # its time starts with the first sample it acts on
        self._timing = [math.nan, math.nan, spec.minimum_time]   # first tilt, lock, bound
        # where the locked joints are: a brake that lets one move (slip) ends the move
        self._locked_at = {j: self.position(j) for j in self.passive if j != spec.joint}
        self.move, self._feedback_due = move, 0.0
        self._released_since = None
        self.log.info(
            f"moving {spec.joint} {spec.start / DEG:.2f} -> {spec.target / DEG:.2f} deg "
            f"(th {spec.th0 / DEG:.2f} -> {spec.thf / DEG:.2f} deg, A = {spec.A:.2f} s^-2) with "
            f"k={spec.gains.k:g} k1={spec.gains.k1:g} k2={spec.gains.k2:g} tf1={spec.gains.tf1:g}, "
            f"law '{type(move).__name__}'")

    def goal_ended(self, now: int) -> Output:
        """The MoveLink goal is over (answered, or its coroutine failed): a move still running
        is aborted into the safe state, and the next goal may come."""
        out = Output()
        if self.running():
            self.move.abort(self.move.last, OutcomeCode.INTERNAL_ERROR, "the move's goal ended")
            self.safe_state("the move's goal ended", out)
        self.move, self.admitting, self.busy, self._arming = None, None, False, None
        return out

    def cancel(self, now: int = 0) -> Output:
        """Cancel the running move: brake first (it stops the link), then the tilt returns to 0
        within the servo's limits. A move still waiting for its release ends at once."""
        out = Output()
        move = self.move
        if move is not None and self._arming is not None:
            self._arming = None
            move.abort(now * 1e-9, OutcomeCode.CANCELED, "canceled before the move started")
            self._end_move(move, now, out)
        elif move is not None and move.phase not in (MovePhase.STOPPING, MovePhase.DONE):
            self.brake_cmd[move.spec.joint] = True
            move.stop(move.last, OutcomeCode.CANCELED, f"canceled at {move.angle / DEG:.3f} deg")
        return out

    def request_brakes(self, now: int, wall: float, names: Sequence[str], engaged: Sequence[bool],
                       engage_all: bool = False, timeout: float = 0.0) -> BrakesAnswered | int:
        """A brake change. Refused at once (a :class:`BrakesAnswered`), or accepted: then a ticket,
        answered by a later :class:`BrakesAnswered` event when /brakes/state confirms or after
        ``timeout`` (0 = ``brake_timeout``) in the safe state."""
        refused = self._change_brakes(now, wall, names, engaged, engage_all, timeout)
        if refused is not None:
            self.log.error(f"set_brakes: {refused[1]}")
            return BrakesAnswered(-1, False, *refused)
        self._tickets += 1
        timeout = timeout or self.config.brake_timeout
        self._brake_waiters.append((self._tickets, now + int(timeout * 1e9), timeout))
        return self._tickets

    def _change_brakes(self, now, wall, names, engaged, engage_all, timeout):
        if engage_all:
            if self.running():
                # brakes now; the tilt ramps to 0 with the move's stop (no step to 0)
                self._stop_move_for_brake("set_brakes engaged every brake during the move")
                self.brake_cmd = {j: True for j in self.brake_cmd}
                self._released_since = None
            else:
                self.safe_state("set_brakes engage_all", None)
            return None
        if len(names) != len(engaged) or not names:
            return OutcomeCode.INVALID_GOAL, (
                f"give one engaged flag per joint name ({len(names)} names, {len(engaged)} flags), "
                "or engage_all")
        unknown = [n for n in names if n not in self.brake_cmd]
        if unknown:
            return OutcomeCode.INVALID_JOINTS, f"unknown joint(s) {unknown}; the braked joints are {self.passive}"
        if not (timeout == 0 or (math.isfinite(timeout) and timeout > 0)):
            return OutcomeCode.INVALID_GOAL, f"timeout {timeout} must be positive or 0"
        wanted = dict(self.brake_cmd)
        wanted.update(zip(names, (bool(e) for e in engaged)))
        refused = self.check_release(now, wanted)
        if refused is not None:
            return refused
        if any(not e and self.brake_cmd[j] for j, e in wanted.items()):
            self._released_since = Since(now, wall)
        move = self.move
        if move is not None and move.phase != MovePhase.DONE and wanted.get(move.spec.joint):
            self._stop_move_for_brake(f"set_brakes engaged {move.spec.joint}'s brake during the move")
        self.brake_cmd = wanted
        if all(wanted.values()):
            self._released_since = None
        return None

    def _answer_brake_waiters(self, now: int, out: Output) -> None:
        if not self._brake_waiters:
            return
        confirmed = all(self.brake_state.get(j) == e for j, e in self.brake_cmd.items())
        keep = []
        for ticket, deadline, timeout in self._brake_waiters:
            if confirmed:
                out.events.append(BrakesAnswered(ticket, True, OutcomeCode.SUCCESSFUL, "confirmed: " + ", ".join(
                    f"{j} {'engaged' if e else 'released'}" for j, e in self.brake_cmd.items())))
            elif now > deadline:
                wanted = dict(self.brake_cmd)
                wrong = [j for j, e in wanted.items() if self.brake_state.get(j) != e]
                self.safe_state("brakes not confirmed", out)
                msg = (f"/brakes/state did not confirm within {timeout:g} s: " + ", ".join(
                    f"{j} commanded {'engaged' if wanted[j] else 'released'} but "
                    f"{_brake_word(self.brake_state.get(j))}" for j in wrong)
                    + "; all brakes commanded engaged")
                self.log.error(f"set_brakes: {msg}")
                out.events.append(BrakesAnswered(ticket, False, OutcomeCode.BRAKE_FAULT, msg))
            else:
                keep.append((ticket, deadline, timeout))
        self._brake_waiters = keep

    # --------------------------------------------------------------- the azimuth
    def accept_azimuth(self) -> bool:
        """One RotateAzimuth goal at a time: True (and reserved) if none is running."""
        if self.turn_busy:
            return False
        self.turn_busy = True
        return True

    def check_azimuth(self, goal: AzimuthGoal, now: int) -> float:
        """Guards a turn of the azimuth: finite values, the target within the azimuth's limits
        and the speed within its ``max_speed``; nothing else running (BUSY: a turn, or a
        MoveLink goal accepted, admitted or moving); no second writer; fresh joint_states that
        carry the azimuth; every passive brake commanded engaged and reported engaged by
        /brakes/state; the tilt at 0, its setpoint exactly and its measurement within one
        encoder count. Returns the ramp's speed (rad/s), or raises GoalRejected."""
        A = self.desc.azimuth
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
        if self.turn is not None or self._az_moving():
            raise GoalRejected(OutcomeCode.BUSY, "the azimuth is already turning or stopping")
        if self.busy or self.admitting is not None or self.running():
            joint = self.move.spec.joint if self.running() else self.admitting
            raise GoalRejected(OutcomeCode.BUSY, "a MoveLink goal" + (f" of {joint}" if joint else "")
                               + " is running: the azimuth turns only with every link locked")
        if self.writers_problem:
            raise GoalRejected(OutcomeCode.NOT_SAFE, f"{self.writers_problem}: no turn")
        if not self.fresh(now):
            raise GoalRejected(OutcomeCode.STALE_JOINT_STATES, "joint_states are not arriving: cannot turn")
        if not math.isfinite(self.azimuth):
            raise GoalRejected(OutcomeCode.NOT_READY, (
                f"joint_states carry no '{A.joint}' joint: where the azimuth is is not known"))
        loose = [j for j in self.passive if not (self.brake_cmd[j] and self.brake_state.get(j) is True)]
        if loose:
            raise GoalRejected(OutcomeCode.NOT_SAFE, "the azimuth turns only with every passive brake "
                               "engaged: " + ", ".join(
                                   f"{j}'s brake {_brake_word(self.brake_state.get(j))} (/brakes/state)"
                                   + ("" if self.brake_cmd[j] else ", commanded released") for j in loose))
        if self.tilt[0] != 0.0:
            raise GoalRejected(OutcomeCode.NOT_SAFE, (
                f"tilt setpoint is {self.tilt[0] / DEG:.3f} deg, not 0: the azimuth turns only at tilt 0"))
        tilt, res = self.positions[0], self.desc.encoder.resolution
        if not abs(tilt) <= res:
            raise GoalRejected(OutcomeCode.NOT_SAFE, (
                f"the tilt measures {tilt / DEG:.3f} deg, more than one encoder count "
                f"({res / DEG:.3f} deg) from 0: the azimuth turns only at tilt 0"))
        return goal.speed or A.max_speed

    def start_azimuth(self, goal: AzimuthGoal, now: int) -> None:
        """Start a turn (after :meth:`check_azimuth`, which raises GoalRejected): the setpoint
        ramps from where it holds to the target at the goal's speed and ``max_accel``, from the
        next joint_states sample on; :class:`AzimuthFeedback` at 10 Hz, then one
        :class:`AzimuthFinished`."""
        speed = self.check_azimuth(goal, now)
        if self._az_profile is not None:
            start = self._az_setpoint(self._az_t)[0]
        else:   # the drive holds where it is: the centre of the encoder's count
            A = self.desc.azimuth
            start = min(max(self.azimuth + 0.5 * self.desc.encoder.resolution, A.lower), A.upper)
        self._az_profile = az.ramp(start, goal.target, speed, self.desc.azimuth.max_accel)
        self._az_t0 = None                  # its time starts with the first sample it acts on
        self.turn = Turn(goal, speed)
        self.log.info(f"turning the azimuth {start / DEG:.2f} -> {goal.target / DEG:.2f} deg at "
                      f"{speed:g} rad/s ({self._az_profile.end:.2f} s)")

    def cancel_azimuth(self, now: int = 0) -> Output:
        """Cancel the turn: the azimuth stops where it is (decelerating at ``max_accel``) and holds;
        the goal ends (CANCELED) once the setpoint is at rest."""
        out = Output()
        turn = self.turn
        if turn is not None and turn.result is None and turn.stopping is None:
            msg = f"canceled at {self.azimuth / DEG:.3f} deg"
            if turn.t0 is None:
                self.halt_azimuth(OutcomeCode.CANCELED, "canceled before the turn started")
            else:
                self.halt_azimuth(OutcomeCode.CANCELED, msg, wait=True)
        self._emit_turn(out)
        return out

    def check_turn(self, out: Output) -> None:
        """Guards a running turn: every brake stays engaged as /brakes/state reports. One that
        reports anything else ends the turn (BRAKE_FAULT) in the safe state, the azimuth stopped."""
        turn = self.turn
        if turn is None or turn.result is not None:
            return
        loose = [j for j in self.passive if self.brake_state.get(j) is not True]
        if loose:
            msg = (f"during the turn of the azimuth {', '.join(loose)}'s brake "
                   f"{_brake_word(self.brake_state.get(loose[0]))} (/brakes/state): azimuth stopped at "
                   f"{self.azimuth / DEG:.3f} deg, tilt 0, brakes engaged")
            self.log.error(msg)
            self.halt_azimuth(OutcomeCode.BRAKE_FAULT, msg)
            self.safe_state(msg, out)
            self._say_now = True

    def halt_azimuth(self, code: OutcomeCode, message: str, wait: bool = False) -> None:
        """Stop the azimuth where it is: its setpoint decelerates at ``max_accel`` from where it
        is now and holds there. A running turn ends with ``code`` and ``message``, at once or
        (``wait``) once the setpoint is at rest."""
        if self._az_profile is not None:
            p, v, _ = self._az_setpoint(self._az_t)
            self._az_profile = az.stop(p, v, self.desc.azimuth.max_accel)
            self._az_t0 = self._az_t
        turn = self.turn
        if turn is not None and turn.result is None and turn.stopping is None:
            if wait:
                turn.stopping = (code, message)
            else:
                self._finish_turn(code, message)

    def azimuth_goal_ended(self, now: int) -> Output:
        """The RotateAzimuth goal is over (answered, or its coroutine failed): a turn still
        running stops where it is, and the next goal may come."""
        out = Output()
        if self.turn is not None and self.turn.result is None:
            self.halt_azimuth(OutcomeCode.INTERNAL_ERROR, "the turn's goal ended")
        self.turn, self.turn_busy = None, False
        return out

    def _az_setpoint(self, t: float) -> tuple[float, float, float] | None:
        """The azimuth setpoint at ``t`` (s, stamp time); None: hold where you are."""
        self._az_t = t
        if self._az_profile is None:
            return None
        return self._az_profile.at(0.0 if self._az_t0 is None else t - self._az_t0)

    def _az_moving(self) -> bool:
        return (self._az_profile is not None and self._az_t0 is not None
                and self._az_t - self._az_t0 < self._az_profile.end)

    def _run_turn(self, t: float, out: Output) -> None:
        """A sample during a turn (``t``: its time, s): start the ramp, end the turn."""
        turn = self.turn
        if turn.result is None:
            self._az_t = t
            if turn.t0 is None and turn.stopping is None:
                turn.t0 = self._az_t0 = t
            ramp_over = t - self._az_t0 >= self._az_profile.end
            c = self.config
            if turn.stopping is not None:
                if ramp_over:
                    self._finish_turn(*turn.stopping)
            elif turn.goal.timeout > 0 and t - turn.t0 > turn.goal.timeout:
                self.halt_azimuth(OutcomeCode.TIMEOUT, f"not there within the timeout {turn.goal.timeout:g} s "
                                  f"(at {self.azimuth / DEG:.3f} deg)", wait=True)
            elif ramp_over:
                err = self.azimuth - turn.goal.target
                if abs(err) <= c.azimuth_tolerance and abs(self.azimuth_velocity) <= c.velocity_tolerance:
                    self._finish_turn(OutcomeCode.SUCCESSFUL, f"at {self.azimuth / DEG:.3f} deg")
                elif t - self._az_t0 - self._az_profile.end > c.rest_time:
                    self._finish_turn(OutcomeCode.GOAL_TOLERANCE_VIOLATED, (
                        f"at {self.azimuth / DEG:.3f} deg, {err / DEG:+.3f} deg from the target "
                        f"(azimuth_tolerance {c.azimuth_tolerance / DEG:.2f} deg) {c.rest_time:g} s "
                        "after the ramp ended"))
            if turn.result is None and turn.t0 is not None and t >= turn.feedback_due:
                turn.feedback_due = t + 0.1
                out.events.append(AzimuthFeedback(self.azimuth, t - turn.t0))
        self._emit_turn(out)

    def _finish_turn(self, code: OutcomeCode, message: str) -> None:
        turn = self.turn
        x = self.azimuth
        elapsed = 0.0 if turn.t0 is None else max(0.0, self._az_t - turn.t0)
        turn.result = AzimuthResult(code == OutcomeCode.SUCCESSFUL, code, message, x,
                                    x - turn.goal.target, elapsed)

    def _emit_turn(self, out: Output) -> None:
        if self.turn is not None and self.turn.result is not None:
            out.events.append(AzimuthFinished(self.turn.result))
            self.turn = None

    # --------------------------------------------------------------- the safe state
    def safe_state(self, reason: str, out: Output | None) -> None:
        """Tilt 0 and every brake engaged; ``reason`` goes out as a :class:`SafeState` event."""
        if self.tilt[0] != 0.0 or not all(self.brake_cmd.values()):   # a change into it: counted
            self.stats.safe_states += 1
            self.stats.last_safe_reason = reason
        self.tilt = (0.0, 0.0, 0.0)
        for j in self.brake_cmd:
            self.brake_cmd[j] = True
        self._released_since = None
        self.halt_azimuth(OutcomeCode.NOT_SAFE, reason)
        if out is not None:
            self._emit_turn(out)
            out.events.append(SafeState(reason))

    def shutdown(self, now: int) -> Commands:
        """On the way out: the safe state, and the commands that say it."""
        move = self.move
        if move is not None and move.phase != MovePhase.DONE:
            move.abort(move.last, OutcomeCode.CANCELED, "controller shut down")
            self._end_move(move, now, Output())
        self.safe_state("shutdown", None)
        return self._commands(max(self._js_stamp, now))

    def commands(self, stamp: int) -> Commands:
        """The commands as they stand, stamped ``stamp`` (ns)."""
        return self._commands(stamp)

    # --------------------------------------------------------------- internals
    def _commands(self, stamp: int) -> Commands:
        return Commands(stamp, self.limit_tilt(self.tilt), [self.brake_cmd[j] for j in self.passive],
                        self._az_setpoint(stamp * 1e-9))

    def _feedback(self, move: mv.LinkMove) -> MoveFeedback:
        ref = move.reference if math.isfinite(move.reference) else move.spec.start
        return MoveFeedback(move.phase.value, move.angle, move.velocity,
                            ref, move.tilt, move.elapsed)

    def _abort_for_slip(self, move, stamp: int, joint: str, drift: float, out: Output) -> None:
        msg = (f"{joint}'s brake slipped {drift / DEG:+.3f} deg (slip_tolerance "
               f"{self.config.slip_tolerance / DEG:.2f} deg) during the move of {move.spec.joint}, at "
               f"{move.angle / DEG:.3f} deg: tilt 0, brakes engaged")
        self.log.error(msg)
        self.safe_state(msg, out)
        move.abort(stamp * 1e-9, OutcomeCode.BRAKE_FAULT, msg)

    def _stop_move_for_brake(self, why: str) -> None:
        """The moving link's brake was engaged by request: end the move (tilt ramps to 0)."""
        move = self.move
        if move is not None and move.phase not in (MovePhase.STOPPING, MovePhase.DONE):
            self.log.warning(f"{why}: stopping the move of {move.spec.joint}")
            move.stop(move.last, OutcomeCode.NOT_SAFE, f"{why} at {move.angle / DEG:.3f} deg")

    def _end_move(self, move: mv.LinkMove, now: int, out: Output) -> None:
        """A move reached DONE: after a success its brake is already locked (at arrival); a
        failure ends in the safe state."""
        if move.result is None or not move.result.success:
            self.safe_state(move.result.message if move.result else "move ended", out)
        if move.result is not None:
            move.result.move_time = self._timing[1] - self._timing[0]
            move.result.minimum_time = self._timing[2]
        out.events.append(MoveFinished(move.result))

    # --------------------------------------------------------------- other writers
    writers_problem: str = ""        # who else writes the actuator topics ("" when nobody)

    def check_writers(self, writers: dict[str, list[str]], own_name: str) -> Output:
        """Guards the actuator topics against a second writer: ``writers`` has, per topic, the
        distinct names of the nodes that publish it (the node's graph watch, at 2 Hz). A node
        other than ``own_name`` aborts a running move (NOT_SAFE) into the safe state, engages a
        brake left released, and refuses releases while it lasts (:meth:`check_release`).
        A rogue that takes the controller's own name is not seen (that needs SROS2)."""
        out = Output()
        others = {t: [n for n in names if n != own_name] for t, names in writers.items()}
        problem = "; ".join(f"{', '.join(o)} also publish{'es' if len(o) == 1 else ''} {t}"
                            for t, o in others.items() if o)
        if problem != self.writers_problem:
            if problem:
                self.log.error(f"another writer of the actuator commands: {problem}")
            else:
                self.log.info(f"the controller ({own_name}) is again the only writer of the actuator commands")
            self.writers_problem = problem
        move = self.move
        if problem and move is not None and move.phase != MovePhase.DONE:
            msg = (f"{problem}: the move of {move.spec.joint} aborted at {move.angle / DEG:.3f} deg, "
                   "tilt 0, brakes engaged")
            self.log.error(msg)
            self.safe_state(problem, out)
            self._say_now = True
            move.abort(move.last, OutcomeCode.NOT_SAFE, msg)
            self._end_move(move, self._js_stamp, out)
        elif problem and not all(self.brake_cmd.values()):
            self.safe_state(f"{problem} with a brake released", out)
            self._say_now = True
        elif problem and self.turn is not None:
            self.safe_state(f"{problem} during the turn of the azimuth", out)
            self._say_now = True
        return out

    def writers_status(self) -> tuple[str, dict]:
        """The graph watch's status for /diagnostics: (problem or "", values from :attr:`stats`)."""
        s = self.stats
        return self.writers_problem, {
            "joint_states_gap": s.joint_states_gap_ns * 1e-9, "tick_gap": s.tick_gap,
            "safe_states": s.safe_states, "last_safe_reason": s.last_safe_reason}
