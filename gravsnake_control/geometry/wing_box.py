"""The wing box and the arm inside it: loader, plan-view kinematics, swept regions, clearance.

Pure Python (no rclpy). A wing box is one YAML file in ``config/wing_boxes/`` (SI units;
conventions in ``docs/wing_box.md``). The arm works in the box's horizontal plane: at tilt 0 the
passive axes are vertical, so every link's C-channel box projects to a rectangle (its footprint)
and a move turns some footprints about a vertical axis:

* a passive move of ``joint_i`` turns links i..n (locked together) about joint i's axis;
* an azimuth turn (every brake engaged, tilt 0) turns the whole arm about the base.

The region each link sweeps is exact (:mod:`gravsnake_control.geometry.plane`: segments and circular
arcs), and :func:`check_moves` names the link and the wall or obstacle a move would hit.

Frames
------
Box frame: x into the box (normal to the porthole wall), y along the porthole wall, z up; the
inside is ``[0, length] x [0, depth] x [0, height]``. The arm's base (where the tilt axis meets
the vertical azimuth axis) sits at ``base``; the arm's base frame is the URDF's ``base_link``
(the ROS world frame of :func:`gravsnake_control.robot.model.forward_kinematics`) turned about z by
``heading + azimuth`` (azimuth positive counter-clockwise seen from above; 0 puts link 1 along
``heading``, +x in the boxes shipped).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from gravsnake_control.robot.description import DescriptionError, RobotDescription, _number, config_dir, read_yaml
from gravsnake_control.robot.model import forward_kinematics, link_box_corners
from gravsnake_control.geometry.plane import Polygon, Region, swept_polygon
from gravsnake_control.errors import Collision, ReachCode, ReachRefused, WingBoxError  # noqa: F401 - this module's errors
from gravsnake_control.units import DEG, TILT_LIMIT

AZIMUTH = "azimuth"            # the joint name of the azimuth turn
DEFAULT_MARGIN = 0.01          # m kept between any link and any wall or obstacle
WALL = 0.2                     # m: thickness given to the walls beyond the inside (only drawn)


# ------------------------------------------------------------------------------- the box
@dataclass(frozen=True)
class Obstacle:
    """A fixed box in the box frame: a wall's slab, a spar cap, a pipe."""

    name: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    @cached_property
    def footprint(self) -> Polygon:
        return Polygon.rectangle(self.lo[0], self.lo[1], self.hi[0], self.hi[1])


@dataclass(frozen=True)
class WingBox:
    """The inside of a wing box, its porthole, the arm's base and the fixed obstacles (m, rad)."""

    name: str
    length: float                 # x, from the porthole wall to the far wall
    depth: float                  # y, along the porthole wall
    height: float                 # z, from the lower to the upper skin
    porthole_width: float         # along y
    porthole_height: float        # along z
    porthole_y: float             # the porthole's centre
    porthole_z: float
    wall_thickness: float         # of the porthole wall, at x in [-wall_thickness, 0]
    base: tuple[float, float, float]
    heading: float                # direction of link 1 at azimuth 0, from +x, rad
    obstacles: tuple[Obstacle, ...] = ()
    source: str = ""

    @property
    def walls(self) -> tuple[Obstacle, ...]:
        """The walls as slabs: far, left (y = depth), right (y = 0), and the porthole wall around
        the porthole (right and left of it, below and above it)."""
        L, D, H, t, W = self.length, self.depth, self.height, self.wall_thickness, WALL
        y0, y1 = self.porthole_y - self.porthole_width / 2, self.porthole_y + self.porthole_width / 2
        z0, z1 = self.porthole_z - self.porthole_height / 2, self.porthole_z + self.porthole_height / 2
        return (
            Obstacle(f"far wall (x = {L:.3f} m)", (L, -W, -W), (L + W, D + W, H + W)),
            Obstacle(f"left wall (y = {D:.3f} m)", (-t, D, -W), (L + W, D + W, H + W)),
            Obstacle("right wall (y = 0)", (-t, -W, -W), (L + W, 0.0, H + W)),
            Obstacle("porthole wall right of the porthole", (-t, -W, -W), (0.0, y0, H + W)),
            Obstacle("porthole wall left of the porthole", (-t, y1, -W), (0.0, D + W, H + W)),
            Obstacle("porthole wall below the porthole", (-t, y0, -W), (0.0, y1, z0)),
            Obstacle("porthole wall above the porthole", (-t, y0, z1), (0.0, y1, H + W)),
        )

    def inside(self, x: float, y: float) -> bool:
        """Whether ``(x, y)`` is inside the box in plan."""
        return 0.0 <= x <= self.length and 0.0 <= y <= self.depth


def wing_box_path(name_or_path: str | os.PathLike) -> Path:
    """``small_wing`` -> ``config/wing_boxes/small_wing.yaml``; paths pass through."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    return config_dir() / "wing_boxes" / f"{p}.yaml"


_KEYS = {"": {"name", "box", "porthole", "base", "obstacles"},
         "box": {"length", "depth", "height"},
         "porthole": {"width", "height", "center", "wall_thickness"},
         "base": {"from_porthole", "heading_deg", "heading"}}


def _section(data: Mapping, key: str, where: str) -> Mapping:
    sec = data.get(key)
    if not isinstance(sec, Mapping):
        raise WingBoxError(f"{where}: missing '{key}' (a mapping)")
    unknown = sorted(set(sec) - _KEYS[key])
    if unknown:
        raise WingBoxError(f"{where}.{key}: unknown key '{unknown[0]}' (known: {', '.join(sorted(_KEYS[key]))})")
    return sec


def _triple(value, where: str, n: int = 3) -> tuple[float, ...]:
    try:
        v = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise WingBoxError(f"{where}: '{value}' is not a list of {n} numbers") from None
    if len(v) != n or not all(math.isfinite(x) for x in v):
        raise WingBoxError(f"{where}: expected {n} finite numbers, got {value!r}")
    return v


def parse_wing_box(data: Mapping, source: str = "<dict>") -> WingBox:
    """Build a :class:`WingBox` from the YAML's mapping.

    Raises
    ------
    WingBoxError
        Naming the key that is missing, unknown or wrong.
    """
    if not isinstance(data, Mapping):
        raise WingBoxError(f"{source}: the top level must be a mapping")
    unknown = sorted(set(data) - _KEYS[""])
    if unknown:
        raise WingBoxError(f"{source}: unknown key '{unknown[0]}' (known: {', '.join(sorted(_KEYS['']))})")
    try:
        box, hole, base = (_section(data, k, source) for k in ("box", "porthole", "base"))
        L, D, H = (_number(box, k, f"{source}: box", positive=True) for k in ("length", "depth", "height"))
        pw = _number(hole, "width", f"{source}: porthole", positive=True)
        ph = _number(hole, "height", f"{source}: porthole", positive=True)
        t = _number(hole, "wall_thickness", f"{source}: porthole", positive=True)
        heading = (math.radians(_number(base, "heading_deg", f"{source}: base")) if "heading_deg" in base
                   else _number(base, "heading", f"{source}: base") if "heading" in base else 0.0)
    except WingBoxError:
        raise
    except DescriptionError as e:
        raise WingBoxError(str(e)) from None
    if "center" not in hole:
        raise WingBoxError(f"{source}: porthole: missing 'center' ([y, z] of the porthole's centre)")
    py, pz = _triple(hole["center"], f"{source}: porthole.center", 2)
    if not (pw / 2 <= py <= D - pw / 2 and ph / 2 <= pz <= H - ph / 2):
        raise WingBoxError(f"{source}: porthole.center: a {pw:g} x {ph:g} m porthole centred at "
                           f"(y, z) = ({py:g}, {pz:g}) m does not lie within the {D:g} x {H:g} m wall")
    if "from_porthole" not in base:
        raise WingBoxError(f"{source}: base: missing 'from_porthole' ([x, y, z] from the porthole's centre)")
    off = _triple(base["from_porthole"], f"{source}: base.from_porthole")
    bxyz = (off[0], py + off[1], pz + off[2])
    if not 0.0 < bxyz[2] < H:
        raise WingBoxError(f"{source}: base.from_porthole: the base at z = {bxyz[2]:g} m is not between the "
                           f"skins (0 and {H:g} m)")
    obstacles, names = [], set()
    for k, od in enumerate(data.get("obstacles") or []):
        where = f"{source}: obstacles[{k}]"
        if not isinstance(od, Mapping):
            raise WingBoxError(f"{where} must be a mapping with name, min, max")
        extra = sorted(set(od) - {"name", "min", "max"})
        if extra:
            raise WingBoxError(f"{where}: unknown key '{extra[0]}' (known: max, min, name)")
        name = str(od.get("name", f"obstacle {k}"))
        if name in names:
            raise WingBoxError(f"{where}.name: '{name}' repeats")
        names.add(name)
        for key in ("min", "max"):
            if key not in od:
                raise WingBoxError(f"{where} ('{name}'): missing '{key}' ([x, y, z] corner)")
        lo, hi = _triple(od["min"], f"{where}.min"), _triple(od["max"], f"{where}.max")
        for ax, a, b in zip("xyz", lo, hi):
            if not a < b:
                raise WingBoxError(f"{where} ('{name}'): min {ax} = {a:g} must be below max {ax} = {b:g}")
        obstacles.append(Obstacle(name, lo, hi))
    return WingBox(name=str(data.get("name", Path(source).stem)), length=L, depth=D, height=H,
                   porthole_width=pw, porthole_height=ph, porthole_y=py, porthole_z=pz, wall_thickness=t,
                   base=bxyz, heading=heading, obstacles=tuple(obstacles), source=source)


def load_wing_box(name_or_path: str | os.PathLike = "small_wing") -> WingBox:
    """Load a wing box by name (``small_wing``, ``large_wing``: ``config/wing_boxes/``) or path.

    Raises
    ------
    WingBoxError
        If the file is missing, is not YAML, or a key is missing, unknown or wrong (named).
    """
    path = wing_box_path(name_or_path)
    return parse_wing_box(read_yaml(path, "wing box", WingBoxError), str(path))


# ------------------------------------------------------------------------- kinematics
def base_transform(box: WingBox, azimuth: float) -> np.ndarray:
    """The arm's base frame (URDF ``base_link``) in the box frame, at ``azimuth`` (rad)."""
    a = box.heading + azimuth
    T = np.eye(4)
    T[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    T[:3, 3] = box.base
    return T


def arm_frames(desc: RobotDescription, box: WingBox, azimuth: float, q: Sequence[float],
               tilt: float = 0.0) -> np.ndarray:
    """DH frames 0..n in the box frame, (n+1, 4, 4): :func:`~gravsnake_control.robot.model.
    forward_kinematics` (the URDF's chain) behind the base's place and the azimuth."""
    return base_transform(box, azimuth) @ forward_kinematics(desc, tilt, q)


def tool_pose(desc: RobotDescription, box: WingBox, azimuth: float, q: Sequence[float]) -> tuple[float, float, float]:
    """``(x, y, heading)`` of the tool point (DH frame n: the tip of the last link, URDF
    ``tool0``) in the box frame at tilt 0; heading is the last link's x axis from +x, rad."""
    T = arm_frames(desc, box, azimuth, q)[-1]
    return float(T[0, 3]), float(T[1, 3]), math.atan2(T[1, 0], T[0, 0])


def joint_pivots(desc: RobotDescription, box: WingBox, azimuth: float, q: Sequence[float]) -> dict[str, tuple]:
    """Plan position of every vertical axis: ``azimuth`` (the base) and each passive joint."""
    T = arm_frames(desc, box, azimuth, q)
    out = {AZIMUTH: (box.base[0], box.base[1])}
    for k, link in enumerate(desc.links[1:], start=1):
        out[link.joint] = (float(T[k][0, 3]), float(T[k][1, 3]))  # joint k+1 turns about z of frame k
    return out


def footprints(desc: RobotDescription, box: WingBox, azimuth: float, q: Sequence[float]) -> list[Polygon]:
    """Each link's C-channel box (``size`` of the description) projected on the box's plan, at
    tilt 0: one rectangle a link, from the same corners as the URDF's visual boxes."""
    T = arm_frames(desc, box, azimuth, q)
    out = []
    for k in range(desc.n):
        c = link_box_corners(desc, k)[[0, 4, 6, 2]]         # the lower face, in DH frame k+1
        w = c @ T[k + 1][:3, :3].T + T[k + 1][:3, 3]
        out.append(Polygon.of(w[:, :2]))
    return out


# --------------------------------------------------------------------------- heights
def reach_bounds(desc: RobotDescription) -> list[float]:
    """Per link, a bound of the horizontal distance of its box from the base, m.

    A box corner ``c`` (DH frame k+1) lies ``(a + cx, cy)`` from joint k in the passive plane
    (x and y of frame k+1 are horizontal at tilt 0); link 1's ``d`` is horizontal too (along Z0).
    """
    out, joint = [], 0.0
    for k, link in enumerate(desc.links):
        far = max(float(np.hypot(*c[:2])) for c in link_box_corners(desc, k) + [link.a, 0, 0])
        out.append(joint + far + (abs(link.d) if k == 0 else 0.0))
        joint += math.hypot(link.a, link.d)
    return out


def _bands(desc: RobotDescription, tilt_limit: float) -> list[float]:
    s, c = math.sin(abs(tilt_limit)), math.cos(tilt_limit)
    return [R * s + link.height / 2 * c for R, link in zip(reach_bounds(desc), desc.links)]


def height_band(desc: RobotDescription, tilt_limit: float) -> float:
    """Half-height of the band the arm occupies about its base height at ``|tilt| <= tilt_limit``.

    A point at distance ``r`` from the tilt axis and ``z`` above the passive plane rises to
    ``r sin(tilt) + z cos(tilt)``: the band is the largest ``R_k sin + h_k/2 cos`` over the links
    (``R_k`` from :func:`reach_bounds`).
    """
    return max(_bands(desc, tilt_limit))


def tilt_allowance(desc: RobotDescription, tilt_limit: float) -> float:
    """How far a footprint's projection moves in plan at ``|tilt| <= tilt_limit``, m:
    ``r (1 - cos) + h/2 sin``, largest over the links (added to the margin of passive moves)."""
    s, c = math.sin(abs(tilt_limit)), math.cos(tilt_limit)
    return max(R * (1 - c) + link.height / 2 * s for R, link in zip(reach_bounds(desc), desc.links))


def plan_obstacles(desc: RobotDescription, box: WingBox, tilt_limit: float, margin: float) -> list[list[Obstacle]]:
    """Per link, the walls and obstacles within its height band (widened by ``margin``).

    Over an obstacle, a point of link k rises at most ``r sin(tilt)`` above the passive plane
    (``r`` its distance from the base: at most the link's reach bound and the obstacle's farthest
    corner), plus the link's half-height: an obstacle whose z-range misses that band cannot be
    hit, whatever the plan view says (a spar cap under the arm, the wall under the porthole).
    """
    s, c = math.sin(abs(tilt_limit)), math.cos(tilt_limit)
    bx, by, bz = box.base
    out = []
    for R, link in zip(reach_bounds(desc), desc.links):
        obs = []
        for o in box.walls + box.obstacles:
            far = max(math.hypot(x - bx, y - by) for x in (o.lo[0], o.hi[0]) for y in (o.lo[1], o.hi[1]))
            half = link.height / 2 * c + min(R, far) * s + margin
            if o.lo[2] < bz + half and o.hi[2] > bz - half:
                obs.append(o)
        out.append(obs)
    return out


def check_height(desc: RobotDescription, box: WingBox, tilt_limit: float, margin: float = DEFAULT_MARGIN) -> float:
    """Raise :class:`ReachRefused` (DOES_NOT_FIT) if the arm's height band, with the sag of the
    tilt, comes within ``margin`` of a skin, or link 1 within ``margin`` of the porthole's lower or
    upper edge where it passes the wall; else return the smallest gap, m."""
    half = height_band(desc, tilt_limit)
    s, c = math.sin(abs(tilt_limit)), math.cos(tilt_limit)
    bx, by, bz = box.base
    r_wall = math.hypot(max(abs(bx), abs(bx + box.wall_thickness)),
                        box.porthole_width / 2 + abs(box.porthole_y - by))
    half1 = desc.links[0].height / 2 * c + r_wall * s        # link 1 in the porthole
    z0, z1 = box.porthole_z - box.porthole_height / 2, box.porthole_z + box.porthole_height / 2
    gaps = [(bz - half, "lower skin (z = 0)", half, desc.name),
            (box.height - bz - half, f"upper skin (z = {box.height:.3f} m)", half, desc.name),
            (bz - half1 - z0, f"porthole's lower edge (z = {z0:.3f} m)", half1, desc.links[0].name),
            (z1 - bz - half1, f"porthole's upper edge (z = {z1:.3f} m)", half1, desc.links[0].name)]
    for gap, edge, h, what in gaps:
        if gap < margin:
            raise ReachRefused(ReachCode.DOES_NOT_FIT, (
                f"{what} spans +-{h * 1000:.0f} mm about the base height {bz:.3f} m at a tilt of "
                f"{tilt_limit / DEG:.2f} deg: {gap * 1000:.0f} mm from the {edge} of '{box.name}', margin "
                f"{margin * 1000:.0f} mm"), obstacle=edge)
    return min(g[0] for g in gaps)


# ----------------------------------------------------------------------------- moves
@dataclass
class Sweep:
    """The region one move sweeps: per link, a :class:`~gravsnake_control.geometry.plane.Region`.

    Attributes
    ----------
    kind : str
        ``"azimuth"`` or ``"passive"``.
    joint : str
        ``azimuth`` or the passive joint.
    start, target : float
        rad.
    pivot : tuple
        The vertical axis it turns about, box frame.
    links : list of Region
        Per link: its footprint (a link that does not move) or the region it sweeps.
    moving : list of str
        The links that move.
    """

    kind: str
    joint: str
    start: float
    target: float
    pivot: tuple
    links: list[Region]
    moving: list[str] = field(default_factory=list)


def sweep_of(desc: RobotDescription, box: WingBox, azimuth: float, q: Sequence[float], joint: str,
             target: float, angle_margin: float = 0.0) -> Sweep:
    """The region each link sweeps when ``joint`` (``azimuth`` or a passive joint) goes from its
    value in ``(azimuth, q)`` to ``target``, the others locked (tilt 0 for an azimuth turn).

    ``angle_margin`` (rad) widens a passive swing at both ends (the joint's tolerance).
    """
    q = [float(x) for x in q]
    polys = footprints(desc, box, azimuth, q)
    pivots = joint_pivots(desc, box, azimuth, q)
    if joint == AZIMUTH:
        first, start, kind, angle_margin = 0, float(azimuth), "azimuth", 0.0
    else:
        first = desc.joint_index(joint)
        if first == 0:
            raise ValueError(f"{joint} is the tilt joint, not a move of the plan view")
        start, kind = q[first - 1], "passive"
    pivot = pivots[joint]
    delta = float(target) - start
    s = 1.0 if delta >= 0 else -1.0
    regions = []
    for k, (link, poly) in enumerate(zip(desc.links, polys)):
        if k < first:
            regions.append(Region([poly], link.name))
        else:
            p0 = poly.turned(pivot, -s * angle_margin) if angle_margin else poly
            regions.append(Region(swept_polygon(p0, pivot, delta + 2 * s * angle_margin), link.name))
    return Sweep(kind, joint, start, float(target), pivot, regions, [l.name for l in desc.links[first:]])


@dataclass(frozen=True)
class Clearance:
    """The smallest distance between a link and a wall/obstacle, m (0 when they meet)."""

    distance: float
    link: str = ""
    obstacle: str = ""


def clearance(regions: Sequence[Region], obstacles: Sequence[Sequence[Obstacle]],
              below: float = math.inf) -> Clearance:
    """The closest (link region, obstacle) pair, ``obstacles[k]`` those of link k
    (:func:`plan_obstacles`); exact when its distance is under ``below``."""
    best = Clearance(math.inf)
    for region, obs in zip(regions, obstacles, strict=True):
        for ob in obs:
            d = region.distance(ob.footprint, min(below, best.distance))
            if d < best.distance:
                best = Clearance(d, region.label, ob.name)
                if d == 0.0:
                    return best
    return best


def configuration_clearance(desc: RobotDescription, box: WingBox, azimuth: float, q: Sequence[float],
                            tilt_limit: float = TILT_LIMIT, margin: float = DEFAULT_MARGIN) -> Clearance:
    """The clearance of the arm standing at ``(azimuth, q)``."""
    regions = [Region([p], l.name) for p, l in zip(footprints(desc, box, azimuth, q), desc.links)]
    return clearance(regions, plan_obstacles(desc, box, tilt_limit, margin))


def _describe(move_kind: str, joint: str, start: float, target: float) -> str:
    what = "the azimuth turn" if move_kind == "azimuth" else f"the move of {joint}"
    return f"{what} {start / DEG:.1f} -> {target / DEG:.1f} deg"


def check_moves(desc: RobotDescription, box: WingBox, q0: Sequence[float], moves: Sequence[tuple[str, float]],
                azimuth: float = 0.0, margin: float = DEFAULT_MARGIN, tilt_limit: float = TILT_LIMIT,
                angle_margin: float = 0.0) -> list[tuple[Sweep, Clearance]]:
    """Check a sequence of moves against the box before anything moves.

    Parameters
    ----------
    desc, box : RobotDescription, WingBox
    q0 : sequence of float
        The passive angles now, rad.
    moves : sequence of (joint, target)
        In order: ``("azimuth", rad)`` or ``(passive joint, rad)`` (e.g. a Deploy's plans:
        ``[(p.joint, p.target) for p in plans]``).
    azimuth : float
        The azimuth now, rad.
    margin : float
        Distance to keep from every wall and obstacle, m. Passive moves add
        :func:`tilt_allowance` (their tilt moves the footprints' projection).
    tilt_limit, angle_margin : float
        rad: the largest tilt; how far a passive swing may run beyond its ends.

    Returns
    -------
    list of (Sweep, Clearance)
        Per move, its swept region and its clearance.

    Raises
    ------
    ReachRefused
        DOES_NOT_FIT if the arm's height band meets a skin.
    Collision
        Naming the move, the link and the wall/obstacle it would come within ``margin`` of (the
        configuration at the start counts as move -1).
    """
    check_height(desc, box, tilt_limit, margin)
    obstacles = plan_obstacles(desc, box, tilt_limit, margin)
    q, az = [float(x) for x in q0], float(azimuth)
    here = configuration_clearance(desc, box, az, q, tilt_limit, margin)
    if here.distance < margin:
        raise Collision(f"the arm at azimuth {az / DEG:.1f} deg, {_angles(desc, q)} is {here.distance * 1000:.0f} "
                        f"mm from the {here.obstacle} ({here.link}), under the margin of {margin * 1000:.0f} mm",
                        here.link, here.obstacle, here.distance, -1)
    out = []
    allowance = tilt_allowance(desc, tilt_limit)
    for k, (joint, target) in enumerate(moves):
        target = float(target)
        if not math.isfinite(target):
            raise ReachRefused(ReachCode.INVALID, f"move {k}: target of {joint} is {target}")
        if joint != AZIMUTH and joint not in desc.passive_joint_names:
            raise ReachRefused(ReachCode.INVALID, f"move {k}: unknown joint '{joint}'; moves are 'azimuth' or "
                               f"{', '.join(desc.passive_joint_names)}")
        sw = sweep_of(desc, box, az, q, joint, target, 0.0 if joint == AZIMUTH else angle_margin)
        need = margin + (0.0 if joint == AZIMUTH else allowance)
        c = clearance(sw.links, obstacles)
        if c.distance < need:
            raise Collision(f"{_describe(sw.kind, joint, sw.start, target)} (move {k}) brings {c.link} "
                            f"{c.distance * 1000:.0f} mm from the {c.obstacle} (margin {need * 1000:.0f} mm)",
                            c.link, c.obstacle, c.distance, k)
        out.append((sw, c))
        if joint == AZIMUTH:
            az = target
        else:
            q[desc.joint_index(joint) - 1] = target
    return out


def _angles(desc: RobotDescription, q: Sequence[float]) -> str:
    return ", ".join(f"{j} {x / DEG:.1f} deg" for j, x in zip(desc.passive_joint_names, q))
