"""The time-optimal law: bang-bang tilt with one switch on the braking curve, as feedback.

Pure Python, no rclpy. :func:`minimum_time` is the bound of one rest-to-rest move on the reduced
model (10) under the tilt limit (:func:`minimum_time_of_spec`: of an admitted move, computed at its
admission and reported by the controller); :class:`FastLinkMove` (law ``'fast'``) is a drop-in
:class:`~gravsnake_control.laws.move.LinkMove` that runs close to it and ends within the target's
encoder count; :func:`perturbed_description` makes a plant that is not the controller's
description, for the campaign.

The bound it runs against is :mod:`gravsnake_control.laws.bound`.
"""

from __future__ import annotations

import math


from dataclasses import dataclass

from gravsnake_control.laws.bound import minimum_time, minimum_time_of, minimum_time_of_spec, move_time  # noqa: F401 - the law's API
from gravsnake_control.laws.precise import PreciseLinkMove
from gravsnake_control.robot.description import perturbed_description  # noqa: F401 - part of this module's API
from gravsnake_control.laws.law import DesiredTilt
from gravsnake_control.laws.move import SUCCESSFUL, MovePhase

__all__ = ["minimum_time", "minimum_time_of", "minimum_time_of_spec", "FastLinkMove", "perturbed_description",
           "move_time"]


@dataclass
class FastLinkMove(PreciseLinkMove):
    """Law ``'fast'``: bang-bang with one switch on the braking curve, landed into the brake.

    A :class:`~gravsnake_control.laws.precise.PreciseLinkMove` (same constructor and interface) whose
    main phase (MOVING) runs in stages (``stage``) on an observer's state:

    * *tilt reference*: the setpoint is the law's own trajectory (angle, rate and acceleration
      fed forward, at most ``tilt_accel``; ``reversal_accel`` through the switch), so the servo
      tracks it and the law knows the tilt without a model of the servo's lag.
    * *observer*: angle, rate and a residual acceleration ``d`` from the counts, on
      ``th'' = a A sin th sin theta1 + c theta1'^2 - f sign(th') + d``: ``c`` the link's
      centrifugal coupling to the tilt rate (``spec.centrifugal``, from the description; a fast
      tilt reversal kicks link 3 by up to 0.1 rad/s), ``a`` the authority and ``f`` the friction,
      both learned in motion; triple pole at ``observer_bandwidth``.
    * *accelerate*: full tilt (``bang_margin x tilt_limit``) towards the target until the state at
      the end of a reversal started now (the reference's S-curve and the kick it gives, closed
      form) reaches the braking curve ``w^2 = v_L^2 + 2 brake_fraction a U (G(aim) - G(th) - landing)``:
      a switch on the measured state, not a timed pulse. Meanwhile ``a`` is learned (it also
      holds friction, which accelerating cannot tell from it).
    * *brake*: the constant tilt that brings the state ``lead`` ahead onto the landing's start,
      as feedback; braking, the residual separates friction: ``f`` and ``a`` are corrected so
      that the accelerating phase stays explained.
    * *land*: the deceleration falls linearly to 0 over the landing time ``T``
      (``min(landing_time, landing_fraction x minimum time)``), ``2 w^2 / (3 D)`` to the aim
      (halfway from the centre of the target's count to the target), less what friction gives
      while the link moves; the reference's rate is held under ``landing_rate`` from here on.
    * *lock*: as soon as the readings show the target's count (``lock_samples`` in a row) and the
      observer has the link slower than ``lock_speed`` and within ``lock_margin`` counts of the
      aim, also ``lock_lead`` later, the move arrives: the brake stops the link where it is (it
      moves about ``lock_speed x lock_lead``, 0.05 deg, before it holds). Then (STOPPING) the
      tilt brakes what motion the observer still sees and returns to 0: a brake that does not
      engage leaves the link near the target instead of under a braking tilt.
    * *settle*: stopped elsewhere, the tilt goes to 0; at rest in the count after ``settle_time``
      the move arrives, outside it *creep*: towards the aim at ``creep_speed`` (observer speed
      feedback, friction compensated, a push that ramps up while the link sticks) until the lock;
      more than ``creep_range`` counts off, a new bang-bang from there (twice at most).
    * After ``creep_timeout`` of creeping the precise law's approach takes over; a move whose bound
      is infinite (it starts or passes at ``sin th = 0``) runs the precise law throughout.

    No friction or servo value is given to the law: friction and the model's error come from the
    motion (``f``, ``a``, ``d``); the servo only has to track its reference.

    Parameters
    ----------
    bang_margin : float
        Fraction of tilt_limit commanded at full tilt.
    brake_fraction : float
        Fraction of the full-tilt deceleration the braking curve is drawn for.
    tilt_accel, reversal_accel : float
        Largest acceleration of the tilt reference, and its acceleration through the switch
        (slower: the kick goes with the square of the tilt's rate), rad/s^2.
    landing_time, landing_fraction : float
        The landing's duration: at most ``landing_time``, ``landing_fraction`` of the move's
        minimum time on short moves.
    lock_speed, lock_lead, lock_margin, lock_samples
        When the move arrives on the fly (above).
    creep_speed, creep_timeout : float
        The creep's speed (rad/s) and longest duration (s).
    done_time : float
        The precise approach's rest time, where it takes over (0.15 s here).

    Attributes
    ----------
    arrived_at : float
        Time from the move's first sample at which it arrived (the lock command), s; NaN before.
    switched_at, handed_over_at : float
        Times of the switch to braking and of the main phase's end, s from the first sample.
    handover_reason : str
        How the main phase ended: "landed", "crept", "creep too long" (the approach took over),
        "no bound" (the precise law throughout).
    bound : float
        :func:`minimum_time` of the move on the controller's model, s.
    authority, friction : float
        The learned authority (measured over modelled acceleration) and friction (rad/s^2).
    creeps, restarts : int
        How often the move crept, and started a new bang-bang.
    """

    bang_margin: float = 0.98
    brake_fraction: float = 0.85
    tilt_accel: float = 30.0
    reversal_accel: float = 10.0
    tilt_gain: float = 40.0        # 1/s: the reference's linear zone near its target
    landing_rate: float = 0.2      # rad/s: the reference's largest rate from the landing on (the kick)
    observer_bandwidth: float = 20.0
    dead_zone: float = 0.4         # counts: landing, the observer takes any position in the count
    lead: float = 0.02             # s: the braking law acts on the state this far ahead
    landing_time: float = 0.25
    landing_fraction: float = 0.25
    stop_room: float = 0.1         # counts: near and past the aim the landing stops within this
    lock_speed: float = math.radians(1.5)
    lock_lead: float = 0.03
    lock_margin: float = 0.4
    lock_samples: int = 3
    settle_time: float = 0.05
    creep_speed: float = math.radians(0.6)
    creep_decel: float = 0.1       # rad/s^2: the creep slows into the aim at this
    creep_ramp: float = 2.0        # rad/s^3: its push grows this fast while the link sticks
    creep_tilt: float = 0.5        # of the full tilt, at most
    creep_timeout: float = 1.0
    creep_range: float = 4.0       # counts: farther off, a new bang-bang instead of a creep
    speed_gain: float = 15.0       # 1/s: the creep's speed feedback
    done_time: float = 0.15
    adapt: bool = True
    authority_after: float = 0.2   # s: the authority is learned from then on, at full tilt
    authority_time: float = 0.1
    friction_time: float = 0.1
    disturbance_filter: float = 0.1
    authority: float = 1.0
    friction: float = 0.0
    disturbance: float = 0.0      # the observer's residual acceleration, rad/s^2
    bound: float = float("nan")
    stage: str = ""               # accelerate, brake, land, settle, creep, done
    arrived_at: float = float("nan")
    switched_at: float = float("nan")
    handed_over_at: float = float("nan")
    handover_reason: str = ""
    creeps: int = 0
    restarts: int = 0
    brake_gain: float = 10.0       # 1/s: after a lock on the fly, the tilt brakes what motion is left
    brake_time: float = 1.0        # s, at most
    _flying: bool = False
    log: list | None = None       # a list: (t, stage, th, v, d, distance to the aim, tilt reference)
    _s: float = 0.0               # direction of the move in th
    _landing: float = 0.25
    _d_law: float = 0.0           # d, low-passed
    _g_acc: float = 0.0           # |A sin th sin theta1| at the end of the accelerating phase
    _t_law: float = float("nan")
    _x: float = float("nan")      # observer: angle (law coordinate), rate
    _v: float = 0.0
    _t_obs: float = float("nan")
    _r: float = 0.0               # the tilt reference: angle, rate, acceleration (next period)
    _rw: float = 0.0
    _ra: float = 0.0
    _t_ref: float = float("nan")
    _dt: float = 0.002            # the last sample period, s
    _in_count: int = 0
    _creep_since: float = 0.0
    _creep_dir: float = 0.0
    _push: float = 0.0

    def update(self, t: float, angle: float, velocity: float) -> DesiredTilt:
        """One sample of the moving joint (time s, angle rad, rate rad/s) -> the tilt setpoint."""
        if self.t0 is None:
            self.t0 = self._ref_t0 = t
        if self.phase == MovePhase.MOVING and not self.stage:
            self._start(angle)
        if self.phase == MovePhase.STOPPING and self._flying:
            out = self._brake_to_rest(t, angle, velocity)
        elif self.phase != MovePhase.MOVING or self.stage == "done":
            out = super().update(t, angle, velocity)
        else:
            out = self._bang(t, angle, velocity)
        if self.arrived and not math.isfinite(self.arrived_at):
            self.arrived_at = t - self.t0
        return out

    def _start(self, angle: float, again: bool = False) -> None:
        """The first sample of the main phase (``again``: a new bang-bang from rest, far from the
        target): the bound, the landing, the reference's start."""
        s = self.spec
        th0 = angle + s.offset + 0.5 * self.resolution
        self._s = math.copysign(1.0, s.thf - th0)
        try:
            bound = minimum_time(th0, s.thf, s.A, self.bang_margin * s.tilt_limit)
        except ValueError:
            # through or at sin th = 0 gravity cannot carry the link: no bang-bang, the precise law
            bound = math.inf
        if not again:
            self.bound = bound
            self._r = self.tilt        # from where the escape left the tilt (0 otherwise)
            if not math.isfinite(bound):
                self.stage, self.handover_reason = "done", "no bound"
                return
        self.stage = "accelerate"
        self._landing = min(self.landing_time, self.landing_fraction * bound)

    # ------------------------------------------------------------ the tilt reference
    def _advance_reference(self, t: float) -> tuple[float, float]:
        """The reference at ``t`` (the last period's acceleration integrated); its mean tilt and
        mean squared rate over that period, for the observer."""
        dt = t - self._t_ref if math.isfinite(self._t_ref) else 0.0
        self._t_ref = t
        mean, w2 = self._r, self._rw * self._rw
        if dt > 0:
            self._dt = dt
            mean = self._r + 0.5 * self._rw * dt + self._ra * dt * dt / 6.0
            w2 = self._rw * self._rw + self._rw * self._ra * dt + self._ra * self._ra * dt * dt / 3.0
            self._r += self._rw * dt + 0.5 * self._ra * dt * dt
            self._rw += self._ra * dt
            top = self.spec.tilt_limit
            if abs(self._r) > top:
                self._r, self._rw = math.copysign(top, self._r), 0.0
        return mean, w2

    def _steer(self, target: float, accel: float = 0.0, rate: float = math.inf) -> DesiredTilt:
        """The setpoint: the reference, its acceleration towards ``target`` for the next period
        (time-optimal under ``accel``, default ``tilt_accel``; critically damped near it)."""
        e = self._r + self._rw * self._dt - target          # where the period would leave it
        acc = accel or self.tilt_accel
        k = self.tilt_gain
        w_d = -math.copysign(min(k * abs(e), math.sqrt(1.6 * acc * abs(e)), rate), e)
        gain = min(4.0 * k, 1.0 / self._dt)      # deadbeat on the rate at slow sample rates
        self._ra = max(-acc, min(acc, gain * (w_d - self._rw)))
        return self._finish(DesiredTilt(self._r, self._rw, self._ra))

    def _reversal(self, a: float, b: float) -> float:
        """Duration of the reference's move from tilt a to b at ``reversal_accel``, s."""
        return 2.0 * math.sqrt(abs(b - a) / (0.9 * self.reversal_accel))

    def _kick(self, th: float) -> float:
        """c at th: the link's acceleration per squared tilt rate (0 if the spec has no model)."""
        if not self.spec.centrifugal:
            return 0.0
        q = th - self.spec.offset
        a1, b1, a2, b2 = self.spec.centrifugal
        return a1 * math.cos(q) + b1 * math.sin(q) + a2 * math.cos(2 * q) + b2 * math.sin(2 * q)

    # ------------------------------------------------------------ the state
    def _aim(self) -> float:
        """Halfway from the centre of the target's count to the target, law coordinate: a link that
        ends near it is well inside the count (the estimate's criterion) and near the target."""
        s, res = self.spec, self.resolution
        return 0.5 * ((math.floor(s.target / res) + 0.5) * res + s.target) + s.offset

    def _remaining(self, th: float, aim: float) -> float:
        """G(aim) - G(th): the braking curve's energy per U at th (negative past the aim)."""
        return self._s * math.copysign(1.0, math.sin(self.spec.thf)) * (math.cos(th) - math.cos(aim))

    def _observe_state(self, t: float, y: float, tilt: float, w2: float) -> None:
        """Observer of angle, rate and residual acceleration: the model (class docstring) with the
        reference's mean tilt and squared rate over the period predicts, the count (plus half a
        count) corrects. Landing, slow, any position inside the count is consistent with it."""
        if not math.isfinite(self._x):
            self._x, self._v, self._t_obs = y, 0.0, t
            return
        dt = t - self._t_obs
        self._t_obs = t
        if dt <= 0:
            return
        a = self.authority * self.spec.A * math.sin(self._x) * math.sin(tilt) + self.disturbance \
            + self._kick(self._x) * w2 - self.friction * max(-1.0, min(1.0, self._v / _STILL))
        self._x += self._v * dt + 0.5 * a * dt * dt
        self._v += a * dt
        w = self.observer_bandwidth
        r = y - self._x
        if self.stage in ("land", "settle"):
            h = self.dead_zone * self.resolution
            r -= max(-h, min(r, h))
        self._x += min(1.0, 3.0 * w * dt) * r
        self._v += 3.0 * w * w * dt * r
        self.disturbance += w * w * w * dt * r

    # ------------------------------------------------------------ the law
    def _bang(self, t: float, angle: float, velocity: float) -> DesiredTilt:
        s = self.spec
        ended = self._take_sample(t, angle, velocity)
        if ended is not None:
            return ended
        res = self.resolution
        self._observe_state(t, angle + s.offset + 0.5 * res, *self._advance_reference(t))
        lim = self.bang_margin * s.tilt_limit
        th, v = self._x, self._v
        sig = math.copysign(1.0, math.sin(th))
        aim = self._aim()
        self.reference = s.target
        dt = t - self._t_law if math.isfinite(self._t_law) else 0.0
        self._t_law = t
        self._d_law += (self.disturbance - self._d_law) * min(1.0, dt / self.disturbance_filter)
        d = self._d_law
        K = self.authority * s.A * math.sin(th)      # acceleration per unit of sin(tilt)
        U_n = self.brake_fraction * self.authority * s.A * math.sin(lim)   # the curve's deceleration / |sin th|
        T = self._landing
        if self.log is not None:
            self.log.append((t - self.t0, self.stage, th, v, self.disturbance, self._s * (aim - th), self._r))
        if self.stage == "accelerate":
            if self.adapt and t - self.t0 > self.authority_after and abs(self._r) > 0.7 * lim:
                # the acceleration seen at full tilt over the model's (an integrator: the observer's
                # model carries the authority, d is what is left)
                g = self._s * d / (s.A * abs(math.sin(th) * math.sin(self._r)))
                self.authority = min(max(self.authority + g * min(1.0, dt / self.authority_time), 0.4), 1.6)
            self._g_acc = abs(s.A * math.sin(th) * math.sin(self._r))
            # the state at the end of a reversal started now: the reference's S-curve from a0 to b0
            # (its mean tilt, 7/48 of the step in the position's integral) and the kick c * int theta1'^2
            a0, b0 = self._r, -self._s * sig * lim
            tau = self._reversal(a0, b0)
            kick = self._kick(th) * 4.0 * (b0 - a0) ** 2 / (3.0 * tau)
            v_e = v + K * tau * 0.5 * (a0 + b0) + d * tau + kick
            x_e = th + v * tau + K * tau * tau * (0.5 * a0 + 7.0 / 48.0 * (b0 - a0)) \
                + 0.5 * d * tau * tau + 0.5 * kick * tau
            sin_e = max(abs(math.sin(x_e)), 1e-3)
            a_b = U_n * sin_e
            D_L, v_L = a_b * T * T / 6.0, 0.5 * a_b * T          # the landing's start
            vt = self._s * v_e
            if self._s * (aim - x_e) > D_L and \
                    vt * vt < v_L * v_L + 2.0 * U_n * (self._remaining(x_e, aim) - D_L * sin_e):
                return self._steer(-b0)
            self.stage = "brake"
            self.switched_at = t - self.t0
        if self._can_lock(angle, aim):
            return self._lock(t, angle)
        if self.stage == "settle":
            return self._settle(t)
        if self.stage == "creep":
            return self._creep(t, th, v, aim, dt)
        # the state ``lead`` ahead under the present reference
        L = self.lead
        a_now = K * math.sin(self._r) + d + self._kick(th) * self._rw ** 2 - self._s * self.friction
        x_p = th + v * L + 0.5 * a_now * L * L
        vt = self._s * (v + a_now * L)
        D_p = self._s * (aim - x_p)
        sin_p = max(abs(math.sin(x_p)), 1e-3)
        a_b = U_n * sin_p
        D_L, v_L = a_b * T * T / 6.0, 0.5 * a_b * T
        R_p = self._remaining(x_p, aim) - D_L * sin_p
        if self.stage == "brake" and R_p > 0 and vt > v_L:
            # the constant tilt that brings the state onto the landing's start (energy over G)
            a_req = (vt * vt - v_L * v_L) / (2.0 * R_p) * sin_p
        else:
            self.stage = "land"
            if self._s * v <= 0.1 * self.lock_speed:
                self.stage = "settle"
                return self._settle(t)
            # deceleration falling linearly to 0 over 3 D / v; at and past the aim within stop_room
            a_req = 2.0 * max(vt, 0.0) ** 2 / (3.0 * max(D_p, self.stop_room * res))
        if self.adapt and self._g_acc > 0 and self._s * v > _STILL and \
                t - self.t0 - self.switched_at > self._reversal(lim, -lim) + 0.05:
            # Friction: braking, the model (its authority from the accelerating phase, which saw
            # a g_a - f) misses f (1 + g_b / g_a); the authority is raised to keep a g_a - f.
            ratio = abs(s.A * math.sin(th) * math.sin(self._r)) / self._g_acc
            df = max(-self.friction, -self._s * d / (1.0 + ratio) * min(1.0, dt / self.friction_time))
            self.friction += df
            self.authority += df / self._g_acc
            self._d_law += self._s * df * (1.0 + ratio)
            self.disturbance += self._s * df * (1.0 + ratio)
            d = self._d_law
        # friction brakes too while the link moves towards the aim (not at rest, not past it)
        comp = self.friction * min(1.0, max(vt, 0.0) / self.creep_speed) if D_p > 0 else 0.0
        x = (a_req - comp + self._s * d) / (self.authority * s.A * sin_p)
        if D_p <= 0:
            x = max(x, 0.0)           # past the aim: brake or nothing, never push on
        sl = math.sin(lim)
        theta1 = -self._s * sig * math.asin(max(-sl, min(x, sl)))
        reversing = t - self.t0 - self.switched_at < self._reversal(lim, -lim) + 0.02
        return self._steer(theta1, self.reversal_accel if reversing else 0.0,
                           self.landing_rate if self.stage == "land" else math.inf)

    def _can_lock(self, angle: float, aim: float) -> bool:
        """The readings show the target's count, the link is slow and within ``lock_margin``
        counts of the aim, now and ``lock_lead`` later."""
        s, res = self.spec, self.resolution
        if abs(s.target - (angle + 0.5 * res)) > 0.5 * res + 1e-12:
            self._in_count = 0
            return False
        self._in_count += 1
        x_lock = self._x + self._v * self.lock_lead
        return self._in_count >= self.lock_samples and abs(self._v) <= self.lock_speed \
            and abs(self._x - aim) <= self.lock_margin * res and abs(x_lock - aim) <= self.lock_margin * res

    def _lock(self, t: float, angle: float) -> DesiredTilt:
        """Arrived: the brake locks the link in the target's count (the result's angle its centre)."""
        self._end_main(t, "crept" if self.creeps else "landed")
        self._final_count = angle + 0.5 * self.resolution
        self._flying = True
        self.stop(t, SUCCESSFUL, self._arrival_message("locked in the target's count"))
        return self._brake_to_rest(t, angle, self.velocity)

    def _brake_to_rest(self, t: float, angle: float, velocity: float) -> DesiredTilt:
        """After a lock on the fly (STOPPING): the tilt brakes what motion the observer still sees
        (none once the brake holds), then returns to 0; should the brake not engage, the link comes
        to rest instead of being thrown back by a braking tilt held over its stop."""
        s = self.spec
        if t > self.last:
            self.last, self.velocity = t, velocity
            self.samples += 1
            self._observe(t, angle, velocity)
            self._observe_state(t, angle + s.offset + 0.5 * self.resolution, *self._advance_reference(t))
        v, lim = self._v, self.bang_margin * s.tilt_limit
        target = 0.0
        if abs(v) > 0.2 * self.lock_speed and t - self._stop_t < self.brake_time \
                and not self._still(t, 2.0 * self.settle_time):        # (held, the count stands still)
            x = self.brake_gain * abs(v) / (self.authority * s.A * max(abs(math.sin(self._x)), 1e-3))
            target = -math.copysign(1.0, v * math.sin(self._x)) * math.asin(min(x, math.sin(lim)))
        elif abs(self._r) < 1e-6 and abs(self._rw) < 1e-5:
            self._flying = False            # tilt back at 0: the move ends (after lock_hold)
            self._stop_from = 0.0
            return self._stopping(t)
        return self._steer(target, rate=self.landing_rate)

    def _arrival_message(self, how: str) -> str:
        s = self.spec
        return (f"{s.joint} {how} at {math.degrees(self._final_count):.3f} deg (estimated error "
                f"{math.degrees(self._final_count - s.target):+.3f} deg), {self.handover_reason}")

    def _arrive(self, t: float, how: str) -> DesiredTilt:
        self.stop(t, SUCCESSFUL, self._arrival_message(how))
        return self._stopping(t)

    def _end_main(self, t: float, why: str) -> None:
        self.handover_reason = why
        self.stage = "done"
        self.handed_over_at = t - self.t0

    def _settle(self, t: float) -> DesiredTilt:
        """Stopped: tilt to 0; at rest in the target's count the move arrives, elsewhere it creeps."""
        s, res = self.spec, self.resolution
        if self._s * self._v > self.lock_speed:
            self.stage = "land"            # still moving on (the observer was behind): brake again
        elif self._still(t, self.settle_time) and abs(self._v) <= self.lock_speed:
            if abs(s.target - self.estimate) <= 0.5 * res + 1e-12:
                self._end_main(t, "crept" if self.creeps else "landed")
                self._final_count = self.estimate
                return self._arrive(t, "at rest")
            if abs(self._aim() - self._x) > self.creep_range * res and self.restarts < 2:
                self.restarts += 1             # far off: a new bang-bang from here
                self._start(self.angle, again=True)
            else:
                self.stage = "creep"
                self._creep_since, self._creep_dir, self._push = t, 0.0, 0.0
                self.creeps += 1
        return self._steer(0.0, rate=self.landing_rate)

    def _creep(self, t: float, th: float, v: float, aim: float, dt: float) -> DesiredTilt:
        """Towards the aim at ``creep_speed``, slowing into it: feedback on the observer's speed,
        friction compensated, and a push that ramps up while the link sticks."""
        s = self.spec
        if t - self._creep_since > self.creep_timeout:
            self._end_main(t, "creep too long")
            self.phase = MovePhase.APPROACH
            self.approach_since = t
            self._I, self._inside = 0.0, False
            self._fw.clear()
            return self._finish(self._approach(t))
        D = aim - th
        dirn = math.copysign(1.0, D)
        if dirn != self._creep_dir:
            self._creep_dir, self._push = dirn, 0.0
        vt = dirn * v
        v_d = min(self.creep_speed, math.sqrt(2.0 * self.creep_decel * abs(D)))
        if self._still(t, self.still_time) and vt < 0.5 * v_d:
            self._push += self.creep_ramp * dt        # it sticks: more friction than thought
        g = self.friction + self._push + self.speed_gain * (v_d - vt)
        top = self.creep_tilt * math.sin(self.bang_margin * s.tilt_limit)
        x = max(-top, min(g / (self.authority * s.A * max(abs(math.sin(th)), 1e-3)), top))
        return self._steer(dirn * math.copysign(1.0, math.sin(th)) * math.asin(x))


_STILL = 2e-3       # rad/s: the observer's friction fades in below this speed
