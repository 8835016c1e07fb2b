"""The sequencer's state machine on the full simulated plant, without ROS (fast, exact).

The same coroutine the ROS node runs (``gravsnake_control.core.sequencer.deploy_link``), with the
plant-backed port of ``gravsnake_sim.closed_loop`` in place of the controller's actions.
"""

import math

import numpy as np
import pytest

from gravsnake_control.core import sequencer as sq
from gravsnake_control.robot.description import load_description
from gravsnake_control.errors import GoalRejected, OutcomeCode
from gravsnake_sim.closed_loop import PlantPort
from gravsnake_sim.full import FullDynamics
from gravsnake_sim.plant import Faults

D = math.pi / 180
PARAMS = sq.SequencerParams(encoder_resolution=load_description("prototype").encoder.resolution)


def port_at(name, q_deg=None, config=None, faults=None):
    desc = load_description(name)
    q0 = desc.configuration(config) if config else np.radians(q_deg)
    return desc, PlantPort(FullDynamics(desc, q0=q0, faults=faults))


def run_link(desc, port, joint, target, **options):
    q = port.plant.measure()[0][1:]
    plan = sq.plan_link(desc, q, joint, target, PARAMS, **options)
    return plan, sq.run_sync(sq.deploy_link(port, plan, PARAMS, desc))


def phases(port):
    seen = []
    for ev in port.events:
        if not seen or seen[-1] != ev[0]:
            seen.append(ev[0])
    return seen


def assert_safe(port):
    pos, _ = port.plant.measure()
    assert all(port.plant.brake_state().values()), port.plant.brake_state()
    assert abs(port.plant.positions[0]) < 1e-6 or abs(pos[0]) <= PARAMS.tilt_zero_tolerance


def test_experiment_1_goes_through_every_phase_in_order():
    desc, port = port_at("prototype", [35, 30])
    plan, out = run_link(desc, port, "joint_2", 50 * D)
    assert plan.reference == sq.STEP and not plan.skip
    assert out.success, out.message
    assert phases(port) == ["CHECK", "RELEASE", "MOVE", "SETTLE", "LOCK", "VERIFY", "DONE"]
    assert abs(out.error) <= PARAMS.position_tolerance
    assert 0 < out.max_tilt <= PARAMS.tilt_limit
    # the move's time (first tilt to the lock) and its bound (experiment 1: 1.40 s), as the controller said
    assert out.minimum_time == pytest.approx(1.40, abs=0.03)
    assert out.minimum_time < out.move_time < out.elapsed
    assert_safe(port)


def test_large_move_is_planned_as_a_sigmoid_and_arrives():
    desc, port = port_at("prototype", [10, 0])
    plan, out = run_link(desc, port, "joint_2", 70 * D)
    assert plan.reference == sq.SIGMOID and plan.tf1 > 0
    assert out.success, out.message
    assert out.max_tilt <= PARAMS.tilt_limit


def test_a_link_already_there_is_skipped_and_nothing_moves():
    desc, port = port_at("prototype", [35, 30])
    before = port.plant.positions.copy()
    _, out = run_link(desc, port, "joint_3", 30.1 * D)
    assert out.success and out.skipped and "skipped" in out.message
    assert math.isnan(out.move_time) and math.isnan(out.minimum_time)     # no move
    assert phases(port) == ["CHECK", "DONE"]
    np.testing.assert_array_equal(port.plant.positions, before)


@pytest.mark.parametrize("joint,target,code,words", [
    ("joint_9", 0.5, OutcomeCode.INVALID_JOINTS, "unknown joint 'joint_9'"),
    ("joint_1", 0.5, OutcomeCode.INVALID_JOINTS, "unknown joint 'joint_1'"),
    ("joint_2", math.nan, OutcomeCode.INVALID_GOAL, "not a finite number"),
    ("joint_2", math.inf, OutcomeCode.INVALID_GOAL, "not a finite number"),
    ("joint_2", 3.3, OutcomeCode.INVALID_GOAL, "outside its limits"),
])
def test_bad_goals_are_refused_before_anything_moves(joint, target, code, words):
    desc, port = port_at("prototype", [35, 30])
    with pytest.raises(GoalRejected) as e:
        sq.plan_link(desc, port.plant.measure()[0][1:], joint, target, PARAMS)
    assert e.value.code == code and words in str(e.value)


def test_target_where_gravity_cannot_hold_is_refused():
    desc, port = port_at("prototype", [35, 30])
    q = port.plant.measure()[0][1:]
    from gravsnake_control.robot.model import reduced_parameters
    offset = reduced_parameters(desc, q, "joint_2").offset
    with pytest.raises(GoalRejected) as e:
        sq.plan_link(desc, q, "joint_2", -offset, PARAMS)   # th_f = 0
    assert "gravity-free" in str(e.value)
    assert e.value.code == OutcomeCode.INVALID_GOAL       # the refusal's own code, not a guess


def test_no_admissible_gains_names_what_failed():
    desc, port = port_at("prototype", [35, 30])
    tight = sq.SequencerParams(tilt_limit=0.01 * D)
    with pytest.raises(GoalRejected) as e:
        sq.plan_link(desc, port.plant.measure()[0][1:], "joint_2", 50 * D, tight)
    assert "no admissible gains" in str(e.value) and "tilt" in str(e.value)
    assert e.value.code == OutcomeCode.TILT_LIMIT


def test_brake_that_fails_to_release_aborts_in_release_and_is_safe():
    desc, port = port_at("prototype", [35, 30], faults=Faults(brake_fails_release={"joint_2"}))
    before = port.plant.positions.copy()
    _, out = run_link(desc, port, "joint_2", 50 * D)
    assert out.phase == "RELEASE" and out.code == OutcomeCode.BRAKE_FAULT, out
    assert phases(port)[-1] == sq.SequencerPhase.SAFE
    assert_safe(port)
    np.testing.assert_allclose(port.plant.positions, before, atol=1e-9)


def test_brake_that_fails_to_engage_aborts_the_move():
    """The controller's move waits for the lock's confirmation and ends BRAKE_FAULT without it."""
    desc, port = port_at("prototype", [35, 30], faults=Faults(brake_fails_engage={"joint_2"}))
    _, out = run_link(desc, port, "joint_2", 50 * D)
    assert out.phase == "MOVE" and out.code == OutcomeCode.BRAKE_FAULT, out
    assert "joint_2's brake not confirmed engaged" in out.message, out.message


def test_slipping_brake_is_caught_in_verify():
    desc, port = port_at("prototype", [35, 30])
    real_feedback = port.feedback

    def weak_lock(*args):
        if args[0] == sq.SequencerPhase.VERIFY:
            # The locked link slips under a small load: tilt it a little while verifying.
            port.plant.faults.holding_scale = {"joint_2": 0.0}
        real_feedback(*args)

    real_sleep = port.sleep

    async def tilted_sleep(seconds):
        if port.plant.faults.holding_scale:
            for _ in range(max(1, round(seconds / 0.002))):    # joint_states go on
                port.loop.step()
                port.plant.command_tilt(1.0 * D)
        else:
            await real_sleep(seconds)

    port.feedback, port.sleep = weak_lock, tilted_sleep
    _, out = run_link(desc, port, "joint_2", 50 * D)
    assert out.code == OutcomeCode.BRAKE_FAULT and out.phase == "VERIFY", out
    assert "slips" in out.message and "encoder count" in out.message, out.message


def test_cancel_mid_move_stops_safely_and_says_where():
    desc, port = port_at("prototype", [35, 30])

    def feedback(*args):
        port.events.append(args)
        if args[0] == "MOVE" and args[2] > 40 * D:
            port.cancel = True

    port.feedback = feedback
    _, out = run_link(desc, port, "joint_2", 50 * D)
    assert out.code == OutcomeCode.CANCELED and out.phase == "MOVE"
    assert 35 * D < out.final_angle < 55 * D
    assert math.isnan(out.move_time) and out.minimum_time > 0      # no lock: no move time
    assert_safe(port)


def test_deploy_order():
    desc = load_description("long_arm")
    joints = desc.passive_joint_names
    assert sq.deploy_order(desc, joints[::-1]) == joints
    assert sq.deploy_order(desc, joints, fold=True) == joints[::-1]
    assert sq.deploy_order(desc, joints, order=joints[::-1]) == joints[::-1]
    with pytest.raises(GoalRejected):
        sq.deploy_order(desc, joints, order=joints[:2])


def test_plan_deploy_validates_every_link_first():
    desc, port = port_at("prototype", [35, 30])
    q = port.plant.measure()[0][1:]
    with pytest.raises(GoalRejected) as e:
        sq.plan_deploy(desc, q, ["joint_2", "joint_3"], [50 * D, math.nan], PARAMS)
    assert "joint_3" in str(e.value)
    with pytest.raises(GoalRejected):
        sq.plan_deploy(desc, q, ["joint_2"], [50 * D, 10 * D], PARAMS)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["prototype", "long_arm"])
def test_deploy_and_fold_the_whole_arm(name):
    desc, port = port_at(name, config="folded")
    for config, fold in (("working", False), ("folded", True)):
        q = port.plant.measure()[0][1:]
        tol = desc.configuration_tolerances.get(config, 0.0)
        plans = sq.plan_deploy(desc, q, desc.passive_joint_names, list(desc.configuration(config)),
                               PARAMS, fold=fold, tolerance=tol)
        order = [p.joint for p in plans]
        assert order == (desc.passive_joint_names[::-1] if fold else desc.passive_joint_names)
        outs = sq.run_sync(sq.deploy(port, plans, PARAMS))
        assert [o.joint for o in outs] == order
        for o in outs:
            assert o.success, f"{config}: {o.joint}: {o.message}"
            assert o.max_tilt <= PARAMS.tilt_limit
        pos = port.plant.measure()[0][1:]
        np.testing.assert_allclose(pos, desc.configuration(config), atol=tol or PARAMS.position_tolerance)
        assert_safe(port)


def test_precise_law_through_the_state_machine():
    desc, port = port_at("prototype", [35, 30])
    plan, out = run_link(desc, port, "joint_2", 50 * D, law="precise")
    assert plan.law == "precise" and out.success, out.message
    true_error = port.plant.positions[1] - 50 * D
    assert abs(true_error) <= 0.1 * D and out.max_tilt <= PARAMS.tilt_limit
    with pytest.raises(GoalRejected):
        sq.plan_link(desc, port.plant.measure()[0][1:], "joint_2", 0.6, PARAMS, law="bogus")


def test_fast_law_through_the_state_machine():
    desc, port = port_at("prototype", [35, 30])
    plan, out = run_link(desc, port, "joint_2", 50 * D, law="fast")
    assert plan.law == "fast" and out.success, out.message
    assert abs(port.plant.positions[1] - 50 * D) <= 0.1 * D and out.max_tilt <= PARAMS.tilt_limit
    assert out.minimum_time < out.move_time < 2.0 * out.minimum_time
    assert phases(port) == ["CHECK", "RELEASE", "MOVE", "SETTLE", "LOCK", "VERIFY", "DONE"]
    assert_safe(port)


def test_the_fast_law_refuses_a_reference_it_would_not_follow():
    """The fast law is a bang-bang to the target: a goal asking it for the sigmoid reference is
    refused by name (the goal's law, or the parameter's); the paper's law takes the goal, and a
    plan's own reference (AUTO chose the sigmoid for the certificate) re-plans with law fast."""
    with pytest.raises(GoalRejected) as e:
        sq.check_reference(sq.SIGMOID, "fast", PARAMS)
    assert e.value.code == OutcomeCode.INVALID_GOAL
    assert "law 'fast'" in str(e.value) and "sigmoid reference" in str(e.value)
    assert "'paper' or 'precise'" in str(e.value)
    assert PARAMS.law == "fast"
    with pytest.raises(GoalRejected, match="law 'fast'"):
        sq.check_reference(sq.SIGMOID, "", PARAMS)
    for reference, law in ((sq.SIGMOID, "paper"), (sq.SIGMOID, "precise"), (sq.AUTO, "fast"), (sq.STEP, "")):
        sq.check_reference(reference, law, PARAMS)
    desc, port = port_at("prototype", [10, 0])
    q = port.plant.measure()[0][1:]
    plan = sq.plan_link(desc, q, "joint_2", 70 * D, PARAMS)
    assert plan.reference == sq.SIGMOID and plan.law == "fast"
    again = sq.plan_link(desc, q, "joint_2", 70 * D, PARAMS, reference=plan.reference)
    assert again.reference == sq.SIGMOID and again.tf1 == plan.tf1


def test_a_joint_states_gap_mid_move_is_taken_up_again_and_the_link_arrives():
    """100 ms without joint_states mid-move: the controller's safe state locks the link where it
    is, and the sequencer moves it on from there once joint_states are back."""
    from gravsnake_control.core.controller import MoveFinished
    desc, port = port_at("prototype", [35, 30])
    t = port.plant.t
    port.loop.withheld = [(t + 3.0, t + 3.1)]
    plan, out = run_link(desc, port, "joint_2", 50 * D, law="paper")     # still moving at 3 s
    assert out.success and out.retries == 1, out
    assert abs(out.error) <= PARAMS.position_tolerance
    ends = [e.result for e in port.loop.events if isinstance(e, MoveFinished)]
    assert [r.code for r in ends] == [OutcomeCode.STALE_JOINT_STATES, OutcomeCode.SUCCESSFUL]
    assert abs(ends[0].final_angle - 50 * D) > 2 * D          # it stopped away from the target
    warnings = [e[1] for e in port.events if e[0] == "WARN"]
    assert len(warnings) == 1 and "joint_states stopped" in warnings[0] and "retry 1 of 3" in warnings[0]
    assert [e[7] for e in port.events if e[0] == sq.SequencerPhase.DONE] == [1]   # in the feedback
    left = [e[6] for e in port.events if e[0] != "WARN"]
    assert all(b <= a for a, b in zip(left, left[1:]))   # time_left never grows, a retry included
    assert_safe(port)


def test_a_joint_states_gap_in_verify_is_waited_out():
    """Every brake is engaged in VERIFY: a 200 ms gap there costs a pause, not the goal."""
    desc, port = port_at("prototype", [35, 30])
    seen = []

    def feedback(*args):
        port.events.append(args)
        if args[0] == sq.SequencerPhase.VERIFY and not seen:
            seen.append(port.plant.t)
            port.loop.withheld = [(port.plant.t, port.plant.t + 0.2)]

    port.feedback = feedback
    _, out = run_link(desc, port, "joint_2", 50 * D)
    assert seen and out.success, out
    assert any(e[0] == "WARN" and "waiting up to retry_wait" in e[1] for e in port.events)


def test_retries_are_bounded():
    desc, port = port_at("prototype", [35, 30])
    t = port.plant.t
    port.loop.withheld = [(t + 0.5 + 0.4 * i, t + 0.6 + 0.4 * i) for i in range(100)]   # every 0.4 s
    _, out = run_link(desc, port, "joint_2", 50 * D)
    assert not out.success and out.code == OutcomeCode.STALE_JOINT_STATES and out.retries == PARAMS.move_retries
    assert out.phase in (sq.SequencerPhase.MOVE, sq.SequencerPhase.RELEASE)
    port.loop.run_for(1.0)                   # the tilt servo's ramp to 0
    assert_safe(port)


def test_progress_is_monotone_and_ends_at_one_done_nothing_left():
    desc, port = port_at("prototype", [35, 30])
    _, out = run_link(desc, port, "joint_2", 50 * D)
    assert out.success
    fb = [e for e in port.events if e[0] != "WARN"]
    done, left = [e[5] for e in fb], [e[6] for e in fb]
    assert all(b >= a for a, b in zip(done, done[1:])) and all(b <= a for a, b in zip(left, left[1:]))
    assert done[-1] == 1.0 and left[-1] == 0.0 and fb[-1][0] == sq.SequencerPhase.DONE
    verify = [e[6] for e in fb if e[0] == sq.SequencerPhase.VERIFY]
    assert verify and max(verify) <= PARAMS.verify_time
    moving = [e[5] for e in fb if e[0] == sq.SequencerPhase.MOVE]
    assert moving and max(moving) < 1.0           # not done while the move runs


PHASE_TIMES = ("check_time", "release_time", "move_time", "lock_time", "settle_time", "verify_time")


def test_a_links_phase_times_add_up_to_its_elapsed_time():
    desc, port = port_at("prototype", [35, 30])
    _, out = run_link(desc, port, "joint_2", 50 * D)
    assert out.success, out.message
    times = {name: getattr(out, name) for name in PHASE_TIMES}
    assert all(math.isfinite(v) and v >= 0 for v in times.values()), times
    assert sum(times.values()) == pytest.approx(out.elapsed, abs=1e-9)
    # the evidence, not fixed waits: the brake's 50 ms release and 30 ms engagement, a locked
    # link's SETTLE at once, VERIFY for verify_time of samples with the tilt back at 0
    assert 0.05 <= out.release_time < 0.07 and 0.03 <= out.lock_time < 0.04
    assert out.settle_time < 0.15 and PARAMS.verify_time <= out.verify_time < PARAMS.verify_time + 0.05
    assert out.elapsed - out.move_time < 0.3
    assert_safe(port)


def test_a_deploy_has_the_controller_admit_each_next_link_while_the_one_before_moves():
    desc, port = port_at("prototype", config="folded")
    asked = []
    real_prepare = port.prepare

    def prepare(plan, positions):
        asked.append((plan.joint, list(positions), port.loop.controller.running()))
        real_prepare(plan, positions)

    port.prepare = prepare
    q = port.plant.measure()[0][1:]
    working = list(desc.configuration("working"))
    plans = sq.plan_deploy(desc, q, desc.passive_joint_names, working, PARAMS)
    outs = sq.run_sync(sq.deploy(port, plans, PARAMS, desc))
    assert all(o.success for o in outs), [o.message for o in outs]
    # once, for joint_3, while joint_2 moved, at the configuration joint_2's move leaves
    assert [(j, moving) for j, _, moving in asked] == [("joint_3", True)]
    assert asked[0][1] == pytest.approx([working[0], q[1]])


def test_a_move_may_start_once_the_tilt_is_back_at_0_and_not_before():
    """level_problem (identify's check before each move): a tilt on its way back to 0 with every
    brake engaged is waited for up to brake_timeout; a tilt that stays is the reason given."""
    desc, port = port_at("prototype", [0.5, 35, 30])      # the drive returns from 0.5 deg to 0
    assert "tilt is 0.450 deg" in sq.not_safe(port.snapshot(), PARAMS)     # its encoder count
    t0 = port.now()
    assert sq.run_sync(sq.level_problem(port, PARAMS)) == ""
    assert port.now() > t0 and abs(port.snapshot().positions["joint_1"]) <= PARAMS.tilt_zero_tolerance
    desc, port = port_at("prototype", [0.5, 35, 30])
    short = sq.SequencerParams(encoder_resolution=PARAMS.encoder_resolution, brake_timeout=0.01)
    assert "tilt is" in sq.run_sync(sq.level_problem(port, short))
