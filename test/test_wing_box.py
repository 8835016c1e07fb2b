"""The wing boxes, the plan-view kinematics against the URDF, the swept regions against hand
computations, and the clearance checks that name the wall."""

import copy
import math

import numpy as np
import pytest
import yaml
from test_urdf import urdf_dh_frames
from urdf_parser_py.urdf import URDF

from gravsnake_control.geometry import plane as P
from gravsnake_control.core import sequencer as S
from gravsnake_control.geometry import wing_box as W
from gravsnake_control.robot.description import load_description
from gravsnake_control.robot.urdf import urdf_from_description

DEG = math.pi / 180


# ----------------------------------------------------------------------------- the boxes
def test_boxes_match_the_paper_numbers():
    small, large = W.load_wing_box("small_wing"), W.load_wing_box("large_wing")
    for box in (small, large):
        assert (box.porthole_width, box.porthole_height) == (0.45, 0.23)
        assert 1.0 <= box.length <= 3.0 and 0.2 <= box.height <= 0.9
        assert box.base[0] < -box.wall_thickness           # the actuators sit outside the box
        assert (box.base[1], box.base[2]) == (box.porthole_y, box.porthole_z)
    assert small.height == pytest.approx(0.25) and large.height == pytest.approx(0.9)
    assert large.length == pytest.approx(3.0)
    assert W.load_wing_box(W.wing_box_path("small_wing")) == small


def _small_data():
    return yaml.safe_load(W.wing_box_path("small_wing").read_text())


@pytest.mark.parametrize("edit, words", [
    (lambda d: d["box"].pop("height"), ["box", "'height'"]),
    (lambda d: d.__setitem__("portole", {}), ["unknown key 'portole'"]),
    (lambda d: d["porthole"].__setitem__("diameter", 1), ["porthole", "unknown key 'diameter'"]),
    (lambda d: d["porthole"].__setitem__("width", -0.45), ["porthole.width", "must be > 0"]),
    (lambda d: d["porthole"].__setitem__("center", [0.1, 0.125]), ["porthole.center", "does not lie"]),
    (lambda d: d["base"].pop("from_porthole"), ["base", "from_porthole"]),
    (lambda d: d["base"].__setitem__("from_porthole", [0, 0, 0.5]), ["base.from_porthole", "skins"]),
    (lambda d: d["obstacles"][5].__setitem__("max", [0.6, 0.25, 0.15]), ["obstacles[5]", "fuel pipe", "min x"]),
    (lambda d: d["obstacles"][0].__setitem__("min", [0, "a", 0]), ["obstacles[0].min", "not a list"]),
    (lambda d: d["obstacles"][1].__setitem__("name", "right lower spar cap"), ["obstacles[1].name", "repeats"]),
])
def test_loader_errors_name_the_bad_key(edit, words):
    data = copy.deepcopy(_small_data())
    edit(data)
    with pytest.raises(W.WingBoxError) as e:
        W.parse_wing_box(data, "small_wing.yaml")
    for w in words:
        assert w in str(e.value)


def test_loader_reports_a_missing_file(tmp_path):
    with pytest.raises(W.WingBoxError, match="cannot read wing box"):
        W.load_wing_box("no_such_wing")
    bad = tmp_path / "bad.yaml"
    bad.write_text("box: [1, 2\n")
    with pytest.raises(W.WingBoxError, match="not valid YAML"):
        W.load_wing_box(bad)


# --------------------------------------------------------------------------- kinematics
CONFIGS = [("folded", None), ("working", None), ("straight", [0.0, 0.0]), ("bent", [1.1, -2.0])]


@pytest.mark.parametrize("azimuth", [0.0, 0.6, -1.2])
def test_tool_point_and_frames_agree_with_the_urdf(proto, small, azimuth):
    robot = URDF.from_xml_string(urdf_from_description(proto))
    Tb = W.base_transform(small, azimuth)
    for name, q in CONFIGS:
        q = proto.configuration(name) if q is None else np.array(q)
        urdf = Tb @ urdf_dh_frames(proto, robot, 0.0, q)        # base_link -> ... -> tool0
        np.testing.assert_allclose(W.arm_frames(proto, small, azimuth, q), urdf, atol=1e-12)
        x, y, h = W.tool_pose(proto, small, azimuth, q)
        np.testing.assert_allclose([x, y, small.base[2]], urdf[-1][:3, 3], atol=1e-12)
        assert h == pytest.approx(math.atan2(urdf[-1][1, 0], urdf[-1][0, 0]))


def test_tool_point_follows_the_dh_chain_in_the_plane(proto, small):
    """At tilt 0 the passive axes are vertical: the tool is base + a1 u(az) + a2 u(az+q2) + a3 u(az+q2+q3)."""
    a1, a2, a3 = (l.a for l in proto.links)
    for az, q2, q3 in [(0.0, 0.0, 0.0), (0.3, 0.9, -1.4), (-0.8, 3.1, -3.1), (1.2, -0.5, 2.0)]:
        x, y, h = W.tool_pose(proto, small, az, [q2, q3])
        bx, by = small.base[:2]
        ex = bx + a1 * math.cos(az) + a2 * math.cos(az + q2) + a3 * math.cos(az + q2 + q3)
        ey = by + a1 * math.sin(az) + a2 * math.sin(az + q2) + a3 * math.sin(az + q2 + q3)
        assert (x, y) == pytest.approx((ex, ey), abs=1e-12)
        assert math.cos(h - (az + q2 + q3)) == pytest.approx(1.0)
    piv = W.joint_pivots(proto, small, 0.0, [0.0, 0.0])
    assert piv["joint_3"] == pytest.approx((small.base[0] + a1 + a2, small.base[1]))


def test_footprints_are_the_urdf_visual_boxes(proto, small):
    robot = URDF.from_xml_string(urdf_from_description(proto))
    links = {l.name: l for l in robot.links}
    joints = {j.name: j for j in robot.joints}
    from test_urdf import axis_rotation, pose
    q = proto.configuration("working")
    angles = dict(zip(proto.joint_names, [0.0, *q]))
    T = W.base_transform(small, 0.4)
    for k, (link, poly) in enumerate(zip(proto.links, W.footprints(proto, small, 0.4, q))):
        j = joints[link.joint]
        T = T @ pose(j.origin) @ axis_rotation(j.axis, angles[link.joint])   # URDF link frame
        vis = links[link.name].visual
        Tv = T @ pose(vis.origin)
        half = np.array(vis.geometry.size) / 2
        corners = [Tv @ np.array([sx * half[0], sy * half[1], sz * half[2], 1.0])
                   for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
        plan = {(round(c[0], 9), round(c[1], 9)) for c in corners}
        assert len(plan) == 4                                  # a vertical box: a rectangle in plan
        assert plan == {(round(x, 9), round(y, 9)) for x, y in poly.vertices}
        assert poly.area() == pytest.approx(link.length * link.width)


def test_height_band_holds_the_sag_and_fits_the_small_box(proto, small):
    tilt = S.SequencerParams().tilt_limit
    half = W.height_band(proto, tilt)
    rng = np.random.default_rng(3)
    worst = 0.0
    for q in [proto.configuration("folded"), np.zeros(2)] + [rng.uniform(-3.1, 3.1, 2) for _ in range(20)]:
        for t in (tilt, -tilt):
            T = W.arm_frames(proto, small, 0.0, q, tilt=t)
            for k in range(proto.n):
                z = (W.link_box_corners(proto, k) @ T[k + 1][:3, :3].T + T[k + 1][:3, 3])[:, 2]
                worst = max(worst, float(np.max(np.abs(z - small.base[2]))))
    assert worst <= half + 1e-12
    assert worst > half - 0.003                                 # and the bound is not loose
    # the straight arm's tool point sags 0.83 m x sin(1.5 deg) = 21.7 mm at the tilt limit
    T = W.arm_frames(proto, small, 0.0, [0.0, 0.0], tilt=-tilt)
    assert small.base[2] - T[-1][2, 3] == pytest.approx(0.83 * math.sin(tilt), abs=1e-9)
    gap = W.check_height(proto, small, tilt)          # the porthole's edges are the closest
    assert 0.04 < gap < small.base[2] - half
    assert W.tilt_allowance(proto, tilt) < 0.002


def test_long_arm_does_not_fit_the_small_box(small):
    with pytest.raises(W.ReachRefused) as e:
        W.check_height(load_description("long_arm"), small, 1.5 * DEG)
    assert e.value.code == W.ReachCode.DOES_NOT_FIT and "skin" in e.value.obstacle


def test_only_obstacles_at_the_arm_height_count(proto, small):
    per_link = W.plan_obstacles(proto, small, 1.5 * DEG, W.DEFAULT_MARGIN)
    for obs in per_link:
        names = {o.name for o in obs}
        assert {"fuel pipe", "spar stiffener", "right wall (y = 0)", "porthole wall left of the porthole"} <= names
        assert not any("spar cap" in n for n in names)       # under and over the arm
        assert "porthole wall below the porthole" not in names


# ------------------------------------------------------------------------- swept regions
def test_swept_rectangle_against_hand_computation():
    """A 0.3 x 0.1 rectangle turning 90 deg about the middle of its short side."""
    L, w = 0.3, 0.1
    rect = P.Polygon.rectangle(0.0, -w / 2, L, w / 2)
    region = P.Region(P.swept_polygon(rect, (0.0, 0.0), math.pi / 2))
    rho = math.hypot(L, w / 2)
    assert region.bounds() == pytest.approx((-w / 2, -w / 2, rho, rho), abs=1e-12)
    wall = P.Polygon.rectangle(-1.0, rho + 0.004, 1.0, 2.0)
    assert region.distance(wall) == pytest.approx(0.004, abs=1e-12)
    side = P.Polygon.rectangle(rho + 0.007, -1.0, 2.0, 1.0)
    assert region.distance(side) == pytest.approx(0.007, abs=1e-12)
    assert region.distance(P.Polygon.rectangle(0.2, 0.2, 0.21, 0.21)) == 0.0      # inside the sweep
    assert region.distance(P.Polygon.rectangle(-0.3, -0.3, -0.2, -0.2)) > 0.2      # behind it
    # area: for each radius r the covered angle grows by the sweep (polar integration by hand)
    def covered(r):          # the rectangle's angular width at radius r
        if r <= w / 2:
            return math.pi
        if r <= L:
            return 2 * math.asin(w / (2 * r))
        return 2 * (math.asin(w / (2 * r)) - math.acos(L / r))
    from scipy.integrate import quad
    def swept_width(r):
        if r <= L:
            return covered(r) + math.pi / 2
        a, b = math.acos(L / r), math.asin(w / (2 * r))    # two arcs [a, b] and [-b, -a], each turned 90 deg
        return min(2 * (b - a) + 2 * math.pi / 2, (b + math.pi / 2) - (-b))
    area = quad(lambda r: r * swept_width(r), 0, rho, points=[w / 2, L], limit=200)[0]
    n = 240
    xs, ys = np.linspace(-w / 2, rho, n), np.linspace(-w / 2, rho, n)
    count = sum(region.contains((x, y)) for x in xs for y in ys)
    # a grid count errs by about half the cells the boundary (length ~ 1.3 m) crosses
    assert count * (xs[1] - xs[0]) * (ys[1] - ys[0]) == pytest.approx(area, abs=1.3 * (xs[1] - xs[0]))


def _segment_distances(pts, a, b):
    """Distances from points (N, 2) to the segment ab (numpy, for brute-force checks)."""
    a, b = np.asarray(a), np.asarray(b)
    ab = b - a
    t = np.clip(((pts - a) @ ab) / max(ab @ ab, 1e-300), 0.0, 1.0)
    return np.hypot(*(pts - a - t[:, None] * ab).T)


def test_arc_and_swept_pieces_against_brute_force():
    rng = np.random.default_rng(7)
    for _ in range(60):
        c = tuple(rng.uniform(-1, 1, 2))
        arc = P.Arc(c, rng.uniform(0.1, 1.0), rng.uniform(-math.pi, math.pi), rng.uniform(-3, 3))
        a, b = tuple(rng.uniform(-1.5, 1.5, 2)), tuple(rng.uniform(-1.5, 1.5, 2))
        ts = np.linspace(0, 1, 20001)
        pts = np.array([c[0] + arc.r * np.cos(arc.start + arc.sweep * ts), c[1] + arc.r * np.sin(arc.start + arc.sweep * ts)]).T
        brute = float(np.min(_segment_distances(pts, a, b)))
        spacing = arc.r * abs(arc.sweep) / 20000
        assert brute - spacing <= arc.segment_distance(a, b) <= brute + 1e-12
    # a swept polygon's region is the set of points that turned back land in the polygon
    x0, y0, x1, y1 = 0.2, -0.05, 0.5, 0.08
    poly = P.Polygon.rectangle(x0, y0, x1, y1)
    pivot, sweep = np.array([0.05, 0.1]), 2.2
    region = P.Region(P.swept_polygon(poly, tuple(pivot), sweep))
    angles = np.linspace(0.0, sweep, 4001)
    step = 0.6 * sweep / 4000                      # the farthest corner (0.6 m away) moves this much a sample
    for p in rng.uniform(-0.6, 0.7, (600, 2)):
        d = p - pivot
        back = pivot + np.stack([np.cos(-angles) * d[0] - np.sin(-angles) * d[1],
                                 np.sin(-angles) * d[0] + np.cos(-angles) * d[1]], axis=1)
        gap = np.hypot(np.maximum(np.maximum(x0 - back[:, 0], back[:, 0] - x1), 0),
                       np.maximum(np.maximum(y0 - back[:, 1], back[:, 1] - y1), 0))
        if gap.min() == 0.0:
            assert region.contains(tuple(p))
        elif gap.min() > step:
            assert not region.contains(tuple(p))
    for t in np.linspace(0, 1, 23):
        for v in poly.turned(tuple(pivot), sweep * t).vertices:
            assert region.contains(v)


def test_azimuth_turn_sweep_against_hand_computation(proto, small):
    """The straight arm turned 30 deg about the base: its tip corner traces radius rho."""
    sw = W.sweep_of(proto, small, 0.0, [0.0, 0.0], W.AZIMUTH, 30 * DEG)
    assert sw.kind == "azimuth" and sw.pivot == pytest.approx(small.base[:2])
    assert sw.moving == [l.name for l in proto.links]
    tip = sum(l.a for l in proto.links) + (proto.links[-1].length - proto.links[-1].a) / 2
    half = proto.links[-1].width / 2
    rho, beta = math.hypot(tip, half), math.atan2(half, tip)
    bx, by = small.base[:2]
    xmin, ymin, xmax, ymax = sw.links[-1].bounds()
    assert xmax == pytest.approx(bx + rho, abs=1e-12)                      # the -beta corner passes 0 deg
    assert ymax == pytest.approx(by + rho * math.sin(30 * DEG + beta), abs=1e-12)
    assert ymin == pytest.approx(by - half, abs=1e-12)
    # a wall 5 mm beyond the arc's top
    wall = W.Obstacle("test wall", (bx, by + rho * math.sin(30 * DEG + beta) + 0.005, 0), (2, 3, 1))
    c = W.clearance([sw.links[-1]], [[wall]])
    assert c.distance == pytest.approx(0.005, abs=1e-12) and c.obstacle == "test wall"


def test_passive_swing_sweep_against_hand_computation(proto, small):
    """joint_3 swings 0 -> 90 deg on the straight arm: only link 3 moves, about joint 3."""
    sw = W.sweep_of(proto, small, 0.0, [0.0, 0.0], "joint_3", 90 * DEG)
    assert sw.kind == "passive" and sw.moving == ["link_3"]
    jx, jy = small.base[0] + proto.links[0].a + proto.links[1].a, small.base[1]
    assert sw.pivot == pytest.approx((jx, jy))
    l3 = proto.links[2]
    rho = math.hypot((l3.a + l3.length) / 2, l3.width / 2)
    xmin, ymin, xmax, ymax = sw.links[2].bounds()
    assert (xmax, ymax) == pytest.approx((jx + rho, jy + rho), abs=1e-12)
    near = math.hypot((l3.length - l3.a) / 2, l3.width / 2)   # the corners behind the joint pass 180, -90 deg
    assert (xmin, ymin) == pytest.approx((jx - near, jy - near), abs=1e-12)
    for k in (0, 1):                          # the others stand still: their footprints
        assert sw.links[k].pieces == [W.footprints(proto, small, 0.0, [0.0, 0.0])[k]]
    # widened by 5 deg at both ends: the far corner starts 5 deg lower
    wide = W.sweep_of(proto, small, 0.0, [0.0, 0.0], "joint_3", 90 * DEG, angle_margin=5 * DEG)
    beta = math.atan2(l3.width / 2, (l3.a + l3.length) / 2)
    assert wide.links[2].bounds()[1] == pytest.approx(jy - rho * math.sin(beta + 5 * DEG), abs=1e-12)
    assert wide.links[2].bounds()[0] < xmin


# ----------------------------------------------------------------------------- clearance
def test_clearance_names_the_link_and_the_wall(proto, small):
    az, q = 30 * DEG, [0.0, 0.0]            # the straight arm turned towards the left wall (y = 1.1 m)
    c = W.configuration_clearance(proto, small, az, q)
    top = max(y for _, y in W.footprints(proto, small, az, q)[2].vertices)
    assert (c.link, c.obstacle) == ("link_3", "left wall (y = 1.100 m)")
    assert c.distance == pytest.approx(small.depth - top, abs=1e-12)   # the far corner, by hand
    with pytest.raises(W.Collision) as e:
        W.check_moves(proto, small, q, [("joint_2", 30 * DEG)], azimuth=az)
    assert e.value.code == W.ReachCode.BLOCKED and e.value.move == 0
    assert e.value.link == "link_3" and e.value.obstacle == "left wall (y = 1.100 m)"
    assert "joint_2" in str(e.value) and "left wall" in str(e.value) and "link_3" in str(e.value)
    with pytest.raises(W.Collision, match="the arm at azimuth 30.0 deg") as e:
        W.check_moves(proto, small, [30 * DEG, 0.0], [], azimuth=az)          # already in the wall
    assert e.value.move == -1 and e.value.distance == 0.0 and e.value.link == "link_3"


def test_check_moves_refuses_a_deploy_that_hits_a_wall(proto, small):
    """A Deploy (folded -> working, in the sequencer's order) checked against the box."""
    params = S.SequencerParams()
    folded, working = proto.configuration("folded"), proto.configuration("working")
    goal = dict(zip(proto.passive_joint_names, working))
    moves = [(j, goal[j]) for j in S.deploy_order(proto, proto.passive_joint_names)]
    out = W.check_moves(proto, small, folded, moves, azimuth=0.0, angle_margin=params.position_tolerance)
    assert [sw.joint for sw, _ in out] == ["joint_2", "joint_3"]
    assert all(c.distance >= W.DEFAULT_MARGIN for _, c in out)
    # turned 45 deg to the left first, the same deploy swings link 2 into the left wall
    with pytest.raises(W.Collision) as e:
        W.check_moves(proto, small, folded, [(W.AZIMUTH, 45 * DEG)] + moves)
    assert e.value.move == 1 and "left wall" in e.value.obstacle and e.value.link in ("link_2", "link_3")
    # an azimuth turn beyond the porthole's edge: link 1 meets the porthole wall
    with pytest.raises(W.Collision) as e:
        W.check_moves(proto, small, folded, [(W.AZIMUTH, -70 * DEG)])
    assert e.value.link == "link_1" and e.value.obstacle == "porthole wall right of the porthole"
    with pytest.raises(W.ReachRefused, match="unknown joint 'joint_9'"):
        W.check_moves(proto, small, folded, [("joint_9", 0.0)])
