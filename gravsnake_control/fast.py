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

import math

import numpy as np

from dataclasses import dataclass

from gravsnake_control.approach import LAWS, PreciseLinkMove
from gravsnake_control.description import perturbed_description  # noqa: F401 - part of this module's API
from gravsnake_control.law import DesiredTilt
from gravsnake_control.move import MovePhase

__all__ = ["minimum_time", "minimum_time_of", "FastLinkMove", "perturbed_description", "move_time"]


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


@dataclass
class FastLinkMove(PreciseLinkMove):
    """Law ``'fast'``: time-optimal bang-bang in the phase plane, then the precise law's approach.

    A :class:`~gravsnake_control.approach.PreciseLinkMove` (same constructor and interface; its
    APPROACH, friction handling and one-count end) whose main phase (MOVING) runs in stages
    (``stage``) on an observer's state:

    * *observer*: angle, rate and an acceleration disturbance ``d`` from the counts, with the model
      ``th'' = a A sin th sin theta1 + d`` (theta1 the servo's tilt as a first-order lag
      ``servo_lag`` of the setpoint, ``a`` the authority below); triple pole at
      ``observer_bandwidth``. Smoother than the drive's differenced counts and without their lag.
    * *accelerate*: the tilt at ``+-bang_margin x tilt_limit`` towards the target, until the state
      predicted ``switch_lag`` ahead (the servo needs about that long to reverse) reaches the
      braking curve ``w^2 = 2 brake_fraction a U (G(thf) - G(th) - landing)``,
      ``U = A sin(bang_margin x tilt_limit)``: a switch on the measured angle and speed, not a
      timed pulse. Meanwhile the *authority* ``a`` (acceleration seen at full tilt / the model's)
      is learned: A's error, the offset's error and friction all show in it.
    * *brake*: along that curve, as feedback: the tilt whose deceleration stops the predicted state
      where the landing starts, ``sin theta1 = w^2 / (2 a A (G(thf) - G(th) - landing))`` less the
      low-passed disturbance (friction decelerates the link as well), saturated at the limit; the
      disturbance is not taken from the first ``reversal_time`` after the switch (the tilt's
      reversal couples inertially into the link). Braking at a fraction of the full deceleration
      leaves room for what the law does not know.
    * *land*: from the speed ``a_b T / 2`` the deceleration falls linearly to 0 over the landing
      time ``T`` (``min(landing_time, landing_fraction x minimum time)``), with the tilt's rate fed
      forward, as feedback ``2 w^2 / (3 (thf - th))``: the tilt is back near 0 when the link stops
      (a step to 0 would leave the lagging tilt braking and the link reversing).
    * hand over to APPROACH (the precise law's stick-slip approach, the spring's push taken away
      when inside the target's count) once inside the target's count and slow, past the target,
      or at the landing's end (``handover_reason``).

    No friction or servo value is measured off-line: friction and model error come from the
    motion (``d``, ``a``); the servo's lag is the precise law's nominal ``servo_lag``.

    Parameters
    ----------
    bang_margin : float
        Fraction of tilt_limit commanded at full tilt (the servo tracks a step without overshoot).
    brake_fraction : float
        Fraction of the full-tilt deceleration the braking curve is drawn for.
    switch_lag : float
        Prediction horizon of the switch and of the braking law, s.
    landing_time, landing_fraction : float
        The landing's duration: at most ``landing_time``, and ``landing_fraction`` of the move's
        minimum time on short moves.
    done_time : float
        The approach's rest time before the end (0.15 s here; 0.25 s in the precise law).

    Attributes
    ----------
    arrived_at : float
        Time from the move's first sample at which it arrived (the lock command), s; NaN before.
    switched_at, handed_over_at : float
        Times of the switch to braking and of the hand-over to APPROACH, s from the first sample.
    bound : float
        :func:`minimum_time` of the move on the controller's model, s.
    """

    bang_margin: float = 0.98
    brake_fraction: float = 0.8
    switch_lag: float = 0.1
    observer_bandwidth: float = 20.0
    landing_time: float = 0.25
    landing_fraction: float = 0.25
    done_time: float = 0.15
    use_disturbance: bool = True
    adapt: bool = True
    authority_time: float = 0.1
    authority: float = 1.0        # measured acceleration at full tilt / the model's (accelerating)
    feed_forward: bool = True
    handover_speed: float = 0.25
    disturbance_filter: float = 0.1
    reversal_time: float = 0.2
    _d_law: float = 0.0
    bound: float = float("nan")   # minimum_time of the move on the model, s
    _landing: float = 0.25
    _t_law: float = float("nan")
    stage: str = ""               # "accelerate", "brake", "done" ("" before the first MOVING sample)
    arrived_at: float = float("nan")
    switched_at: float = float("nan")
    handed_over_at: float = float("nan")
    disturbance: float = 0.0      # observer's acceleration the model does not explain, rad/s^2
    _s: float = 0.0
    _coast_since: float = 0.0
    handover_reason: str = ""
    log: list | None = None       # a list: (t, stage, th, v, d, D_p, tilt estimate) per sample
    _x: float = float("nan")      # observer: angle (law coordinate), rate
    _v: float = 0.0
    _tilt_est: float = 0.0        # the servo's tilt, modelled as a first-order lag of the setpoint
    _t_obs: float = float("nan")

    def update(self, t: float, angle: float, velocity: float) -> DesiredTilt:
        """One sample of the moving joint (time s, angle rad, rate rad/s) -> the tilt setpoint."""
        if self.phase != MovePhase.MOVING or self.stage == "done":
            out = super().update(t, angle, velocity)
        else:
            out = self._bang(t, angle, velocity)
        if self.arrived and not math.isfinite(self.arrived_at):
            self.arrived_at = t - self.t0
        return out

    def _remaining(self, th: float) -> float:
        """G(thf) - G(th): what the braking curve's energy per U is at th (negative past thf)."""
        s = self.spec
        return self._s * math.copysign(1.0, math.sin(s.thf)) * (math.cos(th) - math.cos(s.thf))

    def _observe_state(self, t: float, y: float) -> None:
        """Observer of angle, rate and an acceleration disturbance (friction, A's error).

        Between samples the model ``th'' = A sin th sin theta1 + d`` (theta1 the servo's tilt, a
        first-order lag ``servo_lag`` of the setpoint) predicts; the count (plus half a count)
        corrects with a triple pole at ``observer_bandwidth``. Smoother than the drive's
        differenced counts (0.08 rad/s steps) and without their 30 ms lag; ``d`` is friction and
        the model's error, measured in motion.
        """
        if not math.isfinite(self._x):
            self._x, self._v, self._t_obs = y, 0.0, t
            return
        dt = t - self._t_obs
        self._t_obs = t
        if dt <= 0:
            return
        a = self.authority * self.spec.A * math.sin(self._x) * math.sin(self._tilt_est) + self.disturbance
        self._x += self._v * dt + 0.5 * a * dt * dt
        self._v += a * dt
        self._tilt_est += (self.tilt - self._tilt_est) * min(1.0, dt / self.servo_lag)
        w = self.observer_bandwidth
        r = y - self._x
        self._x += min(1.0, 3.0 * w * dt) * r
        self._v += 3.0 * w * w * dt * r
        self.disturbance += w * w * w * dt * r

    def _bang(self, t: float, angle: float, velocity: float) -> DesiredTilt:
        s = self.spec
        if self.t0 is None:
            self.t0 = self._ref_t0 = t
        ended = self._take_sample(t, angle, velocity)
        if ended is not None:
            return ended
        res = self.resolution
        self._observe_state(t, angle + s.offset + 0.5 * res)
        if not self.stage:
            self.stage = "accelerate"
            th0 = angle + s.offset + 0.5 * self.resolution
            self._s = math.copysign(1.0, s.thf - th0)
            try:
                self.bound = minimum_time(th0, s.thf, s.A, self.bang_margin * s.tilt_limit)
            except ValueError:
                self.bound = math.inf
            # short moves land faster (the landing is a fixed cost otherwise)
            self._landing = min(self.landing_time, self.landing_fraction * self.bound)
        th, v = self._x, self._v
        sig = math.copysign(1.0, math.sin(th))
        lim = self.bang_margin * s.tilt_limit
        e = s.target - (angle + 0.5 * res)
        L = self.switch_lag
        a_now = self.authority * s.A * math.sin(th) * math.sin(self._tilt_est) + self.disturbance
        v_p = v + a_now * L
        th_p = th + v * L + 0.5 * a_now * L * L
        D_p = self._remaining(th_p)
        vt = self._s * v_p                                      # predicted speed towards the target
        self.reference = s.target
        if self.log is not None:
            self.log.append((t - self.t0, self.stage, th, v, self.disturbance, D_p, self._tilt_est))
        U = s.A * math.sin(lim)
        sin_p = max(abs(math.sin(th_p)), 1e-3)
        a_b = self.brake_fraction * self.authority * U * sin_p   # the curve's deceleration here
        if self._s * e < 0:
            return self._hand_over(t, "past the target")
        if abs(e) <= 0.5 * res and self.stage != "coast" and self._s * v <= self.handover_speed * a_b * self._landing:
            return self._hand_over(t, "inside the target's count")
        # the disturbance the law uses: low-passed, and not from the tilt's reversal (its inertial
        # coupling pushes the link and gives the push back when the tilt's rate returns to 0)
        dt = t - self._t_law if math.isfinite(self._t_law) else 0.0
        self._t_law = t
        if not (self.stage == "brake" and t - self.t0 - self.switched_at < self.reversal_time):
            self._d_law += (self.disturbance - self._d_law) * min(1.0, dt / self.disturbance_filter)
        if self.adapt and self.stage == "accelerate" and t - self.t0 > self.reversal_time \
                and abs(self._tilt_est) > 0.7 * lim:
            # Authority: the acceleration seen at full tilt over the model's. Friction counts in it
            # too (it cannot be told apart in one phase), which only brakes earlier and harder.
            # (an integrator: the observer's model carries the authority, so d is what is left)
            g = self._s * self._d_law / (s.A * abs(math.sin(th) * math.sin(self._tilt_est)))
            self.authority = min(max(self.authority + g * min(1.0, dt / self.authority_time), 0.4), 1.6)
        T = self._landing
        # The curve ends in a landing: from the speed a_b T / 2 the deceleration falls linearly to 0
        # over T (the servo tracks that ramp; a step back to 0 would leave the tilt braking, and the
        # link reversing, after it stops). The landing needs a_b T^2 / 6 of angle, the constant
        # deceleration a_b T^2 / 8 from that speed: the curve aims a_b T^2 / 24 short.
        D_c = D_p - a_b * T * T / 24.0 * sin_p
        if self.stage == "accelerate" and (D_c <= 0 or (vt > 0 and vt * vt >= 2 * self.brake_fraction * self.authority * U * D_c)):
            self.stage = "brake"
            self.switched_at = t - self.t0
        if self.stage == "brake" and (vt <= 0.5 * a_b * T or D_c <= 0):
            self.stage = "land"
            self._coast_since = t
        dtheta1 = 0.0
        if self.stage == "coast":
            if self._s * v <= 0.05 * a_b * T or t - self._coast_since > 0.3:
                return self._hand_over(t, "coasted to rest")
            theta1 = 0.0
        elif self.stage == "accelerate":
            theta1 = self._s * sig * lim
        else:
            sl = math.sin(lim)
            if self.stage == "brake":
                # the deceleration that brings the predicted state onto the landing, less what
                # the disturbance (friction) already gives
                x = vt * vt / (2.0 * s.A * D_c) if D_c > 0 else 1.0
            else:
                # landing: deceleration 2 v^2 / (3 D) falling linearly to 0 in 3 D / v
                # (the present state, not the predicted one: the servo tracks the ramp with its
                # rate fed forward)
                sin_n = max(abs(math.sin(th)), 1e-3)
                D_ang = self._remaining(th) / sin_n
                v_n = self._s * v
                if v_n <= 0 or D_ang <= 0:
                    self.stage = "coast"
                    return self._finish(DesiredTilt(0.0, 0.0, 0.0))
                x = 2.0 * v_n * v_n / (3.0 * D_ang) / (s.A * sin_n)
                left = 3.0 * D_ang / v_n
            x /= self.authority
            if self.use_disturbance:
                x += self._s * self._d_law / (self.authority * s.A * (sin_p if self.stage == "brake" else sin_n))
            theta1 = -self._s * sig * math.asin(max(-sl, min(x, sl)))
            if self.stage == "land":
                if abs(x) >= sl:
                    pass              # saturated: no ramp to feed forward
                elif left < 0.02:
                    self.stage = "coast"
                    theta1 = 0.0
                elif self.feed_forward:
                    dtheta1 = -theta1 / left
        return self._finish(DesiredTilt(theta1, dtheta1, 0.0))

    def _gravity_decel(self, th: float) -> float:
        """Deceleration (towards rest) the servo's present tilt gives, rad/s^2."""
        return -self._s * self.spec.A * math.sin(th) * math.sin(self._tilt_est)

    def _hand_over(self, t: float, why: str = "") -> DesiredTilt:
        self.handover_reason = why
        self.stage = "done"
        self.handed_over_at = t - self.t0
        self.phase = MovePhase.APPROACH
        self.approach_since = t
        self._I = 0.0
        self._inside = False
        self._fw.clear()
        return self._finish(self._approach(t))


LAWS["fast"] = FastLinkMove     # approach.py imports this module at its end, so 'fast' is always there
