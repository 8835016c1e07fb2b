"""The client side the ``gravsnake`` command and ``make demo`` share: :class:`RosSession` (an
rclpy node of its own context, spun on the caller's thread, in the arm's namespace),
:func:`namespace_arg` (their ``--namespace``) and :func:`run_goal` (send an action goal, serve
its feedback, cancel it on a signal, classify how it ended as a :class:`GoalOutcome` with the
command's exit code).
"""

from __future__ import annotations

import signal
import time
from typing import Callable

EXIT_OK = 0
EXIT_NO_SERVER = 1
EXIT_USAGE = 2
EXIT_REJECTED = 3
EXIT_ABORTED = 4
EXIT_CANCELED = 5


def namespace_arg(text: str) -> str:
    """``--namespace``: an absolute ROS namespace from ``text`` ("" and "/" are the root; a
    relative ``arm_b`` is ``/arm_b``, as for a node). For argparse: a namespace rclpy refuses
    raises ArgumentTypeError with rclpy's reason, so the command exits with 2 before it starts."""
    import argparse

    ns = text.strip()
    ns = ns if ns.startswith("/") else "/" + ns
    if ns == "/":
        return ns
    from rclpy.exceptions import InvalidNamespaceException
    from rclpy.validate_namespace import validate_namespace
    try:
        validate_namespace(ns)
    except InvalidNamespaceException as e:
        reason = str(e).removeprefix("Invalid namespace: ")
        raise argparse.ArgumentTypeError(f"'{text}' is not a ROS namespace: {reason}") from None
    return ns


class RosSession:
    """An rclpy node of its own context, spun on the calling thread (no background thread).

    The node is in ``namespace`` (the arm's, as :func:`namespace_arg` gives it), so the relative
    names of :mod:`~gravsnake_control.ros.ros_util` resolve under it, and its /clock is remapped
    to the relative ``clock``, the arm's (as the launch files remap the nodes'; /clock in the
    root). ``spin_until`` serves callbacks until a condition holds; subscriptions, action clients
    and service calls all complete inside it. SIGINT/SIGTERM do not raise: they set
    ``interrupted`` (so a goal can be canceled cleanly) unless ``handle_signals`` is False.
    """

    def __init__(self, name: str, use_sim_time: bool = False, handle_signals: bool = True,
                 executor: str = "single", namespace: str = "/"):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.experimental import EventsExecutor
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from rclpy.signals import SignalHandlerOptions

        from gravsnake_control.ros.ros_util import quick_announcements

        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        with quick_announcements():
            self.node = Node(name, namespace=namespace, context=self.context,
                             cli_args=["--ros-args", "-r", "/clock:=clock"],
                             parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)])
        # "events": rclpy's EventsExecutor, a fraction of the cost per callback (the demo records
        # 500 Hz topics); "single": the SingleThreadedExecutor.
        self.executor = (EventsExecutor(context=self.context) if executor == "events"
                         else SingleThreadedExecutor(context=self.context))
        self.executor.add_node(self.node)
        self.interrupts = 0
        self._old_handlers = {}
        if handle_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old_handlers[sig] = signal.signal(sig, self._on_signal)

    def _on_signal(self, signum, frame) -> None:
        self.interrupts += 1

    @property
    def interrupted(self) -> bool:
        return self.interrupts > 0

    def resolve(self, name: str) -> str:
        """``name`` (a topic or action) as this node resolves it: e.g. /arm_b/sequencer/deploy."""
        return self.node.resolve_topic_name(name)

    def spin_once(self, timeout: float = 0.05) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def spin_until(self, predicate: Callable[[], bool], timeout: float,
                   stop: Callable[[], bool] | None = None) -> bool:
        """Serve callbacks until ``predicate()``; False after ``timeout`` s (wall) or once ``stop()``."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline or (stop is not None and stop()):
                return False
            self.executor.spin_once(timeout_sec=min(0.05, max(deadline - time.monotonic(), 0.0)))
        return True

    def action_client(self, action_type, name: str):
        """An action client whose feedback reader keeps 100 messages: the sequencer reports a
        phase at up to 50 Hz of sim time (100 Hz of wall time in lock-step), and a session held
        up for a tenth of a second would lose a whole short phase (SETTLE) with rclpy's 10."""
        from rclpy.action import ActionClient
        from rclpy.qos import QoSProfile

        return ActionClient(self.node, action_type, name, feedback_sub_qos_profile=QoSProfile(depth=100))

    def wait_future(self, future, timeout: float, stop: Callable[[], bool] | None = None):
        """The future's result, or None if it is not done within ``timeout`` s (or ``stop()``)."""
        if self.spin_until(future.done, timeout, stop):
            return future.result()
        return None

    def set_parameters(self, node_name: str, params: dict, timeout: float = 10.0) -> list[str]:
        """Set parameters of another node of this namespace; returns the reasons of those refused
        (empty: all set)."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        cli = self.node.create_client(SetParameters, f"{node_name}/set_parameters")
        service = self.node.resolve_service_name(f"{node_name}/set_parameters")
        try:
            if not self.spin_until(cli.service_is_ready, timeout):
                return [f"{service} is not available after {timeout:g} s"]
            req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                    for k, v in params.items()])
            res = self.wait_future(cli.call_async(req), timeout)
            if res is None:
                return [f"{service} did not answer within {timeout:g} s"]
            return [f"{k}: {r.reason}" for k, r in zip(params, res.results) if not r.successful]
        finally:
            self.node.destroy_client(cli)

    def close(self) -> None:
        import rclpy
        for sig, old in self._old_handlers.items():
            signal.signal(sig, old)
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self.context)


class GoalOutcome:
    """How a goal ended: ``kind`` is 'succeeded', 'rejected', 'aborted', 'canceled' or 'no_server'."""

    def __init__(self, kind: str, result=None, message: str = ""):
        self.kind, self.result, self.message = kind, result, message

    @property
    def exit_code(self) -> int:
        return {"succeeded": EXIT_OK, "rejected": EXIT_REJECTED, "aborted": EXIT_ABORTED,
                "canceled": EXIT_CANCELED, "no_server": EXIT_NO_SERVER}[self.kind]


def _nothing_moved(result) -> bool:
    """The sequencer refused the goal before anything moved (its CHECK, or a Reach's plan)."""
    if hasattr(result, "planned_time"):
        return result.planned_time == 0.0
    if hasattr(result, "residual"):       # Identify: no configuration done, nothing past CHECK
        return not result.configurations and not result.outcome.message.startswith(
            ("POSITION:", "EXCITE:", "FIT:"))
    report = getattr(result, "report", None)
    if report is not None:
        return report.phase == "CHECK"
    links = getattr(result, "links", None)
    return not links or (links[0].phase == "CHECK" and not links[0].skipped)


def run_goal(session: RosSession, client, goal, *, on_feedback: Callable | None = None,
             server_timeout: float = 10.0, timeout: float = 3600.0,
             on_cancel: Callable[[], None] | None = None, name: str = "") -> GoalOutcome:
    """Send ``goal``, serve feedback to ``on_feedback(feedback)`` and wait for the result.

    A signal (``session.interrupted``) cancels the goal and waits for the result of the cancel
    (the sequencer's safe stop); a second one gives up waiting.
    """
    from action_msgs.msg import GoalStatus

    if not session.spin_until(client.server_is_ready, server_timeout, stop=lambda: session.interrupted):
        return GoalOutcome("no_server", message=(
            f"the action server {name or 'of the sequencer'} is not available after {server_timeout:g} s: is "
            "the sequencer running ('ros2 run gravsnake sequencer') on this ROS_DOMAIN_ID?"))
    cb = (lambda msg: on_feedback(msg.feedback)) if on_feedback else None
    handle = session.wait_future(client.send_goal_async(goal, feedback_callback=cb), server_timeout)
    if handle is None:
        return GoalOutcome("no_server", message=f"no answer to the goal within {server_timeout:g} s")
    if not handle.accepted:
        return GoalOutcome("rejected", message="the sequencer rejected the goal (busy with another goal)")
    result_future = handle.get_result_async()
    seen = 0
    deadline = time.monotonic() + timeout
    while not result_future.done():
        if session.interrupts > seen:
            seen = session.interrupts
            if seen == 1:
                if on_cancel:
                    on_cancel()
                handle.cancel_goal_async()
            else:
                return GoalOutcome("canceled", message="interrupted again: left without waiting for the "
                                   "safe stop (the sequencer still performs it)")
        if time.monotonic() > deadline:
            handle.cancel_goal_async()
            session.spin_until(result_future.done, 30.0)
            if not result_future.done():
                return GoalOutcome("aborted", message=f"no result within {timeout:g} s")
            break
        session.spin_once(0.05)
    res = result_future.result()
    result = res.result
    message = result.outcome.message
    if res.status == GoalStatus.STATUS_SUCCEEDED and result.success:
        return GoalOutcome("succeeded", result, message)
    if res.status == GoalStatus.STATUS_CANCELED or session.interrupted:
        return GoalOutcome("canceled", result, message)
    if _nothing_moved(result):
        return GoalOutcome("rejected", result, message)
    return GoalOutcome("aborted", result, message)
