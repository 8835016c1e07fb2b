"""Smoke test: the real ControllerNode and SimNode in one process, talking over ROS.

The sim publishes joint_states, the controller answers each one with a TiltSetpoint (and a
brake command) stamped with that message's time; a client node sets a controller parameter
through the parameter services, releases a brake with SetBrakes and completes a MoveLink goal,
with feedback and a result.

The threading arrangement (measured; the others are not usable in this rclpy):

* main thread: the controller and the client node on one ``EventsExecutor``, spun with
  ``spin_once`` by the test itself (the controller's action callbacks are coroutines, which the
  EventsExecutor runs; the SingleThreadedExecutor can livelock on pending coroutine tasks);
* a second thread: the sim node's own loop ``SimNode.run(executor)`` with a
  ``SingleThreadedExecutor`` (the sim has no coroutine callbacks). Only one EventsExecutor
  runs in the process: it holds the GIL in C++, so two of them in two threads starve each other.
"""

from __future__ import annotations

import math
import threading
import time

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

DEG = math.pi / 180.0
# The plumbing is under test here, not the accuracy (test_calibration and test_controller_node
# hold the paper's numbers): a tolerance wide enough for any friction the plant models.
TOLERANCE = 4.0 * DEG


class InProcess:
    """Controller + client on an EventsExecutor (this thread), sim in its own thread."""

    def __init__(self, dynamics: str = "reduced"):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.experimental import EventsExecutor
        from rclpy.node import Node
        from rclpy.parameter import Parameter

        from gravsnake_control.ros.controller_node import ControllerNode
        from gravsnake_sim.sim_node import SimNode

        self.context = Context()
        rclpy.init(context=self.context)
        sim_time = Parameter("use_sim_time", value=True)
        # joint_states at 100 Hz, not 500 Hz (as test_sequencer_node.py): the plumbing is the
        # same, and the move's simulated seconds take five times fewer lock-step round trips
        self.sim = SimNode(context=self.context, parameter_overrides=[
            sim_time, Parameter("mode", value="fast"), Parameter("dynamics", value=dynamics),
            Parameter("joint_state_rate", value=100.0),
            Parameter("initial_positions", value=[35 * DEG, 30 * DEG])])
        self.controller = ControllerNode(context=self.context, parameter_overrides=[sim_time])
        self.client = Node("smoke_client", context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.controller)
        self.executor.add_node(self.client)
        self._sim_executor = SingleThreadedExecutor(context=self.context)
        self._sim_executor.add_node(self.sim)
        self.sim_error: BaseException | None = None
        self._thread = threading.Thread(target=self._run_sim, name="sim", daemon=True)
        self._thread.start()

    def _run_sim(self):
        try:
            self.sim.run(self._sim_executor)
        except BaseException as e:  # noqa: BLE001 - reported by the test
            if not self.sim._stop.is_set():
                self.sim_error = e

    def spin_until(self, predicate, timeout: float, what: str):
        """Serve the controller and the client until ``predicate()``; fail after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while not predicate():
            assert self.sim_error is None, f"sim loop died: {self.sim_error!r}"
            assert self._thread.is_alive(), "sim loop ended"
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.02)
        return predicate()

    def result_of(self, future, timeout: float, what: str):
        self.spin_until(future.done, timeout, what)
        return future.result()

    def close(self):
        import rclpy

        self.sim.stop()
        self._thread.join(timeout=10)
        alive = self._thread.is_alive()
        self.controller.safe_shutdown()
        for node in (self.client, self.controller, self.sim):
            node.destroy_node()
        self.executor.shutdown()
        self._sim_executor.shutdown()
        rclpy.try_shutdown(context=self.context)
        assert not alive, "the sim loop did not stop"


@pytest.fixture
def system():
    # the reduced plant: the plumbing is under test (every process test runs the full dynamics)
    s = InProcess("reduced")
    yield s
    s.close()


def test_two_nodes_one_process_setpoint_parameter_and_move(system):
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.action import ActionClient
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from gravsnake_control.ros.ros_util import CONTROL_QOS, CONTROLLER_MOVE, CONTROLLER_SET_BRAKES, TILT_QOS
    from gravsnake_interfaces.action import MoveLink, SetBrakes
    from gravsnake_interfaces.msg import Outcome, TiltSetpoint

    s, node = system, system.client
    js_stamps: set[int] = set()
    setpoints: list = []
    node.create_subscription(
        JointState, "/joint_states",
        lambda m: js_stamps.add(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec), CONTROL_QOS)
    node.create_subscription(TiltSetpoint, "/tilt/setpoint", setpoints.append, TILT_QOS)

    # 1. The exchange: the controller answers joint_states with TiltSetpoints stamped with
    #    their time, and the sim receives them (fast mode steps on each answer).
    s.spin_until(lambda: len(setpoints) >= 20, 30, "20 tilt setpoints")
    s.spin_until(lambda: s.sim._answered_at["tilt"] > 0, 10, "the sim to receive a tilt setpoint")
    answered = [sp for sp in setpoints if sp.header.stamp.sec * 10**9 + sp.header.stamp.nanosec in js_stamps]
    assert answered, "no tilt setpoint carries the stamp of a joint_states message"
    assert all(sp.position == 0.0 for sp in setpoints), "tilt must be 0 while no move runs"

    # 2. A parameter through the parameter services: a rejected value, then an accepted one.
    set_cli = node.create_client(SetParameters, "/controller/set_parameters")
    get_cli = node.create_client(GetParameters, "/controller/get_parameters")
    s.spin_until(lambda: set_cli.service_is_ready() and get_cli.service_is_ready(), 10,
                 "the controller's parameter services")

    def set_param(name, value):
        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        return s.result_of(set_cli.call_async(req), 10, f"set {name}").results[0]

    bad = set_param("k", 0.5)
    assert not bad.successful and "k" in bad.reason, bad.reason
    assert set_param("tf1", 4.0).successful
    got = s.result_of(get_cli.call_async(GetParameters.Request(names=["tf1", "k"])), 10, "get tf1")
    assert [v.double_value for v in got.values] == [4.0, 12.0]

    # 3. Release joint_2, then move it 35 -> 50 deg (the paper's experiment 1) along the
    #    sigmoid reference (22) of the tf1 just set.
    brakes = ActionClient(node, SetBrakes, CONTROLLER_SET_BRAKES)
    move = ActionClient(node, MoveLink, CONTROLLER_MOVE)
    s.spin_until(lambda: brakes.server_is_ready() and move.server_is_ready(), 10, "action servers")
    gh = s.result_of(brakes.send_goal_async(SetBrakes.Goal(name=["joint_2"], engaged=[False])), 10,
                     "SetBrakes acceptance")
    res = s.result_of(gh.get_result_async(), 10, "SetBrakes result").result
    assert res.success, res.outcome.message

    feedback = []
    gh = s.result_of(move.send_goal_async(MoveLink.Goal(
        joint="joint_2", target=50 * DEG, reference=MoveLink.Goal.REFERENCE_SIGMOID,
        position_tolerance=TOLERANCE),
                                          feedback_callback=lambda fb: feedback.append(fb.feedback)),
                     10, "MoveLink acceptance")
    assert gh.accepted
    t0 = time.monotonic()
    wrapped = s.result_of(gh.get_result_async(), 180, "MoveLink result")
    wall = time.monotonic() - t0
    res = wrapped.result
    assert res.success, f"{res.outcome.code}: {res.outcome.message}"
    assert res.outcome.code == Outcome.SUCCESSFUL
    assert abs(res.final_error) <= TOLERANCE
    assert res.tf1 == 4.0, "the move must run with the tf1 set through the parameter service"
    assert res.elapsed >= 4.0
    assert 0 < res.max_tilt <= 1.5 * DEG + 1e-9
    assert feedback, "no MoveLink feedback"
    assert {fb.phase for fb in feedback} <= {"ADMISSION", "ESCAPE", "MOVING", "SETTLING", "STOPPING"}
    assert any(abs(sp.position) > 0 for sp in setpoints), "the move never tilted link 1"
    print(f"move: {res.elapsed:.2f} s simulated in {wall:.2f} s wall, {len(feedback)} feedback messages")

    # 4. Lock it again.
    gh = s.result_of(brakes.send_goal_async(SetBrakes.Goal(engage_all=True)), 10, "SetBrakes")
    assert s.result_of(gh.get_result_async(), 10, "SetBrakes result").result.success



def test_a_lost_goal_answer_is_followed_by_the_goal_id(system):
    # A controller that started a moment ago can accept a goal before it has matched the
    # sequencer's response reader: the goal runs and its answer never arrives. Here the
    # sequencer's client drops the answer (1) or the request itself (2); RosPort.send_goal
    # (every goal of the sequencer to the controller) follows the goal by its id.
    from rclpy.task import Future

    from gravsnake_control.ros.robot_port import RosPort
    from gravsnake_control.ros.sequencer_node import SequencerNode
    from gravsnake_interfaces.action import SetBrakes

    s = system
    seq = SequencerNode(context=s.context)
    s.executor.add_node(seq)
    try:
        client = seq.brake_client
        s.spin_until(client.server_is_ready, 10, "the controller's set_brakes")
        # in lock-step: before it the sim runs ahead of the controller, whose joint_states can be
        # stale for a release (STALE_JOINT_STATES)
        s.spin_until(lambda: s.sim.locked, 10, "the sim in lock-step with the controller")
        real, lose = client.send_goal_async, []

        def send(goal, feedback_callback=None, goal_uuid=None):
            what = lose.pop(0) if lose else None
            if what == "request":        # it never reaches the controller
                return Future()
            fut = real(goal, feedback_callback=feedback_callback, goal_uuid=goal_uuid)
            if what == "answer":         # the controller gets it; its answer is dropped
                n = next(n for n, f in client._pending_goal_requests.items() if f is fut)
                del client._pending_goal_requests[n], client._goal_sequence_number_to_goal_id[n]
                return Future()
            return fut

        client.send_goal_async = send
        port = RosPort(seq, None, None)

        def send_goal(goal):
            task = s.executor.create_task(port.send_goal(client, SetBrakes, goal, 1.0))
            return s.result_of(task, 30, "the sequencer's goal")

        # 1. accepted and run, its answer lost: a handle made from the id gets the result
        lose.append("answer")
        gh = send_goal(SetBrakes.Goal(name=["joint_2"], engaged=[False]))
        assert gh is not None and not lose
        assert s.result_of(gh.get_result_async(), 10, "the result by the goal's id").result.success
        assert s.controller.core.brake_state["joint_2"] is False
        # 2. the request lost: the id's result is STATUS_UNKNOWN, and the goal goes out again
        lose.append("request")
        gh = send_goal(SetBrakes.Goal(engage_all=True))
        assert gh is not None and gh.accepted and not lose
        assert s.result_of(gh.get_result_async(), 10, "SetBrakes result").result.success
        assert all(s.controller.core.brake_state.values())
        # 3. both tries lost: None (RosPort reports NOT_READY), and nothing moved
        lose.extend(["request", "request"])
        assert send_goal(SetBrakes.Goal(name=["joint_2"], engaged=[False])) is None
        assert all(s.controller.core.brake_state.values())
    finally:
        s.executor.remove_node(seq)
        seq.destroy_node()
