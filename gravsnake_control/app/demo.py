"""``make demo``: the paper's two experiments and a whole deployment, against the real nodes.

``python -m gravsnake_control.app.demo [--out DIR] [--quick] [--dynamics full,reduced] [--namespace NS]``

For each step the simulator (``sim``, fast lock-step mode), the ``controller`` and the
``sequencer`` are started as separate processes, exactly as ``ros2 run gravsnake <exe>``
starts them, on a ROS domain of their own (reserved with domain_coordinator, as the tests do,
so the demo never hears a test session or another demo), all with ``use_sim_time``. The
demo talks to them only through their ROS interfaces: the sequencer's parameter services and
its ``/sequencer/deploy_link`` and ``/sequencer/deploy`` actions. With ``--namespace NS`` the
nodes and the demo's own node are in NS (``-r __ns:=NS -r /clock:=clock``: NS/clock is the
arm's clock), and so are those names and the recorded topics (NS/joint_states, ...).

1. Experiment 1 of the paper (law (11), step; k = 12, k1 = 1.2, k2 = 0.2 s): link 2
   35 -> 50 deg with link 3 locked at 30 deg; on the full and on the reduced dynamics.
2. Experiment 2 (law (22), sigmoid; k = 5, k1 = 1, k2 = 0.2 s, tf1 = 12 s): link 2
   10 -> 70 deg with link 3 at 0 deg; full and reduced.
3. A deployment of the prototype from folded to its working configuration and back
   (full dynamics).

Each experiment starts with a fresh simulator at its initial configuration
(``initial_positions``). At the end: a table side by side with the paper, PNG figures
(:mod:`gravsnake_control.app.figures`) and an MCAP recording of the topics
(:mod:`gravsnake_control.ros.recorder`), all in one folder (default ``out/demo-<timestamp>/``
at the repository root) named on the last line. Exit code 0 only if every step succeeded.
See docs/demo.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gravsnake_control.app.phases import phase_table
from gravsnake_control.core.admission import parent_death_signal
from gravsnake_control.errors import StepFailed  # noqa: F401 - this module's errors
from gravsnake_control.ros.session import namespace_arg
from gravsnake_control.units import DEG

REPO = Path(__file__).resolve().parents[2]
LIB = Path(sys.prefix) / "lib" / "gravsnake"
STEP, SIGMOID = 1, 2                    # DeployLink.Goal.REFERENCE_*


@dataclass(frozen=True)
class Experiment:
    """One of the paper's experiments, run through the sequencer's DeployLink."""

    key: str
    title: str
    joint: str
    start_deg: tuple[float, ...]        # every passive joint at the start
    target_deg: float
    reference: int                      # STEP or SIGMOID
    duration: float                     # tf1 of the sigmoid, s
    params: dict                        # sequencer parameters (the paper's gains)
    gains_text: str
    paper: dict                         # the paper's numbers


EXPERIMENTS = (
    Experiment("exp1", "Experiment 1: law (11), step reference", "joint_2", (35.0, 30.0), 50.0, STEP, 0.0,
               dict(k=12.0, k1=1.2, k2=0.2, law="paper"), "k = 12, k1 = 1.2, k2 = 0.2 s",
               dict(final=50.5, error=0.5, tilt=1.3, time=None, time_text="not given")),
    Experiment("exp2", "Experiment 2: law (22), sigmoidal reference", "joint_2", (10.0, 0.0), 70.0, SIGMOID,
               12.0, dict(sigmoid_k=5.0, sigmoid_k1=1.0, k2=0.2, law="paper"), "k = 5, k1 = 1, k2 = 0.2 s, tf1 = 12 s",
               dict(final=69.7, error=-0.3, tilt=1.1, time=12.0, time_text="<= 12 (69.7 at 12 s)")),
)
DEPLOY_STAGES = ("working", "folded")
WING_BOX = "small_wing"
REACH_POINTS = ((0.60, 0.40), (0.50, 0.85))    # m, the small wing box's frame (docs/wing_box.md)


# ------------------------------------------------------------------------------ output
class Console:
    """Progress on stdout: a line rewritten in place on a terminal, else a line every few s."""

    def __init__(self, stream=None, period: float = 2.0):
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self.period = period
        self.t0 = time.monotonic()
        self._live = False
        self._last = -math.inf
        self._key = None

    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def say(self, text: str) -> None:
        self._end_live()
        self.stream.write(f"[{self.elapsed():6.1f} s] {text}\n")
        self.stream.flush()

    def live(self, text: str, key=None) -> None:
        now = time.monotonic()
        if self.tty:
            self.stream.write(f"\r[{self.elapsed():6.1f} s]   {text}\x1b[K")
            self._live = True
        elif key != self._key or now - self._last >= self.period:
            self.stream.write(f"[{self.elapsed():6.1f} s]   {text}\n")
            self._last, self._key = now, key
        self.stream.flush()

    def _end_live(self) -> None:
        if self._live:
            self.stream.write("\n")
            self._live = False


def _feedback_text(fb) -> str:
    if hasattr(fb, "step_count"):       # Reach
        return f"step {fb.step + 1}/{fb.step_count} {fb.joint} {fb.phase:<7} {100 * fb.fraction_done:5.1f}%"
    link = f"link {fb.link_index + 1}/{fb.link_count} " if getattr(fb, "link_count", 0) else ""
    return (f"{link}{fb.joint} {fb.phase:<7} angle {fb.angle / DEG:7.2f} deg (ref {fb.reference / DEG:7.2f}) "
            f"tilt {fb.tilt / DEG:+6.3f} deg {100 * fb.fraction_done:5.1f}%")


# ------------------------------------------------------------------------------ processes
class Stack:
    """sim + controller + sequencer, each a process started as ``ros2 run gravsnake <exe>`` does."""

    def __init__(self, logs: Path, name: str, dynamics: str, q0=None, description: str = "prototype",
                 without: tuple[str, ...] = (), sequencer: dict | None = None, namespace: str = "/"):
        common = {"use_sim_time": True, "robot_description": description}
        sim = {**common, "mode": "fast", "dynamics": dynamics}
        if q0 is not None:
            sim["initial_positions"] = [float(x) for x in q0]
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self._files = []
        logs.mkdir(parents=True, exist_ok=True)
        for exe, params in (("sim", sim), ("controller", common), ("sequencer", {**common, **(sequencer or {})})):
            if exe in without:
                continue
            args = [str(LIB / exe), "--ros-args"]
            if namespace != "/":        # the arm in its namespace, with its own clock
                args += ["-r", f"__ns:={namespace}", "-r", "/clock:=clock"]
            for k, v in params.items():
                if isinstance(v, bool):
                    v = "true" if v else "false"
                elif isinstance(v, list):
                    v = "[" + ",".join(repr(x) for x in v) + "]"
                args += ["-p", f"{k}:={v}"]
            path = logs / f"{name}-{exe}.log"
            f = open(path, "wb")
            self._files.append(f)
            self.logs[exe] = path
            # SIGTERM (the nodes' safe shutdown) when the demo dies, even by SIGKILL
            self.procs[exe] = subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT,
                                               stdin=subprocess.DEVNULL, preexec_fn=parent_death_signal,
                                               env=dict(os.environ, PYTHONUNBUFFERED="1"))

    def dead(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is not None]

    def tail(self, exe: str, lines: int = 15) -> str:
        text = self.logs[exe].read_text(errors="replace").splitlines()
        return "\n".join("      " + ln for ln in text[-lines:])

    def cpu(self) -> dict[str, float]:
        """CPU time (user + system, s) each running process has used (Linux /proc; else empty)."""
        out = {}
        tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        for name, p in self.procs.items():
            try:
                fields = Path(f"/proc/{p.pid}/stat").read_text().rsplit(")", 1)[1].split()
                out[name] = (int(fields[11]) + int(fields[12])) / tick
            except (OSError, IndexError, ValueError):
                pass
        return out

    def stop(self, timeout: float = 15.0) -> list[str]:
        """SIGINT every process; returns the problems (a non-zero exit code, a traceback)."""
        self.cpu_used = self.cpu()
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        problems = []
        deadline = time.monotonic() + timeout
        for name, p in self.procs.items():
            try:
                p.wait(max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
                problems.append(f"{name} did not stop within {timeout:g} s of SIGINT (killed)")
                continue
            if p.returncode != 0:
                problems.append(f"{name} exited with code {p.returncode} (log {self.logs[name]})")
        for f in self._files:
            f.close()
        for name, path in self.logs.items():
            if "Traceback" in path.read_text(errors="replace"):
                problems.append(f"{name} printed a traceback (log {path})")
        return problems


# ------------------------------------------------------------------------------ results
@dataclass
class MoveRow:
    """One experiment on one dynamics, for the table."""

    experiment: str
    dynamics: str
    ok: bool = False
    message: str = ""
    final: float | None = None          # deg
    error: float | None = None          # deg
    tilt: float | None = None           # largest measured |tilt|, deg
    tilt_setpoint: float | None = None  # largest |tilt setpoint|, deg
    time: float | None = None           # s from the start of the move to within tolerance for good
    wall: float = 0.0
    figure: str | None = None


@dataclass
class DeployRow:
    stage: str
    joint: str
    ok: bool
    skipped: bool
    target: float
    final: float
    error: float
    tilt: float
    elapsed: float
    move_time: float        # s, first non-zero tilt setpoint to the lock command
    minimum_time: float     # s, the bang-bang bound of the move
    message: str
    # s, the link's other phases (LinkReport; app/phases.py)
    check_time: float = math.nan
    release_time: float = math.nan
    lock_time: float = math.nan
    settle_time: float = math.nan
    verify_time: float = math.nan


@dataclass
class ReachRow:
    point: tuple
    ok: bool
    moves: int
    planned_time: float     # s, the plan's estimate
    move_time: float        # s, the passive moves' elapsed
    error_mm: float
    message: str
    search_time: float = math.nan   # s the planner took (here, from the measured arm)


@dataclass
class DemoReport:
    out: Path
    rows: list[MoveRow] = field(default_factory=list)
    deploy: list[DeployRow] = field(default_factory=list)
    deploy_messages: list[str] = field(default_factory=list)
    deploy_whole: float = 0.0    # s of simulated time, the Deploy goals from acceptance to result
    reach: list[ReachRow] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    figures: list[str] = field(default_factory=list)
    cpu: dict = field(default_factory=dict)       # step -> process -> CPU s
    mcap: str | None = None
    mcap_counts: dict = field(default_factory=dict)
    wall: float = 0.0


def _fmt(v, spec=".2f", none="-"):
    return none if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def experiment_table(report: DemoReport, dynamics: list[str]) -> str:
    """The experiments side by side with the paper, one block per experiment."""
    lines = []
    tol = _tolerance() / DEG
    for exp in EXPERIMENTS:
        rows = {r.dynamics: r for r in report.rows if r.experiment == exp.key}
        if not rows:
            continue
        lines.append(f"{exp.title}; {exp.gains_text}")
        lines.append(f"  link 2 {exp.start_deg[0]:g} -> {exp.target_deg:g} deg, link 3 locked at "
                     f"{exp.start_deg[1]:g} deg")
        cols = ["paper"] + [d for d in dynamics if d in rows]
        head = f"  {'':<34}" + "".join(f"{c:>14}" for c in cols)
        lines.append(head)
        lines.append("  " + "-" * (len(head) - 2))
        p = exp.paper

        def line(label, paper, key, spec):
            vals = [paper] + [_fmt(getattr(rows[d], key), spec) for d in cols[1:]]
            lines.append(f"  {label:<34}" + "".join(f"{v:>14}" for v in vals))

        line("final link 2 angle [deg]", _fmt(p["final"], ".1f"), "final", ".2f")
        line("error [deg]", _fmt(p["error"], "+.1f"), "error", "+.2f")
        line("largest tilt, measured [deg]", _fmt(p["tilt"], ".1f"), "tilt", ".2f")
        line("largest tilt setpoint [deg]", "-", "tilt_setpoint", ".3f")
        line(f"time to within {tol:.1f} deg [s]", p["time_text"] if p["time"] is None else "<= 12",
             "time", ".1f")
        vals = ["-"] + ["ok" if rows[d].ok else "FAILED" for d in cols[1:]]
        lines.append(f"  {'outcome':<34}" + "".join(f"{v:>14}" for v in vals))
        for d in cols[1:]:
            if not rows[d].ok:
                lines.append(f"    {d}: {rows[d].message}")
        lines.append("")
    return "\n".join(lines)


def deploy_table(report: DemoReport) -> str:
    """The deployment's moves (the sequencer's default law, ``fast``) and their time over the bound."""
    if not report.deploy and not report.deploy_messages:
        return ""
    lines = ["Deployment of the prototype (full dynamics, law fast): folded -> working -> folded",
             f"  {'stage':<9}{'joint':<9}{'target':>9}{'final':>9}{'error':>8}{'tilt':>7}{'time':>7}"
             f"{'move':>7}{'bound':>7}{'ratio':>7}  outcome",
             f"  {'':<18}{'[deg]':>9}{'[deg]':>9}{'[deg]':>8}{'[deg]':>7}{'[s]':>7}{'[s]':>7}{'[s]':>7}"]
    moved = [r for r in report.deploy if not r.skipped and math.isfinite(r.move_time)
             and math.isfinite(r.minimum_time) and r.minimum_time > 0]
    for r in report.deploy:
        out = "skipped (already there)" if r.skipped else ("ok" if r.ok else r.message)
        ratio = r.move_time / r.minimum_time if r in moved else float("nan")
        lines.append(f"  {r.stage:<9}{r.joint:<9}{r.target:9.2f}{r.final:9.2f}{r.error:+8.2f}{r.tilt:7.2f}"
                     f"{r.elapsed:7.1f}{_fmt(r.move_time, '.2f'):>7}{_fmt(r.minimum_time, '.2f'):>7}"
                     f"{_fmt(ratio, '.2f'):>7}  {out}")
    if moved:
        total, bound = sum(r.move_time for r in moved), sum(r.minimum_time for r in moved)
        lines.append(f"  all moves: {total:.2f} s of moves against {bound:.2f} s of bounds "
                     f"({total / bound:.2f}x); largest |error| {max(abs(r.error) for r in moved):.3f} deg")
        lines.append("  where the time went, s (simulated; check: from the Deploy goal or the link before):")
        lines += phase_table(report.deploy, report.deploy_whole or None, indent="    ")
    for m in report.deploy_messages:
        lines.append(f"  {m}")
    return "\n".join(lines) + "\n"


def _tolerance() -> float:
    from gravsnake_control.core.sequencer import SequencerParams
    return SequencerParams().position_tolerance


# ------------------------------------------------------------------------------ analysis
class ArmTopics(NamedTuple):
    """The arm's topics the analysis reads, resolved in the demo's namespace."""

    joint_states: str = "/joint_states"
    tilt_setpoint: str = "/tilt/setpoint"
    brakes_state: str = "/brakes/state"


def analyse_move(rec, desc, exp: Experiment, dynamics: str, t_goal: int, result, feedback=(),
                 topics: ArmTopics = ArmTopics()):
    """Turn the recorded topics of one experiment into a :class:`figures.MoveTrace` and its numbers.

    ``t = 0`` is the first non-zero tilt setpoint after the goal was sent (the controller's
    first answer in the move). The reference drawn is the one the controller reported in its
    feedback (relayed by the sequencer, about 10 Hz; ``feedback`` holds ``(log time ns, phase,
    joint, reference)``), else the step or the sigmoid (21) computed from the start.
    """
    from gravsnake_control.app.figures import MoveTrace, contributions
    from gravsnake_control.laws.law import sigmoid_reference

    js = rec.messages(topics.joint_states)
    sp = rec.messages(topics.tilt_setpoint)
    if not js:
        return None, {}
    names = list(js[-1][1].name)
    i = names.index(exp.joint)
    t_js = np.array([t for t, _ in js], dtype=np.int64)
    pos = np.array([m.position for _, m in js])
    vel = np.array([m.velocity for _, m in js])
    t_sp = np.array([t for t, _ in sp], dtype=np.int64)
    sp_p = np.array([m.position for _, m in sp]) if sp else np.zeros(0)
    sp_v = np.array([m.velocity for _, m in sp]) if sp else np.zeros(0)
    sp_a = np.array([m.acceleration for _, m in sp]) if sp else np.zeros(0)
    moving = np.nonzero((t_sp >= t_goal) & (sp_p != 0.0))[0]
    t0 = int(t_sp[moving[0]]) if moving.size else int(t_goal)
    # The brake locks again: end of the move.
    end = None
    for t, m in rec.messages(topics.brakes_state):
        if t > t0 and exp.joint in m.name and m.engaged[list(m.name).index(exp.joint)]:
            end = t
            break
    start_rows = t_js >= t0 - 500_000_000
    t = (t_js[start_rows] - t0) * 1e-9
    angle = pos[start_rows, i]
    target = exp.target_deg * DEG
    tol = _tolerance()
    after = t >= 0
    outside = np.nonzero(after & (np.abs(angle - target) > tol))[0]
    if not after.any():
        within = None
    elif outside.size == 0:
        within = 0.0
    elif outside[-1] + 1 < t.size:
        within = float(t[outside[-1] + 1])
    else:
        within = None
    window = after if end is None else after & (t <= (end - t0) * 1e-9)
    numbers = dict(tilt=float(np.max(np.abs(pos[start_rows, 0][window]))) / DEG if window.any() else None,
                   tilt_setpoint=float(np.max(np.abs(sp_p[t_sp >= t0]))) / DEG if (t_sp >= t0).any() else None,
                   time=within)
    # Contributions of (3) at the setpoint samples, with the angle of the same stamp.
    keep = t_sp >= t0 - 500_000_000
    ts = t_sp[keep]
    k = np.clip(np.searchsorted(t_js, ts), 0, t_js.size - 1)
    q_lock = pos[np.searchsorted(t_js, t0).clip(0, t_js.size - 1), [names.index(j) for j in desc.passive_joint_names]]
    c = contributions(desc, q_lock, exp.joint, pos[k, i], sp_p[keep], sp_v[keep], sp_a[keep])
    start_angle = float(pos[np.searchsorted(t_js, t0).clip(0, t_js.size - 1), i])
    fb = [(ft, r) for ft, phase, j, r in feedback if phase == "MOVE" and j == exp.joint and ft >= t0]
    if len(fb) >= 2:
        t_ref = np.array([(ft - t0) * 1e-9 for ft, _ in fb])
        ref = np.array([r for _, r in fb])
    else:
        t_ref = np.linspace(0.0, float(t[-1]) if t.size else 1.0, 400)
        if exp.reference == SIGMOID:
            ref = np.asarray(sigmoid_reference(t_ref, start_angle, target, exp.duration)[0])
        else:
            ref = np.full_like(t_ref, target)
    t_ref = np.concatenate([[t[0] if t.size else -0.5, 0.0], t_ref])
    ref = np.concatenate([[start_angle, start_angle], ref])
    link = exp.joint.replace("joint_", "link ")
    status = "succeeded" if result is not None and result.success else "FAILED"
    title = (f"{exp.title}, {dynamics} dynamics [{status}]\n{link} {exp.start_deg[0]:g} → "
             f"{exp.target_deg:g}°, link 3 locked at {exp.start_deg[1]:g}°; {exp.gains_text}")
    trace = MoveTrace(
        title=title, joint=exp.joint, t=t, angle=angle, tilt=pos[start_rows, 0], target=target,
        tolerance=tol, ref_t=t_ref, ref=ref, sp_t=(ts - t0) * 1e-9, sp_position=sp_p[keep],
        sp_velocity=sp_v[keep], sp_acceleration=sp_a[keep], gravity=c["gravity"], inertial=c["inertial"],
        centrifugal=c["centrifugal"], end_t=None if end is None else (end - t0) * 1e-9, within_t=within,
        extra=dict(velocity=vel[start_rows, i], q_lock=q_lock))
    return trace, numbers


# ------------------------------------------------------------------------------ the demo
class Demo:
    """The demo's ROS side: one node that records, sets parameters and sends goals."""

    def __init__(self, args, console: Console):
        from diagnostic_msgs.msg import DiagnosticArray
        from rcl_interfaces.msg import Log
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState

        from gravsnake_control.ros.session import RosSession
        from gravsnake_control.robot.description import load_description
        from gravsnake_control.ros.recorder import McapWriter, TopicRecorder
        from gravsnake_control.ros.ros_util import (
            BRAKES_COMMAND, BRAKES_STATE, CONTROL_QOS, JOINT_STATES, LATCHED_QOS, SEQUENCER_DEPLOY,
            SEQUENCER_DEPLOY_LINK, SEQUENCER_REACH, TILT_QOS, TILT_SETPOINT,
        )
        from gravsnake_interfaces.action import Deploy, DeployLink, Reach
        from gravsnake_interfaces.msg import Brakes, TiltSetpoint

        self.args, self.console = args, console
        self.out = Path(args.out)
        self.desc = load_description("prototype")
        self.report = DemoReport(self.out)
        self.session = RosSession("gravsnake_demo", use_sim_time=True, executor="events",
                                  namespace=args.namespace)
        arm = self.session.resolve          # the arm's names, in --namespace
        self.topics = ArmTopics(arm(JOINT_STATES), arm(TILT_SETPOINT), arm(BRAKES_STATE))
        self.writer = McapWriter(self.out / "demo.mcap", metadata={"gravsnake_demo": {
            "description": "gravsnake make demo: the paper's experiments 1 and 2 and a deployment",
            "log_time": "simulated time (the messages' own stamps; /rosout: the recorder's sim clock) "
                        "plus a per-segment offset, see the gravsnake_segment metadata records",
            "started": datetime.now().isoformat(timespec="seconds")}})
        rosout_qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        topics = [(self.topics.joint_states, JointState, CONTROL_QOS, True),
                  (self.topics.tilt_setpoint, TiltSetpoint, TILT_QOS, True),
                  (arm(BRAKES_COMMAND), Brakes, CONTROL_QOS, True),
                  (self.topics.brakes_state, Brakes, LATCHED_QOS, True),
                  ("/diagnostics", DiagnosticArray, 10, True),
                  (arm("clock"), Clock, 10, True),
                  ("/rosout", Log, rosout_qos, False)]
        self.rec = TopicRecorder(self.session.node, self.writer, topics)
        self.link_name = arm(SEQUENCER_DEPLOY_LINK)
        self.link_client = self.session.action_client(DeployLink, SEQUENCER_DEPLOY_LINK)
        self.deploy_client = self.session.action_client(Deploy, SEQUENCER_DEPLOY)
        self.reach_client = self.session.action_client(Reach, SEQUENCER_REACH)
        self.DeployLink, self.Deploy = DeployLink, Deploy
        self.segment_index = 0
        self._cpu0 = time.process_time()
        self._traces = {}           # (experiment, dynamics) -> figures.MoveTrace
        self.feedback = []

    # -------------------------------------------------------------- segments
    def _segment(self, name: str, dynamics: str, q0=None, sequencer: dict | None = None) -> Stack:
        """A fresh stack; recording offset so that this segment's log times follow the last one's."""
        self.rec.enabled = False
        self.rec.clear()
        self.feedback = []          # (log time ns, phase, joint, reference) of the sequencer's feedback
        self.rec.offset = 0 if self.rec.latest == 0 else self.rec.latest + 1_000_000_000
        self.writer.add_metadata("gravsnake_segment", {
            "index": self.segment_index, "name": name, "dynamics": dynamics,
            "log_time_offset_ns": self.rec.offset,
            "initial_positions_deg": "" if q0 is None else ", ".join(f"{x / DEG:g}" for x in q0)})
        self.segment_index += 1
        self.rec.enabled = True
        stack = Stack(self.out / "logs", name, dynamics, q0, without=tuple(self.args.without or ()),
                      sequencer=sequencer, namespace=self.args.namespace)
        try:
            self._wait_ready(stack, name)
        except BaseException:      # a stack that never came up is stopped here: no caller holds it
            stack.stop()
            raise
        return stack

    def _wait_ready(self, stack: Stack, name: str) -> None:
        s = self.session
        js, sp = self.topics.joint_states, self.topics.tilt_setpoint
        deadline = time.monotonic() + self.args.startup_timeout

        # The sequencer subscribes to joint_states only while a goal needs them (and waits for
        # them then): the controller is the listener that must be there before a goal.
        listeners = {"controller"} & set(stack.procs)

        def ready():
            # The action servers answer, joint_states flow, and the controller has subscribed
            # to them (as far as this node's discovery can tell).
            if not (self.link_client.server_is_ready() and self.deploy_client.server_is_ready()
                    and self.rec.buffers[js]):
                return False
            subs = {i.node_name for i in s.node.get_subscriptions_info_by_topic(js)}
            if not listeners <= subs:
                return False
            # The controller answers joint_states (the simulator is then in lock-step with it).
            return "controller" not in stack.procs or len(self.rec.buffers[sp]) >= 100

        while not ready():
            dead = stack.dead()
            if dead:
                raise StepFailed(f"{', '.join(dead)} exited during start-up:\n" + "\n".join(
                    stack.tail(d) for d in dead))
            if time.monotonic() > deadline:
                missing = []
                if not self.rec.buffers[js]:
                    missing.append(f"{js} (is the sim running?)")
                if not self.link_client.server_is_ready():
                    missing.append(self.link_name)
                raise StepFailed(f"not ready after {self.args.startup_timeout:g} s: no {', '.join(missing)}")
            if s.interrupted:
                raise KeyboardInterrupt
            s.spin_once(0.05)

    def _set_parameters(self, params: dict) -> None:
        refused = self.session.set_parameters("sequencer", params, timeout=10.0)
        if refused:
            raise StepFailed("the sequencer refused parameters: " + "; ".join(refused))

    def _run_goal(self, client, goal, label: str):
        from gravsnake_control.ros.session import run_goal

        def fb(f):
            self.feedback.append((self.rec.latest, f.phase, f.joint, getattr(f, "reference", math.nan)))
            self.console.live(f"{label}: {_feedback_text(f)}", key=(f.joint, f.phase))

        outcome = run_goal(self.session, client, goal, on_feedback=fb, server_timeout=10.0,
                           timeout=self.args.goal_timeout)
        if self.session.interrupted:
            raise KeyboardInterrupt
        return outcome

    def _run_goal_retrying(self, client, goal, label: str, attempts: int = 3):
        """As :meth:`_run_goal`; a goal refused before anything moved because the sequencer or
        the controller found joint_states missing or stale (start-up on a loaded machine: their
        discovery of the new simulator is slower than ours) is sent again."""
        for attempt in range(attempts):
            outcome = self._run_goal(client, goal, label)
            nothing_moved = outcome.kind == "rejected" or (
                outcome.kind == "aborted" and "RELEASE" in outcome.message)
            if not nothing_moved or "joint_states" not in outcome.message or attempt == attempts - 1:
                return outcome
            self.console.say(f"{label}: the sequencer has no joint_states yet ({outcome.message}); "
                             "sending the goal again in 1 s")
            self.session.spin_until(lambda: False, 1.0)
        return outcome

    def _finish_segment(self, stack: Stack, label: str) -> list[str]:
        # Let the last messages in (the result can overtake the final joint_states).
        self.session.spin_until(lambda: False, 0.2)
        self.rec.enabled = False
        problems = stack.stop()
        self.report.cpu[label] = {**stack.cpu_used, "demo": time.process_time() - self._cpu0}
        self._cpu0 = time.process_time()
        # Drop what the stopped nodes sent last, still queued here: served later, it would be
        # taken for the next segment's.
        self.session.spin_until(lambda: False, 0.3)
        for p in problems:
            self.fail(f"{label}: {p}")
        return problems

    def fail(self, text: str) -> None:
        self.report.failures.append(text)
        self.console.say(f"FAILED: {text}")

    # -------------------------------------------------------------- the steps
    def experiment(self, exp: Experiment, dynamics: str, number: str) -> None:
        from gravsnake_control.app import figures

        label = f"{exp.key}-{dynamics}"
        row = MoveRow(exp.key, dynamics)
        self.report.rows.append(row)
        w0 = time.monotonic()
        self.console.say(f"{number} {exp.title}, {dynamics} dynamics: link 2 {exp.start_deg[0]:g} -> "
                         f"{exp.target_deg:g} deg (link 3 at {exp.start_deg[1]:g} deg); starting sim, "
                         "controller and sequencer")
        stack = None
        result = None
        try:
            stack = self._segment(label, dynamics, [x * DEG for x in exp.start_deg])
            self._set_parameters(exp.params)
            t_goal = self.rec.buffers[self.topics.joint_states][-1][0]
            goal = self.DeployLink.Goal(joint=exp.joint, target=exp.target_deg * DEG, reference=exp.reference,
                                        duration=exp.duration)
            outcome = self._run_goal_retrying(self.link_client, goal, label)
            result = outcome.result
            row.message = outcome.message
            if result is not None:
                r = result.report
                row.final, row.error = r.final_angle / DEG, r.error / DEG
            row.ok = outcome.kind == "succeeded"
            if not row.ok:
                self.fail(f"{label}: {outcome.kind}: {outcome.message}")
        except StepFailed as e:
            row.message = str(e).splitlines()[0]
            self.fail(f"{label}: {e}")
        finally:
            if stack is not None:
                if self._finish_segment(stack, label):
                    row.ok = False
        row.wall = time.monotonic() - w0
        if stack is None or not self.rec.buffers[self.topics.joint_states]:
            return
        trace, numbers = analyse_move(self.rec, self.desc, exp, dynamics, t_goal, result, self.feedback,
                                      self.topics)
        for k, v in numbers.items():
            setattr(row, k, v)
        if trace is not None and not self.args.no_figures and trace.t.size:
            path = self.out / f"{exp.key}_{dynamics}.png"
            figures.move_figure(trace, path)
            row.figure = str(path)
            self.report.figures.append(str(path))
            self._traces[(exp.key, dynamics)] = trace
        self.console.say(f"{label}: {'ok' if row.ok else 'FAILED'}: final {_fmt(row.final)} deg, error "
                         f"{_fmt(row.error, '+.2f')} deg, largest tilt {_fmt(row.tilt_setpoint, '.3f')} deg commanded "
                         f"({_fmt(row.tilt)} measured, to one encoder count), within "
                         f"tolerance after {_fmt(row.time, '.1f', 'never')} s ({row.wall:.1f} s wall)")

    def deployment(self, number: str) -> None:
        from gravsnake_control.app import figures
        from gravsnake_control.app.figures import DeploymentTrace

        label = "deploy-full"
        self.console.say(f"{number} Deployment of the prototype, full dynamics: folded -> working -> folded")
        stack = None
        stages = []
        try:
            stack = self._segment(label, "full")
            for stage in DEPLOY_STAGES:
                stages.append((self.rec.latest, stage))
                outcome = self._run_goal_retrying(self.deploy_client, self.Deploy.Goal(configuration=stage),
                                                  f"{label} -> {stage}")
                res = outcome.result
                links = list(res.links) if res is not None else []
                # the goal's simulated time: its first link counts from the goal's acceptance
                self.report.deploy_whole += sum(r.elapsed for r in links)
                for r in links:
                    self.report.deploy.append(DeployRow(
                        stage, r.joint, r.outcome.code == 0, r.skipped, r.target / DEG, r.final_angle / DEG,
                        r.error / DEG, r.max_tilt / DEG, r.elapsed, r.move_time, r.minimum_time,
                        r.outcome.message, r.check_time, r.release_time, r.lock_time, r.settle_time,
                        r.verify_time))
                if outcome.kind != "succeeded":
                    self.report.deploy_messages.append(f"{stage}: {outcome.kind}: {outcome.message}")
                    self.fail(f"{label} -> {stage}: {outcome.kind}: {outcome.message}")
                    break
                self.console.say(f"{label}: reached '{stage}': " + ", ".join(
                    f"{j} {p / DEG:.2f} deg" for j, p in zip(res.final_joints, res.final_positions)))
        except StepFailed as e:
            self.report.deploy_messages.append(str(e).splitlines()[0])
            self.fail(f"{label}: {e}")
        finally:
            if stack is not None:
                self._finish_segment(stack, label)
        if stack is None or self.args.no_figures or not self.rec.buffers[self.topics.joint_states]:
            return
        js = self.rec.messages(self.topics.joint_states)
        sp = self.rec.messages(self.topics.tilt_setpoint)
        t0 = js[0][0]
        names = list(js[-1][1].name)
        pos = np.array([m.position for _, m in js])
        done = {st: not any(m.startswith(f"{st}:") for m in self.report.deploy_messages)
                for _, st in stages}
        trace = DeploymentTrace(
            title="Deployment of the 3-link prototype through the sequencer (full dynamics): "
                  "folded → working → folded\n" + ", ".join(
                      f"→ {st}: {'succeeded' if ok else 'FAILED'}" for st, ok in done.items()),
            t=(np.array([t for t, _ in js]) - t0) * 1e-9,
            positions={j: pos[:, names.index(j)] for j in self.desc.passive_joint_names},
            tilt=pos[:, 0], sp_t=(np.array([t for t, _ in sp]) - t0) * 1e-9,
            sp_position=np.array([m.position for _, m in sp]),
            targets={j: [float(self.desc.configuration(s)[k]) for s in DEPLOY_STAGES]
                     for k, j in enumerate(self.desc.passive_joint_names)},
            stages=[((t - t0) * 1e-9, f"→ {s}") for t, s in stages])
        path = self.out / "deployment_full.png"
        figures.deployment_figure(trace, path)
        self.report.figures.append(str(path))

    def reach(self, number: str) -> None:
        """From folded, the tool to two work points of the small wing box, then fold; a plan
        view of each reach (planned here from the measured arm, as the sequencer plans it)."""
        from gravsnake_control.app.plan_view import plan_figure
        from gravsnake_control.core.reach import ArmState, ReachPlanner
        from gravsnake_control.geometry.wing_box import AZIMUTH, ReachRefused, load_wing_box
        from gravsnake_interfaces.action import Reach

        label = "reach-full"
        self.console.say(f"{number} Reaching two work points in the wing box '{WING_BOX}' (full dynamics), "
                         "then folding")
        box = load_wing_box(WING_BOX)
        planner = ReachPlanner(self.desc, box)
        stack = None

        def arm_now():      # the newest recorded joint_states
            js = self.rec.messages(self.topics.joint_states)
            pos = dict(zip(js[-1][1].name, js[-1][1].position)) if js else {}
            if any(j not in pos for j in (AZIMUTH, *self.desc.passive_joint_names)):
                return None
            return ArmState(pos[AZIMUTH], tuple(pos[j] for j in self.desc.passive_joint_names))

        try:
            stack = self._segment(label, "full", sequencer={"wing_box": WING_BOX})
            for k, (x, y) in enumerate(REACH_POINTS, 1):
                start = arm_now()
                plan = None
                t0 = time.perf_counter()
                try:
                    plan = planner.plan(x, y, None, start) if start is not None else None
                except ReachRefused as e:
                    self.console.say(f"{label}: the planner refuses ({x}, {y}): {e}")
                searched = time.perf_counter() - t0
                outcome = self._run_goal(self.reach_client, Reach.Goal(x=x, y=y), f"{label} point {k}")
                res = outcome.result
                ok = outcome.kind == "succeeded"
                row = ReachRow((x, y), ok, len(plan.steps) if plan else 0,
                               res.planned_time if res is not None else math.nan,
                               sum(r.elapsed for r in res.links) if res is not None else math.nan,
                               res.error_mm if res is not None and len(res.tool) else math.nan,
                               outcome.message, searched)
                self.report.reach.append(row)
                if not ok:
                    self.fail(f"{label} point {k}: {outcome.kind}: {outcome.message}")
                    break
                self.console.say(f"{label}: point {k} ({x}, {y}) m reached, {row.error_mm:.2f} mm off "
                                 f"({row.moves} moves, planned {row.planned_time:.1f} s in "
                                 f"{row.search_time:.2f} s)")
                if plan is not None:
                    self.console.say(plan.summary())
                if plan is not None and not self.args.no_figures:
                    path = self.out / f"reach_{k}.png"
                    plan_figure(self.desc, box, plan, path)
                    self.report.figures.append(str(path))
            else:
                outcome = self._run_goal(self.deploy_client, self.Deploy.Goal(configuration="folded"),
                                         f"{label} -> folded")
                if outcome.kind != "succeeded":
                    self.fail(f"{label} -> folded: {outcome.kind}: {outcome.message}")
        except StepFailed as e:
            self.fail(f"{label}: {e}")
        finally:
            if stack is not None:
                self._finish_segment(stack, label)

    def model_figures(self) -> None:
        from gravsnake_control.app import figures
        from gravsnake_control.laws.law import Gains
        from gravsnake_control.robot.model import reduced_parameters

        self.console.say("figures of the model: Fig. 4 (modulating coefficients), Fig. 5 (domain of "
                         "convergence), Fig. 6 (phase portrait)")
        self.report.figures += [str(p) for p in figures.model_figures(self.desc, self.out)]
        # Fig. 5 and 6 for experiment 1 with its gains and the recorded trajectories.
        exp = EXPERIMENTS[0]
        q = [x * DEG for x in exp.start_deg]
        A, _alpha, offset = reduced_parameters(self.desc, q, exp.joint)
        g = Gains(**{k: exp.params[k] for k in ("k", "k1", "k2")})
        thf, th0 = exp.target_deg * DEG + offset, exp.start_deg[0] * DEG + offset
        trajs = []
        for dyn in ("full", "reduced"):
            tr = self._traces.get((exp.key, dyn))
            if tr is not None:
                m = tr.t >= 0
                trajs.append((f"recorded, {dyn} dynamics", tr.angle[m] + offset, tr.extra["velocity"][m]))
        p5 = self.out / "fig5_domain_experiment1.png"
        figures.domain_figure(thf, g.k1, g.k2, A / g.k, p5, start=(th0, 0.0), trajectory=trajs or None, zoom=True,
                              title=f"Experiment 1: its start lies in the domain of convergence "
                                    f"(A = {A:.1f} s⁻², k = {g.k:g})")
        p6 = self.out / "fig6_phase_portrait_experiment1.png"
        figures.phase_portrait_figure(thf, g.k1, g.k2, A / g.k, p6, trajectory=trajs or None,
                                      title="Experiment 1: phase portrait of (12) with the recorded trajectories")
        self.report.figures += [str(p5), str(p6)]

    # -------------------------------------------------------------- whole run
    def run(self) -> DemoReport:
        dyns = self.args.dynamics
        only = self.args.only or (["exp1"] if self.args.quick else ["exp1", "exp2", "deploy", "reach"])
        steps = [(e, d) for e in EXPERIMENTS if e.key in only for d in dyns]
        deploy, reach = "deploy" in only, "reach" in only
        total = len(steps) + deploy + reach
        n = 0
        for exp, dyn in steps:
            n += 1
            self.experiment(exp, dyn, f"[{n}/{total}]")
        if deploy:
            n += 1
            self.deployment(f"[{n}/{total}]")
        if reach:
            n += 1
            self.reach(f"[{n}/{total}]")
        self.rec.destroy()
        self.writer.close()
        self.report.mcap = str(self.writer.path)
        self.report.mcap_counts = dict(self.writer.counts)
        self.console.say(f"checking the recording {self.writer.path.name} (reads back with mcap_ros2)")
        from gravsnake_control.ros.recorder import verify
        problems = verify(self.writer.path, self.writer.counts, self.writer.samples, self.rec.types)
        for p in problems:
            self.fail(f"recording: {p}")
        if not self.args.no_figures:
            self.model_figures()
        return self.report

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.writer.close()
        self.session.close()


def _default_out() -> Path:
    base = REPO / "out" if os.access(REPO, os.W_OK) else Path.cwd() / "out"
    return base / f"demo-{datetime.now().strftime('%Y%m%d-%H%M%S')}"


def write_report(report: DemoReport, table: str) -> None:
    (report.out / "table.txt").write_text(table)
    data = dict(rows=[asdict(r) for r in report.rows], deploy=[asdict(r) for r in report.deploy],
                reach=[asdict(r) for r in report.reach],
                deploy_messages=report.deploy_messages, failures=report.failures, figures=report.figures,
                mcap=report.mcap, mcap_counts=report.mcap_counts, wall=report.wall, cpu=report.cpu,
                paper={e.key: e.paper for e in EXPERIMENTS})
    (report.out / "results.json").write_text(json.dumps(data, indent=2, default=str))


def reach_table(report: DemoReport) -> str:
    if not report.reach:
        return ""
    lines = [f"Reaching work points in the wing box '{WING_BOX}' (full dynamics), from folded",
             f"  {'point [m]':<14}{'moves':>6}{'search':>8}{'planned':>9}{'moves':>8}{'error':>8}  outcome",
             f"  {'':<20}{'[s]':>8}{'[s]':>9}{'[s]':>8}{'[mm]':>8}"]
    for r in report.reach:
        lines.append(f"  ({r.point[0]:.2f}, {r.point[1]:.2f}){r.moves:>8}{r.search_time:8.2f}{r.planned_time:9.1f}"
                     f"{r.move_time:8.1f}{r.error_mm:8.2f}  {'ok' if r.ok else r.message}")
    return "\n".join(lines) + "\n"


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m gravsnake_control.app.demo", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, help="output folder (default out/demo-<timestamp>/ at the repository root)")
    ap.add_argument("--quick", action="store_true", help="experiment 1 only (on each dynamics), no deployment")
    ap.add_argument("--dynamics", default="full,reduced",
                    type=lambda s: [d.strip() for d in s.split(",") if d.strip()],
                    help="comma-separated list of simulator dynamics (default full,reduced)")
    ap.add_argument("--only", type=lambda s: [x.strip() for x in s.split(",") if x.strip()],
                    help="comma-separated steps to run: exp1, exp2, deploy, reach (default all; --quick: exp1)")
    ap.add_argument("--no-figures", action="store_true", help="no PNG figures")
    ap.add_argument("--namespace", type=namespace_arg, default="/", metavar="NS",
                    help="start the arm's nodes, and talk to them, in this namespace, e.g. /arm_b "
                         "(default: the root)")
    ap.add_argument("--without", action="append", choices=("sim", "controller", "sequencer"),
                    help="do not start this node (shows how a failing step is reported)")
    ap.add_argument("--startup-timeout", type=float, default=60.0, help="s to wait for the nodes (default 60)")
    ap.add_argument("--goal-timeout", type=float, default=600.0, help="s to wait for one goal (default 600)")
    return ap


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.only and set(args.only) - {"exp1", "exp2", "deploy", "reach"}:
        print(f"error: --only takes exp1, exp2, deploy and/or reach, not {args.only}", file=sys.stderr)
        return 2
    bad = [d for d in args.dynamics if d not in ("full", "reduced")]
    if bad or not args.dynamics:
        print(f"error: --dynamics takes full and/or reduced, not {bad or 'nothing'}", file=sys.stderr)
        return 2
    args.out = Path(args.out) if args.out else _default_out()
    args.out.mkdir(parents=True, exist_ok=True)
    console = Console()
    from domain_coordinator import domain_id

    # A ROS domain of our own for the whole run; the nodes inherit it. (Entered and left by
    # hand, as test/conftest.py does: domain_coordinator's context manager swallows an
    # OSError raised inside it and tries to yield again.)
    reservation = domain_id()
    domain = reservation.__enter__()
    try:
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
        os.environ.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
        console.say(f"gravsnake demo: ROS_DOMAIN_ID={domain}, output {args.out}")
        demo = Demo(args, console)
        try:
            report = demo.run()
        except KeyboardInterrupt:
            console.say("interrupted")
            return 130
        finally:
            demo.close()
    finally:
        reservation.__exit__(None, None, None)
    report.wall = console.elapsed()
    table = experiment_table(report, args.dynamics) + "\n" + deploy_table(report) + "\n" + reach_table(report)
    write_report(report, table)
    print()
    print(table)
    print("figures:")
    for f in report.figures:
        print(f"  {Path(f).name}")
    counts = ", ".join(f"{t} {n}" for t, n in sorted(report.mcap_counts.items()))
    print(f"recording: {Path(report.mcap).name} ({counts})")
    if report.failures:
        print(f"\n{len(report.failures)} step(s) FAILED:")
        for f in report.failures:
            print(f"  - {f.splitlines()[0]}")
    print(f"\ndemo {'FAILED' if report.failures else 'done'} in {report.wall:.0f} s; output folder: {args.out}")
    return 1 if report.failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
