"""One campaign task: one lock-step closed-loop run, and its row.

:func:`run_task` is what a Dask worker runs. A task without a fault is
:func:`~gravsnake_sim.closed_loop.simulate_move`, as the tests and bench_campaign.py run a
move; a task with one runs the same :class:`~gravsnake_sim.closed_loop.ClosedLoop` (from
:func:`~gravsnake_sim.closed_loop.move_loop`) with the fault injected, then steps the plant on
until the safe state (tilt within an encoder count of 0, every brake engaged) or a deadline.
Every outcome, an exception included, is a row: a task never vanishes by raising.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import time
from functools import lru_cache

import numpy as np

from gravsnake_control.errors import GoalRejected, OutcomeCode
from gravsnake_control.laws.bound import minimum_time_of
from gravsnake_control.laws.law import Gains
from gravsnake_control.laws.lyapunov import is_certified, smallest_k
from gravsnake_control.robot.description import load_description, perturbed_description
from gravsnake_control.robot.model import reduced_parameters

from .faults import FaultLink, LINK_KINDS, plant_faults

SAFE_WAIT = 10.0      # s of plant time a fault task waits for the safe state after the move
# the input columns every row repeats (the rest are outputs)
INPUTS = ("key", "campaign", "seed", "index", "law", "rate", "joint", "target", "friction", "noise",
          "dA", "dalpha", "plant_seed", "perturbed")
RUN_COLUMNS = ("wall_s", "cpu_s", "worker")   # where and how long: the only columns that vary run to run


@lru_cache(maxsize=8)
def _description(name: str):
    return load_description(name)


@lru_cache(maxsize=256)
def _plant_description(name: str, seed: int, mass: float, com: float):
    desc = _description(name)
    return perturbed_description(desc, seed, mass, com) if mass or com else desc


def goal_gains(desc, q0, joint: str, target: float, dA: float, dalpha: float, tilt_limit: float) -> Gains:
    """A move's goal (bench_campaign.py's): law (11), k1 = 1.2, k2 = 0.2 s and the smallest k for
    0.95 of the tilt limit if the start is certified for it; else law (22), k1 = 1, k2 = 0.2 s,
    tf1 = max(4 s, 0.2 s/deg x the step). ``dA``, ``dalpha``: the controller's model errors."""
    A, alpha, off = reduced_parameters(desc, list(q0), joint)
    A, off = A * (1 + dA), off + dalpha * alpha
    i = desc.joint_index(joint)
    th0, thf = q0[i - 1] + off, target + off
    found = smallest_k(th0, thf, 1.2, 0.2, A, 0.95 * tilt_limit, 0.0)
    if found.found:
        g = Gains(max(found.k, 1.0), 1.2, 0.2)
        if is_certified(th0, 0.0, thf, g, A).certified:
            return g
    return Gains(5.0, 1.0, 0.2, max(4.0, 0.2 * abs(thf - th0) / (math.pi / 180)))


def _plant(task: dict, desc, fault):
    from gravsnake_sim.full import FullDynamics
    from gravsnake_sim.reduced import ReducedDynamics
    cls = FullDynamics if task["dynamics"] == "full" else ReducedDynamics
    return cls(desc, q0=list(task["q0"]), seed=task["plant_seed"],
               faults=plant_faults(fault, task["friction"], task["noise"]))


def _worker() -> str:
    try:
        from distributed import get_worker
        return get_worker().address
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


def inputs(task: dict) -> dict:
    """The input columns of a task's row: :data:`INPUTS`, the moving joint's ``start``, the fault's
    name and kind ("" without one)."""
    i = _description(task["description"]).joint_index(task["joint"])
    fault = task.get("fault")
    return {**{k: task[k] for k in INPUTS}, "start": float(task["q0"][i - 1]),
            "fault": fault["name"] if fault else "", "fault_kind": fault["kind"] if fault else ""}


def run_task(task: dict) -> dict:
    """Run one task (a dict of :func:`~gravsnake_sim.campaign.spec.expand`); its row.

    Returns
    -------
    dict
        The inputs (:data:`INPUTS`, ``start``, ``fault``), the outcome (``status`` 'done' or
        'error' with ``error``; ``code``, ``outcome``, ``message`` of the controller's result,
        ``rejected`` if it refused the goal),
        the measures (rad, s: ``final_error`` true, ``measured_error``, ``max_tilt`` true,
        ``max_setpoint``, ``elapsed``, ``move_time``, ``bound``, ``ratio``, ``last_motion``), a
        fault's ``safe``, ``until_safe``, ``excursion``, ``tilt_after`` and ``ended``, and
        :data:`RUN_COLUMNS`.
    """
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    # the controller core logs each interlock it trips; the row holds the message, a worker's log need not
    logging.getLogger("gravsnake.controller").setLevel(logging.CRITICAL + 1)
    desc = _description(task["description"])
    fault = task.get("fault")
    row = {**inputs(task), "status": "done", "error": ""}
    try:
        row.update(_run(task, desc, fault))
    except Exception as e:      # a bug or a bad input is the row's error: reported, not lost
        row.update(status="error", error=f"{type(e).__name__}: {e}")
    row.update(wall_s=time.perf_counter() - t_wall, cpu_s=time.process_time() - t_cpu, worker=_worker())
    return row


def _run(task: dict, desc, fault) -> dict:
    from gravsnake_sim.closed_loop import simulate_move
    plant_desc = _plant_description(task["description"], task["plant_seed"], task["mass"], task["com"])
    gains = goal_gains(desc, task["q0"], task["joint"], task["target"], task["dA"], task["dalpha"], task["tilt_limit"])
    bound = minimum_time_of(plant_desc, list(task["q0"]), task["joint"], task["target"], task["tilt_limit"])
    kw = dict(law=task["law"], tilt_limit=task["tilt_limit"], position_tolerance=task["position_tolerance"],
              auto_k=task["auto_k"], timeout=task["timeout"], js_rate=task["rate"],
              controller_desc=desc if task["perturbed"] else None)
    out = {"bound": bound}
    plant = _plant(task, plant_desc, fault)
    if fault is None:
        try:
            r = simulate_move(plant, task["joint"], task["target"], gains, model_error=(task["dA"], task["dalpha"]), **kw)
        except GoalRejected as e:
            return {**out, **_rejected(e)}
        out.update(_measures(r.result, r.true_final_error, r.max_true_tilt, r.trace, bound, r.move))
        out["last_motion"] = r.last_motion
        return out
    return {**out, **run_fault(plant, desc, task, gains, fault, kw, bound)}


def _rejected(e: GoalRejected) -> dict:
    code = int(e.code)
    return {"code": code, "outcome": OutcomeCode(code).name, "message": str(e), "success": False, "rejected": True}


def _measures(result, true_error: float, max_tilt: float, trace: dict, bound: float, move) -> dict:
    mt = result.move_time if result.success else math.nan
    sp = trace["tilt_setpoint"]
    return {"code": int(result.code), "outcome": OutcomeCode(int(result.code)).name, "message": result.message,
            "success": bool(result.success), "rejected": False, "final_error": float(true_error),
            "measured_error": float(result.final_error), "max_tilt": float(max_tilt),
            "max_setpoint": float(np.max(np.abs(sp))) if len(sp) else 0.0, "elapsed": float(result.elapsed),
            "move_time": float(mt), "ratio": float(mt / bound) if bound > 0 else math.nan,
            "breakaways": int(getattr(move, "breakaways", 0) or 0), "level": int(getattr(move, "level", 0) or 0),
            "handover": str(getattr(move, "handover_reason", "") or "")}


def run_fault(plant, desc, task: dict, gains: Gains, fault: dict, kw: dict, bound: float) -> dict:
    """A move with ``fault`` injected, then the plant stepped on to the safe state; the measures
    and how the fault ended (``until_safe`` from its onset, plant time; ``excursion`` the moving
    link's true travel from the onset to the end, rad; ``tilt_after`` the largest true tilt
    from the onset on)."""
    from gravsnake_sim.closed_loop import Trace, goal_of, move_loop, perturbed_model
    joint, idx = task["joint"], desc.joint_index(task["joint"])
    model = perturbed_model(task["dA"], task["dalpha"])
    loop = move_loop(plant, gains, model=model, **{k: v for k, v in kw.items() if k != "auto_k"})
    link = None
    if fault["kind"] in LINK_KINDS:
        enc = desc.joint_index(fault.get("joint") or joint)
        link = loop.link = FaultLink(fault, enc, desc.encoder.resolution, task["plant_seed"])
    onset = plant.t
    after = {"t": [], "angle": [], "tilt": []}      # true angle and tilt, from the move's start on

    def sample():
        q = plant.positions
        after["t"].append(plant.t)
        after["angle"].append(float(q[idx]))
        after["tilt"].append(float(q[0]))

    sample()
    out: dict = {}
    released = loop.set_brakes({joint: False}, timeout=2.0)
    result = None
    trace = Trace()
    tr = trace.arrays()
    if not released.ok:
        out.update(code=int(OutcomeCode.BRAKE_FAULT), outcome=OutcomeCode.BRAKE_FAULT.name, success=False,
                   message=f"RELEASE: {released.message}")
    else:
        if link is not None:
            link.t0 = plant.t
        t_move = plant.t
        # a stalled controller ends nothing: stop waiting at once, the plant's watchdogs act
        give_up = t_move + fault["at_s"] if fault["kind"] == "controller_stops" else math.inf
        try:
            result = loop.move(goal_of(joint, task["target"], gains, task["auto_k"]), trace, give_up=give_up)
        except GoalRejected as e:
            out.update(_rejected(e))
        tr = trace.arrays()
        after["t"] += list(tr["t"] + t_move)
        after["angle"] += list(tr["true_angle"])
        after["tilt"] += list(tr["tilt"])
        if fault["kind"] in ("samples_lost", "samples_delayed", "sensor_noise", "brake_slips"):
            onset = t_move
        elif fault["kind"] == "brake_fails_engage":     # the lock command
            moving = np.nonzero(np.abs(tr["tilt_setpoint"]))[0] if len(tr["t"]) else []
            lock = tr["t"][moving[0]] + result.move_time if result is not None and len(moving) else math.nan
            onset = t_move + lock if math.isfinite(lock) else plant.t
        elif link is not None and not math.isnan(link.onset):
            onset = link.onset
    end = plant.t
    if not released.ok and all(plant.brake_state().values()):
        onset = end           # the brake never released: the arm never left the safe state
    clears = end + fault.get("clears_after_s", math.inf)
    res = desc.encoder.resolution
    safe_at = math.nan
    while plant.t <= end + SAFE_WAIT + (0.0 if math.isinf(clears) else clears - end):
        if plant.t >= clears and plant.faults.brake_fails_engage:
            plant.faults.brake_fails_engage = set()       # the brake works again
        if abs(plant.positions[0]) <= res and all(plant.brake_state().values()):
            safe_at = plant.t
            break
        loop.step()
        sample()
    if result is not None:
        out.update(_measures(result, float(plant.positions[idx]) - task["target"],
                             float(np.max(np.abs(after["tilt"]))), tr, bound, trace.move))
    elif "code" not in out:
        out.update(code=int(OutcomeCode.NOT_READY), outcome="UNANSWERED", success=False,
                   message="the controller stopped answering: the goal has no result")
    out["final_error"] = float(plant.positions[idx]) - task["target"]
    out["max_tilt"] = float(np.max(np.abs(after["tilt"])))
    t = np.asarray(after["t"])
    sel = t >= onset - 1e-12
    angles = np.asarray(after["angle"])[sel]
    out.update(safe=not math.isnan(safe_at), until_safe=float(max(safe_at - onset, 0.0)),
               excursion=float(angles[-1] - angles[0]) if len(angles) else 0.0,
               tilt_after=float(np.max(np.abs(np.asarray(after["tilt"])[sel]))) if sel.any() else 0.0,
               ended=(f"{out['outcome']}: {out['message']}; " if out.get("message") else "")
               + ("safe" if not math.isnan(safe_at) else f"NOT safe {SAFE_WAIT:g} s after the end"))
    return out
