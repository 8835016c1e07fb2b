"""The simulated robot: stands in for the tilt servo, the brakes and the encoders.

``ros2 run gravsnake sim --ros-args -p dynamics:=full -p mode:=fast``

Publishes ``/joint_states`` (every joint of the description, then the azimuth),
``/brakes/state``, ``/clock``, ``/diagnostics``; subscribes ``/tilt/setpoint``,
``/brakes/command`` and ``/azimuth/setpoint``. The physics is in :mod:`gravsnake_sim.full`
(MuJoCo) and :mod:`gravsnake_sim.reduced` (the paper's model (10)); this node only moves
messages in and out and keeps time.

Time
----
``mode: realtime``  the physics is paced by the wall clock (demos, rehearsal).
``mode: fast``      lock-step: after each joint_states message the simulator waits until
                    the controller has answered that very message (a tilt setpoint, a brake
                    command and an azimuth setpoint stamped with its time) and only then
                    steps on. The
                    trajectory is therefore a function of the inputs alone, whatever the
                    machine's load, and runs as fast as the controller answers. The lock is
                    taken when a /tilt/setpoint publisher answers the newest joint_states
                    and dropped when no answer comes within ``lockstep_timeout`` (wall) or
                    the publisher leaves; unlocked, the simulator paces itself at real time.
``/clock`` is published at ``clock_rate`` (default 100 Hz, not the physics rate): rclpy
subscribers of a 1 kHz clock spend a large part of a core on it (rclpy issue 1378), and
the controller takes its control timing from the joint_states stamps, not from the clock.
In lock-step a clock tick is published only once the controller has answered the
joint_states of that time, so a command the controller stamps with its clock (its
keep-alive when joint_states pause) can never pass for the answer to a newer state.

Inputs
------
Commands stamped in the future or older than the drive's ``cmd_timeout`` are ignored, as
are non-finite or out-of-limit setpoints and brake commands naming unknown joints; each
kind of bad input is logged at once, repeats of that kind at most every 2 s. While more than
one node publishes an actuator topic (the graph, looked at every 0.5 s), every actuator
command is ignored and the safe state held (tilt 0, every brake engaged, the azimuth stopped
where it is); an ERROR status on ``/diagnostics`` names the writers.
"""

from __future__ import annotations

import collections
import math
import random
import re
import signal
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterType, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock as RosClock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from gravsnake_control.robot.description import DescriptionError, load_description
from gravsnake_control.ros.ros_util import (
    ACTUATOR_TOPICS, AZIMUTH_SETPOINT, BRAKES_COMMAND, BRAKES_STATE, CONTROL_QOS, JOINT_STATES, JOINT_STATES_WRITER_QOS,
    LATCHED_QOS, TILT_QOS, TILT_SETPOINT, WRITER_WATCH_PERIOD,
    diagnostic_status, float_param, int_param, ns_to_stamp, other_param, run_node, stamp_to_ns,
    actuator_writers, stop_signals,
)
from gravsnake_interfaces.msg import AzimuthSetpoint, Brakes, TiltSetpoint
from gravsnake_sim.canopen_node import check_interface, declare_canopen_parameters
from gravsnake_sim.plant import Faults, PlantInputError
from gravsnake_sim.plants import make_plant

MODES = ("realtime", "fast")
DYNAMICS = ("full", "reduced")
COMPLAINT_PERIOD = 2.0   # s (wall) between two log lines about the same kind of bad input
FAULT_PARAMS = (
    "fault_encoder_dropout", "fault_brake_fails_release", "fault_brake_fails_engage",
    "fault_holding_scale", "fault_joint_states_delay", "fault_joint_states_loss",
    "fault_encoder_noise", "fault_friction_scale",
)


def initial_positions(desc, positions, configuration: str) -> np.ndarray:
    """``initial_positions`` (one angle per passive joint) or the named configuration."""
    q0 = np.asarray(positions, dtype=float)
    n = desc.n - 1
    if q0.shape == (n,):
        if not np.all(np.isfinite(q0)):
            raise DescriptionError(f"parameter 'initial_positions' {q0.tolist()} is not finite")
        return q0
    if q0.shape == (1,) and q0[0] == 0.0:   # the default: not given
        return desc.configuration(configuration)
    raise DescriptionError(
        f"parameter 'initial_positions' has {q0.size} entries; give one angle (rad) per passive "
        f"joint ({n}: {', '.join(desc.passive_joint_names)}) or leave it out and name an "
        f"initial_configuration")


class SimNode(Node):
    """ROS face of a :class:`gravsnake_sim.plant.Plant`."""

    def __init__(self, **kwargs):
        super().__init__("sim", **kwargs)
        S, SA, B = ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_STRING_ARRAY, ParameterType.PARAMETER_BOOL
        other_param(self, "dynamics", "full", S, "Plant model: 'full' (MuJoCo, the whole arm) or "
                    "'reduced' (the paper's model (10) of the one released link)", read_only=True,
                    constraints="full | reduced")
        other_param(self, "robot_description", "prototype", S, "Robot description: a name in config/ "
                    "(prototype, long_arm) or a path to a YAML file", read_only=True)
        float_param(self, "physics_step", 0.001, "Physics time step, s", 1e-4, 0.01, read_only=True)
        float_param(self, "joint_state_rate", 500.0, "Rate of /joint_states in simulated time, Hz",
                    1.0, 2000.0, read_only=True)
        float_param(self, "clock_rate", 100.0, "Rate of /clock in simulated time, Hz (kept low: a fast "
                    "/clock costs every subscriber CPU)", 1.0, 1000.0, read_only=True)
        other_param(self, "publish_clock", True, B, "Publish /clock (for nodes with use_sim_time)",
                    read_only=True)
        other_param(self, "initial_configuration", "folded", S, "Named configuration of the description "
                    "to start in", read_only=True)
        other_param(self, "initial_positions", [0.0], ParameterType.PARAMETER_DOUBLE_ARRAY,
                    "Passive joint angles to start at, rad (overrides initial_configuration when it has "
                    "one entry per passive joint)", read_only=True)
        other_param(self, "mode", "realtime", S, "'realtime' (paced by the wall clock) or 'fast' "
                    "(deterministic lock-step with the controller)", read_only=True,
                    constraints="realtime | fast")
        float_param(self, "lockstep_timeout", 2.0, "fast mode: wall-clock seconds to wait for the "
                    "controller's answer before stepping on without it", 0.01, 60.0, read_only=True)
        int_param(self, "seed", 0, "Seed of encoder noise and message loss", 0, 2**31 - 1, read_only=True)
        declare_canopen_parameters(self)
        # Fault injection, settable at run time.
        other_param(self, "fault_encoder_dropout", False, B, "Stop publishing /joint_states")
        other_param(self, "fault_brake_fails_release", [""], SA, "Joints whose brake does not release")
        other_param(self, "fault_brake_fails_engage", [""], SA, "Joints whose brake does not engage")
        other_param(self, "fault_holding_scale", [""], SA, "Reduced holding torque, 'joint:scale' "
                    "entries, e.g. 'joint_3:0.05' (the brake slips above the scaled torque)")
        float_param(self, "fault_joint_states_delay", 0.0, "Delay of /joint_states, s", 0.0, 1.0)
        float_param(self, "fault_joint_states_loss", 0.0, "Fraction of /joint_states lost", 0.0, 1.0)
        float_param(self, "fault_encoder_noise", 0.0, "Encoder noise, standard deviation in counts", 0.0, 100.0)
        float_param(self, "fault_friction_scale", 1.0, "Multiplies the joints' Coulomb friction", 0.0, 10.0)

        p = lambda n: self.get_parameter(n).value  # noqa: E731
        # Start-up errors raise RuntimeError: main() prints one line and exits 1.
        if p("mode") not in MODES:
            raise RuntimeError(f"parameter 'mode' must be 'realtime' or 'fast', not '{p('mode')}'")
        check_interface(p("interface"), p("mode"))
        if p("dynamics") not in DYNAMICS:
            raise RuntimeError(f"parameter 'dynamics' must be 'full' or 'reduced', not '{p('dynamics')}'")
        try:
            self.desc = load_description(p("robot_description"))
            q0 = initial_positions(self.desc, p("initial_positions"), p("initial_configuration"))
        except DescriptionError as e:
            raise RuntimeError(str(e)) from None
        self.fast = p("mode") == "fast"
        self._dt_ns = int(round(p("physics_step") * 1e9))
        self._steps_per_msg = max(1, int(round(1.0 / (p("joint_state_rate") * p("physics_step")))))
        self._steps_per_clock = max(1, int(round(1.0 / (p("clock_rate") * p("physics_step")))))
        self._lockstep_timeout = p("lockstep_timeout")
        self._cmd_timeout_ns = int(round(self.desc.servo.cmd_timeout * 1e9))
        # real time: a command may be stamped a little ahead of the step it arrives in (the sender's
        # clock read after this step was due); fast mode's stamps are exact
        self._skew_ns = 0 if self.fast else 50_000_000
        self._rng = random.Random(p("seed"))
        self.faults = Faults()
        self._dropout = False
        self._delay_ns = 0
        self._loss = 0.0
        try:
            self._apply_faults(self._parse_faults({n: self.get_parameter(n).value for n in FAULT_PARAMS}))
        except ValueError as e:
            raise RuntimeError(str(e)) from None
        try:
            self.plant = make_plant(p("dynamics"), self.desc, p("physics_step"), q0, p("seed"), self.faults)
        except PlantInputError as e:
            raise RuntimeError(f"cannot start the plant: {e}") from None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self._complained: dict[str, float] = {}

        # per command topic, the newest stamp (ns) it has answered
        self._answered_at = {"tilt": -1, "brakes": -1, "azimuth": -1}
        self.locked = False
        # Fast mode, for taking the lock: the newest tilt and brake commands stamped with a
        # joint_states stamp (a multiple of the message period; unlocked, /clock runs 1 ns off
        # them, so only a controller that has heard joint_states can send one), and the
        # joint_states stamp at which the lock was last dropped (older answers do not count).
        self._js_period_ns = self._steps_per_msg * self._dt_ns
        self._heard = {"tilt": 0, "brakes": 0, "azimuth": 0}
        self._unlocked_at = 0
        self._step = 0                 # physics steps done
        # Stamps: in fast mode simulated time from 0 (the lock-step's clock, /clock); in real time
        # the node's clock (system time unless use_sim_time), as a real drive stamps, so every
        # node agrees with or without use_sim_time. The physics' own time is step x dt.
        self._epoch_ns = 0 if self.fast else self.get_clock().now().nanoseconds
        self._pending = collections.deque()   # delayed joint_states: (release_ns, msg)
        self._last_diag: list[str] = []
        self._published_at: float | None = None   # wall clock of the last joint_states
        self._publish_gap = 0.0
        self._last_brakes: dict[str, bool] | None = None
        # each actuator topic (resolved) -> its writers, as last seen (diagnostics shows them)
        self._writers: dict[str, list[str]] = {self.resolve_topic_name(t): [] for t in ACTUATOR_TOPICS}
        self._writers_problem = ""     # "" while each actuator topic has one writer at most
        self._diag_now = False         # publish /diagnostics at the next step
        self._stop = threading.Event()

        self._can = None
        if p("interface") == "canopen":
            from gravsnake_sim.canopen_node import CanopenFace
            self._can = CanopenFace(self, p("bus_interface"), p("bus_channel"), p("seed"), p("robot_description"),
                                    p("dynamics"), p("physics_step"), self._steps_per_msg, q0, p("homed"))
            return
        cmd_group = MutuallyExclusiveCallbackGroup()
        self.create_subscription(TiltSetpoint, TILT_SETPOINT, self._on_tilt, TILT_QOS,
                                 callback_group=cmd_group)
        self.create_subscription(Brakes, BRAKES_COMMAND, self._on_brakes, CONTROL_QOS,
                                 callback_group=cmd_group)
        self.create_subscription(AzimuthSetpoint, AZIMUTH_SETPOINT, self._on_azimuth, CONTROL_QOS,
                                 callback_group=cmd_group)
        self._js_pub = self.create_publisher(JointState, JOINT_STATES, JOINT_STATES_WRITER_QOS)
        self._brake_pub = self.create_publisher(Brakes, BRAKES_STATE, LATCHED_QOS)
        self._clock_pub = self.create_publisher(Clock, "/clock", 10) if p("publish_clock") else None
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._joint_names = [*self.desc.joint_names, self.desc.azimuth.joint]
        self.get_logger().info(
            f"simulating '{self.desc.name}' ({self.desc.n} links) with {p('dynamics')} dynamics, "
            f"{p('mode')} mode, step {p('physics_step') * 1e3:.2f} ms, joint_states at "
            f"{p('joint_state_rate'):.0f} Hz, starting at {np.degrees(q0).round(2).tolist()} deg")
        self._publish_brakes(force=True)
        # The graph watch: a timer, so that it runs wherever the loop serves callbacks (pacing
        # in real time, waiting for the answer in lock-step); it changes nothing while each
        # actuator topic has one writer, so the lock-step trajectory does not depend on it.
        self.create_timer(WRITER_WATCH_PERIOD, self._watch_writers,
                          clock=RosClock(clock_type=ClockType.STEADY_TIME))

    def _news(self, text: str) -> bool:
        """True if nothing of the kind of ``text`` (numbers aside) was logged in the last 2 s.

        (rclpy's ``throttle_duration_sec`` throttles per call site, which would hide the
        second of two different problems reported by the same line.)"""
        kind = re.sub(r"[-+]?\d[\d.e+-]*", "#", text)
        now = time.monotonic()
        if now - self._complained.get(kind, -math.inf) < COMPLAINT_PERIOD:
            return False
        self._complained[kind] = now
        return True

    def _now_ns(self) -> int:
        """The stamp of the current step, ns."""
        return self._epoch_ns + self._step * self._dt_ns

    def _stamp_problem(self, stamp: int, what: str) -> str | None:
        """Why a command stamped ``stamp`` (ns) is not taken, or None if it is fresh."""
        now = self._now_ns()
        # in real time "the future" is the node's clock's (the steps may lag it while they
        # catch up; the controller's keep-alives carry that clock); age is the step's
        ahead = now if self.fast else self.get_clock().now().nanoseconds + self._skew_ns
        if stamp > ahead:
            return (f"ignoring a {what} stamped {stamp * 1e-9:.3f} s, in the future of sim time "
                    f"{now * 1e-9:.3f} s")
        if now - stamp > self._cmd_timeout_ns:
            return (f"ignoring a stale {what} stamped {stamp * 1e-9:.3f} s at sim time {now * 1e-9:.3f} s "
                    f"(older than the drive's cmd_timeout {self._cmd_timeout_ns * 1e-9:g} s)")
        return None

    # ----------------------------------------------------------------- inputs
    def _watch_writers(self) -> None:
        """More than one node writing an actuator topic: ignore the commands, hold the safe state."""
        self._writers = actuator_writers(self)
        problem = "; ".join(f"{len(w)} writers on {t}: {', '.join(w)}"
                            for t, w in self._writers.items() if len(w) > 1)
        if problem == self._writers_problem:
            return
        if problem:
            self.get_logger().error(f"{problem}: ignoring actuator commands; tilt 0, brakes engaged, "
                                    "azimuth stopped")
            for what in ("tilt", "brakes", "azimuth"):
                self._hold_safe(what)
        else:
            self.get_logger().info("one writer per actuator topic again: taking commands")
        self._writers_problem, self._diag_now = problem, True

    def _hold_safe(self, what: str) -> None:
        """In place of a command while there is more than one writer: tilt 0 with no
        feed-forward, every brake engaged (the drive's ramp and the brake delays apply), or the
        azimuth stopped where it is."""
        if what == "tilt":
            self.plant.command_tilt(0.0, 0.0, 0.0)
        elif what == "azimuth":
            self.plant.stop_azimuth()
        else:
            self.plant.command_brakes({j: True for j in self.desc.passive_joint_names})

    def _on_tilt(self, msg: TiltSetpoint) -> None:
        self._take_setpoint("tilt", msg, lambda: self.plant.command_tilt(msg.position, msg.velocity,
                                                                         msg.acceleration))

    def _on_azimuth(self, msg: AzimuthSetpoint) -> None:
        self._take_setpoint("azimuth", msg, self.plant.hold_azimuth if msg.hold else lambda: (
            self.plant.command_azimuth(msg.position, msg.velocity, msg.acceleration)))

    def _take_setpoint(self, what: str, msg, apply) -> None:
        """A drive's setpoint, ``apply``-ed when it is fresh and valid (else logged: the drive keeps
        its previous one); while there is a second writer the safe hold instead. Either way it
        is an answer to the joint_states of its stamp."""
        stamp = stamp_to_ns(msg.header.stamp)
        if self._writers_problem:
            self._hold_safe(what)
        elif problem := self._stamp_problem(stamp, f"{what} setpoint"):
            if self._news(problem):
                self.get_logger().warn(problem)
        else:
            try:
                apply()
            except PlantInputError as e:
                text = f"rejected {what} setpoint: {e}; the drive keeps its previous setpoint"
                if self._news(text):
                    self.get_logger().error(text)
        self._note_answer(what, stamp)

    def _on_brakes(self, msg: Brakes) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        self._note_answer("brakes", stamp)
        if self._writers_problem:
            self._hold_safe("brakes")
            return
        stale = self._stamp_problem(stamp, "brake command")
        if stale and self._news(stale):
            self.get_logger().warn(stale + "; only its engagements taken")
        problem = None
        if len(msg.name) != len(msg.engaged):
            problem = (f"rejected brake command: {len(msg.name)} names but {len(msg.engaged)} "
                       "engaged flags; brakes unchanged")
        else:
            # engaging is the safe direction: of a stale command a late lock still locks, and
            # neither a release nor a keep-alive is taken
            engaged = {j: bool(e) for j, e in zip(msg.name, msg.engaged) if e or not stale}
            try:
                if engaged or not stale:
                    self.plant.command_brakes(engaged, keepalive=not stale)
            except PlantInputError as e:
                problem = f"rejected {e}; brakes unchanged"
        if problem and self._news(problem):
            self.get_logger().error(problem)

    def _on_set_parameters(self, params) -> SetParametersResult:
        """Validate fault parameters (no side effects here: they follow in _on_parameters_set)."""
        reason = self._can.check_faults(params) if self._can is not None else None
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        try:
            self._parse_faults({p.name: p.value for p in params if p.name in FAULT_PARAMS})
        except ValueError as e:
            return SetParametersResult(successful=False, reason=str(e))
        return SetParametersResult(successful=True)

    def _on_parameters_set(self, params) -> None:
        if self._can is not None:
            self._can.inject_all(params)
        changes = {p.name: p.value for p in params if p.name in FAULT_PARAMS}
        if changes:
            self._apply_faults(self._parse_faults(changes))
            self.get_logger().warn(f"fault injection: {changes}")

    def _parse_faults(self, changes: dict) -> dict:
        """Fault parameters -> their parsed values; ValueError with a reason if one is bad."""
        known = set(self.desc.passive_joint_names)

        def joints(values, name):
            out = {v for v in values if v}
            if out - known:
                raise ValueError(f"Parameter '{name}': unknown joint(s) {sorted(out - known)}; "
                                 f"the braked joints are {sorted(known)}")
            return out

        parsed = {}
        for name, value in changes.items():
            if name in ("fault_brake_fails_release", "fault_brake_fails_engage"):
                parsed[name] = joints(value, name)
            elif name == "fault_holding_scale":
                scales = {}
                for entry in (v for v in value if v):
                    joint, _, scale = entry.partition(":")
                    if not joint:
                        raise ValueError(f"Parameter '{name}': '{entry}' names no joint, e.g. 'joint_3:0.05'")
                    joints([joint], name)
                    try:
                        sc = float(scale)
                    except ValueError:
                        sc = float("nan")
                    if not (math.isfinite(sc) and 0.0 <= sc <= 1.0):
                        raise ValueError(f"Parameter '{name}': '{entry}' needs a scale in [0, 1] after "
                                         f"the joint name, e.g. '{joint}:0.05'")
                    scales[joint] = sc
                parsed[name] = scales
            else:
                parsed[name] = value
        return parsed

    def _apply_faults(self, parsed: dict) -> None:
        for name, value in parsed.items():
            if name == "fault_encoder_dropout":
                self._dropout = bool(value)
            elif name == "fault_brake_fails_release":
                self.faults.brake_fails_release = value
            elif name == "fault_brake_fails_engage":
                self.faults.brake_fails_engage = value
            elif name == "fault_holding_scale":
                self.faults.holding_scale = value
            elif name == "fault_joint_states_delay":
                self._delay_ns = int(round(value * 1e9))
            elif name == "fault_joint_states_loss":
                self._loss = float(value)
            elif name == "fault_encoder_noise":
                self.faults.encoder_noise = float(value)
            elif name == "fault_friction_scale":
                self.faults.friction_scale = float(value)

    # ------------------------------------------------------------- the loop
    def _peers(self) -> bool:
        return self.count_publishers(TILT_SETPOINT) > 0

    def _note_answer(self, topic: str, stamp: int) -> None:
        if stamp > self._now_ns():     # one from the future answers nothing
            return
        self._answered_at[topic] = max(self._answered_at[topic], stamp)
        if stamp % self._js_period_ns == 0:
            self._heard[topic] = max(self._heard[topic], stamp)

    def _controller_answers(self) -> bool:
        """Fast mode, unlocked: have both commands answered a joint_states since the lock was
        dropped? Any joint_states counts, not only the newest: a controller a message or two
        behind (a loaded machine) is still one that answers, and the lock absorbs its lag."""
        return min(self._heard.values()) > self._unlocked_at

    def _answered(self, stamp: int) -> bool:
        return min(self._answered_at.values()) >= stamp

    def run(self, executor) -> None:
        """The simulation loop; ROS callbacks run in between, on this same thread.

        One thread only: the physics and the message callbacks never run at the same time, so
        no lock is needed and no executor thread competes with the physics for the GIL.
        """
        if self._can is not None:
            return self._can.run(executor, self._stop, self._steps_per_msg)
        log = self.get_logger()
        if not self.fast:       # the stamps start at the clock's time when the pacing starts
            self._epoch_ns = self.get_clock().now().nanoseconds - self._step * self._dt_ns
        wall0, sim0 = time.monotonic(), self._now_ns()
        peers, peers_checked = False, -1.0
        self.locked = False      # fast mode: in lock-step with a controller (tests read it)
        last_sent = None         # stamp of the newest joint_states published
        while not self._stop.is_set():
            if self.fast and not self.locked and peers and last_sent is not None and self._controller_answers():
                self.locked = True
                log.info(f"fast mode: in lock-step with the controller from sim time {last_sent * 1e-9:.3f} s")
            self.plant.step(self._steps_per_msg)
            before, self._step = self._step, self._step + self._steps_per_msg
            now = self._now_ns()
            clock_due = (self._clock_pub is not None
                         and before // self._steps_per_clock != self._step // self._steps_per_clock)
            sent = self._publish_joint_states(now)
            if sent is not None:
                last_sent = sent
            self._publish_brakes()
            self._publish_diagnostics()
            if time.monotonic() - peers_checked > 0.2:   # a graph query: not every step
                peers, peers_checked = self._peers(), time.monotonic()
                if self.locked and not peers:
                    self.locked, self._unlocked_at = False, last_sent
                    log.warn("fast mode: the controller left; running at real time")
            if self.locked and sent is not None:
                if not self._wait_for_answer(executor, sent):
                    self.locked, self._unlocked_at = False, sent
                    log.warn(f"fast mode: no answer to joint_states {sent * 1e-9:.3f} s within "
                             f"{self._lockstep_timeout:g} s wall; running at real time until the "
                             "controller answers again")
                if clock_due:
                    self._publish_clock(now)
                wall0, sim0 = time.monotonic(), now
            else:
                # Real time (or fast mode with nobody answering): pace by the wall clock,
                # serving callbacks while waiting.
                if clock_due:
                    # Fast mode, not in lock-step: /clock 1 ns behind the joint_states just sent.
                    # A command the controller repeats on its clock (stamped with it) then cannot
                    # pass for an answer to them, and lock-step starts only once the controller
                    # really answers joint_states (a restarted controller whose joint_states
                    # reader had not matched yet was taken for one that answers).
                    self._publish_clock(now - 1 if self.fast else now)
                due = wall0 + (now - sim0) * 1e-9
                executor.spin_once(timeout_sec=0.0)
                while (left := due - time.monotonic()) > 0 and not self._stop.is_set():
                    executor.spin_once(timeout_sec=min(left, 0.1))
                if time.monotonic() - due > 0.1:
                    # Far behind (an overloaded machine, a stopped process): drop the backlog
                    # instead of racing to catch up; the stamps keep to the clock. Whole
                    # periods of both joint_states and /clock are dropped, so that the stamps
                    # stay on their grids.
                    grid = math.lcm(self._steps_per_msg, self._steps_per_clock) * self._dt_ns
                    lag = -(-int((time.monotonic() - due) * 1e9) // grid) * grid
                    if not self.fast:
                        self._epoch_ns += lag
                        log.warn(f"real time: {lag * 1e-6:.0f} ms behind the clock (the machine stalled); "
                                 f"skipping {lag // self._js_period_ns} joint_states periods")
                    wall0, sim0 = time.monotonic(), now + (0 if self.fast else lag)

    def _wait_for_answer(self, executor, sent: int) -> bool:
        """Serve callbacks until both answers to joint_states ``sent`` are in (False: timed out)."""
        deadline = time.monotonic() + self._lockstep_timeout
        while not self._answered(sent):
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            # short waits: control returns to Python, so SIGINT/SIGTERM are handled promptly
            executor.spin_once(timeout_sec=min(left, 0.1))
            if self._stop.is_set():
                break
        return True

    def _publish_clock(self, now: int) -> None:
        c = Clock()
        ns_to_stamp(now, c.clock)
        self._clock_pub.publish(c)

    def _publish_joint_states(self, now: int):
        """Publish this step's joint_states (or a delayed one); returns the stamp sent or None."""
        pos, vel = self.plant.measure()
        apos, avel = self.plant.measure_azimuth()
        msg = JointState()
        ns_to_stamp(now, msg.header.stamp)
        msg.name = self._joint_names
        msg.position = [*(float(x) for x in pos), apos]
        msg.velocity = [*(float(x) for x in vel), avel]
        if self._dropout:
            self._pending.clear()
            return None
        if self._loss > 0.0 and self._rng.random() < self._loss:
            msg = None
        if self._delay_ns > 0:
            if msg is not None:
                self._pending.append((now + self._delay_ns, msg))
            msg = None
            if self._pending and self._pending[0][0] <= now:
                msg = self._pending.popleft()[1]
        if msg is None:
            return None
        self._js_pub.publish(msg)
        wall = time.monotonic()     # the largest wall-clock gap between two publications
        if self._published_at is not None and not self.fast:
            self._publish_gap = max(self._publish_gap, wall - self._published_at)
        self._published_at = wall
        return stamp_to_ns(msg.header.stamp)

    def _publish_brakes(self, force: bool = False) -> None:
        # on change, as the hardware node: the topic is latched, and each of its readers (the
        # controller, the sequencer) pays a callback for every message
        state = self.plant.brake_state()
        if force or state != self._last_brakes:
            msg = Brakes()
            ns_to_stamp(self._now_ns(), msg.header.stamp)
            msg.name = list(state)
            msg.engaged = [bool(v) for v in state.values()]
            self._brake_pub.publish(msg)
            self._last_brakes = state

    def _publish_diagnostics(self) -> None:
        problems = self.plant.diagnostics()
        if problems == self._last_diag and self._step % 1000 and not self._diag_now:
            return
        self._diag_now = False
        if problems != self._last_diag:
            for p in problems:
                self.get_logger().error(f"plant: {p}")
        self._last_diag = problems
        arr = DiagnosticArray()
        ns_to_stamp(self._now_ns(), arr.header.stamp)
        st = DiagnosticStatus(name="gravsnake/sim", hardware_id=self.desc.name)
        st.level = DiagnosticStatus.ERROR if problems else DiagnosticStatus.OK
        st.message = "; ".join(problems) if problems else "ok"
        st.values = [KeyValue(key="sim_time", value=f"{self._step * self._dt_ns * 1e-9:.3f}"),
                     KeyValue(key="publish_gap", value=f"{self._publish_gap:.4f}")]
        arr.status = [st, diagnostic_status(
            "gravsnake/sim: actuator writers", self._writers_problem,
            {t: ", ".join(w) or "none" for t, w in self._writers.items()}, self.desc.name)]
        self._diag_pub.publish(arr)

    def stop(self) -> None:
        self._stop.set()


def _run_until_signal(node: SimNode, executor) -> None:
    """Run the loop until SIGINT or SIGTERM, which only set the stop flag here.

    A handler that raises (run_node's KeyboardInterrupt) could fire inside a callback the
    EventsExecutor runs from C++, which logs a FATAL callback exception with a traceback;
    the loop checks the flag between steps (and every 0.1 s while it waits) instead.
    """
    got = []

    def handler(signum, frame):
        got.append(signum)
        node.stop()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    # a signal that came between start-up and here went to run_node's handler
    got.extend(stop_signals())
    if got:
        node.stop()
    node.run(executor)
    if got:
        node.get_logger().info(f"{signal.Signals(got[0]).name}: simulation stopped at sim time "
                               f"{node._step * node._dt_ns * 1e-9:.3f} s")


def main(args=None) -> int:
    return run_node(SimNode, args=args, run=_run_until_signal)


if __name__ == "__main__":
    raise SystemExit(main())
