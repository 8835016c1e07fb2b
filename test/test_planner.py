"""The reach planner in the small wing box: refusals with their reasons, plans whose every move is
checked here again without the planner's swept regions (footprints sampled along each move), the
sequencer's admissions and times, and the plan-view PNG."""

import math

import numpy as np
import pytest

from gravsnake_control.laws import bound
from gravsnake_control.core import reach as R
from gravsnake_control.core import sequencer as S
from gravsnake_control.geometry import wing_box as W
from gravsnake_control.robot.description import load_description
from gravsnake_control.robot.model import reduced_parameters
from gravsnake_control.app.plan_view import plan_figure

DEG = math.pi / 180
DEMO_POINTS = [(0.60, 0.40), (0.50, 0.85)]    # the demo's work points, reached from the fold
FOLD_POINT = (0.55, 0.10)                    # from the working configuration: not by a turn alone


@pytest.fixture(scope="module")
def planner(proto, small):
    # the fast law, as the CLI and the nodes plan; the paper's law: test below
    return R.ReachPlanner(proto, small)


@pytest.fixture(scope="module")
def working(proto):
    return R.ArmState(0.0, tuple(proto.configuration("working")))


def _rect_gaps(verts: np.ndarray, lo, hi) -> np.ndarray:
    """Distances from convex polygons (N, 4, 2) to the axis-aligned rectangle [lo, hi] (0 where
    they overlap), by separating axes and vertex-to-edge distances: numpy, not the planner's code."""
    rect = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    edges = np.roll(verts, -1, axis=1) - verts                                  # (N, 4, 2)
    normals = np.stack([-edges[:, :2, 1], edges[:, :2, 0]], axis=-1)            # (N, 2, 2)
    axes = np.concatenate([np.broadcast_to(np.eye(2), (len(verts), 2, 2)), normals], axis=1)
    pv = np.einsum("nvk,nak->nav", verts, axes)                                 # (N, 4 axes, 4)
    pr = np.einsum("rk,nak->nar", rect, axes)
    apart = (pv.max(-1) < pr.min(-1)) | (pr.max(-1) < pv.min(-1))
    dv = np.hypot(np.maximum(np.maximum(lo[0] - verts[..., 0], verts[..., 0] - hi[0]), 0.0),
                  np.maximum(np.maximum(lo[1] - verts[..., 1], verts[..., 1] - hi[1]), 0.0)).min(-1)
    rel = rect[None, None, :, :] - verts[:, :, None, :]                         # (N, edge, corner, 2)
    t = np.clip(np.einsum("neck,nek->nec", rel, edges)
                / np.einsum("nek,nek->ne", edges, edges)[:, :, None], 0.0, 1.0)
    de = np.hypot(*(rel - t[..., None] * edges[:, :, None, :]).transpose(3, 0, 1, 2)).min(axis=(1, 2))
    return np.where(apart.any(-1), np.minimum(dv, de), 0.0)


def sampled_clearance(desc, box, state, joint, target, widen=0.0, step=0.25 * DEG, links=None):
    """The smallest distance from any link (or those named in ``links``) to any wall/obstacle at
    its height, the arm's footprints sampled every ``step`` along the move (widened by ``widen``
    at both ends)."""
    start = state.value(desc, joint)
    s = 1.0 if target >= start else -1.0
    a, b = start - s * widen, target + s * widen
    n = max(int(abs(b - a) / step), 1)
    obstacles = W.plan_obstacles(desc, box, S.SequencerParams().tilt_limit, W.DEFAULT_MARGIN)
    polys = []
    for v in np.linspace(a, b, n + 1):
        st = state.with_joint(desc, joint, float(v))
        polys.append([p.vertices for p in W.footprints(desc, box, st.azimuth, st.q)])
    polys = np.array(polys)                                                     # (N, link, 4, 2)
    return min(float(_rect_gaps(polys[:, k], ob.lo, ob.hi).min())
               for k, obs in enumerate(obstacles) for ob in obs
               if links is None or desc.links[k].name in links)


def assert_plan_is_clear_and_admitted(desc, box, plan, planner):
    """Every step checked from scratch: sampled clearance, the sequencer's own plan_link, the
    nested order, and the steps leading from the start to the final configuration."""
    params = planner.params
    tol = params.position_tolerance
    allowance = W.tilt_allowance(desc, params.tilt_limit)
    folded = desc.configuration("folded")
    state = plan.start
    for step in plan.steps:
        assert step.start == pytest.approx(state.value(desc, step.joint))
        if step.kind == "azimuth":
            need, widen = W.DEFAULT_MARGIN, 0.0
            assert planner.az_lo <= step.target <= planner.az_hi
            assert step.time == pytest.approx(abs(step.target - step.start) / R.AZIMUTH_SPEED)
        else:
            need, widen = W.DEFAULT_MARGIN + allowance, tol
            again = S.plan_link(desc, list(state.q), step.joint, step.target, params,
                                reference=step.plan.reference, tolerance=tol)     # admitted, same time
            overhead = S.after_move(params)
            if params.law == "fast":          # the fast law's time is the bound's
                least = bound.minimum_time_of(desc, state.q, step.joint, step.target, params.tilt_limit)
                assert step.time == pytest.approx(least + overhead)
            else:
                assert step.time == pytest.approx(again.expected_time + overhead)
            k = desc.joint_index(step.joint) - 1
            for i in range(k):                      # the links before it are out of the fold
                assert abs(state.q[i] - folded[i]) > desc.configuration_tolerances["folded"]
            A, _, off = reduced_parameters(desc, state.q, step.joint)
            bound.check_band(step.start + off, step.target + off)        # no sin th = 0 on the way
        sampled = sampled_clearance(desc, box, state, step.joint, step.target, widen)
        assert sampled >= need
        moved = sampled_clearance(desc, box, state, step.joint, step.target, links=step.sweep.moving)
        assert step.clearance.link in step.sweep.moving     # the clearance reported: the moving links'
        assert step.clearance.distance <= moved + 1e-12                 # the exact one is the smallest
        state = state.with_joint(desc, step.joint, step.target)
    assert state == plan.final
    assert plan.total_time == pytest.approx(sum(s.time for s in plan.steps))
    x, y, _ = W.tool_pose(desc, box, plan.final.azimuth, plan.final.q)
    assert math.hypot(x - plan.target[0], y - plan.target[1]) == pytest.approx(plan.error, abs=1e-12)
    assert plan.error <= R.TOOL_TOLERANCE


@pytest.mark.parametrize("point", DEMO_POINTS)
def test_demo_points_are_reached_from_the_fold(proto, small, planner, point):
    plan = planner.plan(*point)
    assert plan.start == R.ArmState(0.0, tuple(proto.configuration("folded")))
    assert plan.error < 1e-9 and plan.fastest
    assert [s.joint for s in plan.steps if s.kind == "passive"] == ["joint_2", "joint_3"]   # proximal first
    assert sum(s.kind == "azimuth" for s in plan.steps) == 1
    assert_plan_is_clear_and_admitted(proto, small, plan, planner)
    # the sequencer's check of the same moves agrees
    W.check_moves(proto, small, plan.start.q, plan.moves, plan.start.azimuth,
                  angle_margin=planner.params.position_tolerance)


def test_a_point_past_the_fuel_pipe_from_working(proto, small, planner, working):
    plan = planner.plan(*FOLD_POINT, start=working)
    assert_plan_is_clear_and_admitted(proto, small, plan, planner)
    # the same azimuth turn without the passive moves first hits something: check_moves says what
    with pytest.raises(W.Collision) as e:
        W.check_moves(proto, small, working.q, [(W.AZIMUTH, plan.final.azimuth)], working.azimuth)
    assert e.value.link and e.value.obstacle


def test_points_outside_the_box_are_refused(planner):
    for (x, y), words in [((1.2, 0.5), "beyond the far wall (x = 1.000 m)"),
                          ((0.5, -0.1), "beyond the right wall (y = 0)"),
                          ((-0.02, 0.55), "behind the porthole wall")]:
        with pytest.raises(R.ReachRefused) as e:
            planner.plan(x, y)
        assert e.value.code == R.ReachCode.OUTSIDE_BOX and words in e.value.reason


def test_points_beyond_the_reach_are_refused(planner):
    with pytest.raises(R.ReachRefused) as e:
        planner.plan(0.95, 0.55)
    assert e.value.code == R.ReachCode.BEYOND_REACH
    assert "1.000 m from the arm's base" in e.value.reason and "reaches 0.830 m" in e.value.reason
    narrow = R.ReachPlanner(planner.desc, planner.box, azimuth_limits=(-5 * DEG, 5 * DEG))
    with pytest.raises(R.ReachRefused) as e:
        narrow.plan(0.2, 1.05)
    assert e.value.code == R.ReachCode.BEYOND_REACH and "azimuth [-5, 5] deg" in e.value.reason


def test_points_in_an_obstacle_or_blocked_are_refused(planner):
    with pytest.raises(R.ReachRefused) as e:
        planner.plan(0.67, 0.10)
    assert e.value.code == R.ReachCode.IN_OBSTACLE and e.value.obstacle == "fuel pipe"
    with pytest.raises(R.ReachRefused) as e:          # every pose there puts link 3 in the fuel pipe
        planner.plan(0.70, 0.20)
    assert e.value.code == R.ReachCode.BLOCKED and e.value.obstacle == "fuel pipe"


def test_bad_starts_and_requests_are_refused(planner):
    with pytest.raises(R.ReachRefused) as e:
        planner.plan(0.3, 0.5, start=R.ArmState(-1.2, (0.0, 0.0)))
    assert e.value.code == R.ReachCode.START_BLOCKED and e.value.link == "link_1"
    assert e.value.obstacle == "porthole wall right of the porthole"
    for x, start, words in [(math.nan, None, "finite"), (0.5, R.ArmState(0.0, (0.1,)), "2 passive angles"),
                            (0.5, R.ArmState(2.0, (0.1, 0.2)), "start azimuth"),
                            (0.5, R.ArmState(0.0, (3.2, 0.0)), "joint_2 = 183.35 deg is outside")]:
        with pytest.raises(R.ReachRefused) as e:
            planner.plan(x, 0.5, start=start)
        assert e.value.code == R.ReachCode.INVALID and words in e.value.reason
    with pytest.raises(R.ReachRefused, match="DOES_NOT_FIT"):
        R.plan_reach(load_description("long_arm"), planner.box, 0.5, 0.5)


def test_a_requested_tool_heading_is_met(proto, small, planner):
    plan = planner.plan(0.60, 0.40, heading=-40 * DEG)
    assert plan.tool[2] == pytest.approx(-40 * DEG, abs=1e-9)
    assert plan.heading == pytest.approx(-40 * DEG)
    assert_plan_is_clear_and_admitted(proto, small, plan, planner)


def test_azimuth_speed_and_the_fast_law_set_the_times(proto, small):
    quick = R.ReachPlanner(proto, small, azimuth_speed=1.0, params=S.SequencerParams(law="fast"))
    plan = quick.plan(*DEMO_POINTS[0])
    p = quick.params
    state = plan.start
    for s in plan.steps:
        if s.kind == "azimuth":
            assert s.time == pytest.approx(abs(s.target - s.start) / 1.0)
        else:
            least = bound.minimum_time_of(proto, state.q, s.joint, s.target, p.tilt_limit)
            assert s.time == pytest.approx(least + S.after_move(p))
        state = state.with_joint(proto, s.joint, s.target)


def test_the_plan_view_png_is_written(proto, small, planner, working, tmp_path):
    plan = planner.plan(*FOLD_POINT, start=working)
    out = tmp_path / "views" / "reach.png"
    fig = plan_figure(proto, small, plan, out)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    texts = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert len(texts) == len(plan.steps) + 2 and texts[0].startswith(f"1: {plan.steps[0].joint}")
    # each sweep is drawn: one patch per piece at least
    pieces = sum(len(r.pieces) for s in plan.steps for r in s.sweep.links if r.label in s.sweep.moving)
    assert len(fig.axes[0].patches) >= pieces


# ------------------------------------------------ moves repeated: the lattice search (issue 25)
SPLIT_POINT = (0.191, 0.198)     # from the fold: joint_2 or joint_3 moved once each crosses sin th = 0


def test_minimum_times_is_minimum_time_for_many_targets():
    th = np.array([0.3, 1.0, 2.5, 3.1, 0.5, 0.5 + 1e-7])
    many = bound.minimum_times(0.5, th, 32.8, 1.5 * DEG)
    assert many == pytest.approx([bound.minimum_time(0.5, t, 32.8, 1.5 * DEG) for t in th], rel=1e-12, abs=1e-12)


def test_a_point_that_needs_a_joint_moved_twice(proto, small):
    """The issue's point: every plan moving each joint once needs a gravity-free crossing; the
    search splits joint_2's travel around a move of joint_3."""
    planner = R.ReachPlanner(proto, small)                 # the fast law, as the CLI plans
    plan = planner.plan(*SPLIT_POINT)
    joints = [s.joint for s in plan.steps if s.kind == "passive"]
    assert len(joints) > len(set(joints)), plan.summary()          # a joint moves more than once
    assert plan.error < 1e-9 and plan.fastest and plan.weight == 2.0
    assert len(plan.steps) <= 5, plan.summary()     # on the 5 deg lattice: the 4-move shape
    assert_plan_is_clear_and_admitted(proto, small, plan, planner)
    W.check_moves(proto, small, plan.start.q, plan.moves, plan.start.azimuth,
                  angle_margin=planner.params.position_tolerance)
    # each step's own clearance in the summary (its moving links', sampled here), not the first one's
    column = [float(line.split("clearance")[1].split("mm")[0]) for line in plan.summary().splitlines()[1:]]
    state = plan.start
    for step, shown in zip(plan.steps, column, strict=True):
        widen = 0.0 if step.kind == "azimuth" else planner.params.position_tolerance    # as the sweep
        moved = sampled_clearance(proto, small, state, step.joint, step.target, widen, links=step.sweep.moving)
        assert abs(shown - moved * 1000) <= 2.0, (step.joint, shown, moved)
        state = state.with_joint(proto, step.joint, step.target)


def test_a_refusal_on_a_coarse_lattice_says_what_was_searched(proto, small):
    """On a lattice of 90 deg the issue's point has no admissible sequence: the search is
    exhausted, and the refusal says so, with the lattice's resolution; the same point on the
    default lattice: above."""
    coarse = R.ReachPlanner(proto, small, lattice_step=90 * DEG)
    with pytest.raises(R.ReachRefused) as e:
        coarse.plan(*SPLIT_POINT)
    assert e.value.code == R.ReachCode.NOT_ADMISSIBLE
    assert "every 90 deg" in e.value.reason and "configurations searched" in e.value.reason
    assert "not exhausted" not in e.value.reason


def test_a_search_stopped_at_its_share_hands_over_to_a_larger_weight(proto, small, monkeypatch):
    """The weight-2 search stopped early: the weight-8 one plans (and says so); both stopped: the
    refusal says how far each went and that the lattice was not exhausted."""
    monkeypatch.setattr(R, "PASSES", ((2.0, 200), (8.0, 5_000)))
    plan = R.ReachPlanner(proto, small).plan(*SPLIT_POINT)
    assert plan.weight == 8.0 and plan.searched > 200 and plan.fastest, plan.summary()
    assert_plan_is_clear_and_admitted(proto, small, plan, R.ReachPlanner(proto, small))
    monkeypatch.setattr(R, "PASSES", ((2.0, 2), (8.0, 2)))
    with pytest.raises(R.ReachRefused) as e:
        R.ReachPlanner(proto, small).plan(*SPLIT_POINT)
    assert e.value.code == R.ReachCode.NOT_ADMISSIBLE
    assert "stopped after 4 configurations (2 at weight 2, 2 at weight 8; not exhausted)" in e.value.reason


def test_the_paper_law_times_its_moves_with_the_sequencer(proto, small):
    slow = R.ReachPlanner(proto, small, params=S.SequencerParams(law="paper"))
    plan = slow.plan(*DEMO_POINTS[1])
    assert_plan_is_clear_and_admitted(proto, small, plan, slow)


def test_a_tool_heading_for_the_long_arm_in_the_large_box():
    desc, box = load_description("long_arm"), W.load_wing_box("large_wing")
    planner = R.ReachPlanner(desc, box)
    plan = planner.plan(1.6, 0.8, heading=-30 * DEG)
    assert plan.tool[2] == pytest.approx(-30 * DEG, abs=1e-9) and plan.error < 1e-9
    W.check_moves(desc, box, plan.start.q, plan.moves, plan.start.azimuth,
                  angle_margin=planner.params.position_tolerance, tilt_limit=planner.params.tilt_limit)
