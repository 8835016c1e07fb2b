"""gravsnake_control.errors without ROS: the outcome codes are the Outcome message's constants.

The message definition is read as text, so a code added on either side (the .msg file or
:class:`~gravsnake_control.errors.OutcomeCode`) without the other fails here.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from gravsnake_control.errors import GoalRejected, OutcomeCode

OUTCOME_MSG = Path(__file__).resolve().parent.parent / "gravsnake_interfaces" / "msg" / "Outcome.msg"
CONSTANT = re.compile(r"^\s*int32\s+([A-Z][A-Z0-9_]*)\s*=\s*(-?\d+)\s*(#.*)?$")


def msg_constants() -> dict[str, int]:
    """The ``int32 NAME = value`` constants of Outcome.msg, in file order."""
    out = {}
    for line in OUTCOME_MSG.read_text().splitlines():
        m = CONSTANT.match(line)
        if m:
            assert m.group(1) not in out, f"{m.group(1)} is defined twice in {OUTCOME_MSG.name}"
            out[m.group(1)] = int(m.group(2))
    return out


def test_the_message_has_constants():
    consts = msg_constants()
    assert consts.get("SUCCESSFUL") == 0 and len(consts) > 1, consts


def test_every_message_constant_is_an_outcome_code():
    for name, value in msg_constants().items():
        assert name in OutcomeCode.__members__, f"Outcome.msg has {name} = {value}; OutcomeCode lacks it"
        assert OutcomeCode[name] == value, f"{name}: Outcome.msg {value}, OutcomeCode {int(OutcomeCode[name])}"


def test_every_outcome_code_is_a_message_constant():
    consts = msg_constants()
    for code in OutcomeCode:
        assert code.name in consts, f"OutcomeCode has {code.name} = {int(code)}; Outcome.msg lacks it"
        assert consts[code.name] == code.value


def test_goal_rejected_carries_its_code():
    e = GoalRejected(-11, "too much tilt")
    assert e.code is OutcomeCode.TILT_LIMIT and str(e) == "too much tilt"
    assert isinstance(e, ValueError)
    with pytest.raises(ValueError):
        GoalRejected(-3, "no such code")
