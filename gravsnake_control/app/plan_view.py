"""Plan-view figure of a reach in the wing box (PNG, Agg): box, porthole, obstacles, every link's
footprint at each step and every region a move sweeps; ``python -m gravsnake_control.app.plan_view X Y``
plans a reach offline (no ROS) and prints it, with ``--png`` its figure.

No pyplot state (``matplotlib.figure.Figure`` rendered by Agg), as in
:mod:`gravsnake_control.app.figures`. Arcs are drawn from their exact description
(:mod:`gravsnake_control.geometry.plane`), sampled every degree.
"""

from __future__ import annotations

import math
from pathlib import Path
import matplotlib

matplotlib.use("Agg")
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Polygon as PolygonPatch  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from gravsnake_control.robot.description import RobotDescription  # noqa: E402
from gravsnake_control.geometry.plane import Polygon  # noqa: E402
from gravsnake_control.geometry.wing_box import WingBox, footprints, plan_obstacles  # noqa: E402
from gravsnake_control.units import TILT_LIMIT  # noqa: E402

STEP_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink",
               "tab:olive", "tab:cyan")


def outline(piece) -> list[tuple[float, float]]:
    """The boundary of a region piece as a closed list of points (arcs sampled every degree)."""
    if isinstance(piece, Polygon):
        return list(piece.vertices)
    arc_a, arc_b = piece.arcs
    n = max(int(abs(piece.sweep) / math.radians(1.0)), 2)
    along_b = [arc_b.point(arc_b.start + arc_b.sweep * i / n) for i in range(n + 1)]
    back_a = [arc_a.point(arc_a.start + arc_a.sweep * i / n) for i in range(n, -1, -1)]
    return [piece.a] + along_b + back_a      # a -> b, b's arc, the turned segment, a's arc back


def _draw_region(ax, region, color, alpha) -> None:
    for piece in region.pieces:
        ax.add_patch(PolygonPatch(outline(piece), closed=True, facecolor=color, edgecolor="none", alpha=alpha))


def plan_figure(desc: RobotDescription, box: WingBox, plan, path, title: str = "",
                tilt_limit: float = TILT_LIMIT) -> Figure:
    """Draw a :class:`~gravsnake_control.core.reach.ReachPlan` in the box's plan and write a PNG.

    Parameters
    ----------
    desc, box : RobotDescription, WingBox
    plan : ReachPlan
        Its start, steps (sweeps) and final configuration.
    path : str or Path
        The PNG to write (its folder is created).
    title : str, optional
    tilt_limit : float, optional
        rad: obstacles within the arm's height band at this tilt are filled, the others hatched.

    Returns
    -------
    matplotlib.figure.Figure
    """
    x0, x1 = -0.1 - 0.05 * box.length, box.length + 0.05
    fig = Figure(figsize=(8.0, min(max(8.0 * (box.depth + 0.1) / (x1 - x0), 3.0), 12.0) + 0.8))
    ax = fig.add_subplot(1, 1, 1)
    t = box.wall_thickness
    ax.add_patch(Rectangle((0, 0), box.length, box.depth, facecolor="0.97", edgecolor="0.2", lw=1.5))
    y0 = box.porthole_y - box.porthole_width / 2
    ax.add_patch(Rectangle((-t, 0), t, y0, facecolor="0.35", edgecolor="none"))
    ax.add_patch(Rectangle((-t, y0 + box.porthole_width), t, box.depth - y0 - box.porthole_width,
                           facecolor="0.35", edgecolor="none"))
    ax.text(-t - 0.01, y0 - 0.01, "porthole", rotation=90, va="top", ha="right", fontsize=7)
    ax.plot([-t - 0.005] * 2, [y0, y0 + box.porthole_width], color="tab:red", lw=2)
    in_band = {o.name for obs in plan_obstacles(desc, box, tilt_limit, 0.0) for o in obs}
    for ob in box.obstacles:
        w, h = ob.hi[0] - ob.lo[0], ob.hi[1] - ob.lo[1]
        if ob.name in in_band:
            ax.add_patch(Rectangle((ob.lo[0], ob.lo[1]), w, h, facecolor="0.45", edgecolor="0.2", lw=0.8))
            ax.text(ob.lo[0] + w / 2, ob.lo[1] + h / 2, ob.name, fontsize=6, ha="center", va="center",
                    rotation=90 if h > 2 * w else 0, color="white")
        else:            # under or over the arm's height band: drawn, never hit
            ax.add_patch(Rectangle((ob.lo[0], ob.lo[1]), w, h, fill=False, edgecolor="0.6", hatch="//", lw=0.5))
    ax.plot([box.base[0]], [box.base[1]], "k+", ms=10)
    handles = []
    state = plan.start
    for k, step in enumerate(plan.steps):
        color = STEP_COLORS[k % len(STEP_COLORS)]
        for region in step.sweep.links:
            if region.label in step.sweep.moving:
                _draw_region(ax, region, color, 0.18)
        for poly in footprints(desc, box, state.azimuth, state.q):
            ax.add_patch(PolygonPatch(list(poly.vertices), closed=True, fill=False, edgecolor=color, lw=0.8))
        state = state.with_joint(desc, step.joint, step.target)
        h, = ax.plot([], [], color=color, lw=6, alpha=0.4,
                     label=f"{k + 1}: {step.joint} {math.degrees(step.start):.0f} -> "
                           f"{math.degrees(step.target):.0f} deg, {step.time:.1f} s")
        handles.append(h)
    for poly in footprints(desc, box, plan.final.azimuth, plan.final.q):
        ax.add_patch(PolygonPatch(list(poly.vertices), closed=True, facecolor="0.2", alpha=0.35,
                                  edgecolor="black", lw=1.2))
    ax.plot([plan.target[0]], [plan.target[1]], "rx", ms=9, mew=2, label="work point")
    h_final, = ax.plot([], [], color="0.2", lw=6, alpha=0.5, label=f"final, {plan.total_time:.1f} s in all")
    h_out = Rectangle((0, 0), 1, 1, fill=False, edgecolor="0.6", hatch="//", label="obstacle above/below the arm")
    ax.legend(handles=handles + [h_final, h_out], loc="upper right", fontsize=7, framealpha=0.9)
    ax.set_xlim(x0, x1)
    ax.set_ylim(-0.05, box.depth + 0.05)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m), into the box")
    ax.set_ylabel("y (m), along the porthole wall")
    ax.set_title(title or f"{desc.name} in {box.name}: reach ({plan.target[0]:.2f}, {plan.target[1]:.2f}) m",
                 fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return fig


def main(argv=None) -> int:
    """``python -m gravsnake_control.app.plan_view [--box small_wing] [--robot prototype] X Y [HEADING_DEG]``."""
    import argparse
    import sys

    from gravsnake_control.core.reach import ArmState, ReachPlanner
    from gravsnake_control.errors import DescriptionError, ReachRefused
    from gravsnake_control.geometry.wing_box import load_wing_box
    from gravsnake_control.robot.description import load_description
    from gravsnake_control.units import DEG

    ap = argparse.ArgumentParser(prog="python -m gravsnake_control.app.plan_view", description="Plan a reach in a wing box.")
    ap.add_argument("x", type=float, help="work point, m (box frame)")
    ap.add_argument("y", type=float)
    ap.add_argument("heading", type=float, nargs="?", help="tool heading, deg (free if absent)")
    ap.add_argument("--box", default="small_wing", help="wing box: a name in config/wing_boxes/ or a path")
    ap.add_argument("--robot", default="prototype", help="robot description")
    ap.add_argument("--start", default="folded", help="a configuration of the description (azimuth 0)")
    ap.add_argument("--png", help="write the plan view to this PNG")
    args = ap.parse_args(argv)
    try:
        desc, box = load_description(args.robot), load_wing_box(args.box)
        start = ArmState(0.0, tuple(float(v) for v in desc.configuration(args.start)))
        plan = ReachPlanner(desc, box).plan(args.x, args.y, None if args.heading is None else args.heading * DEG,
                                            start)
    except (DescriptionError, ReachRefused) as e:
        print(f"refused: {e}", file=sys.stderr)
        return 1
    print(plan.summary())
    if args.png:
        plan_figure(desc, box, plan, args.png)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
