"""The one closed-loop runner: the controller's core stepped against a simulated plant, no ROS.

:class:`ClosedLoop` feeds a :class:`gravsnake_control.core.controller.Controller` the plant's
encoder readings and brake states at the joint_states rate and applies the commands it returns,
as the sim node and the controller node do over ROS (they are tested to agree). The campaign,
the calibration, the figures, the sequencer's :class:`PlantPort` and the tests run their moves
through it, so every move they make passes the same interlocks and admission as on the robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from gravsnake_control.core import controller as core
from gravsnake_control.core.admission import make_move
from gravsnake_control.core.controller import Controller, ControllerConfig, MoveGoal
from gravsnake_control.errors import GoalRejected, OutcomeCode
from gravsnake_control.laws.law import Gains
from gravsnake_control.units import TILT_LIMIT
from gravsnake_control.robot.model import reduced_parameters
from gravsnake_control.laws.move import MoveResult


@dataclass
class Trace:
    """What happened during a move, sampled at the joint_states rate."""

    t: list = field(default_factory=list)           # s from the move's first sample
    angle: list = field(default_factory=list)       # measured joint angle, rad
    true_angle: list = field(default_factory=list)  # the plant's true angle, rad
    velocity: list = field(default_factory=list)
    reference: list = field(default_factory=list)
    tilt_setpoint: list = field(default_factory=list)
    tilt: list = field(default_factory=list)        # the plant's true tilt
    move: object = field(default=None, repr=False)  # the move object, at its end

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: np.asarray(getattr(self, f.name)) for f in fields(self) if f.name != "move"}


def perturbed_model(dA: float, dalpha: float):
    """A reduced model with relative errors: A (1 + dA) and offset + dalpha * alpha (the plant
    keeps the true ones), as :class:`Controller`'s ``model``."""
    def model(desc, q, joint):
        A, alpha, offset = reduced_parameters(desc, q, joint)
        return A * (1.0 + dA), alpha, offset + dalpha * alpha
    return model


def goal_of(joint: str, target: float, gains: Gains, auto_k: bool = False, law: str = "") -> MoveGoal:
    """The MoveLink goal that runs ``gains`` (``tf1 > 0``: the sigmoid law (22))."""
    return MoveGoal(joint, target, reference=core.REFERENCE_SIGMOID if gains.tf1 > 0 else core.REFERENCE_STEP,
                    duration=gains.tf1, k=gains.k, k1=gains.k1, k2=gains.k2, auto_k=auto_k, law=law)


class ClosedLoop:
    """A :class:`Controller` and a plant, in lock-step at the joint_states rate.

    Parameters
    ----------
    plant : Plant
        :class:`~gravsnake_sim.full.FullDynamics` or :class:`~gravsnake_sim.reduced.ReducedDynamics`.
    config : ControllerConfig
        The controller's settings.
    js_rate : float
        joint_states rate, Hz.
    model : callable, optional
        The reduced model the controller admits goals with (see :func:`perturbed_model`).
    desc : RobotDescription, optional
        The description the controller runs with (its models come from it); default the plant's.
        Another one (the nominal arm against a :func:`~gravsnake_control.robot.description.perturbed_description`
        plant) makes a controller that does not know the plant exactly.

    Attributes
    ----------
    link : object or None
        The joint_states path from the plant to the controller; None is a perfect wire. Else an
        object with ``deliver(t, positions, velocities) -> [(t_sample, positions, velocities), ...]``
        (the samples that reach the controller at plant time ``t``: none when lost, an older one
        when delayed, altered values for an encoder fault) and ``answering(t) -> bool`` (False:
        the controller is stalled, takes no sample, sends no command and runs no timer; the
        plant's own watchdogs act). :mod:`gravsnake_sim.campaign.faults` injects faults with it.
    """

    def __init__(self, plant, config: ControllerConfig | None = None, js_rate: float = 500.0,
                 model=reduced_parameters, desc=None):
        self.plant = plant
        self.controller = Controller(desc or plant.desc, config, model=model)
        self.n = max(1, int(round(1.0 / (js_rate * plant.dt))))
        self.passive = self.controller.passive
        self.events: list = []
        self.withheld: list[tuple[float, float]] = []   # (from, until) s of plant time: no joint_states
        self.recorder = None       # gets every sample and its answer (gravsnake_control.core.identify.Recorder)
        self.link = None           # the joint_states path (see Attributes)
        self._next_tick = 0.0
        self.js_time = plant.t               # of the newest joint_states sample the controller took
        self._exchange()

    def _exchange(self) -> list:
        """One joint_states sample at the plant's time, answered; the commands go to the plant."""
        plant, c = self.plant, self.controller
        now = round(plant.t * 1e9)
        events = []
        link = self.link
        if link is not None and not link.answering(plant.t):
            return events
        if not any(a <= plant.t < b for a, b in self.withheld):
            pos, vel = plant.measure()
            samples = [(plant.t, pos, vel)] if link is None else link.deliver(plant.t, pos, vel)
            for ts, pos, vel in samples:
                stamp = now if ts == plant.t else round(ts * 1e9)
                out = c.on_joint_states(now, stamp, pos, vel, t=ts, azimuth=plant.measure_azimuth())
                self.js_time = ts
                if out.commands is not None:
                    self._apply(out.commands)
                if self.recorder is not None:
                    self.recorder.sample(plant.t, pos, vel)
                    self.recorder.setpoint(plant.t, *c.limit_tilt(c.tilt))
                events += out.events
        brakes = {j: bool(e) for j, e in plant.brake_state().items()}
        events += c.on_brake_state(now, brakes).events
        if plant.t >= self._next_tick:       # the controller's timer (watchdogs, repeats)
            self._next_tick = plant.t + 1.0 / c.config.command_rate
            out = c.tick(now, plant.t)
            if out.commands is not None:
                self._apply(out.commands)
            events += out.events
        self.events += events
        return events

    def _apply(self, cmd: core.Commands) -> None:
        tilt, brakes, azimuth = cmd.send
        if tilt:
            self.plant.command_tilt(*cmd.tilt)
        if brakes:
            self.plant.command_brakes(dict(zip(self.passive, cmd.brakes)))
        if azimuth and cmd.azimuth is None:
            self.plant.hold_azimuth()
        elif azimuth:
            self.plant.command_azimuth(*cmd.azimuth)

    def step(self) -> list:
        """One joint_states period: the plant advances, the controller answers; its events."""
        self.plant.step(self.n)
        return self._exchange()

    def run_for(self, seconds: float) -> None:
        for _ in range(max(1, int(round(seconds / (self.n * self.plant.dt))))):
            self.step()

    def set_brakes(self, joints: dict[str, bool] | None, timeout: float = 1.0) -> core.BrakesAnswered:
        """A SetBrakes request (None: engage every brake), stepped until it is answered."""
        c = self.controller
        now = round(self.plant.t * 1e9)
        names, engaged = (list(joints), list(joints.values())) if joints else ([], [])
        ticket = c.request_brakes(now, self.plant.t, names, engaged, joints is None, timeout)
        if isinstance(ticket, core.BrakesAnswered):
            return ticket
        self._apply(c.commands(now))           # sent at once
        events = c.on_brake_state(now, {j: bool(e) for j, e in self.plant.brake_state().items()}).events
        while True:
            for e in events:
                if isinstance(e, core.BrakesAnswered) and e.ticket == ticket:
                    return e
            events = self.step()

    def move(self, goal: MoveGoal, trace: Trace | None = None, cancel=lambda: False,
             on_feedback=None, give_up: float = math.inf, **move_kwargs) -> MoveResult | None:
        """Run a MoveLink goal of the released joint to its end; its result.

        ``move_kwargs`` go to the move's class (e.g. ``ramp_rate`` of the precise law).
        ``give_up``: plant time (s) at which the runner stops waiting and returns None (a
        controller that stopped answering, :attr:`link`, never ends its move).

        Raises
        ------
        GoalRejected
            If the controller refuses the goal (nothing moved).
        """
        c, plant = self.controller, self.plant
        now = round(plant.t * 1e9)
        c.accept_goal()
        try:
            move = make_move(c.admission_request(goal, now), **move_kwargs)
            c.start_move(goal, move, now)
            idx = plant.desc.joint_index(goal.joint)
            events = self._exchange()      # the first sample the move acts on, at the same time
            if trace is not None:
                trace.move = move
            while True:
                if trace is not None and move.started:
                    q = plant.positions
                    trace.t.append(plant.t - move.t0)
                    trace.angle.append(float(c.positions[idx]))
                    trace.true_angle.append(float(q[idx]))
                    trace.velocity.append(float(c.velocities[idx]))
                    trace.reference.append(move.reference)
                    trace.tilt_setpoint.append(c.tilt[0])
                    trace.tilt.append(float(q[0]))
                for e in events:
                    if isinstance(e, core.MoveFinished):
                        plant.step(self.n)   # the last commands act for one period, as on the robot
                        self._exchange()
                        return e.result
                    if on_feedback is not None and isinstance(e, core.MoveFeedback):
                        on_feedback(e)
                if plant.t >= give_up:
                    return None
                pending = c.cancel(round(plant.t * 1e9)).events if cancel() else []
                events = pending + self.step()
        finally:
            c.goal_ended()


    def turn(self, goal: core.AzimuthGoal, cancel=lambda: False, on_feedback=None) -> core.AzimuthResult:
        """Run a RotateAzimuth goal to its end; its result.

        Raises
        ------
        GoalRejected
            If the controller refuses the goal (nothing moved).
        """
        c = self.controller
        assert c.accept_azimuth(), "a RotateAzimuth goal is already running"
        try:
            c.start_azimuth(goal, round(self.plant.t * 1e9))
            canceled = False
            while True:
                events = self.step()
                if cancel() and not canceled:
                    canceled = True
                    events += c.cancel_azimuth().events
                for e in events:
                    if isinstance(e, core.AzimuthFinished):
                        return e.result
                    if on_feedback is not None and isinstance(e, core.AzimuthFeedback):
                        on_feedback(e)
        finally:
            c.azimuth_goal_ended()


def move_loop(plant, gains: Gains, *, tilt_limit: float = TILT_LIMIT, position_tolerance: float = math.radians(0.5),
              velocity_tolerance: float = math.radians(0.5), settle_time: float = 0.3, rest_time: float = 2.0,
              timeout: float = 120.0, js_rate: float = 500.0, law: str = "paper", tilt_return_rate: float = 0.05,
              escape_angle: float = math.radians(5.0), model=reduced_parameters, controller_desc=None) -> ClosedLoop:
    """The :class:`ClosedLoop` that :func:`run_move` runs its move in: the controller configured
    with ``gains`` and the move's settings (the parameters are :func:`run_move`'s)."""
    config = ControllerConfig(k=gains.k, k1=gains.k1, k2=gains.k2, tf1=gains.tf1, tilt_limit=tilt_limit,
                              position_tolerance=position_tolerance, velocity_tolerance=velocity_tolerance,
                              settle_time=settle_time, rest_time=rest_time, move_timeout=timeout, law=law,
                              tilt_return_rate=tilt_return_rate, escape_angle=escape_angle)
    return ClosedLoop(plant, config, js_rate, model, controller_desc)


def run_move(plant, joint: str, target: float, gains: Gains, *, tilt_limit: float = TILT_LIMIT,
             position_tolerance: float = math.radians(0.5), velocity_tolerance: float = math.radians(0.5),
             settle_time: float = 0.3, rest_time: float = 2.0, timeout: float = 120.0,
             auto_k: bool = False, js_rate: float = 500.0, lock_at_end: bool = True, law: str = "paper",
             tilt_return_rate: float = 0.05, escape_angle: float = math.radians(5.0),
             model=reduced_parameters, controller_desc=None, **move_kwargs) -> tuple:
    """Release ``joint``, move it to ``target`` through the controller's core, lock it.

    Parameters
    ----------
    plant : Plant
        Full or reduced dynamics, at rest with every brake engaged.
    joint, target : str, float
        The passive joint and its target angle, rad.
    gains : Gains
        ``tf1 > 0`` selects the sigmoid law (22).
    lock_at_end : bool
        Wait for the brake to confirm the lock and report the angle measured then; False: the
        angle the move ended at (as the MoveLink result reports it).
    law : {'paper', 'precise'}
        The move's law.
    model : callable
        The reduced model the controller admits with (:func:`perturbed_model` for a wrong one).
    controller_desc : RobotDescription, optional
        The controller's description (default the plant's; see :class:`ClosedLoop`).

    Returns
    -------
    result : MoveResult
    trace : Trace

    Raises
    ------
    GoalRejected
        If the controller would refuse the goal.
    """
    loop = move_loop(plant, gains, tilt_limit=tilt_limit, position_tolerance=position_tolerance,
                     velocity_tolerance=velocity_tolerance, settle_time=settle_time, rest_time=rest_time,
                     timeout=timeout, js_rate=js_rate, law=law, tilt_return_rate=tilt_return_rate,
                     escape_angle=escape_angle, model=model, controller_desc=controller_desc)
    if not loop.set_brakes({joint: False}, timeout=2.0).ok:
        raise GoalRejected(OutcomeCode.BRAKE_FAULT, f"{joint}'s brake did not release")
    trace = Trace()
    result = loop.move(goal_of(joint, target, gains, auto_k), trace, **move_kwargs)
    if lock_at_end:
        idx = plant.desc.joint_index(joint)
        for _ in range(int(1.0 / (loop.n * plant.dt))):
            loop.step()
            if plant.brake_state()[joint]:
                break
        pos, _ = plant.measure()
        result.final_angle = float(pos[idx])
        result.final_error = result.final_angle - target
    return result, trace


class PlantPort:
    """The sequencer's :class:`~gravsnake_control.core.sequencer.RobotPort` on a plant, without ROS.

    Brake requests and moves go through a :class:`ClosedLoop`'s controller, as the node's go
    through the controller node; ``sleep`` steps the loop. Every await completes at once, so
    the sequencer's coroutines run with :func:`gravsnake_control.core.sequencer.run_sync`.
    """

    def __init__(self, plant, js_rate: float = 500.0, tilt_limit: float = TILT_LIMIT,
                 velocity_tolerance: float = math.radians(0.5), settle_time: float = 0.3,
                 rest_time: float = 2.0, model=reduced_parameters):
        self.plant = plant
        self.loop = ClosedLoop(plant, ControllerConfig(
            tilt_limit=tilt_limit, velocity_tolerance=velocity_tolerance, settle_time=settle_time,
            rest_time=rest_time, move_timeout=0.0), js_rate, model)
        self.events: list[tuple] = []          # feedback, for tests
        self.cancel = False

    def now(self) -> float:
        return self.plant.t

    @property
    def brakes(self) -> dict[str, bool]:
        """The brake commands, True = engaged."""
        return dict(self.loop.controller.brake_cmd)

    def snapshot(self):
        from gravsnake_control.core.sequencer import Snapshot
        pos, vel = self.plant.measure()
        names = self.plant.desc.joint_names
        positions, velocities = dict(zip(names, map(float, pos))), dict(zip(names, map(float, vel)))
        positions["azimuth"], velocities["azimuth"] = map(float, self.plant.measure_azimuth())
        return Snapshot(age=self.plant.t - self.loop.js_time, positions=positions, velocities=velocities,
                        brakes=self.plant.brake_state(), tilt_setpoint=self.loop.controller.tilt[0])

    def cancel_requested(self) -> bool:
        return self.cancel

    def feedback(self, *args) -> None:
        self.events.append(args)

    async def sleep(self, seconds: float) -> None:
        self.loop.run_for(seconds)

    async def settle(self, done, seconds: float, step: float = 0.1) -> bool:
        for _ in range(int(round(seconds / step))):
            if done():
                return True
            self.loop.run_for(step)
        return done()

    async def set_brakes(self, joints, timeout: float):
        a = self.loop.set_brakes(joints, timeout)
        return a.ok, a.code, a.message

    def warn(self, text: str) -> None:
        self.events.append(("WARN", text))

    def record(self, recorder) -> None:
        self.loop.recorder = recorder

    async def rotate_azimuth(self, target: float):
        """The controller's turn of the azimuth (every brake engaged): (code, message)."""
        try:
            r = self.loop.turn(core.AzimuthGoal(target=float(target)), cancel=lambda: self.cancel)
        except GoalRejected as e:
            return e.code, str(e)
        return r.code, r.message

    def prepare(self, plan, positions) -> None:
        """The controller checks the goal's values (a refusal comes again with the move itself);
        its admission takes no plant time in lock-step, so nothing is kept."""
        try:
            self.loop.controller.prepare(self._goal(plan), positions)
        except GoalRejected:
            pass

    def _goal(self, plan):
        goal = goal_of(plan.joint, plan.target, plan.gains, plan.auto_k, plan.law or "paper")
        goal.position_tolerance, goal.release = plan.tolerance, True
        goal.velocity_tolerance, goal.timeout = plan.velocity_tolerance, plan.timeout
        return goal

    async def move(self, plan, on_feedback):
        from gravsnake_control.core.sequencer import MoveAnswer
        goal = self._goal(plan)
        try:
            r = self.loop.move(goal, cancel=lambda: self.cancel,
                               on_feedback=lambda e: on_feedback(e.phase, e.angle, e.reference, e.tilt))
        except GoalRejected as e:
            x = self.loop.controller.position(plan.joint)
            return MoveAnswer(e.code, str(e), float(x), float(x) - plan.target)
        return MoveAnswer(r.code, r.message, r.final_angle, r.final_error, r.max_tilt, r.elapsed, r.move_time,
                          r.minimum_time, r.release_time, r.lock_time, r.stop_time)


# ---------------------------------------------------------------------------------------------
# One move against a simulated plant, with the measures a campaign compares (the move runs through
# run_move, the controller's core against the plant)
# ---------------------------------------------------------------------------------------------


@dataclass
class RunOutcome:
    """What a simulated move gave.

    Attributes
    ----------
    result : MoveResult
        As the controller's (``final_angle`` measured after the lock).
    true_final_error : float
        The plant's true angle after the lock minus the target, rad.
    max_true_tilt : float
        Largest actual tilt of link 1 during the move, rad.
    last_motion : float
        Time (from the move's start) after which the true link never moved faster than
        ``motion_threshold`` again, s.
    trace : dict of ndarray
        t, angle (measured), true_angle, tilt_setpoint, tilt.
    move : LinkMove
        The move object at the end.
    """

    result: object
    true_final_error: float
    max_true_tilt: float
    last_motion: float
    trace: dict
    move: object


def simulate_move(plant, joint: str, target: float, gains: Gains, *, law: str = "precise",
                  tilt_limit: float = TILT_LIMIT, position_tolerance: float = math.radians(0.1),
                  velocity_tolerance: float = math.radians(0.5), settle_time: float = 0.3,
                  rest_time: float = 2.0, timeout: float = 60.0, auto_k: bool = False,
                  js_rate: float = 500.0, model_error: tuple[float, float] = (0.0, 0.0),
                  motion_threshold: float = math.radians(0.01), model=None, controller_desc=None,
                  **move_kwargs) -> RunOutcome:
    """Release ``joint``, run one move with the chosen law at ``js_rate``, lock the joint.

    The move is :func:`run_move`'s; the controller admits it with the
    model's A and offset perturbed (the plant keeps the true ones).

    Parameters
    ----------
    plant : Plant
        Full or reduced dynamics, at rest, every brake engaged.
    joint, target : str, float
        Passive joint and target angle, rad.
    gains : Gains
        The goal's gains (``tf1 > 0``: sigmoid law (22)).
    law : str
        A name of :data:`gravsnake_control.laws.LAWS`:
        :class:`~gravsnake_control.laws.move.LinkMove` or :class:`~gravsnake_control.laws.precise.PreciseLinkMove`.
    model_error : (float, float)
        Relative errors of the model's A and alpha: the spec gets ``A (1 + dA)`` and
        ``offset + dalpha * alpha``.
    motion_threshold : float
        True speed below which the link counts as at rest for ``last_motion``, rad/s.
    model : callable, optional
        The controller's reduced model ``(desc, q, joint) -> (A, alpha, offset)``; replaces ``model_error``.
    controller_desc : RobotDescription, optional
        The description the controller runs with (default the plant's).
    **move_kwargs
        Passed to the move class (e.g. ``ramp_rate`` for :class:`~gravsnake_control.laws.precise.PreciseLinkMove`).

    Returns
    -------
    RunOutcome

    Raises
    ------
    GoalRejected
        If the controller would refuse the goal.
    """
    result, trace = run_move(plant, joint, target, gains, tilt_limit=tilt_limit,
                             position_tolerance=position_tolerance, velocity_tolerance=velocity_tolerance,
                             settle_time=settle_time, rest_time=rest_time, timeout=timeout, auto_k=auto_k,
                             js_rate=js_rate, law=law, model=model or perturbed_model(*model_error),
                             controller_desc=controller_desc, **move_kwargs)
    idx = plant.desc.joint_index(joint)
    true_err = float(plant.positions[idx]) - target
    tr = trace.arrays()
    if len(tr["t"]) > 2:
        v = np.abs(np.gradient(tr["true_angle"], tr["t"]))
        moving = np.nonzero(v > motion_threshold)[0]
        last = float(tr["t"][moving[-1]]) if moving.size else 0.0
    else:
        last = 0.0
    return RunOutcome(result, true_err, float(np.max(np.abs(tr["tilt"]))) if len(tr["t"]) else 0.0, last,
                      tr, trace.move)
