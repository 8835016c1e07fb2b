"""The ``gravsnake`` command line: angle parsing, ``analyze`` against the library, and
``deploy`` against real nodes (sim, controller, sequencer as processes, reduced dynamics).

``deploy`` runs as the console script does, in its own process (``python -m
gravsnake_control.app.cli``), so its exit codes and its Ctrl-C handling are what a user gets.
"""

import json
import math
import os
import select
import signal
import subprocess
import sys
import time

import pytest

from gravsnake_control.app import cli
from gravsnake_control.robot.description import load_description
from gravsnake_control.laws.law import Gains
from gravsnake_control.laws.lyapunov import domain_region, is_certified, smallest_k
from gravsnake_control.robot.model import reduced_parameters

D = math.pi / 180


# ------------------------------------------------------------------------------ angles
@pytest.mark.parametrize("text, rad", [
    ("50deg", 50 * D), ("50 deg", 50 * D), ("-3.2deg", -3.2 * D), ("50°", 50 * D), ("0.87", 0.87),
    ("0.87rad", 0.87), ("-.5rad", -0.5), ("1e-2", 0.01), ("+90deg", math.pi / 2),
])
def test_parse_angle(text, rad):
    assert cli.parse_angle(text) == pytest.approx(rad, rel=1e-15)


@pytest.mark.parametrize("text", ["50dog", "", "deg", "fifty", "5 0deg", "nan", "inf", "1e999"])
def test_parse_angle_rejects(text):
    with pytest.raises(ValueError, match="angle"):
        cli.parse_angle(text)


def test_bad_angle_is_a_usage_error(capsys):
    assert cli.main(["deploy", "joint_2", "50dog"]) == cli.EXIT_USAGE
    assert "'50dog' is not an angle" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli.main(["analyze", "certify", "joint_2", "35deg", "fifty"])
    assert e.value.code == cli.EXIT_USAGE


@pytest.mark.parametrize("argv, law", [([], ""), (["--step"], "paper"), (["--sigmoid"], "paper"),
                                       (["--duration", "12"], "paper"), (["--law", "fast", "--sigmoid"], "fast"),
                                       (["--law", "precise"], "precise")])
def test_a_step_or_sigmoid_goal_runs_the_paper_s_law(argv, law):
    """--step and --sigmoid are the paper's laws (11) and (22): their goals name law 'paper' (the
    fast law, the sequencer's default, follows no reference), unless --law says (the sequencer
    refuses --law fast with --sigmoid: test_sequencer.py)."""
    assert cli._law(cli._parser().parse_args(["deploy", "joint_2", "30deg", *argv])) == law


# ------------------------------------------------------------------------------ analyze
def _json(capsys, argv, code=0):
    assert cli.main(argv) == code
    return json.loads(capsys.readouterr().out)


def test_certify_numbers_are_those_of_is_certified(capsys):
    out = _json(capsys, ["analyze", "certify", "joint_2", "35deg", "50deg", "--locked", "joint_3=30deg", "--json"])
    desc = load_description("prototype")
    A, alpha, offset = reduced_parameters(desc, [35 * D, 30 * D], "joint_2")
    cert = is_certified(35 * D + offset, 0.0, 50 * D + offset, Gains(12, 1.2, 0.2), A)
    assert out["certified"] is True and cert.certified
    for key in ("V0", "l0", "psi0", "B", "th0", "thf", "reason", "checked_at"):
        assert out[key] == getattr(cert, key), key
    assert out["A"] == A and out["alpha"] == alpha
    assert out["A"] == pytest.approx(32.8, abs=0.05) and out["alpha"] / D == pytest.approx(-3.2, abs=0.05)


def test_certify_sigmoid_and_not_certified(capsys):
    out = _json(capsys, ["analyze", "certify", "joint_2", "10deg", "70deg", "--k", "5", "--k1", "1",
                         "--tf1", "12", "--json"])
    assert out["certified"] and out["checked_at"] == "tf1"
    desc = load_description("prototype")
    A, _, offset = reduced_parameters(desc, [10 * D, 0.0], "joint_2")
    cert = is_certified(10 * D + offset, 0.0, 70 * D + offset, Gains(5, 1, 0.2, 12.0), A)
    assert (out["V0"], out["l0"]) == (cert.V0, cert.l0)
    # psi0 = 10 x 15 deg > 90 deg: outside Omega; exit 1 and the reason printed
    assert cli.main(["analyze", "certify", "joint_2", "35deg", "50deg", "--k1", "10"]) == 1
    text = capsys.readouterr().out
    assert "NOT CERTIFIED" in text and "outside Omega" in text


def test_level_is_the_papers_fig5_by_default(capsys):
    out = _json(capsys, ["analyze", "level", "--json"])
    assert out["l0"] == domain_region(30 * D, 1.0, 1.0, 32.0).l0
    assert round(out["l0"], 2) == 0.53                       # paper: 0.54 (a coarser grid)
    out = _json(capsys, ["analyze", "level", "--thf", "46.79deg", "--k1", "1.2", "--k2", "0.2", "--A", "32.8",
                         "--k", "12", "--json"])
    assert out["B"] == 32.8 / 12 and out["l0"] == domain_region(46.79 * D, 1.2, 0.2, 32.8 / 12).l0


def test_smallest_k(capsys):
    out = _json(capsys, ["analyze", "smallest-k", "joint_2", "35deg", "50deg", "--locked", "joint_3=30deg",
                         "--tilt-limit", "0.5deg", "--json"])
    desc = load_description("prototype")
    A, _, offset = reduced_parameters(desc, [35 * D, 30 * D], "joint_2")
    res = smallest_k(35 * D + offset, 50 * D + offset, 1.2, 0.2, A, 0.5 * D)
    assert out["found"] and out["k"] == res.k and out["max_tilt"] == res.max_tilt
    assert out["max_tilt"] <= 0.5 * D


def test_analyze_figures(tmp_path, capsys):
    assert cli.main(["analyze", "certify", "joint_2", "35deg", "50deg", "--locked", "joint_3=30deg",
                     "--figures", str(tmp_path)]) == 0
    assert (tmp_path / "fig5_domain.png").stat().st_size > 10_000
    assert (tmp_path / "fig6_phase_portrait.png").stat().st_size > 10_000
    assert "figures:" in capsys.readouterr().out


# ------------------------------------------------------------------------------ deploy
def gravsnake(*args, env=None, **kw):
    return subprocess.Popen([sys.executable, "-m", "gravsnake_control.app.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=dict(env or os.environ, PYTHONUNBUFFERED="1"),
                            **kw)


def finish(proc, timeout=120):
    out, _ = proc.communicate(timeout=timeout)
    return proc.returncode, out


def sample(client, msg_type, topic, n, timeout=60.0):
    """The next ``n`` messages of ``topic`` (a subscription only while waiting: the client does
    not spend the test's CPU on 500 Hz topics the rest of the time)."""
    from rostools import reader_qos, wait_until
    got = []
    sub = client.node.create_subscription(msg_type, topic, got.append, reader_qos(topic))
    try:
        wait_until(lambda: len(got) >= n, timeout, f"{n} messages on {topic}")
    finally:
        client.node.destroy_subscription(sub)
    return got[:n]


@pytest.fixture(scope="module")
def nodes(tmp_path_factory):
    """sim (reduced, fast), controller and sequencer at experiment 1's start; a client for checks.

    The sequencer's k2 is raised from the paper's 0.2 s to 1 s: more damping, the move of
    experiment 1 settles in about 4 s of simulated time instead of 11 (this tests the CLI,
    not the law)."""
    from gravsnake_control.ros.ros_util import LATCHED_QOS
    from gravsnake_interfaces.action import DeployLink
    from gravsnake_interfaces.msg import Brakes, TiltSetpoint
    from rostools import Client, NodeProcess

    logs = tmp_path_factory.mktemp("cli-nodes")
    common = {"use_sim_time": True}
    procs = [NodeProcess("sim", {**common, "mode": "fast", "dynamics": "reduced",
                                 "initial_positions": [35 * D, 30 * D]}, logs),
             NodeProcess("controller", common, logs), NodeProcess("sequencer", common, logs)]
    client = Client(use_sim_time=True)
    client.record(Brakes, "/brakes/state", qos=LATCHED_QOS)
    client.action_client(DeployLink, "/sequencer/deploy_link", timeout=60)
    sample(client, TiltSetpoint, "/tilt/setpoint", 50)          # the controller answers joint_states
    assert all(r.successful for r in client.set_parameters("sequencer", {"k2": 1.0}))
    yield client
    client.close()
    codes = [p.stop() for p in procs]
    assert codes == [0, 0, 0], [p.output()[-2000:] for p in procs]


def joint(client, name):
    from sensor_msgs.msg import JointState
    js = sample(client, JointState, "/joint_states", 1)[0]
    return dict(zip(js.name, js.position))[name]


@pytest.mark.ros
@pytest.mark.lockstep
@pytest.mark.slow
def test_deploy_a_link(nodes):
    code, out = finish(gravsnake("deploy", "joint_2", "50deg"))
    assert code == cli.EXIT_OK, out
    assert out.startswith("deploying joint_2 to 50.00 deg ...")
    for phase in ("CHECK", "RELEASE", "MOVE", "SETTLE", "LOCK", "VERIFY", "DONE"):
        assert f"joint_2  {phase}" in out, f"no {phase} line in:\n{out}"
    summary = out.strip().splitlines()
    end = next(i for i, line in enumerate(summary) if line.startswith("SUCCEEDED: joint_2 at "))
    link = summary[end + 1]
    assert link.split()[:3] == ["joint_2", "target", "50.00"] and link.endswith("ok")
    # where the time went: a row of the link's six phase times, its elapsed time, bound, ratio
    head = summary[end + 3].split()
    assert head == ["joint", "check", "release", "move", "lock", "settle", "verify", "elapsed", "bound", "ratio"]
    row = summary[end + 4].split()
    assert row[0] == "joint_2" and len(row) == 10
    phases, (elapsed, bound, ratio) = [float(x) for x in row[1:7]], [float(x) for x in row[7:]]
    assert sum(phases) == pytest.approx(elapsed, abs=0.015) and ratio == pytest.approx(elapsed / bound, abs=0.02)
    assert abs(joint(nodes, "joint_2") - 50 * D) <= 1.0 * D


@pytest.mark.ros
@pytest.mark.lockstep
def test_rejected_goal_prints_the_reason(nodes):
    before = joint(nodes, "joint_2")
    code, out = finish(gravsnake("deploy", "joint_2", "3.2"))           # radians: beyond 179 deg
    assert code == cli.EXIT_REJECTED, out
    assert "REJECTED: target 183.35 deg of joint_2 is outside its limits [-179.00, 179.00] deg" in out
    assert "(outcome code -1; nothing moved)" in out
    code, out = finish(gravsnake("deploy", "joint_9", "10deg"))
    assert code == cli.EXIT_REJECTED and "unknown joint 'joint_9'" in out
    assert joint(nodes, "joint_2") == before


@pytest.mark.ros
@pytest.mark.lockstep
def test_reach_outside_the_box_is_refused_with_the_reason(nodes):
    before = joint(nodes, "joint_2")
    code, out = finish(gravsnake("reach", "1.5", "0.5", "--box", "small_wing"))
    assert code == cli.EXIT_REJECTED, out
    assert "the planner refuses:" in out and "REJECTED: reach (1.500, 0.500) m in 'small_wing'" in out
    assert "outside" in out and "(outcome code -1; nothing moved)" in out
    assert joint(nodes, "joint_2") == before


@pytest.mark.ros
@pytest.mark.lockstep
@pytest.mark.slow
def test_ctrl_c_cancels_and_waits_for_the_safe_stop(nodes):
    proc = gravsnake("deploy", "joint_2", "30deg", "--sigmoid", "--duration", "30")
    lines = []
    deadline = time.monotonic() + 60
    while not any(" MOVE " in ln for ln in lines):           # the move is on
        assert time.monotonic() < deadline, "".join(lines)
        ready, _, _ = select.select([proc.stdout], [], [], 1.0)
        if ready:
            line = proc.stdout.readline()
            assert line, "".join(lines)
            lines.append(line)
    proc.send_signal(signal.SIGINT)
    code, out = finish(proc, timeout=60)
    out = "".join(lines) + out
    assert code == cli.EXIT_CANCELED, out
    assert "Ctrl-C: canceling the goal; waiting for the safe stop" in out
    assert "CANCELED:" in out
    # the safe state: tilt 0 and every brake engaged
    from gravsnake_interfaces.msg import TiltSetpoint
    from rostools import wait_until
    wait_until(lambda: all(nodes.last("/brakes/state").engaged), 10, "brakes engaged")
    assert all(m.position == 0.0 for m in sample(nodes, TiltSetpoint, "/tilt/setpoint", 20))


@pytest.mark.ros
def test_no_sequencer_on_the_domain():
    from domain_coordinator import domain_id
    r = domain_id()
    empty = r.__enter__()
    try:
        code, out = finish(gravsnake("fold", "--wait", "1", env=dict(os.environ, ROS_DOMAIN_ID=str(empty))))
    finally:
        r.__exit__(None, None, None)
    assert code == cli.EXIT_NO_SERVER, out
    assert "/sequencer/deploy is not available after 1 s" in out


# ------------------------------------------------------------------------------ identify
@pytest.mark.ros
@pytest.mark.lockstep
@pytest.mark.slow
def test_identify_prints_the_table_and_loads_the_file(nodes, tmp_path):
    path = tmp_path / "cal.yaml"
    code, out = finish(gravsnake("identify", "joint_2", "--window", "5deg", "--output", str(path), "--load"),
                       timeout=300)
    try:
        assert code == cli.EXIT_OK, out
        lines = out.strip().splitlines()
        assert lines[0] == "identifying joint_2 at 1 configuration(s) ..."
        assert any(" EXCITE " in ln and "move 4/4" in ln for ln in lines), out
        i = next(k for k, ln in enumerate(lines) if ln.startswith("SUCCEEDED: joint_2 at "))
        assert lines[i + 1].split()[:3] == ["configuration", "(deg)", "A"]
        row = lines[i + 2].split()
        assert abs(float(row[2]) - 32.8) < 3.0 and row[3] == "+-"        # A, s^-2 (description 32.8)
        assert lines[i + 3] == f"  written to {path}" and path.exists()
        assert lines[i + 4:] == ["  controller: calibration loaded", "  sequencer: calibration loaded"]
        for node in ("controller", "sequencer"):
            assert nodes.get_parameters(node, ["calibration"])[0].string_value == str(path)
    finally:      # the other tests of this module admit with the description
        for node in ("controller", "sequencer"):
            nodes.set_parameters(node, {"calibration": ""})


@pytest.mark.ros
@pytest.mark.lockstep
@pytest.mark.slow
def test_identify_refused_prints_the_reason(nodes):
    code, out = finish(gravsnake("identify", "joint_2", "--at", "35deg"))
    assert code == cli.EXIT_REJECTED, out
    assert "REJECTED: configurations: 1 angles, not blocks of the 2 passive joints" in out
    assert cli.main(["identify", "joint_2", "--at", "35dog,30deg"]) == cli.EXIT_USAGE
