"""The controller node's azimuth: ``/azimuth/setpoint`` out, ``/controller/rotate_azimuth`` in.

A part of :class:`gravsnake_control.ros.controller_node.ControllerNode`, kept apart to keep that
file short: it only converts messages. Every decision (the interlocks of a turn, its ramp, when
it ends) is the core's (:meth:`gravsnake_control.core.controller.Controller.check_azimuth`, and
the turn's state machine :class:`gravsnake_control.core.azimuth.AzimuthAxis`).
"""

from __future__ import annotations

from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.task import Future

from gravsnake_control.core import controller as core
from gravsnake_control.ros.cdr import StampedTemplate
from gravsnake_control.core.controller import AzimuthGoal
from gravsnake_control.units import DEG
from gravsnake_control.errors import GoalRejected, OutcomeCode
from gravsnake_control.ros.ros_util import AZIMUTH_SETPOINT, CONTROL_QOS, CONTROLLER_ROTATE_AZIMUTH, finish_goal
from gravsnake_interfaces.action import RotateAzimuth
from gravsnake_interfaces.msg import AzimuthSetpoint, Outcome


class AzimuthAction:
    """The azimuth setpoint's publisher and the RotateAzimuth action server of ``node`` (which
    has ``core``, ``_now()`` and ``_handle(output)``)."""

    def __init__(self, node):
        self.node, self.core = node, node.core
        # as bytes, as the controller's other commands (module cdr): one template per hold
        self._raw = {hold: StampedTemplate(serialize_message, deserialize_message, AzimuthSetpoint(hold=hold),
                                           ("position", "velocity", "acceleration")) for hold in (False, True)}
        self._pub = node.create_publisher(AzimuthSetpoint, AZIMUTH_SETPOINT, CONTROL_QOS)
        self._goal_handle = None
        self._done: Future | None = None
        self._server = ActionServer(node, RotateAzimuth, CONTROLLER_ROTATE_AZIMUTH,
                                    execute_callback=self._execute, goal_callback=self._on_goal,
                                    cancel_callback=self._on_cancel)

    def publish(self, c: core.Commands) -> None:
        """The azimuth setpoint of ``c``, stamped as the other commands (``hold`` when None)."""
        self._pub.publish(self._raw[c.azimuth is None].render(c.stamp, *(c.azimuth or (0.0, 0.0, 0.0))))

    def on_event(self, e) -> bool:
        """Act on a core event of the turn; False if it is not one."""
        if isinstance(e, core.AzimuthFeedback):
            if self._goal_handle is not None:
                self._goal_handle.publish_feedback(
                    RotateAzimuth.Feedback(angle=float(e.angle), elapsed=float(e.elapsed)))
            return True
        if isinstance(e, core.AzimuthFinished):
            if self._done is not None and not self._done.done():
                self._done.set_result(e.result)
            return True
        return False

    def _on_goal(self, goal) -> GoalResponse:
        if not self.core.accept_azimuth():
            self.node.get_logger().warn("rejecting RotateAzimuth goal: busy with another")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle) -> CancelResponse:
        self.node._handle(self.core.cancel_azimuth())
        return CancelResponse.ACCEPT

    async def _execute(self, goal_handle) -> RotateAzimuth.Result:
        r = goal_handle.request
        goal = AzimuthGoal(r.target, r.speed, r.timeout)
        log = self.node.get_logger()
        self._goal_handle, self._done = goal_handle, Future()
        try:
            self.core.start_azimuth(goal, self.node._now())
            res = await self._done
        except GoalRejected as e:
            x = self.core.azimuth
            res = core.AzimuthResult(False, e.code, str(e), x, x - goal.target, 0.0)
        except Exception as e:  # noqa: BLE001 - never leave a goal unanswered or the arm unsafe
            log.error(f"RotateAzimuth failed: {type(e).__name__}: {e}; safe state")
            self.core.safe_state(f"RotateAzimuth failed: {e}", None)
            res = core.AzimuthResult(False, OutcomeCode.INTERNAL_ERROR, f"{type(e).__name__}: {e}",
                                     self.core.azimuth, 0.0, 0.0)
        finally:
            self.node._handle(self.core.azimuth_goal_ended())
            self._goal_handle = self._done = None
        finish_goal(log, goal_handle, res.success, res.code == OutcomeCode.CANCELED,
                    f"turn of the azimuth to {goal.target / DEG:.2f} deg: {res.message} ({res.elapsed:.2f} s)")
        return RotateAzimuth.Result(
            success=res.success, outcome=Outcome(code=int(res.code), message=res.message),
            final_angle=float(res.final_angle), error=float(res.error), elapsed=float(res.elapsed))
