"""The YAML loader: the shipped descriptions load, and bad files name the bad field."""

import copy
import math

import numpy as np
import pytest
import yaml

from gravsnake_control.robot.description import (
    DescriptionError, config_dir, description_path, load_description, parse_description)


@pytest.fixture(scope="module")
def proto_data():
    return yaml.safe_load((config_dir() / "prototype.yaml").read_text())


def _parse(data):
    return parse_description(data, "test.yaml")


@pytest.mark.parametrize("robot,n", [("prototype", 3), ("long_arm", 6)])
def test_shipped_descriptions_load(robot, n):
    desc = load_description(robot)
    assert desc.n == n
    assert desc.joint_names == [f"joint_{i}" for i in range(1, n + 1)]
    assert desc.tilt_joint == "joint_1"
    assert not desc.links[0].passive and all(l.passive for l in desc.links[1:])
    assert desc.links[0].alpha == pytest.approx(-math.pi / 2)
    assert all(l.alpha == 0.0 for l in desc.links[1:])
    for name in ("folded", "working"):
        q = desc.configuration(name)
        assert q.shape == (n - 1,)
    for l in desc.links:
        assert l.length > 0 and l.width > 0 and l.height > 0
        assert l.mass > 0 and np.all(np.linalg.eigvalsh(l.inertia) > 0)


def test_prototype_hardware_numbers():
    desc = load_description("prototype")
    assert set(desc.configurations) >= {"folded", "experiment_1", "experiment_2", "working"}
    np.testing.assert_allclose(np.degrees(desc.configuration("experiment_1")), [35, 30])
    np.testing.assert_allclose(np.degrees(desc.configuration("experiment_2")), [10, 0])
    folded = np.degrees(desc.configuration("folded"))
    assert np.all(np.abs(np.abs(folded) - 180) < 5)
    s = desc.servo
    assert s.gear_ratio == 100 and s.motor_torque == 0.64
    assert s.max_torque == pytest.approx(64.0)
    assert s.max_speed == pytest.approx(3000 * 2 * math.pi / 60 / 100)
    assert s.cmd_timeout == 0.1 and s.bandwidth > 0
    assert desc.encoder.pulses_per_rev == 1000 and desc.encoder.decoding == 4
    assert desc.encoder.resolution == pytest.approx(2 * math.pi / 4000)
    for l in desc.links[1:]:
        assert 0.001 <= l.coulomb <= 0.05
        assert 0.01 <= l.brake.engage_delay <= 0.1 and 0.01 <= l.brake.release_delay <= 0.1


def test_brakes_hold_well_above_gravity_at_max_tilt():
    """The holding torque beats the largest possible gravity torque at 1.5 deg tilt
    (the composite's M g r, whatever the angles) by a factor of 5 or more."""
    from gravsnake_control.robot import model as M

    for robot in ("prototype", "long_arm"):
        desc = load_description(robot)
        rng = np.random.default_rng(0)
        for i in range(1, desc.n):
            worst = 0.0
            for q in [*desc.configurations.values(), *rng.uniform(-3, 3, (50, desc.n - 1))]:
                mass, com, _ = M.composite_body(desc, q, i)
                r = math.hypot(com[0] + desc.links[i].a, com[1])
                worst = max(worst, mass * desc.gravity * r * math.sin(math.radians(1.5)))
            assert desc.links[i].brake.holding_torque > 5 * worst, (robot, i)


def test_description_path_resolves_names_and_paths(tmp_path):
    assert description_path("prototype") == config_dir() / "prototype.yaml"
    p = tmp_path / "x.yaml"
    assert description_path(p) == p


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(DescriptionError, match="cannot read"):
        load_description(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("links: [\n")
    with pytest.raises(DescriptionError, match="not valid YAML"):
        load_description(bad)


def test_missing_mass(proto_data):
    data = copy.deepcopy(proto_data)
    del data["links"][1]["mass"]
    with pytest.raises(DescriptionError, match=r"links\[1\].*'mass'"):
        _parse(data)


def test_negative_mass(proto_data):
    data = copy.deepcopy(proto_data)
    data["links"][2]["mass"] = -1.0
    with pytest.raises(DescriptionError, match=r"links\[2\]\.mass.*> 0"):
        _parse(data)


def test_the_servo_follows_a_setpoint_over_its_horizon_then_holds():
    servo = load_description("prototype").servo
    h = servo.setpoint_horizon
    sp = (0.01, 0.1, 2.0)
    p, v, a = servo.follow(sp, 0.01)
    assert (p, v, a) == (pytest.approx(0.01 + 0.1 * 0.01 + 0.5 * 2.0 * 0.01 ** 2), pytest.approx(0.12), 2.0)
    assert servo.follow(sp, 0.0) == sp and servo.follow(sp, -1.0) == sp
    assert servo.follow(sp, h + 1.0) == (pytest.approx(0.01 + 0.1 * h + h * h), 0.0, 0.0)


def test_setpoint_horizon_within_the_command_timeout(proto_data):
    data = copy.deepcopy(proto_data)
    data["servo"]["setpoint_horizon"] = 0.2
    with pytest.raises(DescriptionError, match=r"servo\.setpoint_horizon \(0\.2 s\) must be at most servo\.cmd_timeout"):
        _parse(data)
    del data["servo"]["setpoint_horizon"]
    with pytest.raises(DescriptionError, match=r"servo: missing 'setpoint_horizon'"):
        _parse(data)


def test_non_numeric_field(proto_data):
    data = copy.deepcopy(proto_data)
    data["links"][0]["dh"]["a"] = "long"
    with pytest.raises(DescriptionError, match=r"links\[0\]\.dh\.a"):
        _parse(data)


@pytest.mark.parametrize("inertia", [
    {"ixx": 0.01, "iyy": 0.01, "izz": 0.05, "ixy": 0, "ixz": 0, "iyz": 0},     # triangle inequality
    {"ixx": 0.01, "iyy": 0.01, "izz": 0.01, "ixy": 0.02, "ixz": 0, "iyz": 0},  # not positive definite
])
def test_non_physical_inertia(proto_data, inertia):
    data = copy.deepcopy(proto_data)
    data["links"][1]["inertia"] = inertia
    with pytest.raises(DescriptionError, match=r"links\[1\]\.inertia.*not a physical inertia"):
        _parse(data)


def test_missing_inertia_element(proto_data):
    data = copy.deepcopy(proto_data)
    del data["links"][1]["inertia"]["iyz"]
    with pytest.raises(DescriptionError, match=r"links\[1\]\.inertia.*'iyz'"):
        _parse(data)


def test_configuration_outside_limits(proto_data):
    data = copy.deepcopy(proto_data)
    data["configurations"]["experiment_1"] = {"deg": [35.0, 185.0]}
    with pytest.raises(DescriptionError, match=r"configurations\.experiment_1.*joint_3.*outside its limits"):
        _parse(data)


def test_configuration_wrong_length(proto_data):
    data = copy.deepcopy(proto_data)
    data["configurations"]["working"] = {"deg": [35.0]}
    with pytest.raises(DescriptionError, match=r"configurations\.working"):
        _parse(data)


def test_unknown_joint_and_configuration():
    desc = load_description("prototype")
    with pytest.raises(DescriptionError, match="unknown joint 'joint_9'"):
        desc.joint_index("joint_9")
    with pytest.raises(DescriptionError, match="unknown configuration 'parked'"):
        desc.configuration("parked")


def test_passive_link_needs_brake_and_parallel_axes(proto_data):
    data = copy.deepcopy(proto_data)
    del data["links"][2]["brake"]
    with pytest.raises(DescriptionError, match=r"links\[2\].*brake"):
        _parse(data)
    data = copy.deepcopy(proto_data)
    data["links"][1]["dh"]["alpha"] = 0.1
    with pytest.raises(DescriptionError, match=r"links\[1\]\.dh\.alpha"):
        _parse(data)


def test_limits_order_and_repeated_joint_names(proto_data):
    data = copy.deepcopy(proto_data)
    data["links"][1]["limits"] = {"lower_deg": 10, "upper_deg": -10}
    with pytest.raises(DescriptionError, match=r"links\[1\]\.limits"):
        _parse(data)
    data = copy.deepcopy(proto_data)
    data["links"][2]["joint"] = "joint_2"
    with pytest.raises(DescriptionError, match="repeat"):
        _parse(data)


def test_missing_servo_field(proto_data):
    data = copy.deepcopy(proto_data)
    del data["servo"]["bandwidth"]
    with pytest.raises(DescriptionError, match="servo.*'bandwidth'"):
        _parse(data)


def test_the_azimuth_block():
    """The azimuth: the whole arm about the vertical through the base, +-90 deg (paper Sec. V:
    the same drive as the tilt's on the prototype)."""
    for robot in ("prototype", "long_arm"):
        az = load_description(robot).azimuth
        assert az.joint == "azimuth"
        assert (az.lower, az.upper) == (pytest.approx(-math.pi / 2), pytest.approx(math.pi / 2))
        assert 0 < az.max_speed <= az.motor_speed / az.gear_ratio and az.max_accel > 0
        assert az.cmd_timeout == 0.1 and az.bandwidth > 0
    az = load_description("prototype").azimuth
    assert az.max_speed == 0.5 and az.max_torque == pytest.approx(64.0)


@pytest.mark.parametrize("change,words", [
    (None, r"azimuth: missing \(a mapping with joint, limits, max_speed"),
    (lambda a: a.pop("max_accel"), r"azimuth: missing 'max_accel'"),
    (lambda a: a.update(limits={"lower_deg": 10.0, "upper_deg": 90.0}),
     r"azimuth\.limits: \[10, 90\] deg must contain 0"),
    (lambda a: a.update(max_speed=4.0), r"azimuth\.max_speed: 4 rad/s is beyond the drive's 3\.142 rad/s"),
    (lambda a: a.update(cmd_timeout=0.0), r"azimuth\.cmd_timeout: 0\.0 must be > 0"),
    (lambda a: a.update(joint="joint_2"), r"azimuth\.joint: 'joint_2' is already a link's joint"),
])
def test_a_bad_azimuth_block_names_the_field(proto_data, change, words):
    data = copy.deepcopy(proto_data)
    if change is None:
        del data["azimuth"]
    else:
        change(data["azimuth"])
    with pytest.raises(DescriptionError, match=words):
        _parse(data)
