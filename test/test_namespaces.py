"""Names are relative: a namespace moves a whole arm, and two arms share one ROS graph.

Two arms, each its sim (lock-step, reduced dynamics), controller and sequencer, started as
``ros2 run`` would with ``--ros-args -r __ns:=/arm_<x>``; each arm's lock-step clock is its own
(``-r /clock:=/arm_<x>/clock``: /clock is global by ROS convention, and two simulators publishing
it would be one clock with two writers). The test sends each arm a different DeployLink goal
through its own namespace and checks that each arm ends where its goal said, that nothing runs
in the root namespace, and that each actuator topic has its own arm's controller as its one
writer.
"""

from __future__ import annotations

import math

import pytest

from rostools import Client, NodeProcess, wait_until

D = math.pi / 180
ARMS = {"arm_a": 50 * D, "arm_b": 40 * D}      # each arm's target for joint_2 (both start at 35 deg)


@pytest.fixture
def two_arms(tmp_path):
    procs = []
    for ns in ARMS:
        remap = ("-r", f"__ns:=/{ns}", "-r", f"/clock:=/{ns}/clock")
        common = {"use_sim_time": True, "robot_description": "prototype"}
        sim = {"robot_description": "prototype", "mode": "fast", "dynamics": "reduced",
               "initial_positions": [35 * D, 30 * D]}
        for exe, params in (("sim", sim), ("controller", common), ("sequencer", common)):
            procs.append(NodeProcess(exe, params, tmp_path, name=f"{ns}-{exe}", ros_args=remap))
    client = Client()
    yield client, procs
    client.close()
    codes = {p.name: p.stop() for p in procs}
    for p in procs:
        assert "Traceback" not in p.output(), p.output()[-3000:]
    assert all(c == 0 for c in codes.values()), codes


@pytest.mark.ros
@pytest.mark.slow
def test_two_arms_in_their_namespaces_share_a_graph(two_arms):
    from gravsnake_interfaces.action import DeployLink
    from sensor_msgs.msg import JointState

    client, procs = two_arms
    for ns in ARMS:
        client.record(JointState, f"/{ns}/joint_states", keep=2000)
    clients = {ns: client.action_client(DeployLink, f"/{ns}/sequencer/deploy_link", timeout=30) for ns in ARMS}
    for ns in ARMS:              # each controller answers its own arm's joint_states
        sim = next(p for p in procs if p.name == f"{ns}-sim")
        wait_until(lambda: "in lock-step with the controller" in sim.output(), 30, f"{ns}'s sim in lock-step")
    handles = {ns: client.send_goal(clients[ns], DeployLink.Goal(joint="joint_2", target=target))
               for ns, target in ARMS.items()}
    for ns, gh in handles.items():
        assert gh.accepted, ns
        _, res = client.result(gh, 120)
        assert res.success, f"{ns}: {res.outcome.message}"
    for ns, target in ARMS.items():          # each arm where its own goal put it
        js = client.last(f"/{ns}/joint_states")
        angle = dict(zip(js.name, js.position))["joint_2"]
        assert abs(angle - target) < 1.5 * D, (ns, angle / D)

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
