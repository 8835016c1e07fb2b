"""The object dictionary the hardware node and the emulated devices share.

One table of what lives where on the bus: each device's identity and profile objects, the
PDOs the hardware node maps (their COB-IDs, transmission types and entries), the CiA 402
state machine's words, the emergency codes' meanings, and the bus load they make. The
emulated devices (:mod:`gravsnake_sim.canopen_devices`) read their mappings from their own
object dictionary, as written by the master over SDO, so a wrong entry here shows as a
misbehaving robot.
"""

from __future__ import annotations

import functools
import math
import struct
from dataclasses import dataclass

from gravsnake_control.robot.bus import CanDevice, CanopenBus

# --------------------------------------------------------------------------- CiA 301
STATE_TIMEOUT = 1.0               # s to confirm a drive state, an NMT state, the tilt at 0, a homing
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
CONSUMER_HEARTBEAT = 0x1016       # sub 1: (producer node id << 16) | time in ms
PRODUCER_HEARTBEAT = 0x1017       # ms
IDENTITY = 0x1018                 # sub 1 vendor, 2 product, 3 revision, 4 serial
RPDO_COMM, RPDO_MAP = 0x1400, 0x1600
TPDO_COMM, TPDO_MAP = 0x1800, 0x1A00
HOMING_TOKEN = 0x2100             # manufacturer-specific, RAM: the homing's mark (0 after boot-up)
COB_DISABLED = 0x8000_0000        # bit 31 of a PDO's COB-ID
SYNCHRONOUS = 1                   # transmission type: every SYNC
EVENT = 255                       # transmission type: on change (manufacturer event)

# --------------------------------------------------------------------------- CiA 402 (drives)
ABORT_CONNECTION = 0x6007         # reaction to a communication loss: 3 = quick stop
QUICK_STOP_REACTION = 3
ERROR_CODE = 0x603F
CONTROLWORD, STATUSWORD = 0x6040, 0x6041
MODES, MODES_DISPLAY = 0x6060, 0x6061
CSP, HOMING = 8, 6                # modes of operation
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
TARGET_POSITION = 0x607A
HOME_OFFSET = 0x607C
HOMING_METHOD = 0x6098
VELOCITY_OFFSET = 0x60B1
INTERPOLATION_PERIOD = 0x60C2     # sub 1 value, sub 2 index: value x 10^index s

# controlword commands (CiA 402, Table 30)
CW_SHUTDOWN = 0x06
CW_SWITCH_ON = 0x07
CW_ENABLE = 0x0F
CW_DISABLE_VOLTAGE = 0x00
CW_QUICK_STOP = 0x02
CW_FAULT_RESET = 0x80
CW_HOMING_START = 0x10            # bit 4, with CW_ENABLE, in homing mode

# statusword bits
SW_FAULT = 1 << 3
SW_HOMING_ATTAINED = 1 << 12
SW_HOMING_ERROR = 1 << 13
SW_TARGET_REACHED = 1 << 10
_STATES = (   # (mask, value, name), CiA 402 Table 28
    (0x4F, 0x00, "NOT READY TO SWITCH ON"),
    (0x4F, 0x40, "SWITCH ON DISABLED"),
    (0x6F, 0x21, "READY TO SWITCH ON"),
    (0x6F, 0x23, "SWITCHED ON"),
    (0x6F, 0x27, "OPERATION ENABLED"),
    (0x6F, 0x07, "QUICK STOP ACTIVE"),
    (0x4F, 0x0F, "FAULT REACTION ACTIVE"),
    (0x4F, 0x08, "FAULT"),
)
STATUSWORD_OF = {"SWITCH ON DISABLED": 0x0250, "READY TO SWITCH ON": 0x0231, "SWITCHED ON": 0x0233,
                 "OPERATION ENABLED": 0x0237, "QUICK STOP ACTIVE": 0x0217,
                 "FAULT REACTION ACTIVE": 0x023F, "FAULT": 0x0238}


def drive_state(statusword: int) -> str:
    """The CiA 402 state a statusword reports (``"UNKNOWN"`` if none matches)."""
    for mask, value, name in _STATES:
        if statusword & mask == value:
            return name
    return "UNKNOWN"


# --------------------------------------------------------------------------- CiA 401 (I/O)
READ_INPUTS = 0x6000              # sub 1: 8 inputs, bit i = pressure switch of brake i (1 = released)
WRITE_OUTPUTS = 0x6200            # sub 1: 8 outputs, bit i = valve of brake i (1 = energised = released)
ERROR_MODE_OUTPUTS = 0x6206       # sub 1: bit set = that output takes its error value on a fault
ERROR_VALUE_OUTPUTS = 0x6207      # sub 1: the error values (0 = de-energised = engaged)

# --------------------------------------------------------------------------- CiA 406 (encoders)
ENC_UNITS_PER_REV = 0x6001
ENC_PRESET = 0x6003
ENC_POSITION = 0x6004
ENC_SPEED = 0x6030                # sub 1, counts/s

DEVICE_TYPES = {"drive": 0x0002_0192, "io": 0x0003_0191, "encoder": 0x0001_0196}

# Emergency error codes (CiA 301 Table 21, CiA 402 Annex) and what they mean on this arm.
EMCY_MEANINGS = {
    0x0000: "error reset or no error",
    0x1000: "generic error",
    0x2310: "continuous over-current at the motor",
    0x3210: "DC link over-voltage",
    0x4310: "drive over-temperature",
    0x5000: "device hardware",
    0x7305: "incremental sensor 1 fault (encoder signal lost)",
    0x8110: "CAN overrun (frames lost)",
    0x8130: "life guard or heartbeat error (the master went silent)",
    0x8611: "following error: the position error beyond its window",
    0xFF00: "device-specific",
}


def emcy_meaning(code: int) -> str:
    """A person's words for emergency code ``code`` (the class of its high byte if unknown)."""
    if code in EMCY_MEANINGS:
        return EMCY_MEANINGS[code]
    classes = {0x10: "generic", 0x20: "current", 0x30: "voltage", 0x40: "temperature",
               0x50: "device hardware", 0x60: "device software", 0x70: "additional modules",
               0x80: "monitoring", 0x90: "external error", 0xF0: "additional functions",
               0xFF: "device-specific"}
    return classes.get(code >> 8 & 0xF0 if code >> 8 != 0xFF else 0xFF, "unknown") + " error"


# --------------------------------------------------------------------------- PDOs
@dataclass(frozen=True)
class Entry:
    """One mapped object: index, subindex, and its struct format (little-endian)."""

    index: int
    subindex: int
    fmt: str

    @property
    def bits(self) -> int:
        return 8 * struct.calcsize("<" + self.fmt)

    @property
    def mapping(self) -> int:
        """The 32-bit mapping value of 0x16xx/0x1Axx: index << 16 | subindex << 8 | bits."""
        return self.index << 16 | self.subindex << 8 | self.bits


@dataclass(frozen=True)
class Pdo:
    """One PDO of a device: ``rx`` (master to device) or ``tx``, number 1..4, its entries."""

    direction: str
    number: int
    node_id: int
    transmission: int
    entries: tuple[Entry, ...]

    @property
    def cob_id(self) -> int:
        base = {("tx", 1): 0x180, ("rx", 1): 0x200, ("tx", 2): 0x280, ("rx", 2): 0x300}
        return base[(self.direction, self.number)] + self.node_id

    @property
    def comm_index(self) -> int:
        return (RPDO_COMM if self.direction == "rx" else TPDO_COMM) + self.number - 1

    @property
    def map_index(self) -> int:
        return (RPDO_MAP if self.direction == "rx" else TPDO_MAP) + self.number - 1

    @property
    def fmt(self) -> str:
        return "<" + "".join(e.fmt for e in self.entries)

    @functools.cached_property
    def _struct(self) -> struct.Struct:
        return struct.Struct(self.fmt)

    @property
    def size(self) -> int:
        return self._struct.size

    def pack(self, *values) -> bytes:
        return self._struct.pack(*values)

    def unpack(self, data: bytes) -> tuple:
        return self._struct.unpack_from(bytes(data[: self.size]))


@functools.lru_cache(maxsize=None)      # the cycle asks for them several times a SYNC
def pdos(device: CanDevice) -> tuple[Pdo, ...]:
    """The PDOs the hardware node maps on ``device`` (and the emulator honours).

    Drives: RPDO1 target position + velocity offset and TPDO1 position + velocity actual every
    SYNC; RPDO2 controlword and TPDO2 statusword + error code on change. I/O module: RPDO1
    valve outputs, TPDO1 pressure switches. Encoders: TPDO1 position + speed.
    """
    i = device.node_id
    if device.kind == "drive":
        return (Pdo("rx", 1, i, SYNCHRONOUS, (Entry(TARGET_POSITION, 0, "i"), Entry(VELOCITY_OFFSET, 0, "i"))),
                Pdo("rx", 2, i, EVENT, (Entry(CONTROLWORD, 0, "H"),)),
                Pdo("tx", 1, i, SYNCHRONOUS, (Entry(POSITION_ACTUAL, 0, "i"), Entry(VELOCITY_ACTUAL, 0, "i"))),
                Pdo("tx", 2, i, EVENT, (Entry(STATUSWORD, 0, "H"), Entry(ERROR_CODE, 0, "H"))))
    if device.kind == "io":
        return (Pdo("rx", 1, i, SYNCHRONOUS, (Entry(WRITE_OUTPUTS, 1, "B"),)),
                Pdo("tx", 1, i, SYNCHRONOUS, (Entry(READ_INPUTS, 1, "B"),)))
    return (Pdo("tx", 1, i, SYNCHRONOUS, (Entry(ENC_POSITION, 0, "I"), Entry(ENC_SPEED, 1, "h"))),)


@functools.lru_cache(maxsize=None)
def pdo(device: CanDevice, direction: str, number: int) -> Pdo:
    return next(p for p in pdos(device) if p.direction == direction and p.number == number)


def brake_bits(device: CanDevice, engaged: dict[str, bool]) -> int:
    """The I/O module's output byte for ``engaged`` (a valve is energised to release)."""
    return sum(1 << b for b, joint in enumerate(device.brakes) if not engaged.get(joint, True))


def frame_bits(data_bytes: int) -> int:
    """Bits on the wire of one standard (11-bit id) frame of ``data_bytes``, worst-case stuffing
    and the 3-bit interframe space included (ISO 11898-1: 34 stuffable + 8n bits of 47 + 8n)."""
    return 47 + 8 * data_bytes + (34 + 8 * data_bytes - 1) // 4


def bus_load(bus: CanopenBus) -> float:
    """Fraction of the bus the cyclic traffic takes at ``sync_rate``: SYNC and every synchronous
    PDO each cycle, plus every producer's heartbeat (event PDOs are rare and left out)."""
    per_sync = frame_bits(0)
    for d in bus.devices:
        per_sync += sum(frame_bits(p.size) for p in pdos(d) if p.transmission == SYNCHRONOUS)
    heartbeats = (len(bus.devices) + 1) * frame_bits(1) / bus.heartbeat
    return (per_sync * bus.sync_rate + heartbeats) / bus.bitrate


def counts_of(device: CanDevice, angle: float) -> int:
    """The device's count for joint ``angle`` (rad) once homed.

    A drive's count is the nearest (a setpoint, 400 000 counts a turn). A passive joint's
    encoder counts edges as the sim's encoder does: count n holds the angles from
    ``angle_of(n)`` up to one count above, so ``joint_states`` carries a count's lower edge in
    the joint's own direction and the laws' estimate (reading plus half a count) is unbiased.
    """
    u = (angle - device.offset) / device.radians_per_count
    if device.kind == "encoder":
        return device.direction * math.floor(u)
    return int(round(device.direction * u))


def angle_of(device: CanDevice, counts: int) -> float:
    """The joint angle (rad) of the device's count ``counts`` (an encoder's: its lower edge)."""
    return device.offset + device.direction * counts * device.radians_per_count


def interpolation_period(rate: float) -> tuple[int, int]:
    """0x60C2's (value, index) for one SYNC period at ``rate`` Hz: value x 10^index s."""
    period = 1.0 / rate
    for index in (-3, -4, -5, -6):
        value = period / 10.0 ** index
        if abs(value - round(value)) < 1e-9 and round(value) <= 255:
            return int(round(value)), index
    value = min(255, max(1, round(period / 1e-4)))
    return value, -4


def period_of(value: int, index: int) -> float:
    return value * 10.0 ** index if value > 0 else math.nan
