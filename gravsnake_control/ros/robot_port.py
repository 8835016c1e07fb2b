"""The sequencer's :class:`~gravsnake_control.core.sequencer.RobotPort` over ROS: :class:`RosPort`.

The sequencer's state machines (:mod:`gravsnake_control.core.sequencer`, identification, the reach
runner) talk to the robot only through a port; this one observes ``joint_states`` and
``brakes/state`` through its node and asks the controller, the only writer of the actuator
topics, through its actions. The sequencer node and the reach server share it.
"""

from __future__ import annotations

import math
import time
import uuid

from action_msgs.msg import GoalStatus
from rclpy.action import ActionClient
from rclpy.action.client import ClientGoalHandle
from unique_identifier_msgs.msg import UUID

from gravsnake_control.errors import OutcomeCode
from gravsnake_control.core import sequencer as sq
from gravsnake_control.ros.ros_util import (
    CONTROLLER_MOVE, CONTROLLER_ROTATE_AZIMUTH, CONTROLLER_SET_BRAKES,
)
from gravsnake_control.units import DEG
from gravsnake_interfaces.action import MoveLink, RotateAzimuth, SetBrakes
from gravsnake_interfaces.srv import PrepareMove


class RosPort:
    """:class:`~gravsnake_control.core.sequencer.RobotPort` over ROS, for one goal."""

    def __init__(self, node, goal_handle, feedback_cb):   # node: the SequencerNode
        self.node, self.goal_handle, self._feedback_cb = node, goal_handle, feedback_cb
        self.move_handle: ClientGoalHandle | None = None

    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def snapshot(self) -> sq.Snapshot | None:
        n = self.node
        if n.js_received is None:
            return None
        return sq.Snapshot(age=self.now() - n.js_received, positions=dict(n.positions),
                           velocities=dict(n.velocities), brakes=dict(n.brakes),
                           tilt_setpoint=n.tilt_setpoint)

    def cancel_requested(self) -> bool:
        return self.goal_handle.is_cancel_requested

    def feedback(self, phase, joint, angle, reference, tilt, fraction, time_left, retries=0) -> None:
        self._feedback_cb(phase, joint, angle, reference, tilt, fraction, time_left, retries)

    def warn(self, text: str) -> None:
        self.node.get_logger().warn(text)

    def record(self, recorder) -> None:
        self.node.start_recording(recorder)

    async def sleep(self, seconds: float) -> None:
        await self.node.sleep(seconds)

    async def settle(self, done, seconds: float, step: float = 0.1) -> bool:
        """Looking every ``step`` s of this node's clock, for ``seconds`` of it and of the wall
        clock: in lock-step simulated time runs on while this process, starved of the CPU, is
        still taking the messages of the moments before (and a reliable sample DDS sends again
        comes with the writer's next heartbeat)."""
        wall, waited = time.monotonic() + seconds, 0.0
        while not done():
            if waited >= seconds and time.monotonic() >= wall:
                return False
            await self.node.sleep(step)
            waited += step
        return True

    async def send_goal(self, client: ActionClient, action, goal, wait: float, feedback=None):
        """Send ``goal``: its handle, or None if the controller did not get it within ``wait``.

        A controller that started a moment ago may accept a goal before it has matched this
        node's response reader (the rmw then logs "failed to send response"): the goal runs
        and its answer is lost. So each goal carries an id of ours; when no answer comes, its
        result is asked for by that id. A goal the controller never got answers
        ``STATUS_UNKNOWN`` (and is sent once more); any other goal is followed by a handle
        made from the id, so that its feedback, result and cancel work as for an answered one.
        """
        for _ in range(2):
            goal_id = UUID(uuid=list(uuid.uuid4().bytes))
            handle = await self.node.wait_future(
                client.send_goal_async(goal, feedback_callback=feedback, goal_uuid=goal_id), wait)
            if handle is not None:
                return handle
            lost = ClientGoalHandle(client, goal_id, action.Impl.SendGoalService.Response(accepted=True))
            probe = await self.node.wait_future(lost.get_result_async(), min(wait, 1.0))
            if probe is None or probe.status != GoalStatus.STATUS_UNKNOWN:
                self.warn("the controller's answer to a goal was lost; following the goal by its id")
                return lost
        return None

    async def set_brakes(self, joints, timeout: float):
        goal = SetBrakes.Goal(timeout=float(timeout))
        if joints is None:
            goal.engage_all = True
        else:
            goal.name, goal.engaged = list(joints), [bool(v) for v in joints.values()]
        client = self.node.brake_client
        if not await self.node.server_ready(client, self.node.p("controller_timeout")):
            return False, OutcomeCode.NOT_READY, (f"the controller's {self.node.resolve_topic_name(CONTROLLER_SET_BRAKES)} is not answering "
                                         f"(waited {self.node.p('controller_timeout'):g} s)")
        # Bounded waits: a controller killed a moment ago still looks ready on the graph.
        wait = self.node.p("controller_timeout") + timeout
        handle = await self.send_goal(client, SetBrakes, goal, wait)
        if handle is None:
            return False, OutcomeCode.NOT_READY, f"the controller did not answer {self.node.resolve_topic_name(CONTROLLER_SET_BRAKES)} in {wait:g} s"
        if not handle.accepted:
            return False, OutcomeCode.BUSY, "the controller refused the brake request"
        res = await self.node.wait_future(handle.get_result_async(), wait)
        if res is None:
            return False, OutcomeCode.NOT_READY, f"no result from {self.node.resolve_topic_name(CONTROLLER_SET_BRAKES)} in {wait:g} s"
        res = res.result
        return res.success, res.outcome.code, res.outcome.message

    async def rotate_azimuth(self, target: float):
        client = self.node.azimuth_client
        wait = self.node.p("controller_timeout")
        if not await self.node.server_ready(client, wait):
            return OutcomeCode.NOT_READY, f"the controller's {self.node.resolve_topic_name(CONTROLLER_ROTATE_AZIMUTH)} is not answering (waited {wait:g} s)"
        handle = await self.send_goal(client, RotateAzimuth, RotateAzimuth.Goal(target=float(target)), wait)
        if handle is None:
            return OutcomeCode.NOT_READY, f"the controller did not answer {self.node.resolve_topic_name(CONTROLLER_ROTATE_AZIMUTH)} in {wait:g} s"
        if not handle.accepted:
            return OutcomeCode.BUSY, "the controller rejected the turn (busy)"
        self.move_handle = handle        # a cancel of our goal is forwarded to the turn
        if self.cancel_requested():
            handle.cancel_goal_async()
        res = await self.node.wait_future(handle.get_result_async(), self.node.p("move_timeout") + wait)
        self.move_handle = None
        if res is None:
            return OutcomeCode.NOT_READY, f"no result from {self.node.resolve_topic_name(CONTROLLER_ROTATE_AZIMUTH)} in {self.node.p('move_timeout') + wait:g} s"
        return res.result.outcome.code, res.result.outcome.message

    def _move_goal(self, plan: sq.Plan, goal):
        """``goal`` (a MoveLink.Goal or a PrepareMove.Request) with ``plan``'s move."""
        goal.joint, goal.target, goal.position_tolerance = plan.joint, plan.target, plan.tolerance
        goal.velocity_tolerance, goal.auto_k, goal.release = plan.velocity_tolerance, plan.auto_k, True
        goal.timeout = plan.timeout or self.node.p("move_timeout")
        goal.reference = MoveLink.Goal.REFERENCE_SIGMOID if plan.reference == sq.SIGMOID else \
            MoveLink.Goal.REFERENCE_STEP
        goal.duration, goal.law = plan.tf1, plan.law
        goal.k, goal.k1, goal.k2 = plan.gains.k, plan.gains.k1, plan.gains.k2   # as planned
        return goal

    def prepare(self, plan: sq.Plan, positions) -> None:
        """Ask the controller to admit ``plan``'s move at ``positions`` ahead of time; no answer is
        awaited (without it, the move is admitted when it comes)."""
        client = self.node.prepare_client
        if client.service_is_ready():
            request = self._move_goal(plan, PrepareMove.Request())
            request.positions = [float(x) for x in positions]
            client.call_async(request)

    async def move(self, plan: sq.Plan, on_feedback):
        client = self.node.move_client
        if not await self.node.server_ready(client, self.node.p("controller_timeout")):
            return sq.MoveAnswer(OutcomeCode.NOT_READY, f"the controller's {self.node.resolve_topic_name(CONTROLLER_MOVE)} is not answering",
                                 math.nan, math.nan)
        goal = self._move_goal(plan, MoveLink.Goal())
        # the controller's last word (node clock, wall); None until the move's first feedback
        # (admission runs first, in the controller's worker, and says nothing)
        heard = [None, time.monotonic()]

        def feedback(fb):
            heard[:] = [self.now(), time.monotonic()]
            f = fb.feedback
            on_feedback(f.phase, f.angle, f.reference, f.tilt)

        wait = self.node.p("controller_timeout")
        handle = await self.send_goal(client, MoveLink, goal, wait, feedback)
        if handle is None:
            return sq.MoveAnswer(OutcomeCode.NOT_READY, f"the controller did not answer {self.node.resolve_topic_name(CONTROLLER_MOVE)} in {wait:g} s",
                                 math.nan, math.nan)
        if not handle.accepted:
            return sq.MoveAnswer(OutcomeCode.BUSY, "the controller rejected the move (busy)", math.nan, math.nan)
        self.move_handle = handle
        if self.cancel_requested():          # canceled while the goal was on its way
            handle.cancel_goal_async()
        # A cancel of our goal is forwarded to this move by SequencerNode._on_cancel.
        heard[1] = time.monotonic()
        result = handle.get_result_async()
        silent = self.node.p("controller_silence")
        suspect = False
        while not result.done():
            await self.node.wait_future(result, 0.05)
            if result.done():
                break
            # The move's feedback comes at 10 Hz of joint_states time. Silence while time goes
            # on (or, if time stops too, for controller_timeout of wall time) means the
            # controller is gone; the drive's command timeout and the fail-safe brakes act then.
            # Silence counts on both clocks (a lock-stepped simulator's time can leap ahead of
            # this process under load) and must still hold at the next poll, after the executor
            # has taken what queued up while this process was not scheduled.
            snap = self.snapshot()
            wall = time.monotonic() - heard[1]
            quiet = (heard[0] is not None and self.now() - heard[0] > silent and wall > silent
                     and snap is not None and snap.age <= silent)
            if not (quiet or wall > wait + silent):
                suspect = False
            elif not suspect:
                suspect = True
            else:
                self.move_handle = None
                angle = snap.positions.get(plan.joint, math.nan) if snap else math.nan
                return sq.MoveAnswer(OutcomeCode.NOT_READY, f"the controller went silent during the move (no "
                                     f"{self.node.resolve_topic_name(CONTROLLER_MOVE)} feedback for {silent:g} s) with {plan.joint} at "
                                     f"{angle / DEG:.3f} deg", angle, angle - plan.target)
        res = result.result().result
        self.move_handle = None
        return sq.MoveAnswer(res.outcome.code, res.outcome.message, res.final_angle, res.final_error,
                             res.max_tilt, res.elapsed, res.move_time, res.minimum_time, res.release_time,
                             res.lock_time, res.stop_time)
