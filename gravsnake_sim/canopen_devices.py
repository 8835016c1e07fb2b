"""The emulated CANopen devices of the bench: the plant behind two CiA 402 drives, a CiA 401
I/O module and a CiA 406 encoder per passive joint (``sim interface:=canopen``).

Each device is a ``canopen.LocalNode`` built from its EDS in ``config/canopen/``: SDO server,
NMT slave and heartbeat producer come from the library; the PDOs, the heartbeat consumer and
the profiles' behaviour are here. A device maps its PDOs from its own object dictionary when
it enters OPERATIONAL, so it does what the master wrote, right or wrong.

Threads: frames arrive on the network's notifier thread; the simulation loop calls
:meth:`Bench.tick` between physics steps with the plant's newest state and applies what
:meth:`Bench.tick` returns. One lock guards every device's state.

Behaviour on faults (docs/hardware.md, "Safety chain"):
* master's heartbeat silent for the consumer time (0x1016): EMCY 0x8130, NMT PRE-OPERATIONAL
  (PDOs stop), then the profile's reaction: a drive per 0x6007 (3: quick stop and hold; 0:
  nothing, it keeps its last target), the I/O module's outputs per 0x6206/0x6207.
* a drive outside OPERATION ENABLED holds its position (its motor brake).
"""

from __future__ import annotations

import math
import random
import struct
import threading
import time
from dataclasses import dataclass, field

import canopen

from gravsnake_control.hardware import objects as od
from gravsnake_control.robot.bus import CanDevice

NMT_OPERATIONAL, NMT_STOPPED, NMT_PREOP = 5, 4, 127
STALL = 0.05        # s between two ticks that means the emulator stalled
# s: a SYNC this old when its frame is read (the emulator's process stalled, its frames queued)
# goes unanswered. A device samples its inputs at the SYNC; answered late, the inputs of the
# stall's end would pass for the SYNC's, and the master, which pairs a TPDO with its newest SYNC,
# would judge a pressure switch by a time its reading is not from. Under the master's margin for
# a switch (hardware.master.BRAKE_MARGIN, 0.03 s)
SYNC_LATE = 0.02


@dataclass
class PlantView:
    """What the devices read of the plant at a tick: every joint's true angle and velocity
    (tilt first), the azimuth's, and the brakes' actual states (True = engaged)."""

    positions: list
    velocities: list
    azimuth: float
    azimuth_velocity: float
    brakes: dict


@dataclass
class PlantCommands:
    """What the devices ask of the plant after a tick (None: nothing new)."""

    tilt: tuple | None = None            # (position, velocity, acceleration), rad
    tilt_period: float | None = None     # s it is followed: the drive's interpolation period
    tilt_hold: float | None = None       # hold at this angle (drive not enabled or stopped)
    azimuth: tuple | None = None
    azimuth_hold: bool = False
    brakes: dict = field(default_factory=dict)


class _Mapped:
    """One PDO as the device has it mapped: COB-ID, transmission type, entries."""

    def __init__(self, cob_id: int, transmission: int, entries: list[tuple[int, int, str]]):
        self.cob_id, self.transmission, self.entries = cob_id, transmission, entries
        self.fmt = "<" + "".join(f for _, _, f in entries)


_FMT = {(8, True): "b", (8, False): "B", (16, True): "h", (16, False): "H", (32, True): "i", (32, False): "I"}
_SIGNED = (canopen.objectdictionary.INTEGER8, canopen.objectdictionary.INTEGER16, canopen.objectdictionary.INTEGER32)


class Device:
    """One emulated device: its object dictionary, NMT state, PDOs and heartbeat consumer."""

    def __init__(self, spec: CanDevice, eds: str, network: canopen.Network, lock: threading.RLock,
                 seed: int, clock=time.monotonic):
        self.spec, self.network, self.lock, self.clock = spec, network, lock, clock
        self.node = canopen.LocalNode(spec.node_id, canopen.import_od(eds, spec.node_id))
        self.values: dict[tuple[int, int], int] = {}      # process data, served over SDO too
        self._settings: dict[tuple[int, int], int] = {}    # settings read since their last write
        self.node.add_read_callback(self._read)
        self.node.add_write_callback(self._written)
        network.add_node(self.node)
        network.subscribe(0, self._on_nmt)
        network.subscribe(0x80, self._on_sync)
        self.rx: list[_Mapped] = []
        self.tx: list[_Mapped] = []
        self._rx_latched: dict[tuple[int, int], int] = {}
        self._last_event: dict[int, bytes] = {}
        self._consumer_seen: float | None = None   # last heartbeat of the watched producer
        self._consumer_tripped = False
        self.heartbeat_fault = False                # injected: the device stops its heartbeat
        self.late_syncs = 0                         # SYNCs read too late to answer (SYNC_LATE)
        self.rng = random.Random(seed * 1000 + spec.node_id)
        self.boot()

    # ---------------------------------------------------------------- NMT and boot
    def boot(self) -> None:
        """Power-up or reset: factory object dictionary, boot-up message, PRE-OPERATIONAL."""
        with self.lock:
            self.node.data_store.clear()
            self._settings.clear()
            self.node.nmt.stop_heartbeat()
            self.rx, self.tx, self._rx_latched, self._last_event = [], [], {}, {}
            self._consumer_seen, self._consumer_tripped = None, False
            self.values.clear()
            self.reset_application()
            self.node.nmt.send_command(129)     # INITIALISING: sends the boot-up message
            self.node.nmt.send_command(128)     # PRE-OPERATIONAL: starts the heartbeat (0x1017)

    def reset_application(self) -> None:
        """The profile's power-up state (subclasses)."""

    def set_homed(self, token: int) -> None:
        """The state homing earlier in this power cycle leaves: ``token`` in 0x2100 (and, in
        subclasses, the counts homing in the description's home configuration set)."""
        self.node.sdo[od.HOMING_TOKEN].raw = token

    @property
    def nmt_state(self) -> int:
        return self.node.nmt._state

    def _on_nmt(self, can_id, data, timestamp) -> None:
        cmd, target = struct.unpack_from("BB", data)
        if target not in (0, self.spec.node_id):
            return
        with self.lock:
            if cmd == 1:
                self._map_pdos()
                self._send_events(force=True)
            elif cmd in (129, 130):
                self.boot() if cmd == 129 else self._reset_communication()

    def _reset_communication(self) -> None:
        for index in list(self.node.data_store):
            if index < 0x2000:
                del self.node.data_store[index]
        self._settings.clear()
        self.node.nmt.stop_heartbeat()
        self.rx, self.tx = [], []
        self.node.nmt.send_command(130)
        self.node.nmt.send_command(128)

    def stop_heartbeat(self) -> None:
        """Fault injection: the device's heartbeat stops (the device itself goes on)."""
        with self.lock:
            self.heartbeat_fault = True
            self.node.nmt.stop_heartbeat()

    # ---------------------------------------------------------------- object dictionary
    def get(self, index: int, sub: int = 0) -> int:
        """An object's value: process data as it is now, a setting as last written (kept: the
        cycle reads the consumer time and the interpolation period thousands of times a second,
        and a read through the object dictionary costs tens of microseconds)."""
        key = (index, sub)
        if key in self.values:
            return self.values[key]
        value = self._settings.get(key)
        if value is None:
            value = self._settings[key] = (self.node.sdo[index].raw if sub == 0 and not self._is_record(index)
                                           else self.node.sdo[index][sub].raw)
        return value

    def _is_record(self, index: int) -> bool:
        return not isinstance(self.node.object_dictionary[index], canopen.objectdictionary.ODVariable)

    def _read(self, index, subindex, od):
        value = self.values.get((index, subindex))
        return value

    def _written(self, index, subindex, od, data) -> None:
        # (called before the object dictionary stores ``data``: the kept setting is the new one)
        fmt = _FMT.get((len(data) * 8, od.data_type in _SIGNED))
        if fmt is None:
            self._settings.pop((index, subindex), None)
            return
        value = struct.unpack("<" + fmt, data)[0]
        with self.lock:
            self._settings[(index, subindex)] = value
            if (index, subindex) in self.values:
                self.values[(index, subindex)] = value
            if index == 0x1017 and self.heartbeat_fault:
                self.node.nmt.stop_heartbeat()
            self.on_write(index, subindex, value)

    def on_write(self, index: int, sub: int, value: int) -> None:
        """A write by SDO or RPDO (subclasses react)."""

    def _map_pdos(self) -> None:
        """Map the PDOs from the object dictionary, as the master left it (entering OPERATIONAL)."""
        self.rx, self.tx = [], []
        for comm, mapping, out in ((od.RPDO_COMM, od.RPDO_MAP, self.rx), (od.TPDO_COMM, od.TPDO_MAP, self.tx)):
            for k in range(4):
                if comm + k not in self.node.object_dictionary:
                    continue
                cob = self.get(comm + k, 1)
                if cob & od.COB_DISABLED:
                    continue
                entries = []
                for s in range(1, self.get(mapping + k, 0) + 1):
                    m = self.get(mapping + k, s)
                    index, sub, bits = m >> 16, m >> 8 & 0xFF, m & 0xFF
                    var = self._od_var(index, sub)
                    if var is None or (bits, var.data_type in _SIGNED) not in _FMT:
                        continue
                    entries.append((index, sub, _FMT[(bits, var.data_type in _SIGNED)]))
                if entries:
                    out.append(_Mapped(cob & 0x7FF, self.get(comm + k, 2), entries))
        for m in self.rx:
            self.network.subscribe(m.cob_id, self._on_rpdo)

    def _od_var(self, index, sub):
        try:
            obj = self.node.object_dictionary[index]
            return obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[sub]
        except KeyError:
            return None

    # ---------------------------------------------------------------- PDOs
    def _on_rpdo(self, can_id, data, timestamp) -> None:
        with self.lock:
            if self.nmt_state != NMT_OPERATIONAL:
                return
            for m in self.rx:
                if m.cob_id != can_id or len(data) < struct.calcsize(m.fmt):
                    continue
                values = struct.unpack_from(m.fmt, bytes(data))
                for (index, sub, _), v in zip(m.entries, values):
                    if m.transmission <= 240:
                        self._rx_latched[(index, sub)] = v      # applied at the next SYNC
                    else:
                        self.values[(index, sub)] = v
                        self.on_write(index, sub, v)

    def _on_sync(self, can_id, data, timestamp) -> None:
        with self.lock:
            if self.nmt_state != NMT_OPERATIONAL:
                return
            if time.time() - timestamp > SYNC_LATE:      # frame timestamps are wall clock
                self.late_syncs += 1
                return
            latched, self._rx_latched = self._rx_latched, {}
            for (index, sub), v in latched.items():
                self.values[(index, sub)] = v
                self.on_write(index, sub, v)
            self.on_sync()
            for m in self.tx:
                if m.transmission <= 240:
                    self._transmit(m)

    def on_sync(self) -> None:
        """Sample the inputs for this SYNC's TPDOs (subclasses)."""

    def _transmit(self, m: _Mapped) -> bytes:
        data = struct.pack(m.fmt, *(self.values.get((i, s), 0) for i, s, _ in m.entries))
        self.network.send_message(m.cob_id, data)
        return data

    def _send_events(self, force: bool = False) -> None:
        if self.nmt_state != NMT_OPERATIONAL:
            return
        for m in self.tx:
            if m.transmission > 240:
                data = struct.pack(m.fmt, *(self.values.get((i, s), 0) for i, s, _ in m.entries))
                if force or self._last_event.get(m.cob_id) != data:
                    self.network.send_message(m.cob_id, data)
                    self._last_event[m.cob_id] = data

    def emcy(self, code: int, register: int = 0x01) -> None:
        self.network.send_message(0x80 + self.spec.node_id, struct.pack("<HB5x", code, register))

    # ---------------------------------------------------------------- heartbeat consumer
    def on_heartbeat(self, producer: int, now: float) -> None:
        watched = self.get(od.CONSUMER_HEARTBEAT, 1)
        if watched and watched >> 16 & 0x7F == producer:
            self._consumer_seen = now
            self._consumer_tripped = False

    def check_consumer(self, now: float) -> None:
        watched = self.get(od.CONSUMER_HEARTBEAT, 1)
        time_ms = watched & 0xFFFF
        if not time_ms or self._consumer_seen is None or self._consumer_tripped:
            return
        if now - self._consumer_seen > time_ms / 1000.0:
            self._consumer_tripped = True
            self.emcy(0x8130, 0x11)
            self.node.nmt.send_command(128)     # CiA 301's error behaviour: PRE-OPERATIONAL
            self.on_master_lost()

    def on_master_lost(self) -> None:
        """The profile's reaction to a lost master (subclasses)."""

    def tick(self, view: PlantView, out: PlantCommands, now: float) -> None:
        """Between physics steps: read the plant, add this device's commands to ``out``."""


class Drive(Device):
    """CiA 402 drive in cyclic synchronous position (8) or homing (6)."""

    def reset_application(self) -> None:
        self.values.update({(od.CONTROLWORD, 0): 0, (od.STATUSWORD, 0): od.STATUSWORD_OF["SWITCH ON DISABLED"],
                            (od.ERROR_CODE, 0): 0, (od.MODES, 0): 0, (od.MODES_DISPLAY, 0): 0,
                            (od.POSITION_ACTUAL, 0): 0, (od.VELOCITY_ACTUAL, 0): 0,
                            (od.TARGET_POSITION, 0): 0, (od.VELOCITY_OFFSET, 0): 0})
        self.state = "SWITCH ON DISABLED"
        # an incremental motor encoder counts from an arbitrary value at power-up
        self.bias = self.rng.randrange(-2**20, 2**20)
        self._angle, self._velocity = 0.0, 0.0
        self._hold: float | None = None
        self._target_new = False
        self._pending: tuple[float, float] | None = None
        self._last_velocity = 0.0
        self._cw_prev = 0

    @property
    def is_tilt(self) -> bool:
        return self.spec.joint != "azimuth"

    def counts(self, angle: float) -> int:
        return od.counts_of(self.spec, angle) + self.bias

    def angle(self, counts: int) -> float:
        return od.angle_of(self.spec, counts - self.bias)

    def _set_state(self, state: str) -> None:
        if state != self.state:
            self.state = state
            if state not in ("OPERATION ENABLED",):
                self._hold = self._angle
            sw = od.STATUSWORD_OF[state]
            self.values[(od.STATUSWORD, 0)] = sw | (self.values[(od.STATUSWORD, 0)] & (od.SW_HOMING_ATTAINED
                                                                                      | od.SW_TARGET_REACHED))
            self._send_events()

    def fault(self, code: int) -> None:
        """Fault injection or detection: EMCY ``code``, FAULT (the motor brake holds)."""
        with self.lock:
            self.values[(od.ERROR_CODE, 0)] = code
            self.emcy(code)
            self._set_state("FAULT")

    def on_write(self, index: int, sub: int, value: int) -> None:
        if index == od.CONTROLWORD:
            self._controlword(value)
        elif index == od.MODES:
            self.values[(od.MODES_DISPLAY, 0)] = value
        elif index == od.TARGET_POSITION:
            self._target_new = True

    def _controlword(self, cw: int) -> None:
        rising_reset = cw & od.CW_FAULT_RESET and not self._cw_prev & od.CW_FAULT_RESET
        homing_start = cw & od.CW_HOMING_START and not self._cw_prev & od.CW_HOMING_START
        self._cw_prev = cw
        s = self.state
        if s == "FAULT":
            if rising_reset:
                self.values[(od.ERROR_CODE, 0)] = 0
                self._set_state("SWITCH ON DISABLED")
            return
        if not cw & 0x02:                                    # disable voltage
            self._set_state("SWITCH ON DISABLED")
        elif not cw & 0x04:                                  # quick stop
            if s == "OPERATION ENABLED":
                self._set_state("QUICK STOP ACTIVE")
            elif s != "QUICK STOP ACTIVE":
                self._set_state("SWITCH ON DISABLED")
        elif cw & 0x0F == 0x06:                              # shutdown
            if s in ("SWITCH ON DISABLED", "SWITCHED ON", "OPERATION ENABLED"):
                self._set_state("READY TO SWITCH ON")
        elif cw & 0x0F == 0x07:                              # switch on / disable operation
            if s in ("READY TO SWITCH ON", "OPERATION ENABLED"):
                self._set_state("SWITCHED ON")
        elif cw & 0x0F == 0x0F:                              # enable operation
            if s in ("SWITCHED ON", "QUICK STOP ACTIVE", "READY TO SWITCH ON"):
                # CSP starts from where the drive is: the target is the actual position
                self.values[(od.TARGET_POSITION, 0)] = self.values[(od.POSITION_ACTUAL, 0)]
                self.values[(od.VELOCITY_OFFSET, 0)] = 0
                self._set_state("OPERATION ENABLED")
            if homing_start and self.values[(od.MODES, 0)] == od.HOMING and self.state == "OPERATION ENABLED":
                self._home()

    def set_homed(self, token: int) -> None:
        super().set_homed(token)
        # homed at joint angle 0 (the tilt level, the azimuth at the base's heading)
        self.bias = od.counts_of(self.spec, self.spec.home_offset) - od.counts_of(self.spec, 0.0)

    def _home(self) -> None:
        sw = self.values[(od.STATUSWORD, 0)] & ~(od.SW_HOMING_ATTAINED | od.SW_HOMING_ERROR | od.SW_TARGET_REACHED)
        method = self.get(od.HOMING_METHOD)
        if method in (35, 37):      # on the current position: it becomes the home offset
            offset = self.get(od.HOME_OFFSET)
            self.bias = offset - od.counts_of(self.spec, self._angle)
            self.values[(od.POSITION_ACTUAL, 0)] = offset
            self.values[(od.TARGET_POSITION, 0)] = offset
            sw |= od.SW_HOMING_ATTAINED | od.SW_TARGET_REACHED
        else:
            sw |= od.SW_HOMING_ERROR
        self.values[(od.STATUSWORD, 0)] = sw
        self._send_events()

    def on_sync(self) -> None:
        self.values[(od.POSITION_ACTUAL, 0)] = self.counts(self._angle)
        self.values[(od.VELOCITY_ACTUAL, 0)] = int(round(self.spec.direction * self._velocity
                                                         / self.spec.radians_per_count))
        if self.state == "OPERATION ENABLED" and self.values[(od.MODES, 0)] == od.CSP and self._target_new:
            self._target_new = False
            self._pending = (self.angle(self.values[(od.TARGET_POSITION, 0)]),
                             self.spec.direction * self.values[(od.VELOCITY_OFFSET, 0)] * self.spec.radians_per_count)

    def on_master_lost(self) -> None:
        reaction = self.get(od.ABORT_CONNECTION)
        if self.state == "OPERATION ENABLED":
            if reaction == 1:
                self.values[(od.ERROR_CODE, 0)] = 0x8130
                self._set_state("FAULT")
            elif reaction == 2:
                self._set_state("SWITCH ON DISABLED")
            elif reaction == 3:
                self._set_state("QUICK STOP ACTIVE")

    def tick(self, view: PlantView, out: PlantCommands, now: float) -> None:
        if self.is_tilt:
            self._angle, self._velocity = view.positions[0], view.velocities[0]
        else:
            self._angle, self._velocity = view.azimuth, view.azimuth_velocity
        self.values[(od.POSITION_ACTUAL, 0)] = self.counts(self._angle)   # live for SDO reads
        pending = self._pending
        enabled = self.state == "OPERATION ENABLED" and self.values[(od.MODES, 0)] == od.CSP
        if enabled and pending is not None:
            self._pending = None
            p, v = pending
            period = od.period_of(self.get(od.INTERPOLATION_PERIOD, 1), self.get(od.INTERPOLATION_PERIOD, 2))
            a = (v - self._last_velocity) / period if period > 0 else 0.0
            self._last_velocity = v
            self._hold = None
            if self.is_tilt:
                # in CSP the drive interpolates over one period, then holds the target
                out.tilt, out.tilt_period = (p, v, a), period
            else:
                out.azimuth = (p, v, a)
        elif not enabled or self._hold is not None:
            if self._hold is None:
                self._hold = self._angle
            if self.is_tilt:
                out.tilt_hold = self._hold
            else:
                out.azimuth_hold = True


class IoModule(Device):
    """CiA 401 module: output bit i energises the valve of brake i (releases it), input bit i
    is its pressure switch (1 = pressure = released)."""

    def reset_application(self) -> None:
        self.values.update({(od.READ_INPUTS, 1): 0, (od.WRITE_OUTPUTS, 1): 0})
        self.stuck: set[str] = set()          # injected: valves that no longer follow their output
        self._valves: dict[str, bool] = {j: False for j in self.spec.brakes}   # True = energised

    def on_master_lost(self) -> None:
        mode = self.get(od.ERROR_MODE_OUTPUTS, 1)
        value = self.get(od.ERROR_VALUE_OUTPUTS, 1)
        out = self.values[(od.WRITE_OUTPUTS, 1)]
        self.values[(od.WRITE_OUTPUTS, 1)] = (out & ~mode) | (value & mode)

    def on_sync(self) -> None:
        pass

    def tick(self, view: PlantView, out: PlantCommands, now: float) -> None:
        bits = self.values[(od.WRITE_OUTPUTS, 1)]
        inputs = 0
        for b, joint in enumerate(self.spec.brakes):
            if joint not in self.stuck:
                self._valves[joint] = bool(bits >> b & 1)
            out.brakes[joint] = not self._valves[joint]
            if not view.brakes[joint]:
                inputs |= 1 << b
        self.values[(od.READ_INPUTS, 1)] = inputs


class Encoder(Device):
    """CiA 406 incremental encoder: position value (u32) and speed (counts/s); the preset
    value (0x6003) sets the count."""

    def reset_application(self) -> None:
        self.values.update({(od.ENC_POSITION, 0): 0, (od.ENC_SPEED, 1): 0})
        self.bias = self.rng.randrange(0, 2**16)
        self._angle, self._velocity = 0.0, 0.0

    def on_write(self, index: int, sub: int, value: int) -> None:
        if index == od.ENC_PRESET:
            self.bias = value - od.counts_of(self.spec, self._angle)
            self.values[(od.ENC_POSITION, 0)] = value & 0xFFFFFFFF

    def set_homed(self, token: int) -> None:
        super().set_homed(token)
        self.bias = 0       # the preset at the home angle: the count is the homed one at every angle

    def lose_counts(self, n: int) -> None:
        """Fault injection: ``n`` counts lost at once."""
        with self.lock:
            self.bias -= n

    def on_sync(self) -> None:
        self.values[(od.ENC_POSITION, 0)] = (od.counts_of(self.spec, self._angle) + self.bias) & 0xFFFFFFFF
        speed = int(round(self.spec.direction * self._velocity / self.spec.radians_per_count))
        self.values[(od.ENC_SPEED, 1)] = max(-32768, min(32767, speed))

    def tick(self, view: PlantView, out: PlantCommands, now: float) -> None:
        self._angle = view.positions[self._joint_index]
        self._velocity = view.velocities[self._joint_index]
        self.values[(od.ENC_POSITION, 0)] = (od.counts_of(self.spec, self._angle) + self.bias) & 0xFFFFFFFF


KINDS = {"drive": Drive, "io": IoModule, "encoder": Encoder}


class Bench:
    """Every device of the description's bus on one ``canopen.Network``.

    Parameters
    ----------
    desc : RobotDescription
        With a ``canopen:`` section.
    bus : can.BusABC
        The emulated bus (``udp_multicast`` by default; ``virtual`` in one process's tests).
    eds_dir : Path
        ``config/canopen``.
    seed : int
        The devices' power-up counts.
    """

    def __init__(self, desc, bus, eds_dir, seed: int = 0, clock=time.monotonic):
        from gravsnake_control.hardware.eds import FILES
        self.desc, self.clock = desc, clock
        self.lock = threading.RLock()
        self.network = canopen.Network(bus).connect()     # the bus is given: this starts its notifier
        self.devices: dict[str, Device] = {}
        self._last_tick = clock()
        joints = desc.joint_names
        for spec in desc.canopen.devices:
            dev = KINDS[spec.kind](spec, str(eds_dir / FILES[spec.kind]), self.network, self.lock, seed, clock)
            if spec.kind == "encoder":
                dev._joint_index = joints.index(spec.joint)
            self.devices[spec.name] = dev
        for hb in range(1, 128):
            self.network.subscribe(0x700 + hb, self._on_heartbeat)

    def _on_heartbeat(self, can_id, data, timestamp) -> None:
        now = self.clock()
        with self.lock:
            for d in self.devices.values():
                d.on_heartbeat(can_id - 0x700, now)

    def tick(self, view: PlantView) -> PlantCommands:
        """One step of every device: heartbeat consumers, event PDOs, the plant's commands."""
        now = self.clock()
        out = PlantCommands()
        with self.lock:
            gap, self._last_tick = now - self._last_tick, now
            if gap > STALL:
                # the emulator stalled (the machine, not the bus): an emulated device's clock
                # stopped with it, so the master's silence meanwhile does not count
                for d in self.devices.values():
                    if d._consumer_seen is not None:
                        d._consumer_seen += gap
            for d in self.devices.values():
                d.check_consumer(now)
                d.tick(view, out, now)
                d._send_events()
        return out

    def set_homed(self, token: int) -> None:
        """Every device as a bench homed earlier in this power cycle finds it (the sim's
        ``homed`` parameter): the counts homing in the description's home configuration set,
        the arm moved since to where the plant starts, one token in every device."""
        with self.lock:
            for d in self.devices.values():
                d.set_homed(token)

    def close(self) -> None:
        with self.lock:
            for d in self.devices.values():
                d.node.nmt.stop_heartbeat()
        self.network.disconnect()


def view_of(plant) -> PlantView:
    """The plant's true state, as the devices sense it."""
    return PlantView(list(plant.positions), list(plant.velocities), plant.azimuth, plant.azimuth_velocity,
                     plant.brake_state())


def _clamped(drive: str, target: tuple, lower: float, upper: float, problems: list) -> tuple:
    """A drive's (p, v, a) within the joint's limits: beyond them, held at the limit (a drive's
    software position limits), and said in ``problems``."""
    p, v, a = target
    if lower <= p <= upper:
        return p, v, a
    problems.append(f"{drive}: target {math.degrees(p):.3f} deg beyond the joint's limits: clamped")
    return min(max(p, lower), upper), 0.0, 0.0


def apply(plant, out: PlantCommands) -> list[str]:
    """Give the plant what the devices ask; returns the problems (a drive's target beyond the
    joint's limits is clamped there, as a drive's software position limits do)."""
    problems: list[str] = []
    tilt, az = plant.desc.links[0], plant.desc.azimuth
    if out.tilt is not None:
        plant.command_tilt(*_clamped("tilt_drive", out.tilt, tilt.lower, tilt.upper, problems),
                           horizon=out.tilt_period)
    elif out.tilt_hold is not None:
        plant.command_tilt(min(max(out.tilt_hold, tilt.lower), tilt.upper))
    if out.azimuth is not None:
        plant.command_azimuth(*_clamped("azimuth_drive", out.azimuth, az.lower, az.upper, problems))
    elif out.azimuth_hold:
        plant.hold_azimuth()
    if out.brakes:
        plant.command_brakes(out.brakes)
    return problems
