"""The bound: the shortest rest-to-rest time of one move on the reduced model (10).

Pure Python (numpy). :func:`minimum_time` is computed at a goal's admission
(:func:`minimum_time_of_spec`) and reported by the controller; the fast law
(:mod:`gravsnake_control.laws.fast`) runs close to it.

The bound
---------
On (10), ``th'' = A sin(th) sin(theta1)`` with ``|theta1| <= tilt_limit``, the largest
acceleration towards the target at ``th`` is ``U |sin th|`` with ``U = A sin(tilt_limit)``, the
same magnitude either way. Within a band (sin th does not change sign: gravity cannot move a link
through sin th = 0), with ``G(th) = |int_th0^th |sin x| dx| = |cos th0 - cos th|`` and
``Gf = G(thf)``, full tilt towards the target from rest gives the energy ``w^2 / 2 = U G(th)``
and full braking into rest at thf ``w^2 / 2 = U (Gf - G(th))``. A trajectory that starts and ends
at rest is fastest when its speed is the largest one these two bounds allow at every angle
(``t = int dth / |w|``, and any admissible speed profile lies under both curves), so the minimum
time move accelerates at full tilt up to the curves' crossing, ``G = Gf / 2``, and brakes at full
tilt from there (Pontryagin gives the same bang-bang with one switch).

Its time ``t = int dth / w`` has integrable ``1/sqrt`` singularities at both ends (w = 0 there).
With ``dG = |sin th| dth`` and ``u = sqrt(G)`` (accelerating) or ``u = sqrt(Gf - G)`` (braking),
``dth / w = 2 du / (sqrt(2 U) |sin th|)`` on both arcs, so

    T = sqrt(2 / U) [ int_0^sqrt(Gf/2) du / |sin th_a(u)| + int_0^sqrt(Gf/2) du / |sin th_b(u)| ]

with ``cos th_a = cos th0 - s u^2`` and ``cos th_b = cos thf + s u^2`` (``s`` the sign of
``cos th0 - cos thf``): smooth integrands, no singularity. Swapping th0 and thf swaps the two
integrals: a move and its reverse take the same time. The integrals are taken by tanh-sinh
quadrature in numpy (205 fixed nodes, some 25 us): its nodes crowd towards the ends, where an
end near sin th = 0 makes the integrand steep, and it needs no scipy import (0.5-0.8 s) on the
thread that admits a goal. ``1 - cos^2`` is formed from half-angle sines and cosines, so an end
within micro-radians of sin th = 0 loses no digits.
"""

from __future__ import annotations

import math

import numpy as np

from gravsnake_control.robot.model import reduced_parameters

__all__ = ["check_band", "minimum_time", "minimum_times", "minimum_time_of", "minimum_time_of_spec", "move_time"]

# tanh-sinh nodes and weights on [-1, 1]: x = tanh(pi/2 sinh t), t = k / 32 for |k| <= 102 (the
# end weights are below 1e-16; the integrands are finite at the ends, where x rounds to +-1)
_TS_STEP = 1.0 / 32.0
_TS_T = np.arange(-102, 103) * _TS_STEP
_TS_X = np.tanh(0.5 * np.pi * np.sinh(_TS_T))
_TS_W = _TS_STEP * 0.5 * np.pi * np.cosh(_TS_T) / np.cosh(0.5 * np.pi * np.sinh(_TS_T)) ** 2


def check_band(th0: float, thf: float) -> None:
    """Raise ValueError, naming the angle, if a move from ``th0`` to ``thf`` (the law's coordinate,
    rad) starts, ends or passes at sin th = 0, where gravity can neither start nor stop a link."""
    for name, v in (("th0", th0), ("thf", thf)):
        if abs(math.sin(v)) < 1e-9:
            raise ValueError(f"{name} = {math.degrees(v):.4f} deg is a gravity-free direction "
                             f"(sin th = 0): gravity can neither start nor stop a link there")
    lo, hi = min(th0, thf), max(th0, thf)
    if math.floor(lo / math.pi) != math.floor(hi / math.pi):
        m = math.ceil(lo / math.pi)
        raise ValueError(f"the move from th = {math.degrees(th0):.2f} to {math.degrees(thf):.2f} deg "
                         f"crosses th = {m * 180:g} deg (sin th = 0), where gravity has no torque: "
                         f"no tilt can move a link through it")


def minimum_time(th0: float, thf: float, A: float, tilt_limit: float) -> float:
    """Shortest rest-to-rest time of a move on the reduced model (10) under the tilt limit.

    Parameters
    ----------
    th0, thf : float
        Start and target in the law's coordinate ``th = angle + offset``, rad; in one band
        (no multiple of pi between or at them).
    A : float
        Gravity coefficient of (10), s^-2 (> 0).
    tilt_limit : float
        Largest ``|theta1|``, rad, in (0, pi/2].

    Returns
    -------
    float
        The time of the bang-bang move with one switch at ``G = G(thf) / 2`` (module docstring),
        s; 0 for ``th0 == thf``.

    Raises
    ------
    ValueError
        A non-finite input, ``A <= 0``, a tilt limit outside (0, pi/2], or a move that starts,
        ends or passes at ``sin th = 0``.

    Notes
    -----
    Derivation: with ``U = A sin(tilt_limit)`` the reachable acceleration towards the target is
    ``U |sin th|``. Accelerating at full tilt from rest, ``d(w^2/2)/dth = U |sin th|`` gives
    ``w^2 = 2 U G(th)``, ``G(th) = |cos th0 - cos th|``; braking at full tilt into rest at thf
    gives ``w^2 = 2 U (G(thf) - G(th))``. No admissible trajectory from rest to rest is faster at
    any angle than the smaller of the two, so ``T = int dth / w`` along their lower envelope,
    switching at ``G = G(thf)/2``. Substituting ``u = sqrt(G)`` on the first arc and
    ``u = sqrt(G(thf) - G)`` on the second removes the ``1/sqrt`` end singularities:
    ``dth / w = sqrt(2/U) du / |sin th|``.
    """
    for name, v in (("th0", th0), ("thf", thf), ("A", A), ("tilt_limit", tilt_limit)):
        if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
            raise ValueError(f"{name} = {v!r} is not a finite number")
    if A <= 0:
        raise ValueError(f"A = {A} s^-2 must be > 0 (a link gravity can move)")
    if not 0 < tilt_limit <= 0.5 * math.pi:
        raise ValueError(f"tilt_limit = {tilt_limit} rad must be in (0, pi/2]")
    if th0 == thf:
        return 0.0
    check_band(th0, thf)
    U = A * math.sin(tilt_limit)
    s = math.copysign(1.0, math.cos(th0) - math.cos(thf))
    Gf = abs(2.0 * math.sin(0.5 * (th0 + thf)) * math.sin(0.5 * (thf - th0)))    # |cos th0 - cos thf|
    top = math.sqrt(0.5 * Gf)
    u2 = (0.5 * top * (1.0 + _TS_X)) ** 2          # the nodes on [0, top], squared
    w = 0.5 * top * _TS_W
    # sin^2 th = (1 - cos th)(1 + cos th), with 1 -/+ cos th0 = 2 sin^2 / 2 cos^2 (th0 / 2)
    ia = np.sum(w / np.sqrt((2.0 * math.sin(0.5 * th0) ** 2 + s * u2) * (2.0 * math.cos(0.5 * th0) ** 2 - s * u2)))
    ib = np.sum(w / np.sqrt((2.0 * math.sin(0.5 * thf) ** 2 - s * u2) * (2.0 * math.cos(0.5 * thf) ** 2 + s * u2)))
    return float(math.sqrt(2.0 / U) * (ia + ib))


def minimum_time_of(desc, q, joint: str, target: float, tilt_limit: float) -> float:
    """:func:`minimum_time` of moving ``joint`` from its angle in ``q`` to ``target``.

    Parameters
    ----------
    desc : RobotDescription
    q : sequence of float
        The passive angles (n-1), rad; ``q[i-1]`` is the joint's start.
    joint : str
        The free passive joint.
    target : float
        Its target angle, rad.
    tilt_limit : float
        rad.

    Returns
    -------
    float
        s, with A and the offset of :func:`gravsnake_control.robot.model.reduced_parameters`.
    """
    A, _, off = reduced_parameters(desc, q, joint)
    i = desc.joint_index(joint)
    return minimum_time(float(q[i - 1]) + off, float(target) + off, A, tilt_limit)


def minimum_time_of_spec(spec) -> float:
    """:func:`minimum_time` of an admitted move (its A, start, target and tilt limit), s; NaN where
    there is none (the move starts, ends or passes at sin th = 0)."""
    try:
        return minimum_time(spec.th0, spec.thf, spec.A, spec.tilt_limit)
    except ValueError:
        return math.nan


def move_time(trace_t, tilt_setpoint, arrived_at: float) -> float:
    """A move's time: from its first non-zero tilt setpoint to ``arrived_at`` (the lock command).

    Parameters
    ----------
    trace_t, tilt_setpoint : array_like
        The trace's times (s) and tilt setpoints (rad).
    arrived_at : float
        Time (same clock) at which the move arrived (``move.arrived`` became true), s.

    Returns
    -------
    float
        s; NaN if the setpoint never left 0.
    """
    t = np.asarray(trace_t, float)
    nz = np.nonzero(np.abs(np.asarray(tilt_setpoint, float)) > 0.0)[0]
    if not nz.size:
        return float("nan")
    return float(arrived_at - t[nz[0]])


def minimum_times(th0: float, thf, A: float, tilt_limit: float) -> np.ndarray:
    """:func:`minimum_time` from one start to many targets at once (a planner's edges), s.

    Parameters
    ----------
    th0 : float
        The start, the law's coordinate, rad.
    thf : array_like
        Targets, rad, each in the band of ``th0`` (the caller checks: :func:`check_band`).
    A, tilt_limit : float
        As for :func:`minimum_time` (not checked again).

    Returns
    -------
    numpy.ndarray
        The times, same shape as ``thf``; equal to :func:`minimum_time` to rounding.
    """
    thf = np.asarray(thf, dtype=float)
    U = A * math.sin(tilt_limit)
    d = math.cos(th0) - np.cos(thf)
    s = np.where(d < 0, -1.0, 1.0)[..., None]
    Gf = np.abs(2.0 * np.sin(0.5 * (th0 + thf)) * np.sin(0.5 * (thf - th0)))
    top = np.sqrt(0.5 * Gf)[..., None]
    u2 = (0.5 * top * (1.0 + _TS_X)) ** 2
    w = 0.5 * top * _TS_W
    a0, b0 = 2.0 * math.sin(0.5 * th0) ** 2, 2.0 * math.cos(0.5 * th0) ** 2
    af, bf = (2.0 * np.sin(0.5 * thf) ** 2)[..., None], (2.0 * np.cos(0.5 * thf) ** 2)[..., None]
    with np.errstate(divide="ignore", invalid="ignore"):
        ia = np.sum(w / np.sqrt((a0 + s * u2) * (b0 - s * u2)), axis=-1)
        ib = np.sum(w / np.sqrt((af - s * u2) * (bf + s * u2)), axis=-1)
    return np.where(thf == th0, 0.0, math.sqrt(2.0 / U) * (ia + ib))
