"""Reaching a work point in the wing box: the plan run on the full dynamics (no ROS), and the
Reach action, the wall check of DeployLink goals and /wing_box/markers through the real nodes."""

import math
from types import SimpleNamespace

import pytest
from action_msgs.msg import GoalStatus

from gravsnake_control.core import reach as rc
from gravsnake_control.core import sequencer as sq
from gravsnake_control.robot.description import load_description
from gravsnake_control.geometry.wing_box import Collision, check_moves, load_wing_box, tool_pose
from gravsnake_sim.closed_loop import PlantPort
from gravsnake_sim.full import FullDynamics

D = math.pi / 180
DESC = load_description("prototype")
BOX = load_wing_box("small_wing")
FOLDED = tuple(DESC.configuration("folded"))
PARAMS = sq.SequencerParams(encoder_resolution=DESC.encoder.resolution)
POINT = (0.60, 0.40)        # the demo's first work point (docs/wing_box.md)


def true_tool(plant):
    return tool_pose(DESC, BOX, plant.azimuth, plant.positions[1:])


def test_a_point_reached_within_2_mm_on_the_full_dynamics():
    port = PlantPort(FullDynamics(DESC, q0=list(FOLDED)))
    plan = rc.ReachPlanner(DESC, BOX, params=PARAMS).plan(*POINT, None, rc.ArmState(0.0, FOLDED))
    steps = []
    out = sq.run_sync(rc.execute(port, DESC, BOX, plan, PARAMS, law="precise",
                                 on_step=lambda i, s: steps.append((i, s.joint))))
    assert out.success, out.message
    assert steps == [(i, s.joint) for i, s in enumerate(plan.steps)] and out.steps_done == len(plan.steps)
    assert "azimuth" in [s.joint for s in plan.steps] and len(out.links) == len(plan.steps) - 1
    x, y, _ = true_tool(port.plant)
    assert math.hypot(x - POINT[0], y - POINT[1]) <= 0.002          # the true tool point
    # measured: each joint's encoder reads within a count (0.09 deg) of the truth
    lever = 0.83 + 0.43 + 0.18 + 0.83
    assert out.error <= 0.002 and abs(out.error - math.hypot(x - POINT[0], y - POINT[1])) <= lever * 0.09 * D
    assert all(port.brakes.values()) and port.loop.controller.tilt[0] == 0.0


def test_each_step_is_checked_against_the_box_before_it_runs():
    """A step that would hit an obstacle from where the arm really is ends the run before it
    moves, naming the obstacle: from working at azimuth 20 deg, joint_3 to -30 deg swings link 3
    into the spar stiffener."""
    working = tuple(DESC.configuration("working"))
    with pytest.raises(Collision, match="spar stiffener"):
        check_moves(DESC, BOX, working, [("azimuth", 20 * D), ("joint_3", -30 * D)], tilt_limit=PARAMS.tilt_limit)
    port = PlantPort(FullDynamics(DESC, q0=list(working)))
    plan = SimpleNamespace(target=POINT, steps=[SimpleNamespace(joint="azimuth", target=20 * D, plan=None),
                                                SimpleNamespace(joint="joint_3", target=-30 * D, plan=None)])
    out = sq.run_sync(rc.execute(port, DESC, BOX, plan, PARAMS, law="precise"))
    assert out.code == sq.OutcomeCode.NOT_SAFE and out.steps_done == 1, out.message
    assert "step 2 of 2 (joint_3 -> -30.00 deg)" in out.message and "spar stiffener" in out.message
    assert port.plant.azimuth == pytest.approx(20 * D, abs=0.2 * D) and out.links == []
    assert abs(port.plant.positions[2] - working[1]) < 0.1 * D           # joint_3 never moved
    assert out.final is not None and out.final.azimuth == pytest.approx(20 * D, abs=0.2 * D)


# ------------------------------------------------------------------ through the real nodes
@pytest.mark.ros
@pytest.mark.slow
def test_reach_and_the_wall_check_through_the_nodes(tmp_path):
    from gravsnake_control.ros.ros_util import LATCHED_QOS
    from gravsnake_interfaces.action import Deploy, DeployLink, Reach, RotateAzimuth
    from gravsnake_interfaces.msg import Outcome
    from rostools import System, wait_until
    from visualization_msgs.msg import MarkerArray

    working = list(DESC.configuration("working"))
    s = System(tmp_path, working, sim_params={"joint_state_rate": 100.0},
               sequencer_params={"wing_box": "small_wing"})
    try:
        c = s.client
        c.record(MarkerArray, "/wing_box/markers", qos=LATCHED_QOS)
        wait_until(lambda: (m := c.last("/wing_box/markers")) is not None and
                   {k.ns for k in m.markers} == {"box", "porthole", "obstacles", "arm"}, 10, "the wing-box markers")
        assert all(k.header.frame_id == "wing_box" for k in c.last("/wing_box/markers").markers)
        turn = c.action_client(RotateAzimuth, "/controller/rotate_azimuth")
        status, res = s.run(turn, RotateAzimuth.Goal(target=20 * D), timeout=60)
        assert status == GoalStatus.STATUS_SUCCEEDED and res.success, res.outcome.message

        # a DeployLink whose swing would hit the spar stiffener: refused, named, nothing moved
        def arm():      # the azimuth and the passive joints (the tilt's encoder may flicker a count)
            return {j: v for j, v in s.positions().items() if j != "joint_1"}
        before = arm()
        status, res = s.run(s.link, DeployLink.Goal(joint="joint_3", target=-30 * D), timeout=60)
        assert status == GoalStatus.STATUS_ABORTED and res.outcome.code == Outcome.NOT_SAFE, res.outcome.message
        assert "spar stiffener" in res.outcome.message and "link_3" in res.outcome.message
        status, res = s.run(s.deploy, Deploy.Goal(joints=["joint_2", "joint_3"], targets=[working[0], -30 * D]),
                            timeout=60)
        assert status == GoalStatus.STATUS_ABORTED and res.outcome.code == Outcome.NOT_SAFE, res.outcome.message
        assert "spar stiffener" in res.outcome.message
        assert arm() == before

        # a point outside the box: refused with the reason
        reach = c.action_client(Reach, "/sequencer/reach")
        status, res = s.run(reach, Reach.Goal(x=1.5, y=0.5), timeout=60)
        assert status == GoalStatus.STATUS_ABORTED and res.outcome.code == Outcome.INVALID_GOAL
        assert "outside" in res.outcome.message and res.planned_time == 0.0
        assert arm() == before

        # the demo's first work point from here
        fb = []
        status, res = s.run(reach, Reach.Goal(x=POINT[0], y=POINT[1]), timeout=240, feedback=fb)
        assert status == GoalStatus.STATUS_SUCCEEDED and res.success, res.outcome.message
        assert res.error_mm <= 2.0 and len(res.tool) == 3
        assert math.hypot(res.tool[0] - POINT[0], res.tool[1] - POINT[1]) * 1000 == pytest.approx(res.error_mm)
        assert fb and len(fb[0].plan) == fb[0].step_count >= 2 and fb[-1].phase == "DONE"
        fractions = [f.fraction_done for f in fb]
        assert fractions == sorted(fractions) and fractions[-1] == 1.0 and fb[-1].time_left == 0.0
        assert {f.joint for f in fb} >= {"azimuth", "joint_2"}
        assert len(res.links) == fb[0].step_count - 1 and all(r.outcome.code == Outcome.SUCCESSFUL for r in res.links)
        s.assert_safe()
    finally:
        s.close()


@pytest.mark.ros
@pytest.mark.lockstep
@pytest.mark.slow
def test_a_point_that_needs_a_joint_moved_twice_through_the_nodes(tmp_path):
    """The issue's point, from the fold in the small box (the moves once each cross sin th = 0):
    planned by the sequencer, run on the full dynamics in lock-step, within 2 mm."""
    from gravsnake_interfaces.action import Reach
    from rostools import System

    point = (0.191, 0.198)
    s = System(tmp_path, list(FOLDED), sim_params={"joint_state_rate": 100.0},
               sequencer_params={"wing_box": "small_wing"})
    try:
        reach = s.client.action_client(Reach, "/sequencer/reach")
        fb = []
        status, res = s.run(reach, Reach.Goal(wing_box="small_wing", x=point[0], y=point[1]), timeout=600,
                            feedback=fb)
        assert status == GoalStatus.STATUS_SUCCEEDED and res.success, res.outcome.message
        assert res.error_mm <= 2.0
        assert math.hypot(res.tool[0] - point[0], res.tool[1] - point[1]) * 1000 == pytest.approx(res.error_mm)
        joints = [j for j in (line.split()[0] for line in fb[0].plan) if j != "azimuth"]
        assert len(joints) > len(set(joints)), fb[0].plan          # a joint moves more than once
        assert len(res.links) == len(joints) and all(r.outcome.code == 0 for r in res.links)
        print(f"reach {point}: {res.error_mm:.2f} mm, {len(res.links)} passive moves")
        s.assert_safe()
    finally:
        s.close()
