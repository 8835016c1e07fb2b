"""``sim interface:=canopen``: the sim node's plant behind emulated CANopen devices.

The devices (:mod:`gravsnake_sim.canopen_devices`) sit on the bus the hardware node opens
(``bus_interface``, default ``udp_multicast``; ``socketcan`` on ``vcan0`` where a user has
one); nothing of the plant goes out on ROS but its true state for tests and plots:
``~/truth/joint_states`` (every joint and the azimuth, true angles, 100 Hz) and
``~/truth/brakes`` (the brakes' actual states, on change and at 10 Hz). Always real time: the
plant and its devices run on the wall clock in a process of their own
(:class:`gravsnake_sim.canopen_bench.BenchProcess`), as real devices keep their time whatever a
PC does; this node relays.

Faults to inject, settable at run time (``docs/hardware.md``): ``fault_can_drop_rate``
(fraction of the devices' frames lost), ``fault_heartbeat_stop`` (a device stops its
heartbeat), ``fault_emcy`` (``device:0xCODE``: an EMCY and, on a drive, FAULT),
``fault_stuck_valve`` (a joint whose valve stops following its output),
``fault_lost_counts`` (``device:n``: an encoder loses n counts), ``fault_reboot`` (a device
restarts).
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from gravsnake_control.ros.ros_util import JOINT_STATES_WRITER_QOS, ns_to_stamp
from gravsnake_interfaces.msg import Brakes
from gravsnake_sim.canopen_bench import BenchProcess

CAN_FAULTS = ("fault_can_drop_rate", "fault_heartbeat_stop", "fault_emcy", "fault_stuck_valve",
              "fault_lost_counts", "fault_reboot")
# latched as /brakes/state (a late reader gets the state at once), 100 deep (see CanopenFace)
TRUTH_BRAKES_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)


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
    other_param(node, "homed", False, ParameterType.PARAMETER_BOOL, "canopen: the devices power up as "
                "homing earlier in this power cycle left them (the counts of the home configuration, "
                "one token), the arm since moved to the initial configuration", read_only=True)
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


class CanopenFace:
    """The emulated bench's ROS side in the sim node: truth topics, diagnostics, injected faults.
    The plant and its devices run in a process of their own (:class:`BenchProcess`)."""

    def __init__(self, node, interface: str, channel: str, seed: int, description: str, dynamics: str,
                 dt: float, steps: int, q0, homed: bool = False):
        self.node, self.desc = node, node.desc
        if self.desc.canopen is None:
            raise RuntimeError(f"the description '{self.desc.name}' has no 'canopen:' section")
        channel = channel or self.desc.canopen.channel
        self._problems: list[str] = []
        self.bench = BenchProcess(description, dynamics, dt, steps, q0, seed, interface, channel, homed,
                                  on_problem=self._problems.append)
        # Deep histories: a reliable write whose history is full of samples a slow reader has
        # not acknowledged blocks
        self._truth = node.create_publisher(JointState, "~/truth/joint_states", JOINT_STATES_WRITER_QOS)
        self._truth_brakes = node.create_publisher(Brakes, "~/truth/brakes", TRUTH_BRAKES_QOS)
        self._diag = node.create_publisher(DiagnosticArray, "/diagnostics", 100)
        self._names = [*self.desc.joint_names, self.desc.azimuth.joint]
        self._last_brakes = None
        self._sent = 0
        self._next_brakes = 0.0
        self._next_diag = 0.0
        self._injected: list[str] = []
        node.get_logger().info(f"emulated CANopen bench on {interface} {channel}: "
                               + ", ".join(f"{d.name} (node {d.node_id})" for d in self.desc.canopen.devices))

    # ---------------------------------------------------------------- faults
    def check_faults(self, params) -> str | None:
        for prm in params:
            reason = self.check_fault(prm.name, prm.value)
            if reason:
                return reason
        return None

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

    def inject_all(self, params) -> None:
        for prm in params:
            if prm.name in CAN_FAULTS and prm.value not in ("", None):
                self.bench.inject(prm.name, prm.value)
                self._injected.append(f"{prm.name}={prm.value}")
                self.node.get_logger().warn(f"injected {prm.name} = {prm.value}")
            elif prm.name == "fault_can_drop_rate":
                self.bench.inject(prm.name, prm.value)

    # ---------------------------------------------------------------- the loop
    def run(self, executor, stop, steps: int = 1) -> None:
        """Serve callbacks; publish each truth sample the bench process sends, and its problems."""
        try:
            while not stop.is_set():
                executor.spin_once(timeout_sec=0.005)
                while self._problems:
                    p = self._problems.pop(0)
                    if self.node._news(p):
                        self.node.get_logger().warn(p)
                if self.bench.truth_count != self._sent and self.bench.truth is not None:
                    self._sent = self.bench.truth_count
                    self._publish(self.bench.truth)
                if not self.bench.alive:
                    self.node.get_logger().error("the emulated bench's process ended")
                    break
        finally:
            self.bench.close()

    def _publish(self, truth) -> None:
        positions, velocities, azimuth, azimuth_velocity, state, problems, devices = truth
        now = time.monotonic()
        stamp = self.node.get_clock().now().nanoseconds
        msg = JointState()
        ns_to_stamp(stamp, msg.header.stamp)
        msg.name = self._names
        msg.position = [*(float(x) for x in positions), float(azimuth)]
        msg.velocity = [*(float(x) for x in velocities), float(azimuth_velocity)]
        self._truth.publish(msg)
        if state != self._last_brakes or now >= self._next_brakes:
            self._next_brakes = now + 0.1
            self._last_brakes = state
            b = Brakes()
            ns_to_stamp(stamp, b.header.stamp)
            b.name = list(state)
            b.engaged = [bool(v) for v in state.values()]
            self._truth_brakes.publish(b)
        if now >= self._next_diag:
            self._next_diag = now + 1.0
            arr = DiagnosticArray()
            ns_to_stamp(stamp, arr.header.stamp)
            st = DiagnosticStatus(name=f"gravsnake/sim ({self.node.get_fully_qualified_name()}): emulated bench",
                                  hardware_id=self.desc.name)
            st.level = DiagnosticStatus.ERROR if problems else DiagnosticStatus.OK
            st.message = "; ".join(problems) if problems else "ok"
            st.values = [KeyValue(key=name, value=f"NMT {nmt}" + (f", {drive}" if drive else ""))
                         for name, (nmt, drive) in devices.items()]
            st.values.append(KeyValue(key="injected", value=", ".join(self._injected) or "none"))
            arr.status = [st]
            self._diag.publish(arr)
