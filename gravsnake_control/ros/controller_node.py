"""The controller node: ROS messages in and out of :class:`gravsnake_control.core.controller.Controller`.

``ros2 run gravsnake controller``

* Subscribes ``/joint_states`` and ``/brakes/state``.
* Publishes ``/tilt/setpoint``, ``/brakes/command`` and ``/azimuth/setpoint``, stamped with the
  joint_states message they answer: under ``use_sim_time`` all three answer every message (a
  lock-stepped simulator waits for them); in real time the core picks what a message gets
  (:meth:`~gravsnake_control.core.controller.Controller.on_joint_states`). Repeated at
  ``command_rate`` when joint_states stop: the drives and the fail-safe brakes treat silence as loss.
* Serves ``/controller/move_link`` (MoveLink), ``/controller/set_brakes`` (SetBrakes, answered
  once ``/brakes/state`` confirms), ``/controller/rotate_azimuth`` (RotateAzimuth: module
  azimuth_action); watches the actuator topics' writers, on ``/diagnostics`` at 2 Hz.

Every interlock and domain decision is the core's (:mod:`gravsnake_control.core.controller`); this
node declares the parameters, converts messages, runs the actions and admits goals off its
thread (:class:`gravsnake_control.core.admission.AdmissionWorker`).
"""

from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import ParameterType, SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.task import Future
from sensor_msgs.msg import JointState

from gravsnake_control.core import controller as core
from gravsnake_control.core.admission import AdmissionWorker, answer, make_move
from gravsnake_control.ros.azimuth_action import AzimuthAction
from gravsnake_control.ros.cdr import JointStateReader, StampedTemplate
from gravsnake_control.core.controller import Controller, ControllerConfig, MoveGoal
from gravsnake_control.units import DEG
from gravsnake_control.robot.description import DescriptionError, load_description, typical_move
from gravsnake_control.errors import GoalRejected, OutcomeCode
from gravsnake_control.ros.ros_util import (
    BRAKES_COMMAND, BRAKES_STATE, CONTROL_QOS, CONTROLLER_MOVE, CONTROLLER_PREPARE, CONTROLLER_SET_BRAKES,
    HARDWARE_FAULT,
    JOINT_STATES, JOINT_STATES_READER_QOS, LATCHED_QOS, TILT_SETPOINT, TILT_WRITER_QOS, declare_settings, finish_goal, other_param, run_node, watch_writers)
from gravsnake_interfaces.action import MoveLink, SetBrakes
from gravsnake_interfaces.msg import Brakes, Outcome, TiltSetpoint
from gravsnake_interfaces.srv import PrepareMove


class ControllerNode(Node):
    """Runs the Roy-Asada law on each joint_states message of the moving joint."""

    def __init__(self, **kwargs):
        super().__init__("controller", **kwargs)
        other_param(self, "robot_description", "prototype", ParameterType.PARAMETER_STRING,
                    "Robot description: a name in config/ (prototype, long_arm) or a YAML path",
                    read_only=True)
        try:
            desc = load_description(self.get_parameter("robot_description").value)
        except DescriptionError as e:
            raise RuntimeError(str(e)) from None
        other_param(self, "answer_every_sample", False, ParameterType.PARAMETER_BOOL,
                    "Answer every joint_states sample with all three commands (always under use_sim_time: "
                    "a lock-stepped simulator waits for each answer); else what changed, and all at "
                    "command_rate", read_only=True)
        # every parameter from the core's one table (ControllerConfig): default, text, range
        declare_settings(self, core.PARAMETERS, ControllerConfig(), Controller(desc).parameter_range)
        every = self.get_parameter("use_sim_time").value or self.get_parameter("answer_every_sample").value
        config = ControllerConfig(**{p.name: self.get_parameter(p.name).value for p in core.PARAMETERS},
                                  answer_every_sample=every)
        self.core = Controller(desc, config, log=self.get_logger())
        self.desc = desc
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._parameters_set)

        # One thread (rclpy's EventsExecutor) runs every callback: no locks. The slow callbacks
        # (the actions) are coroutines that await futures.
        self._index = {n: i for i, n in enumerate(desc.joint_names)}
        self._ros_clock = self.get_clock()      # the node's one clock (ROS time), read per sample
        self._sim_time = bool(self.get_parameter("use_sim_time").value)   # as its TimeSource has it
        self._js = JointStateReader(desc.joint_names, desc.azimuth.joint)
        self._log_error = self.get_logger().error     # joint_states it cannot read (throttled)
        self._goal_handle = self._move_done = None
        self._brake_answers: dict[int, Future] = {}
        self._work = None                       # (cf.Future, Future) of the admission running
        self._worker = AdmissionWorker()
        other_param(self, "warm_up", True, ParameterType.PARAMETER_BOOL, "The admission worker admits one "
                    "typical move at start-up: the first admission imports scipy.ndimage and builds caches "
                    "(0.3-0.7 s) the first goal would wait for", read_only=True)
        if self.get_parameter("warm_up").value:
            q, joint, target = typical_move(desc)
            try:
                self._worker.submit(self.core.prepare(MoveGoal(joint, target, release=True), q))
            except GoalRejected:
                pass
        self._prepared = None                   # (AdmissionRequest, positions, cf.Future) asked ahead

        self._tilt_raw = StampedTemplate(serialize_message, deserialize_message, TiltSetpoint(),
                                         ("position", "velocity", "acceleration"))
        self._brake_raw: dict[tuple, StampedTemplate] = {}     # per engaged pattern
        self._tilt_pub = self.create_publisher(TiltSetpoint, TILT_SETPOINT, TILT_WRITER_QOS)
        self._brake_pub = self.create_publisher(Brakes, BRAKES_COMMAND, CONTROL_QOS)
        # raw: the 500 Hz path reads the CDR bytes itself (module cdr), a tenth of rclpy's cost
        self.create_subscription(JointState, JOINT_STATES, self._on_joint_states, JOINT_STATES_READER_QOS,
                                 raw=True)
        self.create_subscription(Brakes, BRAKES_STATE, self._on_brake_state, LATCHED_QOS)
        # the hardware node's faults (absent on the sim): a running goal aborts with the reason
        self.create_subscription(DiagnosticStatus, HARDWARE_FAULT, self._on_hardware_fault, LATCHED_QOS)
        # The timer ticks on the steady clock (not on /clock's 10 ms steps); every age the core
        # judges is on the node's clock.
        self.create_timer(1.0 / config.command_rate, self._on_timer,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        watch_writers(self, "controller: actuator writers", self.core.writers_status,  # 2 Hz: another writer
                      lambda w: self._handle(self.core.check_writers(w, self.get_fully_qualified_name())))
        self._brake_action = ActionServer(
            self, SetBrakes, CONTROLLER_SET_BRAKES, execute_callback=self._on_set_brakes,
            goal_callback=lambda goal: GoalResponse.ACCEPT,
            # A brake change cannot be taken back half-way; ask for the opposite instead.
            cancel_callback=lambda goal_handle: CancelResponse.REJECT)
        self._action = ActionServer(
            self, MoveLink, CONTROLLER_MOVE, execute_callback=self._execute,
            goal_callback=self._on_goal, cancel_callback=self._on_cancel)
        self._azimuth = AzimuthAction(self)
        self.create_service(PrepareMove, CONTROLLER_PREPARE, self._on_prepare)
        self.get_logger().info(f"controller for '{desc.name}' ready: k={config.k:g} k1={config.k1:g} k2="
                               f"{config.k2:g} tf1={config.tf1:g} tilt_limit={config.tilt_limit / DEG:.2f} deg")

    def _now(self) -> int:
        # ROS time is the system clock unless use_sim_time is on: read directly, on the node's
        # own flag (rclpy's Clock.now costs 8 us, its ros_time_is_active another 8 us a sample)
        return self._ros_clock.now().nanoseconds if self._sim_time else time.time_ns()

    # ---------------------------------------------------------------- parameters
    def _validate_parameters(self, params) -> SetParametersResult:
        why = next((w for p in params if (w := self.core.check_parameter(p.name, p.value))), "")
        return SetParametersResult(successful=not why, reason=why)

    def _parameters_set(self, params) -> None:
        for p in params:
            if p.name == "use_sim_time":
                self._sim_time = bool(p.value)
        known = {p.name for p in core.PARAMETERS if not p.read_only}
        self.core.configure(**{p.name: p.value for p in params if p.name in known})

    # ------------------------------------------------------------- messages in/out
    def _on_joint_states(self, raw: bytes) -> None:
        js = self._js
        stamp = js.read_message(raw, self._log_error)
        if stamp is None:
            return
        out = self.core.on_joint_states(self._now(), stamp, js.positions, js.velocities, azimuth=js.azimuth)
        if out.commands is not None or out.events:      # most samples of an idle arm: neither
            self._handle(out)

    def _on_hardware_fault(self, msg: DiagnosticStatus) -> None:
        if msg.level == DiagnosticStatus.ERROR:
            self._handle(self.core.on_hardware_fault(self._now(), msg.message))

    def _on_brake_state(self, msg: Brakes) -> None:
        self._handle(self.core.on_brake_state(self._now(), dict(zip(msg.name, map(bool, msg.engaged)))))

    def _on_timer(self) -> None:
        if self._work is not None and self._work[0].done():
            work, fut = self._work
            self._work = None
            fut.set_result(self._worker.collect(work))
        self._handle(self.core.tick(self._now(), time.monotonic()))

    def _handle(self, out: core.Output) -> None:
        """Publish the commands and act on the events of one core step."""
        if out.commands is not None:
            self._publish(out.commands)
        for e in out.events:
            if self._azimuth.on_event(e):
                continue
            if isinstance(e, core.MoveFeedback):
                if self._goal_handle is not None:
                    self._goal_handle.publish_feedback(MoveLink.Feedback(
                        phase=e.phase, angle=float(e.angle), velocity=float(e.velocity),
                        reference=float(e.reference), tilt=float(e.tilt), elapsed=float(e.elapsed)))
            elif isinstance(e, core.MoveFinished):
                if self._move_done is not None and not self._move_done.done():
                    self._move_done.set_result(e.result)
            elif isinstance(e, core.BrakesAnswered):
                fut = self._brake_answers.pop(e.ticket, None)
                if fut is not None:
                    fut.set_result(e)

    def _publish(self, c: core.Commands) -> None:
        # as bytes (module cdr): each message serialized once, then its stamp and values rewritten
        tilt, brakes, azimuth = c.send
        if brakes:
            key = tuple(c.brakes)
            if key not in self._brake_raw:
                self._brake_raw[key] = StampedTemplate(serialize_message, deserialize_message, Brakes(
                    name=list(self.desc.passive_joint_names), engaged=list(key)))
            self._brake_pub.publish(self._brake_raw[key].render(c.stamp))
        if tilt:
            self._tilt_pub.publish(self._tilt_raw.render(c.stamp, *c.tilt))
        if azimuth:
            self._azimuth.publish(c)

    def safe_shutdown(self) -> None:
        """On the way out: command the safe state once more while the publishers still work."""
        self._publish(self.core.shutdown(self._now()))
        self._worker.stop()

    # ------------------------------------------------------------------ brakes
    async def _on_set_brakes(self, goal_handle) -> SetBrakes.Result:
        r = goal_handle.request
        ticket = self.core.request_brakes(self._now(), time.monotonic(), list(r.name), list(r.engaged),
                                          r.engage_all, r.timeout)
        if isinstance(ticket, int):
            fut = self._brake_answers[ticket] = Future()
            self._handle(self.core.on_brake_state(self._now(), {}))   # already as asked?
            answered = await fut
        else:
            answered = ticket
        if answered.ok:
            self.get_logger().info(f"set_brakes: {answered.message}")
        response = SetBrakes.Result(success=answered.ok,
                                    outcome=Outcome(code=int(answered.code), message=answered.message))
        response.state.name = list(self.core.brake_state)
        response.state.engaged = list(self.core.brake_state.values())
        goal_handle.succeed() if answered.ok else goal_handle.abort()
        return response

    # ------------------------------------------------------------------ moves
    def _on_goal(self, goal: MoveLink.Goal) -> GoalResponse:
        if not self.core.accept_goal():
            self.get_logger().warn(f"rejecting MoveLink goal for {goal.joint}: busy with another goal")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle) -> CancelResponse:
        self._handle(self.core.cancel(self._now()))
        return CancelResponse.ACCEPT

    def _on_prepare(self, req: PrepareMove.Request, response: PrepareMove.Response) -> PrepareMove.Response:
        """Admit a goal ahead of time, in the worker (:meth:`Controller.prepare`); the next
        matching MoveLink goal takes it (:meth:`_admit`)."""
        try:
            request = self.core.prepare(MoveGoal.from_msg(req), list(req.positions))
        except GoalRejected as e:
            response.accepted, response.outcome = False, Outcome(code=int(e.code), message=str(e))
            return response
        work = self._worker.submit(request)
        response.accepted = work is not None
        if work is None:
            response.outcome = Outcome(code=int(OutcomeCode.NOT_READY), message="no admission worker")
        else:
            self._prepared = (request, list(req.positions), work)
        return response

    async def _admit(self, goal: MoveGoal):
        """The move of an admitted goal: the checks here, the certificate in the worker (or the
        one it prepared for this goal while the link before moved)."""
        request = self.core.admission_request(goal, self._now())
        prepared, self._prepared = self._prepared, None
        try:
            if prepared is not None and self.core.reuses(prepared[0], request, prepared[1]):
                work = prepared[2]
                self.get_logger().info(f"{goal.joint}: the admission prepared while the link before moved")
            else:
                work = self._worker.submit(request)
            if work is None:
                self.get_logger().error("admission worker unavailable; admitting in the executor thread")
                return make_move(request)
            if work.done():
                return answer(self._worker.collect(work))
            fut = Future()
            self._work = (work, fut)
            return answer(await fut)
        finally:
            self.core.admission_ended()

    async def _execute(self, goal_handle) -> MoveLink.Result:
        goal = MoveGoal.from_msg(goal_handle.request)
        result = MoveLink.Result(move_time=math.nan, minimum_time=math.nan, release_time=math.nan,
                                 lock_time=math.nan, stop_time=math.nan)   # NaN: no move, no lock
        self._goal_handle = goal_handle
        try:
            move = await self._admit(goal)
            if goal_handle.is_cancel_requested:      # canceled while being admitted
                self._fill(result, goal, OutcomeCode.CANCELED, "canceled before the move started")
                goal_handle.canceled()
                return result
            self._move_done = Future()
            self.core.start_move(goal, move, self._now())
            res = await self._move_done
            spec = move.spec
            result.success = res.success
            result.outcome = Outcome(code=int(res.code), message=res.message)
            for name in ("final_angle", "final_error", "max_tilt", "elapsed", "move_time", "minimum_time",
                         "release_time", "lock_time", "stop_time"):
                setattr(result, name, float(getattr(res, name)))
            g = spec.gains
            result.k, result.k1, result.k2, result.tf1 = g.k, g.k1, g.k2, g.tf1
            summary = (f"move of {spec.joint}: {res.message or 'done'} (max tilt "
                       f"{res.max_tilt / DEG:.3f} deg, {res.elapsed:.2f} s)")
            finish_goal(self.get_logger(), goal_handle, res.success, res.code == OutcomeCode.CANCELED, summary)
            return result
        except GoalRejected as e:
            self.get_logger().warn(f"MoveLink goal for '{goal.joint}' refused: {e}")
            self._fill(result, goal, e.code, str(e))
            goal_handle.abort()
            return result
        except Exception as e:  # noqa: BLE001 - never leave a goal unanswered or the arm unsafe
            self.get_logger().error(f"MoveLink failed: {type(e).__name__}: {e}; safe state")
            self.core.safe_state(f"MoveLink failed: {e}", None)
            self._fill(result, goal, OutcomeCode.INTERNAL_ERROR, f"{type(e).__name__}: {e}")
            goal_handle.abort()
            return result
        finally:
            self._handle(self.core.goal_ended())
            self._goal_handle = self._move_done = None

    def _fill(self, result: MoveLink.Result, goal: MoveGoal, code: int, message: str) -> None:
        """A result for a goal that did not move: where its joint is."""
        result.success = False
        result.outcome = Outcome(code=int(code), message=message)
        if goal.joint in self._index:
            x = self.core.position(goal.joint)
            result.final_angle, result.final_error = float(x), float(x - goal.target)


def main(args=None) -> int:
    # run_node: SIGINT/SIGTERM only set a flag (a raising handler would fire inside the
    # EventsExecutor's C++ callbacks); then safe_shutdown publishes tilt 0, brakes engaged.
    return run_node(ControllerNode, args=args, on_shutdown=lambda node: node.safe_shutdown())


if __name__ == "__main__":
    raise SystemExit(main())
