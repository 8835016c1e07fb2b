"""The faults a campaign injects into one closed-loop run: on the plant, or on the joint_states path.

Brake faults and sensor noise are the plant's own (:class:`gravsnake_sim.plant.Faults`); the
others act between the plant and the controller through :attr:`ClosedLoop.link
<gravsnake_sim.closed_loop.ClosedLoop>` (:class:`FaultLink`): samples withheld (an encoder
dropout), lost or delayed, an encoder that sticks or loses counts, a controller that stops
answering. A fault's times are from the move's first sample (``t0``); its random draws (which
samples are lost) come from the task's plant seed, so a run repeats exactly.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

LINK_KINDS = ("samples_withheld", "samples_lost", "samples_delayed", "encoder_sticks", "encoder_loses_counts",
              "controller_stops")


class FaultLink:
    """A joint_states path with one fault (:attr:`ClosedLoop.link`'s interface).

    Parameters
    ----------
    fault : dict
        A checked fault of the spec (``kind`` and its parameters, times in s).
    joint_index : int
        Index (in the description's joints) of the encoder that ``encoder_*`` faults act on.
    resolution : float
        The encoder's count, rad.
    seed : int
        Seed of the lost samples.
    """

    def __init__(self, fault: dict, joint_index: int, resolution: float, seed: int):
        self.fault, self.kind = fault, fault["kind"]
        self.idx, self.res = joint_index, resolution
        self.t0 = 0.0                      # the move's first sample, plant time (set by the run)
        self.rng = np.random.default_rng(seed)
        self.queue: deque = deque()        # delayed samples: (due, t, positions, velocities)
        self.stuck = None                  # the frozen reading of a stuck encoder
        self.onset = math.nan              # plant time the fault first acted

    def _began(self, t: float) -> bool:
        at = self.fault.get("at_s", 0.0)
        if t - self.t0 >= at:
            if math.isnan(self.onset):
                self.onset = self.t0 + at
            return True
        return False

    def answering(self, t: float) -> bool:
        """False once a ``controller_stops`` fault has begun: the controller takes no sample,
        sends no command and runs no timer."""
        return not (self.kind == "controller_stops" and self._began(t))

    def deliver(self, t: float, positions, velocities) -> list:
        """The samples that reach the controller at plant time ``t``: ``[(t_sample, pos, vel)]``."""
        kind, f = self.kind, self.fault
        if kind == "samples_withheld":
            if self._began(t) and t - self.t0 < f["at_s"] + f["for_s"]:
                return []
        elif kind == "samples_lost":
            self._began(t)
            if self.rng.random() < f["fraction"]:
                return []
        elif kind == "samples_delayed":
            self._began(t)
            self.queue.append((t + f["delay_s"] - 1e-9, t, positions, velocities))
            out = []
            while self.queue and self.queue[0][0] <= t:
                out.append(self.queue.popleft()[1:])
            return out
        elif kind == "encoder_sticks" and self._began(t):
            if self.stuck is None:
                self.stuck = float(positions[self.idx])
            positions = np.array(positions, float)
            velocities = np.array(velocities, float)
            positions[self.idx], velocities[self.idx] = self.stuck, 0.0
        elif kind == "encoder_loses_counts" and self._began(t):
            positions = np.array(positions, float)
            positions[self.idx] -= f["counts"] * self.res
        return [(t, positions, velocities)]


def plant_faults(fault: dict | None, friction: float, noise: float):
    """The plant's :class:`~gravsnake_sim.plant.Faults` for a task: its friction and noise, and a
    brake fault or a noise fault of the spec."""
    from gravsnake_sim.plant import Faults
    out = Faults(friction_scale=friction, encoder_noise=noise)
    kind = fault["kind"] if fault else ""
    if kind == "brake_fails_release":
        out.brake_fails_release = {fault["joint"]}
    elif kind == "brake_fails_engage":
        out.brake_fails_engage = {fault["joint"]}
    elif kind == "brake_slips":
        out.holding_scale = {fault["joint"]: fault["holding_scale"]}
    elif kind == "sensor_noise":
        out.encoder_noise = fault["counts"]
    return out
