"""Tests of gravsnake_control.laws.law: gains, reference (21), laws (11)/(22), simulator."""

import math

import numpy as np
import pytest

from gravsnake_control.laws.law import (
    DesiredTilt,
    GainError,
    Gains,
    clip_desired_tilt,
    clip_tilt,
    closed_loop_rhs,
    desired_tilt,
    desired_tilt_at,
    max_tilt_bound,
    sigmoid_reference,
    simulate_reduced,
    simulate_reduced_scalar,
    tilt_command,
)
from gravsnake_control.laws.lyapunov import initial_tilt, max_tilt_nominal

DEG = math.pi / 180.0
A_PROTO = 32.8
ALPHA = -3.2 * DEG
EXP1 = dict(th0=35 * DEG + ALPHA, thf=50 * DEG + ALPHA, gains=Gains(12.0, 1.2, 0.2))
EXP2 = dict(th0=10 * DEG + ALPHA, thf=70 * DEG + ALPHA, gains=Gains(5.0, 1.0, 0.2, 12.0))


# --- Gains -----------------------------------------------------------------------------------


def test_valid_gains_pass_and_chain():
    g = Gains(12.0, 1.2, 0.2)
    assert g.validate() is g
    assert g.is_step
    assert not Gains(5.0, 1.0, 0.2, 12.0).validate().is_step


@pytest.mark.parametrize(
    "kwargs, name, text",
    [
        (dict(k=0.5, k1=1, k2=1), "k", "Parameter 'k' with the value 0.5 must be at least 1"),
        (dict(k=2, k1=0.0, k2=1), "k1", "Parameter 'k1' with the value 0.0 must be greater than 0"),
        (dict(k=2, k1=1, k2=-0.1), "k2", "Parameter 'k2' with the value -0.1 must be greater than 0"),
        (dict(k=2, k1=1, k2=1, tf1=-1.0), "tf1", "Parameter 'tf1' with the value -1.0 must be at least 0"),
        (dict(k=float("nan"), k1=1, k2=1), "k", "must be finite"),
        (dict(k=2, k1=float("inf"), k2=1), "k1", "must be finite"),
        (dict(k=2, k1=1, k2=1, tf1=float("inf")), "tf1", "must be finite"),
    ],
)
def test_invalid_gains_name_the_parameter(kwargs, name, text):
    with pytest.raises(GainError) as ei:
        Gains(**kwargs).validate()
    assert isinstance(ei.value, ValueError)
    assert ei.value.name == name
    assert text in str(ei.value)


def test_gains_are_frozen():
    g = Gains(2.0, 1.0, 1.0)
    with pytest.raises(AttributeError):
        g.k = 3.0


# --- Reference (21) ---------------------------------------------------------------------------


@pytest.mark.parametrize("th0, thf, tf1", [(0.1, 1.2, 12.0), (1.0, -0.3, 2.5)])
def test_sigmoid_endpoints_and_derivatives(th0, thf, tf1):
    t = np.linspace(-1.0, tf1 + 1.0, 4001)
    ref, dref, ddref = sigmoid_reference(t, th0, thf, tf1)
    np.testing.assert_allclose(ref[t <= 0], th0)
    np.testing.assert_allclose(ref[t >= tf1], thf)
    np.testing.assert_allclose(dref[(t <= 0) | (t >= tf1)], 0.0, atol=1e-15)
    # derivatives against central differences
    h = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(ref, h)[1:-1], dref[1:-1], atol=2e-5 * abs(thf - th0))
    np.testing.assert_allclose(np.gradient(dref, h)[1:-1], ddref[1:-1],
                               atol=5e-3 * abs(thf - th0) / tf1**2 * 10)
    # midpoint is the average, average speed |thf - th0|/tf1, peak 15/8 of it
    np.testing.assert_allclose(sigmoid_reference(0.5 * tf1, th0, thf, tf1)[0], 0.5 * (th0 + thf))
    np.testing.assert_allclose(np.max(np.abs(dref)), 1.875 * abs(thf - th0) / tf1, rtol=1e-5)


@pytest.mark.parametrize("t", [-0.5, 0.0, 0.3, 3.0, 6.0, 11.999, 12.0, 20.0])
def test_sigmoid_scalar_path_matches_array_path(t):
    s = sigmoid_reference(t, 0.1, 1.2, 12.0)
    a = sigmoid_reference(np.array([t]), 0.1, 1.2, 12.0)
    assert all(isinstance(x, float) for x in s)
    np.testing.assert_allclose(np.array(s), np.array(a)[:, 0], rtol=1e-14, atol=1e-15)


def test_step_reference():
    t = np.array([-1.0, 0.0, 1.0])
    ref, dref, ddref = sigmoid_reference(t, 0.2, 0.9, 0.0)
    np.testing.assert_array_equal(ref, [0.2, 0.9, 0.9])
    np.testing.assert_array_equal(dref, 0.0)
    assert sigmoid_reference(5.0, 0.2, 0.9, 0.0) == (0.9, 0.0, 0.0)


# --- Laws (11)/(22) --------------------------------------------------------------------------


@pytest.mark.parametrize("k", [1.0, 2.0, 12.0])
def test_tilt_command_bounded_by_one_over_k(k):
    rng = np.random.default_rng(0)
    g = Gains(k, 1.3, 0.4)
    vals = [tilt_command(*x, g) for x in rng.uniform(-5, 5, size=(500, 3))]
    assert max(abs(v) for v in vals) <= 1.0 / k + 1e-15
    np.testing.assert_allclose(max_tilt_bound(k), math.asin(1.0 / k))


@pytest.mark.parametrize("exp", [EXP1, EXP2])
def test_tilt_command_from_rest_is_initial_tilt_20(exp):
    g = exp["gains"]
    s = tilt_command(exp["th0"], 0.0, exp["thf"], g)
    expected = math.sin(g.k1 * (exp["thf"] - exp["th0"])) * math.sin(exp["th0"]) / g.k
    np.testing.assert_allclose(s, expected, rtol=1e-15)
    np.testing.assert_allclose(initial_tilt(exp["th0"], exp["thf"], Gains(g.k, g.k1, g.k2)),
                               math.asin(expected), rtol=1e-15)


def test_tilt_command_sign_is_regime_independent():
    """sin(theta1) sin(th) has the sign of psi, whatever the sign of sin(th) (paper, 13)."""
    g = Gains(3.0, 1.0, 0.5)
    for th in (0.4, -0.4, math.pi + 0.4):
        for ref in (th + 0.2, th - 0.2):
            s = tilt_command(th, 0.0, ref, g)
            assert np.sign(s * math.sin(th)) == np.sign(ref - th)


def test_desired_tilt_angle_matches_law():
    g = Gains(4.0, 1.2, 0.3)
    for th, dth, ref in [(0.3, 0.1, 0.9), (-1.0, 0.5, 0.2), (2.0, -0.7, 1.0)]:
        d = desired_tilt(th, dth, ref, g, A_PROTO)
        assert isinstance(d, DesiredTilt)
        np.testing.assert_allclose(math.sin(d.theta1d), tilt_command(th, dth, ref, g), rtol=1e-14)


@pytest.mark.parametrize(
    "th0, dth0, thf, gains, A",
    [
        (EXP1["th0"], 0.0, EXP1["thf"], EXP1["gains"], A_PROTO),
        (EXP2["th0"], 0.0, EXP2["thf"], EXP2["gains"], A_PROTO),
        (-0.6, 1.5, 0.5, Gains(1.5, 1.0, 0.5), 20.0),  # large tilt, crosses th = 0
        (0.2, 0.0, 1.3, Gains(1.2, 1.0, 0.3, 2.0), 30.0),  # fast sigmoid, large tilt
    ],
)
def test_desired_tilt_derivatives_match_finite_differences_along_closed_loop(th0, dth0, thf,
                                                                               gains, A):
    """theta1d', theta1d'' from desired_tilt equal differences of theta1d along a simulation."""
    dt = 1e-3
    t_end = gains.tf1 + 4.0
    r = simulate_reduced(th0, dth0, thf, gains, A, t_end, dt)
    d = np.array([desired_tilt_at(t, x, v, th0, thf, gains, A) for t, x, v in zip(r.t, r.th, r.dth)])
    np.testing.assert_allclose(d[:, 0], r.theta1, atol=1e-15)
    fd1 = np.gradient(d[:, 0], dt)
    fd2 = np.gradient(fd1, dt)
    # skip the ends of the one-sided differences and the reference's C2 kink at tf1
    ok = np.ones(r.t.size, bool)
    ok[:3] = ok[-3:] = False
    if gains.tf1 > 0:
        ok &= np.abs(r.t - gains.tf1) > 3 * dt
    s1 = np.max(np.abs(d[:, 1]))
    s2 = np.max(np.abs(d[:, 2]))
    np.testing.assert_allclose(fd1[ok], d[ok, 1], atol=1e-5 * s1 + 1e-12)
    np.testing.assert_allclose(fd2[ok], d[ok, 2], atol=1e-3 * s2 + 1e-10)


def test_desired_tilt_at_step_equals_desired_tilt():
    g = Gains(12.0, 1.2, 0.2)
    np.testing.assert_array_equal(desired_tilt_at(3.0, 0.6, 0.1, 0.5, 0.8, g, A_PROTO),
                                  desired_tilt(0.6, 0.1, 0.8, g, A_PROTO))


def test_desired_tilt_extreme_with_k1_is_finite():
    d = desired_tilt(math.pi / 2, 0.0, math.pi / 2 + math.pi / 2, Gains(1.0, 1.0, 1.0), 10.0)
    np.testing.assert_allclose(d.theta1d, math.pi / 2)
    assert all(math.isfinite(x) for x in d)


# --- Limits ----------------------------------------------------------------------------------


@pytest.mark.parametrize("k, expected", [(1.0, math.pi / 2), (2.0, math.pi / 6)])
def test_max_tilt_bound(k, expected):
    np.testing.assert_allclose(max_tilt_bound(k), expected)


@pytest.mark.parametrize("k", [0.9, float("nan")])
def test_max_tilt_bound_rejects(k):
    with pytest.raises(GainError):
        max_tilt_bound(k)


@pytest.mark.parametrize("x, lim, out", [(0.1, 0.2, 0.1), (0.3, 0.2, 0.2), (-0.3, 0.2, -0.2)])
def test_clip_tilt(x, lim, out):
    assert clip_tilt(x, lim) == out


def test_clip_desired_tilt():
    d = DesiredTilt(0.05, 0.1, 0.2)
    assert clip_desired_tilt(d, 0.1) == (d, False)
    assert clip_desired_tilt(d, 0.02) == (DesiredTilt(0.02, 0.0, 0.0), True)
    assert clip_desired_tilt(DesiredTilt(-0.05, 0.1, 0.2), 0.02) == (DesiredTilt(-0.02, 0.0, 0.0), True)


# --- Simulator -------------------------------------------------------------------------------


def test_simulate_batch_equals_single_runs_and_is_deterministic():
    g = Gains(2.0, 1.0, 0.5)
    th0 = np.array([0.1, 0.5, -0.3])
    dth0 = np.array([0.0, -0.4, 0.8])
    rb = simulate_reduced(th0, dth0, 0.6, g, 20.0, 3.0, 0.01)
    assert rb.th.shape == (301, 3) and rb.t.shape == (301,)
    for i in range(3):
        ri = simulate_reduced(th0[i], dth0[i], 0.6, g, 20.0, 3.0, 0.01)
        np.testing.assert_array_equal(ri.th, rb.th[:, i])
        np.testing.assert_array_equal(ri.theta1, rb.theta1[:, i])
    rb2 = simulate_reduced(th0, dth0, 0.6, g, 20.0, 3.0, 0.01)
    np.testing.assert_array_equal(rb.th, rb2.th)


@pytest.mark.parametrize("gains", [Gains(2.0, 1.0, 0.5), Gains(2.0, 1.0, 0.5, 2.0)])
def test_rk4_is_fourth_order(gains):
    kw = dict(th0=0.2, dth0=0.3, thf=1.0, gains=gains, A=20.0, t_end=3.0)
    ref = simulate_reduced(**kw, dt=1e-4, record_every=10**9).th[-1]
    e1 = abs(simulate_reduced(**kw, dt=0.02, record_every=10**9).th[-1] - ref)
    e2 = abs(simulate_reduced(**kw, dt=0.01, record_every=10**9).th[-1] - ref)
    assert 10.0 < e1 / e2 < 22.0


@pytest.mark.parametrize("gains", [Gains(3.0, 1.0, 0.5), Gains(3.0, 1.0, 0.5, 3.0)])
def test_scalar_simulator_matches_vector(gains):
    r = simulate_reduced(0.2, 0.0, 1.0, gains, 25.0, 6.0, 0.01)
    th, dth, tmax = simulate_reduced_scalar(0.2, 0.0, 1.0, gains, 25.0, 6.0, 0.01)
    np.testing.assert_allclose([th, dth], [r.th[-1], r.dth[-1]], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(tmax, np.max(np.abs(r.theta1)), rtol=1e-12)


def test_record_every_keeps_final_state():
    g = Gains(2.0, 1.0, 0.5)
    full = simulate_reduced(0.2, 0.0, 0.8, g, 20.0, 1.0, 0.01)
    sub = simulate_reduced(0.2, 0.0, 0.8, g, 20.0, 1.0, 0.01, record_every=7)
    np.testing.assert_array_equal(sub.th[-1], full.th[-1])
    np.testing.assert_array_equal(sub.t[:-1], full.t[::7])


def test_tilt_limit_is_respected():
    g = Gains(1.5, 1.0, 0.5)
    lim = 2 * DEG
    r = simulate_reduced(0.1, 0.0, 1.0, g, 20.0, 10.0, 0.01, tilt_limit=lim)
    assert np.max(np.abs(r.theta1)) <= lim + 1e-15
    dth, ddth = closed_loop_rhs(np.array(1.0), 0.0, 0.1, g, 20.0, tilt_limit=lim)
    np.testing.assert_allclose(ddth, -20.0 * math.sin(1.0) * math.sin(lim))


# --- The paper's experiments in the reduced model ---------------------------------------------


def test_experiment1_nominal():
    """Law (11), k = 12, k1 = 1.2, k2 = 0.2 s: largest tilt is the initial one, 0.78 deg."""
    th0, thf, g = EXP1["th0"], EXP1["thf"], EXP1["gains"]
    tmax = max_tilt_nominal(th0, thf, g, A_PROTO)
    np.testing.assert_allclose(tmax, initial_tilt(th0, thf, g), rtol=1e-12)
    np.testing.assert_allclose(math.degrees(tmax), 0.7775, atol=5e-4)
    assert tmax < 1.5 * DEG
    th, dth, _ = simulate_reduced_scalar(th0, 0.0, thf, g, A_PROTO, 150.0, 0.01)
    np.testing.assert_allclose([th - thf, dth], 0.0, atol=1e-5)  # no friction: error -> 0


def test_experiment2_nominal():
    """Law (22), k = 5, k1 = 1, k2 = 0.2 s, tf1 = 12 s: largest tilt 1.29 deg, error -> 0."""
    th0, thf, g = EXP2["th0"], EXP2["thf"], EXP2["gains"]
    tmax = max_tilt_nominal(th0, thf, g, A_PROTO)
    np.testing.assert_allclose(math.degrees(tmax), 1.2897, atol=1e-3)
    assert initial_tilt(th0, thf, g) == 0.0  # the reference starts at th0
    # the same move with the step law (11) starts at 1.18 deg (small because sin(th0) is small)
    np.testing.assert_allclose(math.degrees(initial_tilt(th0, thf, Gains(5.0, 1.0, 0.2))),
                               1.1751, atol=1e-3)
    # ... but its largest tilt comes later, as sin(th) grows: 3.19 deg, over the 1.5 deg limit
    np.testing.assert_allclose(
        math.degrees(max_tilt_nominal(th0, thf, Gains(5.0, 1.0, 0.2), A_PROTO)), 3.1942, atol=1e-3)
    th12, _, _ = simulate_reduced_scalar(th0, 0.0, thf, g, A_PROTO, 12.0, 0.005)
    assert abs(th12 - thf) < 1.0 * DEG  # tracking lag at tf1 (paper: 0.3 deg short)
    th, dth, _ = simulate_reduced_scalar(th0, 0.0, thf, g, A_PROTO, 60.0, 0.01)
    np.testing.assert_allclose([th - thf, dth], 0.0, atol=1e-6)
