"""Analytic rigid-body model of the gravity-assisted snake arm (Roy & Asada).

Everything here is computed from a :class:`~gravsnake_control.robot.description.RobotDescription`;
see ``docs/model.md`` for the derivations, the frames and every sign convention.

Coordinates
-----------
The full joint vector is ``[theta1, q]``: index 0 is ``joint_1`` (the tilt), indices
1..n-1 the passive joints; ``q`` (length n-1) is a *passive configuration*.
Standard DH per link, ``T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``, frame 0 the
paper's (X0 horizontal, Y0 up, Z0 the tilt axis). The ROS world frame (z up) has
X0 = x, Y0 = z, Z0 = -y.

Equations of motion (full model, MuJoCo's sign convention)::

    H(q) qdd + bias(theta1, q, qd) = tau,   bias = C(q, qd) qd + G(theta1, q)

with C from the Christoffel symbols of H (H does not depend on theta1) and
``G = dV/dq``, ``V`` the potential energy. The derivatives of H are exact
complex-step derivatives (the kinematics are holomorphic in the joint angles).

Reduced model (10) for passive link i free: ``th'' = A sin(th) sin(theta1)`` with
``th = theta_i + offset``, ``offset = alpha + sum(q[:i-1])``; see
:func:`reduced_parameters`.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from gravsnake_control.robot.description import DescriptionError, RobotDescription, load_description
from gravsnake_control.units import TILT_LIMIT, wrap

#: Rotation from the paper's frame 0 to the ROS world frame (X0 = x, Y0 = z, Z0 = -y).
R_WORLD_0 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
T_WORLD_0 = np.eye(4)
T_WORLD_0[:3, :3] = R_WORLD_0

#: The access porthole of the wing box, m (paper, Sec. I).
PORTHOLE = (0.45, 0.23)

_CSTEP = 1e-30  # complex-step size: exact to machine precision, no cancellation


# --------------------------------------------------------------------------- kinematics
def _dh(theta, d: float, a: float, alpha: float):
    """Batched standard DH transform ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``, shape (..., 4, 4).

    Holomorphic in ``theta`` (works with complex angles for the complex step).
    """
    theta = np.asarray(theta)
    c, s = np.cos(theta), np.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    T = np.zeros(theta.shape + (4, 4), dtype=np.result_type(theta, float))
    T[..., 0, 0] = c
    T[..., 0, 1] = -s * ca
    T[..., 0, 2] = s * sa
    T[..., 0, 3] = a * c
    T[..., 1, 0] = s
    T[..., 1, 1] = c * ca
    T[..., 1, 2] = -c * sa
    T[..., 1, 3] = a * s
    T[..., 2, 1] = sa
    T[..., 2, 2] = ca
    T[..., 2, 3] = d
    T[..., 3, 3] = 1.0
    return T


def _joint_vector(desc: RobotDescription, theta1, q) -> np.ndarray:
    """Stack ``theta1`` (scalar or batch) and ``q`` (..., n-1) into (..., n)."""
    q = np.asarray(q)
    if q.shape[-1:] != (desc.n - 1,):
        raise ValueError(f"expected {desc.n - 1} passive angles, got shape {q.shape}")
    t1 = np.broadcast_to(np.asarray(theta1), q.shape[:-1])
    return np.concatenate([t1[..., None], q], axis=-1)


def _chain(desc: RobotDescription, theta) -> np.ndarray:
    """Transforms of frames 0..n in frame 0, shape (..., n+1, 4, 4); ``theta`` (..., n)."""
    theta = np.asarray(theta)
    batch = theta.shape[:-1]
    T = np.zeros(batch + (desc.n + 1, 4, 4), dtype=np.result_type(theta, float))
    T[..., 0, :, :] = np.eye(4)
    for i, link in enumerate(desc.links):
        T[..., i + 1, :, :] = T[..., i, :, :] @ _dh(theta[..., i], link.d, link.a, link.alpha)
    return T


def forward_kinematics(desc: RobotDescription, theta1: float, q: Sequence[float]) -> np.ndarray:
    """Homogeneous transforms of the DH frames in the ROS world frame.

    Parameters
    ----------
    desc : RobotDescription
    theta1 : float
        Tilt angle (rad).
    q : array_like, shape (n-1,)
        Passive joint angles (rad).

    Returns
    -------
    ndarray, shape (n+1, 4, 4)
        ``[0]`` is frame 0 (the paper's world frame) in the ROS world frame, ``[i]`` the DH
        frame i fixed to link i (at the distal joint of link i).
    """
    T = _chain(desc, _joint_vector(desc, float(theta1), np.asarray(q, dtype=float)))
    return T_WORLD_0 @ T


class _Kin(NamedTuple):
    T: np.ndarray       # (..., n+1, 4, 4) frames 0..n in frame 0
    pc: np.ndarray      # (..., n, 3) link COMs in frame 0
    Jv: np.ndarray      # (..., n, 3, n) COM linear-velocity Jacobians (link, xyz, joint)
    Jw: np.ndarray      # (..., n, 3, n) angular-velocity Jacobians


def _kinematics(desc: RobotDescription, theta) -> _Kin:
    T = _chain(desc, theta)
    n = desc.n
    com = np.array([l.com for l in desc.links])                     # (n, 3)
    pc = np.einsum("...kab,kb->...ka", T[..., 1:, :3, :3], com) + T[..., 1:, :3, 3]
    z = T[..., :n, :3, 2]                                            # axis of joint j: z_{j-1}
    o = T[..., :n, :3, 3]
    r = pc[..., :, None, :] - o[..., None, :, :]                     # (..., link, joint, 3)
    zb = np.broadcast_to(z[..., None, :, :], r.shape)
    jv = np.cross(zb, r)                                             # (..., link, joint, 3)
    mask = np.tril(np.ones((n, n)))                                  # joint j moves link k iff j <= k
    jv = jv * mask[..., None]
    jw = zb * mask[..., None]
    return _Kin(T, pc, np.swapaxes(jv, -1, -2), np.swapaxes(jw, -1, -2))


def _mass_matrix_theta(desc: RobotDescription, theta) -> np.ndarray:
    kin = _kinematics(desc, theta)
    m = np.array([l.mass for l in desc.links])
    inertia = np.array([l.inertia for l in desc.links])              # (n, 3, 3) in frame i
    R = kin.T[..., 1:, :3, :3]
    I0 = R @ inertia @ np.swapaxes(R, -1, -2)                        # in frame 0
    H = np.einsum("k,...kai,...kaj->...ij", m, kin.Jv, kin.Jv)
    H = H + np.einsum("...kai,...kab,...kbj->...ij", kin.Jw, I0, kin.Jw)
    return H


def mass_matrix(desc: RobotDescription, q: Sequence[float]) -> np.ndarray:
    """Joint-space inertia matrix of the whole arm.

    Parameters
    ----------
    desc : RobotDescription
    q : array_like, shape (..., n-1)
        Passive joint angles (rad); a leading batch shape is allowed.

    Returns
    -------
    ndarray, shape (..., n, n)
        ``H(q)``, symmetric positive definite, in joint order ``[theta1, q]``. It does not
        depend on theta1 (the tilt is a rotation of the whole arm about the fixed axis Z0).
    """
    q = np.asarray(q, dtype=float)
    return _mass_matrix_theta(desc, _joint_vector(desc, 0.0, q))


def mass_matrix_derivatives(desc: RobotDescription, q: Sequence[float]) -> np.ndarray:
    """Exact partial derivatives of :func:`mass_matrix` (complex step).

    Returns
    -------
    ndarray, shape (n, n, n)
        ``dH[k] = dH/dtheta_k``; ``dH[0] = 0`` (H does not depend on theta1).
    """
    q = np.asarray(q, dtype=float)
    n = desc.n
    qc = q[None, :] + 1j * _CSTEP * np.eye(n - 1)                   # (n-1, n-1)
    Hc = _mass_matrix_theta(desc, _joint_vector(desc, 0.0, qc))
    dH = np.zeros((n, n, n))
    dH[1:] = Hc.imag / _CSTEP
    return dH


def christoffel(desc: RobotDescription, q: Sequence[float]) -> np.ndarray:
    """Christoffel symbols of the first kind, ``Gamma[k, i, j]``.

    ``Gamma[k, i, j] = (dH[k, j]/dtheta_i + dH[k, i]/dtheta_j - dH[i, j]/dtheta_k) / 2`` so
    that the Coriolis/centrifugal force is ``c_k = sum_ij Gamma[k, i, j] qd_i qd_j``.
    """
    dH = mass_matrix_derivatives(desc, q)                            # dH[m, a, b] = dH_ab/dq_m
    return 0.5 * (np.einsum("ikj->kij", dH) + np.einsum("jki->kij", dH) - dH)


def coriolis_matrix(desc: RobotDescription, q: Sequence[float], qd: Sequence[float]) -> np.ndarray:
    """``C(q, qd)`` with ``C qd`` the Coriolis/centrifugal force and ``dH/dt - 2C`` skew.

    ``qd`` is the full velocity vector ``[dtheta1, dq]`` (length n).
    """
    return np.einsum("kij,i->kj", christoffel(desc, q), np.asarray(qd, dtype=float))


def gravity_forces(desc: RobotDescription, theta1: float, q: Sequence[float]) -> np.ndarray:
    """Gravity generalised forces ``G = dV/dtheta`` (MuJoCo ``qfrc_bias`` sign).

    Parameters
    ----------
    desc : RobotDescription
    theta1 : float
        Tilt (rad).
    q : array_like, shape (n-1,)
        Passive joint angles (rad).

    Returns
    -------
    ndarray, shape (n,)
        ``G[0]`` the tilt joint's gravity torque, ``G[i] = g_i(q) g sin(theta1)`` the passive
        ones (zero at theta1 = 0). Gravity is ``-g Y0``.
    """
    kin = _kinematics(desc, _joint_vector(desc, float(theta1), np.asarray(q, dtype=float)))
    m = np.array([l.mass for l in desc.links])
    # V = g sum_k m_k y0(pc_k);  dV/dtheta_j = g sum_k m_k Jv[k, y, j]
    return desc.gravity * np.einsum("k,kj->j", m, kin.Jv[:, 1, :])


def bias_forces(desc: RobotDescription, theta1: float, q: Sequence[float],
                dtheta1: float, dq: Sequence[float]) -> np.ndarray:
    """Coriolis/centrifugal plus gravity forces, the sign of MuJoCo's ``qfrc_bias``.

    ``H(q) qdd + bias_forces(...) = tau``.

    Parameters
    ----------
    desc : RobotDescription
    theta1, dtheta1 : float
        Tilt angle (rad) and rate (rad/s).
    q, dq : array_like, shape (n-1,)
        Passive angles (rad) and rates (rad/s).

    Returns
    -------
    ndarray, shape (n,)
    """
    qd = np.concatenate([[float(dtheta1)], np.asarray(dq, dtype=float)])
    c = np.einsum("kij,i,j->k", christoffel(desc, q), qd, qd)
    return c + gravity_forces(desc, theta1, q)


def forward_dynamics(desc: RobotDescription, theta1: float, q, dtheta1: float, dq,
                     tau) -> np.ndarray:
    """Joint accelerations ``H^-1 (tau - bias)`` of the full model (all joints free), (n,)."""
    H = mass_matrix(desc, q)
    return np.linalg.solve(H, np.asarray(tau, dtype=float) - bias_forces(desc, theta1, q, dtheta1, dq))


def energy(desc: RobotDescription, theta1: float, q, dtheta1: float, dq) -> float:
    """Kinetic plus potential energy (J); potential zero at the height of frame 0's origin."""
    qd = np.concatenate([[float(dtheta1)], np.asarray(dq, dtype=float)])
    kin = _kinematics(desc, _joint_vector(desc, float(theta1), np.asarray(q, dtype=float)))
    m = np.array([l.mass for l in desc.links])
    return 0.5 * qd @ mass_matrix(desc, q) @ qd + desc.gravity * float(m @ kin.pc[:, 1])


# --------------------------------------------------------------------------- one link free
def _free_index(desc: RobotDescription, joint) -> int:
    if isinstance(joint, str):
        i = desc.joint_index(joint)
    else:
        i = int(joint)
        if not 0 <= i < desc.n:
            raise DescriptionError(f"joint index {i} out of range 0..{desc.n - 1}")
    if i == 0:
        raise DescriptionError(f"'{desc.tilt_joint}' is the tilt joint, not a passive joint")
    return i


@dataclass(frozen=True)
class FreeLinkModel:
    """The two-coordinate model (1) of the paper: tilt and passive joint ``joint`` free.

    All other passive joints are locked at the configuration the model was built at. With
    ``x = [theta1, theta_i]``::

        [H11 Hi1; Hi1 Hii] x'' + [F1; Fi] + [G1; Gi] = [tau1; 0]
        Fi = fi dtheta1^2                       (exact: the other Christoffel terms vanish)
        F1 = f1_cross dtheta1 dtheta_i + f1_sq dtheta_i^2
        Gi = gi g sin(theta1)
        G1 = g (m_x cos(theta1) - m_y sin(theta1))

    Attributes
    ----------
    joint : str
        Name of the free passive joint; ``index`` its index in the joint vector.
    q : ndarray
        The passive configuration (rad) the model was evaluated at.
    H11, Hi1, Hii : float
        Inertia matrix entries, kg m^2.
    fi : float
        Centrifugal coefficient of the passive row, kg m^2 (``fi = -dH11/dtheta_i / 2``).
    gi : float
        Gravity coefficient of the passive row, kg m (``Gi = gi g sin theta1``).
    f1_cross, f1_sq : float
        Coriolis coefficients of the tilt row (``dH11/dtheta_i`` and ``dHi1/dtheta_i``).
    m_x, m_y : float
        First moment of mass of the whole arm in frame 0 at theta1 = 0 (kg m), for G1.
    gravity : float
        g, m/s^2.
    """

    joint: str
    index: int
    q: np.ndarray
    H11: float
    Hi1: float
    Hii: float
    fi: float
    gi: float
    f1_cross: float
    f1_sq: float
    m_x: float
    m_y: float
    gravity: float

    @property
    def H(self) -> np.ndarray:
        """The 2x2 inertia matrix."""
        return np.array([[self.H11, self.Hi1], [self.Hi1, self.Hii]])

    @property
    def N(self) -> np.ndarray:
        """``H^-1 = [[N11, N12], [N12, N22]]`` as in (23)."""
        return np.linalg.inv(self.H)

    def F(self, dtheta1: float, dthetai: float) -> np.ndarray:
        """Coriolis/centrifugal terms ``[F1, Fi]``."""
        return np.array([self.f1_cross * dtheta1 * dthetai + self.f1_sq * dthetai**2,
                         self.fi * dtheta1**2])

    def G(self, theta1: float) -> np.ndarray:
        """Gravity terms ``[G1, Gi]``."""
        g = self.gravity
        return np.array([g * (self.m_x * math.cos(theta1) - self.m_y * math.sin(theta1)),
                         self.gi * g * math.sin(theta1)])

    def accelerations(self, theta1: float, dtheta1: float, dthetai: float,
                      tau1: float) -> np.ndarray:
        """``[theta1'', theta_i'']`` from the tilt torque ``tau1``."""
        rhs = np.array([tau1, 0.0]) - self.F(dtheta1, dthetai) - self.G(theta1)
        return np.linalg.solve(self.H, rhs)

    def passive_acceleration(self, theta1: float, dtheta1: float, ddtheta1: float) -> float:
        """Equation (3): theta_i'' with the tilt as the input (theta1, theta1', theta1'')."""
        return -(self.Hi1 * ddtheta1 + self.fi * dtheta1**2
                 + self.gi * self.gravity * math.sin(theta1)) / self.Hii


def free_link_model(desc: RobotDescription, q: Sequence[float], joint) -> FreeLinkModel:
    """Two-coordinate model (1) for ``joint`` free, the other passive joints locked at ``q``.

    Locking joints is the same as keeping the ``{0, i}`` rows and columns of the full model
    with the locked velocities zero; that is how this is computed (see
    :func:`free_link_model_composite` for the paper's composite-body reading).

    Parameters
    ----------
    desc : RobotDescription
    q : array_like, shape (n-1,)
        Passive configuration, including the free joint's current angle (rad).
    joint : str or int
        The free passive joint, by name (``joint_2``) or index in the joint vector (>= 1).
    """
    i = _free_index(desc, joint)
    q = np.asarray(q, dtype=float)
    H = mass_matrix(desc, q)
    dH = mass_matrix_derivatives(desc, q)
    kin = _kinematics(desc, _joint_vector(desc, 0.0, q))
    m = np.array([l.mass for l in desc.links])
    first = m @ kin.pc                                               # (3,) in frame 0, theta1 = 0
    gvec = gravity_forces(desc, math.pi / 2, q) / desc.gravity       # sin(theta1) = 1
    return FreeLinkModel(
        joint=desc.links[i].joint, index=i, q=q.copy(),
        H11=float(H[0, 0]), Hi1=float(H[i, 0]), Hii=float(H[i, i]),
        fi=float(-0.5 * dH[i, 0, 0]), gi=float(gvec[i]),
        f1_cross=float(dH[i, 0, 0]), f1_sq=float(dH[i, 0, i]),
        m_x=float(first[0]), m_y=float(first[1]), gravity=desc.gravity,
    )


def _rel(T_a: np.ndarray, T_b: np.ndarray) -> np.ndarray:
    return np.linalg.solve(T_a, T_b)


def composite_body(desc: RobotDescription, q: Sequence[float], joint) -> tuple[float, np.ndarray, np.ndarray]:
    """Links ``i..n`` locked at ``q`` as one rigid body, expressed in DH frame i.

    Returns
    -------
    mass : float
    com : ndarray (3,)
        Centre of mass in frame i.
    inertia : ndarray (3, 3)
        About the centre of mass, frame-i axes, URDF element convention.
    """
    i = _free_index(desc, joint)
    q = np.asarray(q, dtype=float)
    T = _chain(desc, _joint_vector(desc, 0.0, q))
    mass, mc = 0.0, np.zeros(3)
    parts = []
    for k in range(i, desc.n):
        link = desc.links[k]
        Tk = _rel(T[i + 1], T[k + 1])                                # link k's frame in link i's
        R, p = Tk[:3, :3], Tk[:3, :3] @ link.com + Tk[:3, 3]
        parts.append((link.mass, p, R @ link.inertia @ R.T))
        mass += link.mass
        mc += link.mass * p
    com = mc / mass
    inertia = np.zeros((3, 3))
    for mk, p, Ik in parts:
        r = p - com
        inertia += Ik + mk * (r @ r * np.eye(3) - np.outer(r, r))
    return mass, com, inertia


def free_link_model_composite(desc: RobotDescription, q: Sequence[float], joint) -> FreeLinkModel:
    """The paper's reading of (1): links i..n as one rigid body, (5)-(8) generalised.

    The composite rotates about ``Z_{i-1}`` (parallel to Z1) by the angle
    ``phi = theta_2 + ... + theta_i`` measured from X1. With ``(xc, yc, zc)``, ``M`` and
    ``I*`` the composite's centre of mass, mass and inertia in frame i, ``(a, d)`` link i's
    DH parameters and ``(px, py, pz)`` the position of joint i's axis origin ``o_{i-1}``
    in frame 1 (zero for i = 2), and the paper's products of inertia
    ``Ixy = -ixy, Ixz = -ixz, Iyz = -iyz``::

        Hi1 = M (zc + d + pz)(yc cos phi + (xc + a) sin phi) + Iyz cos phi + Ixz sin phi
        Hii = Izz + M ((xc + a)^2 + yc^2)
        fi  = Ixy cos 2phi + (Iyy - Ixx) sin 2phi / 2
              + M (a1 + px + (xc + a) cos phi - yc sin phi)((xc + a) sin phi + yc cos phi)
        gi  = -M ((xc + a) sin phi + yc cos phi)

    which for i = 2 are (5)-(8) term by term. H11 (the whole arm about Z0) and the tilt
    row's Coriolis coefficients come from the same composite bodies. This function exists
    to check :func:`free_link_model`; both must agree to rounding.
    """
    i = _free_index(desc, joint)
    q = np.asarray(q, dtype=float)
    link1, link = desc.links[0], desc.links[i]
    M, c, Ic = composite_body(desc, q, i)
    xc, yc, zc = c
    a, d = link.a, link.d
    T = _chain(desc, _joint_vector(desc, 0.0, q))
    p = _rel(T[1], T[i])[:3, 3]                                      # o_{i-1} in frame 1
    phi = float(np.sum(q[:i]))
    Ixx, Iyy, Izz = Ic[0, 0], Ic[1, 1], Ic[2, 2]
    Ixy, Ixz, Iyz = -Ic[0, 1], -Ic[0, 2], -Ic[1, 2]                 # paper's products
    cp, sp = math.cos(phi), math.sin(phi)
    X = (xc + a) * cp - yc * sp                                      # composite COM rel. o_{i-1}
    Y = (xc + a) * sp + yc * cp
    Z = zc + d + p[2]
    Hi1 = M * Z * Y + Iyz * cp + Ixz * sp
    Hii = Izz + M * ((xc + a) ** 2 + yc**2)
    fi = Ixy * math.cos(2 * phi) + 0.5 * (Iyy - Ixx) * math.sin(2 * phi) + M * (link1.a + p[0] + X) * Y
    gi = -M * Y
    # d/dphi of Hi1 (for F1): M Z X - Iyz sin + Ixz cos
    f1_sq = M * Z * X - Iyz * sp + Ixz * cp
    # H11 about Z0: bodies link 1, links 2..i-1, the composite (all in frame 1). For
    # alpha1 = -90 deg, Z0 = -Y1 through o0 = (-a1, d1, 0), so the squared distance from the
    # axis is (x + a1)^2 + z^2 and the rotational part the yy element of the inertia.
    u = T[1][:3, :3].T @ np.array([0.0, 0.0, 1.0])                  # Z0 in frame 1
    o0 = -T[1][:3, :3].T @ T[1][:3, 3]                               # o0 in frame 1
    bodies = []
    R1 = T[1][:3, :3]
    for k in range(0, i):
        lk = desc.links[k]
        Tk = _rel(T[1], T[k + 1])
        bodies.append((lk.mass, Tk[:3, :3] @ lk.com + Tk[:3, 3], Tk[:3, :3] @ lk.inertia @ Tk[:3, :3].T))
    Ti1 = _rel(T[1], T[i + 1])
    bodies.append((M, Ti1[:3, :3] @ c + Ti1[:3, 3], Ti1[:3, :3] @ Ic @ Ti1[:3, :3].T))
    H11 = 0.0
    first = np.zeros(3)
    for mk, pk, Ik in bodies:
        r = pk - o0
        H11 += mk * (r @ r - (r @ u) ** 2) + u @ Ik @ u
        first += mk * (R1 @ pk + T[1][:3, 3])
    return FreeLinkModel(
        joint=link.joint, index=i, q=q.copy(), H11=float(H11), Hi1=float(Hi1), Hii=float(Hii),
        fi=float(fi), gi=float(gi), f1_cross=float(-2.0 * fi), f1_sq=float(f1_sq),
        m_x=float(first[0]), m_y=float(first[1]), gravity=desc.gravity,
    )


# --------------------------------------------------------------------------- reduced model
class ReducedParameters(NamedTuple):
    """Parameters of the reduced model (10) ``th'' = A sin(th) sin(theta1)``.

    Attributes
    ----------
    A : float
        ``M g r / Hii``, s^-2 (``r`` the distance of the composite's centre of mass from the
        free joint's axis, in the passive plane).
    alpha : float
        ``atan2(yc, xc + a)`` of the composite in frame i, rad (the paper's alpha).
    offset : float
        ``th = theta_i + offset``; ``offset = alpha + sum of the passive angles proximal to
        joint i``, rad.
    """

    A: float
    alpha: float
    offset: float


def reduced_parameters(desc: RobotDescription, q: Sequence[float], joint) -> ReducedParameters:
    """A, alpha and offset of the reduced model (10) for ``joint`` free at configuration ``q``.

    The result does not depend on the free joint's own angle (only on the locked ones).
    """
    i = _free_index(desc, joint)
    q = np.asarray(q, dtype=float)
    M, c, _ = composite_body(desc, q, i)
    link = desc.links[i]
    x, y = c[0] + link.a, c[1]
    r = math.hypot(x, y)
    Hii = float(mass_matrix(desc, q)[i, i])
    alpha = math.atan2(y, x)
    return ReducedParameters(A=M * desc.gravity * r / Hii, alpha=alpha,
                             offset=wrap(alpha + float(np.sum(q[: i - 1]))))


def planar_reduced(desc: RobotDescription, q: Sequence[float], joint) -> tuple[float, float] | None:
    """A and alpha of :func:`reduced_parameters` in closed form, for a chain whose passive joints
    are parallel (every passive link's DH alpha 0; None otherwise): the links ``i..n`` as one body
    in frame i's plane, ``A = M g r / Hii`` with ``Hii = sum(Izz_k + m_k |p_k|^2)``, ``p_k`` link
    k's centre of mass from joint i's axis. No matrices: a planner calls it for every
    configuration it visits.
    """
    i = _free_index(desc, joint)
    links = desc.links
    if any(l.alpha != 0.0 for l in links[1:]):
        return None
    a_i = links[i].a
    phi = ox = oy = 0.0
    mass = sx = sy = h = 0.0
    for k in range(i, desc.n):
        link = links[k]
        if k > i:
            phi += float(q[k - 1])
            ox += link.a * math.cos(phi)
            oy += link.a * math.sin(phi)
        c, s = math.cos(phi), math.sin(phi)
        cx, cy = link.com[0], link.com[1]
        x, y = a_i + ox + c * cx - s * cy, oy + s * cx + c * cy
        m = link.mass
        mass += m
        sx += m * x
        sy += m * y
        h += link.inertia[2][2] + m * (x * x + y * y)
    x, y = sx / mass, sy / mass
    return mass * desc.gravity * math.hypot(x, y) / h, math.atan2(y, x)


def friction_acceleration(desc: RobotDescription, q: Sequence[float], joint) -> float:
    """The free joint's Coulomb friction in the description as an acceleration of the reduced
    model (10), rad/s^2: its torque over ``Hii`` at ``q`` (the other passive joints locked).

    Parameters
    ----------
    desc : RobotDescription
    q : array_like, shape (n-1,)
        Passive configuration, rad (``Hii`` does not depend on the free joint's own angle).
    joint : str or int
        The free passive joint.
    """
    i = _free_index(desc, joint)
    return desc.links[i].coulomb / float(mass_matrix(desc, np.asarray(q, dtype=float))[i, i])


def centrifugal_coefficients(desc: RobotDescription, q: Sequence[float], joint) -> tuple[float, float, float, float]:
    """The free link's centrifugal coupling to the tilt rate, as a function of its own angle.

    With the other passive joints locked at ``q``, the free joint ``i`` feels
    ``theta_i'' = ... + c(theta_i) theta1'^2`` from the tilt's rate (the ``-fi theta1'^2 / Hii``
    of (3), ``fi = -dH11/dtheta_i / 2``): a tilt that moves fast pushes the link towards the
    configurations where the arm's inertia about the tilt axis is larger. H11 is a trigonometric
    polynomial of degree 2 in ``theta_i`` (rigid bodies about fixed axes) and Hii does not
    depend on it, so ``c = a1 cos + b1 sin + a2 cos 2 + b2 sin 2`` of ``theta_i`` exactly.

    Parameters
    ----------
    desc : RobotDescription
    q : array_like, shape (n-1,)
        Passive configuration (the free joint's own entry is not used), rad.
    joint : str or int
        The free passive joint.

    Returns
    -------
    tuple of float
        ``(a1, b1, a2, b2)``, s^0 (rad/s^2 per (rad/s)^2).
    """
    i = _free_index(desc, joint)
    ang = np.linspace(0.0, 2.0 * math.pi, 8, endpoint=False)
    h11 = np.empty(ang.size)
    hii = 0.0
    for k, a in enumerate(ang):
        qk = np.array(q, dtype=float)
        qk[i - 1] = a
        H = mass_matrix(desc, qk)
        h11[k], hii = H[0, 0], H[i, i]
    basis = np.column_stack([np.ones_like(ang), np.cos(ang), np.sin(ang), np.cos(2 * ang), np.sin(2 * ang)])
    h = np.linalg.lstsq(basis, h11, rcond=None)[0]
    # c = (dH11/dtheta_i) / (2 Hii)
    return (float(h[2] / (2 * hii)), float(-h[1] / (2 * hii)), float(h[4] / hii), float(-h[3] / hii))


class ModulatingCoefficients(NamedTuple):
    """The coefficients of (3) over an array of the free joint's angles (paper, Fig. 4).

    ``theta_i'' = -inertial theta1'' - centrifugal theta1'^2 - gravity g sin(theta1)``;
    ``inertial = Hi1/Hii`` (1), ``centrifugal = fi/Hii`` (1), ``gravity = gi/Hii`` (m^-1).
    """

    angles: np.ndarray
    inertial: np.ndarray
    centrifugal: np.ndarray
    gravity: np.ndarray


def modulating_coefficients(desc: RobotDescription, q: Sequence[float], joint,
                            angles) -> ModulatingCoefficients:
    """Vectorised ``Hi1/Hii, fi/Hii, gi/Hii`` as the free joint sweeps ``angles`` (rad).

    The other passive joints stay at ``q`` (the free joint's entry of ``q`` is ignored).
    """
    i = _free_index(desc, joint)
    angles = np.asarray(angles, dtype=float)
    Q = np.broadcast_to(np.asarray(q, dtype=float), angles.shape + (desc.n - 1,)).copy()
    Q[..., i - 1] = angles
    H = mass_matrix(desc, Q)
    Qc = Q.astype(complex)
    Qc[..., i - 1] += 1j * _CSTEP
    dH11 = _mass_matrix_theta(desc, _joint_vector(desc, 0.0, Qc))[..., 0, 0].imag / _CSTEP
    # gi at sin(theta1) = 1: dV/dtheta_i / g
    kin = _kinematics(desc, _joint_vector(desc, math.pi / 2, Q))
    m = np.array([l.mass for l in desc.links])
    gi = np.einsum("k,...k->...", m, kin.Jv[..., :, 1, i])
    Hii = H[..., i, i]
    return ModulatingCoefficients(angles, H[..., i, 0] / Hii, -0.5 * dH11 / Hii, gi / Hii)


# --------------------------------------------------------------------------- geometry
def link_box_corners(desc: RobotDescription, k: int) -> np.ndarray:
    """The 8 corners of link ``k``'s (0-based) drawing box in its DH frame, (8, 3).

    The box (``size``: length along x, width along y, height along z of the DH frame)
    is centred between the link's two joint axes: at ``(-a/2, -d sin(alpha)/2,
    -d cos(alpha)/2)`` in frame k+1.
    """
    link = desc.links[k]
    c = box_center(desc, k)
    half = 0.5 * np.array([link.length, link.width, link.height])
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return c + signs * half


def box_center(desc: RobotDescription, k: int) -> np.ndarray:
    """Centre of link ``k``'s (0-based) drawing box in its DH frame."""
    link = desc.links[k]
    return np.array([-link.a / 2, -link.d * math.sin(link.alpha) / 2, -link.d * math.cos(link.alpha) / 2])


def folded_envelope(desc: RobotDescription, q: Sequence[float] | None = None) -> np.ndarray:
    """Bounding box of all link boxes in link 1's DH frame, ``[length, width, height]`` (m).

    Parameters
    ----------
    q : array_like, optional
        Passive configuration; the ``folded`` configuration by default.

    Returns
    -------
    ndarray (3,)
        Extent along x1 (the insertion direction), y1 and z1 (the cross-section that has to
        pass the porthole).
    """
    if q is None:
        q = desc.configuration("folded")
    T = _chain(desc, _joint_vector(desc, 0.0, np.asarray(q, dtype=float)))
    pts = []
    for k in range(desc.n):
        Tk = _rel(T[1], T[k + 1])
        pts.append(link_box_corners(desc, k) @ Tk[:3, :3].T + Tk[:3, 3])
    pts = np.concatenate(pts)
    return pts.max(axis=0) - pts.min(axis=0)


def fits_porthole(desc: RobotDescription, q: Sequence[float] | None = None,
                  porthole: tuple[float, float] = PORTHOLE) -> bool:
    """Whether the cross-section of :func:`folded_envelope` passes the porthole (any way round)."""
    env = folded_envelope(desc, q)
    cross = sorted(env[1:], reverse=True)
    hole = sorted(porthole, reverse=True)
    return cross[0] <= hole[0] and cross[1] <= hole[1]


# --------------------------------------------------------------------------- CLI
def check_report(desc: RobotDescription) -> str:
    """A text table of A and alpha for every passive link in every configuration."""
    lines = [f"robot '{desc.name}' ({desc.n} links) from {desc.source}"]
    env = folded_envelope(desc) if "folded" in desc.configurations else None
    if env is not None:
        lines.append(
            f"folded envelope: length {env[0]*100:.1f} cm, cross-section {env[1]*100:.1f} x "
            f"{env[2]*100:.1f} cm -> {'fits' if fits_porthole(desc) else 'DOES NOT FIT'} the "
            f"{PORTHOLE[0]*100:.0f} x {PORTHOLE[1]*100:.0f} cm porthole")
    lines.append(f"{'configuration':<14} {'joint':<9} {'A (s^-2)':>9} {'alpha (deg)':>12} "
                 f"{'offset (deg)':>13} {'Hii (kg m^2)':>13}")
    for cname, q in desc.configurations.items():
        for i in range(1, desc.n):
            rp = reduced_parameters(desc, q, i)
            Hii = mass_matrix(desc, q)[i, i]
            lines.append(f"{cname:<14} {desc.links[i].joint:<9} {rp.A:9.3f} "
                         f"{math.degrees(rp.alpha):12.3f} {math.degrees(rp.offset):13.3f} {Hii:13.5f}")
    # gravity torque on each brake at the largest tilt used in practice (1.5 deg): in the
    # listed configurations, and the bound M g r sin(1.5 deg) over the free joint's angle
    tilt = TILT_LIMIT
    for i in range(1, desc.n):
        qs = list(desc.configurations.values())
        worst = max((abs(float(gravity_forces(desc, tilt, q)[i])) for q in qs), default=0.0)
        bound = 0.0
        for q in qs:
            mass, com, _ = composite_body(desc, q, i)
            r = math.hypot(com[0] + desc.links[i].a, com[1])
            bound = max(bound, mass * desc.gravity * r * math.sin(tilt))
        lines.append(f"{desc.links[i].joint}: gravity torque at 1.5 deg tilt {worst:.3f} N m "
                     f"(bound {bound:.3f}), brake holds {desc.links[i].brake.holding_torque:.2f} N m")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m gravsnake_control.robot.model --check prototype``."""
    ap = argparse.ArgumentParser(prog="python -m gravsnake_control.robot.model", description=__doc__.split("\n")[0])
    ap.add_argument("--check", metavar="ROBOT", action="append",
                    help="robot description (name or path) whose reduced parameters to print")
    args = ap.parse_args(argv)
    for name in args.check or ["prototype"]:
        try:
            print(check_report(load_description(name)))
        except DescriptionError as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
