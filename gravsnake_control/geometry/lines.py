"""Clearance along a line of configurations: one joint turning, the rest of the arm locked.

Pure Python (numpy). A planner asks of many moves of one joint from one configuration (the same
*line*: every joint but that one fixed) whether their swept regions keep a distance from the walls.
A move from ``a`` to ``b`` sweeps the union of the arm's poses with the joint in ``[a, b]``
(widened by a tolerance), so its clearance is the smallest pose clearance over that interval.
:class:`LineClearance` samples the pose clearance ``c(t)`` of the links that turn, exactly at
each sample (:func:`quad_box_distances`: convex quadrilaterals to axis-aligned boxes), and bounds
it between samples: a point ``rho`` from the pivot moves ``rho |dt|``, so ``c`` is
``rho``-Lipschitz and on ``[t_i, t_i+1]``

    c >= (c_i + c_i+1) / 2 - rho (t_i+1 - t_i) / 2.

An interval is clear when that bound is at least the distance needed, blocked when a sample is
under it (the pose lies in the swept region); between the two it is sampled finer, and a move
it still cannot decide is left to the caller's exact check (:func:`~gravsnake_control.geometry.
wing_box.sweep_of`). The answers are therefore the exact check's.
"""

from __future__ import annotations

import numpy as np

CLEAR, BLOCKED, UNKNOWN = 1, 0, -1
REFINE = 16            # sub-intervals an undecided interval is split into, per refinement
REFINEMENTS = 3        # refinements (16, 256, 4096 samples an interval) before the exact check


def quad_box_distances(quads: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distances from convex quadrilaterals to axis-aligned boxes, pair by pair, 0 where they overlap.

    Parameters
    ----------
    quads : numpy.ndarray
        ``(P, 4, 2)``: the vertices of each quadrilateral, in order around it.
    lo, hi : numpy.ndarray
        ``(P, 2)``: the lower and upper corners of the box each is measured to.

    Returns
    -------
    numpy.ndarray
        ``(P,)``, m.

    Notes
    -----
    Two convex polygons overlap unless an axis separates them (here x, y and the quadrilateral's
    edge normals); apart, their distance is that of a vertex of one to the other: a quadrilateral
    vertex to the box (clamping), or a box corner to a quadrilateral edge.
    """
    gap = np.maximum(np.maximum(lo[:, None, :] - quads, quads - hi[:, None, :]), 0.0)     # (P, 4, 2)
    vertex = np.sqrt((gap * gap).sum(-1)).min(-1)
    x, y = quads[..., 0], quads[..., 1]
    apart = (x.max(-1) < lo[:, 0]) | (x.min(-1) > hi[:, 0]) | (y.max(-1) < lo[:, 1]) | (y.min(-1) > hi[:, 1])
    corners = np.stack([lo, np.stack([hi[:, 0], lo[:, 1]], -1), hi, np.stack([lo[:, 0], hi[:, 1]], -1)], 1)
    e = np.roll(quads, -1, axis=1) - quads                           # (P, 4, 2): edge k leaves vertex k
    nx, ny = -e[..., 1], e[..., 0]
    pq = x[:, None, :] * nx[..., None] + y[:, None, :] * ny[..., None]                    # (P, edge, vertex)
    pc = corners[:, None, :, 0] * nx[..., None] + corners[:, None, :, 1] * ny[..., None]  # (P, edge, corner)
    apart |= ((pc.max(-1) < pq.min(-1)) | (pc.min(-1) > pq.max(-1))).any(-1)
    rx = corners[:, None, :, 0] - x[..., None]                       # (P, edge, corner)
    ry = corners[:, None, :, 1] - y[..., None]
    ex, ey = e[..., 0][..., None], e[..., 1][..., None]
    ee = ex * ex + ey * ey
    t = np.clip((rx * ex + ry * ey) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
    fx, fy = rx - t * ex, ry - t * ey
    edge = np.sqrt(fx * fx + fy * fy).min(axis=(-1, -2))
    return np.where(apart, np.minimum(vertex, edge), 0.0)


def pose_clearances(poses: np.ndarray, lo: np.ndarray, hi: np.ndarray, exact_below: float) -> np.ndarray:
    """The distance of each pose ``(S, 4, 2)`` to the nearest of the boxes ``lo``, ``hi`` ``(M, 2)``:
    exact where under ``exact_below``, else a lower bound that is at least ``exact_below`` (the
    gap of the bounding boxes: a pose far from every box costs no polygon distance)."""
    x, y = poses[..., 0], poses[..., 1]
    gx = np.maximum(np.maximum(lo[None, :, 0] - x.max(-1)[:, None], x.min(-1)[:, None] - hi[None, :, 0]), 0.0)
    gy = np.maximum(np.maximum(lo[None, :, 1] - y.max(-1)[:, None], y.min(-1)[:, None] - hi[None, :, 1]), 0.0)
    d = np.hypot(gx, gy)                                             # (S, M), <= the true distance
    near = np.nonzero(d < exact_below)
    if len(near[0]):
        d[near] = quad_box_distances(poses[near[0]], lo[near[1]], hi[near[1]])
    return d.min(-1) if d.shape[1] else np.full(len(poses), np.inf)


def turned(quads: np.ndarray, pivot, angles: np.ndarray) -> np.ndarray:
    """``quads`` ``(L, 4, 2)`` turned about ``pivot`` by each of ``angles`` (rad): ``(S, L, 4, 2)``."""
    c, s = np.cos(angles)[:, None, None], np.sin(angles)[:, None, None]
    d = quads - np.asarray(pivot, float)
    x, y = d[None, ..., 0], d[None, ..., 1]
    return np.stack([pivot[0] + c * x - s * y, pivot[1] + s * x + c * y], -1)


class LineClearance:
    """The pose clearance of the turning links along one line, sampled and bounded.

    Parameters
    ----------
    quads : list of numpy.ndarray
        Per turning link, its footprint's vertices ``(4, 2)`` with the joint at ``t0``.
    boxes : list of (numpy.ndarray, numpy.ndarray)
        Per turning link, the lower and upper corners ``(M, 2)`` of the obstacles it may meet.
    pivot : (float, float)
        The joint's vertical axis in plan.
    t0 : float
        The joint's value the footprints are drawn at, rad.
    points : array_like
        The joint values a move may start or end at, already widened by the tolerance (each is a
        sample, so that a move's interval is a run of whole sampled intervals).
    lower, upper : float
        The range to sample, rad.
    step : float
        The coarsest sample spacing, rad.
    need : float
        The largest clearance a caller will ask for, m: poses farther than it (and the samples'
        slack) from every box get a lower bound instead of their exact distance.
    """

    def __init__(self, quads, boxes, pivot, t0: float, points, lower: float, upper: float, step: float,
                 need: float):
        self.quads = [np.asarray(q, float) for q in quads]
        self.boxes = boxes
        self.pivot = (float(pivot[0]), float(pivot[1]))
        self.t0 = float(t0)
        # every (link, box) pair: the link's index among the quads, the box's corners
        live = [k for k, (lo, _hi) in enumerate(boxes) if len(lo)]
        self._quads = np.stack([self.quads[k] for k in live]) if live else np.zeros((0, 4, 2))
        self._link = np.concatenate([np.full(len(boxes[k][0]), j) for j, k in enumerate(live)]) if live \
            else np.zeros(0, int)
        self._lo = np.concatenate([np.asarray(boxes[k][0], float) for k in live]) if live else np.zeros((0, 2))
        self._hi = np.concatenate([np.asarray(boxes[k][1], float) for k in live]) if live else np.zeros((0, 2))
        rho = max(float(np.hypot(*(q - np.asarray(self.pivot)).T).max()) for q in self.quads)
        self.rho = rho
        self.exact_below = need + rho * step
        n = max(int(np.ceil((upper - lower) / step)), 1)
        grid = np.linspace(lower, upper, n + 1)
        pts = np.asarray(points, float)
        self.t = np.unique(np.concatenate([grid, pts]))
        # the samples are taken as the moves asked of need them: those between the first move's
        # ends, all of them once a move needs more
        self.c = np.empty(len(self.t))
        self.ub = np.full(len(self.t) - 1, np.inf)                # an interval's sampled minimum
        self.lb = np.full(len(self.t) - 1, np.inf)                # and its lower bound
        self.refined = np.zeros(len(self.ub), int)
        self.done = (0, -1)                                        # the samples taken: first, last

    def _cover(self, first: int, last: int) -> None:
        """Take the samples ``first .. last`` (and the intervals between them) not taken yet."""
        a, b = self.done
        if a <= first and last <= b:
            return
        if b < a:
            new = np.arange(first, last + 1)
            a, b = first, last
        else:           # asked again beyond its samples: the whole line (one call, not many)
            new = np.concatenate([np.arange(0, a), np.arange(b + 1, len(self.t))])
            a, b = 0, len(self.t) - 1
        self.c[new] = self.pose_clearance(self.t[new])
        self.done = (a, b)
        c, j = self.c, np.arange(a, b)
        todo = j[self.refined[j] == 0]
        self.ub[todo] = np.minimum(c[todo], c[todo + 1])
        self.lb[todo] = 0.5 * (c[todo] + c[todo + 1]) - 0.5 * self.rho * (self.t[todo + 1] - self.t[todo])

    def pose_clearance(self, t: np.ndarray) -> np.ndarray:
        """The clearance of the turning links with the joint at each of ``t`` (rad), m: exact
        under ``exact_below``, else a lower bound at least that (as :func:`pose_clearances`), every
        link and its boxes in one array."""
        if not len(self._link):
            return np.full(len(t), np.inf)
        poses = turned(self._quads, self.pivot, np.asarray(t) - self.t0)     # (S, L, 4, 2)
        x, y, k = poses[..., 0], poses[..., 1], self._link
        lo, hi = self._lo, self._hi
        gx = np.maximum(np.maximum(lo[None, :, 0] - x.max(-1)[:, k], x.min(-1)[:, k] - hi[None, :, 0]), 0.0)
        gy = np.maximum(np.maximum(lo[None, :, 1] - y.max(-1)[:, k], y.min(-1)[:, k] - hi[None, :, 1]), 0.0)
        d = np.hypot(gx, gy)                                         # (S, pairs), <= the true distance
        near = np.nonzero(d < self.exact_below)
        if len(near[0]):
            d[near] = quad_box_distances(poses[near[0], k[near[1]]], lo[near[1]], hi[near[1]])
        return d.min(-1)

    def index(self, values) -> np.ndarray:
        """The sample indices of ``values`` (each one of the ``points``)."""
        return np.searchsorted(self.t, np.asarray(values, float))

    def _refine(self, intervals: np.ndarray) -> None:
        """Sample ``intervals`` anew, each ``REFINE`` times finer than it was."""
        a, b = self.t[intervals], self.t[intervals + 1]
        for level in np.unique(self.refined[intervals]):
            sel = self.refined[intervals] == level
            self._resample(intervals[sel], a[sel], b[sel], REFINE ** (int(level) + 1))

    def _resample(self, intervals, a, b, n: int) -> None:
        u = np.linspace(0.0, 1.0, n + 1)
        ts = a[:, None] + (b - a)[:, None] * u[None, :]          # (K, n + 1)
        c = self.pose_clearance(ts.ravel()).reshape(ts.shape)
        h = (b - a) / n
        self.ub[intervals] = c.min(-1)
        self.lb[intervals] = (0.5 * (c[:, :-1] + c[:, 1:]) - 0.5 * self.rho * h[:, None]).min(-1)
        self.refined[intervals] += 1

    def status(self, i0: int, i1: np.ndarray, need: float) -> np.ndarray:
        """CLEAR, BLOCKED or UNKNOWN of the moves over the samples ``i0`` .. ``i1`` (each) for a
        clearance of at least ``need``; UNKNOWN only after the refinements."""
        i1 = np.asarray(i1, int)
        out = np.full(len(i1), UNKNOWN)
        if len(i1):
            self._cover(min(i0, int(i1.min())), max(i0, int(i1.max())))
        for _ in range(REFINEMENTS + 1):
            up, down = i1 > i0, i1 < i0
            lo, hi = np.where(up, i0, i1), np.where(up, i1, i0)  # the intervals lo .. hi - 1
            ub, lb = self._run_min(i0, lo, hi, up, down, self.ub), self._run_min(i0, lo, hi, up, down, self.lb)
            out = np.where(ub < need, BLOCKED, np.where(lb >= need, CLEAR, UNKNOWN))
            out[~(up | down)] = CLEAR
            open_ = out == UNKNOWN
            if not open_.any():
                break
            todo = set()
            for l, h in zip(lo[open_], hi[open_]):
                seg = np.arange(l, h)
                seg = seg[(self.ub[seg] >= need) & (self.lb[seg] < need) & (self.refined[seg] < REFINEMENTS)]
                todo.update(seg.tolist())
            if not todo:
                break
            self._refine(np.array(sorted(todo)))
        return out

    @staticmethod
    def _run_min(i0, lo, hi, up, down, values) -> np.ndarray:
        """Per move, the smallest of ``values`` over its intervals ``lo`` .. ``hi - 1``."""
        out = np.full(len(lo), np.inf)
        if up.any():
            acc = np.minimum.accumulate(values[i0:])
            out[up] = acc[hi[up] - 1 - i0]
        if down.any():
            acc = np.minimum.accumulate(values[:i0][::-1])      # acc[j]: min of values[i0-1-j .. i0-1]
            out[down] = acc[i0 - 1 - lo[down]]
        return out
