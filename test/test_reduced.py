"""Reduced dynamics (10): against the full MuJoCo model, friction sticking, modelling errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gravsnake_control.robot import model as am
from gravsnake_control.robot.description import load_description
from gravsnake_control.units import DEG, TILT_LIMIT
from gravsnake_sim import Faults
from gravsnake_sim.full import FullDynamics
from gravsnake_sim.reduced import ReducedDynamics

DESC = load_description("prototype")


def tilt_pulse(t, amp=1.3 * DEG, T=2.5):
    """Smooth open-loop pulse: amp sin^3 on [0, T], its negative on [T, 2T]; (pos, vel)."""
    if t < 0 or t >= 2 * T:
        return 0.0, 0.0
    w = math.pi / T
    s, c = math.sin(w * t), math.cos(w * t)
    sign = 1.0 if t < T else -1.0
    return sign * amp * abs(s) ** 3, sign * amp * 3 * s * abs(s) * c * w


def run_pulse(cls, seconds=6.0):
    p = cls(DESC, q0=DESC.configuration("experiment_1"))
    out = []
    for _ in range(int(round(seconds / 0.01))):
        p.command_tilt(*tilt_pulse(p.t - 0.1))
        p.command_brakes({"joint_2": False})
        p.step(10)
        out.append(p.positions)
    return np.array(out)


def test_reduced_agrees_with_full_for_a_small_tilt_pulse():
    full = run_pulse(FullDynamics)
    red = run_pulse(ReducedDynamics)
    q20 = DESC.configuration("experiment_1")[0]
    motion = np.max(np.abs(full[:, 1] - q20))
    assert motion > 5 * DEG
    err = np.max(np.abs(full[:, 1] - red[:, 1]))
    assert err < 0.03 * motion  # the dropped coupling terms: ~1 % on the prototype
    assert np.max(np.abs(full[:, 0] - red[:, 0])) < 0.01 * DEG  # the tilt follows its setpoint in both
    assert np.array_equal(red[:, 2], np.full(len(red), DESC.configuration("experiment_1")[1]))


def test_free_link_follows_equation_10():
    """No friction: the link's acceleration is A sin(th) sin(theta1) with the model's A, offset."""
    p = ReducedDynamics(DESC, q0=DESC.configuration("experiment_1"),
                        faults=Faults(friction_scale=0.0))
    for _ in range(30):
        p.command_tilt(1.0 * DEG)
        p.command_brakes({"joint_2": False})
        p.step(10)
    v0 = p.velocities[1]
    th1, q = p.positions[0], p.positions[1:]
    p.step(1)
    acc = (p.velocities[1] - v0) / p.dt
    rp = am.reduced_parameters(DESC, q, "joint_2")
    H = am.mass_matrix(DESC, q)[1, 1]
    expect = rp.A * math.sin(q[0] + rp.offset) * math.sin(th1) - DESC.links[1].viscous * v0 / H
    assert acc == pytest.approx(expect, rel=1e-6)
    st = p.reduced_state()
    assert st["joint"] == "joint_2" and st["A"] == pytest.approx(rp.A)


def test_coulomb_sticks_exactly():
    q0 = [math.radians(35), math.radians(40)]
    # the tilt that loads joint_3 with 80 % of its Coulomb friction (gravity torque ~ sin tilt)
    th1 = math.asin(0.8 * DESC.links[2].coulomb / abs(am.gravity_forces(DESC, 0.5 * math.pi, q0)[2]))
    p = ReducedDynamics(DESC, q0=q0)
    for _ in range(50):
        p.command_tilt(th1)
        p.step(10)
    tau = am.gravity_forces(DESC, th1, p.positions[1:])[2]
    assert 0.5 * DESC.links[2].coulomb < abs(tau) < DESC.links[2].coulomb
    x0 = p.positions
    for _ in range(1000):
        p.command_tilt(th1)
        p.command_brakes({"joint_3": False})
        p.step(10)
    assert p.brake_state()["joint_3"] is False
    assert np.array_equal(p.positions[1:], x0[1:])
    # and it moves once the friction is lower than the load
    p.faults.friction_scale = 0.5
    for _ in range(100):
        p.command_tilt(th1)
        p.command_brakes({"joint_3": False})
        p.step(10)
    assert abs(p.positions[2] - x0[2]) > 0.5 * DEG


def test_stops_and_sticks_after_a_move():
    p = ReducedDynamics(DESC, q0=DESC.configuration("experiment_1"))
    for _ in range(600):
        p.command_tilt(*tilt_pulse(p.t - 0.1))
        p.command_brakes({"joint_2": False})
        p.step(10)
    for _ in range(6000):  # tilt 0: no gravity, friction stops the coasting link (tens of s)
        p.command_tilt(0.0)
        p.command_brakes({"joint_2": False})
        p.step(10)
        if p.velocities[1] == 0.0:
            break
    assert p.velocities[1] == 0.0
    x = p.positions[1]
    for _ in range(100):
        p.command_tilt(0.0)
        p.command_brakes({"joint_2": False})
        p.step(10)
    assert p.positions[1] == x


def test_two_released_joints_are_a_modelling_error():
    p = ReducedDynamics(DESC, q0=DESC.configuration("experiment_1"))
    x0 = p.positions
    for _ in range(100):
        p.command_tilt(1.0 * DEG)
        p.command_brakes({"joint_2": False, "joint_3": False})
        p.step(10)
    assert p.brake_state() == {"joint_2": False, "joint_3": False}
    assert np.array_equal(p.positions[1:], x0[1:])
    assert abs(p.positions[0] - 1.0 * DEG) < 0.01 * DEG  # the tilt still follows
    d = p.diagnostics()
    assert any("reduced model" in s and "joint_2" in s and "joint_3" in s for s in d)
    for _ in range(20):
        p.command_tilt(1.0 * DEG)
        p.command_brakes({"joint_3": True})
        p.step(10)
    assert not any("reduced model" in s for s in p.diagnostics())
    assert abs(p.positions[1] - x0[1]) > 0.01 * DEG  # joint_2 alone moves again


@pytest.mark.parametrize("ratio,slips", [(0.5, True), (2.0, False)])
def test_brake_slip_in_the_reduced_model(ratio, slips):
    q0 = DESC.configuration("experiment_1")
    th1 = TILT_LIMIT
    p = ReducedDynamics(DESC, q0=q0)
    for _ in range(50):
        p.command_tilt(th1)
        p.step(10)
    tau = abs(am.gravity_forces(DESC, th1, p.positions[1:])[1])
    p.faults.holding_scale["joint_2"] = ratio * tau / DESC.links[1].brake.holding_torque
    x0 = p.positions
    for _ in range(100):
        p.command_tilt(th1)
        p.step(10)
    moved = abs(p.positions[1] - x0[1])
    assert p.brake_state()["joint_2"] is True
    if slips:
        H = am.mass_matrix(DESC, q0)[1, 1]
        assert moved > 0.3 * 0.5 * tau * (1 - ratio) / H
    else:
        assert moved == 0.0
