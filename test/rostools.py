"""Helpers for tests that talk to real gravsnake nodes through their ROS interfaces.

* :class:`NodeProcess` starts a node the way ``ros2 run gravsnake <exe>`` does (the executable
  in ``<venv>/lib/gravsnake/``), logs to a file, and stops it with SIGINT (checking the exit
  code and that no traceback was printed).
* :class:`Client` is an rclpy node in the test process with an executor in a background
  thread: subscriptions record what they hear, ``wait_for`` polls a condition with a deadline
  (never a bare sleep), and action/service calls return their results.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Callable

import rclpy
from action_msgs.msg import GoalStatus
from rclpy.action import ActionClient
from rclpy.action.client import ClientGoalHandle
from rclpy.context import Context
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from unique_identifier_msgs.msg import UUID

from gravsnake_control.ros.ros_util import TILT_QOS, TILT_SETPOINT, quick_announcements

PREFIX = Path(sys.prefix)
LIB = PREFIX / "lib" / "gravsnake"


def wait_until(predicate: Callable[[], bool], timeout: float, what: str, poll: float = 0.01):
    """Poll ``predicate`` until it is true; fail the test naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(poll)


# A test's reader keeps 2 s of a 500 Hz stream in its DDS cache: a test process that the CPU
# burners starve for a second (test_faults 6a, 6b) takes what it missed when it runs again,
# instead of finding a gap in the record where the nodes sent every message.
RECORD_DEPTH = 1000
# s: a goal's answer comes in milliseconds; one that has not after this was lost (Client.send_goal)
GOAL_ANSWER_WAIT = 3.0


def reader_qos(topic: str, durability=DurabilityPolicy.VOLATILE) -> QoSProfile:
    """The QoS a test reads ``topic`` with: best effort for a tilt setpoint topic, in any
    namespace (as the drive reads it: no acknowledgements to the controller's 500 Hz writer),
    else reliable; keep last ``RECORD_DEPTH``."""
    tilt = topic == TILT_SETPOINT or topic.endswith("/" + TILT_SETPOINT)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RECORD_DEPTH, durability=durability,
                      reliability=TILT_QOS.reliability if tilt else ReliabilityPolicy.RELIABLE)


_running: set = set()


def cpu_burner() -> subprocess.Popen:
    """A process that spins on one core (a loaded machine); it ends with this process, even
    when this one is killed (the parent-death signal), so a stopped test run leaves none."""
    from gravsnake_control.core.admission import parent_death_signal
    return subprocess.Popen([sys.executable, "-c", "while True: pass"], preexec_fn=parent_death_signal)


@atexit.register
def _kill_leftovers():
    """Never leave node processes behind (an interrupted test run, a failed fixture)."""
    for proc in list(_running):
        if proc.poll() is None:
            proc.kill()


def _child_setup(nice: int) -> None:
    """In the node's process before exec: its priority, and death with the test process (a
    test run killed must not leave nodes on its domain for the next one)."""
    if nice:
        os.nice(nice)
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)   # PR_SET_PDEATHSIG
    except OSError:
        pass


# The process tests start these nodes with warm_up off and the sequencer with watch_linger 0
# (``defaults=True``: as they come): the warm-up costs each start 0.3-0.7 s of CPU, the lingering
# reader takes every joint_states sample between goals, and neither changes a behaviour a test
# checks (test_sequencer_node tests the linger with its own value; bench_deploy and the demo run
# the defaults).
WARM_UP_OFF = ("sequencer", "controller")


class NodeProcess:
    """A gravsnake executable in its own process."""

    def __init__(self, executable: str, params: dict | None = None, log_dir: Path | None = None,
                 name: str | None = None, ros_args: tuple[str, ...] = (), nice: int = 0,
                 env: dict | None = None, defaults: bool = False):
        self.executable = executable
        self.name = name or executable
        if executable in WARM_UP_OFF and not defaults:
            params = {"warm_up": False, **(params or {})}
        if executable == "sequencer" and not defaults:
            params = {"watch_linger": 0.0, **(params or {})}
        args = [str(LIB / executable), "--ros-args", *ros_args]     # e.g. ("-r", "__ns:=/arm_a")
        for key, value in (params or {}).items():
            if isinstance(value, bool):
                value = "true" if value else "false"
            elif isinstance(value, (list, tuple)):
                value = "[" + ",".join(repr(v) if isinstance(v, str) else str(v) for v in value) + "]"
            args += ["-p", f"{key}:={value}"]
        log_dir = Path(log_dir or os.environ.get("GRAVSNAKE_TEST_LOGS", "/tmp"))
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / f"{self.name}-{os.getpid()}-{time.monotonic_ns()}.log"
        self._log = open(self.log_path, "wb")
        # nice < 0: before exec, so every thread of the node inherits it (a device's or a
        # driver's timing, as a bench gives its bus processes priority: docs/hardware.md)
        self.proc = subprocess.Popen(args, stdout=self._log, stderr=subprocess.STDOUT,
                                     env=dict(os.environ, PYTHONUNBUFFERED="1", **(env or {})),
                                     preexec_fn=lambda: _child_setup(nice))
        _running.add(self.proc)

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig=signal.SIGINT, timeout: float = 10.0) -> int:
        """Stop the node; return its exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
                raise AssertionError(f"{self.name} did not stop within {timeout:g} s of {sig!r}\n"
                                     + self.output()[-3000:])
        self._log.close()
        return self.proc.returncode

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        self._log.close()


class Client:
    """An rclpy node in the test process, spun in a background thread (spin_once in a loop, so
    the thread returns to Python often and the test's main thread gets the GIL)."""

    def __init__(self, name: str = "test_client", use_sim_time: bool = False):
        self.context = Context()
        rclpy.init(context=self.context)
        with quick_announcements():     # nodes started after this client find it at once
            self.node = Node(name, context=self.context,
                             parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)])
        # EventsExecutor: keeps up with 1000 joint_states a second, where a MultiThreadedExecutor
        # falls seconds behind and takes a core doing it.
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.records: dict[str, list] = {}
        self._lock = threading.Lock()
        # Entities are created only while the spin thread is paused: creating a subscription
        # while a MultiThreadedExecutor spins can hang in rclpy (seen here: the main thread stuck
        # waking the executor).
        self._pause_wanted = threading.Event()
        self._paused = threading.Event()
        self._resume = threading.Event()
        self._clients: dict = {}        # (type, service name) -> client, made once
        self._action_types: dict = {}   # ActionClient -> its action type
        self._stopping = False
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        try:
            while not self._stopping and self.context.ok():
                if self._pause_wanted.is_set():
                    self._paused.set()
                    self._resume.wait()
                    self._resume.clear()
                    continue
                self.executor.spin_once(timeout_sec=0.02)
        except Exception:  # noqa: BLE001 - context shut down under us at the end of a test
            pass

    def _create(self, make):
        """Run ``make()`` (entity creation, a request) with the spin thread paused."""
        self._paused.clear()
        self._pause_wanted.set()
        try:
            if not self._paused.wait(10.0):
                raise AssertionError("the client's spin thread did not pause")
            return make()
        finally:
            self._pause_wanted.clear()
            self._resume.set()

    def record(self, msg_type, topic: str, qos=None, keep: int = 100000):
        """Subscribe to ``topic`` and keep (receive_time, msg) in ``self.records[topic]``.
        ``qos`` default: :func:`reader_qos` of the topic."""
        qos = reader_qos(topic) if qos is None else qos
        self.records[topic] = buf = []

        def cb(msg):
            with self._lock:
                buf.append((time.monotonic(), msg))
                if len(buf) > keep:
                    del buf[: len(buf) - keep]

        self._create(lambda: self.node.create_subscription(msg_type, topic, cb, qos))
        return buf

    def last(self, topic: str):
        with self._lock:
            buf = self.records.get(topic) or []
            return buf[-1][1] if buf else None

    def messages(self, topic: str) -> list:
        with self._lock:
            return [m for _, m in self.records.get(topic, [])]

    def wait_for_future(self, future, timeout: float, what: str):
        wait_until(future.done, timeout, what, poll=0.002)
        return future.result()

    def call(self, srv_type, name: str, request, timeout: float = 10.0):
        """Call a service whose requests may be repeated (the parameter services).

        ``service_is_ready`` says the server's request reader has matched ours, not that its
        response writer has matched our reader: a request sent in that window is answered into
        the void (a CI run lost one to a node that had just started). So the request is sent
        again every few seconds until an answer comes or ``timeout`` passes.
        """
        key = (srv_type, name)
        cli = self._clients.get(key)
        if cli is None:
            cli = self._clients[key] = self._create(lambda: self.node.create_client(srv_type, name))
        deadline = time.monotonic() + timeout
        wait_until(lambda: cli.service_is_ready(), timeout, f"service {name}")
        while True:
            future = self._create(lambda: cli.call_async(request))
            left = deadline - time.monotonic()
            try:
                return self.wait_for_future(future, min(max(left, 0.0), 3.0), f"answer of {name}")
            except AssertionError:
                cli.remove_pending_request(future)
                if time.monotonic() + 0.01 >= deadline:
                    raise AssertionError(f"timed out after {timeout:g} s waiting for answer of {name}") from None

    def action_client(self, action_type, name: str, timeout: float = 10.0) -> ActionClient:
        ac = self._create(lambda: ActionClient(self.node, action_type, name))
        self._action_types[ac] = action_type
        wait_until(ac.server_is_ready, timeout, f"action server {name}")
        return ac

    def send_goal(self, ac: ActionClient, goal, timeout: float = 10.0, feedback: list | None = None):
        """Send a goal; return its goal handle (``accepted`` tells if it was accepted).

        ``server_is_ready`` says the server's request reader has matched ours, not that its
        response writer has matched our reader: a goal sent in that window runs and its answer
        is lost. So, as the sequencer does with the controller (``RosPort.send_goal``), a goal
        unanswered after ``GOAL_ANSWER_WAIT`` has its result asked for by its id: STATUS_UNKNOWN,
        the server never got it and it is sent again; otherwise it is followed by a handle made
        from its id (its feedback and result work as for an answered goal).
        """
        cb = (lambda fb: feedback.append(fb.feedback)) if feedback is not None else None
        deadline = time.monotonic() + timeout
        while True:
            goal_id = UUID(uuid=list(uuid.uuid4().bytes))
            # Sent with the spin thread paused: a response processed before rclpy has registered
            # the request is dropped ("Ignoring unexpected goal response").
            future = self._create(lambda: ac.send_goal_async(goal, feedback_callback=cb, goal_uuid=goal_id))
            try:
                return self.wait_for_future(future, min(GOAL_ANSWER_WAIT, max(deadline - time.monotonic(), 0.0)),
                                            "goal response")
            except AssertionError:
                if time.monotonic() >= deadline:
                    raise AssertionError(f"timed out after {timeout:g} s waiting for goal response") from None
            lost = ClientGoalHandle(ac, goal_id, self._action_types[ac].Impl.SendGoalService.Response(accepted=True))
            try:
                probe = self.wait_for_future(self._create(lost.get_result_async), 1.0, "result by goal id")
            except AssertionError:
                probe = None
            if probe is None or probe.status != GoalStatus.STATUS_UNKNOWN:
                print(f"{self.node.get_name()}: the answer to a goal was lost; following the goal by its id")
                return lost

    def result(self, goal_handle, timeout: float):
        """Wait for a goal's result; return (status, result)."""
        res = self.wait_for_future(self._create(goal_handle.get_result_async), timeout, "goal result")
        return res.status, res.result

    def set_parameters(self, node_name: str, params: dict, timeout: float = 10.0):
        from rcl_interfaces.srv import SetParameters
        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in params.items()]
        return self.call(SetParameters, f"/{node_name}/set_parameters", req, timeout).results

    def get_parameters(self, node_name: str, names: list[str], timeout: float = 10.0):
        from rcl_interfaces.srv import GetParameters
        req = GetParameters.Request(names=names)
        return self.call(GetParameters, f"/{node_name}/get_parameters", req, timeout).values

    def publisher_gids(self, topic: str) -> set:
        """Who publishes ``topic`` now (DDS endpoint ids): tells a restarted node from the one
        it replaces, which a SIGKILL leaves on the graph until its lease runs out."""
        return {bytes(i.endpoint_gid) for i in self.node.get_publishers_info_by_topic(topic)}

    def cancel(self, goal_handle):
        return self._create(goal_handle.cancel_goal_async)

    def close(self):
        self._stopping = True
        self._resume.set()
        self._thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


class System:
    """sim + controller + sequencer processes (``ros2 run`` style) and a client.

    Returns once joint_states flow and the controller answers them. ``wait=False`` starts the
    sequencer alone and returns the moment its action servers are discovered; ``start_robot()``
    then starts the sim and the controller (a goal sent in between precedes every joint_states).
    """

    def __init__(self, tmp_path, q0=None, description="prototype", controller=True, sim_params=None,
                 controller_params=None, sequencer_params=None, fast=True, record_commands=False,
                 wait=True, nice=None):
        from gravsnake_control.robot.description import load_description
        from gravsnake_interfaces.action import Deploy, DeployLink
        from gravsnake_interfaces.msg import Brakes, TiltSetpoint
        from sensor_msgs.msg import JointState

        self.desc = load_description(description)
        self.tmp_path = tmp_path
        common = {"use_sim_time": fast, "robot_description": description}
        sim = {"robot_description": description, "mode": "fast" if fast else "realtime",
               "dynamics": "full", **(sim_params or {})}
        if q0 is not None:
            sim["initial_positions"] = [float(x) for x in q0]
        self.params = {"sim": sim, "controller": {**common, **(controller_params or {})},
                       "sequencer": {**common, **(sequencer_params or {})}}
        self.nice = dict(nice or {})      # node -> nice value (the sim as hardware: below 0)
        self.procs = [NodeProcess("sequencer", self.params["sequencer"], tmp_path, nice=self.nice.get("sequencer", 0))]
        self._robot = ["sim", "controller"] if controller else ["sim"]
        if wait:
            self.start_robot()
        self.client = Client(use_sim_time=fast)
        self.client.record(JointState, "/joint_states", keep=20000)
        self.client.record(TiltSetpoint, "/tilt/setpoint", keep=200000)
        if record_commands:     # another 100-500 messages a second for this process to keep
            self.client.record(Brakes, "/brakes/command", keep=200000)
        self.client.record(Brakes, "/brakes/state", qos=reader_qos("/brakes/state", DurabilityPolicy.TRANSIENT_LOCAL))
        self.link = self.client.action_client(DeployLink, "/sequencer/deploy_link", timeout=30)
        self.deploy = self.client.action_client(Deploy, "/sequencer/deploy", timeout=30)
        if wait:
            self.wait_ready()

    def start_robot(self) -> None:
        """Start the sim and the controller (``wait=False``: after the sequencer)."""
        self.procs += [NodeProcess(name, self.params[name], self.tmp_path, nice=self.nice.get(name, 0))
                       for name in self._robot]

    def wait_ready(self) -> None:
        """Wait until joint_states flow and the controller answers them."""
        wait_until(lambda: self.client.last("/joint_states") is not None, 30, "joint_states")
        if "controller" in self._robot:   # the controller answers joint_states (its stamps are theirs)
            js_stamps = lambda: {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec  # noqa: E731
                                 for m in self.client.messages("/joint_states")[-200:]}
            wait_until(lambda: (t := self.client.last("/tilt/setpoint")) is not None and
                       t.header.stamp.sec * 10**9 + t.header.stamp.nanosec in js_stamps(), 30,
                       "the controller answering joint_states")
            if self.params["sim"]["mode"] == "fast":   # a repeat stamped with /clock can match a
                sim = self.proc("sim")                    # stamp too: the sim knows for sure
                wait_until(lambda: "in lock-step with the controller" in sim.output(), 30,
                           "the sim in lock-step with the controller")

    def positions(self):
        js = self.client.last("/joint_states")
        return dict(zip(js.name, js.position))

    def run(self, ac, goal, timeout=240.0, feedback=None):
        gh = self.client.send_goal(ac, goal, feedback=feedback)
        assert gh.accepted
        return self.client.result(gh, timeout)

    def assert_safe(self):
        wait_until(lambda: all(self.client.last("/brakes/state").engaged), 10, "all brakes engaged")
        wait_until(lambda: self.client.last("/tilt/setpoint").position == 0.0, 10, "tilt setpoint 0")

    def proc(self, name: str) -> "NodeProcess":
        return next(p for p in self.procs if p.name == name)

    def restart(self, name: str) -> "NodeProcess":
        """Start ``name`` again with its parameters (after it was stopped or killed)."""
        self.procs = [p for p in self.procs if p.name != name]
        new = NodeProcess(name, self.params[name], self.tmp_path)
        self.procs.append(new)
        return new

    def close(self):
        self.client.close()
        codes = {p.name: p.stop(signal.SIGINT) for p in self.procs}
        for p in self.procs:
            assert "Traceback" not in p.output(), p.output()[-3000:]
        assert all(c == 0 for c in codes.values()), codes
