"""The analytic model against the paper's equations (5)-(8), (10) and against physics."""

import dataclasses
import math

import numpy as np
import pytest

from gravsnake_control.robot.description import DescriptionError, load_description, parse_description
from gravsnake_control.robot import model as M

G0 = 9.80665


# --------------------------------------------------------------------------- helpers
def random_inertia(rng, scale=0.05):
    """A physical inertia tensor: R diag(b+c, a+c, a+b) R^T from random second moments."""
    a, b, c = rng.uniform(0.05, 1.0, 3) * scale
    D = np.diag([b + c, a + c, a + b])
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    I = Q @ D @ Q.T
    return {"ixx": I[0, 0], "iyy": I[1, 1], "izz": I[2, 2], "ixy": I[0, 1], "ixz": I[0, 2], "iyz": I[1, 2]}


def random_description(rng, n, *, d_offsets=True):
    """A random n-link arm following the project's conventions (link 1 alpha = -90 deg)."""
    links = []
    for k in range(n):
        a = rng.uniform(0.1, 0.6)
        links.append({
            "dh": {"a": a, "d": rng.uniform(-0.05, 0.05) if d_offsets else 0.0,
                   "alpha_deg": -90.0 if k == 0 else 0.0},
            "mass": rng.uniform(0.5, 5.0),
            "com": [rng.uniform(-a, 0.1), rng.uniform(-0.08, 0.08), rng.uniform(-0.03, 0.03)],
            "inertia": random_inertia(rng),
            "limits": {"lower_deg": -179.0, "upper_deg": 179.0} if k else {"lower_deg": -5, "upper_deg": 5},
            "friction": {"coulomb": 0.0, "viscous": 0.0},
            **({"brake": {"holding_torque": 5.0, "engage_delay": 0.03, "release_delay": 0.05}} if k else {}),
        })
    data = {
        "name": f"random_{n}", "gravity": G0, "links": links,
        "servo": {"gear_ratio": 100, "motor_torque": 0.64, "motor_speed_rpm": 3000,
                  "bandwidth": 30, "cmd_timeout": 0.1, "setpoint_horizon": 0.025},
        "encoder": {"pulses_per_rev": 1000, "decoding": 4},
        "azimuth": {"limits": {"lower_deg": -90, "upper_deg": 90}, "max_speed": 0.5, "max_accel": 1.0,
                    "bandwidth": 10, "cmd_timeout": 0.1, "gear_ratio": 100, "motor_torque": 0.64,
                    "motor_speed_rpm": 3000},
    }
    return parse_description(data, f"random_{n}")


def paper_2link(desc, th2):
    """(5)-(8) of the paper, written with the paper's symbols.

    The paper's products of inertia are the positive integrals (Ixy = int x y dm), i.e.
    minus the URDF tensor elements stored in the description: Ixy = -ixy, Ixz = -ixz,
    Iyz = -iyz. Moments Ixx, Iyy, Izz are the same in both.
    """
    l1, l2 = desc.links
    a1, a2, d2, M2 = l1.a, l2.a, l2.d, l2.mass
    xc2, yc2, zc2 = l2.com
    I = l2.inertia
    Ixx2, Iyy2, Izz2 = I[0, 0], I[1, 1], I[2, 2]
    Ixy2, Ixz2, Iyz2 = -I[0, 1], -I[0, 2], -I[1, 2]
    c, s = math.cos(th2), math.sin(th2)
    H12 = M2 * (zc2 + d2) * (yc2 * c + (xc2 + a2) * s) + Iyz2 * c + Ixz2 * s
    H22 = Izz2 + M2 * ((xc2 + a2) ** 2 + yc2**2)
    f2 = (Ixy2 * math.cos(2 * th2) + 0.5 * (Iyy2 - Ixx2) * math.sin(2 * th2)
          + M2 * (a1 + (xc2 + a2) * c - yc2 * s) * ((xc2 + a2) * s + yc2 * c))
    g2 = -M2 * ((xc2 + a2) * s + yc2 * c)
    return H12, H22, f2, g2


# --------------------------------------------------------------------------- the paper's 2-link model
@pytest.mark.parametrize("seed", range(8))
def test_two_link_model_is_paper_5_to_8(seed):
    rng = np.random.default_rng(seed)
    desc = random_description(rng, 2)
    for th2 in rng.uniform(-math.pi, math.pi, 4):
        flm = M.free_link_model(desc, [th2], "joint_2")
        H12, H22, f2, g2 = paper_2link(desc, th2)
        assert flm.Hi1 == pytest.approx(H12, abs=1e-12)
        assert flm.Hii == pytest.approx(H22, abs=1e-12)
        assert flm.fi == pytest.approx(f2, abs=1e-12)
        assert flm.gi == pytest.approx(g2, abs=1e-12)
        # F2 = f2 theta1'^2 and G2 = g2 g sin(theta1) exactly, whatever theta2' is
        t1, dt1, dt2 = rng.uniform(-0.1, 0.1), rng.normal(), rng.normal()
        bias = M.bias_forces(desc, t1, [th2], dt1, [dt2])
        assert bias[1] == pytest.approx(f2 * dt1**2 + g2 * G0 * math.sin(t1), abs=1e-11)
        # and the tilt row: F1 from the same Christoffel symbols
        F1 = flm.F(dt1, dt2)[0]
        assert bias[0] - flm.G(t1)[0] == pytest.approx(F1, abs=1e-11)


def test_two_link_in_plane_gravity_is_minus_g_sin_theta1():
    """Gravity expressed in frame 1 is (-g sin theta1, 0, -g cos theta1)."""
    desc = load_description("prototype")
    for t1 in np.radians([-3.0, -0.5, 0.0, 1.0, 1.5, 30.0]):
        T = M.forward_kinematics(desc, t1, [0.3, -0.2])
        g1 = T[1][:3, :3].T @ np.array([0.0, 0.0, -G0])
        np.testing.assert_allclose(g1, [-G0 * math.sin(t1), 0.0, -G0 * math.cos(t1)], atol=1e-12)


def test_positive_tilt_raises_link_1_tip_and_tilt_axis_is_minus_y():
    desc = load_description("prototype")
    T0 = M.forward_kinematics(desc, 0.0, [0.0, 0.0])
    np.testing.assert_allclose(T0[0][:3, 2], [0, -1, 0], atol=1e-15)   # Z0 = -y
    np.testing.assert_allclose(T0[0][:3, 1], [0, 0, 1], atol=1e-15)    # Y0 = up
    np.testing.assert_allclose(T0[1][:3, 2], [0, 0, 1], atol=1e-15)    # passive axes vertical
    T = M.forward_kinematics(desc, math.radians(1.0), [0.0, 0.0])
    assert T[1][2, 3] > 0
    assert T[1][2, 3] == pytest.approx(desc.links[0].a * math.sin(math.radians(1.0)))


# --------------------------------------------------------------------------- composite body == submatrix
@pytest.mark.parametrize("n,seed", [(3, 0), (3, 1), (3, 2), (6, 3), (6, 4), (6, 5)])
def test_composite_reading_equals_locked_submatrix(n, seed):
    rng = np.random.default_rng(100 + seed)
    desc = random_description(rng, n)
    q = rng.uniform(-math.pi, math.pi, n - 1)
    for i in range(1, n):
        a = M.free_link_model(desc, q, i)
        b = M.free_link_model_composite(desc, q, i)
        for f in ("H11", "Hi1", "Hii", "fi", "gi", "f1_cross", "f1_sq", "m_x", "m_y"):
            assert getattr(a, f) == pytest.approx(getattr(b, f), abs=1e-12), f


@pytest.mark.parametrize("robot", ["prototype", "long_arm"])
def test_composite_reading_on_the_configured_arms(robot):
    desc = load_description(robot)
    for q in desc.configurations.values():
        for i in range(1, desc.n):
            a, b = M.free_link_model(desc, q, i), M.free_link_model_composite(desc, q, i)
            np.testing.assert_allclose(a.H, b.H, atol=1e-12)
            assert a.fi == pytest.approx(b.fi, abs=1e-12)
            assert a.gi == pytest.approx(b.gi, abs=1e-12)


def test_free_link_model_is_the_locked_rows_of_the_full_model():
    rng = np.random.default_rng(7)
    desc = random_description(rng, 4)
    q = rng.uniform(-2, 2, 3)
    H = M.mass_matrix(desc, q)
    for i in range(1, 4):
        flm = M.free_link_model(desc, q, desc.links[i].joint)
        np.testing.assert_allclose(flm.H, H[np.ix_([0, i], [0, i])], atol=1e-14)
        t1, dt1, dti = 0.02, rng.normal(), rng.normal()
        dq = np.zeros(3)
        dq[i - 1] = dti
        bias = M.bias_forces(desc, t1, q, dt1, dq)
        np.testing.assert_allclose(flm.F(dt1, dti) + flm.G(t1), bias[[0, i]], atol=1e-12)


# --------------------------------------------------------------------------- physics of the full model
@pytest.mark.parametrize("robot", ["prototype", "long_arm"])
def test_mass_matrix_spd_and_independent_of_tilt(robot):
    desc = load_description(robot)
    rng = np.random.default_rng(1)
    for q in list(desc.configurations.values()) + [rng.uniform(-3, 3, desc.n - 1) for _ in range(5)]:
        H = M.mass_matrix(desc, q)
        np.testing.assert_allclose(H, H.T, atol=1e-14)
        assert np.linalg.eigvalsh(H)[0] > 0
        # H from the kinematics at a nonzero tilt (rotation about Z0 changes nothing)
        Ht = M._mass_matrix_theta(desc, np.concatenate([[0.3], q]))
        np.testing.assert_allclose(Ht, H, atol=1e-13)


def test_mass_matrix_batched_matches_single():
    desc = load_description("long_arm")
    rng = np.random.default_rng(2)
    Q = rng.uniform(-3, 3, (4, 3, desc.n - 1))
    Hb = M.mass_matrix(desc, Q)
    assert Hb.shape == (4, 3, desc.n, desc.n)
    np.testing.assert_allclose(Hb[2, 1], M.mass_matrix(desc, Q[2, 1]), atol=1e-15)


@pytest.mark.parametrize("n", [3, 6])
def test_christoffel_skew_symmetry_and_derivatives(n):
    rng = np.random.default_rng(10 + n)
    desc = random_description(rng, n)
    q = rng.uniform(-3, 3, n - 1)
    qd = rng.normal(size=n)
    dH = M.mass_matrix_derivatives(desc, q)
    # complex step against a central difference (loose: only to catch a wrong index)
    h = 1e-6
    for k in range(1, n):
        e = np.zeros(n - 1)
        e[k - 1] = h
        fd = (M.mass_matrix(desc, q + e) - M.mass_matrix(desc, q - e)) / (2 * h)
        np.testing.assert_allclose(dH[k], fd, atol=1e-7)
    Hdot = np.einsum("k,kij->ij", qd, dH)
    C = M.coriolis_matrix(desc, q, qd)
    N = Hdot - 2 * C
    np.testing.assert_allclose(N, -N.T, atol=1e-12)
    bias = M.bias_forces(desc, 0.0, q, qd[0], qd[1:]) - M.gravity_forces(desc, 0.0, q)
    np.testing.assert_allclose(C @ qd, bias, atol=1e-12)


def _rk4_with_work(desc, x0, tau_fn, dt, steps):
    """Integrate [theta, thetadot, work] with RK4; work' = tau . thetadot."""
    n = desc.n

    def f(t, x):
        th, thd = x[:n], x[n:2 * n]
        tau = tau_fn(t)
        thdd = M.forward_dynamics(desc, th[0], th[1:], thd[0], thd[1:], tau)
        return np.concatenate([thd, thdd, [tau @ thd]])

    x, t = np.asarray(x0, float), 0.0
    for _ in range(steps):
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += dt
    return x


def _energy(desc, x):
    n = desc.n
    return M.energy(desc, x[0], x[1:n], x[n], x[n + 1:2 * n])


@pytest.mark.parametrize("n", [3, 6])
def test_energy_balance_along_rk4(n):
    """d/dt (T + V) = tau . qd along the full model (checked over 0.2 s of RK4)."""
    rng = np.random.default_rng(20 + n)
    desc = random_description(rng, n)
    x0 = np.concatenate([[0.05], rng.uniform(-2, 2, n - 1), rng.normal(scale=0.5, size=n), [0.0]])
    amp = rng.normal(size=n)
    tau_fn = lambda t: amp * math.sin(7 * t) + 0.3 * amp[::-1]  # noqa: E731
    x = _rk4_with_work(desc, x0, tau_fn, 1e-3, 200)
    dE = _energy(desc, x) - _energy(desc, x0)
    assert dE == pytest.approx(x[-1], abs=1e-8 * (1 + abs(x[-1])))
    assert abs(x[-1]) > 1e-3  # the torque did real work: the check is not vacuous
    # unforced: energy conserved
    x = _rk4_with_work(desc, x0, lambda t: np.zeros(n), 1e-3, 200)
    assert _energy(desc, x) == pytest.approx(_energy(desc, x0), abs=1e-9)


def test_gravity_is_potential_gradient():
    desc = load_description("long_arm")
    rng = np.random.default_rng(3)
    q = rng.uniform(-3, 3, desc.n - 1)
    t1, h = 0.03, 1e-6
    G = M.gravity_forces(desc, t1, q)
    th = np.concatenate([[t1], q])
    for k in range(desc.n):
        e = np.zeros(desc.n)
        e[k] = h
        Vp = M.energy(desc, (th + e)[0], (th + e)[1:], 0.0, np.zeros(desc.n - 1))
        Vm = M.energy(desc, (th - e)[0], (th - e)[1:], 0.0, np.zeros(desc.n - 1))
        assert G[k] == pytest.approx((Vp - Vm) / (2 * h), abs=1e-7)
    # upright: no torque on any passive joint
    np.testing.assert_allclose(M.gravity_forces(desc, 0.0, q)[1:], 0.0, atol=1e-13)


# --------------------------------------------------------------------------- the reduced model (10)
def test_prototype_experiment_1_reduced_parameters():
    desc = load_description("prototype")
    rp = M.reduced_parameters(desc, desc.configuration("experiment_1"), "joint_2")
    assert rp.A == pytest.approx(32.8, abs=0.3)
    assert math.degrees(rp.alpha) == pytest.approx(-3.2, abs=0.1)
    # the calibration aims much closer than the tolerance
    assert rp.A == pytest.approx(32.8, abs=0.05)
    assert math.degrees(rp.alpha) == pytest.approx(-3.2, abs=0.02)
    assert rp.offset == pytest.approx(rp.alpha)   # link 2: nothing proximal


def test_reduced_parameters_offset_and_independence_of_own_angle():
    desc = load_description("long_arm")
    q = desc.configuration("working")
    for i in range(1, desc.n):
        rp = M.reduced_parameters(desc, q, i)
        q2 = q.copy()
        q2[i - 1] += 0.7
        rp2 = M.reduced_parameters(desc, q2, i)
        assert rp2.A == pytest.approx(rp.A, rel=1e-12)
        assert rp2.alpha == pytest.approx(rp.alpha, abs=1e-12)
        expected = rp.alpha + q[: i - 1].sum()
        assert math.cos(rp.offset - expected) == pytest.approx(1.0)


@pytest.mark.parametrize("robot", ["prototype", "long_arm", "random"])
def test_the_planar_closed_form_is_reduced_parameters(robot):
    """planar_reduced (the reach planner's, no matrices) gives reduced_parameters' A and alpha
    at seeded configurations (the random arm: d offsets, full inertia tensors); a chain with a
    passive joint out of the plane gets None."""
    rng = np.random.default_rng(7)
    desc = random_description(rng, 5) if robot == "random" else load_description(robot)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, desc.n - 1)
        for j in desc.passive_joint_names:
            rp = M.reduced_parameters(desc, q, j)
            A, alpha = M.planar_reduced(desc, q, j)
            assert A == pytest.approx(rp.A, rel=1e-12)
            assert math.remainder(alpha - rp.alpha, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
    skew = dataclasses.replace(desc, links=[*desc.links[:-1], dataclasses.replace(desc.links[-1], alpha=0.1)])
    assert M.planar_reduced(skew, q, desc.passive_joint_names[0]) is None


@pytest.mark.parametrize("robot", ["prototype", "long_arm"])
def test_reduced_model_equals_full_model_at_rest(robot):
    """th'' = A sin(th) sin(theta1) is the exact passive acceleration at rest with theta1'' = 0,
    and differs from it by at most the dropped inertial coupling |Hi1/Hii theta1''| otherwise."""
    desc = load_description(robot)
    g = desc.gravity
    for cname, q in desc.configurations.items():
        H = M.mass_matrix(desc, q)
        for i in range(1, desc.n):
            rp = M.reduced_parameters(desc, q, i)
            th = q[i - 1] + rp.offset
            for t1 in np.radians([-1.5, -0.3, 0.2, 1.0, 1.5]):
                reduced = rp.A * math.sin(th) * math.sin(t1)
                G = M.gravity_forces(desc, t1, q)
                full = -G[i] / H[i, i]            # locked others, theta1'' = 0, at rest
                assert full == pytest.approx(reduced, abs=1e-10 * (1 + abs(reduced))), (cname, i)
                for dd1 in (-0.5, 0.5):           # rad/s^2, the servo's typical tilt accelerations
                    full = -(G[i] + H[i, 0] * dd1) / H[i, i]
                    assert abs(full - reduced) <= abs(H[i, 0] / H[i, i] * dd1) + 1e-12


def test_free_link_passive_acceleration_matches_reduced_model_sign():
    """(3) in the FreeLinkModel, at rest, equals (10); also via accelerations() with the tilt
    torque that holds theta1'' = 0."""
    desc = load_description("prototype")
    q = desc.configuration("experiment_1")
    flm = M.free_link_model(desc, q, "joint_2")
    rp = M.reduced_parameters(desc, q, "joint_2")
    t1 = math.radians(1.2)
    expect = rp.A * math.sin(q[0] + rp.offset) * math.sin(t1)
    assert flm.passive_acceleration(t1, 0.0, 0.0) == pytest.approx(expect, rel=1e-12)
    # tau1 with theta1'' = 0: tau1 = Hi1 thi'' + G1 (at rest)
    tau1 = flm.Hi1 * expect + flm.G(t1)[0]
    acc = flm.accelerations(t1, 0.0, 0.0, tau1)
    assert acc[0] == pytest.approx(0.0, abs=1e-10)
    assert acc[1] == pytest.approx(expect, rel=1e-10)


def test_modulating_coefficients_vectorised():
    desc = load_description("prototype")
    q = desc.configuration("experiment_1")
    angles = np.radians(np.linspace(-180, 180, 37))
    mc = M.modulating_coefficients(desc, q, "joint_2", angles)
    assert mc.inertial.shape == angles.shape
    for k in (0, 5, 20, 33):
        qq = q.copy()
        qq[0] = angles[k]
        flm = M.free_link_model(desc, qq, "joint_2")
        assert mc.inertial[k] == pytest.approx(flm.Hi1 / flm.Hii, abs=1e-13)
        assert mc.centrifugal[k] == pytest.approx(flm.fi / flm.Hii, abs=1e-13)
        assert mc.gravity[k] == pytest.approx(flm.gi / flm.Hii, abs=1e-13)
    # gravity's coefficient is the reduced model's: -gi/Hii g = A sin(th)
    rp = M.reduced_parameters(desc, q, "joint_2")
    np.testing.assert_allclose(-mc.gravity * desc.gravity, rp.A * np.sin(angles + rp.offset), atol=1e-12)


def test_free_link_model_rejects_tilt_and_unknown_joints():
    desc = load_description("prototype")
    q = desc.configuration("working")
    with pytest.raises(DescriptionError, match="tilt"):
        M.free_link_model(desc, q, "joint_1")
    with pytest.raises(DescriptionError, match="joint_7"):
        M.reduced_parameters(desc, q, "joint_7")


# --------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("robot", ["prototype", "long_arm"])
def test_folded_arm_passes_the_porthole(robot):
    desc = load_description(robot)
    env = M.folded_envelope(desc)
    assert M.fits_porthole(desc)
    assert max(env[1:]) <= 0.45 and min(env[1:]) <= 0.23
    # deployed, the arm is much longer than folded
    straight = np.zeros(desc.n - 1)
    assert M.folded_envelope(desc, straight)[0] > 1.8 * env[0]


def test_long_arm_span_about_3_m():
    desc = load_description("long_arm")
    T = M.forward_kinematics(desc, 0.0, np.zeros(desc.n - 1))
    assert 2.7 < T[-1][0, 3] < 3.3


def test_check_report_runs():
    text = M.check_report(load_description("prototype"))
    assert "experiment_1" in text and "32.8" in text
