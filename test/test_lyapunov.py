"""Tests of gravsnake_control.laws.lyapunov: V (14)/(15), V' (16)/(17), Omega_l0, admission, maps."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from gravsnake_control.laws.law import Gains, simulate_reduced
from gravsnake_control.laws.lyapunov import (
    band_of,
    band_shift,
    closed_loop_acc,
    domain_level,
    domain_region,
    in_omega,
    initial_tilt,
    is_certified,
    lyapunov_map,
    lyapunov_V,
    lyapunov_V_integral,
    lyapunov_Vdot,
    lyapunov_Vdot_integral,
    lyapunov_Vdot_k1_1,
    max_tilt_nominal,
    phase_portrait,
    smallest_k,
)

DEG = math.pi / 180.0
A_PROTO = 32.8
ALPHA = -3.2 * DEG
PAPER = dict(thf=30 * DEG, k1=1.0, k2=1.0, B=32.0)  # Fig. 5 / Fig. 6
EXP1 = dict(th0=35 * DEG + ALPHA, thf=50 * DEG + ALPHA, gains=Gains(12.0, 1.2, 0.2))
EXP2 = dict(th0=10 * DEG + ALPHA, thf=70 * DEG + ALPHA, gains=Gains(5.0, 1.0, 0.2, 12.0))

PARAMS = [
    (30 * DEG, 1.0, 1.0, 32.0),
    (46.8 * DEG, 1.2, 0.2, 32.8 / 12),
    (66.8 * DEG, 1.0, 0.2, 32.8 / 5),
    (-40 * DEG, 0.5, 2.0, 5.0),
    (20 * DEG, 3.0, 0.5, 10.0),
    (50 * DEG, 1.9, 0.7, 8.0),
]


def omega_samples(thf, k1, k2, n=400, seed=1):
    """Random states in Omega, via (th, psi) uniform in [-pi/2, pi/2]^2."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(-math.pi / 2, math.pi / 2, n)
    psi = rng.uniform(-math.pi / 2, math.pi / 2, n)
    return th, (k1 * (thf - th) - psi) / k2


# --- V and V' ---------------------------------------------------------------------------------


@pytest.mark.parametrize("thf, k1, k2, B", PARAMS)
def test_closed_form_15_equals_integral_14(thf, k1, k2, B):
    th, dth = omega_samples(thf, k1, k2)
    np.testing.assert_allclose(lyapunov_V(th, dth, thf, k1, k2, B),
                               lyapunov_V_integral(th, dth, thf, k1, k2, B), rtol=0, atol=1e-12)


@pytest.mark.parametrize("thf, k1, k2, B", PARAMS[:3])
def test_integral_14_against_scipy_quad(thf, k1, k2, B):
    th, dth = omega_samples(thf, k1, k2, n=20, seed=2)
    for a, b in zip(th, dth):
        psi = k1 * (thf - a) - k2 * b
        val, _ = quad(lambda x: math.sin(x) * math.sin((x + k2 * b) / k1 - thf) ** 2, 0.0, psi,
                      epsabs=1e-14, epsrel=1e-12)
        np.testing.assert_allclose(lyapunov_V_integral(a, b, thf, k1, k2, B),
                                   B / k1 * val + 0.5 * b * b, rtol=0, atol=1e-12)


def test_k1_equal_2_uses_integral_and_is_continuous():
    thf, k2, B = 0.6, 0.8, 10.0
    th, dth = omega_samples(thf, 2.0, k2, n=50)
    v2 = lyapunov_V(th, dth, thf, 2.0, k2, B)
    np.testing.assert_array_equal(v2, lyapunov_V_integral(th, dth, thf, 2.0, k2, B))
    for k1 in (2.0 - 2e-3, 2.0 + 2e-3):  # closed form just outside the switch
        np.testing.assert_allclose(lyapunov_V(th, dth, thf, k1, k2, B), v2, atol=2e-2)
        np.testing.assert_allclose(lyapunov_V(th, dth, thf, k1, k2, B),
                                   lyapunov_V_integral(th, dth, thf, k1, k2, B), atol=1e-10)


def _grad_dot_f(th, dth, thf, k1, k2, B, h=1e-3):
    """grad V . f with V from the integral (14), 5-point central differences."""

    def d(f):
        return (-f(2 * h) + 8 * f(h) - 8 * f(-h) + f(-2 * h)) / (12 * h)

    Vt = d(lambda e: lyapunov_V_integral(th + e, dth, thf, k1, k2, B))
    Vd = d(lambda e: lyapunov_V_integral(th, dth + e, thf, k1, k2, B))
    return Vt * dth + Vd * closed_loop_acc(th, dth, thf, k1, k2, B)


@pytest.mark.parametrize("thf, k1, k2, B", PARAMS + [(0.6, 2.0, 0.8, 10.0)])
def test_vdot_16_equals_grad_V_dot_f(thf, k1, k2, B):
    th, dth = omega_samples(thf, k1, k2, n=200)
    fd = _grad_dot_f(th, dth, thf, k1, k2, B)
    vd = lyapunov_Vdot(th, dth, thf, k1, k2, B)
    scale = np.max(np.abs(vd))
    np.testing.assert_allclose(vd, fd, rtol=0, atol=1e-8 * scale)
    np.testing.assert_allclose(lyapunov_Vdot_integral(th, dth, thf, k1, k2, B), vd,
                               rtol=0, atol=1e-10 * scale)


@pytest.mark.parametrize("thf, k2, B", [(30 * DEG, 1.0, 32.0), (66.8 * DEG, 0.2, 6.56), (-0.3, 3.0, 2.0)])
def test_vdot_17_equals_16_at_k1_1(thf, k2, B):
    th, dth = omega_samples(thf, 1.0, k2)
    v16 = lyapunov_Vdot(th, dth, thf, 1.0, k2, B)
    np.testing.assert_allclose(lyapunov_Vdot_k1_1(th, dth, thf, k2, B), v16,
                               rtol=1e-10, atol=1e-12 * np.max(np.abs(v16)))


@pytest.mark.parametrize("thf, k1, k2, B", PARAMS)
def test_V_positive_definite_and_Vdot_nonpositive_in_omega(thf, k1, k2, B):
    np.testing.assert_allclose(lyapunov_V(thf, 0.0, thf, k1, k2, B), 0.0, atol=1e-15)
    ax = np.linspace(-math.pi / 2, math.pi / 2, 121)
    TH, PSI = np.meshgrid(ax, ax, indexing="ij")
    D = (k1 * (thf - TH) - PSI) / k2
    far = np.hypot(TH - thf, D) > 1e-6
    V = lyapunov_V(TH, D, thf, k1, k2, B)
    assert np.all(V[far] > 0)
    assert np.all(lyapunov_Vdot(TH, D, thf, k1, k2, B) <= 1e-12)


@pytest.mark.parametrize("thf, B", [(30 * DEG, 32.0), (1.0, 5.0)])
def test_hessian_at_goal_k1_k2_1(thf, B):
    h = 1e-4

    def V(a, b):
        return float(lyapunov_V(thf + a, b, thf, 1.0, 1.0, B))

    H = np.array([
        [(V(h, 0) - 2 * V(0, 0) + V(-h, 0)) / h**2,
         (V(h, h) - V(h, -h) - V(-h, h) + V(-h, -h)) / (4 * h**2)],
        [0.0, (V(0, h) - 2 * V(0, 0) + V(0, -h)) / h**2],
    ])
    H[1, 0] = H[0, 1]
    b = B * math.sin(thf) ** 2
    np.testing.assert_allclose(H, [[b, b], [b, b + 1.0]], rtol=1e-6)
    assert np.all(np.linalg.eigvalsh(H) > 0)


def test_in_omega():
    thf, k1, k2 = PAPER["thf"], 1.0, 1.0
    assert in_omega(thf, 0.0, thf, k1, k2)
    assert not in_omega(thf, 2.0, thf, k1, k2)  # |psi| = 2 > pi/2
    assert not in_omega(1.6, thf - 1.6, thf, k1, k2)  # psi = 0 but |th| > pi/2
    out = in_omega(np.array([0.0, 0.0]), np.array([0.0, -5.0]), thf, k1, k2)
    np.testing.assert_array_equal(out, [True, False])


# --- Omega_l0 ---------------------------------------------------------------------------------


def test_domain_level_reproduces_paper_fig5():
    l0 = domain_level(**PAPER)
    np.testing.assert_allclose(l0, 0.54, atol=0.02)
    reg = domain_region(**PAPER)
    assert reg.binding == "th"  # the |th| <= pi/2 bound binds, not the psi bound
    np.testing.assert_allclose(reg.escape_th, math.pi / 2, atol=0.01)
    assert reg.vdot_ok
    assert reg.contains_origin  # V(0, 0) = 0.19 < l0
    np.testing.assert_allclose(l0, reg.boundary_min)


def test_domain_level_converges_with_grid():
    coarse = domain_region(**PAPER, n=201)
    fine = domain_region(**PAPER, n=801)
    np.testing.assert_allclose(coarse.l0, fine.l0, rtol=1e-9)
    assert fine.grid_level < coarse.grid_level  # grid escape level falls towards l0 like h
    assert fine.l0 <= fine.grid_level


@pytest.mark.parametrize("thf, k1, k2, B", PARAMS)
def test_region_lies_in_omega_below_l0(thf, k1, k2, B):
    reg = domain_region(thf, k1, k2, B, n=201)
    TH, PSI = np.meshgrid(reg.th, reg.psi, indexing="ij")
    D = (k1 * (thf - TH) - PSI) / k2
    assert np.all(in_omega(TH[reg.mask], D[reg.mask], thf, k1, k2))
    assert np.all(lyapunov_V(TH[reg.mask], D[reg.mask], thf, k1, k2, B) < reg.l0)
    assert reg.contains(thf, 0.0)
    assert reg.vdot_ok
    assert 0.0 < reg.l0 <= reg.grid_level + 1e-12


def test_domain_region_rejects_bad_target():
    with pytest.raises(ValueError, match="band_shift"):
        domain_region(2.0, 1.0, 1.0, 1.0)


CONVERGENCE_CASES = {
    "paper-fig5": dict(thf=30 * DEG, gains=Gains(1.0, 1.0, 1.0), A=32.0, t_end=30.0, dt=0.01),
    "experiment-1": dict(thf=EXP1["thf"], gains=EXP1["gains"], A=A_PROTO, t_end=120.0, dt=0.02),
}


@pytest.mark.parametrize("case", list(CONVERGENCE_CASES))
def test_certificate_against_simulation(case):
    """Every start in Omega_l0 converges to [thf, 0]; some starts outside do too."""
    c = CONVERGENCE_CASES[case]
    thf, g, A = c["thf"], c["gains"], c["A"]
    reg = domain_region(thf, g.k1, g.k2, A / g.k)
    n = 24
    ax = np.linspace(-math.pi / 2, math.pi / 2, n + 2)[1:-1]
    TH, PSI = np.meshgrid(ax, ax, indexing="ij")
    th0 = TH.ravel()
    dth0 = (g.k1 * (thf - th0) - PSI.ravel()) / g.k2
    inside = np.array([reg.contains(a, b) for a, b in zip(th0, dth0)])
    assert inside.sum() >= 15
    r = simulate_reduced(th0, dth0, thf, g, A, c["t_end"], c["dt"], record_every=10**9)
    conv = (np.abs(r.th[-1] - thf) < 1e-2) & (np.abs(r.dth[-1]) < 1e-2)
    np.testing.assert_array_equal(conv[inside], True)
    assert conv[~inside].any()  # the estimate is conservative


# --- Bands and admission ----------------------------------------------------------------------


@pytest.mark.parametrize("th, m", [(0.0, 0), (1.5, 0), (math.pi / 2, 0), (1.6, 1), (-1.6, -1),
                                   (math.pi, 1), (-math.pi, -1), (2 * math.pi + 0.1, 2)])
def test_band_of(th, m):
    assert band_of(th) == m


def test_band_shift_same_band_and_crossing():
    th0s, thfs, m, crosses = band_shift(math.pi + 0.2, math.pi + 0.5)
    np.testing.assert_allclose([th0s, thfs], [0.2, 0.5])
    assert m == 1 and not crosses
    assert band_shift(1.4, 1.7)[3]


def test_shifted_move_behaves_like_unshifted():
    g = Gains(3.0, 1.0, 0.5)
    a = simulate_reduced(0.2, 0.0, 0.7, g, 20.0, 5.0, 0.01)
    b = simulate_reduced(0.2 + math.pi, 0.0, 0.7 + math.pi, g, 20.0, 5.0, 0.01)
    np.testing.assert_allclose(b.th - math.pi, a.th, atol=1e-12)
    np.testing.assert_allclose(np.abs(b.theta1), np.abs(a.theta1), atol=1e-14)
    ca = is_certified(0.2, 0.0, 0.7, g, 20.0)
    cb = is_certified(0.2 + math.pi, 0.0, 0.7 + math.pi, g, 20.0)
    assert ca.certified and cb.certified and cb.band == 1
    np.testing.assert_allclose([cb.V0, cb.l0], [ca.V0, ca.l0])


def test_experiment1_is_certified():
    c = is_certified(EXP1["th0"], 0.0, EXP1["thf"], EXP1["gains"], A_PROTO)
    assert c.certified and c.in_omega and not c.crosses_band and c.checked_at == "start"
    assert c.V0 < c.l0
    np.testing.assert_allclose([c.V0, c.l0], [0.0401, 0.2092], atol=1e-3)
    assert "l0" in c.reason


def test_experiment2_step_law_not_certified_sigmoid_is():
    g = EXP2["gains"]
    step = is_certified(EXP2["th0"], 0.0, EXP2["thf"], Gains(g.k, g.k1, g.k2), A_PROTO)
    assert not step.certified and step.in_omega
    assert f"{step.V0:.4g}" in step.reason and f"{step.l0:.4g}" in step.reason
    sig = is_certified(EXP2["th0"], 0.0, EXP2["thf"], g, A_PROTO)
    assert sig.certified and sig.checked_at == "tf1"


@pytest.mark.parametrize(
    "th0, dth0, thf, text",
    [
        (1.4, 0.0, 1.7, "band boundary"),
        (0.3, 0.0, 0.001, "gravity-free"),
        (0.3, 5.0, 0.5, "outside Omega"),
    ],
)
def test_rejections_say_why(th0, dth0, thf, text):
    c = is_certified(th0, dth0, thf, Gains(2.0, 1.0, 1.0), 20.0)
    assert not c.certified
    assert text in c.reason


def test_is_certified_validates_gains():
    with pytest.raises(ValueError, match="'k' with the value 0.5"):
        is_certified(0.1, 0.0, 0.5, Gains(0.5, 1.0, 1.0), 20.0)


@pytest.mark.parametrize("exp", [EXP1, EXP2])
def test_max_tilt_nominal_at_least_initial_tilt(exp):
    g = exp["gains"]
    assert max_tilt_nominal(exp["th0"], exp["thf"], g, A_PROTO) >= abs(
        initial_tilt(exp["th0"], exp["thf"], g))


def test_smallest_k_experiment1():
    lim = 1.5 * DEG
    res = smallest_k(EXP1["th0"], EXP1["thf"], 1.2, 0.2, A_PROTO, lim)
    assert res.found and 1.0 <= res.k < 12.0
    assert res.max_tilt <= lim
    # just below it the limit is exceeded; the step tilt is the initial one (20)
    k_below = res.k * (1 - 1e-3)
    assert abs(initial_tilt(EXP1["th0"], EXP1["thf"], Gains(k_below, 1.2, 0.2))) > lim
    np.testing.assert_allclose(res.k, 6.2207, rtol=1e-3)


def test_smallest_k_none_and_trivial():
    assert not smallest_k(0.2, 0.6, 1.0, 0.5, 20.0, 0.0).found
    res = smallest_k(0.2, 0.25, 1.0, 0.5, 20.0, 10 * DEG)
    assert res.found and res.k == 1.0


# --- Maps -------------------------------------------------------------------------------------


def test_lyapunov_map_fig5():
    m = lyapunov_map(**PAPER, n_th=81, n_dth=91)
    assert m.V.shape == (81, 91) and m.omega.shape == m.V.shape
    assert np.all(m.omega[m.region]) and np.all(m.V[m.region] < m.l0)
    assert m.region.sum() > 10


def test_phase_portrait_fig6():
    p = phase_portrait(**PAPER)
    assert p.U.shape == p.W.shape == (41, 41)
    eq = dict((round(x, 9), kind) for x, kind in p.equilibria)
    assert eq[round(PAPER["thf"], 9)] == "stable"
    assert eq[0.0] == "degenerate-unstable"
    np.testing.assert_allclose(p.W[:, 20], closed_loop_acc(p.th, 0.0, **PAPER))
    wide = phase_portrait(**PAPER, th_range=(-4.0, 4.0))
    kinds = [k for _, k in wide.equilibria]
    assert "saddle" in kinds and kinds.count("degenerate-unstable") == 3
