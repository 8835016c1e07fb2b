"""The round trip SYNC -> tilt command on the emulated CANopen bus against the same round trip
through the ROS-level sim (a printed report; exit 1 if the target is missed or a run fails;
not a test).

    .venv/bin/python bench/bench_canopen.py

Two runs, one after the other, each a DeployLink of joint_2 out of the fold to 35 deg in real
time. The window is the move, from the goal's first MOVE feedback to its LOCK. The controller
runs with ``answer_every_sample``: in real time it otherwise sends a tilt only where the drive's
extrapolation of the last one misses it (core/schedule.py), which would pass for unanswered
cycles.

(a) the bus: ``sim interface:=canopen`` (the plant behind the emulated devices), ``controller``,
    ``sequencer``, then ``hardware`` (autostart), started as test/test_canopen.py starts them, the
    bus's processes at nice -10; the arm homed (``/hardware/home``). A passive listener on the
    bench's udp_multicast group takes every SYNC (0x80) and every RPDO1 of the tilt drive
    (0x201) with the kernel's receive stamp. A cycle's round trip is its first RPDO1 after the
    SYNC minus the SYNC. A cycle is answered when that RPDO1 comes more than 0.3 ms before the
    next SYNC: the master sends a fallback RPDO1 (the last or a ramping setpoint) just before
    a SYNC when no setpoint came in the cycle, and that one is not the controller's answer.
(b) the ROS level: sim (realtime, folded), controller, sequencer; a client records the receive
    times of /joint_states (reliable) and /tilt/setpoint (best effort). A round trip is the
    receive time of the setpoint whose stamp is a joint_states' stamp minus that joint_states'.

Target: bus p99 <= 3x the ROS-level p99 + 1 ms. The bus's round trip holds the ROS level's
(hardware's joint_states -> controller -> tilt setpoint) and adds the CAN hops (SYNC -> the
devices' TPDOs -> the master, the master's RPDO1) and the pipe between the hardware node and
its bus process, both ways.

Limits: the bus does not say which SYNC a setpoint answers. A setpoint that comes after the
next SYNC goes out at once in the next cycle, so it passes for that cycle's answer (a short
round trip) while its own cycle counts unanswered; one within 0.3 ms before the next SYNC
counts as the fallback.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "test"))      # rostools: NodeProcess, Client, System, wait_until

DEG = math.pi / 180
TARGET = 35 * DEG
SYNC_ID = 0x80
TILT_RPDO1 = 0x200 + 1          # the tilt drive's node id (config/prototype.yaml)
FALLBACK_WINDOW = 0.3e-3        # s before a SYNC: an RPDO1 there is the master's fallback
# The bus's processes run above the others, as on a bench (docs/hardware.md, test_canopen.py).
BUS_NICE = -10
GOAL_TIMEOUT = 60.0


class RunFailed(Exception):
    """A run that could not measure (a goal refused or failed, a process that did not start)."""


@dataclass
class Stats:
    """Round trips of one run, s, and how many cycles they come from."""

    trips: np.ndarray
    cycles: int

    def p(self, q: float) -> float:
        return float(np.percentile(self.trips, q))

    @property
    def answered(self) -> float:
        return len(self.trips) / self.cycles


def bus_round_trips(frames: list[tuple[float, int]], t0: float, t1: float) -> Stats:
    """Round trips of the SYNC cycles that begin in [t0, t1] (wall time, s), from the frames
    (receive stamp, id) as heard."""
    syncs = np.array(sorted(t for t, i in frames if i == SYNC_ID and t0 <= t <= t1))
    rpdos = np.array(sorted(t for t, i in frames if i == TILT_RPDO1))
    trips = []
    for s, nxt in itertools.pairwise(syncs):
        k = np.searchsorted(rpdos, s, side="right")
        if k < len(rpdos) and rpdos[k] < nxt - FALLBACK_WINDOW:
            trips.append(rpdos[k] - s)
    if len(syncs) < 2:
        raise RunFailed(f"{len(syncs)} SYNCs heard during the move")
    return Stats(np.array(trips), len(syncs) - 1)


def ros_round_trips(js: list, sp: list, t0: float, t1: float) -> Stats:
    """Round trips of the joint_states received in [t0, t1] (monotonic, s), from the records
    (receive time, message) of /joint_states and /tilt/setpoint."""
    def ns(stamp):
        return stamp.sec * 10**9 + stamp.nanosec

    answers: dict[int, float] = {}
    for t, m in sp:
        answers.setdefault(ns(m.header.stamp), t)
    window = [(t, ns(m.header.stamp)) for t, m in js if t0 <= t <= t1]
    if not window:
        raise RunFailed("no joint_states during the move")
    trips = [answers[k] - t for t, k in window if k in answers]
    return Stats(np.array(trips), len(window))


class Listener:
    """A passive reader of the bench's bus in a thread of its own: (receive stamp, id) of every
    SYNC and tilt RPDO1. The stamps are the kernel's, so this process's own lag does not enter."""

    def __init__(self, channel: str):
        import can
        from gravsnake_control.hardware.link import bus_kwargs
        self.bus = can.Bus(**bus_kwargs("udp_multicast", channel))
        self.frames: list[tuple[float, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            msg = self.bus.recv(0.1)
            if msg is not None and msg.arbitration_id in (SYNC_ID, TILT_RPDO1):
                self.frames.append((msg.timestamp, msg.arbitration_id))

    def syncs(self) -> int:
        return sum(1 for _, i in self.frames[-1000:] if i == SYNC_ID)

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        self.bus.shutdown()


def _goal(client, ac, goal, what: str, fb: list | None = None):
    """Send ``goal``; its handle, or RunFailed naming ``what`` when it is refused."""
    gh = client.send_goal(ac, goal, feedback=fb)
    if not gh.accepted:
        raise RunFailed(f"{what}: goal refused")
    return gh


def _result(client, gh, what: str):
    """The goal's result, or RunFailed naming ``what`` when it is not a success."""
    _, res = client.result(gh, GOAL_TIMEOUT)
    if not res.success:
        raise RunFailed(f"{what}: {res.outcome.message}")
    return res


def _move(client, ac, clock) -> tuple[float, float]:
    """DeployLink joint_2 to the target; the move's window on ``clock``, s (its MOVE feedback
    to its LOCK, as seen here: within a poll of 2 ms)."""
    from gravsnake_interfaces.action import DeployLink
    from rostools import wait_until
    fb: list = []
    gh = _goal(client, ac, DeployLink.Goal(joint="joint_2", target=TARGET), "DeployLink", fb)
    wait_until(lambda: gh.status >= 4 or fb and fb[-1].phase == "MOVE", GOAL_TIMEOUT, "the move under way",
               poll=0.002)
    t0 = clock()
    wait_until(lambda: gh.status >= 4 or fb[-1].phase in ("LOCK", "VERIFY", "DONE", "SAFE"), GOAL_TIMEOUT,
               "the link locked", poll=0.002)
    t1 = clock()
    _result(client, gh, "DeployLink")
    return t0, t1


def run_bus(tmp: Path, channel: str) -> Stats:
    from gravsnake_interfaces.action import DeployLink, Home
    from rostools import Client, NodeProcess, wait_until

    procs: dict = {}
    client = listener = None
    try:
        procs["sim"] = NodeProcess("sim", {"interface": "canopen", "bus_channel": channel,
                                           "initial_configuration": "home", "seed": 3}, tmp,
                                   nice=BUS_NICE, env={"RMW_FASTRTPS_PUBLICATION_MODE": "ASYNCHRONOUS"})
        for exe in ("controller", "sequencer"):
            procs[exe] = NodeProcess(exe, {"robot_description": "prototype",
                                           **({"answer_every_sample": True} if exe == "controller" else {})}, tmp)
        # the hardware node last, once the others are up: their start-up is the one burst of CPU
        # that could hold the emulated devices' heartbeats past the consumer time
        for exe in ("controller", "sequencer"):
            wait_until(lambda: "ready" in procs[exe].output(), 60, f"the {exe} ready")
        wait_until(lambda: "emulated CANopen bench" in procs["sim"].output(), 60, "the bench's devices")
        procs["hardware"] = NodeProcess("hardware", {"bus_channel": channel, "autostart": True,
                                                     "robot_description": "prototype"}, tmp, nice=BUS_NICE)
        client = Client("bench_canopen_client")
        home = client.action_client(Home, "/hardware/home", timeout=30)
        wait_until(lambda: "active: SYNC" in procs["hardware"].output(), 30, "the hardware node active")
        _result(client, _goal(client, home, Home.Goal(), "homing"), "homing")
        link = client.action_client(DeployLink, "/sequencer/deploy_link", timeout=30)
        listener = Listener(channel)
        wait_until(lambda: listener.syncs() >= 10, 5, f"SYNCs heard on {channel}")
        print("bus: homed, listening", flush=True)
        t0, t1 = _move(client, link, time.time)     # the frames' stamps are wall time
    finally:
        if listener is not None:
            listener.close()
        if client is not None:
            client.close()
        bad = []
        # the bus's master before its devices: a device that goes first is a lost heartbeat
        for p in sorted(procs.values(), key=lambda p: p.name == "sim"):
            try:
                code = p.stop() if p.alive() else p.proc.returncode
            except AssertionError:      # did not stop on SIGINT: killed, and said so
                code = "none: killed"
            if code != 0 or "Traceback" in p.output():
                bad.append(f"{p.name} (exit {code}, {p.log_path})")
        if bad:
            print("bus: " + ", ".join(bad), flush=True)
    if bad:
        raise RunFailed("a process failed: " + ", ".join(bad))
    return bus_round_trips(listener.frames, t0, t1)


def run_ros(tmp: Path) -> Stats:
    from rostools import System

    s = None
    try:
        s = System(tmp, fast=False, controller_params={"answer_every_sample": True})   # realtime, folded
        print("ROS level: nodes up", flush=True)
        t0, t1 = _move(s.client, s.link, time.monotonic)    # the records' times are monotonic
        with s.client._lock:
            js, sp = list(s.client.records["/joint_states"]), list(s.client.records["/tilt/setpoint"])
        return ros_round_trips(js, sp, t0, t1)
    finally:
        if s is not None:
            s.close()


def main() -> int:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    reservation = None      # held until the end: dropped, it frees the id for another session
    if "ROS_DOMAIN_ID" not in os.environ:
        from domain_coordinator import domain_id
        reservation = domain_id()
        os.environ["ROS_DOMAIN_ID"] = str(reservation.__enter__())
    domain = int(os.environ["ROS_DOMAIN_ID"])
    channel = f"239.74.{domain % 250 + 1}.9"    # this bench's own group (the tests use .7)

    print(f"gravsnake CANopen bench (ROS_DOMAIN_ID={domain}, bus {channel}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}): DeployLink joint_2 fold -> {TARGET / DEG:g} deg, real time")
    tmp = Path(tempfile.mkdtemp(prefix="gravsnake-canopen-"))
    results: dict[str, Stats | None] = {}
    for name, run in (("bus", lambda: run_bus(tmp, channel)), ("ROS level", lambda: run_ros(tmp))):
        try:
            results[name] = run()
        except Exception as e:  # noqa: BLE001 - a failed run is a result; the other still runs
            print(f"{name} run FAILED: {type(e).__name__}: {e} (logs in {tmp})", flush=True)
            results[name] = None

    print(f"\nload {os.getloadavg()[0]:.1f} at the end (the bus's timing is the machine's: a loaded one "
          "stretches SYNC cycles and drops answers)")
    print(f"{'round trip':24s} {'cycles':>7s} {'answered':>9s} {'p50':>8s} {'p99':>8s} {'max':>8s}")
    for name, label in (("bus", "SYNC -> tilt RPDO1"), ("ROS level", "joint_states -> setpoint")):
        st = results[name]
        if st is None:
            print(f"{label:24s} {'FAILED':>7s}")
        elif len(st.trips) == 0:
            print(f"{label:24s} {st.cycles:7d} {0:8.1f}%")
        else:
            print(f"{label:24s} {st.cycles:7d} {100 * st.answered:8.1f}% {1e3 * st.p(50):6.2f}ms "
                  f"{1e3 * st.p(99):6.2f}ms {1e3 * st.trips.max():6.2f}ms")
    bus, ros = results["bus"], results["ROS level"]
    failed = [n for n, st in results.items() if st is None or len(st.trips) == 0]
    if failed:
        print(f"bench_canopen: FAILED: {', '.join(failed)} run")
        return 1
    bound = 3 * ros.p(99) + 1e-3
    ok = bus.p(99) <= bound
    print(f"target: bus p99 {1e3 * bus.p(99):.2f} ms <= 3 x {1e3 * ros.p(99):.2f} + 1 = {1e3 * bound:.2f} ms"
          f" {'' if ok else 'MISSED'}")
    print(f"bench_canopen: {'all targets met' if ok else 'MISSED: bus p99'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
