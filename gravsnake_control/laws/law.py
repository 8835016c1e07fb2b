"""The control laws of Roy and Asada for one free (unbraked) passive link.

Everything here is about the reduced model of the free link, (10) in the paper::

    th'' = A sin(th) sin(theta1)

where ``th = th2 + alpha`` is the link angle measured from the gravity-free direction and
``theta1`` the tilt of link 1, treated as a pseudo input.  The laws are

* (11), step reference::

      sin(theta1) = sin(k1 (thf - th) - k2 th') sin(th) / k

* (22), sigmoidal reference (21)::

      sin(theta1) = sin(k1 (thref(t) - th) - k2 th') sin(th) / k

Both are written as one law with a reference ``ref`` (``ref = thf`` gives (11)).  ``psi`` is the
argument of the outer sine, ``psi = k1 (ref - th) - k2 th'``.

:func:`law_psi` and :func:`tilt_sine` are the law's formula, the one place it is written; every
other function here and the Lyapunov tools call them.

The scalar functions (:func:`tilt_command`, :func:`desired_tilt`, :func:`desired_tilt_at`,
:func:`sigmoid_reference` with a float ``t``) use only the ``math`` module so that the controller
can call them on every ``joint_states`` message.  Array work (references over many times, batch
simulation) uses numpy.

SI units and radians throughout: angles in rad, rates in rad/s, ``A`` in s^-2, ``k2`` and ``tf1``
in s.  This module never imports rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from gravsnake_control.errors import GainError  # noqa: F401 - this module's errors

__all__ = [
    "GainError",
    "Gains",
    "DesiredTilt",
    "SimResult",
    "sigmoid_reference",
    "law_psi",
    "rate_of_psi",
    "tilt_sine",
    "tilt_command",
    "desired_tilt",
    "desired_tilt_at",
    "max_tilt_bound",
    "clip_tilt",
    "clip_desired_tilt",
    "convergence_time",
    "closed_loop_rhs",
    "simulate_reduced",
    "simulate_reduced_scalar",
]


# ---------------------------------------------------------------------------------------------
# Gains
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Gains:
    """Gains of the laws (11) and (22).

    Parameters
    ----------
    k : float
        Scale factor, ``k >= 1``.  ``|sin(theta1)| <= 1/k`` always, so ``k`` bounds the tilt
        (see :func:`max_tilt_bound`).
    k1 : float
        Stiffness gain (1/1, the spring is ``k1/k``), ``k1 > 0``.
    k2 : float
        Damping gain in s (the damper is ``k2/k``), ``k2 > 0``.
    tf1 : float, optional
        Duration of the sigmoidal reference (21) in s, ``tf1 >= 0``.  ``tf1 = 0`` (the default)
        means a step reference, i.e. law (11).

    Notes
    -----
    The dataclass does not check its values on construction; call :meth:`validate`.
    """

    k: float
    k1: float
    k2: float
    tf1: float = 0.0

    def validate(self) -> "Gains":
        """Check the ranges; return ``self`` so that calls can be chained.

        Returns
        -------
        Gains
            ``self``, unchanged.

        Raises
        ------
        GainError
            If a value is not finite, ``k < 1``, ``k1 <= 0``, ``k2 <= 0`` or ``tf1 < 0``.  The
            message names the parameter, its value and what it must be.
        """
        for name in ("k", "k1", "k2", "tf1"):
            value = getattr(self, name)
            try:
                ok = math.isfinite(value)
            except TypeError:
                raise GainError(name, value, "must be a real number") from None
            if not ok:
                raise GainError(name, value, "must be finite")
        if self.k < 1.0:
            raise GainError("k", self.k, "must be at least 1")
        if self.k1 <= 0.0:
            raise GainError("k1", self.k1, "must be greater than 0")
        if self.k2 <= 0.0:
            raise GainError("k2", self.k2, "must be greater than 0")
        if self.tf1 < 0.0:
            raise GainError("tf1", self.tf1, "must be at least 0 (0 means a step reference)")
        return self

    @property
    def is_step(self) -> bool:
        """True when the reference is a step (law (11)), i.e. ``tf1 == 0``."""
        return self.tf1 == 0.0


#: The gains of law (11) where a goal or a command gives none: the paper's experiment 1 (Sec. IV,
#: k = 12, k1 = 1.2, k2 = 0.2 s), which the prototype's moves are tuned around. The controller's,
#: the sequencer's and the identification's defaults and the CLI's are these.
DEFAULT_GAINS = Gains(k=12.0, k1=1.2, k2=0.2)


# ---------------------------------------------------------------------------------------------
# Reference (21)
# ---------------------------------------------------------------------------------------------


def _sigmoid_scalar(t: float, th0: float, thf: float, tf1: float) -> tuple[float, float, float]:
    if tf1 <= 0.0:
        return (thf if t >= 0.0 else th0), 0.0, 0.0
    if t <= 0.0:
        return th0, 0.0, 0.0
    if t >= tf1:
        return thf, 0.0, 0.0
    mu = t / tf1
    mu2 = mu * mu
    d = thf - th0
    s = mu2 * mu * (10.0 + mu * (-15.0 + 6.0 * mu))
    ds = 30.0 * mu2 * (1.0 - mu) * (1.0 - mu) / tf1
    dds = 60.0 * mu * (1.0 - mu) * (1.0 - 2.0 * mu) / (tf1 * tf1)
    return th0 + s * d, ds * d, dds * d


def _sigmoid_position(mu, th0, thf):
    """``thref`` of (21) at ``mu = t/tf1`` in [0, 1], in array arithmetic (``mu**3``).

    The scalar path (:func:`_sigmoid_scalar`) multiplies ``mu`` out instead; the two differ in
    the last digit, so each keeps its own form.
    """
    return th0 + mu**3 * (10.0 + mu * (-15.0 + 6.0 * mu)) * (thf - th0)


def sigmoid_reference(t, th0: float, thf: float, tf1: float):
    """Sigmoidal reference (21) and its first two time derivatives.

    ``thref(t) = th0 + (10 mu^3 - 15 mu^4 + 6 mu^5)(thf - th0)`` with ``mu = t/tf1`` for
    ``0 <= t <= tf1``; ``thf`` for ``t >= tf1``; ``th0`` for ``t < 0``.  With ``tf1 == 0`` the
    reference is a step at ``t = 0`` (law (11)) and both derivatives are 0.

    Parameters
    ----------
    t : float or array_like
        Time since the start of the move, s.  A Python float/int takes a numpy-free path.
    th0 : float
        Start angle, rad.
    thf : float
        Target angle, rad.
    tf1 : float
        Duration of the move, s; 0 for a step.

    Returns
    -------
    ref, dref, ddref : float or ndarray
        ``thref``, ``thref'`` (rad/s) and ``thref''`` (rad/s^2), the shape of ``t``.

    Notes
    -----
    The quintic has zero velocity and acceleration at both ends, so ``thref`` is C2.
    """
    if isinstance(t, (float, int)):
        return _sigmoid_scalar(float(t), th0, thf, tf1)
    t = np.asarray(t, dtype=float)
    if tf1 <= 0.0:
        ref = np.where(t >= 0.0, thf, th0).astype(float)
        zero = np.zeros_like(t)
        return ref, zero, zero.copy()
    mu = np.clip(t / tf1, 0.0, 1.0)
    d = thf - th0
    ds = 30.0 * mu**2 * (1.0 - mu) ** 2 / tf1
    dds = 60.0 * mu * (1.0 - mu) * (1.0 - 2.0 * mu) / tf1**2
    return _sigmoid_position(mu, th0, thf), ds * d, dds * d


# ---------------------------------------------------------------------------------------------
# The laws (11) / (22) and the desired tilt for the servo's feed-forward
# ---------------------------------------------------------------------------------------------


def law_psi(th, dth, ref, k1, k2):
    """The argument of the law's outer sine, ``psi = k1 (ref - th) - k2 th'``.

    Parameters
    ----------
    th : float or ndarray
        Link angle, rad.
    dth : float or ndarray
        Link rate, rad/s.
    ref : float or ndarray
        Reference: ``thf`` for (11), ``thref(t)`` for (22), rad.
    k1, k2 : float
        Stiffness and damping gains (``k2`` in s).

    Returns
    -------
    float or ndarray
        ``psi``, rad, the broadcast shape of the inputs.
    """
    return k1 * (ref - th) - k2 * dth


def rate_of_psi(th, psi, ref, k1, k2):
    """The link rate at which :func:`law_psi` takes the value ``psi``: its inverse in ``th'``.

    Parameters
    ----------
    th : float or ndarray
        Link angle, rad.
    psi : float or ndarray
        Value of ``psi``, rad.
    ref : float or ndarray
        Reference, rad.
    k1, k2 : float
        Law gains.

    Returns
    -------
    float or ndarray
        ``th' = (k1 (ref - th) - psi) / k2``, rad/s.
    """
    return (k1 * (ref - th) - psi) / k2


def tilt_sine(psi, th, k, sin=math.sin):
    """``sin(theta1)`` the law asks for: ``sin(psi) sin(th) / k`` (laws (11), (20), (22)).

    Parameters
    ----------
    psi : float or ndarray
        The law's argument (:func:`law_psi`), rad.
    th : float or ndarray
        Link angle, rad.
    k : float
        Scale factor, ``k >= 1``.
    sin : callable, optional
        The sine to use: ``math.sin`` (the default) for floats, ``np.sin`` for arrays. The
        caller chooses, so that a scalar path and an array path each keep their own sine.

    Returns
    -------
    float or ndarray
        ``sin(theta1)``, in ``[-1/k, 1/k]``.
    """
    return sin(psi) * sin(th) / k


def tilt_command(th: float, dth: float, ref: float, gains: Gains) -> float:
    """The law (11)/(22): ``sin(theta1) = sin(k1 (ref - th) - k2 th') sin(th) / k``.

    Parameters
    ----------
    th : float
        Link angle ``th = th2 + alpha``, rad.
    dth : float
        Link rate ``th'``, rad/s.
    ref : float
        Reference: ``thf`` for (11), ``thref(t)`` for (22), rad.
    gains : Gains
        ``k``, ``k1``, ``k2`` (``tf1`` is not used here).

    Returns
    -------
    float
        ``sin(theta1)``, in ``[-1/k, 1/k]``.  The tilt is ``asin`` of it
        (:func:`desired_tilt` gives the angle and its derivatives).
    """
    return tilt_sine(law_psi(th, dth, ref, gains.k1, gains.k2), th, gains.k)


class DesiredTilt(NamedTuple):
    """Desired tilt of link 1 and its time derivatives, for the tilt servo (23).

    Attributes
    ----------
    theta1d : float
        Desired tilt, rad.
    dtheta1d : float
        Its first time derivative, rad/s.
    ddtheta1d : float
        Its second time derivative, rad/s^2.
    """

    theta1d: float
    dtheta1d: float
    ddtheta1d: float


def desired_tilt(
    th: float,
    dth: float,
    ref: float,
    gains: Gains,
    A: float,
    dref: float = 0.0,
    ddref: float = 0.0,
) -> DesiredTilt:
    """Desired tilt ``theta1d = asin(sin(psi) sin(th) / k)`` and its two time derivatives.

    The derivatives are taken analytically along the reduced model (10) with the tilt equal
    to its desired value, ``th'' = A sin(th) sin(theta1d)`` and
    ``th''' = A (cos(th) th' sin(theta1d) + sin(th) d/dt sin(theta1d))``, and with the
    reference's own derivatives ``dref``, ``ddref``.  No differencing.

    Parameters
    ----------
    th : float
        Link angle, rad.
    dth : float
        Link rate, rad/s.
    ref : float
        Reference ``thf`` or ``thref(t)``, rad.
    gains : Gains
        ``k``, ``k1``, ``k2``.
    A : float
        Gravity coefficient of (10), s^-2.
    dref, ddref : float, optional
        ``thref'`` and ``thref''`` (0 for a step reference).

    Returns
    -------
    DesiredTilt
        ``(theta1d, dtheta1d, ddtheta1d)`` in rad, rad/s, rad/s^2.

    Notes
    -----
    With ``s = sin(theta1d)``: ``theta1d' = s'/c`` and ``theta1d'' = s''/c + s s'^2/c^3``,
    ``c = sqrt(1 - s^2) >= sqrt(1 - 1/k^2)``, which is 0 only for ``k = 1`` at the extreme
    tilt.  Pure Python floats; a few microseconds per call.
    """
    k = gains.k
    k1 = gains.k1
    k2 = gains.k2
    psi = law_psi(th, dth, ref, k1, k2)
    s = tilt_sine(psi, th, k)
    sp = math.sin(psi)
    cp = math.cos(psi)
    st = math.sin(th)
    ct = math.cos(th)
    ddth = A * st * s
    dpsi = k1 * (dref - dth) - k2 * ddth
    ds = (cp * dpsi * st + sp * ct * dth) / k
    dddth = A * (ct * dth * s + st * ds)
    ddpsi = k1 * (ddref - ddth) - k2 * dddth
    dds = (
        (cp * ddpsi - sp * dpsi * dpsi) * st
        + 2.0 * cp * dpsi * ct * dth
        + sp * (ct * ddth - st * dth * dth)
    ) / k
    c2 = 1.0 - s * s
    c = math.sqrt(c2) if c2 > 0.0 else 0.0
    if c == 0.0:  # k == 1 at the extreme tilt: theta1d = +-pi/2, derivatives undefined
        return DesiredTilt(math.copysign(0.5 * math.pi, s), 0.0, 0.0)
    dth1 = ds / c
    ddth1 = dds / c + s * ds * ds / (c2 * c)
    return DesiredTilt(math.asin(s), dth1, ddth1)


def desired_tilt_at(
    t: float,
    th: float,
    dth: float,
    th0: float,
    thf: float,
    gains: Gains,
    A: float,
) -> DesiredTilt:
    """Desired tilt at time ``t`` of a move ``th0 -> thf``: reference (21) then the law.

    This is the whole per-message computation of the controller: ``thref(t)`` with its
    derivatives (a step if ``gains.tf1 == 0``), then :func:`desired_tilt`.

    Parameters
    ----------
    t : float
        Time since the start of the move, s.
    th, dth : float
        Link angle (rad) and rate (rad/s).
    th0, thf : float
        Start and target of the move, rad.
    gains : Gains
        ``k``, ``k1``, ``k2``, ``tf1``.
    A : float
        Gravity coefficient of (10), s^-2.

    Returns
    -------
    DesiredTilt
        ``(theta1d, dtheta1d, ddtheta1d)``.
    """
    ref, dref, ddref = _sigmoid_scalar(t, th0, thf, gains.tf1)
    return desired_tilt(th, dth, ref, gains, A, dref, ddref)


# ---------------------------------------------------------------------------------------------
# Tilt limits
# ---------------------------------------------------------------------------------------------


def max_tilt_bound(k: float) -> float:
    """The largest tilt the law can ever ask for, ``asin(1/k)``.

    Parameters
    ----------
    k : float
        Scale factor, ``k >= 1``.

    Returns
    -------
    float
        ``asin(1/k)`` in rad (``pi/2`` for ``k = 1``).

    Raises
    ------
    GainError
        If ``k < 1`` or not finite.
    """
    if not math.isfinite(k):
        raise GainError("k", k, "must be finite")
    if k < 1.0:
        raise GainError("k", k, "must be at least 1")
    return math.asin(1.0 / k)


def clip_tilt(theta1: float, limit: float) -> float:
    """Clip a tilt to ``[-limit, limit]``.

    Parameters
    ----------
    theta1 : float
        Tilt, rad.
    limit : float
        Largest allowed ``|theta1|``, rad, ``>= 0``.

    Returns
    -------
    float
        The clipped tilt.
    """
    if theta1 > limit:
        return limit
    if theta1 < -limit:
        return -limit
    return theta1


def clip_desired_tilt(desired: DesiredTilt, limit: float) -> tuple[DesiredTilt, bool]:
    """Clip a desired tilt to ``[-limit, limit]``, zeroing its derivatives when it saturates.

    Parameters
    ----------
    desired : DesiredTilt
        Output of :func:`desired_tilt`.
    limit : float
        Largest allowed ``|theta1d|``, rad.

    Returns
    -------
    desired : DesiredTilt
        Unchanged if within the limit; otherwise ``(+-limit, 0, 0)`` (a held tilt has no
        feed-forward).
    saturated : bool
        True if it was clipped.
    """
    th1 = desired.theta1d
    if -limit <= th1 <= limit:
        return desired, False
    return DesiredTilt(limit if th1 > 0.0 else -limit, 0.0, 0.0), True


# ---------------------------------------------------------------------------------------------
# Time scale of the closed loop
# ---------------------------------------------------------------------------------------------


def convergence_time(thf: float, gains: Gains, A: float, time_constants: float, *,
                     shortest: float = 0.0, longest: float = 120.0,
                     no_gravity: float | None = None) -> float:
    """About ``time_constants`` time constants of the slowest mode of the linearisation (13).

    Near the target the closed loop is ``e'' + c k2 e' + c k1 e = 0`` with
    ``c = A sin^2(thf) / k``; its slowest mode decays at ``sigma`` (half the damping when the
    roots are complex, the smaller real root otherwise).

    Parameters
    ----------
    thf : float
        Target, rad.
    gains : Gains
        ``k``, ``k1``, ``k2``.
    A : float
        Gravity coefficient of (10), s^-2.
    time_constants : float
        How many time constants ``1/sigma``.
    shortest, longest : float, optional
        Bounds of the answer, s. A rate under 1e-3 1/s counts as 1e-3.
    no_gravity : float, optional
        The answer where ``c <= 0`` (no spring at the target); default ``longest``.

    Returns
    -------
    float
        ``time_constants / sigma`` within ``[shortest, longest]``, s.
    """
    c = A * math.sin(thf) ** 2 / gains.k
    if c <= 0:
        return longest if no_gravity is None else no_gravity
    a, b = c * gains.k2, c * gains.k1  # s^2 + a s + b
    disc = a * a - 4.0 * b
    sigma = 0.5 * a if disc < 0 else 0.5 * (a - math.sqrt(disc))
    return min(max(time_constants / max(sigma, 1e-3), shortest), longest)


# ---------------------------------------------------------------------------------------------
# Closed-loop simulation of the reduced model
# ---------------------------------------------------------------------------------------------


class SimResult(NamedTuple):
    """Trajectory of the reduced closed loop.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Sample times, s (``t[0] = 0``).
    th : ndarray, shape (n, *batch)
        Link angle, rad.
    dth : ndarray, shape (n, *batch)
        Link rate, rad/s.
    theta1 : ndarray, shape (n, *batch)
        Tilt applied at each sample (after clipping, if a limit was given), rad.
    """

    t: np.ndarray
    th: np.ndarray
    dth: np.ndarray
    theta1: np.ndarray


def _sin_theta1(th, dth, ref, k, k1, k2, sin_limit):
    s = tilt_sine(law_psi(th, dth, ref, k1, k2), th, k, np.sin)
    if sin_limit is not None:
        s = np.clip(s, -sin_limit, sin_limit)
    return s


def closed_loop_rhs(th, dth, ref, gains: Gains, A: float, tilt_limit: float | None = None):
    """Right-hand side of the reduced closed loop: (10) with (11)/(22).

    Parameters
    ----------
    th, dth : float or ndarray
        State, rad and rad/s.
    ref : float or ndarray
        Reference, rad.
    gains : Gains
        Law gains.
    A : float
        Gravity coefficient, s^-2.
    tilt_limit : float, optional
        If given, the tilt is clipped to ``[-tilt_limit, tilt_limit]`` before it acts.

    Returns
    -------
    dth, ddth : ndarray
        ``th'`` and ``th'' = A sin(th) sin(theta1)``.
    """
    sl = None if tilt_limit is None else math.sin(tilt_limit)
    s = _sin_theta1(th, dth, ref, gains.k, gains.k1, gains.k2, sl)
    return dth, A * np.sin(th) * s


def simulate_reduced(
    th0,
    dth0,
    thf,
    gains: Gains,
    A: float,
    t_end: float,
    dt: float,
    *,
    ref_start=None,
    tilt_limit: float | None = None,
    record_every: int = 1,
) -> SimResult:
    """Simulate the reduced closed loop (10)+(11)/(22) with fixed-step RK4.

    Deterministic and vectorised over a batch of start states.

    Parameters
    ----------
    th0, dth0 : float or array_like
        Start states (rad, rad/s); broadcast together (with ``thf``) to the batch shape.
    thf : float or array_like
        Target, rad.
    gains : Gains
        Law gains; ``gains.tf1 > 0`` uses the sigmoidal reference (21) from ``ref_start``
        to ``thf``, ``tf1 == 0`` the step law (11).
    A : float
        Gravity coefficient, s^-2.
    t_end : float
        Duration, s.
    dt : float
        Step, s.  The number of steps is ``ceil(t_end/dt - 1e-9)``; the last sample is at
        ``n*dt`` (no shortened last step).
    ref_start : float or array_like, optional
        Start of the sigmoidal reference; defaults to ``th0`` (the move starts at rest).
    tilt_limit : float, optional
        Clip the tilt to ``[-tilt_limit, tilt_limit]`` rad (the controller's limit).
    record_every : int, optional
        Keep every ``record_every``-th sample (the final state is always kept).

    Returns
    -------
    SimResult
        ``t`` of shape (n,), ``th``, ``dth``, ``theta1`` of shape ``(n,) + batch``.
    """
    if dt <= 0.0 or not math.isfinite(dt):
        raise ValueError(f"dt must be positive and finite, got {dt!r}")
    th, dth, thf_a = np.broadcast_arrays(
        np.asarray(th0, dtype=float), np.asarray(dth0, dtype=float), np.asarray(thf, dtype=float)
    )
    th = th.astype(float)  # own copies
    dth = dth.astype(float)
    thf_a = thf_a.astype(float)
    r0 = th.copy() if ref_start is None else np.broadcast_to(
        np.asarray(ref_start, dtype=float), th.shape
    ).astype(float)
    k, k1, k2, tf1 = gains.k, gains.k1, gains.k2, gains.tf1
    sl = None if tilt_limit is None else math.sin(tilt_limit)
    n = max(int(math.ceil(t_end / dt - 1e-9)), 0)
    step = max(int(record_every), 1)
    keep = list(range(0, n + 1, step))
    if keep[-1] != n:
        keep.append(n)
    nk = len(keep)
    t_out = np.empty(nk)
    th_out = np.empty((nk,) + th.shape)
    dth_out = np.empty_like(th_out)
    s_out = np.empty_like(th_out)

    step_ref = tf1 <= 0.0

    def ref_at(t):
        if step_ref:
            return thf_a
        return _sigmoid_position(min(max(t / tf1, 0.0), 1.0), r0, thf_a)

    def acc(x, v, r):
        return A * np.sin(x) * _sin_theta1(x, v, r, k, k1, k2, sl)

    j = 0
    h2 = 0.5 * dt
    for i in range(n + 1):
        t = i * dt
        r = ref_at(t)
        if j < nk and keep[j] == i:
            t_out[j] = t
            th_out[j] = th
            dth_out[j] = dth
            s_out[j] = _sin_theta1(th, dth, r, k, k1, k2, sl)
            j += 1
        if i == n:
            break
        rm = ref_at(t + h2)
        r1 = ref_at(t + dt)
        a1 = acc(th, dth, r)
        v1 = dth
        v2 = dth + h2 * a1
        a2 = acc(th + h2 * v1, v2, rm)
        v3 = dth + h2 * a2
        a3 = acc(th + h2 * v2, v3, rm)
        v4 = dth + dt * a3
        a4 = acc(th + dt * v3, v4, r1)
        th = th + (dt / 6.0) * (v1 + 2.0 * v2 + 2.0 * v3 + v4)
        dth = dth + (dt / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    return SimResult(t_out, th_out, dth_out, np.arcsin(s_out))


def simulate_reduced_scalar(
    th0: float,
    dth0: float,
    thf: float,
    gains: Gains,
    A: float,
    t_end: float,
    dt: float,
    *,
    ref_start: float | None = None,
    tilt_limit: float | None = None,
) -> tuple[float, float, float]:
    """One trajectory of the reduced closed loop, RK4 in plain floats, without storing it.

    Faster than :func:`simulate_reduced` for a single start state (no numpy overhead).

    Parameters
    ----------
    th0, dth0, thf : float
        Start state (rad, rad/s) and target (rad).
    gains, A, t_end, dt, ref_start, tilt_limit
        As for :func:`simulate_reduced`.

    Returns
    -------
    th, dth : float
        Final state.
    max_abs_tilt : float
        Largest ``|theta1|`` over the samples (every step), rad.
    """
    k, k1, k2, tf1 = gains.k, gains.k1, gains.k2, gains.tf1
    r0 = th0 if ref_start is None else ref_start
    sl = None if tilt_limit is None else math.sin(tilt_limit)
    n = max(int(math.ceil(t_end / dt - 1e-9)), 0)
    sin = math.sin

    def sin1(x, v, r):
        s = tilt_sine(law_psi(x, v, r, k1, k2), x, k)
        if sl is not None:
            s = sl if s > sl else (-sl if s < -sl else s)
        return s

    th, dth = float(th0), float(dth0)
    h2 = 0.5 * dt
    smax = 0.0
    for i in range(n + 1):
        t = i * dt
        r, _, _ = _sigmoid_scalar(t, r0, thf, tf1)
        s = sin1(th, dth, r)
        if abs(s) > smax:
            smax = abs(s)
        if i == n:
            break
        rm = _sigmoid_scalar(t + h2, r0, thf, tf1)[0]
        r1 = _sigmoid_scalar(t + dt, r0, thf, tf1)[0]
        a1 = A * sin(th) * s
        v2 = dth + h2 * a1
        x2 = th + h2 * dth
        a2 = A * sin(x2) * sin1(x2, v2, rm)
        v3 = dth + h2 * a2
        x3 = th + h2 * v2
        a3 = A * sin(x3) * sin1(x3, v3, rm)
        v4 = dth + dt * a3
        x4 = th + dt * v3
        a4 = A * sin(x4) * sin1(x4, v4, r1)
        th += (dt / 6.0) * (dth + 2.0 * v2 + 2.0 * v3 + v4)
        dth += (dt / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    return th, dth, math.asin(smax)
