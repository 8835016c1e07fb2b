"""The controller's settings, once: :class:`ControllerConfig` is the table.

Pure Python (no rclpy). Each field that is a ROS parameter of the controller node carries its
description, range and unit in its metadata; :data:`PARAMETERS` (every such parameter, in the
node's order) and :data:`SETTINGS` (the numbers a running node takes) are made from them, the
node (:mod:`gravsnake_control.ros.controller_node`) declares its parameters from them, and
:func:`check_parameter` refuses what the descriptors cannot say. config/params/controller.yaml
holds the defaults (test_controller compares).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import NamedTuple

from gravsnake_control.laws import LAWS
from gravsnake_control.laws.law import DEFAULT_GAINS
from gravsnake_control.robot.calibration import CalibrationError, model_for
from gravsnake_control.units import DEG, TILT_LIMIT


def setting(default, description: str, lo: float | None = None, hi: float | None = None,
            unit: str = "", read_only: bool = False, constraints: str = ""):
    """A settings dataclass's field that is a ROS parameter of its node (:class:`ControllerConfig`,
    :class:`~gravsnake_control.core.sequencer.SequencerParams`): its default, its descriptor's
    text, and for a number its range and unit. :func:`parameters_of` reads them back."""
    return field(default=default, metadata=dict(
        description=description, lo=lo, hi=hi, unit=unit, read_only=read_only, constraints=constraints))


@dataclass
class ControllerConfig:
    """The controller's settings: the node's ROS parameters, same names, units and order.

    The one table of them: each field's metadata has its description, range and unit
    (:data:`PARAMETERS`); config/params/controller.yaml holds the defaults (a test compares).
    """

    k: float = setting(DEFAULT_GAINS.k, "Scale factor of law (11)/(22): |sin tilt| <= 1/k, so k bounds the "
                        "tilt. Must be at least 1", 1.0, 1e4)
    k1: float = setting(DEFAULT_GAINS.k1, "Stiffness gain (the virtual spring is k1/k). Must be > 0", 1e-6, 100.0)
    k2: float = setting(DEFAULT_GAINS.k2, "Damping gain, s (the virtual damper is k2/k). Must be > 0", 1e-6, 100.0, "s")
    tf1: float = setting(0.0, "Duration of the sigmoidal reference (21), s; 0 = step reference "
                          "(law (11))", 0.0, 600.0, "s")
    # the range's top is the servo's reach, from the description (Controller.parameter_range)
    tilt_limit: float = setting(TILT_LIMIT, "Largest tilt setpoint, rad (default 1.5 deg); at most the "
                                 "servo's reach (the range's top, from the description)", 1e-6, math.pi / 2,
                                 "rad")
    position_tolerance: float = setting(1.0 * DEG, "A move has arrived within this, rad (the paper's law "
                                         "leaves about 0.5 deg to friction)", 1e-5, 0.5, "rad")
    velocity_tolerance: float = setting(0.5 * DEG, "... and below this speed, rad/s", 1e-5, 1.0, "rad/s")
    settle_time: float = setting(0.3, "... for this long, s", 0.0, 10.0, "s")
    rest_time: float = setting(2.0, "At rest outside the tolerance this long: the move ends there "
                                "(reported as GOAL_TOLERANCE_VIOLATED), s", 0.1, 60.0, "s")
    move_timeout: float = setting(120.0, "Longest move, s (0 = none)", 0.0, 3600.0, "s")
    joint_state_timeout: float = setting(0.05, "joint_states older than this during a move -> tilt 0, "
                                          "brakes on, goal aborted, s", 0.001, 5.0, "s")
    brake_timeout: float = setting(1.0, "Wait this long for /brakes/state to confirm, s", 0.01, 30.0, "s")
    release_timeout: float = setting(30.0, "A released brake with no move running is engaged again "
                                      "after this long (on the node clock and the wall clock both), s",
                                      0.1, 3600.0, "s")
    tilt_return_rate: float = setting(0.05, "Rate at which the tilt returns to 0 after a move or a "
                                       "cancel, rad/s", 1e-3, 3.0, "rad/s")
    locked_return_rate: float = setting(0.5, "Rate at which the tilt returns to 0 once /brakes/state "
                                         "confirms the arrived link locked (every brake holds), rad/s",
                                         1e-3, 3.0, "rad/s")
    escape_angle: float = setting(5.0 * DEG, "Starts closer than this to a gravity-free direction "
                                   "(sin th ~ 0, e.g. folded) begin with an escape phase, rad", 0.0, 0.5,
                                   "rad")
    slip_tolerance: float = setting(1.0 * DEG, "A locked joint that moves more than this during a move "
                                     "has a slipping brake: the move ends in the safe state, rad",
                                     0.1 * DEG, 0.5, "rad")
    stall_counts: float = setting(10.0, "Under a tilt of 0.3 of its limit or more the moving joint must leave its "
                                   "count before the model gives it this much travel (and 0.25 s): else its "
                                   "encoder is stuck or its brake holds, and the move ends in the safe state, counts", 2.0, 1000.0, "counts")
    azimuth_tolerance: float = setting(0.2 * DEG, "A turn of the azimuth has arrived within this (and "
                                        "below velocity_tolerance), rad", 1e-4, 0.1, "rad")
    command_rate: float = setting(50.0, "Repeat rate of the commands when joint_states stop, Hz",
                                   1.0, 1000.0, "Hz", read_only=True)
    law: str = setting("paper", "Law of a move whose goal names none: 'paper' (Roy and Asada's "
                        "(11)/(22)), 'precise' (one encoder count: docs/precision.md) or 'fast' "
                        "(docs/fast.md)", constraints="paper | precise | fast")
    # a calibration file: its A and alpha admit the goals ("" = the model's)
    calibration: str = setting("", "Calibration file (gravsnake identify): its A and alpha admit the "
                                "goals; '' = the description's")
    # Answer every joint_states sample with all three commands (a lock-stepped simulator waits
    # for each answer: the node sets it under use_sim_time, or from its read-only parameter of
    # this name). False: see Controller.on_joint_states.
    answer_every_sample: bool = True


class Setting(NamedTuple):
    """One ROS parameter of a node, from its settings dataclass's metadata (:func:`setting`)."""

    name: str
    description: str
    lo: float | None          # the range of a number (None: a string)
    hi: float | None
    unit: str                 # "" for a pure number or a string
    read_only: bool
    constraints: str          # a string's allowed values, for its descriptor


def parameters_of(cls) -> tuple[Setting, ...]:
    """Every ROS parameter of a settings dataclass, in its field order (the node declares them
    so); the defaults are the dataclass's. Fields made without :func:`setting` are not parameters."""
    return tuple(Setting(f.name, **f.metadata) for f in fields(cls) if f.metadata)


PARAMETERS = parameters_of(ControllerConfig)
# The numeric settings a running node takes: name, description, range, unit.
SETTINGS = tuple(s for s in PARAMETERS if s.lo is not None and not s.read_only)
_BY_NAME = {s.name: s for s in PARAMETERS}


def parameter_range(name: str, servo_reach: float) -> tuple[float, float]:
    """The range a numeric parameter's descriptor states: for a setting exactly what
    :func:`check_parameter` accepts. ``tilt_limit``'s top is the servo's reach (rad)."""
    s = _BY_NAME[name]
    return (s.lo, servo_reach) if name == "tilt_limit" else (s.lo, s.hi)


def check_parameter(desc, servo_reach: float, name: str, value) -> str | None:
    """Why a new value of a setting is refused (None: accepted).

    Parameters
    ----------
    desc : RobotDescription
        The arm (a calibration file must be one of it).
    servo_reach : float
        The tilt servo's reach, rad: the largest ``tilt_limit``.
    name, value
        The parameter and its new value.
    """
    if isinstance(value, float) and not math.isfinite(value):
        return f"Parameter '{name}' with the value {value} must be finite"
    if name == "k" and value < 1.0:
        return f"Parameter 'k' with the value {value} must be at least 1 (|sin tilt| <= 1/k)"
    if name == "law" and value not in LAWS:
        return f"Parameter 'law' with the value '{value}' must be one of {sorted(LAWS)}"
    if name == "calibration":
        try:
            model_for(desc, value)
        except CalibrationError as e:
            return f"Parameter 'calibration': {e}"
    if name in ("k1", "k2", "tilt_limit"):
        lo, hi = parameter_range(name, servo_reach)
        if not lo <= value <= hi and name == "tilt_limit":
            return (f"Parameter 'tilt_limit' with the value {value} rad ({value / DEG:.2f} deg) must "
                    f"be in (0, {hi:.4f}] rad: the tilt servo cannot reach beyond {hi / DEG:.2f} deg")
        if not lo <= value <= hi:
            return f"Parameter '{name}' with the value {value} must be in [{lo:g}, {hi:g}] (greater than 0)"
    if isinstance(value, (int, float)) and any(s.name == name for s in SETTINGS):
        lo, hi = parameter_range(name, servo_reach)
        if not lo <= value <= hi:
            return f"Parameter '{name}' with the value {value} must be in [{lo:g}, {hi:g}]"
    return None
