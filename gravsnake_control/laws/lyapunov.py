"""Lyapunov tools for the reduced closed loop (12) and goal admission.

The closed loop of the step law (11) on the reduced model (10) is (12)::

    th'' = B sin(psi) sin(th)^2,   psi = k1 (thf - th) - k2 th',   B = A/k

The paper's Lyapunov function (14)/(15), its derivative (16)/(17), the domain
``Omega = {|psi| <= pi/2 and |th| <= pi/2}`` and the domain-of-attraction estimate
``Omega_l0`` (the connected component of ``{V < l0}`` containing ``[thf, 0]``, inside Omega) are
implemented here, together with the helpers a goal server needs to admit or reject a move:
:func:`is_certified`, :func:`initial_tilt`, :func:`max_tilt_nominal`, :func:`smallest_k`, and the
grid maps of the paper's Fig. 5 and Fig. 6.

Periodicity.  ``sin(th)^2`` makes (12) invariant under shifting ``th`` and ``thf`` by the same
multiple of pi.  The paper's Omega sits in the band ``|th| <= pi/2``; :func:`band_shift` maps a
move into that band when start and target share a band, and :func:`is_certified` says so when
they do not (the certificate then does not apply).

SI units and radians.  Pure numpy/scipy; never imports rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from gravsnake_control.laws.law import Gains, convergence_time, law_psi, rate_of_psi, simulate_reduced_scalar, tilt_sine

__all__ = [
    "lyapunov_V",
    "lyapunov_V_integral",
    "lyapunov_Vdot",
    "lyapunov_Vdot_k1_1",
    "lyapunov_Vdot_integral",
    "closed_loop_acc",
    "in_omega",
    "omega_dth_range",
    "DomainRegion",
    "domain_region",
    "domain_level",
    "band_of",
    "band_shift",
    "Certificate",
    "is_certified",
    "initial_tilt",
    "max_tilt_nominal",
    "SmallestK",
    "smallest_k",
    "LyapunovMap",
    "lyapunov_map",
    "PhasePortrait",
    "phase_portrait",
]

HALF_PI = 0.5 * math.pi

# Gauss-Legendre nodes on [-1, 1]; 48 nodes integrate the entire integrand of (14) to machine
# precision for |psi| up to several pi.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(48)

# Within this distance of k1 = 2 the closed forms (15), (16) lose digits to cancellation
# (their error grows like eps / |k1^2 - 4|); the integral forms are used instead.
_K1_SINGULAR_TOL = 1e-3


# ---------------------------------------------------------------------------------------------
# V, V'
# ---------------------------------------------------------------------------------------------


def _gl_integral(f, upper):
    """Integral of f(x) from 0 to ``upper`` (array) by fixed Gauss-Legendre, vectorised."""
    upper = np.asarray(upper, dtype=float)
    half = 0.5 * upper
    x = half[..., None] * (1.0 + _GL_X)  # nodes along a new last axis
    return half * np.sum(_GL_W * f(x), axis=-1)


def lyapunov_V_integral(th, dth, thf, k1, k2, B):
    """Lyapunov function V as the integral (14).

    ``V = (B/k1) int_0^psi sin(x) sin^2((x + k2 th')/k1 - thf) dx + th'^2/2``, by 48-point
    Gauss-Legendre, vectorised.  Valid for every ``k1 > 0``, including ``k1 = 2``.

    Parameters
    ----------
    th, dth : float or array_like
        State, rad and rad/s (broadcast together).
    thf : float
        Target, rad.
    k1, k2 : float
        Law gains (``k2`` in s).
    B : float
        ``A/k``, s^-2.

    Returns
    -------
    ndarray
        V, (rad/s)^2, the broadcast shape of ``th``, ``dth``.
    """
    th, dth = np.broadcast_arrays(np.asarray(th, float), np.asarray(dth, float))
    psi = law_psi(th, dth, thf, k1, k2)
    c = (k2 * dth / k1 - thf)[..., None]
    integ = _gl_integral(lambda x: np.sin(x) * np.sin(x / k1 + c) ** 2, psi)
    return (B / k1) * integ + 0.5 * dth**2


def lyapunov_V(th, dth, thf, k1, k2, B):
    """Lyapunov function V in closed form (15); falls back to (14) near ``k1 = 2``.

    ``V = (B/2) [k1 (cos psi cos 2th - cos 2(psi/k1 + th)) - 2 sin psi sin 2th] / (k1^2 - 4)
    + (B/(2 k1)) (1 - cos psi) + th'^2/2``

    Parameters
    ----------
    th, dth : float or array_like
        State, rad and rad/s.
    thf : float
        Target, rad.
    k1, k2 : float
        Law gains.
    B : float
        ``A/k``, s^-2.

    Returns
    -------
    ndarray
        V.  ``V(thf, 0) = 0`` and ``V > 0`` elsewhere in Omega.
    """
    if abs(k1 - 2.0) < _K1_SINGULAR_TOL:
        return lyapunov_V_integral(th, dth, thf, k1, k2, B)
    th = np.asarray(th, dtype=float)
    dth = np.asarray(dth, dtype=float)
    psi = law_psi(th, dth, thf, k1, k2)
    cp = np.cos(psi)
    num = k1 * (cp * np.cos(2.0 * th) - np.cos(2.0 * (psi / k1 + th))) - 2.0 * np.sin(psi) * np.sin(
        2.0 * th
    )
    return 0.5 * B * num / (k1 * k1 - 4.0) + (B / (2.0 * k1)) * (1.0 - cp) + 0.5 * dth**2


def closed_loop_acc(th, dth, thf, k1, k2, B):
    """Acceleration of the closed loop (12), ``th'' = B sin(psi) sin(th)^2``.

    Parameters
    ----------
    th, dth : float or array_like
        State.
    thf, k1, k2, B : float
        Target, gains and ``B = A/k``.

    Returns
    -------
    ndarray
        ``th''``, rad/s^2.
    """
    th = np.asarray(th, dtype=float)
    return B * np.sin(law_psi(th, dth, thf, k1, k2)) * np.sin(th) ** 2


def lyapunov_Vdot(th, dth, thf, k1, k2, B):
    """Time derivative of V along (12), closed form (16); integral form near ``k1 = 2``.

    ``V' = -(B^2 k2 sin^2 th / (k1 (4 - k1^2))) [(2 - k1^2 sin^2 th) sin^2 psi
    + k1 sin psi (sin 2th cos psi - sin 2(psi/k1 + th))]``

    Parameters
    ----------
    th, dth : float or array_like
        State.
    thf, k1, k2, B : float
        Target, gains and ``B = A/k``.

    Returns
    -------
    ndarray
        ``V'``, <= 0 in Omega (proved by the paper for ``k1 = 1``; checked on grids here).
    """
    if abs(k1 - 2.0) < _K1_SINGULAR_TOL:
        return lyapunov_Vdot_integral(th, dth, thf, k1, k2, B)
    th = np.asarray(th, dtype=float)
    psi = law_psi(th, dth, thf, k1, k2)
    s2 = np.sin(th) ** 2
    sp = np.sin(psi)
    br = (2.0 - k1 * k1 * s2) * sp * sp + k1 * sp * (
        np.sin(2.0 * th) * np.cos(psi) - np.sin(2.0 * (psi / k1 + th))
    )
    return -(B * B * k2 * s2 / (k1 * (4.0 - k1 * k1))) * br


def lyapunov_Vdot_k1_1(th, dth, thf, k2, B):
    """``V'`` for ``k1 = 1``, the paper's rearranged form (17), visibly ``<= 0`` in Omega.

    ``V' = -(B^2 k2/3) sin^2 th (1 - cos psi) [3 sin^2 th cos psi (1 - cos psi)
    + (2 sin th cos psi + sin psi cos th)^2 + (sin psi cos th + sin th)^2
    + sin^2 th cos^2 psi]``

    Parameters
    ----------
    th, dth : float or array_like
        State.
    thf, k2, B : float
        Target, damping gain, ``B = A/k``.

    Returns
    -------
    ndarray
        ``V'``; equal to :func:`lyapunov_Vdot` with ``k1 = 1``.
    """
    th = np.asarray(th, dtype=float)
    psi = law_psi(th, dth, thf, 1.0, k2)
    st, ct = np.sin(th), np.cos(th)
    sp, cp = np.sin(psi), np.cos(psi)
    br = (
        3.0 * st**2 * cp * (1.0 - cp)
        + (2.0 * st * cp + sp * ct) ** 2
        + (sp * ct + st) ** 2
        + st**2 * cp**2
    )
    return -(B * B * k2 / 3.0) * st**2 * (1.0 - cp) * br


def lyapunov_Vdot_integral(th, dth, thf, k1, k2, B):
    """``V'`` from the gradient of the integral (14), valid for every ``k1`` (also 2).

    From (14): ``dV/dth = -B sin(psi) sin^2 th`` and
    ``dV/dth' = th' - (B k2/k1) sin(psi) sin^2 th + (B k2/k1^2) J``,
    ``J = int_0^psi sin(x) sin(2((x + k2 th')/k1 - thf)) dx``, so along (12)
    ``V' = (B^2 k2/k1) sin(psi) sin^2 th (J/k1 - sin(psi) sin^2 th)``.

    Parameters
    ----------
    th, dth : float or array_like
        State.
    thf, k1, k2, B : float
        Target, gains, ``B = A/k``.

    Returns
    -------
    ndarray
        ``V'``.
    """
    th, dth = np.broadcast_arrays(np.asarray(th, float), np.asarray(dth, float))
    psi = law_psi(th, dth, thf, k1, k2)
    c = (k2 * dth / k1 - thf)[..., None]
    J = _gl_integral(lambda x: np.sin(x) * np.sin(2.0 * (x / k1 + c)), psi)
    g = np.sin(psi) * np.sin(th) ** 2
    return (B * B * k2 / k1) * g * (J / k1 - g)


def omega_dth_range(thf: float, k1: float, k2: float) -> tuple[float, float]:
    """The extent of Omega in ``th'``: from its corner ``(pi/2, psi = pi/2)`` to ``(-pi/2, -pi/2)``.

    Parameters
    ----------
    thf, k1, k2 : float
        Target and gains.

    Returns
    -------
    (float, float)
        Smallest and largest ``th'`` in Omega, rad/s.
    """
    return rate_of_psi(HALF_PI, HALF_PI, thf, k1, k2), rate_of_psi(-HALF_PI, -HALF_PI, thf, k1, k2)


def in_omega(th, dth, thf, k1, k2):
    """Membership of Omega = ``{|k1 (thf - th) - k2 th'| <= pi/2 and |th| <= pi/2}``.

    Parameters
    ----------
    th, dth : float or array_like
        State (already shifted into the band ``|th| <= pi/2``, see :func:`band_shift`).
    thf, k1, k2 : float
        Target and gains.

    Returns
    -------
    bool or ndarray of bool
    """
    th = np.asarray(th, dtype=float)
    out = (np.abs(law_psi(th, dth, thf, k1, k2)) <= HALF_PI) & (np.abs(th) <= HALF_PI)
    return bool(out) if out.ndim == 0 else out


# ---------------------------------------------------------------------------------------------
# Domain of attraction estimate Omega_l0
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DomainRegion:
    """The domain-of-attraction estimate Omega_l0 on a grid.

    The grid is uniform in ``(th, psi)``, where Omega is the rectangle
    ``[-pi/2, pi/2]^2`` (``th' = (k1 (thf - th) - psi)/k2``), with one ring of cells outside it.

    Attributes
    ----------
    l0 : float
        The level: the component of ``{V < l0}`` containing ``[thf, 0]`` lies inside Omega.
    binding : str
        Which part of Omega's boundary the component first reaches when ``l`` rises past
        ``l0``: ``'th'`` (``|th| = pi/2``) or ``'psi'`` (``|psi| = pi/2``).
    escape_th, escape_dth : float
        Where it reaches it (grid point), rad and rad/s.
    grid_level : float
        The escape level found on the grid (before refinement).
    boundary_min : float
        The smallest V on Omega's boundary (refined by a 1-D search); a level below it is
        always admissible.
    vdot_max : float
        Largest ``V'`` over the grid points of the region (should be <= ~0).
    vdot_ok : bool
        ``vdot_max <= vdot_tol``.
    contains_origin : bool
        Whether the unstable equilibrium ``[0, 0]`` has ``V < l0`` and lies in the region.  The
        certificate is convergence to ``{[0, 0], [thf, 0]}`` (La Salle); only starts exactly on
        the stable set of ``[0, 0]`` fail to reach ``[thf, 0]``.
    th, psi : ndarray
        Grid axes.
    mask : ndarray of bool, shape (len(th), len(psi))
        The region on the grid.
    """

    l0: float
    binding: str
    escape_th: float
    escape_dth: float
    grid_level: float
    boundary_min: float
    vdot_max: float
    vdot_ok: bool
    contains_origin: bool
    th: np.ndarray = field(repr=False)
    psi: np.ndarray = field(repr=False)
    mask: np.ndarray = field(repr=False)
    thf: float = 0.0
    k1: float = 1.0
    k2: float = 1.0
    B: float = 1.0

    def contains(self, th: float, dth: float) -> bool:
        """Whether ``[th, dth]`` (band-shifted) is in Omega_l0.

        ``V(th, dth) < l0``, inside Omega, and the nearest grid point belongs to the component.
        """
        if not in_omega(th, dth, self.thf, self.k1, self.k2):
            return False
        if not float(lyapunov_V(th, dth, self.thf, self.k1, self.k2, self.B)) < self.l0:
            return False
        psi = law_psi(th, dth, self.thf, self.k1, self.k2)
        i = int(np.clip(np.rint(np.interp(th, self.th, np.arange(self.th.size))), 0, self.th.size - 1))
        j = int(
            np.clip(np.rint(np.interp(psi, self.psi, np.arange(self.psi.size))), 0, self.psi.size - 1)
        )
        if self.mask[i, j]:
            return True
        # Nearest point just outside the gridded component (boundary of a cell): look around.
        sub = self.mask[max(i - 1, 0) : i + 2, max(j - 1, 0) : j + 2]
        return bool(sub.any())


def _edge_min(f, a, b, n=2001):
    """Minimum of a scalar function on [a, b]: dense sampling then golden refinement."""
    from scipy.optimize import minimize_scalar

    x = np.linspace(a, b, n)
    y = f(x)
    i = int(np.argmin(y))
    lo, hi = x[max(i - 1, 0)], x[min(i + 1, n - 1)]
    if hi > lo:
        res = minimize_scalar(lambda s: float(f(np.array(s))), bounds=(lo, hi), method="bounded",
                              options={"xatol": 1e-12})
        if res.fun < y[i]:
            return float(res.fun), float(res.x)
    return float(y[i]), float(x[i])


@lru_cache(maxsize=64)
def _domain_region_cached(thf, k1, k2, B, n, vdot_tol):
    h = math.pi / (n - 1)
    # one ring of cells outside Omega's rectangle in (th, psi)
    ax = np.linspace(-HALF_PI - h, HALF_PI + h, n + 2)
    TH, PSI = np.meshgrid(ax, ax, indexing="ij")
    DTH = rate_of_psi(TH, PSI, thf, k1, k2)
    V = lyapunov_V(TH, DTH, thf, k1, k2, B)
    inside = (np.abs(TH) <= HALF_PI + 1e-12) & (np.abs(PSI) <= HALF_PI + 1e-12)

    # goal cell: psi = 0 at th = thf
    ig = int(np.argmin(np.abs(ax - thf)))
    jg = int(np.argmin(np.abs(ax - 0.0)))

    def component(level):
        from scipy import ndimage   # imported here: 0.3 s that a node's start-up does not need
        lab, _ = ndimage.label(V < level)
        g = lab[ig, jg]
        if g == 0:
            return None
        return lab == g

    def escapes(level):
        c = component(level)
        return c is not None and bool(np.any(c & ~inside))

    # bracket: V of the goal cell is ~0; the whole grid's max certainly escapes
    lo = float(V[ig, jg]) + 1e-15
    hi = float(V.max()) + 1.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if escapes(mid):
            hi = mid
        else:
            lo = mid
        if hi - lo < 1e-7 * max(1.0, hi):
            break
    grid_level = lo
    esc = component(hi) & ~inside
    ei, ej = np.argwhere(esc)[0]
    e_th, e_psi = ax[ei], ax[ej]
    binding = "th" if abs(e_th) > HALF_PI else "psi"

    # refined minimum of V on each edge of Omega
    def v_th_edge(th_b):
        return lambda p: lyapunov_V(th_b, rate_of_psi(th_b, p, thf, k1, k2), thf, k1, k2, B)

    def v_psi_edge(p_b):
        return lambda t: lyapunov_V(t, rate_of_psi(t, p_b, thf, k1, k2), thf, k1, k2, B)

    edges = {
        "th": [v_th_edge(HALF_PI), v_th_edge(-HALF_PI)],
        "psi": [v_psi_edge(HALF_PI), v_psi_edge(-HALF_PI)],
    }
    bmin = {name: min(_edge_min(f, -HALF_PI, HALF_PI)[0] for f in fs) for name, fs in edges.items()}
    boundary_min = min(bmin.values())
    # The grid level overestimates the true escape level by up to one cell's rise in V.  When
    # it is within that of the boundary's smallest V on the binding edge, that minimum is the
    # binding point and the exact value; otherwise the escape goes through a higher pass and
    # the grid level (less a cell's rise) is used.
    dV = max(float(np.max(np.abs(np.diff(V, axis=0))[inside[1:] & inside[:-1]])),
             float(np.max(np.abs(np.diff(V, axis=1))[inside[:, 1:] & inside[:, :-1]])))
    if grid_level <= bmin[binding] + 2.0 * dV:
        l0 = min(grid_level, bmin[binding])
    else:
        l0 = grid_level - dV
    l0 = max(l0, boundary_min)  # below the boundary's minimum, no escape is possible

    c = component(l0)
    mask = (c & inside) if c is not None else np.zeros_like(inside)
    vdot = lyapunov_Vdot(TH[mask], DTH[mask], thf, k1, k2, B)
    vdot_max = float(vdot.max()) if vdot.size else 0.0
    io, jo = int(np.argmin(np.abs(ax))), int(np.argmin(np.abs(ax - k1 * thf)))
    contains_origin = bool(mask[io, jo])
    for a in (ax, mask):
        a.setflags(write=False)
    return DomainRegion(
        l0=float(l0),
        binding=binding,
        escape_th=float(e_th),
        escape_dth=float(rate_of_psi(e_th, e_psi, thf, k1, k2)),
        grid_level=float(grid_level),
        boundary_min=float(boundary_min),
        vdot_max=vdot_max,
        vdot_ok=vdot_max <= vdot_tol,
        contains_origin=contains_origin,
        th=ax,
        psi=ax,
        mask=mask,
        thf=thf,
        k1=k1,
        k2=k2,
        B=B,
    )


def domain_region(thf: float, k1: float, k2: float, B: float, *, n: int = 401,
                  vdot_tol: float = 1e-9) -> DomainRegion:
    """Compute the domain-of-attraction estimate Omega_l0 (grid based, cached).

    ``l0`` is the largest ``l`` such that the connected component of ``{V < l}`` containing
    ``[thf, 0]`` lies inside Omega.  Found by bisection on ``l`` with
    ``scipy.ndimage.label`` on a grid uniform in ``(th, psi)`` (Omega is a square there) with
    one ring of cells outside Omega, then refined with a 1-D minimisation of V along the
    binding edge of Omega.  ``V' <= 0`` is checked on the grid points of the region.

    Parameters
    ----------
    thf : float
        Target, rad, in ``(-pi/2, pi/2)`` and not 0 (band-shift first).
    k1, k2 : float
        Law gains.
    B : float
        ``A/k``, s^-2.
    n : int, optional
        Grid points per axis across Omega.
    vdot_tol : float, optional
        Tolerance of the ``V' <= 0`` check.

    Returns
    -------
    DomainRegion
        ``l0``, the binding constraint, the region's mask and the checks.

    Raises
    ------
    ValueError
        If ``thf`` is outside ``(-pi/2, pi/2)``, or ``k1``, ``k2``, ``B`` are not positive.
    """
    thf, k1, k2, B = float(thf), float(k1), float(k2), float(B)
    if not abs(thf) < HALF_PI:
        raise ValueError(f"thf={thf!r} rad must lie in (-pi/2, pi/2); shift it with band_shift()")
    if not (k1 > 0 and k2 > 0 and B > 0):
        raise ValueError(f"k1={k1!r}, k2={k2!r}, B={B!r} must all be positive")
    return _domain_region_cached(thf, k1, k2, B, int(n), float(vdot_tol))


def domain_level(thf: float, k1: float, k2: float, B: float, *, n: int = 401) -> float:
    """The level l0 of the domain-of-attraction estimate Omega_l0.

    Parameters
    ----------
    thf : float
        Target, rad, in ``(-pi/2, pi/2)``.
    k1, k2 : float
        Law gains.
    B : float
        ``A/k``, s^-2.
    n : int, optional
        Grid points per axis (see :func:`domain_region`).

    Returns
    -------
    float
        l0.  For ``k1 = k2 = 1``, ``B = 32``, ``thf = 30 deg`` this is 0.531 (paper: 0.54),
        bound by ``th = pi/2``, not by ``|psi| = pi/2``.
    """
    return domain_region(thf, k1, k2, B, n=n).l0


# ---------------------------------------------------------------------------------------------
# Bands of pi and admission
# ---------------------------------------------------------------------------------------------


def band_of(th: float) -> int:
    """Index m of the band ``(m pi - pi/2, m pi + pi/2]`` holding ``th``.

    Parameters
    ----------
    th : float
        Angle, rad.

    Returns
    -------
    int
    """
    return int(math.ceil((th - HALF_PI) / math.pi - 1e-12))


def band_shift(th0: float, thf: float) -> tuple[float, float, int, bool]:
    """Shift a move into the band ``|th| <= pi/2`` using the pi-periodicity of (12).

    Parameters
    ----------
    th0, thf : float
        Start and target, rad.

    Returns
    -------
    th0s, thfs : float
        ``th0 - m pi`` and ``thf - m pi``.
    m : int
        The target's band.
    crosses : bool
        True if start and target lie in different bands: the move crosses ``th = +-pi/2``
        (mod pi) and the paper's certificate does not apply.
    """
    mf = band_of(thf)
    m0 = band_of(th0)
    return th0 - mf * math.pi, thf - mf * math.pi, mf, m0 != mf


@dataclass(frozen=True)
class Certificate:
    """Whether a start state lies in the certified domain Omega_l0 of a target.

    Attributes
    ----------
    certified : bool
        True if the start is in Omega_l0 (so (12) converges to ``[thf, 0]``, barring the
        unstable equilibrium ``[0, 0]`` itself; see ``DomainRegion.contains_origin``).
    reason : str
        One line a person can act on, with the numbers.
    V0 : float
        V at the (band-shifted) start; ``nan`` if not computed.
    l0 : float
        Level of Omega_l0; ``nan`` if not computed.
    in_omega : bool
        Start in Omega.
    psi0 : float
        ``k1 (thf - th0) - k2 dth0`` at the start.
    band : int
        Multiple of pi subtracted from both angles.
    crosses_band : bool
        Start and target in different bands (``th = +-pi/2`` crossed): not certifiable.
    th0, thf : float
        Band-shifted start and target, rad.
    B : float
        ``A/k``.
    checked_at : str
        ``'start'`` for the step law (11); ``'tf1'`` for the sigmoidal law (22), where the
        state checked is the nominal (simulated) state at ``t = tf1`` -- from then on (22) is
        (11) -- and ``V0`` is V there.
    """

    certified: bool
    reason: str
    V0: float
    l0: float
    in_omega: bool
    psi0: float
    band: int
    crosses_band: bool
    th0: float
    thf: float
    B: float
    checked_at: str = "start"


def is_certified(th0: float, dth0: float, thf: float, gains: Gains, A: float, *,
                 n: int = 401, thf_min: float = math.radians(0.5)) -> Certificate:
    """Check a move against the paper's domain-of-attraction estimate Omega_l0.

    The certificate is the paper's, for the step law (11) (autonomous): the start must lie in
    Omega_l0.  For the sigmoidal law (22) the paper leaves the proof open; here the nominal
    reduced trajectory is simulated to ``t = tf1`` and the state there is checked against
    Omega_l0 of the target (``Certificate.checked_at == 'tf1'``): indicative, not a proof.

    Parameters
    ----------
    th0, dth0 : float
        Start state, rad and rad/s (``th = link angle + alpha``).
    thf : float
        Target, rad.
    gains : Gains
        Law gains (validated here).
    A : float
        Gravity coefficient of (10), s^-2, > 0.
    n : int, optional
        Grid size of :func:`domain_region`.
    thf_min : float, optional
        Smallest ``|thf|`` (mod pi) accepted: at ``thf = 0`` gravity vanishes at the target and
        the Hessian of V is singular (the paper requires ``thf != 0``).

    Returns
    -------
    Certificate
    """
    gains.validate()
    if not (A > 0 and math.isfinite(A)):
        raise ValueError(f"A={A!r} must be positive and finite")
    B = A / gains.k
    k1, k2 = gains.k1, gains.k2
    th0s, thfs, m, crosses = band_shift(th0, thf)
    psi0 = law_psi(th0s, dth0, thfs, k1, k2)
    nan = float("nan")
    common = dict(psi0=psi0, band=m, crosses_band=crosses, th0=th0s, thf=thfs, B=B)
    # The sigmoid law (22) tracks its reference through th = +-90 deg (where gravity has the most
    # authority); only the state at tf1 needs the certificate, checked below. The step law needs
    # the start itself inside the target's band.
    if crosses and gains.is_step:
        return Certificate(False, (
            f"start {math.degrees(th0):.2f} deg and target {math.degrees(thf):.2f} deg lie on "
            f"opposite sides of a band boundary th = +-90 deg (mod 180 deg); the Lyapunov "
            f"certificate does not apply: split the move at the boundary"), nan, nan, False,
            **common)
    if abs(thfs) < thf_min or abs(thfs) >= HALF_PI:
        return Certificate(False, (
            f"target {math.degrees(thf):.2f} deg is {math.degrees(abs(thfs)):.2f} deg from the "
            f"gravity-free direction th = 0 (mod 180 deg); it must be at least "
            f"{math.degrees(thf_min):.2f} deg away"), nan, nan,
            bool(in_omega(th0s, dth0, thfs, k1, k2)), **common)
    reg = domain_region(thfs, k1, k2, B, n=n)
    where = "start"  # what is checked, for the messages
    if not gains.is_step:
        # (22) is non-autonomous until tf1; from then on it is (11) with target thf.  Check the
        # nominal state at tf1 (no proof covers the tracking phase, see docs/control.md).
        th_e, dth_e, _ = simulate_reduced_scalar(th0s, dth0, thfs, gains, A, gains.tf1, 0.005)
        if band_of(th_e) != 0:
            return Certificate(False, (
                f"the nominal trajectory leaves the band |th| <= 90 deg before tf1 = "
                f"{gains.tf1:g} s (th = {math.degrees(th_e):.1f} deg)"), nan, reg.l0, False,
                **{**common, "checked_at": "tf1"})
        th0s, dth0, where = th_e, dth_e, f"nominal state at t = tf1 = {gains.tf1:g} s"
        common["checked_at"] = "tf1"
    V0 = float(lyapunov_V(th0s, dth0, thfs, k1, k2, B))
    inom = bool(in_omega(th0s, dth0, thfs, k1, k2))
    if not inom:
        why = (f"|psi0| = {abs(psi0):.3f} rad > pi/2" if abs(psi0) > HALF_PI
               else f"|th0| = {math.degrees(abs(th0s)):.2f} deg > 90 deg")
        return Certificate(False, f"the {where} is outside Omega ({why}); V0 = {V0:.4g}, l0 = {reg.l0:.4g}",
                           V0, reg.l0, False, **common)
    if not reg.contains(th0s, dth0):
        return Certificate(False, (
            f"V at the {where} {V0:.4g} is not below l0 = {reg.l0:.4g} (or the start is not in "
            f"the component of [thf, 0]); raise k2 or lower k1, or move in smaller steps"),
            V0, reg.l0, True, **common)
    return Certificate(True, f"V at the {where} {V0:.4g} < l0 = {reg.l0:.4g}", V0, reg.l0, True,
                       **common)


def initial_tilt(th0: float, thf: float, gains: Gains) -> float:
    """Initial tilt from rest at ``th0``, (20): ``sin theta10 = sin(k1 (thf - th0)) sin(th0)/k``.

    For a sigmoidal reference the initial tilt is 0 (the reference starts at ``th0``).

    Parameters
    ----------
    th0, thf : float
        Start and target, rad.
    gains : Gains
        Law gains.

    Returns
    -------
    float
        theta10, rad.
    """
    if not gains.is_step:
        return 0.0
    return math.asin(tilt_sine(law_psi(th0, 0.0, thf, gains.k1, gains.k2), th0, gains.k))


def max_tilt_nominal(th0: float, thf: float, gains: Gains, A: float, *,
                     t_end: float | None = None, dt: float = 0.005) -> float:
    """Largest ``|theta1|`` along the nominal reduced closed-loop trajectory from rest.

    RK4 on (10) with (11) (step) or (22) (sigmoid, ``gains.tf1 > 0``), no friction.

    Parameters
    ----------
    th0, thf : float
        Start (at rest) and target, rad.
    gains : Gains
        Law gains.
    A : float
        Gravity coefficient, s^-2.
    t_end : float, optional
        Simulated time; default ``tf1`` plus about six time constants of (13).
    dt : float, optional
        RK4 step, s.

    Returns
    -------
    float
        The largest ``|theta1|``, rad.
    """
    if t_end is None:
        t_end = gains.tf1 + convergence_time(thf, gains, A, 6.0, shortest=10.0, longest=120.0)
    return simulate_reduced_scalar(th0, 0.0, thf, gains, A, t_end, dt)[2]


@dataclass(frozen=True)
class SmallestK:
    """Result of :func:`smallest_k`.

    Attributes
    ----------
    k : float or None
        Smallest ``k >= 1`` found (``None`` if none).
    max_tilt : float
        Largest nominal tilt with that ``k``, rad (``nan`` if none).
    found : bool
    reason : str
    """

    k: float | None
    max_tilt: float
    found: bool
    reason: str


def smallest_k(th0: float, thf: float, k1: float, k2: float, A: float, tilt_limit: float,
               tf1: float = 0.0, *, rtol: float = 1e-4, dt: float = 0.005) -> SmallestK:
    """Smallest ``k >= 1`` keeping the nominal largest tilt at or under ``tilt_limit``.

    Bisection on ``k`` between 1 and ``1/sin(tilt_limit)``, which always satisfies the limit
    because ``|sin theta1| <= 1/k``.  The nominal tilt is assumed to fall with ``k`` (true of
    the initial tilt (20); checked at the answer).

    Parameters
    ----------
    th0, thf : float
        Start (at rest) and target, rad.
    k1, k2 : float
        Law gains.
    A : float
        Gravity coefficient, s^-2.
    tilt_limit : float
        Largest allowed ``|theta1|``, rad.
    tf1 : float, optional
        Sigmoid duration, s (0 = step).
    rtol : float, optional
        Relative tolerance on ``k``.
    dt : float, optional
        RK4 step of the nominal simulation.

    Returns
    -------
    SmallestK
    """
    if not (tilt_limit > 0 and math.isfinite(tilt_limit)):
        return SmallestK(None, float("nan"), False,
                         f"tilt limit {tilt_limit!r} rad must be positive: no k >= 1 keeps the "
                         f"tilt under it")

    def tilt(k):
        return max_tilt_nominal(th0, thf, Gains(k, k1, k2, tf1), A, dt=dt)

    t1 = tilt(1.0)
    if t1 <= tilt_limit:
        return SmallestK(1.0, t1, True, "k = 1 already keeps the tilt under the limit")
    hi = 1.0 / math.sin(tilt_limit) if tilt_limit < HALF_PI else 1.0
    lo = 1.0
    t_hi = tilt(hi)
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        tm = tilt(mid)
        if tm <= tilt_limit:
            hi, t_hi = mid, tm
        else:
            lo = mid
    return SmallestK(hi, t_hi, True,
                     f"k = {hi:.4g} gives a largest nominal tilt of {math.degrees(t_hi):.3f} deg "
                     f"(limit {math.degrees(tilt_limit):.3f} deg)")


# ---------------------------------------------------------------------------------------------
# Maps of Fig. 5 and Fig. 6
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LyapunovMap:
    """V over an ``[th, th']`` grid, with Omega and Omega_l0 (the paper's Fig. 5).

    Attributes
    ----------
    th : ndarray, shape (n_th,)
    dth : ndarray, shape (n_dth,)
    V : ndarray, shape (n_th, n_dth)
    omega : ndarray of bool
        Omega.
    region : ndarray of bool
        Omega_l0 (component of ``{V < l0}`` containing ``[thf, 0]``, in Omega).
    l0 : float
    """

    th: np.ndarray
    dth: np.ndarray
    V: np.ndarray
    omega: np.ndarray
    region: np.ndarray
    l0: float


def lyapunov_map(thf: float, k1: float, k2: float, B: float, *, n_th: int = 241,
                 n_dth: int = 241, dth_range: tuple[float, float] | None = None) -> LyapunovMap:
    """Grid map of V, Omega and Omega_l0 over ``[th, th']`` (Fig. 5).

    Parameters
    ----------
    thf, k1, k2, B : float
        Target, gains and ``B = A/k``.
    n_th, n_dth : int, optional
        Grid size.
    dth_range : (float, float), optional
        Range of ``th'``; default Omega's extent.

    Returns
    -------
    LyapunovMap
    """
    l0 = domain_level(thf, k1, k2, B)
    th = np.linspace(-HALF_PI, HALF_PI, n_th)
    if dth_range is None:
        dth_range = omega_dth_range(thf, k1, k2)
    dth = np.linspace(dth_range[0], dth_range[1], n_dth)
    TH, D = np.meshgrid(th, dth, indexing="ij")
    V = lyapunov_V(TH, D, thf, k1, k2, B)
    om = in_omega(TH, D, thf, k1, k2)
    from scipy import ndimage
    lab, _ = ndimage.label((V < l0) & om)
    ig, jg = int(np.argmin(np.abs(th - thf))), int(np.argmin(np.abs(dth)))
    region = (lab == lab[ig, jg]) if lab[ig, jg] else np.zeros_like(om)
    return LyapunovMap(th, dth, V, om, region, l0)


@dataclass(frozen=True)
class PhasePortrait:
    """Vector field of (12) on a grid with its equilibria (the paper's Fig. 6).

    Attributes
    ----------
    th, dth : ndarray
        Grid axes.
    U, W : ndarray, shape (n_th, n_dth)
        ``th'`` and ``th''`` at the grid points.
    equilibria : list of (float, str)
        Isolated equilibria ``[th, 0]`` in the grid's ``th`` range with their type:
        ``'stable'`` (``th = thf + 2m pi/k1``, sink), ``'saddle'``
        (``th = thf + (2m+1) pi/k1``), ``'degenerate-unstable'`` (``th = 0`` mod pi, where the
        whole line ``th = 0`` has ``th'' = 0``).
    """

    th: np.ndarray
    dth: np.ndarray
    U: np.ndarray
    W: np.ndarray
    equilibria: list = field(default_factory=list)


def phase_portrait(thf: float, k1: float, k2: float, B: float, *, n_th: int = 41,
                   n_dth: int = 41, th_range: tuple[float, float] = (-HALF_PI, HALF_PI),
                   dth_range: tuple[float, float] = (-3.0, 3.0)) -> PhasePortrait:
    """Phase portrait of the closed loop (12) with its equilibria (Fig. 6).

    Parameters
    ----------
    thf, k1, k2, B : float
        Target, gains, ``B = A/k``.
    n_th, n_dth : int, optional
        Grid size.
    th_range, dth_range : (float, float), optional
        Grid extent, rad and rad/s.

    Returns
    -------
    PhasePortrait
    """
    th = np.linspace(th_range[0], th_range[1], n_th)
    dth = np.linspace(dth_range[0], dth_range[1], n_dth)
    TH, D = np.meshgrid(th, dth, indexing="ij")
    W = closed_loop_acc(TH, D, thf, k1, k2, B)
    eq = []
    a, b = th_range
    # sin(psi) = 0 at rest: k1 (thf - th) = m pi
    m_lo = math.ceil(k1 * (thf - b) / math.pi)
    m_hi = math.floor(k1 * (thf - a) / math.pi)
    for mm in range(m_lo, m_hi + 1):
        x = thf - mm * math.pi / k1
        if abs(math.sin(x)) < 1e-12:
            continue
        eq.append((x, "stable" if mm % 2 == 0 else "saddle"))
    for mm in range(math.ceil(a / math.pi), math.floor(b / math.pi) + 1):
        eq.append((mm * math.pi, "degenerate-unstable"))
    eq.sort()
    return PhasePortrait(th, dth, D.copy(), W, eq)
