"""The time-optimal bound and the fast law (gravsnake_control/laws/fast.py)."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from gravsnake_control.robot.description import load_description
from gravsnake_control.laws.bound import minimum_time, minimum_time_of, minimum_time_of_spec, move_time
from gravsnake_control.robot.description import perturbed_description
from gravsnake_control.errors import OutcomeCode
from gravsnake_control.robot.model import reduced_parameters

DEG = math.pi / 180.0
LIMIT = 1.5 * DEG


def _bang_bang(th0, thf, A, limit, dt=1e-5):
    """Brute force: full tilt towards thf until G = G(thf)/2, then full braking tilt; RK4 on (10)
    until the link stops. Returns (time, angle at rest)."""
    s = math.copysign(1.0, thf - th0)
    sig = math.copysign(1.0, math.sin(th0))
    Gf = abs(math.cos(th0) - math.cos(thf))
    th, w, t = th0, 0.0, 0.0
    braking = False

    def acc(x, tilt):
        return A * math.sin(x) * math.sin(tilt)

    while True:
        if not braking and abs(math.cos(th0) - math.cos(th)) >= 0.5 * Gf:
            braking = True
        tilt = (-1.0 if braking else 1.0) * s * sig * limit
        k1x, k1v = w, acc(th, tilt)
        k2x, k2v = w + 0.5 * dt * k1v, acc(th + 0.5 * dt * k1x, tilt)
        k3x, k3v = w + 0.5 * dt * k2v, acc(th + 0.5 * dt * k2x, tilt)
        k4x, k4v = w + dt * k3v, acc(th + dt * k3x, tilt)
        wn = w + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        thn = th + dt / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
        if braking and s * wn <= 0:
            frac = w / (w - wn) if w != wn else 1.0
            return t + frac * dt, th + frac * (thn - th)
        th, w, t = thn, wn, t + dt


def test_experiment_1_bound():
    """Experiment 1 (joint_2 35 -> 50 deg, link 3 at 30 deg, A = 32.8, alpha = -3.2 deg): ~1.4 s."""
    desc = load_description("prototype")
    q = desc.configuration("experiment_1")
    A, alpha, off = reduced_parameters(desc, q, "joint_2")
    assert A == pytest.approx(32.8, abs=0.05) and alpha == pytest.approx(-3.2 * DEG, abs=0.05 * DEG)
    T = minimum_time_of(desc, q, "joint_2", 50 * DEG, LIMIT)
    assert T == pytest.approx(1.40, abs=0.02)
    assert T == pytest.approx(minimum_time(35 * DEG + off, 50 * DEG + off, A, LIMIT))


@pytest.mark.parametrize("th0, thf, A", [(31.8, 46.8, 32.8), (60.0, 15.0, 20.0), (-80.0, -12.0, 32.8),
                                         (100.0, 170.0, 10.0), (-150.0, -140.0, 40.0)])
def test_agrees_with_brute_force(th0, thf, A):
    T = minimum_time(th0 * DEG, thf * DEG, A, LIMIT)
    t_sim, th_end = _bang_bang(th0 * DEG, thf * DEG, A, LIMIT)
    assert t_sim == pytest.approx(T, rel=0.01)
    assert th_end == pytest.approx(thf * DEG, abs=0.01 * DEG)


@pytest.mark.parametrize("th0, thf", [(31.8, 46.8), (0.06, 30.0), (-0.001, -40.0), (179.9, 100.0), (200.0, 359.0)])
def test_bound_against_adaptive_quadrature(th0, thf):
    """The tanh-sinh sum against scipy's adaptive quadrature of ``int dth / w`` itself (no
    substitution; QUADPACK's extrapolation takes the 1/sqrt ends), including ends near sin th = 0."""
    from scipy.integrate import quad
    a, b, U = th0 * DEG, thf * DEG, 32.8 * math.sin(LIMIT)
    G = lambda th: abs(2 * math.sin(0.5 * (a + th)) * math.sin(0.5 * (th - a)))  # noqa: E731 - |cos a - cos th|
    Gf = G(b)
    lo, hi = a, b                                   # the switch, G(ths) = Gf / 2, by bisection
    for _ in range(200):
        ths = 0.5 * (lo + hi)
        lo, hi = (ths, hi) if G(ths) < 0.5 * Gf else (lo, ths)
    acc, _ = quad(lambda th: 1.0 / math.sqrt(2 * U * max(G(th), 1e-300)), a, ths, epsrel=1e-12, limit=200)
    brake, _ = quad(lambda th: 1.0 / math.sqrt(2 * U * max(Gf - G(th), 1e-300)), ths, b, epsrel=1e-12, limit=200)
    assert minimum_time(a, b, 32.8, LIMIT) == pytest.approx(abs(acc) + abs(brake), rel=1e-8)


@pytest.mark.parametrize("th0, thf", [(31.8, 46.8), (12.0, 80.0), (-70.0, -20.0), (95.0, 175.0)])
def test_reverse_move_same_time(th0, thf):
    a = minimum_time(th0 * DEG, thf * DEG, 32.8, LIMIT)
    b = minimum_time(thf * DEG, th0 * DEG, 32.8, LIMIT)
    assert a == pytest.approx(b, rel=1e-9)


def test_monotonic_in_tilt_limit():
    limits = np.radians([0.25, 0.5, 1.0, 1.5, 3.0, 10.0, 45.0, 90.0])
    times = [minimum_time(31.8 * DEG, 46.8 * DEG, 32.8, float(lim)) for lim in limits]
    assert all(a > b for a, b in zip(times, times[1:]))
    # small tilts: T ~ 1 / sqrt(sin(limit))
    assert times[0] / times[3] == pytest.approx(math.sqrt(math.sin(limits[3]) / math.sin(limits[0])), rel=1e-9)


def test_zero_move_and_errors():
    assert minimum_time(0.5, 0.5, 32.8, LIMIT) == 0.0
    with pytest.raises(ValueError, match="crosses"):
        minimum_time(-10 * DEG, 10 * DEG, 32.8, LIMIT)
    with pytest.raises(ValueError, match="crosses"):
        minimum_time(170 * DEG, 190 * DEG, 32.8, LIMIT)
    with pytest.raises(ValueError, match="gravity-free"):
        minimum_time(0.0, 10 * DEG, 32.8, LIMIT)
    with pytest.raises(ValueError, match="gravity-free"):
        minimum_time(10 * DEG, math.pi, 32.8, LIMIT)
    with pytest.raises(ValueError, match="A = "):
        minimum_time(0.3, 0.5, -1.0, LIMIT)
    with pytest.raises(ValueError, match="tilt_limit"):
        minimum_time(0.3, 0.5, 32.8, 0.0)
    with pytest.raises(ValueError, match="finite"):
        minimum_time(float("nan"), 0.5, 32.8, LIMIT)


def test_move_time_from_trace():
    t = np.arange(0.0, 1.0, 0.01)
    sp = np.where(t >= 0.1, 0.02, 0.0)
    assert move_time(t, sp, 0.8) == pytest.approx(0.7)
    assert math.isnan(move_time(t, np.zeros_like(t), 0.8))


def test_perturbed_description_bounds():
    desc = load_description("prototype")
    for seed in range(5):
        p = perturbed_description(desc, seed, mass=0.1, com=0.01)
        for a, b in zip(desc.links, p.links):
            assert 0.9 <= b.mass / a.mass <= 1.1
            assert np.all(np.abs(b.com - a.com) <= 0.01 + 1e-12)
            np.testing.assert_allclose(b.inertia, a.inertia * (b.mass / a.mass))
    assert perturbed_description(desc, 3).links[1].mass == perturbed_description(desc, 3).links[1].mass


def test_fast_is_a_law():
    from gravsnake_control.laws import LAWS, move_class
    from gravsnake_control.laws.fast import FastLinkMove
    assert move_class("fast") is FastLinkMove and LAWS["fast"] is FastLinkMove


@pytest.mark.parametrize("friction, model_error", [(0.5, (0.0, 0.0)), (1.0, (0.1, -0.1)), (2.0, (-0.1, 0.1))])
def test_fast_experiment_1(friction, model_error):
    """Experiment 1 on the full dynamics: within one count, tilt within the limit, near the bound."""
    from gravsnake_sim.closed_loop import simulate_move
    from gravsnake_control.laws.law import Gains
    from gravsnake_sim.full import FullDynamics
    from gravsnake_sim.plant import Faults
    desc = load_description("prototype")
    q = desc.configuration("experiment_1")
    plant = FullDynamics(desc, q0=list(q), seed=1, faults=Faults(friction_scale=friction, encoder_noise=0.2))
    out = simulate_move(plant, "joint_2", 50 * DEG, Gains(12.0, 1.2, 0.2), law="fast", model_error=model_error)
    assert out.result.success, out.result.message
    assert abs(out.true_final_error) <= 0.1 * DEG
    assert np.max(np.abs(out.trace["tilt_setpoint"])) <= LIMIT
    assert out.max_true_tilt <= LIMIT + desc.encoder.resolution
    T = minimum_time_of(desc, q, "joint_2", 50 * DEG, LIMIT)
    assert move_time(out.trace["t"], out.trace["tilt_setpoint"], out.move.arrived_at) <= 2.0 * T
    # the controller's result: the same move time (first non-zero setpoint to the lock command), and
    # the bound on the model it admitted the move with
    r = out.result
    assert r.move_time == pytest.approx(move_time(out.trace["t"], out.trace["tilt_setpoint"], out.move.arrived_at),
                                        abs=1e-9)
    assert 0 < r.move_time < r.elapsed
    # computed at admission (off the controller's thread), reported unchanged
    assert r.minimum_time == out.move.spec.minimum_time
    assert r.minimum_time == pytest.approx(minimum_time_of_spec(out.move.spec), rel=1e-12)
    A, _, off = reduced_parameters(desc, list(q), "joint_2")
    assert r.minimum_time == pytest.approx(minimum_time(35 * DEG + off, 50 * DEG + off, A * (1 + model_error[0]),
                                                        LIMIT), rel=0.05)
    assert 1.0 < r.move_time / r.minimum_time < 2.0


def test_bound_closed_form_at_constant_gravity():
    """Where |sin th| is 1 to first order (a short move about th = 90 deg) gravity is constant and
    the bound is the double integrator's: 2 sqrt(d / U), U = A sin(tilt_limit)."""
    for d, A, limit in ((0.01, 32.8, LIMIT), (0.004, 65.7, 0.5 * LIMIT), (0.02, 10.0, 3 * LIMIT)):
        U = A * math.sin(limit)
        T = minimum_time(0.5 * math.pi - 0.5 * d, 0.5 * math.pi + 0.5 * d, A, limit)
        assert T == pytest.approx(2.0 * math.sqrt(d / U), rel=1e-4)
    # and it goes as 1 / sqrt(A) exactly, whatever the band
    assert minimum_time(0.3, 0.9, 4 * 32.8, LIMIT) == pytest.approx(0.5 * minimum_time(0.3, 0.9, 32.8, LIMIT), rel=1e-9)


def _fast_exp1(plant_desc, friction=1.0, **kw):
    """Experiment 1 with the fast law, the controller on the prototype's description, on a plant
    built from ``plant_desc``."""
    from gravsnake_sim.closed_loop import simulate_move
    from gravsnake_control.laws.law import Gains
    from gravsnake_sim.full import FullDynamics
    from gravsnake_sim.plant import Faults
    desc = load_description("prototype")
    q = desc.configuration("experiment_1")
    plant = FullDynamics(plant_desc, q0=list(q), seed=1, faults=Faults(friction_scale=friction, encoder_noise=0.2))
    return simulate_move(plant, "joint_2", 50 * DEG, Gains(12.0, 1.2, 0.2), law="fast", controller_desc=desc, **kw)


def test_fast_switch_is_feedback_on_the_braking_curve():
    """The same controller (the prototype's model) on plants whose gravity, and so A, is 20 % over and
    under the model: a timed pulse would switch at the same time; the law switches where the measured
    state meets the braking curve, sooner where gravity accelerates the link more, and lands both."""
    import dataclasses
    desc = load_description("prototype")
    runs = {f: _fast_exp1(dataclasses.replace(desc, gravity=desc.gravity * f)) for f in (1.2, 0.8)}
    for f, out in runs.items():
        assert out.result.success, (f, out.result.message)
        assert abs(out.true_final_error) <= 0.1 * DEG, f
        assert out.move.handover_reason in ("landed", "crept")
    strong, weak = runs[1.2].move, runs[0.8].move
    # the switch comes after about the same fraction of each plant's own time: T ~ 1 / sqrt(A)
    assert strong.switched_at < weak.switched_at
    assert strong.switched_at / weak.switched_at == pytest.approx(math.sqrt(0.8 / 1.2), abs=0.08)
    # the authority learned while accelerating is the plant's A over the model's
    assert strong.observer.authority > 1.05 and weak.observer.authority < 0.95


def test_the_admitted_spec_carries_the_description_s_friction():
    """The controller hands the law the free joint's Coulomb friction as an acceleration (its
    torque over Hii at the move's configuration)."""
    from gravsnake_control.robot.model import friction_acceleration, mass_matrix
    desc = load_description("prototype")
    q = desc.configuration("experiment_1")
    out = _fast_exp1(desc)
    i = desc.joint_index("joint_2")
    f = desc.links[i].coulomb / mass_matrix(desc, np.asarray(q, float))[i, i]
    assert f > 0 and out.move.spec.friction == pytest.approx(f, rel=1e-3)     # at the measured q
    assert friction_acceleration(desc, q, "joint_2") == pytest.approx(f, rel=1e-12)


@pytest.mark.parametrize("friction", [1.7, 0.0])
def test_the_observer_starts_with_half_the_description_s_friction(friction):
    """Accelerating cannot tell friction from gravity's authority, and friction helps the braking.
    Started with half the description's friction, the switch comes later on a plant with 1.7x
    the description's friction and the move is shorter than with no prior; on a frictionless
    plant the move still lands within 0.1 deg, at most 5 % slower. At 100 Hz (as with samples
    10 ms late: test_fast_leads_its_switch_by_the_samples_latency) the prior is dropped: the law
    acts on an older state there."""
    desc = load_description("prototype")
    runs = {p: _fast_exp1(desc, friction, friction_prior=p) for p in (0.5, 0.0)}
    for p, out in runs.items():
        assert out.result.success and abs(out.true_final_error) <= 0.1 * DEG, (p, out.result.message)
    prior, none = runs[0.5].move, runs[0.0].move
    if friction > 0:
        assert prior.switched_at > none.switched_at
        assert prior.arrived_at < 0.97 * none.arrived_at
    else:
        assert prior.arrived_at < 1.05 * none.arrived_at
    log = []
    slow = _fast_exp1(desc, friction, js_rate=100.0, log=log).move
    assert slow.settings.friction_prior == 0.5
    braking = [e for e in log if e[1] != "accelerate"]
    # accelerating, the observer's model at 100 Hz holds no friction: identical to a run without the prior
    ref = []
    _fast_exp1(desc, friction, js_rate=100.0, log=ref, friction_prior=0.0)
    assert log[:len(log) - len(braking)] == ref[:len(log) - len(braking)]


def test_fast_without_a_bound_runs_the_precise_law():
    """A move through th = 0 (the paper's certificate admits some) has no bang-bang: gravity has no
    authority there. The fast law then runs the precise law from its first sample, and the
    controller reports no minimum time."""
    from gravsnake_control.laws.precise import PreciseLinkMove
    from gravsnake_control.laws.fast import FastLinkMove
    from gravsnake_control.laws.law import Gains
    from gravsnake_control.laws import move as mv
    desc = load_description("prototype")
    q = desc.configuration("experiment_1")
    A, _, off = reduced_parameters(desc, list(q), "joint_2")
    spec = mv.admit("joint_2", -10 * DEG - off, 20 * DEG - off, A, off, Gains(12.0, 1.2, 0.2), LIMIT, False,
                    position_tolerance=0.1 * DEG, velocity_tolerance=0.5 * DEG, settle_time=0.3)
    assert math.isnan(minimum_time_of_spec(spec)) and math.isnan(spec.minimum_time)
    fast, precise = FastLinkMove(spec), PreciseLinkMove(spec)
    for k in range(50):
        t, x = 0.002 * k, spec.start + 1e-4 * k * k
        assert tuple(fast.update(t, x, 0.0)) == tuple(precise.update(t, x, 0.0))
    assert fast.stage == "done" and fast.handover_reason == "no bound" and fast.bound == math.inf



def test_the_sample_period_the_law_goes_by_ignores_a_stall_and_follows_a_slower_rate():
    """A 60 ms stall of a 500 Hz stream leaves the law on its 500 Hz rules; a stream that drops to
    100 Hz moves it onto the slow-rate ones (``slow_period``) within half a second."""
    from gravsnake_control.laws.fast import FastLinkMove
    from gravsnake_control.laws.law import Gains
    from gravsnake_control.laws import move as mv
    spec = mv.admit("joint_2", 35 * DEG, 50 * DEG, 32.8, 0.0, Gains(12.0, 1.2, 0.2), LIMIT, False,
                    position_tolerance=0.1 * DEG, velocity_tolerance=0.5 * DEG, settle_time=0.3)
    m = FastLinkMove(spec)
    slow = m.settings.slow_period
    t, seen = 0.0, []
    for dt in [0.002] * 20 + [0.06] + [0.002] * 20 + [0.06, 0.06] + [0.002] * 5:
        t += dt
        m._advance_reference(t)
        seen.append(m._period())
    assert max(seen) < 0.003 < slow, max(seen)
    for k in range(50):                                   # 0.5 s at 100 Hz
        t += 0.01
        m._advance_reference(t)
    assert m._period() > slow and abs(m._period() - 0.01) < 0.001, m._period()

class _JitteryLink:
    """A joint_states path that delivers each sample ``delay`` plus up to ``jitter`` s late, in
    order (a late one holds back those behind it): a loaded real-time stack's samples."""

    def __init__(self, delay: float, jitter: float, seed: int):
        from collections import deque
        self.delay, self.jitter, self.rng = delay, jitter, np.random.default_rng(seed)
        self.queue, self.due = deque(), -math.inf

    def answering(self, t):
        return True

    def deliver(self, t, positions, velocities):
        self.due = max(t + self.delay + self.rng.uniform(0.0, self.jitter), self.due)
        self.queue.append((self.due - 1e-9, t, positions, velocities))
        out = []
        while self.queue and self.queue[0][0] <= t:
            out.append(self.queue.popleft()[1:])
        return out


@pytest.mark.parametrize("seed", [0, 2])
def test_fast_leads_its_switch_by_the_samples_latency(seed, monkeypatch):
    """Samples 10-16 ms late (their stamps the plant's time): the law leads its switch and its
    braking by their latency, so the move stays near the bound (without the lead, at 500 Hz on
    the full dynamics: 2.19x and 1.96x with these seeds)."""
    from gravsnake_sim import closed_loop as cl
    from gravsnake_control.laws.law import Gains
    from gravsnake_sim.full import FullDynamics
    desc = load_description("prototype")
    q = desc.configuration("experiment_1")
    loop_of = cl.move_loop

    def jittery(*args, **kwargs):
        loop = loop_of(*args, **kwargs)
        loop.link = _JitteryLink(0.010, 0.006, seed)
        return loop
    monkeypatch.setattr(cl, "move_loop", jittery)
    out = cl.simulate_move(FullDynamics(desc, q0=list(q), seed=3), "joint_2", 50 * DEG, Gains(12.0, 1.2, 0.2),
                           law="fast")
    assert out.result.success, out.result.message
    assert abs(out.true_final_error) <= 0.1 * DEG
    assert out.result.move_time / out.result.minimum_time <= 1.2, out.result.move_time / out.result.minimum_time
    assert 0.010 <= out.move.observer.latency <= 0.016 + 0.002       # its recent peak, less its decay


def test_fast_settings_take_the_precise_law_s_too():
    """FastSettings holds the fast law's tuning and the precise law's it runs (done_time 0.15 s);
    a keyword of either changes the right one; a name of neither is refused."""
    import dataclasses
    from gravsnake_control.laws.fast import FastLinkMove, FastSettings
    from gravsnake_control.laws.precise import PreciseSettings
    from gravsnake_control.laws.law import Gains
    from gravsnake_control.laws import move as mv
    spec = mv.admit("joint_2", 35 * DEG, 50 * DEG, 32.8, 0.0, Gains(12.0, 1.2, 0.2), LIMIT, False,
                    position_tolerance=0.1 * DEG, velocity_tolerance=0.5 * DEG, settle_time=0.3)
    assert FastSettings().precise == PreciseSettings(done_time=0.15)
    m = FastLinkMove(spec, landing_time=0.2, resolution=0.001, done_time=0.3)
    assert m.settings == FastSettings(landing_time=0.2, precise=PreciseSettings(resolution=0.001, done_time=0.3))
    assert m.encoder.resolution == 0.001 and m._precise is m.settings.precise
    whole = FastSettings(brake_fraction=0.75)
    assert FastLinkMove(spec, settings=whole).settings is whole
    with pytest.raises(TypeError, match="landing_tme"):
        FastLinkMove(spec, landing_tme=0.2)
    with pytest.raises(TypeError):
        FastLinkMove(spec, settings=PreciseSettings())
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.settings.lock_speed = 0.0
    for cls in (FastLinkMove, FastSettings):
        assert len(dataclasses.fields(cls)) <= 40


def test_fast_cancel_mid_move():
    """A cancel during the bang-bang: the brake engages at once, the tilt returns to 0, the result
    says CANCELED, with no move time (no arrival) and the move's bound."""
    from gravsnake_control.core.controller import ControllerConfig
    from gravsnake_control.laws.law import Gains
    from gravsnake_sim.closed_loop import ClosedLoop, goal_of
    from gravsnake_sim.full import FullDynamics
    from gravsnake_sim.plant import Faults
    desc = load_description("prototype")
    q = desc.configuration("experiment_1")
    plant = FullDynamics(desc, q0=list(q), seed=1, faults=Faults(encoder_noise=0.2))
    loop = ClosedLoop(plant, ControllerConfig(law="fast"))
    assert loop.set_brakes({"joint_2": False}, 2.0).ok
    t_cancel = plant.t + 0.5
    braked = []

    def cancel():
        if plant.t >= t_cancel and not braked:
            braked.append(plant.t)
            return True
        return False

    r = loop.move(goal_of("joint_2", 50 * DEG, Gains(12.0, 1.2, 0.2)), cancel=cancel)
    assert r.code == OutcomeCode.CANCELED
    assert loop.controller.brake_cmd["joint_2"] and loop.controller.tilt[0] == 0.0
    assert math.isnan(r.move_time) and r.minimum_time == pytest.approx(1.40, abs=0.03)
    assert 36 * DEG < r.final_angle < 49 * DEG           # stopped on the way
    loop.run_for(0.5)
    assert plant.brake_state()["joint_2"] and abs(plant.positions[0]) < 1e-6


# ---------------------------------------------------------------------- joint_states rates (issue 24)
# The fast law on the bench's perturbed plant (bench/bench_campaign.py: masses +-10 %, COM +-1 cm,
# the controller on the nominal description) at the slower joint_states rates a real encoder bus
# gives; the ratio's bound is of the plant's own reduced parameters, as in the campaign.
RATE_RATIO = {250.0: 1.5, 100.0: 2.0}      # the campaign's largest ratio at each rate
_BENCH = str(Path(__file__).resolve().parent.parent / "bench")


def _bench():
    if _BENCH not in sys.path:
        sys.path.insert(0, _BENCH)
    import bench_campaign
    return bench_campaign


@pytest.mark.parametrize("rate", [250.0, 100.0])
@pytest.mark.parametrize("seed, index", [(2024, 1), (2024, 2), (7, 26), (7, 27)])
def test_fast_at_slow_joint_states(rate, seed, index):
    """Campaign moves at 250 and 100 Hz: within 0.1 deg (true angle after the lock), the tilt
    setpoint within the limit, the move time within the campaign's ratio of the bound."""
    bc = _bench()
    desc = load_description("prototype")
    m = bc.draw_moves(desc, index + 1, seed)[index]
    r = bc.fast_row(desc, m, rate=rate)
    assert abs(r["fast_err"]) <= 0.1, r
    assert r["fast_setpoint"] <= LIMIT / DEG + 1e-9
    assert 1.0 < r["fast_ratio"] <= RATE_RATIO[rate], r


def test_fast_brakes_a_link_falling_back():
    """At 100 Hz a landing can stop the link under a braking tilt; a link with little friction then
    falls back. The law brakes that motion at once (it drifted 2 deg over a second and the move took
    6x the bound before); the move still ends within 0.1 deg."""
    bc = _bench()
    desc = load_description("prototype")
    m = bc.draw_moves(desc, 14, 2024)[13]
    log: list = []
    bc.FAST_KWARGS["log"] = log
    try:
        r = bc.fast_row(desc, m, rate=100.0)
    finally:
        bc.FAST_KWARGS.pop("log")
    assert abs(r["fast_err"]) <= 0.1, r
    # from the first stop on, the link never gets farther than 1 deg from the aim
    first = next(k for k, e in enumerate(log) if e[1] == "settle")
    assert max(abs(e[5]) for e in log[first:]) < 1.0 * DEG
    assert r["fast_ratio"] < 4.0, r


def _with_and_without(monkeypatch, seed: int, rate: float, index: int, rule: str):
    """A move of the bench campaign (its task, the perturbed plant) with the law as it is and with
    the module constant ``rule`` at infinity (the rule off): both rows, each checked done within
    0.1 deg."""
    import dataclasses
    from gravsnake_control.laws import fast
    from gravsnake_sim.campaign.spec import expand, load_spec
    from gravsnake_sim.campaign.task import run_task
    spec = dataclasses.replace(load_spec("bench").only(laws=("fast",), rates=(rate,)), seeds=(seed,))
    task = next(t for t in expand(spec) if t["index"] == index)
    with_rule = run_task(task)
    monkeypatch.setattr(fast, rule, math.inf)
    without = run_task(task)
    for row in (with_rule, without):
        assert row["status"] == "done" and row["success"], row
        assert abs(row["final_error"]) <= 0.1 * DEG
    return with_rule, without


def test_a_link_thrown_back_from_past_the_aim_is_landed_at_it(monkeypatch):
    """Move 19 of the bench campaign's seed 1 (link 3, friction 0.05x the description's, so the
    friction prior switches late): the landing stops it 0.3 deg (3.4 counts) past the aim under
    the full braking tilt, which throws it back. That motion is landed at the aim, the other
    way: the move takes under 1.6x its bound. Braking the fall instead (as within
    REVERSE_LANDING counts) throws it back and forth before it creeps in: over 1.7x (over 3x
    without EARLY_CREEP)."""
    landed, braked = _with_and_without(monkeypatch, 1, 500.0, 19, "REVERSE_LANDING")
    assert landed["ratio"] < 1.6 and braked["ratio"] > 1.7, (landed["ratio"], braked["ratio"])


def test_a_link_at_rest_short_of_the_aim_creeps_at_once(monkeypatch):
    """Move 26 of the bench campaign's seed 2024 at 250 Hz (link 2, 7.5 deg): the landing stops it a
    count short of the target's, under a braking tilt. It creeps once its count has stood
    EARLY_CREEP (10 ms): under 1.5x its bound, the campaign's 250 Hz target. Settling first
    (settle_time, 50 ms, with the tilt back at 0) lets the tilt throw it back and the creep starts
    farther off: over 1.5x."""
    early, settled = _with_and_without(monkeypatch, 2024, 250.0, 26, "EARLY_CREEP")
    assert early["ratio"] < 1.5 < settled["ratio"], (early["ratio"], settled["ratio"])
