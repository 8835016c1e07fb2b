"""Every exception of gravsnake and the codes they carry, in one module.

Pure Python (no rclpy, nothing of ours), so every layer may raise them. All derive from
:class:`GravsnakeError`, and each also from the built-in of its kind (``ValueError`` for bad
input, ``RuntimeError`` for a failure while running), which callers may catch instead. The ``OutcomeCode`` values are the constants of
``gravsnake_interfaces/msg/Outcome`` (a test checks that they agree), so a result carries them as
they are. The modules that raise an error import it from here and re-export it.
"""

from __future__ import annotations

from enum import Enum, IntEnum


class OutcomeCode(IntEnum):
    """The ``code`` of an ``Outcome`` message: 0 is success, the rest name what went wrong."""

    SUCCESSFUL = 0
    INVALID_GOAL = -1
    INVALID_JOINTS = -2
    GOAL_TOLERANCE_VIOLATED = -5
    NOT_CERTIFIED = -10
    TILT_LIMIT = -11
    BUSY = -12
    STALE_JOINT_STATES = -13
    CANCELED = -14
    TIMEOUT = -15
    BRAKE_FAULT = -16
    NOT_READY = -17
    NOT_SAFE = -18
    HARDWARE_FAULT = -19
    INTERNAL_ERROR = -99


class ReachCode(str, Enum):
    """Why a work point or a move is refused."""

    INVALID = "INVALID"                  # a non-finite or malformed request
    DOES_NOT_FIT = "DOES_NOT_FIT"        # the arm's height band (with the sag) meets a skin
    OUTSIDE_BOX = "OUTSIDE_BOX"          # the point is not inside the box
    IN_OBSTACLE = "IN_OBSTACLE"          # the point is inside an obstacle at the arm's height
    BEYOND_REACH = "BEYOND_REACH"        # no configuration of the arm puts the tool there
    START_BLOCKED = "START_BLOCKED"      # the current configuration already meets a wall
    BLOCKED = "BLOCKED"                  # every configuration / ordering of moves collides
    NOT_ADMISSIBLE = "NOT_ADMISSIBLE"    # the controller would refuse every passive move needed

    def __str__(self) -> str:
        return self.value


class GravsnakeError(Exception):
    """The base of every gravsnake exception: ``except GravsnakeError`` catches them all."""


# ------------------------------------------------------------------ bad input: nothing moved
class GoalRejected(GravsnakeError, ValueError):
    """A goal that must not start: nothing has moved.

    Parameters
    ----------
    code : OutcomeCode
        Why, for a program.
    message : str
        Why, for a person: what was wrong and what to do.
    """

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = OutcomeCode(code)


class DescriptionError(GravsnakeError, ValueError):
    """A robot description is missing a field or holds an impossible value."""


class WingBoxError(DescriptionError):
    """A wing-box file is missing a key or holds an impossible value (the message names it)."""


class CalibrationError(GravsnakeError, ValueError):
    """A calibration file is wrong; the message names the file and the field."""


class GainError(GravsnakeError, ValueError):
    """A gain is out of its admissible range.

    Attributes
    ----------
    name : str
        The parameter's name (``'k'``, ``'k1'``, ``'k2'`` or ``'tf1'``).
    value : float
        The rejected value.
    reason : str
        The full message, for example
        ``"Parameter 'k' with the value 0.5 must be at least 1"``.
    """

    def __init__(self, name: str, value: float, requirement: str):
        self.name = name
        self.value = value
        self.reason = f"Parameter '{name}' with the value {value!r} {requirement}"
        super().__init__(self.reason)


class ReachRefused(GravsnakeError, ValueError):
    """A work point or a move that is refused: no plan, nothing moves.

    Attributes
    ----------
    code : ReachCode
    reason : str
        For a person: what is wrong, naming the wall, the link or the joint.
    link, obstacle : str
        The link and the wall/obstacle of a collision ('' otherwise).
    """

    def __init__(self, code: ReachCode, reason: str, link: str = "", obstacle: str = ""):
        super().__init__(f"{code.value}: {reason}")
        self.code, self.reason, self.link, self.obstacle = ReachCode(code), reason, link, obstacle


class Collision(ReachRefused):
    """A move (or a configuration) that would bring a link within the margin of a wall/obstacle.

    Attributes
    ----------
    distance : float
        The link's clearance to the wall or obstacle, m (under the margin).
    move : int
        The index of the move in its list (-1: a configuration).
    """

    def __init__(self, reason: str, link: str, obstacle: str, distance: float, move: int = -1):
        super().__init__(ReachCode.BLOCKED, reason, link, obstacle)
        self.distance, self.move = distance, move


class PlantInputError(GravsnakeError, ValueError):
    """A command or constructor argument was rejected; the plant was left unchanged."""


# ------------------------------------------------------------------ failures while running
class RecorderError(GravsnakeError, RuntimeError):
    """A message type's definition cannot be found, or a file cannot be written."""


class StepFailed(GravsnakeError, RuntimeError):
    """A step of the demo failed; the message says what and why."""


class BusError(GravsnakeError, RuntimeError):
    """A CANopen device refused, failed or is missing; ``device`` and ``obj`` name where."""

    def __init__(self, device: str, obj: str, text: str):
        super().__init__(f"{device}: {obj}: {text}" if obj else f"{device}: {text}")
        self.device, self.obj, self.text = device, obj, text


class SpecError(GravsnakeError, ValueError):
    """A campaign spec (config/campaigns/*.yaml) is malformed; the message names the field."""
