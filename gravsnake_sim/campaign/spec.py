"""A campaign spec (``config/campaigns/*.yaml``): read, checked field by field, expanded to tasks.

A spec names the robot description, the plant's perturbations, the moves (drawn within bands
or listed), the laws and their joint_states rates, the faults, the seeds and the targets
(``docs/campaigns.md``). :func:`load_spec` refuses a bad one with a
:class:`~gravsnake_control.errors.SpecError` naming the field, before anything runs;
:func:`expand` turns a good one into its tasks: plain dicts of every input a run needs (angles
in radians), each keyed by :func:`task_key`, a hash of those inputs. Nothing random is left for
the worker to draw, so a task's row depends only on the task, not on where or when it runs.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml

from gravsnake_control.errors import SpecError  # noqa: F401 - this module's errors
from gravsnake_control.laws import LAWS
from gravsnake_control.robot.description import config_dir, load_description
from gravsnake_control.robot.model import reduced_parameters
from gravsnake_control.units import DEG


# kind -> its parameters and their defaults (None: required); docs/campaigns.md, faults.py
FAULT_KINDS = {
    "samples_withheld": {"at_s": None, "for_s": math.inf},     # joint_states stop (encoder dropout)
    "samples_lost": {"fraction": None},                        # each sample lost with this chance
    "samples_delayed": {"delay_s": None},                      # every sample arrives this late
    "brake_fails_release": {"joint": None},
    "brake_fails_engage": {"joint": None, "clears_after_s": math.inf},   # after the move's end
    "brake_slips": {"joint": None, "holding_scale": 0.0},
    "encoder_sticks": {"at_s": None, "joint": ""},             # "" = the moving joint
    "encoder_loses_counts": {"at_s": None, "counts": None, "joint": ""},
    "sensor_noise": {"counts": None},
    "controller_stops": {"at_s": None},                        # the controller answers nothing more
}
TARGETS = {   # name -> what it holds every row (or the group's statistic) to
    "final_error_deg": "|true final error| <= value",
    "max_tilt_deg": "largest true tilt <= value",
    "tilt_over_limit_counts": "largest true tilt <= tilt limit + value encoder counts",
    "setpoint_within_limit": "largest tilt setpoint <= tilt limit",
    "ratio_median": "median of move time / bound <= value (by rate: {Hz: value})",
    "ratio_max": "move time / bound <= value on every row (by rate: {Hz: value})",
    "safe": "every run ends in the safe state (tilt within a count of 0, every brake engaged)",
    "until_safe_s": "time from the fault to the safe state <= value",
    "arrived": "every move ends SUCCESSFUL",
}
PLANTS = ("perturbed", "model_error")
DYNAMICS = ("full", "reduced")


@dataclass(frozen=True)
class LawRuns:
    """How one law runs: at which joint_states rates (Hz) and on which plant.

    ``plant``: ``perturbed`` (the plant from the perturbed description, the controller with the
    nominal one) or ``model_error`` (the nominal plant, the controller's A and alpha off by the
    move's drawn errors).
    """

    rates: tuple[float, ...]
    plant: str


@dataclass(frozen=True)
class Spec:
    """A checked campaign spec; SI units and radians (the YAML's ``_deg`` keys converted)."""

    name: str
    path: str
    description: str
    dynamics: str
    seeds: tuple[int, ...]
    laws: dict            # law name -> LawRuns, in the spec's order
    moves: dict           # 'count' and the bands, or 'list'
    plant: dict           # mass, com, friction, noise, model_error: (lo, hi) each
    controller: dict      # tilt_limit, position_tolerance, timeout, auto_k
    faults: tuple = ()    # dicts: name, kind and the kind's parameters
    targets: dict = field(default_factory=dict)   # law name or 'all' -> {target: value}

    def with_moves(self, count: int) -> "Spec":
        """The same spec with ``count`` drawn moves a seed."""
        if "list" in self.moves:
            raise SpecError(f"{self.path}: moves: a listed campaign has no count to change")
        return replace(self, moves={**self.moves, "count": int(count)})

    def only(self, laws=None, rates=None, seeds=None) -> "Spec":
        """The same spec restricted to some laws, rates (Hz) and seeds."""
        out = {}
        for name, runs in self.laws.items():
            if laws is None or name in laws:
                r = tuple(x for x in runs.rates if rates is None or x in rates)
                if r:
                    out[name] = replace(runs, rates=r)
        return replace(self, laws=out, seeds=tuple(s for s in self.seeds if seeds is None or s in seeds))


def spec_path(name_or_path) -> Path:
    """A spec's file from its name (``bench`` -> config/campaigns/bench.yaml) or path."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or os.sep in str(name_or_path):
        return p
    return config_dir() / "campaigns" / f"{name_or_path}.yaml"     # source tree or installed share


def _err(path, where: str, text: str) -> SpecError:
    return SpecError(f"{path}: {where}: {text}")


def _number(path, where, v, lo=-math.inf, hi=math.inf, integer=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not float(v).is_integer()):
        raise _err(path, where, f"{v!r} is not {'an integer' if integer else 'a number'}")
    if not (math.isfinite(v) or v == math.inf == hi) or not lo <= v <= hi:
        raise _err(path, where, f"{v!r} must be in [{lo:g}, {hi:g}]")
    return int(v) if integer else float(v)


def _band(path, where, v, lo=-math.inf, hi=math.inf, scale=1.0) -> tuple[float, float]:
    """A scalar (fixed) or [low, high] (drawn uniformly), in the spec's unit times ``scale``."""
    if isinstance(v, (list, tuple)):
        if len(v) != 2:
            raise _err(path, where, f"{v!r} must be a number or [low, high]")
        a, b = (_number(path, f"{where}[{i}]", x, lo, hi) for i, x in enumerate(v))
        if a > b:
            raise _err(path, where, f"low {a:g} is above high {b:g}")
        return a * scale, b * scale
    x = _number(path, where, v, lo, hi)
    return x * scale, x * scale


def _keys(path, where, d, allowed, required=()) -> dict:
    if not isinstance(d, dict):
        raise _err(path, where, f"must be a mapping, not {type(d).__name__}")
    unknown = sorted(set(d) - set(allowed))
    if unknown:
        raise _err(path, where, f"unknown key(s) {unknown} (known: {sorted(allowed)})")
    missing = [k for k in required if k not in d]
    if missing:
        raise _err(path, where, f"missing key(s) {missing}")
    return d


def load_spec(name_or_path) -> Spec:
    """Read and check a campaign spec.

    Parameters
    ----------
    name_or_path : str or path
        A name in ``config/campaigns/`` or a YAML file.

    Returns
    -------
    Spec

    Raises
    ------
    SpecError
        If the file cannot be read, is not YAML, or a field is missing, unknown or out of range
        (the message names the file and the field).
    """
    path = spec_path(name_or_path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as e:
        raise SpecError(f"cannot read campaign spec '{path}': {e.strerror}") from None
    except yaml.YAMLError as e:
        raise SpecError(f"{path}: not valid YAML: {e}") from None
    return parse_spec(doc, str(path))


def parse_spec(doc, path: str = "<spec>") -> Spec:
    """:func:`load_spec` of a parsed YAML document (``path`` names it in the errors)."""
    top = _keys(path, "spec", doc, ("name", "description", "dynamics", "seeds", "laws", "moves", "plant",
                                    "controller", "faults", "targets"), ("name", "seeds", "laws", "moves"))
    name = top["name"]
    if not isinstance(name, str) or not name:
        raise _err(path, "name", f"{name!r} must be a non-empty string")
    desc_name = top.get("description", "prototype")
    try:
        desc = load_description(desc_name)
    except (ValueError, OSError) as e:
        raise _err(path, "description", str(e)) from None
    dynamics = top.get("dynamics", "full")
    if dynamics not in DYNAMICS:
        raise _err(path, "dynamics", f"{dynamics!r} must be one of {list(DYNAMICS)}")
    seeds = top["seeds"]
    if not isinstance(seeds, list) or not seeds:
        raise _err(path, "seeds", f"{seeds!r} must be a non-empty list of integers")
    seeds = tuple(_number(path, f"seeds[{i}]", s, 0, 2**31 - 1, integer=True) for i, s in enumerate(seeds))
    laws = _laws(path, top["laws"])
    moves = _moves(path, top["moves"], desc)
    p = _keys(path, "plant", top.get("plant", {}) or {},
              ("mass", "com_m", "friction_scale", "encoder_noise_counts", "model_error"))
    plant = {"mass": _band(path, "plant.mass", p.get("mass", 0.0), 0.0, 0.99)[1],
             "com": _band(path, "plant.com_m", p.get("com_m", 0.0), 0.0, 0.1)[1],
             "friction": _band(path, "plant.friction_scale", p.get("friction_scale", 1.0), 0.0, 10.0),
             "noise": _band(path, "plant.encoder_noise_counts", p.get("encoder_noise_counts", 0.0), 0.0, 100.0),
             "model_error": _band(path, "plant.model_error", p.get("model_error", 0.0), -0.9, 0.9)}
    c = _keys(path, "controller", top.get("controller", {}) or {},
              ("tilt_limit_deg", "position_tolerance_deg", "timeout_s", "auto_k"))
    auto_k = c.get("auto_k", True)
    if not isinstance(auto_k, bool):
        raise _err(path, "controller.auto_k", f"{auto_k!r} must be true or false")
    controller = {"tilt_limit": _number(path, "controller.tilt_limit_deg", c.get("tilt_limit_deg", 1.5), 0.01, 30.0) * DEG,
                  "position_tolerance": _number(path, "controller.position_tolerance_deg",
                                                c.get("position_tolerance_deg", 0.1), 0.001, 10.0) * DEG,
                  "timeout": _number(path, "controller.timeout_s", c.get("timeout_s", 60.0), 1.0, 3600.0),
                  "auto_k": auto_k}
    faults = _faults(path, top.get("faults", []) or [], desc)
    targets = _targets(path, top.get("targets", {}) or {}, laws)
    return Spec(name, path, str(desc_name), dynamics, seeds, laws, moves, plant, controller, faults, targets)


def _laws(path, d) -> dict:
    if not isinstance(d, dict) or not d:
        raise _err(path, "laws", "must map each law to {rates_hz: [...], plant: perturbed | model_error}")
    out = {}
    for law, runs in d.items():
        where = f"laws.{law}"
        if law not in LAWS:
            raise _err(path, "laws", f"unknown law {law!r} (known: {sorted(LAWS)})")
        runs = _keys(path, where, runs or {}, ("rates_hz", "plant"), ("rates_hz",))
        rates = runs["rates_hz"]
        if not isinstance(rates, list) or not rates:
            raise _err(path, f"{where}.rates_hz", f"{rates!r} must be a non-empty list of Hz")
        plant = runs.get("plant", "perturbed")
        if plant not in PLANTS:
            raise _err(path, f"{where}.plant", f"{plant!r} must be one of {list(PLANTS)}")
        out[law] = LawRuns(tuple(_number(path, f"{where}.rates_hz[{i}]", r, 10.0, 1000.0) for i, r in enumerate(rates)),
                           plant)
    return out


def _moves(path, d, desc) -> dict:
    d = _keys(path, "moves", d, ("count", "joints", "other_deg", "th_deg", "step_deg", "limit_deg", "list"))
    if "list" in d:
        if set(d) != {"list"}:
            raise _err(path, "moves", "'list' takes no other key")
        if not isinstance(d["list"], list) or not d["list"]:
            raise _err(path, "moves.list", "must be a non-empty list of {joint, start_deg, target_deg}")
        out = []
        for i, m in enumerate(d["list"]):
            where = f"moves.list[{i}]"
            m = _keys(path, where, m, ("joint", "start_deg", "target_deg"), ("joint", "start_deg", "target_deg"))
            if m["joint"] not in desc.passive_joint_names:
                raise _err(path, f"{where}.joint", f"{m['joint']!r} is not a passive joint of {desc.name} "
                                                   f"({list(desc.passive_joint_names)})")
            q = m["start_deg"]
            if not isinstance(q, list) or len(q) != desc.n - 1:
                raise _err(path, f"{where}.start_deg", f"{q!r} must list the {desc.n - 1} passive angles")
            q0 = [_number(path, f"{where}.start_deg[{j}]", x, -180, 180) * DEG for j, x in enumerate(q)]
            target = _number(path, f"{where}.target_deg", m["target_deg"], -180, 180) * DEG
            out.append({"joint": m["joint"], "q0": q0, "target": target})
        return {"list": out}
    if "count" not in d:
        raise _err(path, "moves", "give 'count' (moves drawn within the bands) or 'list'")
    joints = d.get("joints", list(desc.passive_joint_names[:2]))
    if not isinstance(joints, list) or not joints or any(j not in desc.passive_joint_names for j in joints):
        raise _err(path, "moves.joints", f"{joints!r} must list passive joints of {desc.name}")
    if desc.n != 3:
        raise _err(path, "moves", f"drawn moves need a 3-link arm ({desc.name} has {desc.n}); list them instead")
    return {"count": _number(path, "moves.count", d["count"], 1, 10**6, integer=True), "joints": list(joints),
            # in degrees: the draw multiplies by DEG after it, as bench_campaign's always did (the
            # same numbers to the last bit)
            "other_deg": _band(path, "moves.other_deg", d.get("other_deg", [-120, 120]), -180, 180),
            "th_deg": _band(path, "moves.th_deg", d.get("th_deg", [12, 80]), 0, 90),
            "step_deg": _band(path, "moves.step_deg", d.get("step_deg", [3, 60]), 0, 180),
            "limit_deg": _number(path, "moves.limit_deg", d.get("limit_deg", 175), 1, 180)}


def _faults(path, d, desc) -> tuple:
    if not isinstance(d, list):
        raise _err(path, "faults", "must be a list of {name, kind, ...}")
    out, names = [], set()
    for i, f in enumerate(d):
        where = f"faults[{i}]"
        if not isinstance(f, dict) or "kind" not in f or "name" not in f:
            raise _err(path, where, "must be a mapping with 'name' and 'kind'")
        kind = f["kind"]
        if kind not in FAULT_KINDS:
            raise _err(path, f"{where}.kind", f"unknown kind {kind!r} (known: {sorted(FAULT_KINDS)})")
        if f["name"] in names:
            raise _err(path, f"{where}.name", f"{f['name']!r} is used twice")
        names.add(f["name"])
        params = FAULT_KINDS[kind]
        _keys(path, where, f, ("name", "kind", *params), ("name", "kind", *(k for k, v in params.items() if v is None)))
        out_f = {"name": str(f["name"]), "kind": kind}
        for k, default in params.items():
            v = f.get(k, default)
            if k == "joint":
                if not (v == "" and kind.startswith("encoder")) and v not in desc.passive_joint_names:
                    raise _err(path, f"{where}.joint", f"{v!r} is not a passive joint of {desc.name}")
                out_f[k] = v
            elif k == "fraction":
                out_f[k] = _number(path, f"{where}.{k}", v, 0.0, 1.0)
            elif k == "counts":
                out_f[k] = _number(path, f"{where}.{k}", v, 0.0, 1e4)
            else:
                out_f[k] = _number(path, f"{where}.{k}", v, 0.0, math.inf)
        out.append(out_f)
    return tuple(out)


def _targets(path, d, laws) -> dict:
    if not isinstance(d, dict):
        raise _err(path, "targets", "must map a law (or 'all') to its targets")
    out = {}
    for group, t in d.items():
        if group != "all" and group not in laws:
            raise _err(path, "targets", f"{group!r} is neither 'all' nor a law of the spec ({list(laws)})")
        t = _keys(path, f"targets.{group}", t, TARGETS)
        checked = {}
        for k, v in t.items():
            where = f"targets.{group}.{k}"
            if k in ("setpoint_within_limit", "safe", "arrived"):
                if v is not True:
                    raise _err(path, where, f"{v!r}: write true (or leave the target out)")
                checked[k] = True
            elif isinstance(v, dict):
                if k not in ("ratio_median", "ratio_max"):
                    raise _err(path, where, "takes one number, not one by rate")
                checked[k] = {float(_number(path, f"{where} (rate)", r, 10, 1000)): _number(path, f"{where}.{r}", x, 0)
                              for r, x in v.items()}
            else:
                checked[k] = _number(path, where, v, 0.0)
        out[group] = checked
    return out


# ------------------------------------------------------------------------------------ tasks
def task_key(task: dict) -> str:
    """A task's key: 16 hex digits of the SHA-256 of its inputs (canonical JSON)."""
    text = json.dumps({k: v for k, v in task.items() if k != "key"}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def draw_moves(desc, spec_moves: dict, plant: dict, n: int, seed: int) -> list[dict]:
    """``n`` seeded moves within the spec's bands (bench/bench_campaign.py's draw).

    Start and target in one band of the law's coordinate ``th = angle + offset`` (``th`` band
    away from a gravity-free direction and a band boundary), a step within ``step``, the other
    passive joint within ``other``; each move's friction scale, relative model error of A and
    alpha, encoder noise and plant seed drawn from the same generator, in that order.
    """
    rng = np.random.default_rng(seed)
    joints = spec_moves["joints"]
    o, th, st, lim = spec_moves["other_deg"], spec_moves["th_deg"], spec_moves["step_deg"], spec_moves["limit_deg"]
    moves, tries = [], 0
    while len(moves) < n:
        tries += 1
        if tries > 1000 * n:       # bands no move fits (a step longer than the band allows)
            raise SpecError(f"moves: {len(moves)} of {n} moves drawn within the bands in {tries - 1} tries; "
                            "widen th_deg, step_deg or limit_deg")
        joint = joints[len(moves) % len(joints)]
        other = rng.uniform(*o) * DEG
        i = desc.joint_index(joint) - 1
        q = [other, other]
        q[i] = 0.0
        off = reduced_parameters(desc, q, joint).offset
        band = rng.choice([-1.0, 1.0])
        m = rng.integers(-1, 1) * math.pi
        th0 = band * rng.uniform(*th) * DEG + m
        thf = band * rng.uniform(*th) * DEG + m
        if not st[0] * DEG <= abs(thf - th0) <= st[1] * DEG:
            continue
        start, target = th0 - off, thf - off
        if not (-lim * DEG < start < lim * DEG and -lim * DEG < target < lim * DEG):
            continue
        q[i] = start
        moves.append({"joint": joint, "q0": [float(x) for x in q], "target": float(target),
                      **_draw_plant(rng, plant)})
    return moves


def _draw_plant(rng, plant: dict) -> dict:
    f, e, nz = plant["friction"], plant["model_error"], plant["noise"]
    return {"friction": float(rng.uniform(*f)), "dA": float(rng.uniform(*e)), "dalpha": float(rng.uniform(*e)),
            "noise": float(rng.uniform(*nz)), "plant_seed": int(rng.integers(1, 2**31 - 1))}


def expand(spec: Spec) -> list[dict]:
    """Every task of ``spec``, in the spec's order: seed, move, law, rate, fault.

    Each task is a dict of JSON values (radians, seconds) with its ``key``
    (:func:`task_key`); the same spec gives the same tasks and keys on any machine.
    """
    desc = load_description(spec.description)
    faults = list(spec.faults) or [None]
    tasks = []
    for seed in spec.seeds:
        if "list" in spec.moves:
            rng = np.random.default_rng(seed)
            moves = [{**m, **_draw_plant(rng, spec.plant)} for m in spec.moves["list"]]
        else:
            try:
                moves = draw_moves(desc, spec.moves, spec.plant, spec.moves["count"], seed)
            except SpecError as e:
                raise SpecError(f"{spec.path}: {e} (seed {seed})") from None
        for index, m in enumerate(moves):
            for law, runs in spec.laws.items():
                for rate in runs.rates:
                    for fault in faults:
                        perturbed = runs.plant == "perturbed"
                        t = {"campaign": spec.name, "description": spec.description, "dynamics": spec.dynamics,
                             "seed": seed, "index": index, "law": law, "rate": rate, **m,
                             "perturbed": perturbed, "mass": spec.plant["mass"] if perturbed else 0.0,
                             "com": spec.plant["com"] if perturbed else 0.0, **spec.controller,
                             "fault": fault}
                        if perturbed:      # the controller's model is the nominal description's
                            t["dA"] = t["dalpha"] = 0.0
                        t["key"] = task_key(t)
                        tasks.append(t)
    keys = [t["key"] for t in tasks]
    if len(set(keys)) != len(keys):
        raise SpecError(f"{spec.path}: two tasks are the same (a seed, move or fault listed twice?)")
    return tasks
