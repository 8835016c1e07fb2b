"""The azimuth axis: the turn's interlocks in the core (milliseconds), a turn through the core
against both plants, and one turn through the real nodes.

The core tests step the controller with joint_states the test writes (test_controller's Rig)
and an ideal azimuth drive that is where its setpoint says; the plants' own drive (limits,
speed, timeout) is tested in test_plant.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gravsnake_control.core import azimuth as az
from gravsnake_control.core import controller as core
from gravsnake_control.core.controller import AzimuthGoal, MoveGoal
from gravsnake_control.errors import GoalRejected, OutcomeCode
from gravsnake_sim.closed_loop import ClosedLoop
from gravsnake_sim.full import FullDynamics
from gravsnake_sim.reduced import ReducedDynamics
from test_controller import DESC, MS, Rig

DEG = math.pi / 180
AZ = DESC.azimuth
RES = DESC.encoder.resolution


class AzRig(Rig):
    """The Rig with an azimuth in its joint_states that follows the setpoint (an ideal drive)."""

    def __init__(self, **config):
        super().__init__(**config)
        self.az, self.az_v = 0.0, 0.0
        self.setpoints: list[tuple[int, tuple]] = []     # (stamp ns, azimuth setpoint)
        self.follow = True

    def _take(self, out):
        out = super()._take(out)
        if out.commands is not None and out.commands.azimuth is not None:
            self.setpoints.append((out.commands.stamp, out.commands.azimuth))
            if self.follow:
                self.az, self.az_v = out.commands.azimuth[:2]
        return out

    def sample(self, dt_ms: int = 2, v=(0.0, 0.0, 0.0)):
        self.now += dt_ms * MS
        self.wall += dt_ms * 1e-3
        return self._take(self.c.on_joint_states(self.now, self.now, self.q, list(v),
                                                 azimuth=(self.az, self.az_v)))

    def turn(self, target: float, **goal) -> AzimuthGoal:
        g = AzimuthGoal(target, **goal)
        assert self.c.accept_azimuth()
        self.c.start_azimuth(g, self.now)
        return g

    def run(self, seconds: float) -> list[core.AzimuthResult]:
        """Samples for ``seconds`` or until the turn ends; the results seen."""
        for _ in range(int(seconds * 500)):
            self.sample()
            if self.of(core.AzimuthFinished):
                break
        return [e.result for e in self.of(core.AzimuthFinished)]


@pytest.fixture
def rig() -> AzRig:
    r = AzRig()
    r.sample()
    r.confirm_brakes()
    return r


def refusal(rig: AzRig, target: float = 30 * DEG, **goal) -> GoalRejected:
    with pytest.raises(GoalRejected) as e:
        rig.c.check_azimuth(AzimuthGoal(target, **goal), rig.now)
    return e.value


# ------------------------------------------------------------------------------ admission
def test_hold_until_the_first_turn_which_starts_at_the_centre_of_the_count(rig):
    """Until a turn the setpoint is "hold where you are" (one from the encoder would move the arm
    by up to a count); the first ramp starts from the measured count's centre."""
    rig.az = 0.3
    assert rig.sample().commands.azimuth is None and rig.tick(dt_ms=20).commands.azimuth is None
    rig.sample()
    rig.turn(0.4)
    first = rig.sample().commands.azimuth
    assert first[0] == pytest.approx(0.3 + RES / 2) and first[1] == 0.0 and first[2] == AZ.max_accel
    assert rig.run(5.0)[0].success
    for _ in range(10):
        rig.sample()
    assert rig.last.azimuth == (0.4, 0.0, 0.0)          # then the target, exactly


def test_no_azimuth_in_joint_states_no_turn():
    r = Rig()
    r.sample()
    r.confirm_brakes()
    assert r.last.azimuth is None
    with pytest.raises(GoalRejected) as e:
        r.c.check_azimuth(AzimuthGoal(0.1), r.now)
    assert e.value.code == OutcomeCode.NOT_READY and "'azimuth'" in str(e.value)


def test_refused_with_a_brake_released(rig):
    rig.release("joint_2")
    e = refusal(rig)
    assert e.code == OutcomeCode.NOT_SAFE
    assert "joint_2's brake is released (/brakes/state), commanded released" in str(e)
    assert "every passive brake engaged" in str(e)


def test_refused_while_a_brake_is_not_yet_reported_engaged(rig):
    rig.c.on_brake_state(rig.now, {"joint_3": False})     # /brakes/state lags a command
    e = refusal(rig)
    assert e.code == OutcomeCode.NOT_SAFE and "joint_3's brake is released (/brakes/state)" in str(e)
    assert "commanded released" not in str(e)


def test_refused_with_the_tilt_not_at_0(rig):
    rig.q[0] = RES                                         # one count: still 0
    rig.sample()
    rig.c.check_azimuth(AzimuthGoal(30 * DEG), rig.now)
    rig.q[0] = -2 * RES
    rig.sample()
    e = refusal(rig)
    assert e.code == OutcomeCode.NOT_SAFE and "the tilt measures -0.180 deg" in str(e)


@pytest.mark.parametrize("goal,words", [
    (dict(target=91 * DEG), "target 91.00 deg is outside the azimuth's limits [-90.00, 90.00] deg"),
    (dict(target=-math.pi), "outside the azimuth's limits"),
    (dict(target=math.nan), "goal target nan must be a finite number"),
    (dict(target=0.1, speed=AZ.max_speed * 1.01), "above the azimuth's max_speed 0.5 rad/s"),
    (dict(target=0.1, speed=-0.1), "goal speed -0.1 must be a finite number >= 0"),
    (dict(target=0.1, timeout=math.inf), "goal timeout inf"),
])
def test_refused_out_of_limits_or_not_finite(rig, goal, words):
    e = refusal(rig, **goal)
    assert e.code == OutcomeCode.INVALID_GOAL and words in str(e)


def test_refused_with_stale_joint_states(rig):
    rig.tick(dt_ms=60)
    assert refusal(rig).code == OutcomeCode.STALE_JOINT_STATES


def test_refused_while_a_move_link_goal_runs(rig):
    rig.start()
    e = refusal(rig)
    assert e.code == OutcomeCode.BUSY and "MoveLink goal of joint_2 is running" in str(e)


# ------------------------------------------------------------------------------ the turn
def test_the_ramp_keeps_to_the_speed_and_acceleration_limits_and_arrives(rig):
    rig.turn(60 * DEG)
    results = rig.run(10.0)
    assert [r.code for r in results] == [OutcomeCode.SUCCESSFUL], results
    r = results[0]
    assert abs(r.error) < 1e-6               # measured: the ideal drive is one sample behind
    t = np.array([s for s, _ in rig.setpoints]) * 1e-9
    p, v, a = np.array([sp for _, sp in rig.setpoints]).T
    rate = np.diff(p) / np.diff(t)
    assert np.max(np.abs(rate)) <= AZ.max_speed + 1e-9 and np.max(np.abs(v)) == pytest.approx(AZ.max_speed)
    assert np.max(np.abs(np.diff(v) / np.diff(t))) <= AZ.max_accel + 1e-9
    assert np.max(np.abs(a)) == AZ.max_accel
    expected = 60 * DEG / AZ.max_speed + AZ.max_speed / AZ.max_accel       # trapezoid
    assert r.elapsed == pytest.approx(expected, abs=0.005)
    assert rig.safe() and not rig.c.turn and rig.last.azimuth == (60 * DEG, 0.0, 0.0)


def test_a_goal_speed_below_max_speed_is_kept_and_a_short_turn_is_a_triangle(rig):
    rig.turn(-20 * DEG, speed=0.2)
    assert rig.run(10.0)[0].success
    assert max(abs(sp[1]) for _, sp in rig.setpoints) == pytest.approx(0.2)
    p = az.ramp(0.0, 0.01, AZ.max_speed, AZ.max_accel)     # 0.6 deg: never at speed
    assert max(abs(p.at(t)[1]) for t in np.linspace(0, p.end, 200)) < AZ.max_speed / 2
    assert p.at(p.end) == (0.01, 0.0, 0.0) and p.at(p.end / 2)[0] == pytest.approx(0.005)


def test_feedback_at_10_hz_with_the_measured_angle(rig):
    rig.turn(10 * DEG)
    rig.run(5.0)
    fb = rig.of(core.AzimuthFeedback)
    assert len(fb) >= 5 and all(b.elapsed > a.elapsed for a, b in zip(fb, fb[1:]))
    assert fb[-1].angle > fb[0].angle


def test_busy_while_it_turns(rig):
    rig.turn(45 * DEG)
    for _ in range(50):
        rig.sample()
    ans = rig.c.request_brakes(rig.now, rig.wall, ["joint_2"], [False])
    assert ans.code == OutcomeCode.BUSY and "the azimuth is turning" in ans.message
    assert all(rig.c.brake_cmd.values())
    with pytest.raises(GoalRejected) as e:          # a MoveLink goal, also one that releases
        rig.c.admission_request(MoveGoal("joint_2", 50 * DEG, release=True), rig.now)
    assert e.value.code == OutcomeCode.BUSY and "azimuth is turning" in str(e.value)
    assert not rig.c.accept_azimuth()               # one RotateAzimuth goal at a time
    assert refusal(rig).code == OutcomeCode.BUSY
    # engaging every brake is no release: answered, and it ends the turn in the safe state
    ticket = rig.c.request_brakes(rig.now, rig.wall, [], [], engage_all=True)
    assert isinstance(ticket, int)
    rig.sample()
    done = rig.of(core.AzimuthFinished)
    assert done and done[0].result.code == OutcomeCode.NOT_SAFE and "engage_all" in done[0].result.message


def test_stale_joint_states_stop_it_where_it_is(rig):
    rig.turn(80 * DEG)
    for _ in range(1000):                           # 2 s: at speed
        rig.sample()
    at = rig.az
    assert rig.last.azimuth[1] == pytest.approx(AZ.max_speed)
    rig.tick(dt_ms=60)
    done = [e.result for e in rig.of(core.AzimuthFinished)]
    assert [r.code for r in done] == [OutcomeCode.STALE_JOINT_STATES]
    assert "joint_states stopped" in done[0].message
    assert done[0].final_angle == pytest.approx(at, abs=0.0021 * AZ.max_speed)   # the last measured
    stops = [rig.tick().commands.azimuth for _ in range(60)]   # the repeats: 1.2 s
    stop = at + AZ.max_speed ** 2 / (2 * AZ.max_accel)         # decelerating at max_accel
    assert stops[-1] == (pytest.approx(stop, abs=0.03 * AZ.max_speed), 0.0, 0.0)
    assert all(b[0] >= a[0] for a, b in zip(stops, stops[1:]))  # no turning back
    assert rig.safe() and all(rig.c.brake_cmd.values()) and rig.last.tilt == (0.0, 0.0, 0.0)


def test_cancel_stops_it_and_answers_once_at_rest(rig):
    rig.turn(-80 * DEG)
    for _ in range(500):
        rig.sample()
    v0 = rig.last.azimuth[1]
    assert v0 < 0
    rig._take(rig.c.cancel_azimuth())
    assert not rig.of(core.AzimuthFinished)         # still decelerating
    results = rig.run(2.0)
    assert [r.code for r in results] == [OutcomeCode.CANCELED]
    tail = [sp for s, sp in rig.setpoints if s * 1e-9 >= rig.now * 1e-9 - 0.01]
    assert tail[-1][1:] == (0.0, 0.0)
    assert results[0].final_angle == pytest.approx(rig.az, abs=1e-5) and results[0].elapsed > 1.0
    before = rig.az
    for _ in range(100):
        rig.sample()
    assert rig.az == before and rig.safe()


def test_a_brake_reported_released_during_the_turn_ends_it_in_the_safe_state(rig):
    rig.turn(45 * DEG)
    for _ in range(100):
        rig.sample()
    rig._take(rig.c.on_brake_state(rig.now, {"joint_3": False}))
    done = rig.of(core.AzimuthFinished)
    assert done and done[0].result.code == OutcomeCode.BRAKE_FAULT
    assert "joint_3's brake is released" in done[0].result.message
    assert rig.of(core.SafeState)


def test_another_writer_during_the_turn_stops_it(rig):
    rig.turn(45 * DEG)
    for _ in range(100):
        rig.sample()
    me = "/controller"
    rig._take(rig.c.check_writers({"/tilt/setpoint": [me], "/brakes/command": [me],
                                   "/azimuth/setpoint": [me, "/rogue"]}, me))
    done = rig.of(core.AzimuthFinished)
    assert done and done[0].result.code == OutcomeCode.NOT_SAFE and "/rogue" in done[0].result.message


def test_a_timeout_stops_it(rig):
    rig.turn(80 * DEG, timeout=1.0)
    results = rig.run(5.0)
    assert [r.code for r in results] == [OutcomeCode.TIMEOUT]
    assert 1.0 < results[0].elapsed < 1.0 + AZ.max_speed / AZ.max_accel + 0.01


def test_not_there_after_the_ramp_is_goal_tolerance_violated(rig):
    rig.turn(10 * DEG)
    rig.follow = False                               # a drive that does not move
    results = rig.run(10.0)
    assert [r.code for r in results] == [OutcomeCode.GOAL_TOLERANCE_VIOLATED]
    assert results[0].final_angle == 0.0 and results[0].error == pytest.approx(-10 * DEG)


# ------------------------------------------------------------------- against the plants
@pytest.mark.parametrize("plant", [ReducedDynamics, FullDynamics])
def test_a_turn_through_the_core_against_the_plant(plant):
    """Deployed (working), every brake engaged: the arm turns 30 deg and the links stay put."""
    q0 = DESC.configuration("working")
    loop = ClosedLoop(plant(DESC, q0=q0))
    loop.run_for(0.2)
    res = loop.turn(AzimuthGoal(30 * DEG))
    assert res.success, res.message
    assert abs(loop.plant.azimuth - 30 * DEG) < 0.2 * DEG
    assert np.abs(loop.plant.positions[1:] - q0).max() < RES
    assert abs(loop.plant.positions[0]) < 1e-6
    assert loop.plant.diagnostics() == []


def test_another_writer_of_the_azimuth_setpoint_is_seen(rig):
    from gravsnake_control.ros.ros_util import ACTUATOR_TOPICS, AZIMUTH_SETPOINT

    assert AZIMUTH_SETPOINT in ACTUATOR_TOPICS          # the graph watch looks at it
    # the node's graph watch hands the topics resolved in its namespace (here the root)
    rig.c.check_writers({"/" + AZIMUTH_SETPOINT: ["/controller", "/rogue"]}, "/controller")
    assert "/rogue also publishes /azimuth/setpoint" in rig.c.writers_problem
    assert refusal(rig).code == OutcomeCode.NOT_SAFE


# --------------------------------------------------------------- through the real nodes
@pytest.mark.ros
@pytest.mark.slow
def test_rotate_azimuth_through_the_nodes(tmp_path):
    """sim + controller + sequencer (fast lock-step, full dynamics, 100 Hz joint_states): with
    every brake engaged the arm turns to 20 deg; with joint_2 released the turn is refused,
    naming the brake, and nothing moves."""
    from gravsnake_interfaces.action import RotateAzimuth, SetBrakes
    from gravsnake_interfaces.msg import AzimuthSetpoint, Outcome
    from rostools import System, wait_until

    s = System(tmp_path, sim_params={"joint_state_rate": 100.0})
    try:
        s.client.record(AzimuthSetpoint, "/azimuth/setpoint")
        rotate = s.client.action_client(RotateAzimuth, "/controller/rotate_azimuth")
        feedback = []
        status, res = s.run(rotate, RotateAzimuth.Goal(target=20 * DEG), timeout=60, feedback=feedback)
        assert res.success and res.outcome.code == Outcome.SUCCESSFUL, res.outcome.message
        assert abs(res.error) <= 0.2 * DEG and res.elapsed > 20 * DEG / AZ.max_speed
        assert feedback and feedback[-1].angle > 10 * DEG
        wait_until(lambda: abs(s.positions()["azimuth"] - 20 * DEG) <= RES, 10, "joint_states at 20 deg")
        assert s.client.last("/azimuth/setpoint").position == pytest.approx(20 * DEG)
        q = s.positions()
        assert abs(q["joint_2"] - DESC.configuration("folded")[0]) <= RES

        brakes = s.client.action_client(SetBrakes, "/controller/set_brakes")
        assert s.run(brakes, SetBrakes.Goal(name=["joint_2"], engaged=[False]))[1].success
        status, res = s.run(rotate, RotateAzimuth.Goal(target=-10 * DEG), timeout=30)
        assert not res.success and res.outcome.code == Outcome.NOT_SAFE
        assert "joint_2's brake is released" in res.outcome.message, res.outcome.message
        assert abs(res.final_angle - 20 * DEG) <= RES and s.client.last("/azimuth/setpoint").position == \
            pytest.approx(20 * DEG)
        assert s.run(brakes, SetBrakes.Goal(engage_all=True))[1].success
    finally:
        s.close()


def test_in_real_time_a_turn_gets_the_azimuth_every_sample():
    rig = AzRig(answer_every_sample=False)    # the node's setting without use_sim_time
    rig.sample()
    rig.confirm_brakes()
    rig.turn(1 * DEG)
    rig.follow = False                        # it lags: the setpoint reaches the target first
    outs = [rig.sample() for _ in range(500)]
    assert not rig.of(core.AzimuthFinished)
    assert outs[-1].commands.azimuth == (1 * DEG, 0.0, 0.0)     # held at the target, still sent
    assert all(o.commands is not None and o.commands.send[2] for o in outs)
    rig.follow = True
    assert rig.run(5.0)[-1].success
    assert sum(rig.sample().commands is not None for _ in range(100)) == 10   # then 50 Hz
