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
