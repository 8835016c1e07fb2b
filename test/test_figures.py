"""The figure functions: each writes a PNG and returns a Figure whose axes say what they show.

The move data come from :func:`gravsnake_sim.closed_loop.run_move` (the controller's logic on
the reduced plant, no ROS), so these tests take seconds.
"""

import math

import numpy as np
import pytest

from gravsnake_control.app import figures
from gravsnake_control.robot.description import load_description
from gravsnake_control.laws.law import Gains
from gravsnake_control.laws.lyapunov import domain_level
from gravsnake_control.robot.model import free_link_model
from gravsnake_sim.closed_loop import run_move
from gravsnake_sim.reduced import ReducedDynamics

D = math.pi / 180
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def desc():
    return load_description("prototype")


@pytest.fixture(scope="module")
def move(desc):
    """Experiment 1 on the reduced plant: (trace as figures.MoveTrace, the locked configuration)."""
    q0 = np.array([35 * D, 30 * D])
    plant = ReducedDynamics(desc, dt=1e-3, q0=q0)
    result, tr = run_move(plant, "joint_2", 50 * D, Gains(12.0, 1.2, 0.2))
    a = tr.arrays()
    t, sp = a["t"], a["tilt_setpoint"]
    dsp = np.gradient(sp, t)
    ddsp = np.gradient(dsp, t)
    c = figures.contributions(desc, q0, "joint_2", a["angle"], sp, dsp, ddsp)
    trace = figures.MoveTrace(
        title="Experiment 1 (reduced plant, no ROS)", joint="joint_2", t=t, angle=a["angle"], tilt=a["tilt"],
        target=50 * D, tolerance=1.0 * D, ref_t=t, ref=a["reference"], sp_t=t, sp_position=sp,
        sp_velocity=dsp, sp_acceleration=ddsp, gravity=c["gravity"], inertial=c["inertial"],
        centrifugal=c["centrifugal"], end_t=float(t[-1]), within_t=5.0)
    return trace, q0


def _is_png(path):
    data = path.read_bytes()
    return data[:8] == PNG and len(data) > 10_000


def _legend_texts(ax):
    leg = ax.get_legend()
    assert leg is not None, f"axes '{ax.get_title()}' has no legend"
    return [t.get_text() for t in leg.get_texts()]


def test_contributions_are_the_terms_of_equation_3(desc, move):
    trace, q0 = move
    for k in (10, 500, 2000):
        q = q0.copy()
        q[0] = trace.angle[k]
        m = free_link_model(desc, q, "joint_2")
        th1, dth1, ddth1 = trace.sp_position[k], trace.sp_velocity[k], trace.sp_acceleration[k]
        np.testing.assert_allclose(trace.gravity[k], -m.gi * m.gravity * math.sin(th1) / m.Hii, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(trace.inertial[k], -m.Hi1 * ddth1 / m.Hii, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(trace.centrifugal[k], -m.fi * dth1 ** 2 / m.Hii, rtol=1e-9, atol=1e-12)
        total = trace.gravity[k] + trace.inertial[k] + trace.centrifugal[k]
        np.testing.assert_allclose(total, m.passive_acceleration(th1, dth1, ddth1), rtol=1e-9, atol=1e-12)
    # the paper's observation (Fig. 8c): gravity dominates
    assert np.max(np.abs(trace.gravity)) > 20 * np.max(np.abs(trace.inertial))
    assert np.max(np.abs(trace.gravity)) > 20 * np.max(np.abs(trace.centrifugal))


def test_move_figure(tmp_path, move):
    trace, _ = move
    path = tmp_path / "sub" / "exp1.png"
    fig = figures.move_figure(trace, path)
    assert _is_png(path)
    ax_a, ax_b, ax_c = fig.axes
    assert ax_a.get_ylabel() == "link 2 angle θ2 [deg]"
    assert ax_a.get_title().startswith("(a)")
    assert ax_b.get_ylabel() == "tilt of link 1, θ1 [deg]"
    assert ax_c.get_ylabel() == "contribution to θ2'' [deg/s²]"
    assert ax_c.get_xlabel() == "time since the move started [s]"
    assert "(c) contributions to the acceleration of link 2, eq. (3)" in ax_c.get_title()
    assert {"reference", "link 2 angle (encoder)"} <= set(_legend_texts(ax_a))
    assert any("tolerance" in t for t in _legend_texts(ax_a))
    assert {"tilt setpoint θ1d (law)", "tilt θ1 measured (encoder)"} <= set(_legend_texts(ax_b))
    legend_c = _legend_texts(ax_c)
    assert [t.split()[0] for t in legend_c] == ["gravitational", "inertial", "centrifugal"]
    assert fig._suptitle.get_text() == trace.title
    # the angle is drawn in degrees
    line = [ln for ln in ax_a.get_lines() if ln.get_label() == "link 2 angle (encoder)"][0]
    np.testing.assert_allclose(line.get_ydata(), trace.angle / D)


def test_coefficients_figure(tmp_path, desc):
    path = tmp_path / "fig4.png"
    fig = figures.coefficients_figure(desc, path)
    assert _is_png(path)
    assert len(fig.axes) == 6
    units = [ax.get_ylabel().split()[-1] for ax in fig.axes]
    assert units == ["[1/m]", "[–]", "[–]"] * 2
    assert all(ax.get_xlabel().endswith("[deg]") for ax in fig.axes)
    assert fig.axes[0].get_title() == "link 2 free: gravity  g2/H22"
    assert fig.axes[5].get_title() == "link 3 free: centrifugal coupling  f3/H33"
    assert "Fig. 4" in fig._suptitle.get_text()
    assert _legend_texts(fig.axes[0]) == ["θ3 = 0°", "θ3 = 30°", "θ3 = 90°"]


def test_domain_figure_shows_the_papers_l0(tmp_path):
    p = figures.PAPER_FIG5
    path = tmp_path / "fig5.png"
    fig = figures.domain_figure(p["thf"], p["k1"], p["k2"], p["B"], path, start=(10 * D, 0.0),
                                trajectory=[("a trajectory", np.array([10 * D, 20 * D]), np.array([0.0, 0.1]))])
    assert _is_png(path)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "θ = link angle + α [deg]"
    assert ax.get_ylabel() == "θ' [deg/s]"
    assert "Fig. 5" in ax.get_title()
    l0 = domain_level(p["thf"], p["k1"], p["k2"], p["B"])
    texts = _legend_texts(ax)
    assert f"Ω_l0: V < l0 = {l0:.3f}" in texts and f"{l0:.3f}" == "0.532"    # paper: 0.54
    assert "a trajectory" in texts and any(t.startswith("start [10.0°") for t in texts)
    assert fig.axes[1].get_ylabel().startswith("level sets of the Lyapunov function V (15)")


def test_domain_figure_zooms_on_the_region(tmp_path):
    fig = figures.domain_figure(46.8 * D, 1.2, 0.2, 2.73, tmp_path / "z.png", zoom=True)
    lo, hi = fig.axes[0].get_ylim()
    assert -300 < lo < 0 < hi < 300          # Omega itself reaches +-1000 deg/s


def test_phase_portrait_figure(tmp_path):
    p = figures.PAPER_FIG5
    path = tmp_path / "fig6.png"
    fig = figures.phase_portrait_figure(p["thf"], p["k1"], p["k2"], p["B"], path)
    assert _is_png(path)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "θ = link angle + α [deg]" and ax.get_ylabel() == "θ' [deg/s]"
    assert "Fig. 6" in ax.get_title()
    texts = _legend_texts(ax)
    assert "stable equilibrium (θ = θf + 2mπ/k1)" in texts
    assert "unstable equilibrium [0, 0] (θ = 0: no gravity)" in texts
    assert "trajectories of (12)" in texts


def test_deployment_figure(tmp_path):
    t = np.linspace(0, 10, 200)
    trace = figures.DeploymentTrace(
        title="a deployment", t=t, positions={"joint_2": np.linspace(3.1, 0.9, 200),
                                               "joint_3": np.linspace(-3.1, -1.4, 200)},
        tilt=0.01 * np.sin(t), sp_t=t, sp_position=0.01 * np.sin(t),
        targets={"joint_2": [0.9], "joint_3": [-1.4]}, stages=[(0.0, "→ working")])
    path = tmp_path / "deploy.png"
    fig = figures.deployment_figure(trace, path)
    assert _is_png(path)
    ax_a, ax_b = fig.axes
    assert ax_a.get_ylabel() == "passive joint angle [deg]" and ax_b.get_ylabel() == "tilt θ1 [deg]"
    assert ax_b.get_xlabel() == "time since the deployment started [s]"
    assert _legend_texts(ax_a) == ["θ2 (joint_2)", "θ3 (joint_3)"]


def test_model_figures_writes_fig4_5_6(tmp_path, desc):
    paths = figures.model_figures(desc, tmp_path)
    assert [p.name for p in paths] == ["fig4_modulating_coefficients.png", "fig5_domain_of_convergence.png",
                                       "fig6_phase_portrait.png"]
    assert all(_is_png(p) for p in paths)
