"""The emulated bench without ROS: a plant behind its CANopen devices, stepped in real time.

:class:`BenchRunner` steps them on a thread, in the process that also holds the master (the
core tests of the hardware layer); :class:`BenchProcess` runs them in a process of their own
for ``sim interface:=canopen``, which only relays the truth and the injected faults.
"""

from __future__ import annotations

import os
import threading
import time

from gravsnake_sim.canopen_devices import SYNC_LATE, Bench, apply, view_of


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


# ------------------------------------------------------------------ the bench in its own process
TRUTH_PERIOD = 0.01          # s between two truth samples sent to the sim node


def _serve(description: str, dynamics: str, dt: float, steps: int, q0: list, seed: int, interface: str,
           channel: str, homed: bool, commands, events) -> None:
    """The bench process: plant and devices in real time; truth out, injected faults in."""
    import random
    import signal
    from gravsnake_control.hardware.eds import eds_dir
    from gravsnake_control.hardware.link import open_bus
    from gravsnake_control.hardware.process import _die_with_parent, settle_heap
    from gravsnake_control.robot.description import load_description
    from gravsnake_sim.plants import make_plant
    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)       # the sim node decides when the bench stops
    desc = load_description(description)
    plant = make_plant(dynamics, desc, dt, q0, seed)
    bench = Bench(desc, open_bus(interface, channel), eds_dir(), seed=seed)
    if homed:
        bench.set_homed(random.SystemRandom().randrange(1, 2**32))
    rng, drop = random.Random(seed), [0.0]
    send_frame = bench.network.send_message
    settle_heap()

    def lossy_send(can_id, data, remote=False):
        if drop[0] > 0.0 and rng.random() < drop[0]:
            return
        send_frame(can_id, data, remote)
    bench.network.send_message = lossy_send
    period = steps * dt
    nxt = next_truth = time.monotonic()
    late_said = 0
    while True:
        while commands.poll(0):
            try:
                cmd = commands.recv()
            except (EOFError, OSError):
                os._exit(0)
            if cmd[0] == "stop":
                bench.close()
                os._exit(0)
            try:
                _inject(bench, desc, drop, *cmd[1:])
            except Exception as e:   # noqa: BLE001 - reported, the bench goes on
                events.send(("problem", f"cannot inject {cmd[1]} = {cmd[2]!r}: {e}"))
        out = bench.tick(view_of(plant))
        for problem in apply(plant, out):
            events.send(("problem", problem))
        plant.step(steps)
        now = time.monotonic()
        if now >= next_truth:
            next_truth = now + TRUTH_PERIOD
            late = sum(d.late_syncs for d in bench.devices.values())
            if late > late_said:
                events.send(("problem", f"{late - late_said} SYNC answer(s) left out: read over "
                                        f"{SYNC_LATE * 1e3:.0f} ms late (the machine stalled)"))
                late_said = late
            states = {name: (d.nmt_state, getattr(d, "state", "")) for name, d in bench.devices.items()}
            try:
                events.send(("truth", list(plant.positions), list(plant.velocities), plant.azimuth,
                             plant.azimuth_velocity, plant.brake_state(), plant.diagnostics(), states))
            except (BrokenPipeError, OSError):
                os._exit(0)
        nxt += period
        left = nxt - time.monotonic()
        if left > 0:
            time.sleep(left)
        elif left < -0.1:
            events.send(("problem", f"real time: {-left * 1e3:.0f} ms behind (the machine stalled)"))
            nxt = time.monotonic()


def _inject(bench: Bench, desc, drop: list, name: str, value) -> None:
    devices = bench.devices
    if name == "fault_can_drop_rate":
        drop[0] = float(value)
    elif value in ("", None):
        return
    elif name == "fault_heartbeat_stop":
        devices[value].stop_heartbeat()
    elif name == "fault_reboot":
        devices[value].boot()
    elif name == "fault_emcy":
        dev, _, code = value.partition(":")
        d = devices[dev]
        d.fault(int(code, 0)) if hasattr(d, "fault") else d.emcy(int(code, 0))
    elif name == "fault_lost_counts":
        dev, _, n = value.partition(":")
        devices[dev].lose_counts(int(n, 0))
    elif name == "fault_stuck_valve":
        devices[desc.canopen.io.name].stuck.add(value)


class BenchProcess:
    """The emulated bench (plant and devices) in a process of its own: no rclpy beside it, so a
    ROS publish that blocks in the sim node cannot stop the devices' heartbeats, as real
    devices do not stop when a PC stalls. The newest truth sample is ``truth``."""

    def __init__(self, description: str, dynamics: str, dt: float, steps: int, q0, seed: int,
                 interface: str, channel: str, homed: bool = False, on_problem=lambda text: None):
        import multiprocessing
        ctx = multiprocessing.get_context("spawn")
        child_commands, self._commands = ctx.Pipe(duplex=False)      # (receiving end, sending end)
        events, child_events = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_serve, name="gravsnake-bench", daemon=True,
                                 args=(description, dynamics, dt, steps, [float(x) for x in q0], seed,
                                       interface, channel, homed, child_commands, child_events))
        self._proc.start()
        child_commands.close()
        child_events.close()
        self._events = events
        self.truth = None
        self.truth_count = 0
        self.on_problem = on_problem
        self._reader = threading.Thread(target=self._read, name="bench-events", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                event = self._events.recv()
            except (EOFError, OSError):
                return
            if event[0] == "truth":
                self.truth = event[1:]
                self.truth_count += 1
            else:
                self.on_problem(event[1])

    @property
    def alive(self) -> bool:
        return self._proc.is_alive()

    def inject(self, name: str, value) -> None:
        self._commands.send(("inject", name, value))

    def close(self) -> None:
        from gravsnake_control.hardware.process import end_process
        end_process(self._proc, lambda: self._commands.send(("stop",)))
