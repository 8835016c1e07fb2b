"""gravsnake_control.laws.move without ROS: admission, phases, escape, stop ramp, abort, results.

Synthetic samples where a rule is about the move logic alone; the reduced (and once the full)
plant through :func:`gravsnake_sim.closed_loop.run_move` where it is about the closed loop.
Expected numbers come from the core (lyapunov, law, model) on the same description, not
hard-coded physics, so a re-calibrated ``config/prototype.yaml`` does not break them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gravsnake_control.laws import move as mv
from gravsnake_control.errors import OutcomeCode
from gravsnake_control.robot.description import load_description
from gravsnake_control.laws.law import Gains, desired_tilt
from gravsnake_control.laws.lyapunov import initial_tilt, is_certified, max_tilt_nominal
from gravsnake_control.robot.model import reduced_parameters
from gravsnake_sim import Faults
from gravsnake_sim.closed_loop import run_move
from gravsnake_sim.reduced import ReducedDynamics

DEG = math.pi / 180
DESC = load_description("prototype")
EXP1 = Gains(12.0, 1.2, 0.2, 0.0)
EXP2 = Gains(5.0, 1.0, 0.2, 12.0)
Q_EXP1 = [35 * DEG, 30 * DEG]
Q_EXP2 = [10 * DEG, 0.0]
LIMIT = 1.5 * DEG
SPEC_KW = dict(position_tolerance=0.5 * DEG, velocity_tolerance=0.5 * DEG, settle_time=0.3)


def _model(q):
    rp = reduced_parameters(DESC, q, "joint_2")
    return rp.A, rp.offset


def admit(start, target, gains=EXP1, *, q=Q_EXP1, limit=LIMIT, auto_k=False, **kw):
    A, offset = _model(q)
    return mv.admit("joint_2", start, target, A, offset, gains, limit, auto_k, **{**SPEC_KW, **kw})


def rejected(start, target, gains=EXP1, **kw) -> mv.GoalRejected:
    with pytest.raises(mv.GoalRejected) as info:
        admit(start, target, gains, **kw)
    return info.value


def _spec(start=35 * DEG, target=50 * DEG, gains=EXP1, **kw) -> mv.MoveSpec:
    A, offset = _model(Q_EXP1)
    return mv.MoveSpec("joint_2", start, target, A, offset, gains, LIMIT, **{**SPEC_KW, **kw})


def feed(move: mv.LinkMove, t0: float, dt: float, angle, velocity=0.0, until=None, n=100000):
    """Feed samples (angle and velocity constant or callables of t) until ``until(move)``."""
    outs = []
    for i in range(n):
        t = t0 + i * dt
        a = angle(t) if callable(angle) else angle
        v = velocity(t) if callable(velocity) else velocity
        out = move.update(t, a, v)
        outs.append((t, move.phase, out))             # the phase after this sample
        if until is not None and until(move):
            break
    return outs


# ------------------------------------------------------------------------------ admission
def test_experiment_1_is_admitted_with_its_gains():
    spec = admit(35 * DEG, 50 * DEG)
    assert spec.gains == EXP1
    A, offset = _model(Q_EXP1)
    assert spec.th0 == pytest.approx(35 * DEG + offset) and spec.thf == pytest.approx(50 * DEG + offset)
    assert spec.A == A


@pytest.mark.parametrize("name, value", [("target", math.nan), ("target", math.inf),
                                         ("start", math.nan), ("start", -math.inf)])
def test_non_finite_numbers_are_invalid(name, value):
    args = {"start": 35 * DEG, "target": 50 * DEG, name: value}
    e = rejected(**args)
    assert e.code == OutcomeCode.INVALID_GOAL
    assert name in str(e) and str(value) in str(e)


def test_invalid_gains_name_the_gain():
    e = rejected(35 * DEG, 50 * DEG, Gains(0.5, 1.2, 0.2))
    assert e.code == OutcomeCode.INVALID_GOAL and "'k'" in str(e) and "0.5" in str(e)


@pytest.mark.parametrize("turns", [0, 1])
def test_target_at_a_gravity_free_direction_is_invalid(turns):
    _, offset = _model(Q_EXP1)
    target = -offset + turns * math.pi - (2 * math.pi if turns else 0.0) + 0.5 * DEG
    e = rejected(35 * DEG, target)
    assert e.code == OutcomeCode.INVALID_GOAL
    assert "gravity-free" in str(e) and f"{math.degrees(target):.2f}" in str(e)


def test_step_from_near_a_gravity_free_direction_is_not_certified():
    _, offset = _model(Q_EXP2)
    start = -offset + 1.0 * DEG          # th0 = 1 deg
    e = rejected(start, 40 * DEG, q=Q_EXP2)
    assert e.code == OutcomeCode.NOT_CERTIFIED and "sigmoid" in str(e)
    # the sigmoid law takes it, beginning with an escape phase
    spec = admit(start, 40 * DEG, Gains(5.0, 1.0, 0.2, 12.0), q=Q_EXP2)
    assert mv.LinkMove(spec).phase == "ESCAPE"


def test_uncertified_step_is_rejected_with_the_numbers():
    A, offset = _model(Q_EXP1)
    cert = is_certified(35 * DEG + offset, 0.0, 70 * DEG + offset, EXP1, A)
    assert not cert.certified                       # the premise, from the core
    e = rejected(35 * DEG, 70 * DEG)
    assert e.code == OutcomeCode.NOT_CERTIFIED
    assert f"{cert.V0:.4g}" in str(e) and f"{cert.l0:.4g}" in str(e)


def test_predicted_tilt_over_the_limit_is_rejected_then_auto_k_fits():
    A, offset = _model(Q_EXP1)
    th0, thf = 35 * DEG + offset, 50 * DEG + offset
    tilt = max_tilt_nominal(th0, thf, EXP1, A)
    limit = 0.75 * tilt
    e = rejected(35 * DEG, 50 * DEG, limit=limit)
    assert e.code == OutcomeCode.TILT_LIMIT
    assert f"{math.degrees(tilt):.3f}" in str(e) and f"{math.degrees(limit):.3f}" in str(e)
    assert f"{math.degrees(initial_tilt(th0, thf, EXP1)):.3f}" in str(e) or "initial tilt" in str(e)
    spec = admit(35 * DEG, 50 * DEG, limit=limit, auto_k=True)
    assert spec.gains.k > EXP1.k
    assert (spec.gains.k1, spec.gains.k2, spec.gains.tf1) == (EXP1.k1, EXP1.k2, EXP1.tf1)
    assert max_tilt_nominal(th0, thf, spec.gains, A) <= limit
    # smallest: a little less k breaks the (95 %) margin auto_k keeps
    assert max_tilt_nominal(th0, thf, Gains(spec.gains.k * 0.97, 1.2, 0.2), A) > 0.95 * limit


def test_auto_k_may_lower_k():
    spec = admit(35 * DEG, 50 * DEG, auto_k=True)
    assert 1.0 <= spec.gains.k < EXP1.k


# ----------------------------------------------------------------------------- time origin
def test_time_starts_with_the_first_sample():
    move = mv.LinkMove(_spec())
    assert not move.started and move.elapsed == 0.0
    move.update(7.0, 35 * DEG, 0.0)
    assert move.t0 == 7.0 and move.elapsed == 0.0
    move.update(7.5, 35 * DEG, 0.0)
    assert move.elapsed == pytest.approx(0.5)


def test_first_tilt_is_the_initial_tilt_20():
    spec = _spec()
    out = mv.LinkMove(spec).update(0.0, spec.start, 0.0)
    assert out.theta1d == pytest.approx(initial_tilt(spec.th0, spec.thf, spec.gains), rel=1e-12)
    assert out == desired_tilt(spec.th0, 0.0, spec.thf, spec.gains, spec.A)


# ------------------------------------------------------------------------------ phases
def test_settling_then_stopping_then_done():
    spec = _spec()
    move = mv.LinkMove(spec, t0=0.0)
    outs = feed(move, 0.0, 0.002, spec.target, until=lambda m: m.phase == "DONE")
    phases = [p for _, p, _ in outs]
    assert phases[0] == "SETTLING" and phases[-1] == "DONE"
    # at the target the law's tilt is 0, so there is nothing to ramp: STOPPING holds the tilt
    # for lock_hold (the brake engaging), then DONE
    assert outs[-1][0] == pytest.approx(spec.settle_time + spec.lock_hold, abs=0.0021)
    r = move.result
    assert r.success and r.code == OutcomeCode.SUCCESSFUL and r.final_error == 0.0
    assert "settled" in r.message
    assert outs[-1][2] == (0.0, 0.0, 0.0)


def test_at_rest_outside_the_tolerance_ends_as_tolerance_violated():
    spec = _spec()
    move = mv.LinkMove(spec, t0=0.0)
    stuck = spec.target - 2 * DEG
    feed(move, 0.0, 0.002, stuck, until=lambda m: m.phase == "DONE")
    r = move.result
    assert r.code == OutcomeCode.GOAL_TOLERANCE_VIOLATED and not r.success
    assert r.final_angle == stuck and r.final_error == pytest.approx(-2 * DEG)
    assert "-2.000 deg" in r.message
    assert r.elapsed >= spec.rest_time


def test_timeout():
    spec = _spec(timeout=1.0)
    move = mv.LinkMove(spec, t0=0.0)
    feed(move, 0.0, 0.002, lambda t: spec.start + 0.1 * math.sin(5 * t), 0.5,
         until=lambda m: m.phase == "DONE")
    assert move.result.code == OutcomeCode.TIMEOUT and "1 s" in move.result.message


def test_stop_ramps_the_tilt_to_zero_at_the_return_rate():
    spec = _spec(tilt_return_rate=0.01)
    move = mv.LinkMove(spec, t0=0.0)
    first = move.update(0.0, spec.start, 0.0).theta1d
    assert abs(first) > 0.2 * DEG
    move.stop(0.0, OutcomeCode.CANCELED, "canceled")
    assert move.phase == "STOPPING"
    outs = feed(move, 0.002, 0.002, spec.start, until=lambda m: m.phase == "DONE")
    assert {p for _, p, _ in outs[:-1]} == {"STOPPING"}
    tilts = np.array([o.theta1d for _, _, o in outs])
    times = np.array([t for t, _, _ in outs])
    assert np.all(np.abs(np.diff(tilts)) <= 0.01 * 0.002 + 1e-15)
    assert np.all(np.sign(tilts[:-1]) == np.sign(first)) and tilts[-1] == 0.0
    assert times[-1] == pytest.approx(abs(first) / 0.01, abs=0.0021)
    assert move.result.code == OutcomeCode.CANCELED and move.result.final_angle == spec.start
    move.stop(1.0, OutcomeCode.SUCCESSFUL, "again")          # idempotent once stopping or done
    assert move.result.code == OutcomeCode.CANCELED


def test_abort_ends_at_once():
    spec = _spec()
    move = mv.LinkMove(spec)
    move.update(1.0, spec.start, 0.0)
    move.update(1.1, spec.start + 0.1 * DEG, 0.01)
    move.abort(1.2, OutcomeCode.STALE_JOINT_STATES, "joint_states stopped")
    assert move.phase == "DONE" and move.tilt == 0.0
    r = move.result
    assert r.code == OutcomeCode.STALE_JOINT_STATES and r.final_angle == spec.start + 0.1 * DEG
    assert r.elapsed == pytest.approx(0.2) and r.max_tilt > 0
    assert move.update(1.3, spec.start, 0.0) == (0.0, 0.0, 0.0)


def test_abort_before_any_sample():
    move = mv.LinkMove(_spec())
    move.abort(3.0, OutcomeCode.STALE_JOINT_STATES, "no samples")
    assert move.result.elapsed == 0.0 and move.result.final_angle == move.spec.start


# ------------------------------------------------------------------------------ escape
def _escape_spec(friction_q=Q_EXP2, start_th=1.0 * DEG, target=40 * DEG):
    A, offset = _model(friction_q)
    return mv.admit("joint_2", start_th - offset, target, A, offset, EXP2, LIMIT, False, **SPEC_KW)


@pytest.mark.parametrize("start_th", [1.0 * DEG, -1.0 * DEG, 181.0 * DEG])
def test_escape_tilt_makes_an_inverted_pendulum(start_th):
    spec = _escape_spec(start_th=start_th, target=(start_th + 30 * DEG) - _model(Q_EXP2)[1])
    move = mv.LinkMove(spec)
    out = move.update(0.0, spec.start, 0.0)
    assert move.phase == "ESCAPE" and abs(out.theta1d) == pytest.approx(0.8 * LIMIT)
    # th'' = A sin th sin theta1 pushes th towards the target
    acc = spec.A * math.sin(spec.th0) * math.sin(out.theta1d)
    assert acc * (spec.thf - spec.th0) > 0


def test_escape_hands_over_to_the_sigmoid_law():
    spec = _escape_spec()
    move = mv.LinkMove(spec, t0=0.0)
    # leaves the gravity-free band at 6 deg: the law (22) takes over from there
    th_out = spec.escape_angle + 1 * DEG
    move.update(0.0, spec.start, 0.0)
    move.update(0.5, th_out - spec.offset, 0.05)
    assert move.phase == "MOVING"
    assert move.reference == pytest.approx(th_out - spec.offset)   # the reference starts where it is


def test_escape_that_friction_holds_ends_after_rest_time():
    spec = _escape_spec()
    move = mv.LinkMove(spec, t0=0.0)
    feed(move, 0.0, 0.002, spec.start, until=lambda m: m.phase == "DONE")
    r = move.result
    assert r.code == OutcomeCode.GOAL_TOLERANCE_VIOLATED
    assert "did not leave the gravity-free direction" in r.message
    assert spec.rest_time <= r.elapsed <= spec.rest_time + 0.8 * LIMIT / spec.tilt_return_rate + 0.01
    assert r.max_tilt == pytest.approx(0.8 * LIMIT)


def test_escape_and_move_on_the_reduced_plant_without_friction():
    """From th0 = 2 deg: escape, then (22); arrives (no friction: only the law's own error)."""
    _, offset = _model(Q_EXP2)
    start = round((2 * DEG - offset) / DESC.encoder.resolution) * DESC.encoder.resolution
    plant = ReducedDynamics(DESC, q0=[start, 0.0], faults=Faults(friction_scale=0.0))
    res, trace = run_move(plant, "joint_2", 60 * DEG, EXP2, timeout=40.0)
    assert res.success, res.message
    assert abs(res.final_error) <= 0.5 * DEG
    sp = np.abs(trace.tilt_setpoint)
    assert sp.max() <= LIMIT and res.max_tilt == pytest.approx(sp.max())


# --------------------------------------------------------------------------- closed loop
@pytest.mark.parametrize("q, target, gains", [(Q_EXP1, 50 * DEG, EXP1), (Q_EXP2, 70 * DEG, EXP2)],
                         ids=["experiment_1", "experiment_2"])
def test_experiments_on_the_reduced_plant(q, target, gains):
    """The closed loop ends as the move logic says: a result, tilt within the limit, consistent."""
    plant = ReducedDynamics(DESC, q0=q)
    res, trace = run_move(plant, "joint_2", target, gains, timeout=60.0)
    assert res.code in (OutcomeCode.SUCCESSFUL, OutcomeCode.GOAL_TOLERANCE_VIOLATED), res.message
    assert res.success == (abs(res.final_error) <= 0.5 * DEG)
    sp = np.abs(np.asarray(trace.tilt_setpoint))
    assert sp.max() <= LIMIT + 1e-15 and res.max_tilt == pytest.approx(sp.max())
    assert res.elapsed == pytest.approx(trace.t[-1], abs=0.0021)
    assert res.final_error == pytest.approx(res.final_angle - target)


def test_run_move_is_deterministic():
    a = run_move(ReducedDynamics(DESC, q0=Q_EXP1), "joint_2", 50 * DEG, EXP1)[0]
    b = run_move(ReducedDynamics(DESC, q0=Q_EXP1), "joint_2", 50 * DEG, EXP1)[0]
    assert a == b


def test_run_move_refuses_as_the_controller_would():
    with pytest.raises(mv.GoalRejected) as info:
        run_move(ReducedDynamics(DESC, q0=Q_EXP1), "joint_2", 70 * DEG, EXP1)
    assert info.value.code == OutcomeCode.NOT_CERTIFIED
