"""Calibration files: identified A, alpha and friction per joint and configuration (no rclpy).

:func:`gravsnake_control.core.identify.identify_joint` finds them; :func:`write_calibration` stores
them as YAML (merged with what the file already holds), :func:`load_calibration` reads and checks
a file, and :func:`calibrated_model` (or :func:`model_for`, from a path) turns it into the
``model(desc, q, joint) -> (A, alpha, offset)`` callable that the controller's core and the
sequencer admit goals with, in place of the description's derived values.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np
import yaml

from gravsnake_control.robot.description import DescriptionError, RobotDescription, _number
from gravsnake_control.robot.model import ReducedParameters, reduced_parameters
from gravsnake_control.errors import CalibrationError  # noqa: F401 - this module's errors
from gravsnake_control.units import wrap

__all__ = ["Calibration", "CalibrationEntry", "CalibrationError", "calibrated_model", "load_calibration",
           "model_for", "write_calibration"]

FORMAT = "gravsnake-calibration/1"
SAME_CONFIGURATION = math.radians(0.5)   # entries this close in every locked joint are the same


@dataclass(frozen=True)
class CalibrationEntry:
    """One identified (joint, configuration). SI units, angles rad; ``*_std`` standard deviations.

    ``coulomb_acc`` and ``viscous_acc`` are what (10) identifies (torque / Hii); ``coulomb`` and
    ``viscous`` are those times ``hii``, the description's Hii at the configuration.
    """

    joint: str
    configuration: tuple          # passive angles, rad
    A: float                      # s^-2
    A_std: float
    alpha: float
    offset: float                 # alpha plus the passive angles proximal to the joint
    offset_std: float             # = alpha's
    coulomb_acc: float            # rad/s^2
    coulomb_acc_std: float
    coulomb: float                # N m
    coulomb_std: float
    viscous_acc: float            # 1/s
    viscous_acc_std: float
    viscous: float                # N m s
    viscous_std: float
    residual: float               # rad rms of the fit
    hii: float                    # kg m^2


_KEYS = tuple(f.name for f in fields(CalibrationEntry))[2:]


@dataclass
class Calibration:
    """The contents of a calibration file."""

    description: str
    date: str
    entries: list                 # of CalibrationEntry


def _same(a: CalibrationEntry, b: CalibrationEntry, desc: RobotDescription | None) -> bool:
    if a.joint != b.joint or len(a.configuration) != len(b.configuration):
        return False
    d = np.abs(np.subtract(a.configuration, b.configuration))
    if desc is not None:       # the joint's own angle does not change A or alpha
        d[desc.joint_index(a.joint) - 1] = 0.0
    return bool(np.all(d <= SAME_CONFIGURATION))


def write_calibration(path, entries: Sequence[CalibrationEntry], description: str, *,
                      desc: RobotDescription | None = None, merge: bool = True,
                      date: str | None = None) -> Calibration:
    """Write ``entries`` to the YAML file ``path``; return what the file holds then.

    With ``merge`` an existing file of the same description keeps its other entries; an entry of
    the same joint at the same configuration (locked joints within 0.5 deg) is replaced.

    Raises
    ------
    CalibrationError
        No entries, or the existing file is of another description (or unreadable).
    """
    entries = list(entries)
    if not entries:
        raise CalibrationError("write_calibration: no entries")
    path = Path(path)
    kept = []
    if merge and path.exists():
        old = load_calibration(path, desc)
        if old.description != description:
            raise CalibrationError(f"{path} holds a calibration of '{old.description}', not of "
                                   f"'{description}': write to another file")
        kept = [e for e in old.entries if not any(_same(e, n, desc) for n in entries)]
    cal = Calibration(description, date or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                      kept + entries)
    data = {"format": FORMAT, "description": cal.description, "date": cal.date, "joints": {}}
    for e in cal.entries:
        d = {"configuration": [float(x) for x in e.configuration]}
        d.update({k: float(getattr(e, k)) for k in _KEYS})
        data["joints"].setdefault(e.joint, []).append(d)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("# gravsnake calibration: reduced model (10) + friction, identified "
                   "(gravsnake identify, docs/calibration.md). SI units, angles rad.\n"
                   + yaml.safe_dump(data, sort_keys=False))
    os.replace(tmp, path)          # a reader never sees half a file
    return cal


def _num(d: Mapping, key: str, where: str) -> float:
    try:
        return _number(d, key, where)      # the description's checks, this file's error
    except DescriptionError as e:
        raise CalibrationError(str(e)) from None


def load_calibration(path, desc: RobotDescription | None = None) -> Calibration:
    """Read a calibration file; with ``desc``, check its joints and configurations against it.

    Raises
    ------
    CalibrationError
        Naming the file and the field that is missing, not finite or unknown.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as e:
        raise CalibrationError(f"cannot read calibration '{path}': {e.strerror}") from None
    except yaml.YAMLError as e:
        raise CalibrationError(f"{path}: not valid YAML: {e}") from None
    if not isinstance(data, Mapping):
        raise CalibrationError(f"{path}: the top level must be a mapping")
    if data.get("format") != FORMAT:
        raise CalibrationError(f"{path}: 'format' is {data.get('format')!r}, expected '{FORMAT}'")
    for k in ("description", "date", "joints"):
        if k not in data:
            raise CalibrationError(f"{path}: missing '{k}'")
    if desc is not None and data["description"] != desc.name:
        raise CalibrationError(f"{path}: a calibration of '{data['description']}', not of '{desc.name}'")
    if not isinstance(data["joints"], Mapping) or not data["joints"]:
        raise CalibrationError(f"{path}: 'joints' must map joint names to lists of entries")
    entries = []
    for joint, lst in data["joints"].items():
        if desc is not None and joint not in desc.passive_joint_names:
            raise CalibrationError(f"{path}: unknown joint '{joint}'; the passive joints of "
                                   f"'{desc.name}' are {', '.join(desc.passive_joint_names)}")
        if not isinstance(lst, list) or not lst:
            raise CalibrationError(f"{path}: joints.{joint} must be a non-empty list")
        for k, d in enumerate(lst):
            where = f"{path}: joints.{joint}[{k}]"
            if not isinstance(d, Mapping):
                raise CalibrationError(f"{where} must be a mapping")
            if "configuration" not in d:
                raise CalibrationError(f"{where}: missing 'configuration'")
            try:
                q = np.asarray(d["configuration"], float)
            except (TypeError, ValueError):
                raise CalibrationError(f"{where}.configuration: {d['configuration']!r} is not a list of "
                                       "numbers") from None
            if q.ndim != 1 or not np.all(np.isfinite(q)):
                raise CalibrationError(f"{where}.configuration: {d['configuration']!r} must be finite numbers")
            if desc is not None and q.shape != (desc.n - 1,):
                raise CalibrationError(f"{where}.configuration: {q.size} angles, '{desc.name}' has "
                                       f"{desc.n - 1} passive joints")
            vals = {key: _num(d, key, where) for key in _KEYS}
            if vals["A"] <= 0:
                raise CalibrationError(f"{where}.A: {vals['A']} must be > 0")
            entries.append(CalibrationEntry(str(joint), tuple(map(float, q)), **vals))
    return Calibration(str(data["description"]), str(data["date"]), entries)


def calibrated_model(desc: RobotDescription, calibration: Calibration | str | os.PathLike) -> Callable:
    """A ``model(desc, q, joint) -> (A, alpha, offset)`` that uses the calibration.

    The correction of the joint's nearest identified configuration (nearest in the *locked*
    joints' angles: A and alpha do not depend on the free joint's own) is applied to the
    description's values at ``q``: ``A = A_desc(q) A_cal / A_desc(q_cal)``, ``alpha =
    alpha_desc(q) + alpha_cal - alpha_desc(q_cal)``. At an identified configuration that is the
    identified A and alpha; elsewhere the description's dependence on the configuration, with the
    scale and direction corrected. Joints without an entry keep the description's values.
    """
    cal = calibration if isinstance(calibration, Calibration) else load_calibration(calibration, desc)
    corr: dict[str, list] = {}
    for e in cal.entries:
        q = np.asarray(e.configuration, float)
        rp = reduced_parameters(desc, q, e.joint)
        corr.setdefault(e.joint, []).append((desc.joint_index(e.joint), q, e.A / rp.A, wrap(e.alpha - rp.alpha)))

    def model(d, q, joint):
        name = d.joint_names[joint] if not isinstance(joint, str) else joint
        A, alpha, offset = reduced_parameters(d, q, joint)
        if name not in corr:
            return ReducedParameters(A, alpha, offset)
        q = np.asarray(q, float)
        mask = np.ones(len(q), bool)
        mask[corr[name][0][0] - 1] = False
        _, _, ratio, dal = min(corr[name], key=lambda c: float(np.sum((c[1][mask] - q[mask]) ** 2)))
        return ReducedParameters(A * ratio, wrap(alpha + dal), wrap(offset + dal))

    return model


def model_for(desc: RobotDescription, path: str | os.PathLike | None) -> Callable:
    """The model of a ``calibration`` parameter: the file's (:func:`calibrated_model`), or the
    description's own :func:`~gravsnake_control.robot.model.reduced_parameters` for an empty path.

    Raises
    ------
    CalibrationError
        If the file cannot be read or does not fit ``desc``.
    """
    if not path:
        return reduced_parameters
    return calibrated_model(desc, load_calibration(path, desc))
