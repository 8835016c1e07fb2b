"""The hardware node: the drive side of ``docs/interfaces.md`` on the real arm's CANopen bus.

``ros2 run gravsnake hardware``, then ``ros2 lifecycle set /hardware configure``, ``activate``;
``ros2 action send_goal /hardware/home gravsnake_interfaces/action/Home {}`` once a power cycle.

A managed (lifecycle) node over :class:`gravsnake_control.hardware.master.Master`:

* configure: open the bus, check every device, write its objects (a refusal names the
  device and the object); cleanup closes the bus.
* activate: NMT start, the drives to OPERATION ENABLED, SYNC; every brake stays engaged.
* active: ``joint_states`` (once homed), ``brakes/state`` from the pressure switches;
  ``tilt/setpoint``, ``azimuth/setpoint``, ``brakes/command`` to the devices each SYNC.
* deactivate, shutdown, SIGINT: tilt 0, every brake engaged, drives disabled, NMT stopped,
  (shutdown and SIGINT) bus closed; each step logged with its confirmation.
* a fault (EMCY, drive fault, heartbeat lost, boot-up, a brake unconfirmed): the safe state,
  ERROR on ``/diagnostics`` and on ``hardware/fault`` (the controller aborts its goal with the
  reason), then the node deactivates itself: a new activate is needed.
"""

from __future__ import annotations

import logging
import math
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterType
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from sensor_msgs.msg import JointState

from gravsnake_control.errors import BusError, DescriptionError, OutcomeCode
from gravsnake_control.hardware.eds import eds_dir
from gravsnake_control.hardware.master import Fault, Sample
from gravsnake_control.hardware.process import MasterProcess
from gravsnake_control.hardware.objects import bus_load
from gravsnake_control.robot.description import load_description
from gravsnake_control.ros.ros_util import (
    AZIMUTH_SETPOINT, BRAKES_COMMAND, BRAKES_STATE, CONTROL_QOS, HARDWARE_FAULT, JOINT_STATES,
    JOINT_STATES_WRITER_QOS, LATCHED_QOS, TILT_QOS, TILT_SETPOINT, ns_to_stamp, other_param, run_node, stamp_to_ns,
)
from gravsnake_interfaces.action import Home
from gravsnake_interfaces.msg import AzimuthSetpoint, Brakes, Outcome, TiltSetpoint

DIAGNOSTICS_PERIOD = 1.0      # s between two /diagnostics when nothing changes
AUTOSTART_WAIT = 30.0         # s that autostart retries configure while the devices are silent


# canopen logs each SDO timeout and abort itself; the node says what failed, naming the object
logging.getLogger("canopen").setLevel(logging.CRITICAL)


def _logged(callback):
    """rclpy turns an exception in a transition callback into ERROR without a word: say it."""
    def run(self, state):
        try:
            return callback(self, state)
        except Exception as e:   # noqa: BLE001 - logged, then rclpy's error processing
            import traceback
            self.get_logger().error(f"{callback.__name__} failed: {e}\n{traceback.format_exc()}")
            raise
    run.__name__ = callback.__name__
    return run


class HardwareNode(LifecycleNode):
    """ROS face of the arm's CANopen master."""

    def __init__(self, **kwargs):
        super().__init__("hardware", **kwargs)
        S, B = ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_BOOL
        other_param(self, "robot_description", "prototype", S, "Robot description with a 'canopen:' "
                    "section: a name in config/ or a YAML path", read_only=True)
        other_param(self, "bus_interface", "udp_multicast", S, "python-can interface: socketcan on a "
                    "real bench (can0), udp_multicast for the emulated bench", read_only=True)
        other_param(self, "bus_channel", "", S, "Bus channel ('' = the description's: the emulated "
                    "bench's multicast group; can0 on a real bench)", read_only=True)
        other_param(self, "autostart", False, B, "Configure and activate at start-up (the emulated "
                    "bench, launch files); a real bench steps through the transitions by hand",
                    read_only=True)
        p = lambda n: self.get_parameter(n).value  # noqa: E731
        try:
            self.desc = load_description(p("robot_description"))
        except DescriptionError as e:
            raise RuntimeError(str(e)) from None
        if self.desc.canopen is None:
            raise RuntimeError(f"the description '{self.desc.name}' has no 'canopen:' section")
        # the bus in a process of its own: its heartbeat and SYNC keep time whatever ROS does
        self.master = MasterProcess(p("robot_description"), p("bus_interface"),
                                    p("bus_channel") or self.desc.canopen.channel, eds_dir(),
                                    log=lambda text: self.get_logger().info(text))
        self.master.on_sample = self._on_sample
        self.master.on_brakes = self._on_brakes
        self.master.on_fault = self._on_fault
        self._names = [*self.desc.joint_names, self.desc.azimuth.joint]
        self._timeout_ns = int(self.desc.servo.cmd_timeout * 1e9)
        self._js_pub = self.create_lifecycle_publisher(JointState, JOINT_STATES, JOINT_STATES_WRITER_QOS)
        self._brake_pub = self.create_publisher(Brakes, BRAKES_STATE, LATCHED_QOS)
        self._fault_pub = self.create_publisher(DiagnosticStatus, HARDWARE_FAULT, LATCHED_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        group = ReentrantCallbackGroup()
        self.create_subscription(TiltSetpoint, TILT_SETPOINT, self._on_tilt, TILT_QOS)
        self.create_subscription(Brakes, BRAKES_COMMAND, self._on_brakes_command, CONTROL_QOS)
        self.create_subscription(AzimuthSetpoint, AZIMUTH_SETPOINT, self._on_azimuth, CONTROL_QOS)
        self._home_server = ActionServer(self, Home, "~/home", execute_callback=self._home,
                                         goal_callback=self._home_goal, cancel_callback=lambda g: CancelResponse.REJECT,
                                         callback_group=group)
        self._state = "unconfigured"
        self._problem = ""
        self._deactivate_due = threading.Event()
        self.create_timer(0.02, self._poll)
        self._next_diag = 0.0
        self._next_try = 0.0
        self._publish_fault(None)
        load = bus_load(self.desc.canopen)
        self.get_logger().info(f"'{self.desc.name}': {len(self.desc.canopen.devices)} devices, SYNC at "
                               f"{self.desc.canopen.sync_rate:g} Hz ({100 * load:.0f} % of the bus); "
                               "unconfigured")
        # autostart: configure until the devices answer (they may power up after the node), from
        # the first timer tick: the bus's threads must not start before run_node's full garbage
        # collection, which holds the GIL for long enough to miss the devices' heartbeats
        self._autostart_until = time.monotonic() + AUTOSTART_WAIT if p("autostart") else None

    # ---------------------------------------------------------------- lifecycle
    @_logged
    def on_configure(self, state) -> TransitionCallbackReturn:
        try:
            self.master.configure()
        except BusError as e:
            return self._refuse("configure", e)
        self._state, self._problem = "inactive", ""
        self._publish_diagnostics(force=True)
        return TransitionCallbackReturn.SUCCESS

    @_logged
    def on_activate(self, state) -> TransitionCallbackReturn:
        try:
            self.master.activate()
        except BusError as e:
            self.master.deactivate()
            return self._refuse("activate", e)
        self._state, self._problem = "active", ""
        self._publish_fault(None)
        self._publish_diagnostics(force=True)
        return super().on_activate(state)

    @_logged
    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self._safe_stop("deactivate")
        self._state = "inactive"
        self._publish_diagnostics(force=True)
        return super().on_deactivate(state)

    @_logged
    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self.master.close()
        self._state = "unconfigured"
        self._publish_diagnostics(force=True)
        return TransitionCallbackReturn.SUCCESS

    @_logged
    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self.close()
        return TransitionCallbackReturn.SUCCESS

    @_logged
    def on_error(self, state) -> TransitionCallbackReturn:
        self.close()
        return TransitionCallbackReturn.SUCCESS

    def close(self) -> None:
        """Shutdown and SIGINT: the deactivation's steps, then the bus closed."""
        if self.master.active:
            self._safe_stop("shutdown")
        self.master.close()
        self.get_logger().info("shutdown: bus closed")
        self._state = "finalized"

    def _safe_stop(self, why: str) -> None:
        for step in self.master.deactivate():
            if step.startswith("NOT"):     # one severity per call site (rclpy's logger insists)
                self.get_logger().error(f"{why}: {step}")
            else:
                self.get_logger().info(f"{why}: {step}")

    def _refuse(self, transition: str, e: BusError) -> TransitionCallbackReturn:
        problem = f"{transition} refused: {e}"
        if problem != self._problem:          # autostart's retries: each reason once
            self.get_logger().error(problem)
        self._problem = problem
        self._publish_diagnostics(force=True)
        return TransitionCallbackReturn.FAILURE

    # ---------------------------------------------------------------- the bus's callbacks (its threads)
    def _on_sample(self, sample: Sample) -> None:
        msg = JointState()
        ns_to_stamp(sample.stamp_ns, msg.header.stamp)
        msg.name = self._names
        msg.position = sample.positions
        msg.velocity = sample.velocities
        self._js_pub.publish(msg)

    def _on_brakes(self, state: dict) -> None:
        msg = Brakes()
        ns_to_stamp(self.get_clock().now().nanoseconds, msg.header.stamp)
        msg.name = list(state)
        msg.engaged = [bool(v) for v in state.values()]
        self._brake_pub.publish(msg)

    def _on_fault(self, fault: Fault) -> None:
        self._problem = f"FAULT {fault}"
        self.get_logger().error(f"{self._problem}: safe state (tilt 0 or held, every brake engaged); "
                                "deactivating, a new activate is needed")
        self._publish_fault(fault)
        self._publish_diagnostics(force=True)
        self._deactivate_due.set()

    def _autostart(self) -> None:
        if self._autostart_until is None:
            return
        if self._state == "unconfigured" and time.monotonic() < self._autostart_until:
            self.trigger_configure()
        if self._state == "inactive":
            self._autostart_until = None
            self.trigger_activate()

    def _poll(self) -> None:
        """On the executor: autostart's retries, the deactivation a fault asked for, and the
        periodic diagnostics."""
        if self._autostart_until is not None and time.monotonic() >= self._next_try:
            self._next_try = time.monotonic() + 0.5
            self._autostart()
        if self._deactivate_due.is_set() and self._state == "active":
            self._deactivate_due.clear()
            self.trigger_deactivate()
        self._publish_diagnostics()

    # ---------------------------------------------------------------- commands
    def _fresh(self, msg, what: str, taken: str = "") -> bool:
        age = self.get_clock().now().nanoseconds - stamp_to_ns(msg.header.stamp)
        if age > self._timeout_ns:
            self.get_logger().warn(f"ignoring a stale {what} ({age * 1e-9:.3f} s old){taken}",
                                   throttle_duration_sec=2.0)
            return False
        return True

    def _on_tilt(self, msg: TiltSetpoint) -> None:
        lower, upper = self.desc.links[0].lower, self.desc.links[0].upper
        if not (math.isfinite(msg.position) and math.isfinite(msg.velocity) and math.isfinite(msg.acceleration)
                and lower <= msg.position <= upper):
            self.get_logger().error(f"ignoring a tilt setpoint {msg.position!r} rad outside [{lower:g}, {upper:g}] "
                                    "or not finite", throttle_duration_sec=2.0)
            return
        if self._fresh(msg, "tilt setpoint"):
            self.master.set_tilt(msg.position, msg.velocity, msg.acceleration)

    def _on_azimuth(self, msg: AzimuthSetpoint) -> None:
        az = self.desc.azimuth
        if not (math.isfinite(msg.position) and math.isfinite(msg.velocity) and az.lower <= msg.position <= az.upper):
            self.get_logger().error(f"ignoring an azimuth setpoint {msg.position!r} rad outside its limits "
                                    "or not finite", throttle_duration_sec=2.0)
            return
        if self._fresh(msg, "azimuth setpoint"):
            self.master.set_azimuth(msg.position, msg.velocity, msg.hold)

    def _on_brakes_command(self, msg: Brakes) -> None:
        known = set(self.desc.passive_joint_names)
        if len(msg.name) != len(msg.engaged) or not set(msg.name) <= known:
            self.get_logger().error(f"ignoring a brake command naming {list(msg.name)} "
                                    f"({len(msg.engaged)} flags); braked joints: {sorted(known)}",
                                    throttle_duration_sec=2.0)
            return
        engaged = dict(zip(msg.name, (bool(e) for e in msg.engaged)))
        if self._fresh(msg, "brake command", "; only its engagements taken"):
            self.master.set_brakes(engaged)
        elif any(engaged.values()):
            # engaging is the safe direction: a late lock still locks, a late release is not taken
            self.master.set_brakes({j: True for j, e in engaged.items() if e}, keepalive=False)

    # ---------------------------------------------------------------- homing
    def _home_goal(self, goal) -> GoalResponse:
        return GoalResponse.ACCEPT

    def _home(self, handle) -> Home.Result:
        result = Home.Result()
        result.outcome = Outcome()

        def feedback(phase: str) -> None:
            fb = Home.Feedback()
            fb.phase = phase
            handle.publish_feedback(fb)
        try:
            if self._state != "active":
                raise BusError("hardware", "", f"homing needs the node active (it is {self._state})")
            sample = self.master.home(feedback)
        except BusError as e:
            result.success = False
            result.outcome.code = int(OutcomeCode.NOT_READY if "needs" in str(e) else OutcomeCode.HARDWARE_FAULT)
            result.outcome.message = f"homing refused: {e}"
            self.get_logger().error(result.outcome.message)
            handle.abort()
            return result
        result.success = True
        result.outcome.code = int(OutcomeCode.SUCCESSFUL)
        result.name = self._names
        result.position = sample.positions
        result.outcome.message = "homed: " + ", ".join(
            f"{n} {math.degrees(q):.2f} deg" for n, q in zip(self._names, sample.positions))
        self.get_logger().info(result.outcome.message)
        self._publish_diagnostics(force=True)
        handle.succeed()
        return result

    # ---------------------------------------------------------------- status
    def _publish_fault(self, fault: Fault | None) -> None:
        st = DiagnosticStatus(name=fault.device if fault else "hardware", hardware_id=self.desc.name)
        st.level = DiagnosticStatus.ERROR if fault else DiagnosticStatus.OK
        st.message = str(fault) if fault else "no fault"
        st.values = [KeyValue(key="code", value=f"0x{fault.code:04X}" if fault else "0")]
        self._fault_pub.publish(st)

    def _publish_diagnostics(self, force: bool = False) -> None:
        now = self.get_clock().now().nanoseconds * 1e-9
        if not force and now < self._next_diag:
            return
        self._next_diag = now + DIAGNOSTICS_PERIOD
        arr = DiagnosticArray()
        ns_to_stamp(self.get_clock().now().nanoseconds, arr.header.stamp)
        st = DiagnosticStatus(name=f"gravsnake/hardware ({self.get_fully_qualified_name()})",
                              hardware_id=self.desc.name)
        fault = self.master.fault
        if self._problem or fault is not None:
            st.level, st.message = DiagnosticStatus.ERROR, self._problem or f"FAULT {fault}"
        elif self._state == "active" and not self.master.homed:
            st.level = DiagnosticStatus.WARN
            st.message = "not homed: no joint_states until the arm is homed (~/home, every brake engaged, " \
                         f"the arm in '{self.desc.canopen.home}')"
        else:
            st.level, st.message = DiagnosticStatus.OK, self._state
        st.values = [KeyValue(key="state", value=self._state), KeyValue(key="homed", value=str(self.master.homed)),
                     KeyValue(key="bus", value=f"{self.master.interface} {self.master.channel}")]
        if fault is not None:
            st.values += [KeyValue(key="device", value=fault.device),
                          KeyValue(key="error_code", value=f"0x{fault.code:04X}"),
                          KeyValue(key="meaning", value=fault.text)]
        arr.status = [st]
        self._diag_pub.publish(arr)


def main(args=None) -> int:
    return run_node(HardwareNode, args=args, on_shutdown=lambda node: node.close())


if __name__ == "__main__":
    raise SystemExit(main())
