"""Names are relative: a namespace moves a whole arm, and two arms share one ROS graph.

Two arms, each its sim (lock-step, reduced dynamics), controller and sequencer, started as
``ros2 run`` would with ``--ros-args -r __ns:=/arm_<x>``; each arm's lock-step clock is its own
(``-r /clock:=/arm_<x>/clock``: /clock is global by ROS convention, and two simulators publishing
it would be one clock with two writers). The test sends each arm a different DeployLink goal
through its own namespace and checks that each arm ends where its goal said, that nothing runs
in the root namespace, and that each actuator topic has its own arm's controller as its one
writer. Then ``gravsnake --namespace /arm_b deploy`` (the CLI as a process) moves arm_b alone,
the demo runs its arm in a namespace, and a namespace rclpy refuses stops the CLI and the demo
with exit code 2 before they start.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys

import pytest

from rostools import Client, NodeProcess, wait_until

D = math.pi / 180
ARMS = {"arm_a": 50 * D, "arm_b": 40 * D}      # each arm's target for joint_2 (both start at 35 deg)


@pytest.fixture(scope="class")
def two_arms(tmp_path_factory):
    # one pair of arms for TestTwoArms (one worker: lockstep tests group by file), stopped after
    # it: two lock-step arms take both cores; each test judges its arms against where they were
    tmp_path = tmp_path_factory.mktemp("two_arms")
    procs = []
    for ns in ARMS:
        remap = ("-r", f"__ns:=/{ns}", "-r", f"/clock:=/{ns}/clock")
        common = {"use_sim_time": True, "robot_description": "prototype"}
        sim = {"robot_description": "prototype", "mode": "fast", "dynamics": "reduced",
               "initial_positions": [35 * D, 30 * D]}
        for exe, params in (("sim", sim), ("controller", common), ("sequencer", common)):
            procs.append(NodeProcess(exe, params, tmp_path, name=f"{ns}-{exe}", ros_args=remap))
    from sensor_msgs.msg import JointState

    client = Client()
    for ns in ARMS:
        client.record(JointState, f"/{ns}/joint_states", keep=2000)
    yield client, procs
    client.close()
    codes = {p.name: p.stop() for p in procs}
    for p in procs:
        assert "Traceback" not in p.output(), p.output()[-3000:]
    assert all(c == 0 for c in codes.values()), codes


def _wait_lock_step(procs) -> None:
    """Each arm's controller answers its own arm's joint_states (its sim says so)."""
    for ns in ARMS:
        sim = next(p for p in procs if p.name == f"{ns}-sim")
        wait_until(lambda: "in lock-step with the controller" in sim.output(), 30, f"{ns}'s sim in lock-step")


@pytest.mark.ros
@pytest.mark.lockstep
@pytest.mark.slow
class TestTwoArms:
    def test_two_arms_in_their_namespaces_share_a_graph(self, two_arms):
        from gravsnake_interfaces.action import DeployLink

        client, procs = two_arms
        clients = {ns: client.action_client(DeployLink, f"/{ns}/sequencer/deploy_link", timeout=30) for ns in ARMS}
        _wait_lock_step(procs)
        handles = {ns: client.send_goal(clients[ns], DeployLink.Goal(joint="joint_2", target=target))
                   for ns, target in ARMS.items()}
        for ns, gh in handles.items():
            assert gh.accepted, ns
            _, res = client.result(gh, 120)
            assert res.success, f"{ns}: {res.outcome.message}"
        for ns, target in ARMS.items():          # each arm where its own goal put it
            js = client.last(f"/{ns}/joint_states")
            angle = dict(zip(js.name, js.position))["joint_2"]
            assert abs(angle - target) < 0.1 * D, (ns, angle / D)      # within 0.1 deg, read on its own arm

        node = client.node
        topics = dict(node.get_topic_names_and_types())
        assert not {"/joint_states", "/tilt/setpoint", "/brakes/command", "/brakes/state"} & set(topics), \
            sorted(t for t in topics if not t.startswith(("/arm_", "/rosout", "/parameter_events", "/diagnostics")))
        for ns in ARMS:
            for topic in ("tilt/setpoint", "brakes/command", "azimuth/setpoint"):
                writers = {i.node_namespace + "/" + i.node_name
                           for i in node.get_publishers_info_by_topic(f"/{ns}/{topic}")}
                assert writers == {f"/{ns}/controller"}, (ns, topic, writers)
            assert node.get_publishers_info_by_topic(f"/{ns}/clock"), f"{ns}: its sim's clock"
        assert not node.get_publishers_info_by_topic("/clock")


    def test_the_cli_in_a_namespace_moves_that_arm_alone(self, two_arms):
        """``gravsnake --namespace /arm_b deploy joint_2 50deg``: arm_b's joint_2 ends at 50 deg,
        arm_a's joints stay where they were (both read on their own joint_states, arm_a's after the
        move). arm_b's sequencer has k2 = 1 s, as in test_cli.py: the move settles in about 4 s of
        simulated time."""
        from gravsnake_interfaces.action import DeployLink

        client, procs = two_arms
        client.action_client(DeployLink, "/arm_b/sequencer/deploy_link", timeout=30)
        _wait_lock_step(procs)
        assert all(r.successful for r in client.set_parameters("arm_b/sequencer", {"k2": 1.0}))

        def positions(ns):
            js = client.last(f"/{ns}/joint_states")
            return js.header.stamp, dict(zip(js.name, js.position))

        for ns in ARMS:
            wait_until(lambda: client.last(f"/{ns}/joint_states") is not None, 10, f"{ns}'s joint_states")
        # an arm the module's test before moved: its drive takes the tilt back to 0 after the move
        wait_until(lambda: abs(positions("arm_a")[1]["joint_1"]) < 0.001 * D, 10, "arm_a's tilt back at 0")
        stamp_a, before_a = positions("arm_a")
        out = subprocess.run([sys.executable, "-m", "gravsnake_control.app.cli", "--namespace", "/arm_b", "deploy",
                              "joint_2", "50deg"], capture_output=True, text=True, timeout=60, check=False,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"))
        assert out.returncode == 0, out.stdout + out.stderr
        assert any(line.startswith("SUCCEEDED: joint_2 at ") for line in out.stdout.splitlines()), out.stdout
        wait_until(lambda: abs(positions("arm_b")[1]["joint_2"] - 50 * D) <= 1.0 * D, 10, "arm_b's joint_2 at 50 deg")
        wait_until(lambda: positions("arm_a")[0] != stamp_a, 10, "arm_a's joint_states after the move")
        after_a = positions("arm_a")[1]
        moved = {j: (before_a[j] / D, after_a[j] / D) for j in before_a if abs(after_a[j] - before_a[j]) >= 0.01 * D}
        assert moved == {}, "arm_a's joints that moved (deg before, after)"


@pytest.mark.ros
@pytest.mark.lockstep
@pytest.mark.slow
def test_the_demo_in_a_namespace_runs_and_records_that_arm(tmp_path):
    """``demo --namespace /arm_d`` (on a domain of its own) starts the arm's nodes in /arm_d,
    deploys it there and records /arm_d's topics, its clock among them."""
    import json

    out = subprocess.run([sys.executable, "-m", "gravsnake_control.app.demo", "--quick", "--dynamics", "reduced",
                          "--no-figures", "--namespace", "/arm_d", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    res = json.loads((tmp_path / "results.json").read_text())
    assert [r["ok"] for r in res["rows"]] == [True]
    assert sorted(res["mcap_counts"]) == ["/arm_d/brakes/command", "/arm_d/brakes/state", "/arm_d/clock",
                                          "/arm_d/joint_states", "/arm_d/tilt/setpoint", "/diagnostics", "/rosout"]
    assert all(res["mcap_counts"][t] > 0 for t in ("/arm_d/clock", "/arm_d/joint_states", "/arm_d/tilt/setpoint"))


@pytest.mark.parametrize("main, argv", [("cli", ["fold"]), ("demo", ["--quick"])], ids=["cli", "demo"])
@pytest.mark.parametrize("namespace", ["/arm b", "/arm_b/", "/1arm"])
def test_a_namespace_rclpy_refuses_is_a_usage_error(main, argv, namespace, capsys):
    """Refused by argparse (exit code 2, rclpy's reason), before any ROS node or process exists."""
    import importlib

    module = importlib.import_module(f"gravsnake_control.app.{main}")
    with pytest.raises(SystemExit) as e:
        module.main(["--namespace", namespace, *argv])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"argument --namespace: '{namespace}' is not a ROS namespace: namespace must" in err, err


def test_namespace_arg_makes_the_namespace_absolute():
    from gravsnake_control.ros.session import namespace_arg

    assert [namespace_arg(t) for t in ("", "/", "arm_b", "/arm_b", "/robots/arm_b")] == \
        ["/", "/", "/arm_b", "/arm_b", "/robots/arm_b"]
