"""The fault campaign: every scenario against the real nodes, the simulator on full dynamics.

Each test injects one fault (a sim fault parameter, a killed process, a starved CPU, bad
input), checks that the arm ends in the safe state (tilt 0, every brake engaged) and that every
goal is answered, and records what it measured in a row of the campaign table
(``tools/fault_campaign.py`` runs this module and writes the table into ``docs/faults.md``).
Times are in the simulator's time (the stamps of /joint_states and of the commands answering
them) unless a row says "wall".
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import time

import pytest
from action_msgs.msg import GoalStatus
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gravsnake_control.laws import LAWS
from gravsnake_control.robot.model import reduced_parameters
from gravsnake_interfaces.action import Deploy, DeployLink, MoveLink, SetBrakes
from gravsnake_interfaces.msg import Outcome
from rostools import System, cpu_burner, wait_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]
D = math.pi / 180
Q_EXP1 = [35 * D, 30 * D]          # the paper's experiment 1: link 2 at 35 deg, link 3 at 30 deg
EXP1 = DeployLink.Goal(joint="joint_2", target=50 * D, reference=DeployLink.Goal.REFERENCE_STEP)
# The same with the paper's own law: its MOVE phase lasts some 8 s of sim time (the fast law's
# about 1.5 s, a few tenths of a second of wall time in lock-step), so a fault that the test
# injects on seeing the move under way lands inside the move, whatever the machine's load.
EXP1_LONG = DeployLink.Goal(joint="joint_2", target=50 * D, reference=DeployLink.Goal.REFERENCE_STEP, law="paper")
RES = 2 * math.pi / 4000           # one encoder count
CODES = {v: k for k, v in vars(Outcome).items() if k.isupper() and isinstance(v, int)}


def ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def outcome(res) -> str:
    return f"{CODES.get(res.outcome.code, res.outcome.code)}: {res.outcome.message}"


# ---------------------------------------------------------------------- the campaign table
ROWS: list[dict] = []


@pytest.fixture(scope="module", autouse=True)
def campaign_report():
    """Write the rows for tools/fault_campaign.py (GRAVSNAKE_FAULT_REPORT), and print them."""
    yield
    for r in ROWS:
        print(json.dumps(r))
    path = os.environ.get("GRAVSNAKE_FAULT_REPORT")
    if path:
        with open(path, "w") as f:
            json.dump(ROWS, f, indent=1)


def row(scenario, injected, safe_after, max_tilt, excursion, unanswered, result, **extra):
    ROWS.append(dict(scenario=scenario, injected=injected, safe_after=safe_after,
                     max_tilt_deg=max_tilt, excursion_deg=excursion, unanswered=unanswered,
                     result=result, **extra))


# joint_states at 100 Hz (the sim's default is 500 Hz): five times fewer lock-step round trips,
# and still ten samples within the 100 ms that scenario 1 allows
RATE = {"joint_state_rate": 100.0}
# The sequencer's controller_timeout for the scenarios that kill the controller mid-move (2, 6b):
# 2 s of wall time instead of 5. Its verdict on a dead controller takes controller_timeout
# twice, after the move's silence and when its safe stop asks for the brakes (about 16 s of the
# test's 20 at 5 s); the same answer comes sooner. 2 s still leaves a loaded machine's goal
# answers (milliseconds) their time.
KILLED_CONTROLLER = {"controller_timeout": 2.0}


@pytest.fixture
def system(tmp_path):
    made = []

    def make(*args, sim_params=None, **kwargs):
        s = System(tmp_path, *args, sim_params={**RATE, **(sim_params or {})}, record_commands=True, **kwargs)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


# ------------------------------------------------------------------------------- helpers
def under_way(fb: list, start: float, what="the move under way"):
    """Wait until a DeployLink/Deploy feedback shows the link moving under a tilt (any of them:
    in lock-step a short move can pass in a tenth of a second, between two looks)."""
    wait_until(lambda: any(f.phase == "MOVE" and f.tilt != 0.0 and abs(f.angle - start) > 2 * D
                           for f in list(fb)), 60, what)


def _stat(pid) -> list[str] | None:
    """/proc/<pid>/stat after the command name (state, ppid, ...); None if it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None


def children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (from /proc)."""
    return [int(d) for d in os.listdir("/proc")
            if d.isdigit() and (st := _stat(d)) is not None and int(st[1]) == pid]


def zombie(pid: int) -> bool:
    st = _stat(pid)
    return st is None or st[0] == "Z"


def start_move(s, ac, goal, start: float):
    """Send ``goal`` and wait until its link is moving; return the goal handle."""
    fb = []
    gh = s.client.send_goal(ac, goal, feedback=fb)
    assert gh.accepted
    under_way(fb, start)
    return gh


def js_after(s, t_ns: int) -> list:
    return [m for m in s.client.messages("/joint_states") if ns(m.header.stamp) > t_ns]


def wait_at_rest(s, after_ns: int, hold=0.3):
    """Wait until the arm is measured at rest with tilt 0 and every brake engaged for ``hold`` s
    of sim time after ``after_ns``; return the first message of that stretch."""
    seen = {}

    def rest():
        msgs = js_after(s, after_ns)
        state = s.client.last("/brakes/state")
        if not msgs or state is None or not all(state.engaged):
            return None
        last = msgs[-1]
        k = len(msgs) - 1            # the newest stretch of identical positions
        while k > 0 and list(msgs[k - 1].position) == list(last.position):
            k -= 1
        first = msgs[k]
        seen.update(last=last, first=first)
        if ns(last.header.stamp) - ns(first.header.stamp) < hold * 1e9:
            return None
        if abs(last.position[0]) > RES or any(v != 0.0 for v in last.velocity[1:]):
            return None
        return first
    try:
        return wait_until(rest, 60, "the arm at rest, tilt 0, brakes engaged")
    except AssertionError as e:
        raise AssertionError(f"{e}; newest stretch: {seen}") from None


def first_safe_command(s, after_ns: int):
    """Stamps of the first tilt setpoint 0 and the first all-engaged brake command after ``after_ns``."""
    sp = next((m for m in s.client.messages("/tilt/setpoint")
               if ns(m.header.stamp) > after_ns and m.position == 0.0), None)
    bc = next((m for m in s.client.messages("/brakes/command")
               if ns(m.header.stamp) > after_ns and all(m.engaged)), None)
    return (ns(sp.header.stamp) if sp else None), (ns(bc.header.stamp) if bc else None)


def safe_state_after(s, after_ns: int) -> int:
    """Sim time of the first joint_states at tilt 0 (one count) with /brakes/state all engaged."""
    def find():
        engaged = [ns(m.header.stamp) for m in s.client.messages("/brakes/state")
                   if ns(m.header.stamp) > after_ns and all(m.engaged)]
        if not engaged:
            return None
        for m in js_after(s, after_ns):
            if abs(m.position[0]) <= RES and ns(m.header.stamp) >= engaged[0]:
                return ns(m.header.stamp)
        return None
    return wait_until(find, 60, "the measured safe state")


def max_tilt_after(s, after_ns: int) -> float:
    msgs = js_after(s, after_ns)
    return max((abs(m.position[0]) for m in msgs), default=0.0) / D


# ---------------------------------------------------------------------- 1. encoder dropout
def test_1_joint_states_stop_mid_move(system):
    s = system(Q_EXP1)
    gh = start_move(s, s.link, EXP1_LONG, Q_EXP1[0])
    assert s.client.set_parameters("sim", {"fault_encoder_dropout": True})[0].successful
    status, res = s.client.result(gh, 60)
    assert status == GoalStatus.STATUS_ABORTED, outcome(res)
    assert res.outcome.code == Outcome.STALE_JOINT_STATES and res.report.phase == "MOVE", outcome(res)
    assert "joint_states" in res.outcome.message
    last = s.client.last("/joint_states")
    t_last = ns(last.header.stamp)
    wait_until(lambda: all(first_safe_command(s, t_last)), 10, "tilt 0 and brakes commanded on")
    t_tilt, t_brake = first_safe_command(s, t_last)
    assert t_tilt - t_last <= 100_000_000 and t_brake - t_last <= 100_000_000, (t_tilt - t_last, t_brake - t_last)
    assert all(m.position == 0.0 for m in s.client.messages("/tilt/setpoint") if ns(m.header.stamp) >= t_tilt)
    # encoders back: where did the link come to rest?
    assert s.client.set_parameters("sim", {"fault_encoder_dropout": False})[0].successful
    rest = wait_at_rest(s, t_last)
    excursion = (rest.position[1] - last.position[1]) / D
    print(f"dropout with joint_2 at {last.position[1] / D:.3f} deg, {last.velocity[1] / D:.2f} deg/s: "
          f"tilt 0 commanded {(t_tilt - t_last) * 1e-6:.0f} ms, brakes {(t_brake - t_last) * 1e-6:.0f} ms "
          f"after the last joint_states; at rest {excursion:+.3f} deg on")
    assert abs(excursion) < 3.0
    row("1 encoder dropout", "joint_states stop mid-move (fault_encoder_dropout; the paper's law)",
        f"{(max(t_tilt, t_brake) - t_last) * 1e-9:.3f} (commands)", max_tilt_after(s, t_last),
        excursion, 0, outcome(res))


# ------------------------------------------------------------------ 2. controller killed
def test_2_controller_killed_mid_move(system):
    s = system(Q_EXP1, sequencer_params=KILLED_CONTROLLER)
    # the paper's law: a move of seconds, so that the kill comes while it runs, at any speed
    # of the lock-step (the fast law's 1.6 s of sim time can pass in 0.15 s of wall time)
    gh = start_move(s, s.link, EXP1_LONG, Q_EXP1[0])
    ctl = s.proc("controller")
    workers = children(ctl.proc.pid)          # its admission worker
    assert workers, "the controller has no worker process"
    ctl.kill()
    s.procs.remove(ctl)
    status, res = s.client.result(gh, 60)
    # The kill's moment: the last joint_states the controller answered (its last setpoint's
    # stamp). This process's newest sample at the kill can lag the sim by a tenth of a second
    # on a busy machine, which put the kill earlier than it was.
    t_kill = ns(s.client.last("/tilt/setpoint").header.stamp)
    at_kill = next(m for m in reversed(s.client.messages("/joint_states")) if ns(m.header.stamp) <= t_kill)
    wait_until(lambda: not any(os.path.exists(f"/proc/{w}") and not zombie(w) for w in workers), 10,
               "the killed controller's worker to exit")
    assert status == GoalStatus.STATUS_ABORTED, outcome(res)
    assert res.outcome.code == Outcome.NOT_READY and res.report.phase == "MOVE", outcome(res)
    assert "silent" in res.outcome.message and "reached it on its own" in res.outcome.message, outcome(res)
    t_safe = safe_state_after(s, t_kill)
    rest = wait_at_rest(s, t_kill)
    excursion = (rest.position[1] - at_kill.position[1]) / D
    print(f"controller killed with joint_2 at {at_kill.position[1] / D:.3f} deg, "
          f"{at_kill.velocity[1] / D:.2f} deg/s, tilt {at_kill.position[0] / D:.3f} deg: safe "
          f"{(t_safe - t_kill) * 1e-9:.3f} s later; at rest {excursion:+.3f} deg on")
    assert abs(excursion) < 3.0
    row("2 controller killed", "SIGKILL of the controller mid-move", f"{(t_safe - t_kill) * 1e-9:.3f} (measured)",
        max_tilt_after(s, t_kill), excursion, 0, outcome(res))


def answered_by_the_new_server(s, attempts: int = 5) -> None:
    """Until a refused probe goal's response reaches this client. A just-started server can take
    a goal before its response writer has matched this client's reader (discovery is per
    endpoint) and the response is lost; a probe (an unknown joint: refused at once, nothing
    moves) is harmless to send again."""
    for _ in range(attempts):
        try:
            gh = s.client.send_goal(s.link, DeployLink.Goal(joint="probe", target=0.0), timeout=3.0)
        except AssertionError:
            continue
        s.client.result(gh, 10)
        return
    raise AssertionError(f"the restarted sequencer answered none of {attempts} probe goals")


# ------------------------------------------------------------------- 3. sequencer killed
def test_3_sequencer_killed_mid_deployment(system):
    s = system(Q_EXP1)
    goal = Deploy.Goal(joints=["joint_2"], targets=[50 * D], reference=Deploy.Goal.REFERENCE_STEP)
    start_move(s, s.deploy, goal, Q_EXP1[0])
    seq = s.proc("sequencer")
    status_topic = "/sequencer/deploy_link/_action/status"
    old = s.client.publisher_gids(status_topic)
    at_kill = s.client.last("/joint_states")
    t_kill = ns(at_kill.header.stamp)
    seq.kill()
    s.procs.remove(seq)
    # the controller carries on: the move ends (at the target, or safely) and the link is locked
    rest = wait_at_rest(s, t_kill, hold=1.0)
    t_safe = ns(rest.header.stamp)
    final = rest.position[1]
    assert abs(final - 50 * D) <= 1.0 * D + RES, final / D
    seq = s.restart("sequencer")
    line = wait_until(lambda: re.search(r"arm configuration: (.*)", seq.output()), 30, "the configuration")
    said = {j: float(x) * D for j, x in re.findall(r"(joint_\d) (-?[\d.]+) deg", line.group(1))}
    now = s.positions()
    assert set(said) == {"joint_2", "joint_3"} and "all brakes engaged" in line.group(1)
    assert all(abs(said[j] - now[j]) <= 0.001 * D for j in said), (said, now)
    # the killed sequencer still looks ready until its lease ends: wait for the new one
    wait_until(lambda: s.client.publisher_gids(status_topic) - old, 30, "the restarted sequencer on the graph")
    answered_by_the_new_server(s)
    status, res = s.run(s.link, DeployLink.Goal(joint="joint_2", target=45 * D), timeout=120)
    assert status == GoalStatus.STATUS_SUCCEEDED and res.success, outcome(res)
    s.assert_safe()
    print(f"sequencer killed with joint_2 at {at_kill.position[1] / D:.3f} deg; the controller ended "
          f"the move at {final / D:.3f} deg and locked it; restarted sequencer said {line.group(1)!r}")
    row("3 sequencer killed", "SIGKILL of the sequencer mid-deployment",
        f"{(t_safe - t_kill) * 1e-9:.3f} (move finished, locked)", max_tilt_after(s, t_kill),
        (final - at_kill.position[1]) / D, 1,
        "the move finished at the target and was locked; the killed goal died with its server; "
        "the restarted sequencer reported the arm and deployed a new goal",
        note="excursion = the rest of the move, to its target")


# --------------------------------------------------------------------- 4. brake faults
def test_4_brake_faults(system):
    s = system(Q_EXP1)
    c = s.client

    def deploy_with(fault: dict, target: float, phase: str, words: list[str]):
        before = s.positions()
        n_sp = len(c.messages("/tilt/setpoint"))
        assert c.set_parameters("sim", fault)[0].successful
        t0 = ns(c.last("/joint_states").header.stamp)
        try:
            status, res = s.run(s.link, DeployLink.Goal(joint="joint_2", target=target, auto_k=True), 120)
        finally:
            assert c.set_parameters("sim", {k: [""] for k in fault})[0].successful
        assert status == GoalStatus.STATUS_ABORTED and res.outcome.code == Outcome.BRAKE_FAULT, outcome(res)
        assert res.report.phase == phase, outcome(res)
        for w in words:
            assert w in res.outcome.message, outcome(res)
        t_end = ns(c.last("/joint_states").header.stamp)
        rest = wait_at_rest(s, t_end)
        return before, n_sp, t0, res, rest

    # a brake that does not release: nothing moves at all
    before, n_sp, t0, res, rest = deploy_with({"fault_brake_fails_release": ["joint_2"]}, 50 * D,
                                              "RELEASE", ["joint_2"])
    assert all(m.position == 0.0 for m in c.messages("/tilt/setpoint")[n_sp:])
    assert s.positions() == before
    row("4a brake fails to release", "joint_2's brake stays engaged (fault_brake_fails_release)",
        "0 (never left it)", max_tilt_after(s, t0), (rest.position[1] - before["joint_2"]) / D, 0, outcome(res))

    # a brake that does not engage: the tilt goes to 0 (gravity off), and the controller's move,
    # which waits for the lock's confirmation, ends BRAKE_FAULT without it
    before, n_sp, t0, res, rest = deploy_with({"fault_brake_fails_engage": ["joint_2"]}, 50 * D,
                                              "MOVE", ["joint_2's brake not confirmed engaged"])
    assert abs(rest.position[2] - before["joint_3"]) <= RES, "joint_3 moved"
    row("4b brake fails to engage", "joint_2's brake stays released (fault_brake_fails_engage)",
        "tilt 0 at once; brake engaged when the fault clears", max_tilt_after(s, ns(rest.header.stamp)),
        (rest.position[1] - res.report.final_angle) / D, 0, outcome(res),
        note="excursion = after the failed lock")

    # a brake that slips under load: joint_3 gives way while joint_2 moves
    before, n_sp, t0, res, rest = deploy_with({"fault_holding_scale": ["joint_3:0.0"]}, 40 * D,
                                              "MOVE", ["joint_3", "slipped"])
    sp = c.messages("/tilt/setpoint")
    t_safe = next(ns(m.header.stamp) for m in reversed(sp) if m.position != 0.0)
    row("4c brake slips", "joint_3's holding torque 0 (fault_holding_scale) while joint_2 moves",
        f"{(safe_state_after(s, t_safe) - t_safe) * 1e-9:.3f} (measured, after the last non-zero setpoint)",
        0.0, (rest.position[2] - before["joint_3"]) / D, 0, outcome(res),
        note="excursion = joint_3's slip in all")


# ------------------------------------------------------- 5. lost and delayed joint_states
@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    """Experiment 1 through the sequencer, no fault: the reference of scenarios 5 and 6."""
    s = System(tmp_path_factory.mktemp("baseline"), Q_EXP1, sim_params=RATE)
    try:
        status, res = s.run(s.link, EXP1, 120)
        assert status == GoalStatus.STATUS_SUCCEEDED and res.success, outcome(res)
        return res.report
    finally:
        s.close()


@pytest.mark.parametrize("fault,value,label", [
    ("fault_joint_states_loss", 0.1, "10 % of joint_states lost"),
    ("fault_joint_states_delay", 0.02, "joint_states delayed by 20 ms"),
])
def test_5_lossy_and_late_joint_states(system, baseline, fault, value, label):
    s = system(Q_EXP1, sim_params={fault: value})
    t0 = ns(s.client.last("/joint_states").header.stamp)
    status, res = s.run(s.link, EXP1, 180)
    s.assert_safe()
    tilts = [abs(m.position) for m in s.client.messages("/tilt/setpoint") if ns(m.header.stamp) > t0]
    assert max(tilts) <= 1.5 * D + 1e-12
    if res.success:
        cost = (abs(res.report.error) - abs(baseline.error)) / D
        verdict = f"converged: error {res.report.error / D:+.3f} deg (no fault {baseline.error / D:+.3f})"
    else:   # refused or ended cleanly: the safe state (checked above) and a reason
        assert status == GoalStatus.STATUS_ABORTED and res.outcome.message, outcome(res)
        cost, verdict = math.nan, "ended safely: " + outcome(res)
    print(f"{label}: {verdict}; largest tilt {res.report.max_tilt / D:.3f} deg, "
          f"time {res.report.elapsed:.2f} s (no fault {baseline.elapsed:.2f} s)")
    row(f"5 {label}", f"{fault} = {value:g}", "-", max(tilts) / D, math.nan, 0, verdict,
        accuracy_cost_deg=cost)


# ------------------------------------------------------------------------ 6. CPU starved
SIM_NICE = -10      # the sim as hardware under a loaded host (test_6b)


class Burners:
    """Two processes spinning on the CPU (both cores of the machine)."""

    def __enter__(self):
        self.procs = [cpu_burner() for _ in range(2)]
        return self

    def __exit__(self, *exc):
        for p in self.procs:
            p.kill()
            p.wait(5)


def test_6a_fast_mode_is_load_independent(system, baseline):
    # a starved controller can miss the default 2 s lock-step timeout (test_sim_node too)
    s = system(Q_EXP1, sim_params={"lockstep_timeout": 30.0})
    # the move starved, not the start-up: the burners starve the suite's other tests too
    with Burners():
        status, res = s.run(s.link, EXP1, 300)
    assert status == GoalStatus.STATUS_SUCCEEDED, outcome(res)
    got = (res.report.final_angle, res.report.error, res.report.max_tilt)
    want = (baseline.final_angle, baseline.error, baseline.max_tilt)
    assert got == want, (got, want)
    row("6a CPU starved, fast mode", "two processes burning both cores", "-", res.report.max_tilt / D,
        math.nan, 0, f"identical to the idle run: final {res.report.final_angle / D:.4f} deg, largest "
        f"tilt {res.report.max_tilt / D:.4f} deg")


def test_6b_realtime_timeouts_fire_under_load(system):
    """Real time: a move under way, then both cores burning and a fault. Under that starvation
    the controller's joint_state_timeout and the drive's command timeout still bring the arm to
    the safe state.

    The sim stands for the drive, the brakes and the physics, whose timing does not depend on
    the host's load: it runs above the burners (nice -10, as the CANopen bench's devices). A
    starved sim pauses its physics and skips its stamps ahead, so the time to the safe state in
    its stamps would measure the sim's starvation, not the drive's timeout."""
    s = system(Q_EXP1, fast=False, nice={"sim": SIM_NICE}, sequencer_params=KILLED_CONTROLLER)
    c = s.client
    # the controller's joint_state_timeout: encoders drop out mid-move, cores burning
    gh = start_move(s, s.link, EXP1, Q_EXP1[0])
    with Burners():
        assert c.set_parameters("sim", {"fault_encoder_dropout": True})[0].successful
        status, res = c.result(gh, 60)
        assert res.outcome.code == Outcome.STALE_JOINT_STATES, outcome(res)
        with c._lock:
            js_at = c.records["/joint_states"][-1][0]          # wall time it arrived here
        safe_at = wait_until(lambda: next((t for t, m in list(c.records["/tilt/setpoint"])
                                           if t > js_at and m.position == 0.0), None), 10, "tilt 0 commanded")
        wall = safe_at - js_at
        assert c.set_parameters("sim", {"fault_encoder_dropout": False})[0].successful
    rest = wait_at_rest(s, ns(c.last("/joint_states").header.stamp) - 1)
    # the drive's command timeout and the fail-safe brakes: the controller killed mid-move
    gh = start_move(s, s.link, DeployLink.Goal(joint="joint_2", target=rest.position[1] + 10 * D,
                                               auto_k=True), rest.position[1])
    with Burners():
        ctl = s.proc("controller")
        sim_log = len(s.proc("sim").output())
        # real time: the sim's stamps are the system clock, so the kill is on their time line
        # (this client's newest joint_states can be a few hundred ms old under the burners)
        kill_ns = time.time_ns()
        ctl.kill()
        s.procs.remove(ctl)
        t_safe = safe_state_after(s, kill_ns)
        stalls = s.proc("sim").output()[sim_log:].count("behind the clock")
    # the sequencer's verdict takes its own timeouts (KILLED_CONTROLLER): it needs no starving
    status, res2 = c.result(gh, 60)
    drive = (t_safe - kill_ns) * 1e-9
    print(f"real time under load: dropout: tilt 0 commanded {wall * 1e3:.0f} ms (wall, at this client) "
          f"after the last joint_states; controller killed: safe {drive:.3f} s after the kill; "
          f"sequencer: {outcome(res2)}; the sim stalled {stalls} times")
    assert wall < 0.5, f"tilt 0 commanded {wall:.3f} s (wall, at this client) after the last joint_states"
    assert drive < 1.0, f"the safe state {drive:.3f} s (sim stamps) after the kill; the sim stalled {stalls} times"
    assert stalls == 0, "the sim stalled after the kill: its stamps skipped ahead of its physics"
    assert status == GoalStatus.STATUS_ABORTED and res2.outcome.message, outcome(res2)
    row("6b CPU starved, real time", "a move under way, then two burners and an encoder dropout; "
        "again, then SIGKILL of the controller", f"{wall:.3f} wall (dropout); {drive:.3f} (kill)",
        max_tilt_after(s, kill_ns), math.nan, 0, f"{outcome(res)} / {outcome(res2)}")


# ---------------------------------------------------------------- 7. generated bad input
# ROS strings end at a NUL (rclpy passes them through C): a name with one would arrive cut
ROS_TEXT = st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",))   # and UTF-8 only
NAMES = st.one_of(st.sampled_from(["", "joint_1", "joint_4", "joint_9", "JOINT_2", "link_2", "joint_2 "]),
                  st.text(alphabet=ROS_TEXT, max_size=12).filter(lambda x: x not in ("joint_2", "joint_3")))
NONFINITE = st.sampled_from([math.nan, math.inf, -math.inf])


def bad_deploy_link(limits, gravity_free):
    """DeployLink goals with exactly one thing wrong (the rest is a valid goal)."""
    ok_joint = st.sampled_from(["joint_2", "joint_3"])
    ok_target = st.sampled_from([40 * D, 45 * D])
    def out_of_limits(j):
        lo, hi = limits[j]
        return st.one_of(st.floats(hi + 1e-6, 1e3), st.floats(-1e3, lo - 1e-6))
    wrong = st.one_of(
        st.builds(lambda j: dict(joint=j, target=45 * D), NAMES),
        st.builds(lambda j, t: dict(joint=j, target=t), ok_joint, NONFINITE),
        ok_joint.flatmap(lambda j: out_of_limits(j).map(lambda t: dict(joint=j, target=t))),
        st.builds(lambda t: dict(joint="joint_2", target=t), st.just(gravity_free)),
        st.builds(lambda j, t, r: dict(joint=j, target=t, reference=r), ok_joint, ok_target, st.integers(3, 255)),
        st.builds(lambda j, t, v: dict(joint=j, target=t, duration=v), ok_joint, ok_target,
                  st.one_of(NONFINITE, st.floats(-1e6, -1e-9))),
        st.builds(lambda j, t, v: dict(joint=j, target=t, tolerance=v), ok_joint, ok_target,
                  st.one_of(NONFINITE, st.floats(-1e6, -1e-9))),
        st.builds(lambda j, t, law: dict(joint=j, target=t, law=law), ok_joint, ok_target,
                  st.text(alphabet=ROS_TEXT, min_size=1, max_size=10).filter(lambda x: x not in LAWS)),
    )
    return wrong.map(lambda kw: DeployLink.Goal(**kw))


def bad_deploy():
    return st.one_of(
        st.builds(lambda n: Deploy.Goal(configuration=n), st.text(alphabet=ROS_TEXT, min_size=1, max_size=12).filter(
            lambda x: x not in ("folded", "working", "experiment_1", "experiment_2"))),
        st.builds(lambda: Deploy.Goal(configuration="working", joints=["joint_2"], targets=[45 * D])),
        st.builds(lambda n: Deploy.Goal(joints=["joint_2", "joint_3"][:n], targets=[45 * D] * (3 - n)),
                  st.integers(1, 2)),
        st.builds(lambda t: Deploy.Goal(joints=["joint_2"], targets=[t]), NONFINITE),
        st.builds(lambda j: Deploy.Goal(joints=[j], targets=[45 * D]), NAMES),
        st.builds(lambda: Deploy.Goal(joints=["joint_2", "joint_2"], targets=[40 * D, 45 * D])),
        st.builds(lambda o: Deploy.Goal(joints=["joint_2"], targets=[45 * D], order=o),
                  st.lists(NAMES, min_size=1, max_size=3)),
    )


def bad_move_link():
    """MoveLink goals straight to the controller (no joint released: even a sound one is refused)."""
    return st.builds(lambda j, t, r, k: MoveLink.Goal(joint=j, target=t, reference=r, k=k),
                     st.one_of(NAMES, st.sampled_from(["joint_2", "joint_3"])),
                     st.one_of(NONFINITE, st.floats(-10, 10)), st.integers(0, 255),
                     st.one_of(NONFINITE, st.floats(-1e3, 1e3)))


def bad_set_brakes():
    return st.one_of(
        st.builds(lambda n: SetBrakes.Goal(name=n, engaged=[False] * len(n)),
                  st.lists(NAMES, min_size=1, max_size=3)),
        st.builds(lambda: SetBrakes.Goal(name=["joint_2", "joint_3"], engaged=[False, False])),
        st.builds(lambda n: SetBrakes.Goal(name=["joint_2", "joint_3"][:n], engaged=[False] * (3 - n)),
                  st.integers(1, 2)),
        st.builds(lambda t: SetBrakes.Goal(name=["joint_2"], engaged=[False], timeout=t),
                  st.one_of(NONFINITE, st.floats(-1e6, -1e-9))),
    )


BAD_PARAMS = st.one_of(
    st.tuples(st.just("controller"), st.sampled_from(["k"]), st.one_of(NONFINITE, st.floats(-1e6, 0.999))),
    st.tuples(st.just("controller"), st.sampled_from(["k1", "k2"]), st.one_of(NONFINITE, st.floats(-1e6, 0.0))),
    st.tuples(st.just("controller"), st.just("tilt_limit"), st.one_of(NONFINITE, st.floats(-1.0, 0.0),
                                                                       st.floats(1.0, 1e6))),
    st.tuples(st.just("controller"), st.just("law"), st.text(alphabet=ROS_TEXT, max_size=8).filter(lambda x: x not in LAWS)),
    st.tuples(st.just("controller"), st.sampled_from(["k", "tilt_limit", "joint_state_timeout"]), st.text(alphabet=ROS_TEXT, max_size=5)),
    st.tuples(st.just("sequencer"), st.sampled_from(["k", "sigmoid_k"]), st.one_of(NONFINITE, st.floats(-1e6, 0.999))),
    st.tuples(st.just("sequencer"), st.sampled_from(["k1", "k2", "nominal_speed"]),
              st.one_of(NONFINITE, st.floats(-1e6, 0.0))),
    st.tuples(st.just("sequencer"), st.just("law"), st.text(alphabet=ROS_TEXT, min_size=1, max_size=8).filter(
        lambda x: x not in LAWS)),
    st.tuples(st.just("sim"), st.just("fault_joint_states_loss"), st.one_of(NONFINITE, st.floats(1.0001, 1e6),
                                                                             st.floats(-1e6, -1e-9))),
    st.tuples(st.just("sim"), st.just("fault_holding_scale"), st.one_of(
        st.sampled_from([["joint_9:0.5"], ["joint_2:-1"], ["joint_2:x"], ["joint_2"], ["joint_2:nan"],
                         [":0.5"], ["joint_2:1.5"], ["joint_2:0.5", "joint_9:1"]]),
        st.lists(st.text(alphabet=ROS_TEXT, min_size=1, max_size=10).filter(lambda x: ":" not in x), min_size=1, max_size=2))),
    st.tuples(st.just("sim"), st.just("fault_brake_fails_release"),
              st.lists(NAMES.filter(lambda x: x != ""), min_size=1, max_size=2)),
    st.tuples(st.just("sim"), st.sampled_from(["dynamics", "physics_step", "mode"]), st.just(0.5)),
)


def test_7_generated_bad_input_is_refused_and_nothing_moves(system):
    s = system(Q_EXP1)
    c = s.client
    desc = s.desc
    limits = {j: (desc.links[i + 1].lower, desc.links[i + 1].upper) for i, j in enumerate(desc.passive_joint_names)}
    q0 = s.positions()
    gravity_free = -reduced_parameters(desc, [q0["joint_2"], q0["joint_3"]], "joint_2").offset
    move_ac = c.action_client(MoveLink, "/controller/move_link")
    brake_ac = c.action_client(SetBrakes, "/controller/set_brakes")
    n_sp = len(c.messages("/tilt/setpoint"))
    before = {n: [v.double_value for v in c.get_parameters(n, ["k"])] for n in ("controller", "sequencer")}
    count = {"goals": 0, "params": 0}

    def refused(ac, goal):
        gh = c.send_goal(ac, goal)
        count["goals"] += 1
        if not gh.accepted:
            return "rejected"
        status, res = c.result(gh, 30)
        assert status == GoalStatus.STATUS_ABORTED and not res.success, (goal, status)
        assert res.outcome.code != Outcome.SUCCESSFUL and res.outcome.message, goal
        return res.outcome.message

    common = settings(deadline=None, derandomize=True, database=None,
                      suppress_health_check=list(HealthCheck))

    @settings(common, max_examples=30)
    @given(bad_deploy_link(limits, gravity_free))
    def deploy_link_goals(goal):
        refused(s.link, goal)

    @settings(common, max_examples=15)
    @given(bad_deploy())
    def deploy_goals(goal):
        refused(s.deploy, goal)

    @settings(common, max_examples=15)
    @given(bad_move_link())
    def move_goals(goal):
        refused(move_ac, goal)

    @settings(common, max_examples=10)
    @given(bad_set_brakes())
    def brake_goals(goal):
        refused(brake_ac, goal)

    @settings(common, max_examples=30)
    @given(BAD_PARAMS)
    def params(p):
        node, name, value = p
        (r,) = c.set_parameters(node, {name: value})
        count["params"] += 1
        assert not r.successful and r.reason, p

    for run in (deploy_link_goals, deploy_goals, move_goals, brake_goals, params):
        run()
    # concurrent: a burst of bad goals, sent before any answer, then the answers
    burst = [c.send_goal(s.link, DeployLink.Goal(joint="joint_9", target=45 * D)) for _ in range(20)]
    for gh in burst:
        if gh.accepted:
            assert c.result(gh, 30)[1].outcome.code == Outcome.INVALID_JOINTS
    count["goals"] += len(burst)
    # nothing moved, nothing changed, every node alive
    assert all(m.position == 0.0 for m in c.messages("/tilt/setpoint")[n_sp:])
    assert all(all(m.engaged) for m in c.messages("/brakes/state"))
    assert s.positions() == q0
    assert {n: [v.double_value for v in c.get_parameters(n, ["k"])] for n in ("controller", "sequencer")} == before
    assert all(p.alive() for p in s.procs)
    # and a sound goal is still served
    status, res = s.run(s.link, DeployLink.Goal(joint="joint_2", target=45 * D, auto_k=True), 120)
    assert status == GoalStatus.STATUS_SUCCEEDED and res.success, outcome(res)
    print(f"{count['goals']} bad goals and {count['params']} bad parameter sets refused; then {outcome(res)}")
    row("7 generated bad input", f"{count['goals']} goals and {count['params']} parameter sets (hypothesis; "
        "more against the cores in test_controller and test_sequencer): "
        "unknown joints, NaN/inf, out of range, bad enums and laws, a concurrent burst",
        "never left it", 0.0, 0.0, 0, f"all refused with a reason; then a valid goal: {outcome(res)}")


# ----------------------------------------------------------------------- 8. restarts
def test_8_restart_every_node_in_any_order_while_idle(system):
    s = system(Q_EXP1)
    c = s.client
    # the sim alone restarts its clock at 0 under the other two; the real move at the end comes
    # after a restart of all three (see docs/faults.md: a move right after a sim-only restart)
    orders = [("sim",), ("sequencer", "controller", "sim")]
    t0 = time.monotonic()
    status_topic = "/sequencer/deploy_link/_action/status"
    for order in orders:
        old = c.publisher_gids(status_topic)
        for name in order:          # stop in this order ...
            proc = s.proc(name)
            assert proc.stop(signal.SIGINT) == 0 and "Traceback" not in proc.output(), proc.output()[-2000:]
        for name in order:          # ... and start in this order
            s.restart(name)
        # consistent and braked: brakes engaged, tilt 0 commanded, and the sequencer's CHECK passes
        n = len(c.messages("/tilt/setpoint"))
        wait_until(lambda: len(c.messages("/tilt/setpoint")) > n + 10, 60, "the controller commanding again")
        s.assert_safe()
        if "sequencer" in order:
            wait_until(lambda: c.publisher_gids(status_topic) - old and s.link.server_is_ready(), 30,
                       f"the restarted sequencer ({order})")
            answered_by_the_new_server(s)
        here = s.positions()["joint_2"]
        status, res = s.run(s.link, DeployLink.Goal(joint="joint_2", target=here), 60)
        assert status == GoalStatus.STATUS_SUCCEEDED and res.report.skipped, (order, outcome(res))
    status, res = s.run(s.link, DeployLink.Goal(joint="joint_2", target=45 * D, auto_k=True), 120)
    assert status == GoalStatus.STATUS_SUCCEEDED and res.success, outcome(res)
    s.assert_safe()
    took = time.monotonic() - t0
    row("8 restarts while idle", "SIGINT and restart: " + "; ".join("-".join(o) for o in orders),
        f"{took / len(orders):.1f} wall per restart (until a goal is served)", 0.0, math.nan, 0,
        f"braked and consistent after each; then {outcome(res)}")
