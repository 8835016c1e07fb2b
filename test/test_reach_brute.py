"""The reach planner against a brute-force search of its own (none of the planner's code).

The brute force enumerates sequences of single-joint moves of the prototype on a coarse lattice
(passive angles every 60 deg and the fold's; azimuth -60, 0, 60 deg), then, from any state at a
final configuration's azimuth, the one or two passive moves into it. Every move is judged by the
project's primitives alone: the gravity band (``bound.check_band``, and the admission's 2 deg
from sin th = 0), the nested channels' order, the swept region (``wing_box.check_moves``) and the
sequencer's admission (``sequencer.plan_link``, asked only of the moves of a path found, which
leaves the lattice if refused). Its lattice is a part of the planner's (5 deg, the finals'
azimuths every 5 deg), so every point it reaches the planner must reach; each plan's moves are
checked again here, and each refusal's code must be what the brute force saw.
"""

import math
from collections import deque

import numpy as np

from gravsnake_control.core import reach as R
from gravsnake_control.core import sequencer as S
from gravsnake_control.errors import GoalRejected
from gravsnake_control.geometry import wing_box as W
from gravsnake_control.laws import bound
from gravsnake_control.robot.model import reduced_parameters

DEG = math.pi / 180
GRID = [v * DEG for v in (-120, -60, 0, 60, 120)]
AZIMUTHS = [v * DEG for v in (-60, 0, 60)]
POINTS = 10                      # per box, seeded
PARAMS = S.SequencerParams()
TOL = PARAMS.position_tolerance


class Brute:
    """The coarse search of one arm in one box, its checks cached across points."""

    def __init__(self, desc, box):
        self.desc, self.box = desc, box
        self.fold = list(desc.configuration("folded"))
        self.fold_tol = desc.configuration_tolerances["folded"]
        self.swept: dict = {}
        self.admitted: dict = {}

    # --------------------------------------------------------------- the primitives
    def in_band(self, q, k, t, first=False) -> bool:
        """In the gravity band, the target 2 deg (move.admit) and the start (but the arm's own
        start) 3 deg from sin th = 0, where friction holds a link."""
        _A, _alpha, off = reduced_parameters(self.desc, list(q), self.desc.passive_joint_names[k])
        if not first and abs(math.sin(q[k] + off)) < math.sin(3 * DEG):
            return False
        try:
            bound.check_band(q[k] + off, t + off)
        except ValueError:
            return False
        return abs(math.sin(t + off)) >= math.sin(2 * DEG)

    def nested(self, q, k, t) -> bool:
        folded = [abs(q[i] - self.fold[i]) <= self.fold_tol for i in range(len(q))]
        if any(folded[:k]):
            return False          # links leave the fold proximal first
        return not (abs(t - self.fold[k]) <= self.fold_tol and not all(folded[k + 1:]))

    def clear(self, az, q, joint, t) -> bool:
        key = (az, tuple(q), joint, t)
        if key not in self.swept:
            try:
                W.check_moves(self.desc, self.box, list(q), [(joint, t)], azimuth=az, tilt_limit=PARAMS.tilt_limit,
                              angle_margin=0.0 if joint == W.AZIMUTH else TOL)
                self.swept[key] = True
            except W.Collision:
                self.swept[key] = False
        return self.swept[key]

    def admits(self, q, joint, t) -> bool:
        key = (tuple(q), joint, t)
        if key not in self.admitted:
            try:
                S.plan_link(self.desc, list(q), joint, t, PARAMS, tolerance=TOL)
                self.admitted[key] = True
            except GoalRejected:
                self.admitted[key] = False
        return self.admitted[key]

    # ---------------------------------------------------------------- the finals
    def finals(self, x, y):
        """Configurations at AZIMUTHS putting the tool on (x, y), from the two-link triangle
        of joint_2's axis, checked by forward kinematics and the joint limits."""
        desc, box = self.desc, self.box
        a2, a3 = desc.links[1].a, desc.links[2].a
        out = []
        for az in AZIMUTHS:
            px, py = W.joint_pivots(desc, box, az, [0.0, 0.0])["joint_2"]
            dist = math.hypot(x - px, y - py)
            if not abs(a2 - a3) < dist < a2 + a3:
                continue
            c3 = (dist * dist - a2 * a2 - a3 * a3) / (2 * a2 * a3)
            for q3 in (math.acos(c3), -math.acos(c3)):
                psi = math.atan2(y - py, x - px) - math.atan2(a3 * math.sin(q3), a2 + a3 * math.cos(q3))
                link1 = W.arm_frames(desc, box, az, [0.0, 0.0])[1]
                q2 = math.remainder(psi - math.atan2(link1[1, 0], link1[0, 0]), 2 * math.pi)
                tx, ty, _ = W.tool_pose(desc, box, az, [q2, q3])
                lims = [(l.lower, l.upper) for l in desc.links[1:]]
                if math.hypot(tx - x, ty - y) < 1e-9 and all(lo <= v <= hi for v, (lo, hi) in zip((q2, q3), lims)):
                    out.append((az, (q2, q3)))
        return out

    # ---------------------------------------------------------------- the search
    def moves(self, state, values):
        """The single-joint moves out of ``state`` = (az, q, last joint) onto ``values``."""
        az, q, last = state
        if last != W.AZIMUTH:
            for a in values[0]:
                if a != az and self.clear(az, q, W.AZIMUTH, a):
                    yield (a, q, W.AZIMUTH), (W.AZIMUTH, a, q)
        for k, joint in enumerate(self.desc.passive_joint_names):
            if joint == last:
                continue
            for t in values[k + 1]:
                if abs(t - q[k]) > TOL and self.nested(q, k, t) and self.in_band(q, k, t, (az, q) == self.s0) \
                        and self.clear(az, q, joint, t):
                    q2 = list(q)
                    q2[k] = t
                    yield (az, tuple(q2), joint), (joint, t, q)

    def search(self, start, finals):
        """A path of moves from start to one of finals, or None when the lattice has none; the
        moves of every path found are admitted in turn (a refused one leaves the lattice)."""
        self.start_q = tuple(start[1])
        self.s0 = (start[0], tuple(start[1]))
        values = [sorted({start[0], *AZIMUTHS})] + [sorted({*GRID, start[1][k]}) for k in range(len(start[1]))]
        refused = set()
        while True:
            path = self._bfs(start, finals, values, refused)
            if path is None:
                return None
            bad = [m for m in path if m[0] != W.AZIMUTH and not self.admits(m[2], m[0], m[1])]
            if not bad:
                return path
            refused.update(bad)

    def _bfs(self, start, finals, values, refused):
        s0 = (start[0], tuple(start[1]), None)
        parent = {s0: None}
        todo = deque([s0])
        goals = {(az, tuple(q)) for az, q in finals}
        while todo:
            s = todo.popleft()
            if (s[0], s[1]) in goals:
                path = []
                while parent[s] is not None:
                    s, m = parent[s]
                    path.append(m)
                return path[::-1]
            for s2, m in list(self.moves(s, values)) + list(self._into_final(s, finals)):
                if s2 not in parent and m not in refused:
                    parent[s2] = (s, m)
                    todo.append(s2)
        return None

    def _into_final(self, state, finals):
        """From a lattice state at a final's azimuth, a passive joint onto the final's angle while
        the other already holds its own (the last move) or holds a lattice value (the one before)."""
        az, q, last = state
        for faz, fq in finals:
            # one final's angles at a time, the others on the lattice
            if faz != az or any(v not in GRID and v != f and v != s for v, f, s in zip(q, fq, self.start_q)):
                continue
            for k, joint in enumerate(self.desc.passive_joint_names):
                t = fq[k]
                if joint == last or abs(t - q[k]) <= TOL:
                    continue
                if self.nested(q, k, t) and self.in_band(q, k, t, (az, q) == self.s0) and self.clear(az, q, joint, t):
                    q2 = list(q)
                    q2[k] = t
                    yield (az, tuple(q2), joint), (joint, t, q)


def _reach(desc):
    return math.hypot(desc.links[0].a, desc.links[0].d) + sum(l.a for l in desc.links[1:])


def sample_points(box, desc, n, seed):
    """Points around the base within the arm's reach and a little beyond, in the box."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        r, b = rng.uniform(0.25, 1.05) * _reach(desc), rng.uniform(-100, 100) * DEG
        x, y = box.base[0] + r * math.cos(b), box.base[1] + r * math.sin(b)
        if box.inside(x, y):
            out.append((round(x, 3), round(y, 3)))
    return out


def test_the_brute_force_and_the_planner_agree(proto, small):
    large = W.load_wing_box("large_wing")
    tally = {}
    # the seeded points, and in the small box three whose refusals differ: blocked by the fuel
    # pipe, in it, outside the box
    extra = {small.name: [(0.70, 0.20), (0.67, 0.10), (1.2, 0.5)], large.name: []}
    for box, seed in ((small, 3), (large, 4)):
        brute = Brute(proto, box)
        planner = R.ReachPlanner(proto, box)
        start = (0.0, tuple(proto.configuration("folded")))
        margin = W.DEFAULT_MARGIN
        tool_obstacles = W.plan_obstacles(proto, box, PARAMS.tilt_limit, W.DEFAULT_MARGIN)[-1]
        for x, y in sample_points(box, proto, POINTS, seed) + extra[box.name]:
            inside = [o.name for o in tool_obstacles if o.footprint.contains((x, y))]
            finals = [] if inside or not box.inside(x, y) else brute.finals(x, y)
            clear = [f for f in finals
                     if W.configuration_clearance(proto, box, f[0], f[1], PARAMS.tilt_limit, margin).distance >= margin]
            path = brute.search(start, clear) if clear else None
            try:
                plan = planner.plan(x, y, start=R.ArmState(*start))
            except R.ReachRefused as e:
                code = e.code
                tally[code.name] = tally.get(code.name, 0) + 1
                assert path is None, f"({x}, {y}) in {box.name}: the brute force reaches it ({path}); planner: {e}"
                if code == R.ReachCode.OUTSIDE_BOX:
                    assert not box.inside(x, y)
                elif code == R.ReachCode.BEYOND_REACH:
                    assert not finals
                elif code == R.ReachCode.IN_OBSTACLE:
                    assert inside == [e.obstacle]
                elif code == R.ReachCode.BLOCKED:        # the wall or obstacle named
                    assert not clear and e.obstacle and e.obstacle in e.reason, (x, y, box.name, e)
                else:
                    assert code == R.ReachCode.NOT_ADMISSIBLE, (x, y, box.name, e)
                    assert "lattice" in e.reason and f"every {planner.lattice_step / DEG:g} deg" in e.reason
                continue
            tally["reached"] = tally.get("reached", 0) + 1
            assert plan.error <= R.TOOL_TOLERANCE
            # the plan's moves, from scratch: band, nesting, sweep, admission
            az, q = start[0], list(start[1])
            for step in plan.steps:
                if step.joint != W.AZIMUTH:
                    k = proto.joint_index(step.joint) - 1
                    first = (az, tuple(q)) == (start[0], tuple(start[1]))
                    assert brute.in_band(q, k, step.target, first) and brute.nested(q, k, step.target), step
                    assert brute.admits(q, step.joint, step.target), step
                assert brute.clear(az, q, step.joint, step.target), step
                if step.joint == W.AZIMUTH:
                    az = step.target
                else:
                    q[k] = step.target
            tx, ty, _ = W.tool_pose(proto, box, az, q)
            assert math.hypot(tx - x, ty - y) <= R.TOOL_TOLERANCE
            tally["brute reached"] = tally.get("brute reached", 0) + (path is not None)
    print("brute force vs planner:", tally)
    assert tally.get("reached", 0) >= 4 and tally.get("brute reached", 0) >= 3
    assert {"BLOCKED", "IN_OBSTACLE", "OUTSIDE_BOX"} <= set(tally)
