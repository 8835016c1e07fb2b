"""One writer for the actuators: a second node on /tilt/setpoint or /brakes/command.

The core's reaction (:meth:`Controller.check_writers`) against the ROS-free core, in
milliseconds; then the whole path with processes: the sim and the controller watch the
graph, a rogue publisher node is reported on /diagnostics by both, the sim holds every brake
engaged whatever the rogue commands, and once it is gone a release through the controller
works again.
"""

from __future__ import annotations

import math

import pytest

from gravsnake_control.core import controller as core
from gravsnake_control.errors import OutcomeCode
from gravsnake_control.ros.ros_util import BRAKES_COMMAND, TILT_SETPOINT
from test_controller import rig  # noqa: F401 - the controller tests' rig fixture

DEG = math.pi / 180
ME = "/controller"
ALONE = {TILT_SETPOINT: [ME], BRAKES_COMMAND: [ME]}
ROGUE = {TILT_SETPOINT: [ME], BRAKES_COMMAND: [ME, "/rogue"]}


def test_a_second_writer_aborts_a_running_move_into_the_safe_state(rig):
    rig.start()
    for _ in range(10):
        rig.sample()
    assert not rig.safe() and rig.c.running()
    out = rig._take(rig.c.check_writers(ROGUE, ME))
    assert any(isinstance(e, core.SafeState) for e in out.events)
    done = rig.of(core.MoveFinished)
    assert done and done[0].result.code == OutcomeCode.NOT_SAFE
    assert "/rogue" in done[0].result.message and BRAKES_COMMAND in done[0].result.message
    assert not rig.c.running()
    rig.sample()
    assert rig.safe()                              # tilt 0 with no feed-forward, every brake on
    assert "/rogue" in rig.c.writers_problem
    assert rig.c.writers_status()[0] == rig.c.writers_problem


def test_a_second_writer_engages_a_brake_left_released(rig):
    assert isinstance(rig.release(), int)
    rig.sample()
    assert rig.last.brakes == [False, True]
    out = rig.c.check_writers({TILT_SETPOINT: [ME, "/rogue"], BRAKES_COMMAND: [ME]}, ME)
    assert [e for e in out.events if isinstance(e, core.SafeState)]
    rig.sample()
    assert rig.safe()


def test_no_release_while_another_node_writes_and_again_after(rig):
    rig.c.check_writers(ROGUE, ME)
    ans = rig.c.request_brakes(rig.now, rig.wall, ["joint_2"], [False])
    assert isinstance(ans, core.BrakesAnswered) and ans.code == OutcomeCode.NOT_SAFE
    assert "/rogue" in ans.message and rig.c.brake_cmd["joint_2"]
    # engaging is never refused
    assert isinstance(rig.c.request_brakes(rig.now, rig.wall, ["joint_2"], [True]), int)
    rig.c.check_writers(ALONE, ME)
    assert rig.c.writers_problem == "" and rig.c.writers_status()[0] == ""
    assert isinstance(rig.release(), int) and not rig.c.brake_cmd["joint_2"]


def test_the_controller_alone_is_fine(rig):
    rig.start()
    for _ in range(10):
        rig.sample()
    for writers in (ALONE, {TILT_SETPOINT: [ME], BRAKES_COMMAND: []}):
        out = rig.c.check_writers(writers, ME)
        assert out.events == [] and out.commands is None
    assert rig.c.running() and rig.c.writers_problem == ""
    rig.sample()
    assert not rig.safe()


# ------------------------------------------------------------------ the whole path, processes
def _status(client, name: str):
    """The newest /diagnostics status called ``name``, or None."""
    for arr in reversed(client.messages("/diagnostics")):
        for st in arr.status:
            if st.name == name:
                return st
    return None


SIM_STATUS, CTL_STATUS = "gravsnake/sim: actuator writers", "controller: actuator writers"


def _reports(client, name: str, level: int, word: str = ""):
    st = _status(client, name)
    return st is not None and st.level == level and word in st.message


@pytest.mark.ros
@pytest.mark.slow
def test_a_rogue_writer_is_reported_ignored_and_aborts_the_goal(tmp_path):
    import signal
    import time

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.context import Context
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from gravsnake_control.ros.ros_util import CONTROL_QOS, LATCHED_QOS
    from gravsnake_interfaces.action import MoveLink, SetBrakes
    from gravsnake_interfaces.msg import AzimuthSetpoint, Brakes, Outcome, TiltSetpoint
    from rostools import Client, NodeProcess, wait_until

    ERROR, OK = DiagnosticStatus.ERROR, DiagnosticStatus.OK
    ns = lambda s: s.sec * 1_000_000_000 + s.nanosec  # noqa: E731
    # Lock-step: the controller's clock never runs ahead of the states it has answered, so a
    # loaded machine cannot make joint_states look stale (in real time it did, once in ~10 runs).
    # lockstep_timeout 30 s: a controller starved of the CPU for seconds (load 15 seen) keeps the lock.
    sim = NodeProcess("sim", {"mode": "fast", "dynamics": "reduced", "use_sim_time": True, "lockstep_timeout": 30.0,
                              "initial_positions": [35 * DEG, 30 * DEG]}, tmp_path)
    ctl = NodeProcess("controller", {"use_sim_time": True}, tmp_path)
    client = Client("test_writers", use_sim_time=True)
    rogue_ctx = rogue = None
    try:
        client.record(JointState, "/joint_states", keep=20000)
        client.record(Brakes, "/brakes/state", qos=LATCHED_QOS)
        client.record(DiagnosticArray, "/diagnostics")
        client.record(TiltSetpoint, "/tilt/setpoint")
        # 60 s: the start-up of two processes on a loaded 2-core machine (seen: 17 s at load 10)
        wait_until(lambda: _reports(client, SIM_STATUS, OK) and _reports(client, CTL_STATUS, OK), 60,
                   "both nodes reporting one writer")
        stamps = lambda: {ns(m.header.stamp) for m in client.messages("/joint_states")[-200:]}  # noqa: E731
        wait_until(lambda: (t := client.last("/tilt/setpoint")) is not None and ns(t.header.stamp) in stamps(),
                   30, "the controller answering joint_states")
        wait_until(lambda: "in lock-step with the controller" in sim.output(), 30, "the lock-step")
        brakes = client.action_client(SetBrakes, "/controller/set_brakes")
        moves = client.action_client(MoveLink, "/controller/move_link")

        def set_brakes(**goal):
            gh = client.send_goal(brakes, SetBrakes.Goal(**goal))
            return client.result(gh, 20)[1]

        res = set_brakes(name=["joint_2"], engaged=[False])
        assert res.success, res.outcome.message
        feedback = []
        # a 30 s sigmoidal reference: still running however long discovery takes to show the rogue
        goal = MoveLink.Goal(joint="joint_2", target=50 * DEG, reference=MoveLink.Goal.REFERENCE_SIGMOID,
                             duration=30.0, timeout=60.0)
        gh = client.send_goal(moves, goal, feedback=feedback)
        assert gh.accepted
        wait_until(lambda: any(f.phase in ("MOVING", "ESCAPE") for f in feedback), 30, "the move running")

        # The rogue: a node of its own (its own participant), publishing brake commands.
        t0 = time.monotonic()
        rogue_ctx = Context()
        rclpy.init(context=rogue_ctx)
        rogue = Node("rogue", context=rogue_ctx)
        pub = rogue.create_publisher(Brakes, "/brakes/command", CONTROL_QOS)
        tilt_pub = rogue.create_publisher(TiltSetpoint, "/tilt/setpoint", CONTROL_QOS)
        wait_until(lambda: _reports(client, SIM_STATUS, ERROR), 10, "the sim reporting a second writer")
        t_any = time.monotonic() - t0
        wait_until(lambda: _reports(client, SIM_STATUS, ERROR, "/rogue"), 10, "the sim reporting /rogue")
        t_sim = time.monotonic() - t0
        wait_until(lambda: _reports(client, CTL_STATUS, ERROR, "/rogue"), 10, "the controller reporting /rogue")
        t_ctl = time.monotonic() - t0
        wait_until(lambda: "2 writers on /brakes/command: /controller, /rogue" in _status(client, SIM_STATUS).message
                   and "2 writers on /tilt/setpoint: /controller, /rogue" in _status(client, SIM_STATUS).message,
                   10, "the sim naming /rogue on both topics")
        status, result = client.result(gh, 30)
        # (named /rogue, or still <unnamed node> if it came before discovery named it)
        assert result.outcome.code == Outcome.NOT_SAFE, result.outcome.message
        assert "also publishes /brakes/command: the move of joint_2 aborted" in result.outcome.message
        print(f"goal: {result.outcome.message}")
        refused = set_brakes(name=["joint_2"], engaged=[False])
        assert refused.outcome.code == Outcome.NOT_SAFE and "/rogue" in refused.outcome.message
        wait_until(lambda: all(client.last("/brakes/state").engaged), 10, "every brake engaged")

        # The controller paused (its writers stay in the graph): the rogue alone commands, a
        # release, a tilt and a turn stamped with the newest joint_states, as the drives take
        # them; its answers keep the lock-step going.
        ctl.proc.send_signal(signal.SIGSTOP)
        try:
            az_pub = rogue.create_publisher(AzimuthSetpoint, "/azimuth/setpoint", CONTROL_QOS)
            wait_until(lambda: min(x.get_subscription_count() for x in (pub, tilt_pub, az_pub)) > 0, 10,
                       "the sim hearing the rogue")
            start = ns(client.last("/joint_states").header.stamp)
            sent = 0
            msg = Brakes(name=["joint_2", "joint_3"], engaged=[False, True])
            tilt = TiltSetpoint(position=1.0 * DEG)
            turn = AzimuthSetpoint(position=10.0 * DEG, velocity=0.5)

            def rogue_release():
                nonlocal sent
                js = client.last("/joint_states")
                msg.header.stamp = tilt.header.stamp = turn.header.stamp = js.header.stamp
                pub.publish(msg)
                tilt_pub.publish(tilt)
                az_pub.publish(turn)
                sent += 1
                return sum(ns(m.header.stamp) > start for m in client.messages("/joint_states")[-300:]) >= 100
            wait_until(rogue_release, 20, "100 joint_states while the rogue commands a release", poll=0.002)
            after = [m for m in client.messages("/brakes/state") if ns(m.header.stamp) >= start]
            assert all(all(m.engaged) for m in after + [client.last("/brakes/state")]), \
                "a brake released on the rogue's command"
            tilts = [m.position[0] for m in client.messages("/joint_states") if ns(m.header.stamp) > start]
            assert max(abs(x) for x in tilts) < 0.1 * DEG, "the tilt followed the rogue"
            turned = [dict(zip(m.name, m.position))["azimuth"] for m in client.messages("/joint_states")
                      if ns(m.header.stamp) > start]
            assert max(abs(x) for x in turned) < 0.1 * DEG, "the azimuth followed the rogue"
        finally:
            ctl.proc.send_signal(signal.SIGCONT)

        rogue.destroy_node()
        rclpy.try_shutdown(context=rogue_ctx)
        rogue = None
        t1 = time.monotonic()
        wait_until(lambda: _reports(client, SIM_STATUS, OK), 10, "the sim back to one writer")
        t_sim_ok = time.monotonic() - t1
        wait_until(lambda: _reports(client, CTL_STATUS, OK), 10, "the controller back to one writer")
        t_ctl_ok = time.monotonic() - t1
        n = len(client.messages("/tilt/setpoint"))
        wait_until(lambda: any(ns(t.header.stamp) in stamps() for t in client.messages("/tilt/setpoint")[n:]),
                   30, "the resumed controller answering joint_states")
        res = set_brakes(name=["joint_2"], engaged=[False])
        assert res.success, res.outcome.message
        assert set_brakes(engage_all=True).success
        print(f"second writer reported by the sim after {t_any:.2f} s; /rogue by the sim after {t_sim:.2f} s, by the controller after {t_ctl:.2f} s; "
              f"gone after {t_sim_ok:.2f} s / {t_ctl_ok:.2f} s; {sent} rogue releases ignored")
        values = {kv.key: kv.value for kv in _status(client, CTL_STATUS).values}
        assert {"joint_states_gap", "tick_gap", "safe_states", "last_safe_reason"} <= set(values)
        # the rogue's safe state in the controller's statistics (until a later one, such as the
        # engage_all above, takes its place as the last reason)
        reasons = [{kv.key: kv.value for kv in st.values} for arr in client.messages("/diagnostics")
                   for st in arr.status if st.name == CTL_STATUS]
        assert any(int(v["safe_states"]) >= 1 and "also publishes /brakes/command" in v["last_safe_reason"]
                   for v in reasons if "safe_states" in v)
    finally:
        if rogue is not None:
            rogue.destroy_node()
            rclpy.try_shutdown(context=rogue_ctx)
        client.close()
        for p in (ctl, sim):
            rc = p.stop(signal.SIGINT)
            assert rc == 0 and "Traceback" not in p.output(), p.output()[-3000:]
