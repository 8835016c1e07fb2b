"""The deployment sequencer: the node a user talks to.

``ros2 run gravsnake sequencer``; ``ros2 action send_goal /sequencer/deploy_link ...`` deploys
one link, ``/sequencer/deploy`` a whole configuration (``configuration: folded`` folds the arm,
distal to proximal), ``/sequencer/identify`` identifies a joint's A, alpha and friction
(:mod:`gravsnake_control.core.identify`) and writes them to a calibration file. The state machines are
:mod:`gravsnake_control.core.sequencer` and :func:`gravsnake_control.core.identify.identify_joint`; this node
only implements their :class:`~gravsnake_control.core.sequencer.RobotPort` with ROS:

* observes ``/joint_states`` and ``/brakes/state`` while something needs them (a goal, the
  start-up "arm configuration" line, a wing box's markers: :meth:`SequencerNode.watch_robot`),
  and ``/tilt/setpoint`` while an identification records;
* asks the controller (the only writer of the actuator topics) through its actions
  ``/controller/set_brakes`` and ``/controller/move_link``.

The parameter ``calibration`` (a file of ``gravsnake identify``) replaces the description's A and
alpha in the planning (:func:`gravsnake_control.robot.calibration.model_for`); give the controller the
same file. One goal at a time across the actions: a second one is rejected (busy), never queued.
"""

from __future__ import annotations

import math
import time

from rcl_interfaces.msg import ParameterType, SetParametersResult
from rclpy.action import ActionClient, ActionServer, CancelResponse, GoalResponse
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.task import Future
from sensor_msgs.msg import JointState

from gravsnake_control.core import identify as ident
from gravsnake_control.core import sequencer as sq
from gravsnake_control.core.settings import parameters_of
from gravsnake_control.laws import LAWS
from gravsnake_control.robot.calibration import CalibrationError, model_for
from gravsnake_control.robot.description import DescriptionError, load_description, typical_move
from gravsnake_control.errors import GoalRejected, OutcomeCode
from gravsnake_control.ros.cdr import LatestJointStates
from gravsnake_control.ros.reach_node import ReachServer
from gravsnake_control.ros.robot_port import RosPort
from gravsnake_control.ros.ros_util import (
    BRAKES_STATE, CONTROLLER_MOVE, CONTROLLER_PREPARE, CONTROLLER_ROTATE_AZIMUTH, CONTROLLER_SET_BRAKES,
    JOINT_STATES, JOINT_STATES_READER_QOS, LATCHED_QOS, SEQUENCER_DEPLOY, SEQUENCER_DEPLOY_LINK,
    SEQUENCER_IDENTIFY, SEQUENCER_REACH, TILT_SETPOINT, TILT_WRITER_QOS, declare_settings, float_param, other_param,
    run_node, stamp_to_ns,
)
from gravsnake_control.units import DEG
from gravsnake_interfaces.action import Deploy, DeployLink, Identify, MoveLink, RotateAzimuth, SetBrakes
from gravsnake_interfaces.msg import Brakes, LinkReport, Outcome, TiltSetpoint
from gravsnake_interfaces.srv import PrepareMove


def _deep(qos: QoSProfile, depth: int = 1000) -> QoSProfile:
    """``qos`` with a history of ``depth``: an identification records every joint_states sample,
    and this node is not in the simulator's lock-step, so its reader holds two seconds or more of
    them (at 500 Hz) through a stall of this process."""
    return QoSProfile(history=qos.history, depth=depth, reliability=qos.reliability, durability=qos.durability)


class SequencerNode(Node):
    """Serves DeployLink, Deploy and Identify; one goal at a time."""

    def __init__(self, **kwargs):
        super().__init__("sequencer", **kwargs)
        other_param(self, "robot_description", "prototype", ParameterType.PARAMETER_STRING,
                    "Robot description: a name in config/ or a YAML path", read_only=True)
        try:
            self.desc = load_description(self.get_parameter("robot_description").value)
        except DescriptionError as e:
            raise RuntimeError(str(e)) from None
        # every parameter from the core's one table (SequencerParams): default, text, range
        declare_settings(self, parameters_of(sq.SequencerParams), sq.SequencerParams())
        try:
            self.model = model_for(self.desc, self.p("calibration"))
        except CalibrationError as e:
            raise RuntimeError(str(e)) from None
        other_param(self, "warm_up", True, ParameterType.PARAMETER_BOOL, "Plan one typical move at start-up: "
                    "the first plan imports scipy.ndimage and builds caches (0.3-0.7 s) the first goal "
                    "would wait for", read_only=True)
        if self.p("warm_up"):
            q, joint, target = typical_move(self.desc)
            try:
                sq.plan_link(self.desc, q, joint, target, self.params(), model=self.model)
            except GoalRejected:
                pass
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)   # wall-clock waits and watchdogs
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._parameters_set)
        # a goal looks at a few of the 500 samples a second, an identification records them all
        self._js = LatestJointStates(self.desc, self.get_logger().error)
        self.brakes: dict[str, bool] = {}
        # CHECK looks at the measured tilt (joint_1); not subscribing to /tilt/setpoint as well
        # halves this node's message load.
        self.tilt_setpoint: float | None = None
        self.js_received: float | None = None
        self._recorder: ident.Recorder | None = None
        self._setpoint_sub = self._setpoint_seen = None
        self._busy = False
        self._said_configuration = False
        self._port: RosPort | None = None
        self._robot_subs: list = []
        self._robot_wanted: set[str] = set()
        self._linger = None                    # the timer that ends the subscriptions after a goal
        float_param(self, "watch_linger", 60.0, "Keep reading /joint_states and /brakes/state this long "
                    "after a goal, s: the next goal then starts without waiting for a new reader's "
                    "discovery (0: unsubscribe at once)", 0.0, 3600.0)
        self.watch_robot("start-up", True)     # until the arm configuration is said
        self.brake_client = ActionClient(self, SetBrakes, CONTROLLER_SET_BRAKES)
        self.move_client = ActionClient(self, MoveLink, CONTROLLER_MOVE)
        self.prepare_client = self.create_client(PrepareMove, CONTROLLER_PREPARE)
        self.azimuth_client = ActionClient(self, RotateAzimuth, CONTROLLER_ROTATE_AZIMUTH)
        self._link_server = ActionServer(
            self, DeployLink, SEQUENCER_DEPLOY_LINK, execute_callback=self._execute_link,
            goal_callback=self._on_goal, cancel_callback=self._on_cancel)
        self._deploy_server = ActionServer(
            self, Deploy, SEQUENCER_DEPLOY, execute_callback=self._execute_deploy,
            goal_callback=self._on_goal, cancel_callback=self._on_cancel)
        self._identify_server = ActionServer(
            self, Identify, SEQUENCER_IDENTIFY, execute_callback=self._execute_identify,
            goal_callback=self._on_goal, cancel_callback=self._on_cancel)
        self.wing_box = ReachServer(self)
        cal = self.p("calibration")
        actions = (SEQUENCER_DEPLOY_LINK, SEQUENCER_DEPLOY, SEQUENCER_REACH, SEQUENCER_IDENTIFY)
        self.get_logger().info(f"sequencer for '{self.desc.name}' ready: "
                               + ", ".join(self.resolve_topic_name(a) for a in actions)
                               + (f"; wing box '{self.wing_box.box.name}'" if self.wing_box.box else "")
                               + (f"; calibration '{cal}'" if cal else ""))

    def _validate_parameters(self, params) -> SetParametersResult:
        """What the descriptors' ranges cannot say (rclpy checks ranges, types, read-only)."""
        for p in params:
            if p.name == "law" and p.value not in ("", *LAWS):
                return SetParametersResult(successful=False, reason=(
                    f"Parameter 'law' with the value '{p.value}' must be '' (the controller's "
                    f"parameter) or one of {sorted(LAWS)}"))
            if p.name == "calibration":
                try:
                    model_for(self.desc, p.value)
                except CalibrationError as e:
                    return SetParametersResult(successful=False, reason=str(e))
        return SetParametersResult(successful=True)

    def _parameters_set(self, params) -> None:
        for p in params:
            if p.name == "calibration":
                self._load_calibration(p.value)

    def _load_calibration(self, path: str) -> None:
        self.model = model_for(self.desc, path)
        self.get_logger().info(f"calibration '{path}' loaded" if path else "no calibration: the description's A, alpha")

    def p(self, name: str):
        return self.get_parameter(name).value

    def params(self) -> sq.SequencerParams:
        fields = sq.SequencerParams.__dataclass_fields__
        return sq.SequencerParams(encoder_resolution=self.desc.encoder.resolution,
                                  **{k: self.p(k) for k in fields if self.has_parameter(k)})

    # ------------------------------------------------------------ observations
    def _on_joint_states(self, raw: bytes) -> None:
        self._js.raw = raw
        self.js_received = self.get_clock().now().nanoseconds * 1e-9
        if not self._said_configuration and self.brakes:    # the latched state came first
            self._say_configuration()
        if self._recorder is not None and (stamp := self._js.read()) is not None:
            self._recorder.sample(stamp, list(self._js.reader.positions), list(self._js.reader.velocities))

    @property
    def positions(self) -> dict[str, float]:
        """Every joint's angle in the newest readable joint_states sample, rad (empty before one)."""
        self._js.read()
        return self._js.positions

    @property
    def velocities(self) -> dict[str, float]:
        """Every joint's rate in the newest readable joint_states sample, rad/s."""
        self._js.read()
        return self._js.velocities

    def watch_robot(self, why: str, on: bool) -> None:
        """Subscribe to /joint_states and /brakes/state while anything needs them (``why``:
        "goal", "start-up", "markers") and unsubscribe ``watch_linger`` after nothing does: their 550 messages a second would be most of this node's CPU while it waits for
        goals, and a new reader takes DDS a moment (0.2-1 s seen) to be matched. A goal
        subscribes when it is accepted unless the readers are still there, then waits for fresh
        joint_states and the (latched) brake state (:meth:`_configuration`)."""
        (self._robot_wanted.add if on else self._robot_wanted.discard)(why)
        if self._linger is not None and (self._robot_wanted or not on):
            self.destroy_timer(self._linger)
            self._linger = None
        if not self._robot_wanted and self._robot_subs and why != "linger" and self.p("watch_linger") > 0:
            # not from inside the timer's own callback: at the executor's next turn
            self._linger = self.create_timer(
                self.p("watch_linger"), lambda: self.executor.create_task(self.watch_robot, "linger", False),
                clock=self._steady)
            return
        if self._robot_wanted and not self._robot_subs:
            self.brakes.clear()          # what the new subscription says, not what it said before
            self._robot_subs = [
                # a deep reader: an identification records every sample
                self.create_subscription(JointState, JOINT_STATES, self._on_joint_states,
                                         _deep(JOINT_STATES_READER_QOS), event_callbacks=no_events(), raw=True),
                self.create_subscription(Brakes, BRAKES_STATE, self._on_brakes, LATCHED_QOS,
                                         event_callbacks=no_events())]
        elif not self._robot_wanted and self._robot_subs:
            for sub in self._robot_subs:
                self.destroy_subscription(sub)
            self._robot_subs = []

    def _on_setpoint(self, msg: TiltSetpoint) -> None:
        self._setpoint_seen = msg
        if self._recorder is not None:
            self._recorder.setpoint(stamp_to_ns(msg.header.stamp), msg.position, msg.velocity,
                                    msg.acceleration)

    def start_recording(self, recorder) -> None:
        """Hand joint_states and /tilt/setpoint (:meth:`watch_setpoints`) to ``recorder``; None stops."""
        self._recorder = recorder

    async def watch_setpoints(self, on: bool) -> None:
        """Subscribe to /tilt/setpoint (only for an identification: 500 messages a second) and
        wait for the first one (matched with the controller), or unsubscribe; GoalRejected
        (NOT_READY) if none comes within controller_timeout. The reader is reliable and keeps
        1000, as the controller writes: a best-effort one loses setpoints while this process is
        starved, and the fit changes."""
        if not on:
            if self._setpoint_sub is not None:
                self.destroy_subscription(self._setpoint_sub)
            self._setpoint_sub = self._setpoint_seen = None
            return
        self._setpoint_seen = None
        self._setpoint_sub = self.create_subscription(TiltSetpoint, TILT_SETPOINT, self._on_setpoint,
                                                      TILT_WRITER_QOS, event_callbacks=no_events())
        deadline = time.monotonic() + self.p("controller_timeout")
        while self._setpoint_seen is None:
            if time.monotonic() > deadline:
                raise GoalRejected(OutcomeCode.NOT_READY, f"no {self.resolve_topic_name(TILT_SETPOINT)} from the controller within "
                                   f"{self.p('controller_timeout'):g} s: is it running?")
            await self.sleep(0.02)

    def _on_brakes(self, msg: Brakes) -> None:
        self.brakes.update(zip(msg.name, (bool(e) for e in msg.engaged)))
        if not self._said_configuration and self.js_received is not None:
            self._say_configuration()

    def _say_configuration(self) -> None:
        """Once, with joint_states and /brakes/state both heard (in either order: the brake state
        is sent on change), say where the arm is (after a restart this is the real configuration),
        and let the start-up's subscriptions go."""
        self._said_configuration = True
        # not from inside a subscription's own callback: at the executor's next turn
        self.executor.create_task(self.watch_robot, "start-up", False)
        where = ", ".join(f"{j} {self.positions.get(j, math.nan) / DEG:.3f} deg"
                          for j in self.desc.passive_joint_names)
        released = [j for j, e in self.brakes.items() if not e]
        self.get_logger().info(
            f"arm configuration: {where}; tilt {self.positions.get('joint_1', math.nan) / DEG:.3f} deg; "
            + (f"brakes released: {', '.join(released)}" if released else "all brakes engaged"))

    # --------------------------------------------------------------- awaitables
    async def sleep(self, seconds: float) -> None:
        """Await ``seconds`` of this node's clock (simulated time under use_sim_time), and never
        more than ``seconds + controller_timeout`` of wall time: a stopped /clock (the simulator
        gone) cannot hang a goal."""
        fut = Future()

        def done():
            if not fut.done():
                fut.set_result(None)

        period = max(seconds, 1e-3)
        timers = [self.create_timer(period, done),
                  self.create_timer(period + self.p("controller_timeout"), done, clock=self._steady)]
        try:
            await fut
        finally:
            for t in timers:
                self.destroy_timer(t)

    async def wait_future(self, fut, timeout: float):
        """``fut``'s result, or None after ``timeout`` s of wall time."""
        wake = Future()

        def done(*_):
            if not wake.done():
                wake.set_result(None)

        fut.add_done_callback(done)
        timer = self.create_timer(max(timeout, 1e-3), done, clock=self._steady)
        try:
            await wake
        finally:
            self.destroy_timer(timer)
        return fut.result() if fut.done() else None

    async def server_ready(self, client: ActionClient, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not client.server_is_ready():
            if time.monotonic() > deadline:
                return False
            await self.sleep(0.05)
        return True

    # ------------------------------------------------------------------ goals
    def _on_goal(self, goal) -> GoalResponse:
        if self._busy:
            self.get_logger().warn("rejecting a goal: busy with another deployment")
            return GoalResponse.REJECT
        self._busy = True
        self.watch_robot("goal", True)
        return GoalResponse.ACCEPT

    def goal_ended(self) -> None:
        """The goal that ran is over: the next one may come, joint_states are no longer needed."""
        self._busy, self._port = False, None
        self.watch_robot("goal", False)

    def _on_cancel(self, goal_handle) -> CancelResponse:
        self.get_logger().info("cancel requested: safe stop")
        port = self._port
        if port is not None and port.move_handle is not None:
            port.move_handle.cancel_goal_async()   # the controller brakes and returns the tilt to 0
        return CancelResponse.ACCEPT

    async def _configuration(self, waiting=None) -> list[float]:
        """The passive joints now. A goal sent right after start-up may arrive before fresh
        joint_states and the first /brakes/state: it waits up to ready_timeout for them, with
        ``waiting(seconds_left)`` called every 0.5 s (CHECK feedback)."""
        deadline = time.monotonic() + self.p("ready_timeout")
        told = time.monotonic()     # the first CHECK after 0.5 s: a goal's new subscription needs a moment
        while (left := deadline - time.monotonic()) > 0 and not (self._fresh() and self.brakes):
            if waiting is not None and time.monotonic() - told >= 0.5:
                waiting(left)
                told = time.monotonic()
            await self.sleep(0.02)
        q = [self.positions.get(j, math.nan) for j in self.desc.passive_joint_names]
        if self.js_received is None or not all(math.isfinite(x) for x in q):
            raise GoalRejected(OutcomeCode.NOT_READY, f"no joint_states after ready_timeout ({self.p('ready_timeout'):g} s):"
                               " is the robot (or the simulator) running?")
        age = self.get_clock().now().nanoseconds * 1e-9 - self.js_received
        if age > self.p("joint_state_timeout"):
            raise GoalRejected(OutcomeCode.STALE_JOINT_STATES, f"joint_states are {age:.2f} s old: is the robot running?")
        return q

    def _waiting(self, goal_handle, fb_type, joint: str, target: float, links: int = 0):
        """CHECK feedback while a goal waits for the robot: nothing done, the wait's bound left
        (a Deploy's: link 0 of the ``links`` it names)."""
        def extra(fb, _joint):
            fb.link_index, fb.link_count = 0, links
        send = self._feedback(goal_handle, fb_type, extra if links else None)
        return lambda left: send(sq.SequencerPhase.CHECK, joint, self.positions.get(joint, math.nan),
                                 target, 0.0, 0.0, left)

    def _fresh(self) -> bool:
        if self.js_received is None or any(j not in self.positions for j in self.desc.joint_names):
            return False
        return self.get_clock().now().nanoseconds * 1e-9 - self.js_received <= self.p("joint_state_timeout")

    async def _controller_ready(self) -> None:
        timeout = self.p("controller_timeout")
        for client, name in ((self.brake_client, CONTROLLER_SET_BRAKES), (self.move_client, CONTROLLER_MOVE)):
            if not await self.server_ready(client, timeout):
                raise GoalRejected(OutcomeCode.NOT_READY, f"the controller is not answering ({self.resolve_topic_name(name)} not available "
                                   f"after {timeout:g} s): start it with 'ros2 run gravsnake controller'")

    def _feedback(self, goal_handle, fb_type, extra=None):
        def send(phase, joint, angle, reference, tilt, fraction, time_left, retries=0):
            fb = fb_type()
            fb.phase, fb.joint, fb.retries = phase.value, joint, int(retries)
            fb.angle, fb.reference, fb.tilt = float(angle), float(reference), float(tilt)
            fb.fraction_done, fb.time_left = float(fraction), float(time_left)
            if extra:
                extra(fb, joint)
            goal_handle.publish_feedback(fb)
        return send

    @staticmethod
    def _report(o: sq.LinkOutcome) -> LinkReport:
        return LinkReport(joint=o.joint, skipped=o.skipped, phase=o.phase.value, target=float(o.target),
                          final_angle=float(o.final_angle), error=float(o.error),
                          max_tilt=float(o.max_tilt), elapsed=float(o.elapsed), retries=int(o.retries),
                          move_time=float(o.move_time), minimum_time=float(o.minimum_time),
                          check_time=float(o.check_time), release_time=float(o.release_time),
                          lock_time=float(o.lock_time), settle_time=float(o.settle_time),
                          verify_time=float(o.verify_time),
                          outcome=Outcome(code=o.code, message=o.message))

    def _finish(self, goal_handle, success: bool, code: int) -> None:
        if code == OutcomeCode.CANCELED or (goal_handle.is_cancel_requested and not success):
            goal_handle.canceled()
        elif success:
            goal_handle.succeed()
        else:
            goal_handle.abort()

    def _conclude(self, goal_handle, what: str, success: bool, code: int, message: str) -> None:
        """Log how a goal ended (one severity per call site: rclpy's rule) and end it."""
        if success:
            self.get_logger().info(f"{what}: {message}")
        else:
            self.get_logger().error(f"{what}: {message}")
        self._finish(goal_handle, success, code)

    def _refuse(self, goal_handle, result, what: str, e: Exception) -> None:
        """Abort a goal refused before anything moved (GoalRejected) or failed (anything else)."""
        if isinstance(e, GoalRejected):
            self.get_logger().warn(f"{what} goal refused: {e}")
            code, message = e.code, str(e)
        else:
            self.get_logger().error(f"{what} failed: {type(e).__name__}: {e}")
            code, message = OutcomeCode.INTERNAL_ERROR, f"{type(e).__name__}: {e}"
        result.success, result.outcome = False, Outcome(code=code, message=message)
        goal_handle.abort()

    async def _execute_link(self, goal_handle) -> DeployLink.Result:
        g = goal_handle.request
        result = DeployLink.Result()
        started = self.get_clock().now().nanoseconds * 1e-9   # RosPort.now()'s clock
        try:
            params = self.params()
            q = await self._configuration(self._waiting(goal_handle, DeployLink.Feedback, g.joint, g.target))
            sq.check_reference(g.reference, g.law, params)
            plan = sq.plan_link(self.desc, q, g.joint, g.target, params, reference=g.reference,
                                duration=g.duration, tolerance=g.tolerance, auto_k=g.auto_k, law=g.law,
                                model=self.model)
            self.wing_box.check_plans([plan])
            await self._controller_ready()
            self.get_logger().info(f"deploy_link {g.joint} -> {g.target / DEG:.2f} deg: "
                                   f"{'skip' if plan.skip else ('sigmoid tf1 = %.1f s' % plan.tf1 if plan.tf1 else 'step')}")
            port = self._port = RosPort(self, goal_handle, self._feedback(goal_handle, DeployLink.Feedback))
            out = await sq.deploy_link(port, plan, params, self.desc, self.model, started)
            result.success, result.report = out.success, self._report(out)
            result.outcome = Outcome(code=out.code, message=out.message)
            self._conclude(goal_handle, "deploy_link", out.success, out.code, out.message)
        except Exception as e:  # noqa: BLE001 - never leave a goal unanswered
            self._refuse(goal_handle, result, "deploy_link", e)
            if isinstance(e, GoalRejected):
                result.report = LinkReport(joint=g.joint, phase=sq.SequencerPhase.CHECK.value, target=float(g.target),
                                           final_angle=float(self.positions.get(g.joint, math.nan)),
                                           outcome=result.outcome)
        finally:
            self.goal_ended()
        return result

    async def _execute_deploy(self, goal_handle) -> Deploy.Result:
        g = goal_handle.request
        result = Deploy.Result()
        started = self.get_clock().now().nanoseconds * 1e-9   # RosPort.now()'s clock
        try:
            params = self.params()
            named = len(g.joints) if not g.configuration else len(self.desc.passive_joint_names)
            q = await self._configuration(self._waiting(goal_handle, Deploy.Feedback, "", math.nan, max(named, 1)))
            fold = g.configuration == "folded"
            if g.configuration:
                if g.joints or g.targets:
                    raise GoalRejected(OutcomeCode.INVALID_GOAL, "give a configuration name or joints/targets, not both")
                try:
                    targets = list(self.desc.configuration(g.configuration))
                except DescriptionError as e:
                    raise GoalRejected(OutcomeCode.INVALID_GOAL, str(e)) from None
                joints = self.desc.passive_joint_names
            else:
                joints, targets = list(g.joints), list(g.targets)
            tolerance = g.tolerance or self.desc.configuration_tolerances.get(g.configuration, 0.0)
            sq.check_reference(g.reference, g.law, params)
            plans = sq.plan_deploy(self.desc, q, joints, targets, params, order=list(g.order), fold=fold,
                                   reference=g.reference, duration=g.duration, tolerance=tolerance,
                                   auto_k=g.auto_k, law=g.law, model=self.model)
            self.wing_box.check_plans(plans)
            await self._controller_ready()
            order = [p.joint for p in plans]
            self.get_logger().info(f"deploy {g.configuration or 'goal'}: {' -> '.join(order)}")

            later = sq.after_move(params)

            def extra(fb, joint):   # fraction_done and time_left of the whole deployment
                i = order.index(joint) if joint in order else 0
                fb.link_index, fb.link_count = i, len(order)
                fb.fraction_done = (i + fb.fraction_done) / len(order)
                fb.time_left += sum(p.expected_time + later for p in plans[i + 1:] if not p.skip)

            port = self._port = RosPort(self, goal_handle, self._feedback(goal_handle, Deploy.Feedback, extra))
            outs = await sq.deploy(port, plans, params, self.desc, self.model, started)
            ok = len(outs) == len(plans) and all(o.success for o in outs)
            last = outs[-1]
            code = OutcomeCode.SUCCESSFUL if ok else last.code
            msg = (f"{len(outs)} link(s) done, {sum(o.skipped for o in outs)} skipped" if ok
                   else f"{last.joint}: {last.message}")
            result.success, result.outcome = ok, Outcome(code=code, message=msg)
            result.links = [self._report(o) for o in outs]
            self._conclude(goal_handle, "deploy", ok, code, msg)
        except Exception as e:  # noqa: BLE001 - never leave a goal unanswered
            self._refuse(goal_handle, result, "deploy", e)
        finally:
            self.goal_ended()
            result.final_joints = self.desc.passive_joint_names
            result.final_positions = [float(self.positions.get(j, math.nan)) for j in result.final_joints]
        return result


    async def _execute_identify(self, goal_handle) -> Identify.Result:
        g = goal_handle.request
        result = Identify.Result(joint=g.joint)
        n = self.desc.n - 1
        at = {"ci": 0, "nc": 1, "mi": 0, "nm": 0, "fraction": 0.0}

        def send(phase, angle, tilt):
            goal_handle.publish_feedback(Identify.Feedback(
                phase=str(phase), configuration_index=at["ci"], configuration_count=at["nc"], move_index=at["mi"],
                move_count=at["nm"], angle=float(angle), tilt=float(tilt), fraction_done=float(at["fraction"])))

        def progress(phase, ci, nc, mi, nm, angle, tilt, fraction):
            at.update(ci=min(ci, nc - 1), nc=nc, mi=mi, nm=nm, fraction=fraction)
            send(phase, angle, tilt)

        def deploy_feedback(phase, joint, angle, reference, tilt, fraction, time_left, retries=0):
            send(ident.IdentifyPhase.SAFE if phase == sq.SequencerPhase.SAFE else ident.IdentifyPhase.POSITION,
                 angle, tilt)
        try:
            params = self.params()
            q = await self._configuration()
            if len(g.configurations) % n:
                raise GoalRejected(OutcomeCode.INVALID_GOAL, f"configurations: {len(g.configurations)} angles, not blocks "
                                   f"of the {n} passive joints ({', '.join(self.desc.passive_joint_names)})")
            configs = [list(g.configurations[k:k + n]) for k in range(0, len(g.configurations), n)]
            given = {"window": g.window, "step": g.step, "sweeps": int(g.sweeps)}
            plan = ident.IdentifyPlan(**{k: v for k, v in given.items() if v})
            ident.check_request(self.desc, g.joint, configs, plan, q, self.model)
            await self._controller_ready()
            await self.watch_setpoints(True)
            output = g.output or self.p("calibration")
            self.get_logger().info(f"identify {g.joint} at {len(configs) or 1} configuration(s), window "
                                   f"+-{plan.window / DEG:.1f} deg" + (f", into '{output}'" if output else ""))
            port = self._port = RosPort(self, goal_handle, deploy_feedback)
            out = await ident.identify_joint(port, self.desc, g.joint, configs, plan, params, model=self.model,
                                             output=output, progress=progress)
            if out.output and out.output == self.p("calibration"):
                self._load_calibration(out.output)
            result.success, result.outcome, result.output = out.success, Outcome(code=out.code, message=out.message), \
                out.output
            for e in out.entries:
                result.configurations.extend(float(x) for x in e.configuration)
                for name, key in (("a", "A"), ("a_std", "A_std"), ("alpha", "alpha"), ("alpha_std", "offset_std"),
                                  ("coulomb", "coulomb"), ("coulomb_std", "coulomb_std"), ("viscous", "viscous"),
                                  ("viscous_std", "viscous_std"), ("residual", "residual")):
                    getattr(result, name).append(float(getattr(e, key)))
            self._conclude(goal_handle, "identify", out.success, out.code, out.message)
        except Exception as e:  # noqa: BLE001 - never leave a goal unanswered
            self._refuse(goal_handle, result, "identify", e)
        finally:
            self.start_recording(None)
            await self.watch_setpoints(False)
            self.goal_ended()
        return result


def no_events() -> SubscriptionEventCallbacks:
    """No QoS event handlers: rclpy's EventsExecutor can crash when a subscription that has them
    is destroyed while it spins (ros2/rclpy#1644); these subscriptions come and go."""
    return SubscriptionEventCallbacks(use_default_callbacks=False)


def main(args=None) -> int:
    return run_node(SequencerNode, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
