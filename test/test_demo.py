"""``make demo`` (quick mode) end to end, its failure path, and the MCAP recorder.

The demo runs as ``make demo`` runs it, a separate process (``python -m gravsnake_control.app.demo``)
that starts the nodes itself on a ROS domain it reserves; these tests only read what it
prints, its exit code and the folder it writes.
"""

import json
import math
import os
import subprocess
import sys

import pytest

from gravsnake_control.ros import recorder

pytestmark = [pytest.mark.ros, pytest.mark.slow]
D = math.pi / 180
PNG = b"\x89PNG\r\n\x1a\n"
TOPICS = {"/joint_states": "sensor_msgs/msg/JointState", "/tilt/setpoint": "gravsnake_interfaces/msg/TiltSetpoint",
          "/brakes/command": "gravsnake_interfaces/msg/Brakes", "/brakes/state": "gravsnake_interfaces/msg/Brakes",
          "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray", "/clock": "rosgraph_msgs/msg/Clock",
          "/rosout": "rcl_interfaces/msg/Log"}


def run_demo(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "gravsnake_control.app.demo", *args], capture_output=True,
                          text=True, timeout=timeout, env=dict(os.environ, PYTHONUNBUFFERED="1"))


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "out"
    proc = run_demo("--quick", "--out", str(out))
    return proc, out


def test_quick_demo_prints_the_table_and_succeeds(quick):
    proc, out = quick
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-3000:]
    text = proc.stdout
    assert "Experiment 1: law (11), step reference; k = 12, k1 = 1.2, k2 = 0.2 s" in text
    header = next(line for line in text.splitlines() if line.strip().startswith("paper"))
    assert header.split() == ["paper", "full", "reduced"]
    for label in ("final link 2 angle [deg]", "error [deg]", "largest tilt, measured [deg]",
                  "time to within 1.0 deg [s]", "outcome"):
        assert label in text
    final = next(line for line in text.splitlines() if "final link 2 angle [deg]" in line).split()
    assert final[-3] == "50.5"                                  # the paper's number
    assert all(abs(float(v) - 50.0) <= 1.0 for v in final[-2:])
    last = text.rstrip().splitlines()[-1]
    assert last.startswith("demo done in ") and last.endswith(f"; output folder: {out}")
    # progress was shown while it ran
    assert "exp1-full: joint_2 MOVE" in text and "exp1-reduced: joint_2 VERIFY" in text
    res = json.loads((out / "results.json").read_text())
    assert [(r["experiment"], r["dynamics"], r["ok"]) for r in res["rows"]] == [
        ("exp1", "full", True), ("exp1", "reduced", True)]
    for r in res["rows"]:
        assert abs(r["error"]) <= 1.0 and 0 < r["tilt_setpoint"] <= 1.5 and 0 < r["time"] < 60
    assert res["failures"] == []
    assert (out / "table.txt").read_text().startswith("Experiment 1")


def test_quick_demo_writes_the_figures(quick):
    proc, out = quick
    names = ["exp1_full.png", "exp1_reduced.png", "fig4_modulating_coefficients.png",
             "fig5_domain_of_convergence.png", "fig6_phase_portrait.png", "fig5_domain_experiment1.png",
             "fig6_phase_portrait_experiment1.png"]
    for name in names:
        data = (out / name).read_bytes()
        assert data[:8] == PNG and len(data) > 20_000, name
        assert f"  {name}" in proc.stdout


@pytest.mark.filterwarnings("ignore::DeprecationWarning")   # mcap_ros2.reader, lark (third party)
def test_quick_demo_recording_reads_back(quick):
    _, out = quick
    res = json.loads((out / "results.json").read_text())
    path = out / "demo.mcap"
    found = recorder.summary(path)
    assert {t: typ for t, (typ, _) in found.items()} == TOPICS
    assert {t: n for t, (_, n) in found.items()} == res["mcap_counts"]
    # about 500 joint_states per simulated second: both moves, each >= 8 s of simulated time
    assert found["/joint_states"][1] > 2 * 8 * 500
    assert found["/tilt/setpoint"][1] > 2 * 8 * 500
    from mcap_ros2.reader import read_ros2_messages
    from rclpy.serialization import deserialize_message

    from gravsnake_interfaces.msg import TiltSetpoint
    # mcap_ros2 decodes with the file's own schemas; rclpy with the installed types
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        raw = [m.data for _, _, m in make_reader(f).iter_messages(topics=["/tilt/setpoint"])]
    decoded = [m.ros_msg for m in read_ros2_messages(str(path), topics=["/tilt/setpoint"])]
    assert len(decoded) == len(raw) == found["/tilt/setpoint"][1]
    for k in range(0, len(raw), 97):
        assert recorder.same_message(deserialize_message(raw[k], TiltSetpoint), decoded[k]) == []
    assert max(abs(m.position) for m in decoded) > 0.5 * D
    js = next(m.ros_msg for m in read_ros2_messages(str(path), topics=["/joint_states"]))
    assert list(js.name) == ["joint_1", "joint_2", "joint_3", "azimuth"]
    assert abs(js.position[1] - 35 * D) < 0.2 * D
    # log times increase across the two segments (each simulator starts at t = 0)
    with open(path, "rb") as f:
        segments = [m.metadata for m in make_reader(f).iter_metadata() if m.name == "gravsnake_segment"]
    assert [s["name"] for s in segments] == ["exp1-full", "exp1-reduced"]
    assert int(segments[1]["log_time_offset_ns"]) > 8e9


def test_demo_exits_non_zero_when_a_step_fails(tmp_path):
    proc = run_demo("--quick", "--dynamics", "full", "--without", "controller", "--no-figures",
                    "--out", str(tmp_path / "out"), timeout=120)
    assert proc.returncode == 1, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "FAILED: exp1-full: rejected: the controller is not answering" in proc.stdout
    assert "1 step(s) FAILED" in proc.stdout
    assert proc.stdout.rstrip().splitlines()[-1].startswith("demo FAILED in")
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    assert res["rows"][0]["ok"] is False and res["failures"]


# ------------------------------------------------------------------------------ recorder
def test_message_definition_has_every_dependency():
    text = recorder.message_definition("diagnostic_msgs/msg/DiagnosticArray")
    sections = [line for line in text.splitlines() if line.startswith("MSG: ")]
    assert sections == ["MSG: std_msgs/Header", "MSG: builtin_interfaces/Time",
                        "MSG: diagnostic_msgs/DiagnosticStatus", "MSG: diagnostic_msgs/KeyValue"]
    assert text.count("=" * 80) == 4
    with pytest.raises(recorder.RecorderError, match="no definition of nope_msgs/msg/Nope"):
        recorder.message_definition("nope_msgs/msg/Nope")


@pytest.mark.filterwarnings("ignore:module .sre_:DeprecationWarning")   # lark, under mcap_ros2
def test_recorder_round_trip(tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from gravsnake_interfaces.msg import Brakes, LinkReport, Outcome

    js = JointState(name=["joint_1", "joint_2"], position=[0.01, math.nan], velocity=[-1.5, 2e-9])
    js.header.stamp.sec, js.header.stamp.nanosec, js.header.frame_id = 3, 5000, "base"
    diag = DiagnosticArray(status=[DiagnosticStatus(level=DiagnosticStatus.ERROR, name="a", message="m",
                                                    values=[KeyValue(key="k", value="v")])])
    brakes = Brakes(name=["joint_2", "joint_3"], engaged=[True, False])
    report = LinkReport(joint="joint_2", skipped=False, phase="DONE", target=0.87, final_angle=0.86,
                        outcome=Outcome(code=Outcome.GOAL_TOLERANCE_VIOLATED, message="é ünicode"))
    path = tmp_path / "x.mcap"
    msgs = [("/joint_states", js), ("/diagnostics", diag), ("/brakes/state", brakes), ("/report", report)]
    with recorder.McapWriter(path, metadata={"m": {"a": 1}}) as w:
        for k, (topic, msg) in enumerate(msgs):
            w.write(topic, msg, log_time=10 + k)
        w.write("/brakes/state", serialize_message(brakes), log_time=20, msg_type=Brakes)   # raw CDR
    back = list(recorder.read_back(path))
    assert [(t, lt) for t, lt, _ in back] == [("/joint_states", 10), ("/diagnostics", 11),
                                              ("/brakes/state", 12), ("/report", 13), ("/brakes/state", 20)]
    for (_, msg), (_, _, dec) in zip(msgs + [("/brakes/state", brakes)], back):
        assert recorder.same_message(msg, dec) == []
    assert recorder.summary(path)["/brakes/state"] == ("gravsnake_interfaces/msg/Brakes", 2)
    types = {"/joint_states": JointState, "/diagnostics": DiagnosticArray, "/brakes/state": Brakes,
             "/report": LinkReport}
    assert recorder.verify(path, w.counts, w.samples, types) == []
    assert recorder.verify(path, {**w.counts, "/brakes/state": 3}, w.samples, types) == [
        "/brakes/state: 2 messages in the file, 3 recorded"]
    assert recorder.first_stamp(serialize_message(js)) == 3_000_005_000
    assert recorder.main([str(path)]) == 0
