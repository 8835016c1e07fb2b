"""Plane geometry for the wing box's plan view: convex polygons, circular arcs, swept regions.

Pure Python (no numpy in the inner loops, no shapely). Distances are exact: a region's boundary
is made of straight segments and circular arcs, and every distance is the closest approach of
two such pieces, found in closed form (no polygonal approximation of the arcs).

* :class:`Polygon`  a convex polygon, counter-clockwise (a link's footprint, an obstacle).
* :class:`Swept`    the region a segment sweeps turning about a pivot (a piece of a swept link).
* :class:`Region`   a union of the above, with :meth:`Region.distance` to a polygon.
* :func:`swept_polygon`  the region a convex polygon sweeps turning about a point.

Angles in radians, counter-clockwise positive; lengths in metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Iterable, Sequence

TWO_PI = 2.0 * math.pi
Point = tuple[float, float]


def rotate(p: Point, c: Point, angle: float) -> Point:
    """``p`` turned by ``angle`` about ``c``."""
    ca, sa = math.cos(angle), math.sin(angle)
    dx, dy = p[0] - c[0], p[1] - c[1]
    return (c[0] + ca * dx - sa * dy, c[1] + sa * dx + ca * dy)


def _sub(a: Point, b: Point) -> Point:
    return (a[0] - b[0], a[1] - b[1])


def _cross(a: Point, b: Point) -> float:
    return a[0] * b[1] - a[1] * b[0]


def _dot(a: Point, b: Point) -> float:
    return a[0] * b[0] + a[1] * b[1]


def point_segment_distance(p: Point, a: Point, b: Point) -> float:
    """Distance from ``p`` to the segment ``ab``."""
    ab, ap = _sub(b, a), _sub(p, a)
    L2 = _dot(ab, ab)
    t = 0.0 if L2 == 0.0 else min(max(_dot(ap, ab) / L2, 0.0), 1.0)
    return math.hypot(ap[0] - t * ab[0], ap[1] - t * ab[1])


def segments_intersect(a: Point, b: Point, c: Point, d: Point) -> bool:
    """Whether the closed segments ``ab`` and ``cd`` share a point."""
    d1, d2 = _cross(_sub(b, a), _sub(c, a)), _cross(_sub(b, a), _sub(d, a))
    d3, d4 = _cross(_sub(d, c), _sub(a, c)), _cross(_sub(d, c), _sub(b, c))
    if ((d1 > 0 > d2) or (d1 < 0 < d2)) and ((d3 > 0 > d4) or (d3 < 0 < d4)):
        return True
    return min(point_segment_distance(c, a, b), point_segment_distance(d, a, b),
               point_segment_distance(a, c, d), point_segment_distance(b, c, d)) == 0.0


def segment_distance(a: Point, b: Point, c: Point, d: Point) -> float:
    """Distance between the segments ``ab`` and ``cd`` (0 if they meet)."""
    if segments_intersect(a, b, c, d):
        return 0.0
    return min(point_segment_distance(c, a, b), point_segment_distance(d, a, b),
               point_segment_distance(a, c, d), point_segment_distance(b, c, d))


@dataclass(frozen=True)
class Arc:
    """The circular arc of radius ``r`` about ``c`` from polar angle ``start`` over ``sweep``
    (signed: positive counter-clockwise)."""

    c: Point
    r: float
    start: float
    sweep: float

    def _low_span(self) -> tuple[float, float]:
        return (self.start, self.sweep) if self.sweep >= 0 else (self.start + self.sweep, -self.sweep)

    def covers(self, angle: float) -> bool:
        """Whether the polar angle ``angle`` (about ``c``) lies on the arc."""
        low, span = self._low_span()
        return (angle - low) % TWO_PI <= span + 1e-12 or span >= TWO_PI

    def point(self, angle: float) -> Point:
        return (self.c[0] + self.r * math.cos(angle), self.c[1] + self.r * math.sin(angle))

    @property
    def ends(self) -> tuple[Point, Point]:
        return self.point(self.start), self.point(self.start + self.sweep)

    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the arc."""
        pts = list(self.ends)
        for k in range(4):                      # the axis crossings the arc passes
            if self.covers(k * math.pi / 2):
                pts.append(self.point(k * math.pi / 2))
        xs, ys = [p[0] for p in pts], [p[1] for p in pts]
        return min(xs), min(ys), max(xs), max(ys)

    def point_distance(self, p: Point) -> float:
        """Distance from ``p`` to the arc."""
        dx, dy = p[0] - self.c[0], p[1] - self.c[1]
        rho = math.hypot(dx, dy)
        if rho > 0 and self.covers(math.atan2(dy, dx)):
            return abs(rho - self.r)
        e0, e1 = self.ends
        return min(math.hypot(p[0] - e0[0], p[1] - e0[1]), math.hypot(p[0] - e1[0], p[1] - e1[1]))

    def segment_distance(self, a: Point, b: Point) -> float:
        """Distance from the segment ``ab`` to the arc, in closed form.

        The closest approach is at an arc end, at a segment end, where the segment crosses the
        arc (distance 0), or at the foot of the perpendicular from the centre onto the segment.
        """
        e0, e1 = self.ends
        best = min(point_segment_distance(e0, a, b), point_segment_distance(e1, a, b),
                   self.point_distance(a), self.point_distance(b))
        if best == 0.0 or self.r == 0.0:
            return best
        ab, ca = _sub(b, a), _sub(a, self.c)
        A = _dot(ab, ab)
        if A == 0.0:
            return best
        B, C = 2.0 * _dot(ab, ca), _dot(ca, ca) - self.r * self.r
        disc = B * B - 4.0 * A * C
        if disc >= 0.0:                         # the segment's line meets the circle
            sq = math.sqrt(disc)
            for t in ((-B - sq) / (2 * A), (-B + sq) / (2 * A)):
                if 0.0 <= t <= 1.0:
                    x, y = a[0] + t * ab[0], a[1] + t * ab[1]
                    if self.covers(math.atan2(y - self.c[1], x - self.c[0])):
                        return 0.0
        t = -_dot(ca, ab) / A                   # foot of the perpendicular from the centre
        if 0.0 < t < 1.0:
            x, y = a[0] + t * ab[0], a[1] + t * ab[1]
            dx, dy = x - self.c[0], y - self.c[1]
            rho = math.hypot(dx, dy)
            if rho > 0 and self.covers(math.atan2(dy, dx)):
                best = min(best, abs(rho - self.r))
        return best


@dataclass(frozen=True)
class Polygon:
    """A convex polygon, vertices counter-clockwise."""

    vertices: tuple[Point, ...]

    @classmethod
    def of(cls, points: Iterable[Sequence[float]]) -> "Polygon":
        """A polygon of the given points (turned counter-clockwise if they are clockwise)."""
        pts = tuple((float(p[0]), float(p[1])) for p in points)
        area2 = sum(_cross(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts)))
        return cls(pts if area2 >= 0 else pts[::-1])

    @classmethod
    def rectangle(cls, xmin: float, ymin: float, xmax: float, ymax: float) -> "Polygon":
        return cls(((xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax)))

    @property
    def edges(self) -> list[tuple[Point, Point]]:
        v = self.vertices
        return [(v[i], v[(i + 1) % len(v)]) for i in range(len(v))]

    def bounds(self) -> tuple[float, float, float, float]:
        xs, ys = [p[0] for p in self.vertices], [p[1] for p in self.vertices]
        return min(xs), min(ys), max(xs), max(ys)

    def contains(self, p: Point) -> bool:
        """Whether ``p`` is inside or on the polygon."""
        return all(_cross(_sub(b, a), _sub(p, a)) >= -1e-12 for a, b in self.edges)

    def area(self) -> float:
        return 0.5 * sum(_cross(a, b) for a, b in self.edges)

    def distance(self, other: "Polygon") -> float:
        """Distance to another convex polygon (0 if they overlap)."""
        if any(other.contains(p) for p in self.vertices) or any(self.contains(p) for p in other.vertices):
            return 0.0
        return min(segment_distance(a, b, c, d) for a, b in self.edges for c, d in other.edges)

    def boundary(self) -> list[tuple]:
        """The boundary as ``("line", a, b)`` pieces (see :meth:`Swept.boundary`)."""
        return [("line", a, b) for a, b in self.edges]

    def turned(self, c: Point, angle: float) -> "Polygon":
        return Polygon(tuple(rotate(p, c, angle) for p in self.vertices))


@dataclass(frozen=True)
class Swept:
    """The region the segment ``a -> b`` sweeps turning by ``sweep`` (signed, ``|sweep| < 2 pi``)
    about ``pivot``, where the distance from the pivot grows from ``a`` to ``b``.

    Each distance ``rho`` in ``[|a - pivot|, |b - pivot|]`` belongs to one point of the segment,
    at polar angle ``beta(rho)``; the region is ``{rho, beta(rho) + [0, sweep]}``, bounded by the
    segment, its turned copy and the two arcs its ends trace.
    """

    pivot: Point
    a: Point
    b: Point
    sweep: float

    @cached_property
    def arcs(self) -> tuple[Arc, Arc]:
        return tuple(Arc(self.pivot, math.hypot(*_sub(p, self.pivot)),
                         math.atan2(p[1] - self.pivot[1], p[0] - self.pivot[0]), self.sweep)
                     for p in (self.a, self.b))

    @property
    def turned(self) -> tuple[Point, Point]:
        return rotate(self.a, self.pivot, self.sweep), rotate(self.b, self.pivot, self.sweep)

    def boundary(self) -> list[tuple]:
        """``("line", p, q)`` and ``("arc", Arc)`` pieces of the boundary."""
        a2, b2 = self.turned
        arc_a, arc_b = self.arcs
        return [("line", self.a, self.b), ("arc", arc_b), ("line", b2, a2), ("arc", arc_a)]

    def bounds(self) -> tuple[float, float, float, float]:
        return self._bounds

    @cached_property
    def _bounds(self) -> tuple[float, float, float, float]:
        boxes = [arc.bounds() for arc in self.arcs]     # the two segments end on the arcs
        return (min(b[0] for b in boxes), min(b[1] for b in boxes),
                max(b[2] for b in boxes), max(b[3] for b in boxes))

    def contains(self, p: Point) -> bool:
        """Whether ``p`` is in the swept region."""
        P = self.pivot
        ra, rb = math.hypot(*_sub(self.a, P)), math.hypot(*_sub(self.b, P))
        rho = math.hypot(*_sub(p, P))
        if rho < ra - 1e-12 or rho > rb + 1e-12:
            return False
        if rho == 0.0:
            return True
        # the segment's point at distance rho from the pivot: |a + t (b - a) - P| = rho
        ab, pa = _sub(self.b, self.a), _sub(self.a, P)
        A, B, C = _dot(ab, ab), 2.0 * _dot(ab, pa), _dot(pa, pa) - rho * rho
        if A == 0.0:
            t = 0.0
        else:
            sq = math.sqrt(max(B * B - 4 * A * C, 0.0))
            t = min(max((-B + sq) / (2 * A), 0.0), 1.0)    # r grows along the segment: the larger root
        y = (self.a[0] + t * ab[0], self.a[1] + t * ab[1])
        beta = math.atan2(y[1] - P[1], y[0] - P[0])
        return Arc(P, rho, beta, self.sweep).covers(math.atan2(p[1] - P[1], p[0] - P[0]))


def _split_at_foot(pivot: Point, a: Point, b: Point) -> list[tuple[Point, Point]]:
    """``ab`` cut where it comes closest to ``pivot``, each part oriented away from the pivot."""
    ab, pa = _sub(b, a), _sub(a, pivot)
    L2 = _dot(ab, ab)
    t = 0.0 if L2 == 0.0 else -_dot(pa, ab) / L2
    parts = []
    if 0.0 < t < 1.0:
        f = (a[0] + t * ab[0], a[1] + t * ab[1])
        parts = [(f, a), (f, b)]
    elif t <= 0.0:
        parts = [(a, b)]
    else:
        parts = [(b, a)]
    return [(p, q) for p, q in parts if p != q]


def swept_polygon(poly: Polygon, pivot: Point, sweep: float) -> list:
    """The region ``poly`` sweeps turning by ``sweep`` about ``pivot``, as pieces whose union it is.

    A point is swept iff it lies in the polygon at the start or some edge passes over it (the
    first time the turning polygon reaches it, its boundary does), so the pieces are the start
    polygon and each edge's :class:`Swept` (edges cut where they pass closest to the pivot, so
    that the distance grows along each part). Exact for ``|sweep| < 2 pi``.
    """
    if not abs(sweep) < TWO_PI:
        raise ValueError(f"sweep {sweep} rad must be less than a full turn")
    pieces: list = [poly]
    if sweep == 0.0:
        return pieces
    for a, b in poly.edges:
        for p, q in _split_at_foot(pivot, a, b):
            pieces.append(Swept(pivot, p, q, sweep))
    return pieces


def _boundary_distance(p1: tuple, p2: tuple) -> float:
    if p1[0] == "line" and p2[0] == "line":
        return segment_distance(p1[1], p1[2], p2[1], p2[2])
    if p1[0] == "arc" and p2[0] == "line":
        return p1[1].segment_distance(p2[1], p2[2])
    if p1[0] == "line" and p2[0] == "arc":
        return p2[1].segment_distance(p1[1], p1[2])
    raise ValueError("arc-to-arc distances are not needed: obstacles are polygons")


def piece_distance(piece, poly: Polygon) -> float:
    """Distance from a region piece (:class:`Polygon` or :class:`Swept`) to a convex polygon."""
    if isinstance(piece, Polygon):
        return piece.distance(poly)
    if any(piece.contains(v) for v in poly.vertices) or poly.contains(piece.a):
        return 0.0
    return min(_boundary_distance(bp, ("line", c, d)) for bp in piece.boundary() for c, d in poly.edges)


def _bounds_gap(b1, b2) -> float:
    """A lower bound of the distance between two sets from their bounding boxes."""
    dx = max(b2[0] - b1[2], b1[0] - b2[2], 0.0)
    dy = max(b2[1] - b1[3], b1[1] - b2[3], 0.0)
    return math.hypot(dx, dy)


@dataclass
class Region:
    """A union of pieces (:class:`Polygon`, :class:`Swept`); ``label`` says what made it."""

    pieces: list = field(default_factory=list)
    label: str = ""

    def bounds(self) -> tuple[float, float, float, float]:
        boxes = [p.bounds() for p in self.pieces]
        return (min(b[0] for b in boxes), min(b[1] for b in boxes),
                max(b[2] for b in boxes), max(b[3] for b in boxes))

    def contains(self, p: Point) -> bool:
        return any(piece.contains(p) for piece in self.pieces)

    def distance(self, poly: Polygon, below: float = math.inf) -> float:
        """Distance to ``poly`` (0 if they overlap). Pieces whose bounding box is at least
        ``below`` away are skipped: the answer is exact when it is under ``below``."""
        pb = poly.bounds()
        best = math.inf
        for piece in self.pieces:
            if _bounds_gap(piece.bounds(), pb) >= min(best, below):
                continue
            best = min(best, piece_distance(piece, poly))
            if best == 0.0:
                return 0.0
        return best
