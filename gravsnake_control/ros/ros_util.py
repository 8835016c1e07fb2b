"""Small pieces every gravsnake node shares: topic names, QoS, parameter declaration, main().

The interface contract (topics, actions, frames, units) is documented in docs/interfaces.md.
"""

from __future__ import annotations

import contextlib
import faulthandler
import gc
import inspect
import math
import os
import signal
from typing import Callable, Iterator, Sequence

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.signals import SignalHandlerOptions
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future, Task

# Names relative to the node's namespace (REP 144), so that ``--ros-args -r __ns:=/arm_a`` (or
# the launch files' ``namespace``) moves a whole arm: its topics and actions become
# /arm_a/joint_states, /arm_a/controller/move_link, ... In the root namespace they are
# /joint_states, /controller/move_link, ... /clock, /diagnostics and /rosout stay global.
JOINT_STATES = "joint_states"
TILT_SETPOINT = "tilt/setpoint"
AZIMUTH_SETPOINT = "azimuth/setpoint"
BRAKES_COMMAND = "brakes/command"
BRAKES_STATE = "brakes/state"
CONTROLLER_MOVE = "controller/move_link"
CONTROLLER_PREPARE = "controller/prepare_move"
CONTROLLER_SET_BRAKES = "controller/set_brakes"
CONTROLLER_ROTATE_AZIMUTH = "controller/rotate_azimuth"
SEQUENCER_DEPLOY_LINK = "sequencer/deploy_link"
SEQUENCER_DEPLOY = "sequencer/deploy"
SEQUENCER_IDENTIFY = "sequencer/identify"
SEQUENCER_REACH = "sequencer/reach"
WING_BOX_MARKERS = "wing_box/markers"
HARDWARE_FAULT = "hardware/fault"      # the hardware node's latest fault (DiagnosticStatus; OK = none)
HARDWARE_HOME = "hardware/home"
ACTUATOR_TOPICS = (TILT_SETPOINT, BRAKES_COMMAND, AZIMUTH_SETPOINT)
WRITER_WATCH_PERIOD = 0.5   # s (steady clock) between two looks at who writes ACTUATOR_TOPICS
UNNAMED = "<unnamed node>"

# Control traffic: reliable. The newest sample is the one that matters to a drive, but a reader
# that stalls (an rclpy process can, for a third of a second while DDS discovers a participant)
# gets every command of such a stall later, from a writer history of 100, not only the last 10:
# a recorder or a test sees when a brake was commanded.
CONTROL_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
# The tilt setpoint. The drive (sim, hardware node) reads it best effort: a setpoint is replaced
# 2 ms later by the next, so a lost one is never worth resending, and the servo's command timeout
# covers a silence; readers keep 50, as the joint_states reader. The controller writes it reliable
# (TILT_WRITER_QOS, keep last 1000): to best-effort readers that costs what a best-effort writer
# does (no acknowledgements), and a reader that needs every setpoint (an identification's
# recording, its process starved for seconds) reads reliable and loses none.
TILT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=50,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
)
TILT_WRITER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1000,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
# The controller's joint_states reader: 50 samples (50 ms at 1 kHz). DDS keeps receiving while
# the Python thread is held up, so a stall of a few tens of milliseconds (a busy 2-core
# machine) loses nothing and the backlog is answered in well under a millisecond; with 10 such
# a stall dropped samples at 1 kHz.
JOINT_STATES_READER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=50,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
# The simulator's joint_states writer: 1000 samples (1 s at 1 kHz). A reliable KEEP_LAST writer
# forgets samples a slow reader has not acknowledged yet once its history is full, so with 10
# a recorder starved of the CPU for a few tens of milliseconds (a loaded machine) missed samples.
JOINT_STATES_WRITER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1000,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
# Brake state: late joiners get the last known state at once.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


# Fast DDS's default XML profile (read at a process's first participant), by either name
PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


@contextlib.contextmanager
def quick_announcements() -> Iterator[None]:
    """Around the creation of a tool's first participant (the demo, the CLI, the tests' client):
    Fast DDS's default profile is ``config/dds/client.xml``, which announces the participant
    every 0.25 s instead of every 3 s, so that nodes started after the tool find it at once
    (a stack the demo starts answered it 2-3 s later). A profile the user set is left as it is;
    the variable is removed afterwards, so the processes the tool starts keep Fast DDS's defaults.
    Other RMW implementations ignore it."""
    from gravsnake_control.robot.description import config_dir

    path = config_dir() / "dds" / "client.xml"
    mine = path.is_file() and not any(v in os.environ for v in PROFILE_VARIABLES)
    if mine:
        os.environ[PROFILE_VARIABLES[0]] = str(path)
    try:
        yield
    finally:
        if mine:
            os.environ.pop(PROFILE_VARIABLES[0], None)


def float_param(node, name: str, default: float, description: str, lo: float, hi: float,
                *, read_only: bool = False, step: float = 0.0):
    """Declare a double parameter with a description and a range ``ros2 param describe`` shows."""
    desc = ParameterDescriptor(
        name=name, type=ParameterType.PARAMETER_DOUBLE, description=description, read_only=read_only,
        floating_point_range=[FloatingPointRange(from_value=float(lo), to_value=float(hi), step=step)],
    )
    return node.declare_parameter(name, float(default), desc)


def int_param(node, name: str, default: int, description: str, lo: int, hi: int, *, read_only=False):
    desc = ParameterDescriptor(
        name=name, type=ParameterType.PARAMETER_INTEGER, description=description, read_only=read_only,
        integer_range=[IntegerRange(from_value=int(lo), to_value=int(hi), step=1)],
    )
    return node.declare_parameter(name, int(default), desc)


def other_param(node, name: str, default, ptype: int, description: str, *, read_only=False,
                constraints: str = ""):
    desc = ParameterDescriptor(name=name, type=ptype, description=description, read_only=read_only,
                               additional_constraints=constraints)
    return node.declare_parameter(name, default, desc)


def declare_settings(node, settings, defaults, range_of=None) -> None:
    """Declare a node's parameters from its core's one table: ``settings`` the
    :func:`~gravsnake_control.core.settings.parameters_of` of a settings dataclass, ``defaults``
    an instance of it; ``range_of(name)`` gives a number's range where the table's is not the
    final word (the tilt limit's top is the servo's reach)."""
    for p in settings:
        default = getattr(defaults, p.name)
        if isinstance(default, bool):
            other_param(node, p.name, default, ParameterType.PARAMETER_BOOL, p.description,
                        read_only=p.read_only)
        elif p.lo is None:
            other_param(node, p.name, default, ParameterType.PARAMETER_STRING, p.description,
                        read_only=p.read_only, constraints=p.constraints)
        elif isinstance(default, int):
            int_param(node, p.name, default, p.description, p.lo, p.hi, read_only=p.read_only)
        else:
            lo, hi = range_of(p.name) if range_of else (p.lo, p.hi)
            float_param(node, p.name, default, p.description, lo, hi, read_only=p.read_only)


def finite(x: float) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def stamp_to_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int, msg_stamp) -> None:
    msg_stamp.sec, msg_stamp.nanosec = divmod(int(ns), 1_000_000_000)


def writer_names(node, topic: str) -> list[str]:
    """The nodes that publish ``topic`` (fully qualified names, sorted, each once).

    Distinct names, not endpoints: a node killed by SIGKILL leaves its DDS writer in the graph
    until its participant's lease runs out, and its restart, under the same name, is not a
    second writer. A writer whose node has not been named by discovery yet (for a second or
    two after it appears) is ``<unnamed node>``, another node."""
    return sorted({UNNAMED if info.node_name == "_NODE_NAME_UNKNOWN_" else
                   info.node_namespace.rstrip("/") + "/" + info.node_name
                   for info in node.get_publishers_info_by_topic(topic)})


def actuator_writers(node) -> dict[str, list[str]]:
    """Each actuator topic, resolved in ``node``'s namespace (as the messages name it), with its
    :func:`writer_names`."""
    return {node.resolve_topic_name(t): writer_names(node, t) for t in ACTUATOR_TOPICS}


def finish_goal(logger, goal_handle, success: bool, canceled: bool, text: str) -> None:
    """End an action goal: ``text`` logged (info on success, else a warning) and its status set,
    canceled (when ``canceled`` and a cancel was asked for), succeeded or aborted."""
    if success:     # one severity per call site (rclpy's rule)
        logger.info(text)
    else:
        logger.warn(text)
    if canceled and goal_handle.is_cancel_requested:
        goal_handle.canceled()
    elif success:
        goal_handle.succeed()
    else:
        goal_handle.abort()


def diagnostic_status(name: str, problem: str, values: dict, hardware_id: str = "") -> DiagnosticStatus:
    """A status ``name``: ERROR with ``problem`` as its message, or OK ("ok") when it is ""."""
    return DiagnosticStatus(
        name=name, hardware_id=hardware_id, message=problem or "ok",
        level=DiagnosticStatus.ERROR if problem else DiagnosticStatus.OK,
        values=[KeyValue(key=k, value=f"{v:.4g}" if isinstance(v, float) else str(v)) for k, v in values.items()])


def watch_writers(node, name: str, status: Callable[[], tuple[str, dict]],
                  on_writers: Callable[[dict[str, list[str]]], None]):
    """Every WRITER_WATCH_PERIOD s of the steady clock: ``on_writers`` gets each actuator
    topic's :func:`writer_names`, then ``status()`` (problem, values) goes out on /diagnostics
    as the status ``name`` (:func:`diagnostic_status`). Returns the timer."""
    pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10)

    def look():
        on_writers(actuator_writers(node))
        arr = DiagnosticArray(status=[diagnostic_status(name, *status())])
        arr.header.stamp = node.get_clock().now().to_msg()
        pub.publish(arr)

    return node.create_timer(WRITER_WATCH_PERIOD, look, clock=Clock(clock_type=ClockType.STEADY_TIME))


def awaited_future(coro) -> Future | None:
    """The rclpy Future a suspended coroutine waits for: the end of its chain of awaits
    (None if that is anything else)."""
    obj = coro
    while (inner := getattr(obj, "cr_await", None) or getattr(obj, "gi_yieldfrom", None)) is not None:
        obj = inner
    frame = getattr(obj, "gi_frame", None)      # the generator of Future.__await__
    if frame is not None and frame.f_code is Future.__await__.__code__:
        return frame.f_locals.get("self")
    return None


class EventsExecutor(_rclpy.EventsExecutor):
    """rclpy's EventsExecutor, whose coroutines run again only once the future they await is done.

    rclpy's (Jazzy, 7.1) posts a coroutine task that awaits a pending future straight back to
    its queue, so a node with a goal running (an execute callback awaiting its move) spins a
    whole core. Here a coroutine task runs a step, then waits for the rclpy Future at the end of
    its chain of awaits (:func:`awaited_future`) and runs its next step after that future's done
    callback; one that awaits anything else runs again at once, as in rclpy. Everything else
    (messages, timers, plain callbacks) is rclpy's, unchanged.
    """

    def __init__(self, *, context=None):
        context = context or rclpy.get_default_context()
        faulthandler.enable()       # as rclpy.experimental.EventsExecutor: a C++ crash shows Python's stack
        super().__init__(context)
        context.on_shutdown(self.wake)
        self._post = super().create_task

    def create_task(self, callback, *args, **kwargs):
        if not (inspect.iscoroutinefunction(callback) or inspect.iscoroutine(callback)):
            return self._post(callback, *args, **kwargs)
        task = Task(callback, args, kwargs, executor=self)
        self._post(self._step, task)
        return task

    def _step(self, task: Task) -> None:
        task()
        if task.done():
            if task.exception() is not None:    # raised out of spin_once, as rclpy does
                raise task.exception()
            return
        fut = awaited_future(getattr(task, "_handler", None))    # rclpy 7.1's Task keeps its coroutine there
        if fut is None:
            self._post(self._step, task)
        else:
            fut.add_done_callback(lambda _: self._post(self._step, task))


_stop_signals: list[int] = []


def _on_signal(signum, frame):
    # Only a flag: a handler that raises could fire inside a callback the EventsExecutor runs
    # from C++ (a FATAL log with a traceback); the spin loop checks the flag between callbacks.
    _stop_signals.append(signum)


def stop_signals() -> list[int]:
    """The signals (SIGINT, SIGTERM) received so far."""
    return list(_stop_signals)


def stop_requested() -> bool:
    """True once SIGINT or SIGTERM arrived (for nodes that run their own loop)."""
    return bool(_stop_signals)


def run_node(make_node: Callable[[], "rclpy.node.Node"], args: Sequence[str] | None = None,
             executor: str = "events", on_shutdown: Callable | None = None,
             run: Callable | None = None) -> int:
    """The Jazzy main() idiom: spin until Ctrl-C or SIGTERM, then leave cleanly (no traceback).

    ``run(node, executor)``, if given, replaces the spin loop (it should end when
    :func:`stop_requested`). ``on_shutdown(node)`` runs before the node is destroyed, while its
    publishers still work, so a node can put the robot in its safe state on the way out.
    """
    # Our own signal handling: rclpy's would shut the context down before on_shutdown can
    # publish the safe state. SIGTERM is treated as Ctrl-C.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    node = None
    code = 0
    try:
        node = make_node()
        # "events": rclpy's EventsExecutor (:class:`EventsExecutor`: its waiting coroutines do
        # not spin), a fraction of the default executors' overhead per callback;
        # "single": SingleThreadedExecutor. Both run on one thread, so the nodes need no locks.
        ex = EventsExecutor() if executor == "events" else SingleThreadedExecutor()
        ex.add_node(node)
        # Everything built so far (modules, numpy, the node) lives as long as the process:
        # moved out of the collector's sight, a full collection no longer walks it, and the
        # 1 kHz callbacks are not held up for milliseconds by one.
        gc.collect()
        gc.freeze()
        if run is not None:   # a node with its own loop (the simulator) serves callbacks itself
            run(node, ex)
        else:
            # spin_once in a loop, not spin(): control returns to Python between callbacks, so
            # the signal flag is seen promptly.
            while not _stop_signals and rclpy.ok():
                ex.spin_once(timeout_sec=0.05)
        if _stop_signals:
            node.get_logger().info(f"{signal.Signals(_stop_signals[0]).name}: shutting down")
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as e:  # noqa: BLE001 - a start-up error gets one clear line, not a traceback
        import sys
        who = node.get_name() if node is not None else getattr(make_node, "__name__", "node").replace("Node", "").lower()
        print(f"[{who}] fatal: {e}", file=sys.stderr)
        code = 1
    finally:
        if node is not None:
            if on_shutdown is not None:
                try:
                    on_shutdown(node)
                except Exception:  # noqa: BLE001 - shutting down: best effort
                    pass
            node.destroy_node()
        rclpy.try_shutdown()
    return code
