"""The CANopen master of the arm: configure, activate, the cyclic exchange, faults, homing.

Pure Python over ``python-can`` and ``canopen`` (no ROS): ``ros/hardware_node.py`` maps its
lifecycle transitions onto :meth:`Master.configure`, :meth:`Master.activate`,
:meth:`Master.deactivate` and :meth:`Master.close`, its topics onto :meth:`Master.set_tilt`,
:meth:`Master.set_azimuth`, :meth:`Master.set_brakes` and the ``on_sample``, ``on_brakes``
and ``on_fault`` callbacks. Objects and PDOs: :mod:`gravsnake_control.hardware.objects`;
the bring-up and the safety chain: ``docs/hardware.md``.

Threads: a SYNC thread sends each cycle's outputs not yet sent and the SYNC; the network's
notifier thread decodes the devices' PDOs, heartbeats and EMCYs and calls back from there.
One lock guards the outputs and the cycle's inputs.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import canopen

from gravsnake_control.errors import BusError
from gravsnake_control.hardware import objects as od
from gravsnake_control.hardware.eds import FILES
from gravsnake_control.hardware.link import open_bus
from gravsnake_control.hardware.objects import STATE_TIMEOUT
from gravsnake_control.robot.bus import CanDevice
from gravsnake_control.robot.description import RobotDescription

SDO_TIMEOUT = 0.3            # s: an SDO answer slower than this is a missing device
TILT_RETURN_SPEED = 0.05     # rad/s of the tilt's ramp to 0 (1.5 deg in 0.5 s)
BRAKE_MARGIN = 0.03          # s beyond a brake's delay before its pressure switch must agree
STALL = 0.05                 # s between two cycles that means this process stalled


@dataclass
class Fault:
    """What went wrong, on which device, with its code (0 when the bus gives none)."""

    device: str
    code: int
    text: str

    def __str__(self) -> str:
        code = f" (error code 0x{self.code:04X})" if self.code else ""
        return f"{self.device}{code}: {self.text}"


@dataclass
class Sample:
    """One SYNC's inputs: every joint (tilt first), then the azimuth; rad, rad/s; the brakes
    as the pressure switches read them (True = engaged)."""

    stamp_ns: int
    positions: list[float]
    velocities: list[float]
    brakes: dict[str, bool] = field(default_factory=dict)


def sample_of(desc: RobotDescription, inputs: dict[str, tuple], stamp_ns: int) -> Sample:
    """The joints, the azimuth and the brakes of one set of TPDO1 ``inputs`` (by device name)."""
    joints = desc.joint_names + [desc.azimuth.joint]
    pos, vel = [0.0] * len(joints), [0.0] * len(joints)
    brakes = {}
    for dev in desc.canopen.devices:
        values = inputs.get(dev.name)
        if values is None:
            continue
        if dev.kind == "io":
            bits = values[0]
            brakes = {j: not bits >> b & 1 for b, j in enumerate(dev.brakes)}
            continue
        counts, speed = values
        if dev.kind == "encoder" and counts >= 2**31:
            counts -= 2**32               # u32 position value: counts below 0 wrap
        k = joints.index(dev.joint)
        pos[k] = od.angle_of(dev, counts)
        vel[k] = dev.direction * speed * dev.radians_per_count
    return Sample(stamp_ns, pos, vel, brakes)


def followed(setpoint: tuple, age: float, desc: RobotDescription) -> tuple[float, float]:
    """The tilt drive's target (rad, rad/s) ``age`` s after the controller's ``setpoint`` came
    (:meth:`~gravsnake_control.robot.description.Servo.follow`), within the tilt's limits: the
    controller sends a setpoint only when this would miss it."""
    p, v, _ = desc.servo.follow(setpoint, age)
    tilt = desc.links[0]
    if not tilt.lower < p < tilt.upper:
        return min(max(p, tilt.lower), tilt.upper), 0.0
    return p, v


class Master:
    """The hardware node's bus: devices of ``desc.canopen`` on ``interface``/``channel``."""

    def __init__(self, desc: RobotDescription, interface: str, channel: str, eds_dir: Path,
                 log: Callable[[str], None] | None = None, clock=time.monotonic, wall_ns=time.time_ns):
        if desc.canopen is None:
            raise BusError(desc.name, "", "the description has no 'canopen:' section")
        self.desc, self.bus_spec = desc, desc.canopen
        self.interface, self.channel = interface, channel or desc.canopen.channel
        self.eds_dir = eds_dir
        self.log = log or (lambda text: None)
        self.clock, self.wall_ns = clock, wall_ns
        self.on_sample: Callable[[Sample], None] = lambda s: None
        self.on_brakes: Callable[[dict], None] = lambda b: None
        self.on_fault: Callable[[Fault], None] = lambda f: None
        self.network: canopen.Network | None = None
        self.nodes: dict[str, canopen.RemoteNode] = {}
        self.lock = threading.RLock()
        self.homed = False
        self.active = False
        self.fault: Fault | None = None
        self.sync_times: list[float] = []     # monotonic send time of each SYNC (bench)
        self._sync_thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._heartbeat_task = None
        self._period = 1.0 / self.bus_spec.sync_rate
        self._reset_cycle_state()

    # ---------------------------------------------------------------- set-up
    def _reset_cycle_state(self) -> None:
        self._inputs: dict[str, tuple] = {}
        self._expected = {od.pdo(d, "tx", 1).cob_id: d for d in self.bus_spec.devices}
        self._cycle_got: set[int] = set()
        self._cycle_stamp = 0
        self._sync_stamp = 0
        self._sync_at = self._io_sampled_at = self._last_cycle_at = self.clock()
        self._statusword = {d.name: 0 for d in self.bus_spec.of_kind("drive")}
        self._heard: dict[str, float] = {}
        self._nmt: dict[str, int] = {}
        now = self.clock()
        self._tilt = (0.0, 0.0)                # target of the tilt drive (rad, rad/s)
        self._setpoint = (0.0, 0.0, 0.0)       # the controller's (rad, rad/s, rad/s^2) ...
        self._tilt_at = now                    # ... and when it came
        self._azimuth = None                   # (rad, rad/s) or None: hold
        self._azimuth_at = now
        self._engaged = {j: True for j in self.desc.passive_joint_names}
        self._brakes_at = now
        self._changed_at = {j: now for j in self.desc.passive_joint_names}
        self._sent: set[str] = set()
        self._brakes_read: dict[str, bool] = {}
        self._hold = {d.name: 0 for d in self.bus_spec.of_kind("drive")}   # counts held before homing
        self._accepting = True                 # the controller's commands count (until deactivate)

    def _check(self, dev: CanDevice, what: str, index: int, sub: int, expected: int | None = None) -> int:
        node = self.nodes[dev.name]
        try:
            obj = node.sdo[index] if sub is None else node.sdo[index][sub]
            value = obj.raw
        except canopen.SdoCommunicationError:
            raise BusError(dev.name, f"0x{index:04X}:{sub or 0:02X} ({what})",
                           f"no answer from node {dev.node_id} within {SDO_TIMEOUT:g} s: the device is "
                           "absent, unpowered or on another bus") from None
        except canopen.SdoAbortedError as e:
            raise BusError(dev.name, f"0x{index:04X}:{sub or 0:02X} ({what})", f"refused: {e}") from None
        if expected is not None and value != expected:
            raise BusError(dev.name, f"0x{index:04X}:{sub or 0:02X} ({what})",
                           f"reads 0x{value:X}, the description expects 0x{expected:X}")
        return value

    def _write(self, dev: CanDevice, what: str, index: int, sub: int | None, value: int) -> None:
        node = self.nodes[dev.name]
        try:
            obj = node.sdo[index] if sub is None else node.sdo[index][sub]
            obj.raw = value
        except canopen.SdoCommunicationError:
            raise BusError(dev.name, f"0x{index:04X}:{sub or 0:02X} ({what})",
                           f"no answer from node {dev.node_id} within {SDO_TIMEOUT:g} s") from None
        except canopen.SdoAbortedError as e:
            raise BusError(dev.name, f"0x{index:04X}:{sub or 0:02X} ({what})", f"write refused: {e}") from None

    def open(self) -> None:
        """Open the bus (``socketcan`` on ``can0``; ``udp_multicast`` for the emulated bench)."""
        if self.network is not None:
            return
        try:
            bus = open_bus(self.interface, self.channel)
        except RuntimeError as e:
            raise BusError("bus", f"{self.interface} {self.channel}", str(e)) from None
        self.network = canopen.Network(bus).connect()
        for dev in self.bus_spec.devices:
            node = canopen.RemoteNode(dev.node_id, canopen.import_od(str(self.eds_dir / FILES[dev.kind]), dev.node_id))
            node.sdo.RESPONSE_TIMEOUT = SDO_TIMEOUT
            node.sdo.MAX_RETRIES = 1          # one request, no retry (canopen counts the first)
            self.network.add_node(node)
            self.nodes[dev.name] = node
            self.network.subscribe(0x700 + dev.node_id, self._on_heartbeat)
            self.network.subscribe(0x80 + dev.node_id, self._on_emcy)
            for p in od.pdos(dev):
                if p.direction == "tx":
                    self.network.subscribe(p.cob_id, self._on_tpdo)

    def configure(self) -> None:
        """Open the bus, check every device against the description and write its objects.

        Raises
        ------
        BusError
            Naming the device and the object: absent, wrong identity or profile, or a write refused.
        """
        self.open()
        self._reset_cycle_state()
        bus = self.bus_spec
        for dev in bus.devices:
            self._check(dev, "identity: vendor-ID", od.IDENTITY, 1, dev.vendor_id)
            self._check(dev, "identity: product code", od.IDENTITY, 2, dev.product_code)
            self._check(dev, "identity: revision", od.IDENTITY, 3, dev.revision)
            self._check(dev, "device type (profile)", od.DEVICE_TYPE, None, od.DEVICE_TYPES[dev.kind])
            if dev.kind == "encoder":
                self._check(dev, "measuring units per revolution", od.ENC_UNITS_PER_REV, None, dev.counts_per_rev)
        self.network.nmt.send_command(0x80)          # every node PRE-OPERATIONAL: SDO only
        for dev in bus.devices:
            for p in od.pdos(dev):
                what = f"{'R' if p.direction == 'rx' else 'T'}PDO{p.number}"
                self._write(dev, what + " COB-ID (off)", p.comm_index, 1, od.COB_DISABLED | p.cob_id)
                self._write(dev, what + " transmission type", p.comm_index, 2, p.transmission)
                self._write(dev, what + " mapping count", p.map_index, 0, 0)
                for s, e in enumerate(p.entries, 1):
                    self._write(dev, what + f" mapping {s}", p.map_index, s, e.mapping)
                self._write(dev, what + " mapping count", p.map_index, 0, len(p.entries))
                self._write(dev, what + " COB-ID", p.comm_index, 1, p.cob_id)
            self._write(dev, "producer heartbeat time", od.PRODUCER_HEARTBEAT, None, round(bus.heartbeat * 1000))
            self._write(dev, "consumer heartbeat time", od.CONSUMER_HEARTBEAT, 1,
                        bus.master_id << 16 | round(bus.consumer_time * 1000))
            if dev.kind == "drive":
                self._write(dev, "abort connection option (quick stop)", od.ABORT_CONNECTION, None,
                            od.QUICK_STOP_REACTION)
                value, index = od.interpolation_period(bus.sync_rate)
                self._write(dev, "interpolation time period", od.INTERPOLATION_PERIOD, 1, value)
                self._write(dev, "interpolation time index", od.INTERPOLATION_PERIOD, 2, index)
                self._write(dev, "homing method", od.HOMING_METHOD, None, dev.homing_method)
                self._write(dev, "home offset", od.HOME_OFFSET, None, od.counts_of(dev, dev.home_offset))
                self._write(dev, "modes of operation (CSP)", od.MODES, None, od.CSP)
            elif dev.kind == "io":
                mask = (1 << len(dev.brakes)) - 1
                self._write(dev, "error mode of the valve outputs", od.ERROR_MODE_OUTPUTS, 1, mask)
                self._write(dev, "error value of the valve outputs (de-energised)", od.ERROR_VALUE_OUTPUTS, 1, 0)
                self._write(dev, "valve outputs (all de-energised)", od.WRITE_OUTPUTS, 1, 0)
                self._check(dev, "error mode of the valve outputs", od.ERROR_MODE_OUTPUTS, 1, mask)
        tokens = {dev.name: self._check(dev, "homing token", od.HOMING_TOKEN, None) for dev in bus.devices}
        self.homed = len(set(tokens.values())) == 1 and next(iter(tokens.values())) != 0
        if self._heartbeat_task is None:
            self._heartbeat_task = self.network.send_periodic(0x700 + bus.master_id, [0x05], bus.heartbeat)
        self.log(f"configured {len(bus.devices)} devices on {self.interface} {self.channel}; "
                 f"{'homed' if self.homed else 'not homed'}")

    def activate(self) -> None:
        """NMT start, every drive to OPERATION ENABLED in CSP, SYNC on; the brakes stay engaged.

        Raises
        ------
        BusError
            A drive that does not reach OPERATION ENABLED, naming it and its state; devices whose
            inputs do not come after the SYNC (the SYNC stops again).
        """
        with self.lock:
            self._reset_cycle_state()
            self.fault = None
        self.network.nmt.send_command(0x01)
        for dev in self.bus_spec.of_kind("drive"):
            self._write(dev, "modes of operation (CSP)", od.MODES, None, od.CSP)
            sw = self._check(dev, "statusword", od.STATUSWORD, None)
            if od.drive_state(sw) == "FAULT":
                self._write(dev, "controlword (fault reset)", od.CONTROLWORD, None, od.CW_FAULT_RESET)
            for cw, state in ((od.CW_DISABLE_VOLTAGE, "SWITCH ON DISABLED"), (od.CW_SHUTDOWN, "READY TO SWITCH ON"),
                              (od.CW_SWITCH_ON, "SWITCHED ON"), (od.CW_ENABLE, "OPERATION ENABLED")):
                self._write(dev, "controlword", od.CONTROLWORD, None, cw)
                self._await_state(dev, state)
            self._hold[dev.name] = self._check(dev, "position actual value", od.POSITION_ACTUAL, None)
        self._confirm_nmt(5, "OPERATIONAL")
        with self.lock:
            self.active = True
        self._stop.clear()
        self._sync_thread = threading.Thread(target=self._sync_loop, name="gravsnake-sync", daemon=True)
        self._sync_thread.start()
        deadline = self.clock() + STATE_TIMEOUT
        while not self._brakes_read:      # a whole set of inputs: every TPDO flows, homing may start
            if self.clock() > deadline:
                silent = [d.name for d in self.bus_spec.devices if d.name not in self._inputs]
                self._stop.set()
                self._sync_thread.join(1.0)
                with self.lock:
                    self.active = False
                raise BusError(", ".join(silent) or "bus", "TPDO1", f"no inputs {STATE_TIMEOUT:g} s after the SYNC")
            time.sleep(0.002)
        self.log(f"active: SYNC at {self.bus_spec.sync_rate:g} Hz; brakes engaged as read: {self._brakes_read}")

    def _await_state(self, dev: CanDevice, state: str) -> None:
        deadline = self.clock() + STATE_TIMEOUT
        while True:
            sw = self._check(dev, "statusword", od.STATUSWORD, None)
            if od.drive_state(sw) == state:
                return
            if self.clock() > deadline:
                raise BusError(dev.name, "0x6041 (statusword)",
                               f"{od.drive_state(sw)} (0x{sw:04X}), not {state}, after {STATE_TIMEOUT:g} s")
            time.sleep(0.005)

    def _confirm_nmt(self, state: int, name: str) -> None:
        deadline = self.clock() + STATE_TIMEOUT
        while self.clock() < deadline:
            if all(self._nmt.get(d.name) == state for d in self.bus_spec.devices):
                return
            time.sleep(0.005)
        wrong = [f"{d.name} ({self._nmt.get(d.name, 'silent')})" for d in self.bus_spec.devices
                 if self._nmt.get(d.name) != state]
        raise BusError(", ".join(wrong), "NMT state", f"not {name} after {STATE_TIMEOUT:g} s (heartbeat)")

    # ---------------------------------------------------------------- the cycle
    def _sync_loop(self) -> None:
        nxt = self.clock()
        while not self._stop.is_set():
            nxt += self._period
            try:
                self._cycle()
            except Exception as e:   # noqa: BLE001 - a dead SYNC thread must end in the safe state
                self._raise_fault(Fault("bus", 0, f"the SYNC cycle failed: {e}"))
            left = nxt - self.clock()
            if left > 0:
                self._stop.wait(left)
            elif left < -10 * self._period:
                nxt = self.clock()           # far behind (a stalled machine): no burst of SYNCs

    def _cycle(self) -> None:
        now = self.clock()
        with self.lock:
            gap = now - self._last_cycle_at
            self._last_cycle_at = now
            if gap > STALL:
                # this process stalled (the machine, not the bus): the devices' silence while it
                # did is not theirs; their heartbeats and the brakes' delays count from now
                for name in self._heard:
                    self._heard[name] += gap - self._period
                for j in self._changed_at:
                    self._changed_at[j] += gap - self._period
                self.log(f"the master stalled {gap * 1e3:.0f} ms; the devices' timing counts from its return")
            self._watch(now)
            safe = self.fault is not None or not self.homed
            timeout = self.desc.servo.cmd_timeout
            if safe or now - self._tilt_at > timeout:
                # a stale setpoint, a fault or no homing: the tilt ramps back to 0 (before
                # homing the drive holds where it is)
                p, _ = self._tilt
                step = TILT_RETURN_SPEED * self._period
                p = 0.0 if abs(p) <= step else p - math.copysign(step, p)
                self._tilt = (p, 0.0 if p == 0.0 else -math.copysign(TILT_RETURN_SPEED, p))
            else:
                self._tilt = followed(self._setpoint, now - self._tilt_at, self.desc)
            if safe or now - self._brakes_at > timeout:
                self._engage_all(now)
            if now - self._azimuth_at > self.desc.azimuth.cmd_timeout or self.fault is not None:
                self._azimuth = None
            for out in ("tilt", "azimuth", "valves"):
                if out not in self._sent:
                    self._send(out)
            self._sent.clear()
            self._sync_stamp = self.wall_ns()
            self._sync_at = now
        self.network.send_message(0x80, b"")
        self.sync_times.append(self.clock())
        if len(self.sync_times) > 100_000:
            del self.sync_times[:50_000]

    def _send(self, out: str) -> None:
        bus = self.bus_spec
        if out == "valves":
            io = bus.io
            self.network.send_message(od.pdo(io, "rx", 1).cob_id, od.pdo(io, "rx", 1).pack(
                od.brake_bits(io, self._engaged)))
        else:
            dev = bus.drive_of(self.desc.tilt_joint if out == "tilt" else self.desc.azimuth.joint)
            target = self._tilt if out == "tilt" else self._azimuth
            if not self.homed or target is None:
                counts, speed = self._hold[dev.name], 0
            else:
                counts = od.counts_of(dev, target[0])
                speed = int(round(dev.direction * target[1] / dev.radians_per_count))
                self._hold[dev.name] = counts
            self.network.send_message(od.pdo(dev, "rx", 1).cob_id, od.pdo(dev, "rx", 1).pack(counts, speed))
        self._sent.add(out)

    def _on_tpdo(self, can_id, data, timestamp) -> None:
        dev = self._expected.get(can_id)
        with self.lock:
            if dev is None:       # a TPDO2: statusword and error code of a drive
                dev = next(d for d in self.bus_spec.of_kind("drive") if od.pdo(d, "tx", 2).cob_id == can_id)
                sw, code = od.pdo(dev, "tx", 2).unpack(data)
                self._statusword[dev.name] = sw
                if sw & od.SW_FAULT and self.active:
                    self._raise_fault(Fault(dev.name, code, "drive fault: " + od.emcy_meaning(code)))
                return
            self._inputs[dev.name] = od.pdo(dev, "tx", 1).unpack(data)
            if dev.kind == "io":
                self._io_sampled_at = self._sync_at     # the pressure switches as of that SYNC
            # a sample once every device has answered: a TPDO late past the next SYNC still
            # belongs to the set it completes (stamped with the SYNC the set began at)
            if not self._cycle_got:
                self._cycle_stamp = self._sync_stamp
            self._cycle_got.add(can_id)
            complete = len(self._cycle_got) == len(self._expected)
            if complete:
                self._cycle_got = set()
                sample = self._sample()
        if complete:
            if self._brakes_read != sample.brakes:
                self._brakes_read = dict(sample.brakes)
                self.on_brakes(dict(sample.brakes))
            if self.homed and self.fault is None:
                self.on_sample(sample)

    def _sample(self) -> Sample:
        return sample_of(self.desc, self._inputs, self._cycle_stamp)

    # ---------------------------------------------------------------- commands
    def set_tilt(self, position: float, velocity: float, acceleration: float = 0.0) -> None:
        """The controller's tilt setpoint (rad, rad/s, rad/s^2), sent at once if this cycle's is
        not; each cycle until the next one sends it as :func:`followed`."""
        with self.lock:
            if not (self.active and self._accepting) or self.fault is not None or not self.homed:
                return
            self._setpoint, self._tilt_at = (float(position), float(velocity), float(acceleration)), self.clock()
            self._tilt = self._setpoint[:2]
            if "tilt" not in self._sent:
                self._send("tilt")

    def set_azimuth(self, position: float, velocity: float, hold: bool) -> None:
        with self.lock:
            if not (self.active and self._accepting) or self.fault is not None or not self.homed:
                return
            self._azimuth = None if hold else (float(position), float(velocity))
            self._azimuth_at = self.clock()
            if "azimuth" not in self._sent:
                self._send("azimuth")

    def set_brakes(self, engaged: dict[str, bool], keepalive: bool = True) -> None:
        """Command the named brakes; ``keepalive=False`` (a stale command's engagements) leaves
        the command timeout running."""
        with self.lock:
            if not (self.active and self._accepting) or self.fault is not None or not self.homed:
                return
            now = self.clock()
            if keepalive:
                self._brakes_at = now
            for j, e in engaged.items():
                if j in self._engaged and self._engaged[j] != bool(e):
                    self._engaged[j] = bool(e)
                    self._changed_at[j] = now
            if "valves" not in self._sent:
                self._send("valves")

    # ---------------------------------------------------------------- faults
    def _on_heartbeat(self, can_id, data, timestamp) -> None:
        dev = next(d for d in self.bus_spec.devices if d.node_id == can_id - 0x700)
        state = data[0] & 0x7F
        with self.lock:
            self._heard[dev.name] = self.clock()
            before = self._nmt.get(dev.name)
            self._nmt[dev.name] = state
            if state == 0 and before is not None:
                self.homed = False
                self._raise_fault(Fault(dev.name, 0, "boot-up: the device restarted (its counts and "
                                        "the homing are lost; configure and home again)"))
            elif self.active and state != 5 and before == 5:
                self._raise_fault(Fault(dev.name, 0, f"left OPERATIONAL (NMT state {state})"))

    def _on_emcy(self, can_id, data, timestamp) -> None:
        code, register = struct.unpack_from("<HB", bytes(data))
        if code == 0:
            return
        dev = next(d for d in self.bus_spec.devices if d.node_id == can_id - 0x80)
        with self.lock:
            self._raise_fault(Fault(dev.name, code, "EMCY: " + od.emcy_meaning(code)))

    def _watch(self, now: float) -> None:
        """Heartbeats and brake confirmations, each cycle (under the lock)."""
        for dev in self.bus_spec.devices:
            heard = self._heard.get(dev.name)
            if heard is not None and now - heard > self.bus_spec.consumer_time:
                self._raise_fault(Fault(dev.name, 0x8130, f"heartbeat lost: nothing for "
                                        f"{now - heard:.3f} s (consumer time {self.bus_spec.consumer_time:g} s)"))
                self._heard[dev.name] = now     # reported once
        if not self._brakes_read:
            return
        sampled = self._io_sampled_at       # a switch is judged by the SYNC that sampled it, not by
        for link in self.desc.links[1:]:    # when its frame got here
            j = link.joint
            delay = link.brake.engage_delay if self._engaged[j] else link.brake.release_delay
            late = sampled - self._changed_at[j] > delay + BRAKE_MARGIN + self._period
            if late and self._brakes_read.get(j) != self._engaged[j]:
                valve = "de-energised (engage)" if self._engaged[j] else "energised (release)"
                switch = "no pressure" if self._brakes_read.get(j) else "pressure"
                self._raise_fault(Fault(self.bus_spec.io.name, 0, f"{j}: valve {valve} but the pressure switch "
                                        f"reads {switch} after {now - self._changed_at[j]:.3f} s "
                                        f"(brake delay {delay:g} s)"))
                self._changed_at[j] = now

    def _engage_all(self, now: float) -> None:
        for j, engaged in self._engaged.items():
            if not engaged:
                self._engaged[j], self._changed_at[j] = True, now

    def _raise_fault(self, fault: Fault) -> None:
        with self.lock:
            first = self.fault is None
            if first:
                self.fault = fault
                self._engage_all(self.clock())
                if self.network is not None and self.active:
                    self._send("valves")
        self.log(f"FAULT {fault}")
        if first:
            self.on_fault(fault)

    # ---------------------------------------------------------------- ending
    def deactivate(self) -> list[str]:
        """Tilt 0, every brake engaged, drives disabled, NMT stopped: in that order, each
        confirmed. Returns one line a step, in that order: what was confirmed, or "NOT CONFIRMED: "
        and why (the next steps still run). Commands from the controller no longer count."""
        done = []
        if self.active:
            with self.lock:
                self._accepting = False                       # the controller may still be sending
                self._tilt_at = self._brakes_at = -math.inf   # stale: the cycle ramps the tilt to 0
                self._azimuth_at = -math.inf                  # ... and engages every brake
            tilt_drive = self.bus_spec.drive_of(self.desc.tilt_joint)
            deadline = self.clock() + STATE_TIMEOUT + 0.1 / TILT_RETURN_SPEED
            while self.homed and self.clock() < deadline:
                tilt = self._inputs.get(tilt_drive.name)
                if tilt is not None and abs(od.angle_of(tilt_drive, tilt[0])) <= 2 * tilt_drive.radians_per_count \
                        and self._tilt[0] == 0.0:
                    done.append("tilt at 0")
                    break
                if od.drive_state(self._statusword[tilt_drive.name]) != "OPERATION ENABLED":
                    done.append("tilt held (its drive is not enabled)")
                    break
                time.sleep(0.005)
            else:
                done.append("NOT CONFIRMED: tilt at 0" if self.homed else "tilt held (not homed)")
            deadline = self.clock() + max(link.brake.engage_delay for link in self.desc.links[1:]) + 0.3
            while self.clock() < deadline:
                if self._brakes_read and all(self._brakes_read.values()):
                    done.append("every brake engaged")
                    break
                time.sleep(0.005)
            else:
                done.append(f"NOT CONFIRMED: every brake engaged (read {self._brakes_read})")
            self._stop.set()
            if self._sync_thread is not None:
                self._sync_thread.join(1.0)
            with self.lock:
                self.active = False
        for dev in self.bus_spec.of_kind("drive"):
            try:
                self._write(dev, "controlword (shutdown)", od.CONTROLWORD, None, od.CW_SHUTDOWN)
                sw = self._check(dev, "statusword", od.STATUSWORD, None)
                if od.drive_state(sw) not in ("READY TO SWITCH ON", "SWITCH ON DISABLED", "FAULT"):
                    self._write(dev, "controlword (disable voltage)", od.CONTROLWORD, None, od.CW_DISABLE_VOLTAGE)
                    self._await_state(dev, "SWITCH ON DISABLED")
                done.append(f"{dev.name} disabled")
            except BusError as e:
                done.append(f"NOT CONFIRMED: {dev.name} disabled ({e})")
        self.network.nmt.send_command(0x02)
        try:
            self._confirm_nmt(4, "STOPPED")
            done.append("NMT stopped")
        except BusError as e:
            done.append(f"NOT CONFIRMED: NMT stopped ({e})")
        return done

    def close(self) -> None:
        """Stop the heartbeat and close the bus (the devices then take their error reaction)."""
        if self.active:
            self.deactivate()
        if self._heartbeat_task is not None:
            self._heartbeat_task.stop()
            self._heartbeat_task = None
        if self.network is not None:
            self.network.disconnect()
            self.network = None
            self.nodes = {}

    # ---------------------------------------------------------------- homing
    def home(self, feedback: Callable[[str], None] = lambda phase: None) -> Sample:
        """Home the arm (:func:`gravsnake_control.hardware.homing.home`)."""
        from gravsnake_control.hardware.homing import home
        return home(self, feedback)
