"""The CANopen master in a process of its own, behind the same calls as :class:`Master`.

A ROS publish can hold the GIL while DDS blocks on a slow reliable reader (hundreds of ms,
seen on this project's bench): in the node's process that would stop the heartbeat and the
SYNC, and the devices would take their error reaction. In a process of its own the bus keeps
its timing whatever ROS does; the node's process only relays. A setpoint that a stalled node
relays late is one the master treats as stale (tilt to 0, brakes engaged), as ever.

The bus process dies with the node (``PR_SET_PDEATHSIG``, and the end of its pipe): when the
node is killed the heartbeat stops, and the devices' own reaction is what makes the arm safe.
"""

from __future__ import annotations

import ctypes
import gc
import itertools
import multiprocessing
import os
import queue
import signal
import sys
import threading
from pathlib import Path
from typing import Callable

from gravsnake_control.errors import BusError
from gravsnake_control.hardware.master import Fault, Sample

CALL_TIMEOUT = 30.0      # s: the longest call (deactivate's steps, a homing) answers well within it
MAX_QUEUED_SAMPLES = 50  # samples (0.1 s) waiting for a node that lags, before the newest are dropped


def _die_with_parent() -> None:
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)   # PR_SET_PDEATHSIG
    except OSError:     # not Linux: the pipe's end still stops the process
        pass


def settle_heap() -> None:
    """Collect once and freeze what is left (the imports, the object dictionaries): a later full
    collection then walks only what the cycle allocates, not a pause of tens of ms mid-cycle.
    And hand the GIL on every 0.5 ms, not 5: a bus process's threads (frames in, the SYNC
    cycle, events out) each wait for it, and a SYNC held 5 ms a hop misses its period."""
    gc.collect()
    gc.freeze()
    sys.setswitchinterval(0.0005)


def end_process(proc, ask_to_stop: Callable[[], None], wait: float = 5.0) -> None:
    """Ask a child process to stop, give it ``wait`` s, then kill it (the bus and the bench)."""
    if proc.is_alive():
        try:
            ask_to_stop()
        except (BusError, OSError):      # it is already gone, or will not answer: kill it
            pass
        proc.join(wait)
    if proc.is_alive():
        proc.kill()


def _serve(description: str, interface: str, channel: str, eds_dir: str, commands, events) -> None:
    """The bus process: a Master whose callbacks go out as events; setpoints applied as they
    come, calls answered in order on a thread of their own (a homing or a deactivation takes a
    second; the setpoints behind it must not wait)."""
    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)       # the node decides when the bus stops
    from gravsnake_control.hardware.master import Master
    from gravsnake_control.robot.description import load_description
    outbox: queue.Queue = queue.Queue()

    def send(*event) -> None:
        # never blocks the bus's threads; a sample is dropped while the node lags (superseded
        # 2 ms later), nothing else is
        if event[0] == "sample" and outbox.qsize() > MAX_QUEUED_SAMPLES:
            return
        outbox.put(event)

    def sender() -> None:
        while True:
            event = outbox.get()
            try:
                events.send(event)
            except (BrokenPipeError, OSError):
                os._exit(0)
    threading.Thread(target=sender, name="bus-events", daemon=True).start()
    master = Master(load_description(description), interface, channel, Path(eds_dir),
                    log=lambda text: send("log", text))
    master.on_sample = lambda s: send("sample", s)
    master.on_brakes = lambda b: send("brakes", b)
    master.on_fault = lambda f: send("fault", f, master.homed)
    calls: queue.Queue = queue.Queue()
    settle_heap()

    def worker() -> None:
        while True:
            call_id, name, args = calls.get()
            try:
                if name == "home":
                    value = master.home(lambda phase: send("phase", call_id, phase))
                else:
                    value = getattr(master, name)(*args)
                send("result", call_id, value, None, master.homed, master.active)
            except BusError as e:
                send("result", call_id, None, (e.device, e.obj, e.text), master.homed, master.active)
            except Exception as e:   # noqa: BLE001 - answered as a bus error: the node must hear of it
                send("result", call_id, None, ("bus process", "", f"{type(e).__name__}: {e}"),
                     master.homed, master.active)
    threading.Thread(target=worker, name="bus-calls", daemon=True).start()
    while True:
        try:
            call_id, name, args = commands.recv()
        except (EOFError, OSError):     # the node is gone: stop at once, heartbeat and all
            os._exit(0)
        if name in ("set_tilt", "set_azimuth", "set_brakes"):
            getattr(master, name)(*args)
        else:
            calls.put((call_id, name, args))


class MasterProcess:
    """:class:`Master`'s calls, callbacks and state, the master itself in a child process."""

    def __init__(self, description: str, interface: str, channel: str, eds_dir: Path,
                 log: Callable[[str], None] | None = None):
        self.log = log or (lambda text: None)
        self.interface, self.channel = interface, channel
        self.on_sample: Callable[[Sample], None] = lambda s: None
        self.on_brakes: Callable[[dict], None] = lambda b: None
        self.on_fault: Callable[[Fault], None] = lambda f: None
        self.homed = self.active = False
        self.fault: Fault | None = None
        ctx = multiprocessing.get_context("spawn")       # nothing of rclpy's state in the child
        self._commands, child_commands = ctx.Pipe()
        events, child_events = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_serve, args=(description, interface, channel, str(eds_dir),
                                                      child_commands, child_events),
                                 name="gravsnake-bus", daemon=True)
        self._proc.start()
        child_commands.close()
        child_events.close()
        self._events = events
        self._ids = itertools.count(1)
        self._send_lock = threading.Lock()
        self._waiting: dict[int, list] = {}
        self._feedback: dict[int, Callable[[str], None]] = {}
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, name="gravsnake-bus-events", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                event = self._events.recv()
            except (EOFError, OSError):
                with self._cond:
                    self._closed = True
                    self._cond.notify_all()
                return
            kind = event[0]
            if kind == "sample":
                self.on_sample(event[1])
            elif kind == "brakes":
                self.on_brakes(event[1])
            elif kind == "fault":
                self.fault, self.homed = event[1], event[2]
                self.on_fault(event[1])
            elif kind == "log":
                self.log(event[1])
            elif kind == "phase":
                self._feedback.get(event[1], lambda p: None)(event[2])
            elif kind == "result":
                _, call_id, value, error, homed, active = event
                with self._cond:
                    self.homed, self.active = homed, active
                    self._waiting[call_id] = [value, error]
                    self._cond.notify_all()

    _closed = False

    def _call(self, name: str, *args, feedback=None):
        call_id = next(self._ids)
        if feedback is not None:
            self._feedback[call_id] = feedback
        with self._send_lock:
            self._commands.send((call_id, name, args))
        with self._cond:
            if not self._cond.wait_for(lambda: call_id in self._waiting or self._closed, CALL_TIMEOUT):
                raise BusError("bus process", name, f"no answer within {CALL_TIMEOUT:g} s")
            if call_id not in self._waiting:
                raise BusError("bus process", name, "the bus process ended")
            value, error = self._waiting.pop(call_id)
        self._feedback.pop(call_id, None)
        if error is not None:
            raise BusError(*error)
        return value

    def _tell(self, name: str, *args) -> None:
        try:
            with self._send_lock:
                self._commands.send((0, name, args))
        except (BrokenPipeError, OSError):
            pass      # the bus process is gone; the devices' own reaction holds

    # the Master's calls
    def configure(self) -> None:
        self._call("configure")

    def activate(self) -> None:
        self.fault = None
        self._call("activate")

    def deactivate(self) -> list[str]:
        return self._call("deactivate")

    def home(self, feedback: Callable[[str], None] = lambda phase: None) -> Sample:
        return self._call("home", feedback=feedback)

    def close(self) -> None:
        """The master's close (deactivation if active, then the bus closed), then the process ends."""
        def ask() -> None:
            try:
                self._call("close")
            finally:
                self._commands.close()      # its end of the pipe: the process exits
        end_process(self._proc, ask)

    def set_tilt(self, position: float, velocity: float, acceleration: float = 0.0) -> None:
        self._tell("set_tilt", position, velocity, acceleration)

    def set_azimuth(self, position: float, velocity: float, hold: bool) -> None:
        self._tell("set_azimuth", position, velocity, hold)

    def set_brakes(self, engaged: dict, keepalive: bool = True) -> None:
        self._tell("set_brakes", engaged, keepalive)
