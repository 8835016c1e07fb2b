"""The plant interface shared by the full (MuJoCo) and the reduced simulator.

A :class:`Plant` is the simulated arm together with the parts of the real machine that sit
between a controller and the links: the tilt drive (a servo with its own command watchdog),
the pneumatic brakes (with delays and a fail-safe watchdog) and the joint encoders (quantised
counts, a drive-style velocity estimate, optional noise).  The subclasses only integrate the
mechanics; everything about commands, timing, brakes and encoders lives here so that both
plants behave the same towards the ROS node that wraps them.

Timing
------
Time is discrete: ``t = k * dt`` with an integer step counter ``k``; there is no wall clock.
Every delay and timeout is converted to a whole number of steps with ``ceil(delay / dt)``
(``1e-9`` relative slack so that 0.05 s at 1 ms is 50 steps, not 51).  ``step(n)`` integrates
in segments between internal events (brake changes, watchdog timeouts, the end of a tilt
extrapolation); inside a segment nothing discrete changes, which keeps the inner loops lean.
Faults (:class:`Faults`) are sampled at the start of every ``step()`` call and at every event.

Tilt setpoints
--------------
``command_tilt(p, v, a)`` sets the desired tilt ``theta1d(t) = p + v tau + a tau^2 / 2``
(``tau`` = time since the command) with its derivatives as feed-forward, until the next
command, for at most ``h = servo.setpoint_horizon`` (capped at ``cmd_timeout``): the
controller sends a setpoint only when this extrapolation of the last one would miss it.
After ``h`` the drive holds the position reached, velocity and acceleration 0.  The reference is clamped to the tilt limits.
If no command arrives for ``desc.servo.cmd_timeout`` the drive plans a quintic from the
actual tilt and tilt rate to 0 (zero end velocity and acceleration), slow enough for half the
drive's speed limit and a 1 rad/s^2 acceleration (a few N m on the prototype, far below the
64 N m limit), and then holds 0 until a fresh command arrives.  The plant starts in that
state (no command yet): it holds 0, or returns to 0 if ``q0`` had a tilt.
On a constant reference the drive is in position once its error is under ``IN_POSITION``
(1e-5 rad, a 150th of a count) and its rate under ``IN_POSITION_RATE``: from then on it holds
the reference exactly, as a drive's position loop holds its count at standstill. Without it the
error would decay for seconds, so a move's start (the tilt left by the move before, gravity
on the released link) would depend on how long the arm stood between moves, which in
lock-step is the sequencer's wall time.

Azimuth
-------
``command_azimuth(p, v, a)`` streams the azimuth drive's setpoint (extrapolated for one command
period, the interval between the last two, then held; clamped to the azimuth's limits), or
``hold_azimuth()`` a setpoint "hold where you are" (a drive at rest does not move). The
drive follows it with the error dynamics of its own bandwidth, its speed limit and its
acceleration limit ``max_accel``, and stops dead at the limits. If no setpoint arrives for
``azimuth.cmd_timeout`` it stops as it would at a quick stop, decelerating at ``max_accel``
from the speed it has, and holds where it came to rest: turning back to a remembered angle
would move the arm inside the wing box with nobody commanding it. It starts in that state,
holding its initial angle. Gravity never acts about the vertical axis; how the turn couples to
the links is the subclass' (the reduced plant treats the azimuth as a servo state of its own).
Its encoder is quantised and differenced like the joints' (:meth:`Plant.measure_azimuth`).

Brakes
------
``True`` = engaged; :class:`~gravsnake_sim.brakes.BrakeBank` (module :mod:`gravsnake_sim.brakes`):
all start engaged, a change takes effect ``engage_delay`` / ``release_delay`` after its command,
no brake command for ``cmd_timeout`` commands every brake engaged, and a brake listed in
``Faults.brake_fails_release`` / ``brake_fails_engage`` does not make that transition (reported
by :meth:`Plant.diagnostics`).

Encoders
--------
Positions are ``floor(theta / res + noise) * res`` with ``res = desc.encoder.resolution``
(4000 counts/rev on the prototype, 0.09 deg) and ``noise`` Gaussian in counts
(``Faults.encoder_noise``, from a fixed table drawn from ``seed``, so the noise of sample k
does not depend on how the run was split into ``step`` calls; it repeats after 16384 steps).
Velocities are what a drive computes: counts differenced over a window ``W`` (default 20 ms)
and divided by ``W``, then a first-order low pass of time constant ``tau_v`` (default 20 ms;
implemented as its impulse response truncated at 6 tau_v and renormalised).  The estimate
lags the true velocity by about ``W/2 + tau_v`` (30 ms by default); its resolution before the
filter is ``res / W`` (0.08 rad/s by default).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from gravsnake_control.robot.description import RobotDescription
from gravsnake_control.errors import PlantInputError  # noqa: F401 - this module's errors
from gravsnake_control.units import DEG

from .brakes import BrakeBank

__all__ = ["Faults", "Plant", "PlantInputError", "azimuth_acceleration", "segment_point", "steps_for"]

_NOISE_TABLE = 1 << 14
_RAMP_ACCEL = 1.0  # rad/s^2, return-to-zero ramp
_NEVER = 1 << 62
IN_POSITION = 1e-5          # rad: the tilt drive at standstill holds its reference exactly within this
IN_POSITION_RATE = 3e-4     # rad/s: ... and under this rate (its bandwidth times IN_POSITION)


def fixed_reference(hold: bool, coef, held: float) -> float | None:
    """The tilt reference's value if it stays constant (the held position, or a setpoint with
    no rate or acceleration), else None: where the drive may be in position."""
    if hold:
        return held
    return None if any(coef[1:]) else coef[0]


@dataclass
class Faults:
    """Injected faults; all off by default.  Settable (and mutable) at any time.

    Attributes
    ----------
    brake_fails_release, brake_fails_engage : set of str
        Joints whose brake does not release / does not engage when commanded.
    holding_scale : dict of str to float
        Multiplies a brake's holding torque (below 1: the brake slips at a lower load).
    encoder_noise : float
        Standard deviation of the encoder noise, counts.
    friction_scale : float
        Multiplies every joint's Coulomb friction (released joints).
    """

    brake_fails_release: set[str] = field(default_factory=set)
    brake_fails_engage: set[str] = field(default_factory=set)
    holding_scale: dict[str, float] = field(default_factory=dict)
    encoder_noise: float = 0.0
    friction_scale: float = 1.0


def steps_for(duration: float, dt: float) -> int:
    """Whole number of steps of length ``dt`` covering ``duration`` (ceil, 1e-9 slack)."""
    if duration <= 0:
        return 0
    return int(math.ceil(duration / dt - 1e-9))


def _finite(value, what: str) -> float:
    if isinstance(value, bool):
        raise PlantInputError(f"{what}: {value!r} is not a number")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise PlantInputError(f"{what}: {value!r} is not a number") from None
    if not math.isfinite(v):
        raise PlantInputError(f"{what}: {v} is not finite")
    return v


def _setpoint(what: str, joint: str, lower: float, upper: float, position, velocity,
              acceleration) -> tuple[float, float, float]:
    """A drive's setpoint checked: finite, its position within ``[lower, upper]``."""
    p = _finite(position, f"{what} position")
    v = _finite(velocity, f"{what} velocity")
    a = _finite(acceleration, f"{what} acceleration")
    if not lower <= p <= upper:
        raise PlantInputError(
            f"{what} position {p / DEG:.4f} deg outside the limits of {joint} "
            f"[{lower / DEG:.4f}, {upper / DEG:.4f}] deg")
    return p, v, a


def quintic_to_rest(p0: float, v0: float, duration: float) -> list[float]:
    """Coefficients c0..c5 of the quintic from (p0, v0, acc 0) to (0, 0, 0) in ``duration``."""
    T = duration
    return [
        p0,
        v0,
        0.0,
        (-20.0 * p0 - 12.0 * v0 * T) / (2.0 * T**3),
        (30.0 * p0 + 16.0 * v0 * T) / (2.0 * T**4),
        (-12.0 * p0 - 6.0 * v0 * T) / (2.0 * T**5),
    ]


def segment_point(c, tau: float, lower: float, upper: float) -> tuple[float, float, float]:
    """The tilt drive's reference segment at ``tau``: position, rate and acceleration.

    The segment is ``p(tau) = c0 + c1 tau + ... + c5 tau^5`` (a command's quadratic or the
    return-to-zero quintic), clamped to the tilt limits with rate and acceleration 0 there.

    Parameters
    ----------
    c : sequence of 6 float
        Coefficients c0..c5.
    tau : float
        Time since the segment's start, s.
    lower, upper : float
        Tilt limits, rad.

    Returns
    -------
    p, v, a : float
        Desired tilt (rad), rate (rad/s) and acceleration (rad/s^2).
    """
    c0, c1, c2, c3, c4, c5 = c
    if c3 == 0.0 and c4 == 0.0 and c5 == 0.0:
        # a command's quadratic: the short form gives the same numbers with fewer operations
        p = c0 + tau * (c1 + tau * c2)
        v = c1 + 2.0 * c2 * tau
        a = 2.0 * c2
    else:
        p = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
        v = c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5)))
        a = 2 * c2 + tau * (6 * c3 + tau * (12 * c4 + tau * 20 * c5))
    if p > upper:
        return upper, 0.0, 0.0
    if p < lower:
        return lower, 0.0, 0.0
    return p, v, a


def azimuth_acceleration(phi: float, w: float, ref: tuple[float, float, float], az, dt: float) -> float:
    """The azimuth drive's acceleration command for one step of ``dt``.

    The loop ``a_ref - 2 lambda (w - v_ref) - lambda^2 (phi - p_ref)`` with its bandwidth, held
    within ``max_accel``; then the drive's own limits: never faster than ``max_speed``, and
    never faster towards a limit than it can brake from at ``max_accel`` (it stops at a limit,
    not in the stop). ``az`` is the description's :class:`~gravsnake_control.robot.description.Azimuth`.
    """
    p, v, a = ref
    lam, amax = az.bandwidth, az.max_accel
    acc = a - 2.0 * lam * (w - v) - lam * lam * (phi - p)
    acc = min(max(acc, -amax), amax)
    hi = min(az.max_speed, math.sqrt(2.0 * amax * max(az.upper - phi, 0.0)))
    lo = -min(az.max_speed, math.sqrt(2.0 * amax * max(phi - az.lower, 0.0)))
    wn = w + dt * acc
    if wn > hi:
        acc = max((hi - w) / dt, -amax) if w <= az.max_speed else (hi - w) / dt
    elif wn < lo:
        acc = min((lo - w) / dt, amax) if w >= -az.max_speed else (lo - w) / dt
    return acc


class Plant:
    """Base of the simulated plants: commands, brakes, watchdogs, encoders.

    Parameters
    ----------
    desc : RobotDescription
    dt : float
        Integration step, s.
    q0 : array_like, optional
        Initial angles: the n-1 passive angles (tilt 0) or all n joints (index 0 = tilt).
        Default all 0.  Initial velocities are 0.
    seed : int
        Seed of the encoder noise.
    faults : Faults, optional
    velocity_window, velocity_filter : float
        The encoder velocity estimator (see the module docstring), s.
    azimuth : float
        Initial azimuth, rad (within its limits; default 0, the base's orientation).
    """

    def __init__(
        self,
        desc: RobotDescription,
        dt: float = 1e-3,
        q0=None,
        seed: int = 0,
        faults: Faults | None = None,
        *,
        velocity_window: float = 0.02,
        velocity_filter: float = 0.02,
        azimuth: float = 0.0,
    ):
        dt = _finite(dt, "dt")
        if dt <= 0:
            raise PlantInputError(f"dt: {dt} must be > 0")
        self.desc = desc
        self.dt = dt
        n = desc.n
        self.n = n
        pos = np.zeros(n)
        if q0 is not None:
            try:
                q = np.asarray(q0, dtype=float).ravel()
            except (TypeError, ValueError):
                raise PlantInputError(f"q0: {q0!r} is not a list of numbers") from None
            if q.shape == (n - 1,):
                pos[1:] = q
            elif q.shape == (n,):
                pos[:] = q
            else:
                raise PlantInputError(f"q0: expected {n - 1} passive angles or {n} joint angles, got {q.size}")
            if not np.all(np.isfinite(pos)):
                raise PlantInputError(f"q0: {q.tolist()} is not finite")
            for link, qi in zip(desc.links, pos):
                if not link.lower <= qi <= link.upper:
                    raise PlantInputError(
                        f"q0: {link.joint} = {qi / DEG:.3f} deg outside its limits "
                        f"[{link.lower / DEG:.3f}, {link.upper / DEG:.3f}] deg"
                    )
        az = desc.azimuth
        az0 = _finite(azimuth, "azimuth")
        if not az.lower <= az0 <= az.upper:
            raise PlantInputError(f"azimuth {az0 / DEG:.3f} deg outside its limits "
                                  f"[{az.lower / DEG:.3f}, {az.upper / DEG:.3f}] deg")
        self.faults = faults if faults is not None else Faults()
        self._k = 0
        self._timeout_steps = max(1, steps_for(desc.servo.cmd_timeout, dt))
        self._horizon_steps = min(steps_for(desc.servo.setpoint_horizon, dt), self._timeout_steps)
        self._tilt_lower = desc.links[0].lower
        self._tilt_upper = desc.links[0].upper
        self._vmax = desc.servo.max_speed
        self._lam = desc.servo.bandwidth
        self._tau_max = desc.servo.max_torque

        braked = [link for link in desc.links if link.passive]
        self._brakes = BrakeBank(desc, {b.joint: steps_for(b.brake.engage_delay, dt) for b in braked},
                                 {b.joint: steps_for(b.brake.release_delay, dt) for b in braked},
                                 self._timeout_steps)

        # tilt drive: reference segment p(tau) = sum c_i tau^i from step _ref_k0 until _ref_kend
        self._tilt_last: int | None = None
        self._tilt_timed_out = True
        self._ref_k0 = 0
        self._ref_c = [0.0] * 6
        self._ref_kend: int | None = None
        self._ref_hold = 0.0
        # azimuth drive: reference c0 + c1 tau + c2 tau^2 from step _az_k0 until _az_kend, then
        # _az_hold; the plants' state _az, _az_v (the full plant keeps them in MuJoCo)
        self._az_lower, self._az_upper = az.lower, az.upper
        self._az_timeout_steps = max(1, steps_for(az.cmd_timeout, dt))
        self._az_last: int | None = None
        self._az_period = 0
        self._az_timed_out = True
        self._az_k0, self._az_kend = 0, 0
        self._az_c = (az0, 0.0, 0.0)
        self._az_hold = az0
        self._az_stopped = True        # holding where it stopped (not following setpoints)
        self._az, self._az_v = az0, 0.0
        self._brakes_dirty = True
        self._fault_sig = None
        self._stale = True
        self._next_event = _NEVER

        # encoders
        self._res = desc.encoder.resolution
        self._vw = max(1, int(round(velocity_window / dt)))
        tau_v = max(float(velocity_filter), 0.0)
        beta = dt / (tau_v + dt)
        nf = max(1, int(math.ceil(6.0 * tau_v / dt)) + 1) if tau_v > 0 else 1
        w = beta * (1.0 - beta) ** np.arange(nf)[::-1]  # oldest first
        w = w / w.sum()
        self._hlen = self._vw + nf
        # velocity = sum_j w_j (c[k-j] - c[k-j-N]) res / (N dt), as one weight per sample
        comb = np.zeros(self._hlen)
        comb[self._vw:] += w
        comb[: nf] -= w
        comb *= self._res / (self._vw * dt)
        self._vage = np.ascontiguousarray(comb[::-1])   # weights by age, newest first
        rng = np.random.default_rng(seed)
        self._noise = rng.standard_normal((_NOISE_TABLE, n))
        self._az_noise = rng.standard_normal(_NOISE_TABLE)

        self._init_state(pos)
        self._hist = np.empty((self._hlen, n))
        self._hist[:] = np.asarray(self._snapshot(), dtype=float)
        self._hflat = self._hist.reshape(-1)          # a view: scalar writes into the rows
        self._full_until = self._hlen + 1
        self._harange = np.arange(self._hlen)
        self._age_rows = [(r - self._harange) % self._hlen for r in range(self._hlen)]
        self._mbuf = np.empty((self._hlen, n))
        self._az_hist = np.full(self._hlen, az0)
        # step until which the rows of the azimuth's history may still differ (kept by _integrate)
        self._az_hist_until = 0
        if pos[0] != 0.0:
            self._start_return()
        self._refresh_events()

    # ---------------------------------------------------------------- subclass hooks
    def _init_state(self, pos: np.ndarray) -> None:
        raise NotImplementedError

    def _snapshot(self):
        """The current true positions (a fresh sequence) for the encoder history."""
        raise NotImplementedError

    def _tilt_state(self) -> tuple[float, float]:
        raise NotImplementedError

    def _on_discrete_change(self) -> None:
        """Brake states or faults may have changed: update the mechanics."""
        raise NotImplementedError

    def _integrate(self, m: int) -> None:
        """Advance ``m`` steps; update ``self._k``; after each step write the true positions
        to ``self._hist[k % self._hlen]`` (the encoder history, an (hlen, n) array) and the
        azimuth to ``self._az_hist``, keeping ``self._az_hist_until`` (the step from which all
        its rows are alike)."""
        raise NotImplementedError

    def _extra_diagnostics(self) -> list[str]:
        return []

    # ---------------------------------------------------------------- interface
    @property
    def t(self) -> float:
        """Simulated time, s."""
        return self._k * self.dt

    @property
    def positions(self) -> np.ndarray:
        raise NotImplementedError

    @property
    def velocities(self) -> np.ndarray:
        raise NotImplementedError

    def command_tilt(self, position, velocity=0.0, acceleration=0.0, horizon: float | None = None) -> None:
        """Set the desired tilt (rad) with its rate and acceleration as feed-forward, followed for
        ``horizon`` s (default ``servo.setpoint_horizon``; a CSP drive's is its interpolation period)."""
        p, v, a = _setpoint("tilt", self.desc.tilt_joint, self._tilt_lower, self._tilt_upper,
                            position, velocity, acceleration)
        k = self._k
        self._tilt_last = k
        self._tilt_timed_out = False
        h = self._horizon_steps if horizon is None else min(steps_for(horizon, self.dt), self._timeout_steps)
        ht = h * self.dt
        self._ref_k0 = k
        self._ref_c = [p, v, 0.5 * a, 0.0, 0.0, 0.0]
        self._ref_kend = k + h
        self._ref_hold = min(max(p + v * ht + 0.5 * a * ht * ht, self._tilt_lower), self._tilt_upper)
        # the next event can only come earlier (an early refresh is harmless)
        nxt = k + self._timeout_steps
        if h > 0 and k + h < nxt:
            nxt = k + h
        if nxt < self._next_event:
            self._next_event = nxt

    def command_azimuth(self, position, velocity=0.0, acceleration=0.0) -> None:
        """Set the azimuth drive's setpoint (rad) with its rate and acceleration as feed-forward."""
        p, v, a = _setpoint("azimuth", self.desc.azimuth.joint, self._az_lower, self._az_upper,
                            position, velocity, acceleration)
        k = self._k
        self._az_stopped = False
        fresh = self._az_last is None or self._az_timed_out
        self._az_period = 0 if fresh else k - self._az_last
        self._az_last = k
        self._az_timed_out = False
        h = min(self._az_period, self._az_timeout_steps)
        ht = h * self.dt
        self._az_k0, self._az_kend = k, k + h
        self._az_c = (p, v, 0.5 * a)
        self._az_hold = min(max(p + v * ht + 0.5 * a * ht * ht, self._az_lower), self._az_upper)
        if k + self._az_timeout_steps < self._next_event:
            self._next_event = k + self._az_timeout_steps

    def hold_azimuth(self) -> None:
        """A setpoint that says "hold where you are": a drive already holding (or stopping)
        keeps at it, and one that followed setpoints stops at ``max_accel`` and holds."""
        k = self._k
        if not self._az_stopped:
            self._az_stop()
        self._az_last, self._az_timed_out = k, False
        if k + self._az_timeout_steps < self._next_event:
            self._next_event = k + self._az_timeout_steps

    def stop_azimuth(self) -> None:
        """Stop the azimuth drive as at a loss of setpoints (decelerate at ``max_accel``, hold),
        now; the next setpoint starts a new stream."""
        self._az_last = None
        self._az_timed_out = True
        self._az_stop()

    def command_brakes(self, engaged: Mapping[str, bool], keepalive: bool = True) -> None:
        """Command brakes (True = engaged) of the named passive joints; others keep their command.
        ``keepalive=False`` (a stale command's engagements) leaves the command timeout running."""
        nxt = self._brakes.command(self._k, engaged, keepalive)
        if nxt < self._next_event:
            self._next_event = nxt

    def step(self, n: int = 1) -> None:
        """Advance ``n`` steps of ``dt``."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise PlantInputError(f"step: n = {n!r} must be a non-negative integer")
        n = int(n)
        sig = (tuple(sorted(self.faults.holding_scale.items())), self.faults.friction_scale)
        if sig != self._fault_sig:  # re-sample the faults that change the mechanics
            self._fault_sig = sig
            self._brakes_dirty = True
            self._stale = True
        remaining = n
        while remaining > 0:
            if self._stale or self._k >= self._next_event:
                self._refresh_events()
            m = min(remaining, self._next_event - self._k)
            self._integrate(m)
            remaining -= m
        if self._k >= self._next_event:
            self._refresh_events()

    def _refresh_events(self) -> None:
        nxt = self._process_events()
        self._next_event = nxt if nxt is not None else _NEVER
        self._stale = False

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        """Encoder positions (quantised) and the drive's velocity estimates, length n.

        The history is read in age order (newest first), not in ring-buffer slot order, so the
        velocity's weighted sum adds the same products in the same order whatever ``k mod hlen``
        is: the estimate is bit-identical under a shift of the start time (a move started a few
        steps later measures exactly the same), which the sim node's lock-step mode relies on.
        """
        hl, k = self._hlen, self._k
        # rows of the history by age (0 = the newest sample), gathered into a reused buffer;
        # the index arrays depend only on k mod hl, so they are made once
        x = self._mbuf
        np.take(self._hist, self._age_rows[k % hl], axis=0, out=x)
        x *= 1.0 / self._res
        std = float(self.faults.encoder_noise)
        if std > 0:
            x += std * self._noise[(k - self._harange) % _NOISE_TABLE]   # sample k - age
        np.floor(x, out=x)
        newest = x[0].copy()
        x -= newest
        return newest * self._res, self._vage @ x

    def measure_azimuth(self) -> tuple[float, float]:
        """The azimuth encoder's position and velocity estimate, as :meth:`measure` does the joints'."""
        hl, k = self._hlen, self._k
        std = float(self.faults.encoder_noise)
        if std == 0.0 and k >= self._az_hist_until:     # a history all alike: at rest
            return math.floor(self._az_hist[0] * (1.0 / self._res)) * self._res, 0.0
        x = self._az_hist[self._age_rows[k % hl]] * (1.0 / self._res)
        if std > 0:
            x += std * self._az_noise[(k - self._harange) % _NOISE_TABLE]
        np.floor(x, out=x)
        newest = float(x[0])
        x -= newest
        return newest * self._res, float(self._vage @ x)

    @property
    def azimuth(self) -> float:
        """The true azimuth, rad."""
        return self._az_state()[0]

    @property
    def azimuth_velocity(self) -> float:
        return self._az_state()[1]

    @property
    def azimuth_timed_out(self) -> bool:
        """The azimuth drive has had no setpoint for its cmd_timeout: it stops and holds."""
        return self._az_timed_out

    def brake_state(self) -> dict[str, bool]:
        """Actual brake states after delays and faults, True = engaged."""
        return dict(self._brakes.actual)

    def brake_commanded(self) -> dict[str, bool]:
        """What the brakes are currently commanded to (after the fail-safe)."""
        return dict(self._brakes.commanded)

    @property
    def tilt_timed_out(self) -> bool:
        """The drive has had no setpoint for cmd_timeout and returns to / holds 0."""
        return self._tilt_timed_out

    @property
    def brakes_timed_out(self) -> bool:
        return self._brakes.timed_out

    def tilt_reference(self) -> tuple[float, float, float]:
        """The drive's current desired tilt, rate, acceleration."""
        return self._reference(self._k)

    def diagnostics(self) -> list[str]:
        """Current problems, one sentence each (empty when all is well)."""
        out = []
        if self._tilt_timed_out and self._tilt_last is not None:
            out.append(f"tilt drive: no setpoint for {self.desc.servo.cmd_timeout:g} s, returning to / holding 0")
        if self._az_timed_out and self._az_last is not None:
            out.append(f"azimuth drive: no setpoint for {self.desc.azimuth.cmd_timeout:g} s, stopped, "
                       f"holding {self._az_hold / DEG:.3f} deg")
        out.extend(self._brakes.diagnostics(self.desc.servo.cmd_timeout))
        out.extend(self._extra_diagnostics())
        return out

    # ---------------------------------------------------------------- internals
    def _reference(self, k: int) -> tuple[float, float, float]:
        if self._ref_kend is not None and k >= self._ref_kend:
            return self._ref_hold, 0.0, 0.0
        return segment_point(self._ref_c, (k - self._ref_k0) * self.dt, self._tilt_lower, self._tilt_upper)

    def _az_state(self) -> tuple[float, float]:
        return self._az, self._az_v

    def _az_reference(self, k: int) -> tuple[float, float, float]:
        if k >= self._az_kend:
            return self._az_hold, 0.0, 0.0
        c0, c1, c2 = self._az_c
        tau = (k - self._az_k0) * self.dt
        p = c0 + tau * (c1 + tau * c2)
        if p > self._az_upper:
            return self._az_upper, 0.0, 0.0
        if p < self._az_lower:
            return self._az_lower, 0.0, 0.0
        return p, c1 + 2.0 * c2 * tau, 2.0 * c2

    def _az_idle(self) -> bool:
        """At rest on a constant reference equal to its angle: nothing to integrate."""
        phi, w = self._az_state()
        if w != 0.0 or phi != self._az_hold:
            return False
        c0, c1, c2 = self._az_c
        return self._k >= self._az_kend or (c1 == 0.0 and c2 == 0.0 and c0 == phi)

    def _az_stop(self) -> None:
        """The quick stop of a drive that lost its setpoints: decelerate at max_accel, hold."""
        phi, w = self._az_state()
        amax = self.desc.azimuth.max_accel
        nT = int(abs(w) / amax / self.dt)
        self._az_k0, self._az_kend = self._k, self._k + nT
        self._az_c = (phi, w, -0.5 * math.copysign(amax, w))
        self._az_hold = min(max(phi + w * abs(w) / (2.0 * amax), self._az_lower), self._az_upper)
        self._az_stopped = True

    def _integrate_azimuth(self, k: int, m: int) -> None:
        """Steps k+1 .. k+m of the ideal azimuth drive, a servo state of its own (the reduced
        plant): :func:`azimuth_acceleration`, semi-implicit Euler, dead stops at the limits; its
        encoder history."""
        hist, hl = self._az_hist, self._hlen
        if self._az_idle():
            if k < self._az_hist_until:
                for kk in range(k + 1, k + m + 1):
                    hist[kk % hl] = self._az
            return
        az = self.desc.azimuth
        dt = self.dt
        lo, hi = self._az_lower, self._az_upper
        phi, w = self._az, self._az_v
        ref = self._az_reference
        for kk in range(k, k + m):
            p, v, a = r = ref(kk)
            w += dt * azimuth_acceleration(phi, w, r, az, dt)
            phi += dt * w
            if phi > hi:
                phi, w = hi, 0.0
            elif phi < lo:
                phi, w = lo, 0.0
            hist[(kk + 1) % hl] = phi
        if abs(phi - p) < 1e-12 and abs(w) < 1e-12 and v == 0.0 and a == 0.0:
            phi, w = p, 0.0          # arrived: exactly at rest (the idle test above holds)
        self._az, self._az_v = phi, w
        self._az_hist_until = k + m + hl + 1

    def _start_return(self) -> None:
        p0, v0 = self._tilt_state()
        ap = abs(p0)
        T = max(0.2, 1.875 * ap / (0.5 * self._vmax), math.sqrt(5.7735 * ap / _RAMP_ACCEL), 3.0 * abs(v0) / _RAMP_ACCEL)
        nT = steps_for(T, self.dt)
        T = nT * self.dt
        self._ref_k0 = self._k
        self._ref_c = quintic_to_rest(p0, v0, T)
        self._ref_kend = self._k + nT
        self._ref_hold = 0.0

    def _process_events(self) -> int | None:
        """Apply everything due at the current step; return the step of the next event."""
        k = self._k
        changed = self._brakes_dirty
        self._brakes_dirty = False
        if self._brakes.due(k, self.faults):      # the brakes' watchdog and transitions
            changed = True
        # azimuth watchdog
        if not self._az_timed_out and self._az_last is not None and k >= self._az_last + self._az_timeout_steps:
            self._az_timed_out = True
            self._az_stop()
        # tilt watchdog
        if not self._tilt_timed_out and self._tilt_last is not None and k >= self._tilt_last + self._timeout_steps:
            self._tilt_timed_out = True
            self._start_return()
        if changed:
            self._on_discrete_change()
        # next event
        nxt = self._brakes.events()
        if not self._tilt_timed_out and self._tilt_last is not None:
            nxt.append(self._tilt_last + self._timeout_steps)
        if self._ref_kend is not None and self._ref_kend > k:
            nxt.append(self._ref_kend)
        if not self._az_timed_out and self._az_last is not None:
            nxt.append(self._az_last + self._az_timeout_steps)
        return min(nxt) if nxt else None

    # helpers for the subclasses
    def _holding(self, j: str) -> float:
        link = self.desc.links[self._brakes.index[j]]
        return link.brake.holding_torque * float(self.faults.holding_scale.get(j, 1.0))

    def _coulomb(self, i: int) -> float:
        return self.desc.links[i].coulomb * float(self.faults.friction_scale)

    def _friction_level(self, i: int) -> float:
        """Static/kinetic friction torque of joint i now: holding torque if braked, else Coulomb."""
        j = self.desc.links[i].joint
        if self._brakes.actual.get(j, False):
            return self._holding(j)
        return self._coulomb(i)

