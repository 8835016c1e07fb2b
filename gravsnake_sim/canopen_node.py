"""``sim interface:=canopen``: the sim node's plant behind emulated CANopen devices.

The devices (:mod:`gravsnake_sim.canopen_devices`) sit on the bus the hardware node opens
(``bus_interface``, default ``udp_multicast``; ``socketcan`` on ``vcan0`` where a user has
one); nothing of the plant goes out on ROS but its true state for tests and plots:
``~/truth/joint_states`` (every joint and the azimuth, true angles, 100 Hz) and
``~/truth/brakes`` (the brakes' actual states, on change and at 10 Hz). Always real time: the
devices run on the wall clock, as real ones do.

Faults to inject, settable at run time (``docs/hardware.md``): ``fault_can_drop_rate``
(fraction of the devices' frames lost), ``fault_heartbeat_stop`` (a device stops its
heartbeat), ``fault_emcy`` (``device:0xCODE``: an EMCY and, on a drive, FAULT),
``fault_stuck_valve`` (a joint whose valve stops following its output),
``fault_lost_counts`` (``device:n``: an encoder loses n counts), ``fault_reboot`` (a device
restarts).
"""

from __future__ import annotations

import random
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState

from gravsnake_control.hardware.eds import eds_dir
from gravsnake_control.ros.ros_util import LATCHED_QOS, ns_to_stamp
from gravsnake_interfaces.msg import Brakes
from gravsnake_sim.canopen_devices import Bench, apply, view_of

CAN_FAULTS = ("fault_can_drop_rate", "fault_heartbeat_stop", "fault_emcy", "fault_stuck_valve",
              "fault_lost_counts", "fault_reboot")
TRUTH_PERIOD = 0.01          # s between two ~/truth/joint_states


def declare_canopen_parameters(node) -> None:
    """The sim node's parameters of ``interface:=canopen``: the bus and the faults."""
    from rcl_interfaces.msg import ParameterType
    from gravsnake_control.ros.ros_util import float_param, other_param
    S = ParameterType.PARAMETER_STRING
    other_param(node, "interface", "ros", S, "'ros': the drive side of docs/interfaces.md on ROS topics; "
                "'canopen': the plant behind emulated CANopen devices (canopen_node.py)",
                read_only=True, constraints="ros | canopen")
    other_param(node, "bus_interface", "udp_multicast", S, "canopen: python-can interface of the "
                "emulated bus (udp_multicast; socketcan on a vcan)", read_only=True)
    other_param(node, "bus_channel", "", S, "canopen: the bus channel ('' = the description's)", read_only=True)
    float_param(node, "fault_can_drop_rate", 0.0, "canopen: fraction of the devices' frames lost", 0.0, 1.0)
    for name, text in (("fault_heartbeat_stop", "a device that stops its heartbeat"),
                       ("fault_emcy", "'device:0xCODE': an EMCY (on a drive, FAULT too)"),
                       ("fault_stuck_valve", "a joint whose valve stops following its output"),
                       ("fault_lost_counts", "'device:n': an encoder loses n counts"),
                       ("fault_reboot", "a device that restarts (boot-up, counts lost)")):
        other_param(node, name, "", S, "canopen: " + text)


def check_interface(interface: str, mode: str) -> None:
    """RuntimeError (the node's start-up error) for an unknown interface or canopen in lock-step."""
    if interface not in ("ros", "canopen"):
        raise RuntimeError(f"parameter 'interface' must be 'ros' or 'canopen', not '{interface}'")
    if interface == "canopen" and mode == "fast":
        raise RuntimeError("interface 'canopen' runs in real time (its devices keep the wall clock): "
                           "mode must be 'realtime'")


def open_bus(interface: str, channel: str):
    """A python-can bus for the emulated devices (RuntimeError naming the bus on failure)."""
    import can
    kwargs = {"interface": interface, "channel": channel}
    if interface == "udp_multicast":
        kwargs["receive_own_messages"] = False
    try:
        return can.Bus(**kwargs)
    except Exception as e:   # python-can raises many kinds (OSError, CanInterfaceNotImplementedError, ...)
        raise RuntimeError(f"cannot open the emulated bus {interface} {channel}: {e}") from None


class CanopenFace:
    """The emulated bench's side of the sim node: devices, truth topics, injected faults."""

    def __init__(self, node, interface: str, channel: str, seed: int):
        self.node, self.plant, self.desc = node, node.plant, node.desc
        if self.desc.canopen is None:
            raise RuntimeError(f"the description '{self.desc.name}' has no 'canopen:' section")
        channel = channel or self.desc.canopen.channel
        self.bench = Bench(self.desc, open_bus(interface, channel), eds_dir(), seed=seed)
        self._rng = random.Random(seed)
        self.drop_rate = 0.0
        send = self.bench.network.send_message

        def lossy_send(can_id, data, remote=False):
            if self.drop_rate > 0.0 and self._rng.random() < self.drop_rate:
                return
            send(can_id, data, remote)
        self.bench.network.send_message = lossy_send
        self.problems: list[str] = []
        self._truth = node.create_publisher(JointState, "~/truth/joint_states", 10)
        self._truth_brakes = node.create_publisher(Brakes, "~/truth/brakes", LATCHED_QOS)
        self._diag = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._names = [*self.desc.joint_names, self.desc.azimuth.joint]
        self._last_brakes = None
        self._next_truth = 0.0
        self._next_brakes = 0.0
        self._next_diag = 0.0
        self._injected: list[str] = []
        node.get_logger().info(f"emulated CANopen bench on {interface} {channel}: "
                               + ", ".join(f"{d.name} (node {d.node_id})" for d in self.desc.canopen.devices))

    # ---------------------------------------------------------------- faults
    def check_fault(self, name: str, value) -> str | None:
        """Why ``value`` is not a valid setting of fault parameter ``name`` (None: it is)."""
        devices = {d.name: d for d in self.desc.canopen.devices}
        if name in ("fault_heartbeat_stop", "fault_reboot"):
            return None if value in ("", *devices) else f"{name}: '{value}' is not a device ({', '.join(devices)})"
        if name in ("fault_emcy", "fault_lost_counts"):
            if value == "":
                return None
            dev, _, number = str(value).partition(":")
            if dev not in devices:
                return f"{name}: '{dev}' is not a device ({', '.join(devices)})"
            try:
                int(number, 0)
            except ValueError:
                return f"{name}: '{value}' must be 'device:number'"
            if name == "fault_lost_counts" and devices[dev].kind != "encoder":
                return f"{name}: '{dev}' is not an encoder"
            return None
        if name == "fault_stuck_valve":
            return None if value in ("", *self.desc.passive_joint_names) else (
                f"{name}: '{value}' is not a braked joint ({', '.join(self.desc.passive_joint_names)})")
        return None

    def check_faults(self, params) -> str | None:
        for prm in params:
            reason = self.check_fault(prm.name, prm.value)
            if reason:
                return reason
        return None

    def inject_all(self, params) -> None:
        for prm in params:
            if prm.name in CAN_FAULTS:
                self.inject(prm.name, prm.value)

    def inject(self, name: str, value) -> None:
        devices = self.bench.devices
        if name == "fault_can_drop_rate":
            self.drop_rate = float(value)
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
            devices[self.desc.canopen.io.name].stuck.add(value)
        self._injected.append(f"{name}={value}")
        self.node.get_logger().warn(f"injected {name} = {value}")

    # ---------------------------------------------------------------- the loop
    def run(self, executor, stop, steps: int = 1) -> None:
        """Step the plant ``steps`` x ``dt`` per period of wall time with the devices around it
        (the period the node's joint_state_rate gives: the devices see the plant as fresh as
        the SYNC needs it); serve callbacks while waiting."""
        period = steps * self.plant.dt
        nxt = time.monotonic()
        try:
            while not stop.is_set():
                out = self.bench.tick(view_of(self.plant))
                for p in apply(self.plant, out):
                    if self.node._news(p):
                        self.node.get_logger().warn(p)
                self.plant.step(steps)
                self._publish(time.monotonic())
                nxt += period
                left = nxt - time.monotonic()
                while left > 0 and not stop.is_set():
                    executor.spin_once(timeout_sec=min(left, 0.1))
                    left = nxt - time.monotonic()
                if left < -0.1:
                    self.node.get_logger().warn(f"real time: {-left * 1e3:.0f} ms behind (the machine stalled)")
                    nxt = time.monotonic()
        finally:
            self.bench.close()

    def _publish(self, now: float) -> None:
        stamp = self.node.get_clock().now().nanoseconds
        if now >= self._next_truth:
            self._next_truth = now + TRUTH_PERIOD
            msg = JointState()
            ns_to_stamp(stamp, msg.header.stamp)
            msg.name = self._names
            msg.position = [*(float(x) for x in self.plant.positions), float(self.plant.azimuth)]
            msg.velocity = [*(float(x) for x in self.plant.velocities), float(self.plant.azimuth_velocity)]
            self._truth.publish(msg)
        state = self.plant.brake_state()
        if state != self._last_brakes or now >= self._next_brakes:
            self._next_brakes = now + 0.1
            self._last_brakes = state
            msg = Brakes()
            ns_to_stamp(stamp, msg.header.stamp)
            msg.name = list(state)
            msg.engaged = [bool(v) for v in state.values()]
            self._truth_brakes.publish(msg)
        if now >= self._next_diag:
            self._next_diag = now + 1.0
            self._publish_diagnostics(stamp)

    def _publish_diagnostics(self, stamp: int) -> None:
        problems = self.plant.diagnostics()
        arr = DiagnosticArray()
        ns_to_stamp(stamp, arr.header.stamp)
        st = DiagnosticStatus(name=f"gravsnake/sim ({self.node.get_fully_qualified_name()}): emulated bench",
                              hardware_id=self.desc.name)
        st.level = DiagnosticStatus.ERROR if problems else DiagnosticStatus.OK
        st.message = "; ".join(problems) if problems else "ok"
        st.values = [KeyValue(key=d.name, value=f"node {d.node_id}, NMT {self.bench.devices[d.name].nmt_state}"
                              + (f", {self.bench.devices[d.name].state}" if d.kind == "drive" else ""))
                     for d in self.desc.canopen.devices]
        st.values.append(KeyValue(key="injected", value=", ".join(self._injected) or "none"))
        arr.status = [st]
        self._diag.publish(arr)

