"""Homing (``docs/hardware.md``): incremental encoders and drives count from nothing at power-up.

With every brake engaged and the links against their stops in the description's home
configuration, the passive encoders' preset (CiA 406 0x6003) makes each count the home angle,
each drive homes by its CiA 402 method (35/37: the current position is the home offset), and
a random token written to every device marks them homed. The devices keep both until they
power off or restart, so a restarted hardware node finds the arm homed (``Master.configure``).
"""

from __future__ import annotations

import math
import random
import threading
import time
from typing import Callable

from gravsnake_control.errors import BusError
from gravsnake_control.hardware import objects as od
from gravsnake_control.hardware.objects import STATE_TIMEOUT


def home(master, feedback: Callable[[str], None] = lambda phase: None):
    """Home the arm in the description's home configuration (every brake engaged, the links
    against their stops): the passive encoders' preset, the drives' homing method, a token
    in every device. Returns the first sample after it.

    Raises
    ------
    BusError
        Not active, a brake not engaged, or a drive's homing that failed.
    """
    if not master.active or master.fault is not None:
        raise BusError("hardware", "", "homing needs the node active and free of faults")
    if not master._brakes_read or not all(master._brakes_read.values()) or not all(master._engaged.values()):
        raise BusError(master.bus_spec.io.name, "pressure switches",
                       f"homing needs every brake engaged; read {master._brakes_read}")
    home = master.desc.configuration(master.bus_spec.home)
    feedback("ENCODERS")
    for dev in master.bus_spec.of_kind("encoder"):
        angle = home[master.desc.passive_joint_names.index(dev.joint)]
        master._write(dev, "preset value", od.ENC_PRESET, None, od.counts_of(dev, angle) & 0xFFFFFFFF)
    feedback("DRIVES")
    with master.lock:
        master.homed = False          # outputs hold the actual counts while the drives home
    for dev in master.bus_spec.of_kind("drive"):
        master._write(dev, "modes of operation (homing)", od.MODES, None, od.HOMING)
        master._write(dev, "controlword (homing start)", od.CONTROLWORD, None, od.CW_ENABLE | od.CW_HOMING_START)
        deadline = master.clock() + STATE_TIMEOUT
        while True:
            sw = master._check(dev, "statusword", od.STATUSWORD, None)
            if sw & od.SW_HOMING_ERROR:
                raise BusError(dev.name, "0x6041 (statusword)", f"homing error (method {dev.homing_method})")
            if sw & od.SW_HOMING_ATTAINED:
                break
            if master.clock() > deadline:
                raise BusError(dev.name, "0x6041 (statusword)", f"homing not attained after {STATE_TIMEOUT:g} s")
            time.sleep(0.005)
        # the homed count is the target before CSP takes targets again: no jump
        actual = master._check(dev, "position actual value", od.POSITION_ACTUAL, None)
        with master.lock:
            master._hold[dev.name] = actual
        master._write(dev, "controlword", od.CONTROLWORD, None, od.CW_ENABLE)
        master._write(dev, "modes of operation (CSP)", od.MODES, None, od.CSP)
    token = random.SystemRandom().randrange(1, 2**32)
    for dev in master.bus_spec.devices:
        master._write(dev, "homing token", od.HOMING_TOKEN, None, token)
    feedback("VERIFY")
    got = threading.Event()
    box: list = []
    with master.lock:
        master._tilt, master._tilt_at = (0.0, 0.0), -math.inf
        master.homed = True
        previous = master.on_sample

        def first(sample) -> None:
            previous(sample)
            if not box:
                box.append(sample)
                got.set()
        master.on_sample = first
    try:
        if not got.wait(STATE_TIMEOUT):
            raise BusError("hardware", "", "no sample after homing")
    finally:
        master.on_sample = previous
    return box[0]
