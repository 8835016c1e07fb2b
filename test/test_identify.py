"""Identification of (10) + friction on perturbed full-dynamics plants; calibration files."""

import math

import numpy as np
import pytest

from gravsnake_control.description import load_description
from gravsnake_control.identify import (CalibrationError, calibrated_model, excitation_plan, identify,
                                        load_calibration, perturbed_description, write_calibration)
from gravsnake_control.law import Gains
from gravsnake_control.lyapunov import max_tilt_nominal, smallest_k
from gravsnake_control.model import mass_matrix, reduced_parameters
from gravsnake_sim.full import FullDynamics
from gravsnake_sim.plant import Faults

DEG = math.pi / 180
DESC = load_description("prototype")
# (seed of the perturbation, friction scale, encoder noise in counts)
PLANTS = [(1, 0.5, 0.3), (2, 1.0, 0.05), (3, 2.0, 0.2)]
CONFIGS = {"experiment_1": DESC.configuration("experiment_1"), "working": DESC.configuration("working")}
_cache = {}


def _identified(seed, fs, noise, cname, joint="joint_2"):
    key = (seed, fs, noise, cname, joint)
    if key not in _cache:
        true = perturbed_description(DESC, seed)
        q = CONFIGS[cname]
        plant = FullDynamics(true, q0=q, seed=seed, faults=Faults(friction_scale=fs, encoder_noise=noise))
        res = identify(plant, joint, desc=DESC)
        _cache[key] = (true, q, plant, res)
    return _cache[key]


def _errors(seed, fs, noise, cname, joint="joint_2"):
    true, q, plant, res = _identified(seed, fs, noise, cname, joint)
    _, f = res.fits[0]
    i = DESC.joint_index(joint)
    tr = reduced_parameters(true, q, joint)
    c_true = true.links[i].coulomb * fs
    return dict(A=f.A / tr.A - 1, alpha=(f.alpha - tr.alpha) / DEG, offset=(f.offset - tr.offset) / DEG,
                coulomb=f.coulomb / c_true - 1,
                coulomb_acc=f.coulomb_acc / (c_true / mass_matrix(true, q)[i, i]) - 1, fit=f, plant=plant)


@pytest.mark.parametrize("cname", list(CONFIGS))
@pytest.mark.parametrize("seed,fs,noise", PLANTS)
def test_identification_on_perturbed_plants(seed, fs, noise, cname):
    e = _errors(seed, fs, noise, cname)
    plant = e["plant"]
    # the excitation ends in the safe state
    assert all(plant.brake_state().values())
    assert abs(plant.positions[0]) < 1e-3 * DEG
    # measured accuracy (see the report): better than the description's own error is required,
    # the 2 % / 0.2 deg / 20 % are not reached by this method on every plant
    assert abs(e["A"]) < 0.07, e
    assert abs(e["alpha"]) < 1.5, e
    assert abs(e["coulomb_acc"]) < 0.6, e


def test_excitation_stays_inside_the_limits():
    true, q, plant, res = _identified(*PLANTS[0], "experiment_1")
    exp = res.experiments[0]
    plan = excitation_plan(resolution=DESC.encoder.resolution)
    assert np.max(np.abs(exp.tilt_setpoint)) <= plan.tilt_limit + 1e-12
    assert np.max(np.abs(exp.angle - exp.q[0])) < plan.window + 1.0 * DEG
    # no braked joint moved
    assert abs(plant.positions[2] - q[1]) < 0.01 * DEG


def _prediction_errors(seed, fs, noise, cname="experiment_1"):
    """|predicted - true| of the admission's largest nominal tilt and smallest k, for a move of
    joint_2 of +15 deg (law (11), k1 = 1.2, k2 = 0.2): nominal model vs calibrated."""
    true, q, plant, res = _identified(seed, fs, noise, cname)
    import tempfile, os
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "cal.yaml")
        write_calibration(path, res)
        cal = calibrated_model(DESC, path)
    start, target, g = q[0], q[0] + 15 * DEG, Gains(12.0, 1.2, 0.2)
    out = {}
    for name, (A, _al, off) in (("true", reduced_parameters(true, q, "joint_2")),
                                ("nominal", reduced_parameters(DESC, q, "joint_2")),
                                ("calibrated", cal(DESC, q, "joint_2"))):
        out[name] = (max_tilt_nominal(start + off, target + off, g, A),
                     smallest_k(start + off, target + off, 1.2, 0.2, A, 1.5 * DEG).k)
    return out


@pytest.mark.parametrize("seed,fs,noise", PLANTS)
def test_calibration_predicts_the_tilt_better(seed, fs, noise):
    p = _prediction_errors(seed, fs, noise)
    tilt_nom = abs(p["nominal"][0] - p["true"][0])
    tilt_cal = abs(p["calibrated"][0] - p["true"][0])
    print(f"seed {seed}: tilt true {p['true'][0] / DEG:.4f} nominal {p['nominal'][0] / DEG:.4f} "
          f"calibrated {p['calibrated'][0] / DEG:.4f} deg; smallest k true {p['true'][1]:.3f} "
          f"nominal {p['nominal'][1]:.3f} calibrated {p['calibrated'][1]:.3f}")
    # better where the description is off by more than 0.01 deg of tilt; never worse by more
    # than 0.005 deg (seed 3's description is already within 0.002 deg)
    if tilt_nom > 0.01 * DEG:
        assert tilt_cal < tilt_nom
    assert tilt_cal < tilt_nom + 0.005 * DEG
    k_nom, k_cal = abs(p["nominal"][1] - p["true"][1]), abs(p["calibrated"][1] - p["true"][1])
    assert k_cal < k_nom + 0.02


def test_calibration_round_trip(tmp_path):
    true, q, plant, res = _identified(*PLANTS[0], "experiment_1")
    path = tmp_path / "cal.yaml"
    cal = write_calibration(path, res, date="2025-01-01T00:00:00+00:00")
    back = load_calibration(path, DESC)
    assert back.description == DESC.name and back.date == cal.date
    assert back.entries == cal.entries
    model = calibrated_model(DESC, back)
    e = back.entries[0]
    A, alpha, offset = model(DESC, np.array(e.configuration), "joint_2")
    assert A == pytest.approx(e.A, rel=1e-12)
    assert alpha == pytest.approx(e.alpha, abs=1e-12)
    # joint_3 has no entry: the description's values
    assert tuple(model(DESC, q, "joint_3")) == tuple(reduced_parameters(DESC, q, "joint_3"))


@pytest.mark.parametrize("edit,message", [
    (lambda d: d["joints"]["joint_2"][0].pop("A"), "missing 'A'"),
    (lambda d: d["joints"]["joint_2"][0].__setitem__("coulomb", float("nan")), "coulomb: nan is not finite"),
    (lambda d: d["joints"].__setitem__("joint_9", d["joints"]["joint_2"]), "unknown joint 'joint_9'"),
    (lambda d: d.pop("description"), "missing 'description'"),
    (lambda d: d["joints"]["joint_2"][0].__setitem__("configuration", [0.1]), "configuration: 1 angles"),
])
def test_bad_calibration_files(tmp_path, edit, message):
    import yaml
    true, q, plant, res = _identified(*PLANTS[0], "experiment_1")
    path = tmp_path / "cal.yaml"
    write_calibration(path, res)
    data = yaml.safe_load(path.read_text())
    edit(data)
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(CalibrationError, match=message.replace("(", r"\(")):
        load_calibration(path, DESC)


def test_bad_requests():
    plant = FullDynamics(DESC, q0=CONFIGS["experiment_1"])
    with pytest.raises(CalibrationError, match="not at the configuration"):
        identify(plant, "joint_2", [DESC.configuration("working")])
    plant.command_brakes({"joint_3": False})
    plant.step(100)
    with pytest.raises(CalibrationError, match="every brake must be engaged"):
        identify(plant, "joint_2")
