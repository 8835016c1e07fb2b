"""The paper's figures, drawn from this project's model and from recorded moves (PNG, Agg).

Each function draws one figure, writes it to ``path`` (a PNG; the folder is created) and
returns the :class:`matplotlib.figure.Figure`. No pyplot state: figures are made with
``matplotlib.figure.Figure`` and rendered by the Agg backend, so this works headless and
from any thread.

* :func:`move_figure`           a move of one link: angle with reference (Fig. 8a/9a), tilt
                                (8b/9b), and the gravitational, inertial and centrifugal
                                contributions of (3) to the link's acceleration (8c).
* :func:`coefficients_figure`   the modulating coefficients of (3) over configuration space (Fig. 4).
* :func:`domain_figure`         V, Omega and the domain of convergence Omega_l0 (Fig. 5).
* :func:`phase_portrait_figure` the closed loop (12) with its equilibria (Fig. 6).
* :func:`deployment_figure`     every passive joint and the tilt over a whole deployment.
* :func:`model_figures`         Fig. 4, 5 and 6 for a description, with the paper's parameters.

Angles are drawn in degrees (``th'`` in deg/s, accelerations in deg/s^2); the model works in
radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from gravsnake_control.units import DEG, TILT_LIMIT

# The paper's Fig. 5 and Fig. 6: k1 = 1, k2 = 1 s, B = 32 s^-2, thf = 30 deg.
PAPER_FIG5 = dict(thf=math.radians(30.0), k1=1.0, k2=1.0, B=32.0)

COLORS = dict(angle="tab:blue", reference="tab:orange", target="0.3", setpoint="tab:red",
              measured="tab:blue", gravity="tab:green", inertial="tab:purple",
              centrifugal="tab:brown", total="black")


def _save(fig: Figure, path) -> Figure:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return fig


@dataclass
class MoveTrace:
    """A recorded move of one link, ready to draw (radians and seconds; t = 0 at the move's start).

    Attributes
    ----------
    title : str
        What the move was, e.g. "Experiment 1, full dynamics: link 2 35 -> 50 deg, law (11)".
    joint : str
        The moving joint (``joint_2``).
    t, angle : ndarray
        joint_states of the moving joint.
    tilt : ndarray
        The measured tilt (joint_1) at the same samples.
    target, tolerance : float
    ref_t, ref : ndarray
        The reference the controller followed (a step or the sigmoid (21)).
    sp_t, sp_position, sp_velocity, sp_acceleration : ndarray
        /tilt/setpoint: theta1d and its first two derivatives.
    gravity, inertial, centrifugal : ndarray
        The three terms of (3) at the setpoint samples, rad/s^2 (see :func:`contributions`).
    tilt_limit : float
    end_t : float or None
        When the move ended (the brake locked), s.
    """

    title: str
    joint: str
    t: np.ndarray
    angle: np.ndarray
    tilt: np.ndarray
    target: float
    tolerance: float
    ref_t: np.ndarray
    ref: np.ndarray
    sp_t: np.ndarray
    sp_position: np.ndarray
    sp_velocity: np.ndarray
    sp_acceleration: np.ndarray
    gravity: np.ndarray
    inertial: np.ndarray
    centrifugal: np.ndarray
    tilt_limit: float = TILT_LIMIT
    end_t: float | None = None
    within_t: float | None = None
    extra: dict = field(default_factory=dict)


def contributions(desc, q, joint: str, angle, theta1, dtheta1, ddtheta1) -> dict[str, np.ndarray]:
    """The three terms of (3) for ``joint`` free, the other passive joints locked at ``q``.

    ``theta_i'' = -(Hi1/Hii) theta1'' - (fi/Hii) theta1'^2 - (gi/Hii) g sin(theta1)``, with
    the coefficients of :func:`gravsnake_control.robot.model.free_link_model` evaluated at every
    sample's angle of the free joint (vectorised: :func:`~gravsnake_control.robot.model.modulating_coefficients`).

    Returns
    -------
    dict
        ``gravity``, ``inertial``, ``centrifugal`` (rad/s^2, each with its sign in (3)) and ``total``.
    """
    from gravsnake_control.robot.model import modulating_coefficients

    angle = np.asarray(angle, dtype=float)
    c = modulating_coefficients(desc, q, joint, angle)
    th1, dth1, ddth1 = (np.asarray(x, dtype=float) for x in (theta1, dtheta1, ddtheta1))
    out = dict(gravity=-c.gravity * desc.gravity * np.sin(th1),
               inertial=-c.inertial * ddth1,
               centrifugal=-c.centrifugal * dth1 ** 2)
    out["total"] = out["gravity"] + out["inertial"] + out["centrifugal"]
    return out


def move_figure(trace: MoveTrace, path) -> Figure:
    """Fig. 8 of the paper for one recorded move: (a) angle, (b) tilt, (c) acceleration terms."""
    fig = Figure(figsize=(9.0, 10.0), layout="constrained")
    ax_a, ax_b, ax_c = fig.subplots(3, 1, sharex=True)
    link = trace.joint.replace("joint_", "link ")
    # (a) angle and reference
    tol = trace.tolerance / DEG
    ax_a.axhspan(trace.target / DEG - tol, trace.target / DEG + tol, color="tab:green", alpha=0.15,
                 label=f"target ± {tol:.1f}° tolerance")
    ax_a.plot(trace.ref_t, trace.ref / DEG, color=COLORS["reference"], lw=1.5, ls="--",
              label="reference")
    ax_a.plot(trace.t, trace.angle / DEG, color=COLORS["angle"], lw=1.6, label=f"{link} angle (encoder)")
    if trace.within_t is not None:
        ax_a.axvline(trace.within_t, color="tab:green", lw=1, ls=":",
                     label=f"within tolerance from {trace.within_t:.1f} s")
    if trace.end_t is not None:
        ax_a.axvline(trace.end_t, color="0.5", lw=1, ls="-.", label=f"brake locked ({trace.end_t:.1f} s)")
    ax_a.set_ylabel(f"{link} angle θ{trace.joint[-1]} [deg]")
    ax_a.set_title(f"(a) {link} angle and reference")
    ax_a.legend(loc="best", fontsize=8)
    ax_a.grid(alpha=0.3)
    # (b) tilt
    lim = trace.tilt_limit / DEG
    ax_b.axhline(lim, color="0.4", lw=1, ls=":", label=f"tilt limit ±{lim:.1f}°")
    ax_b.axhline(-lim, color="0.4", lw=1, ls=":")
    ax_b.plot(trace.sp_t, trace.sp_position / DEG, color=COLORS["setpoint"], lw=1.4,
              label="tilt setpoint θ1d (law)")
    ax_b.plot(trace.t, trace.tilt / DEG, color=COLORS["measured"], lw=1.0, alpha=0.8,
              label="tilt θ1 measured (encoder)")
    ax_b.set_ylabel("tilt of link 1, θ1 [deg]")
    ax_b.set_title("(b) tilt of link 1 (the pseudo input)")
    ax_b.legend(loc="best", fontsize=8)
    ax_b.grid(alpha=0.3)
    # (c) contributions
    ax_c.axhline(0.0, color="0.6", lw=0.8)
    i = trace.joint[-1]
    for name, label in (("gravity", f"gravitational  −(g{i}/H{i}{i}) g sin θ1"),
                        ("inertial", f"inertial  −(H1{i}/H{i}{i}) θ1''"),
                        ("centrifugal", f"centrifugal  −(f{i}/H{i}{i}) θ1'²")):
        y = np.asarray(getattr(trace, name)) / DEG
        peak = float(np.max(np.abs(y))) if y.size else 0.0
        ax_c.plot(trace.sp_t, y, color=COLORS[name], lw=1.5 if name == "gravity" else 1.2,
                  label=f"{label}   (peak {peak:.3g} deg/s²)")
    ax_c.set_ylabel(f"contribution to θ{trace.joint[-1]}'' [deg/s²]")
    ax_c.set_xlabel("time since the move started [s]")
    ax_c.set_title(f"(c) contributions to the acceleration of {link}, eq. (3), along the tilt setpoint")
    ax_c.legend(loc="best", fontsize=8)
    ax_c.grid(alpha=0.3)
    fig.suptitle(trace.title, fontsize=11)
    return _save(fig, path)


def coefficients_figure(desc, path, *, locked_deg: Sequence[float] = (0.0, 30.0, 90.0),
                        title: str | None = None) -> Figure:
    """Fig. 4: the modulating coefficients of (3) as the free link sweeps its range.

    Row 1: link 2 free, link 3 locked at each of ``locked_deg`` (relative to link 2).
    Row 2: link 3 free, link 2 at each of ``locked_deg``. Columns: gravity ``gi/Hii`` (1/m),
    inertial ``Hi1/Hii`` (1) and centrifugal ``fi/Hii`` (1). Arms with more links keep
    joints beyond 3 at 0.
    """
    from gravsnake_control.robot.model import modulating_coefficients

    n_pass = desc.n - 1
    rows = [j for j in desc.passive_joint_names[:2]]
    fig = Figure(figsize=(12.0, 3.8 * len(rows) + 0.6), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(rows), 3))
    sweep = np.radians(np.linspace(-180.0, 180.0, 721))
    what = [("gravity", "gravity  g{i}/H{i}{i}", "[1/m]"),
            ("inertial", "inertial coupling  H1{i}/H{i}{i}", "[–]"),
            ("centrifugal", "centrifugal coupling  f{i}/H{i}{i}", "[–]")]
    styles = ["-", "--", ":", "-."]
    for r, joint in enumerate(rows):
        i = joint[-1]
        other = rows[1 - r] if len(rows) > 1 else None
        for s, lk in enumerate(locked_deg if other else [0.0]):
            q = np.zeros(n_pass)
            if other:
                q[desc.passive_joint_names.index(other)] = math.radians(lk)
            c = modulating_coefficients(desc, q, joint, sweep)
            lab = f"{other.replace('joint_', 'θ')} = {lk:g}°" if other else None
            for col, (name, _, _) in enumerate(what):
                axes[r, col].plot(sweep / DEG, getattr(c, name), ls=styles[s % 4], lw=1.4, label=lab)
        for col, (name, label, unit) in enumerate(what):
            ax = axes[r, col]
            ax.set_title(f"link {i} free: {label.format(i=i)}", fontsize=10)
            ax.set_ylabel(f"{name} coefficient {unit}")
            ax.axhline(0, color="0.6", lw=0.8)
            ax.grid(alpha=0.3)
            ax.set_xticks(np.arange(-180, 181, 90))
            ax.set_xlabel(f"angle of the free joint θ{i} [deg]")
            if other and col == 0:
                ax.legend(fontsize=8, title="locked joint", title_fontsize=8)
    fig.suptitle(title or f"Modulating coefficients of eq. (3) over configuration space ({desc.name}, "
                          f"cf. the paper's Fig. 4)\nθi'' = −(H1i/Hii) θ1'' − (fi/Hii) θ1'² − (gi/Hii) g sin θ1:"
                          f" each coefficient multiplies a different tilt term", fontsize=11)
    return _save(fig, path)


def _trajectories(trajectory) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """A list of ``(label, th, dth)`` (rad, rad/s) or None -> a list of arrays."""
    return [(lab, np.asarray(th), np.asarray(dth)) for lab, th, dth in (trajectory or [])]


TRAJ_COLORS = ("tab:red", "tab:purple", "tab:brown", "tab:pink")


def domain_figure(thf: float, k1: float, k2: float, B: float, path, *, start=None,
                  trajectory=None, title: str | None = None, n: int = 241, zoom: bool = False) -> Figure:
    """Fig. 5: level sets of V (15), Omega, the domain of convergence Omega_l0, and optionally a
    start state ``(th, dth)`` and trajectories, a list of ``(label, th, dth)`` (arrays, rad and
    rad/s; th = link angle + alpha)."""
    from gravsnake_control.laws.lyapunov import lyapunov_map, omega_dth_range

    dth_rng = omega_dth_range(thf, k1, k2)
    trajs = _trajectories(trajectory)
    if zoom:
        # th' from the extent of Omega_l0 (and of the trajectories), not of Omega: with a small
        # k2, Omega is far taller than the region of interest.
        coarse = lyapunov_map(thf, k1, k2, B, n_th=121, n_dth=401, dth_range=dth_rng)
        rows = coarse.dth[coarse.region.any(axis=0)]
        lo, hi = (float(rows.min()), float(rows.max())) if rows.size else dth_rng
        for _, _, dth in trajs:
            lo, hi = min(lo, float(np.min(dth))), max(hi, float(np.max(dth)))
        pad = 0.6 * (hi - lo)
        dth_rng = (max(dth_rng[0], lo - pad), min(dth_rng[1], hi + pad))
    else:
        for _, _, dth in trajs:
            dth_rng = (min(dth_rng[0], float(np.min(dth)) * 1.1), max(dth_rng[1], float(np.max(dth)) * 1.1))
    m = lyapunov_map(thf, k1, k2, B, n_th=n, n_dth=n, dth_range=dth_rng)
    TH, D = np.meshgrid(m.th / DEG, m.dth / DEG, indexing="ij")
    fig = Figure(figsize=(8.5, 6.5), layout="constrained")
    ax = fig.subplots()
    Vm = np.where(m.omega, m.V, np.nan)
    finite = Vm[np.isfinite(Vm)]
    top = float(np.percentile(finite, 95)) if finite.size else 1.0
    levels = m.l0 * 2.0 ** np.arange(-3, 12)            # V = l0 x powers of 2
    levels = np.concatenate([[0.0], levels[levels <= max(top, 2 * m.l0)]])
    ax.contourf(TH, D, (~m.omega).astype(float), levels=[0.5, 1.5], colors=["0.85"])
    cs = ax.contour(TH, D, Vm, levels=levels[1:], cmap="viridis", linewidths=0.9)
    ax.clabel(cs, cs.levels[::2], fmt="%.3g", fontsize=7)
    cb = fig.colorbar(cs, ax=ax)
    cb.set_label("level sets of the Lyapunov function V (15), l0 × 2^n [rad²/s²]")
    ax.contour(TH, D, m.omega.astype(float), levels=[0.5], colors="k", linewidths=1.2)
    ax.contourf(TH, D, m.region.astype(float), levels=[0.5, 1.5], colors=["tab:orange"], alpha=0.35)
    ax.contour(TH, D, m.region.astype(float), levels=[0.5], colors="tab:orange", linewidths=2)
    ax.plot([thf / DEG], [0], marker="*", ms=14, color="gold", mec="k", ls="none")
    ax.plot([0], [0], marker="x", ms=10, color="red", mew=2, ls="none")
    handles = [Line2D([], [], color="k", lw=1.2, label="boundary of Ω: |k1(θf−θ) − k2θ'| ≤ π/2, |θ| ≤ 90°"),
               Line2D([], [], color="0.85", lw=6, label="outside Ω"),
               Line2D([], [], color="tab:orange", lw=6, alpha=0.6, label=f"Ω_l0: V < l0 = {m.l0:.3f}"),
               Line2D([], [], marker="*", ms=12, color="gold", mec="k", ls="none",
                      label=f"target [θf, 0], θf = {thf / DEG:.1f}° (stable)"),
               Line2D([], [], marker="x", ms=9, color="red", mew=2, ls="none", label="[0, 0] (unstable)")]
    for k, ((lab, th, dth), col) in enumerate(zip(trajs, TRAJ_COLORS)):
        style = dict(color=col, lw=2.6 if k == 0 else 1.1, ls="-" if k == 0 else "--", alpha=0.9)
        ax.plot(th / DEG, dth / DEG, **style)
        handles.append(Line2D([], [], label=lab, **style))
    if start is not None:
        ax.plot([start[0] / DEG], [start[1] / DEG], marker="o", ms=8, color="tab:red", mec="k", ls="none")
        handles.append(Line2D([], [], marker="o", ms=8, color="tab:red", mec="k", ls="none",
                              label=f"start [{start[0] / DEG:.1f}°, {start[1] / DEG:.0f}°/s]"))
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.9)
    ax.set_xlabel("θ = link angle + α [deg]")
    ax.set_ylabel("θ' [deg/s]")
    ax.set_xlim(-90, 90)
    ax.grid(alpha=0.3)
    ax.set_title(title or "Domain of convergence (cf. the paper's Fig. 5)", fontsize=11)
    ax.text(0.01, 0.01, f"k1 = {k1:g}, k2 = {k2:g} s, B = A/k = {B:.3g} s⁻², θf = {thf / DEG:.1f}°",
            transform=ax.transAxes, fontsize=8, va="bottom", bbox=dict(fc="white", ec="0.7", alpha=0.9))
    return _save(fig, path)


def phase_portrait_figure(thf: float, k1: float, k2: float, B: float, path, *, trajectory=None,
                          title: str | None = None, dth_max: float | None = None) -> Figure:
    """Fig. 6: the vector field of the closed loop (12) with its equilibria, and optionally
    trajectories, a list of ``(label, th, dth)`` (rad, rad/s)."""
    from gravsnake_control.laws.lyapunov import phase_portrait

    trajs = _trajectories(trajectory)
    if dth_max is None:
        dth_max = 3.0 if not trajs else max(0.2, 1.5 * max(float(np.max(np.abs(d))) for _, _, d in trajs))
    pp = phase_portrait(thf, k1, k2, B, n_th=61, n_dth=61, th_range=(-math.pi / 2, math.pi / 2),
                        dth_range=(-dth_max, dth_max))
    fig = Figure(figsize=(8.5, 6.5), layout="constrained")
    ax = fig.subplots()
    ax.streamplot(pp.th / DEG, pp.dth / DEG, (pp.U / DEG).T, (pp.W / DEG).T, density=1.5,
                  color="tab:blue", linewidth=0.7, arrowsize=0.9)
    ax.axhline(0, color="0.6", lw=0.8)
    marks = {"stable": dict(marker="*", ms=15, color="gold", mec="k"),
             "saddle": dict(marker="s", ms=8, color="tab:red", mec="k"),
             "degenerate-unstable": dict(marker="X", ms=10, color="tab:red", mec="k")}
    names = {"stable": "stable equilibrium (θ = θf + 2mπ/k1)",
             "saddle": "saddle (θ = θf + (2m+1)π/k1)",
             "degenerate-unstable": "unstable equilibrium [0, 0] (θ = 0: no gravity)"}
    handles, seen = [], set()
    for th, kind in pp.equilibria:
        ax.plot([th / DEG], [0], ls="none", **marks[kind], zorder=5)
        if kind not in seen:
            seen.add(kind)
            handles.append(Line2D([], [], ls="none", label=names[kind], **marks[kind]))
    handles.insert(0, Line2D([], [], color="tab:blue", lw=0.7, label="trajectories of (12)"))
    ax.axvline(0, color="tab:red", lw=0.8, ls=":")
    handles.append(Line2D([], [], color="tab:red", lw=0.8, ls=":", label="θ = 0: θ'' = 0 on the whole line"))
    for k, ((lab, th, dth), col) in enumerate(zip(trajs, ("tab:orange", "black") + TRAJ_COLORS)):
        style = dict(color=col, lw=2.8 if k == 0 else 1.1, ls="-" if k == 0 else "--")
        ax.plot(th / DEG, dth / DEG, **style)
        handles.append(Line2D([], [], label=lab, **style))
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.9)
    ax.set_xlim(-90, 90)
    ax.set_ylim(-dth_max / DEG, dth_max / DEG)
    ax.set_xlabel("θ = link angle + α [deg]")
    ax.set_ylabel("θ' [deg/s]")
    ax.set_title(title or "Phase portrait of the closed loop (12) and its equilibria "
                          "(cf. the paper's Fig. 6)", fontsize=11)
    ax.text(0.01, 0.01, f"k1 = {k1:g}, k2 = {k2:g} s, B = A/k = {B:.3g} s⁻², θf = {thf / DEG:.1f}°",
            transform=ax.transAxes, fontsize=8, va="bottom", bbox=dict(fc="white", ec="0.7", alpha=0.9))
    return _save(fig, path)


@dataclass
class DeploymentTrace:
    """Joint angles and tilt over a deployment (t in s from its start)."""

    title: str
    t: np.ndarray
    positions: dict[str, np.ndarray]       # passive joint -> angles, rad
    tilt: np.ndarray                        # measured, rad
    sp_t: np.ndarray
    sp_position: np.ndarray
    targets: dict[str, list[float]] = field(default_factory=dict)   # joint -> targets, rad
    stages: list[tuple[float, str]] = field(default_factory=list)   # (t, label) where a stage starts
    tilt_limit: float = TILT_LIMIT


def deployment_figure(trace: DeploymentTrace, path) -> Figure:
    """Every passive joint and the tilt over a deployment, with its stages marked."""
    fig = Figure(figsize=(10.0, 7.0), layout="constrained")
    ax_a, ax_b = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    for j, (joint, pos) in enumerate(trace.positions.items()):
        line, = ax_a.plot(trace.t, pos / DEG, lw=1.6, label=f"{joint.replace('joint_', 'θ')} ({joint})")
        for tg in trace.targets.get(joint, []):
            ax_a.axhline(tg / DEG, color=line.get_color(), lw=0.8, ls=":")
    for t, label in trace.stages:
        for ax in (ax_a, ax_b):
            ax.axvline(t, color="0.4", lw=1, ls="--")
        ax_a.text(t, 1.0, " " + label, transform=ax_a.get_xaxis_transform(), va="top", fontsize=9)
    ax_a.set_ylabel("passive joint angle [deg]")
    ax_a.set_title("(a) passive joints (dotted: targets); one link moves at a time")
    ax_a.legend(loc="center right", fontsize=8)
    ax_a.grid(alpha=0.3)
    lim = trace.tilt_limit / DEG
    ax_b.axhline(lim, color="0.4", lw=1, ls=":", label=f"tilt limit ±{lim:.1f}°")
    ax_b.axhline(-lim, color="0.4", lw=1, ls=":")
    ax_b.plot(trace.sp_t, trace.sp_position / DEG, color=COLORS["setpoint"], lw=1.2, label="setpoint θ1d")
    ax_b.plot(trace.t, trace.tilt / DEG, color=COLORS["measured"], lw=0.9, alpha=0.8, label="measured θ1")
    ax_b.set_ylabel("tilt θ1 [deg]")
    ax_b.set_xlabel("time since the deployment started [s]")
    ax_b.set_title("(b) tilt of link 1")
    ax_b.legend(loc="upper right", fontsize=8)
    ax_b.grid(alpha=0.3)
    fig.suptitle(trace.title, fontsize=11)
    return _save(fig, path)


def model_figures(desc, out) -> list[Path]:
    """Fig. 4 for ``desc``, and Fig. 5 and Fig. 6 with the paper's parameters; returns the paths."""
    out = Path(out)
    p = PAPER_FIG5
    paths = [out / "fig4_modulating_coefficients.png", out / "fig5_domain_of_convergence.png",
             out / "fig6_phase_portrait.png"]
    coefficients_figure(desc, paths[0])
    domain_figure(p["thf"], p["k1"], p["k2"], p["B"], paths[1],
                  title="Domain of convergence Ω_l0, the paper's case (Fig. 5: paper l0 = 0.54)")
    phase_portrait_figure(p["thf"], p["k1"], p["k2"], p["B"], paths[2],
                          title="Phase portrait of (12) with its equilibria, the paper's case (Fig. 6)")
    return paths
