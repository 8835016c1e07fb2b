"""/sequencer/identify through the real nodes (sim in fast lock-step, full dynamics, controller,
sequencer), and the ``calibration`` parameters that load its file. The accuracy is the core's
test (test_identify); here the wiring: goal, feedback, result, the file, refusals, and that a
lock-step identification is a function of its goal and the sim alone."""

import contextlib

import numpy as np
import pytest
from action_msgs.msg import GoalStatus
from rclpy.qos import ReliabilityPolicy

from gravsnake_control.robot.calibration import load_calibration
from gravsnake_control.robot.model import reduced_parameters
from gravsnake_control.units import DEG, TILT_LIMIT
from gravsnake_interfaces.action import Identify
from gravsnake_interfaces.msg import Outcome
from rostools import System, wait_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]
Q1 = [35 * DEG, 30 * DEG]


@contextlib.contextmanager
def running(tmp_path):
    """sim (fast lock-step), controller and sequencer at Q1, and an Identify client."""
    # a long lock-step timeout: a controller starved of the CPU for a few seconds must not lose the lock
    s = System(tmp_path, Q1, sim_params={"joint_state_rate": 100.0, "lockstep_timeout": 30.0})
    try:
        s.identify = s.client.action_client(Identify, "/sequencer/identify", timeout=30)
        yield s
    finally:
        s.close()


@pytest.fixture
def system(tmp_path):
    with running(tmp_path) as s:
        yield s


def identify(s: System, path, feedback=None):
    """The goal of these tests: joint_2 across +-5 deg (four moves) into ``path``.

    While it records, every setpoint reaches the sequencer whatever its process's share of the
    CPU: the controller writes /tilt/setpoint reliable and the recording reads it so. (Read best
    effort, a sequencer starved for seconds lost a third of them and left a move out.)"""
    gh = s.client.send_goal(s.identify, Identify.Goal(joint="joint_2", window=5 * DEG, output=str(path)),
                            feedback=feedback)
    assert gh.accepted
    node = s.client.node

    def sequencer_reader():
        return [i.qos_profile.reliability for i in node.get_subscriptions_info_by_topic("/tilt/setpoint")
                if i.node_name == "sequencer"]

    assert wait_until(sequencer_reader, 60, "the sequencer's /tilt/setpoint reader") == [ReliabilityPolicy.RELIABLE]
    assert [i.qos_profile.reliability for i in node.get_publishers_info_by_topic("/tilt/setpoint")] == \
        [ReliabilityPolicy.RELIABLE]
    status, res = s.client.result(gh, 600)
    assert status == GoalStatus.STATUS_SUCCEEDED and res.success, res.outcome.message
    assert "left out" not in res.outcome.message, res.outcome.message
    return res


def test_identify_writes_a_calibration_that_the_nodes_load(tmp_path):
    path = tmp_path / "cal.yaml"
    fb = []
    with running(tmp_path) as s:
        res = identify(s, path, fb)
        assert res.outcome.code == Outcome.SUCCESSFUL and res.output == str(path)
        assert res.joint == "joint_2" and len(res.a) == len(res.alpha) == len(res.coulomb) == 1
        assert np.allclose(res.configurations, Q1, atol=0.2 * DEG)
        # the sim is the description itself; the accuracy is test_identify's (500 Hz, +-20 deg): here
        # 100 Hz and +-5 deg, four moves, enough to show the numbers are the fit's
        truth = reduced_parameters(s.desc, list(res.configurations), "joint_2")
        print(f"A {res.a[0]!r} (truth {truth.A:.3f}), alpha {res.alpha[0] / DEG!r} deg (truth "
              f"{truth.alpha / DEG:.3f}), Coulomb {res.coulomb[0]!r} N m")
        assert abs(res.a[0] / truth.A - 1) < 0.06 and abs(res.alpha[0] - truth.alpha) < 1.5 * DEG, (res.a, res.alpha)
        assert 0.3 < res.coulomb[0] / s.desc.links[1].coulomb < 3 and res.a_std[0] > 0 and res.residual[0] > 0
        phases = [f.phase for f in fb]
        assert phases[0] == "CHECK" and "EXCITE" in phases and phases[-1] == "DONE"
        assert all(f.move_count == 4 and f.configuration_count == 1 for f in fb) and fb[-1].fraction_done == 1.0
        assert max(f.move_index for f in fb if f.phase == "EXCITE") == 3
        s.assert_safe()
        assert max(abs(m.position) for m in s.client.messages("/tilt/setpoint")) <= TILT_LIMIT + 1e-12
        cal = load_calibration(path, s.desc)
        assert [e.A for e in cal.entries] == list(res.a)
        # the controller and the sequencer load it; a file that is not one is refused, with the reason
        for node in ("controller", "sequencer"):
            assert all(r.successful for r in s.client.set_parameters(node, {"calibration": str(path)}))
            bad = s.client.set_parameters(node, {"calibration": str(tmp_path / "none.yaml")})[0]
            assert not bad.successful and "cannot read calibration" in bad.reason
            assert s.client.get_parameters(node, ["calibration"])[0].string_value == str(path)
        assert "calibration" in s.proc("controller").output() and "loaded" in s.proc("sequencer").output()
    # Lock-step: the same goal on the same sim with fresh nodes gives the same numbers to the last
    # digit, although its moves start at other sim times (the controller's admissions and the
    # sequencer take wall time while the sim runs on) and the machine's load is another.
    with running(tmp_path / "again") as s:
        again = identify(s, tmp_path / "again.yaml")
    print(f"again: A {again.a[0]!r}, alpha {again.alpha[0] / DEG!r} deg, Coulomb {again.coulomb[0]!r} N m")
    for name in ("configurations", "a", "alpha", "coulomb", "viscous", "a_std", "alpha_std", "residual"):
        assert list(getattr(again, name)) == list(getattr(res, name)), (name, getattr(res, name), getattr(again, name))


def test_bad_identify_goals_are_refused_and_nothing_moves(system):
    s = system
    before = s.positions()
    n = len(s.client.messages("/tilt/setpoint"))
    for goal, code, text in (
            (Identify.Goal(joint="joint_9"), Outcome.INVALID_JOINTS, "unknown joint 'joint_9'"),
            (Identify.Goal(joint="joint_2", configurations=[170 * DEG, 0.0]), Outcome.INVALID_GOAL,
             "outside the workspace"),
            (Identify.Goal(joint="joint_2", configurations=[0.5]), Outcome.INVALID_GOAL,
             "not blocks of the 2 passive joints"),
            (Identify.Goal(joint="joint_2", window=100 * DEG), Outcome.INVALID_GOAL, "window 100 deg must be")):
        status, res = s.run(s.identify, goal, timeout=60)
        assert status == GoalStatus.STATUS_ABORTED and not res.success
        assert res.outcome.code == code and text in res.outcome.message, res.outcome.message
        assert not res.a and not res.output
    wait_until(lambda: len(s.client.messages("/tilt/setpoint")) > n + 10, 30, "setpoints after the goals")
    assert all(m.position == 0.0 for m in s.client.messages("/tilt/setpoint")[n:])
    after = s.positions()
    assert all(abs(after[j] - before[j]) < 0.01 * DEG for j in s.desc.passive_joint_names)
    s.assert_safe()
