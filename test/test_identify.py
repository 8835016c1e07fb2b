"""Identification of (10) + friction through the controller's moves; calibration files and models."""

import math

import numpy as np
import pytest
import yaml

from gravsnake_control.core import sequencer as sq
from gravsnake_control.core.admission import make_move
from gravsnake_control.robot.calibration import (CalibrationError, calibrated_model, load_calibration, model_for,
                                           write_calibration)
from gravsnake_control.core.controller import Controller, ControllerConfig, MoveGoal
from gravsnake_control.robot.description import load_description, perturbed_description
from gravsnake_control.errors import GoalRejected, OutcomeCode
from gravsnake_control.core.identify import IdentifyPlan, Recorder, check_request, identify_joint
from gravsnake_control.laws.lyapunov import max_tilt_nominal
from gravsnake_control.robot.model import mass_matrix, modulating_coefficients, reduced_parameters
from gravsnake_control.units import DEG
from gravsnake_sim.closed_loop import PlantPort
from gravsnake_sim.full import FullDynamics
from gravsnake_sim.plant import Faults
from gravsnake_sim.reduced import ReducedDynamics

DESC = load_description("prototype")
Q1 = DESC.configuration("experiment_1")
PARAMS = sq.SequencerParams()
# (seed of the perturbation: masses +-10 %, COM +-1 cm; friction scale; encoder noise, counts)
PLANTS = [(1, 0.5, 0.1), (2, 1.0, 0.0), (3, 2.0, 0.1)]
SMALL = IdentifyPlan(window=5 * DEG)            # 4 moves: for what is not about accuracy
_cache = {}


def _identified(seed, fs, noise, plant_cls=FullDynamics, plan=IdentifyPlan(), q=Q1, joint="joint_2"):
    key = (seed, fs, noise, plant_cls, plan, tuple(q), joint)
    if key not in _cache:
        true = perturbed_description(DESC, seed)
        plant = plant_cls(true, q0=q, seed=seed, faults=Faults(friction_scale=fs, encoder_noise=noise))
        port = PlantPort(plant)
        feedback = []
        out = sq.run_sync(identify_joint(port, DESC, joint, None, plan, PARAMS,
                                         progress=lambda *a: feedback.append(a)))
        _cache[key] = (true, port, out, feedback)
    return _cache[key]


def _errors(true, fs, out, q=Q1, joint="joint_2"):
    f = out.fits[0]
    i = DESC.joint_index(joint)
    tr = reduced_parameters(true, q, joint)
    coulomb = true.links[i].coulomb * fs
    return dict(A=f.A / tr.A - 1, alpha=(f.alpha - tr.alpha) / DEG, coulomb=f.coulomb / coulomb - 1,
                coulomb_acc=f.coulomb_acc / (coulomb / mass_matrix(true, q)[i, i]) - 1,
                viscous=f.viscous / true.links[i].viscous - 1)


def _assert_safe_and_inside(port, out, plan, q=Q1):
    plant = port.plant
    assert all(plant.brake_state().values()) and all(port.brakes.values())
    assert port.loop.controller.tilt[0] == 0.0 and abs(plant.positions[0]) < 0.05 * DEG
    exp = out.experiments[0]
    assert np.max(np.abs(exp.setpoint[:, 0])) <= PARAMS.tilt_limit + 1e-12
    assert np.max(np.abs(exp.angle - q[0])) <= plan.reach()
    assert abs(plant.positions[2] - q[1]) < 0.01 * DEG        # the braked joint did not move


@pytest.mark.slow
@pytest.mark.parametrize("seed,fs,noise", PLANTS)
def test_identification_meets_its_targets_on_the_full_dynamics(seed, fs, noise):
    true, port, out, feedback = _identified(seed, fs, noise)
    assert out.success, out.message
    e = _errors(true, fs, out)
    f = out.fits[0]
    print(f"seed {seed} friction x{fs} noise {noise}: A {100 * e['A']:+.2f} % (sd {100 * f.A_std / f.A:.2f}), "
          f"alpha {e['alpha']:+.3f} deg (sd {f.offset_std / DEG:.3f}), Coulomb {100 * e['coulomb']:+.1f} % "
          f"(as identified, c/Hii: {100 * e['coulomb_acc']:+.1f} %), viscous {100 * e['viscous']:+.0f} %")
    assert abs(e["A"]) < 0.02 and abs(e["alpha"]) < 0.2 and abs(e["coulomb"]) < 0.2, e
    assert abs(e["viscous"]) < 0.5, e
    # the couplings of (3) it fitted are the plant's, on average over the window (fi/Hii ~ 1.1)
    phi = Q1[0] + np.radians(np.linspace(-15, 15, 7))
    inertial, centrifugal = out.fits[0].couplings_at(phi)
    mc = modulating_coefficients(true, Q1, "joint_2", phi)
    assert abs(np.mean(centrifugal - mc.centrifugal)) < 0.25 and np.max(np.abs(inertial - mc.inertial)) < 0.05
    _assert_safe_and_inside(port, out, IdentifyPlan())
    phases = [f[0].value for f in feedback]
    assert phases[0] == "CHECK" and "EXCITE" in phases and phases[-2:] == ["FIT", "DONE"]
    assert feedback[-1][-1] == 1.0


@pytest.mark.slow
def test_identification_on_the_reduced_plant():
    """The same procedure on the reduced dynamics (no couplings to fit), a window of +-10 deg."""
    plan = IdentifyPlan(window=10 * DEG)
    true, port, out, _ = _identified(1, 0.5, 0.0, ReducedDynamics, plan)
    assert out.success, out.message
    e = _errors(true, 0.5, out)
    assert abs(e["A"]) < 0.02 and abs(e["alpha"]) < 0.2 and abs(e["coulomb_acc"]) < 0.2, e
    # the reduced plant has no coupling to the tilt (the full one: fi/Hii ~ 1.1 here)
    inertial, centrifugal = out.fits[0].couplings_at(Q1[0] + np.radians(np.linspace(-10, 10, 5)))
    assert np.max(np.abs(inertial)) < 0.01 and abs(np.mean(centrifugal)) < 0.25
    _assert_safe_and_inside(port, out, plan)


def _admitted(model, true, law="precise"):
    """The spec of the controller's (its description: the nominal) admission of joint_2 35 -> 50 deg
    with ``model``, the encoders of the true plant."""
    plant = FullDynamics(true, q0=Q1)
    c = Controller(DESC, ControllerConfig(law=law), model=model)
    c.on_joint_states(0, 0, *plant.measure())
    c.on_brake_state(0, plant.brake_state())
    request = c.admission_request(MoveGoal("joint_2", 50 * DEG, release=True, law=law), 0)
    c.admission_ended()
    return make_move(request).spec


@pytest.mark.slow
@pytest.mark.parametrize("seed,fs,noise", PLANTS)
def test_calibration_brings_the_precise_admission_closer_to_the_truth(seed, fs, noise, tmp_path):
    """The precise law's admitted A and offset, and its largest-tilt prediction, against the
    true plant's: with the calibration closer than with the description (or both within what the
    identification resolves)."""
    true, port, out, _ = _identified(seed, fs, noise)
    path = tmp_path / "cal.yaml"
    write_calibration(path, out.entries, DESC.name, desc=DESC)
    truth = _admitted(lambda d, q, j: reduced_parameters(true, q, j), true)   # the plant's own A, alpha
    nominal = _admitted(reduced_parameters, true)
    calibrated = _admitted(model_for(DESC, path), true)

    def tilt(spec):        # the prediction of the admission, with truth's gains
        return max_tilt_nominal(spec.th0, spec.thf, truth.gains, spec.A)

    floors = {"A": 0.005 * truth.A, "offset": 0.1 * DEG, "tilt": 0.005 * tilt(truth)}
    for name, value in (("A", lambda s: s.A), ("offset", lambda s: s.offset), ("tilt", tilt)):
        nom, cal = abs(value(nominal) - value(truth)), abs(value(calibrated) - value(truth))
        print(f"seed {seed} {name}: description off by {nom:.3g}, calibration by {cal:.3g}")
        assert cal < nom or cal < floors[name], (name, nom, cal)
    if abs(nominal.offset - truth.offset) > 0.5 * DEG:     # seeds 1 and 2: alpha off by 1.2-1.4 deg
        assert abs(tilt(calibrated) - tilt(truth)) < 0.3 * abs(tilt(nominal) - tilt(truth))


# ------------------------------------------------------------------ refusals, faults, cancel
@pytest.mark.parametrize("joint,configs,plan,code,message", [
    ("joint_9", None, IdentifyPlan(), OutcomeCode.INVALID_JOINTS, "unknown joint 'joint_9'"),
    ("joint_1", None, IdentifyPlan(), OutcomeCode.INVALID_JOINTS, "unknown joint 'joint_1'"),
    ("joint_2", [[0.6]], IdentifyPlan(), OutcomeCode.INVALID_GOAL, "must be 2 finite angles"),
    ("joint_2", [[3.2, 0.5]], IdentifyPlan(), OutcomeCode.INVALID_GOAL, "outside the workspace"),
    ("joint_2", [[170 * DEG, 0.5]], IdentifyPlan(), OutcomeCode.INVALID_GOAL, "outside the workspace"),
    ("joint_2", [[10 * DEG, 0.0]], IdentifyPlan(), OutcomeCode.INVALID_GOAL, "gravity-free direction"),
    ("joint_2", None, IdentifyPlan(window=0.0), OutcomeCode.INVALID_GOAL, "window 0 deg must be"),
    ("joint_2", None, IdentifyPlan(step=30 * DEG), OutcomeCode.INVALID_GOAL, "step 30 deg must be"),
])
def test_bad_requests_are_refused_and_nothing_moves(joint, configs, plan, code, message):
    plant = ReducedDynamics(DESC, q0=Q1)
    port = PlantPort(plant)
    with pytest.raises(GoalRejected, match=message) as e:
        sq.run_sync(identify_joint(port, DESC, joint, configs, plan, PARAMS))
    assert e.value.code == code
    assert plant.t < 0.01 and np.allclose(plant.positions[1:], Q1) and all(plant.brake_state().values())


def test_check_request_visits_the_present_configuration_by_default():
    assert [list(q) for q in check_request(DESC, "joint_2", None, IdentifyPlan(), Q1)] == [list(Q1)]
    assert [list(q) for q in check_request(DESC, "joint_2", [], IdentifyPlan(), Q1)] == [list(Q1)]


def test_the_targets_walk_the_window_out_and_back():
    t = np.degrees(IdentifyPlan(window=10 * DEG, step=5 * DEG).targets(0.0))
    assert np.allclose(t, [5, 10, 5, 0, -5, -10, -5, 0])
    assert len(IdentifyPlan(sweeps=2).targets(0.0)) == 2 * len(IdentifyPlan().targets(0.0))


def _record(rec, start_ns, rest, lag=0, period=10_000_000):
    """Two moves as a port hands them to ``rec``: ``rest`` samples at rest before each, then a
    tilt (setpoints stamped with their sample), then its end; the setpoints ``lag`` samples
    behind the samples (another topic). Returns whether ``complete`` held at each move's end."""
    complete = []
    k = start_ns
    for m in range(2):
        rec.move = m
        tilt = [0.0] * rest + [0.01 * math.sin(0.1 * i) + 0.001 for i in range(60)] + [0.0] * 5
        queue = []
        for i, p in enumerate(tilt):
            angle = 0.6 + 1e-3 * m + 1e-4 * min(max(i - rest, 0), 60)
            rec.sample(k * 1e-9, [p, angle, 0.5], [0.0, 0.1 * bool(p), 0.0])
            queue.append((k * 1e-9, p, 0.1 * p, -p))
            if len(queue) > lag:
                rec.setpoint(*queue.pop(0))
            k += period
        complete.append(rec.complete())
        for sp in queue:
            rec.setpoint(*sp)
        complete.append(rec.complete())
        rec.move = -1
        k += 37 * period
    return complete


def test_a_recording_does_not_depend_on_when_the_moves_ran_or_were_heard():
    runs = []
    for start, rest, lag in ((12_340_000_000, 30, 0), (57_100_000_000, 90, 4), (3_000_000_000_000, 7, 2)):
        rec = Recorder(DESC, "joint_2")
        complete = _record(rec, start, rest, lag)
        assert complete == [lag <= 3, True] * 2        # the end is there once both topics delivered it
        runs.append(rec.experiment(Q1))
    first = runs[0]
    assert first.dropped == 0 and list(np.unique(first.move)) == [0, 1]
    assert np.count_nonzero(first.move == 0) == Recorder.PRE + 60 + Recorder.POST
    assert first.t[0] == 0.0 and np.all(np.diff(first.t) > 0)
    for e in runs[1:]:
        for name in ("t", "angle", "velocity", "tilt", "setpoint", "move"):
            assert np.array_equal(getattr(e, name), getattr(first, name)), name


def test_a_move_whose_setpoints_were_lost_is_left_out_and_the_result_says_so():
    class LossyPort(PlantPort):
        """The second move's setpoints do not reach the recording (lost on the way)."""
        def record(self, recorder):
            if recorder is not None:
                real = recorder.setpoint
                recorder.setpoint = lambda *a: None if recorder.move == 1 else real(*a)
            super().record(recorder)

    port = LossyPort(ReducedDynamics(DESC, q0=Q1))
    out = sq.run_sync(identify_joint(port, DESC, "joint_2", None, IdentifyPlan(window=10 * DEG), PARAMS))
    assert out.success, out.message
    moves = set(np.unique(out.experiments[0].move).tolist())
    assert out.experiments[0].dropped == 1 and moves == set(range(max(moves) + 1)) - {1}
    assert "1 move(s) left out: their tilt setpoints did not all arrive" in out.message
    assert any(e[0] == "WARN" and "1 move(s) left out" in e[1] for e in port.events)


def test_identification_at_a_configuration_deploys_there_first(tmp_path):
    plant = ReducedDynamics(DESC, q0=Q1)
    port = PlantPort(plant)
    target = np.array([40 * DEG, 20 * DEG])
    path = tmp_path / "cal.yaml"
    out = sq.run_sync(identify_joint(port, DESC, "joint_2", [target], SMALL, PARAMS, output=str(path)))
    assert out.success, out.message
    q = np.array(out.entries[0].configuration)
    assert np.all(np.abs(q - target) < PARAMS.position_tolerance)
    assert out.output == str(path) and load_calibration(path, DESC).entries == out.entries
    assert any(e[0] == sq.SequencerPhase.DONE for e in port.events)          # the deployment's feedback


def test_a_cancel_ends_in_the_safe_state():
    plant = ReducedDynamics(DESC, q0=Q1)
    port = PlantPort(plant)

    def progress(phase, ci, nc, mi, nm, angle, tilt, fraction):
        if phase == "EXCITE" and mi == 1:
            port.cancel = True
    out = sq.run_sync(identify_joint(port, DESC, "joint_2", None, SMALL, PARAMS, progress=progress))
    assert out.code == OutcomeCode.CANCELED and out.phase == "SAFE", out.message
    assert out.message.startswith("EXCITE:") and not out.entries
    assert all(plant.brake_state().values()) and port.loop.controller.tilt[0] == 0.0
    assert abs(plant.positions[0]) < 0.05 * DEG


def test_a_brake_that_does_not_engage_ends_in_the_safe_state():
    plant = ReducedDynamics(DESC, q0=Q1)
    port = PlantPort(plant)

    def progress(phase, ci, nc, mi, nm, angle, tilt, fraction):
        if phase == "EXCITE" and mi == 1:
            plant.faults.brake_fails_engage.add("joint_2")
    out = sq.run_sync(identify_joint(port, DESC, "joint_2", None, SMALL, PARAMS, progress=progress))
    assert not out.success and out.phase == "SAFE"
    assert out.code == OutcomeCode.BRAKE_FAULT, out.message
    assert port.loop.controller.tilt[0] == 0.0 and abs(plant.positions[0]) < 0.05 * DEG
    assert all(port.brakes.values())          # every brake commanded engaged


def test_too_little_motion_is_refused_in_the_safe_state():
    plant = ReducedDynamics(DESC, q0=Q1)
    port = PlantPort(plant)
    out = sq.run_sync(identify_joint(port, DESC, "joint_2", None, IdentifyPlan(window=0.5 * DEG, step=0.5 * DEG),
                                     PARAMS))
    assert out.code == OutcomeCode.INVALID_GOAL and out.phase == "SAFE"
    assert "too little motion" in out.message and all(plant.brake_state().values())


# ------------------------------------------------------------------ calibration files and models
def _small_result():
    true, port, out, _ = _identified(1, 0.5, 0.0, ReducedDynamics, SMALL)
    assert out.success, out.message
    return out


def test_calibration_round_trip_and_model(tmp_path):
    out = _small_result()
    path = tmp_path / "cal.yaml"
    cal = write_calibration(path, out.entries, DESC.name, desc=DESC, date="2025-01-01T00:00:00+00:00")
    back = load_calibration(path, DESC)
    assert back.description == DESC.name and back.date == cal.date and back.entries == out.entries
    e = back.entries[0]
    model = calibrated_model(DESC, back)
    A, alpha, offset = model(DESC, np.array(e.configuration), "joint_2")
    assert A == pytest.approx(e.A, rel=1e-12) and alpha == pytest.approx(e.alpha, abs=1e-12)
    # elsewhere the description's dependence, corrected: the same ratio and shift
    q = np.array([e.configuration[0], e.configuration[1] + 0.3])
    A2, alpha2, _ = model(DESC, q, "joint_2")
    ref, ref_e = reduced_parameters(DESC, q, "joint_2"), reduced_parameters(DESC, e.configuration, "joint_2")
    assert A2 / ref.A == pytest.approx(e.A / ref_e.A) and alpha2 - ref.alpha == pytest.approx(e.alpha - ref_e.alpha)
    # joint_3 has no entry: the description's values; no file: the description's model
    assert tuple(model(DESC, Q1, "joint_3")) == tuple(reduced_parameters(DESC, Q1, "joint_3"))
    assert model_for(DESC, "") is reduced_parameters


def test_writing_merges_with_the_file(tmp_path):
    out = _small_result()
    path = tmp_path / "cal.yaml"
    e = out.entries[0]
    other = e.__class__(**{**e.__dict__, "configuration": (e.configuration[0], e.configuration[1] + 0.5), "A": 30.0})
    write_calibration(path, [e, other], DESC.name, desc=DESC)
    again = e.__class__(**{**e.__dict__, "A": 31.0})           # same configuration: replaces e
    cal = write_calibration(path, [again], DESC.name, desc=DESC)
    assert sorted(x.A for x in cal.entries) == [30.0, 31.0]
    assert load_calibration(path, DESC).entries == cal.entries
    with pytest.raises(CalibrationError, match="not of 'long_arm'"):
        write_calibration(path, [again], "long_arm")


@pytest.mark.parametrize("edit,message", [
    (lambda d: d["joints"]["joint_2"][0].pop("A"), "missing 'A'"),
    (lambda d: d["joints"]["joint_2"][0].__setitem__("coulomb", float("nan")), "coulomb: nan is not finite"),
    (lambda d: d["joints"]["joint_2"][0].__setitem__("A", -1.0), "A: -1.0 must be > 0"),
    (lambda d: d["joints"].__setitem__("joint_9", d["joints"]["joint_2"]), "unknown joint 'joint_9'"),
    (lambda d: d.pop("description"), "missing 'description'"),
    (lambda d: d.__setitem__("description", "long_arm"), "a calibration of 'long_arm', not of 'prototype'"),
    (lambda d: d.__setitem__("format", "other/2"), "'format' is 'other/2'"),
    (lambda d: d["joints"]["joint_2"][0].__setitem__("configuration", [0.1]), "configuration: 1 angles"),
])
def test_bad_calibration_files(tmp_path, edit, message):
    out = _small_result()
    path = tmp_path / "cal.yaml"
    write_calibration(path, out.entries, DESC.name, desc=DESC)
    data = yaml.safe_load(path.read_text())
    edit(data)
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(CalibrationError, match=message.replace("(", r"\(")):
        load_calibration(path, DESC)
    with pytest.raises(CalibrationError):
        model_for(DESC, path)


def test_the_controller_admits_with_its_calibration(tmp_path):
    out = _small_result()
    path = tmp_path / "cal.yaml"
    write_calibration(path, out.entries, DESC.name, desc=DESC)
    c = Controller(DESC, ControllerConfig(calibration=str(path)))
    e = out.entries[0]
    assert c.model(DESC, np.array(e.configuration), "joint_2").A == pytest.approx(e.A)
    assert "cannot read calibration" in c.check_parameter("calibration", str(tmp_path / "none.yaml"))
    assert c.check_parameter("calibration", str(path)) is None and c.check_parameter("calibration", "") is None
    c.configure(calibration="")
    assert c.model is reduced_parameters
    c.configure(calibration=str(path))
    assert c.model(DESC, np.array(e.configuration), "joint_2").A == pytest.approx(e.A)
    with pytest.raises(CalibrationError, match="cannot read"):
        Controller(DESC, ControllerConfig(calibration=str(tmp_path / "none.yaml")))
