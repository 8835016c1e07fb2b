"""The controller: the only writer of the actuator topics, so every interlock lives here.

``ros2 run gravsnake controller``

* Subscribes ``/joint_states`` and ``/brakes/state``.
* Publishes ``/tilt/setpoint`` and ``/brakes/command``, answering every joint_states message
  (stamped with that message's time) and repeating them at ``command_rate`` when joint_states
  stop, because the drive and the fail-safe brakes treat silence as loss of command.
* Serves ``/controller/move_link`` (gravsnake_interfaces/action/MoveLink) and
  ``/controller/set_brakes`` (gravsnake_interfaces/action/SetBrakes: answers once
  ``/brakes/state`` confirms).

Interlocks: at most one passive joint released; no release unless the tilt is 0 and
joint_states are fresh; the tilt setpoint never exceeds ``tilt_limit``; every brake engaged
whenever no move runs (a released brake is a lease of ``release_timeout`` for the
sequencer's settle/lock steps); stale joint_states, a cancel, an error or shutdown end in
the safe state: tilt 0, brakes engaged.

The law is in :mod:`gravsnake_control.law`, one move's logic in :mod:`gravsnake_control.move`.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import math
import multiprocessing
import signal
import time

from rcl_interfaces.msg import ParameterType, SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import JointState

from gravsnake_control import move as mv
from gravsnake_control.description import DescriptionError, load_description
from gravsnake_control.approach import LAWS, PreciseLinkMove, move_class
from gravsnake_control.law import Gains
from gravsnake_control.model import reduced_parameters
from gravsnake_control.ros_util import (
    BRAKES_COMMAND, BRAKES_STATE, CONTROL_QOS, CONTROLLER_MOVE, CONTROLLER_SET_BRAKES,
    JOINT_STATES, JOINT_STATES_READER_QOS, LATCHED_QOS, TILT_SETPOINT, Since, float_param, other_param, run_node,
    stamp_to_ns,
)
from gravsnake_interfaces.action import MoveLink, SetBrakes
from gravsnake_interfaces.msg import Brakes, Outcome, TiltSetpoint

DEG = math.pi / 180.0
GAIN_PARAMS = ("k", "k1", "k2", "tf1")


class ControllerNode(Node):
    """Runs the Roy-Asada law on each joint_states message of the moving joint."""

    def __init__(self, **kwargs):
        super().__init__("controller", **kwargs)
        other_param(self, "robot_description", "prototype", ParameterType.PARAMETER_STRING,
                    "Robot description: a name in config/ (prototype, long_arm) or a YAML path",
                    read_only=True)
        try:
            self.desc = load_description(self.get_parameter("robot_description").value)
        except DescriptionError as e:
            raise RuntimeError(str(e)) from None
        tilt = self.desc.links[0]
        self._servo_reach = min(-tilt.lower, tilt.upper)
        float_param(self, "k", 12.0, "Scale factor of law (11)/(22): |sin tilt| <= 1/k, so k bounds "
                    "the tilt. Must be at least 1", 1.0, 1e4)
        float_param(self, "k1", 1.2, "Stiffness gain (the virtual spring is k1/k). Must be > 0", 0.0, 100.0)
        float_param(self, "k2", 0.2, "Damping gain, s (the virtual damper is k2/k). Must be > 0", 0.0, 100.0)
        float_param(self, "tf1", 0.0, "Duration of the sigmoidal reference (21), s; 0 = step "
                    "reference (law (11))", 0.0, 600.0)
        float_param(self, "tilt_limit", 1.5 * DEG, "Largest tilt setpoint, rad (default 1.5 deg); "
                    f"at most the servo's reach {self._servo_reach:.4f} rad", 0.0, math.pi / 2)
        float_param(self, "position_tolerance", 1.0 * DEG, "A move has arrived within this, rad (the paper's law leaves about 0.5 deg to friction)",
                    1e-5, 0.5)
        float_param(self, "velocity_tolerance", 0.5 * DEG, "... and below this speed, rad/s",
                    1e-5, 1.0)
        float_param(self, "settle_time", 0.3, "... for this long, s", 0.0, 10.0)
        float_param(self, "rest_time", 2.0, "At rest outside the tolerance this long: the move ends "
                    "there (reported as GOAL_TOLERANCE_VIOLATED), s", 0.1, 60.0)
        float_param(self, "move_timeout", 120.0, "Longest move, s (0 = none)", 0.0, 3600.0)
        float_param(self, "joint_state_timeout", 0.05, "joint_states older than this during a move "
                    "-> tilt 0, brakes on, goal aborted, s", 0.001, 5.0)
        float_param(self, "command_rate", 50.0, "Repeat rate of the commands when joint_states "
                    "stop, Hz", 1.0, 1000.0, read_only=True)
        float_param(self, "brake_timeout", 1.0, "Wait this long for /brakes/state to confirm, s",
                    0.01, 30.0)
        float_param(self, "release_timeout", 30.0, "A released brake with no move running is "
                    "engaged again after this long (on the node clock and the wall clock both), s", 0.1, 3600.0)
        float_param(self, "tilt_return_rate", 0.05, "Rate at which the tilt returns to 0 after a move "
                    "or a cancel, rad/s", 1e-3, 3.0)
        float_param(self, "escape_angle", 5.0 * DEG, "Starts closer than this to a gravity-free "
                    "direction (sin th ~ 0, e.g. folded) begin with an escape phase, rad", 0.0, 0.5)
        float_param(self, "slip_tolerance", 1.0 * DEG, "A locked joint that moves more than this "
                    "during a move has a slipping brake: the move ends in the safe state, rad",
                    0.1 * DEG, 0.5)
        other_param(self, "law", "paper", ParameterType.PARAMETER_STRING,
                    "Law of a move whose goal names none: 'paper' (Roy and Asada's (11)/(22), "
                    "unchanged) or 'precise' (ends within one encoder count: docs/precision.md)",
                    constraints="paper | precise")
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._parameters_set)

        # One thread (rclpy's EventsExecutor) runs every callback: no locks. The slow
        # callbacks (the MoveLink and SetBrakes actions) are coroutines that await futures.
        self._tilt_limit = self._p("tilt_limit")   # read on every message: cached
        self._slip_tolerance = self._p("slip_tolerance")
        self._index = {n: i for i, n in enumerate(self.desc.joint_names)}
        self._passive = self.desc.passive_joint_names
        self._js_names: list[str] | None = None
        self._js_map: list[int] | None = None
        self._positions = [math.nan] * self.desc.n
        self._velocities = [0.0] * self.desc.n
        self._js_stamp = -1          # ns, from the message
        self._js_received = None     # node clock ns at reception
        self._brake_cmd = {j: True for j in self._passive}
        self._brake_state: dict[str, bool] = {}
        self._released_since = None
        self._tilt = (0.0, 0.0, 0.0)
        self._move: mv.LinkMove | None = None
        self._locked_at: dict[str, float] = {}     # the locked joints' positions at the move's start
        self._move_done: Future | None = None
        self._goal_handle = None
        self._feedback_due = 0.0
        self._brake_waiters: list[tuple[Future, int]] = []   # (future, deadline ns)
        self._busy = False
        self._admissions: list[_Admission] = []   # goals being admitted in the worker
        self._pool = _start_pool()
        self._last_cmd_ns: int | None = None   # node clock when the last command went out
        self._say_now = False         # a safety change: publish at this tick

        self._tilt_msg = TiltSetpoint()
        self._brake_msg = Brakes(name=list(self._passive))
        self._tilt_pub = self.create_publisher(TiltSetpoint, TILT_SETPOINT, CONTROL_QOS)
        self._brake_pub = self.create_publisher(Brakes, BRAKES_COMMAND, CONTROL_QOS)
        self.create_subscription(JointState, JOINT_STATES, self._on_joint_states, JOINT_STATES_READER_QOS)
        self.create_subscription(Brakes, BRAKES_STATE, self._on_brake_state, LATCHED_QOS)
        # The repeat timer ticks on the steady clock (not on /clock's 10 ms steps); whether a
        # repeat is due, and every age (joint_states, brake timeouts), is on the node's clock.
        self._repeat_ns = int(0.95e9 / self.get_parameter("command_rate").value)  # tick jitter
        self.create_timer(1.0 / self.get_parameter("command_rate").value, self._on_timer,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._brake_action = ActionServer(
            self, SetBrakes, CONTROLLER_SET_BRAKES, execute_callback=self._on_set_brakes,
            goal_callback=lambda goal: GoalResponse.ACCEPT,
            # A brake change cannot be taken back half-way; ask for the opposite instead.
            cancel_callback=lambda goal_handle: CancelResponse.REJECT)
        self._action = ActionServer(
            self, MoveLink, CONTROLLER_MOVE, execute_callback=self._execute,
            goal_callback=self._on_goal, cancel_callback=self._on_cancel)
        self.get_logger().info(
            f"controller for '{self.desc.name}' ready: k={self._p('k'):g} k1={self._p('k1'):g} "
            f"k2={self._p('k2'):g} tf1={self._p('tf1'):g} tilt_limit={self._p('tilt_limit') / DEG:.2f} deg")

    def _p(self, name):
        return self.get_parameter(name).value

    # ---------------------------------------------------------------- parameters
    def _validate_parameters(self, params) -> SetParametersResult:
        for p in params:
            v = p.value
            if p.type_ == p.Type.DOUBLE and not math.isfinite(v):
                return SetParametersResult(successful=False,
                                           reason=f"Parameter '{p.name}' with the value {v} must be finite")
            if p.name == "k" and v < 1.0:
                return SetParametersResult(successful=False, reason=(
                    f"Parameter 'k' with the value {v} must be at least 1 (|sin tilt| <= 1/k)"))
            if p.name == "law" and v not in LAWS:
                return SetParametersResult(successful=False, reason=(
                    f"Parameter 'law' with the value '{v}' must be one of {sorted(LAWS)}"))
            if p.name in ("k1", "k2") and v <= 0.0:
                return SetParametersResult(successful=False, reason=(
                    f"Parameter '{p.name}' with the value {v} must be greater than 0"))
            if p.name == "tilt_limit" and not 0.0 < v <= self._servo_reach:
                return SetParametersResult(successful=False, reason=(
                    f"Parameter 'tilt_limit' with the value {v} rad ({v / DEG:.2f} deg) must be in "
                    f"(0, {self._servo_reach:.4f}] rad: the tilt servo cannot reach beyond "
                    f"{self._servo_reach / DEG:.2f} deg"))
        return SetParametersResult(successful=True)

    def _parameters_set(self, params) -> None:
        self._tilt_limit = self._p("tilt_limit")
        self._slip_tolerance = self._p("slip_tolerance")
        move = self._move
        changed = ", ".join(f"{p.name} = {p.value:g}" for p in params if p.type_ == p.Type.DOUBLE)
        if move is not None and move.phase != "DONE" and changed:
            g = move.spec.gains
            note = ""
            if any(p.name == "tilt_limit" for p in params) and self._tilt_limit < move.spec.tilt_limit:
                note = (f"; the lower tilt_limit {self._tilt_limit / DEG:.2f} deg already bounds "
                        "the published setpoint")
            self.get_logger().info(
                f"{changed} applies from the next move; the running move of {move.spec.joint} keeps "
                f"k={g.k:g} k1={g.k1:g} k2={g.k2:g} tf1={g.tf1:g} and tilt_limit "
                f"{move.spec.tilt_limit / DEG:.2f} deg{note}")
        elif self._admissions and changed:
            self.get_logger().info(f"{changed} applies from the next move; the move of "
                                   f"{self._admissions[0].joint} being admitted keeps the values it was "
                                   "sent with")
        elif changed:
            self.get_logger().info(f"{changed}")

    # ------------------------------------------------------------ the hot path
    def _on_joint_states(self, msg: JointState) -> None:
        if msg.name != self._js_names:
            self._map_names(msg)
        if self._js_map is None or len(msg.position) != len(msg.name):
            return
        pos, vel, m = msg.position, msg.velocity, self._js_map
        has_vel = len(vel) == len(msg.name)
        for k, i in enumerate(m):
            if i >= 0:
                self._positions[i] = pos[k]
                self._velocities[i] = vel[k] if has_vel else 0.0
        stamp = stamp_to_ns(msg.header.stamp)
        self._js_stamp = stamp
        self._js_received = self._last_cmd_ns = self.get_clock().now().nanoseconds
        move = self._move
        if move is not None and move.phase != "DONE":
            i = self._index[move.spec.joint]
            x = self._positions[i]
            v = self._velocities[i]
            slip = self._slipped()
            if slip:
                self._abort_for_slip(move, stamp, *slip)
            elif math.isfinite(x) and math.isfinite(v):
                out = move.update(stamp * 1e-9, x, v)
                self._tilt = (out.theta1d, out.dtheta1d, out.ddtheta1d)
                if move.arrived and not self._brake_cmd[move.spec.joint]:
                    # At rest at the target: lock it now, while the tilt still holds it, and
                    # only then let the tilt return to 0 (gravity off).
                    self._brake_cmd[move.spec.joint] = True
            if move.phase == "DONE":
                self._end_move(move)
            elif self._goal_handle is not None and stamp * 1e-9 >= self._feedback_due:
                self._feedback_due = stamp * 1e-9 + 0.1
                self._publish_feedback(move)
        self._publish(stamp)

    def _slipped(self):
        """(joint, drift) of the locked joint that moved most beyond slip_tolerance, or None."""
        worst = None
        for j, ref in self._locked_at.items():
            d = self._positions[self._index[j]] - ref
            if abs(d) > self._slip_tolerance and (worst is None or abs(d) > abs(worst[1])):
                worst = (j, d)
        return worst

    def _abort_for_slip(self, move: mv.LinkMove, stamp: int, joint: str, drift: float) -> None:
        msg = (f"{joint}'s brake slipped {drift / DEG:+.3f} deg (slip_tolerance "
               f"{self._slip_tolerance / DEG:.2f} deg) during the move of {move.spec.joint}, at "
               f"{move.angle / DEG:.3f} deg: tilt 0, brakes engaged")
        self.get_logger().error(msg)
        self._safe_state()
        move.abort(stamp * 1e-9, mv.BRAKE_FAULT, msg)
        self._end_move(move)

    def _map_names(self, msg: JointState) -> None:
        self._js_names = list(msg.name)
        missing = [n for n in self.desc.joint_names if n not in msg.name]
        if missing:
            self.get_logger().error(f"joint_states lacks {missing}; ignoring it",
                                    throttle_duration_sec=2.0)
            self._js_map = None
            return
        self._js_map = [self._index.get(n, -1) for n in msg.name]

    def _publish(self, stamp: int) -> None:
        """Publish the tilt setpoint and the brake command; the last interlocks apply here."""
        limit = self._tilt_limit
        pos, vel, acc = self._tilt
        if not (math.isfinite(pos) and math.isfinite(vel) and math.isfinite(acc)):
            pos, vel, acc = 0.0, 0.0, 0.0
        if abs(pos) >= limit:
            pos, vel, acc = math.copysign(limit, pos), 0.0, 0.0
        # one message object each, reused: publish() serialises at the call
        t, b = self._tilt_msg, self._brake_msg
        sec, nsec = divmod(stamp, 1_000_000_000)
        t.header.stamp.sec = b.header.stamp.sec = sec
        t.header.stamp.nanosec = b.header.stamp.nanosec = nsec
        t.position, t.velocity, t.acceleration = pos, vel, acc
        b.engaged = [self._brake_cmd[j] for j in self._passive]
        self._brake_pub.publish(b)
        self._tilt_pub.publish(t)

    def _on_brake_state(self, msg: Brakes) -> None:
        self._brake_state.update(zip(msg.name, (bool(e) for e in msg.engaged)))
        self._check_brake_waiters()

    def _check_brake_waiters(self) -> None:
        """Answer the set_brakes requests that /brakes/state now confirms or that timed out."""
        if not self._brake_waiters:
            return
        now = self.get_clock().now().nanoseconds
        confirmed = all(self._brake_state.get(j) == e for j, e in self._brake_cmd.items())
        keep = []
        for fut, deadline in self._brake_waiters:
            if confirmed:
                fut.set_result(True)
            elif now > deadline:
                fut.set_result(False)
            else:
                keep.append((fut, deadline))
        self._brake_waiters = keep

    def _on_timer(self) -> None:
        self._check_brake_waiters()
        self._poll_admissions()
        now = self.get_clock().now().nanoseconds
        stale = self._js_received is None or now - self._js_received > self._p("joint_state_timeout") * 1e9
        move = self._move
        if stale and move is not None and move.phase != "DONE":
            age = "never received" if self._js_received is None else \
                f"last {(now - self._js_received) * 1e-9:.3f} s ago"
            self.get_logger().error(f"joint_states stale ({age}) during the move of "
                                    f"{move.spec.joint}: tilt 0, brakes engaged, goal aborted")
            self._safe_state()
            t_abort = (self._js_stamp if move.started else now) * 1e-9
            move.abort(t_abort, mv.STALE_JOINT_STATES,
                       f"joint_states stopped ({age}, joint_state_timeout "
                       f"{self._p('joint_state_timeout'):g} s) with {move.spec.joint} at "
                       f"{move.angle / DEG:.3f} deg: tilt 0, brakes engaged")
            self._end_move(move)
            self._say_now = True              # say it now, not at the next repeat
        elif stale and any(not e for e in self._brake_cmd.values()):
            self.get_logger().error("joint_states stale with a brake released: engaging all brakes")
            self._safe_state()
            self._say_now = True
        if (self._released_since is not None and (move is None or move.phase == "DONE")
                and self._released_since.passed(now, self._p("release_timeout"))):
            self.get_logger().warn(f"released brake not used for {self._p('release_timeout'):g} s: "
                                   "engaging all brakes")
            self._safe_state()
            self._say_now = True
        # Keep the drive and the brakes hearing from us when joint_states are silent: a command
        # whenever a period of the node's clock passed without one.
        # Silence is measured on the node's clock: under use_sim_time a lock-stepped simulator
        # that is merely slow stops its clock too, and a repeat (which restarts the drive's
        # setpoint segment) would make the run depend on the machine's load.
        if self._say_now or self._last_cmd_ns is None or now - self._last_cmd_ns >= self._repeat_ns:
            # Stamped with the clock (simulated time under use_sim_time), so a simulator that
            # still runs takes the command as fresh.
            self._publish(max(self._js_stamp, now))
            self._last_cmd_ns = now
        self._say_now = False

    def _safe_state(self) -> None:
        """Tilt 0 and every brake engaged (call with the lock held)."""
        self._tilt = (0.0, 0.0, 0.0)
        for j in self._brake_cmd:
            self._brake_cmd[j] = True
        self._released_since = None

    def safe_shutdown(self) -> None:
        """On the way out: command the safe state once more while the publishers still work."""
        move = self._move
        if move is not None and move.phase != "DONE":
            move.abort(move.last, mv.CANCELED, "controller shut down")
            self._end_move(move)
        self._safe_state()
        self._publish(max(self._js_stamp, self.get_clock().now().nanoseconds))
        if self._pool is not None:
            _stop_pool(self._pool)
            self._pool = None

    def _end_move(self, move: mv.LinkMove) -> None:
        """A move reached DONE: after a success its brake is already locked (at arrival); a failure ends in the safe state."""
        if move.result is None or not move.result.success:
            self._safe_state()
        else:
            now = self.get_clock().now().nanoseconds
            self._released_since = Since(now)
        if self._move_done is not None and not self._move_done.done():
            self._move_done.set_result(True)

    # ------------------------------------------------------------------ brakes
    async def _on_set_brakes(self, goal_handle) -> SetBrakes.Result:
        request = goal_handle.request
        response = SetBrakes.Result()
        ok, code, message = self._change_brakes(request)
        if ok:
            timeout = request.timeout or self._p("brake_timeout")
            fut = Future()
            self._brake_waiters.append((fut, self.get_clock().now().nanoseconds + int(timeout * 1e9)))
            self._check_brake_waiters()
            if await fut:
                message = "confirmed: " + ", ".join(
                    f"{j} {'engaged' if e else 'released'}" for j, e in self._brake_cmd.items())
            else:
                wanted = dict(self._brake_cmd)
                wrong = [j for j, e in wanted.items() if self._brake_state.get(j) != e]
                self._safe_state()
                ok, code = False, Outcome.BRAKE_FAULT
                message = (f"/brakes/state did not confirm within {timeout:g} s: " + ", ".join(
                    f"{j} commanded {'engaged' if wanted[j] else 'released'} but "
                    f"{_brake_word(self._brake_state.get(j))}" for j in wrong)
                    + "; all brakes commanded engaged")
        response.success = ok
        response.outcome = Outcome(code=code, message=message)
        response.state.name = list(self._brake_state)
        response.state.engaged = list(self._brake_state.values())
        if ok:
            self.get_logger().info(f"set_brakes: {message}")
        else:
            self.get_logger().error(f"set_brakes: {message}")
        goal_handle.succeed() if ok else goal_handle.abort()
        return response

    def _stop_move_for_brake(self, why: str) -> None:
        """The moving link's brake was engaged by request: end the move (tilt ramps to 0)."""
        move = self._move
        if move is not None and move.phase not in ("STOPPING", "DONE"):
            self.get_logger().warn(f"{why}: stopping the move of {move.spec.joint}")
            move.stop(move.last, mv.NOT_SAFE, f"{why} at {move.angle / DEG:.3f} deg")

    def _change_brakes(self, request) -> tuple[bool, int, str]:
        if request.engage_all:
            if self._move is not None and self._move.phase != "DONE":
                # brakes now; the tilt ramps to 0 with the move's stop (no step to 0)
                self._stop_move_for_brake("set_brakes engaged every brake during the move")
                self._brake_cmd = {j: True for j in self._brake_cmd}
                self._released_since = None
            else:
                self._safe_state()
            return True, Outcome.SUCCESSFUL, "engage all"
        if len(request.name) != len(request.engaged) or not request.name:
            return False, Outcome.INVALID_GOAL, (
                f"give one engaged flag per joint name ({len(request.name)} names, "
                f"{len(request.engaged)} flags), or engage_all")
        unknown = [n for n in request.name if n not in self._brake_cmd]
        if unknown:
            return False, Outcome.INVALID_JOINTS, (
                f"unknown joint(s) {unknown}; the braked joints are {self._passive}")
        if not (request.timeout == 0 or (math.isfinite(request.timeout) and request.timeout > 0)):
            return False, Outcome.INVALID_GOAL, f"timeout {request.timeout} must be positive or 0"
        wanted = dict(self._brake_cmd)
        wanted.update(zip(request.name, (bool(e) for e in request.engaged)))
        released = [j for j, e in wanted.items() if not e]
        newly = [j for j in released if self._brake_cmd[j]]
        if len(released) > 1:
            return False, Outcome.NOT_SAFE, (
                f"at most one passive joint may be released at a time; asked for {released}")
        if newly:
            now = self.get_clock().now().nanoseconds
            if self._js_received is None or now - self._js_received > self._p("joint_state_timeout") * 1e9:
                return False, Outcome.STALE_JOINT_STATES, "joint_states are not fresh: no release"
            if self._move is not None and self._move.phase != "DONE":
                return False, Outcome.BUSY, f"a move of {self._move.spec.joint} is running"
            if self._admissions:
                return False, Outcome.BUSY, f"a move of {self._admissions[0].joint} is being admitted"
            if abs(self._tilt[0]) > 1e-9:
                return False, Outcome.NOT_SAFE, (
                    f"tilt setpoint is {self._tilt[0] / DEG:.3f} deg, not 0: no release")
            self._released_since = Since(now)
        move = self._move
        if move is not None and move.phase != "DONE" and wanted.get(move.spec.joint):
            self._stop_move_for_brake(f"set_brakes engaged {move.spec.joint}'s brake during the move")
        self._brake_cmd = wanted
        if not released:
            self._released_since = None
        return True, Outcome.SUCCESSFUL, ", ".join(
            f"{j} {'engage' if e else 'release'}" for j, e in zip(request.name, request.engaged))

    # ------------------------------------------------------------------ action
    def _on_goal(self, goal: MoveLink.Goal) -> GoalResponse:
        if self._busy:
            self.get_logger().warn(f"rejecting MoveLink goal for {goal.joint}: busy with another goal")
            return GoalResponse.REJECT
        self._busy = True
        return GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle) -> CancelResponse:
        move = self._move
        if move is not None and move.phase not in ("STOPPING", "DONE"):
            # Brake first (it stops the link), then the tilt returns to 0 within the servo's limits.
            self._brake_cmd[move.spec.joint] = True
            move.stop(move.last, mv.CANCELED, f"canceled at {move.angle / DEG:.3f} deg")
        return CancelResponse.ACCEPT

    def _publish_feedback(self, move: mv.LinkMove) -> None:
        fb = MoveLink.Feedback()
        fb.phase = move.phase
        fb.angle, fb.velocity = move.angle, move.velocity
        fb.reference = move.reference if math.isfinite(move.reference) else move.spec.start
        fb.tilt, fb.elapsed = move.tilt, move.elapsed
        self._goal_handle.publish_feedback(fb)

    async def _execute(self, goal_handle) -> MoveLink.Result:
        goal = goal_handle.request
        result = MoveLink.Result()
        try:
            move = await self._admit_async(goal, goal_handle)
            spec = move.spec
            if goal_handle.is_cancel_requested:      # canceled while being admitted
                result.outcome = Outcome(code=mv.CANCELED, message="canceled before the move started")
                i = self._index[goal.joint]
                result.final_angle = float(self._positions[i])
                result.final_error = float(self._positions[i] - goal.target)
                goal_handle.canceled()
                return result
            self._move_done = Future()
            move.angle = spec.start           # its time starts with the first sample it acts on
            # where the locked joints are: a brake that lets one move (slip) ends the move
            self._locked_at = {j: self._positions[self._index[j]] for j in self._passive if j != spec.joint}
            self._move, self._goal_handle, self._feedback_due = move, goal_handle, 0.0
            self._released_since = None
            self.get_logger().info(
                f"moving {spec.joint} {spec.start / DEG:.2f} -> {spec.target / DEG:.2f} deg "
                f"(th {spec.th0 / DEG:.2f} -> {spec.thf / DEG:.2f} deg, A = {spec.A:.2f} s^-2) with "
                f"k={spec.gains.k:g} k1={spec.gains.k1:g} k2={spec.gains.k2:g} tf1={spec.gains.tf1:g}, "
                f"law '{type(move).__name__}'")
            await self._move_done
            res = move.result
            result.success = res.success
            result.outcome = Outcome(code=res.code, message=res.message)
            result.final_angle, result.final_error = res.final_angle, res.final_error
            result.max_tilt, result.elapsed = res.max_tilt, res.elapsed
            g = spec.gains
            result.k, result.k1, result.k2, result.tf1 = g.k, g.k1, g.k2, g.tf1
            summary = (f"move of {spec.joint}: {res.message or 'done'} (max tilt "
                       f"{res.max_tilt / DEG:.3f} deg, {res.elapsed:.2f} s)")
            if res.success:
                self.get_logger().info(summary)
            else:
                self.get_logger().warn(summary)
            if res.code == mv.CANCELED and goal_handle.is_cancel_requested:
                goal_handle.canceled()
            elif res.success:
                goal_handle.succeed()
            else:
                goal_handle.abort()
            return result
        except mv.GoalRejected as e:
            self.get_logger().warn(f"MoveLink goal for '{goal.joint}' refused: {e}")
            result.success = False
            result.outcome = Outcome(code=e.code, message=str(e))
            i = self._index.get(goal.joint)
            if i is not None:
                result.final_angle = float(self._positions[i])
                result.final_error = float(self._positions[i] - goal.target)
            goal_handle.abort()
            return result
        except Exception as e:  # noqa: BLE001 - never leave a goal unanswered or the arm unsafe
            self.get_logger().error(f"MoveLink failed: {type(e).__name__}: {e}; safe state")
            self._safe_state()
            result.success = False
            result.outcome = Outcome(code=Outcome.INTERNAL_ERROR, message=f"{type(e).__name__}: {e}")
            goal_handle.abort()
            return result
        finally:
            if self._move is not None and self._move.phase != "DONE":
                self._move.abort(self._move.last, mv.INTERNAL_ERROR, "the move's goal ended")
                self._safe_state()
            self._move, self._goal_handle, self._busy = None, None, False

    async def _admit_async(self, goal: MoveLink.Goal, goal_handle=None) -> mv.LinkMove:
        """Admission without blocking the executor: the cheap checks here, the law's in a worker.

        :func:`gravsnake_control.move.admit` (the Lyapunov certificate, auto_k's bisection of
        nominal simulations) takes 30 ms to 2 s; run on this thread it would silence the
        commands (the drive's and the brakes' watchdogs trip) and make joint_states look
        stale to ourselves. It runs in a worker process; the cheap checks are repeated when
        it answers, since brakes or joint_states may have changed meanwhile. Meanwhile the
        goal's feedback says ADMISSION at 10 Hz (wall clock), so that a client watching for a
        silent controller can tell a slow admission from a dead controller.
        """
        args, kwargs = self._admission(goal)
        law = (goal.law or self._p("law"), self.desc.encoder.resolution)
        if self._pool is None:
            return _make_move(args, kwargs, *law)
        fut = Future()
        try:
            self._admissions.append(_Admission(self._pool.submit(_admit_in_worker, args, kwargs, *law),
                                               fut, goal_handle, goal.joint))
        except (RuntimeError, cf.BrokenExecutor) as e:   # the pool is gone: admit here, once
            self.get_logger().error(f"admission worker unavailable ({e}); admitting in the "
                                    "executor thread")
            self._pool = _start_pool()
            return _make_move(args, kwargs, *law)
        out = await fut
        if out[0] == "rejected":
            raise mv.GoalRejected(out[1], out[2])
        if out[0] == "error":
            raise RuntimeError(f"admission failed: {out[1]}")
        self._admission(goal)            # still released, fresh joint_states, ...: or GoalRejected
        return out[1]

    def _poll_admissions(self) -> None:
        if not self._admissions:
            return
        keep = []
        for a in self._admissions:
            if not a.work.done():
                keep.append(a)
                now = time.monotonic()
                if a.goal_handle is not None and now - a.said >= 0.1:
                    a.said = now
                    i = self._index[a.joint]
                    a.goal_handle.publish_feedback(MoveLink.Feedback(
                        phase="ADMISSION", angle=float(self._positions[i]),
                        velocity=float(self._velocities[i]), reference=float(self._positions[i])))
                continue
            try:
                a.answer.set_result(a.work.result())
            except Exception as e:  # noqa: BLE001 - a broken worker: the goal fails, cleanly
                a.answer.set_result(("error", f"{type(e).__name__}: {e}"))
                self._pool = _start_pool()
        self._admissions = keep

    def _admission(self, goal: MoveLink.Goal) -> tuple[tuple, dict]:
        """Validate a goal against the robot and the brakes; mv.admit's arguments, or GoalRejected."""
        joint = goal.joint
        if joint not in self._brake_cmd:
            raise mv.GoalRejected(mv.INVALID_JOINTS, (
                f"unknown joint '{joint}'; the passive joints are {self._passive}"))
        for name in ("target", "duration", "position_tolerance", "velocity_tolerance", "timeout",
                     "k", "k1", "k2"):
            v = getattr(goal, name, 0.0)
            if not math.isfinite(v) or (name != "target" and v < 0):
                raise mv.GoalRejected(mv.INVALID_GOAL, f"goal {name} {v} must be a finite number"
                                      + ("" if name == "target" else " >= 0"))
        link = self.desc.links[self._index[joint]]
        if not link.lower <= goal.target <= link.upper:
            raise mv.GoalRejected(mv.INVALID_GOAL, (
                f"target {goal.target / DEG:.2f} deg is outside {joint}'s limits "
                f"[{link.lower / DEG:.2f}, {link.upper / DEG:.2f}] deg"))
        if goal.reference not in (MoveLink.Goal.REFERENCE_STEP, MoveLink.Goal.REFERENCE_SIGMOID):
            raise mv.GoalRejected(mv.INVALID_GOAL, f"reference {goal.reference} must be 0 (step) or 1 (sigmoid)")
        if goal.law and goal.law not in LAWS:
            raise mv.GoalRejected(mv.INVALID_GOAL, f"law '{goal.law}' must be one of {sorted(LAWS)} "
                                  "(or empty for the parameter 'law')")
        now = self.get_clock().now().nanoseconds
        if self._js_received is None or now - self._js_received > self._p("joint_state_timeout") * 1e9:
            raise mv.GoalRejected(mv.STALE_JOINT_STATES, "joint_states are not arriving: cannot move")
        released = [j for j, e in self._brake_cmd.items() if not e]
        if released != [joint] or self._brake_state.get(joint) is not False:
            raise mv.GoalRejected(mv.NOT_READY, (
                f"{joint} must be the one released joint (commanded released: {released or 'none'}, "
                f"its brake reports {'released' if self._brake_state.get(joint) is False else 'engaged'}); "
                f"release it first with {CONTROLLER_SET_BRAKES}"))
        q = [self._positions[self._index[j]] for j in self._passive]
        if not all(math.isfinite(x) for x in q):
            raise mv.GoalRejected(mv.NOT_READY, "joint positions are not known yet")
        A, _alpha, offset = reduced_parameters(self.desc, q, joint)
        tf1 = self._p("tf1")
        if goal.reference == MoveLink.Goal.REFERENCE_SIGMOID:
            tf1 = goal.duration or tf1
            if tf1 <= 0:
                raise mv.GoalRejected(mv.INVALID_GOAL, "sigmoid reference needs a duration > 0 "
                                      "(goal duration or parameter tf1)")
        elif goal.reference == MoveLink.Goal.REFERENCE_STEP:
            tf1 = 0.0
        # the goal's own gains where given (0 = the node's parameter); mv.admit validates them
        gains = Gains(getattr(goal, "k", 0.0) or self._p("k"), getattr(goal, "k1", 0.0) or self._p("k1"),
                      getattr(goal, "k2", 0.0) or self._p("k2"), tf1)
        args = (joint, self._positions[self._index[joint]], goal.target, A, offset, gains,
                self._p("tilt_limit"), goal.auto_k)
        kwargs = dict(
            position_tolerance=goal.position_tolerance or self._p("position_tolerance"),
            velocity_tolerance=goal.velocity_tolerance or self._p("velocity_tolerance"),
            settle_time=self._p("settle_time"), rest_time=self._p("rest_time"),
            timeout=goal.timeout or self._p("move_timeout"),
            tilt_return_rate=self._p("tilt_return_rate"), escape_angle=self._p("escape_angle"))
        return args, kwargs


# ------------------------------------------------------------------ the admission worker
def _worker_init() -> None:
    # Ctrl-C reaches the whole process group: the worker leaves shutting down to the node.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _exit_with_parent()
    try:                      # admissions yield the CPU to the node's 1 kHz path
        import os
        os.nice(10)
    except OSError:
        pass
    from gravsnake_control import lyapunov  # noqa: F401 - import (numpy) ahead of the first goal


def _make_move(args: tuple, kwargs: dict, law: str, resolution: float) -> mv.LinkMove:
    """Admit (mv.admit) and build the move of the chosen law (the precise law's gain ladder is
    computed here, in the worker, too)."""
    spec = mv.admit(*args, **kwargs)
    cls = move_class(law)
    return cls(spec, resolution=resolution) if cls is PreciseLinkMove else cls(spec)


def _admit_in_worker(args: tuple, kwargs: dict, law: str, resolution: float) -> tuple:
    """The admission in the worker; the outcome as plain data (GoalRejected does not pickle back)."""
    try:
        return ("ok", _make_move(args, kwargs, law, resolution))
    except mv.GoalRejected as e:
        return ("rejected", e.code, str(e))
    except Exception as e:  # noqa: BLE001 - reported as the goal's INTERNAL_ERROR
        return ("error", f"{type(e).__name__}: {e}")


def _stop_pool(pool: cf.ProcessPoolExecutor) -> None:
    """End the worker now (an admission in progress is abandoned) and join it.

    ``shutdown(wait=False)`` is not enough: CPython's exit hook then writes to the pool's closed
    wake-up pipe and prints an OSError traceback.
    """
    for proc in list(getattr(pool, "_processes", {}).values()):   # no public way to stop it
        try:
            proc.terminate()
        except Exception:  # noqa: BLE001 - already gone
            pass
    try:
        pool.shutdown(wait=True, cancel_futures=True)
    except Exception:  # noqa: BLE001 - a broken pool is fine on the way out
        pass


def _exit_with_parent() -> None:
    """End this worker when the controller dies, even by SIGKILL (which runs no clean-up and
    left workers behind, 100 MiB each): the kernel's parent-death signal where there is one,
    and a watch on the parent's pid as well."""
    import os
    import threading
    parent = os.getppid()
    try:
        import ctypes
        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass

    def watch():
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=watch, daemon=True).start()


@dataclasses.dataclass
class _Admission:
    """A MoveLink goal whose admission runs in the worker process."""

    work: cf.Future          # the worker's answer
    answer: Future           # resolved with it on the executor's thread
    goal_handle: object      # for the ADMISSION feedback (None: nobody to tell)
    joint: str
    said: float = 0.0        # wall time of the last ADMISSION feedback


def _start_pool() -> cf.ProcessPoolExecutor | None:
    """One worker process, spawned (forking a process with DDS threads is unsafe), warmed up."""
    try:
        pool = cf.ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                      initializer=_worker_init)
        pool.submit(int)              # start it now, not at the first goal
        return pool
    except Exception:  # noqa: BLE001 - no worker: admission runs in the executor thread
        return None


def _brake_word(state) -> str:
    return {True: "is engaged", False: "is released", None: "reports nothing"}[state]


def main(args=None) -> int:
    # run_node: SIGINT/SIGTERM only set a flag (a raising handler would fire inside the
    # EventsExecutor's C++ callbacks); then safe_shutdown publishes tilt 0, brakes engaged.
    return run_node(ControllerNode, args=args, on_shutdown=lambda node: node.safe_shutdown())


if __name__ == "__main__":
    raise SystemExit(main())
