"""The controller node through its ROS interfaces, against the simulator in lock-step.

Every node runs in its own process (``sim`` with ``mode:=fast dynamics:=full``, ``controller``),
all on simulated time; the test talks to them only as ``ros2 action send_goal`` and
``ros2 param`` would: an rclpy ActionClient, the parameter services, topic subscriptions.
Expected physics comes from the core on the same description: the ROS results must agree
with :func:`gravsnake_sim.closed_loop.run_move` (the controller's logic against the same
MuJoCo plant without ROS) to within an encoder count.
"""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest
from action_msgs.msg import GoalStatus
from rcl_interfaces.srv import DescribeParameters
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from gravsnake_control.laws import move as mv
from gravsnake_control.errors import OutcomeCode
from gravsnake_control.robot.description import load_description
from gravsnake_control.laws.law import Gains
from gravsnake_control.laws.lyapunov import is_certified, max_tilt_nominal
from gravsnake_control.robot.model import reduced_parameters
from gravsnake_interfaces.action import MoveLink, SetBrakes
from gravsnake_interfaces.msg import Brakes, Outcome, TiltSetpoint
from gravsnake_sim.closed_loop import run_move
from gravsnake_sim.full import FullDynamics

from rostools import Client, NodeProcess, wait_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]

DEG = math.pi / 180
DESC = load_description("prototype")
COUNT = DESC.encoder.resolution            # one encoder count, rad
LIMIT = 1.5 * DEG                          # the controller's default tilt_limit
Q_EXP1 = [35 * DEG, 30 * DEG]
Q_EXP2 = [10 * DEG, 0.0]
LOCKED = "in lock-step with the controller"     # the sim's log line
STEP, SIGMOID = MoveLink.Goal.REFERENCE_STEP, MoveLink.Goal.REFERENCE_SIGMOID
TOPICS = {"/tilt/setpoint": TiltSetpoint, "/brakes/command": Brakes, "/joint_states": JointState}
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
CONTROL = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
TILT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.BEST_EFFORT,
                  durability=DurabilityPolicy.VOLATILE)      # as the controller publishes it


def ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


# ------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def client():
    c = Client("test_controller_node", use_sim_time=True)
    for topic, typ in TOPICS.items():
        c.record(typ, topic, qos=TILT if topic == "/tilt/setpoint" else CONTROL)
    c.record(Brakes, "/brakes/state", qos=LATCHED)
    yield c
    c.close()


class Rig:
    """A sim and a controller; the client's records restart with them."""

    def __init__(self, client: Client, q0, sim: dict | None = None, ctl: dict | None = None):
        self.c = client
        self.q0 = list(q0)
        with client._lock:
            for buf in client.records.values():
                buf.clear()
        self.sim = NodeProcess("sim", {"mode": "fast", "dynamics": "full", "use_sim_time": True,
                                       "initial_positions": [float(x) for x in q0], **(sim or {})})
        self.ctl = None
        self.start_controller(ctl)
        self.move_ac = client.action_client(MoveLink, "/controller/move_link", timeout=30.0)
        self.brake_ac = client.action_client(SetBrakes, "/controller/set_brakes", timeout=30.0)

    def start_controller(self, ctl: dict | None = None):
        locked = self.sim.output().count(LOCKED)
        self.ctl = NodeProcess("controller", {"use_sim_time": True, **(ctl or {})})
        # answering joint_states: the sim says so (a command stamped with /clock before the
        # controller's first joint_states would pass for an answer)
        wait_until(lambda: self.sim.output().count(LOCKED) > locked, 40.0,
                   "the sim in lock-step with the controller")
        if hasattr(self, "brake_ac"):    # a restart: the new servers on the graph
            wait_until(lambda: self.brake_ac.server_is_ready() and self.move_ac.server_is_ready(), 30.0,
                       "the restarted controller's action servers")
        wait_until(lambda: self.c.last("/joint_states") is not None and self.c.last("/brakes/command")
                   is not None, 20.0, "joint_states and brake commands recorded")

    def stop(self) -> None:
        try:
            if self.ctl is not None:
                code = self.ctl.stop(signal.SIGINT)
                out = self.ctl.output()
                assert code == 0, out[-3000:]
                assert "Traceback" not in out and "FATAL" not in out, out[-3000:]
        finally:
            self.sim.stop(signal.SIGINT)

    # --- helpers
    def joint(self, name="joint_2") -> float:
        js = self.c.last("/joint_states")
        return js.position[js.name.index(name)]

    def positions(self) -> list[float]:
        js = self.c.last("/joint_states")
        return [js.position[js.name.index(j)] for j in DESC.passive_joint_names]

    def set_brakes(self, names=(), engaged=(), engage_all=False, timeout=0.0, wait=10.0):
        goal = SetBrakes.Goal(name=list(names), engaged=list(engaged), engage_all=engage_all,
                              timeout=float(timeout))
        # A server that has just started can get the goal before its response writer has
        # matched this client (DDS discovery is per endpoint), and the response is lost. A
        # SetBrakes goal asks for a state, so sending it again is harmless: once, after 5 s.
        try:
            gh = self.c.send_goal(self.brake_ac, goal, timeout=5.0)
        except AssertionError:
            gh = self.c.send_goal(self.brake_ac, goal, timeout=5.0)
        assert gh.accepted
        return self.c.result(gh, wait)

    def release(self, joint="joint_2"):
        others = [j for j in DESC.passive_joint_names if j != joint]
        status, res = self.set_brakes([joint, *others], [False] + [True] * len(others))
        assert status == GoalStatus.STATUS_SUCCEEDED and res.success, res.outcome.message
        wait_until(lambda: self.brake_state().get(joint) is False, 10.0, f"{joint} released")

    def brake_state(self) -> dict:
        m = self.c.last("/brakes/state")
        return dict(zip(m.name, m.engaged)) if m else {}

    def goal(self, target, joint="joint_2", reference=STEP, duration=0.0, auto_k=False, timeout=0.0):
        return MoveLink.Goal(joint=joint, target=float(target), reference=reference,
                             duration=float(duration), auto_k=auto_k, timeout=float(timeout))

    def send(self, goal, feedback=None):
        return self.c.send_goal(self.move_ac, goal, feedback=feedback)

    def refused(self, goal) -> MoveLink.Result:
        """A goal that is accepted and then aborted at once, before anything moves."""
        before = self.positions()
        n = len(self.c.messages("/tilt/setpoint"))
        gh = self.send(goal)
        assert gh.accepted
        status, res = self.c.result(gh, 10.0)
        assert status == GoalStatus.STATUS_ABORTED and not res.success
        assert res.outcome.code != Outcome.SUCCESSFUL and res.outcome.message
        # nothing moved: every setpoint since is 0, the joints are where they were
        self.wait_js(2)
        self.sync()
        assert all(m.position == 0.0 for m in self.c.messages("/tilt/setpoint")[n:])
        assert self.positions() == before
        return res

    def sync(self) -> int:
        """Wait until the records hold the controller's answer to the newest joint_states recorded.

        The client's executor can lag the three 500 Hz topics (by a second or more on two busy
        cores), and results come on another channel: conditions on the newest commands are
        waited for (wait_until), never asserted the moment a result arrives.
        """
        stamp = ns(self.c.last("/joint_states").header.stamp)
        wait_until(lambda: ns(self.c.last("/tilt/setpoint").header.stamp) >= stamp
                   and ns(self.c.last("/brakes/command").header.stamp) >= stamp, 10.0,
                   "the records to catch up")
        return stamp

    def wait_js(self, k: int = 1):
        """Wait for k more joint_states messages (sim time passes)."""
        n = len(self.c.messages("/joint_states"))
        wait_until(lambda: len(self.c.messages("/joint_states")) >= n + k, 10.0, "joint_states")

    def setpoints_within(self, limit: float) -> None:
        sp = np.array([m.position for m in self.c.messages("/tilt/setpoint")])
        assert sp.size and np.all(np.abs(sp) <= limit + 1e-12), np.abs(sp).max() / DEG

    def set_params(self, **params):
        return self.c.set_parameters("controller", params)


MOVE_PARAMS = ("tilt_limit", "position_tolerance", "velocity_tolerance", "settle_time", "rest_time",
               "move_timeout", "tilt_return_rate", "escape_angle")


def move_settings(rig: "Rig", **override) -> dict:
    """The controller's move parameters, as run_move's keyword arguments."""
    vals = rig.c.get_parameters("controller", list(MOVE_PARAMS))
    kw = {n: v.double_value for n, v in zip(MOVE_PARAMS, vals)}
    kw["timeout"] = kw.pop("move_timeout")
    kw.update(override)
    return kw


def expected(q0, target, gains: Gains, settings: dict, **kw):
    """What the controller's logic does against the same MuJoCo plant, without ROS.

    ``lock_at_end=False``: the node reports the angle the move ended at, as measured then (the
    brake locks at arrival; the sequencer confirms the lock).
    """
    return run_move(FullDynamics(DESC, dt=1e-3, q0=q0, seed=0), "joint_2", target, gains,
                    lock_at_end=False, **{**settings, **kw})


def admitted(q, start, target, gains, settings: dict, auto_k=False) -> mv.MoveSpec:
    rp = reduced_parameters(DESC, q, "joint_2")
    kw = dict(settings)
    limit = kw.pop("tilt_limit")
    return mv.admit("joint_2", start, target, rp.A, rp.offset, gains, limit, auto_k, **kw)


def agree(res: MoveLink.Result, exp: mv.MoveResult, gains: Gains) -> None:
    """The ROS result against the core's, to within an encoder count."""
    assert res.outcome.code == exp.code, (res.outcome.message, exp.message)
    assert res.success == exp.success
    one_count = COUNT * (1 + 1e-6)             # two readings one count apart, in floating point
    assert res.final_angle == pytest.approx(exp.final_angle, abs=one_count)
    assert res.final_error == pytest.approx(exp.final_error, abs=one_count)
    # one count of angle moves the tilt of law (11) by at most (k1 + 1) / k counts
    assert res.max_tilt == pytest.approx(exp.max_tilt, abs=(gains.k1 + 1) / gains.k * COUNT)
    # The end of a move is when speed and error stay inside the tolerances for settle_time;
    # near the target the link creeps, so one count of difference on the way (the ROS run
    # starts from rest some time after the release, the core at once) shifts it by a few
    # samples to a few tenths of a second: 2 %.
    assert res.elapsed == pytest.approx(exp.elapsed, rel=0.02, abs=0.05)
    assert (res.k, res.k1, res.k2, res.tf1) == pytest.approx((gains.k, gains.k1, gains.k2, gains.tf1))


def _feedback_ok(fb: list, goal_target) -> None:
    assert fb, "no feedback"
    assert {f.phase for f in fb} <= {"ADMISSION", "ESCAPE", "MOVING", "SETTLING", "STOPPING"}
    el = [f.elapsed for f in fb]
    assert el == sorted(el)


# ------------------------------------------------------------------ 1. the experiments
def test_experiment_1_step_law_and_a_gain_change_during_the_move(client):
    gains = Gains(12.0, 1.2, 0.2, 0.0)
    rig = Rig(client, Q_EXP1, ctl={"k": 12.0, "k1": 1.2, "k2": 0.2, "tf1": 0.0})
    try:
        # parameters first (nothing moves): describe and refuse
        _check_parameters(rig)
        exp, _ = expected(Q_EXP1, 50 * DEG, gains, move_settings(rig))
        rig.release()
        fb = []
        gh = rig.send(rig.goal(50 * DEG), feedback=fb)
        assert gh.accepted
        wait_until(lambda: sum(f.phase != "ADMISSION" for f in fb) >= 3, 30.0, "the move's feedback")
        ok = rig.set_params(k=13.0)
        assert ok[0].successful
        status, res = client.result(gh, 90.0)
        rig.sync()
        agree(res, exp, gains)                    # k = 12 still: the change waits
        assert res.k == 12.0
        assert status == (GoalStatus.STATUS_SUCCEEDED if exp.success else GoalStatus.STATUS_ABORTED)
        _feedback_ok(fb, 50 * DEG)
        rig.setpoints_within(LIMIT)
        wait_until(lambda: "applies from the next move" in rig.ctl.output(), 5.0, "the log line")
        line = next(ln for ln in rig.ctl.output().splitlines() if "applies from the next move" in ln)
        assert "k = 13" in line and "k=12" in line
        assert client.get_parameters("controller", ["k"])[0].double_value == 13.0
    finally:
        rig.stop()


def test_experiment_2_sigmoid_law(client):
    gains = Gains(5.0, 1.0, 0.2, 12.0)
    rig = Rig(client, Q_EXP2, ctl={"k": 5.0, "k1": 1.0, "k2": 0.2})
    try:
        exp, trace = expected(Q_EXP2, 70 * DEG, gains, move_settings(rig, timeout=60.0))
        assert exp.code in (OutcomeCode.SUCCESSFUL, OutcomeCode.GOAL_TOLERANCE_VIOLATED), exp.message
        rig.release()
        fb = []
        gh = rig.send(rig.goal(70 * DEG, reference=SIGMOID, duration=12.0, timeout=60.0), feedback=fb)
        assert gh.accepted
        status, res = client.result(gh, 150.0)
        rig.sync()
        agree(res, exp, gains)
        assert status == (GoalStatus.STATUS_SUCCEEDED if exp.success else GoalStatus.STATUS_ABORTED)
        _feedback_ok(fb, 70 * DEG)
        rig.setpoints_within(LIMIT)
        if not exp.success:   # the released brake is kept only after a success
            wait_until(lambda: all(client.last("/brakes/command").engaged), 5.0, "brakes engaged")
    finally:
        rig.stop()


# --------------------------------------------------------- 3. parameters (run in test 1)
PARAMS = ("k", "k1", "k2", "tf1", "tilt_limit", "position_tolerance", "velocity_tolerance",
          "settle_time", "joint_state_timeout")


def _check_parameters(rig: Rig) -> None:
    c = rig.c
    req = DescribeParameters.Request(names=list(PARAMS))
    descs = c.call(DescribeParameters, "/controller/describe_parameters", req).descriptors
    for d in descs:
        assert d.description, d.name
        assert len(d.floating_point_range) == 1, d.name
        r = d.floating_point_range[0]
        assert r.from_value < r.to_value, d.name
    by = {d.name: d for d in descs}
    assert by["k"].floating_point_range[0].from_value == 1.0
    assert "1.5 deg" in by["tilt_limit"].description
    assert by["tf1"].floating_point_range[0].from_value == 0.0 and "step" in by["tf1"].description
    reach = min(-DESC.links[0].lower, DESC.links[0].upper)
    # the descriptors' ranges are what the controller accepts: rclpy refuses outside them
    assert by["tilt_limit"].floating_point_range[0].to_value == pytest.approx(reach)
    assert by["k1"].floating_point_range[0].from_value > 0.0
    for name, value, words in [("k", 0.5, ["k", "0.5"]), ("k1", 0.0, ["k1", "out of range"]),
                               ("k2", -1.0, ["k2", "-1"]), ("k", math.nan, ["k", "nan"]),
                               ("tilt_limit", reach + 1 * DEG, ["tilt_limit", "out of range"])]:
        (r,) = rig.set_params(**{name: value})
        assert not r.successful, (name, value)
        for w in words:
            assert w in r.reason, (name, value, r.reason)
    # nothing changed
    vals = c.get_parameters("controller", ["k", "k1", "k2", "tilt_limit"])
    assert [v.double_value for v in vals] == [12.0, 1.2, 0.2, pytest.approx(LIMIT)]


# ------------------------------------------------------------------- 2. rejections
def test_rejections_auto_k_busy_and_cancel(client):
    rig = Rig(client, Q_EXP1)
    try:
        # not released yet
        res = rig.refused(rig.goal(50 * DEG))
        assert res.outcome.code == Outcome.NOT_READY and "release it first" in res.outcome.message
        rig.release()
        start = rig.joint()
        q = rig.positions()
        rp = reduced_parameters(DESC, q, "joint_2")
        gains = Gains(12.0, 1.2, 0.2, 0.0)

        res = rig.refused(rig.goal(50 * DEG, joint="joint_9"))
        assert res.outcome.code == Outcome.INVALID_JOINTS and "joint_9" in res.outcome.message
        for bad in (math.nan, math.inf):
            res = rig.refused(rig.goal(bad))
            assert res.outcome.code == Outcome.INVALID_GOAL and str(bad) in res.outcome.message
        res = rig.refused(rig.goal(200 * DEG))
        assert res.outcome.code == Outcome.INVALID_GOAL and "200.00 deg" in res.outcome.message
        assert "limits" in res.outcome.message
        res = rig.refused(rig.goal(20 * DEG, joint="joint_3"))
        assert res.outcome.code == Outcome.NOT_READY and "joint_3" in res.outcome.message
        gravity_free = -rp.offset                  # th = 0
        res = rig.refused(rig.goal(gravity_free))
        assert res.outcome.code == Outcome.INVALID_GOAL and "gravity-free" in res.outcome.message
        assert f"{gravity_free / DEG:.2f} deg" in res.outcome.message
        cert = is_certified(start + rp.offset, 0.0, 70 * DEG + rp.offset, gains, rp.A)
        assert not cert.certified
        res = rig.refused(rig.goal(70 * DEG))
        assert res.outcome.code == Outcome.NOT_CERTIFIED
        assert f"{cert.V0:.4g}" in res.outcome.message and f"{cert.l0:.4g}" in res.outcome.message
        assert res.final_angle == start

        # predicted tilt over a lowered limit: TILT_LIMIT with the number, then auto_k runs it
        tilt = max_tilt_nominal(start + rp.offset, 50 * DEG + rp.offset, gains, rp.A)
        low = round(0.7 * tilt / DEG, 2) * DEG
        assert rig.set_params(tilt_limit=low)[0].successful
        res = rig.refused(rig.goal(50 * DEG))
        assert res.outcome.code == Outcome.TILT_LIMIT
        assert f"{tilt / DEG:.3f} deg" in res.outcome.message and f"{low / DEG:.3f} deg" in res.outcome.message

        # SetBrakes refusals (nothing changes)
        status, r = rig.set_brakes(["joint_2", "joint_3"], [False, False])
        assert status == GoalStatus.STATUS_ABORTED and r.outcome.code == Outcome.NOT_SAFE
        assert "at most one" in r.outcome.message
        status, r = rig.set_brakes(["joint_7"], [False])
        assert status == GoalStatus.STATUS_ABORTED and r.outcome.code == Outcome.INVALID_JOINTS
        assert "joint_7" in r.outcome.message
        assert rig.brake_state() == {"joint_2": False, "joint_3": True}

        # auto_k under the lowered limit, BUSY while it is admitted and while it runs, then a
        # cancel mid-move (the unit tests in test_controller cover each rule; this proves the wiring)
        assert rig.set_params(tilt_return_rate=0.02)[0].successful
        settings = move_settings(rig)
        assert settings["tilt_limit"] == low
        spec = admitted(q, start, 50 * DEG, gains, settings, auto_k=True)
        fb = []
        gh = rig.send(rig.goal(50 * DEG, auto_k=True), feedback=fb)
        assert gh.accepted
        wait_until(lambda: fb, 30.0, "feedback")
        for phase in ("admitted", "running"):
            if phase == "running":
                wait_until(lambda: fb[-1].phase != "ADMISSION", 30.0, "the move running")
            other = rig.send(rig.goal(40 * DEG, auto_k=True))
            assert not other.accepted, phase
            status, r = rig.set_brakes(["joint_2", "joint_3"], [True, False])
            assert status == GoalStatus.STATUS_ABORTED and r.outcome.code == Outcome.BUSY, phase
        res = _cancel(rig, gh, fb)
        assert res.k == pytest.approx(spec.gains.k) and res.k > 12.0
        assert (res.k1, res.k2, res.tf1) == (1.2, 0.2, 0.0)
        rig.setpoints_within(low)

        # a move ends with every brake engaged (locked at arrival, or the safe state)
        assert rig.set_params(tilt_limit=LIMIT)[0].successful
        _engage_all_mid_move(rig)
    finally:
        rig.stop()


def _cancel(rig: Rig, gh, fb: list) -> MoveLink.Result:
    """Cancel the running goal ``gh``: CANCELED, then the tilt ramps to 0 at tilt_return_rate."""
    c = rig.c
    wait_until(lambda: fb and fb[-1].elapsed > 0.5, 30.0, "the move under way")
    resp = c.wait_for_future(gh.cancel_goal_async(), 10.0, "cancel response")
    assert resp.goals_canceling
    status, res = c.result(gh, 30.0)
    assert status == GoalStatus.STATUS_CANCELED and res.outcome.code == Outcome.CANCELED
    assert "canceled at" in res.outcome.message
    wait_until(lambda: c.last("/tilt/setpoint").position == 0.0 and all(c.last("/brakes/command").engaged)
               and all(rig.brake_state().values()), 10.0, "tilt 0 and brakes engaged")
    rig.wait_js(20)
    rig.sync()
    assert res.final_angle == pytest.approx(rig.joint(), abs=COUNT)        # where it stopped
    # the ramp: setpoints with the return rate's feed-forward, linear in time down to 0
    rate = 0.02
    sp = c.messages("/tilt/setpoint")
    ramp = [m for m in sp if m.velocity != 0.0 and abs(m.velocity) == rate]
    assert len(ramp) >= 3
    t = np.array([ns(m.header.stamp) for m in ramp]) * 1e-9
    p = np.abs([m.position for m in ramp])
    assert np.allclose(p, p[0] - rate * (t - t[0]), atol=1e-12)
    first = ns(ramp[0].header.stamp)
    after = [m for m in sp if ns(m.header.stamp) > ns(ramp[-1].header.stamp)]
    assert after and all(m.position == 0.0 for m in after)
    # brake engaged from the cancel on
    assert all(m.engaged[m.name.index("joint_2")] for m in c.messages("/brakes/command")
               if ns(m.header.stamp) >= first)
    return res


def _engage_all_mid_move(rig: Rig) -> None:
    """SetBrakes engage_all during a move: brakes at once, the move ends NOT_SAFE, tilt to 0."""
    c = rig.c
    rig.release()
    fb = []
    gh = rig.send(rig.goal(rig.joint() + 10 * DEG, auto_k=True), feedback=fb)
    assert gh.accepted
    wait_until(lambda: fb and fb[-1].elapsed > 0.3, 30.0, "the move under way")
    status, r = rig.set_brakes(engage_all=True)
    assert status == GoalStatus.STATUS_SUCCEEDED and r.success
    status, res = c.result(gh, 30.0)
    assert status == GoalStatus.STATUS_ABORTED and res.outcome.code == Outcome.NOT_SAFE
    assert "engaged every brake" in res.outcome.message
    wait_until(lambda: c.last("/tilt/setpoint").position == 0.0 and all(c.last("/brakes/command").engaged),
               10.0, "tilt 0 and brakes engaged")


# ---------------------------------------------------------------------- 4. safety
def test_dropout_brake_fault_command_rate_and_signals(client):
    rig = Rig(client, Q_EXP1)
    try:
        c = rig.c
        rig.release()
        fb = []
        gh = rig.send(rig.goal(50 * DEG), feedback=fb)
        assert gh.accepted
        wait_until(lambda: fb and fb[-1].elapsed > 0.5, 30.0, "the move under way")
        assert c.set_parameters("sim", {"fault_encoder_dropout": True})[0].successful
        status, res = c.result(gh, 20.0)
        assert status == GoalStatus.STATUS_ABORTED and res.outcome.code == Outcome.STALE_JOINT_STATES
        assert "joint_state_timeout" in res.outcome.message
        # joint_states have stopped: wait for a few repeated commands past the last of them
        # (records of the three topics may lag each other a little)
        wait_until(lambda: sum(ns(m.header.stamp) > ns(c.last("/joint_states").header.stamp)
                               for m in c.messages("/tilt/setpoint")) >= 25, 10.0, "repeated commands")
        last_js = ns(c.last("/joint_states").header.stamp)
        rig.sync()
        sp = c.messages("/tilt/setpoint")
        safe = next(m for m in sp if ns(m.header.stamp) > last_js and m.position == 0.0)
        assert ns(safe.header.stamp) - last_js <= 100_000_000
        bc = next(m for m in c.messages("/brakes/command") if ns(m.header.stamp) > last_js and all(m.engaged))
        assert ns(bc.header.stamp) - last_js <= 100_000_000
        assert all(m.position == 0.0 for m in sp if ns(m.header.stamp) > ns(safe.header.stamp))
        # commands keep coming at command_rate (50 Hz) with joint_states stopped. Two estimates
        # of the rate, each with its own error on two busy cores: arrival times at this client
        # (its executor can lag) and the stamps (the controller's clock: simulated time, which
        # the simulator paces at real time during the dropout, in 10 ms ticks of /clock, if it
        # gets the CPU). A controller repeating at the wrong rate, or not at all, fails both.
        # A load spike can spoil one window of 50 commands; up to four are tried.
        rates = []
        n_all = len(c.messages("/tilt/setpoint"))
        for _ in range(4):
            n0 = len(c.messages("/tilt/setpoint"))
            wait_until(lambda: len(c.messages("/tilt/setpoint")) >= n0 + 50, 30.0, "repeated commands")
            with c._lock:
                rec = list(c.records["/tilt/setpoint"][n0:])
            arrival = np.array([t for t, _ in rec])
            t = np.array([ns(m.header.stamp) for _, m in rec]) * 1e-9
            assert np.all(np.diff(t) >= 0)
            rates.append(((len(rec) - 1) / (arrival[-1] - arrival[0]),
                          (len(rec) - 1) / max(t[-1] - t[0], 1e-9)))
            if any(35.0 <= r <= 65.0 for r in rates[-1]):
                break
        assert any(35.0 <= r <= 65.0 for r in rates[-1]), rates
        n0 = n_all
        assert all(m.position == 0.0 for m in c.messages("/tilt/setpoint")[n0:])
        assert all(all(m.engaged) for m in c.messages("/brakes/command")[-50:])
        assert ns(c.last("/joint_states").header.stamp) == last_js

        # a brake that fails to release: BRAKE_FAULT after the timeout, all brakes engaged
        assert c.set_parameters("sim", {"fault_encoder_dropout": False,
                                        "fault_brake_fails_release": ["joint_2"]})[0].successful
        rig.wait_js(5)
        status, r = rig.set_brakes(["joint_2"], [False], timeout=0.3)
        assert status == GoalStatus.STATUS_ABORTED and r.outcome.code == Outcome.BRAKE_FAULT
        assert "0.3 s" in r.outcome.message and "joint_2" in r.outcome.message
        wait_until(lambda: all(c.last("/brakes/command").engaged), 10.0, "all brakes commanded engaged")
        assert c.set_parameters("sim", {"fault_brake_fails_release": [""]})[0].successful

        # a released brake that no move uses is a lease: engaged again once release_timeout has
        # passed on the node's clock (simulated, here hundreds of times faster than the wall)
        # and on the wall clock, never before either
        assert rig.set_params(release_timeout=1.5)[0].successful
        t_wall, t_node = time.monotonic(), ns(c.last("/brakes/command").header.stamp)
        rig.release()
        wait_until(lambda: all(c.last("/brakes/command").engaged), 30.0, "the lease running out")
        assert time.monotonic() - t_wall >= 1.5
        rig.sync()
        cmds = [m for m in c.messages("/brakes/command") if ns(m.header.stamp) > t_node]
        i = next(i for i, m in enumerate(cmds) if not all(m.engaged))          # the release
        first = next(m for m in cmds[i:] if all(m.engaged))                     # the lease's end
        assert ns(first.header.stamp) - ns(cmds[i].header.stamp) >= 1.5e9
        wait_until(lambda: "released brake not used for 1.5 s" in rig.ctl.output(), 10.0, "the warning")
        assert rig.set_params(release_timeout=30.0)[0].successful

        # SIGINT mid-move, then SIGTERM with a brake released: exit 0, the safe state last
        rig.release()
        fb = []
        gh = rig.send(rig.goal(rig.joint() + 8 * DEG, auto_k=True), feedback=fb)
        assert gh.accepted
        wait_until(lambda: fb and fb[-1].elapsed > 0.3 and abs(fb[-1].tilt) > 0, 30.0, "a tilt")
        for sig in (signal.SIGINT, signal.SIGTERM):
            assert rig.ctl.stop(sig) == 0
            out = rig.ctl.output()
            assert "Traceback" not in out and "FATAL" not in out, out[-3000:]
            wait_until(lambda: c.last("/tilt/setpoint").position == 0.0
                       and all(c.last("/brakes/command").engaged), 5.0, "the safe state last")
            if sig == signal.SIGINT:
                rig.start_controller()
                rig.release()
                wait_until(lambda: c.last("/brakes/command").engaged == [False, True], 10.0,
                           "joint_2 released")
        rig.ctl = None
    finally:
        rig.stop()


def test_real_time_lease_and_command_rate_while_joint_states_flow(tmp_path):
    """In real time, with joint_states flowing: a released brake is engaged again after
    ``release_timeout`` (the tick's lease, through the node), and the brake command keeps
    coming meanwhile, well within the brakes' watchdog (``cmd_timeout``)."""
    client = Client("test_lease")
    sim = ctl = None
    try:
        client.record(Brakes, "/brakes/state", qos=LATCHED)
        client.record(Brakes, "/brakes/command", qos=CONTROL)
        sim = NodeProcess("sim", {"mode": "realtime", "dynamics": "reduced",
                                  "initial_positions": [float(x) for x in Q_EXP1]}, log_dir=tmp_path)
        ctl = NodeProcess("controller", {"release_timeout": 1.0}, log_dir=tmp_path)
        brake_ac = client.action_client(SetBrakes, "/controller/set_brakes", timeout=30.0)
        wait_until(lambda: client.last("/brakes/command") is not None, 30.0, "brake commands")
        goal = SetBrakes.Goal(name=["joint_2"], engaged=[False], timeout=0.0)
        refusals = []

        def released() -> bool:
            """Ask for the release until the controller grants it: it refuses one until the
            real-time joint_states reach it, and a just-started server can lose a response."""
            try:
                gh = client.send_goal(brake_ac, goal, timeout=5.0)
            except AssertionError:
                return False
            status, res = client.result(gh, 10.0)
            refusals.append(res.outcome.message)
            return status == GoalStatus.STATUS_SUCCEEDED and res.success
        wait_until(released, 30.0, "the release of joint_2", poll=0.2)
        assert all("not fresh" in r for r in refusals[:-1]), refusals

        def commands():     # (stamp s, joint_2 engaged) of every brake command so far
            name = DESC.passive_joint_names.index("joint_2")
            return [(ns(m.header.stamp) * 1e-9, bool(m.engaged[name])) for m in client.messages("/brakes/command")]
        wait_until(lambda: any(not e for _, e in commands()) and commands()[-1][1], 10.0,
                   "the lease engaging joint_2 again")
        cmds = commands()
        first = next(i for i, (_, e) in enumerate(cmds) if not e)
        last = next(i for i in range(first, len(cmds)) if cmds[i][1])
        lease = cmds[last][0] - cmds[first][0]
        assert 1.0 - 0.005 <= lease <= 1.0 + 0.2, lease        # (a tick's period of lateness at most)
        assert "released brake not used for 1 s: engaging all brakes" in ctl.output()
        gaps = np.diff([t for t, _ in cmds[first:last + 1]])
        assert gaps.max() < DESC.servo.cmd_timeout, gaps.max()
    finally:
        for p in (ctl, sim):
            if p is not None:
                assert p.stop() == 0, p.output()[-2000:]
        client.close()
