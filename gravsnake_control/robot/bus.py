"""The robot description's ``canopen:`` section: the devices on the arm's bus.

Each device is one CANopen node: the tilt and azimuth drives (CiA 402), the I/O module of the
brakes' valves and pressure switches (CiA 401) and one encoder per passive joint (CiA 406).
The hardware node checks the devices it finds against this section, and the emulated bench
(``sim interface:=canopen``) builds its devices from it; ``config/canopen/*.eds`` are generated
from it (``python -m gravsnake_control.hardware.eds``). Wiring and objects: ``docs/hardware.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

from gravsnake_control.errors import DescriptionError

PROFILES = {402: "drive", 401: "io", 406: "encoder"}


@dataclass(frozen=True)
class CanDevice:
    """One device on the bus.

    Attributes
    ----------
    name : str
        Its name in messages (``tilt_drive``, ``io_module``, ``encoder_2``, ...).
    node_id : int
        CANopen node id, 1..127.
    profile : int
        402 (drive), 401 (I/O module) or 406 (encoder).
    vendor_id, product_code, revision : int
        The identity object 0x1018 the device must report.
    joint : str
        The joint it drives or reads (drives, encoders); "" for the I/O module.
    counts_per_rev : int
        Position counts per revolution of the joint (drives: at the output shaft).
    direction : int
        +1 or -1: the sign of a joint angle increase in counts.
    offset : float
        Joint angle at count 0 after homing, rad (the mounting offset).
    homing_method : int
        CiA 402 homing method of a drive (35 or 37: on the current position).
    home_offset : float
        The joint angle a drive's homing sets, rad.
    brakes : tuple of str
        I/O module: the joints whose valve is output bit i and pressure switch input bit i.
    """

    name: str
    node_id: int
    profile: int
    vendor_id: int
    product_code: int
    revision: int
    joint: str = ""
    counts_per_rev: int = 0
    direction: int = 1
    offset: float = 0.0
    homing_method: int = 0
    home_offset: float = 0.0
    brakes: tuple[str, ...] = ()

    @property
    def kind(self) -> str:
        return PROFILES[self.profile]

    @property
    def radians_per_count(self) -> float:
        return 2.0 * math.pi / self.counts_per_rev


@dataclass(frozen=True)
class CanopenBus:
    """The bus and its timing.

    Attributes
    ----------
    bitrate : int
        bit/s (the bus-load figure in ``docs/hardware.md`` is computed for it).
    sync_rate : float
        SYNC frames per second: one exchange of every cyclic PDO, and one joint_states message.
    channel : str
        Default channel: the emulator's ``udp_multicast`` group (a real bench passes ``can0``).
    master_id : int
        The hardware node's own node id (its heartbeat's COB-ID is 0x700 + master_id).
    heartbeat : float
        Heartbeat producer time of the master and of every device, s.
    consumer_time : float
        Each device's consumer time of the master's heartbeat, s: silence that long and the
        device takes its error reaction; the master watches the devices with the same time.
    home : str
        The configuration of the description that homing assumes (one with ``stops: true``).
    devices : tuple of CanDevice
    """

    bitrate: int
    sync_rate: float
    channel: str
    master_id: int
    heartbeat: float
    consumer_time: float
    home: str
    devices: tuple[CanDevice, ...]

    def device(self, name: str) -> CanDevice:
        for d in self.devices:
            if d.name == name:
                return d
        raise DescriptionError(f"no CANopen device '{name}'; the bus has "
                               f"{', '.join(d.name for d in self.devices)}")

    def of_kind(self, kind: str) -> list[CanDevice]:
        return [d for d in self.devices if d.kind == kind]

    def drive_of(self, joint: str) -> CanDevice:
        return next(d for d in self.of_kind("drive") if d.joint == joint)

    @property
    def io(self) -> CanDevice:
        return self.of_kind("io")[0]


def _int(d: Mapping, key: str, where: str, lo: int, hi: int, default=None) -> int:
    value = d.get(key, default)
    if value is None:
        raise DescriptionError(f"{where}: '{key}' is missing")
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise DescriptionError(f"{where}.{key}: {value!r} must be an integer in [{lo}, {hi}]")
    return value


def _float(d: Mapping, key: str, where: str, default=None, positive=False) -> float:
    value = d.get(key, default)
    if value is None:
        raise DescriptionError(f"{where}: '{key}' is missing")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise DescriptionError(f"{where}.{key}: {value!r} is not a number") from None
    if not math.isfinite(x) or (positive and x <= 0):
        raise DescriptionError(f"{where}.{key}: {value!r} must be {'> 0' if positive else 'finite'}")
    return x


def _angle(d: Mapping, key: str, where: str) -> float:
    if key + "_deg" in d:
        return math.radians(_float(d, key + "_deg", where))
    return _float(d, key, where, default=0.0)


def parse_bus(data, source: str, joints: Sequence[str], passive: Sequence[str], azimuth: str,
              stop_configurations: Sequence[str]) -> CanopenBus:
    """Build the :class:`CanopenBus` of a description's ``canopen:`` mapping.

    Raises
    ------
    DescriptionError
        Naming the field that is missing or wrong: every passive joint needs an encoder and a
        brake bit, the tilt joint and the azimuth a drive, node ids are unique.
    """
    where = f"{source}: canopen"
    if not isinstance(data, Mapping):
        raise DescriptionError(f"{where} must be a mapping")
    devices = []
    for i, dd in enumerate(data.get("devices") or []):
        w = f"{where}.devices[{i}]"
        if not isinstance(dd, Mapping):
            raise DescriptionError(f"{w} must be a mapping")
        profile = _int(dd, "profile", w, 0, 0xFFFF)
        if profile not in PROFILES:
            raise DescriptionError(f"{w}.profile: {profile} must be one of {sorted(PROFILES)}")
        joint = str(dd.get("joint", ""))
        brakes = tuple(str(b) for b in dd.get("brakes") or ())
        if profile == 402 and joint not in (joints[0], azimuth):
            raise DescriptionError(f"{w}.joint: a drive moves '{joints[0]}' or '{azimuth}', not '{joint}'")
        if profile == 406 and joint not in passive:
            raise DescriptionError(f"{w}.joint: an encoder reads a passive joint ({', '.join(passive)}), "
                                   f"not '{joint}'")
        if profile == 401 and sorted(brakes) != sorted(passive):
            raise DescriptionError(f"{w}.brakes: {list(brakes)} must name every passive joint once "
                                   f"({', '.join(passive)})")
        direction = _int(dd, "direction", w, -1, 1, default=1)
        if direction == 0:
            raise DescriptionError(f"{w}.direction: must be +1 or -1")
        devices.append(CanDevice(
            name=str(dd.get("name") or f"node_{i}"),
            node_id=_int(dd, "node_id", w, 1, 127),
            profile=profile,
            vendor_id=_int(dd, "vendor_id", w, 0, 2**32 - 1),
            product_code=_int(dd, "product_code", w, 0, 2**32 - 1),
            revision=_int(dd, "revision", w, 0, 2**32 - 1),
            joint=joint,
            counts_per_rev=_int(dd, "counts_per_rev", w, 1, 2**31 - 1, default=0 if profile == 401 else None)
            if profile != 401 else 0,
            direction=direction,
            offset=_angle(dd, "offset", w),
            homing_method=_int(dd, "homing_method", w, -128, 127, default=0),
            home_offset=_angle(dd, "home_offset", w),
            brakes=brakes,
        ))
    kinds = [d.profile for d in devices]
    if kinds.count(401) != 1:
        raise DescriptionError(f"{where}.devices: needs exactly one I/O module (profile 401)")
    drives = sorted(d.joint for d in devices if d.profile == 402)
    if drives != sorted([joints[0], azimuth]):
        raise DescriptionError(f"{where}.devices: needs one drive for '{joints[0]}' and one for '{azimuth}'")
    read = [d.joint for d in devices if d.profile == 406]
    if sorted(read) != sorted(passive):
        wrong = [f"none reads {j}" for j in passive if j not in read] + \
                [f"{read.count(j)} read {j}" for j in passive if read.count(j) > 1]
        raise DescriptionError(f"{where}.devices: needs one encoder per passive joint "
                               f"({', '.join(passive)}): {', '.join(wrong)}")
    for d in devices:
        if d.profile == 402 and d.homing_method not in (35, 37):
            raise DescriptionError(f"{where}: {d.name}.homing_method {d.homing_method} is not supported "
                                   "(35 or 37: homing on the current position, the arm against its stops)")
    ids = [d.node_id for d in devices]
    master_id = _int(data, "master_id", where, 1, 127)
    if len(set(ids)) != len(ids) or master_id in ids:
        raise DescriptionError(f"{where}: node ids must be unique (devices {ids}, master {master_id})")
    names = [d.name for d in devices]
    if len(set(names)) != len(names):
        raise DescriptionError(f"{where}: device names repeat: {names}")
    home = str(data.get("home", ""))
    if home not in stop_configurations:
        raise DescriptionError(f"{where}.home: '{home}' must name a configuration with 'stops: true' "
                               f"(have: {', '.join(stop_configurations) or 'none'})")
    heartbeat = _float(data, "heartbeat", where, positive=True)
    consumer = _float(data, "consumer_time", where, positive=True)
    if consumer < 2 * heartbeat:
        raise DescriptionError(f"{where}.consumer_time: {consumer:g} s must be at least twice the "
                               f"heartbeat {heartbeat:g} s (one lost frame is not a dead master)")
    return CanopenBus(
        bitrate=_int(data, "bitrate", where, 10_000, 1_000_000),
        sync_rate=_float(data, "sync_rate", where, positive=True),
        channel=str(data.get("channel", "")),
        master_id=master_id,
        heartbeat=heartbeat,
        consumer_time=consumer,
        home=home,
        devices=tuple(devices),
    )
