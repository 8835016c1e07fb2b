"""``gravsnake``: deploy and fold the arm through the sequencer, and the Lyapunov tools.

::

    gravsnake deploy joint_2 50deg            # one link (DeployLink); angles in deg or rad
    gravsnake deploy --config working         # a named configuration (Deploy), link by link
    gravsnake fold                            # Deploy to 'folded', distal to proximal
    gravsnake identify joint_2 --config experiment_1 --output cal.yaml --load
    gravsnake reach 0.60 0.40 --png plan.png  # the tool to a point of the wing box (Reach)
    gravsnake analyze certify joint_2 35deg 50deg --locked joint_3=30deg
    gravsnake analyze level                   # l0 of Omega_l0 (default: the paper's Fig. 5)
    gravsnake analyze smallest-k joint_2 35deg 50deg --tilt-limit 1.5deg
    gravsnake analyze figures --out figs/     # Fig. 4, 5 and 6 as PNG
    gravsnake --namespace /arm_b fold         # the arm in /arm_b (the launch files' namespace:=)
    gravsnake campaign faults                 # a validation campaign on dask (docs/campaigns.md)
    gravsnake campaign --report out/campaigns/faults

``deploy``, ``fold`` and ``identify`` are action clients of the sequencer
(``/sequencer/deploy_link``, ``/sequencer/deploy``, ``/sequencer/identify``; under
``--namespace NS``, ``NS/sequencer/deploy_link``, ...): they show the
phase, angle and tilt as the goal runs and a summary at the end (``identify``: the table of A,
alpha and friction per configuration; ``--load`` then sets the file as the controller's and the
sequencer's ``calibration``). Ctrl-C cancels the goal and waits for the sequencer's safe stop (tilt 0, brakes
engaged); a second Ctrl-C leaves without waiting. The exit code tells the outcomes apart:

    0  success            3  rejected: nothing moved (the sequencer's reason is printed)
    1  no sequencer       4  aborted: failed while moving; the arm is in the safe state
    2  bad command line   5  canceled (Ctrl-C); the safe stop was confirmed

``analyze`` needs no ROS: it runs :mod:`gravsnake_control.laws.lyapunov` on the robot description
(exit 0: certified / found, 1: not).

The ROS client pieces (:class:`~gravsnake_control.ros.session.RosSession`,
:func:`~gravsnake_control.ros.session.run_goal`) are :mod:`gravsnake_control.ros.session`'s, shared
with :mod:`gravsnake_control.app.demo`.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from pathlib import Path

from gravsnake_control.app.phases import phase_table
from gravsnake_control.ros.session import (  # noqa: F401 - the command's exit codes, all of them
    EXIT_ABORTED, EXIT_CANCELED, EXIT_NO_SERVER, EXIT_OK, EXIT_REJECTED, EXIT_USAGE, GoalOutcome, RosSession,
    namespace_arg, run_goal,
)
from gravsnake_control.units import DEG, TILT_LIMIT

# An angle argument: a number with an optional unit (radians without one)
_ANGLE = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(deg|°|rad|)\s*$")


def parse_angle(text: str) -> float:
    """An angle in radians from ``'50deg'``, ``'50°'``, ``'0.87rad'`` or ``'0.87'`` (radians).

    Raises
    ------
    ValueError
        With a message naming the accepted forms.
    """
    m = _ANGLE.match(str(text))
    if not m:
        raise ValueError(f"'{text}' is not an angle: write e.g. 50deg, -3.2deg, 0.87rad or 0.87 (radians)")
    value = float(m.group(1))
    rad = value * DEG if m.group(2) in ("deg", "°") else value
    if not math.isfinite(rad):
        raise ValueError(f"'{text}' is not a finite angle")
    return rad


def _angle_arg(text: str) -> float:
    try:
        return parse_angle(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _locked_arg(text: str) -> tuple[str, float]:
    joint, sep, angle = text.partition("=")
    if not sep or not joint:
        raise argparse.ArgumentTypeError(f"'{text}' must be JOINT=ANGLE, e.g. joint_3=30deg")
    return joint.strip(), _angle_arg(angle)


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text} must be a positive number")
    return v


def _count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text} must be at least 1")
    return v


# --------------------------------------------------------------------------- deploy / fold
class Progress:
    """Prints the sequencer's feedback: one line rewritten in place on a terminal, else a line
    on every phase change and at most every ``period`` s."""

    def __init__(self, stream=None, period: float = 1.0):
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self.period = period
        self._last = (None, None)
        self._printed = -math.inf
        self._width = 0

    def line(self, fb) -> str:
        link = ""
        if getattr(fb, "link_count", 0):
            link = f"link {fb.link_index + 1}/{fb.link_count} "
        return (f"{link}{fb.joint:<8} {fb.phase:<8} angle {fb.angle / DEG:8.2f} deg  "
                f"ref {fb.reference / DEG:8.2f} deg  tilt {fb.tilt / DEG:+6.3f} deg  "
                f"{100 * fb.fraction_done:5.1f}%  ~{fb.time_left:5.1f} s left")

    def __call__(self, fb) -> None:
        key = (getattr(fb, "joint", ""), fb.phase)
        now = time.monotonic()
        if not self.tty and key == self._last and now - self._printed < self.period:
            return
        line = self.line(fb)
        if self.tty:
            pad = max(self._width - len(line), 0)
            self.stream.write("\r" + line + " " * pad)
            self._width = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
        self._last, self._printed = key, now

    def done(self) -> None:
        if self.tty and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0


def _link_line(r) -> str:
    if r.skipped:
        return f"  {r.joint:<8} skipped: already at {r.final_angle / DEG:.2f} deg (target {r.target / DEG:.2f} deg)"
    msg = r.outcome.message
    status = "ok" if r.outcome.code == 0 else (msg if msg.startswith(f"{r.phase}:") else f"{r.phase}: {msg}")
    return (f"  {r.joint:<8} target {r.target / DEG:8.2f} deg  final {r.final_angle / DEG:8.2f} deg  "
            f"error {r.error / DEG:+6.2f} deg  largest tilt {r.max_tilt / DEG:5.2f} deg  "
            f"{r.elapsed:6.1f} s  {status}")


WORDS = {"succeeded": "SUCCEEDED", "rejected": "REJECTED", "aborted": "ABORTED", "canceled": "CANCELED",
         "no_server": "ERROR"}


def print_summary(outcome: GoalOutcome, stream=None) -> None:
    stream = stream or sys.stdout
    words = WORDS
    res = outcome.result
    reports = []
    if res is not None:
        if hasattr(res, "report"):
            reports = [res.report] if res.report.joint else []
        else:
            reports = list(res.links)
    print(f"{words[outcome.kind]}: {outcome.message}" if outcome.message else words[outcome.kind], file=stream)
    if res is not None and outcome.kind != "rejected":
        for r in reports:
            print(_link_line(r), file=stream)
        table = phase_table(reports)
        if table:
            print("  where the time went, s (move: first tilt to the lock; bound: docs/fast.md):", file=stream)
            print("\n".join("  " + line for line in table), file=stream)
        if hasattr(res, "final_joints") and res.final_joints:
            print("  final: " + ", ".join(f"{j} {p / DEG:.2f} deg" for j, p in
                                          zip(res.final_joints, res.final_positions)), file=stream)
    if outcome.kind == "rejected" and res is not None:
        print(f"  (outcome code {res.outcome.code}; nothing moved)", file=stream)


def _reference(args) -> int:
    from gravsnake_interfaces.action import DeployLink
    if args.step:
        return DeployLink.Goal.REFERENCE_STEP
    if args.sigmoid or args.duration:
        return DeployLink.Goal.REFERENCE_SIGMOID
    return DeployLink.Goal.REFERENCE_AUTO


def _law(args) -> str:
    """The goal's law: --law, else the paper's for --step, --sigmoid or --duration (laws (11) and
    (22) follow that reference; the fast law follows none and the sequencer refuses it a
    sigmoid), else the sequencer's."""
    if args.law:
        return args.law
    return "paper" if args.step or args.sigmoid or args.duration else ""


def cmd_deploy(args) -> int:
    from gravsnake_control.ros.ros_util import SEQUENCER_DEPLOY, SEQUENCER_DEPLOY_LINK
    from gravsnake_interfaces.action import Deploy, DeployLink

    if args.config and args.pairs:
        print("error: give either --config NAME or JOINT ANGLE pairs, not both", file=sys.stderr)
        return EXIT_USAGE
    if not args.config and not args.pairs:
        print("error: give JOINT ANGLE (e.g. joint_2 50deg) or --config NAME", file=sys.stderr)
        return EXIT_USAGE
    pairs = []
    if args.pairs:
        if len(args.pairs) % 2:
            print("error: give JOINT ANGLE pairs, e.g. joint_2 50deg joint_3 30deg", file=sys.stderr)
            return EXIT_USAGE
        try:
            pairs = [(j, parse_angle(a)) for j, a in zip(args.pairs[::2], args.pairs[1::2])]
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return EXIT_USAGE
    common = dict(reference=_reference(args), duration=float(args.duration or 0.0),
                  tolerance=float(args.tolerance or 0.0), auto_k=bool(args.auto_k), law=_law(args))
    session = RosSession("gravsnake_cli", namespace=args.namespace)
    progress = Progress()
    try:
        if len(pairs) == 1:
            joint, target = pairs[0]
            name = session.resolve(SEQUENCER_DEPLOY_LINK)
            client = session.action_client(DeployLink, SEQUENCER_DEPLOY_LINK)
            goal = DeployLink.Goal(joint=joint, target=float(target), **common)
            what = f"{joint} to {target / DEG:.2f} deg"
        else:
            name = session.resolve(SEQUENCER_DEPLOY)
            client = session.action_client(Deploy, SEQUENCER_DEPLOY)
            goal = Deploy.Goal(**common)
            if args.config:
                goal.configuration = args.config
                what = f"configuration '{args.config}'"
            else:
                goal.joints = [j for j, _ in pairs]
                goal.targets = [float(a) for _, a in pairs]
                what = ", ".join(f"{j} to {a / DEG:.2f} deg" for j, a in pairs)
            if args.order:
                goal.order = args.order.split(",")
        print(f"deploying {what} ...", flush=True)

        def canceling():
            progress.done()
            print("Ctrl-C: canceling the goal; waiting for the safe stop (tilt 0, brakes engaged) ... "
                  "(Ctrl-C again to leave without waiting)", flush=True)

        outcome = run_goal(session, client, goal, on_feedback=progress, server_timeout=args.wait,
                           on_cancel=canceling, name=name)
        progress.done()
        print_summary(outcome)
        return outcome.exit_code
    finally:
        progress.done()
        session.close()


def cmd_fold(args) -> int:
    args.config, args.pairs = "folded", []
    return cmd_deploy(args)


# ------------------------------------------------------------------------------- identify
class IdentifyProgress(Progress):
    """Prints the Identify action's feedback."""

    def line(self, fb) -> str:
        return (f"configuration {fb.configuration_index + 1}/{fb.configuration_count} {fb.phase:<8} "
                f"move {min(fb.move_index + 1, fb.move_count)}/{fb.move_count}  angle {fb.angle / DEG:8.2f} deg  "
                f"tilt {fb.tilt / DEG:+6.3f} deg  {100 * fb.fraction_done:5.1f}%")


def identify_table(res) -> list[str]:
    """The Identify result as a table: one row per configuration, value +- standard deviation."""
    n = len(res.a)
    if not n:
        return []
    m = len(res.configurations) // n
    rows = ["  configuration (deg)     A (s^-2)           alpha (deg)       Coulomb (mN m)   "
            "viscous (mN m s)   residual (deg)"]
    for k in range(n):
        q = ", ".join(f"{x / DEG:.2f}" for x in res.configurations[k * m:(k + 1) * m])
        rows.append(f"  {q:<22}  {res.a[k]:7.3f} +- {res.a_std[k]:<6.3f}  "
                    f"{res.alpha[k] / DEG:+7.3f} +- {res.alpha_std[k] / DEG:<6.3f}  "
                    f"{res.coulomb[k] * 1e3:6.3f} +- {res.coulomb_std[k] * 1e3:<6.3f}  "
                    f"{res.viscous[k] * 1e3:6.3f} +- {res.viscous_std[k] * 1e3:<6.3f}  {res.residual[k] / DEG:.4f}")
    return rows


def cmd_identify(args) -> int:
    from gravsnake_control.ros.ros_util import SEQUENCER_IDENTIFY
    from gravsnake_interfaces.action import Identify

    configs = []
    try:
        if args.config:
            from gravsnake_control.robot.description import load_description
            desc = load_description(args.description)
            configs += [list(desc.configuration(name)) for name in args.config]
        for text in args.at or []:
            configs.append([parse_angle(a) for a in text.split(",")])
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    output = str(Path(args.output).resolve()) if args.output else ""
    goal = Identify.Goal(joint=args.joint, configurations=[float(x) for q in configs for x in q],
                         window=float(args.window or 0.0), step=float(args.step or 0.0),
                         sweeps=int(args.sweeps or 0), output=output)
    session = RosSession("gravsnake_cli", namespace=args.namespace)
    progress = IdentifyProgress()
    try:
        name = session.resolve(SEQUENCER_IDENTIFY)
        client = session.action_client(Identify, SEQUENCER_IDENTIFY)
        print(f"identifying {args.joint} at {len(configs) or 1} configuration(s) ...", flush=True)

        def canceling():
            progress.done()
            print("Ctrl-C: canceling; waiting for the safe stop (tilt 0, brakes engaged) ...", flush=True)

        outcome = run_goal(session, client, goal, on_feedback=progress, server_timeout=args.wait,
                           on_cancel=canceling, name=name)
        progress.done()
        print(f"{WORDS[outcome.kind]}: {outcome.message}")
        res = outcome.result
        if res is not None:
            print("\n".join(identify_table(res)))
            if res.output:
                print(f"  written to {res.output}")
        if outcome.kind == "succeeded" and args.load and res.output:
            for node in ("controller", "sequencer"):
                refused = session.set_parameters(node, {"calibration": res.output})
                print(f"  {node}: " + (f"not loaded: {'; '.join(refused)}" if refused else "calibration loaded"))
                if refused:
                    return EXIT_ABORTED
        return outcome.exit_code
    finally:
        progress.done()
        session.close()


def _arm_now(session: "RosSession", desc, timeout: float):
    """The azimuth and passive angles from the first joint_states within ``timeout`` s (or None)."""
    from sensor_msgs.msg import JointState

    from gravsnake_control.core.reach import ArmState
    from gravsnake_control.ros.ros_util import JOINT_STATES, JOINT_STATES_READER_QOS

    got = []
    sub = session.node.create_subscription(JointState, JOINT_STATES, got.append, JOINT_STATES_READER_QOS)
    try:
        session.spin_until(lambda: got, timeout, stop=lambda: session.interrupted)
    finally:
        session.node.destroy_subscription(sub)
    if not got:
        return None
    pos = dict(zip(got[-1].name, got[-1].position))
    if any(j not in pos for j in ("azimuth", *desc.passive_joint_names)):
        return None
    return ArmState(pos["azimuth"], tuple(pos[j] for j in desc.passive_joint_names))


def cmd_reach(args) -> int:
    """Plan (here, as the sequencer does, for the printout and the figure), send Reach, report."""

    from gravsnake_control.robot.description import load_description
    from gravsnake_control.core.reach import ReachPlanner
    from gravsnake_control.geometry.wing_box import ReachRefused, load_wing_box
    from gravsnake_control.ros.ros_util import JOINT_STATES, SEQUENCER_REACH
    from gravsnake_interfaces.action import Reach

    desc, box = load_description(args.description), load_wing_box(args.box)
    session = RosSession("gravsnake_cli", namespace=args.namespace)
    try:
        start = _arm_now(session, desc, args.wait)
        if start is None:
            print(f"error: no {session.resolve(JOINT_STATES)} with the azimuth and "
                  f"{', '.join(desc.passive_joint_names)} within {args.wait:g} s: is the robot (or the "
                  "simulator) running?", file=sys.stderr)
            return EXIT_NO_SERVER
        heading = None if args.heading is None else args.heading
        try:
            plan = ReachPlanner(desc, box).plan(args.x, args.y, heading, start)
            print(plan.summary(), flush=True)
        except ReachRefused as e:       # the sequencer refuses it too, and says so below
            plan = None
            print(f"the planner refuses: {e}", flush=True)
        name = session.resolve(SEQUENCER_REACH)
        client = session.action_client(Reach, SEQUENCER_REACH)
        goal = Reach.Goal(wing_box=args.box, x=float(args.x), y=float(args.y), law=args.law or "",
                          use_heading=heading is not None, heading=float(heading or 0.0))
        last = [None]

        def progress(fb):
            key = (fb.step, fb.phase)
            if key != last[0]:
                last[0] = key
                print(f"  step {fb.step + 1}/{fb.step_count} {fb.joint:<8} {fb.phase:<8} "
                      f"{100 * fb.fraction_done:5.1f}%  ~{fb.time_left:5.1f} s left", flush=True)

        outcome = run_goal(session, client, goal, on_feedback=progress, server_timeout=args.wait, name=name)
        print_summary(outcome)
        res = outcome.result
        if res is not None and len(res.tool) >= 2:
            print(f"  tool at ({res.tool[0]:.4f}, {res.tool[1]:.4f}) m, {res.error_mm:.2f} mm from "
                  f"({args.x:.4f}, {args.y:.4f}) m; azimuth {res.azimuth / DEG:.2f} deg")
        if args.png and plan is not None:
            from gravsnake_control.app.plan_view import plan_figure
            plan_figure(desc, box, plan, args.png)
            print(f"  plan view: {args.png}")
        return outcome.exit_code
    finally:
        session.close()


# -------------------------------------------------------------------------------- analyze
def _move_inputs(args):
    """A, offset, th0, thf of a move of ``args.joint`` from the description (or --A/--alpha)."""
    from gravsnake_control.robot.description import load_description
    from gravsnake_control.robot.model import reduced_parameters

    desc = load_description(args.description)
    if args.joint not in desc.passive_joint_names:
        raise ValueError(f"unknown joint '{args.joint}'; the passive joints are "
                         f"{', '.join(desc.passive_joint_names)}")
    q = [0.0] * (desc.n - 1)
    for joint, angle in args.locked or []:
        if joint not in desc.passive_joint_names:
            raise ValueError(f"--locked {joint}: unknown joint; the passive joints are "
                             f"{', '.join(desc.passive_joint_names)}")
        q[desc.passive_joint_names.index(joint)] = angle
    q[desc.passive_joint_names.index(args.joint)] = args.start
    A, alpha, offset = reduced_parameters(desc, q, args.joint)
    if args.A is not None:
        A = args.A
    if args.alpha is not None:
        offset = offset - alpha + args.alpha
        alpha = args.alpha
    return dict(A=A, alpha=alpha, offset=offset, th0=args.start + offset, thf=args.target + offset,
                q=q, desc=desc)


def _print(data: dict, as_json: bool, lines: list[str]) -> None:
    if as_json:
        print(json.dumps(data, indent=2, default=float))
    else:
        print("\n".join(lines))


def cmd_certify(args) -> int:
    from gravsnake_control.laws.law import Gains, GainError
    from gravsnake_control.laws.lyapunov import initial_tilt, is_certified, max_tilt_nominal

    m = _move_inputs(args)
    gains = Gains(args.k, args.k1, args.k2, args.tf1)
    try:
        gains.validate()
    except GainError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    cert = is_certified(m["th0"], 0.0, m["thf"], gains, m["A"])
    tilt0 = initial_tilt(m["th0"], m["thf"], gains)
    largest = max_tilt_nominal(m["th0"], m["thf"], gains, m["A"])
    data = dict(joint=args.joint, start=args.start, target=args.target, A=m["A"], alpha=m["alpha"],
                offset=m["offset"], th0=m["th0"], thf=m["thf"], k=gains.k, k1=gains.k1, k2=gains.k2,
                tf1=gains.tf1, B=cert.B, certified=cert.certified, V0=cert.V0, l0=cert.l0,
                in_omega=cert.in_omega, psi0=cert.psi0, band=cert.band, checked_at=cert.checked_at,
                reason=cert.reason, initial_tilt=tilt0, largest_nominal_tilt=largest)
    law_name = "law (11), step" if gains.is_step else f"law (22), sigmoid tf1 = {gains.tf1:g} s"
    lines = [
        f"move of {args.joint}: {args.start / DEG:.2f} -> {args.target / DEG:.2f} deg "
        f"({args.description}, locked: {', '.join(f'{j} {a / DEG:.2f} deg' for j, a in args.locked or []) or 'others at 0 deg'})",
        f"  reduced model (10): A = {m['A']:.4g} s^-2, alpha = {m['alpha'] / DEG:.3f} deg, "
        f"th = angle {'+' if m['offset'] >= 0 else '-'} {abs(m['offset']) / DEG:.3f} deg",
        f"  th0 = {m['th0'] / DEG:.3f} deg, thf = {m['thf'] / DEG:.3f} deg; {law_name}, "
        f"k = {gains.k:g}, k1 = {gains.k1:g}, k2 = {gains.k2:g} s, B = A/k = {cert.B:.4g} s^-2",
        f"  V0 = {cert.V0:.6g}, l0 = {cert.l0:.6g}, psi0 = {cert.psi0:.4f} rad (checked at the {cert.checked_at})",
        f"  initial tilt (20) {tilt0 / DEG:+.3f} deg; largest nominal tilt {largest / DEG:.3f} deg",
        f"{'CERTIFIED' if cert.certified else 'NOT CERTIFIED'}: {cert.reason}",
    ]
    _print(data, args.json, lines)
    if args.figures:
        from gravsnake_control.app import figures
        out = Path(args.figures)
        thf_s, th0_s = cert.thf, cert.th0
        paths = [out / "fig5_domain.png", out / "fig6_phase_portrait.png"]
        figures.domain_figure(thf_s, gains.k1, gains.k2, cert.B, paths[0],
                              start=(th0_s, 0.0) if gains.is_step else None,
                              title=f"Domain of convergence for {args.joint} "
                                    f"{args.start / DEG:.1f} -> {args.target / DEG:.1f} deg")
        figures.phase_portrait_figure(thf_s, gains.k1, gains.k2, cert.B, paths[1],
                                      title=f"Phase portrait for {args.joint} -> {args.target / DEG:.1f} deg")
        print("figures: " + ", ".join(map(str, paths)), file=sys.stderr if args.json else sys.stdout)
    return EXIT_OK if cert.certified else 1


def cmd_level(args) -> int:
    from gravsnake_control.laws.lyapunov import domain_region

    B = args.B if args.B is not None else (args.A / args.k if args.A is not None else 32.0)
    reg = domain_region(args.thf, args.k1, args.k2, B)
    data = dict(thf=args.thf, k1=args.k1, k2=args.k2, B=B, l0=reg.l0, binding=reg.binding,
                escape_th=reg.escape_th, escape_dth=reg.escape_dth)
    lines = [f"l0 = {reg.l0:.4f} for thf = {args.thf / DEG:.2f} deg, k1 = {args.k1:g}, k2 = {args.k2:g} s, "
             f"B = {B:.4g} s^-2",
             f"  Omega_l0 = the component of {{V < l0}} around [thf, 0]; it first reaches Omega's "
             f"boundary at {'|th| = 90 deg' if reg.binding == 'th' else '|psi| = pi/2'} "
             f"(th = {reg.escape_th / DEG:.1f} deg, th' = {reg.escape_dth:.3f} rad/s)"]
    _print(data, args.json, lines)
    if args.figures:
        from gravsnake_control.app import figures
        out = Path(args.figures)
        figures.domain_figure(args.thf, args.k1, args.k2, B, out / "fig5_domain.png")
        figures.phase_portrait_figure(args.thf, args.k1, args.k2, B, out / "fig6_phase_portrait.png")
        print(f"figures: {out / 'fig5_domain.png'}, {out / 'fig6_phase_portrait.png'}",
              file=sys.stderr if args.json else sys.stdout)
    return EXIT_OK


def cmd_smallest_k(args) -> int:
    from gravsnake_control.laws.lyapunov import smallest_k

    m = _move_inputs(args)
    res = smallest_k(m["th0"], m["thf"], args.k1, args.k2, m["A"], args.tilt_limit, args.tf1)
    data = dict(joint=args.joint, start=args.start, target=args.target, A=m["A"], th0=m["th0"],
                thf=m["thf"], k1=args.k1, k2=args.k2, tf1=args.tf1, tilt_limit=args.tilt_limit,
                found=res.found, k=res.k, max_tilt=res.max_tilt, reason=res.reason)
    lines = [f"smallest k for {args.joint} {args.start / DEG:.2f} -> {args.target / DEG:.2f} deg with "
             f"k1 = {args.k1:g}, k2 = {args.k2:g} s{'' if not args.tf1 else f', tf1 = {args.tf1:g} s'} and "
             f"the tilt under {args.tilt_limit / DEG:.3f} deg (A = {m['A']:.4g} s^-2):",
             (f"  k = {res.k:.4g} (largest nominal tilt {res.max_tilt / DEG:.3f} deg)" if res.found
              else f"  none: {res.reason}")]
    _print(data, args.json, lines)
    return EXIT_OK if res.found else 1


def cmd_figures(args) -> int:
    from gravsnake_control.app import figures
    from gravsnake_control.robot.description import load_description

    desc = load_description(args.description)
    out = Path(args.out)
    paths = figures.model_figures(desc, out)
    print("figures written:\n" + "\n".join(f"  {p}" for p in paths))
    return EXIT_OK


# ----------------------------------------------------------------------------------- main
# ------------------------------------------------------------------------------ campaign
def cmd_campaign(args) -> int:
    """Run a campaign spec, replay one of its tasks, or write the report of a results folder."""
    from gravsnake_sim.campaign import runner
    from gravsnake_sim.campaign.report import verdicts, write_report
    from gravsnake_sim.campaign.spec import load_spec

    if args.report:
        results = Path(args.report)
        if not (results / "results.parquet").exists():
            print(f"error: --report {results}: no campaign results there (results.parquet); run the "
                  "campaign into it first (--results)", file=sys.stderr)
            return EXIT_USAGE
        spec = load_spec(args.spec or results / "spec.yaml")
        path, ok = write_report(spec, runner.read_table(results), results, results / "report")
        print(path.read_text().split("\n![")[0])
        print(f"report: {path}")
        return EXIT_OK if ok else 1
    if not args.spec:
        print("error: campaign needs a SPEC (or --report DIR)", file=sys.stderr)
        return EXIT_USAGE
    spec = load_spec(args.spec)
    results = Path(args.results or Path("out") / "campaigns" / spec.name)
    if args.replay:
        return _replay(spec, results, args.replay)
    try:
        run = runner.run_campaign(spec, results, scheduler=args.scheduler, workers=args.workers,
                                  progress=not args.no_progress)
    except OSError as e:         # no scheduler at that address, or it went away
        print(f"error: the Dask scheduler {args.scheduler or '(embedded)'}: {e}", file=sys.stderr)
        return EXIT_NO_SERVER
    vs = verdicts(spec, runner.read_table(results))
    for v in vs:
        print(f"{'pass' if v.passed else 'FAIL'}  {v.group:14s} {v.target:24s} {v.value:10.4g}  limit {v.limit:.4g}"
              + (f"  {v.detail}" if v.detail else ""))
    print(f"campaign {spec.name}: {run.total} tasks, {run.skipped} already done, {run.executed} run "
          f"({run.errors} errors, {run.lost} lost) in {run.wall:.1f} s; table {run.table}")
    return EXIT_OK if all(v.passed for v in vs) else 1


def _replay(spec, results: Path, key: str) -> int:
    """Run one task in this process and compare its row with the stored one."""
    from gravsnake_sim.campaign import runner
    from gravsnake_sim.campaign.spec import expand
    from gravsnake_sim.campaign.task import run_task

    task = next((t for t in expand(spec) if t["key"] == key), None)
    if task is None:
        print(f"error: {spec.path} has no task {key}", file=sys.stderr)
        return EXIT_USAGE
    row = runner.comparable([run_task(task)])[0]
    for k, v in row.items():
        print(f"{k:16s} {v / DEG:+.4f} deg" if k in ("start", "target", "final_error", "measured_error", "max_tilt",
                                                    "max_setpoint", "excursion", "tilt_after") and v is not None
              else f"{k:16s} {v}")
    stored = runner.read_rows(results).get(key)
    if stored is None:
        print(f"(no stored row of {key} in {results})")
        return EXIT_OK
    diff = [k for k, v in runner.comparable([stored])[0].items() if row.get(k) != v]
    print("same as the stored row" if not diff else f"DIFFERS from the stored row in {diff}")
    return EXIT_OK if not diff else 1


def _parser() -> argparse.ArgumentParser:
    from gravsnake_control.laws.law import DEFAULT_GAINS   # (numpy and the laws: not at import)

    ap = argparse.ArgumentParser(
        prog="gravsnake", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Deploy and fold the gravity-assisted snake arm, and check moves with the "
                    "paper's Lyapunov tools. Angles: 50deg, 50°, 0.87rad or 0.87 (radians).",
        epilog="exit codes of deploy/fold/identify: 0 success, 1 no sequencer, 2 bad command line, "
               "3 rejected (nothing moved), 4 aborted (safe state), 5 canceled")
    ap.add_argument("--namespace", type=namespace_arg, default="/", metavar="NS",
                    help="the arm's namespace, e.g. /arm_b (default: the root): its sequencer's "
                         "actions are NS/sequencer/...")
    sub = ap.add_subparsers(dest="command", required=True, metavar="{deploy,fold,reach,identify,analyze,campaign}")

    def goal_options(p):
        ref = p.add_mutually_exclusive_group()
        ref.add_argument("--step", action="store_true", help="step reference, law (11) (implies --law paper)")
        ref.add_argument("--sigmoid", action="store_true", help="sigmoidal reference, law (22) (implies --law paper)")
        p.add_argument("--law", choices=("paper", "precise", "fast"), help="default: the sequencer's, "
                       "or paper with --step, --sigmoid or --duration")
        p.add_argument("--duration", type=_positive, help="tf1 of the sigmoid, s (implies --sigmoid)")
        p.add_argument("--tolerance", type=_angle_arg, help="position tolerance (default: the sequencer's)")
        p.add_argument("--auto-k", action="store_true", help="smallest k that keeps the tilt under the limit")
        p.add_argument("--wait", type=_positive, default=10.0,
                       help="seconds to wait for the sequencer (default 10)")

    d = sub.add_parser("deploy", help="move one link, several, or to a named configuration",
                       description="Move links through the sequencer: 'deploy joint_2 50deg' (one link), "
                                   "'deploy joint_2 70deg joint_3 30deg', or 'deploy --config working'.")
    d.add_argument("pairs", nargs="*", metavar="JOINT ANGLE", help="joint and target angle, repeated")
    d.add_argument("--config", help="a named configuration of the robot description (e.g. working)")
    d.add_argument("--order", help="explicit order of joints, comma separated")
    goal_options(d)
    d.set_defaults(func=cmd_deploy)

    f = sub.add_parser("fold", help="fold the arm (Deploy to 'folded', distal to proximal)")
    goal_options(f)
    f.set_defaults(func=cmd_fold, order=None)

    i = sub.add_parser("identify", help="identify a joint's A, alpha and friction; write a calibration file",
                       description="Identify the reduced model (10) plus friction of a passive joint through "
                                   "the sequencer (docs/calibration.md), at the present configuration or at "
                                   "each --config / --at, and write the calibration file.")
    i.add_argument("joint", help="the passive joint, e.g. joint_2")
    i.add_argument("--config", action="append", help="a named configuration to identify at (repeat)")
    i.add_argument("--at", action="append", metavar="ANGLES",
                   help="a configuration as comma-separated passive angles, e.g. 35deg,30deg (repeat)")
    i.add_argument("--description", default="prototype", help="for --config names (default prototype)")
    i.add_argument("--window", type=_angle_arg, help="half-width of the window (default 20deg)")
    i.add_argument("--step", type=_angle_arg, help="length of one move (default 5deg)")
    i.add_argument("--sweeps", type=int, help="walks across the window (default 1)")
    i.add_argument("--output", help="calibration file to write (default: the sequencer's 'calibration')")
    i.add_argument("--load", action="store_true",
                   help="then load the file into the controller and the sequencer (their 'calibration')")
    i.add_argument("--wait", type=_positive, default=10.0, help="seconds to wait for the sequencer (default 10)")
    i.set_defaults(func=cmd_identify)
    r = sub.add_parser("reach", help="put the tool point on a work point of the wing box (Reach)",
                       description="Plan and run a reach: 'reach 0.60 0.40' (m, the box's frame: "
                                   "docs/wing_box.md); prints the plan and writes its plan view.")
    r.add_argument("x", type=float, help="m")
    r.add_argument("y", type=float, help="m")
    r.add_argument("--heading", type=_angle_arg, help="the last link's direction in the box frame")
    r.add_argument("--box", default="small_wing", help="a name in config/wing_boxes/ or a YAML path")
    r.add_argument("--description", default="prototype", help="the robot description (as the sequencer's)")
    r.add_argument("--law", choices=("paper", "precise", "fast"), help="default: the sequencer's")
    r.add_argument("--png", help="write the plan view (box, footprints, swept regions) here")
    r.add_argument("--wait", type=_positive, default=10.0, help="seconds to wait for the robot and the sequencer")
    r.set_defaults(func=cmd_reach)

    an = sub.add_parser("analyze", help="the Lyapunov tools (no ROS needed)")
    asub = an.add_subparsers(dest="tool", required=True, metavar="{certify,level,smallest-k,figures}")

    def move_args(p):
        p.add_argument("joint", help="the moving passive joint, e.g. joint_2")
        p.add_argument("start", type=_angle_arg, help="its start angle (at rest)")
        p.add_argument("target", type=_angle_arg, help="its target angle")
        p.add_argument("--locked", type=_locked_arg, action="append", metavar="JOINT=ANGLE",
                       help="angle of a locked passive joint (repeat; others 0), e.g. joint_3=30deg")
        p.add_argument("--description", default="prototype", help="robot description (default prototype)")
        p.add_argument("--A", type=_positive, help="override A of (10), s^-2")
        p.add_argument("--alpha", type=_angle_arg, help="override alpha of (10)")
        p.add_argument("--k1", type=float, default=DEFAULT_GAINS.k1, help=f"stiffness gain (default {DEFAULT_GAINS.k1:g})")
        p.add_argument("--k2", type=float, default=DEFAULT_GAINS.k2, help=f"damping gain, s (default {DEFAULT_GAINS.k2:g})")
        p.add_argument("--tf1", type=float, default=0.0, help="sigmoid duration, s (0: step, law (11))")
        p.add_argument("--json", action="store_true", help="print the numbers as JSON")

    c = asub.add_parser("certify", help="is a move's start in the certified domain Omega_l0?")
    move_args(c)
    c.add_argument("--k", type=float, default=DEFAULT_GAINS.k, help=f"scale factor k (default {DEFAULT_GAINS.k:g})")
    c.add_argument("--figures", metavar="DIR", help="also draw Fig. 5 and Fig. 6 of this move into DIR")
    c.set_defaults(func=cmd_certify)

    lv = asub.add_parser("level", help="l0 of Omega_l0 for given gains (default: the paper's Fig. 5)")
    lv.add_argument("--thf", type=_angle_arg, default=30 * DEG, help="target th (default 30deg)")
    lv.add_argument("--k1", type=_positive, default=1.0, help="default 1")
    lv.add_argument("--k2", type=_positive, default=1.0, help="s, default 1")
    g = lv.add_mutually_exclusive_group()
    g.add_argument("--B", type=_positive, help="B = A/k, s^-2 (default 32)")
    g.add_argument("--A", type=_positive, help="A, s^-2 (with --k)")
    lv.add_argument("--k", type=_positive, default=1.0, help="k, with --A")
    lv.add_argument("--json", action="store_true")
    lv.add_argument("--figures", metavar="DIR", help="also draw Fig. 5 and Fig. 6 into DIR")
    lv.set_defaults(func=cmd_level)

    sk = asub.add_parser("smallest-k", help="the smallest k that keeps the nominal tilt under a limit")
    move_args(sk)
    sk.add_argument("--tilt-limit", type=_angle_arg, default=TILT_LIMIT, help="default 1.5deg")
    sk.set_defaults(func=cmd_smallest_k)

    cp = sub.add_parser("campaign", help="run a validation campaign (config/campaigns/*.yaml) on dask.distributed",
                        description="Run every task of a campaign spec (docs/campaigns.md) on an embedded "
                                    "LocalCluster or an existing Dask cluster, into Parquet; rerun: only "
                                    "the missing tasks. Exit 0: every target met, 1: one missed.")
    cp.add_argument("spec", nargs="?", help="a name in config/campaigns/ (bench, faults) or a YAML path")
    cp.add_argument("--results", help="results folder (default out/campaigns/<name>)")
    where = cp.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="tcp://HOST:8786", help="an existing Dask scheduler")
    where.add_argument("--workers", type=_count, help="worker processes of the embedded cluster (default: cores)")
    cp.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    cp.add_argument("--report", metavar="DIR", help="write DIR/report/ (summary.md, figures) of a results folder")
    cp.add_argument("--replay", metavar="KEY", help="run one task here and compare it with its stored row")
    cp.set_defaults(func=cmd_campaign)

    fg = asub.add_parser("figures", help="Fig. 4 (modulating coefficients), 5 (domain), 6 (phase portrait)")
    fg.add_argument("--out", default="figures", help="folder (default ./figures)")
    fg.add_argument("--description", default="prototype")
    fg.set_defaults(func=cmd_figures)
    return ap


def main(argv=None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except ValueError as e:          # bad joint names, descriptions ...
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return EXIT_CANCELED


if __name__ == "__main__":
    raise SystemExit(main())
