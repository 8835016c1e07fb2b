"""Full dynamics (MuJoCo): the generated model against the analytic one, friction, brakes, servo."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from gravsnake_control.robot import model as am
from gravsnake_control.robot.description import load_description
from gravsnake_control.units import DEG, TILT_LIMIT
from gravsnake_sim import Faults
from gravsnake_sim.full import FullDynamics, mjcf_from_description

DESC = load_description("prototype")
DESCS = ["prototype", "long_arm"]


def _desc(name):
    return load_description(name)      # a missing config/<name>.yaml fails, never skips


@pytest.mark.parametrize("name", DESCS)
def test_mujoco_matches_analytic_model(name):
    desc = _desc(name)
    m = mujoco.MjModel.from_xml_string(mjcf_from_description(desc))
    d = mujoco.MjData(m)
    assert m.nq == m.nv == desc.n + 1
    assert [m.joint(i).name for i in range(m.njnt)] == [desc.azimuth.joint, *desc.joint_names]
    rng = np.random.default_rng(42)
    Mfull = np.zeros((desc.n + 1, desc.n + 1))
    for _ in range(20):
        th1 = rng.uniform(desc.links[0].lower, desc.links[0].upper)
        q = np.array([rng.uniform(l.lower, l.upper) for l in desc.links[1:]])
        dth1, dq = rng.normal(0, 0.5), rng.normal(0, 1.0, desc.n - 1)
        d.qpos[:] = [0.0, th1, *q]             # the azimuth (dof 0) still: the analytic model's
        d.qvel[:] = [0.0, dth1, *dq]
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, Mfull)
        M = Mfull[1:, 1:]
        H = am.mass_matrix(desc, q)
        assert np.allclose(M, H, rtol=1e-10, atol=1e-12 * np.abs(H).max())
        b = am.bias_forces(desc, th1, q, dth1, dq)
        assert np.allclose(d.qfrc_bias[1:], b, rtol=1e-9, atol=1e-10 * max(1.0, np.abs(b).max()))
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        assert abs(d.qfrc_bias[0]) < 1e-12 * np.abs(d.qfrc_bias).max()   # no gravity about the vertical
        # joint i position is DH theta_i: body frames = DH frames
        T = am.forward_kinematics(desc, th1, q)
        for i in range(1, desc.n + 1):
            assert np.allclose(d.xpos[m.body(desc.links[i - 1].name).id], T[i][:3, 3], atol=1e-12)
            assert np.allclose(d.xmat[m.body(desc.links[i - 1].name).id].reshape(3, 3), T[i][:3, :3], atol=1e-12)
        assert np.allclose(d.xmat[m.body("frame_0").id].reshape(3, 3), T[0][:3, :3], atol=1e-15)


def test_axes_in_the_world():
    m = mujoco.MjModel.from_xml_string(mjcf_from_description(DESC))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    assert np.allclose(d.xaxis[0], [0, 0, 1], atol=1e-15)  # azimuth hinge vertical, at the base
    assert np.allclose(d.xanchor[0], [0, 0, 0], atol=1e-15)
    assert np.allclose(d.xaxis[1], [0, -1, 0], atol=1e-15)  # tilt hinge along world -y
    for i in range(2, DESC.n + 1):
        assert np.allclose(d.xaxis[i], [0, 0, 1], atol=1e-15)  # passive hinges vertical at tilt 0
    assert np.allclose(m.opt.gravity, [0, 0, -DESC.gravity])


def _hold(p, tilt, brakes, seconds):
    for _ in range(int(round(seconds / (10 * p.dt)))):
        p.command_tilt(tilt)
        p.command_brakes(brakes)
        p.step(10)


def _ramp_tilt(p, target, brakes, seconds=1.0):
    """Smoothly (cosine) to ``target`` so that the tilt's own acceleration stays small."""
    th0, t0, T = p.positions[0], p.t, seconds
    while True:
        s = min((p.t - t0) / T, 1.0)
        x = 0.5 - 0.5 * math.cos(math.pi * s)
        v = (0.5 * math.pi / T) * math.sin(math.pi * s)
        p.command_tilt(th0 + (target - th0) * x, (target - th0) * v)
        p.command_brakes(brakes)
        if s >= 1.0:
            break
        p.step(10)
    _hold(p, target, brakes, 0.2)


def test_coulomb_friction_sticks():
    """A released link under a gravity torque below its Coulomb friction: < 0.01 deg in 10 s."""
    q0 = [math.radians(35), math.radians(40)]
    # the tilt that loads joint_3 with 80 % of its Coulomb friction (gravity torque ~ sin tilt)
    per_sin = abs(am.gravity_forces(DESC, 0.5 * math.pi, q0)[2])
    th1 = math.asin(0.8 * DESC.links[2].coulomb / per_sin)
    p = FullDynamics(DESC, q0=q0)
    _ramp_tilt(p, th1, {})
    tau = am.gravity_forces(DESC, th1, p.positions[1:])
    assert 0.5 * DESC.links[2].coulomb < abs(tau[2]) < DESC.links[2].coulomb  # loaded, below friction
    _hold(p, th1, {"joint_3": False}, 0.2)
    assert p.brake_state()["joint_3"] is False
    x0 = p.positions
    _hold(p, th1, {"joint_3": False}, 10.0)
    drift = np.degrees(np.abs(p.positions - x0))
    assert drift[2] < 0.01  # released, held by Coulomb friction
    assert drift[1] < 0.01  # engaged brake, loaded far below its holding torque


def test_released_link_moves_above_friction():
    q0 = DESC.configuration("experiment_1")
    p = FullDynamics(DESC, q0=q0)
    _ramp_tilt(p, 1.0 * DEG, {})
    x0 = p.positions
    _hold(p, 1.0 * DEG, {"joint_2": False}, 1.0)
    assert abs(p.positions[1] - x0[1]) > 1.0 * DEG


@pytest.mark.parametrize("ratio,slips", [(0.5, True), (2.0, False)])
def test_brake_slips_above_its_holding_torque(ratio, slips):
    q0 = DESC.configuration("experiment_1")
    th1 = TILT_LIMIT
    p = FullDynamics(DESC, q0=q0, faults=Faults())
    _ramp_tilt(p, th1, {})
    tau = abs(am.gravity_forces(DESC, th1, p.positions[1:])[1])
    hold = DESC.links[1].brake.holding_torque
    p.faults.holding_scale["joint_2"] = ratio * tau / hold
    x0 = p.positions
    _hold(p, th1, {}, 1.0)
    moved = np.degrees(abs(p.positions[1] - x0[1]))
    assert p.brake_state()["joint_2"] is True
    if slips:
        # kinetic friction = the reduced holding torque: th'' ~ (tau - hold) / H22 at first
        H = am.mass_matrix(DESC, x0[1:])[1, 1]
        expect = np.degrees(0.5 * (tau * (1 - ratio)) / H * 1.0**2)
        assert moved > 0.3 * expect and moved > 1.0
    else:
        assert moved < 0.01


def test_friction_scale():
    q0 = [math.radians(35), math.radians(40)]
    th1 = 0.3 * DEG
    p = FullDynamics(DESC, q0=q0, faults=Faults(friction_scale=0.0))
    _ramp_tilt(p, th1, {})
    x0 = p.positions
    _hold(p, th1, {"joint_3": False}, 2.0)
    assert abs(p.positions[2] - x0[2]) > 0.1 * DEG  # no friction: the small torque moves it


def test_servo_tracks_with_computed_torque():
    p = FullDynamics(DESC, q0=DESC.configuration("experiment_1"))
    amp, w = 1.0 * DEG, 2.0
    errs, torques = [], []
    for _ in range(200):
        t = p.t
        p.command_tilt(amp * math.sin(w * t), amp * w * math.cos(w * t), -amp * w * w * math.sin(w * t))
        p.command_brakes({"joint_2": False})
        p.step(10)
        errs.append(p.positions[0] - amp * math.sin(w * p.t))
        torques.append(p.tilt_torque)
    assert np.max(np.abs(errs[20:])) < 0.02 * DEG
    assert np.max(np.abs(torques)) <= DESC.servo.max_torque


def test_acceleration_contributions():
    p = FullDynamics(DESC, q0=DESC.configuration("experiment_1"), faults=Faults(friction_scale=0.0))
    _ramp_tilt(p, 1.0 * DEG, {})
    _hold(p, 1.0 * DEG, {"joint_2": False}, 0.5)
    c = p.acceleration_contributions("joint_2")
    assert set(c) == {"inertial", "centrifugal", "gravity"}
    total = c["inertial"] + c["centrifugal"] + c["gravity"]
    visc = DESC.links[1].viscous * p.velocities[1] / am.mass_matrix(DESC, p.positions[1:])[1, 1]
    assert total - visc == pytest.approx(p.data.qacc[2], rel=0.05, abs=1e-3)
    assert abs(c["gravity"]) > abs(c["inertial"]) and abs(c["gravity"]) > abs(c["centrifugal"])


# ------------------------------------------------------------------------------ the azimuth
def _turn(p, target):
    """Stream the controller's ramp to ``target`` (tilt 0, every brake engaged) and 0.5 s of
    rest; the largest friction torque each brake had to hold, N m."""
    from gravsnake_control.core import azimuth as A

    az = p.desc.azimuth
    prof = A.ramp(p.azimuth, target, az.max_speed, az.max_accel)
    brakes = {j: True for j in p.desc.passive_joint_names}
    worst = np.zeros(p.n - 1)
    t0 = p.t
    while p.t - t0 < prof.end + 0.5:
        p.command_azimuth(*prof.at(p.t - t0))
        p.command_tilt(0.0)
        p.command_brakes(brakes)
        p.step(2)
        worst = np.maximum(worst, np.abs(p.data.qfrc_constraint[2:]))
    return worst


@pytest.mark.parametrize("name,configs", [("prototype", ["folded", "experiment_1", "working"]),
                                          ("long_arm", ["straight", "working"])])
def test_a_turn_with_every_brake_engaged_leaves_the_links_where_they_are(name, configs):
    """Gravity has no moment about the vertical: a turn changes no passive joint and no tilt;
    the engaged brakes hold its inertial torques with a margin of 2 at least."""
    desc = _desc(name)
    hold = np.array([l.brake.holding_torque for l in desc.links[1:]])
    for config in configs:
        q0 = desc.configuration(config)
        p = FullDynamics(desc, q0=q0)
        worst = _turn(p, desc.azimuth.upper)
        assert p.azimuth == pytest.approx(desc.azimuth.upper, abs=1e-4), config
        assert np.abs(p.positions[1:] - q0).max() < 0.5 * desc.encoder.resolution, config
        assert abs(p.positions[0]) < 1e-6 and p.diagnostics() == [], config
        assert np.all(worst < 0.5 * hold), (config, worst / hold)


def test_the_azimuth_holds_still_while_a_link_moves():
    """At rest on its setpoint the drive holds stiffly: a link's swing does not turn the base."""
    p = FullDynamics(DESC, q0=DESC.configuration("experiment_1"))
    for k in range(200):          # the controller streams its hold setpoint: the start's
        p.command_azimuth(0.0)
        p.command_tilt(1.0 * DEG * min(1.0, k / 100))
        p.command_brakes({"joint_2": False})
        p.step(10)
    assert abs(p.positions[1] - DESC.configuration("experiment_1")[0]) > 1 * DEG     # it swung
    assert abs(p.azimuth) < 1e-6
