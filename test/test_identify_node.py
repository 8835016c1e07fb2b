"""/sequencer/identify through the real nodes (sim in fast lock-step, full dynamics, controller,
sequencer), and the ``calibration`` parameters that load its file. The accuracy is the core's
test (test_identify); here the wiring: goal, feedback, result, the file, refusals."""

import math

import numpy as np
import pytest
from action_msgs.msg import GoalStatus

from gravsnake_control.robot.calibration import load_calibration
from gravsnake_control.robot.model import reduced_parameters
from gravsnake_interfaces.action import Identify
from gravsnake_interfaces.msg import Outcome
from rostools import System, wait_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]
D = math.pi / 180
Q1 = [35 * D, 30 * D]


@pytest.fixture
def system(tmp_path):
    # a long lock-step timeout: a controller starved of the CPU for a few seconds must not lose the lock
    s = System(tmp_path, Q1, sim_params={"joint_state_rate": 100.0, "lockstep_timeout": 30.0})
    s.identify = s.client.action_client(Identify, "/sequencer/identify", timeout=30)
    yield s
    s.close()


def test_identify_writes_a_calibration_that_the_nodes_load(system, tmp_path):
    s = system
    path = tmp_path / "cal.yaml"
    fb = []
    status, res = s.run(s.identify, Identify.Goal(joint="joint_2", window=5 * D, output=str(path)),
                        timeout=600, feedback=fb)
    assert status == GoalStatus.STATUS_SUCCEEDED and res.success, res.outcome.message
    assert res.outcome.code == Outcome.SUCCESSFUL and res.output == str(path)
    assert res.joint == "joint_2" and len(res.a) == len(res.alpha) == len(res.coulomb) == 1
    assert np.allclose(res.configurations, Q1, atol=0.2 * D)
    # the sim is the description itself; the accuracy is test_identify's (500 Hz, +-20 deg): here
    # 100 Hz and +-5 deg, four moves, enough to show the numbers are the fit's
    truth = reduced_parameters(s.desc, list(res.configurations), "joint_2")
    print(f"A {res.a[0]:.3f} (truth {truth.A:.3f}), alpha {res.alpha[0] / D:.3f} deg (truth {truth.alpha / D:.3f})")
    assert abs(res.a[0] / truth.A - 1) < 0.06 and abs(res.alpha[0] - truth.alpha) < 1.5 * D, (res.a, res.alpha)
    assert 0.3 < res.coulomb[0] / s.desc.links[1].coulomb < 3 and res.a_std[0] > 0 and res.residual[0] > 0
    phases = [f.phase for f in fb]
    assert phases[0] == "CHECK" and "EXCITE" in phases and phases[-1] == "DONE"
    assert all(f.move_count == 4 and f.configuration_count == 1 for f in fb) and fb[-1].fraction_done == 1.0
    assert max(f.move_index for f in fb if f.phase == "EXCITE") == 3
    s.assert_safe()
    assert max(abs(m.position) for m in s.client.messages("/tilt/setpoint")) <= 1.5 * D + 1e-12
    cal = load_calibration(path, s.desc)
    assert [e.A for e in cal.entries] == list(res.a)
    # the controller and the sequencer load it; a file that is not one is refused, with the reason
    for node in ("controller", "sequencer"):
        assert all(r.successful for r in s.client.set_parameters(node, {"calibration": str(path)}))
        bad = s.client.set_parameters(node, {"calibration": str(tmp_path / "none.yaml")})[0]
        assert not bad.successful and "cannot read calibration" in bad.reason
        assert s.client.get_parameters(node, ["calibration"])[0].string_value == str(path)
    assert "calibration" in s.proc("controller").output() and "loaded" in s.proc("sequencer").output()


def test_bad_identify_goals_are_refused_and_nothing_moves(system):
    s = system
    before = s.positions()
    n = len(s.client.messages("/tilt/setpoint"))
    for goal, code, text in (
            (Identify.Goal(joint="joint_9"), Outcome.INVALID_JOINTS, "unknown joint 'joint_9'"),
            (Identify.Goal(joint="joint_2", configurations=[170 * D, 0.0]), Outcome.INVALID_GOAL,
             "outside the workspace"),
            (Identify.Goal(joint="joint_2", configurations=[0.5]), Outcome.INVALID_GOAL,
             "not blocks of the 2 passive joints"),
            (Identify.Goal(joint="joint_2", window=100 * D), Outcome.INVALID_GOAL, "window 100 deg must be")):
        status, res = s.run(s.identify, goal, timeout=60)
        assert status == GoalStatus.STATUS_ABORTED and not res.success
        assert res.outcome.code == code and text in res.outcome.message, res.outcome.message
        assert not res.a and not res.output
    wait_until(lambda: len(s.client.messages("/tilt/setpoint")) > n + 10, 30, "setpoints after the goals")
    assert all(m.position == 0.0 for m in s.client.messages("/tilt/setpoint")[n:])
    after = s.positions()
    assert all(abs(after[j] - before[j]) < 0.01 * D for j in s.desc.passive_joint_names)
    s.assert_safe()
