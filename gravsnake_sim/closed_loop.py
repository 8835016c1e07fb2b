"""The controller's move logic run directly against a plant, without ROS.

The same :class:`gravsnake_control.move.LinkMove` the controller node runs, fed at the
joint_states rate from a :class:`gravsnake_sim.plant.Plant`: for calibration, campaigns,
figures and fast tests. The ROS path (sim node + controller node) is tested to agree with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gravsnake_control import move as mv
from gravsnake_control.law import Gains
from gravsnake_control.model import reduced_parameters


@dataclass
class Trace:
    """What happened during a move, sampled at the joint_states rate."""

    t: list = field(default_factory=list)
    angle: list = field(default_factory=list)       # measured joint angle, rad
    true_angle: list = field(default_factory=list)  # the plant's true angle, rad
    velocity: list = field(default_factory=list)
    reference: list = field(default_factory=list)
    tilt_setpoint: list = field(default_factory=list)
    tilt: list = field(default_factory=list)        # the plant's true tilt

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


def _advance(plant, n: int, brakes: dict) -> None:
    plant.command_brakes(brakes)
    plant.step(n)


def run_move(plant, joint: str, target: float, gains: Gains, *, tilt_limit: float = math.radians(1.5),
             position_tolerance: float = math.radians(0.5), velocity_tolerance: float = math.radians(0.5),
             settle_time: float = 0.3, rest_time: float = 2.0, timeout: float = 120.0,
             auto_k: bool = False, js_rate: float = 500.0, lock_at_end: bool = True,
             **spec_kwargs) -> tuple[mv.MoveResult, Trace]:
    """Release ``joint``, move it to ``target`` with the controller's logic, lock it.

    Parameters
    ----------
    plant : Plant
        A :class:`~gravsnake_sim.full.FullDynamics` or :class:`~gravsnake_sim.reduced.ReducedDynamics`,
        at rest with every brake engaged.
    joint, target : str, float
        The passive joint and its target angle, rad.
    gains : Gains
        ``tf1 > 0`` selects the sigmoid law (22).

    Returns
    -------
    result : MoveResult
        As the controller's MoveLink result; ``final_angle`` is the measured angle after the lock.
    trace : Trace

    Raises
    ------
    GoalRejected
        If the controller would refuse the goal.
    """
    desc = plant.desc
    idx = desc.joint_index(joint)
    n = max(1, int(round(1.0 / (js_rate * plant.dt))))
    brakes = {j: True for j in desc.passive_joint_names}
    brakes[joint] = False
    plant.command_tilt(0.0)
    for _ in range(int(2.0 / (n * plant.dt))):       # release and wait for the brake
        _advance(plant, n, brakes)
        plant.command_tilt(0.0)
        if not plant.brake_state()[joint]:
            break
    else:
        raise mv.GoalRejected(mv.BRAKE_FAULT, f"{joint}'s brake did not release")
    pos, vel = plant.measure()
    A, _alpha, offset = reduced_parameters(desc, pos[1:], joint)
    spec = mv.admit(joint, float(pos[idx]), target, A, offset, gains, tilt_limit, auto_k,
                    position_tolerance=position_tolerance, velocity_tolerance=velocity_tolerance,
                    settle_time=settle_time, rest_time=rest_time, timeout=timeout, **spec_kwargs)
    move = mv.LinkMove(spec, t0=plant.t)
    trace = Trace()
    while move.phase != "DONE":
        pos, vel = plant.measure()
        out = move.update(plant.t, float(pos[idx]), float(vel[idx]))
        if move.arrived and lock_at_end:   # as the controller: lock at arrival, then the tilt to 0
            brakes[joint] = True
        trace.t.append(plant.t - move.t0)
        trace.angle.append(float(pos[idx]))
        trace.true_angle.append(float(plant.positions[idx]))
        trace.velocity.append(float(vel[idx]))
        trace.reference.append(move.reference)
        trace.tilt_setpoint.append(out.theta1d)
        trace.tilt.append(float(plant.positions[0]))
        plant.command_tilt(*out)
        _advance(plant, n, brakes)
    result = move.result
    if lock_at_end:
        brakes[joint] = True
        for _ in range(int(1.0 / (n * plant.dt))):
            plant.command_tilt(0.0)
            _advance(plant, n, brakes)
            if plant.brake_state()[joint]:
                break
        pos, _ = plant.measure()
        result.final_angle = float(pos[idx])
        result.final_error = result.final_angle - target
    return result, trace


class PlantPort:
    """The sequencer's :class:`~gravsnake_control.sequencer.RobotPort` on a plant, without ROS.

    Brake requests and moves act on the plant the way the controller would (the move runs
    :class:`~gravsnake_control.move.LinkMove` at the joint_states rate); ``sleep`` steps the
    plant with tilt 0. Every await completes at once, so the sequencer's coroutines run with
    :func:`gravsnake_control.sequencer.run_sync`.
    """

    def __init__(self, plant, js_rate: float = 500.0, tilt_limit: float = math.radians(1.5),
                 velocity_tolerance: float = math.radians(0.5), settle_time: float = 0.3,
                 rest_time: float = 2.0):
        self.plant = plant
        self.n = max(1, int(round(1.0 / (js_rate * plant.dt))))
        self.brakes = {j: True for j in plant.desc.passive_joint_names}
        self.tilt_limit, self.velocity_tolerance = tilt_limit, velocity_tolerance
        self.settle_time, self.rest_time = settle_time, rest_time
        self.events: list[tuple] = []          # feedback, for tests
        self.cancel = False

    def now(self) -> float:
        return self.plant.t

    def _step(self, tilt=(0.0, 0.0, 0.0)):
        self.plant.command_tilt(*tilt)
        _advance(self.plant, self.n, self.brakes)

    def snapshot(self):
        from gravsnake_control.sequencer import Snapshot
        pos, vel = self.plant.measure()
        names = self.plant.desc.joint_names
        return Snapshot(age=0.0, positions=dict(zip(names, map(float, pos))),
                        velocities=dict(zip(names, map(float, vel))),
                        brakes=self.plant.brake_state(), tilt_setpoint=0.0)

    def cancel_requested(self) -> bool:
        return self.cancel

    def feedback(self, *args) -> None:
        self.events.append(args)

    async def sleep(self, seconds: float) -> None:
        for _ in range(max(1, int(round(seconds / (self.n * self.plant.dt))))):
            self._step()

    async def set_brakes(self, joints, timeout: float):
        wanted = {j: True for j in self.brakes} if joints is None else {**self.brakes, **joints}
        if sum(not e for e in wanted.values()) > 1:
            return False, mv.NOT_SAFE, "at most one passive joint may be released at a time"
        self.brakes = wanted
        for _ in range(int(math.ceil(timeout / (self.n * self.plant.dt)))):
            self._step()
            if self.plant.brake_state() == wanted:
                return True, mv.SUCCESSFUL, "confirmed"
        self.brakes = {j: True for j in self.brakes}
        return False, mv.BRAKE_FAULT, f"brakes did not confirm {wanted} within {timeout:g} s"

    async def move(self, plan, on_feedback):
        desc, joint = self.plant.desc, plan.joint
        idx = desc.joint_index(joint)
        pos, _ = self.plant.measure()
        A, _alpha, offset = reduced_parameters(desc, pos[1:], joint)
        try:
            spec = mv.admit(joint, float(pos[idx]), plan.target, A, offset, plan.gains, self.tilt_limit,
                            plan.auto_k, position_tolerance=plan.tolerance,
                            velocity_tolerance=self.velocity_tolerance, settle_time=self.settle_time,
                            rest_time=self.rest_time)
        except mv.GoalRejected as e:
            return e.code, str(e), float(pos[idx]), float(pos[idx]) - plan.target, 0.0, 0.0
        from gravsnake_control.approach import PreciseLinkMove, move_class
        cls = move_class(plan.law or "paper")
        move = cls(spec, t0=self.plant.t, **({"resolution": desc.encoder.resolution}
                                             if cls is PreciseLinkMove else {}))
        while move.phase != "DONE":
            pos, vel = self.plant.measure()
            if self.cancel and move.phase not in ("STOPPING", "DONE"):
                self.brakes[joint] = True
                move.stop(self.plant.t, mv.CANCELED, "canceled")
            out = move.update(self.plant.t, float(pos[idx]), float(vel[idx]))
            if move.arrived:          # as the controller: lock at arrival, then tilt to 0
                self.brakes[joint] = True
            if move.samples % 50 == 0:
                on_feedback(move.angle, move.reference, move.tilt)
            self._step(out)
        r = move.result
        if not r.success:
            self.brakes = {j: True for j in self.brakes}
        return r.code, r.message, r.final_angle, r.final_error, r.max_tilt, r.elapsed
