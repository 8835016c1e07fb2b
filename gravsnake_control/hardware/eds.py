"""Electronic data sheets (CiA 306) of the arm's three kinds of device, from the description.

``python -m gravsnake_control.hardware.eds`` writes ``config/canopen/{drive,io_module,encoder}.eds``
from ``config/prototype.yaml``; ``--check`` fails when the files differ from what the
description gives (test_hardware runs it for every description with a ``canopen:`` section).
The emulated bench builds its devices' object dictionaries from these files. Their defaults
are the factory's, not the arm's: PDOs off, no heartbeat, no reaction to a lost master
(0x6007 = 0, outputs keep their state on an error). The hardware node writes what the arm
needs at configure; a device left at its defaults misbehaves visibly on the bench.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gravsnake_control.hardware import objects as od
from gravsnake_control.robot.bus import CanDevice
from gravsnake_control.robot.description import config_dir, load_description

# CiA 301 data types
I8, I16, I32, U8, U16, U32, VSTR = 0x2, 0x3, 0x4, 0x5, 0x6, 0x7, 0x9
FILES = {"drive": "drive.eds", "io": "io_module.eds", "encoder": "encoder.eds"}
NAMES = {"drive": "CiA 402 servo drive (tilt, azimuth)", "io": "CiA 401 I/O module (brake valves, "
         "pressure switches)", "encoder": "CiA 406 incremental joint encoder"}


def _var(name, dtype, access, default, pdo=False):
    return {"ParameterName": name, "ObjectType": "0x7", "DataType": f"0x{dtype:04X}",
            "AccessType": access, "DefaultValue": default, "PDOMapping": "1" if pdo else "0"}


def _pdo_objects(direction: str, number: int) -> dict:
    comm = (od.RPDO_COMM if direction == "rx" else od.TPDO_COMM) + number - 1
    mapping = (od.RPDO_MAP if direction == "rx" else od.TPDO_MAP) + number - 1
    base = {("tx", 1): 0x180, ("rx", 1): 0x200, ("tx", 2): 0x280, ("rx", 2): 0x300}[(direction, number)]
    label = ("Receive" if direction == "rx" else "Transmit") + f" PDO {number}"
    return {
        (comm, None): ("ParameterName", label + " communication parameter", 3),
        (comm, 0): _var("Highest sub-index supported", U8, "const", "2"),
        (comm, 1): _var("COB-ID", U32, "rw", f"$NODEID+0x{od.COB_DISABLED | base:08X}"),
        (comm, 2): _var("Transmission type", U8, "rw", "255"),
        (mapping, None): ("ParameterName", label + " mapping parameter", 5),
        (mapping, 0): _var("Number of mapped objects", U8, "rw", "0"),
        **{(mapping, s): _var(f"Mapped object {s}", U32, "rw", "0x00000000") for s in range(1, 5)},
    }


def objects(device: CanDevice) -> dict:
    """The object dictionary of ``device``'s kind: {(index, sub or None for the record): fields}."""
    kind = device.kind
    out = {
        (od.DEVICE_TYPE, 0): _var("Device type", U32, "ro", f"0x{od.DEVICE_TYPES[kind]:08X}"),
        (od.ERROR_REGISTER, 0): _var("Error register", U8, "ro", "0"),
        (od.CONSUMER_HEARTBEAT, None): ("ParameterName", "Consumer heartbeat time", 2),
        (od.CONSUMER_HEARTBEAT, 0): _var("Highest sub-index supported", U8, "const", "1"),
        (od.CONSUMER_HEARTBEAT, 1): _var("Consumer heartbeat time 1", U32, "rw", "0x00000000"),
        (od.PRODUCER_HEARTBEAT, 0): _var("Producer heartbeat time", U16, "rw", "0"),
        (od.IDENTITY, None): ("ParameterName", "Identity object", 5),
        (od.IDENTITY, 0): _var("Highest sub-index supported", U8, "const", "4"),
        (od.IDENTITY, 1): _var("Vendor-ID", U32, "ro", f"0x{device.vendor_id:08X}"),
        (od.IDENTITY, 2): _var("Product code", U32, "ro", f"0x{device.product_code:08X}"),
        (od.IDENTITY, 3): _var("Revision number", U32, "ro", f"0x{device.revision:08X}"),
        (od.IDENTITY, 4): _var("Serial number", U32, "ro", "0x00000000"),
        (od.HOMING_TOKEN, 0): _var("Homing token (RAM; 0 after boot-up)", U32, "rw", "0x00000000"),
    }
    directions = sorted({(p.direction, p.number) for p in od.pdos(device)})
    for direction, number in directions:
        out.update(_pdo_objects(direction, number))
    if kind == "drive":
        out.update({
            (od.ABORT_CONNECTION, 0): _var("Abort connection option code", I16, "rw", "0"),
            (od.ERROR_CODE, 0): _var("Error code", U16, "ro", "0", pdo=True),
            (od.CONTROLWORD, 0): _var("Controlword", U16, "rw", "0", pdo=True),
            (od.STATUSWORD, 0): _var("Statusword", U16, "ro", "0", pdo=True),
            (od.MODES, 0): _var("Modes of operation", I8, "rw", "0"),
            (od.MODES_DISPLAY, 0): _var("Modes of operation display", I8, "ro", "0"),
            (od.POSITION_ACTUAL, 0): _var("Position actual value", I32, "ro", "0", pdo=True),
            (od.VELOCITY_ACTUAL, 0): _var("Velocity actual value", I32, "ro", "0", pdo=True),
            (od.TARGET_POSITION, 0): _var("Target position", I32, "rw", "0", pdo=True),
            (od.HOME_OFFSET, 0): _var("Home offset", I32, "rw", "0"),
            (od.HOMING_METHOD, 0): _var("Homing method", I8, "rw", "0"),
            (od.VELOCITY_OFFSET, 0): _var("Velocity offset", I32, "rw", "0", pdo=True),
            (od.INTERPOLATION_PERIOD, None): ("ParameterName", "Interpolation time period", 3),
            (od.INTERPOLATION_PERIOD, 0): _var("Highest sub-index supported", U8, "const", "2"),
            (od.INTERPOLATION_PERIOD, 1): _var("Interpolation time period value", U8, "rw", "1"),
            (od.INTERPOLATION_PERIOD, 2): _var("Interpolation time index", I8, "rw", "-3"),
        })
    elif kind == "io":
        for index, name, access in ((od.READ_INPUTS, "Read input 8-bit", "ro"),
                                    (od.WRITE_OUTPUTS, "Write output 8-bit", "rw"),
                                    (od.ERROR_MODE_OUTPUTS, "Error mode output 8-bit", "rw"),
                                    (od.ERROR_VALUE_OUTPUTS, "Error value output 8-bit", "rw")):
            out[(index, None)] = ("ParameterName", name, 2)
            out[(index, 0)] = _var("Highest sub-index supported", U8, "const", "1")
            out[(index, 1)] = _var(name + " 1", U8, access, "0", pdo=index in (od.READ_INPUTS, od.WRITE_OUTPUTS))
    else:
        out.update({
            (od.ENC_UNITS_PER_REV, 0): _var("Measuring units per revolution", U32, "ro", str(device.counts_per_rev)),
            (od.ENC_PRESET, 0): _var("Preset value", U32, "rw", "0"),
            (od.ENC_POSITION, 0): _var("Position value", U32, "ro", "0", pdo=True),
            (od.ENC_SPEED, None): ("ParameterName", "Speed value", 2),
            (od.ENC_SPEED, 0): _var("Highest sub-index supported", U8, "const", "1"),
            (od.ENC_SPEED, 1): _var("Speed value channel 1", I16, "ro", "0", pdo=True),
        })
    return out


def eds_text(device: CanDevice, robot: str) -> str:
    """The EDS file of ``device``'s kind (identity and resolution from the description)."""
    objs = objects(device)
    lines = ["; Generated by python -m gravsnake_control.hardware.eds from the description "
             f"'{robot}'; edit the description, not this file.",
             "[FileInfo]", f"FileName={FILES[device.kind]}", "FileVersion=1", "FileRevision=0",
             "EDSVersion=4.0", f"Description={NAMES[device.kind]}", "CreatedBy=gravsnake", "",
             "[DeviceInfo]", "VendorName=gravsnake emulated bench",
             f"VendorNumber=0x{device.vendor_id:08X}", f"ProductName={NAMES[device.kind]}",
             f"ProductNumber=0x{device.product_code:08X}", f"RevisionNumber=0x{device.revision:08X}",
             "BaudRate_1000=1", "SimpleBootUpMaster=0", "SimpleBootUpSlave=1", "Granularity=8",
             "NrOfRXPDO=" + str(sum(1 for p in od.pdos(device) if p.direction == "rx")),
             "NrOfTXPDO=" + str(sum(1 for p in od.pdos(device) if p.direction == "tx")), "LSS_Supported=0", ""]
    indices = sorted({i for i, _ in objs})
    mandatory = [i for i in indices if i in (od.DEVICE_TYPE, od.ERROR_REGISTER, od.IDENTITY)]
    manufacturer = [i for i in indices if 0x2000 <= i < 0x6000]
    optional = [i for i in indices if i not in mandatory and i not in manufacturer]
    for title, group in (("MandatoryObjects", mandatory), ("OptionalObjects", optional),
                         ("ManufacturerObjects", manufacturer)):
        lines += [f"[{title}]", f"SupportedObjects={len(group)}"]
        lines += [f"{k + 1}=0x{i:04X}" for k, i in enumerate(group)] + [""]
    for index in indices:
        record = objs.get((index, None))
        if record is None:
            lines.append(f"[{index:04X}]")
            lines += [f"{k}={v}" for k, v in objs[(index, 0)].items()] + [""]
            continue
        subs = sorted(s for i, s in objs if i == index and s is not None)
        lines += [f"[{index:04X}]", f"ParameterName={record[1]}", "ObjectType=0x9", f"SubNumber={len(subs)}", ""]
        for s in subs:
            lines.append(f"[{index:04X}sub{s}]")
            lines += [f"{k}={v}" for k, v in objs[(index, s)].items()] + [""]
    return "\n".join(lines)


def eds_dir() -> Path:
    return config_dir() / "canopen"


def expected_files(robot: str = "prototype") -> dict[str, str]:
    """{file name: text} of the EDS files that the description ``robot`` gives."""
    bus = load_description(robot).canopen
    out = {}
    for d in bus.devices:
        out.setdefault(FILES[d.kind], eds_text(d, robot))
    return out


def check(robot: str = "prototype", folder: Path | None = None) -> list[str]:
    """Problems of the EDS files in ``folder`` against the description ``robot`` (empty: none)."""
    folder = folder or eds_dir()
    problems = []
    for name, text in expected_files(robot).items():
        path = folder / name
        if not path.exists():
            problems.append(f"{path}: missing")
        elif _body(path.read_text()) != _body(text):
            problems.append(f"{path}: differs from what the description '{robot}' gives "
                            "(python -m gravsnake_control.hardware.eds)")
    return problems


def _body(text: str) -> str:
    return "\n".join(line for line in text.splitlines() if not line.startswith(";"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gravsnake_control.hardware.eds", description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="prototype", help="the description whose devices to write")
    ap.add_argument("--check", action="store_true", help="compare instead of writing; exit 1 on a difference")
    args = ap.parse_args(argv)
    if args.check:
        problems = check(args.robot)
        for p in problems:
            print(p, file=sys.stderr)
        return 1 if problems else 0
    eds_dir().mkdir(exist_ok=True)
    for name, text in expected_files(args.robot).items():
        (eds_dir() / name).write_text(text)
        print(f"wrote {eds_dir() / name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
