"""The precise law (gravsnake_control.laws.precise): within 0.1 deg of the target, tilt within 1.5 deg.

Full dynamics (MuJoCo), encoder quantisation and noise on, the model's A and alpha off by up to
10 % (the plant keeps the true ones), friction 0 to 2x the calibrated value. The success criterion
is the plant's TRUE angle after the brake lock. The campaign (50+ moves, both laws side by side,
timing) is bench/bench_campaign.py, not a test.
"""

import math
import sys
from pathlib import Path

import pytest

from gravsnake_control.laws import move as mv
from gravsnake_control.errors import OutcomeCode
from gravsnake_control.laws import LAWS, move_class
from gravsnake_control.laws.precise import PreciseLinkMove, PreciseSettings, build_ladder
from gravsnake_sim.closed_loop import simulate_move
from gravsnake_control.robot.description import load_description
from gravsnake_control.laws.law import Gains
from gravsnake_control.laws.lyapunov import lyapunov_V

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

DEG = math.pi / 180.0
DESC = load_description("prototype")
GOAL = 0.1 * DEG
LIMIT = 1.5 * DEG


def _full(config_or_q, friction, noise, seed):
    from gravsnake_sim.full import FullDynamics
    from gravsnake_sim.plant import Faults
    q0 = DESC.configuration(config_or_q) if isinstance(config_or_q, str) else list(config_or_q)
    return FullDynamics(DESC, q0=q0, seed=seed, faults=Faults(friction_scale=friction, encoder_noise=noise))


def _check(out):
    assert out.result.code == OutcomeCode.SUCCESSFUL, out.result.message
    assert abs(out.true_final_error) <= GOAL, f"true final error {out.true_final_error / DEG:+.3f} deg"
    assert abs(out.result.final_error) <= GOAL + 0.09 * DEG       # measured: within a count more
    assert out.max_true_tilt <= LIMIT and out.result.max_tilt <= LIMIT


@pytest.mark.parametrize("friction, model_error", [(0.0, (0.1, -0.1)), (1.0, (-0.1, 0.1)), (2.0, (0.1, 0.1))])
def test_experiment_1(friction, model_error):
    """Paper's experiment 1 (law (11), k 12, k1 1.2, k2 0.2 s, joint_2 35 -> 50 deg)."""
    out = simulate_move(_full("experiment_1", friction, 0.2, 1), "joint_2", 50 * DEG, Gains(12.0, 1.2, 0.2),
                        law="precise", model_error=model_error)
    _check(out)


@pytest.mark.parametrize("friction, model_error", [(0.0, (-0.1, 0.1)), (1.0, (0.1, -0.1))])
def test_experiment_2(friction, model_error):
    """Paper's experiment 2 (law (22), k 5, k1 1, k2 0.2 s, tf1 12 s, joint_2 10 -> 70 deg).

    On this description it starts at th0 = 1.9 deg, so the move begins with ESCAPE. At 2x friction
    it cannot start at all: the largest gravity torque at the start within the tilt limit
    (M g r sin 1.9 deg sin 1.5 deg = 0.0054 N m) is below the static friction (0.006 N m), for any
    law (docs/precision.md, limitations).
    """
    out = simulate_move(_full("experiment_2", friction, 0.2, 2), "joint_2", 70 * DEG, Gains(5.0, 1.0, 0.2, 12.0),
                        law="precise", model_error=model_error)
    _check(out)


# seeded campaign moves (bench/bench_campaign.py, seed 2024): both joints, friction 1.2 .. 1.95
@pytest.mark.parametrize("index", [0, 5, 8, 31])
def test_seeded_campaign_moves(index):
    import bench_campaign as bc
    m = bc.draw_moves(DESC, index + 1, 2024)[index]
    gains, _ = bc.goal_gains(DESC, m)
    out = bc.run_one(DESC, m, "precise", gains)
    _check(out)


def test_law_selection():
    assert move_class("paper") is mv.LinkMove and move_class("precise") is PreciseLinkMove
    assert set(LAWS) == {"paper", "precise", "fast"}
    with pytest.raises(ValueError):
        move_class("fastest")


def test_ladder_rungs_are_certified_and_tilt_safe():
    """Every rung's switching set holds the target, its level is positive and below l0."""
    thf = 50 * DEG - 3.2 * DEG
    lad = build_ladder(thf, Gains(12.0, 1.2, 0.2), 32.8, 0.93 * LIMIT)
    assert len(lad) >= 3 and lad[0].gains == Gains(12.0, 1.2, 0.2)
    for rung in lad[1:]:
        g = rung.gains
        assert g.k >= 1.0 and 0 < rung.allowed <= rung.region.l0
        assert rung.region.contains(thf, 0.0)
        # the stiffness k1/k never softens going up the ladder
    ratios = [r.gains.k1 / r.gains.k for r in lad]
    assert ratios == sorted(ratios)
    # inside the switching set the rung's tilt is within the limit (grid check)
    g, B = lad[-1].gains, 32.8 / lad[-1].gains.k
    import numpy as np
    th = np.linspace(thf - 0.2, thf + 0.2, 81)[:, None]
    dth = np.linspace(-0.3, 0.3, 61)[None, :]
    inside = lyapunov_V(th, dth, thf, g.k1, g.k2, B) < lad[-1].allowed
    tilt = np.abs(np.sin(g.k1 * (thf - th) - g.k2 * dth) * np.sin(th)) / g.k
    assert np.all(tilt[inside] <= math.sin(0.93 * LIMIT) + 1e-9)


def test_paper_law_unchanged_by_the_option():
    """law='paper' runs LinkMove itself (the paper's law stays available unchanged)."""
    out = simulate_move(_full("experiment_1", 1.0, 0.0, 0), "joint_2", 50 * DEG, Gains(12.0, 1.2, 0.2),
                        law="paper", position_tolerance=0.05 * DEG)
    assert type(out.move) is mv.LinkMove
    assert abs(out.result.final_error) == pytest.approx(0.5 * DEG, abs=0.15 * DEG)   # docs/calibration.md


def test_motion_right_after_a_ramp_starts_is_no_breakaway():
    """A count change sooner than a ramp could cause it was motion already there: nothing learned."""
    spec = mv.admit("joint_2", 35 * DEG, 50 * DEG, 32.8, 0.0, Gains(12.0, 1.2, 0.2), LIMIT, False,
                    position_tolerance=GOAL, velocity_tolerance=0.5 * DEG, settle_time=0.3)
    m = PreciseLinkMove(spec, t0=0.0)
    g, th, ap = m.gains, 50 * DEG, m.approach
    rate = m.settings.ramp_rate * g.k / math.sin(th)
    ap.ramping, ap.ramp_dir, ap.ramp_since, ap.I_before, ap.I = True, 1.0, 1.0, 0.002, 0.004
    assert m._breakaway(1.01, 0.3 * DEG, rate, th, g) is None
    assert ap.I == 0.002 and m.breakaways == 0 and not ap.ramping and not m.pulses
    ap.ramping, ap.ramp_since, ap.I = True, 1.0, 0.004
    f = m._breakaway(2.0, 0.3 * DEG, rate, th, g)      # a second into the ramp: a breakaway
    assert m.breakaways == 1 and f == pytest.approx(abs(g.k1 * 0.3 * DEG + ap.I))


def _exp1_spec():
    return mv.admit("joint_2", 35 * DEG, 50 * DEG, 32.8, 0.0, Gains(12.0, 1.2, 0.2), LIMIT, False,
                    position_tolerance=GOAL, velocity_tolerance=0.5 * DEG, settle_time=0.3)


def test_settings_are_frozen_and_apart_from_the_running_state():
    """The tuning is one frozen PreciseSettings (keyword overrides or whole); the move's fields are
    its running state, in small groups."""
    import dataclasses
    spec = _exp1_spec()
    m = PreciseLinkMove(spec, ramp_rate=0.5 * DEG, resolution=0.001)
    assert m.settings == PreciseSettings(ramp_rate=0.5 * DEG, resolution=0.001)
    assert m.encoder.resolution == 0.001          # the learned count starts at the setting
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.settings.ramp_rate = 0.0
    whole = PreciseSettings(done_time=0.5)
    assert PreciseLinkMove(spec, settings=whole).settings is whole
    changed = PreciseLinkMove(spec, settings=whole, stuck_cap=0.2).settings
    assert changed == PreciseSettings(done_time=0.5, stuck_cap=0.2) and whole.stuck_cap == 0.3
    with pytest.raises(TypeError, match="ramp_rat"):
        PreciseLinkMove(spec, ramp_rat=0.1)
    names = {f.name for f in dataclasses.fields(PreciseLinkMove)}
    assert not names & {f.name for f in dataclasses.fields(PreciseSettings)}
    assert len(names) <= 40


def test_a_move_pickles_with_its_settings():
    """The admission worker sends the built move back to the controller's process."""
    import pickle
    m = PreciseLinkMove(_exp1_spec(), t0=0.0, ramp_rate=0.4 * DEG)
    m.update(0.0, 35 * DEG, 0.0)
    back = pickle.loads(pickle.dumps(m))
    assert back.settings == m.settings and back.spec == m.spec and back.level == m.level
    assert back.update(0.002, 35 * DEG, 0.0) == m.update(0.002, 35 * DEG, 0.0)


# seeded campaign moves whose final approach took several slow pulses (docs/precision.md): the
# paper's law ends within 0.1 deg (45) or 0.22 deg short (33), or is a sigmoid (23)
@pytest.mark.parametrize("index", [23, 33, 45])
def test_final_approach_no_later_than_the_paper(index):
    import bench_campaign as bc
    m = bc.draw_moves(DESC, index + 1, 2024)[index]
    gains, _ = bc.goal_gains(DESC, m)
    paper = bc.run_one(DESC, m, "paper", gains)
    out = bc.run_one(DESC, m, "precise", gains)
    _check(out)
    assert out.result.elapsed <= bc.paper_time(paper), (out.result.elapsed, bc.paper_time(paper))
