"""The controller's interlocks, against the ROS-free core (no processes; each test in milliseconds).

Time is explicit: ``now`` is the node clock (ns), ``wall`` the wall clock (s). A test steps the
core with joint_states samples it writes itself, so every interlock can be driven to its edge.
"""

from __future__ import annotations

import concurrent.futures as cf
import math
import os
import re
import signal
from pathlib import Path

import pytest
import yaml

from gravsnake_control.core import controller as core, schedule
from gravsnake_control.core.admission import AdmissionWorker, answer, make_move
from gravsnake_control.laws import LAWS
from gravsnake_control.core.controller import Controller, ControllerConfig, MoveGoal
from gravsnake_control.robot.description import load_description
from gravsnake_control.errors import GoalRejected, OutcomeCode

DEG = math.pi / 180
DESC = load_description("prototype")
PARAMS_FILE = Path(__file__).resolve().parent.parent / "config" / "params" / "controller.yaml"
MS = 1_000_000          # ns
Q0 = [0.0, 35 * DEG, 30 * DEG]   # experiment 1


class Rig:
    """A Controller fed by the test: joint_states every 2 ms, brake states as commanded."""

    def __init__(self, **config):
        self.c = Controller(DESC, ControllerConfig(**config))
        self.now = 0
        self.wall = 100.0
        self.q = list(Q0)
        self.events: list = []
        self.last: core.Commands | None = None

    def _take(self, out: core.Output) -> core.Output:
        self.events += out.events
        if out.commands is not None:
            self.last = out.commands
        return out

    def sample(self, dt_ms: int = 2, v=(0.0, 0.0, 0.0)) -> core.Output:
        self.now += dt_ms * MS
        self.wall += dt_ms * 1e-3
        return self._take(self.c.on_joint_states(self.now, self.now, self.q, list(v)))

    def tick(self, dt_ms: int = 20, wall: float | None = None) -> core.Output:
        self.now += dt_ms * MS
        self.wall += dt_ms * 1e-3 if wall is None else wall
        return self._take(self.c.tick(self.now, self.wall))

    def confirm_brakes(self) -> core.Output:
        """/brakes/state reports what is commanded."""
        return self._take(self.c.on_brake_state(self.now, dict(self.c.brake_cmd)))

    def release(self, joint: str = "joint_2"):
        ans = self.c.request_brakes(self.now, self.wall, [joint], [False])
        self.confirm_brakes()
        return ans

    def start(self, target: float = 50 * DEG, **goal) -> MoveGoal:
        """Release joint_2 and start a move of it (admitted in this process)."""
        assert isinstance(self.release(), int)
        g = MoveGoal("joint_2", target, **goal)
        assert self.c.accept_goal()
        move = make_move(self.c.admission_request(g, self.now))
        self.c.start_move(g, move, self.now)
        return g

    def of(self, kind) -> list:
        return [e for e in self.events if isinstance(e, kind)]

    def safe(self) -> bool:
        """The commands say tilt 0 and every brake engaged."""
        return self.last is not None and self.last.tilt == (0.0, 0.0, 0.0) and all(self.last.brakes)


@pytest.fixture
def rig() -> Rig:
    r = Rig()
    r.sample()
    r.confirm_brakes()
    return r


def test_every_sample_is_answered_with_its_stamp_and_the_brakes(rig):
    out = rig.sample()
    assert out.commands.stamp == rig.now
    assert out.commands.brakes == [True, True] and out.commands.tilt == (0.0, 0.0, 0.0)


def test_a_move_runs_the_law_and_its_release_shows_in_the_commands(rig):
    rig.start()
    out = rig.sample()
    assert out.commands.brakes == [False, True]
    assert out.commands.tilt[0] != 0.0            # the law tilts the base
    assert rig.of(core.MoveFeedback) and rig.of(core.MoveFeedback)[0].phase == "MOVING"


# ------------------------------------------------------------------------------- stale data
@pytest.mark.parametrize("law", sorted(LAWS))
def test_stale_joint_states_mid_move_abort_into_the_safe_state(rig, law):
    rig.start(law=law)
    for _ in range(10):
        rig.sample()
    assert not rig.safe()
    rig.tick(dt_ms=40)                            # 40 ms: not stale yet (timeout 50 ms)
    assert not rig.of(core.MoveFinished)
    rig.tick(dt_ms=20)                            # 60 ms since the last sample
    done = rig.of(core.MoveFinished)
    assert done and done[0].result.code == OutcomeCode.STALE_JOINT_STATES
    assert "joint_states stopped" in done[0].result.message
    assert rig.safe() and rig.of(core.SafeState)


def test_stale_joint_states_idle_with_a_brake_released_engage_every_brake(rig):
    rig.release()
    rig.sample()
    assert rig.last.brakes == [False, True]
    rig.tick(dt_ms=60)
    assert rig.safe() and "stale" in rig.of(core.SafeState)[0].reason


def test_a_release_the_safe_state_overrides_before_it_is_confirmed_is_not_a_success(rig):
    """SetBrakes releases joint_2; joint_states go stale before /brakes/state confirms, and the
    controller engages every brake. /brakes/state then confirms what is commanded, all engaged:
    the request's answer says it was not done as asked (NOT_SAFE), naming the safe state."""
    ticket = rig.c.request_brakes(rig.now, rig.wall, ["joint_2"], [False])
    assert isinstance(ticket, int)
    rig.sample()
    rig.tick(dt_ms=60)                            # stale: every brake engaged
    assert rig.safe()
    rig.confirm_brakes()
    answers = [a for a in rig.of(core.BrakesAnswered) if a.ticket == ticket]
    assert len(answers) == 1 and not answers[0].ok and answers[0].code == OutcomeCode.NOT_SAFE
    assert "not as asked: joint_2 commanded engaged again" in answers[0].message
    assert "stale" in answers[0].message
    again = rig.c.request_brakes(rig.now, rig.wall, ["joint_3"], [True])      # as asked: a success
    rig.confirm_brakes()
    assert [a.ok for a in rig.of(core.BrakesAnswered) if a.ticket == again] == [True]


def test_stale_joint_states_idle_with_every_brake_engaged_change_nothing(rig):
    rig.tick(dt_ms=500)
    assert not rig.of(core.SafeState)


def test_no_release_without_fresh_joint_states(rig):
    rig.tick(dt_ms=60)
    ans = rig.c.request_brakes(rig.now, rig.wall, ["joint_2"], [False])
    assert ans.code == OutcomeCode.STALE_JOINT_STATES and rig.c.brake_cmd["joint_2"]


# ------------------------------------------------------------------------------ the lease
def released(**config) -> Rig:
    r = Rig(**config)
    r.sample()
    r.confirm_brakes()
    r.release()
    return r


@pytest.mark.parametrize("node_s, wall_s, engaged", [
    (2.0, 0.2, False),     # a lock-stepped sim far ahead of the wall clock
    (0.2, 2.0, False),     # a paused sim
    (1.6, 1.6, True),      # both clocks past release_timeout
])
def test_the_release_lease_counts_on_both_clocks(node_s, wall_s, engaged):
    rig = released(release_timeout=1.5)
    for _ in range(100):
        rig.now += int(node_s * 1e7)
        rig.wall += wall_s * 1e-2
        rig._take(rig.c.on_joint_states(rig.now, rig.now, rig.q, [0.0] * 3))
        rig._take(rig.c.tick(rig.now, rig.wall))
    assert rig.c.brake_cmd["joint_2"] is engaged
    if engaged:
        assert rig.safe() and "released brake not used" in rig.of(core.SafeState)[0].reason


def test_the_lease_does_not_run_during_a_move(rig):
    rig = Rig(release_timeout=0.1)
    rig.sample()
    rig.confirm_brakes()
    rig.start()
    for _ in range(100):                         # 0.2 s of both clocks
        rig.sample()
        rig.tick(dt_ms=0)
    assert not rig.of(core.SafeState) and not rig.c.brake_cmd["joint_2"]


# -------------------------------------------------------------------------------- slip
def test_a_locked_joint_that_slips_ends_the_move_in_the_safe_state(rig):
    rig.start()
    rig.sample()
    rig.q[2] += 0.9 * DEG                         # within slip_tolerance (1 deg)
    rig.sample()
    assert not rig.of(core.MoveFinished)
    rig.q[2] += 0.2 * DEG
    rig.sample()
    done = rig.of(core.MoveFinished)
    assert done and done[0].result.code == OutcomeCode.BRAKE_FAULT
    assert "joint_3's brake slipped +1.100 deg" in done[0].result.message
    assert rig.safe()


@pytest.mark.parametrize("law", ["paper", "precise", "fast"])
def test_a_moving_joint_that_stays_in_its_count_under_the_tilt_ends_the_move(rig, law):
    """Under the move's tilt joint_2's reading has not changed while the model gives it 10
    counts of travel: its encoder is stuck or its brake holds. A reading that keeps changing
    never trips it."""
    moving = Rig()
    moving.sample()
    moving.confirm_brakes()
    moving.start(law=law)
    full = 0
    for _ in range(250):                          # 0.5 s, a count every 10 ms
        moving.q[1] += 0.25 * DESC.encoder.resolution
        moving.sample()
        full += abs(moving.last.tilt[0]) >= 0.3 * 1.5 * DEG
    assert not moving.of(core.MoveFinished)
    assert full >= 150                            # 0.3 s of it under a tilt the check looks at
    rig.start(law=law)
    for k in range(500):                          # 1 s
        rig.sample()
        if rig.of(core.MoveFinished):
            break
    done = rig.of(core.MoveFinished)
    assert done and done[0].result.code == OutcomeCode.BRAKE_FAULT
    assert "joint_2 still at 35.000 deg" in done[0].result.message
    assert "encoder is stuck or its brake holds" in done[0].result.message
    assert 0.25 <= k * 0.002 <= 1.0, k
    assert rig.safe()


@pytest.mark.parametrize("law", ["paper", "fast"])
def test_a_move_whose_brake_does_not_confirm_the_lock_is_not_a_success(law):
    """joint_2 arrives and the controller locks it, but its brake stays released: the move waits
    brake_timeout with the tilt at 0 (gravity off) for /brakes/state, then ends BRAKE_FAULT in the
    safe state. The same move with a working brake is a success, its lock confirmed at once."""
    from gravsnake_control.laws.law import Gains
    from gravsnake_sim.closed_loop import ClosedLoop, goal_of
    from gravsnake_sim.plant import Faults
    from gravsnake_sim.reduced import ReducedDynamics

    results = {}
    for fails in (False, True):
        faults = Faults(brake_fails_engage={"joint_2"} if fails else set())
        plant = ReducedDynamics(DESC, q0=[35 * DEG, 30 * DEG], faults=faults)
        loop = ClosedLoop(plant, ControllerConfig())
        assert loop.set_brakes({"joint_2": False}).ok
        results[fails] = loop.move(goal_of("joint_2", 50 * DEG, Gains(12.0, 1.2, 0.2), law=law))
        c = loop.controller
        assert c.tilt == (0.0, 0.0, 0.0) and all(c.brake_cmd.values())
    ok, failed = results[False], results[True]
    assert ok.code == OutcomeCode.SUCCESSFUL and ok.lock_time < 0.2, (ok.code, ok.message, ok.lock_time)
    assert failed.code == OutcomeCode.BRAKE_FAULT and not failed.success, (failed.code, failed.message)
    assert failed.message == ("joint_2's brake not confirmed engaged 1 s after the lock command (it arrived at "
                              f"{failed.final_angle / DEG:.3f} deg)")
    assert failed.lock_time >= 1.0 and failed.elapsed >= ok.elapsed + 0.8
    assert abs(failed.final_angle - ok.final_angle) < 0.1 * DEG      # the same move up to the lock


# ------------------------------------------------------------------------------- the tilt
@pytest.mark.parametrize("tilt, expected", [
    ((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ((0.01, math.inf, 0.0), (0.0, 0.0, 0.0)),
    ((0.1, 1.0, 2.0), (1.5 * DEG, 0.0, 0.0)),
    ((-0.1, 1.0, 2.0), (-1.5 * DEG, 0.0, 0.0)),
    ((0.01, 0.02, 0.03), (0.01, 0.02, 0.03)),
])
def test_the_tilt_setpoint_is_finite_and_within_the_limit(rig, tilt, expected):
    rig.c.tilt = tilt
    assert rig.sample().commands.tilt == pytest.approx(expected)


def test_a_lower_tilt_limit_bounds_the_running_move_at_once(rig):
    rig.start()
    rig.c.configure(tilt_limit=0.2 * DEG)
    for _ in range(50):
        assert abs(rig.sample().commands.tilt[0]) <= 0.2 * DEG


@pytest.mark.parametrize("name, value", [("k", 0.5), ("k1", 0.0), ("k2", -1.0), ("tilt_limit", 0.1),
                                         ("tilt_limit", 0.0), ("law", "fastest"), ("k", math.nan)])
def test_bad_settings_are_refused_with_their_name(rig, name, value):
    why = rig.c.check_parameter(name, value)
    assert why and f"'{name}'" in why


# ----------------------------------------------------------------------- releases and BUSY
def test_at_most_one_brake_released(rig):
    ans = rig.c.request_brakes(rig.now, rig.wall, ["joint_2", "joint_3"], [False, False])
    assert ans.code == OutcomeCode.NOT_SAFE and all(rig.c.brake_cmd.values())
    rig.release("joint_2")
    ans = rig.c.request_brakes(rig.now, rig.wall, ["joint_3"], [False])
    assert ans.code == OutcomeCode.NOT_SAFE


def test_no_release_while_the_tilt_is_not_zero(rig):
    rig.c.tilt = (0.5 * DEG, 0.0, 0.0)
    ans = rig.c.request_brakes(rig.now, rig.wall, ["joint_2"], [False])
    assert ans.code == OutcomeCode.NOT_SAFE and "not 0" in ans.message


def test_busy_during_an_admission_and_during_a_move(rig):
    rig.release()
    g = MoveGoal("joint_2", 50 * DEG)
    assert rig.c.accept_goal() and not rig.c.accept_goal()   # one goal at a time
    request = rig.c.admission_request(g, rig.now)
    rig.c.request_brakes(rig.now, rig.wall, ["joint_2"], [True])    # lock it: allowed
    ans = rig.c.request_brakes(rig.now, rig.wall, ["joint_2"], [False])
    assert ans.code == OutcomeCode.BUSY and "being admitted" in ans.message
    rig.c.request_brakes(rig.now, rig.wall, ["joint_2"], [False])
    rig.c.admission_ended()
    rig.release()
    rig.c.admission_request(g, rig.now)
    rig.c.start_move(g, make_move(request), rig.now)
    rig.sample()
    ans = rig.c.request_brakes(rig.now, rig.wall, ["joint_3"], [False])
    assert ans.code == OutcomeCode.NOT_SAFE           # two released
    # swap the released joint mid-move: refused, the move goes on
    ans = rig.c.request_brakes(rig.now, rig.wall, ["joint_2", "joint_3"], [True, False])
    assert ans.code == OutcomeCode.BUSY and "is running" in ans.message
    assert rig.sample().commands.brakes == [False, True] and rig.c.running()
    rig.c.goal_ended()
    assert rig.c.accept_goal()


def _worker_pids() -> set[int]:
    """This process's children that are multiprocessing's spawned workers."""
    pids = set()
    with open(f"/proc/{os.getpid()}/task/{os.getpid()}/children") as f:
        for pid in map(int, f.read().split()):
            try:
                with open(f"/proc/{pid}/cmdline", "rb") as c:
                    if b"spawn_main" in c.read():
                        pids.add(pid)
            except OSError:
                continue
    return pids


def test_the_admission_worker_answers_as_the_thread_and_outlives_a_killed_process(rig):
    rig.release()
    request = rig.c.admission_request(MoveGoal("joint_2", 50 * DEG), rig.now)
    before = _worker_pids()
    worker = AdmissionWorker()
    try:
        work = worker.submit(request)
        cf.wait([work], timeout=120)
        move, direct = answer(worker.collect(work)), make_move(request)
        assert move.spec == direct.spec
        (pid,) = _worker_pids() - before
        os.kill(pid, signal.SIGKILL)
        # the pool finds out at the next submit, or through the answer of that submit
        work = worker.submit(request)
        if work is not None:
            cf.wait([work], timeout=120)
            kind, why = worker.collect(work)
            assert kind == "error" and "Broken" in why
        work = worker.submit(request)       # a new process
        assert work is not None
        cf.wait([work], timeout=120)
        assert answer(worker.collect(work)).spec == direct.spec
        assert pid not in _worker_pids()
    finally:
        worker.stop()


def test_admission_tells_it_runs_at_ten_hertz_of_wall_time(rig):
    rig.release()
    rig.c.admission_request(MoveGoal("joint_2", 50 * DEG), rig.now)
    for _ in range(25):
        rig.sample()
        rig.tick(dt_ms=0, wall=0.02)             # 0.5 s of wall time
    phases = [e.phase for e in rig.of(core.MoveFeedback)]
    assert phases.count("ADMISSION") == 5


def test_a_brake_request_unconfirmed_in_time_ends_in_the_safe_state(rig):
    ticket = rig.c.request_brakes(rig.now, rig.wall, ["joint_2"], [False], timeout=0.1)
    for _ in range(3):
        rig.sample()
        rig.tick(dt_ms=20)
    assert not rig.of(core.BrakesAnswered)
    for _ in range(3):
        rig.sample()
        rig.tick(dt_ms=20)
    ans = rig.of(core.BrakesAnswered)
    assert ans and ans[0].ticket == ticket and ans[0].code == OutcomeCode.BRAKE_FAULT
    assert "joint_2 commanded released but is engaged" in ans[0].message
    rig.sample()
    assert rig.safe()


# ------------------------------------------------------------------------------- goals
@pytest.mark.parametrize("goal, code, words", [
    (MoveGoal("joint_9", 0.5), OutcomeCode.INVALID_JOINTS, "unknown joint 'joint_9'"),
    (MoveGoal("joint_2", math.nan), OutcomeCode.INVALID_GOAL, "goal target nan"),
    (MoveGoal("joint_2", 0.5, k1=-1.0), OutcomeCode.INVALID_GOAL, "goal k1 -1.0"),
    (MoveGoal("joint_2", 4.0), OutcomeCode.INVALID_GOAL, "outside joint_2's limits"),
    (MoveGoal("joint_2", 0.5, reference=7), OutcomeCode.INVALID_GOAL, "reference 7"),
    (MoveGoal("joint_2", 0.5, law="fastest"), OutcomeCode.INVALID_GOAL, "law 'fastest'"),
    (MoveGoal("joint_3", 0.5), OutcomeCode.NOT_READY, "joint_3 must be the one released joint"),
])
def test_bad_goals_are_refused_and_nothing_moves(rig, goal, code, words):
    rig.release("joint_2")
    with pytest.raises(GoalRejected) as e:
        rig.c.admission_request(goal, rig.now)
    assert e.value.code == code and words in str(e.value)
    assert rig.c.admitting is None and rig.c.move is None
    assert rig.sample().commands.tilt == (0.0, 0.0, 0.0)


def test_a_goal_whose_brake_is_not_released_is_not_ready(rig):
    with pytest.raises(GoalRejected) as e:
        rig.c.admission_request(MoveGoal("joint_2", 50 * DEG), rig.now)
    assert e.value.code == OutcomeCode.NOT_READY


def test_the_goal_is_checked_again_when_its_admission_ends(rig):
    rig.release()
    g = MoveGoal("joint_2", 50 * DEG)
    move = make_move(rig.c.admission_request(g, rig.now))
    rig.tick(dt_ms=60)                            # joint_states went stale meanwhile
    with pytest.raises(GoalRejected) as e:
        rig.c.start_move(g, move, rig.now)
    assert e.value.code in (OutcomeCode.STALE_JOINT_STATES, OutcomeCode.NOT_READY)
    assert rig.c.move is None


# ------------------------------------------------------------------------------- cancel
def test_cancel_brakes_the_link_then_returns_the_tilt_to_zero(rig):
    rig.start()
    for _ in range(100):
        rig.sample()
    rig.c.cancel()
    out = rig.sample()
    assert out.commands.brakes == [True, True] and out.commands.tilt[0] != 0.0   # ramps, no step
    for _ in range(2000):
        rig.sample()
        if rig.of(core.MoveFinished):
            break
    assert rig.of(core.MoveFinished)[0].result.code == OutcomeCode.CANCELED
    assert rig.safe()


def test_engaging_every_brake_mid_move_stops_it(rig):
    rig.start()
    rig.sample()
    rig.c.request_brakes(rig.now, rig.wall, [], [], engage_all=True)
    assert all(rig.sample().commands.brakes)
    for _ in range(2000):
        rig.sample()
        if rig.of(core.MoveFinished):
            break
    assert rig.of(core.MoveFinished)[0].result.code == OutcomeCode.NOT_SAFE


def test_a_goal_that_ends_with_its_move_running_leaves_the_safe_state(rig):
    rig.start()
    rig.sample()
    rig.c.goal_ended()
    assert rig.sample().commands.tilt == (0.0, 0.0, 0.0) and rig.safe()


def test_shutdown_commands_the_safe_state(rig):
    rig.start()
    rig.sample()
    c = rig.c.shutdown(rig.now)
    assert c.tilt == (0.0, 0.0, 0.0) and all(c.brakes)


# -------------------------------------------------------------------------------- repeats
def test_commands_repeat_at_the_command_rate_when_joint_states_stop(rig):
    rig.sample()
    assert rig.tick(dt_ms=10).commands is None    # answered 10 ms ago
    assert rig.tick(dt_ms=10).commands is not None
    assert rig.tick(dt_ms=10).commands is None


# ------------------------------------------------- real time: what a joint_states sample gets
def realtime_rig() -> Rig:
    r = Rig(answer_every_sample=False)      # the node's setting without use_sim_time
    r.sample()
    r.confirm_brakes()
    return r


def test_in_real_time_an_idle_controller_sends_its_commands_at_the_command_rate():
    lockstep, rig = Rig(), realtime_rig()
    assert all(lockstep.sample().commands.send == (True, True, True) for _ in range(100))
    answers = [(rig.now, out.commands) for _ in range(100) if (out := rig.sample()).commands]
    assert len(answers) == 10                        # 200 ms at 50 Hz, not 100 samples at 500 Hz
    assert all(c.send == (True, True, True) and c.stamp == t for t, c in answers)
    assert all(t1 - t0 == 20 * MS for (t0, _), (t1, _) in zip(answers, answers[1:]))
    assert rig.tick(dt_ms=1).commands is None         # samples flow: the timer repeats nothing


def test_in_real_time_a_change_goes_out_with_the_next_sample():
    rig = realtime_rig()
    rig.sample()
    assert isinstance(rig.release(), int)
    c = rig.sample().commands
    assert c is not None and c.send == (False, True, False) and c.brakes == [False, True]
    assert rig.sample().commands is None


def test_in_real_time_a_tilt_goes_out_when_the_drive_s_extrapolation_of_the_last_would_miss_it():
    rig = realtime_rig()
    rig.start()
    tol_p, tol_v = schedule.TILT_TOLERANCE
    gap = 0.8 * DESC.servo.setpoint_horizon            # 20 ms
    sent, outs = None, []
    for _ in range(300):
        out = rig.sample()
        outs.append(out)
        law = rig.c.limit_tilt(rig.c.tilt)
        if out.commands is not None and out.commands.send[0]:
            assert out.commands.tilt == law
            sent = (rig.now, *law)
            continue
        # not sent: the drive's extrapolation of the last one sent is the law's tilt
        t0, p, v, a = sent
        h = (rig.now - t0) * 1e-9
        assert h < gap
        assert abs(p + v * h + 0.5 * a * h * h - law[0]) <= tol_p and abs(v + a * h - law[1]) <= tol_v
    tilt_sent = sum(o.commands is not None and o.commands.send[0] for o in outs)
    assert 30 < tilt_sent < 250, tilt_sent             # neither every sample nor only the repeats
    brakes = [o.commands is not None and o.commands.send[1] for o in outs]
    assert 30 <= brakes.count(True) <= 32                # 600 ms: repeats at 50 Hz, not every sample
    rig.c.cancel(rig.now)
    for _ in range(5000):
        if not rig.c.running():
            break
        rig.sample()
    assert not rig.c.running()
    rig.c.goal_ended()
    for _ in range(20):
        rig.sample()
    assert rig.c.tilt == (0.0, 0.0, 0.0)
    assert sum(rig.sample().commands is not None for _ in range(100)) == 10     # tilt 0: the repeats alone


def test_a_repeat_during_a_gap_carries_the_tilt_as_the_drive_has_followed_it():
    rig = realtime_rig()
    rig.start()
    while rig.c.tilt[1] == 0.0:                # into the move: the tilt ramping
        rig.sample()
    last, t_sample = rig.c.limit_tilt(rig.c.tilt), rig.now
    c = rig.tick(dt_ms=20).commands             # no sample for 20 ms: the timer's repeat
    assert c is not None and c.stamp == rig.now
    expected = rig.c.limit_tilt(DESC.servo.follow(last, (rig.now - t_sample) * 1e-9))
    assert c.tilt == expected and c.tilt[0] != last[0]


def test_a_move_whose_tilt_goes_out_only_on_change_is_the_move_of_every_tilt():
    """The schedule's rule and the drive's extrapolation (the plant's) agree: the fast law's
    experiment 1 with the tilt sent only where the drive would miss it ends as with every tilt."""
    from dataclasses import replace
    from gravsnake_control.laws.law import Gains
    from gravsnake_sim import closed_loop as cl
    from gravsnake_sim.reduced import ReducedDynamics

    runs = {}
    for every in (True, False):
        loop = cl.move_loop(ReducedDynamics(DESC, q0=[35 * DEG, 30 * DEG]), Gains(12.0, 1.2, 0.2), law="fast")
        loop.controller.config = replace(loop.controller.config, answer_every_sample=every)
        sent, apply = [], loop._apply
        loop._apply = lambda cmd: (sent.append(cmd.send[0]), apply(cmd))
        assert loop.set_brakes({"joint_2": False}, timeout=2.0).ok
        res = loop.move(cl.goal_of("joint_2", 50 * DEG, Gains(12.0, 1.2, 0.2), False))
        runs[every] = res, sum(sent)
    (every, n_every), (change, n_change) = runs[True], runs[False]
    assert every.code == change.code == OutcomeCode.SUCCESSFUL
    assert abs(change.move_time - every.move_time) <= 0.01 and abs(change.final_angle - every.final_angle) <= 1e-9
    assert n_change < 0.4 * n_every, (n_change, n_every)      # every sample's tilt: n_every


# ------------------------------------------------------------------ generated bad input
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

NONFINITE = st.sampled_from([math.nan, math.inf, -math.inf])
NAMES = st.one_of(st.sampled_from(["", "joint_1", "joint_4", "JOINT_2", "joint_2 "]),
                  st.text(max_size=12).filter(lambda x: x not in ("joint_2", "joint_3")))
FIELDS = ("duration", "position_tolerance", "velocity_tolerance", "timeout", "k", "k1", "k2")
BAD_GOALS = st.one_of(
    st.builds(lambda j: MoveGoal(j, 45 * DEG), NAMES),
    st.builds(lambda t: MoveGoal("joint_2", t), st.one_of(NONFINITE, st.floats(3.2, 1e3), st.floats(-1e3, -3.2))),
    st.builds(lambda f, v: MoveGoal("joint_2", 45 * DEG, **{f: v}), st.sampled_from(FIELDS),
              st.one_of(NONFINITE, st.floats(-1e6, -1e-9))),
    st.builds(lambda r: MoveGoal("joint_2", 45 * DEG, reference=r), st.integers(2, 255)),
    st.builds(lambda law: MoveGoal("joint_2", 45 * DEG, law=law),
              st.text(min_size=1, max_size=10).filter(lambda x: x not in LAWS)),
    st.builds(lambda j: MoveGoal(j, 45 * DEG), st.just("joint_3")),     # not the released joint
)
BAD_BRAKES = st.one_of(
    st.builds(lambda n: (n, [False] * len(n), 0.0), st.lists(NAMES, min_size=1, max_size=3)),
    st.just((["joint_2", "joint_3"], [False, False], 0.0)),
    st.builds(lambda n: (["joint_2", "joint_3"][:n], [False] * (3 - n), 0.0), st.integers(1, 2)),
    st.just(([], [], 0.0)),
    st.builds(lambda t: (["joint_3"], [False], t), st.one_of(NONFINITE, st.floats(-1e6, -1e-9))),
)
GENERATED = settings(deadline=None, derandomize=True, database=None, max_examples=400,
                     suppress_health_check=list(HealthCheck))


@GENERATED
@given(BAD_GOALS)
def test_generated_bad_goals_are_refused_and_nothing_moves(goal):
    rig = Rig()
    rig.sample()
    rig.confirm_brakes()
    rig.release("joint_2")
    with pytest.raises(GoalRejected) as e:
        rig.c.admission_request(goal, rig.now)
    assert e.value.code != OutcomeCode.SUCCESSFUL and str(e.value)
    assert rig.c.admitting is None and rig.c.move is None
    assert rig.sample().commands.tilt == (0.0, 0.0, 0.0)


@GENERATED
@given(BAD_BRAKES)
def test_generated_bad_brake_requests_are_refused_and_nothing_changes(request):
    rig = Rig()
    rig.sample()
    rig.confirm_brakes()
    rig.release("joint_2")
    before = dict(rig.c.brake_cmd)
    names, engaged, timeout = request
    ans = rig.c.request_brakes(rig.now, rig.wall, names, engaged, timeout=timeout)
    assert isinstance(ans, core.BrakesAnswered) and not ans.ok and ans.message
    assert rig.c.brake_cmd == before


@GENERATED
@given(st.one_of(
    st.tuples(st.just("k"), st.one_of(NONFINITE, st.floats(-1e6, 0.999))),
    st.tuples(st.sampled_from(["k1", "k2"]), st.one_of(NONFINITE, st.floats(-1e6, 0.0))),
    st.tuples(st.just("tilt_limit"), st.one_of(NONFINITE, st.floats(-1.0, 0.0), st.floats(0.0873, 1e6))),
    st.tuples(st.just("law"), st.text(max_size=8).filter(lambda x: x not in LAWS)),
))
def test_generated_bad_settings_are_refused(p):
    name, value = p
    assert Controller(DESC).check_parameter(name, value)


def test_a_late_tick_lets_the_queued_samples_in_before_it_judges_staleness(rig):
    """The controller's own stall: its timer runs 200 ms late, before the samples that queued up
    meanwhile are taken. It waits one tick; the samples arrive; the move goes on."""
    rig.start()
    for _ in range(10):
        rig.sample()
        rig.tick(dt_ms=0)
    rig.tick(dt_ms=200)                          # late: 200 ms since the last tick and sample
    assert not rig.of(core.MoveFinished) and not rig.of(core.SafeState)
    for _ in range(100):                         # the queued samples, taken at once
        rig.c.on_joint_states(rig.now, rig.now - 100 * MS, rig.q, [0.0] * 3)
    rig.tick(dt_ms=20)
    assert not rig.of(core.MoveFinished) and rig.c.running()
    assert rig.c.stats.tick_gap >= 0.2 and rig.c.stats.joint_states_gap_ns >= 200 * MS


def test_a_late_tick_with_no_samples_queued_still_ends_in_the_safe_state(rig):
    rig.start()
    rig.sample()
    rig.tick(dt_ms=0)
    rig.tick(dt_ms=200)
    rig.tick(dt_ms=20)
    assert rig.of(core.MoveFinished)[0].result.code == OutcomeCode.STALE_JOINT_STATES
    assert rig.safe() and rig.c.stats.safe_states == 1


@pytest.mark.parametrize("name", [n for n, *_ in core.SETTINGS])
def test_a_settings_descriptor_range_is_what_its_check_accepts(name):
    c = Controller(DESC)
    lo, hi = c.parameter_range(name)
    assert c.check_parameter(name, lo) is None and c.check_parameter(name, hi) is None
    if name in ("k", "k1", "k2", "tilt_limit"):
        assert c.check_parameter(name, lo * (1 - 1e-3) if lo > 0 else -1e-3)
    if name == "tilt_limit":
        assert hi == pytest.approx(5 * DEG) and c.check_parameter(name, hi * (1 + 1e-6))


def test_the_params_file_holds_exactly_the_config_defaults():
    """config/params/controller.yaml cannot drift from ControllerConfig: every parameter of the
    config with its default, to the last digit and of its type, and no other key but the node's
    own robot_description, warm_up and answer_every_sample (false: use_sim_time sets it)."""
    params = yaml.safe_load(PARAMS_FILE.read_text())["/**"]["ros__parameters"]
    defaults = ControllerConfig()
    expected = {p.name: getattr(defaults, p.name) for p in core.PARAMETERS}
    assert set(params) - set(expected) == {"robot_description", "warm_up", "answer_every_sample"}, \
        "keys the config does not have"
    assert params["answer_every_sample"] is False
    assert set(expected) - set(params) == set(), "parameters missing from the file"
    got = {n: params[n] for n in expected}
    assert got == expected
    assert {n: type(v) for n, v in got.items()} == {n: type(v) for n, v in expected.items()}


def test_every_parameter_comes_from_the_one_table():
    """PARAMETERS and SETTINGS are ControllerConfig's fields (all but answer_every_sample, which
    the node sets from use_sim_time and its own parameter); a number has a range holding its default and a
    description that names its unit."""
    defaults, c = ControllerConfig(), Controller(DESC)
    names = [f for f in ControllerConfig.__dataclass_fields__ if f != "answer_every_sample"]
    assert [p.name for p in core.PARAMETERS] == names
    assert [s.name for s in core.SETTINGS] == [p.name for p in core.PARAMETERS
                                               if p.lo is not None and not p.read_only]
    assert [p.name for p in core.PARAMETERS if p.read_only] == ["command_rate"]
    assert ControllerConfig().tilt_limit == 1.5 * DEG
    for p in core.PARAMETERS:
        default = getattr(defaults, p.name)
        if p.lo is None:
            assert isinstance(default, str) and not p.unit, p.name
            continue
        lo, hi = c.parameter_range(p.name)
        assert isinstance(default, float) and lo <= default <= hi, p.name
        assert not p.unit or re.search(rf", {re.escape(p.unit)}(?![\w/])", p.description), p.name


# ------------------------------------------------------------------ a goal that releases
def admit_releasing(rig: Rig, **goal) -> MoveGoal:
    """A MoveLink goal with ``release``: admitted with every brake engaged, then started."""
    g = MoveGoal("joint_2", 50 * DEG, release=True, **goal)
    assert rig.c.accept_goal()
    move = make_move(rig.c.admission_request(g, rig.now))
    assert all(rig.c.brake_cmd.values())                 # nothing released during the admission
    rig.c.start_move(g, move, rig.now)
    return g


def test_a_releasing_goal_is_admitted_braked_and_moves_once_the_release_is_confirmed(rig):
    admit_releasing(rig)
    out = rig.sample()
    assert out.commands.brakes == [False, True] and out.commands.tilt == (0.0, 0.0, 0.0)
    assert not rig.c.move.started                        # no sample for the move yet
    assert rig.of(core.MoveFeedback)[-1].phase == "RELEASE"
    rig.confirm_brakes()
    rig.sample()
    assert rig.c.move.started and rig.sample().commands.tilt[0] != 0.0


def test_a_releasing_goal_whose_release_is_not_confirmed_ends_in_the_safe_state(rig):
    admit_releasing(rig)
    for _ in range(60):                                  # 1.2 s: brake_timeout is 1 s
        rig.sample(dt_ms=20)
        rig.tick(dt_ms=0)
    done = rig.of(core.MoveFinished)
    assert done and done[0].result.code == OutcomeCode.BRAKE_FAULT and "did not confirm" in done[0].result.message
    assert rig.safe()


def test_a_releasing_goal_canceled_before_its_release_ends_at_once(rig):
    admit_releasing(rig)
    rig.sample()
    out = rig.c.cancel(rig.now)
    assert out.events and out.events[-1].result.code == OutcomeCode.CANCELED
    assert rig.sample().commands.brakes == [True, True]


def test_a_releasing_goal_needs_what_a_release_needs(rig):
    rig.c.tilt = (0.5 * DEG, 0.0, 0.0)
    with pytest.raises(GoalRejected) as e:
        rig.c.admission_request(MoveGoal("joint_2", 50 * DEG, release=True), rig.now)
    assert e.value.code == OutcomeCode.NOT_SAFE
    rig.c.tilt = (0.0, 0.0, 0.0)
    rig.tick(dt_ms=60)
    with pytest.raises(GoalRejected) as e:
        rig.c.admission_request(MoveGoal("joint_2", 50 * DEG, release=True), rig.now)
    assert e.value.code == OutcomeCode.STALE_JOINT_STATES


# ------------------------------------------------------------------- admission ahead of time
def test_a_prepared_admission_stands_for_the_same_goal_from_the_same_start(rig):
    """A Deploy's next link is admitted while the link before moves: the goal that comes after
    it takes that admission when it is the same goal with the same settings and every passive
    joint is within one encoder count of where it was prepared; anything else is admitted anew."""
    count = DESC.encoder.resolution
    goal = MoveGoal("joint_2", 50 * DEG, release=True)
    at = [Q0[1] + 0.6 * count, Q0[2]]           # where the arm is expected to be: within a count
    prepared = rig.c.prepare(goal, at)
    request = rig.c.check_goal(goal, rig.now)          # what the goal's admission would compute
    assert rig.c.reuses(prepared, request, at)
    # the prepared admission is a full one, at the expected start
    assert make_move(prepared).spec.start == pytest.approx(at[0])
    assert not rig.c.reuses(prepared, request, [Q0[1] + 1.5 * count, Q0[2]])   # another start
    assert not rig.c.reuses(prepared, request, [Q0[1], Q0[2] - 1.5 * count])   # another link moved
    other = rig.c.check_goal(MoveGoal("joint_2", 51 * DEG, release=True), rig.now)
    assert not rig.c.reuses(prepared, other, at)                               # another target
    rig.c.configure(k1=2.0)
    again = rig.c.check_goal(goal, rig.now)
    assert not rig.c.reuses(prepared, again, at)                               # a setting changed


@pytest.mark.parametrize("positions, words", [([35 * DEG], "2 finite angles"),
                                              ([35 * DEG, math.nan], "2 finite angles")])
def test_a_prepare_with_bad_positions_is_refused_with_what_was_wrong(rig, positions, words):
    with pytest.raises(GoalRejected) as e:
        rig.c.prepare(MoveGoal("joint_2", 50 * DEG, release=True), positions)
    assert e.value.code == OutcomeCode.INVALID_GOAL and words in str(e.value)
    with pytest.raises(GoalRejected) as e:
        rig.c.prepare(MoveGoal("joint_9", 50 * DEG, release=True), [0.0, 0.0])
    assert "joint_9" in str(e.value)
    assert rig.safe() or rig.last.brakes == [True, True]        # nothing moved


def test_the_moves_phases_are_timed_and_the_locked_tilt_returns_at_once(rig):
    """release_time, move_time, lock_time and stop_time of the result; once /brakes/state
    confirms the lock, the tilt is back at 0 within 0.15 s (it was held 0.1 s, then took 0.23 s
    to reach 1e-6 rad at landing_rate)."""
    g = MoveGoal("joint_2", 50 * DEG, release=True, law="fast")
    assert rig.c.accept_goal()
    rig.c.start_move(g, make_move(rig.c.admission_request(g, rig.now)), rig.now)
    from gravsnake_sim.full import FullDynamics
    plant = FullDynamics(DESC, q0=Q0[1:])
    locked_at = zero_at = None
    for _ in range(5000):
        rig.now += 2 * MS
        plant.step(int(round(0.002 / plant.dt)))
        pos, vel = plant.measure()
        out = rig._take(rig.c.on_joint_states(rig.now, rig.now, list(pos), list(vel)))
        plant.command_tilt(*out.commands.tilt)
        plant.command_brakes(dict(zip(rig.c.passive, out.commands.brakes)))
        rig._take(rig.c.on_brake_state(rig.now, {j: bool(e) for j, e in plant.brake_state().items()}))
        if locked_at is None and rig.of(core.MoveFeedback) and plant.brake_state()["joint_2"] \
                and rig.c.brake_cmd["joint_2"] and rig.c.move.locked_at is not None:
            locked_at = rig.now
        if locked_at is not None and zero_at is None and out.commands.tilt[0] == 0.0:
            zero_at = rig.now
        if rig.of(core.MoveFinished):
            break
    r = rig.of(core.MoveFinished)[0].result
    assert r.success, r.message
    assert 0.05 <= r.release_time < 0.1          # the brake's 50 ms, then the first sample
    assert r.move_time > 0 and 0.0 < r.lock_time < 0.1 and 0.0 <= r.stop_time < 0.15
    assert zero_at is not None and (zero_at - locked_at) * 1e-9 < 0.15
