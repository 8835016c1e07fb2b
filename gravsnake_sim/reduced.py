"""Reduced dynamics: the paper's model (10) for the one released link, an ideal tilt servo.

* The released passive joint i moves by (10), ``th'' = A sin(th) sin(theta1)`` with
  ``th = theta_i + offset`` and ``A``, ``offset`` from
  :func:`gravsnake_control.robot.model.reduced_parameters` for the current locked configuration,
  minus its viscous and Coulomb friction divided by ``Hii`` (the composite inertia of links
  i..n about joint i, ``mass_matrix[i, i]``).  Inertial and centrifugal coupling to the tilt
  are dropped, as in the paper.
* The tilt follows its setpoint through the servo error dynamics (24),
  ``e'' + 2 lambda e' + lambda^2 e = 0`` (``theta1'' = theta1d'' - 2 lambda e' - lambda^2 e``),
  with the drive's speed limit, clamped at the tilt limits.
* Integration: semi-implicit (symplectic) Euler at ``dt``; Coulomb friction is a velocity
  impulse per step (Moreau's time stepping): the new velocity is 0 whenever the friction
  impulse ``dt c / Hii`` can cancel the trial velocity, so a link at rest stays exactly at rest
  while ``|driving torque| <= c`` and stops exactly when it decelerates through 0.
* Engaged brakes hold the other joints exactly.  An engaged brake whose holding torque
  (scaled by ``Faults.holding_scale``) is below the largest gravity torque the tilt range can
  put on its joint is watched every step; if the load exceeds it the joint slips with kinetic
  friction = the scaled holding torque, and sticks again when it stops.
* The azimuth drive is a servo state of its own (:meth:`~gravsnake_sim.plant.Plant._integrate_azimuth`):
  gravity has no moment about the vertical axis, and the engaged brakes hold the inertial
  torques a turn puts on the links (the full plant simulates them), so the links do not see it.
* More than one passive joint free (two brakes released, or a slip while another is
  released) is outside the model: every passive joint is held still and
  :meth:`~gravsnake_sim.plant.Plant.diagnostics` reports a modelling error.
"""

from __future__ import annotations

import math

import numpy as np

from gravsnake_control.robot import model as _model
from gravsnake_control.robot.description import RobotDescription

from .plant import IN_POSITION, IN_POSITION_RATE, Faults, Plant, fixed_reference, segment_point

__all__ = ["ReducedDynamics"]


class ReducedDynamics(Plant):
    """The reduced model (10) behind the :class:`~gravsnake_sim.plant.Plant` interface."""

    def __init__(self, desc: RobotDescription, dt: float = 1e-3, q0=None, seed: int = 0,
                 faults: Faults | None = None, **kw):
        self._cache: dict[int, tuple[tuple, tuple[float, float, float]]] = {}
        self._mov = -1          # joint moving now (released, or an engaged one slipping)
        self._released = -1     # the single released joint, -1 if none
        self._slipping = False
        self._mov_par = (0.0, 0.0, 0.0, 0.0)  # released joint: A, offset, friction/H, viscous/H
        self._cur_par = self._mov_par         # the joint moving now
        self._cands: list[tuple[int, float, float, float, float]] = []
        self._error: str | None = None
        self._tau_bound = [0.0] * desc.n
        self.n = desc.n
        self.desc = desc
        self._tilt_lower, self._tilt_upper = desc.links[0].lower, desc.links[0].upper
        for i in range(1, desc.n):
            self._tau_bound[i] = self._gravity_torque_bound(i)
        super().__init__(desc, dt, q0, seed, faults, **kw)

    # ---------------------------------------------------------------- model parameters
    def _params(self, i: int) -> tuple[float, float, float]:
        """(A, offset, Hii) of joint i free at the current configuration (cached)."""
        q = self._q
        key = tuple(q[1:i] + q[i + 1:])
        hit = self._cache.get(i)
        if hit is not None and hit[0] == key:
            return hit[1]
        qp = np.array(q[1:])
        rp = _model.reduced_parameters(self.desc, qp, i)
        Hii = float(_model.mass_matrix(self.desc, qp)[i, i])
        val = (float(rp.A), float(rp.offset), Hii)
        self._cache[i] = (key, val)
        return val

    # ---------------------------------------------------------------- hooks
    def _init_state(self, pos):
        self._q = [float(x) for x in pos]
        self._v = [0.0] * self.n

    def _snapshot(self):
        return list(self._q)

    def _tilt_state(self):
        return self._q[0], self._v[0]

    def _gravity_torque_bound(self, i: int) -> float:
        """Upper bound of the gravity torque on joint i over all configurations and tilts."""
        links = self.desc.links
        smax = math.sin(max(abs(self._tilt_lower), abs(self._tilt_upper)))
        tot, reach = 0.0, 0.0
        for kk in range(i, self.n):
            tot += links[kk].mass * (reach + math.hypot(links[kk].a, 0.0) + float(np.linalg.norm(links[kk].com)))
            reach += abs(links[kk].a)
        return self.desc.gravity * smax * tot

    def _on_discrete_change(self):
        desc = self.desc
        self._full_until = self._k + self._hlen + 1     # whole history rows for a while
        released = [i for i in range(1, self.n) if not self._brakes.actual[desc.links[i].joint]]
        prev_slip = self._mov if self._slipping else -1
        self._error = None
        self._cands = []
        self._slipping = False
        self._released = -1
        self._mov = -1
        if len(released) > 1:
            names = ", ".join(desc.links[i].joint for i in released)
            self._error = (f"reduced model: {len(released)} passive joints released at once ({names}); "
                           "outside the model, every joint is held still")
            for i in range(1, self.n):
                self._v[i] = 0.0
            return
        if released:
            i = released[0]
            A, off, H = self._params(i)
            self._released = self._mov = i
            self._mov_par = self._cur_par = (A, off, self._coulomb(i) / H, desc.links[i].viscous / H)
        for i in range(1, self.n):
            if i in released:
                continue
            hold = self._holding(desc.links[i].joint)
            if hold >= self._tau_bound[i]:
                self._v[i] = 0.0
                continue
            A, off, H = self._params(i)
            cand = (i, A, off, hold / H, desc.links[i].viscous / H)
            self._cands.append(cand)
            if i == prev_slip and not released and self._v[i] != 0.0:
                self._mov, self._slipping, self._cur_par = i, True, cand[1:]
            else:
                self._v[i] = 0.0

    def _integrate(self, m: int) -> None:
        q, v = self._q, self._v
        dt, lam, vmax = self.dt, self._lam, self._vmax
        lam2 = lam * lam
        hist, hl = self._hist, self._hlen
        # History rows: a row is written whole only while some other column may still differ
        # from its value hl steps ago (for hl steps after a change of the moving joint); else
        # only the tilt's and the moving joint's entries change (two scalar writes, not a row).
        hflat, ncol = self._hflat, self.n
        full_until = self._full_until
        hold = self._ref_kend is not None and self._k >= self._ref_kend
        coef = self._ref_c
        ph = self._ref_hold
        fixed = fixed_reference(hold, coef, ph)
        lo, hi = self._tilt_lower, self._tilt_upper
        k, k0 = self._k, self._ref_k0
        th1, v1 = q[0], v[0]
        sin = math.sin
        error = self._error is not None
        mov = -1 if error else self._mov
        cands = () if error else self._cands
        if mov >= 0:
            A, off, cm, bm = self._cur_par
            x, vm = q[mov], v[mov]
            xlo, xhi = self.desc.links[mov].lower, self.desc.links[mov].upper
        for _ in range(m):
            if hold:
                p, vr, ar = ph, 0.0, 0.0
            else:
                p, vr, ar = segment_point(coef, (k - k0) * dt, lo, hi)
            s1 = sin(th1)
            # passive link
            if mov >= 0:
                vt = vm + dt * (A * sin(x + off) * s1 - bm * vm)
                imp = dt * cm
                if vt > imp:
                    vm = vt - imp
                elif vt < -imp:
                    vm = vt + imp
                else:
                    vm = 0.0
                x += dt * vm
                if x > xhi:
                    x, vm = xhi, 0.0
                elif x < xlo:
                    x, vm = xlo, 0.0
                q[mov] = x
                if self._slipping and vm == 0.0:  # the slipping brake grips again
                    v[mov] = 0.0
                    self._slipping = False
                    full_until = k + 1 + hl
                    mov = self._released
                    if mov >= 0:
                        A, off, cm, bm = self._cur_par = self._mov_par
                        x, vm = q[mov], v[mov]
                        xlo, xhi = self.desc.links[mov].lower, self.desc.links[mov].upper
            if cands:
                for (i, Ai, oi, ci, bi) in cands:
                    if i != mov and abs(Ai * sin(q[i] + oi) * s1) > ci:
                        if mov >= 0:
                            names = f"{self.desc.links[mov].joint}, {self.desc.links[i].joint}"
                            self._error = (f"reduced model: brake of {self.desc.links[i].joint} slips while "
                                           f"another joint moves ({names}); outside the model, every joint "
                                           "is held still")
                            error = True
                            v[mov] = vm = 0.0
                            full_until = k + 1 + hl
                            mov = -1
                            cands = ()
                            break
                        # start slipping: kinetic friction = the holding torque
                        if self._released >= 0:
                            v[self._released] = vm
                        mov = i
                        full_until = k + 1 + hl
                        self._slipping = True
                        A, off, cm, bm = self._cur_par = (Ai, oi, ci, bi)
                        x, vm = q[i], 0.0
                        xlo, xhi = self.desc.links[i].lower, self.desc.links[i].upper
                        break
            # tilt servo error dynamics (24) with the speed limit; in position, the reference held
            if fixed is not None and abs(th1 - p) < IN_POSITION and abs(v1) < IN_POSITION_RATE:
                th1, v1 = p, 0.0
            acc = ar - 2.0 * lam * (v1 - vr) - lam2 * (th1 - p)
            vn = v1 + dt * acc
            if vn > vmax:
                vn = vmax
            elif vn < -vmax:
                vn = -vmax
            v1 = vn
            th1 += dt * v1
            if th1 > hi:
                th1, v1 = hi, 0.0
            elif th1 < lo:
                th1, v1 = lo, 0.0
            k += 1
            if k < full_until:
                q[0] = th1
                hist[k % hl] = q
            else:
                base = (k % hl) * ncol
                hflat[base] = th1
                if mov >= 0:
                    hflat[base + mov] = x
        q[0] = th1
        self._full_until = full_until
        v[0] = v1
        if mov >= 0:
            v[mov] = vm
        self._mov = mov
        self._integrate_azimuth(self._k, m)
        self._k = k

    def _extra_diagnostics(self):
        return [self._error] if self._error else []

    # ---------------------------------------------------------------- state
    @property
    def positions(self) -> np.ndarray:
        return np.array(self._q)

    @property
    def velocities(self) -> np.ndarray:
        return np.array(self._v)

    def reduced_state(self) -> dict | None:
        """``{joint, A, offset, th, thd}`` of the moving/released joint, or None."""
        i = self._mov if self._mov >= 0 else self._released
        if i < 0 or self._error:
            return None
        A, off, _ = self._params(i)
        return {"joint": self.desc.links[i].joint, "A": A, "offset": off,
                "th": self._q[i] + off, "thd": self._v[i]}
