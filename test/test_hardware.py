"""The hardware layer in one process: the description's bus, the EDS files, and the CANopen
master against the emulated devices.

The master (``gravsnake_control.hardware.master``) and the bench (``gravsnake_sim.canopen_devices``
around a full-dynamics plant, stepped in real time by ``canopen_bench.BenchRunner``) share a
python-can ``virtual`` bus. Virtual buses of one channel name in one process hear each other, so
every test takes a channel of its own. The tests wait on conditions with deadlines and read the
plant's truth, never the master's own word, for what the arm did.
"""

from __future__ import annotations

import copy
import math
import threading
import time
from typing import Callable

import can
import canopen
import pytest
from rostools import wait_until
import yaml

from gravsnake_control.errors import BusError, DescriptionError
from gravsnake_control.hardware import eds
from gravsnake_control.hardware import objects as od
from gravsnake_control.hardware.master import TILT_RETURN_SPEED, Master, followed
from gravsnake_control.robot.description import config_dir, load_description, parse_description
from gravsnake_sim.canopen_bench import BenchRunner
from gravsnake_sim.canopen_devices import Bench
from gravsnake_sim.full import FullDynamics

COUNT = 2 * math.pi / 4000       # one count of a passive joint's encoder, rad
TILT = -0.02                     # rad: a tilt inside the deployment's 1.5 deg that unfolds joint_2
MARGIN = 0.02                    # s beyond a device's own timing: a plant step, the poll, the scheduler

# The master and the bench run in real time on threads: under xdist they share the worker of
# the ROS tests (conftest.py), never the idle class of the unit group.
realtime = pytest.mark.xdist_group("ros")


@pytest.fixture(autouse=True)
def quick_close(monkeypatch):
    """A network's notifier ends within 50 ms of its close: canopen's 1 s receive cycle would
    make every close of a master or a bench last up to a second."""
    monkeypatch.setattr(canopen.Network, "NOTIFIER_CYCLE", 0.05)


def wait_for(predicate, timeout: float, what: str):
    """rostools.wait_until, polled every millisecond (the bus's 2 ms cycles)."""
    return wait_until(predicate, timeout, what, poll=0.001)


def prototype_data() -> dict:
    return yaml.safe_load((config_dir() / "prototype.yaml").read_text())


def device_data(data: dict, name: str) -> dict:
    return next(d for d in data["canopen"]["devices"] if d["name"] == name)


def write_description(data: dict, folder) -> str:
    path = folder / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


# ------------------------------------------------------------------ the description's bus
def _drop(name):
    def mutate(data):
        data["canopen"]["devices"].remove(device_data(data, name))
    return mutate


def _same_node_id(data):
    device_data(data, "encoder_3")["node_id"] = device_data(data, "encoder_2")["node_id"]


def _home_without_stops(data):
    data["configurations"]["home"]["stops"] = False


@pytest.mark.parametrize("mutate,words", [
    (_drop("io_module"), ["canopen.devices", "exactly one I/O module"]),
    (_drop("encoder_3"), ["canopen.devices", "one encoder per passive joint", "none reads joint_3"]),
    (_same_node_id, ["canopen", "node ids must be unique", "[1, 2, 3, 4, 4]"]),
    (_home_without_stops, ["canopen.home", "'home'", "stops: true"]),
], ids=["no_io_module", "no_encoder_for_joint_3", "duplicate_node_ids", "home_without_stops"])
def test_a_wrong_bus_names_the_field(mutate, words):
    data = prototype_data()
    assert parse_description(copy.deepcopy(data), "robot.yaml").canopen is not None   # the copy parses as it is
    mutate(data)
    with pytest.raises(DescriptionError) as e:
        parse_description(data, "robot.yaml")
    for w in words:
        assert w in str(e.value), f"{w!r} not in {str(e.value)!r}"


# ------------------------------------------------------------------ EDS files
@pytest.mark.parametrize("robot", ["prototype", "long_arm"])
def test_the_eds_files_are_what_the_description_gives(robot):
    assert eds.check(robot) == []


def test_a_changed_identity_names_the_eds_file(tmp_path):
    data = prototype_data()
    device_data(data, "io_module")["product_code"] += 1
    problems = eds.check(write_description(data, tmp_path))
    assert len(problems) == 1, problems
    assert "io_module.eds" in problems[0] and "differs" in problems[0]


# ------------------------------------------------------------------ bus load
def test_a_setpoint_is_followed_over_its_horizon_then_held_within_the_limits():
    desc = load_description("prototype")
    h, top = desc.servo.setpoint_horizon, desc.links[0].upper
    sp = (0.01, 0.1, 2.0)
    p, v = followed(sp, 0.01, desc)
    assert p == pytest.approx(0.01 + 0.1 * 0.01 + 0.5 * 2.0 * 0.01 ** 2) and v == pytest.approx(0.1 + 2.0 * 0.01)
    assert followed(sp, 1.0, desc) == (pytest.approx(0.01 + 0.1 * h + 0.5 * 2.0 * h * h), 0.0)   # held
    assert followed(sp, -0.001, desc) == (0.01, 0.1)           # a clock step back: as it came
    assert followed((top - 1e-4, 1.0, 0.0), 0.01, desc) == (top, 0.0)


def test_bus_load_is_the_hand_count():
    """SYNC and every synchronous PDO at sync_rate, plus every producer's heartbeat, as
    ``objects.pdos`` lists them: a drive's RPDO1 and TPDO1 of 8 bytes, the I/O module's of 1
    byte each, an encoder's TPDO1 of 6 bytes (the event PDOs are rare and left out)."""
    bus = load_description("prototype").canopen

    def frame(n):
        # ISO 11898-1 standard frame: SOF, 11-bit id, RTR, IDE, r0, DLC, data, CRC 15 + delimiter,
        # ACK 2, EOF 7 and the interframe space 3 make 47 + 8n bits; the 34 + 8n from SOF to the
        # CRC are stuffed, at worst one bit per four after the first five
        return 47 + 8 * n + (34 + 8 * n - 1) // 4

    kinds = [d.kind for d in bus.devices]
    assert (kinds.count("drive"), kinds.count("io"), kinds.count("encoder")) == (2, 1, 2)
    per_sync = frame(0) + 2 * (frame(8) + frame(8)) + (frame(1) + frame(1)) + 2 * frame(6)
    assert (frame(0), frame(1), frame(6), frame(8)) == (55, 65, 115, 135)
    heartbeats = (5 + 1) * frame(1) / bus.heartbeat          # five devices and the master
    load = (per_sync * bus.sync_rate + heartbeats) / bus.bitrate
    assert load == pytest.approx(0.497)
    assert od.bus_load(bus) == pytest.approx(load, rel=1e-12)
    assert od.bus_load(bus) < 0.6


# ------------------------------------------------------------------ the master against the bench
class Rig:
    """A full-dynamics plant in the home configuration behind the emulated devices, and the
    master, on the virtual bus ``channel``.

    ``bench_desc`` and ``bench_eds`` give the bench other devices than the master expects.
    """

    def __init__(self, desc, channel: str, master_cls=Master, bench_desc=None, bench_eds=None):
        self.desc, self.channel = desc, channel
        self.plant = FullDynamics(desc, dt=1e-3, q0=desc.configuration("home"))
        self.bench = Bench(bench_desc or desc, can.Bus(interface="virtual", channel=channel),
                           bench_eds or eds.eds_dir(), seed=3)
        self.runner = BenchRunner(self.plant, self.bench).__enter__()
        self.masters: list[Master] = []
        self.log: list[str] = []
        self.master = self.new_master(master_cls)

    def new_master(self, cls=Master) -> Master:
        """A master of its own (a restart of the hardware node); its callbacks record here."""
        m = cls(self.desc, "virtual", self.channel, eds.eds_dir(), log=self.log.append)
        self.samples, self.brakes, self.faults = [], [], []
        m.on_sample = self.samples.append
        m.on_brakes = self.brakes.append
        m.on_fault = lambda f: self.faults.append((time.monotonic(), f))
        self.masters.append(m)
        self.master = m
        return m

    def start(self, home: bool = True) -> None:
        """Configure, activate and home at once (activate returns with the inputs flowing)."""
        self.master.configure()
        self.master.activate()
        if home:
            self.master.home()

    def device(self, name: str):
        return self.bench.devices[name]

    def truth(self):
        """(joint angles, tilt first; brakes, True = engaged) of the plant, between two steps."""
        with self.runner.lock:
            return list(self.plant.positions), self.plant.brake_state()

    def tilt(self) -> float:
        return self.truth()[0][0]

    def close(self) -> None:
        try:
            for m in reversed(self.masters):
                m.close()
        finally:
            self.runner.close()


@pytest.fixture
def rigs(proto, request):
    """Rigs on channels of this test's own, closed after it."""
    made: list[Rig] = []

    def make(**kw) -> Rig:
        made.append(Rig(proto, f"{request.node.nodeid}#{len(made)}", **kw))
        return made[-1]

    yield make
    for r in reversed(made):
        r.close()


class Commander:
    """The controller's side: the tilt ramps to ``tilt`` at 0.2 rad/s and ``released`` brakes
    stay released, both re-sent every 2 ms (well inside servo.cmd_timeout) until :meth:`stop`."""

    RATE = 0.2

    def __init__(self, master: Master, tilt: float, released=("joint_2",)):
        self.master, self.target = master, tilt
        self.engaged = {j: j not in released for j in master.desc.passive_joint_names}
        self.last = math.nan            # monotonic time of the last setpoint
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="test-commander", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        start = time.monotonic()
        while not self._stop.is_set():
            p = math.copysign(min(abs(self.target), self.RATE * (time.monotonic() - start)), self.target)
            v = 0.0 if p == self.target else math.copysign(self.RATE, self.target)
            self.master.set_brakes(self.engaged)
            self.master.set_tilt(p, v)
            self.last = time.monotonic()
            self._stop.wait(0.002)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(1.0)


def kill(master: Master, when: Callable[[], bool] | None = None) -> bool:
    """What SIGKILL leaves of the master: no frame from it again, and no reaction to any (its
    heartbeat and SYNC stop at once; ``close`` would deactivate first). With ``when``, only if
    ``when()`` holds under the master's lock (no cycle and no command runs meanwhile): whether it
    killed."""
    with master.lock:
        if when is not None and not when():
            return False
        master.active = False            # every command and fault reaction now sends nothing
    master._heartbeat_task.stop()
    master._stop.set()
    master._sync_thread.join(1.0)
    master.network.disconnect()
    master.network, master._heartbeat_task = None, None
    return True


def moving(rig: Rig, tilt: float = TILT) -> None:
    """Wait until the plant's tilt is at ``tilt`` and joint_2's brake is released."""
    wait_for(lambda: abs(rig.tilt() - tilt) < 0.003, 2.0, f"the plant's tilt at {tilt} rad")
    wait_for(lambda: not rig.truth()[1]["joint_2"], 1.0, "joint_2's brake released in the plant")


@realtime
def test_configure_refuses_a_device_of_another_identity(proto, rigs, tmp_path):
    """The bench's I/O module reports another product code (its EDS, from a changed description)."""
    data = prototype_data()
    device_data(data, "io_module")["product_code"] = 0x0499
    path = write_description(data, tmp_path)
    folder = tmp_path / "canopen"
    folder.mkdir()
    for name, text in eds.expected_files(path).items():
        (folder / name).write_text(text)
    rig = rigs(bench_desc=load_description(path), bench_eds=folder)
    with pytest.raises(BusError) as e:
        rig.master.configure()
    assert e.value.device == "io_module"
    assert "0x1018" in str(e.value) and "product code" in str(e.value)
    assert "0x499" in str(e.value) and "0x401" in str(e.value)


@realtime
def test_configure_refuses_an_absent_device(proto, rigs):
    """The bench has no node 5: its encoder_3 answers as node 9."""
    data = prototype_data()
    device_data(data, "encoder_3")["node_id"] = 9
    rig = rigs(bench_desc=parse_description(data, "bench.yaml"))
    with pytest.raises(BusError) as e:
        rig.master.configure()
    assert e.value.device == "encoder_3"
    assert "absent" in str(e.value) and "node 5" in str(e.value)


@realtime
def test_nothing_moves_before_homing_and_homing_survives_a_restart(proto, rigs):
    rig = rigs()
    rig.start(home=False)
    m, io = rig.master, rig.device("io_module")
    assert not m.homed
    # commands for 60 SYNCs (0.12 s: longer than a brake's release delay and its margin)
    n0, outputs, deadline = len(m.sync_times), set(), time.monotonic() + 2.0
    while len(m.sync_times) < n0 + 60:
        assert time.monotonic() < deadline, "the SYNC cycle stalled"
        m.set_tilt(TILT, 0.0)
        m.set_brakes({"joint_2": False, "joint_3": False})
        outputs.add(io.values[(od.WRITE_OUTPUTS, 1)])
        time.sleep(0.002)
    positions, brakes = rig.truth()
    assert outputs == {0}, "a valve was energised before homing"
    assert all(brakes.values()), brakes
    assert abs(positions[0]) < 1e-4, positions
    assert rig.samples == [], "a sample reached on_sample before homing"

    sample = m.home()
    positions, _ = rig.truth()
    home = proto.configuration("home")
    for k, joint in enumerate(proto.passive_joint_names, 1):
        # an encoder's reading is its count's lower edge: the angle is within one count above
        assert 0.0 <= positions[k] - sample.positions[k] < COUNT, (joint, sample.positions[k], positions[k])
        assert abs(sample.positions[k] - home[k - 1]) <= COUNT, (joint, sample.positions[k], home[k - 1])
    assert abs(sample.positions[0]) < 1e-4 and abs(positions[0]) < 1e-4
    assert sample.brakes == {"joint_2": True, "joint_3": True}
    wait_for(lambda: len(rig.samples) > 10, 1.0, "samples after homing")
    assert rig.runner.problems == [], rig.runner.problems      # no target beyond a limit while homing

    # a restart of the node: the devices keep their counts and the homing's token
    m.close()
    m2 = rig.new_master()
    m2.configure()
    assert m2.homed, rig.log
    m2.activate()
    sample = wait_for(lambda: rig.samples and rig.samples[-1], 1.0, "a sample of the restarted master")
    positions, _ = rig.truth()
    for k in range(proto.n):       # the tilt too: the drives keep their homing
        assert abs(sample.positions[k] - positions[k]) <= COUNT, (k, sample.positions, positions)


@realtime
def test_a_sync_read_too_late_goes_unanswered(proto, rigs):
    """A SYNC whose frame the emulator reads SYNC_LATE after it went out (its process stalled)
    gets no TPDO: its inputs would be the stall's end passed off as the SYNC's. A fresh one is
    answered with every synchronous TPDO."""
    from gravsnake_sim.canopen_devices import SYNC_LATE

    rig = rigs()
    rig.start()
    io = rig.device("io_module")
    sent = []
    with rig.bench.lock:            # the master's own SYNCs wait meanwhile
        io._transmit = lambda m: sent.append(m.cob_id)
        try:
            io._on_sync(0x80, b"", time.time() - 2 * SYNC_LATE)
            assert sent == [] and io.late_syncs == 1
            io._on_sync(0x80, b"", time.time())
            assert sent == [od.pdo(rig.master.bus_spec.io, "tx", 1).cob_id] and io.late_syncs == 1
        finally:
            del io._transmit


@realtime
def test_the_cyclic_exchange_and_the_reaction_to_stale_commands(proto, rigs):
    rig = rigs()
    rig.start()
    q0 = rig.truth()[0]
    cmd = Commander(rig.master, TILT)
    moving(rig)
    wait_for(lambda: rig.truth()[0][1] < q0[1] - 0.005, 2.0, "joint_2 to unfold by 5 mrad")
    sample, (positions, brakes) = rig.samples[-1], rig.truth()
    assert abs(sample.positions[0] - positions[0]) < 0.002, (sample.positions, positions)
    assert sample.positions[1] < q0[1] - 0.004, "the master does not read joint_2 moving"
    assert brakes == {"joint_2": False, "joint_3": True}

    cmd.stop()
    drive = rig.device("tilt_drive")
    ramp = abs(TILT) / TILT_RETURN_SPEED
    bound = proto.servo.cmd_timeout + ramp
    wait_for(lambda: drive.angle(drive.values[(od.TARGET_POSITION, 0)]) == 0.0 and abs(rig.tilt()) < 0.001
             and all(rig.truth()[1].values()), bound + 0.5, "the tilt back at 0 and every brake engaged")
    took = time.monotonic() - cmd.last
    # the plant's servo lags the ramp's end by a few 1/bandwidth
    assert took <= bound + 0.2, f"{took:.3f} s (cmd_timeout + ramp {bound:.3f} s)"
    assert took >= bound - 0.05, f"{took:.3f} s: faster than the master's ramp ({bound:.3f} s)"
    # the master ramped the drive's target: the plant's own watchdog never ran out
    assert not rig.plant.tilt_timed_out
    assert rig.faults == [] and rig.runner.problems == []


@realtime
def test_stale_engagements_keep_no_released_brake_alive(proto, rigs):
    """After the last fresh command, a stream of stale commands' engagements (keepalive=False,
    every 2 ms) leaves the command timeout running: the released brake still engages."""
    rig = rigs()
    rig.start()
    cmd = Commander(rig.master, 0.0)
    wait_for(lambda: not rig.truth()[1]["joint_2"], 1.0, "joint_2's brake released in the plant")
    cmd.stop()
    while rig.truth()[1]["joint_2"] is False:
        rig.master.set_brakes({"joint_3": True}, keepalive=False)
        assert time.monotonic() - cmd.last < 1.0, "joint_2 still released 1 s after the last fresh command"
        time.sleep(0.002)
    took = time.monotonic() - cmd.last
    bound = proto.servo.cmd_timeout + proto.links[1].brake.engage_delay
    assert took <= bound + 0.1, f"{took:.3f} s (cmd_timeout + engage delay {bound:.3f} s)"
    assert rig.faults == []


class ForgetsTheErrorMode(Master):
    """A master whose configure leaves the I/O module's error mode (0x6206) at the factory's 0."""

    def _write(self, dev, what, index, sub, value):
        if index != od.ERROR_MODE_OUTPUTS:
            super()._write(dev, what, index, sub, value)

    def _check(self, dev, what, index, sub, expected=None):
        if index == od.ERROR_MODE_OUTPUTS:
            expected = None
        return super()._check(dev, what, index, sub, expected)


@realtime
@pytest.mark.parametrize("master_cls", [Master, ForgetsTheErrorMode], ids=["configured", "error_mode_not_written"])
def test_the_devices_reach_the_safe_state_without_the_master(proto, rigs, master_cls):
    """The master's process dies while joint_2 is released and the tilt commanded: the devices'
    consumer time of its heartbeat engages every brake and quick-stops the drives, as the master
    configured them; a master that did not write the I/O module's error mode gets no brakes."""
    rig = rigs(master_cls=master_cls)
    rig.start()
    io, drive = rig.device("io_module"), rig.device("tilt_drive")
    assert io.get(od.ERROR_MODE_OUTPUTS, 1) == (0b11 if master_cls is Master else 0)
    cmd = Commander(rig.master, TILT)
    moving(rig)
    # Killed with the tilt at TILT, the drive's setpoint and the master's: a commander starved
    # past cmd_timeout has the master ramp towards 0, and the quick stop holds the tilt where it
    # is when it comes, which a bench plant starved of the CPU has not yet brought back to TILT.
    at_tilt = lambda: (drive.values[(od.TARGET_POSITION, 0)] == drive.counts(TILT) and not drive._target_new
                       and drive._pending is None and rig.master._tilt[0] == TILT and abs(rig.tilt() - TILT) < 0.001)
    wait_for(lambda: kill(rig.master, when=at_tilt), 2.0, "the tilt at its setpoint")
    cmd.stop()
    consumer = proto.canopen.consumer_time
    engage = proto.links[1].brake.engage_delay
    wait_for(lambda: drive.state == "QUICK STOP ACTIVE", consumer + 0.5, "the tilt drive's quick stop")
    if master_cls is Master:
        wait_for(lambda: all(rig.truth()[1].values()), consumer + engage + 0.5, "every brake engaged")
        took = time.monotonic() - io._consumer_seen      # from the last heartbeat the module heard
        assert consumer <= took <= consumer + engage + MARGIN, \
            f"{took:.3f} s (consumer time {consumer:g} s + engage delay {engage:g} s)"
    else:
        wait_for(lambda: io._consumer_tripped, 0.5, "the I/O module's consumer time run out")
        t0 = rig.plant.t
        wait_for(lambda: rig.plant.t >= t0 + engage + MARGIN, 1.0, "the plant past the engage delay")
        assert not rig.truth()[1]["joint_2"], "the brake engaged though its error mode was 0"
    # quick stop: the drive holds at the last setpoint the master sent, not back at 0 (a master
    # whose commander starved past cmd_timeout had begun its ramp to 0: that is not TILT then)
    assert abs(rig.tilt() - TILT) < 0.003 and abs(rig.tilt()) > abs(TILT) / 2, (rig.tilt(), TILT)


@realtime
def test_an_emcy_of_the_tilt_drive_is_a_fault_and_engages_the_brakes(proto, rigs):
    rig = rigs()
    rig.start()
    cmd = Commander(rig.master, TILT)
    wait_for(lambda: rig.tilt() < -0.005, 2.0, "the tilt moving")
    wait_for(lambda: not rig.truth()[1]["joint_2"], 1.0, "joint_2's brake released in the plant")
    t0 = time.monotonic()
    rig.device("tilt_drive").fault(0x2310)
    wait_for(lambda: rig.faults, 0.5, "a fault")
    at, fault = rig.faults[0]
    assert fault.device == "tilt_drive" and fault.code == 0x2310, fault
    assert "over-current" in fault.text, fault
    assert at - t0 < 0.05
    engage = proto.links[1].brake.engage_delay
    wait_for(lambda: all(rig.truth()[1].values()), engage + 0.5, "every brake engaged")
    assert time.monotonic() - t0 <= engage + 2 / proto.canopen.sync_rate + MARGIN
    cmd.stop()
    assert len(rig.faults) == 1, rig.faults       # reported once


@realtime
def test_a_lost_heartbeat_of_the_io_module_is_a_fault(proto, rigs):
    rig = rigs()
    rig.start()
    heard = []
    rig.master.network.subscribe(0x700 + proto.canopen.io.node_id, lambda *a: heard.append(time.monotonic()))
    wait_for(lambda: heard, 1.0, "a heartbeat of the I/O module")
    rig.device("io_module").stop_heartbeat()
    consumer = proto.canopen.consumer_time
    wait_for(lambda: rig.faults, consumer + 0.5, "a fault")
    at, fault = rig.faults[0]
    assert fault.device == "io_module" and "heartbeat" in fault.text, fault
    took = at - heard[-1]
    assert consumer <= took <= consumer + 2 / proto.canopen.sync_rate + MARGIN, f"{took:.3f} s"


@realtime
def test_a_stuck_valve_is_a_fault_naming_its_joint(proto, rigs):
    rig = rigs()
    rig.start()
    with rig.bench.lock:
        rig.device("io_module").stuck.add("joint_2")
    cmd = Commander(rig.master, 0.0)
    release = proto.links[1].brake.release_delay
    wait_for(lambda: rig.faults, release + 0.5, "a fault")
    cmd.stop()
    _, fault = rig.faults[0]
    assert fault.device == "io_module" and "joint_2" in fault.text and "pressure switch" in fault.text, fault
    assert rig.truth()[1]["joint_2"], "the stuck valve released the brake"


@realtime
def test_a_boot_up_of_an_encoder_is_a_fault_and_loses_the_homing(proto, rigs):
    rig = rigs()
    rig.start()
    assert rig.master.homed
    rig.device("encoder_2").boot()
    wait_for(lambda: rig.faults, 0.5, "a fault")
    _, fault = rig.faults[0]
    assert fault.device == "encoder_2" and "boot-up" in fault.text, fault
    assert not rig.master.homed


@realtime
def test_deactivate_confirms_in_order(proto, rigs):
    """With the controller still commanding (a node's subscriptions outlive its activation):
    deactivate takes no command once it has begun."""
    rig = rigs()
    rig.start()
    cmd = Commander(rig.master, TILT)
    moving(rig)
    done = rig.master.deactivate()
    cmd.stop()
    assert done == ["tilt at 0", "every brake engaged", "tilt_drive disabled", "azimuth_drive disabled",
                    "NMT stopped"], done
    positions, brakes = rig.truth()
    assert abs(positions[0]) < 1e-3 and all(brakes.values()), (positions, brakes)
    for name in ("tilt_drive", "azimuth_drive"):
        assert rig.device(name).state in ("READY TO SWITCH ON", "SWITCH ON DISABLED"), rig.device(name).state
    assert {d.nmt_state for d in rig.bench.devices.values()} == {4}
