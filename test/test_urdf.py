"""The generated URDF against the description and against forward_kinematics."""

import io
import math
from contextlib import redirect_stdout

import numpy as np
import pytest
from urdf_parser_py.urdf import URDF

from gravsnake_control.robot import model as M
from gravsnake_control.robot import urdf as U
from gravsnake_control.robot.description import load_description

ROBOTS = ["prototype", "long_arm"]


def rpy_matrix(rpy):
    r, p, y = rpy
    Rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def pose(origin):
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(origin.rpy)
    T[:3, 3] = origin.xyz
    return T


def axis_rotation(axis, q):
    """Rodrigues: rotation by q about the unit ``axis``."""
    k = np.asarray(axis, float)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + math.sin(q) * K + (1 - math.cos(q)) * K @ K
    return T


@pytest.fixture(scope="module", params=ROBOTS)
def parsed(request):
    desc = load_description(request.param)
    return desc, URDF.from_xml_string(U.urdf_from_description(desc))


def test_joint_names_types_and_limits(parsed):
    desc, robot = parsed
    joints = {j.name: j for j in robot.joints}
    assert [j.name for j in robot.joints if j.type == "revolute"] == ["azimuth", *desc.joint_names]
    assert joints["tool0_joint"].type == "fixed"
    for k, link in enumerate(desc.links):
        j = joints[link.joint]
        assert j.child == link.name
        assert j.parent == (U.AZIMUTH_LINK if k == 0 else desc.links[k - 1].name)
        assert j.limit.lower == pytest.approx(link.lower)
        assert j.limit.upper == pytest.approx(link.upper)
        assert j.dynamics.damping == pytest.approx(link.viscous)
        assert j.dynamics.friction == pytest.approx(link.coulomb)
        np.testing.assert_allclose(j.axis, [0, 0, 1])
    assert joints["joint_1"].limit.effort == pytest.approx(desc.servo.max_torque)
    assert joints["joint_1"].limit.velocity == pytest.approx(desc.servo.max_speed)
    for link in desc.links[1:]:
        assert joints[link.joint].limit.effort == pytest.approx(link.brake.holding_torque)


def test_azimuth_joint(parsed):
    """Between the fixed base and the tilt joint: vertical, at the base's origin, its limits."""
    desc, robot = parsed
    az = {j.name: j for j in robot.joints}[desc.azimuth.joint]
    assert (az.parent, az.child) == ("base_link", U.AZIMUTH_LINK)
    np.testing.assert_allclose(az.axis, [0, 0, 1])
    np.testing.assert_allclose(pose(az.origin), np.eye(4), atol=1e-15)
    assert (az.limit.lower, az.limit.upper) == pytest.approx((-math.pi / 2, math.pi / 2))
    assert az.limit.effort == pytest.approx(desc.azimuth.max_torque)
    assert az.limit.velocity == pytest.approx(desc.azimuth.max_speed)
    assert robot.get_root() == "base_link"


def test_joint_origins(parsed):
    desc, robot = parsed
    joints = {j.name: j for j in robot.joints}
    np.testing.assert_allclose(pose(joints["joint_1"].origin)[:3, :3], M.R_WORLD_0, atol=1e-15)
    for k in range(1, desc.n):
        prev = desc.links[k - 1]
        o = joints[desc.links[k].joint].origin
        np.testing.assert_allclose(o.xyz, [prev.a, 0, prev.d], atol=1e-15)
        np.testing.assert_allclose(o.rpy, [prev.alpha, 0, 0], atol=1e-15)


def test_masses_coms_and_inertias(parsed):
    desc, robot = parsed
    links = {l.name: l for l in robot.links}
    for k, link in enumerate(desc.links):
        inertial = links[link.name].inertial
        assert inertial.mass == pytest.approx(link.mass)
        # URDF link frame -> DH frame i is Tz(d) Tx(a) Rx(alpha): map COM and inertia back
        F = U._fixed_part(link)
        Ti = pose(inertial.origin)
        np.testing.assert_allclose(np.linalg.solve(F, Ti)[:3, :3], np.eye(3), atol=1e-12)
        com_dh = np.linalg.solve(F, np.append(inertial.origin.xyz, 1.0))[:3]
        np.testing.assert_allclose(com_dh, link.com, atol=1e-12)
        i = inertial.inertia
        I = np.array([[i.ixx, i.ixy, i.ixz], [i.ixy, i.iyy, i.iyz], [i.ixz, i.iyz, i.izz]])
        np.testing.assert_allclose(I, link.inertia, atol=1e-15)
        box = links[link.name].visual.geometry
        np.testing.assert_allclose(box.size, [link.length, link.width, link.height])
    assert links["tool0"].inertial is None


def urdf_dh_frames(desc, robot, theta1, q, azimuth=0.0):
    """DH frames 0..n in the world from the parsed URDF, walked from the root."""
    joints = {j.name: j for j in robot.joints}
    angles = dict(zip(desc.joint_names, [theta1, *q]))
    az = joints[desc.azimuth.joint]
    T = pose(az.origin) @ axis_rotation(az.axis, azimuth)
    frames = []
    names = desc.joint_names + ["tool0_joint"]
    for k, name in enumerate(names):
        j = joints[name]
        T_joint = T @ pose(j.origin)          # joint frame at zero angle = DH frame k
        frames.append(T_joint)
        if j.type == "revolute":
            T = T_joint @ axis_rotation(j.axis, angles[name])
    return np.array(frames)


def test_forward_kinematics_from_urdf_equals_model(parsed):
    desc, robot = parsed
    rng = np.random.default_rng(0)
    configs = list(desc.configurations.values()) + [rng.uniform(-3, 3, desc.n - 1) for _ in range(5)]
    for q in configs:
        for t1 in (0.0, math.radians(1.5), -0.07):
            np.testing.assert_allclose(urdf_dh_frames(desc, robot, t1, q),
                                       M.forward_kinematics(desc, t1, q), atol=1e-12)


def test_azimuth_turns_the_whole_arm_about_the_vertical(parsed):
    """Counter-clockwise seen from above: every DH frame turned by Rz(azimuth) in the world."""
    desc, robot = parsed
    q = desc.configuration("working")
    for az, t1 in ((math.radians(30.0), 0.0), (-math.pi / 2, 0.02)):
        Rz = axis_rotation([0, 0, 1], az)
        np.testing.assert_allclose(urdf_dh_frames(desc, robot, t1, q, az),
                                   Rz @ M.forward_kinematics(desc, t1, q), atol=1e-12)
    # +90 deg takes the arm's reach, along world x at azimuth 0, to world +y
    tip = urdf_dh_frames(desc, robot, 0.0, q, math.pi / 2)[-1][:3, 3]
    tip0 = urdf_dh_frames(desc, robot, 0.0, q)[-1][:3, 3]
    np.testing.assert_allclose(tip, [-tip0[1], tip0[0], tip0[2]], atol=1e-12)


def test_tilt_axis_is_world_minus_y_and_passive_axes_are_link_1_z(parsed):
    desc, robot = parsed
    F = urdf_dh_frames(desc, robot, 0.02, np.full(desc.n - 1, 0.3))
    np.testing.assert_allclose(F[0][:3, 2], [0, -1, 0], atol=1e-15)
    for k in range(1, desc.n):
        np.testing.assert_allclose(F[k][:3, 2], F[1][:3, 2], atol=1e-12)


def test_main_prints_the_urdf():
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert U.main(["prototype"]) == 0
    robot = URDF.from_xml_string(buf.getvalue())
    assert robot.name == "prototype"
    assert U.main(["/nonexistent/robot.yaml"]) == 1
