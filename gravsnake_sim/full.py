"""Full dynamics: the whole n-link arm in MuJoCo.

The MJCF is generated from the robot description (:func:`mjcf_from_description`); there is
no hand-kept second model.  Bodies are the DH frames: body ``link_i`` *is* frame i (fixed to
link i), placed in its parent (frame i-1) at ``Tz(d) Tx(a) Rx(alpha)``, so that the hinge of
joint i, the z axis of frame i-1, sits at ``-R^T p`` along ``R^T z`` in body coordinates.
With that, MuJoCo's ``qpos[i-1]`` is exactly the DH ``theta_i`` of the description and the
analytic model, and the link's ``<inertial pos fullinertia>`` are the description's
COM and URDF inertia elements unchanged.  The body ``frame_0`` carries the paper's frame 0
(X0 = world x, Y0 = world z, Z0 = world -y, a rotation of +90 deg about x), so the tilt hinge
is along world -y and the passive hinges are vertical at tilt 0; it turns about the world's
vertical through its origin on the hinge ``azimuth`` (MuJoCo's ``qpos[0]``; the joints of
the description follow, ``qpos[i]`` = DH ``theta_i``), with a negligible hub inertia of its own.

Integrator: ``implicitfast`` at ``dt``.  It treats the joint damping (viscous friction)
implicitly, is stable with the stiff friction constraints below, and, unlike RK4, lets the
step be split (``mj_step1`` / ``mj_step2``) so that the servo law uses MuJoCo's own mass
matrix and bias forces of the current state.

Brakes and friction: each passive dof's ``dof_frictionloss`` is its holding torque while
the brake is engaged and its Coulomb friction while released (both scaled by the faults);
``dof_damping`` is the viscous friction.  MuJoCo's friction loss is a soft constraint that
creeps under a load below its level; the Noslip post-solver (``noslip_iterations``,
``noslip_tolerance`` 1e-12) removes that creep, so a joint under a torque below its friction
level sticks (measured drift ~1e-5 deg in 10 s, see ``docs/simulator.md``) and slips at the
friction level when the load exceeds it.

Tilt servo: the computed-torque law (23) with the full model: desired tilt acceleration
``a = theta1d'' - 2 lambda e' - lambda^2 e`` (speed-limited), and the torque that gives it
with the locked joints' accelerations 0 and the released ones following the arm's dynamics:
``tau1 = (H11 - H1f Hff^-1 Hf1) a + b1 - H1f Hff^-1 bf`` (f = released joints, b = MuJoCo's
``qfrc_bias``; friction is not modelled by the drive), clipped to ``servo.max_torque``.

Azimuth drive: the same computed-torque law over both driven axes ``s = (azimuth, tilt)``,
``tau_s = (H_ss - H_sf Hff^-1 H_fs) a_s + b_s - H_sf Hff^-1 b_f``, with the azimuth's desired
acceleration :func:`~gravsnake_sim.plant.azimuth_acceleration`, clipped to ``azimuth.max_torque``.  A turn's inertial torques on the passive joints are
simulated: the engaged brakes (friction loss at the holding torque) hold them.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from gravsnake_control.robot.description import RobotDescription

from .plant import IN_POSITION, IN_POSITION_RATE, Faults, Plant, azimuth_acceleration, fixed_reference, segment_point

__all__ = ["FullDynamics", "mjcf_from_description"]

NOSLIP_ITERATIONS = 20
NOSLIP_TOLERANCE = 1e-12
HUB_MASS, HUB_INERTIA = 1e-3, 1e-6     # kg, kg m^2: frame 0's own (MuJoCo needs one to move it)
AZ_HOLD_TOLERANCE = 1e-6               # rad, rad/s: the azimuth drive at rest on its setpoint


def _f(x) -> str:
    return repr(float(x))


def _fs(v) -> str:
    return " ".join(_f(x) for x in v)


def _rx(alpha: float) -> np.ndarray:
    c, s = math.cos(alpha), math.sin(alpha)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def mjcf_from_description(desc: RobotDescription, dt: float = 1e-3) -> str:
    """The MJCF (XML string) of the arm: bodies = DH frames, joint i angle = DH theta_i."""
    az = desc.azimuth
    s = [
        f'<mujoco model="{desc.name}">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{_f(dt)}" gravity="0 0 {_f(-desc.gravity)}" integrator="implicitfast"'
        f' noslip_iterations="{NOSLIP_ITERATIONS}" noslip_tolerance="{NOSLIP_TOLERANCE!r}">',
        '    <flag contact="disable"/>',
        "  </option>",
        "  <worldbody>",
        f'    <body name="frame_0" quat="{_f(math.cos(math.pi / 4))} {_f(math.sin(math.pi / 4))} 0 0">',
        f'      <inertial pos="0 0 0" mass="{_f(HUB_MASS)}" diaginertia="{_fs([HUB_INERTIA] * 3)}"/>',
        # the world's vertical is frame 0's Y0
        f'      <joint name="{az.joint}" type="hinge" pos="0 0 0" axis="0 1 0" '
        f'range="{_f(az.lower)} {_f(az.upper)}" damping="0" frictionloss="0"/>',
    ]
    indent = "      "
    for L in desc.links:
        R = _rx(L.alpha)
        p = np.array([L.a, 0.0, L.d])
        jpos = -R.T @ p
        axis = R.T @ np.array([0.0, 0.0, 1.0])
        quat = (math.cos(L.alpha / 2), math.sin(L.alpha / 2), 0.0, 0.0)
        I = L.inertia
        s.append(f'{indent}<body name="{L.name}" pos="{_fs(p)}" quat="{_fs(quat)}">')
        s.append(
            f'{indent}  <inertial pos="{_fs(L.com)}" mass="{_f(L.mass)}" fullinertia="'
            f'{_fs([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])}"/>'
        )
        s.append(
            f'{indent}  <joint name="{L.joint}" type="hinge" pos="{_fs(jpos)}" axis="{_fs(axis)}"'
            f' range="{_f(L.lower)} {_f(L.upper)}" damping="{_f(L.viscous)}"'
            f' frictionloss="{_f(L.brake.holding_torque if L.passive else L.coulomb)}"/>'
        )
        # a site at the origin of frame i for kinematics checks and drawing
        s.append(f'{indent}  <site name="frame_{desc.links.index(L) + 1}" size="0.01"/>')
        indent += "  "
    for _ in desc.links:
        indent = indent[:-2]
        s.append(f"{indent}</body>")
    s += [
        "    </body>",
        "  </worldbody>",
        "  <actuator>",
        f'    <motor name="azimuth" joint="{az.joint}" ctrlrange="{_f(-az.max_torque)} {_f(az.max_torque)}"/>',
        f'    <motor name="tilt" joint="{desc.tilt_joint}" ctrlrange="{_f(-desc.servo.max_torque)} '
        f'{_f(desc.servo.max_torque)}"/>',
        "  </actuator>",
        "</mujoco>",
    ]
    return "\n".join(s) + "\n"


class FullDynamics(Plant):
    """The full n-link dynamics in MuJoCo behind the :class:`~gravsnake_sim.plant.Plant` interface.

    Attributes
    ----------
    model, data : mujoco.MjModel, mujoco.MjData
        Exposed for viewers and analysis; do not step them directly. Their dof 0 is the
        azimuth, dof i the description's joint i - 1.
    """

    def __init__(self, desc: RobotDescription, dt: float = 1e-3, q0=None, seed: int = 0,
                 faults: Faults | None = None, **kw):
        self.model = mujoco.MjModel.from_xml_string(mjcf_from_description(desc, dt))
        self.model.opt.timestep = dt
        self.data = mujoco.MjData(self.model)
        self._M = np.zeros((desc.n + 1, desc.n + 1))
        self._free: list[int] = []
        self._saturated = 0
        self._az_saturated = 0
        self._az_held: float | None = None     # the setpoint the drive holds at, if it holds
        self._aux = mujoco.MjData(self.model)
        super().__init__(desc, dt, q0, seed, faults, **kw)

    # ---------------------------------------------------------------- hooks
    def _init_state(self, pos):
        self.data.qpos[0] = self._az
        self.data.qpos[1:] = pos
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def _snapshot(self):
        return self.data.qpos[1:].copy()

    def _tilt_state(self):
        return float(self.data.qpos[1]), float(self.data.qvel[1])

    def _az_state(self):
        return float(self.data.qpos[0]), float(self.data.qvel[0])

    def _az_holding(self) -> bool:
        """The drive holds from when it is at rest on a constant setpoint (both within
        AZ_HOLD_TOLERANCE) while the setpoint stays there (within it too: under its holding
        friction the dof creeps by ~1e-8 rad/s, and a drive that stops plans from where it is)."""
        phi, w = self._az_state()
        p = self._az_hold
        c0, c1, c2 = self._az_c
        constant = self._k >= self._az_kend or (c1 == 0.0 and c2 == 0.0 and c0 == p)
        tol = AZ_HOLD_TOLERANCE
        if not constant or (self._az_held is not None and abs(p - self._az_held) > tol):
            self._az_held = None
        elif self._az_held is None and abs(w) < tol and abs(phi - p) < tol:
            self._az_held = p
        return self._az_held is not None

    def _on_discrete_change(self):
        fl = self.model.dof_frictionloss
        free = []
        for i in range(1, self.n):
            fl[i + 1] = self._friction_level(i)
            if not self._brakes.actual[self.desc.links[i].joint]:
                free.append(i + 1)
        fl[1] = self._coulomb(0)
        self._free = free

    def _integrate(self, m: int) -> None:
        mdl, d = self.model, self.data
        qpos, qvel, ctrl, bias = d.qpos, d.qvel, d.ctrl, d.qfrc_bias
        joints = qpos[1:]                     # a view: the description's joints
        M = self._M
        dt, lam, vmax, tmax = self.dt, self._lam, self._vmax, self._tau_max
        lam2 = lam * lam
        az = self.desc.azimuth
        atmax = az.max_torque
        aref = self._az_reference
        hist, hl = self._hist, self._hlen
        azh = self._az_hist
        free = self._free
        nfree = len(free)
        j = free[0] if nfree == 1 else -1
        hold = self._ref_kend is not None and self._k >= self._ref_kend
        coef = self._ref_c
        lo, hi = self._tilt_lower, self._tilt_upper
        k = self._k
        k0 = self._ref_k0
        step1, step2, fullM = mujoco.mj_step1, mujoco.mj_step2, mujoco.mj_fullM
        sat = asat = 0
        a_last, until = qpos[0], self._az_hist_until
        # A drive at rest on a constant setpoint holds stiffly (its loop is far stiffer than the
        # arm's reactions): it asks for no acceleration, and friction loss at its torque, as a
        # brake, takes what the computed torque does not model (the free links' friction).
        held = self._az_holding()
        mdl.dof_frictionloss[0] = atmax if held else 0.0
        fixed = fixed_reference(hold, coef, self._ref_hold)
        for _ in range(m):
            if hold:
                p, v, a = self._ref_hold, 0.0, 0.0
            else:
                p, v, a = segment_point(coef, (k - k0) * dt, lo, hi)
            step1(mdl, d)
            th, thd = qpos[1], qvel[1]
            acc = a - 2.0 * lam * (thd - v) - lam2 * (th - p)
            vn = thd + acc * dt
            if vn > vmax:
                acc = (vmax - thd) / dt
            elif vn < -vmax:
                acc = (-vmax - thd) / dt
            acc0 = 0.0 if held else azimuth_acceleration(qpos[0], qvel[0], aref(k), az, dt)
            fullM(mdl, d, M)
            if nfree < 2:      # Python floats: a scalar numpy index costs as much as the sum
                Ml = M.tolist()
                (m00, m01, *_), (m10, m11, *_) = Ml[0], Ml[1]
                b = bias.tolist()
            if nfree == 0:
                tq = m11 * acc + m10 * acc0 + b[1]
                tq0 = m00 * acc0 + m01 * acc + b[0]
            elif nfree == 1:
                mj = Ml[j]
                r, r0 = Ml[1][j] / mj[j], Ml[0][j] / mj[j]
                tq = (m11 - r * mj[1]) * acc + (m10 - r * mj[0]) * acc0 + b[1] - r * b[j]
                tq0 = (m00 - r0 * mj[0]) * acc0 + (m01 - r0 * mj[1]) * acc + b[0] - r0 * b[j]
            else:
                Hff = M[np.ix_(free, free)]
                x = np.linalg.solve(Hff, np.stack([M[free, 0], M[free, 1], bias[free]], axis=1))
                h1f, h0f = M[1, free], M[0, free]
                tq = ((M[1, 1] - h1f @ x[:, 1]) * acc + (M[1, 0] - h1f @ x[:, 0]) * acc0
                      + bias[1] - h1f @ x[:, 2])
                tq0 = ((M[0, 0] - h0f @ x[:, 0]) * acc0 + (M[0, 1] - h0f @ x[:, 1]) * acc
                       + bias[0] - h0f @ x[:, 2])
            if tq > tmax or tq < -tmax:
                tq = tmax if tq > 0 else -tmax
                sat += 1
            if tq0 > atmax or tq0 < -atmax:
                tq0 = atmax if tq0 > 0 else -atmax
                asat += 1
            ctrl[0] = tq0
            ctrl[1] = tq
            step2(mdl, d)
            if fixed is not None and abs(qpos[1] - p) < IN_POSITION and abs(qvel[1]) < IN_POSITION_RATE:
                # in position: the drive holds its reference exactly (a tilt a hair under it
                # would read a count low, one over it the count above, step by step)
                qpos[1], qvel[1] = p, 0.0
            k += 1
            hist[k % hl] = joints
            a = qpos[0]
            azh[k % hl] = a
            if a != a_last:                   # the azimuth's history changes for hl steps
                a_last, until = a, k + hl + 1
        self._k = k
        self._az_hist_until = until
        self._saturated = sat
        self._az_saturated = asat

    def _extra_diagnostics(self):
        out = []
        if self._saturated:
            out.append(f"tilt servo: torque saturated at {self._tau_max:g} N m in {self._saturated} steps of the last call")
        if self._az_saturated:
            out.append(f"azimuth drive: torque saturated at {self.desc.azimuth.max_torque:g} N m in "
                       f"{self._az_saturated} steps of the last call")
        return out

    # ---------------------------------------------------------------- state
    @property
    def positions(self) -> np.ndarray:
        return self.data.qpos[1:].copy()

    @property
    def velocities(self) -> np.ndarray:
        return self.data.qvel[1:].copy()

    @property
    def tilt_torque(self) -> float:
        """The servo torque applied in the last step, N m."""
        return float(self.data.ctrl[1])

    def acceleration_contributions(self, joint) -> dict[str, float]:
        """Terms of (3) for a passive joint at the current state (paper, Fig. 8c), rad/s^2.

        ``theta_i'' = inertial + centrifugal + gravity`` with ``inertial = -(Hi1/Hii) theta1''``,
        ``centrifugal = -(bias_i - G_i)/Hii`` (all velocity terms, ``fi theta1'^2`` when only
        the tilt and joint i move) and ``gravity = -G_i/Hii``.  ``theta1''`` is the last step's.
        """
        i = self.desc.joint_index(joint) if isinstance(joint, str) else int(joint)
        if not 1 <= i < self.n:
            raise ValueError(f"{joint!r} is not a passive joint")
        aux, mdl = self._aux, self.model
        aux.qpos[:] = self.data.qpos
        aux.qvel[:] = 0.0
        mujoco.mj_forward(mdl, aux)
        i += 1                                   # MuJoCo's dof (0 is the azimuth, 1 the tilt)
        grav = float(aux.qfrc_bias[i])
        M = np.zeros((self.n + 1, self.n + 1))
        mujoco.mj_fullM(mdl, aux, M)
        aux.qvel[:] = self.data.qvel
        mujoco.mj_forward(mdl, aux)
        Hii = M[i, i]
        return {
            "inertial": float(-M[i, 1] * self.data.qacc[1] / Hii),
            "centrifugal": float(-(aux.qfrc_bias[i] - grav) / Hii),
            "gravity": float(-grav / Hii),
        }
