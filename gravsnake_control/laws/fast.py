"""The time-optimal law: bang-bang tilt with one switch on the braking curve, as feedback.

Pure Python, no rclpy. :class:`FastLinkMove` (law ``'fast'``) is a drop-in
:class:`~gravsnake_control.laws.move.LinkMove` that runs close to the bound of one rest-to-rest
move on the reduced model (10) under the tilt limit (:func:`gravsnake_control.laws.bound.minimum_time`,
computed at a goal's admission and reported by the controller) and ends within the target's
encoder count; :class:`FastSettings` is its tuning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from gravsnake_control.laws.bound import minimum_time
from gravsnake_control.laws.law import DesiredTilt
from gravsnake_control.errors import OutcomeCode
from gravsnake_control.laws.move import MovePhase, MoveSpec
from gravsnake_control.laws.precise import PreciseLinkMove, PreciseSettings, check_setting_names
from gravsnake_control.units import DEG

__all__ = ["FastLinkMove", "FastSettings", "ObserverState", "TiltReference", "Course"]

_STILL = 2e-3       # rad/s: the observer's friction fades in below this speed
_PRECISE_NAMES = frozenset(f.name for f in fields(PreciseSettings))


# rad: a locked link's tilt, steered back to 0, ends here (an eighth of a tilt count): the last
# step of the setpoint moves the base by under 0.02 deg
LOCKED_END = 2e-4
# counts: a link stopped this far past the aim under a braking tilt is thrown back towards it,
# and that motion is landed at the aim (FastLinkMove._settle); nearer, a landing the other way
# overshoots again, and braking the fall lets the link settle in or beside the target's count
REVERSE_LANDING = 2.0
# s: a link at rest short of the aim and outside the target's count creeps once its count has
# stood this long, instead of after settle_time: the creep's push then replaces the braking tilt
# the landing left, not a tilt already back at 0 (FastLinkMove._settle; at long sample periods,
# slow_period, the count is too coarse a sign of rest and settle_time holds)
EARLY_CREEP = 0.01


@dataclass(frozen=True)
class FastSettings:
    """The fast law's tuning: fixed for a move, the same at every sample.

    A move takes it whole (``FastLinkMove(spec, settings=...)``) or these defaults with some
    changed by keyword (``FastLinkMove(spec, landing_time=...)``, :meth:`override`; a name of
    :class:`~gravsnake_control.laws.precise.PreciseSettings` changes ``precise``). The stages they
    tune are in :class:`FastLinkMove`'s docstring. Counts are encoder counts.

    Attributes
    ----------
    bang_margin : float
        Fraction of ``spec.tilt_limit`` commanded at full tilt. 0.98 leaves 2 % of the limit
        (0.03 deg of 1.5 deg) for the servo's error in tracking the tilt reference.
    brake_fraction : float
        Fraction of the full-tilt deceleration the braking curve is drawn for. 0.9 keeps 10 % of
        it in reserve: the braking law corrects the model's error with it (the authority is
        learned at full tilt before the switch, so the error left is mostly friction's).
    brake_period, brake_period_fraction : float
        At long sample periods the reserve grows: the curve is drawn for at most
        ``brake_period_fraction (1 - period / brake_period)`` of full deceleration (``brake_period``
        in s; 0: ``brake_fraction`` at any rate), since the switch comes up to a period late and
        the observer's state is about a period old. 0.1 s and 0.96: 0.86 at 100 Hz; at 250 Hz and
        faster that is above ``brake_fraction``, which holds there.
    tilt_accel : float
        Largest acceleration of the tilt reference, rad/s^2. 30: full tilt from 0 in 60 ms.
    reversal_accel : float
        The tilt reference's acceleration through the switch, rad/s^2. 10, slower than
        ``tilt_accel``: the kick goes with the square of the tilt's rate; a full reversal takes
        0.15 s.
    tilt_gain : float
        The tilt reference's linear zone near its target, 1/s: its rate is ``tilt_gain`` times its
        distance from the target there, critically damped with the rate's gain (4 ``tilt_gain``);
        at 40/s it follows a ramp 25 ms late.
    landing_rate : float
        The tilt reference's largest rate from the landing on, rad/s: the kick (``c theta1'^2``)
        stays small while the link lands.
    observer_bandwidth : float
        The observer's triple pole, rad/s. 20: it settles in a few tenths of a second, with
        ``w dt`` = 0.04 at 500 Hz.
    dead_zone : float
        Landing and settling, the observer takes any position within this of the count's centre,
        counts: the count says no more.
    lead : float
        The braking law acts on the state this far ahead, s: 20 ms, about the tilt reference's
        lag (1 / ``tilt_gain``).
    latency_decay, latency_max : float
        The samples' latency (:attr:`FastLinkMove.sample_age`: how late each reaches the law) is
        held as its recent peak, which falls by ``latency_decay`` s a second (0.1: a 10 ms late
        sample counts for 0.1 s) and counts up to ``latency_max`` s. The switch and the braking
        law act on the state that much further ahead: their command reaches the tilt that much
        later too, and a switch a jittery stream delivers 10 ms late overshoots by 0.2 deg at
        20 deg/s. In lock-step the age is 0.
    landing_time, landing_fraction : float
        The landing's duration: at most ``landing_time`` (s), ``landing_fraction`` of the move's
        minimum time on short moves. 0.18 s and 0.18: the landing costs half its duration over
        full braking, so it is kept as short as the lock still finds the link slow.
    stop_room : float
        Near and past the aim the landing stops within this, counts.
    landing_cap : float
        Landing, the braking tilt is held under ``landing_cap`` times the tilt that falls to 0 at
        ``landing_rate`` just as the deceleration it gives stops the link (``theta^2 = 2
        landing_rate v / K``, ``K`` the acceleration per unit of sin tilt); 0: no cap. More tilt
        stops the link before it is 0, and what is left throws the link back by several counts.
    slow_period : float
        From this sample period on, s, the landing's cap and the creep's ``creep_lock_speed``
        apply. 7 ms (slower than about 140 Hz): at 100 Hz the observer lags the landing and its
        speed at creep speeds is coarse, so a link often stops under a braking tilt and is thrown
        back; at 500 Hz the lock catches the link in flight (its readings in the count take 6 ms),
        and at 250 Hz the cap makes the campaign's slowest moves slower.
    lock_speed : float
        The observer's speed under which the link may lock on the fly, rad/s. 1.5 deg/s: the link
        moves 0.045 deg in ``lock_lead``, half a count, before the brake holds.
    lock_lead : float
        The lock also wants the state this much later within ``lock_margin`` of the aim, s: about
        the time the brake takes to hold.
    lock_margin : float
        Largest distance of the observed state from the aim at a lock, now and ``lock_lead``
        later, counts: under half a count.
    lock_samples : int
        Readings in the target's count in a row before a lock: one noisy reading is not the count.
    creep_lock_speed : float
        Creeping at long sample periods (``slow_period``), the lock wants the link slower than this
        instead of ``lock_speed``, rad/s: 1 deg/s. A creep that hunts about the count passes it
        faster than it creeps, and the observer's speed there is coarse: a lock at 1.5 deg/s can
        end a count off; 0: ``lock_speed``.
    settle_time : float
        Time at rest in stage settle before the move arrives (in the target's count) or creeps, s.
    creep_speed : float
        Speed of the creep towards the aim, rad/s: 0.6 deg/s, under ``lock_speed``, so the creep
        can lock as it arrives.
    creep_decel : float
        The creep slows into the aim at this, rad/s^2.
    creep_ramp : float
        The creep's push grows this fast while the link sticks, rad/s^3: more friction than
        learned.
    creep_tilt : float
        Largest creep tilt, as a fraction of the full tilt's sine.
    creep_timeout : float
        Longest creep, s; then the precise law's approach takes over.
    creep_range : float
        Farther than this from the aim a settled link starts a new bang-bang instead of a creep,
        counts (twice at most).
    speed_gain : float
        The creep's feedback on the observer's speed, 1/s.
    adapt : bool
        Learn the authority (accelerating) and the friction (braking).
    friction_prior : float
        The observer's friction at the start, as a fraction of the description's Coulomb
        friction (``spec.friction``); braking, the law learns the plant's from there. Accelerating
        cannot tell friction from the authority, and braking gets friction's help, so without it
        the switch comes early on a link with friction. 0.5: a prior above the plant's friction
        makes the switch late (an overshoot and a creep back), one below it only early, and
        plants range over 0-2x the calibrated friction. It is 0 where the sample period and the
        samples' latency add up to more than ``slow_period``: the law acts on an older state there,
        its landing is less sure, and an overshoot costs more than the early switch.
    authority_after : float
        The authority is learned from this long after the first sample on (at full tilt only), s.
    authority_time, friction_time : float
        Time constants of the authority's and the friction's learning, s.
    disturbance_filter : float
        Time constant of the low-pass on the observer's residual acceleration the law uses, s.
    brake_gain : float
        After a lock on the fly the tilt brakes what motion the observer still sees, this fast,
        1/s.
    brake_time : float
        For at most this long, s.
    precise : PreciseSettings
        The precise law's settings, for what the fast law runs of it (the encoder filters, ESCAPE,
        the approach after a long creep or without a bound). Its ``done_time`` is 0.15 s (the
        precise law's own 0.25 s): the filters have settled during the creep. Change single ones
        with :meth:`override` (``PreciseSettings()`` has the precise law's ``done_time``).
    """

    bang_margin: float = 0.98
    brake_fraction: float = 0.9
    brake_period: float = 0.1
    brake_period_fraction: float = 0.96
    tilt_accel: float = 30.0
    reversal_accel: float = 10.0
    tilt_gain: float = 40.0
    landing_rate: float = 0.2
    observer_bandwidth: float = 20.0
    dead_zone: float = 0.4
    lead: float = 0.02
    latency_decay: float = 0.1
    latency_max: float = 0.05
    landing_time: float = 0.18
    landing_fraction: float = 0.18
    stop_room: float = 0.1
    landing_cap: float = 1.0
    slow_period: float = 0.007
    lock_speed: float = 1.5 * DEG
    lock_lead: float = 0.03
    lock_margin: float = 0.4
    lock_samples: int = 3
    creep_lock_speed: float = 1.0 * DEG
    settle_time: float = 0.05
    creep_speed: float = 0.6 * DEG
    creep_decel: float = 0.1
    creep_ramp: float = 2.0
    creep_tilt: float = 0.5
    creep_timeout: float = 1.0
    creep_range: float = 4.0
    speed_gain: float = 15.0
    adapt: bool = True
    friction_prior: float = 0.5
    authority_after: float = 0.2
    authority_time: float = 0.1
    friction_time: float = 0.1
    disturbance_filter: float = 0.1
    brake_gain: float = 10.0
    brake_time: float = 1.0
    precise: PreciseSettings = PreciseSettings(done_time=0.15)

    def override(self, **changes) -> FastSettings:
        """These settings with the named ones changed; a name of the precise law's settings (not
        one of the fast law's) changes ``precise``.

        Raises
        ------
        TypeError
            If a name is a setting of neither.
        """
        own = {f.name for f in fields(self)}
        precise = {k: changes.pop(k) for k in list(changes) if k not in own and k in _PRECISE_NAMES}
        check_setting_names(self, changes)
        if precise:
            changes["precise"] = changes.get("precise", self.precise).override(**precise)
        return replace(self, **changes)


@dataclass
class ObserverState:
    """The observer's estimate of the link and what it has learned (:meth:`FastLinkMove._observe_state`).

    Attributes
    ----------
    x, v : float
        Angle (law coordinate, rad; NaN before the first sample) and rate (rad/s).
    t : float
        Time of its last sample, s.
    disturbance : float
        Its residual acceleration ``d``, rad/s^2.
    authority : float
        The learned authority ``a``: measured over modelled acceleration.
    friction : float
        The learned friction ``f``, rad/s^2.
    d_law, t_law : float
        ``d`` low-passed for the law, and the time of the law's last sample, s.
    g_acc : float
        ``|A sin th sin theta1|`` at the end of the accelerating stage, rad/s^2.
    latency : float
        The samples' recent peak latency, s (``latency_decay``).
    """

    x: float = math.nan
    v: float = 0.0
    t: float = math.nan
    disturbance: float = 0.0
    authority: float = 1.0
    friction: float = 0.0
    d_law: float = 0.0
    t_law: float = math.nan
    g_acc: float = 0.0
    latency: float = 0.0


@dataclass
class TiltReference:
    """The tilt reference, the law's own trajectory the servo tracks (:meth:`FastLinkMove._steer`).

    Attributes
    ----------
    angle, rate, accel : float
        The reference's tilt (rad), rate (rad/s) and acceleration over the next period (rad/s^2).
    t : float
        Time it was last advanced to, s.
    dt : float
        The last sample period, s: 2 ms (500 Hz) until there is one.
    period : float
        The sample period low-passed over some ten samples, each counted at most 1.5 times the
        estimate, s (NaN before the first period; ``dt`` stands in): what the braking curve's
        reserve and the slow-rate rules (``slow_period``) go by, so that a late sample or a stall
        of the stream does not move them.
    """

    angle: float = 0.0
    rate: float = 0.0
    accel: float = 0.0
    t: float = math.nan
    dt: float = 0.002
    period: float = math.nan


@dataclass
class Course:
    """The main phase's course: its direction, the landing, the lock's readings, the creep.

    Attributes
    ----------
    direction : float
        Direction of the move in th (+-1).
    landing : float
        The landing's duration, s (set at the main phase's start).
    in_count : int
        Readings in the target's count in a row.
    flying : bool
        Locked on the fly and braking what motion is left (STOPPING).
    creep_since, creep_dir, push : float
        The creep's start (s), direction (+-1) and its push for friction (rad/s^2).
    """

    direction: float = 0.0
    landing: float = math.nan
    in_count: int = 0
    flying: bool = False
    creep_since: float = 0.0
    creep_dir: float = 0.0
    push: float = 0.0


@dataclass(init=False)
class FastLinkMove(PreciseLinkMove):

    """Law ``'fast'``: bang-bang with one switch on the braking curve, landed into the brake.

    A :class:`~gravsnake_control.laws.precise.PreciseLinkMove` (same interface; the settings a
    :class:`FastSettings`, named below) whose main phase (MOVING) runs in stages (``stage``) on an
    observer's state:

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
      holds the friction beyond ``f``'s prior, which accelerating cannot tell from it); the curve
      counts on ``f``'s braking too. The curve's reserve grows with the
      sample period (``brake_period``).
    * *brake*: the constant tilt that brings the state ``lead`` ahead onto the landing's start,
      as feedback; braking, the residual separates friction: ``f`` and ``a`` are corrected so
      that the accelerating phase stays explained.
    * *land*: the deceleration falls linearly to 0 over the landing time ``T``
      (``min(landing_time, landing_fraction x minimum time)``), ``2 w^2 / (3 D)`` to the aim
      (halfway from the centre of the target's count to the target), less what friction gives
      while the link moves; the reference's rate is held under ``landing_rate`` from here on.
      At long sample periods (``slow_period``: 100 Hz) the tilt is also capped so that ``landing_rate``
      takes it to 0 as the link stops (``landing_cap``): a link stopped under a braking tilt is
      thrown back by several counts.
    * *lock*: as soon as the readings show the target's count (``lock_samples`` in a row) and the
      observer has the link slower than ``lock_speed`` and within ``lock_margin`` counts of the
      aim, also ``lock_lead`` later, the move arrives: the brake stops the link where it is (it
      moves about ``lock_speed x lock_lead``, 0.05 deg, before it holds). Then (STOPPING) the
      tilt brakes what motion the observer still sees and returns to 0: a brake that does not
      engage leaves the link near the target instead of under a braking tilt.
    * *settle*: stopped elsewhere, the tilt goes to 0; at rest in the count after ``settle_time``
      the move arrives, outside it *creep*: towards the aim at ``creep_speed`` (observer speed
      feedback, friction compensated, a push that ramps up while the link sticks) until the lock
      (at long sample periods under ``creep_lock_speed``);
      more than ``creep_range`` counts off, a new bang-bang from there (twice at most). A link
      stopped more than ``REVERSE_LANDING`` counts past the aim under a braking tilt, which
      throws it back, is landed at the aim the other way.
    * After ``creep_timeout`` of creeping the precise law's approach takes over; a move whose bound
      is infinite (it starts or passes at ``sin th = 0``) runs the precise law throughout.

    The description's Coulomb friction (``spec.friction``) gives ``f`` its start
    (``friction_prior``); the plant's friction and the model's error come from the motion (``f``,
    ``a``, ``d``); no servo value is given to the law: the servo only has to track its reference.

    Parameters
    ----------
    spec : MoveSpec
        As admitted by :func:`gravsnake_control.laws.move.admit`.
    t0 : float, optional
        Time origin; default the first sample's time.
    settings : FastSettings, optional
        The law's tuning; default :class:`FastSettings`'s defaults.
    log : list, optional
        A list to append (t, stage, th, v, d, distance to the aim, tilt reference) to at every
        sample of the main phase.
    **overrides
        Single settings changed from ``settings`` (e.g. ``landing_time``; the precise law's, e.g.
        ``resolution``, change ``settings.precise``).

    Attributes
    ----------
    settings : FastSettings
        The law's tuning (frozen).
    stage : str
        The main phase's stage: accelerate, brake, land, settle, creep, done ("" before it starts).
    arrived_at : float
        Time from the move's first sample at which it arrived (the lock command), s; NaN before.
    switched_at, handed_over_at : float
        Times of the switch to braking and of the main phase's end, s from the first sample.
    handover_reason : str
        How the main phase ended: "landed", "crept", "creep too long" (the approach took over),
        "no bound" (the precise law throughout).
    bound : float
        :func:`minimum_time` of the move on the controller's model, s.
    creeps, restarts : int
        How often the move crept, and started a new bang-bang.
    observer : ObserverState
        The observer's estimate, and the learned authority and friction.
    tilt_ref : TiltReference
        The tilt reference.
    course : Course
        The main phase's direction, landing, lock readings and creep.
    log : list or None
        As given.
    """

    Settings = FastSettings

    settings: FastSettings
    observer: ObserverState
    tilt_ref: TiltReference
    course: Course
    stage: str
    bound: float
    arrived_at: float
    switched_at: float
    handed_over_at: float
    handover_reason: str
    creeps: int
    restarts: int
    log: list | None

    def __init__(self, spec: MoveSpec, t0: float | None = None, *, settings: FastSettings | None = None,
                 log: list | None = None, **overrides) -> None:
        self.observer, self.tilt_ref, self.course = ObserverState(), TiltReference(), Course()
        self.stage, self.handover_reason = "", ""
        self.bound = self.arrived_at = self.switched_at = self.handed_over_at = math.nan
        self.creeps = self.restarts = 0
        self.log = log
        super().__init__(spec, t0, settings=settings, **overrides)

    @property
    def _precise(self) -> PreciseSettings:
        return self.settings.precise

    def update(self, t: float, angle: float, velocity: float) -> DesiredTilt:
        """One sample of the moving joint (time s, angle rad, rate rad/s) -> the tilt setpoint."""
        if self.t0 is None:
            self.t0 = self.sigmoid.t0 = t
        if self.phase == MovePhase.MOVING and not self.stage:
            self._start(angle)
        if self.phase == MovePhase.STOPPING and self.course.flying:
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
        s, fs, co = self.spec, self.settings, self.course
        th0 = angle + s.offset + 0.5 * self.encoder.resolution
        co.direction = math.copysign(1.0, s.thf - th0)
        try:
            bound = minimum_time(th0, s.thf, s.A, fs.bang_margin * s.tilt_limit)
        except ValueError:
            # through or at sin th = 0 gravity cannot carry the link: no bang-bang, the precise law
            bound = math.inf
        if not again:
            self.observer.friction = fs.friction_prior * s.friction
            self.bound = bound
            self.tilt_ref.angle = self.tilt        # from where the escape left the tilt (0 otherwise)
            if not math.isfinite(bound):
                self.stage, self.handover_reason = "done", "no bound"
                return
        self.stage = "accelerate"
        co.landing = min(fs.landing_time, fs.landing_fraction * bound)

    # ------------------------------------------------------------ the tilt reference
    def _advance_reference(self, t: float) -> tuple[float, float]:
        """The reference at ``t`` (the last period's acceleration integrated); its mean tilt and
        mean squared rate over that period, for the observer."""
        ref = self.tilt_ref
        dt = t - ref.t if math.isfinite(ref.t) else 0.0
        ref.t = t
        mean, w2 = ref.angle, ref.rate * ref.rate
        if dt > 0:
            # each period counts for at most 1.5 of the estimate: a stall of the stream (tens of ms)
            # does not move the law onto its slow-rate rules, a rate that really drops does in ~25 samples
            ref.period = dt if not math.isfinite(ref.period) else \
                ref.period + 0.1 * (min(dt, 1.5 * ref.period) - ref.period)
            ref.dt = dt
            mean = ref.angle + 0.5 * ref.rate * dt + ref.accel * dt * dt / 6.0
            w2 = ref.rate * ref.rate + ref.rate * ref.accel * dt + ref.accel * ref.accel * dt * dt / 3.0
            ref.angle += ref.rate * dt + 0.5 * ref.accel * dt * dt
            ref.rate += ref.accel * dt
            top = self.spec.tilt_limit
            if abs(ref.angle) > top:
                ref.angle, ref.rate = math.copysign(top, ref.angle), 0.0
        return mean, w2

    def _steer(self, target: float, accel: float = 0.0, rate: float = math.inf) -> DesiredTilt:
        """The setpoint: the reference, its acceleration towards ``target`` for the next period
        (time-optimal under ``accel``, default ``tilt_accel``; critically damped near it)."""
        ref, fs = self.tilt_ref, self.settings
        e = ref.angle + ref.rate * ref.dt - target          # where the period would leave it
        acc = accel or fs.tilt_accel
        k = fs.tilt_gain
        w_d = -math.copysign(min(k * abs(e), math.sqrt(1.6 * acc * abs(e)), rate), e)
        gain = min(4.0 * k, 1.0 / ref.dt)      # deadbeat on the rate at slow sample rates
        ref.accel = max(-acc, min(acc, gain * (w_d - ref.rate)))
        return self._finish(DesiredTilt(ref.angle, ref.rate, ref.accel))

    def _period(self) -> float:
        """The sample period the law goes by (:attr:`TiltReference.period`), s."""
        ref = self.tilt_ref
        return ref.period if math.isfinite(ref.period) else ref.dt

    def _reversal(self, a: float, b: float) -> float:
        """Duration of the reference's move from tilt a to b at ``reversal_accel``, s."""
        return 2.0 * math.sqrt(abs(b - a) / (0.9 * self.settings.reversal_accel))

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
        s, res = self.spec, self.encoder.resolution
        return 0.5 * ((math.floor(s.target / res) + 0.5) * res + s.target) + s.offset

    def _remaining(self, th: float, aim: float) -> float:
        """G(aim) - G(th): the braking curve's energy per U at th (negative past the aim)."""
        return self.course.direction * math.copysign(1.0, math.sin(self.spec.thf)) * (math.cos(th) - math.cos(aim))

    def _observe_state(self, t: float, y: float, tilt: float, w2: float) -> None:
        """Observer of angle, rate and residual acceleration: the model (class docstring) with the
        reference's mean tilt and squared rate over the period predicts, the count (plus half a
        count) corrects. Landing, slow, any position inside the count is consistent with it."""
        obs, fs = self.observer, self.settings
        if not math.isfinite(obs.x):
            obs.x, obs.v, obs.t = y, 0.0, t
            return
        dt = t - obs.t
        obs.t = t
        if dt <= 0:
            return
        a = obs.authority * self.spec.A * math.sin(obs.x) * math.sin(tilt) + obs.disturbance \
            + self._kick(obs.x) * w2 - obs.friction * max(-1.0, min(1.0, obs.v / _STILL))
        obs.x += obs.v * dt + 0.5 * a * dt * dt
        obs.v += a * dt
        w = fs.observer_bandwidth
        r = y - obs.x
        if self.stage in ("land", "settle"):
            h = fs.dead_zone * self.encoder.resolution
            r -= max(-h, min(r, h))
        obs.x += min(1.0, 3.0 * w * dt) * r
        obs.v += 3.0 * w * w * dt * r
        obs.disturbance += w * w * w * dt * r

    # ------------------------------------------------------------ the law
    def _bang(self, t: float, angle: float, velocity: float) -> DesiredTilt:
        s, fs = self.spec, self.settings
        obs, ref, co = self.observer, self.tilt_ref, self.course
        ended = self._take_sample(t, angle, velocity)
        if ended is not None:
            return ended
        res = self.encoder.resolution
        self._observe_state(t, angle + s.offset + 0.5 * res, *self._advance_reference(t))
        lim = fs.bang_margin * s.tilt_limit
        th, v = obs.x, obs.v
        sig = math.copysign(1.0, math.sin(th))
        aim = self._aim()
        self.reference = s.target
        dt = t - obs.t_law if math.isfinite(obs.t_law) else 0.0
        obs.t_law = t
        lat = obs.latency = min(max(self.sample_age, obs.latency - fs.latency_decay * dt), fs.latency_max)
        obs.d_law += (obs.disturbance - obs.d_law) * min(1.0, dt / fs.disturbance_filter)
        d = obs.d_law
        K = obs.authority * s.A * math.sin(th)      # acceleration per unit of sin(tilt)
        period = self._period()
        # the curve's reserve grows with the sample period: the switch comes up to a period late
        # and the observer's estimate is about a period old
        bf = fs.brake_fraction
        if fs.brake_period > 0:
            bf = min(bf, fs.brake_period_fraction * (1.0 - period / fs.brake_period))
        U_n = bf * obs.authority * s.A * math.sin(lim)   # the curve's deceleration / |sin th|
        T = co.landing
        if self.log is not None:
            self.log.append((t - self.t0, self.stage, th, v, obs.disturbance, co.direction * (aim - th), ref.angle))
        if self.stage == "accelerate":
            if period + lat > fs.slow_period:
                obs.friction = 0.0          # an old state: no prior (friction_prior)
            if fs.adapt and t - self.t0 > fs.authority_after and abs(ref.angle) > 0.7 * lim:
                # the acceleration seen at full tilt over the model's (an integrator: the observer's
                # model carries the authority, d is what is left)
                g = co.direction * d / (s.A * abs(math.sin(th) * math.sin(ref.angle)))
                obs.authority = min(max(obs.authority + g * min(1.0, dt / fs.authority_time), 0.4), 1.6)
            obs.g_acc = abs(s.A * math.sin(th) * math.sin(ref.angle))
            # the state at the end of a reversal started now: the reference's S-curve from a0 to b0
            # (its mean tilt, 7/48 of the step in the position's integral) and the kick c * int theta1'^2
            a0, b0 = ref.angle, -co.direction * sig * lim
            # a reversal started now reaches the tilt ``lat`` later: it starts from the state then
            a_c = K * math.sin(a0) + d
            th_s, v_s = th + v * lat + 0.5 * a_c * lat * lat, v + a_c * lat
            tau = self._reversal(a0, b0)
            kick = self._kick(th_s) * 4.0 * (b0 - a0) ** 2 / (3.0 * tau)
            v_e = v_s + K * tau * 0.5 * (a0 + b0) + d * tau + kick
            x_e = th_s + v_s * tau + K * tau * tau * (0.5 * a0 + 7.0 / 48.0 * (b0 - a0)) \
                + 0.5 * d * tau * tau + 0.5 * kick * tau
            sin_e = max(abs(math.sin(x_e)), 1e-3)
            a_b = U_n * sin_e
            D_L, v_L = a_b * T * T / 6.0, 0.5 * a_b * T          # the landing's start
            vt = co.direction * v_e
            to_land = co.direction * (aim - x_e) - D_L
            if to_land > 0 and vt * vt < v_L * v_L + 2.0 * U_n * (self._remaining(x_e, aim) - D_L * sin_e) \
                    + 2.0 * obs.friction * to_land:
                return self._steer(-b0)
            self.stage = "brake"
            self.switched_at = t - self.t0
        if self._can_lock(angle, aim):
            return self._lock(t, angle)
        if self.stage == "settle":
            return self._settle(t)
        if self.stage == "creep":
            return self._creep(t, th, v, aim, dt)
        # the state ``lead`` (and the samples' latency) ahead under the present reference
        L = fs.lead + lat
        a_now = K * math.sin(ref.angle) + d + self._kick(th) * ref.rate ** 2 - co.direction * obs.friction
        x_p = th + v * L + 0.5 * a_now * L * L
        vt = co.direction * (v + a_now * L)
        D_p = co.direction * (aim - x_p)
        sin_p = max(abs(math.sin(x_p)), 1e-3)
        a_b = U_n * sin_p
        D_L, v_L = a_b * T * T / 6.0, 0.5 * a_b * T
        R_p = self._remaining(x_p, aim) - D_L * sin_p
        if self.stage == "brake" and R_p > 0 and vt > v_L:
            # the constant tilt that brings the state onto the landing's start (energy over G)
            a_req = (vt * vt - v_L * v_L) / (2.0 * R_p) * sin_p
        else:
            self.stage = "land"
            if co.direction * v <= 0.1 * fs.lock_speed:
                self.stage = "settle"
                return self._settle(t)
            # deceleration falling linearly to 0 over 3 D / v; at and past the aim within stop_room
            a_req = 2.0 * max(vt, 0.0) ** 2 / (3.0 * max(D_p, fs.stop_room * res))
        if fs.adapt and obs.g_acc > 0 and co.direction * v > _STILL and \
                t - self.t0 - self.switched_at > self._reversal(lim, -lim) + 0.05:
            # Friction: braking, the model (its authority from the accelerating phase, which saw
            # a g_a - f) misses f (1 + g_b / g_a); the authority is raised to keep a g_a - f.
            ratio = abs(s.A * math.sin(th) * math.sin(ref.angle)) / obs.g_acc
            df = max(-obs.friction, -co.direction * d / (1.0 + ratio) * min(1.0, dt / fs.friction_time))
            obs.friction += df
            obs.authority += df / obs.g_acc
            obs.d_law += co.direction * df * (1.0 + ratio)
            obs.disturbance += co.direction * df * (1.0 + ratio)
            d = obs.d_law
        # friction brakes too while the link moves towards the aim (not at rest, not past it)
        comp = obs.friction * min(1.0, max(vt, 0.0) / fs.creep_speed) if D_p > 0 else 0.0
        x = (a_req - comp + co.direction * d) / (obs.authority * s.A * sin_p)
        if D_p <= 0:
            x = max(x, 0.0)           # past the aim: brake or nothing, never push on
        sl = math.sin(lim)
        if self.stage == "land" and fs.landing_cap > 0 and period > fs.slow_period:
            # the tilt that landing_rate still takes to 0 by the time this deceleration stops the
            # link (a linear fall: theta^2 = 2 rate v / K); more would stop it under a braking tilt
            # that throws it back
            sl = min(sl, math.sin(fs.landing_cap * math.sqrt(2.0 * fs.landing_rate * max(vt, 0.0)
                                                            / (obs.authority * s.A * sin_p))))
        theta1 = -co.direction * sig * math.asin(max(-sl, min(x, sl)))
        reversing = t - self.t0 - self.switched_at < self._reversal(lim, -lim) + 0.02
        return self._steer(theta1, fs.reversal_accel if reversing else 0.0,
                           fs.landing_rate if self.stage == "land" else math.inf)

    def _can_lock(self, angle: float, aim: float) -> bool:
        """The readings show the target's count, the link is slow and within ``lock_margin``
        counts of the aim, now and ``lock_lead`` later."""
        s, fs, res = self.spec, self.settings, self.encoder.resolution
        obs, co = self.observer, self.course
        if abs(s.target - (angle + 0.5 * res)) > 0.5 * res + 1e-12:
            co.in_count = 0
            return False
        co.in_count += 1
        x_lock = obs.x + obs.v * fs.lock_lead
        slow = self._period() > fs.slow_period
        v_max = fs.creep_lock_speed if self.stage == "creep" and slow and fs.creep_lock_speed > 0 else fs.lock_speed
        return co.in_count >= fs.lock_samples and abs(obs.v) <= v_max \
            and abs(obs.x - aim) <= fs.lock_margin * res and abs(x_lock - aim) <= fs.lock_margin * res

    def _lock(self, t: float, angle: float) -> DesiredTilt:
        """Arrived: the brake locks the link in the target's count (the result's angle its centre)."""
        self._end_main(t, "crept" if self.creeps else "landed")
        self.encoder.final = angle + 0.5 * self.encoder.resolution
        self.course.flying = True
        self.stop(t, OutcomeCode.SUCCESSFUL, self._arrival_message("locked in the target's count"))
        return self._brake_to_rest(t, angle, self.velocity)

    def _brake_to_rest(self, t: float, angle: float, velocity: float) -> DesiredTilt:
        """After a lock on the fly (STOPPING): the tilt brakes what motion the observer still sees
        (none once the brake holds), then returns to 0; should the brake not engage, the link comes
        to rest instead of being thrown back by a braking tilt held over its stop."""
        s, fs, obs, ref = self.spec, self.settings, self.observer, self.tilt_ref
        if t > self.last:
            self.last, self.velocity = t, velocity
            self.samples += 1
            self._observe(t, angle, velocity)
            self._observe_state(t, angle + s.offset + 0.5 * self.encoder.resolution, *self._advance_reference(t))
        v, lim = obs.v, fs.bang_margin * s.tilt_limit
        target = 0.0
        # once /brakes/state confirms the lock, the brake holds: nothing is left to brake, and the
        # tilt returns at locked_return_rate from where it is and as fast as it moves (continuous:
        # a servo thrown a rate step overshoots 0), ending a fraction of a count from 0
        locked = self.locked_at is not None
        end = (LOCKED_END, 20.0 * LOCKED_END) if locked else (1e-6, 1e-5)
        if not locked and abs(v) > 0.2 * fs.lock_speed and t - self.ending.t < fs.brake_time \
                and not self._still(t, 2.0 * fs.settle_time):        # (held, the count stands still)
            target = self._braking_tilt(v, lim)
        elif abs(ref.angle) < end[0] and abs(ref.rate) < end[1]:
            self.course.flying = False      # tilt back at 0: the move ends (after lock_hold)
            self.ending.tilt = 0.0
            return self._stopping(t)
        return self._steer(target, rate=s.locked_return_rate if locked else fs.landing_rate)

    def _braking_tilt(self, v: float, lim: float) -> float:
        """The tilt that takes the observed rate ``v`` away ``brake_gain`` fast (at most ``lim``)."""
        s, obs = self.spec, self.observer
        x = self.settings.brake_gain * abs(v) / (obs.authority * s.A * max(abs(math.sin(obs.x)), 1e-3))
        return -math.copysign(1.0, v * math.sin(obs.x)) * math.asin(min(x, math.sin(lim)))

    def _arrival_message(self, how: str) -> str:
        s, final = self.spec, self.encoder.final
        return (f"{s.joint} {how} at {math.degrees(final):.3f} deg (estimated error "
                f"{math.degrees(final - s.target):+.3f} deg), {self.handover_reason}")

    def _arrive(self, t: float, how: str) -> DesiredTilt:
        self.stop(t, OutcomeCode.SUCCESSFUL, self._arrival_message(how))
        return self._stopping(t)

    def _end_main(self, t: float, why: str) -> None:
        self.handover_reason = why
        self.stage = "done"
        self.handed_over_at = t - self.t0

    def _settle(self, t: float) -> DesiredTilt:
        """Stopped: tilt to 0; at rest in the target's count the move arrives, elsewhere it creeps."""
        s, fs, res = self.spec, self.settings, self.encoder.resolution
        obs, co = self.observer, self.course
        off = self._aim() - obs.x                   # to the aim, law coordinate
        in_count = abs(s.target - self.estimate) <= 0.5 * res + 1e-12
        if co.direction * obs.v > fs.lock_speed:
            self.stage = "land"            # still moving on (the observer was behind): brake again
        elif co.direction * obs.v < -fs.lock_speed:
            if co.direction * off < -REVERSE_LANDING * res:
                # stopped well past the aim under a braking tilt, it falls back towards the aim:
                # land that motion there (the landing's rule, the other way)
                co.direction = -co.direction
                self.stage = "land"
                return self._steer(self.tilt_ref.angle)
            # falling back (stopped under a braking tilt): brake that motion, or a link with little
            # friction drifts away for seconds before it is still enough to creep
            return self._steer(self._braking_tilt(obs.v, fs.bang_margin * s.tilt_limit), rate=fs.landing_rate)
        elif abs(obs.v) <= fs.lock_speed and co.direction * off > 0 and not in_count \
                and self._period() <= fs.slow_period and abs(off) <= fs.creep_range * res \
                and self._still(t, EARLY_CREEP):
            self._begin_creep(t)      # short of the aim, at rest outside the count (EARLY_CREEP)
        elif self._still(t, fs.settle_time) and abs(obs.v) <= fs.lock_speed:
            if in_count:
                self._end_main(t, "crept" if self.creeps else "landed")
                self.encoder.final = self.estimate
                return self._arrive(t, "at rest")
            if abs(off) > fs.creep_range * res and self.restarts < 2:
                self.restarts += 1             # far off: a new bang-bang from here
                self._start(self.angle, again=True)
            else:
                self._begin_creep(t)
        return self._steer(0.0, rate=fs.landing_rate)

    def _begin_creep(self, t: float) -> None:
        co = self.course
        self.stage = "creep"
        co.creep_since, co.creep_dir, co.push = t, 0.0, 0.0
        self.creeps += 1

    def _creep(self, t: float, th: float, v: float, aim: float, dt: float) -> DesiredTilt:
        """Towards the aim at ``creep_speed``, slowing into it: feedback on the observer's speed,
        friction compensated, and a push that ramps up while the link sticks."""
        s, fs, co = self.spec, self.settings, self.course
        if t - co.creep_since > fs.creep_timeout:
            self._end_main(t, "creep too long")
            self.phase = MovePhase.APPROACH
            ap = self.approach
            ap.since = t
            ap.I, ap.inside = 0.0, False
            ap.window.clear()
            return self._finish(self._approach(t))
        D = aim - th
        dirn = math.copysign(1.0, D)
        if dirn != co.creep_dir:
            co.creep_dir, co.push = dirn, 0.0
        vt = dirn * v
        v_d = min(fs.creep_speed, math.sqrt(2.0 * fs.creep_decel * abs(D)))
        if self._still(t, self._precise.still_time) and vt < 0.5 * v_d:
            co.push += fs.creep_ramp * dt        # it sticks: more friction than thought
        g = self.observer.friction + co.push + fs.speed_gain * (v_d - vt)
        top = fs.creep_tilt * math.sin(fs.bang_margin * s.tilt_limit)
        x = max(-top, min(g / (self.observer.authority * s.A * max(abs(math.sin(th)), 1e-3)), top))
        return self._steer(dirn * math.copysign(1.0, math.sin(th)) * math.asin(x))
