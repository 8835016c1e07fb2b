"""The Plant interface shared by both simulators: inputs, brakes, watchdogs, encoders, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gravsnake_control.robot.description import load_description
from gravsnake_control.units import DEG
from gravsnake_sim import Faults, PlantInputError
from gravsnake_sim.full import FullDynamics
from gravsnake_sim.reduced import ReducedDynamics

DESC = load_description("prototype")
PLANTS = [FullDynamics, ReducedDynamics]


def drive(p, seconds, tilt=None, brakes=None, rate=100.0):
    """Command at ``rate`` Hz for ``seconds``: tilt(t) -> (pos, vel) or None, brakes dict or None."""
    chunk = int(round(1.0 / (rate * p.dt)))
    out = []
    for _ in range(int(round(seconds / (chunk * p.dt)))):
        if tilt is not None:
            p.command_tilt(*tilt(p.t))
        if brakes is not None:
            p.command_brakes(brakes)
        p.step(chunk)
        out.append(p.positions)
    return np.array(out)


@pytest.mark.parametrize("cls", PLANTS)
def test_bad_inputs_raise_and_change_nothing(cls):
    p = cls(DESC, q0=DESC.configuration("experiment_1"))
    p.command_tilt(0.5 * DEG)
    p.command_brakes({"joint_2": False})
    p.step(5)
    before = (p.positions, p.tilt_reference(), p.brake_commanded(), p.brake_state(), p.t)
    bad = [
        lambda: p.command_tilt(float("nan")),
        lambda: p.command_tilt(float("inf")),
        lambda: p.command_tilt(0.0, float("nan")),
        lambda: p.command_tilt(0.0, 0.0, float("-inf")),
        lambda: p.command_tilt("abc"),
        lambda: p.command_tilt(DESC.links[0].upper + 1e-6),
        lambda: p.command_tilt(DESC.links[0].lower - 1e-6),
        lambda: p.command_brakes({"joint_9": True}),
        lambda: p.command_brakes({"joint_1": True}),  # the tilt joint has no brake
        lambda: p.command_brakes({"joint_2": 1}),
        lambda: p.command_brakes({"joint_2": "yes"}),
        lambda: p.command_brakes({"joint_3": False, "joint_2": None}),
        lambda: p.command_brakes(["joint_2"]),
        lambda: p.step(-1),
        lambda: p.step(1.5),
    ]
    for f in bad:
        with pytest.raises(PlantInputError):
            f()
    after = (p.positions, p.tilt_reference(), p.brake_commanded(), p.brake_state(), p.t)
    assert np.array_equal(before[0], after[0]) and before[1:] == after[1:]
    with pytest.raises(PlantInputError, match="joint_9"):
        p.command_brakes({"joint_9": True})
    with pytest.raises(PlantInputError, match="limits"):
        p.command_tilt(0.2)
    assert isinstance(PlantInputError("x"), ValueError)


@pytest.mark.parametrize("cls", PLANTS)
def test_bad_constructor_arguments(cls):
    with pytest.raises(PlantInputError):
        cls(DESC, q0=[0.1])
    with pytest.raises(PlantInputError):
        cls(DESC, q0=[0.0, 4.0])  # beyond the joint limits
    with pytest.raises(PlantInputError):
        cls(DESC, dt=0.0)
    p = cls(DESC, q0=[0.0, 0.2, 0.3])  # full joint vector
    assert np.allclose(p.positions, [0.0, 0.2, 0.3])


@pytest.mark.parametrize("cls", PLANTS)
def test_brake_delays(cls):
    p = cls(DESC)
    dt = p.dt
    assert p.brake_state() == {"joint_2": True, "joint_3": True}
    rel = DESC.links[1].brake.release_delay
    eng = DESC.links[1].brake.engage_delay
    p.command_brakes({"joint_2": False})
    n = int(round(rel / dt))
    p.step(n - 1)
    assert p.brake_state()["joint_2"] is True
    p.step(1)
    assert p.brake_state() == {"joint_2": False, "joint_3": True}
    p.command_brakes({"joint_2": True})
    n = int(round(eng / dt))
    p.step(n - 1)
    assert p.brake_state()["joint_2"] is False
    p.step(1)
    assert p.brake_state()["joint_2"] is True
    # a command back before the change is due cancels it
    p.command_brakes({"joint_3": False})
    p.step(int(round(rel / dt)) // 2)
    p.command_brakes({"joint_3": True})
    p.step(int(round(rel / dt)) * 2)
    assert p.brake_state()["joint_3"] is True


@pytest.mark.parametrize("cls", PLANTS)
def test_brakes_fail_safe_on_command_timeout(cls):
    p = cls(DESC)
    to = DESC.servo.cmd_timeout
    drive(p, 0.3, brakes={"joint_2": False})
    assert p.brake_state()["joint_2"] is False and p.diagnostics() == []
    # commands stop: after cmd_timeout the brake is commanded engaged, it engages after its delay
    p.step(int(round(to / p.dt)) - 1)
    assert p.brake_state()["joint_2"] is False
    p.step(1)
    assert p.brakes_timed_out and p.brake_commanded() == {"joint_2": True, "joint_3": True}
    assert any("brakes" in d for d in p.diagnostics())
    p.step(int(round(DESC.links[1].brake.engage_delay / p.dt)))
    assert p.brake_state() == {"joint_2": True, "joint_3": True}
    # a fresh command releases again
    drive(p, 0.2, brakes={"joint_2": False})
    assert p.brake_state()["joint_2"] is False and not p.brakes_timed_out


@pytest.mark.parametrize("cls", PLANTS)
def test_a_stale_commands_engagement_is_taken_and_keeps_nothing_alive(cls):
    """keepalive=False (a stale brake command's engagements, docs/interfaces.md): the named
    brake engages, and the command timeout still runs from the last fresh command."""
    p = cls(DESC)
    to_steps = int(round(DESC.servo.cmd_timeout / p.dt))
    drive(p, 0.3, brakes={"joint_2": False})
    p.command_brakes({"joint_2": True}, keepalive=False)
    p.step(int(round(DESC.links[1].brake.engage_delay / p.dt)) + 1)
    assert p.brake_state() == {"joint_2": True, "joint_3": True} and not p.brakes_timed_out
    p.command_brakes({"joint_2": True}, keepalive=False)
    p.step(to_steps)
    assert p.brakes_timed_out and p.brake_commanded() == {"joint_2": True, "joint_3": True}


@pytest.mark.parametrize("cls", PLANTS)
def test_servo_returns_to_zero_on_timeout(cls):
    p = cls(DESC, q0=DESC.configuration("experiment_1"))
    amp = 1.2 * DEG
    drive(p, 1.0, tilt=lambda t: (amp * min(t / 0.5, 1.0), amp / 0.5 if t < 0.5 else 0.0))
    assert abs(p.positions[0] - amp) < 0.01 * DEG
    assert not p.tilt_timed_out
    traj, vels, torques = [], [], []
    for _ in range(3000):
        p.step(1)
        traj.append(p.positions[0])
        vels.append(p.velocities[0])
        if cls is FullDynamics:
            torques.append(p.tilt_torque)
    traj = np.array(traj)
    assert p.tilt_timed_out and any("tilt" in d for d in p.diagnostics())
    n_to = int(round(DESC.servo.cmd_timeout / p.dt))
    assert abs(traj[n_to - 5] - amp) < 0.05 * DEG  # held until the timeout
    assert abs(traj[-1]) < 1e-3 * DEG and abs(p.velocities[0]) < 1e-4
    assert np.all(np.abs(vels) <= DESC.servo.max_speed * 0.5 + 1e-9)
    assert np.all(np.diff(traj[n_to:]) <= 1e-9)  # a monotonic ramp, no overshoot
    if torques:
        assert np.max(np.abs(torques)) < DESC.servo.max_torque
    assert p.tilt_reference() == (0.0, 0.0, 0.0)
    # a fresh command is followed again
    drive(p, 0.3, tilt=lambda t: (0.5 * DEG, 0.0))
    assert abs(p.positions[0] - 0.5 * DEG) < 0.01 * DEG


@pytest.mark.parametrize("cls", PLANTS)
def test_setpoint_extrapolated_over_the_horizon_then_held(cls):
    p = cls(DESC)
    h = DESC.servo.setpoint_horizon                   # 25 ms
    p.command_tilt(0.0, 0.01)
    p.step(2)
    p.command_tilt(0.1 * DEG, 0.01, 0.2)             # followed until the next one, up to h
    p.step(20)
    ref = p.tilt_reference()
    assert ref[0] == pytest.approx(0.1 * DEG + 0.02 * 0.01 + 0.5 * 0.2 * 0.02 ** 2)
    assert ref[1] == pytest.approx(0.01 + 0.2 * 0.02) and ref[2] == 0.2
    p.step(10)
    assert p.tilt_reference() == (pytest.approx(0.1 * DEG + h * 0.01 + 0.5 * 0.2 * h * h), 0.0, 0.0)


@pytest.mark.parametrize("cls", PLANTS)
def test_brake_fails_release_and_engage(cls):
    q0 = DESC.configuration("experiment_1")
    f = Faults(brake_fails_release={"joint_2"})
    p = cls(DESC, q0=q0, faults=f)
    tilt = lambda t: (1.0 * DEG * min(t, 1.0), 1.0 * DEG if t < 1 else 0.0)  # noqa: E731
    x = drive(p, 2.0, tilt=tilt, brakes={"joint_2": False})
    assert p.brake_state()["joint_2"] is True
    assert any("joint_2" in d and "release" in d for d in p.diagnostics())
    assert np.max(np.abs(x[:, 1] - q0[0])) < 0.01 * DEG
    # the fault cleared: the next command releases it and the link falls
    f.brake_fails_release.clear()
    x = drive(p, 1.0, tilt=lambda t: (1.0 * DEG, 0.0), brakes={"joint_2": False})
    assert p.brake_state()["joint_2"] is False
    assert np.max(np.abs(x[:, 1] - q0[0])) > 1.0 * DEG
    # now it will not engage
    f.brake_fails_engage.add("joint_2")
    drive(p, 0.3, tilt=lambda t: (1.0 * DEG, 0.0), brakes={"joint_2": True})
    assert p.brake_state()["joint_2"] is False
    assert any("joint_2" in d and "engage" in d for d in p.diagnostics())


@pytest.mark.parametrize("cls", PLANTS)
def test_encoder_quantisation_and_velocity(cls):
    p = cls(DESC, q0=[0.0, 0.3, -0.2])
    res = DESC.encoder.resolution
    pos, vel = p.measure()
    assert np.array_equal(pos, np.floor(p.positions / res) * res)
    assert pos[2] < -0.2 <= pos[2] + res  # floor, like a counter, also below 0
    assert np.array_equal(vel, np.zeros(3))
    # constant tilt rate: the estimate converges to it (within the quantisation)
    v = 0.2
    p.command_tilt(-0.02, v)
    for _ in range(200):
        p.step(1)
        p.command_tilt(-0.02 + v * p.t, v)
    pos, vel = p.measure()
    true = p.positions
    assert np.all(pos <= true) and np.all(true - pos < res)
    assert vel[0] == pytest.approx(v, abs=0.3 * res / 0.02)
    assert np.array_equal(vel[1:], [0.0, 0.0])


@pytest.mark.parametrize("cls", PLANTS)
def test_encoder_noise(cls):
    p = cls(DESC, q0=[0.0, 0.3, -0.2], seed=3, faults=Faults(encoder_noise=3.0))
    p.step(50)
    res = DESC.encoder.resolution
    samples = []
    for _ in range(200):
        p.step(1)
        samples.append(p.measure()[0])
    err = (np.array(samples) - p.positions) / res
    assert 1.5 < np.std(err) < 5.0
    q = cls(DESC, q0=[0.0, 0.3, -0.2], seed=3, faults=Faults(encoder_noise=3.0))
    q.step(250)
    assert np.array_equal(q.measure()[0], samples[-1])
    r = cls(DESC, q0=[0.0, 0.3, -0.2], seed=4, faults=Faults(encoder_noise=3.0))
    r.step(250)
    assert not np.array_equal(r.measure()[0], samples[-1])


def _scenario(cls, seed, chunks):
    p = cls(DESC, q0=DESC.configuration("experiment_1"), seed=seed,
            faults=Faults(encoder_noise=0.5))
    rec = []
    for c in chunks:
        t = p.t
        p.command_tilt(1.2 * DEG * math.sin(2.0 * t), 1.2 * DEG * 2.0 * math.cos(2.0 * t))
        p.command_brakes({"joint_2": t >= 1.5, "joint_3": t < 1.5})
        p.step(c)
        rec.append(np.concatenate([p.positions, p.velocities, *p.measure()]))
    return np.array(rec)


@pytest.mark.parametrize("cls", PLANTS)
def test_bit_for_bit_reproducible(cls):
    chunks = [10] * 300
    a = _scenario(cls, 7, chunks)
    b = _scenario(cls, 7, chunks)
    assert np.array_equal(a, b)
    assert np.ptp(a[:, 1]) > 1.0 * DEG  # link 2 moved


@pytest.mark.parametrize("cls", PLANTS)
def test_a_move_does_not_depend_on_how_long_the_arm_stood_before_it(cls):
    """A tilt pulse moving joint_2, its brake engaged, setpoints of 0 for 0.5 s or 1.5 s (the time
    a sequencer takes between two moves: in lock-step its wall time), then joint_2 released and
    the same pulse again. The drive is in position before 0.5 s (its error under IN_POSITION,
    then its reference held exactly, its encoder on the count of 0), so both second moves start
    from the same tilt: the reduced plant's are the same to the bit, the full plant's within
    1e-12 rad (MuJoCo's brake, a soft constraint, creeps some 1e-13 rad/s). Without the hold they differed by 1.6e-10 rad."""
    from gravsnake_sim.plant import IN_POSITION

    pulse = [1.2 * DEG * math.sin(math.pi * min(i / 80, 1.0)) for i in range(100)]    # 100 Hz

    def run(p, tilts, released):
        out = []
        for x in tilts:
            p.command_tilt(x, 0.0)
            p.command_brakes({"joint_2": not released})
            p.step(10)
            out.append(p.positions)
        return np.array(out)

    runs = []
    for wait in (50, 150):
        p = cls(DESC, q0=DESC.configuration("experiment_1"))
        run(p, [0.0] * 50 + pulse[:80], True)
        run(p, [0.0] * wait, False)
        assert p.positions[0] == 0.0 and p.velocities[0] == 0.0, (wait, p.positions[0])
        for _ in range(20):           # and its encoder reads the count of 0, at rest, every sample
            p.command_tilt(0.0, 0.0)
            p.step(10)
            pos, vel = p.measure()
            assert pos[0] == 0.0 and vel[0] == 0.0, (wait, pos[0], vel[0])
        run(p, [0.0] * 20, True)
        runs.append(run(p, pulse, True))
    assert np.ptp(runs[0][:, 1]) > 5 * DEG                  # the second move moved joint_2
    if cls is ReducedDynamics:
        assert np.array_equal(runs[0], runs[1])
    else:
        assert np.abs(runs[0] - runs[1]).max() < 1e-12
    assert IN_POSITION < 0.01 * DESC.encoder.resolution


@pytest.mark.parametrize("cls", PLANTS)
def test_step_splitting_does_not_matter(cls):
    p = cls(DESC, q0=DESC.configuration("experiment_1"))
    q = cls(DESC, q0=DESC.configuration("experiment_1"))
    for i in range(50):
        for x in (p, q):
            x.command_tilt(1.0 * DEG * min(x.t, 1.0))
            x.command_brakes({"joint_2": False})
        p.step(20)
        for _ in range(20):
            q.step(1)
    assert np.array_equal(p.positions, q.positions)
    assert np.array_equal(p.velocities, q.velocities)
    assert all(np.array_equal(a, b) for a, b in zip(p.measure(), q.measure()))


# ------------------------------------------------------------------------------ the azimuth
AZ = DESC.azimuth
BRAKED = {"joint_2": True, "joint_3": True}


def stream_azimuth(p, seconds, setpoint, rate=500.0):
    """Azimuth setpoints setpoint(t) -> (p, v, a) at ``rate`` Hz (tilt 0, brakes engaged);
    the true (angle, speed) after each period."""
    chunk = int(round(1.0 / (rate * p.dt)))
    out = []
    for _ in range(int(round(seconds / (chunk * p.dt)))):
        if setpoint is not None:
            p.command_azimuth(*setpoint(p.t))
        p.command_tilt(0.0)
        p.command_brakes(BRAKED)
        p.step(chunk)
        out.append((p.azimuth, p.azimuth_velocity))
    return np.array(out)


def constant_speed(t):
    return min(AZ.upper, 0.1 + AZ.max_speed * t), AZ.max_speed, 0.0


@pytest.mark.parametrize("cls", PLANTS)
def test_azimuth_bad_setpoints_raise_and_change_nothing(cls):
    p = cls(DESC, q0=DESC.configuration("working"))
    for bad in (math.nan, AZ.upper + 1e-6, AZ.lower - 1e-6, "abc"):
        with pytest.raises(PlantInputError):
            p.command_azimuth(bad)
    with pytest.raises(PlantInputError):
        p.command_azimuth(0.0, math.inf)
    with pytest.raises(PlantInputError, match="azimuth 100.000 deg outside its limits"):
        cls(DESC, azimuth=100 * DEG)
    assert p.azimuth == 0.0 and p.azimuth_timed_out


@pytest.mark.parametrize("cls", PLANTS)
def test_azimuth_keeps_to_its_speed_and_acceleration_limits(cls):
    p = cls(DESC, q0=DESC.configuration("working"))
    x = stream_azimuth(p, 6.0, lambda t: (60 * DEG, 0.0, 0.0))     # a step of 60 deg
    assert np.max(np.abs(x[:, 1])) <= AZ.max_speed * (1 + 1e-6)
    assert np.max(np.abs(x[:, 1])) == pytest.approx(AZ.max_speed)
    assert np.max(np.abs(np.diff(x[:, 1]))) <= AZ.max_accel * 0.002 * (1 + 1e-6)
    assert np.max(x[:, 0]) < 62 * DEG and x[-1, 0] == pytest.approx(60 * DEG, abs=1e-5)


@pytest.mark.parametrize("cls", PLANTS)
def test_azimuth_stops_dead_at_its_limits(cls):
    p = cls(DESC, q0=DESC.configuration("working"), azimuth=85 * DEG)
    x = stream_azimuth(p, 2.0, lambda t: (AZ.upper, AZ.max_speed, 0.0))   # pushing beyond
    assert np.max(x[:, 0]) <= AZ.upper + 0.1 * DESC.encoder.resolution     # (MuJoCo's stop gives)
    assert x[-1, 0] == pytest.approx(AZ.upper, abs=1e-6) and abs(x[-1, 1]) < 1e-3


@pytest.mark.parametrize("cls", PLANTS)
def test_azimuth_command_timeout_stops_it_and_holds_where_it_came_to_rest(cls):
    """No setpoint for cmd_timeout mid-turn: the drive decelerates at max_accel (no turning
    back to the last setpoint) and holds where it stopped; a new stream takes over again."""
    p = cls(DESC, q0=DESC.configuration("working"))
    stream_azimuth(p, 1.0, constant_speed)
    a0, w0 = p.azimuth, p.azimuth_velocity
    assert w0 == pytest.approx(AZ.max_speed, rel=1e-3)
    x = stream_azimuth(p, 2.0, None)
    k_out = int(AZ.cmd_timeout / 0.002)
    coast = a0 + AZ.max_speed * AZ.cmd_timeout                  # the last setpoint's extrapolation
    assert p.azimuth_timed_out and abs(p.azimuth_velocity) < 1e-6
    assert any("azimuth drive: no setpoint" in d for d in p.diagnostics())
    assert np.all(np.diff(x[:, 0]) >= 0.0)                      # never back
    stop = coast + AZ.max_speed ** 2 / (2 * AZ.max_accel)
    assert x[-1, 0] == pytest.approx(stop, abs=0.3 * DEG)
    held = stream_azimuth(p, 1.0, None)
    assert np.all(held[:, 0] == x[-1, 0]) or np.ptp(held[:, 0]) < 1e-7    # holds
    assert x[k_out - 5, 1] == pytest.approx(AZ.max_speed, rel=1e-3)    # before: at speed
    stream_azimuth(p, 1.0, lambda t: (0.0, 0.0, 0.0))
    assert not p.azimuth_timed_out and not any("azimuth" in d for d in p.diagnostics())


@pytest.mark.parametrize("cls", PLANTS)
def test_azimuth_encoder_is_quantised_and_split_steps_change_nothing(cls):
    runs = []
    for chunks in ((2,) * 500, (1, 3) * 250):
        p = cls(DESC, q0=DESC.configuration("working"), faults=Faults(encoder_noise=0.3), seed=4)
        rec = []
        for c in chunks:
            p.command_azimuth(*constant_speed(p.t))
            p.command_tilt(0.0)
            p.command_brakes(BRAKED)
            p.step(c)
            if p._k % 4 == 0:
                rec.append((*p.measure_azimuth(), *p.measure()[0]))
        runs.append(np.array(rec))
    a, b = runs
    assert np.array_equal(a, b)
    counts = a[:, 0] / DESC.encoder.resolution
    assert np.allclose(counts, np.round(counts), atol=1e-9)
    assert a[-1, 1] == pytest.approx(AZ.max_speed, rel=0.1)   # the velocity estimate


def test_stop_azimuth_stops_a_turn_at_once():
    p = ReducedDynamics(DESC, q0=DESC.configuration("working"))
    stream_azimuth(p, 1.0, constant_speed)
    p.stop_azimuth()
    x = stream_azimuth(p, 1.0, None)
    assert abs(x[-1, 1]) < 1e-3 and p.diagnostics() == []
    assert x[-1, 0] == pytest.approx(x[0, 0] + AZ.max_speed ** 2 / (2 * AZ.max_accel), abs=0.2 * DEG)


@pytest.mark.parametrize("cls", PLANTS)
def test_hold_azimuth_keeps_a_drive_at_rest_still_and_stops_a_moving_one(cls):
    p = cls(DESC, q0=DESC.configuration("working"), azimuth=0.2)
    for _ in range(250):                     # the controller's setpoint before its first turn
        p.hold_azimuth()
        p.command_brakes(BRAKED)
        p.step(2)
    assert p.azimuth == 0.2 and not p.azimuth_timed_out and p.diagnostics() == []
    stream_azimuth(p, 0.5, lambda t: (min(AZ.upper, 0.2 + AZ.max_speed * (t - 0.5)), AZ.max_speed, 0.0))
    a0 = p.azimuth
    for _ in range(500):
        p.hold_azimuth()
        p.command_brakes(BRAKED)
        p.step(2)
    assert abs(p.azimuth_velocity) < 1e-3 and p.azimuth > a0
    assert p.azimuth == pytest.approx(a0 + AZ.max_speed ** 2 / (2 * AZ.max_accel), abs=0.5 * DEG)
