"""The emulated bench without ROS: a plant behind its CANopen devices, stepped in real time
on a thread of its own (the core tests of the hardware layer, ``bench/bench_canopen.py``).

``sim interface:=canopen`` runs the same devices from its own loop; this runner is for one
process that also holds the master.
"""

from __future__ import annotations

import threading
import time

from gravsnake_sim.canopen_devices import Bench, apply, view_of


class BenchRunner:
    """Step ``plant`` every ``plant.dt`` of wall time, the devices of ``bench`` around it."""

    def __init__(self, plant, bench: Bench):
        self.plant, self.bench = plant, bench
        self.problems: list[str] = []
        self.lock = threading.Lock()          # held while a step runs: read the plant under it
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-plant", daemon=True)

    def __enter__(self) -> "BenchRunner":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _run(self) -> None:
        dt = self.plant.dt
        nxt = time.monotonic()
        while not self._stop.is_set():
            with self.lock:
                out = self.bench.tick(view_of(self.plant))
                self.problems += apply(self.plant, out)
                self.plant.step(1)
            nxt += dt
            left = nxt - time.monotonic()
            if left > 0:
                time.sleep(left)
            elif left < -0.1:
                nxt = time.monotonic()      # a stalled machine: no catch-up burst

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self.bench.close()
