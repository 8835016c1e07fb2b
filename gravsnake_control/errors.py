"""How a goal or a request ends: the outcome codes and the one exception for a refused goal.

Pure Python (no rclpy). The codes are the constants of ``gravsnake_interfaces/msg/Outcome``
(a test checks that they agree), so a result can carry them as they are.
"""

from __future__ import annotations

from enum import IntEnum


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
    INTERNAL_ERROR = -99


class GoalRejected(ValueError):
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
