"""Identification of the reduced model (10) plus friction from encoder data (no rclpy).

The excitation is a walk of ordinary moves: one passive joint released at a time (the others
braked), stepped across a window about its start (default +-20 deg in 5 deg steps, out and
back both ways) by MoveLink goals of the paper's law (11), each with the k that puts its initial
tilt (20) at 0.8 of the tilt limit. Every move is admitted and run by the controller with all its
interlocks; between two moves the link is locked and the tilt is 0. The sequencer only records
joint_states and the tilt setpoints (:class:`Recorder`) and asks for the next move
(:func:`identify_joint`, a coroutine on the sequencer's
:class:`~gravsnake_control.core.sequencer.RobotPort`).

Each move accelerates the link, decelerates it, overshoots and settles: gravity
``A sin(angle + offset) sin(theta1)`` changes sign with the tilt while friction ``-c sign(v)``
keeps the sign of the motion, so within a move the two separate; the moves at different angles
of the window give the shape of ``sin(angle + offset)``, hence A and the offset.

The fit (:func:`fit_experiment`) is linear least squares on the angle. From the start of each
monotonic stretch of motion (:func:`motion_segments`), (3) with Coulomb and viscous friction
integrates twice to::

    angle(t) = a_j + v_j tau + Ac S(t) + As C(t) - c d_j tau^2 / 2 - b P(t) - couplings(t)

with ``tau`` the time in the stretch, ``d_j`` its direction, ``S, C`` the double integrals of
``sin(angle) sin(theta1)`` and ``cos(angle) sin(theta1)``, ``P`` that of the angle travelled, and
the couplings of (3) to the tilt (``Hi1/Hii theta1''`` and ``fi/Hii theta1'^2``, their
coefficients fitted as the sums of harmonics of the angle that (5) and (7) are). Then ``A =
hypot(Ac, As)``, ``offset = atan2(As, Ac)``. What makes it accurate:

* the angle enters only where the encoder count changes: there the true angle *is* the count's
  edge, within the motion of half a sample (a few thousandths of a degree), where a reading
  elsewhere is only known to a count (0.09 deg);
* the tilt is the drive's model (24) run on the setpoints the controller sent (:func:`servo_tilt`),
  checked against the tilt encoder's count edges (and delayed if they say so): no quantised tilt
  (a count is 7 % of a 1.2 deg tilt) and no differentiated signal;
* each stretch ends before the link stops (its speed, zero-phase smoothed, under 1 deg/s), so the
  friction's sign is known throughout.

Friction comes out as accelerations (``c = coulomb / Hii``, ``b = viscous / Hii``); the torques
use the description's ``Hii`` (which the motion cannot tell: only accelerations are observable).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Callable, Sequence

import numpy as np

from gravsnake_control.core import sequencer as sq
from gravsnake_control.robot.calibration import CalibrationEntry, CalibrationError, write_calibration
from gravsnake_control.robot.description import RobotDescription, Servo
from gravsnake_control.errors import GoalRejected, OutcomeCode
from gravsnake_control.laws.law import DEFAULT_GAINS, Gains
from gravsnake_control.robot.model import mass_matrix, reduced_parameters
from gravsnake_control.units import DEG, wrap

__all__ = ["Experiment", "Fit", "IdentifyOutcome", "IdentifyPhase", "IdentifyPlan", "Recorder",
           "check_request", "entry_of", "fit_experiment", "identify_joint", "motion_segments", "servo_tilt"]

DELAY_RESOLVED = 2e-3   # s: a tilt delay the encoder's edges tell from none
ENDED = (OutcomeCode.SUCCESSFUL, OutcomeCode.GOAL_TOLERANCE_VIOLATED, OutcomeCode.TIMEOUT)   # moves that count


class IdentifyPhase(str, Enum):
    """The phase of an identification (the Identify action's feedback)."""

    CHECK = "CHECK"          # joint_states fresh, tilt 0, every brake engaged
    POSITION = "POSITION"    # deploying the arm to the next configuration
    EXCITE = "EXCITE"        # the moves across the window
    FIT = "FIT"
    DONE = "DONE"
    SAFE = "SAFE"

    def __str__(self) -> str:
        return self.value


# --------------------------------------------------------------------------- the excitation
@dataclass(frozen=True)
class IdentifyPlan:
    """The excitation of one joint at one configuration.

    Attributes
    ----------
    window : float
        Half-width of the window about the joint's start that the targets span, rad. The offset
        comes from the shape of ``sin(angle + offset)`` over it: +-20 deg gives about 0.03 deg
        (1 sd) on the prototype, +-10 deg 0.1 deg.
    step : float
        Distance of one move, rad.
    sweeps : int
        Repetitions of the walk start -> +window -> -window -> start.
    k1, k2 : float
        Gains of the moves (law (11)); each move's k puts its initial tilt (20) at
        ``tilt_fraction`` of the tilt limit (at least 1).
    tilt_fraction : float
        In (0, 1].
    position_tolerance, velocity_tolerance : float
        Of the moves (rad, rad/s): where they end matters little, only that they end.
    move_timeout : float
        Longest move, s.
    clearance : float
        The window keeps ``|sin(angle + offset)| >= sin(clearance)`` (gravity's authority) and
        its :meth:`reach` stays this far inside the joint's limits, rad.
    """

    window: float = 20.0 * DEG
    step: float = 5.0 * DEG
    sweeps: int = 1
    k1: float = DEFAULT_GAINS.k1
    k2: float = DEFAULT_GAINS.k2
    tilt_fraction: float = 0.8
    position_tolerance: float = 1.0 * DEG
    velocity_tolerance: float = 2.0 * DEG
    move_timeout: float = 20.0
    clearance: float = 10.0 * DEG

    def validate(self) -> None:
        """Raise GoalRejected (INVALID_GOAL) naming the setting that is wrong."""
        checks = (("window", self.window, 0 < self.window <= 90 * DEG, "in (0, 90] deg"),
                  ("step", self.step, 0 < self.step <= self.window, "in (0, window]"),
                  ("tilt_fraction", self.tilt_fraction, 0 < self.tilt_fraction <= 1, "in (0, 1]"),
                  ("k1", self.k1, self.k1 > 0, "> 0"), ("k2", self.k2, self.k2 > 0, "> 0"))
        for name, v, ok, rule in checks:
            if not (math.isfinite(v) and ok):
                shown = f"{v / DEG:g} deg" if name in ("window", "step") else f"{v:g}"
                raise GoalRejected(OutcomeCode.INVALID_GOAL, f"{name} {shown} must be {rule}")
        if not (isinstance(self.sweeps, int) and 1 <= self.sweeps <= 10):
            raise GoalRejected(OutcomeCode.INVALID_GOAL, f"sweeps {self.sweeps} must be 1 to 10")

    def reach(self) -> float:
        """How far from its start the link may get, rad: the window and an overshoot of 1.5 steps
        (law (11) overshoots a step from rest by up to 1.25 of it on the prototype)."""
        return self.window + 1.5 * self.step

    def targets(self, start: float) -> list[float]:
        """The moves' targets: start -> start + window -> start - window -> start, ``sweeps`` times."""
        n = max(1, int(round(self.window / self.step)))
        h = self.window / n
        walk = [start + h * k for k in range(1, n + 1)] + [start + h * k for k in range(n - 1, -n - 1, -1)] \
            + [start + h * k for k in range(-n + 1, 1)]
        return walk * self.sweeps


def check_request(desc: RobotDescription, joint: str, configurations, plan: IdentifyPlan,
                  q_now: Sequence[float], model: Callable = reduced_parameters) -> list[np.ndarray]:
    """Validate an identification request before anything moves; the configurations to visit.

    Parameters
    ----------
    configurations : sequence of array_like, or None
        Passive configurations (rad, n-1 angles each); None or empty: ``q_now``.

    Raises
    ------
    GoalRejected
        Unknown joint (INVALID_JOINTS); a configuration of the wrong size, not finite, outside
        the joint limits, or whose window leaves the workspace (the joint's limits less
        ``clearance``) or comes within ``clearance`` of a gravity-free direction (INVALID_GOAL).
    """
    if joint not in desc.passive_joint_names:
        raise GoalRejected(OutcomeCode.INVALID_JOINTS, f"unknown joint '{joint}'; the passive joints are "
                           f"{', '.join(desc.passive_joint_names)}")
    plan.validate()
    configs = [np.asarray(q_now, float)] if configurations is None or len(configurations) == 0 else \
        [np.asarray(q, float) for q in configurations]
    i = desc.joint_index(joint)
    link = desc.links[i]
    for c, q in enumerate(configs):
        where = f"configuration {c + 1} of {len(configs)}"
        if q.shape != (desc.n - 1,) or not np.all(np.isfinite(q)):
            raise GoalRejected(OutcomeCode.INVALID_GOAL, f"{where}: {q.tolist()} must be {desc.n - 1} finite "
                               f"angles ({', '.join(desc.passive_joint_names)}), rad")
        for name, x, lk in zip(desc.passive_joint_names, q, desc.links[1:]):
            if not lk.lower <= x <= lk.upper:
                raise GoalRejected(OutcomeCode.INVALID_GOAL, (
                    f"{where}: {name} = {x / DEG:.2f} deg is outside the workspace (its limits "
                    f"[{lk.lower / DEG:.2f}, {lk.upper / DEG:.2f}] deg)"))
        start = float(q[i - 1])
        lo, hi = start - plan.window, start + plan.window
        reach = plan.reach()
        if start - reach < link.lower + plan.clearance or start + reach > link.upper - plan.clearance:
            raise GoalRejected(OutcomeCode.INVALID_GOAL, (
                f"{where}: {joint} may reach {(start - reach) / DEG:.1f} .. {(start + reach) / DEG:.1f} deg "
                f"(the window and an overshoot), outside the workspace "
                f"{(link.lower + plan.clearance) / DEG:.1f} .. {(link.upper - plan.clearance) / DEG:.1f} deg "
                "(its limits less the clearance); choose another start or a smaller window"))
        offset = model(desc, q, joint).offset
        angles = np.linspace(lo, hi, 181)
        worst = float(np.min(np.abs(np.sin(angles + offset))))
        if worst < math.sin(plan.clearance):
            at = float(angles[np.argmin(np.abs(np.sin(angles + offset)))])
            raise GoalRejected(OutcomeCode.INVALID_GOAL, (
                f"{where}: the window {lo / DEG:.1f} .. {hi / DEG:.1f} deg of {joint} comes within "
                f"{plan.clearance / DEG:g} deg of a gravity-free direction (at {at / DEG:.1f} deg, th = "
                f"{(at + offset) / DEG:.1f} deg), where gravity cannot move the link; choose another "
                "start or a smaller window"))
    return configs


# --------------------------------------------------------------------------- the recording
@dataclass
class Experiment:
    """What the excitation of one joint at one configuration recorded (joint_states rate).

    Attributes
    ----------
    joint : str
        The released joint; ``index`` its index in the joint vector.
    q : ndarray
        The passive configuration at the start, rad.
    t, angle, velocity, tilt : ndarray
        Time (s), the joint's encoder angle (rad), its drive velocity estimate (rad/s), the
        tilt encoder (joint_1, rad). The time is the experiment's own (:class:`Recorder`): each
        move's counted from its first sample kept, the moves ``Recorder.GAP`` apart.
    setpoint : ndarray, (N, 3)
        The tilt setpoint answering each sample (position, rate, acceleration), as the drive got it.
    move : ndarray of int
        The move each sample belongs to.
    resolution : float
        The encoders' count, rad.
    dropped : int
        Moves left out because setpoints were missing.
    """

    joint: str
    index: int
    q: np.ndarray
    t: np.ndarray
    angle: np.ndarray
    velocity: np.ndarray
    tilt: np.ndarray
    setpoint: np.ndarray
    move: np.ndarray
    resolution: float
    description: str = ""
    dropped: int = 0          # moves left out: setpoints missing (:meth:`Recorder.experiment`)


def _ns(t: int | float) -> int:
    """A stamp as whole nanoseconds: an int is one already (a message's stamp: exact), a float is
    seconds (a simulated plant's clock from 0, exact to the nanosecond for 104 days)."""
    return int(t) if isinstance(t, (int, np.integer)) else int(round(float(t) * 1e9))


class Recorder:
    """Collects joint_states samples and tilt setpoints while ``move >= 0`` (the port calls it).

    The experiment is a function of the samples and their stamps alone, not of when the
    sequencer heard them or when the moves ran: each move is cut from ``PRE`` samples before
    its first non-zero setpoint to ``POST`` samples after its last (the sequencer waits for
    those, :meth:`complete`), and its times are counted in whole nanoseconds from its first sample
    kept, the moves ``GAP`` apart. So a move that runs later (the sequencer and the controller's
    admission take wall time while a lock-stepped simulator runs on) or is heard later records
    the same experiment to the last digit.
    """

    PRE = 2                 # samples kept before a move's first non-zero setpoint (at rest, tilt 0)
    POST = 2                # samples kept after its last (the move's end: its tilt 0)
    GAP = 1_000_000_000     # ns between two moves on the experiment's clock

    def __init__(self, desc: RobotDescription, joint: str):
        self.desc, self.joint, self.index = desc, joint, desc.joint_index(joint)
        self.move = -1
        self._s: list[tuple] = []                # (stamp ns, angle, velocity, tilt, move)
        self._sp: dict[int, tuple] = {}          # stamp ns -> (p, v, a), the last one received
        self._sp_ns: list[int] = []              # its stamps, in order
        self._lost_ns = int(desc.servo.cmd_timeout * 1e9)

    def sample(self, t: int | float, positions: Sequence[float], velocities: Sequence[float]) -> None:
        """A joint_states sample at stamp ``t`` (int ns, or float s: :func:`_ns`)."""
        if self.move >= 0:
            self._s.append((_ns(t), float(positions[self.index]), float(velocities[self.index]),
                            float(positions[0]), self.move))

    def setpoint(self, t: int | float, p: float, v: float, a: float) -> None:
        """A tilt setpoint (rad, rad/s, rad/s^2) at stamp ``t`` (int ns, or float s)."""
        if self.move >= 0:
            ns = _ns(t)
            if ns not in self._sp:
                bisect.insort(self._sp_ns, ns)
            self._sp[ns] = (float(p), float(v), float(a))

    def __len__(self) -> int:
        return len(self._s)

    def complete(self) -> bool:
        """Does the recording of the move running hold ``POST`` samples past its last non-zero
        setpoint? Only what both topics have delivered counts (the samples up to the newest
        setpoint's stamp); False while the move has no non-zero setpoint yet."""
        m, upto, after = self.move, (self._sp_ns[-1] if self._sp_ns else -1), 0
        for ns, *_, move in reversed(self._s):
            if move != m:
                break
            if ns <= upto:
                j = bisect.bisect_right(self._sp_ns, ns) - 1
                if j >= 0 and any(self.desc.servo.follow(self._sp[self._sp_ns[j]], (ns - self._sp_ns[j]) * 1e-9)):
                    return after >= self.POST
                after += 1
        return False

    def experiment(self, q: Sequence[float]) -> Experiment:
        """The moves so far, each cut from ``PRE`` samples before its first non-zero setpoint to
        ``POST`` samples after its last, each sample with the setpoint that answers it: the one stamped
        with its time, else the newest earlier one as the drive follows it (the controller
        sends only what that extrapolation misses). A move without a non-zero setpoint
        (refused, skipped) carries nothing and is left out; so is one with a sample whose
        setpoint is older than ``servo.cmd_timeout`` (lost on the way to this recorder: the
        drive would have taken its silence for a loss of command), since what the drive did
        then is unknown (``dropped`` counts those)."""
        rows = sorted(self._s, key=lambda r: r[0])
        ns = np.array([r[0] for r in rows], dtype=np.int64)
        s = np.array([r[1:4] for r in rows], float).reshape(-1, 3)
        move = np.array([r[4] for r in rows], dtype=int)
        setpoint = np.zeros((len(ns), 3))
        age = np.full(len(ns), np.iinfo(np.int64).max)
        if self._sp:
            sp_ns = np.array(self._sp_ns, dtype=np.int64)
            j = np.searchsorted(sp_ns, ns, side="right") - 1
            ok = j >= 0
            age[ok] = ns[ok] - sp_ns[j[ok]]
            if ok.any():
                follow = self.desc.servo.follow
                setpoint[ok] = [follow(self._sp[k], d * 1e-9) for k, d in zip(sp_ns[j[ok]].tolist(), age[ok].tolist())]
        tilted = np.any(setpoint != 0.0, axis=1)
        keep, t_ns, base, dropped = [], [], 0, 0
        for m in np.unique(move):
            idx = np.nonzero(move == m)[0]
            nz = np.nonzero(tilted[idx])[0]
            if len(nz) == 0:             # no tilt heard: its setpoints lost, or it never tilted
                dropped += int(np.any(age[idx] > self._lost_ns))
                continue
            sel = idx[max(nz[0] - self.PRE, 0): nz[-1] + self.POST + 1]
            if np.any(age[sel] > self._lost_ns):
                dropped += 1
                continue
            keep.append(sel)
            t_ns.append(base + (ns[sel] - ns[sel[0]]))
            base += int(ns[sel[-1]] - ns[sel[0]]) + self.GAP
        sel = np.concatenate(keep) if keep else np.zeros(0, dtype=int)
        t = np.concatenate(t_ns).astype(float) * 1e-9 if keep else np.zeros(0)
        return Experiment(self.joint, self.index, np.asarray(q, float).copy(), t, s[sel, 0], s[sel, 1],
                          s[sel, 2], setpoint[sel], move[sel], self.desc.encoder.resolution, self.desc.name,
                          dropped=dropped)


# --------------------------------------------------------------------------- the tilt
def servo_tilt(t: np.ndarray, setpoint: np.ndarray, move: np.ndarray, servo: Servo,
               substeps: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tilt the drive's law (24) makes of the setpoints: tilt, rate and acceleration.

    ``theta1'' = a - 2 lambda (theta1' - v) - lambda^2 (theta1 - p)`` (``lambda`` the servo's
    bandwidth, the rate within its speed limit), each setpoint's quadratic followed until the next
    sample (at least ``substeps`` steps, none over 0.5 ms); every move starts at rest at tilt 0
    (its link was locked with the tilt at 0).
    """
    lam, vmax = servo.bandwidth, servo.max_speed
    lam2 = lam * lam
    n = len(t)
    th, w, acc = np.zeros(n), np.zeros(n), np.zeros(n)
    x = xd = 0.0
    p_, v_, a_ = setpoint[:, 0].tolist(), setpoint[:, 1].tolist(), setpoint[:, 2].tolist()
    tl, ml = t.tolist(), move.tolist()
    for k in range(n):
        if k == 0 or ml[k] != ml[k - 1]:
            x = xd = 0.0
        p, v, a = p_[k], v_[k], a_[k]
        th[k], w[k] = x, xd
        acc[k] = a - 2 * lam * (xd - v) - lam2 * (x - p)
        if k + 1 < n and ml[k + 1] == ml[k]:
            m = max(substeps, math.ceil((tl[k + 1] - tl[k]) / 5e-4))
            h = (tl[k + 1] - tl[k]) / m
            for j in range(m):
                tau = j * h
                ac = a - 2 * lam * (xd - v - a * tau) - lam2 * (x - p - (v + 0.5 * a * tau) * tau)
                xd = min(max(xd + ac * h, -vmax), vmax)
                x += xd * h
    return th, w, acc


def _edges(t: np.ndarray, x: np.ndarray, res: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where a floored encoder's count changes: sample index k, the edge crossed (rad) and the
    time, half-way between samples k-1 and k."""
    c = np.floor(x / res + 0.5).astype(np.int64)
    k = np.nonzero(np.diff(c) != 0)[0] + 1
    return k, np.maximum(c[k], c[k - 1]) * res, 0.5 * (t[k] + t[k - 1])


def _tilt_delay(exp: Experiment, model: np.ndarray, rate: np.ndarray,
                lag: float | None = None) -> tuple[float, float]:
    """The delay of the measured tilt behind the model (s, least squares on the tilt encoder's
    count edges, where the model moves; or ``lag``) and the edges' rms distance from the delayed
    model (rad)."""
    k, edge, tc = _edges(exp.t, exp.tilt, exp.resolution)
    if len(k) == 0:
        return lag or 0.0, 0.0
    m, r = np.interp(tc, exp.t, model), np.interp(tc, exp.t, rate)
    use = np.abs(r) > 0.01
    if lag is None:
        lag = float(-np.sum((edge - m)[use] * r[use]) / np.sum(r[use] ** 2)) if np.any(use) else 0.0
    return lag, float(np.sqrt(np.mean((edge - np.interp(tc - lag, exp.t, model)) ** 2)))


# --------------------------------------------------------------------------- the fit
def motion_segments(t: np.ndarray, angle: np.ndarray, move: np.ndarray, resolution: float, *,
                    stop_speed: float = 1.0 * DEG, smoothing: float = 0.1,
                    min_counts: int = 6) -> list[tuple[int, int, int]]:
    """The monotonic stretches of motion: ``(first sample, last sample, direction)``.

    The speed is the angle's zero-phase Savitzky-Golay derivative over ``smoothing`` s; a
    stretch is a run of samples of one move, without a gap, whose speed exceeds ``stop_speed``
    in one direction, at least ``min_counts`` counts long. It ends before the link stops, so the
    friction's sign is the direction's throughout.
    """
    if len(t) < 7:
        return []
    dt = float(np.median(np.diff(t)))
    win = max(5, 2 * int(round(0.5 * smoothing / dt)) + 1)
    if win >= len(t):
        return []
    from scipy.signal import savgol_filter   # here: 0.8 s of import the sequencer's start-up does not need
    v = savgol_filter(angle, win, 2, deriv=1, delta=dt)
    d = np.where(v > stop_speed, 1, np.where(v < -stop_speed, -1, 0))
    brk = np.r_[True, (np.diff(t) > 3 * dt) | (np.diff(move) != 0) | (np.diff(d) != 0)]
    starts = np.nonzero(brk)[0]
    ends = np.r_[starts[1:] - 1, len(t) - 1]
    return [(int(i0), int(i1), int(d[i0])) for i0, i1 in zip(starts, ends)
            if d[i0] != 0 and abs(angle[i1] - angle[i0]) >= min_counts * resolution]


@dataclass
class Fit:
    """Identified reduced model (10) plus friction, one joint at one configuration.

    Accelerations are what (10) identifies; torques are those times the description's ``Hii``.
    ``*_std`` are standard deviations from the least squares (``s^2 (X^T X)^-1``).

    Attributes
    ----------
    A : float
        s^-2.
    offset : float
        ``th = angle + offset``, rad; ``alpha`` is it less the passive angles proximal to the joint.
    coulomb_acc, viscous_acc : float
        rad/s^2 and 1/s; ``coulomb``, ``viscous`` the torques (N m, N m s).
    coupling, centrifugal : tuple
        (3)'s ``Hi1/Hii`` as ``c0 sin phi + c1 cos phi`` and ``fi/Hii`` as ``c0 sin phi + c1 cos
        phi + c2 sin 2phi + c3 cos 2phi`` (``phi`` the angle plus the proximal ones).
    residual : float
        RMS of the angle residual at the count edges, rad.
    samples, segments : int
        Count edges and stretches fitted.
    tilt_delay, tilt_rms : float
        The tilt encoder's delay behind the drive model (s) and its edges' rms distance from it (rad).
    """

    A: float
    A_std: float
    offset: float
    offset_std: float
    alpha: float
    coulomb_acc: float
    coulomb_acc_std: float
    viscous_acc: float
    viscous_acc_std: float
    coupling: tuple
    centrifugal: tuple
    hii: float
    residual: float
    samples: int
    segments: int
    tilt_delay: float = 0.0
    tilt_rms: float = 0.0

    @property
    def coulomb(self) -> float:
        return self.coulomb_acc * self.hii

    def couplings_at(self, phi) -> tuple[np.ndarray, np.ndarray]:
        """The fitted ``Hi1/Hii`` and ``fi/Hii`` at the angles ``phi`` (the joint's angle plus the
        proximal ones, rad): meaningful over the window only (the harmonics trade off outside)."""
        phi = np.asarray(phi, float)
        c, f = self.coupling, self.centrifugal
        return (c[0] * np.sin(phi) + c[1] * np.cos(phi),
                f[0] * np.sin(phi) + f[1] * np.cos(phi) + f[2] * np.sin(2 * phi) + f[3] * np.cos(2 * phi))

    @property
    def viscous(self) -> float:
        return self.viscous_acc * self.hii


def _cumtrapz(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))
    return out


def fit_experiment(exp: Experiment, desc: RobotDescription, *, fit_viscous: bool = True,
                   stop_speed: float = 1.0 * DEG, min_counts: int = 6, max_tilt_rms: float = 1.5,
                   tilt_delay: float | None = None) -> Fit:
    """Least squares of the twice-integrated (3) plus friction to the joint's count edges.

    Parameters
    ----------
    exp : Experiment
    desc : RobotDescription
        The controller's: its ``Hii`` (the torques), servo (:func:`servo_tilt`) and the
        proximal angles (alpha).
    fit_viscous : bool
        Fit the viscous term (default); False holds it at the description's value (its
        standard deviation is then 0).
    stop_speed, min_counts
        Of :func:`motion_segments`.
    max_tilt_rms : float
        Counts: the tilt encoder's edges must lie this close (rms) to the drive model, else the
        drive does not do what the model says and the fit is refused.
    tilt_delay : float, optional
        The drive's delay behind its model, s. Default: fitted to the tilt encoder's edges and
        used if over ``DELAY_RESOLVED`` (on the simulator, whose drive is the model, the fit
        scatters by +-0.7 ms, and a delay of 0.35 ms moves A by 0.3 %).

    Raises
    ------
    CalibrationError
        The tilt does not follow the drive model, or too little motion to fit.
    """
    res, i, q = exp.resolution, exp.index, np.asarray(exp.q, float)
    th1, w1, a1 = servo_tilt(exp.t, exp.setpoint, exp.move, desc.servo)
    delay, tilt_rms = _tilt_delay(exp, th1, w1, tilt_delay)
    if tilt_delay is None and abs(delay) <= DELAY_RESOLVED:
        delay, tilt_rms = _tilt_delay(exp, th1, w1, 0.0)
    if tilt_rms > max_tilt_rms * res:
        raise CalibrationError(
            f"identification of {exp.joint}: the tilt encoder is {tilt_rms / DEG:.3f} deg rms from the drive "
            f"model (more than {max_tilt_rms:g} counts): the tilt does not follow its setpoints as the "
            "description's servo says")
    if delay:
        th1, w1, a1 = (np.interp(exp.t - delay, exp.t, x) for x in (th1, w1, a1))
    th_all = exp.angle + 0.5 * res          # the middle of the count, for the regressors
    proximal = float(np.sum(q[: i - 1]))
    hii = float(mass_matrix(desc, q)[i, i])
    segs = motion_segments(exp.t, th_all, exp.move, res, stop_speed=stop_speed, min_counts=min_counts)
    ng = 10
    npar = ng + 2 * len(segs)
    X, Y = [], []
    for j, (i0, i1, d) in enumerate(segs):
        sl = slice(max(i0 - 1, 0), i1 + 1)
        t = exp.t[sl] - exp.t[sl][0]
        th, s1 = th_all[sl], np.sin(th1[sl])
        phi = th + proximal

        def dbl(y):
            return _cumtrapz(_cumtrapz(y, t), t)
        blk = np.zeros((len(t), npar))
        blk[:, 0], blk[:, 1] = dbl(np.sin(th) * s1), dbl(np.cos(th) * s1)
        blk[:, 2] = -d * 0.5 * t * t
        blk[:, 3] = -_cumtrapz(th - th[0], t)
        w2, acc = w1[sl] ** 2, a1[sl]
        blk[:, 4:10] = -np.array([dbl(acc * np.sin(phi)), dbl(acc * np.cos(phi)), dbl(w2 * np.sin(phi)),
                                  dbl(w2 * np.cos(phi)), dbl(w2 * np.sin(2 * phi)), dbl(w2 * np.cos(2 * phi))]).T
        blk[:, ng + 2 * j] = 1.0
        blk[:, ng + 2 * j + 1] = t
        k, edge, _ = _edges(t, exp.angle[sl], res)
        X.append(0.5 * (blk[k] + blk[k - 1]))    # the regressors half-way between the samples
        Y.append(edge)
    if len(segs) < 4 or sum(len(y) for y in Y) <= 2 * npar:
        raise CalibrationError(
            f"identification of {exp.joint}: {len(segs)} stretches of motion of at least {min_counts} counts "
            f"(need 4 and more count edges than twice the {npar} parameters): too little motion; use a "
            "larger window or more sweeps"
            + _left_out(exp))
    X, Y = np.vstack(X), np.concatenate(Y)
    b_fixed = desc.links[i].viscous / hii
    if not fit_viscous:
        Y = Y - b_fixed * X[:, 3]
        X = np.delete(X, 3, axis=1)
    scale = np.linalg.norm(X, axis=0)
    scale[scale == 0] = 1.0
    p, *_ = np.linalg.lstsq(X / scale, Y, rcond=None)
    p = p / scale
    r = Y - X @ p
    s2 = float(r @ r) / (len(Y) - X.shape[1])
    cov = s2 * np.linalg.pinv(X.T @ X)
    if not fit_viscous:     # back to the full parameter vector, viscous exact
        p = np.insert(p, 3, b_fixed)
        cov = np.insert(np.insert(cov, 3, 0.0, axis=0), 3, 0.0, axis=1)
    Ac, As = float(p[0]), float(p[1])
    A, off = math.hypot(Ac, As), math.atan2(As, Ac)
    g = np.array([[Ac / A, As / A], [-As / A**2, Ac / A**2]])   # d(A, off)/d(Ac, As)
    cA = g @ cov[:2, :2] @ g.T
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return Fit(A=A, A_std=math.sqrt(max(cA[0, 0], 0.0)), offset=wrap(off), offset_std=math.sqrt(max(cA[1, 1], 0.0)),
               alpha=wrap(off - proximal), coulomb_acc=float(p[2]), coulomb_acc_std=float(sd[2]),
               viscous_acc=float(p[3]), viscous_acc_std=float(sd[3]), coupling=tuple(map(float, p[4:6])),
               centrifugal=tuple(map(float, p[6:10])), hii=hii, residual=math.sqrt(float(r @ r) / len(Y)),
               samples=len(Y), segments=len(segs), tilt_delay=delay, tilt_rms=tilt_rms)


def entry_of(joint: str, q: Sequence[float], f: Fit) -> CalibrationEntry:
    """The calibration file's entry of a fit at configuration ``q``."""
    return CalibrationEntry(joint, tuple(float(x) for x in q), f.A, f.A_std, f.alpha, f.offset, f.offset_std,
                            f.coulomb_acc, f.coulomb_acc_std, f.coulomb, f.coulomb_acc_std * f.hii,
                            f.viscous_acc, f.viscous_acc_std, f.viscous, f.viscous_acc_std * f.hii,
                            f.residual, f.hii)


# --------------------------------------------------------------------------- the procedure
@dataclass
class IdentifyOutcome:
    """How an identification ended: per configuration its entry, fit and experiment."""

    joint: str
    code: int = OutcomeCode.SUCCESSFUL
    message: str = ""
    phase: IdentifyPhase = IdentifyPhase.CHECK
    entries: list = field(default_factory=list)       # CalibrationEntry
    fits: list = field(default_factory=list)          # Fit
    experiments: list = field(default_factory=list)   # Experiment
    output: str = ""                                  # the calibration file written

    @property
    def success(self) -> bool:
        return self.code == OutcomeCode.SUCCESSFUL


def _left_out(exp: Experiment) -> str:
    """What a result says of the moves its fit lacks (nothing if none)."""
    return f" ({exp.dropped} move(s) left out: their tilt setpoints did not all arrive)" if exp.dropped else ""


async def _recorded(port: sq.RobotPort, rec: Recorder, m: int, limit: float = 1.0) -> None:
    """Wait until the recording holds the end of move ``m`` (:meth:`Recorder.complete`), at most
    ``limit`` s (:meth:`~gravsnake_control.core.sequencer.RobotPort.settle`): the MoveLink result
    may come before the move's last samples and setpoints, which travel on topics of their own."""
    if not await port.settle(rec.complete, limit):
        port.warn(f"identification: the recording of move {m + 1} lacks its end (the samples after its last "
                  f"tilt) {limit:g} s after the move; fitting what it holds")


def _passive(snap: sq.Snapshot, desc: RobotDescription) -> np.ndarray:
    return np.array([snap.positions.get(j, math.nan) for j in desc.passive_joint_names])


async def identify_joint(port: sq.RobotPort, desc: RobotDescription, joint: str, configurations,
                         plan: IdentifyPlan, params: sq.SequencerParams, *, model: Callable = reduced_parameters,
                         output: str = "", progress: Callable | None = None) -> IdentifyOutcome:
    """Identify ``joint`` at each configuration: CHECK, POSITION, EXCITE, FIT; then DONE or SAFE.

    Parameters
    ----------
    port : RobotPort
        The sequencer's view of the robot; it must implement ``record``.
    configurations : sequence of array_like, or None
        Passive configurations (rad); None: where the arm is. Checked by :func:`check_request`
        (GoalRejected before anything moves).
    plan : IdentifyPlan
    params : SequencerParams
        Its ``tilt_limit`` sets the moves' k; the deployment to a configuration uses the rest.
    model : callable
        The reduced model the moves are planned with (a calibration's or the description's).
    output : str
        Calibration file to write the entries to (merged with what it holds); "" = none.
    progress : callable, optional
        ``progress(phase, configuration_index, configuration_count, move_index, move_count,
        angle, tilt, fraction_done)``.

    Returns
    -------
    IdentifyOutcome
        A failure leaves the arm in the safe state (tilt 0, every brake engaged) and says which
        phase failed and why.
    """
    out = IdentifyOutcome(joint)
    snap = port.snapshot()
    if snap is None:
        raise GoalRejected(OutcomeCode.NOT_READY, "no joint_states yet: is the robot (or the simulator) running?")
    configs = check_request(desc, joint, configurations, plan, _passive(snap, desc), model)
    i = desc.joint_index(joint)
    nc = len(configs)
    nm = len(plan.targets(0.0))
    at = [0, 0]                  # configuration and move of the last feedback

    def say(phase, ci, mi, tilt=0.0):
        out.phase, at[:] = phase, [ci, mi]
        if progress is not None:
            s = port.snapshot()
            angle = s.positions.get(joint, math.nan) if s else math.nan
            done = 1.0 if phase == IdentifyPhase.DONE else (ci * nm + mi) / (nc * nm)
            progress(phase, ci, nc, mi, nm, angle, tilt, done)

    async def fail(code, message):
        lo = sq.LinkOutcome(joint, math.nan, code=code, message=f"{out.phase.value}: {message}")
        lo = await sq.safe_stop(port, params, lo)
        out.code, out.message = lo.code, lo.message
        say(IdentifyPhase.SAFE, *at)
        return out

    try:
        for ci, qc in enumerate(configs):
            say(IdentifyPhase.CHECK, ci, 0)
            problem = await sq.level_problem(port, params)
            if problem:
                return await fail(OutcomeCode.NOT_SAFE, problem)
            snap = port.snapshot()
            q_now = _passive(snap, desc)
            if np.any(np.abs(q_now - qc) > params.position_tolerance):
                say(IdentifyPhase.POSITION, ci, 0)
                try:
                    plans = sq.plan_deploy(desc, q_now, desc.passive_joint_names, list(qc), params, model=model)
                except GoalRejected as e:
                    return await fail(e.code, f"configuration {ci + 1}: {e}")
                done = await sq.deploy(port, plans, params, desc, model)
                if len(done) < len(plans) or not all(o.success for o in done):
                    out.code, out.message = done[-1].code, f"POSITION: {done[-1].joint}: {done[-1].message}"
                    say(IdentifyPhase.SAFE, ci, 0)
                    return out
            q0 = _passive(port.snapshot(), desc)
            rec = Recorder(desc, joint)
            port.record(rec)
            try:
                targets = plan.targets(float(q0[i - 1]))
                for m, target in enumerate(targets):
                    say(IdentifyPhase.EXCITE, ci, m)
                    if port.cancel_requested():
                        return await fail(OutcomeCode.CANCELED, f"canceled before move {m + 1} of {nm}")
                    problem = await sq.level_problem(port, params)    # the last move's tilt back at 0
                    if problem:
                        return await fail(OutcomeCode.NOT_SAFE, problem)
                    snap = port.snapshot()
                    q = _passive(snap, desc)
                    x = float(q[i - 1])
                    offset = model(desc, q, joint).offset
                    k = max(1.0, abs(math.sin(plan.k1 * (target - x)) * math.sin(x + offset))
                            / math.sin(plan.tilt_fraction * params.tilt_limit))
                    mp = sq.Plan(joint, x, target, sq.STEP, 0.0, Gains(k, plan.k1, plan.k2), plan.position_tolerance,
                                 False, plan.move_timeout, law="paper", velocity_tolerance=plan.velocity_tolerance,
                                 timeout=plan.move_timeout)
                    rec.move = m

                    def on_move(phase, angle, reference, tilt, m=m):
                        say(IdentifyPhase.EXCITE, ci, m, tilt)
                    code, msg, *rest = await port.move(mp, on_move)
                    if code in (OutcomeCode.NOT_CERTIFIED, OutcomeCode.TILT_LIMIT):
                        # refused before anything moved (the last move left the link too near a
                        # gravity-free direction): the sigmoid, which begins with an escape phase
                        try:
                            mp = sq.plan_link(desc, q, joint, target, params, reference=sq.SIGMOID,
                                              tolerance=plan.position_tolerance, law="paper", model=model)
                        except GoalRejected as e:
                            return await fail(e.code, f"move {m + 1} of {nm}: {msg}; and as a sigmoid: {e}")
                        mp.velocity_tolerance, mp.timeout = plan.velocity_tolerance, plan.move_timeout
                        code, msg, *rest = (OutcomeCode.SUCCESSFUL, "", x, x - target, 0.0) if mp.skip else \
                            await port.move(mp, on_move)
                    # a move that tilted (its max_tilt, where the port reports one) has an end to record
                    if code in ENDED and (len(rest) < 3 or rest[2] > 0):
                        await _recorded(port, rec, m)
                    rec.move = -1
                    if code not in ENDED:
                        return await fail(code, f"move {m + 1} of {nm} ({x / DEG:.2f} -> {target / DEG:.2f} deg): {msg}")
                    ok, code, msg = await port.set_brakes({joint: True}, params.brake_timeout)
                    if not ok:
                        return await fail(code, f"after move {m + 1} of {nm}: {msg}")
            finally:
                port.record(None)
            say(IdentifyPhase.FIT, ci, nm)
            exp = rec.experiment(q0)
            if exp.dropped:
                port.warn(f"identification of {joint} at {', '.join(f'{x / DEG:.1f}' for x in q0)} deg:{_left_out(exp)}")
            try:
                f = fit_experiment(exp, desc)
            except CalibrationError as e:
                return await fail(OutcomeCode.INVALID_GOAL, str(e))
            out.fits.append(f)
            out.experiments.append(exp)
            out.entries.append(entry_of(joint, q0, f))
        if output:
            try:
                write_calibration(output, out.entries, desc.name, desc=desc)
            except (CalibrationError, OSError) as e:
                return await fail(OutcomeCode.INVALID_GOAL, f"cannot write the calibration '{output}': {e}")
            out.output = str(output)
        out.message = "; ".join(
            f"{joint} at {', '.join(f'{x / DEG:.1f}' for x in e.configuration)} deg: A = {e.A:.3f} s^-2, "
            f"alpha = {e.alpha / DEG:.3f} deg, Coulomb = {e.coulomb * 1e3:.2f} mN m{_left_out(x)}"
            for e, x in zip(out.entries, out.experiments))
        say(IdentifyPhase.DONE, nc, 0)
        return out
    except Exception as e:  # noqa: BLE001 - any surprise still ends in the safe state
        return await fail(OutcomeCode.INTERNAL_ERROR, f"{type(e).__name__}: {e}")
