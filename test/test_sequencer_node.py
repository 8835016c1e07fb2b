"""The sequencer node against the real controller and simulator (fast lock-step, full dynamics).

Everything goes through ROS interfaces, as ``ros2 action send_goal /sequencer/...`` would.
"""

import math

import numpy as np
import pytest
from action_msgs.msg import GoalStatus

from gravsnake_interfaces.action import Deploy, DeployLink
from gravsnake_interfaces.msg import Outcome
from rostools import System, wait_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]
D = math.pi / 180
TOL = 1.0 * D


# joint_states (and so the law) at 100 Hz instead of 500 Hz, which makes the lock-step five
# times faster; the controller's logic is rate-independent (it takes its time from the stamps)
# and the servo's time constant is 33 ms. The precise law's test keeps 500 Hz.
FAST = {"joint_state_rate": 100.0}


@pytest.fixture
def system(tmp_path):
    made = []

    def make(*args, **kwargs):
        s = System(tmp_path, *args, **kwargs)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


def assert_tilts_within_limit(s, limit=1.5 * D):
    tilts = [m.position for m in s.client.messages("/tilt/setpoint")]
    assert max(abs(t) for t in tilts) <= limit + 1e-12


def test_deploy_link_experiment_1_sent_the_moment_the_nodes_start(system):
    # the goal goes out before the sim and the controller start: the sequencer waits (bounded by
    # ready_timeout, with CHECK feedback) for fresh joint_states and the brake state, then deploys
    s = system([35 * D, 30 * D], sim_params=FAST, wait=False)
    fb = []
    gh = s.client.send_goal(s.link, DeployLink.Goal(joint="joint_2", target=50 * D), feedback=fb)
    assert gh.accepted
    wait_until(lambda: fb, 10, "feedback while the sequencer waits for the robot")
    assert fb[0].phase == "CHECK" and fb[0].fraction_done == 0.0 and 0 < fb[0].time_left <= 15.0
    assert s.client.last("/joint_states") is None
    s.start_robot()
    status, res = s.client.result(gh, 240)
    assert status == GoalStatus.STATUS_SUCCEEDED and res.success, res.outcome.message
    assert res.outcome.code == Outcome.SUCCESSFUL
    r = res.report
    assert r.joint == "joint_2" and r.phase == "DONE" and not r.skipped
    assert abs(r.error) <= TOL and abs(r.final_angle - 50 * D) <= TOL
    assert 0 < r.max_tilt <= 1.5 * D and r.elapsed > 0
    # the move's time, first tilt to the lock, and its bound (1.40 s), as the controller reported them
    assert r.minimum_time == pytest.approx(1.40, abs=0.03) and r.minimum_time < r.move_time < r.elapsed
    seen = []
    for f in fb:
        if not seen or seen[-1] != f.phase:
            seen.append(f.phase)
    assert seen == ["CHECK", "RELEASE", "MOVE", "SETTLE", "LOCK", "VERIFY", "DONE"]
    assert all(f.joint == "joint_2" and 0 <= f.fraction_done <= 1 and f.time_left >= 0 for f in fb)
    s.assert_safe()
    assert_tilts_within_limit(s)


def test_deploy_link_experiment_2_uses_the_sigmoid(system):
    s = system([10 * D, 0.0], sim_params=FAST)
    status, res = s.run(s.link, DeployLink.Goal(joint="joint_2", target=70 * D))
    assert res.success, res.outcome.message
    assert abs(res.report.error) <= TOL
    assert_tilts_within_limit(s)
    s.assert_safe()


def test_deploy_the_prototype(system):
    # folded -> working through the nodes (folding back, distal to proximal, is the core's test:
    # test_sequencer's test_deploy_and_fold_the_whole_arm)
    s = system(sim_params=FAST)   # folded
    for config in ("working",):
        fb = []
        status, res = s.run(s.deploy, Deploy.Goal(configuration=config), feedback=fb)
        assert status == GoalStatus.STATUS_SUCCEEDED and res.success, res.outcome.message
        order = [l.joint for l in res.links]
        assert order == (["joint_3", "joint_2"] if config == "folded" else ["joint_2", "joint_3"])
        tol = s.desc.configuration_tolerances.get(config, TOL)
        np.testing.assert_allclose(res.final_positions, s.desc.configuration(config), atol=tol)
        assert {f.link_count for f in fb} == {2}
        # the phase times of each link add up to its elapsed time, to a step of the sequencer's
        # clock (/clock's 10 ms; the controller's phases count in sample stamps)
        for r in res.links:
            parts = (r.check_time, r.release_time, r.move_time, r.lock_time, r.settle_time, r.verify_time)
            assert sum(parts) == pytest.approx(r.elapsed, abs=0.0101), (r.joint, parts, r.elapsed)
    # joint_3 was admitted while joint_2 moved, and its move took that admission
    assert "joint_3: the admission prepared while the link before moved" in s.proc("controller").output()
    assert_tilts_within_limit(s)
    s.assert_safe()


def test_bad_goals_are_refused_with_a_reason_and_nothing_moves(system):
    s = system([35 * D, 30 * D])
    before = s.positions()
    cases = [
        (DeployLink.Goal(joint="joint_7", target=0.5), Outcome.INVALID_JOINTS, "unknown joint"),
        (DeployLink.Goal(joint="joint_2", target=math.nan), Outcome.INVALID_GOAL, "finite"),
        (DeployLink.Goal(joint="joint_2", target=math.inf), Outcome.INVALID_GOAL, "finite"),
        (DeployLink.Goal(joint="joint_2", target=3.2), Outcome.INVALID_GOAL, "limits"),
        (DeployLink.Goal(joint="joint_2", target=50 * D, reference=7), Outcome.INVALID_GOAL, "reference"),
        (DeployLink.Goal(joint="joint_2", target=50 * D, reference=DeployLink.Goal.REFERENCE_SIGMOID, law="fast"),
         Outcome.INVALID_GOAL, "law 'fast'"),
    ]
    for goal, code, words in cases:
        status, res = s.run(s.link, goal, timeout=20)
        assert status == GoalStatus.STATUS_ABORTED and not res.success
        assert res.outcome.code == code and words in res.outcome.message, res.outcome.message
    status, res = s.run(s.deploy, Deploy.Goal(configuration="nowhere"), timeout=20)
    assert res.outcome.code == Outcome.INVALID_GOAL and "nowhere" in res.outcome.message
    # the sequencer's default law (fast) asked for the sigmoid
    status, res = s.run(s.deploy, Deploy.Goal(configuration="working", reference=Deploy.Goal.REFERENCE_SIGMOID),
                        timeout=20)
    assert res.outcome.code == Outcome.INVALID_GOAL and "law 'fast'" in res.outcome.message
    # Gravity-free target: th_f = 0.
    from gravsnake_control.robot.model import reduced_parameters
    q = [before[j] for j in s.desc.passive_joint_names]
    offset = reduced_parameters(s.desc, q, "joint_2").offset
    status, res = s.run(s.link, DeployLink.Goal(joint="joint_2", target=-offset), timeout=20)
    assert "gravity-free" in res.outcome.message
    # No admissible gains under a tiny tilt limit.
    assert s.client.set_parameters("sequencer", {"tilt_limit": 0.01 * D})[0].successful
    status, res = s.run(s.link, DeployLink.Goal(joint="joint_2", target=50 * D), timeout=60)
    assert "no admissible gains" in res.outcome.message
    after = s.positions()
    for j in s.desc.joint_names:
        assert after[j] == pytest.approx(before[j], abs=1e-9)
    assert all(m.position == 0.0 for m in s.client.messages("/tilt/setpoint"))


def test_second_goal_while_one_runs_is_rejected_busy(system):
    s = system([35 * D, 30 * D], sim_params=FAST)
    first = s.client.send_goal(s.link, DeployLink.Goal(joint="joint_2", target=50 * D))
    assert first.accepted
    second = s.client.send_goal(s.deploy, Deploy.Goal(configuration="working"))
    assert not second.accepted
    s.client.cancel(first)            # the first goal runs on, untouched by the second
    status, res = s.client.result(first, 120)
    assert status == GoalStatus.STATUS_CANCELED and res.outcome.code == Outcome.CANCELED
    s.assert_safe()


def test_cancel_mid_move_stops_safely(system):
    s = system([35 * D, 30 * D], sim_params=FAST)
    fb = []
    # a 40 s sigmoid: the lock-stepped sim runs as fast as the controller answers, and a fast-law
    # move (1.4 s) can end before a starved client's cancel arrives
    gh = s.client.send_goal(s.link, DeployLink.Goal(joint="joint_2", target=50 * D, law="paper",
                                                    reference=DeployLink.Goal.REFERENCE_SIGMOID,
                                                    duration=40.0), feedback=fb)
    wait_until(lambda: any(f.phase == "MOVE" and f.angle > 38 * D for f in fb), 60, "the move under way")
    s.client.cancel(gh)
    status, res = s.client.result(gh, 60)
    assert status == GoalStatus.STATUS_CANCELED and not res.success
    assert res.outcome.code == Outcome.CANCELED
    assert 36 * D < res.report.final_angle < 60 * D
    s.assert_safe()


def test_goal_while_the_controller_is_down(system):
    s = system([35 * D, 30 * D], controller=False, sequencer_params={"controller_timeout": 1.0})
    status, res = s.run(s.link, DeployLink.Goal(joint="joint_2", target=50 * D), timeout=30)
    assert status == GoalStatus.STATUS_ABORTED and res.outcome.code == Outcome.NOT_READY
    assert "controller" in res.outcome.message
    assert s.positions()["joint_2"] == pytest.approx(35 * D, abs=0.2 * D)


def test_precise_law_by_goal_reaches_one_encoder_count(system):
    s = system([35 * D, 30 * D])
    status, res = s.run(s.link, DeployLink.Goal(joint="joint_2", target=50 * D, law="precise"))
    assert res.success, res.outcome.message
    # the encoder floors: the true angle lies within one count (0.09 deg) above the reading
    assert -0.1 * D - s.desc.encoder.resolution <= res.report.error <= 0.1 * D, res.report
    assert res.report.max_tilt <= 1.5 * D
    status, res = s.run(s.link, DeployLink.Goal(joint="joint_2", target=40 * D, law="bogus"), timeout=20)
    assert res.outcome.code == Outcome.INVALID_GOAL and "law 'bogus'" in res.outcome.message


def test_real_time_one_clock_and_a_joint_states_gap_taken_up_again(system):
    """Real time with the README's commands (no use_sim_time anywhere): the sim stamps with the
    system clock, as a drive does, so it takes the controller's keep-alives and safe-state
    commands too (no command 'in the future'). The encoders drop out mid-move until the
    controller has locked the link (its stale-data reaction, ~50 ms); once they are back the
    sequencer moves the link on from there. Then a cancel."""
    import time
    s = system([35 * D, 30 * D], fast=False)
    stamp = s.client.last("/joint_states").header.stamp
    assert abs(stamp.sec + 1e-9 * stamp.nanosec - time.time()) < 1.0
    fb = []
    gh = s.client.send_goal(s.link, DeployLink.Goal(joint="joint_2", target=50 * D), feedback=fb)
    wait_until(lambda: any(f.phase == "MOVE" and f.angle > 40 * D for f in fb), 60, "the move under way")
    n = len(s.client.messages("/brakes/state"))
    assert s.client.set_parameters("sim", {"fault_encoder_dropout": True})[0].successful
    wait_until(lambda: any(all(m.engaged) for m in s.client.messages("/brakes/state")[n:]), 10,
               "the controller's safe state")
    assert s.client.set_parameters("sim", {"fault_encoder_dropout": False})[0].successful
    status, res = s.client.result(gh, 120)
    assert status == GoalStatus.STATUS_SUCCEEDED and res.success, res.outcome.message
    assert res.report.retries == 1 and abs(res.report.error) <= TOL, res.report
    assert max(f.retries for f in fb) == 1
    # in real time a tilt goes out only where the drive's extrapolation of the last one misses it
    ns = lambda m: m.header.stamp.sec * 10**9 + m.header.stamp.nanosec  # noqa: E731
    tilted = [ns(m) for m in s.client.messages("/tilt/setpoint") if m.position != 0.0]
    samples = [m for m in s.client.messages("/joint_states") if tilted[0] <= ns(m) <= tilted[-1]]
    assert len(tilted) < 0.8 * len(samples), (len(tilted), len(samples))
    fb = []
    gh = s.client.send_goal(s.link, DeployLink.Goal(joint="joint_2", target=40 * D), feedback=fb)
    ended = gh.get_result_async()
    wait_until(lambda: ended.done() or any(f.phase == "MOVE" and f.angle < 47 * D for f in fb), 60,
               "the move under way")
    assert not ended.done(), ended.result().result.outcome.message
    s.client.cancel(gh)
    status, res = s.client.result(gh, 60)
    assert status == GoalStatus.STATUS_CANCELED
    wait_until(lambda: all(s.client.last("/brakes/state").engaged), 10, "every brake engaged")
    log = s.proc("sim").output()
    assert "in the future" not in log, log[-2000:]


def test_the_sequencer_reads_joint_states_only_while_a_goal_needs_them(system):
    # idle, it has no /joint_states reader; a goal subscribes, waits for fresh joint_states and
    # unsubscribes watch_linger after its end; goals within watch_linger of each other keep the
    # one reader (no new discovery): goals in a row (each already at its target: skipped), a move
    s = system([35 * D, 30 * D], sim_params=FAST, sequencer_params={"watch_linger": 1.0})

    def readers() -> list:
        return [bytes(i.endpoint_gid) for i in s.client.node.get_subscriptions_info_by_topic("/joint_states")
                if i.node_name == "sequencer"]

    wait_until(lambda: not readers(), 10, "the idle sequencer without a /joint_states reader")
    first = None
    for _ in range(5):
        status, res = s.run(s.link, DeployLink.Goal(joint="joint_2", target=35 * D), timeout=30)
        assert status == GoalStatus.STATUS_SUCCEEDED and res.report.skipped, res.outcome.message
        first = first or readers()
        assert len(first) == 1 and readers() == first, "a new reader for a goal within watch_linger"
    fb = []
    gh = s.client.send_goal(s.link, DeployLink.Goal(joint="joint_2", target=40 * D), feedback=fb)
    # any feedback that showed the move: a lock-step move can pass between two looks
    wait_until(lambda: any(f.phase == "MOVE" for f in fb), 30, "the move under way")
    assert readers() == first
    status, res = s.client.result(gh, 60)
    assert status == GoalStatus.STATUS_SUCCEEDED and abs(res.report.error) <= TOL, res.outcome.message
    wait_until(lambda: not readers(), 10, "the reader gone watch_linger after the goal")
    assert "arm configuration:" in s.proc("sequencer").output()
