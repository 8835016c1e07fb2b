"""The robot description: one YAML file in ``config/`` is the single source of truth.

Every model in the package (the analytic model of :mod:`gravsnake_control.robot.model`,
the MuJoCo model of :mod:`gravsnake_sim.full`, the URDF) is generated from the
:class:`RobotDescription` that :func:`load_description` returns.

Conventions (see ``docs/model.md``)
-----------------------------------
* Link 1 is the tilt link, turned by the servo about the horizontal axis Z0;
  links 2..n are passive, each with a brake. Joint ``joint_i`` moves link i.
* Denavit-Hartenberg (standard) parameters per link: frame i is fixed to link i
  and ``T_i = Rz(theta_i) Tz(d) Tx(a) Rx(alpha)``. Passive links have
  ``alpha = 0`` (all passive axes parallel); link 1 has ``alpha = -pi/2`` so
  that the passive axes are vertical when theta1 = 0.
* Frame 0 (the paper's): X0 horizontal, Y0 up, Z0 = X0 x Y0 (the tilt axis).
  In the ROS world frame (z up, REP 103) that is X0 = x, Y0 = z, Z0 = -y.
* Centre of mass and inertia of link i are given in frame i; inertia is the
  tensor about the centre of mass, element by element as in URDF (so the
  paper's product of inertia Ixy is ``-ixy`` here).
* The azimuth (``azimuth:`` block, :class:`Azimuth`) turns the whole arm about the vertical
  axis through the tilt axis' origin (the base): positive counter-clockwise seen from above,
  0 = the base's orientation. It is used only with every brake engaged and the tilt at 0.
* SI units and radians throughout; the YAML may give angles in degrees only
  where a key ends in ``_deg``.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import yaml
from gravsnake_control.errors import DescriptionError  # noqa: F401 - this module's errors
from gravsnake_control.robot.bus import CanopenBus, parse_bus


@dataclass(frozen=True)
class Brake:
    """On/off brake of a passive joint.

    Attributes
    ----------
    holding_torque : float
        Largest torque (N m) the engaged brake holds before it slips.
    engage_delay, release_delay : float
        Time (s) from command to the brake's actual change.
    """

    holding_torque: float
    engage_delay: float
    release_delay: float


@dataclass(frozen=True)
class Link:
    """One rigid link and the joint that moves it (joint i moves link i)."""

    name: str
    joint: str
    a: float
    d: float
    alpha: float
    mass: float
    com: np.ndarray          # (3,) centre of mass in frame i, m
    inertia: np.ndarray      # (3, 3) about the centre of mass, frame-i axes, kg m^2
    lower: float             # joint limits, rad
    upper: float
    coulomb: float           # Coulomb friction torque, N m
    viscous: float           # viscous friction, N m s / rad
    brake: Brake | None = None
    # Size of the C-channel for drawing (URDF visual) and the porthole check, m.
    length: float = 0.0
    width: float = 0.0
    height: float = 0.0

    @property
    def passive(self) -> bool:
        return self.brake is not None


@dataclass(frozen=True)
class Servo:
    """The tilt drive: AC servo motor behind a harmonic drive.

    Attributes
    ----------
    gear_ratio : float
        Harmonic drive reduction (100 on the prototype).
    motor_torque : float
        Rated motor torque, N m.
    motor_speed : float
        Rated motor speed, rad/s (at the motor).
    bandwidth : float
        lambda of the computed-torque law (23), rad/s.
    cmd_timeout : float
        The drive returns the tilt to 0 when no setpoint arrives for this long, s.
    setpoint_horizon : float
        The drive follows a setpoint along its rate and acceleration until the next one, for
        at most this long, s; then it holds the position reached.
    """

    gear_ratio: float
    motor_torque: float
    motor_speed: float
    bandwidth: float
    cmd_timeout: float
    setpoint_horizon: float

    @property
    def max_torque(self) -> float:
        """Largest torque at the output, N m."""
        return self.motor_torque * self.gear_ratio

    @property
    def max_speed(self) -> float:
        """Largest speed at the output, rad/s."""
        return self.motor_speed / self.gear_ratio

    def follow(self, setpoint: tuple[float, float, float], age: float) -> tuple[float, float, float]:
        """Where the drive takes a ``setpoint`` (p rad, v rad/s, a rad/s^2) ``age`` s after it
        came: along its rate and acceleration for ``setpoint_horizon``, then held.

        Returns
        -------
        tuple of float
            The position, rate and acceleration of the reference then (the rate and acceleration
            0 once held).
        """
        p, v, a = setpoint
        tau = min(max(age, 0.0), self.setpoint_horizon)
        p += (v + 0.5 * a * tau) * tau
        if tau >= self.setpoint_horizon:
            return p, 0.0, 0.0
        return p, v + a * tau, a


@dataclass(frozen=True)
class Azimuth:
    """The azimuth drive: turns the whole arm about the vertical axis through the base.

    Attributes
    ----------
    joint : str
        Its name in joint_states and the URDF (``azimuth``).
    lower, upper : float
        Limits, rad (0 is within them: the base's orientation).
    max_speed : float
        Largest speed the drive runs at, rad/s (at most the motor's speed at the output).
    max_accel : float
        Largest acceleration, rad/s^2: the controller's ramp and the drive's stop. The engaged
        brakes hold the inertial torques it puts on the passive joints.
    bandwidth : float
        lambda of the drive's position loop, rad/s.
    cmd_timeout : float
        No setpoint for this long: the drive stops (at ``max_accel``) and holds, s.
    gear_ratio, motor_torque, motor_speed : float
        The drive (as :class:`Servo`): reduction, rated motor torque (N m), speed (rad/s).
    """

    joint: str
    lower: float
    upper: float
    max_speed: float
    max_accel: float
    bandwidth: float
    cmd_timeout: float
    gear_ratio: float
    motor_torque: float
    motor_speed: float

    @property
    def max_torque(self) -> float:
        """Largest torque at the output, N m."""
        return self.motor_torque * self.gear_ratio


@dataclass(frozen=True)
class Encoder:
    """Incremental joint encoder: ``pulses_per_rev`` lines decoded ``decoding`` times."""

    pulses_per_rev: int
    decoding: int

    @property
    def resolution(self) -> float:
        """Angle of one count, rad."""
        return 2.0 * math.pi / (self.pulses_per_rev * self.decoding)


@dataclass(frozen=True)
class RobotDescription:
    """The whole arm: links in order from the tilt link outwards."""

    name: str
    gravity: float
    links: tuple[Link, ...]
    servo: Servo
    encoder: Encoder
    azimuth: Azimuth
    configurations: Mapping[str, np.ndarray] = field(default_factory=dict)
    source: str = ""
    # Per configuration, how close counts as there (rad); absent: the sequencer's tolerance.
    configuration_tolerances: Mapping[str, float] = field(default_factory=dict)
    # Configurations in which the passive links rest against their mechanical stops (homing).
    stop_configurations: tuple[str, ...] = ()
    # The devices on the arm's CANopen bus (robot/bus.py); None: no hardware section.
    canopen: "CanopenBus | None" = None

    @property
    def n(self) -> int:
        """Number of links (= number of joints)."""
        return len(self.links)

    @property
    def joint_names(self) -> list[str]:
        return [link.joint for link in self.links]

    @property
    def tilt_joint(self) -> str:
        return self.links[0].joint

    @property
    def passive_joint_names(self) -> list[str]:
        return [link.joint for link in self.links[1:]]

    def joint_index(self, joint: str) -> int:
        """Index of ``joint`` in :attr:`joint_names` (0 is the tilt joint)."""
        try:
            return self.joint_names.index(joint)
        except ValueError:
            raise DescriptionError(
                f"unknown joint '{joint}'; this robot has {', '.join(self.joint_names)}"
            ) from None

    def configuration(self, name: str) -> np.ndarray:
        """Passive joint angles (rad, length n-1) of a named configuration."""
        try:
            return self.configurations[name].copy()
        except KeyError:
            raise DescriptionError(
                f"unknown configuration '{name}'; known: {', '.join(sorted(self.configurations))}"
            ) from None


def typical_move(desc: RobotDescription) -> tuple[list[float], str, float]:
    """A move this arm makes often: (passive angles, joint, target), the first passive joint 10
    degrees on from the first named configuration (or the middle of its limits). The sequencer
    plans it and the controller's admission worker admits it at start-up, so that the first goal
    does not pay for what the first planning imports and builds (0.3-0.7 s seen)."""
    q = next(iter(desc.configurations.values()), None)
    q = [float(x) for x in q] if q is not None else [0.5 * (l.lower + l.upper) for l in desc.links[1:]]
    first = desc.links[1]
    target = q[0] + math.radians(10.0)
    return q, first.joint, target if target <= first.upper else q[0] - math.radians(10.0)


def config_dir() -> Path:
    """The folder holding the robot descriptions (source tree or installed share)."""
    here = Path(__file__).resolve().parents[2] / "config"
    if here.is_dir():
        return here
    try:  # installed with colcon / ament: <prefix>/share/gravsnake/config
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("gravsnake")) / "config"
    except Exception:  # noqa: BLE001 - no ament index: fall back to the prefix
        import sys

        return Path(sys.prefix) / "share" / "gravsnake" / "config"


def description_path(name_or_path: str | os.PathLike) -> Path:
    """Resolve ``prototype`` or ``long_arm`` to ``config/<name>.yaml``; paths pass through."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    return config_dir() / f"{p}.yaml"


def _number(d: Mapping, key: str, where: str, *, positive=False, nonneg=False) -> float:
    if key not in d:
        raise DescriptionError(f"{where}: missing '{key}'")
    try:
        v = float(d[key])
    except (TypeError, ValueError):
        raise DescriptionError(f"{where}.{key}: '{d[key]}' is not a number") from None
    if not math.isfinite(v):
        raise DescriptionError(f"{where}.{key}: {v} is not finite")
    if positive and v <= 0:
        raise DescriptionError(f"{where}.{key}: {v} must be > 0")
    if nonneg and v < 0:
        raise DescriptionError(f"{where}.{key}: {v} must be >= 0")
    return v


def _angle(d: Mapping, key: str, where: str) -> float:
    """An angle given as ``key`` (rad) or ``key_deg`` (degrees)."""
    if f"{key}_deg" in d:
        return math.radians(_number(d, f"{key}_deg", where))
    return _number(d, key, where)


def _vector(value, n: int, where: str) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise DescriptionError(f"{where}: '{value}' is not a list of numbers") from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise DescriptionError(f"{where}: expected {n} finite numbers, got {value!r}")
    return v


def _inertia(d: Mapping, where: str) -> np.ndarray:
    ixx, iyy, izz = (_number(d, k, where, nonneg=True) for k in ("ixx", "iyy", "izz"))
    ixy, ixz, iyz = (_number(d, k, where) for k in ("ixy", "ixz", "iyz"))
    inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    eig = np.linalg.eigvalsh(inertia)
    if eig[0] <= 0 or eig[0] + eig[1] < eig[2] * (1 - 1e-9):
        raise DescriptionError(
            f"{where}: not a physical inertia tensor (principal moments {eig.round(6).tolist()})"
        )
    return inertia


def _parse_azimuth(ad, source: str, joints: Sequence[str]) -> Azimuth:
    where = f"{source}: azimuth"
    if not isinstance(ad, Mapping):
        raise DescriptionError(f"{where}: missing (a mapping with joint, limits, max_speed, max_accel, "
                               "bandwidth, cmd_timeout, gear_ratio, motor_torque, motor_speed_rpm)")
    joint = str(ad.get("joint", "azimuth"))
    if joint in joints:
        raise DescriptionError(f"{where}.joint: '{joint}' is already a link's joint")
    lim = ad.get("limits", {})
    lower, upper = _angle(lim, "lower", f"{where}.limits"), _angle(lim, "upper", f"{where}.limits")
    if not lower <= 0.0 <= upper or lower == upper:
        raise DescriptionError(f"{where}.limits: [{math.degrees(lower):g}, {math.degrees(upper):g}] deg "
                               "must contain 0 (the base's orientation) and not be empty")
    az = Azimuth(
        joint=joint, lower=lower, upper=upper,
        max_speed=_number(ad, "max_speed", where, positive=True),
        max_accel=_number(ad, "max_accel", where, positive=True),
        bandwidth=_number(ad, "bandwidth", where, positive=True),
        cmd_timeout=_number(ad, "cmd_timeout", where, positive=True),
        gear_ratio=_number(ad, "gear_ratio", where, positive=True),
        motor_torque=_number(ad, "motor_torque", where, positive=True),
        motor_speed=_number(ad, "motor_speed_rpm", where, positive=True) * 2 * math.pi / 60,
    )
    reach = az.motor_speed / az.gear_ratio
    if az.max_speed > reach:
        raise DescriptionError(f"{where}.max_speed: {az.max_speed:g} rad/s is beyond the drive's "
                               f"{reach:.3f} rad/s (motor_speed_rpm / gear_ratio)")
    return az


def parse_description(data: Mapping, source: str = "<dict>") -> RobotDescription:
    """Build a :class:`RobotDescription` from the YAML's mapping.

    Raises
    ------
    DescriptionError
        Naming the field that is missing or wrong.
    """
    if not isinstance(data, Mapping):
        raise DescriptionError(f"{source}: the top level must be a mapping")
    name = str(data.get("name", Path(source).stem))
    gravity = _number(data, "gravity", source, positive=True)
    links_data = data.get("links")
    if not isinstance(links_data, Sequence) or len(links_data) < 2:
        raise DescriptionError(f"{source}: 'links' must list at least 2 links (tilt + 1 passive)")
    links = []
    for idx, ld in enumerate(links_data):
        where = f"{source}: links[{idx}]"
        if not isinstance(ld, Mapping):
            raise DescriptionError(f"{where} must be a mapping")
        dh = ld.get("dh", {})
        fr = ld.get("friction", {})
        lim = ld.get("limits", {})
        brake = None
        if idx > 0:
            bd = ld.get("brake")
            if not isinstance(bd, Mapping):
                raise DescriptionError(f"{where}: passive link needs a 'brake'")
            brake = Brake(
                holding_torque=_number(bd, "holding_torque", f"{where}.brake", positive=True),
                engage_delay=_number(bd, "engage_delay", f"{where}.brake", nonneg=True),
                release_delay=_number(bd, "release_delay", f"{where}.brake", nonneg=True),
            )
        lower, upper = _angle(lim, "lower", f"{where}.limits"), _angle(lim, "upper", f"{where}.limits")
        if not lower < upper:
            raise DescriptionError(f"{where}.limits: lower {lower} must be below upper {upper}")
        size = ld.get("size", {})
        link = Link(
            name=str(ld.get("name", f"link_{idx + 1}")),
            joint=str(ld.get("joint", f"joint_{idx + 1}")),
            a=_number(dh, "a", f"{where}.dh"),
            d=_number(dh, "d", f"{where}.dh"),
            alpha=_angle(dh, "alpha", f"{where}.dh"),
            mass=_number(ld, "mass", where, positive=True),
            com=_vector(ld.get("com"), 3, f"{where}.com"),
            inertia=_inertia(ld.get("inertia", {}), f"{where}.inertia"),
            lower=lower,
            upper=upper,
            coulomb=_number(fr, "coulomb", f"{where}.friction", nonneg=True),
            viscous=_number(fr, "viscous", f"{where}.friction", nonneg=True),
            brake=brake,
            length=float(size.get("length", abs(_number(dh, "a", f"{where}.dh")))),
            width=float(size.get("width", 0.0)),
            height=float(size.get("height", 0.0)),
        )
        if idx > 0 and abs(link.alpha) > 1e-12:
            raise DescriptionError(f"{where}.dh.alpha: passive joint axes must be parallel (alpha = 0)")
        links.append(link)
    names = [l.joint for l in links]
    if len(set(names)) != len(names):
        raise DescriptionError(f"{source}: joint names repeat: {names}")
    sd = data.get("servo", {})
    servo = Servo(
        gear_ratio=_number(sd, "gear_ratio", f"{source}: servo", positive=True),
        motor_torque=_number(sd, "motor_torque", f"{source}: servo", positive=True),
        motor_speed=_number(sd, "motor_speed_rpm", f"{source}: servo", positive=True) * 2 * math.pi / 60,
        bandwidth=_number(sd, "bandwidth", f"{source}: servo", positive=True),
        cmd_timeout=_number(sd, "cmd_timeout", f"{source}: servo", positive=True),
        setpoint_horizon=_number(sd, "setpoint_horizon", f"{source}: servo", positive=True),
    )
    if servo.setpoint_horizon > servo.cmd_timeout:
        raise DescriptionError(f"{source}: servo.setpoint_horizon ({servo.setpoint_horizon:g} s) must be at most "
                               f"servo.cmd_timeout ({servo.cmd_timeout:g} s): past it the drive returns to 0")
    azimuth = _parse_azimuth(data.get("azimuth"), source, names)
    ed = data.get("encoder", {})
    encoder = Encoder(
        pulses_per_rev=int(_number(ed, "pulses_per_rev", f"{source}: encoder", positive=True)),
        decoding=int(_number(ed, "decoding", f"{source}: encoder", positive=True)),
    )
    configurations, tolerances, stops = {}, {}, []
    for cname, angles in (data.get("configurations") or {}).items():
        where = f"{source}: configurations.{cname}"
        if isinstance(angles, Mapping) and "deg" in angles:
            q = np.radians(_vector(angles["deg"], len(links) - 1, where))
        else:
            q = _vector(angles, len(links) - 1, where)
        if isinstance(angles, Mapping) and ("tolerance_deg" in angles or "tolerance" in angles):
            tol = _angle(angles, "tolerance", where)
            if not tol > 0:
                raise DescriptionError(f"{where}.tolerance: {tol} must be > 0")
            tolerances[str(cname)] = tol
        if isinstance(angles, Mapping) and angles.get("stops"):
            stops.append(str(cname))
        for link, qi in zip(links[1:], q):
            if not link.lower <= qi <= link.upper:
                raise DescriptionError(
                    f"{where}: {link.joint} = {math.degrees(qi):.2f} deg is outside its limits "
                    f"[{math.degrees(link.lower):.2f}, {math.degrees(link.upper):.2f}] deg"
                )
        configurations[str(cname)] = q
    return RobotDescription(
        name=name,
        gravity=gravity,
        links=tuple(links),
        servo=servo,
        encoder=encoder,
        azimuth=azimuth,
        configurations=configurations,
        source=source,
        configuration_tolerances=tolerances,
        stop_configurations=tuple(stops),
        canopen=None if data.get("canopen") is None else parse_bus(
            data["canopen"], source, names, names[1:], azimuth.joint, stops),
    )


def load_description(name_or_path: str | os.PathLike = "prototype") -> RobotDescription:
    """Load a robot description by name (``prototype``, ``long_arm``) or path.

    Raises
    ------
    DescriptionError
        If the file is missing, is not YAML, or any field is wrong.
    """
    path = description_path(name_or_path)
    return parse_description(read_yaml(path, "robot description"), str(path))


def read_yaml(path: Path, what: str, error: type[DescriptionError] = DescriptionError):
    """The YAML document of ``path``; ``error`` naming ``what`` and the path if it cannot be read
    or is not YAML (the loaders of the robot description and the wing boxes)."""
    try:
        text = path.read_text()
    except OSError as e:
        raise error(f"cannot read {what} '{path}': {e.strerror}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise error(f"{path}: not valid YAML: {e}") from None


def perturbed_description(desc: RobotDescription, seed: int, mass: float = 0.10,
                          com: float = 0.01) -> RobotDescription:
    """``desc`` with every link's mass scaled by U[1-mass, 1+mass] and its centre of mass moved
    by U[-com, com] m per axis (seeded); the inertia about the centre of mass scales with the
    mass (same shape, different density). A plant that is not the controller's description.
    """
    if not (0 <= mass < 1 and com >= 0):
        raise ValueError(f"mass = {mass} must be in [0, 1) and com = {com} m >= 0")
    rng = np.random.default_rng(seed)
    links = []
    for link in desc.links:
        f = float(rng.uniform(1.0 - mass, 1.0 + mass))
        dc = rng.uniform(-com, com, 3)
        links.append(dataclasses.replace(link, mass=link.mass * f, com=np.asarray(link.com, float) + dc,
                                         inertia=np.asarray(link.inertia, float) * f))
    return dataclasses.replace(desc, links=tuple(links), name=f"{desc.name} (perturbed, seed {seed})")
