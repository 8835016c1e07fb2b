"""The writers watch: is the controller the only node that writes the actuator topics?

Pure Python (no rclpy). The node's graph watch hands it, at 2 Hz, the nodes that publish each
actuator topic; :class:`WritersWatch` says who else writes them, and the controller
(:meth:`gravsnake_control.core.controller.Controller.check_writers`) reacts: the safe state, and
no release while it lasts.
"""

from __future__ import annotations


class WritersWatch:
    """Who, besides the controller, writes the actuator topics.

    Writers are distinct node names (a restarted controller is not a second writer), so a rogue
    that takes the controller's own name is not seen (that needs SROS2).

    Parameters
    ----------
    log : logging.Logger-like
        Gets an ``error`` line when another writer appears and an ``info`` line when the last
        one is gone.
    """

    def __init__(self, log):
        self.log = log
        self.problem = ""            # who else writes the actuator topics ("" when nobody)

    def update(self, writers: dict[str, list[str]], own_name: str) -> str:
        """Take the graph's writers: ``writers`` has, per topic, the distinct names of the nodes
        that publish it; every one other than ``own_name`` is another writer. Returns (and
        keeps, as :attr:`problem`) who else writes what, or ""."""
        others = {t: [n for n in names if n != own_name] for t, names in writers.items()}
        problem = "; ".join(f"{', '.join(o)} also publish{'es' if len(o) == 1 else ''} {t}"
                            for t, o in others.items() if o)
        if problem != self.problem:
            if problem:
                self.log.error(f"another writer of the actuator commands: {problem}")
            else:
                self.log.info(f"the controller ({own_name}) is again the only writer of the actuator commands")
            self.problem = problem
        return problem
