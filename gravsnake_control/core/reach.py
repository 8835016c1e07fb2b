"""The reach planner: a work point in the wing box -> azimuth and passive targets, and the moves.

Pure Python (no rclpy). For a work point ``(x, y)`` in the box's plan (and optionally the tool's
heading) :class:`ReachPlanner` chooses the final configuration and an order of moves from the
current one such that

* every move's swept region (:func:`gravsnake_control.geometry.wing_box.sweep_of`) keeps ``margin`` from
  every wall and obstacle (passive moves also :func:`~gravsnake_control.geometry.wing_box.tilt_allowance`);
* every passive move is one the sequencer admits (:func:`gravsnake_control.core.sequencer.plan_link`:
  the certificate or the sigmoid's tilt; the reference it estimates faster first) and stays in
  its gravity band (no ``sin th = 0`` on the way, :func:`gravsnake_control.laws.bound.check_band`);
* links leave the fold proximal first and enter it distal first (the nested channels);
* the estimated total time is within a factor (the search's weight, ``lattice.PASSES``) of the
  fastest on the lattice.

Moves are azimuth turns (every brake engaged, tilt 0: the arm turns rigidly about the base) and
single passive-link moves (the others locked); a joint may move any number of times. The search
(:mod:`gravsnake_control.core.lattice`) is a weighted A* over a lattice of configurations: each
passive angle on a grid (``lattice_step``: 5 deg for two passive joints, else 10) plus its start, fold and final values, the
azimuth at its start and the finals'. The finals are the configurations that put the tool on the
point (azimuth on a grid, both elbows; proximal joints of a longer arm at the start's or a named
configuration's angles). The sequencer's ``plan_link`` is asked only of the moves of a path found
(a refused move leaves the lattice, its own time replaces the estimate, and the search runs
again). A refusal after the lattice is exhausted says so, with the resolution.

A point that cannot be reached gets :class:`~gravsnake_control.geometry.wing_box.ReachRefused` with a
:class:`~gravsnake_control.geometry.wing_box.ReachCode` and a reason naming the wall, the limit or the
joint; no plan.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from gravsnake_control.laws import bound
from gravsnake_control.core import sequencer as seq
from gravsnake_control.robot.description import RobotDescription
from gravsnake_control.errors import GoalRejected, OutcomeCode
from gravsnake_control.laws.law import Gains
from gravsnake_control.laws.lyapunov import band_shift, in_omega, initial_tilt
from gravsnake_control.robot.model import reduced_parameters
from gravsnake_control.geometry.wing_box import (AZIMUTH, DEFAULT_MARGIN, Clearance, ReachCode, ReachRefused, Sweep,
                                        WingBox, check_height, clearance, configuration_clearance, joint_pivots, footprints,
                                        plan_obstacles, sweep_of, tilt_allowance, tool_pose)
from gravsnake_control.geometry.plane import Region
from gravsnake_control.core.lattice import PASSES, Lattice, Stats, edge_key
from gravsnake_control.units import DEG, wrap

AZIMUTH_LIMITS = (-90.0 * DEG, 90.0 * DEG)   # rad, when the description has no azimuth block
AZIMUTH_SPEED = 0.5                          # rad/s, likewise
TOOL_TOLERANCE = 0.002                       # m: the predicted tool point must be this close
LATTICE_STEPS = (5.0 * DEG, 10.0 * DEG)      # rad between the lattice's passive angles: two passive joints, more
MAX_ROUNDS = 200                             # shortest paths the sequencer may refuse a move of, in turn


@dataclass(frozen=True)
class ArmState:
    """The arm in the plan view: azimuth and the passive angles (rad), tilt 0, brakes engaged."""

    azimuth: float
    q: tuple[float, ...]

    def with_joint(self, desc: RobotDescription, joint: str, value: float) -> "ArmState":
        if joint == AZIMUTH:
            return ArmState(float(value), self.q)
        q = list(self.q)
        q[desc.joint_index(joint) - 1] = float(value)
        return ArmState(self.azimuth, tuple(q))

    def value(self, desc: RobotDescription, joint: str) -> float:
        return self.azimuth if joint == AZIMUTH else self.q[desc.joint_index(joint) - 1]


@dataclass
class Step:
    """One move of a plan: ``kind``, ``joint``, ``start`` and ``target`` are its sweep's.

    Attributes
    ----------
    time : float
        Estimated duration, s (a passive move's includes the sequencer's settle, lock, verify).
    sweep : Sweep
        The move (``azimuth`` or a passive joint, start and target in rad) and the region each
        link sweeps.
    clearance : Clearance
        The smallest distance from a link it moves to a wall or obstacle.
    plan : sequencer.Plan or None
        The sequencer's admitted plan of a passive move (reference, gains, tf1).
    """

    time: float
    sweep: Sweep
    clearance: Clearance
    plan: seq.Plan | None = None

    kind = property(lambda self: self.sweep.kind)
    joint = property(lambda self: self.sweep.joint)
    start = property(lambda self: self.sweep.start)
    target = property(lambda self: self.sweep.target)


@dataclass
class ReachPlan:
    """The answer of :meth:`ReachPlanner.plan`.

    Attributes
    ----------
    target : tuple
        The requested ``(x, y)``, m, box frame; ``heading`` the requested tool heading (rad) or None.
    start, final : ArmState
    steps : list of Step
        In order.
    total_time : float
        Sum of the steps' estimates, s.
    tool : tuple
        The predicted tool point and heading ``(x, y, heading)`` at ``final`` (forward kinematics).
    error : float
        Distance from the predicted tool point to the requested one, m.
    error_bound : float
        How far the tool may land from ``tool`` when each passive joint ends within its tolerance
        (sum of tolerance x distance from its axis to the tool), m.
    candidates : int
        The clear final configurations the search aimed at.
    timed : int
        The passive moves the sequencer admitted (timed) for this plan's search.
    fastest : bool
        Whether the search ran to the path it returns: at most ``weight`` times the fastest on the
        lattice (the weighted A*'s bound).
    searched : int
        Configurations the searches expanded.
    weight : float
        The weight of the search that found it (``lattice.PASSES``).
    """

    target: tuple[float, float]
    heading: float | None
    start: ArmState
    final: ArmState
    steps: list[Step]
    total_time: float
    tool: tuple[float, float, float]
    error: float
    error_bound: float
    candidates: int = 0
    timed: int = 0
    fastest: bool = False
    searched: int = 0
    weight: float = 0.0

    @property
    def moves(self) -> list[tuple[str, float]]:
        """``[(joint, target), ...]``: what :func:`~gravsnake_control.geometry.wing_box.check_moves` takes."""
        return [(s.joint, s.target) for s in self.steps]

    def summary(self) -> str:
        lines = [f"reach ({self.target[0]:.3f}, {self.target[1]:.3f}) m: {len(self.steps)} moves, "
                 f"{self.total_time:.1f} s, tool at ({self.tool[0]:.4f}, {self.tool[1]:.4f}) m, "
                 f"error {self.error * 1000:.3f} mm (bound {self.error_bound * 1000:.1f} mm)"]
        for s in self.steps:
            lines.append(f"  {s.joint:<8} {s.start / DEG:8.2f} -> {s.target / DEG:8.2f} deg  {s.time:6.1f} s  "
                         f"clearance {s.clearance.distance * 1000:5.0f} mm ({s.clearance.link}, "
                         f"{s.clearance.obstacle})")
        return "\n".join(lines)


def default_lattice_step(desc: RobotDescription) -> float:
    """The lattice's step between passive angles, rad: 5 deg for two passive joints, else 10 deg
    (the configurations grow as ``(360 / step) ** n``; ``docs/wing_box.md`` has the measurements)."""
    return LATTICE_STEPS[0] if len(desc.passive_joint_names) <= 2 else LATTICE_STEPS[1]


def azimuth_settings(desc: RobotDescription, limits=None, speed=None) -> tuple[tuple[float, float], float]:
    """Azimuth limits (rad) and speed (rad/s): the arguments, else the description's ``azimuth``
    (attributes ``lower``, ``upper``, ``max_speed``), else ±90 deg and 0.5 rad/s."""
    az = getattr(desc, "azimuth", None)
    if limits is None:
        lo, hi = getattr(az, "lower", None), getattr(az, "upper", None)
        limits = (lo, hi) if lo is not None and hi is not None else AZIMUTH_LIMITS
    if speed is None:
        speed = getattr(az, "max_speed", None) or AZIMUTH_SPEED
    lo, hi = float(limits[0]), float(limits[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi and hi - lo < 2 * math.pi):
        raise ReachRefused(ReachCode.INVALID, f"azimuth limits [{lo}, {hi}] rad must be finite, lower < upper, "
                           "less than a turn apart")
    if not (math.isfinite(speed) and speed > 0):
        raise ReachRefused(ReachCode.INVALID, f"azimuth speed {speed} rad/s must be > 0")
    return (lo, hi), float(speed)


class ReachPlanner:
    """Plans reaches for one arm in one wing box; keeps the sequencer's admissions between calls.

    Parameters
    ----------
    desc : RobotDescription
    box : WingBox
    params : SequencerParams, optional
        The sequencer's settings: gains, tilt limit, tolerances, ``law`` (``"fast"`` times the
        passive moves with :func:`gravsnake_control.laws.bound.minimum_time`).
    azimuth_limits : (float, float), optional
        rad; default from the description, else ±90 deg.
    azimuth_speed : float, optional
        rad/s; default from the description, else 0.5.
    margin : float
        m kept from every wall and obstacle.
    azimuth_step : float
        rad between the azimuths tried for a point given without heading.
    lattice_step : float, optional
        rad between the passive angles of the search's lattice; default
        :func:`default_lattice_step` (``docs/wing_box.md``).
    folds : bool
        Whether the fold's angles are lattice values (False: only the grid's, the start's and the finals').
    """

    def __init__(self, desc: RobotDescription, box: WingBox, params: seq.SequencerParams | None = None,
                 azimuth_limits=None, azimuth_speed=None, margin: float = DEFAULT_MARGIN,
                 azimuth_step: float = 5.0 * DEG, folds: bool = True,
                 lattice_step: float | None = None):
        self.desc, self.box = desc, box
        self.params = params or seq.SequencerParams()
        (self.az_lo, self.az_hi), self.az_speed = azimuth_settings(desc, azimuth_limits, azimuth_speed)
        if not (math.isfinite(margin) and margin >= 0):
            raise ReachRefused(ReachCode.INVALID, f"margin {margin} m must be >= 0")
        self.margin, self.azimuth_step = float(margin), float(azimuth_step)
        self.folds = bool(folds)
        if lattice_step is None:
            lattice_step = default_lattice_step(desc)
        if not (math.isfinite(lattice_step) and 0.5 * DEG <= lattice_step <= 90.0 * DEG):
            raise ReachRefused(ReachCode.INVALID, f"lattice step {lattice_step} rad must be in [0.5, 90] deg")
        self.lattice_step = float(lattice_step)
        tilt = self.params.tilt_limit
        self.obstacles = plan_obstacles(desc, box, tilt, self.margin)
        self.allowance = tilt_allowance(desc, tilt)
        self.joint_tolerance = (seq.PRECISE_TOLERANCE if self.params.law == "precise"
                                else self.params.position_tolerance)
        self.folded = desc.configurations.get("folded")
        self.fold_tolerance = desc.configuration_tolerances.get("folded", self.params.position_tolerance)
        self._reduced: dict = {}
        self._admitted: dict = {}
        self._clear: dict = {}
        self._distal: dict = {}       # (joint index, distal angles) -> (A, alpha)
        self._amax: dict = {}
        self._static: dict = {}
        self._used_true: dict = {}

    # ------------------------------------------------------------------ pieces
    def _rp(self, q: tuple, joint: str):
        key = (joint, tuple(round(x, 12) for x in q))
        if key not in self._reduced:
            self._reduced[key] = reduced_parameters(self.desc, q, joint)
        return self._reduced[key]

    def _is_folded(self, q: tuple, k: int) -> bool:
        return self.folded is not None and abs(q[k] - self.folded[k]) <= self.fold_tolerance

    def _estimates(self, state: ArmState, joint: str, target: float) -> tuple[float, float | None]:
        """plan_link's time estimates of the sigmoid (its first tf1, from the nominal speed) and of
        the step (None where :meth:`_step_possible` rules it out), s."""
        p = self.params
        A, _alpha, offset = self._rp(state.q, joint)
        th0, thf = state.value(self.desc, joint) + offset, target + offset
        tf1 = max(abs(thf - th0) / p.nominal_speed, 2.0)
        sigmoid = tf1 + seq._expected_time(Gains(p.sigmoid_k, p.sigmoid_k1, p.k2, tf1), A, thf)
        step = seq._expected_time(Gains(p.k, p.k1, p.k2), A, thf) if self._step_possible(th0, thf) else None
        return sigmoid, step

    def _step_possible(self, th0: float, thf: float) -> bool:
        """The necessary conditions of move.admit for a step, the cheap ones: not near sin th = 0,
        in the target's band and in Omega (the certificate's first tests), initial tilt (20)
        under the limit."""
        p = self.params
        step = Gains(p.k, p.k1, p.k2)
        if abs(math.sin(th0)) < math.sin(p.escape_angle) or abs(initial_tilt(th0, thf, step)) > p.tilt_limit:
            return False
        th0s, thfs, _m, crosses = band_shift(th0, thf)
        return not crosses and bool(in_omega(th0s, 0.0, thfs, p.k1, p.k2))

    def _overhead(self) -> float:
        p = self.params
        return seq.after_move(p)

    def _a_max(self, k: int) -> float:
        """An upper bound of joint k's A over the distal angles (A does not depend on the others):
        exact for the last joint, the largest of a scan (one distal joint, every degree) or of
        400 seeded samples (more) times a margin, for the search's heuristic."""
        if k not in self._amax:
            desc, names = self.desc, self.desc.passive_joint_names
            m = len(names)
            if k == m - 1:
                samples, factor = [[0.0] * m], 1.0
            elif k == m - 2:
                samples, factor = [[0.0] * (m - 1) + [v * DEG] for v in range(-180, 181)], 1.02
            else:
                rng = np.random.default_rng(0)
                samples = [[0.0] * (k + 1) + list(rng.uniform(-math.pi, math.pi, m - k - 1)) for _ in range(400)]
                samples += [[0.0] * (k + 1) + [0.0] * (m - k - 1)]
                factor = 1.5
            self._amax[k] = factor * max(reduced_parameters(desc, q, names[k])[0] for q in samples)
        return self._amax[k]

    def _admit(self, state: ArmState, joint: str, target: float) -> tuple[seq.Plan, float]:
        """The sequencer's plan of a passive move (plan_link) and its time; GoalRejected if refused.

        The reference the sequencer estimates faster goes first (plan_link's AUTO would take a
        slower step over a faster sigmoid); the other if that one is refused. The fast law's
        time is :func:`bound.minimum_time`, whatever the reference.
        """
        key = edge_key(joint, state.q, target)
        if key not in self._admitted:
            p = self.params
            if p.law == "fast":
                refs = [seq.AUTO]
            else:
                sigmoid, step = self._estimates(state, joint, target)
                refs = ([seq.SIGMOID] if step is None else
                        [seq.STEP, seq.SIGMOID] if step <= sigmoid else [seq.SIGMOID, seq.STEP])
            out = None
            for ref in refs:
                try:
                    plan = seq.plan_link(self.desc, list(state.q), joint, target, p, reference=ref,
                                         tolerance=self.joint_tolerance)
                except GoalRejected as e:
                    out = out or e
                    continue
                if plan.skip:
                    t = 0.0
                elif p.law == "fast":
                    A, _a, off = self._rp(state.q, joint)
                    t = bound.minimum_time(plan.start + off, target + off, A, p.tilt_limit) + self._overhead()
                else:
                    t = plan.expected_time + self._overhead()
                out = (plan, t)
                break
            self._admitted[key] = out
        out = self._admitted[key]
        if isinstance(out, GoalRejected):
            raise out
        return out

    def _sweep_clear(self, state: ArmState, joint: str, target: float) -> tuple[Sweep, Clearance, float]:
        """The move's sweep, its clearance (exact under the distance it needs) and that distance.

        The links a passive move leaves standing keep the clearance of the configuration (cached
        per configuration, one per link); only the links it moves are swept here, so a search
        pays for one region per moving link.
        """
        key = (joint, round(state.azimuth, 12), tuple(round(x, 12) for x in state.q), round(target, 12))
        if key not in self._clear:
            passive = joint != AZIMUTH
            sw = sweep_of(self.desc, self.box, state.azimuth, state.q, joint, target,
                          self.joint_tolerance if passive else 0.0)
            need = self.margin + (self.allowance if passive else 0.0)
            moving = [k for k, r in enumerate(sw.links) if r.label in sw.moving]
            best = clearance([sw.links[k] for k in moving], [self.obstacles[k] for k in moving], below=need)
            if best.distance >= need:
                standing = self._standing(state)
                for k in range(len(sw.links)):
                    if k not in moving and standing[k].distance < best.distance:
                        best = standing[k]
            self._clear[key] = (sw, best, need)
        sw, c, need = self._clear[key]
        return sw, c, need

    def _exact_clear(self, s: tuple, joint: str, target: float) -> bool:
        """Whether the move of ``joint`` from ``s`` = (azimuth, q...) to ``target`` keeps its
        clearance, by the exact swept regions (where the lattice's samples cannot decide)."""
        _sw, c, need = self._sweep_clear(ArmState(s[0], tuple(s[1:])), joint, target)
        return c.distance >= need

    def _standing(self, state: ArmState) -> list[Clearance]:
        """Each link's clearance where the arm stands (exact under the passive moves' need)."""
        key = (state.azimuth, state.q)
        if key not in self._static:
            below = self.margin + self.allowance
            polys = footprints(self.desc, self.box, state.azimuth, state.q)
            self._static[key] = [clearance([Region([p], l.name)], [obs], below=below)
                                 for p, l, obs in zip(polys, self.desc.links, self.obstacles)]
        return self._static[key]

    # ---------------------------------------------------------------- kinematics
    def _planar_chain(self) -> tuple[tuple[float, float], list[float]]:
        """``v1`` (frame 1's origin in the base plane) and the passive links' lengths ``a_i``:
        the plan view of the DH chain at tilt 0 (d of a passive link is vertical)."""
        l1 = self.desc.links[0]
        return (l1.a, -l1.d), [l.a for l in self.desc.links[1:]]

    def _solutions(self, x: float, y: float, heading: float | None, start: ArmState) -> list[ArmState]:
        """Configurations (azimuth within limits, passive within limits) whose planar chain puts the
        tool on (x, y) [with the heading]. The last two passive joints solve the point; any
        proximal ones keep the start's values or a named configuration's."""
        desc, box = self.desc, self.box
        v1, a = self._planar_chain()
        m = len(a)
        bx, by = box.base[0], box.base[1]
        held_options = {tuple(start.q[: m - 2])}
        for qc in desc.configurations.values():
            held_options.add(tuple(float(v) for v in qc[: m - 2]))
        out = []
        for held in sorted(held_options):
            # the rigid part up to joint n-1, in link 1's frame: v1 + the held links
            cx, cy, ang = v1[0], v1[1], 0.0
            for qi, ai in zip(held, a[: m - 2]):
                ang += qi
                cx, cy = cx + ai * math.cos(ang), cy + ai * math.sin(ang)
            a1, a2 = a[m - 2], a[m - 1]
            if heading is None:
                azs = self._azimuth_grid(start.azimuth)
                for az in azs:
                    psi1 = box.heading + az
                    jx = bx + cx * math.cos(psi1) - cy * math.sin(psi1)
                    jy = by + cx * math.sin(psi1) + cy * math.cos(psi1)
                    out += self._two_link(az, held, psi1 + ang, jx, jy, x, y, a1, a2)
            else:
                wx, wy = x - a2 * math.cos(heading), y - a2 * math.sin(heading)
                rc = math.hypot(cx, cy)
                for jx, jy in _circle_meets(bx, by, rc, wx, wy, a1):
                    az = wrap(math.atan2(jy - by, jx - bx) - math.atan2(cy, cx) - box.heading)
                    if not self.az_lo <= az <= self.az_hi:
                        continue
                    psi_prev = box.heading + az + ang
                    psi_a = math.atan2(wy - jy, wx - jx)
                    q = held + (wrap(psi_a - psi_prev), wrap(heading - psi_a))
                    out.append(ArmState(az, tuple(q)))
        lim = [(l.lower, l.upper) for l in desc.links[1:]]
        return [s for s in out if all(lo <= qi <= hi for qi, (lo, hi) in zip(s.q, lim))]

    def _azimuth_grid(self, current: float) -> list[float]:
        n = max(int(math.ceil((self.az_hi - self.az_lo) / self.azimuth_step)), 1)
        grid = [self.az_lo + k * (self.az_hi - self.az_lo) / n for k in range(n + 1)]
        if self.az_lo <= current <= self.az_hi:
            grid.append(current)          # no azimuth turn at all
        return grid

    @staticmethod
    def _two_link(az, held, psi_prev, jx, jy, x, y, a1, a2) -> list[ArmState]:
        dx, dy = x - jx, y - jy
        D = math.hypot(dx, dy)
        if D > a1 + a2 or D < abs(a1 - a2) or D == 0.0:
            return []
        cb = max(-1.0, min(1.0, (a1 * a1 + D * D - a2 * a2) / (2 * a1 * D)))
        g, b = math.atan2(dy, dx), math.acos(cb)
        out = []
        for psi_a in {g + b, g - b}:
            ex, ey = jx + a1 * math.cos(psi_a), jy + a1 * math.sin(psi_a)
            psi_b = math.atan2(y - ey, x - ex)
            out.append(ArmState(az, held + (wrap(psi_a - psi_prev), wrap(psi_b - psi_a))))
        return out

    # --------------------------------------------------------------------- plan
    def plan(self, x: float, y: float, heading: float | None = None, start: ArmState | None = None,
             tolerance: float = TOOL_TOLERANCE) -> ReachPlan:
        """Plan the moves that bring the tool point to ``(x, y)`` (box frame, m).

        Parameters
        ----------
        x, y : float
            The work point in the box's plan, m.
        heading : float, optional
            The last link's direction in the box frame, rad; free when None.
        start : ArmState, optional
            The arm now (azimuth, passive angles); default azimuth 0, folded.
        tolerance : float
            The predicted tool point must be this close to ``(x, y)``, m.

        Returns
        -------
        ReachPlan

        Raises
        ------
        ReachRefused
            With the code and a reason naming the wall, the link or the joint; no plan.
        """
        desc, box = self.desc, self.box
        if start is None:
            q0 = self.folded if self.folded is not None else [0.0] * (desc.n - 1)
            start = ArmState(0.0, tuple(float(v) for v in q0))
        start = ArmState(float(start.azimuth), tuple(float(v) for v in start.q))
        values = [x, y, start.azimuth, *start.q] + ([heading] if heading is not None else [])
        if not all(math.isfinite(v) for v in values) or len(start.q) != desc.n - 1:
            raise ReachRefused(ReachCode.INVALID, f"point ({x}, {y}), heading {heading}, start {start}: need finite "
                               f"numbers and {desc.n - 1} passive angles")
        if not self.az_lo <= start.azimuth <= self.az_hi:
            raise ReachRefused(ReachCode.INVALID, f"the start azimuth {start.azimuth / DEG:.2f} deg is outside the "
                               f"limits [{self.az_lo / DEG:.1f}, {self.az_hi / DEG:.1f}] deg")
        for link, v in zip(desc.links[1:], start.q):
            if not link.lower <= v <= link.upper:
                raise ReachRefused(ReachCode.INVALID, f"the start {link.joint} = {v / DEG:.2f} deg is outside its "
                                   f"limits [{link.lower / DEG:.1f}, {link.upper / DEG:.1f}] deg")
        check_height(desc, box, self.params.tilt_limit, self.margin)
        if not box.inside(x, y):
            raise ReachRefused(ReachCode.OUTSIDE_BOX, _outside(box, x, y))
        for ob in self.obstacles[-1]:             # the tool is at the last link's tip
            if ob.footprint.contains((x, y)):
                raise ReachRefused(ReachCode.IN_OBSTACLE, f"({x:.3f}, {y:.3f}) m is inside the {ob.name}",
                                   obstacle=ob.name)
        here = configuration_clearance(desc, box, start.azimuth, start.q, self.params.tilt_limit, self.margin)
        if here.distance < self.margin:
            raise ReachRefused(ReachCode.START_BLOCKED, (
                f"the arm now ({_state_text(desc, start)}) is {here.distance * 1000:.0f} mm from the "
                f"{here.obstacle} ({here.link}), under the margin of {self.margin * 1000:.0f} mm"),
                here.link, here.obstacle)
        heading = None if heading is None else wrap(float(heading))
        finals = self._solutions(x, y, heading, start)
        if not finals:
            raise ReachRefused(ReachCode.BEYOND_REACH, self._beyond(x, y, heading))
        clear_finals, static_hits = [], Counter()
        for f in finals:
            tx, ty, th = tool_pose(desc, box, f.azimuth, f.q)
            if math.hypot(tx - x, ty - y) > tolerance:
                continue
            c = configuration_clearance(desc, box, f.azimuth, f.q, self.params.tilt_limit, self.margin)
            if c.distance < self.margin:
                static_hits[(c.link, c.obstacle)] += 1
            else:
                clear_finals.append(f)
        if not clear_finals:
            (link, ob), _ = static_hits.most_common(1)[0]
            raise ReachRefused(ReachCode.BLOCKED, (
                f"every configuration that puts the tool on ({x:.3f}, {y:.3f}) m brings a link within the "
                f"margin ({self.margin * 1000:.0f} mm) of a wall or obstacle; most often {link} and the {ob}"),
                link, ob)
        return self._search(x, y, heading, start, clear_finals, tolerance)

    def _search(self, x, y, heading, start, finals, tolerance) -> ReachPlan:
        """The fastest sequence of single-joint moves on the lattice from ``start`` to one of
        ``finals`` (lazy A*, module docstring); ReachRefused once the lattice is exhausted."""
        lat = Lattice(self, start, finals, self._exact_clear)
        stats = Stats()
        for weight, share in PASSES:
            stats.limit += share
            stats.stopped = False
            path = self._rounds(lat, start, stats, weight, f"({x:.3f}, {y:.3f}) m")
            if path is not None:
                path = self._shorten(lat, start, path)
                plan = self._build(x, y, heading, start, path, tolerance)
                plan.candidates, plan.timed, plan.fastest = len(finals), stats.timed, True
                plan.searched, plan.weight = stats.closed, weight
                return plan
            if not stats.stopped:
                break                 # the lattice is exhausted: a larger weight finds nothing either
        raise ReachRefused(ReachCode.NOT_ADMISSIBLE, self._exhausted(x, y, lat, stats))

    def _rounds(self, lat: Lattice, start: ArmState, stats: Stats, weight: float, where: str) -> list | None:
        """The search's shortest path with every passive move admitted by the sequencer, or None
        (the lattice has none, or ``stats.stopped``)."""
        for _ in range(MAX_ROUNDS):
            path = lat.search((start.azimuth, *start.q), self._admitted, stats, weight)
            if path is None:
                return None
            # The sequencer's admission, on the path's passive moves only (plan_link costs tens
            # of ms): a refused move leaves the lattice, a time above its bound replaces it, and
            # the search runs again until its shortest path is admitted move by move.
            state, changed = start, False
            for joint, target in path:
                if joint != AZIMUTH:
                    key = edge_key(joint, state.q, target)
                    if key not in self._admitted:
                        stats.timed += 1
                    try:
                        _plan, t = self._admit(state, joint, target)
                    except GoalRejected as e:
                        stats.refused[f"{joint} {state.value(self.desc, joint) / DEG:.1f} -> {target / DEG:.1f} "
                                      f"deg: {e}"] += 1
                        changed = True
                        break
                    if t > lat.bound_of(key) + 1e-9 and not self._used_true.get(key):
                        self._used_true[key] = True       # the next search takes its own time
                        changed = True
                state = state.with_joint(self.desc, joint, target)
            if not changed:
                return path
        raise ReachRefused(ReachCode.NOT_ADMISSIBLE, (
            f"the sequencer refused the moves of {MAX_ROUNDS} shortest paths to {where} in turn "
            f"(the search stopped there, not exhausted)"
            + (f"; last: {stats.refused.most_common(1)[0][0]}" if stats.refused else "")))

    def _shorten(self, lat: Lattice, start: ArmState, path: list) -> list:
        """The admitted ``path`` with moves left out (:meth:`Lattice.shortcuts`) while that is
        faster by the sequencer's own times, every move of it admitted; each round tries the
        shortcuts in the order of their estimates, which are never above the sequencer's times."""
        s0 = (start.azimuth, *start.q)
        best, scratch = self._path_time(start, path), Stats()
        while True:
            for est, moves in lat.shortcuts(s0, path, scratch):
                if est >= best - 1e-9:
                    return path
                t = self._path_time(start, moves)
                if t is not None and t < best - 1e-9:
                    path, best = moves, t
                    break
            else:
                return path

    def _path_time(self, start: ArmState, moves: list) -> float | None:
        """The sequencer's time of ``moves`` from ``start`` (a turn at the azimuth speed), None if
        it refuses one."""
        state, total = start, 0.0
        for joint, target in moves:
            if joint == AZIMUTH:
                total += abs(target - state.azimuth) / self.az_speed
            else:
                try:
                    total += self._admit(state, joint, target)[1]
                except GoalRejected:
                    return None
            state = state.with_joint(self.desc, joint, target)
        return total

    def _exhausted(self, x, y, lat: Lattice, stats: Stats) -> str:
        what = (f"no sequence of single-joint moves on the lattice (passive joints every {self.lattice_step / DEG:g} "
                f"deg and at their start, fold and final angles; the azimuth likewise) reaches one of the {len(lat.finals)} clear final "
                f"configurations for ({x:.3f}, {y:.3f}) m")
        if stats.stopped:
            what += (f": the searches stopped after {sum(n for _w, n in PASSES)} configurations ("
                     + ", ".join(f"{n} at weight {w:g}" for w, n in PASSES) + "; not exhausted)")
        else:
            what += f": {stats.closed} configurations searched"
        why = []
        if stats.band:
            why.append(f"{stats.band} moves leave their gravity band or end too close to sin th = 0")
        if stats.collide:
            why.append(f"{stats.collide} come within the margin of a wall or obstacle")
        if stats.refused:
            why.append(f"{sum(stats.refused.values())} refused by the sequencer, e.g. "
                       f"{stats.refused.most_common(1)[0][0]}")
        if stats.nesting:
            why.append(f"{stats.nesting} forbidden by the nested channels")
        return what + ("; dropped: " + ", ".join(why) if why else "")

    def _build(self, x, y, heading, start, moves, tolerance) -> ReachPlan:
        """The plan of an admitted path, with the sequencer's plans and each step's clearance."""
        desc, box = self.desc, self.box
        state, steps = start, []
        for joint, target in moves:
            plan = None
            if joint == AZIMUTH:
                t = abs(target - state.azimuth) / self.az_speed
            else:
                plan, t = self._admit(state, joint, target)
            sw, _c, _need = self._sweep_clear(state, joint, target)
            # The report's clearance, exact and this step's own: that of the links it moves (the
            # others keep the clearance of the configuration, checked before).
            moving = [k for k, r in enumerate(sw.links) if r.label in sw.moving]
            c = clearance([sw.links[k] for k in moving], [self.obstacles[k] for k in moving])
            steps.append(Step(t, sw, c, plan))
            state = state.with_joint(desc, joint, target)
        tx, ty, th = tool_pose(desc, box, state.azimuth, state.q)
        err = math.hypot(tx - x, ty - y)
        return ReachPlan((x, y), heading, start, state, steps, sum(s.time for s in steps), (tx, ty, th), err,
                         self._error_bound(state, (tx, ty)))

    def _error_bound(self, state: ArmState, tool) -> float:
        piv = joint_pivots(self.desc, self.box, state.azimuth, state.q)
        return sum(self.joint_tolerance * math.hypot(tool[0] - piv[j][0], tool[1] - piv[j][1])
                   for j in self.desc.passive_joint_names)

    def _beyond(self, x: float, y: float, heading) -> str:
        v1, a = self._planar_chain()
        bx, by = self.box.base[0], self.box.base[1]
        r = math.hypot(x - bx, y - by)
        reach = math.hypot(*v1) + sum(a)
        if r > reach:
            return (f"({x:.3f}, {y:.3f}) m is {r:.3f} m from the arm's base; the arm ({self.desc.name}) reaches "
                    f"{reach:.3f} m")
        bearing = wrap(math.atan2(y - by, x - bx) - self.box.heading) / DEG
        return (f"({x:.3f}, {y:.3f}) m ({r:.3f} m from the base, bearing {bearing:.1f} deg) needs an azimuth or "
                f"joint angle outside the limits (azimuth [{self.az_lo / DEG:.0f}, {self.az_hi / DEG:.0f}] deg"
                + (", with that tool heading" if heading is not None else "") + ")")


def _circle_meets(x0, y0, r0, x1, y1, r1) -> list[tuple[float, float]]:
    """Intersections of two circles (0, 1 or 2 points)."""
    dx, dy = x1 - x0, y1 - y0
    d = math.hypot(dx, dy)
    if d == 0.0 or d > r0 + r1 or d < abs(r0 - r1):
        return []
    a = (r0 * r0 - r1 * r1 + d * d) / (2 * d)
    h = math.sqrt(max(r0 * r0 - a * a, 0.0))
    mx, my = x0 + a * dx / d, y0 + a * dy / d
    return list({(mx - h * dy / d, my + h * dx / d), (mx + h * dy / d, my - h * dx / d)})


def _outside(box: WingBox, x: float, y: float) -> str:
    why = []
    if x < 0:
        why.append("behind the porthole wall (x = 0)")
    if x > box.length:
        why.append(f"beyond the far wall (x = {box.length:.3f} m)")
    if y < 0:
        why.append("beyond the right wall (y = 0)")
    if y > box.depth:
        why.append(f"beyond the left wall (y = {box.depth:.3f} m)")
    return f"({x:.3f}, {y:.3f}) m is outside the box '{box.name}': " + " and ".join(why)


def _state_text(desc: RobotDescription, s: ArmState) -> str:
    return f"azimuth {s.azimuth / DEG:.1f} deg, " + ", ".join(
        f"{j} {v / DEG:.1f} deg" for j, v in zip(desc.passive_joint_names, s.q))


def plan_reach(desc: RobotDescription, box: WingBox, x: float, y: float, heading: float | None = None,
               start: ArmState | None = None, **options) -> ReachPlan:
    """:meth:`ReachPlanner.plan` with a planner made for the call (``options`` go to it:
    params, azimuth_limits, azimuth_speed, margin, azimuth_step, folds, lattice_step)."""
    return ReachPlanner(desc, box, **options).plan(x, y, heading, start)


@dataclass
class ReachOutcome:
    """What a run of a :class:`ReachPlan` did (the Reach action's result).

    Attributes
    ----------
    code, message : int, str
        An :class:`~gravsnake_control.errors.OutcomeCode` and what happened.
    links : list of sequencer.LinkOutcome
        One per passive step run.
    steps_done : int
        Steps that ended as planned.
    final : ArmState or None
        The arm at the end, as measured.
    tool : tuple or None
        The measured tool point and heading ``(x, y, heading)`` (forward kinematics of ``final``).
    error : float
        Distance from ``tool`` to the requested point, m (nan without a measurement).
    """

    code: int
    message: str
    links: list
    steps_done: int
    final: ArmState | None = None
    tool: tuple[float, float, float] | None = None
    error: float = math.nan

    @property
    def success(self) -> bool:
        return self.code == OutcomeCode.SUCCESSFUL


def measured_state(desc: RobotDescription, snap) -> ArmState | None:
    """The arm of a sequencer :class:`~gravsnake_control.core.sequencer.Snapshot` (None if incomplete)."""
    if snap is None or any(j not in snap.positions for j in (AZIMUTH, *desc.passive_joint_names)):
        return None
    return ArmState(snap.positions[AZIMUTH], tuple(snap.positions[j] for j in desc.passive_joint_names))


async def execute(port, desc: RobotDescription, box: WingBox, plan: ReachPlan, params: seq.SequencerParams,
                  law: str = "", on_step=None, margin: float = DEFAULT_MARGIN) -> ReachOutcome:
    """Run ``plan`` through a sequencer :class:`~gravsnake_control.core.sequencer.RobotPort`.

    Each passive step is planned again from the measured configuration (the one before it ended
    within its tolerance, not exactly on the plan) and checked against the box before it runs
    (:func:`~gravsnake_control.geometry.wing_box.check_moves`), then deployed as a DeployLink; each
    azimuth step is the controller's turn (``port.rotate_azimuth``). The first step that fails
    ends the run, the arm in the safe state. ``on_step(index, step)`` is called as each starts.
    Passive moves use ``law`` (default the sequencer's, else ``precise``) with the precise law's
    tolerance, since the tool point is the sum of every joint's error.
    """
    from gravsnake_control.geometry.wing_box import check_moves

    law = law or params.law or "precise"
    tolerance = seq.PRECISE_TOLERANCE if law != "paper" else 0.0
    links: list = []

    def ended(code, message, done) -> ReachOutcome:
        out = ReachOutcome(int(code), message, links, done, measured_state(desc, port.snapshot()))
        if out.final is not None:
            out.tool = tool_pose(desc, box, out.final.azimuth, out.final.q)
            out.error = math.hypot(out.tool[0] - plan.target[0], out.tool[1] - plan.target[1])
        return out

    for i, step in enumerate(plan.steps):
        if port.cancel_requested():
            return ended(OutcomeCode.CANCELED, f"canceled before step {i + 1} of {len(plan.steps)}", i)
        now = measured_state(desc, port.snapshot())
        if now is None:
            return ended(OutcomeCode.NOT_READY, "no joint_states with the azimuth and every passive joint", i)
        if on_step is not None:
            on_step(i, step)
        what = f"step {i + 1} of {len(plan.steps)} ({step.joint} -> {step.target / DEG:.2f} deg)"
        try:
            check_moves(desc, box, now.q, [(step.joint, step.target)], azimuth=now.azimuth, margin=margin,
                        tilt_limit=params.tilt_limit)
        except ReachRefused as e:
            return ended(OutcomeCode.NOT_SAFE, f"{what}: {e}", i)
        if step.joint == AZIMUTH:
            code, message = await port.rotate_azimuth(step.target)
            if code != OutcomeCode.SUCCESSFUL:
                return ended(code, f"{what}: {message}", i)
            continue
        reference = step.plan.reference if step.plan is not None else seq.AUTO
        try:
            p = seq.plan_link(desc, now.q, step.joint, step.target, params, reference=reference,
                              tolerance=tolerance, law=law)
        except GoalRejected as e:
            return ended(e.code, f"{what}: {e}", i)
        out = await seq.deploy_link(port, p, params, desc)
        links.append(out)
        if not out.success:
            return ended(out.code, f"{what}: {out.message}", i)
    out = ended(OutcomeCode.SUCCESSFUL, "", len(plan.steps))
    if out.tool is not None:
        out.message = (f"tool at ({out.tool[0]:.4f}, {out.tool[1]:.4f}) m, {out.error * 1000:.2f} mm from "
                       f"({plan.target[0]:.4f}, {plan.target[1]:.4f}) m after {len(plan.steps)} moves")
    return out
