"""Identification of the reduced model (10) plus friction from encoder data (no rclpy).

One passive joint is released at a time, the others stay braked; the tilt makes small smooth
pulses inside the tilt limit, and the released link *hops*: the tilt accelerates it towards one
side (``+s`` for a given direction), then the opposite tilt decelerates it, and the brake catches
it just before it stops. The hops go both ways and sweep a small window about the start
(default +-5 deg), so that:

* gravity ``A sin(angle + offset) sin(theta1)`` changes sign with the tilt while friction
  ``-c sign(v)`` keeps the sign of the motion: within every hop the two separate;
* the hops at different angles of the window give the *shape* of ``sin(angle + offset)``:
  ``A cos(offset)`` and ``A sin(offset)`` separately, hence A and the offset;
* every hop uses one of a few tilt levels spread over one encoder count, the same set at each
  position, so that the tilt encoder's quantisation (0.09 deg, 6 % of 1.5 deg) averages out of A
  and does not bias the offset (which comes from ratios at equal tilts).

The fit (:func:`fit_experiment`) is linear least squares on the *angle*, not on a differentiated
acceleration: from each hop's breakaway, (10) plus friction and the inertial coupling of (3)
integrate twice to::

    angle(t) = a_j + v_j tau + Ac S(t) + As C(t) - c d_j tau^2 / 2 - b P(t) - kappa theta1(t)

with ``tau`` the time since the breakaway, ``S, C`` the double integrals of ``sin(angle)
sin(theta1)`` and ``cos(angle) sin(theta1)`` over the measured angle and the measured tilt (the
servo's actual tilt, so the servo's lag is not in the model), ``P`` the integral of the angle
travelled (viscous), ``kappa = Hi1/Hii`` the inertial coupling of (3) and ``a_j, v_j`` each hop's
angle and speed at its breakaway. Then ``A = hypot(Ac, As)``, ``offset = atan2(As, Ac)``.
Friction comes out as accelerations (``c = coulomb / Hii``, ``b = viscous / Hii``); the torques
use the description's ``Hii``.

Calibration files (:func:`write_calibration`, :func:`load_calibration`) hold the results per joint
and configuration; :func:`calibrated_model` turns them into the ``model(desc, q, joint) -> (A,
alpha, offset)`` callable the controller's core takes.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np
import yaml
from scipy.signal import savgol_filter

from .description import DescriptionError, RobotDescription, perturbed_description  # noqa: F401
from .model import mass_matrix, modulating_coefficients, reduced_parameters

__all__ = [
    "Calibration", "CalibrationError", "CalibrationEntry", "ExcitationPlan", "Experiment",
    "Fit", "IdentifyResult", "calibrated_model", "excitation_plan", "fit_experiment",
    "identify", "load_calibration", "perturbed_description", "run_excitation", "write_calibration",
]

DEG = math.pi / 180.0
FORMAT = "gravsnake-calibration/1"


class CalibrationError(ValueError):
    """A calibration file (or an identification request) is wrong; the message names what."""


def _wrap(x: float) -> float:
    return (x + math.pi) % (2 * math.pi) - math.pi


# --------------------------------------------------------------------------- the excitation
@dataclass(frozen=True)
class ExcitationPlan:
    """The hops of one joint at one configuration.

    Attributes
    ----------
    directions : tuple of int
        +1 / -1 per hop: the side the link is pushed to.
    tilts : tuple of float
        The tilt magnitude of each hop, rad (all within ``tilt_limit``).
    hop : float
        Half a hop, rad: the tilt reverses when the link, pushed, will stop about ``2 hop`` from
        the hop's start (the decelerating half travels about as far as the accelerating one).
    window : float
        The link is braked at once if it gets this far from its start, rad.
    ramp : float
        Duration of every tilt change (quintic, zero rate and acceleration at both ends), s.
    stop_speed : float
        The brake is commanded when the link's speed (drive estimate) towards the hop's side
        falls below this, rad/s.
    hop_timeout : float
        A hop whose link has not travelled ``hop`` after this long (friction too high, or too
        close to a gravity-free direction) is ended: brake, tilt back to 0; s.
    settle : float
        Rest with the brake released, tilt 0, before a hop; and with it engaged after; s.
    tilt_limit : float
        The limit the plan was made for, rad.
    """

    directions: tuple
    tilts: tuple
    hop: float
    window: float
    ramp: float = 0.25
    stop_speed: float = 0.015
    hop_timeout: float = 4.0
    settle: float = 0.1
    tilt_limit: float = 1.5 * DEG

    def validate(self) -> None:
        """Raise :class:`CalibrationError` if the plan breaks a safety rule."""
        if len(self.directions) != len(self.tilts) or not self.directions:
            raise CalibrationError("excitation plan: directions and tilts must be non-empty and of equal length")
        for d in self.directions:
            if d not in (1, -1):
                raise CalibrationError(f"excitation plan: direction {d!r} must be +1 or -1")
        for s in self.tilts:
            if not (math.isfinite(s) and 0 < s <= self.tilt_limit):
                raise CalibrationError(
                    f"excitation plan: tilt {s / DEG:.4f} deg must be in (0, tilt_limit "
                    f"{self.tilt_limit / DEG:.4f} deg]")
        if not (0 < self.hop and 2 * self.hop < self.window):
            raise CalibrationError(
                f"excitation plan: hop {self.hop / DEG:.2f} deg must be > 0 and at most half the window "
                f"{self.window / DEG:.2f} deg")
        pos = np.cumsum(np.asarray(self.directions) * 2 * self.hop)
        if np.max(np.abs(pos)) > self.window / 1.15 + 1e-12:
            raise CalibrationError(
                f"excitation plan: the hops reach {np.max(np.abs(pos)) / DEG:.2f} deg from the start, "
                f"outside the window {self.window / DEG:.2f} deg")


def excitation_plan(tilt_limit: float = 1.5 * DEG, resolution: float = 2 * math.pi / 4000, *,
                    window: float = 15.0 * DEG, hop_length: float = 2.5 * DEG, fraction: float = 0.8,
                    levels: int = 4, sweeps: int = 1, ramp: float = 0.3) -> ExcitationPlan:
    """The default plan: hops walking the window out and back both ways, tilt levels over a count.

    Parameters
    ----------
    tilt_limit : float
        Largest tilt, rad.
    resolution : float
        The tilt encoder's count, rad: the levels are ``fraction x tilt_limit - j res / levels``,
        ``j = 0 .. levels - 1``, so their quantisation errors cancel on average.
    window : float
        Half-width of the window about the start the link stays in, rad. The offset comes from
        the shape of ``sin(angle + offset)`` over the window: its uncertainty falls roughly as
        the window's square; +-15 deg gives about 0.1 deg on the prototype (+-5 deg: 1 deg).
    hop_length : float
        Angle travelled by one hop, rad.
    fraction : float
        Largest tilt level as a fraction of ``tilt_limit`` (0.3 .. 1).
    levels : int
        Number of tilt levels.
    sweeps : int
        Repetitions of the walk (start -> +window -> -window -> start).
    ramp : float
        Duration of every tilt change, s.

    Returns
    -------
    ExcitationPlan
    """
    if not 0.3 <= fraction <= 1.0:
        raise CalibrationError(f"excitation plan: fraction {fraction} must be in [0.3, 1]")
    if not (0 < hop_length and 1.15 * hop_length <= window):
        raise CalibrationError(f"excitation plan: hop_length {hop_length / DEG:.2f} deg must be > 0 and "
                               f"fit in the window {window / DEG:.2f} deg")
    n_out = max(1, int(window / (1.15 * hop_length)))
    dirs = ([1] * n_out + [-1] * (2 * n_out) + [1] * n_out) * int(sweeps)
    top = fraction * tilt_limit
    lv = [top - j * resolution / levels for j in range(levels)]
    tilts = tuple(lv[k % levels] for k in range(len(dirs)))
    plan = ExcitationPlan(tuple(dirs), tilts, 0.5 * hop_length, window, ramp=ramp, tilt_limit=tilt_limit)
    plan.validate()
    return plan


@dataclass
class Experiment:
    """Encoder data of one excitation, sampled at the joint_states rate.

    Attributes
    ----------
    joint : str
        The released joint; ``index`` its index in the joint vector.
    q : ndarray
        The passive configuration at the start (rad), the released joint's start included.
    t, angle, velocity, tilt, tilt_setpoint : ndarray
        Time (s), the joint's encoder angle (rad), its drive velocity estimate (rad/s), the
        measured tilt (joint_1's encoder, rad) and the commanded tilt (rad).
    released : ndarray of bool
        The joint's brake actually released.
    hops : list of (int, int, int)
        ``(first sample, brake-command sample, direction)`` of each hop that moved.
    resolution : float
        The encoders' count, rad.
    description : str
        Name of the robot description.
    notes : list of str
        What did not go to plan (window stops, timeouts).
    """

    joint: str
    index: int
    q: np.ndarray
    t: np.ndarray
    angle: np.ndarray
    velocity: np.ndarray
    tilt: np.ndarray
    tilt_setpoint: np.ndarray
    released: np.ndarray
    hops: list
    resolution: float
    description: str = ""
    notes: list = field(default_factory=list)


def _quintic(p0: float, p1: float, T: float, tau: float) -> tuple[float, float, float]:
    if tau >= T:
        return p1, 0.0, 0.0
    m = max(tau, 0.0) / T
    d = p1 - p0
    return (p0 + d * m**3 * (10 - 15 * m + 6 * m * m),
            d * 30 * m * m * (1 - m) ** 2 / T,
            d * 60 * m * (1 - m) * (1 - 2 * m) / T**2)


def run_excitation(plant, joint: str, plan: ExcitationPlan, *, sample_period: float = 0.002) -> Experiment:
    """Run ``plan`` on a plant (the :class:`~gravsnake_sim.plant.Plant` interface).

    Safety rules kept: every brake engaged and the tilt 0 at the start (else
    :class:`CalibrationError`, nothing moves); only ``joint``'s brake is ever released; every tilt
    setpoint within ``plan.tilt_limit``; the link is braked as soon as it leaves
    ``plan.window`` about its start; at the end the brake is engaged (confirmed) and the tilt is 0.

    Parameters
    ----------
    plant : Plant
        ``command_tilt``, ``command_brakes``, ``step``, ``measure``, ``brake_state``, ``desc``, ``dt``.
    joint : str
        The passive joint to excite.
    plan : ExcitationPlan
    sample_period : float
        Command and sampling period, s (the joint_states rate).

    Returns
    -------
    Experiment
    """
    plan.validate()
    desc = plant.desc
    idx = desc.joint_index(joint)
    if idx == 0:
        raise CalibrationError(f"'{joint}' is the tilt joint, not a passive joint")
    if plan.tilt_limit > min(-desc.links[0].lower, desc.links[0].upper):
        raise CalibrationError("excitation plan: tilt_limit beyond the tilt joint's limits")
    brakes = plant.brake_state()
    if not all(brakes.values()):
        raise CalibrationError(f"excitation of {joint}: every brake must be engaged at the start; "
                               f"released: {', '.join(j for j, e in brakes.items() if not e)}")
    pos, _ = plant.measure()
    if abs(pos[0]) > 2 * desc.encoder.resolution:
        raise CalibrationError(f"excitation of {joint}: the tilt must be 0 at the start, it is {pos[0] / DEG:.3f} deg")
    n = max(1, int(round(sample_period / plant.dt)))
    others = {j: True for j in brakes if j != joint}
    rec = {k: [] for k in ("t", "angle", "velocity", "tilt", "sp", "rel")}
    hops, notes = [], []
    start = float(pos[idx])
    q0 = np.asarray(pos[1:], float).copy()
    state = {"tilt": (0.0, 0.0, 0.0), "brake": True}
    t_ramp = [0.0, 0.0, 0.0, 0.0]   # t0, p0, p1, T

    def ramp_to(p1: float, T: float | None = None) -> None:
        p0 = state["tilt"][0]
        t_ramp[:] = [plant.t, p0, p1, plan.ramp if T is None else T]

    def tick() -> tuple[float, float]:
        p, v, a = _quintic(t_ramp[1], t_ramp[2], t_ramp[3], plant.t - t_ramp[0])
        lim = plan.tilt_limit
        p = min(max(p, -lim), lim)
        state["tilt"] = (p, v, a)
        plant.command_tilt(p, v, a)
        plant.command_brakes({**others, joint: state["brake"]})
        plant.step(n)
        m, vel = plant.measure()
        rec["t"].append(plant.t)
        rec["angle"].append(float(m[idx]))
        rec["velocity"].append(float(vel[idx]))
        rec["tilt"].append(float(m[0]))
        rec["sp"].append(p)
        rec["rel"].append(not plant.brake_state()[joint])
        return float(m[idx]), float(vel[idx])

    def wait(seconds: float) -> None:
        for _ in range(max(1, int(round(seconds / (n * plant.dt))))):
            tick()

    def wait_brake(engaged: bool, timeout: float = 1.0) -> bool:
        t_end = plant.t + timeout
        while plant.t < t_end:
            tick()
            if plant.brake_state()[joint] == engaged:
                return True
        return False

    try:
        for h, (d, s) in enumerate(zip(plan.directions, plan.tilts)):
            state["brake"] = False
            if not wait_brake(False):
                notes.append(f"hop {h}: {joint}'s brake did not release; excitation ended")
                break
            wait(plan.settle)
            first = len(rec["t"])
            hop0 = rec["angle"][-1]
            ramp_to(d * s)
            t0, phase, why = plant.t, "accel", ""
            while True:
                th, v = tick()
                if abs(th - start) >= plan.window and d * (th - start) > 0:
                    why = f"hop {h}: {joint} reached the window's edge ({(th - start) / DEG:+.2f} deg); braked"
                    break
                if phase == "accel":
                    # reverse so that the link stops about 2 hop from the hop's start: the
                    # reversing ramp adds ~ v ramp / 2, the deceleration ~ the distance so far
                    if d * (th - hop0) >= plan.hop - 0.25 * max(d * v, 0.0) * plan.ramp:
                        phase = "decel"
                        ramp_to(-d * s)
                    elif plant.t - t0 > plan.hop_timeout:
                        why = f"hop {h}: {joint} moved {(th - hop0) / DEG:+.2f} deg in {plan.hop_timeout:g} s; ended"
                        break
                elif d * v <= plan.stop_speed:
                    break
            if why:
                notes.append(why)
            elif d * (rec["angle"][-1] - hop0) > 0:
                hops.append((first, len(rec["t"]) - 1, d))
            state["brake"] = True
            if not wait_brake(True):
                raise CalibrationError(f"{joint}'s brake did not engage; tilt returned to 0")
            ramp_to(0.0)
            wait(plan.ramp + plan.settle)
    finally:
        # the safe state, whatever happened: brake engaged, tilt back to 0
        state["brake"] = True
        if abs(state["tilt"][0]) > 0 or t_ramp[2] != 0.0:
            ramp_to(0.0)
        wait_brake(True)
        wait(max(plan.ramp - (plant.t - t_ramp[0]), 0.0) + 0.05)
    a = {k: np.asarray(v) for k, v in rec.items()}
    return Experiment(joint=joint, index=idx, q=q0, t=a["t"], angle=a["angle"], velocity=a["velocity"],
                      tilt=a["tilt"], tilt_setpoint=a["sp"], released=a["rel"].astype(bool), hops=hops,
                      resolution=desc.encoder.resolution, description=desc.name, notes=notes)


# --------------------------------------------------------------------------- the fit
@dataclass
class Fit:
    """Identified reduced model (10) plus friction, one joint at one configuration.

    Accelerations are what (10) identifies; torques are those times the description's ``Hii``.

    Attributes
    ----------
    A, A_std : float
        s^-2.
    offset, offset_std : float
        ``th = angle + offset``, rad.
    alpha : float
        ``offset`` minus the passive angles proximal to the joint (the paper's alpha), rad.
    coulomb_acc, coulomb_acc_std : float
        Coulomb friction as an acceleration (``coulomb / Hii``), rad/s^2.
    viscous_acc, viscous_acc_std : float
        Viscous friction as a rate (``viscous / Hii``), 1/s.
    coupling : tuple of 2 float
        ``Hi1 / Hii`` of (3) (inertial coupling to the tilt's acceleration) as
        ``c0 sin(phi) + c1 cos(phi)``, ``phi`` the joint's angle plus the proximal ones.
    centrifugal : tuple of 4 float
        ``fi / Hii`` of (3) as ``c0 sin phi + c1 cos phi + c2 sin 2phi + c3 cos 2phi``.
    hii : float
        The description's ``Hii`` used for the torques, kg m^2.
    coulomb, coulomb_std, viscous, viscous_std : float
        N m and N m s (with ``hii``).
    residual : float
        RMS of the angle residual, rad.
    samples, hops : int
    tilt_lag, tilt_rms : float
        The servo lag fitted (s) and the measured tilt's rms distance from the tilt used (rad).
    """

    A: float
    A_std: float
    offset: float
    offset_std: float
    alpha: float
    coulomb_acc: float
    coulomb_acc_std: float
    viscous_acc: float
    viscous_acc_std: float
    coupling: tuple
    centrifugal: tuple
    hii: float
    coulomb: float
    coulomb_std: float
    viscous: float
    viscous_std: float
    residual: float
    samples: int
    hops: int
    tilt_lag: float = 0.0
    tilt_rms: float = 0.0


def _cumtrapz(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))
    return out


def _tilt_from_setpoint(t: np.ndarray, setpoint: np.ndarray, measured: np.ndarray,
                        max_lag: float = 0.15) -> tuple[np.ndarray, float, float]:
    """The setpoint delayed by the lag (0 .. ``max_lag``, s) that fits the measured tilt best;
    returns the delayed setpoint, the lag and the rms distance to the measured tilt."""
    best = None
    for lag in np.arange(0.0, max_lag + 1e-9, 0.002):
        est = np.interp(t - lag, t, setpoint, left=setpoint[0])
        rms = float(np.sqrt(np.mean((measured - est) ** 2)))
        if best is None or rms < best[2] - 1e-12:
            best = (est, float(lag), rms)
    return best


def fit_experiment(exp: Experiment, desc: RobotDescription, *, breakaway_counts: float = 2.0,
                   dequantise: float = 0.5, fit_coupling: bool = False,
                   tilt_rate_window: float = 0.08, tilt_source: str = "setpoint",
                   fit_viscous: bool = False) -> Fit:
    """Least squares of the twice-integrated (10) plus friction to the encoder angle.

    Parameters
    ----------
    exp : Experiment
    desc : RobotDescription
        For ``Hii`` (the torques) and the proximal angles (alpha from the offset).
    breakaway_counts : float
        A hop's fit starts where the angle has left its rest count by this many counts (before
        that, static friction holds the link and (10) does not apply).
    dequantise : float
        Counts added to every encoder reading: the encoders floor, so the best estimate of a
        reading is the middle of its count (0.5).
    fit_coupling : bool
        Fit the couplings of (3) to the tilt, inertial ``Hi1/Hii theta1''`` and centrifugal
        ``fi/Hii theta1'^2`` (their coefficients vary with the angle as (5) and (7) say); else 0.
        The tilt ramps make ``fi theta1'^2 / Hii`` a sizeable fraction of the gravity term, and
        its coefficient goes with ``sin(th)`` as gravity's does: left out, it biases the offset;
        fitted, it trades off with gravity (the offset's uncertainty doubles). Default: the
        description's coefficients at the measured angle (:func:`modulating_coefficients`),
        their error (the description's) a small fraction of a small term.
    tilt_rate_window : float
        Window of the Savitzky-Golay derivative of the tilt (zero phase), s.
    tilt_source : {'setpoint', 'measured'}
        The tilt in the regressors. ``'measured'``: joint_1's encoder (0.09 deg counts: a 1.2 deg
        hold is known to +-4 %, and A with it). ``'setpoint'`` (default): the commanded tilt
        delayed by the servo's lag, the lag fitted to the measured tilt (least squares over 0 to
        0.15 s); refused if the measured tilt is then more than 1.5 counts rms from it. Either way
        the tilt the link saw is what the measurement says, not what was asked.
    fit_viscous : bool
        Fit the viscous term; by default it is the description's ``viscous / Hii`` (hops this
        short change its effect by under 1 % of gravity's, and fitted it trades off with A).

    Returns
    -------
    Fit

    Raises
    ------
    CalibrationError
        If there are too few hops or samples for the parameters.
    """
    res = exp.resolution
    th_all = exp.angle + dequantise * res
    t1_meas = exp.tilt + dequantise * res
    tilt_lag, tilt_rms = 0.0, float(np.sqrt(np.mean((t1_meas - exp.tilt_setpoint) ** 2))) if len(exp.t) else 0.0
    if tilt_source == "setpoint":
        t1_all, tilt_lag, tilt_rms = _tilt_from_setpoint(exp.t, exp.tilt_setpoint, t1_meas)
        if tilt_rms > 1.5 * res:
            raise CalibrationError(
                f"identification of {exp.joint}: the measured tilt is {tilt_rms / DEG:.3f} deg rms from the "
                f"delayed setpoint (more than 1.5 counts): the servo does not track; use tilt_source='measured'")
    elif tilt_source == "measured":
        t1_all = t1_meas
    else:
        raise CalibrationError(f"tilt_source '{tilt_source}' must be 'setpoint' or 'measured'")
    dt = float(np.median(np.diff(exp.t))) if len(exp.t) > 1 else 1.0
    win = max(5, 2 * int(round(0.5 * tilt_rate_window / dt)) + 1)
    if len(t1_all) > win:
        w1_all = savgol_filter(t1_all, win, 3, deriv=1, delta=dt)
        a1_all = savgol_filter(t1_all, win, 3, deriv=2, delta=dt)
    else:
        w1_all = np.gradient(t1_all, dt) if len(t1_all) > 1 else np.zeros_like(t1_all)
        a1_all = np.gradient(w1_all, dt) if len(t1_all) > 1 else np.zeros_like(t1_all)
    proximal = float(np.sum(exp.q[: exp.index - 1]))
    segs = []
    for j, (i0, i1, d) in enumerate(exp.hops):
        rest = th_all[i0]
        moved = np.nonzero(np.abs(th_all[i0:i1 + 1] - rest) >= breakaway_counts * res)[0]
        if len(moved) == 0:
            continue
        b = i0 + int(moved[0]) - 1
        sl = slice(b, i1 + 1)
        t = exp.t[sl] - exp.t[b]
        th, s1 = th_all[sl], np.sin(t1_all[sl])
        if len(t) < 20:
            continue
        S = _cumtrapz(_cumtrapz(np.sin(th) * s1, t), t)
        C = _cumtrapz(_cumtrapz(np.cos(th) * s1, t), t)
        P = _cumtrapz(th - th[0], t)
        phi = th + proximal
        w2, acc = w1_all[sl] ** 2, a1_all[sl]
        # (3)'s couplings over the window: Hi1/Hii in {sin phi, cos phi}, fi/Hii in
        # {sin phi, cos phi, sin 2phi, cos 2phi} (paper (5), (7), generalised in model.py)
        K = [_cumtrapz(_cumtrapz(acc * f, t), t) for f in (np.sin(phi), np.cos(phi))]
        K += [_cumtrapz(_cumtrapz(w2 * f, t), t)
              for f in (np.sin(phi), np.cos(phi), np.sin(2 * phi), np.cos(2 * phi))]
        mc = modulating_coefficients(desc, exp.q, exp.index, th)
        Kd = _cumtrapz(_cumtrapz(mc.inertial * acc + mc.centrifugal * w2, t), t)
        segs.append((len(segs), t, th, S, C, P, d, np.array(K).T, Kd))
    nh = len(segs)
    if nh < 2:
        raise CalibrationError(f"identification of {exp.joint}: {nh} usable hops (need at least 2); "
                               f"notes: {'; '.join(exp.notes) or 'none'}")
    ng = 10 if fit_coupling else 4
    npar = ng + 2 * nh
    X = []
    Y = []
    for j, t, th, S, C, P, d, K, Kd in segs:
        blk = np.zeros((len(t), npar))
        blk[:, 0] = S
        blk[:, 1] = C
        blk[:, 2] = -d * 0.5 * t * t
        blk[:, 3] = -P
        if fit_coupling:
            blk[:, 4:10] = -K
        blk[:, ng + 2 * j] = 1.0
        blk[:, ng + 2 * j + 1] = t
        X.append(blk)
        Y.append(th if fit_coupling else th + Kd)
    X, Y = np.vstack(X), np.concatenate(Y)
    q = exp.q
    i = exp.index
    hii = float(mass_matrix(desc, q)[i, i])
    b_fixed = desc.links[i].viscous / hii
    if not fit_viscous:
        Y = Y - b_fixed * X[:, 3]
        X[:, 3] = 0.0
        npar -= 1
    if len(Y) <= npar:
        raise CalibrationError(f"identification of {exp.joint}: {len(Y)} samples for {npar} parameters")
    scale = np.linalg.norm(X, axis=0)
    scale[scale == 0] = 1.0
    p, *_ = np.linalg.lstsq(X / scale, Y, rcond=None)
    p = p / scale
    r = Y - X @ p
    if not fit_viscous:
        p[3] = b_fixed
    dof = len(Y) - npar
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.pinv(X.T @ X)
    Ac, As = p[0], p[1]
    A = math.hypot(Ac, As)
    off = math.atan2(As, Ac)
    if A > 0:
        g = np.array([[Ac / A, As / A], [-As / A**2, Ac / A**2]])   # d(A, off)/d(Ac, As)
        cA = g @ cov[:2, :2] @ g.T
    else:
        cA = np.full((2, 2), math.inf)
    alpha = _wrap(off - float(np.sum(q[: i - 1])))
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return Fit(A=A, A_std=math.sqrt(cA[0, 0]), offset=_wrap(off), offset_std=math.sqrt(cA[1, 1]), alpha=alpha,
               coulomb_acc=float(p[2]), coulomb_acc_std=float(sd[2]),
               viscous_acc=float(p[3]), viscous_acc_std=float(sd[3]),
               coupling=tuple(map(float, p[4:6])) if fit_coupling else (0.0, 0.0),
               centrifugal=tuple(map(float, p[6:10])) if fit_coupling else (0.0,) * 4,
               hii=hii, coulomb=float(p[2]) * hii, coulomb_std=float(sd[2]) * hii,
               viscous=float(p[3]) * hii, viscous_std=float(sd[3]) * hii,
               residual=math.sqrt(float(r @ r) / len(Y)), samples=len(Y), hops=nh,
               tilt_lag=tilt_lag, tilt_rms=tilt_rms)


# --------------------------------------------------------------------------- identify()
@dataclass
class IdentifyResult:
    """One joint's identification: its fits per configuration, and the experiments behind them."""

    joint: str
    description: str
    fits: list            # of (q: ndarray, Fit)
    experiments: list     # of Experiment


def identify(port_or_loop, joint: str, configurations=None, *, plan: ExcitationPlan | None = None,
             desc: RobotDescription | None = None, **fit_kwargs) -> IdentifyResult:
    """Excite ``joint`` and fit (10) plus friction, at the plant's present configuration.

    Parameters
    ----------
    port_or_loop : Plant or ClosedLoop
        A plant (the Plant interface) or a :class:`~gravsnake_sim.closed_loop.ClosedLoop`, whose
        plant is driven directly (the experiment commands an open-loop tilt profile, which the
        controller core cannot; on the robot the sequencer would run it through an action).
    joint : str
        The passive joint.
    configurations : sequence of array_like, optional
        Passive configurations to identify at. Moving the locked joints there is the sequencer's
        job: each must match the plant's present configuration (the locked joints within 0.5 deg),
        else :class:`CalibrationError`. Default: the present one.
    plan : ExcitationPlan, optional
        Default :func:`excitation_plan` for the description's encoder.
    desc : RobotDescription, optional
        The *nominal* description (the controller's); default the plant's. The torques use its Hii.
    **fit_kwargs
        Passed to :func:`fit_experiment`.
    """
    plant = getattr(port_or_loop, "plant", port_or_loop)
    desc = desc or plant.desc
    idx = desc.joint_index(joint)
    plan = plan or excitation_plan(resolution=desc.encoder.resolution)
    q_now = np.asarray(plant.measure()[0][1:], float)
    if configurations is None:
        configurations = [q_now]
    fits, exps = [], []
    for q in configurations:
        q = np.asarray(q, float)
        locked = [k for k in range(desc.n - 1) if k != idx - 1]
        if q.shape != q_now.shape or np.any(np.abs(q[locked] - q_now[locked]) > 0.5 * DEG):
            raise CalibrationError(
                f"identify {joint}: the plant is at {np.degrees(q_now).round(2).tolist()} deg, not at the "
                f"configuration {np.degrees(q).round(2).tolist()} deg (move the locked joints there first)")
        exp = run_excitation(plant, joint, plan)
        fits.append((exp.q.copy(), fit_experiment(exp, desc, **fit_kwargs)))
        exps.append(exp)
    return IdentifyResult(joint, desc.name, fits, exps)


# --------------------------------------------------------------------------- calibration files
@dataclass(frozen=True)
class CalibrationEntry:
    """One identified (joint, configuration): SI units, angles rad."""

    joint: str
    configuration: tuple          # passive angles, rad
    A: float
    A_std: float
    alpha: float
    offset: float
    offset_std: float
    coulomb_acc: float            # rad/s^2 (what (10) identifies)
    coulomb_acc_std: float
    coulomb: float                # N m = coulomb_acc x the description's Hii
    viscous_acc: float            # 1/s
    viscous: float                # N m s
    residual: float               # rad rms
    hii: float                    # kg m^2, the description's, used for the torques


@dataclass
class Calibration:
    """The contents of a calibration file."""

    description: str
    date: str
    entries: list                 # of CalibrationEntry

    def for_joint(self, joint: str) -> list:
        return [e for e in self.entries if e.joint == joint]


_ENTRY_KEYS = ("A", "A_std", "alpha", "offset", "offset_std", "coulomb_acc", "coulomb_acc_std", "coulomb",
               "viscous_acc", "viscous", "residual", "hii")


def _entry_of(joint: str, q, f: Fit) -> CalibrationEntry:
    return CalibrationEntry(joint, tuple(float(x) for x in q), f.A, f.A_std, f.alpha, f.offset, f.offset_std,
                            f.coulomb_acc, f.coulomb_acc_std, f.coulomb, f.viscous_acc, f.viscous,
                            f.residual, f.hii)


def write_calibration(path, results: Sequence[IdentifyResult] | IdentifyResult, *,
                      date: str | None = None) -> Calibration:
    """Write identification results as a calibration YAML file; return what was written.

    The file stores, per joint and configuration, A (s^-2), alpha and offset (rad), Coulomb
    friction both as the identified acceleration ``coulomb_acc`` (rad/s^2) and as the torque
    ``coulomb`` (N m, with the description's ``hii``), viscous likewise, their standard
    deviations and the residual (rad rms).
    """
    if isinstance(results, IdentifyResult):
        results = [results]
    if not results:
        raise CalibrationError("write_calibration: no results")
    names = {r.description for r in results}
    if len(names) != 1:
        raise CalibrationError(f"write_calibration: results of several descriptions {sorted(names)}")
    entries = [_entry_of(r.joint, q, f) for r in results for q, f in r.fits]
    cal = Calibration(names.pop(), date or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                      entries)
    data = {"format": FORMAT, "description": cal.description, "date": cal.date, "joints": {}}
    for e in entries:
        d = {"configuration": [float(x) for x in e.configuration]}
        d.update({k: float(getattr(e, k)) for k in _ENTRY_KEYS})
        data["joints"].setdefault(e.joint, []).append(d)
    Path(path).write_text("# gravsnake calibration: reduced model (10) + friction, identified "
                          "(gravsnake_control.identify). SI units, angles rad.\n"
                          + yaml.safe_dump(data, sort_keys=False))
    return cal


def _num(d: Mapping, key: str, where: str) -> float:
    if key not in d:
        raise CalibrationError(f"{where}: missing '{key}'")
    try:
        v = float(d[key])
    except (TypeError, ValueError):
        raise CalibrationError(f"{where}.{key}: '{d[key]}' is not a number") from None
    if not math.isfinite(v):
        raise CalibrationError(f"{where}.{key}: {v} is not finite")
    return v


def load_calibration(path, desc: RobotDescription | None = None) -> Calibration:
    """Read a calibration file; with ``desc``, check its joints and configurations against it.

    Raises
    ------
    CalibrationError
        Naming the file and the field that is missing, not finite or unknown.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as e:
        raise CalibrationError(f"cannot read calibration '{path}': {e.strerror}") from None
    except yaml.YAMLError as e:
        raise CalibrationError(f"{path}: not valid YAML: {e}") from None
    if not isinstance(data, Mapping):
        raise CalibrationError(f"{path}: the top level must be a mapping")
    if data.get("format") != FORMAT:
        raise CalibrationError(f"{path}: 'format' is {data.get('format')!r}, expected '{FORMAT}'")
    for k in ("description", "date", "joints"):
        if k not in data:
            raise CalibrationError(f"{path}: missing '{k}'")
    if not isinstance(data["joints"], Mapping) or not data["joints"]:
        raise CalibrationError(f"{path}: 'joints' must map joint names to lists of entries")
    entries = []
    for joint, lst in data["joints"].items():
        if desc is not None:
            if joint not in desc.passive_joint_names:
                raise CalibrationError(f"{path}: unknown joint '{joint}'; the passive joints of "
                                       f"'{desc.name}' are {', '.join(desc.passive_joint_names)}")
        if not isinstance(lst, list) or not lst:
            raise CalibrationError(f"{path}: joints.{joint} must be a non-empty list")
        for k, d in enumerate(lst):
            where = f"{path}: joints.{joint}[{k}]"
            if not isinstance(d, Mapping):
                raise CalibrationError(f"{where} must be a mapping")
            if "configuration" not in d:
                raise CalibrationError(f"{where}: missing 'configuration'")
            try:
                q = np.asarray(d["configuration"], float)
            except (TypeError, ValueError):
                raise CalibrationError(f"{where}.configuration: {d['configuration']!r} is not a list of numbers") from None
            if q.ndim != 1 or not np.all(np.isfinite(q)):
                raise CalibrationError(f"{where}.configuration: {d['configuration']!r} must be finite numbers")
            if desc is not None and q.shape != (desc.n - 1,):
                raise CalibrationError(f"{where}.configuration: {q.size} angles, '{desc.name}' has {desc.n - 1} "
                                       f"passive joints")
            vals = {key: _num(d, key, where) for key in _ENTRY_KEYS}
            if vals["A"] <= 0:
                raise CalibrationError(f"{where}.A: {vals['A']} must be > 0")
            entries.append(CalibrationEntry(str(joint), tuple(map(float, q)), **vals))
    return Calibration(str(data["description"]), str(data["date"]), entries)


def calibrated_model(desc: RobotDescription, calibration: Calibration | str | os.PathLike) -> Callable:
    """A ``model(desc, q, joint) -> (A, alpha, offset)`` that uses the calibration.

    The correction of the nearest identified configuration of the joint (nearest in the *locked*
    joints' angles; A and alpha do not depend on the free joint's own) is applied to the
    description's values at ``q``: ``A = A_desc(q) x A_cal / A_desc(q_cal)`` and ``alpha =
    alpha_desc(q) + (alpha_cal - alpha_desc(q_cal))``. This keeps the description's
    configuration dependence and corrects its scale and direction; at an identified
    configuration it returns the identified values. Joints without an entry get the
    description's values.
    """
    cal = calibration if isinstance(calibration, Calibration) else load_calibration(calibration, desc)
    corr: dict[str, list] = {}
    for e in cal.entries:
        i = desc.joint_index(e.joint)
        q = np.asarray(e.configuration, float)
        rp = reduced_parameters(desc, q, e.joint)
        corr.setdefault(e.joint, []).append((i, q, e.A / rp.A, _wrap(e.alpha - rp.alpha)))

    def model(d, q, joint):
        name = d.joint_names[joint] if not isinstance(joint, str) else joint
        A, alpha, offset = reduced_parameters(d, q, joint)
        if name not in corr:
            return type(reduced_parameters(d, q, joint))(A, alpha, offset)
        q = np.asarray(q, float)
        i = corr[name][0][0]
        mask = np.ones(len(q), bool)
        mask[i - 1] = False
        best = min(corr[name], key=lambda c: float(np.sum((c[1][mask] - q[mask]) ** 2)))
        _, _, ratio, dal = best
        return type(reduced_parameters(d, q, joint))(A * ratio, _wrap(alpha + dal), _wrap(offset + dal))

    return model
