"""The emulated CANopen bench through the real processes, in real time.

``sim interface:=canopen`` (full dynamics: the plant behind two CiA 402 drives, a CiA 401 I/O
module and two CiA 406 encoders on python-can's udp_multicast bus), ``hardware`` (autostart:
configure and activate), ``controller`` and ``sequencer``, as a bench would run them. The bus
group is this session's own (its ROS domain in the address). The tests read the plant's
truth (``sim/truth/...``), never the hardware's own word, for what the arm did.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import pytest
import yaml

from gravsnake_control.ros.ros_util import stamp_to_ns
from rostools import Client, NodeProcess, wait_until

D = math.pi / 180
COUNT = 2 * math.pi / 4000
ROOT = Path(__file__).resolve().parents[1]
CHANNEL = f"239.74.{int(os.environ.get('ROS_DOMAIN_ID', '0')) % 250 + 1}.7"
pytestmark = [pytest.mark.ros, pytest.mark.slow]
# The bus's processes (the emulated devices, the hardware node) run at a higher priority than
# the controller, the sequencer and the tests, as on a bench (docs/hardware.md): a 2-core
# machine loaded by an admission must not hold a heartbeat past the 0.1 s consumer time.
BUS_NICE = -10
# The controller answers each joint_states: above the sequencer and the test (a 500 Hz bench
# keeps both cores of a 2-core machine busy), below the bus, as its admissions are bursts of CPU.
CONTROLLER_NICE = -5
# The fault, homing and configure tests run the bench at a fifth of the description's SYNC rate
# (a copy of the description), and so at a fifth of the bus processes' CPU; experiment 1 runs
# at the description's 500 Hz.
FAULT_SYNC_RATE = 100.0
ERROR = b"\x02"      # DiagnosticStatus.ERROR (a byte field in rclpy)


class Bench:
    """The four processes and a client that records what the tests look at."""

    def __init__(self, tmp_path, controller: bool = True, initial: str = "home", homed: bool = False,
                 sync_rate: float | None = FAULT_SYNC_RATE, readings: bool = True):
        self.tmp_path = tmp_path
        self.description = "prototype" if sync_rate is None else _description(
            tmp_path, f"sync_{sync_rate:g}", lambda can: can.update(sync_rate=sync_rate))
        self.procs = {"sim": NodeProcess("sim", {"interface": "canopen", "bus_channel": CHANNEL, "homed": homed,
                                                 "initial_configuration": initial, "seed": 3,
                                                 "robot_description": self.description}, tmp_path,
                                         nice=BUS_NICE, env={"RMW_FASTRTPS_PUBLICATION_MODE": "ASYNCHRONOUS"})}
        if controller:
            for exe in ("controller", "sequencer"):
                self.procs[exe] = NodeProcess(exe, {"robot_description": "prototype"}, tmp_path,
                                              nice=CONTROLLER_NICE if exe == "controller" else 0)
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from gravsnake_interfaces.action import DeployLink, Home, MoveLink
        from gravsnake_interfaces.msg import Brakes
        from sensor_msgs.msg import JointState
        # every endpoint of the test's own before the hardware node starts: DDS discovers them
        # while it configures, not mid-move (a publish waits on a reader's discovery)
        self.client = Client()
        if readings:      # a 500 Hz reader in this process: CPU the bench's controller needs
            self.client.record(JointState, "/joint_states", keep=5000)
        self.client.record(JointState, "/sim/truth/joint_states", keep=5000)
        self.client.record(Brakes, "/sim/truth/brakes", keep=5000)
        self.client.record(DiagnosticArray, "/diagnostics", keep=5000)
        self.client.record(DiagnosticStatus, "/hardware/fault", keep=100)
        self.actions = {}
        if controller:
            self.actions = {name: self.client.action_client(kind, name, timeout=60) for kind, name in (
                (DeployLink, "/sequencer/deploy_link"), (MoveLink, "/controller/move_link"))}
            # the hardware node last, once the others are up: their start-up is the one burst of
            # CPU that could hold the emulated devices' heartbeats past the consumer time
            for exe in ("controller", "sequencer"):
                wait_until(lambda: "ready" in self.procs[exe].output(), 60, f"the {exe} ready")
        wait_until(lambda: "emulated CANopen bench" in self.procs["sim"].output(), 60, "the bench's devices")
        self.start_hardware()
        self.actions["/hardware/home"] = self.client.action_client(Home, "/hardware/home", timeout=30)
        self._handshake("hardware")

    def _handshake(self, node: str) -> None:
        """A parameter read answered by ``node`` (asked again until it is): the node has matched
        this client's readers. An action server's answer to a reader not yet matched after
        100 ms is dropped by rmw_fastrtps (ros2/rmw_fastrtps#467): the Home goal waits for this."""
        self.client.get_parameters(node, ["autostart"], timeout=30)

    def start_hardware(self, description: str | None = None) -> NodeProcess:
        self.procs["hardware"] = NodeProcess("hardware", {"bus_channel": CHANNEL, "autostart": True,
                                                          "robot_description": description or self.description},
                                             self.tmp_path,
                                                nice=BUS_NICE, env={"RMW_FASTRTPS_PUBLICATION_MODE": "ASYNCHRONOUS"})
        return self.procs["hardware"]

    def truth(self) -> dict:
        js = wait_until(lambda: self.client.last("/sim/truth/joint_states"), 10, "the plant's truth")
        return dict(zip(js.name, js.position))

    def hardware_status(self):
        for arr in reversed(self.client.messages("/diagnostics")):
            for st in arr.status:
                if st.name.startswith("gravsnake/hardware"):
                    return st
        return None

    def home(self):
        from gravsnake_interfaces.action import Home
        ac = self.actions["/hardware/home"]
        wait_until(lambda: "active: SYNC" in self.procs["hardware"].output(), 30, "the hardware node active")
        gh = self.client.send_goal(ac, Home.Goal())
        assert gh.accepted
        return self.client.result(gh, 20)[1]

    def close(self) -> None:
        self.client.close()
        # the bus's master before its devices: a device that goes first is a lost heartbeat
        for p in sorted(self.procs.values(), key=lambda p: p.name == "sim"):
            if p.alive():
                p.stop()
            assert "Traceback" not in p.output(), p.name + ":\n" + p.output()[-3000:]


@pytest.fixture
def bench(tmp_path):
    b = Bench(tmp_path)
    yield b
    b.close()


def _link_goal(target):
    from gravsnake_interfaces.action import DeployLink
    return DeployLink.Goal(joint="joint_2", target=target)


def _lower_edges_of_the_truth(b) -> None:
    """joint_states carries each passive joint's count by its lower edge (docs/interfaces.md):
    the plant's angle lies within one count above it."""
    read = dict(zip(b.client.last("/joint_states").name, b.client.last("/joint_states").position))
    truth = b.truth()
    for j in ("joint_2", "joint_3"):
        assert 0.0 <= truth[j] - read[j] < COUNT, (j, read[j] / D, truth[j] / D)
    assert abs(read["joint_1"] - truth["joint_1"]) < 1e-4


def test_homing_and_a_restart_that_keeps_it(bench):
    """Before homing: no joint_states, the diagnostics say why, a move is refused. After it
    every joint reads the plant within one count; a restart of the hardware node keeps the
    homing (joint_states at once, no new homing)."""
    from gravsnake_interfaces.action import MoveLink
    b = bench
    wait_until(lambda: "active: SYNC" in b.procs["hardware"].output(), 30, "the hardware node active")
    wait_until(lambda: b.hardware_status() is not None and "not homed" in b.hardware_status().message, 10,
               "diagnostics saying 'not homed'")
    assert b.client.last("/joint_states") is None
    # the controller refuses a move at once (the sequencer would wait its ready_timeout first)
    move = b.actions["/controller/move_link"]
    refused = b.client.result(b.client.send_goal(move, MoveLink.Goal(joint="joint_2", target=50 * D, release=True)),
                              30)[1]
    assert not refused.success and "joint_states" in refused.outcome.message, refused.outcome.message

    res = b.home()
    assert res.success, res.outcome.message
    wait_until(lambda: b.client.last("/joint_states") is not None, 5, "joint_states after homing")
    _lower_edges_of_the_truth(b)

    b.procs["hardware"].stop()
    before = b.client.last("/joint_states").header.stamp
    hw = b.start_hardware()
    wait_until(lambda: "active: SYNC" in hw.output(), 30, "the restarted hardware node active")
    assert "; homed" in hw.output(), hw.output()
    wait_until(lambda: b.client.last("/joint_states").header.stamp.sec > before.sec + 1, 5,
               "joint_states without homing again")
    _lower_edges_of_the_truth(b)


def experiment_1(tmp_path):
    """Experiment 1 (joint_2 35 -> 50 deg, the default law) at the description's SYNC rate on a
    bench homed earlier in this power cycle (the sim's ``homed``: the hardware node finds the
    token, as after a restart). Returns the goal's result and the plant's error after the lock
    (rad, from ``sim/truth``). bench/bench_canopen_exp1.py runs it again and again."""
    b = Bench(tmp_path, initial="experiment_1", homed=True, sync_rate=None, readings=False)
    try:
        wait_until(lambda: "active: SYNC" in b.procs["hardware"].output(), 30, "the hardware node active")
        assert "; homed" in b.procs["hardware"].output(), b.procs["hardware"].output()
        done = b.client.result(b.client.send_goal(b.actions["/sequencer/deploy_link"], _link_goal(50 * D)), 60)[1]
        if not done.success:
            return done, math.nan
        wait_until(lambda: b.client.last("/sim/truth/brakes") is not None
                   and all(b.client.last("/sim/truth/brakes").engaged), 5, "every brake engaged (truth)")
        locked = b.client.last("/sim/truth/brakes").header.stamp
        wait_until(lambda: b.client.last("/sim/truth/joint_states").header.stamp.sec > locked.sec, 3,
                   "a truth sample after the lock")
        return done, b.truth()["joint_2"] - 50 * D
    finally:
        b.close()


def test_experiment_1_on_the_bench(tmp_path):
    """Done, and within 0.1 deg of the target on the plant's truth. How near its bound the move
    comes in real time is a speed: bench/bench_canopen_exp1.py measures it run after run."""
    done, error = experiment_1(tmp_path)
    assert done.success, done.outcome.message
    print(f"experiment 1 on the bench: error {error / D:+.3f} deg, {done.report.move_time:.3f} s, "
          f"{done.report.move_time / done.report.minimum_time:.2f}x the bound")
    assert abs(error) < 0.1 * D, error / D


def _released(b) -> bool:
    st = b.client.last("/sim/truth/brakes")
    return st is not None and not all(st.engaged)


def _start_move(b, target=35 * D):
    """Home, start a DeployLink of joint_2 out of the fold (the first move of a deployment)
    and wait until its brake is released on the plant: mid-move."""
    assert b.home().success
    link = b.actions["/sequencer/deploy_link"]
    gh = b.client.send_goal(link, _link_goal(target))
    assert gh.accepted
    wait_until(lambda: _released(b), 20, "joint_2 released on the plant")
    return gh


def test_hardware_node_killed_mid_move_the_devices_engage_the_brakes(bench):
    """SIGKILL of the hardware node with joint_2 released: the I/O module's own heartbeat
    consumer (0.1 s) de-energises the valves; the brakes engage within the consumer time plus
    one engage delay (0.03 s) of the kill, read on the plant's truth."""
    b = bench
    _start_move(b)
    # no controller: a move's own brake engagement must not pass for the devices' reaction
    b.procs["controller"].kill()
    wait_until(lambda: _released(b), 1, "joint_2 still released after the controller's end")
    # on the truth's own time line (its stamps are the system clock): a test process that the
    # machine's load holds up reads the topic late, not the devices' reaction
    killed = time.time_ns()
    b.procs["hardware"].kill()

    def engaged_at():
        return next((ns for m in b.client.messages("/sim/truth/brakes")
                     if (ns := stamp_to_ns(m.header.stamp)) > killed and all(m.engaged)), None)
    elapsed = (wait_until(engaged_at, 2, "every brake engaged by the devices") - killed) * 1e-9
    assert elapsed <= 0.1 + 0.03 + 0.05, elapsed      # consumer time + engage delay + the truth's publication
    print(f"brakes engaged {elapsed * 1e3:.0f} ms after SIGKILL")


@pytest.mark.parametrize("fault, value, device, words", [
    ("fault_emcy", "tilt_drive:0x2310", "tilt_drive", "0x2310"),
    ("fault_heartbeat_stop", "io_module", "io_module", "heartbeat lost"),
])
def test_a_device_fault_mid_move_ends_in_the_safe_state_with_its_reason(bench, fault, value, device, words):
    b = bench
    gh = _start_move(b)
    assert all(r.successful for r in b.client.set_parameters("sim", {fault: value}))
    status, res = b.client.result(gh, 20)
    assert not res.success
    assert device in res.outcome.message and words in res.outcome.message, res.outcome.message
    wait_until(lambda: not _released(b), 2, "every brake engaged (truth)")
    st = b.hardware_status()
    wait_until(lambda: b.hardware_status().level == ERROR and device in b.hardware_status().message, 5,
               f"an ERROR on /diagnostics naming {device}")
    assert any(kv.key == "error_code" for kv in b.hardware_status().values), st
    # deactivated: NMT stopped, confirmed by every heartbeat still heard (a silent device
    # cannot confirm it, and the line says so)
    wait_until(lambda: "NMT stopped" in b.procs["hardware"].output(), 10, "the node deactivated")


def test_a_stuck_valve_is_a_fault_naming_its_joint(bench):
    b = bench
    assert b.home().success
    assert all(r.successful for r in b.client.set_parameters("sim", {"fault_stuck_valve": "joint_2"}))
    link = b.actions["/sequencer/deploy_link"]
    res = b.client.result(b.client.send_goal(link, _link_goal(35 * D)), 30)[1]
    assert not res.success
    assert "joint_2" in res.outcome.message and ("valve" in res.outcome.message or "brake" in res.outcome.message), \
        res.outcome.message
    wait_until(lambda: b.hardware_status().level == ERROR and "joint_2" in b.hardware_status().message, 5,
               "an ERROR on /diagnostics naming joint_2's valve")


def _description(tmp_path, name, change) -> str:
    data = yaml.safe_load((ROOT / "config" / "prototype.yaml").read_text())
    change(data["canopen"])
    path = tmp_path / f"bench_{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def test_configure_refused_names_the_device(tmp_path):
    """A description whose identity the bench does not match, then one that names a node id no
    device answers: each configure is refused with the device and the object named."""
    b = Bench(tmp_path, controller=False)
    try:
        wait_until(lambda: "active: SYNC" in b.procs["hardware"].output(), 30, "the bench's own node active")
        for name, change, words in (
                ("identity", lambda can: can["devices"][3].update(product_code=0x0999), ["encoder_2", "0x1018:02", "0x999"]),
                ("absent", lambda can: can["devices"][4].update(node_id=9), ["encoder_3", "absent"])):
            b.procs["hardware"].stop()
            hw = b.start_hardware(_description(tmp_path, name, change))
            wait_until(lambda: "configure refused" in hw.output(), 20, f"configure refused ({name})")
            line = next(x for x in hw.output().splitlines() if "configure refused" in x)
            for w in words:
                assert w in line, line
            assert "active: SYNC" not in hw.output()
    finally:
        b.close()
