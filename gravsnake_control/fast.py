"""The time-optimal law: bang-bang tilt with one switch on the braking curve, as feedback.

Pure Python, no rclpy. :func:`minimum_time` is the bound of one rest-to-rest move on the reduced
model (10) under the tilt limit; :class:`FastLinkMove` (law ``'fast'``) is a drop-in
:class:`~gravsnake_control.move.LinkMove` that runs close to it and ends with the precise law's
one-count approach; :func:`perturbed_description` makes a plant that is not the controller's
description, for the campaign.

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
``cos th0 - cos thf``): smooth integrands, no singularity, for scipy's ``quad``. Swapping th0 and
thf swaps the two integrals: a move and its reverse take the same time.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from gravsnake_control.law import DesiredTilt
from gravsnake_control.move import SUCCESSFUL, TIMEOUT, MovePhase

__all__ = ["minimum_time", "minimum_time_of", "perturbed_description", "move_time"]


def _check_band(th0: float, thf: float) -> None:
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
    from scipy.integrate import quad

    for name, v in (("th0", th0), ("thf", thf), ("A", A), ("tilt_limit", tilt_limit)):
        if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
            raise ValueError(f"{name} = {v!r} is not a finite number")
    if A <= 0:
        raise ValueError(f"A = {A} s^-2 must be > 0 (a link gravity can move)")
    if not 0 < tilt_limit <= 0.5 * math.pi:
        raise ValueError(f"tilt_limit = {tilt_limit} rad must be in (0, pi/2]")
    if th0 == thf:
        return 0.0
    _check_band(th0, thf)
    U = A * math.sin(tilt_limit)
    c0, cf = math.cos(th0), math.cos(thf)
    s = math.copysign(1.0, c0 - cf)
    Gf = abs(c0 - cf)
    top = math.sqrt(0.5 * Gf)

    def inv_sin(c):
        return 1.0 / math.sqrt(max(1.0 - c * c, 1e-300))

    ia, _ = quad(lambda u: inv_sin(c0 - s * u * u), 0.0, top, epsabs=1e-12, epsrel=1e-10)
    ib, _ = quad(lambda u: inv_sin(cf + s * u * u), 0.0, top, epsabs=1e-12, epsrel=1e-10)
    return math.sqrt(2.0 / U) * (ia + ib)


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
        s, with A and the offset of :func:`gravsnake_control.model.reduced_parameters`.
    """
    from gravsnake_control.model import reduced_parameters
    A, _, off = reduced_parameters(desc, q, joint)
    i = desc.joint_index(joint)
    return minimum_time(float(q[i - 1]) + off, float(target) + off, A, tilt_limit)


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


def perturbed_description(desc, seed: int, mass: float = 0.10, com: float = 0.01):
    """``desc`` with every link's mass scaled by U[1-mass, 1+mass] and its centre of mass moved
    by U[-com, com] m per axis (seeded); the inertia about the centre of mass scales with the
    mass (same shape, different density). A plant that is not the controller's description.
    """
    if not (0 <= mass < 1 and com >= 0):
        raise ValueError(f"mass = {mass} must be in [0, 1) and com = {com} m >= 0")
    rng = np.random.default_rng(seed)
    links = []
    for link in desc.links:
        f = float(rng.uniform(1.0 - mass, 1.0 + mass))
        dc = rng.uniform(-com, com, 3)
        links.append(dataclasses.replace(link, mass=link.mass * f, com=np.asarray(link.com, float) + dc,
                                         inertia=np.asarray(link.inertia, float) * f))
    return dataclasses.replace(desc, links=tuple(links), name=f"{desc.name} (perturbed, seed {seed})")
