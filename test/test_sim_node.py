"""The simulator node (``ros2 run gravsnake sim``) through its ROS interfaces.

Real nodes in their own processes (:class:`rostools.NodeProcess`), a test client in this one.
Only one simulator runs at a time (they would share the topics of the session's domain):
each class owns its processes for its tests, every other test starts and stops its own.
The test publishes /tilt/setpoint and /brakes/command itself only where the test is about
the simulator's reaction to bad or missing commands; elsewhere the real controller drives.
"""

from __future__ import annotations

import re
import signal
import threading
import time

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.context import Context
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from gravsnake_control.robot.description import load_description
from gravsnake_control.ros.ros_util import LATCHED_QOS
from gravsnake_control.units import DEG, TILT_LIMIT
from gravsnake_interfaces.action import MoveLink, SetBrakes
from gravsnake_interfaces.msg import Brakes, Outcome, TiltSetpoint
from rostools import Client, NodeProcess, cpu_burner, wait_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]

PROTO = load_description("prototype")
LONG = load_description("long_arm")
RES = PROTO.encoder.resolution            # one encoder count, rad (same on both arms)
JS_PERIOD = 2_000_000                     # ns: joint_states at 500 Hz of sim time
CLOCK_PERIOD = 10_000_000                 # ns: /clock at 100 Hz of sim time
CMD_TIMEOUT = PROTO.servo.cmd_timeout     # s
# Every message, however far the test client falls behind (it is slower than the nodes).
DEEP = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20000,
                  reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
DEEP_LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20000,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)


# ------------------------------------------------------------------------------ helpers
class Recorder:
    """Records topics in the background with rclpy's EventsExecutor, which keeps up with
    1000 joint_states a second where the test Client's MultiThreadedExecutor falls seconds
    behind. ``topics``: (type, name, qos); all subscribed before spinning starts."""

    def __init__(self, name: str, topics):
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node(name, context=self.context)
        self.records: dict[str, list] = {}
        self._lock = threading.Lock()
        for msg_type, topic, qos in topics:
            self.records[topic] = buf = []
            self.node.create_subscription(msg_type, topic, self._keeper(buf), qos)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _keeper(self, buf):
        def cb(msg):
            with self._lock:
                buf.append((time.monotonic(), msg))
        return cb

    def _spin(self):
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception:  # noqa: BLE001 - the context shut down under us at the end of a test
            pass

    def last(self, topic: str):
        with self._lock:
            buf = self.records[topic]
            return buf[-1][1] if buf else None

    def messages(self, topic: str) -> list:
        with self._lock:
            return [m for _, m in self.records[topic]]

    def timed(self, topic: str) -> list:
        with self._lock:
            return list(self.records[topic])

    def close(self):
        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


JS = (JointState, "/joint_states", None)
CLOCK = (Clock, "/clock", None)
BRAKE_STATE = (Brakes, "/brakes/state", "latched")
DIAG = (DiagnosticArray, "/diagnostics", None)


def recorder(name: str, *topics) -> Recorder:
    return Recorder(name, [(t, n, DEEP_LATCHED if q == "latched" else DEEP) for t, n, q in topics])


def ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def stamp_of(ns_: int) -> Time:
    return Time(sec=ns_ // 1_000_000_000, nanosec=ns_ % 1_000_000_000)


def start_sim(tmp_path, **params) -> NodeProcess:
    params.setdefault("use_sim_time", True)
    return NodeProcess("sim", params, log_dir=tmp_path)


def start_controller(tmp_path, **params) -> NodeProcess:
    params.setdefault("use_sim_time", True)
    return NodeProcess("controller", params, log_dir=tmp_path)


def stop_clean(proc: NodeProcess, sig=signal.SIGINT) -> None:
    """Stop a node; it must exit 0 without a traceback."""
    rc = proc.stop(sig)
    out = proc.output()
    assert rc == 0, f"{proc.name} exited {rc} on {sig!r}:\n{out[-3000:]}"
    assert "Traceback" not in out, f"{proc.name} printed a traceback on {sig!r}:\n{out[-3000:]}"


def latest_js(rec: Recorder) -> int:
    m = rec.last("/joint_states")
    return -1 if m is None else ns(m.header.stamp)


def wait_sim_time(rec: Recorder, t_ns: int, timeout: float, what: str = "") -> None:
    wait_until(lambda: latest_js(rec) >= t_ns, timeout,
               what or f"joint_states stamped {t_ns * 1e-9:.3f} s")


def wait_clock(rec: Recorder, t_ns: int, timeout: float) -> None:
    wait_until(lambda: (m := rec.last("/clock")) is not None and ns(m.clock) >= t_ns, timeout,
               f"/clock at {t_ns * 1e-9:.3f} s")


def wait_heard(rec: Recorder, timeout: float = 30.0) -> None:
    """Wait until every recorded topic has been heard (each matches on its own)."""
    for topic in rec.records:
        wait_until(lambda: rec.last(topic) is not None, timeout, f"a message on {topic}")


def js_between(rec: Recorder, t0: int, t1: int) -> list:
    return [m for m in rec.messages("/joint_states") if t0 <= ns(m.header.stamp) <= t1]


def wait_log(proc: NodeProcess, pattern: str, timeout: float = 5.0) -> str:
    """Wait for a log line matching ``pattern`` (regex); return it."""
    found = []

    def seen():
        found[:] = [ln for ln in proc.output().splitlines() if re.search(pattern, ln)]
        return bool(found)

    wait_until(seen, timeout, f"a log line of {proc.name} matching {pattern!r}")
    return found[0]


def publish_until_logged(pub, rec: Recorder, sim: NodeProcess, make, pattern: str, age: int = 0):
    """Publish ``make()`` stamped with the newest joint_states stamp + ``age`` every 50 ms until
    the simulator logs ``pattern``: on a loaded machine the test can hear joint_states over
    0.1 s late, and then a command stamped "now" is already stale when it arrives."""
    def attempt():
        msg = make()
        msg.header.stamp = stamp_of(latest_js(rec) + age)
        pub.publish(msg)
        try:
            return wait_log(sim, pattern, timeout=0.05)
        except AssertionError:
            return None
    return wait_until(attempt, 10, f"a log line of sim matching {pattern!r}")


class Commander:
    """Publishes a tilt setpoint and/or a brake command at 50 Hz (wall), stamped with the
    newest joint_states stamp heard, like a controller that answers late."""

    def __init__(self, client: Client, rec: Recorder, tilt: float | None = None,
                 brakes: dict | None = None):
        node = client.node
        self.client, self.rec, self.tilt, self.brakes = client, rec, tilt, brakes
        self._tilt_pub = node.create_publisher(TiltSetpoint, "/tilt/setpoint", 10)
        self._brake_pub = node.create_publisher(Brakes, "/brakes/command", 10)
        self._timer = node.create_timer(0.02, self._tick)

    def _tick(self):
        stamp = latest_js(self.rec)
        if stamp < 0:
            return
        if self.brakes is not None:
            self._brake_pub.publish(Brakes(header=self._header(stamp), name=list(self.brakes),
                                           engaged=list(self.brakes.values())))
        if self.tilt is not None:
            self._tilt_pub.publish(TiltSetpoint(header=self._header(stamp), position=self.tilt))

    @staticmethod
    def _header(stamp):
        return Header(stamp=stamp_of(stamp))

    def close(self):
        self._timer.cancel()
        self.client.node.destroy_timer(self._timer)
        self.client.node.destroy_publisher(self._tilt_pub)
        self.client.node.destroy_publisher(self._brake_pub)


def matched_publisher(client: Client, msg_type, topic: str):
    """A publisher the simulator's subscription has matched."""
    pub = client.node.create_publisher(msg_type, topic, 10)
    wait_until(lambda: pub.get_subscription_count() > 0, 10, f"the simulator subscribing {topic}")
    return pub


# ------------------------------------------------------------- a realtime sim, no controller
def assert_gaps_are_logged_stalls(sim: NodeProcess, gaps: np.ndarray, period: int) -> None:
    """Every step ``period`` apart, but where the simulator logged a stall (real time drops the
    backlog): there a whole number of periods, at most one such gap per stall logged."""
    long = gaps[gaps != period]
    stalls = sim.output().count("behind the clock (the machine stalled)")
    assert np.all(long % period == 0) and np.all(long > 0), f"steps of {long} ns, not {period}"
    assert long.size <= stalls, f"{long.size} gaps ({long} ns) but {stalls} stalls logged"


@pytest.fixture(scope="class")
def rt(tmp_path_factory):
    """prototype, full dynamics, realtime, default (folded) start, nobody commanding."""
    tmp = tmp_path_factory.mktemp("rt")
    rec = recorder("test_sim_rt_rec", JS, CLOCK, BRAKE_STATE, DIAG)
    client = Client("test_sim_rt", use_sim_time=True)
    sim = start_sim(tmp)
    try:
        wait_heard(rec)
        wait_sim_time(rec, 300_000_000, 30, "the simulator's first 0.3 s")
        yield sim, client, rec
    finally:
        client.close()
        rec.close()
        stop_clean(sim, signal.SIGINT)


class TestRealtime:
    def test_joint_states_contract(self, rt):
        sim, client, rec = rt
        t0 = latest_js(rec)
        wait_sim_time(rec, t0 + 200_000_000, 10)
        msgs = js_between(rec, 0, latest_js(rec))
        names = [f"joint_{i}" for i in range(1, PROTO.n + 1)] + ["azimuth"]
        assert all(list(m.name) == names for m in msgs)
        assert all(len(m.position) == PROTO.n + 1 and len(m.velocity) == PROTO.n + 1 for m in msgs)
        stamps = np.array([ns(m.header.stamp) for m in msgs])
        # one every 1/joint_state_rate of sim time, none lost (the first ones may go out
        # before discovery has matched the recorder: joint_states are VOLATILE), except where
        # the machine stalled the sim: it says so and skips whole periods
        assert np.all(stamps % JS_PERIOD == 0)
        assert_gaps_are_logged_stalls(sim, np.diff(stamps), JS_PERIOD)
        # positions in rad: the folded start (178, -178 deg) within one count; at rest
        q0 = PROTO.configuration("folded")
        for m in msgs:
            assert abs(m.position[0]) <= RES
            assert np.all(np.abs(np.asarray(m.position[1:PROTO.n]) - q0) <= RES)
            assert m.position[PROTO.n] == 0.0           # the azimuth: the base's orientation
            assert list(m.velocity) == [0.0] * (PROTO.n + 1)

    def test_brake_state_latched_all_engaged(self, rt):
        sim, client, rec = rt
        first = rec.messages("/brakes/state")[0]    # the newest state when discovery matched
        assert list(first.name) == PROTO.passive_joint_names and all(first.engaged)
        infos = client.node.get_publishers_info_by_topic("/brakes/state")
        assert [i.qos_profile.durability for i in infos] == [DurabilityPolicy.TRANSIENT_LOCAL]
        # a late subscriber gets the current state at once
        late = []
        client.node.create_subscription(Brakes, "/brakes/state", late.append, LATCHED_QOS)
        wait_until(lambda: late, 5, "the latched /brakes/state")
        assert list(late[0].name) == PROTO.passive_joint_names and all(late[0].engaged)
        # sent on change only, as the hardware node sends it: 100 joint_states, no brake changed
        n, t = len(rec.messages("/brakes/state")), latest_js(rec)
        wait_sim_time(rec, t + 200_000_000, 10)
        assert len(rec.messages("/brakes/state")) == n

    def test_clock_rate(self, rt):
        sim, client, rec = rt
        wait_clock(rec, latest_js(rec) + 200_000_000, 10)
        ticks = np.array([ns(m.clock) for m in rec.messages("/clock")])
        assert_gaps_are_logged_stalls(sim, np.diff(ticks), CLOCK_PERIOD)
        assert np.all(ticks % CLOCK_PERIOD == 0)

    def test_realtime_pacing(self, rt):
        sim, client, rec = rt
        c0 = ns(rec.last("/clock").clock)
        w0 = time.monotonic()
        wait_clock(rec, c0 + 2_000_000_000, 8)
        ratio = 2.0 / (time.monotonic() - w0)
        print(f"realtime pacing: {ratio:.3f} x wall")
        assert 0.5 < ratio < 1.5

    def test_bad_tilt_setpoints_ignored(self, rt):
        sim, client, rec = rt
        pub = matched_publisher(client, TiltSetpoint, "/tilt/setpoint")
        fresh = latest_js(rec)
        bad = [   # (setpoint, stamp relative to the newest joint_states, the log line)
            (float("nan"), 0, r"rejected tilt setpoint: tilt position: nan is not finite"),
            (10 * DEG, 0, r"rejected tilt setpoint: tilt position 10\.0+ deg outside the limits of joint_1"),
            (1 * DEG, -500_000_000, r"ignoring a stale tilt setpoint stamped"),
            (1 * DEG, 10_000_000_000, r"ignoring a tilt setpoint stamped .* in the future"),
        ]
        for position, age, pattern in bad:
            publish_until_logged(pub, rec, sim, lambda: TiltSetpoint(position=position), pattern, age)
        wait_sim_time(rec, fresh + 300_000_000, 10)
        q0 = PROTO.configuration("folded")
        for m in js_between(rec, fresh, latest_js(rec)):
            assert abs(m.position[0]) <= RES, "the tilt moved on a bad setpoint"
            assert np.all(np.abs(np.asarray(m.position[1:PROTO.n]) - q0) <= RES)

    def test_bad_brake_commands_ignored(self, rt):
        sim, client, rec = rt
        pub = matched_publisher(client, Brakes, "/brakes/command")
        fresh = latest_js(rec)
        for names, engaged, pattern in (
                (["joint_2", "joint_9"], [False, False], r"rejected brake command: unknown brake joint 'joint_9'"),
                (["joint_2", "joint_3"], [False], r"rejected brake command: 2 names but 1 engaged flags")):
            publish_until_logged(pub, rec, sim, lambda: Brakes(name=names, engaged=engaged), pattern)
        wait_sim_time(rec, fresh + 200_000_000, 10)
        # /brakes/state is sent on change: none since, and the latched state all engaged
        states = [m for m in rec.messages("/brakes/state") if ns(m.header.stamp) >= fresh]
        assert all(all(m.engaged) for m in states + [rec.last("/brakes/state")]), "a brake released on a bad command"

    def test_bad_fault_parameters_refused(self, rt):
        sim, client, rec = rt
        (r,) = client.set_parameters("sim", {"fault_holding_scale": ["joint_9:0.5"]})
        assert not r.successful and "unknown joint(s) ['joint_9']" in r.reason, r.reason
        for entry in ("joint_2:1.5", "joint_2:-0.1", "joint_2", "joint_2:nan"):
            (r,) = client.set_parameters("sim", {"fault_holding_scale": [entry]})
            assert not r.successful and "needs a scale in [0, 1]" in r.reason, (entry, r.reason)
        (r,) = client.set_parameters("sim", {"fault_brake_fails_release": ["joint_1"]})
        assert not r.successful and "unknown joint(s) ['joint_1']" in r.reason, r.reason
        (v,) = client.get_parameters("sim", ["fault_holding_scale"])
        assert list(v.string_array_value) == [""], "a refused value was applied"
        (r,) = client.set_parameters("sim", {"fault_holding_scale": ["joint_3:0.5"]})
        assert r.successful, r.reason
        (r,) = client.set_parameters("sim", {"fault_holding_scale": [""]})
        assert r.successful

    def test_encoder_dropout(self, rt):
        sim, client, rec = rt
        assert client.set_parameters("sim", {"fault_encoder_dropout": True})[0].successful
        try:
            c0 = ns(rec.last("/clock").clock)
            wait_clock(rec, c0 + 100_000_000, 10)
            n, last = len(rec.messages("/joint_states")), latest_js(rec)
            wait_clock(rec, c0 + 400_000_000, 10)     # the clock runs on ...
            assert len(rec.messages("/joint_states")) == n, "joint_states during a dropout"
            assert last < c0 + 100_000_000
        finally:
            assert client.set_parameters("sim", {"fault_encoder_dropout": False})[0].successful
        c1 = ns(rec.last("/clock").clock)
        wait_sim_time(rec, c1, 10, "joint_states again after the dropout")

    def test_joint_states_loss(self, rt):
        sim, client, rec = rt
        assert client.set_parameters("sim", {"fault_joint_states_loss": 0.5})[0].successful
        try:
            c0 = ns(rec.last("/clock").clock) + 200_000_000   # margin: the recorder may lag
            wait_clock(rec, c0 + 1_050_000_000, 10)
        finally:
            assert client.set_parameters("sim", {"fault_joint_states_loss": 0.0})[0].successful
        wait_sim_time(rec, c0 + 1_000_000_000, 10)
        got = len(js_between(rec, c0 + 1, c0 + 1_000_000_000))
        print(f"loss 0.5: {got} of 500 joint_states")
        assert 0.4 * 500 < got < 0.6 * 500

    def test_joint_states_delay(self, rt):
        sim, client, rec = rt

        def lag(t0: int, t1: int) -> float:
            """Median of (sim time when received - stamp) of the joint_states received while
            /clock was in [t0, t1], s; sim time from the wall clock and /clock's offset."""
            clocks = [(w, ns(m.clock)) for w, m in rec.timed("/clock") if t0 <= ns(m.clock) <= t1]
            offset = np.median([w - c * 1e-9 for w, c in clocks])     # wall - sim
            w0, w1 = clocks[0][0], clocks[-1][0]
            js = [(w, ns(m.header.stamp)) for w, m in rec.timed("/joint_states") if w0 <= w <= w1]
            return float(np.median([w - offset - s * 1e-9 for w, s in js]))

        c0 = ns(rec.last("/clock").clock)
        wait_clock(rec, c0 + 500_000_000, 10)
        base = lag(c0, c0 + 500_000_000)
        assert client.set_parameters("sim", {"fault_joint_states_delay": 0.02})[0].successful
        try:
            c1 = ns(rec.last("/clock").clock)
            wait_clock(rec, c1 + 600_000_000, 10)
            delayed = lag(c1 + 100_000_000, c1 + 600_000_000)
        finally:
            assert client.set_parameters("sim", {"fault_joint_states_delay": 0.0})[0].successful
        print(f"joint_states lag: {base * 1e3:.1f} ms, with a 20 ms delay {delayed * 1e3:.1f} ms")
        assert 0.010 < delayed - base < 0.035
        # still one message per period: the stamps are shifted, none lost
        stamps = np.array([ns(m.header.stamp) for m in js_between(rec, c1 + 100_000_000, c1 + 500_000_000)])
        assert np.all(np.diff(stamps) == JS_PERIOD)

    def test_a_stall_drops_whole_periods(self, rt):
        # The simulator stopped for 0.3 s (a stalled machine) drops the backlog instead of
        # racing through it; the stamps after it stay on the joint_states and /clock grids.
        sim, client, rec = rt
        c0 = ns(rec.last("/clock").clock)
        sim.proc.send_signal(signal.SIGSTOP)
        try:
            time.sleep(0.3)     # the stall itself, not a synchronisation
        finally:
            sim.proc.send_signal(signal.SIGCONT)
        wait_clock(rec, c0 + 500_000_000, 10)
        stamps = np.array([ns(m.header.stamp) for m in js_between(rec, c0, latest_js(rec))])
        ticks = np.array([ns(m.clock) for m in rec.messages("/clock") if ns(m.clock) >= c0])
        jumps = np.diff(ticks)[np.diff(ticks) != CLOCK_PERIOD]
        assert jumps.size >= 1 and np.all(jumps % CLOCK_PERIOD == 0), f"/clock jumps {jumps}"
        assert np.all(stamps % JS_PERIOD == 0) and np.all(ticks % CLOCK_PERIOD == 0)
        wait_log(sim, re.escape("behind the clock (the machine stalled); skipping"))


# ----------------------------------------------- long_arm, reduced dynamics, given positions
LONG_Q0 = [30.0 * DEG, 10.0 * DEG, -20.0 * DEG, 150.0 * DEG, -170.0 * DEG]


@pytest.fixture(scope="class")
def long_reduced(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("long")
    rec = recorder("test_sim_long_rec", JS, BRAKE_STATE, DIAG)
    client = Client("test_sim_long", use_sim_time=True)
    sim = start_sim(tmp, robot_description="long_arm", dynamics="reduced",
                    initial_positions=LONG_Q0, initial_configuration="folded")
    try:
        wait_heard(rec)
        wait_sim_time(rec, 200_000_000, 30, "the simulator's first 0.2 s")
        yield sim, client, rec
    finally:
        client.close()
        rec.close()
        stop_clean(sim, signal.SIGTERM)


class TestLongArmReduced:
    def test_contract_and_initial_positions(self, long_reduced):
        sim, client, rec = long_reduced
        m = rec.last("/joint_states")
        assert list(m.name) == [f"joint_{i}" for i in range(1, 7)] + ["azimuth"]
        assert abs(m.position[0]) <= RES
        assert np.all(np.abs(np.asarray(m.position[1:LONG.n]) - LONG_Q0) <= RES), "initial_positions not used"
        assert list(m.velocity) == [0.0] * 7 and m.position[LONG.n] == 0.0
        b = rec.last("/brakes/state")
        assert list(b.name) == LONG.passive_joint_names and all(b.engaged)
        assert "with reduced dynamics" in sim.output() and "'long_arm' (6 links)" in sim.output()

    def test_two_released_joints_are_a_modelling_error(self, long_reduced):
        sim, client, rec = long_reduced
        t0 = latest_js(rec)
        cmd = Commander(client, rec, tilt=1.0 * DEG, brakes={"joint_3": False, "joint_4": False})
        try:
            def diag_error():
                d = rec.last("/diagnostics")
                return d is not None and d.status[0].level == DiagnosticStatus.ERROR and d
            d = wait_until(diag_error, 10, "an ERROR on /diagnostics")
            msg = d.status[0].message
            assert "reduced model: 2 passive joints released at once (joint_3, joint_4)" in msg, msg
            wait_log(sim, r"ERROR.*plant: reduced model: 2 passive joints released at once")
            t1 = latest_js(rec)
            wait_sim_time(rec, t1 + 500_000_000, 10)
            during = js_between(rec, t0, latest_js(rec))
            # the tilt follows its setpoint; no passive joint moves
            assert any(abs(m.position[0] - 1.0 * DEG) <= RES for m in during), "the tilt did not follow"
            for m in during:
                assert np.all(np.abs(np.asarray(m.position[1:LONG.n]) - LONG_Q0) <= RES), "a passive joint moved"
            states = [m for m in rec.messages("/brakes/state") if ns(m.header.stamp) >= t1]
            assert all(list(m.engaged) == [True, False, False, True, True]
                       for m in states + [rec.last("/brakes/state")]), "the two brakes did not stay released"
        finally:
            cmd.close()
        # the commands stop: the drive returns the tilt to 0, the brakes engage (fail-safe)
        wait_until(lambda: all(rec.last("/brakes/state").engaged), 10, "the brakes' fail-safe")
        t2 = latest_js(rec)
        wait_sim_time(rec, t2 + 600_000_000, 10)
        assert abs(rec.last("/joint_states").position[0]) <= RES


# ------------------------------------------------------------------ with the real controller
def run_pair(tmp_path, rec: Recorder, **sim_params):
    """A fast-mode simulator (experiment 1's configuration) and a controller, in lock-step,
    and ``rec`` hearing every topic."""
    sim = start_sim(tmp_path, mode="fast", initial_configuration="experiment_1", **sim_params)
    ctl = start_controller(tmp_path)
    wait_log(sim, r"fast mode: in lock-step with the controller", timeout=30)
    wait_heard(rec)
    return sim, ctl


def test_fast_mode_locks_only_onto_a_controller_that_answers(tmp_path):
    """A node that repeats commands stamped with its clock but reads no joint_states (a
    restarted controller whose joint_states reader has not matched yet) is not an answer:
    the sim stays at real time. The real controller then locks it."""
    rec = recorder("test_sim_deaf_rec", CLOCK)
    deaf = Client("test_sim_deaf", use_sim_time=True)
    sim = ctl = None
    stop = threading.Event()
    tilt_pub = deaf._create(lambda: deaf.node.create_publisher(TiltSetpoint, "/tilt/setpoint", 10))
    brake_pub = deaf._create(lambda: deaf.node.create_publisher(Brakes, "/brakes/command", 10))
    names = list(PROTO.passive_joint_names)

    def repeat():            # 50 Hz of wall time, stamped with the node's (simulated) clock
        while not stop.wait(0.02):
            header = Header(stamp=deaf.node.get_clock().now().to_msg())
            brake_pub.publish(Brakes(header=header, name=names, engaged=[True] * len(names)))
            tilt_pub.publish(TiltSetpoint(header=header))

    thread = threading.Thread(target=repeat, daemon=True)
    try:
        sim = start_sim(tmp_path, mode="fast", initial_configuration="experiment_1")
        thread.start()
        wait_until(lambda: tilt_pub.get_subscription_count() > 0 and brake_pub.get_subscription_count() > 0,
                   30, "the simulator hearing the repeats")
        wait_clock(rec, 0, 30)
        t0 = ns(rec.last("/clock").clock)
        wait_clock(rec, t0 + 1_500_000_000, 30)      # 1.5 s of repeats, at real time
        assert "in lock-step" not in sim.output(), sim.output()[-2000:]
        stop.set()
        thread.join(5)
        ctl = start_controller(tmp_path)
        wait_log(sim, r"fast mode: in lock-step with the controller", timeout=30)
    finally:
        stop.set()
        deaf.close()
        rec.close()
        if ctl is not None:
            stop_clean(ctl)
        if sim is not None:
            stop_clean(sim)


def release(client: Client, joint: str, expect_success: bool = True):
    ac = client.action_client(SetBrakes, "/controller/set_brakes")
    gh = client.send_goal(ac, SetBrakes.Goal(name=[joint], engaged=[False]))
    assert gh.accepted
    _status, res = client.result(gh, 20)
    assert res.success == expect_success, res.outcome.message
    return res


def move(client: Client, joint: str, target: float, timeout: float = 0.0):
    ac = client.action_client(MoveLink, "/controller/move_link")
    gh = client.send_goal(ac, MoveLink.Goal(joint=joint, target=target, timeout=timeout))
    assert gh.accepted
    return gh


def move_start(msgs: list, after: int) -> int:
    """Index of the first joint_states after stamp ``after`` in which the tilt has left its
    rest reading."""
    i0 = next(i for i, m in enumerate(msgs) if ns(m.header.stamp) >= after)
    rest = msgs[i0].position[0]
    for i in range(i0, len(msgs)):
        if msgs[i].position[0] != rest:
            return i
    raise AssertionError("the tilt never moved")


# The first swing of experiment 1 (35 deg, through the target at 1.8 s, 52 deg at 2 s), not
# its 10 s of settling. Not a multiple of the 2 ms sample period: the controller compares
# differences of absolute float stamps with it, which round either way at exactly 2.000 s and
# end the move one sample early or late depending on when it started.
MOVE_TIMEOUT = 2.001


def experiment_1(tmp_path, burn: bool = False):
    """Release joint_2, move it 35 -> 50 deg (stopped after MOVE_TIMEOUT); the joint_states
    relative to the move's start."""
    rec = recorder("test_sim_det_rec", JS)
    client = Client("test_sim_det", use_sim_time=True)
    burners = []
    sim = ctl = None
    try:
        # A long lockstep_timeout: on a loaded machine (other jobs, the burners) a controller
        # can be starved of the CPU for seconds, and the lock must not give up on it then.
        sim, ctl = run_pair(tmp_path, rec, lockstep_timeout=30.0)
        if burn:
            burners = [cpu_burner() for _ in range(2)]
        w0, s0 = time.monotonic(), latest_js(rec)
        release(client, "joint_2")
        released = latest_js(rec)
        wait_sim_time(rec, released + 300_000_000, 20)     # rest, released, before the move
        status, res = client.result(move(client, "joint_2", 50 * DEG, MOVE_TIMEOUT), 120)
        msgs = rec.messages("/joint_states")
        i0 = move_start(msgs, released)
        start = ns(msgs[i0].header.stamp)
        end = start + round((res.elapsed + 0.3) * 500) * JS_PERIOD   # a whole number of samples
        wait_sim_time(rec, end, 30)
        rate = (latest_js(rec) - s0) * 1e-9 / (time.monotonic() - w0)
        msgs = rec.messages("/joint_states")
        stamps = np.array([ns(m.header.stamp) for m in msgs])
        assert np.all(np.diff(stamps) == JS_PERIOD), "joint_states lost or out of order"
        pre = 100                                   # 0.2 s of rest before the move starts
        assert i0 >= pre
        window = slice(i0 - pre, i0 + (end - start) // JS_PERIOD)
        traj = np.array([list(m.position) + list(m.velocity) for m in msgs[window]])
        lost = [ln for ln in sim.output().splitlines() if "no answer" in ln]
        return status, res, stamps[window] - start, traj, start, rate, lost
    finally:
        for b in burners:
            b.kill()
            b.wait(5)
        client.close()
        rec.close()
        if ctl is not None:
            ctl.stop()
        if sim is not None:
            stop_clean(sim, signal.SIGTERM)


def test_lockstep_is_deterministic(tmp_path):
    # idle, then both cores burning: the same trajectory, bit for bit
    runs = [experiment_1(tmp_path / "a"), experiment_1(tmp_path / "b", burn=True)]
    for status, res, rel, traj, start, rate, lost in runs:
        print(f"move start at sim {start * 1e-9:.3f} s: {res.outcome.message!r}, elapsed "
              f"{res.elapsed!r}; lock-step at {rate:.2f}x wall")
    (s0, r0, rel0, tr0, start0, _, lost0) = runs[0]
    assert r0.outcome.code == Outcome.TIMEOUT, r0.outcome.message
    assert 50 * DEG < r0.final_angle < 60 * DEG and 0.5 * DEG < r0.max_tilt <= TILT_LIMIT
    assert (r0.k, r0.k1, r0.k2, r0.tf1) == (12.0, 1.2, 0.2, 0.0)
    for status, res, rel, traj, start, rate, lost in runs[1:]:
        assert status == s0
        assert (res.success, res.outcome.code, res.outcome.message) == \
            (r0.success, r0.outcome.code, r0.outcome.message)
        assert (res.final_angle, res.final_error, res.max_tilt) == (r0.final_angle, r0.final_error, r0.max_tilt)
        # elapsed: the controller subtracts absolute stamps in float seconds (ULP differences)
        assert abs(res.elapsed - r0.elapsed) < 1e-9
        assert np.array_equal(rel, rel0)
        if not np.array_equal(traj, tr0):
            diff = np.argwhere(traj != tr0)
            i, j = diff[0]
            names = [*PROTO.joint_names, PROTO.azimuth.joint]      # as joint_states has them
            col = ("position" if j < len(names) else "velocity") + f" of {names[j % len(names)]}"
            same_pos = np.array_equal(traj[:, :len(names)], tr0[:, :len(names)])
            raise AssertionError(
                f"joint_states differ in {len(diff)} values (positions {'identical' if same_pos else 'too'}, "
                f"largest difference {np.abs(traj - tr0).max():.3g}), the first {rel[i] * 1e-9:+.3f} s "
                f"from the move's start, {col}: {traj[i, j]!r} vs {tr0[i, j]!r} (moves started at "
                f"sim {start * 1e-9:.3f} s and {start0 * 1e-9:.3f} s); lock-step lost: {lost0 + lost}")


@pytest.fixture(scope="class")
def pair(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pair")
    rec = recorder("test_sim_pair_rec", JS, BRAKE_STATE, DIAG)
    client = Client("test_sim_pair", use_sim_time=True)
    sim = ctl = None
    try:
        sim, ctl = run_pair(tmp, rec)
        yield sim, ctl, client, rec
    finally:
        client.close()
        rec.close()
        if ctl is not None:
            ctl.stop()
        if sim is not None:
            stop_clean(sim, signal.SIGTERM)


class TestFaultsWithController:
    def test_brake_fails_release(self, pair):
        sim, ctl, client, rec = pair
        assert client.set_parameters("sim", {"fault_brake_fails_release": ["joint_2"]})[0].successful
        try:
            t0 = latest_js(rec)
            res = release(client, "joint_2", expect_success=False)
            assert res.outcome.code == Outcome.BRAKE_FAULT, res.outcome.message
            states = [m for m in rec.messages("/brakes/state") if ns(m.header.stamp) >= t0]
            assert all(all(m.engaged) for m in states + [rec.last("/brakes/state")]), "joint_2's brake released"
            assert any("brake joint_2: failed to release" in d.status[0].message
                       for d in rec.messages("/diagnostics"))
        finally:
            assert client.set_parameters("sim", {"fault_brake_fails_release": [""]})[0].successful

    def test_holding_scale_makes_a_loaded_brake_slip(self, pair):
        sim, ctl, client, rec = pair
        q3 = rec.last("/joint_states").position[2]
        assert client.set_parameters("sim", {"fault_holding_scale": ["joint_3:0.0"]})[0].successful
        try:
            release(client, "joint_2")
            gh = move(client, "joint_2", 50 * DEG)
            wait_until(lambda: abs(rec.last("/joint_states").position[2] - q3) > 1 * DEG, 30,
                       "joint_3 slipping under the tilt")
            gh.cancel_goal_async()
            client.result(gh, 30)
        finally:
            assert client.set_parameters("sim", {"fault_holding_scale": [""]})[0].successful


# --------------------------------------------------------------------- start-up and shutdown
def test_bad_start_parameters_exit_with_one_line(tmp_path):
    cases = {
        "dynamics": ({"dynamics": "bogus"}, "parameter 'dynamics' must be 'full' or 'reduced', not 'bogus'"),
        "mode": ({"mode": "bogus"}, "parameter 'mode' must be 'realtime' or 'fast', not 'bogus'"),
        "description": ({"robot_description": str(tmp_path / "nope.yaml")}, "cannot read robot description"),
        "positions": ({"initial_positions": [0.1, 0.2, 0.3]}, "parameter 'initial_positions' has 3 entries"),
    }
    procs = {k: start_sim(tmp_path, **p) for k, (p, _) in cases.items()}
    for key, proc in procs.items():
        try:
            proc.proc.wait(30)
        finally:
            proc.kill()
        out = proc.output()
        lines = [ln for ln in out.splitlines() if ln.strip()]
        assert proc.proc.returncode != 0, f"{key}: exited 0\n{out}"
        assert "Traceback" not in out, f"{key}: traceback\n{out}"
        assert len(lines) == 1 and "] fatal: " in lines[0] and cases[key][1] in lines[0], \
            f"{key}: expected one line with {cases[key][1]!r}, got:\n{out}"


def test_sigint_and_sigterm_exit_zero(tmp_path):
    procs = {sig: start_sim(tmp_path / sig.name, dynamics="reduced", mode="fast")
             for sig in (signal.SIGINT, signal.SIGTERM)}
    for proc in procs.values():
        wait_log(proc, r"simulating 'prototype'", timeout=30)
    for sig, proc in procs.items():
        stop_clean(proc, sig)
