"""The precise law: a link move that ends within one encoder count of its target.

:class:`PreciseLinkMove` is a drop-in replacement of :class:`gravsnake_control.laws.move.LinkMove`
(same :meth:`update` / :meth:`stop` / :meth:`abort`, same phases plus one, ``APPROACH``; the
constructor takes the law's settings, :class:`PreciseSettings`, as well), so the controller can pick
the class per goal. The paper's law stays in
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
non-zero step of the angle; :attr:`PreciseSettings.resolution` is the starting value).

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
from dataclasses import dataclass, field, fields, replace

import numpy as np

from gravsnake_control.laws import law
from gravsnake_control.laws.law import DesiredTilt, Gains
from gravsnake_control.laws.lyapunov import band_shift, domain_region, in_omega, lyapunov_V, max_tilt_nominal
from gravsnake_control.errors import OutcomeCode
from gravsnake_control.laws.move import LinkMove, MovePhase, MoveSpec
from gravsnake_control.units import DEG

__all__ = ["PreciseLinkMove", "PreciseSettings", "EncoderFilter", "ApproachState", "Level", "build_ladder"]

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


def check_setting_names(settings, names) -> None:
    """Raise TypeError, naming them, if some of ``names`` are not fields of ``settings``."""
    known = {f.name for f in fields(settings)}
    unknown = sorted(set(names) - known)
    if unknown:
        raise TypeError(f"{', '.join(map(repr, unknown))}: not a setting of {type(settings).__name__} "
                        f"({', '.join(sorted(known))})")


@dataclass(frozen=True)
class PreciseSettings:
    """The precise law's tuning: fixed for a move, the same at every sample.

    A move takes it whole (``PreciseLinkMove(spec, settings=...)``) or these defaults with some
    changed by keyword (``PreciseLinkMove(spec, ramp_rate=...)``, :meth:`override`).

    Attributes
    ----------
    resolution : float
        The encoder count the move starts with, rad. Default the prototype's, 2 pi / 4000 (1000
        ppr decoded x4, 0.09 deg); the controller passes its description's. From the first samples
        on the move learns the count from the data (:attr:`EncoderFilter.resolution`).
    tilt_margin : float
        Fraction of ``spec.tilt_limit`` every command is clipped to, and the escape tilt. 0.93
        leaves 7 % of the limit (0.1 deg of 1.5 deg) for the tilt servo's tracking error.
    ramp_rate : float
        Rate of the stick-slip ramp, as a tilt rate, rad/s (the offset on psi ramps at
        ``ramp_rate k / |sin th|``). 0.3 deg/s: the push a breakaway carries is what the ramp adds
        before the breakaway shows (0.09 deg of tilt in ``detection_delay``), and the overshoot
        goes with it.
    done_time : float
        Time at rest inside the target's count before the move ends, s. 0.25 s is six
        ``filter_time``: the estimate has averaged the encoder noise by then.
    still_time : float
        Shortest time without motion after which the link counts as stuck, s. 0.08 s is longer
        than the 0.064 s the filtered angle takes to show a count's step as motion (0.8 count at
        ``filter_time``).
    stuck_time : float
        Time without motion after which the main phase hands over to the approach, s (and within
        which motion into the target's count counts as arriving there, for the brake). 0.3 s,
        longer than ``still_time``: in the main phase the law still carries the link.
    filter_time : float
        Time constant of the average of the measured angle, s. 0.04 s: 20 samples at 500 Hz
        average the encoder noise, 40 ms behind the motion.
    velocity_filter : float
        Time constant of the low-pass on the velocity estimate, s (the approach's damping, the
        friction measured in motion). 0.02 s: half of ``filter_time``; the drive's estimate is
        filtered already (some 30 ms behind).
    detection_delay : float
        Longest time back over which a breakaway takes back what the ramp added, s. 0.3 s, a
        little under the time the breakaway takes to show in the filtered count (tau of
        :meth:`PreciseLinkMove._breakaway`, 0.39 s at experiment 1's target): the push left then
        only just exceeds the friction.
    compensate : bool
        After a breakaway, keep the friction it measured in the offset, in the direction of
        motion: the moving link is then the damped spring without friction and comes to rest near
        the target, one pulse instead of one per count.
    compress_reference : bool
        Shorten a sigmoid goal's duration to as fast as half the tilt limit allows (a factor 0.5
        to 1, :meth:`PreciseLinkMove._reference_compression`); the final approach takes care of
        the rest.
    compensation : float
        Fraction of the measured friction kept in the offset. 1: all of it, static and kinetic
        friction being taken as equal.
    stuck_cap : float
        Longest no-motion time the stuck test asks for, s. Under a push so small that a free link
        would take longer to show two counts, the link is at rest near the law's rest point and
        only a ramp can move it: waiting longer only costs time. 0.3 s, as ``stuck_time``.
    brake : bool
        Take the spring's push away when the link moves into the target's count.
    stop_brake : bool
        Take it away already where the friction found and the damping can stop the link at the
        target (:meth:`PreciseLinkMove._stop_distance`).
    learn_friction : bool
        Measure friction from the motion towards the target in phase MOVING and start the
        approach as soon as it shows that the link will stop short
        (:meth:`PreciseLinkMove._learn`).
    learn_window : float
        Length of motion that measurement averages over, s. 0.3 s: four ``servo_lag``, so an
        error in the lag costs little of the integral.
    servo_lag : float
        Delay of the tilt servo behind its setpoint, s: the prototype's, some 70 ms.
    """

    resolution: float = PROTOTYPE_RESOLUTION
    tilt_margin: float = 0.93
    ramp_rate: float = 0.3 * DEG
    done_time: float = 0.25
    still_time: float = 0.08
    stuck_time: float = 0.3
    filter_time: float = 0.04
    velocity_filter: float = 0.02
    detection_delay: float = 0.3
    compensate: bool = True
    compress_reference: bool = True
    compensation: float = 1.0
    stuck_cap: float = 0.3
    brake: bool = True
    stop_brake: bool = True
    learn_friction: bool = True
    learn_window: float = 0.3
    servo_lag: float = 0.07

    def override(self, **changes) -> PreciseSettings:
        """These settings with the named ones changed.

        Raises
        ------
        TypeError
            If a name is not one of the settings.
        """
        check_setting_names(self, changes)
        return replace(self, **changes)


@dataclass
class EncoderFilter:
    """The precise law's view of the encoder: the learned count, the filters, motion detection.

    Attributes
    ----------
    resolution : float
        The encoder count, rad: the smallest non-zero step of the angle seen so far (first the
        settings' ``resolution``).
    pf : float
        The filtered (averaged) measured angle, rad; NaN before the first sample.
    vf : float
        The low-passed velocity estimate, rad/s.
    anchor : float
        ``pf`` when the link last moved (by 0.8 count), rad.
    still_since : float
        Time of that motion, s.
    last_raw : float
        The last measured angle, rad.
    t_prev : float
        Time of the last sample, s.
    final : float
        The estimate the move ended on (its result's angle), rad; NaN before.
    """

    resolution: float
    pf: float = math.nan
    vf: float = 0.0
    anchor: float = math.nan
    still_since: float = 0.0
    last_raw: float = math.nan
    t_prev: float = math.nan
    final: float = math.nan


@dataclass
class ApproachState:
    """The stick-slip ramp's and the final approach's state (the ramp also unsticks the link while
    it tracks a sigmoid).

    Attributes
    ----------
    I : float
        The offset on psi.
    ramping : bool
        A ramp is running.
    ramp_since, ramp_dir : float
        Its start time (s) and its direction (+-1).
    I_before : float
        The offset before the ramp's start, restored if the ramp's motion was no breakaway.
    inside : bool
        The estimate was inside the target's count at the last sample.
    rate_scale : float
        Factor on the ramp's rate, halved by each overshoot (0.25 at least).
    last_break : float
        The friction (in psi) found at the last breakaway; 0: none yet.
    pulse_f : float
        The friction found at the breakaway of the running pulse.
    t_track, t_app : float
        Times of the last sample of the tracking ramp and of the approach, s.
    since : float
        Time the approach started, s; NaN before.
    window : deque
        (t, v, commanded acceleration) of the motion the friction is measured over.
    window_level : int
        The rung that window was taken on.
    """

    I: float = 0.0
    ramping: bool = False
    ramp_since: float = 0.0
    ramp_dir: float = 0.0
    I_before: float = 0.0
    inside: bool = False
    rate_scale: float = 1.0
    last_break: float = 0.0
    pulse_f: float = 0.0
    t_track: float = math.nan
    t_app: float = math.nan
    since: float = math.nan
    window: deque = field(default_factory=deque)
    window_level: int = -1


@dataclass(init=False)
class PreciseLinkMove(LinkMove):
    """A :class:`LinkMove` that ends within one encoder count of its target.

    The interface of :class:`~gravsnake_control.laws.move.LinkMove`. Phases: ESCAPE, MOVING (the
    goal's law, then the certified stiffening ladder once the reference is done), APPROACH (the
    stick-slip final approach), STOPPING, DONE.

    Parameters
    ----------
    spec : MoveSpec
        As admitted by :func:`gravsnake_control.laws.move.admit` (the admission is the paper's: the
        goal's gains are certified; the stiffer rungs are certified here, lazily).
    t0 : float, optional
        Time origin; default the first sample's time.
    settings : PreciseSettings, optional
        The law's tuning; default :class:`PreciseSettings`'s defaults.
    **overrides
        Single settings changed from ``settings`` (e.g. ``ramp_rate``, ``resolution``).

    Attributes
    ----------
    settings : PreciseSettings
        The law's tuning (frozen).
    level : int
        Current rung of the ladder.
    breakaways : int
        Number of stick-slip pulses so far.
    estimate : float
        Filtered position estimate (joint angle, rad): averaged count plus half a count.
    pulses : list
        (time from the first sample s, error deg, friction found in psi) of each pulse.
    encoder : EncoderFilter
        The learned count and the filters.
    approach : ApproachState
        The ramp's and the final approach's state.
    """

    Settings = PreciseSettings      # the settings class of the law (a subclass may have its own)

    settings: PreciseSettings
    level: int
    breakaways: int
    estimate: float
    pulses: list
    encoder: EncoderFilter
    approach: ApproachState
    _ladder: list | None
    _next_check: int
    _compression: float

    def __init__(self, spec: MoveSpec, t0: float | None = None, *, settings: PreciseSettings | None = None,
                 **overrides) -> None:
        if settings is None:
            settings = self.Settings()
        elif not isinstance(settings, self.Settings):
            raise TypeError(f"settings of {type(self).__name__} are a {self.Settings.__name__}, "
                            f"not a {type(settings).__name__}")
        self.settings = settings.override(**overrides) if overrides else settings
        self.level, self.breakaways, self.estimate, self.pulses = 0, 0, math.nan, []
        self.encoder, self.approach = EncoderFilter(self._precise.resolution), ApproachState()
        self._ladder, self._next_check, self._compression = None, 0, 1.0
        super().__init__(spec, t0)          # LinkMove's state, then __post_init__

    def __post_init__(self):
        if not self.spec.escape_tilt:
            # escape with all the tilt the margin allows (the paper's move uses 0.8 of the limit):
            # the gravity torque near th = 0 goes with sin th sin theta1, friction must be beaten
            self.spec = replace(self.spec, escape_tilt=self._precise.tilt_margin * self.spec.tilt_limit)
        super().__post_init__()
        self._compression = self._reference_compression()
        if self.phase != MovePhase.ESCAPE:
            self.sigmoid.tf1 *= self._compression
        # Build the ladder now (tens to a few hundred ms): not inside a 500 Hz update later.
        _ = self.ladder

    @property
    def _precise(self) -> PreciseSettings:
        """The settings of the precise law this move runs (a law built on it keeps them in its own)."""
        return self.settings

    def _reference_compression(self) -> float:
        """Factor (0.5..1) on the sigmoid's duration: as fast as half the tilt limit allows.

        The goal's tf1 is usually chosen with room to spare (the tilt of the nominal (22) move is
        often a fraction of the limit); the lag of (22) behind its reference, and so the tilt,
        grows like 1/tf1^2, so a reference ``sqrt(nominal tilt / (0.5 limit))`` times as long
        keeps the nominal tilt near half the limit. The final approach takes care of the rest.
        """
        s, g = self.spec, self.spec.gains
        if g.is_step or not self._precise.compress_reference:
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
            self._ladder = build_ladder(s.thf, s.gains, s.A, self._precise.tilt_margin * s.tilt_limit)
        return self._ladder

    @property
    def gains(self) -> Gains:
        """The gains of the current rung."""
        return self.ladder[self.level].gains

    def _observe(self, t: float, angle: float, velocity: float) -> None:
        """Filters, the learned count, and motion detection (in counts of the filtered angle)."""
        p, enc = self._precise, self.encoder
        if math.isfinite(enc.last_raw):
            d = abs(angle - enc.last_raw)
            if 1e-9 < d < 0.99 * enc.resolution:
                enc.resolution = d
        enc.last_raw = angle
        dt = t - enc.t_prev if math.isfinite(enc.t_prev) else 0.0
        enc.t_prev = t
        if not math.isfinite(enc.pf):
            enc.pf, enc.vf, enc.anchor, enc.still_since = angle, velocity, angle, t
        else:
            a = min(1.0, dt / p.filter_time) if p.filter_time > 0 else 1.0
            enc.pf += a * (angle - enc.pf)
            b = min(1.0, dt / p.velocity_filter) if p.velocity_filter > 0 else 1.0
            enc.vf += b * (velocity - enc.vf)
        self.estimate = enc.pf + 0.5 * enc.resolution
        if abs(enc.pf - enc.anchor) > 0.8 * enc.resolution:
            enc.anchor, enc.still_since = enc.pf, t

    def _still(self, t: float, for_time: float) -> bool:
        return t - self.encoder.still_since >= for_time

    def _stuck(self, t: float, th: float, at_least: float) -> bool:
        """No count change for long enough that a free link under the present tilt would have moved.

        From rest under the commanded acceleration ``a = A |sin th sin theta1|`` a free link
        moves two counts in ``sqrt(4 res / a)``; a link that shows none for that long (and at
        least ``at_least``) is held by friction. At a turnaround of a swing the link is slow but
        under a large acceleration, so it is not mistaken for a stuck one.
        """
        a = self.spec.A * abs(math.sin(th) * math.sin(self.tilt))
        need = math.sqrt(4.0 * self.encoder.resolution / a) if a > 0 else math.inf
        return self._still(t, max(at_least, min(need, self._precise.stuck_cap)))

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
        s, p, sg, ap = self.spec, self._precise, self.sigmoid, self.approach
        if self.t0 is None:           # the first sample is the move's time origin
            self.t0 = sg.t0 = t
        if self.phase in (MovePhase.ESCAPE, MovePhase.STOPPING, MovePhase.DONE):
            self._observe(t, angle, velocity)
            escaping = self.phase == MovePhase.ESCAPE
            out = super().update(t, angle, velocity)
            if escaping and self.phase == MovePhase.MOVING:      # handed over to the sigmoid
                sg.tf1 *= self._compression
            return out
        ended = self._take_sample(t, angle, velocity)
        if ended is not None:
            return ended
        th_f = s.thf
        limit = p.tilt_margin * s.tilt_limit
        if self.phase in (MovePhase.MOVING, MovePhase.SETTLING):
            ref, dref, ddref = law.sigmoid_reference(t - sg.t0, sg.th0, th_f, sg.tf1) \
                if sg.tf1 > 0 else (th_f, 0.0, 0.0)
            ref, dref, ddref = float(ref), float(dref), float(ddref)
            reference_done = sg.tf1 == 0 or t - sg.t0 >= sg.tf1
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
                if abs(e_ref) > self.encoder.resolution and self._still(t, p.still_time):
                    sgn = math.copysign(1.0, e_ref)
                    if sgn != math.copysign(1.0, ap.I) and ap.I:
                        ap.I = 0.0
                    dt = max(t - ap.t_track, 0.0) if math.isfinite(ap.t_track) else 0.0
                    ap.I += sgn * p.ramp_rate * gains.k / max(abs(math.sin(th)), 0.05) * dt
                    ap.I = max(-1.0, min(1.0, ap.I))
                ap.t_track = t
            ref_i = ref + ap.I / gains.k1 if not reference_done else ref
            out, _ = law.clip_desired_tilt(law.desired_tilt(th, velocity, ref_i, gains, s.A, dref, ddref), limit)
            if reference_done and p.learn_friction and self._learn(t, th, s.target - self.estimate, out):
                pass    # friction measured in motion: the approach has started
            elif reference_done and self._stuck(t, th, p.stuck_time):
                self.phase = MovePhase.APPROACH
                ap.since = t
                ap.I = 0.0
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
            self.stop(t, OutcomeCode.TIMEOUT, f"{s.joint} did not settle within the timeout of {s.timeout:g} s")
            return self._finish(self._stopping(t))
        return None

    def _finish(self, out: DesiredTilt) -> DesiredTilt:
        self.tilt = out.theta1d
        self.max_tilt = max(self.max_tilt, abs(out.theta1d))
        return out

    def _approach(self, t: float) -> DesiredTilt:
        """The stick-slip final approach (see the module docstring)."""
        s, p, ap, enc = self.spec, self._precise, self.approach, self.encoder
        res = enc.resolution
        th = enc.pf + s.offset + 0.5 * res          # position estimate, law coordinate
        if self.samples >= self._next_check:
            self._next_check = self.samples + 5
            self._try_climb(th, enc.vf)
        g = self.gains
        e = s.target - self.estimate
        dt = max(t - ap.t_app, 0.0) if math.isfinite(ap.t_app) else 0.0
        ap.t_app = t
        sgn = math.copysign(1.0, e)
        rate = ap.rate_scale * p.ramp_rate * g.k / max(abs(math.sin(th)), 0.05)   # psi per s
        inside = abs(e) <= 0.5 * res + 1e-12
        entered, ap.inside = inside and not ap.inside, inside
        if inside:
            # inside the target's count: hold, and end once at rest long enough
            if entered and p.brake and (ap.ramping or not self._still(t, p.stuck_time)):
                # Moving into the count: take the spring's push away (net push 0, only the damping
                # k2) so that friction stops the link here instead of carrying it through.
                if ap.ramping:
                    self._breakaway(t, e, rate, th, g)
                ap.I = -g.k1 * e
            ap.ramping = False
            if self._still(t, p.done_time):
                self.reference = s.target
                out = self._tilt(th, g)
                self.tilt = out.theta1d
                enc.final = self.estimate   # the filtered count's centre
                self.stop(t, OutcomeCode.SUCCESSFUL, f"{s.joint} at rest at {math.degrees(self.estimate):.3f} deg "
                          f"(estimated error {math.degrees(self.estimate - s.target):+.3f} deg) after "
                          f"{self.breakaways} stick-slip pulses, rung {self.level}")
                return self._stopping(t)
        elif self._stuck(t, th, p.still_time):
            if not ap.ramping or ap.ramp_dir != sgn:
                ap.I_before = ap.I
                if ap.ramp_dir and ap.ramp_dir != sgn:
                    ap.rate_scale = max(0.25, 0.5 * ap.rate_scale)   # overshot: gentler
                    rate *= 0.5
                if ap.last_break:
                    # start just below the friction learned so far (after a reversal, or after a
                    # brake that took the push away short of the target)
                    start = sgn * 0.6 * ap.last_break - g.k1 * e
                    if sgn * start > sgn * ap.I:
                        ap.I = start
                ap.ramping, ap.ramp_dir, ap.ramp_since = True, sgn, t
            ap.I = max(-1.0, min(1.0, ap.I + sgn * rate * dt))
        elif ap.ramping:
            # Breakaway: the filtered count moved.
            f = self._breakaway(t, e, rate, th, g)
            if f is not None and p.compensate:
                # friction compensation: the moving link is the damped spring without friction
                # and comes to rest near the target (one pulse instead of one per count)
                ap.I = ap.ramp_dir * p.compensation * f
            ap.pulse_f = f or 0.0
        elif p.stop_brake and ap.pulse_f and enc.vf * sgn > 0 \
                and abs(e) <= self._stop_distance(abs(enc.vf), ap.pulse_f, th, g):
            # Moving towards the target and as close as the measured friction and the damping can
            # stop it: take the spring's push away (as the brake at the count, only earlier).
            ap.I = -g.k1 * e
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
        p, ap = self._precise, self.approach
        v = self.encoder.vf
        sgn = math.copysign(1.0, e)
        buf = ap.window
        if not (v * sgn > 0 and abs(e) > 2.0 * self.encoder.resolution) or self.level != ap.window_level:
            buf.clear()
            ap.window_level = self.level
            return False
        buf.append((t, v, self.spec.A * math.sin(th) * math.sin(out.theta1d)))
        t0 = t - p.learn_window
        if buf[0][0] > t0 - p.servo_lag:
            return False
        while len(buf) > 2 and buf[1][0] <= t0 - p.servo_lag:
            buf.popleft()
        acc, v0 = 0.0, None
        for (ta, va, aa), (tb, _, _) in zip(buf, list(buf)[1:]):
            # the command at ta acts on [ta + lag, tb + lag]
            lo, hi = max(ta + p.servo_lag, t0), min(tb + p.servo_lag, t)
            if hi > lo:
                acc += aa * (hi - lo)
            if v0 is None and tb >= t0:
                v0 = va
        F = sgn * (acc - (v - v0)) / p.learn_window
        g = self.gains
        b = self._push_per_psi(th, g)
        f = F / b if b > 0 else 0.0
        if not f > g.k1 * abs(e):
            return False
        self.phase = MovePhase.APPROACH
        ap.since = t
        ap.I = sgn * p.compensation * f
        ap.pulse_f = ap.last_break = f
        ap.ramp_dir = sgn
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
        return d + v * self._precise.servo_lag     # the tilt servo applies the brake this late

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
        ap = self.approach
        ap.ramping = False
        b = self._push_per_psi(th, g)
        tau = (4.8 * self.encoder.resolution / (b * rate)) ** (1.0 / 3.0) if b * rate > 0 else math.inf
        if t - ap.ramp_since < 0.5 * tau:
            ap.I = ap.I_before
            return None
        self.breakaways += 1
        back = min(rate * (t - ap.ramp_since), rate * self._precise.detection_delay)
        ap.I -= ap.ramp_dir * back
        f = abs(g.k1 * e + ap.I)
        if ap.last_break:
            f = min(f, 1.5 * ap.last_break)
        ap.last_break = f if not ap.last_break else min(ap.last_break, f)
        self.pulses.append((t - self.t0, math.degrees(e), f))
        return f

    def _stopping(self, t: float) -> DesiredTilt:
        # The result's angle is the estimate the move ended on (the noise-averaged count plus half
        # a count, good to half a count), not the last raw sample: that is a count's lower edge,
        # and encoder noise may have flipped it by a count.
        if self.phase != MovePhase.DONE and math.isfinite(self.encoder.final):
            self.angle = self.encoder.final
        return super()._stopping(t)

    def _tilt(self, th: float, g: Gains) -> DesiredTilt:
        s = self.spec
        ref = s.thf + self.approach.I / g.k1
        out, _ = law.clip_desired_tilt(law.desired_tilt(th, self.encoder.vf, ref, g, s.A),
                                       self._precise.tilt_margin * s.tilt_limit)
        return out
