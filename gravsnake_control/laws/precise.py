"""The precise law: a link move that ends within one encoder count of its target.

:class:`PreciseLinkMove` is a drop-in replacement of :class:`gravsnake_control.laws.move.LinkMove`
(same constructor, same :meth:`update` / :meth:`stop` / :meth:`abort`, same phases plus one,
``APPROACH``), so the controller can pick the class per goal. The paper's law stays in
:class:`~gravsnake_control.laws.move.LinkMove`, unchanged. Pure Python, no rclpy.

The physics
-----------
The free link obeys (10) with Coulomb friction ``c`` (joint torque) and inertia ``Hii``::

    th'' = A sin(th) sin(theta1) - (c / Hii) sign(th')        (sticks while |gravity| <= c)

Near the target the paper's law (11) is a spring (13): the restoring torque is ``K e`` with
``K = Hii (A/k) k1 sin^2(thf)``, so friction holds the link anywhere in the band ``|e| <= c/K``
(0.5 deg in experiment 1: ``K = 0.33 N m/rad``, ``c = 0.003 N m``). Nothing in (11) or (22)
can leave that band: once the link sticks, the state is an equilibrium of the closed loop.
Two things shrink the error to the encoder's count, without knowing ``c``:

1. *A certified stiffening ladder* (phase MOVING, once the reference is done). The paper's gains
   are level 0; level j+1 is stiffer (k halved down to 1, then k1 raised, k2 raised with it to
   keep the linearised damping ratio near 0.6). The move switches from level j to j+1 only at a
   state inside level j+1's certified domain Omega_l0 (the paper's Lyapunov function (15) for
   those gains, ``V_{j+1} < l``) *and* inside the sublevel set on which the level's tilt
   ``|sin psi sin th| / k`` stays under the limit. From then on ``V_{j+1}`` does not increase
   along the nominal closed loop (16), so the state stays in a set where the tilt is within the
   limit, and the La Salle argument of the paper applies to the new gains; switches only go up
   and there are finitely many, so the switched system converges like its last level. Each level
   shrinks the friction band ``c/K`` (by 2 per halving of k) and speeds the main phase (the
   natural frequency ``sqrt((A/k) k1) |sin thf|`` grows), so the move gets near the target sooner
   than with the paper's gains.
2. *A stick-slip final approach* (phase APPROACH, entered when the encoder shows the link held by
   friction after the reference is done). The top rung's law gets an offset ``I`` on psi, which
   shifts the spring's rest point: ``th'' = (A/k) sin^2(th) sin(psi + I)``.

   * While the link sticks outside the target's count, ``I`` ramps towards the target. The plant
     is static then, so the ramp cannot destabilise anything. The gravity torque grows until it
     reaches ``c`` and the link breaks away (friction is the same static and kinetic).
   * The breakaway shows in the encoder when the filtered count moves. The ramp stops, and what it
     added during the detection delay is taken back. ``|k1 e + I|`` is then the friction in psi:
     the ramp has measured it.
   * That friction is kept in ``I`` in the direction of motion. The moving link is then the damped
     spring without friction.
   * It brakes (the spring's push taken away) once it is as close to the target as the measured
     friction and the damping can stop it, ``v x servo lag`` included, so it comes to rest next to
     the target instead of creeping in on the spring's tail.
   * Friction is also measured in motion, before the link stops: over the last 0.3 s of motion
     towards the target, the commanded acceleration (taken the servo lag late) minus the observed
     change of speed is friction's deceleration. Once that friction exceeds the spring's push
     ``|k1 e|``, the link is bound to stop short, and the compensated pulse starts at once, without
     waiting for the stop, the stuck test and a ramp.
   * A later ramp starts from 0.6 of the smallest friction found (after an overshoot, at half the
     rate).
   * A link that moves into the target's count takes the spring's push away (net push 0, the
     damping only): friction stops it there instead of carrying it through.
   * Motion seen sooner after a ramp's start than a ramp could cause it was there before (a slow
     turnaround taken for a stuck link): it measures nothing, and the offset goes back.
   * The move ends when the link has been at rest for ``done_time`` with the estimated position
     within half a count of the target.

   No friction value is used anywhere: the ramp or the motion finds it every time.

Measurement: the encoder reads ``floor(theta / res) res`` (plus noise). At rest the best estimate
is the noise-averaged count plus half a count, good to half a count; ending when that estimate
is within half a count of the target bounds the TRUE error by one count (0.09 deg on the
prototype), under the 0.1 deg goal. The count ``res`` is learned from the data (the smallest
non-zero step of the angle; ``resolution`` is the starting value).

Why it converges (summary; docs/precision.md has the argument): the main phase is the paper's
certified law, switched only inward between certified, tilt-safe sublevel sets, so it converges
like its last rung (frictionless model). The final approach is a sequence of pulses, each ending
with the link at rest (friction dissipates, the spring is damped). Each pulse either ends in the
target's count or ends closer to it, since the link moves as the compensated spring towards
the target. An overshoot halves the next ramp rate, and with it the next overshoot (the excess
push scales with ``rate x detection delay``). The error therefore enters the one-count window
after finitely many pulses, assuming equal static and kinetic friction.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from gravsnake_control.laws import law
from gravsnake_control.laws.law import DesiredTilt, Gains
from gravsnake_control.laws.lyapunov import band_shift, domain_region, in_omega, lyapunov_V
from gravsnake_control.laws.move import SUCCESSFUL, TIMEOUT, LinkMove, MovePhase

__all__ = ["PreciseLinkMove", "Level", "build_ladder", "LAWS", "move_class"]

PROTOTYPE_RESOLUTION = 2.0 * math.pi / 4000.0   # 1000 ppr decoded x4


@dataclass(frozen=True)
class Level:
    """One rung of the stiffening ladder.

    Attributes
    ----------
    gains : Gains
        Step-law gains of the rung (``tf1 = 0``).
    allowed : float
        Switch into the rung only where its V is below this level: the smaller of the certified
        level l0 and the V of the nearest grid point whose tilt would exceed the limit.
    region : object
        Its :class:`~gravsnake_control.laws.lyapunov.DomainRegion` (None for level 0).
    """

    gains: Gains
    allowed: float
    region: object = None


def _tilt_level(region, gains: Gains, B: float, sin_limit: float) -> float:
    """Smallest V over the grid points of Omega where the law's tilt exceeds ``sin_limit``."""
    TH, PSI = np.meshgrid(region.th, region.psi, indexing="ij")
    inside = (np.abs(TH) <= 0.5 * math.pi) & (np.abs(PSI) <= 0.5 * math.pi)
    DTH = law.rate_of_psi(TH, PSI, region.thf, gains.k1, gains.k2)
    V = lyapunov_V(TH, DTH, region.thf, gains.k1, gains.k2, B)
    bad = inside & (np.abs(law.tilt_sine(PSI, TH, gains.k, np.sin)) > sin_limit)
    return float(V[bad].min()) if bad.any() else math.inf


def build_ladder(thf: float, gains: Gains, A: float, tilt_limit: float, *, omega_max: float = 2.5,
                 k1_max: float = 3.0, zeta: float = 0.7, n: int = 121) -> list[Level]:
    """The certified stiffening ladder for a target.

    Parameters
    ----------
    thf : float
        Target in the law's coordinate, rad.
    gains : Gains
        The goal's gains (level 0).
    A : float
        Model gravity coefficient, s^-2.
    tilt_limit : float
        Largest tilt a rung may ask for in its switching set, rad.
    omega_max : float
        Largest natural frequency of the linearised loop (13), ``sqrt((A/k) k1) |sin thf|``,
        rad/s. The loop's delays (velocity estimate ~30 ms, tilt servo ~70 ms, filters) cost
        ``omega x 0.12 s`` of phase; 2.5 rad/s keeps that near 17 deg.
    k1_max : float
        Stiffest k1 (once k = 1).
    zeta : float
        Linearised damping ratio the rungs' k2 aims at (never below the goal's k2).
    n : int
        Grid of :func:`~gravsnake_control.laws.lyapunov.domain_region`.

    Returns
    -------
    list of Level
        Level 0 first (the goal's gains); rungs whose certified switching set is empty are left out.
    """
    _, thfs, _, _ = band_shift(thf, thf)
    s2 = math.sin(thfs) ** 2
    levels = [Level(Gains(gains.k, gains.k1, gains.k2, 0.0), math.inf)]
    k, k1 = gains.k, gains.k1
    sin_lim = math.sin(tilt_limit)
    w2max = omega_max ** 2

    def add(k, k1):
        b = A * s2 / k
        k2 = max(gains.k2, 2.0 * zeta * math.sqrt(k1 / b)) if b > 0 else gains.k2
        g = Gains(k, k1, round(k2, 6), 0.0)
        if g == levels[-1].gains:
            return
        B = A / k
        reg = domain_region(thfs, g.k1, g.k2, B, n=n)
        allowed = min(reg.l0, _tilt_level(reg, g, B, sin_lim))
        if allowed > 0:
            levels.append(Level(g, allowed, reg))

    add(k, k1)          # the goal's stiffness, damped to zeta
    while True:
        if k > 1.0 and A * s2 * k1 / max(1.0, 0.5 * k) <= w2max:
            k = max(1.0, 0.5 * k)
        elif k > 1.0 and A * s2 * k1 / k < w2max * 0.999:
            k = max(1.0, A * s2 * k1 / w2max)
        elif k <= 1.0 and k1 < k1_max - 1e-9 and A * s2 * k1 / k < w2max * 0.999:
            k1 = min(k1_max, 1.5 * k1, w2max * k / (A * s2))
        else:
            break
        add(k, k1)
    return levels


@dataclass
class PreciseLinkMove(LinkMove):
    """A :class:`LinkMove` that ends within one encoder count of its target.

    Same constructor and interface as :class:`~gravsnake_control.laws.move.LinkMove`; the extra
    fields all have defaults. Phases: ESCAPE, MOVING (the goal's law, then the certified
    stiffening ladder once the reference is done), APPROACH (the stick-slip final approach),
    STOPPING, DONE.

    Parameters
    ----------
    spec : MoveSpec
        As admitted by :func:`gravsnake_control.laws.move.admit` (the admission is the paper's: the
        goal's gains are certified; the stiffer rungs are certified here, lazily).
    t0 : float, optional
        Time origin; default the first sample's time.
    resolution : float
        Starting value of the encoder count, rad (learned from the data from then on).
    tilt_margin : float
        Fraction of ``spec.tilt_limit`` the commanded tilt is clipped to (room for the servo's
        tracking error).
    ramp_rate : float
        Rate of the stick-slip ramp, as a tilt rate, rad/s.
    done_time : float
        Time at rest inside the target's count before the move ends, s.
    still_time : float
        Time without motion after which the link counts as stuck, s.
    stuck_cap : float
        Longest no-motion time the stuck test asks for, s. Under a push so small that a free link
        would take longer to show two counts, the link is at rest near the law's rest point and
        only a ramp can move it: waiting longer only costs time.
    brake : bool
        Take the spring's push away when the link moves into the target's count.
    stop_brake : bool
        Take it away already where the friction found and the damping can stop the link at the
        target (:meth:`_stop_distance`).
    learn_friction : bool
        Measure friction from the motion towards the target in phase MOVING and start the
        approach as soon as it shows that the link will stop short (:meth:`_learn`).
    learn_window : float
        Length of motion that measurement averages over, s.
    servo_lag : float
        Delay of the tilt servo behind its setpoint, s (~70 ms on the prototype).

    Attributes
    ----------
    level : int
        Current rung of the ladder.
    breakaways : int
        Number of stick-slip pulses so far.
    estimate : float
        Filtered position estimate (joint angle, rad): averaged count plus half a count.
    """

    resolution: float = PROTOTYPE_RESOLUTION
    tilt_margin: float = 0.93
    ramp_rate: float = math.radians(0.3)
    done_time: float = 0.25
    still_time: float = 0.08
    stuck_time: float = 0.3
    filter_time: float = 0.04
    velocity_filter: float = 0.02
    detection_delay: float = 0.3
    compensate: bool = True
    compress_reference: bool = True
    _compression: float = 1.0
    compensation: float = 1.0
    stuck_cap: float = 0.3
    brake: bool = True
    stop_brake: bool = True
    learn_friction: bool = True
    learn_window: float = 0.3
    servo_lag: float = 0.07
    _fw: deque = field(default_factory=deque)   # (t, v, commanded acceleration) of the window
    _fw_level: int = -1
    level: int = 0
    breakaways: int = 0
    estimate: float = float("nan")
    _ladder: list | None = None
    _next_check: int = 0
    _pf: float = float("nan")      # EMA of the measured angle
    _vf: float = 0.0               # low-passed velocity
    _anchor: float = float("nan")  # filtered angle when the link last came to rest
    _still_since: float = 0.0
    _was_still: bool = False
    _I: float = 0.0                # offset on psi
    _ramping: bool = False
    _ramp_since: float = 0.0
    _ramp_dir: float = 0.0
    _I_before: float = 0.0         # offset before the ramp's start (restored if it was no breakaway)
    _inside: bool = False          # the estimate was inside the target's count at the last sample
    _rate_scale: float = 1.0
    _last_break: float = 0.0       # |psi_total| at the last breakaway
    _pulse_f: float = 0.0          # friction (psi) found at the breakaway of the running pulse
    _moved: bool = False
    _t_track: float = float("nan")
    _t_app: float = float("nan")
    _final_count: float = float("nan")
    _last_raw: float = float("nan")
    _t_prev: float = float("nan")
    approach_since: float = float("nan")
    pulses: list = field(default_factory=list)

    def __post_init__(self):
        import dataclasses
        if not self.spec.escape_tilt:
            # escape with all the tilt the margin allows (the paper's move uses 0.8 of the limit):
            # the gravity torque near th = 0 goes with sin th sin theta1, friction must be beaten
            self.spec = dataclasses.replace(self.spec, escape_tilt=self.tilt_margin * self.spec.tilt_limit)
        super().__post_init__()
        self._compression = self._reference_compression()
        if self.phase != MovePhase.ESCAPE:
            self._ref_tf1 *= self._compression
        # Build the ladder now (tens to a few hundred ms): not inside a 500 Hz update later.
        _ = self.ladder

    def _reference_compression(self) -> float:
        """Factor (0.5..1) on the sigmoid's duration: as fast as half the tilt limit allows.

        The goal's tf1 is usually chosen with room to spare (the tilt of the nominal (22) move is
        often a fraction of the limit); the lag of (22) behind its reference, and so the tilt,
        grows like 1/tf1^2, so a reference ``sqrt(nominal tilt / (0.5 limit))`` times as long
        keeps the nominal tilt near half the limit. The final approach takes care of the rest.
        """
        from gravsnake_control.laws.lyapunov import max_tilt_nominal
        s, g = self.spec, self.spec.gains
        if g.is_step or self.compress_reference is False:
            return 1.0
        th0, tf1 = s.th0, g.tf1
        if self.phase == MovePhase.ESCAPE:          # the reference starts where the escape ends
            m = round(th0 / math.pi) * math.pi
            thb = m + math.copysign(s.escape_angle, s.thf - th0)
            tf1 = max(tf1 * abs(s.thf - thb) / max(abs(s.thf - th0), 1e-9), 1.0)
            th0 = thb
        nominal = max_tilt_nominal(th0, s.thf, Gains(g.k, g.k1, g.k2, tf1), s.A, t_end=tf1 + 3.0, dt=0.01)
        return min(max(math.sqrt(nominal / (0.5 * s.tilt_limit)), 0.5), 1.0)

    # ------------------------------------------------------------------ helpers
    @property
    def ladder(self) -> list[Level]:
        """The rungs (built by the constructor: a few tens of ms per rung)."""
        if self._ladder is None:
            s = self.spec
            self._ladder = build_ladder(s.thf, s.gains, s.A, self.tilt_margin * s.tilt_limit)
        return self._ladder

    @property
    def gains(self) -> Gains:
        return self.ladder[self.level].gains

    def _observe(self, t: float, angle: float, velocity: float) -> None:
        """Filters, the learned count, and motion detection (in counts of the filtered angle)."""
        if math.isfinite(self._last_raw):
            d = abs(angle - self._last_raw)
            if 1e-9 < d < 0.99 * self.resolution:
                self.resolution = d
        self._last_raw = angle
        dt = t - self._t_prev if math.isfinite(self._t_prev) else 0.0
        self._t_prev = t
        if not math.isfinite(self._pf):
            self._pf, self._vf, self._anchor, self._still_since = angle, velocity, angle, t
        else:
            a = min(1.0, dt / self.filter_time) if self.filter_time > 0 else 1.0
            self._pf += a * (angle - self._pf)
            b = min(1.0, dt / self.velocity_filter) if self.velocity_filter > 0 else 1.0
            self._vf += b * (velocity - self._vf)
        self.estimate = self._pf + 0.5 * self.resolution
        if abs(self._pf - self._anchor) > 0.8 * self.resolution:
            self._anchor, self._still_since = self._pf, t
            self._moved = True

    def _still(self, t: float, for_time: float) -> bool:
        return t - self._still_since >= for_time

    def _stuck(self, t: float, th: float, at_least: float) -> bool:
        """No count change for long enough that a free link under the present tilt would have moved.

        From rest under the commanded acceleration ``a = A |sin th sin theta1|`` a free link
        moves two counts in ``sqrt(4 res / a)``; a link that shows none for that long (and at
        least ``at_least``) is held by friction. At a turnaround of a swing the link is slow but
        under a large acceleration, so it is not mistaken for a stuck one.
        """
        a = self.spec.A * abs(math.sin(th) * math.sin(self.tilt))
        need = math.sqrt(4.0 * self.resolution / a) if a > 0 else math.inf
        return self._still(t, max(at_least, min(need, self.stuck_cap)))

    def _try_climb(self, th: float, dth: float) -> None:
        """Switch to the stiffest rung whose certified, tilt-safe set holds the state."""
        lad = self.ladder
        _, thfs, m, _ = band_shift(self.spec.thf, self.spec.thf)
        ths = th - m * math.pi
        for j in range(len(lad) - 1, self.level, -1):
            g = lad[j].gains
            if not in_omega(ths, dth, thfs, g.k1, g.k2):
                continue
            V = float(lyapunov_V(ths, dth, thfs, g.k1, g.k2, self.spec.A / g.k))
            if V < 0.9 * lad[j].allowed and lad[j].region.contains(ths, dth):
                self.level = j
                return

    # ------------------------------------------------------------------ per sample
    def update(self, t: float, angle: float, velocity: float) -> DesiredTilt:
        """One sample of the moving joint (time s, angle rad, rate rad/s) -> the tilt setpoint."""
        s = self.spec
        if self.t0 is None:           # the first sample is the move's time origin
            self.t0 = self._ref_t0 = t
        if self.phase in (MovePhase.ESCAPE, MovePhase.STOPPING, MovePhase.DONE):
            self._observe(t, angle, velocity)
            escaping = self.phase == MovePhase.ESCAPE
            out = super().update(t, angle, velocity)
            if escaping and self.phase == MovePhase.MOVING:      # handed over to the sigmoid
                self._ref_tf1 *= self._compression
            return out
        ended = self._take_sample(t, angle, velocity)
        if ended is not None:
            return ended
        th_f = s.thf
        limit = self.tilt_margin * s.tilt_limit
        if self.phase in (MovePhase.MOVING, MovePhase.SETTLING):
            ref, dref, ddref = law.sigmoid_reference(t - self._ref_t0, self._ref_th0, th_f, self._ref_tf1) \
                if self._ref_tf1 > 0 else (th_f, 0.0, 0.0)
            ref, dref, ddref = float(ref), float(dref), float(ddref)
            reference_done = self._ref_tf1 == 0 or t - self._ref_t0 >= self._ref_tf1
            th = angle + s.offset
            if reference_done and self.samples >= self._next_check:
                self._next_check = self.samples + 5
                self._try_climb(th, velocity)
            gains = self.gains if reference_done else s.gains
            self.reference = ref - s.offset
            if not reference_done:
                # Tracking the sigmoid: if friction holds the link while the reference pulls away,
                # ramp an offset until it breaks away (then hold it: kinetic = static friction).
                e_ref = ref - th
                if abs(e_ref) > self.resolution and self._still(t, self.still_time):
                    sgn = math.copysign(1.0, e_ref)
                    if sgn != math.copysign(1.0, self._I) and self._I:
                        self._I = 0.0
                    dt = max(t - self._t_track, 0.0) if math.isfinite(self._t_track) else 0.0
                    self._I += sgn * self.ramp_rate * gains.k / max(abs(math.sin(th)), 0.05) * dt
                    self._I = max(-1.0, min(1.0, self._I))
                self._t_track = t
            ref_i = ref + self._I / gains.k1 if not reference_done else ref
            out, _ = law.clip_desired_tilt(law.desired_tilt(th, velocity, ref_i, gains, s.A, dref, ddref), limit)
            if reference_done and self.learn_friction and self._learn(t, th, s.target - self.estimate, out):
                pass    # friction measured in motion: the approach has started
            elif reference_done and self._stuck(t, th, self.stuck_time):
                self.phase = MovePhase.APPROACH
                self.approach_since = t
                self._I = 0.0
        if self.phase == MovePhase.APPROACH:
            out = self._approach(t)
        return self._finish(out)

    def _take_sample(self, t: float, angle: float, velocity: float) -> DesiredTilt | None:
        """One sample of the main phase into the move's state and filters; the stopping tilt once
        the move's timeout has passed, else None."""
        s = self.spec
        self.last, self.angle, self.velocity = t, angle, velocity
        self.samples += 1
        self._observe(t, angle, velocity)
        if s.timeout > 0 and t - self.t0 > s.timeout:
            self.stop(t, TIMEOUT, f"{s.joint} did not settle within the timeout of {s.timeout:g} s")
            return self._finish(self._stopping(t))
        return None

    def _finish(self, out: DesiredTilt) -> DesiredTilt:
        self.tilt = out.theta1d
        self.max_tilt = max(self.max_tilt, abs(out.theta1d))
        return out

    def _approach(self, t: float) -> DesiredTilt:
        """The stick-slip final approach (see the module docstring)."""
        s = self.spec
        res = self.resolution
        th = self._pf + s.offset + 0.5 * res          # position estimate, law coordinate
        if self.samples >= self._next_check:
            self._next_check = self.samples + 5
            self._try_climb(th, self._vf)
        g = self.gains
        e = s.target - self.estimate
        dt = max(t - self._t_app, 0.0) if math.isfinite(self._t_app) else 0.0
        self._t_app = t
        sgn = math.copysign(1.0, e)
        rate = self._rate_scale * self.ramp_rate * g.k / max(abs(math.sin(th)), 0.05)   # psi per s
        inside = abs(e) <= 0.5 * res + 1e-12
        entered, self._inside = inside and not self._inside, inside
        if inside:
            # inside the target's count: hold, and end once at rest long enough
            if entered and self.brake and (self._ramping or not self._still(t, self.stuck_time)):
                # Moving into the count: take the spring's push away (net push 0, only the damping
                # k2) so that friction stops the link here instead of carrying it through.
                if self._ramping:
                    self._breakaway(t, e, rate, th, g)
                self._I = -g.k1 * e
            self._ramping = False
            if self._still(t, self.done_time):
                self.reference = s.target
                out = self._tilt(th, g)
                self.tilt = out.theta1d
                self._final_count = self.estimate   # the filtered count's centre
                self.stop(t, SUCCESSFUL, f"{s.joint} at rest at {math.degrees(self.estimate):.3f} deg "
                          f"(estimated error {math.degrees(self.estimate - s.target):+.3f} deg) after "
                          f"{self.breakaways} stick-slip pulses, rung {self.level}")
                return self._stopping(t)
        elif self._stuck(t, th, self.still_time):
            if not self._ramping or self._ramp_dir != sgn:
                self._I_before = self._I
                if self._ramp_dir and self._ramp_dir != sgn:
                    self._rate_scale = max(0.25, 0.5 * self._rate_scale)   # overshot: gentler
                    rate *= 0.5
                if self._last_break:
                    # start just below the friction learned so far (after a reversal, or after a
                    # brake that took the push away short of the target)
                    start = sgn * 0.6 * self._last_break - g.k1 * e
                    if sgn * start > sgn * self._I:
                        self._I = start
                self._ramping, self._ramp_dir, self._ramp_since = True, sgn, t
            self._I = max(-1.0, min(1.0, self._I + sgn * rate * dt))
        elif self._ramping:
            # Breakaway: the filtered count moved.
            f = self._breakaway(t, e, rate, th, g)
            if f is not None and self.compensate:
                # friction compensation: the moving link is the damped spring without friction
                # and comes to rest near the target (one pulse instead of one per count)
                self._I = self._ramp_dir * self.compensation * f
            self._pulse_f = f or 0.0
        elif self.stop_brake and self._pulse_f and self._vf * sgn > 0 \
                and abs(e) <= self._stop_distance(abs(self._vf), self._pulse_f, th, g):
            # Moving towards the target and as close as the measured friction and the damping can
            # stop it: take the spring's push away (as the brake at the count, only earlier).
            self._I = -g.k1 * e
        self.reference = s.target
        return self._tilt(th, g)

    def _learn(self, t: float, th: float, e: float, out: DesiredTilt) -> bool:
        """Friction from the motion towards the target; True if the approach starts from it.

        Between samples the model accelerates the link by ``a = A sin th sin theta1`` (the
        command, taken ``servo_lag`` late); friction takes ``F sign(v)`` off. Over the last
        ``learn_window`` of motion towards the target, ``F = sign(v) (int a dt - delta v) / delta t``,
        ``f = F / b`` in psi (``b = (A/k) sin^2 th``). Once ``f > |k1 e|`` the spring can no longer
        beat friction before the target: the link will stop short. The approach then starts at
        once, with the friction compensated, instead of after the stop, a stuck test and a ramp.
        """
        v = self._vf
        sgn = math.copysign(1.0, e)
        buf = self._fw
        if not (v * sgn > 0 and abs(e) > 2.0 * self.resolution) or self.level != self._fw_level:
            buf.clear()
            self._fw_level = self.level
            return False
        buf.append((t, v, self.spec.A * math.sin(th) * math.sin(out.theta1d)))
        t0 = t - self.learn_window
        if buf[0][0] > t0 - self.servo_lag:
            return False
        while len(buf) > 2 and buf[1][0] <= t0 - self.servo_lag:
            buf.popleft()
        acc, v0 = 0.0, None
        for (ta, va, aa), (tb, _, _) in zip(buf, list(buf)[1:]):
            # the command at ta acts on [ta + lag, tb + lag]
            lo, hi = max(ta + self.servo_lag, t0), min(tb + self.servo_lag, t)
            if hi > lo:
                acc += aa * (hi - lo)
            if v0 is None and tb >= t0:
                v0 = va
        F = sgn * (acc - (v - v0)) / self.learn_window
        g = self.gains
        b = self._push_per_psi(th, g)
        f = F / b if b > 0 else 0.0
        if not f > g.k1 * abs(e):
            return False
        self.phase = MovePhase.APPROACH
        self.approach_since = t
        self._I = sgn * self.compensation * f
        self._pulse_f = self._last_break = f
        self._ramp_dir = sgn
        self.breakaways += 1
        self.pulses.append((t - self.t0, math.degrees(e), f))
        return True

    def _push_per_psi(self, th: float, g: Gains) -> float:
        """``b = (A/k) sin^2 th``: the link's acceleration per unit of psi near the target, rad/s^2."""
        return self.spec.A / g.k * math.sin(th) ** 2

    def _stop_distance(self, v: float, f: float, th: float, g: Gains) -> float:
        """Distance a link at speed ``v`` travels with the spring's push taken away, rad.

        With the net push only the damping, the link decelerates as
        ``v' = -b (f + k2 v)`` (``b = (A/k) sin^2 th``, ``f`` the friction in psi), so it stops
        after ``(v - (f/k2) ln(1 + k2 v / f)) / (b k2)``, plus ``v x servo_lag`` travelled before
        the tilt servo applies the brake.
        """
        b = self._push_per_psi(th, g)
        if b <= 0 or f <= 0:
            return 0.0
        x = g.k2 * v / f
        d = (v - f / g.k2 * math.log1p(x)) / (b * g.k2) if x > 1e-6 else v * v / (2.0 * b * f)
        return d + v * self.servo_lag     # the tilt servo applies the brake this late

    def _breakaway(self, t: float, e: float, rate: float, th: float, g: Gains) -> float | None:
        """The filtered count moved during a ramp: the friction it found (psi), None if no breakaway.

        The ramp stops, and what it added during the detection delay is taken back; the push then
        only just exceeds the friction, and ``|k1 e + I|`` is the friction found by the ramp.

        A link broken away by the ramp starts from rest under an excess push ``rate x tau`` that
        grows from 0, so it needs ``tau = (6 x 0.8 res / (b rate))^(1/3)`` (``b = (A/k) sin^2 th``,
        the acceleration per unit of psi) to show the 0.8 count of motion. Motion seen in less than
        half of that was there before the ramp (a slow turnaround, taken for a stuck link): nothing
        is learned and the offset goes back to its value before the ramp.
        """
        self._ramping = False
        b = self._push_per_psi(th, g)
        tau = (4.8 * self.resolution / (b * rate)) ** (1.0 / 3.0) if b * rate > 0 else math.inf
        if t - self._ramp_since < 0.5 * tau:
            self._I = self._I_before
            return None
        self.breakaways += 1
        back = min(rate * (t - self._ramp_since), rate * self.detection_delay)
        self._I -= self._ramp_dir * back
        f = abs(g.k1 * e + self._I)
        if self._last_break:
            f = min(f, 1.5 * self._last_break)
        self._last_break = f if not self._last_break else min(self._last_break, f)
        self.pulses.append((t - self.t0, math.degrees(e), f))
        return f

    def _stopping(self, t: float) -> DesiredTilt:
        # The result's angle is the estimate the move ended on (the noise-averaged count plus half
        # a count, good to half a count), not the last raw sample: that is a count's lower edge,
        # and encoder noise may have flipped it by a count.
        if self.phase != MovePhase.DONE and math.isfinite(self._final_count):
            self.angle = self._final_count
        return super()._stopping(t)

    def _tilt(self, th: float, g: Gains) -> DesiredTilt:
        s = self.spec
        ref = s.thf + self._I / g.k1
        out, _ = law.clip_desired_tilt(law.desired_tilt(th, self._vf, ref, g, s.A),
                                       self.tilt_margin * s.tilt_limit)
        return out
