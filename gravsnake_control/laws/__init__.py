"""The control laws, pure Python: the paper's desired tilt (11) and (22) (``law.py``), V and the
Lyapunov certificate (``lyapunov.py``), admission and the paper law's move (``move.py``), the
precise law (``precise.py``) and the fast law (``fast.py``), and below, the one registry of laws.
Imports the robot layer and the base modules, nothing above (no simulator, no ROS).
"""

from gravsnake_control.laws.fast import FastLinkMove
from gravsnake_control.laws.move import LinkMove
from gravsnake_control.laws.precise import PreciseLinkMove

#: The laws a goal can name (``MoveLink.law``, ``DeployLink.law``, the ``law`` parameters): the
#: move class that runs each. A new law is a move class and a line here (docs/architecture.md).
LAWS = {
    "paper": LinkMove,          # the paper's (11)/(22), its own rest detection
    "precise": PreciseLinkMove,  # (11)/(22), a certified ladder, then a stick-slip approach to one count
    "fast": FastLinkMove,       # bang-bang on the braking curve, near the minimum time (laws/bound.py)
}


def move_class(name: str):
    """The move class of a law name (a key of :data:`LAWS`).

    Raises
    ------
    ValueError
        If ``name`` is not a law; the message lists the laws.
    """
    try:
        return LAWS[name]
    except KeyError:
        raise ValueError(f"law {name!r} is not one of {sorted(LAWS)}") from None
