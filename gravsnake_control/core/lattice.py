"""The reach planner's search: a lattice of arm configurations and a weighted A* over it.

Pure Python (numpy; no rclpy). A state is ``(azimuth, q_2, ..., q_n)``: each passive angle on a
grid (the planner's ``lattice_step``) or at its start, fold or a final configuration's value, the
azimuth at its start or a final's. An edge is one move of one joint, the others locked: in its
gravity band (no ``sin th = 0`` on the way, the target at least ``ADMIT_TARGET_MARGIN`` from
one), in the nested channels' order, its swept region clear of the walls by the margin
(:class:`~gravsnake_control.geometry.lines.LineClearance`, exact where its samples cannot
decide). Its cost is ``bound.minimum_time`` (for the slower laws at least the sigmoid's
duration) plus the sequencer's overhead (lock, verify); the planner replaces it by the
sequencer's own time once ``plan_link`` has admitted the move, and drops the move if refused.
The heuristic is a lower bound of the time left (:func:`travel_bound` per joint, the turn at its
speed), weighted: the path found takes at most the weight times the fastest on the lattice, for
far fewer states expanded. A search that stops at its share of the configurations is followed by
one of a larger weight (``PASSES``).
"""

from __future__ import annotations

import heapq
import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from gravsnake_control.geometry.lines import BLOCKED, CLEAR, LineClearance, pose_clearances
from gravsnake_control.geometry.wing_box import AZIMUTH, footprints, joint_pivots
from gravsnake_control.laws import bound
from gravsnake_control.robot.model import planar_reduced, reduced_parameters
from gravsnake_control.units import DEG, wrap

# move.admit refuses a target this close to sin th = 0; the lattice drops such moves at once
ADMIT_TARGET_MARGIN = 2.0 * DEG
# a move starting this close to sin th = 0 (but from the arm's start) is left out: on the full
# dynamics friction held joint_3 1.9 deg from it against the escape tilt
START_MARGIN = 3.0 * DEG
# the searches, in turn while one stops at its share of the configurations: the heuristic's
# weight (the path found takes at most this times the fastest on the lattice) and the share
PASSES = ((2.0, 5_000), (8.0, 5_000))
MAX_STATES = sum(n for _w, n in PASSES)   # configurations a point's searches expand at most (the refusal says so)
MOVE_TIE = 1e-3              # s the search adds per move: of equal times, fewer moves
TRAVEL_STEP = 0.5 * DEG      # rad between the entries of travel_bound's table
LINE_STEP = 2.0 * DEG        # rad between the samples of a line's clearance (then finer)


def edge_key(joint: str, q, target: float) -> tuple:
    """A passive move's key in the admissions' cache: the joint, the passive angles, the target."""
    return (joint, tuple(round(x, 12) for x in q), round(target, 12))


@dataclass
class Stats:
    """What one search dropped and did (for the refusal's reason and the plan)."""

    closed: int = 0
    timed: int = 0
    band: int = 0
    nesting: int = 0
    collide: int = 0
    stopped: bool = False
    limit: int = 0               # the search stops once closed exceeds it
    refused: Counter = field(default_factory=Counter)


class Lattice:
    """The configurations one search may visit and their moves (see the module docstring).

    A state is ``(azimuth, q_2, ..., q_n)`` and a tag: the final configuration whose angles it
    holds (-1: none). A passive angle is a *free* value (the grid, the start's, the fold's) or a
    final's; the tag keeps a state from mixing two finals' angles (which no final needs), so the
    lattice does not grow with the product of the finals.
    """

    def __init__(self, planner, start, finals, exact):
        self.p, self.exact = planner, exact
        desc = planner.desc
        self.names = desc.passive_joint_names
        self.n = len(self.names)
        self.finals = finals
        self.F = np.array([[f.azimuth, *f.q] for f in finals])
        self.final_set = {(f.azimuth, *f.q) for f in finals}
        step = planner.lattice_step
        self.free = []
        for k, link in enumerate(desc.links[1:]):
            lo, hi = math.ceil(link.lower / step - 1e-9), math.floor(link.upper / step + 1e-9)
            vals = {i * step for i in range(lo, hi + 1)} | {start.q[k]}
            if planner.folded is not None and planner.folds:
                vals.add(float(planner.folded[k]))
            self.free.append(np.array(sorted(vals)))
        # the azimuth: its start and every final's (a free coordinate, no tag)
        self.az_free = np.array(sorted({start.azimuth, *self.F[:, 0].tolist()}))
        self.free_sets = [set(self.az_free.tolist())] + [set(v.tolist()) for v in self.free]
        self.tol = planner.joint_tolerance
        # every value a coordinate takes (free or a final's): the samples a line's moves end at
        self.values = [np.unique(np.concatenate([self.az_free, self.F[:, 0]]))]
        self.values += [np.unique(np.concatenate([self.free[k], self.F[:, k + 1]])) for k in range(self.n)]
        self.lines: dict = {}
        self.cleared: dict = {}
        self.passive: dict = {}
        self.joint_costs: dict = {}
        self.boxes = [(np.array([o.lo[:2] for o in obs]).reshape(-1, 2), np.array([o.hi[:2] for o in obs]).reshape(-1, 2))
                      for obs in planner.obstacles]
        self.need_passive = planner.margin + planner.allowance
        self.over = planner._overhead()
        self.tilt = planner.params.tilt_limit
        self.travel = [travel_bound(planner._a_max(k), self.tilt, self.over) for k in range(self.n)]
        if planner.params.law != "fast":      # the estimates of move_costs: a sigmoid's duration at least
            d = np.arange(len(self.travel[0])) * TRAVEL_STEP
            self.travel = [np.maximum(t, np.maximum(d / planner.params.nominal_speed, 2.0) + self.over)
                           for t in self.travel]
        self.sin_margin = math.sin(ADMIT_TARGET_MARGIN)
        self.sin_escape = math.sin(START_MARGIN)
        self.s0 = (start.azimuth, *start.q)

    def model(self, q: tuple, k: int) -> tuple[float, float]:
        """A and the offset of joint k at q; A depends on the distal angles only (cached so)."""
        key = (k, q[k + 1:])
        cache = self.p._distal
        if key not in cache:
            fast = planar_reduced(self.p.desc, q, self.names[k])
            cache[key] = fast if fast is not None else reduced_parameters(self.p.desc, q, self.names[k])[:2]
        A, alpha = cache[key]
        return A, wrap(alpha + sum(q[:k]))

    def bound_of(self, key: tuple) -> float:
        joint, q, target = key
        k = self.names.index(joint)
        A, off = self.model(tuple(q), k)
        return float(self.move_costs(q[k], np.array([target]), off, A)[0]) + self.over

    def move_costs(self, start: float, V: np.ndarray, off: float, A: float) -> np.ndarray:
        """The estimated durations of the moves of a joint from ``start`` to each of ``V`` (rad),
        without the overhead: the bound, and for the paper's and the precise law at least the
        sigmoid's duration (plan_link's first tf1, the distance at the nominal speed, 2 s at least)."""
        t = bound.minimum_times(start + off, V + off, A, self.tilt)
        if self.p.params.law != "fast":
            t = np.maximum(t, np.maximum(np.abs(V - start) / self.p.params.nominal_speed, 2.0))
        return t

    def tag_of(self, s: tuple, tag: int) -> int:
        return tag if any(v not in fs for v, fs in zip(s, self.free_sets)) else -1

    def _choices(self, free: np.ndarray, c: int, others: bool, tag: int) -> tuple[np.ndarray, np.ndarray]:
        """Coordinate c's values a move may take and the tags it leaves: the free ones, and the
        finals' (only the tag's own while another coordinate holds one of its angles)."""
        F = self.F
        if others and tag >= 0:
            Vf, Tf = F[tag:tag + 1, c], np.array([tag])
        else:
            Vf, Tf = F[:, c], np.arange(len(F))
        return np.concatenate([free, Vf]), np.concatenate([np.full(len(free), tag if others else -1), Tf])

    def _costs(self, s: tuple) -> np.ndarray:
        """Per final and coordinate, a lower bound of the time to bring it there from s (one move
        each: overhead + 2 sqrt(|d| / U), |sin th| <= 1; a turn's |d| / speed)."""
        q = s[1:]
        passive = self.joint_costs.get(q)
        if passive is None:
            d = np.abs(self.F[:, 1:] - np.asarray(q))
            passive = np.stack([self._joint_cost(k, d[:, k]) for k in range(self.n)], 1)
            self.joint_costs[q] = passive
        out = np.empty((len(self.F), self.n + 1))
        out[:, 0] = np.abs(self.F[:, 0] - s[0]) / self.p.az_speed
        out[:, 1:] = passive
        return out

    def _joint_cost(self, k: int, d: np.ndarray) -> np.ndarray:
        """A lower bound of the time joint k takes to travel ``d`` (rad), in any number of moves."""
        table = self.travel[k]
        i = np.minimum((np.asarray(d) / TRAVEL_STEP).astype(int), len(table) - 1)
        return np.where(np.asarray(d) > self.tol, table[i], 0.0)

    def h(self, s: tuple) -> float:
        return float(self._costs(s).sum(1).min())

    def line(self, s: tuple, c: int, band=None) -> "LineClearance | None":
        """The clearance along coordinate c's line through s, over ``band`` (the joint's values in
        its gravity band, rad) if given (None: a link that stays is within the margin, so no move
        of that coordinate is clear)."""
        key = (c, s[:c] + s[c + 1:], band)
        if key not in self.lines:
            p, desc = self.p, self.p.desc
            az, q = s[0], s[1:]
            polys = [np.array(poly.vertices) for poly in footprints(desc, p.box, az, q)]
            if c == 0:
                first, pivot, need, tol = 0, p.box.base[:2], p.margin, 0.0
                lower, upper = p.az_lo, p.az_hi
            else:
                first, need, tol = c, self.need_passive, self.tol
                pivot = joint_pivots(desc, p.box, az, q)[self.names[c - 1]]
                link = desc.links[c]
                lower, upper = max(link.lower, band[0]) - tol, min(link.upper, band[1]) + tol
            standing = [pose_clearances(polys[k][None], *self.boxes[k], math.inf)[0] for k in range(first)]
            if any(d < need for d in standing):
                self.lines[key] = None
            else:
                pts = self.values[c] if c == 0 else np.concatenate([self.values[c] - tol, self.values[c] + tol])
                pts = pts[(pts >= lower) & (pts <= upper)]
                self.lines[key] = LineClearance(polys[first:], self.boxes[first:], pivot, s[c], pts, lower, upper,
                                                LINE_STEP, need)
        return self.lines[key]

    def clear(self, s: tuple, c: int, V: np.ndarray, stats: Stats, band=None) -> np.ndarray:
        """Which moves of coordinate c from s to each of V (in ``band``) keep their clearance: the
        line's samples decide, the exact sweep where they cannot."""
        line = self.line(s, c, band)
        if line is None:
            stats.collide += len(V)
            return np.zeros(len(V), bool)
        tol = 0.0 if c == 0 else self.tol
        need = self.p.margin if c == 0 else self.need_passive
        a = s[c]
        up = V > a
        ends = np.where(up, line.index(V + tol), line.index(V - tol))
        status = np.empty(len(V), int)
        for sel, anchor in ((up, a - tol), (~up, a + tol)):
            if sel.any():
                status[sel] = line.status(int(line.index([anchor])[0]), ends[sel], need)
        out = status == CLEAR
        joint = AZIMUTH if c == 0 else self.names[c - 1]
        for i in np.nonzero((status != CLEAR) & (status != BLOCKED))[0]:
            out[i] = self.exact(s, joint, float(V[i]))
        stats.collide += int((~out).sum())
        return out

    def move_clear(self, s: tuple, joint: str, target: float, stats: Stats) -> bool:
        """Whether the move of ``joint`` from s to ``target`` keeps its clearance (cached: a line
        serves every move along it)."""
        key = (s, joint, target)
        if key not in self.cleared:
            if joint == AZIMUTH:
                c, band = 0, None
            else:
                k = self.names.index(joint)
                c = k + 1
                _A, off = self.model(s[1:], k)
                m = math.floor((s[c] + off) / math.pi)
                band = (m * math.pi - off, (m + 1) * math.pi - off)
            self.cleared[key] = bool(self.clear(s, c, np.array([target]), stats, band)[0])
        return self.cleared[key]

    def successors(self, s: tuple, tag: int, last, stats: Stats):
        """``(joint, value, cost, tag, heuristic)`` of every move from s the cheap checks pass: in
        its gravity band, not ending near sin th = 0, not the joint just moved, the nested
        channels' order. The walls (:meth:`move_clear`) and the sequencer are checked when the
        search takes one up."""
        p, F = self.p, self.F
        costs = self._costs(s)
        base = costs.sum(1)
        out = []
        if last != AZIMUTH:
            V = self.az_free[np.abs(self.az_free - s[0]) > 1e-12]
            cost = np.abs(V - s[0]) / p.az_speed + MOVE_TIE
            hv = (base - costs[:, 0] + np.abs(V[:, None] - F[None, :, 0]) / p.az_speed).min(1)
            out += [(AZIMUTH, v, c, tag, h) for v, c, h in zip(V.tolist(), cost.tolist(), hv.tolist())]
        moves, band, nesting = self._passive(s[1:], tag, last, s == self.s0)
        stats.band += band
        stats.nesting += nesting
        for joint, k, V, cost, T, ck in moves:
            hv = (base - costs[:, k + 1] + ck).min(1)
            out += [(joint, v, c, t, h) for v, c, t, h in zip(V, cost, T, hv.tolist())]
        return out

    def _passive(self, q: tuple, tag: int, last, at_start: bool):
        """The passive moves of :meth:`successors` from the passive angles q (the azimuth changes
        none of their checks nor costs, so they are cached): per joint its targets, costs, tags and
        the heuristic's table to each final; and the moves dropped for the band and the nesting."""
        key = (q, tag, last, at_start)
        hit = self.passive.get(key)
        if hit is not None:
            return hit
        F = self.F
        committed = [False] + [v not in fs for v, fs in zip(q, self.free_sets[1:])]
        ncommitted = sum(committed)
        out, band, nesting = [], 0, 0
        for k, joint in enumerate(self.names):
            if joint == last:
                continue
            if self._nested(q, k):
                nesting += 1         # links leave the fold proximal first
                continue
            V, T = self._choices(self.free[k], k + 1, ncommitted - committed[k + 1] > 0, tag)
            rules = self._rules(q, k, V, at_start)
            if rules is None:
                continue
            in_band, in_order, A, off = rules
            moves = np.abs(V - q[k]) > self.tol        # a smaller one the sequencer skips
            band += int((moves & ~in_band).sum())
            ok = moves & in_band & in_order
            V, T = V[ok], T[ok]
            if not len(V):
                continue
            cost = self.move_costs(q[k], V, off, A) + self.over + MOVE_TIE
            ck = self._joint_cost(k, np.abs(V[:, None] - F[None, :, k + 1]))
            out.append((joint, k, V.tolist(), cost.tolist(), T.tolist(), ck))
        self.passive[key] = hit = (out, band, nesting)
        return hit

    def _nested(self, q: tuple, k: int) -> bool:
        """Whether passive joint k may not move from q: a more proximal link is still in the fold
        (links leave the fold proximal first)."""
        p = self.p
        return p.folded is not None and any(p._is_folded(q, i) for i in range(k))

    def _rules(self, q: tuple, k: int, V: np.ndarray, at_start: bool):
        """The edge rules of a move of passive joint k from q to each angle of V: None when the
        joint may not start (friction holds a link this close to sin th = 0, but at the arm's
        start), else ``(in_band, in_order, A, off)``: the masks of the targets in the start's
        gravity band and its margins, and of those that keep the fold's order (links enter the
        fold distal first); A and alpha of the joint's reduced model at q."""
        p = self.p
        A, off = self.model(q, k)
        th0 = q[k] + off
        if abs(math.sin(th0)) < self.sin_escape and not at_start:
            return None
        th = V + off
        in_band = (np.floor(th / math.pi) == math.floor(th0 / math.pi)) & (np.abs(np.sin(th)) >= self.sin_margin)
        in_order = np.ones(len(V), bool)
        if p.folded is not None and not all(p._is_folded(q, i) for i in range(k + 1, self.n)):
            in_order = np.abs(V - p.folded[k]) > p.fold_tolerance
        return in_band, in_order, A, off

    def move_ok(self, s: tuple, last, joint: str, target: float, stats: Stats) -> bool:
        """Whether the move of ``joint`` from s to ``target`` after a move of ``last`` passes every
        check of the search's edges: another joint than the last, the band and its margins, the
        nested channels' order, the swept region."""
        if joint == last:
            return False
        if joint != AZIMUTH:
            q, k = s[1:], self.names.index(joint)
            if self._nested(q, k):
                return False
            rules = self._rules(q, k, np.array([target]), s == self.s0)
            if rules is None or not (rules[0][0] and rules[1][0]):
                return False
        return self.move_clear(s, joint, target, stats)

    def shortcuts(self, s0: tuple, path: list, stats: Stats) -> list:
        """The paths ``path`` becomes with one move left out (a joint's moves then side by side
        merged into one, moves that no longer move dropped) that still reach a final with every
        move passing :meth:`move_ok`, cheapest first by the search's estimates: ``[(estimate,
        moves), ...]``."""
        out = []
        for i in range(len(path)):
            moves = []
            for joint, target in path[:i] + path[i + 1:]:
                if moves and moves[-1][0] == joint:
                    moves[-1] = (joint, target)
                else:
                    moves.append((joint, target))
            est = self.estimate(s0, moves, stats)
            if est is not None:
                out.append((est, moves))
        return sorted(out, key=lambda e: e[0])

    def estimate(self, s0: tuple, moves: list, stats: Stats) -> "float | None":
        """The search's estimate of a path's time (None if a move fails :meth:`move_ok` or it does
        not end at a final configuration); moves that no longer move are dropped from ``moves``."""
        s, last, total, kept = s0, None, 0.0, []
        for joint, target in moves:
            c = 0 if joint == AZIMUTH else self.names.index(joint) + 1
            if abs(target - s[c]) <= (1e-12 if c == 0 else self.tol):
                continue
            if not self.move_ok(s, last, joint, target, stats):
                return None
            if c == 0:
                total += abs(target - s[0]) / self.p.az_speed
            else:
                total += self.bound_of(edge_key(joint, s[1:], target))
            kept.append((joint, target))
            s = s[:c] + (target,) + s[c + 1:]
            last = joint
        moves[:] = kept
        return total if s in self.final_set else None

    def search(self, s0: tuple, admitted: dict, stats: "Stats", weight: float):
        """One A* from ``s0`` = (azimuth, q...), the heuristic times ``weight``, with the admissions
        known so far (``admitted``: edge key -> (plan, time) or the GoalRejected); the moves of the
        path found to a final configuration, or None when the lattice has none or the search
        stopped at ``stats.limit`` configurations (``stats.stopped``)."""
        lat = self
        tag0 = lat.tag_of(s0, -1)
        heap = [(weight * lat.h(s0), 0, 0.0, s0, tag0, None, None, 0.0)]
        parent: dict = {}
        count = 1
        while heap:
            f, _c, g, s, tag, prev, move, cost = heapq.heappop(heap)
            key = (s, tag)
            if key in parent:
                continue
            if move is not None:
                joint, target = move
                if joint != AZIMUTH and cost > 0.0:
                    # a move the sequencer has timed already: its own time, or gone if refused
                    known = admitted.get(edge_key(joint, prev[0][1:], target))
                    if isinstance(known, Exception):
                        continue
                    if known is not None and known[1] + MOVE_TIE > cost + 1e-9:
                        extra = known[1] + MOVE_TIE - cost
                        heapq.heappush(heap, (f + extra, count, g + extra, s, tag, prev, move, -1.0))
                        count += 1
                        continue
                # the swept region, checked only for the moves the search takes up
                if not lat.move_clear(prev[0], joint, target, stats):
                    continue
            parent[key] = (prev, move)
            stats.closed += 1
            if stats.closed > stats.limit:
                stats.stopped = True
                return None
            if s in lat.final_set:
                moves = []
                while parent[key][1] is not None:
                    prev, move = parent[key]
                    moves.append(move)
                    key = prev
                return moves[::-1]
            last = move[0] if move else None
            for joint, value, cost, tag2, hval in lat.successors(s, tag, last, stats):
                s2 = list(s)
                s2[0 if joint == AZIMUTH else self.names.index(joint) + 1] = value
                s2 = tuple(s2)
                if (s2, tag2) in parent:
                    continue
                heapq.heappush(heap, (g + cost + weight * hval, count, g + cost, s2, tag2, key, (joint, value), cost))
                count += 1
        return None


def travel_bound(A: float, tilt_limit: float, overhead: float, moves: int = 8) -> np.ndarray:
    """A lower bound of the time a joint takes to travel a distance, in any number of moves.

    Entry ``i`` bounds every travel in ``[i, i + 1) * TRAVEL_STEP``, up to a full turn. One move
    of length ``d`` stays in a band (``d < pi``) and is fastest centred on ``|sin th| = 1``:
    ``T1(d) = bound.minimum_time(pi/2 - d/2, pi/2 + d/2, A, tilt_limit)`` (A the joint's largest).
    ``m`` moves cost ``m * overhead`` plus ``T1`` of lengths adding up to ``d``, minimised over the
    splits on the grid (each length taken at its cell's lower end, so ``m - 1`` cells are given
    up). Beyond ``moves`` moves of a travel under a turn, two of them add up to less than 90 deg,
    where one move of their sum is faster (``T1`` is subadditive there): more moves never help.

    Parameters
    ----------
    A, tilt_limit, overhead : float
        s^-2, rad, s (each move's lock and verify).
    moves : int
        The largest number of moves considered.

    Returns
    -------
    numpy.ndarray
        s, one entry per ``TRAVEL_STEP`` of travel.
    """
    n = int(math.ceil(2 * math.pi / TRAVEL_STEP)) + 1
    d = np.arange(n) * TRAVEL_STEP
    one = np.full(n, np.inf)
    inside = np.nonzero((d > 0) & (d < math.pi))[0]
    one[inside] = [bound.minimum_time(0.5 * (math.pi - x), 0.5 * (math.pi + x), A, tilt_limit) for x in d[inside]]
    one[0] = 0.0
    one += overhead
    best, f = one.copy(), one.copy()
    for m in range(2, moves + 1):
        f = _convolve_min(f, one)            # f[i]: m moves whose lengths' cells add up to i
        # a travel in cell i has splits whose cells add up to at least i - (m - 1); f grows with i
        best = np.minimum(best, np.concatenate([np.full(m - 1, f[0]), f[:n - m + 1]]))
    return best


def _convolve_min(f: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``out[i] = min over j <= i of f[i - j] + g[j]`` (a min-plus convolution)."""
    n = len(f)
    out = np.full(n, np.inf)
    for j in range(n):
        if np.isfinite(g[j]):
            np.minimum(out[j:], f[:n - j] + g[j], out=out[j:])
    return out
