"""The cost of control: CPU of the controller and the sequencer against a bare subscriber
(a printed report; exit 1 if a target is missed; not a test).

    .venv/bin/python bench/bench_cpu.py [--seconds 20] [--moves 10] [--law fast] [--no-pin]

The three nodes as processes, the sim in real time at 500 Hz joint_states (no ``use_sim_time``),
and beside them a bare rclpy subscriber of the same /joint_states (its own process, the same
QoS, an ``EventsExecutor``, a callback that only counts). CPU is user + system time from
/proc of each process and its children, as a fraction of one core, over the same window:

(a) idle for ``--seconds`` (every brake engaged, tilt 0): controller <= 1.3x the bare
    subscriber, sequencer <= 0.3x;
(b) during moves (``--moves`` DeployLink goals of joint_2 between 40 and 50 deg, the
    sequencer's default law or ``--law``, the window from each MOVE feedback to the link's LOCK):
    controller <= 1.5x the bare subscriber.

The controller and the bare subscriber share the machine's last core, the sim, the sequencer
and the bench the others (``--no-pin``: where the scheduler puts them): both then wake on the
same samples with the same co-runner and caches, and the ratio does not depend on which of
them lands beside the sim in a given run.

The bench's own client records nothing during the windows: each reader of /tilt/setpoint
in another process adds some 60 us to every publish of the controller.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "test"))      # rostools: System, wait_until

DEG = math.pi / 180
TICK = os.sysconf("SC_CLK_TCK")

BARE_NAME = "bare_joint_states_subscriber"
IDLE_TARGET, MOVING_TARGET = 1.3, 1.5      # the controller's CPU / the bare subscriber's (issue 24)


def bare_subscriber():
    """The baseline node: /joint_states with the controller's QoS and a callback that only
    counts. It runs as the nodes run (:func:`gravsnake_control.ros.ros_util.run_node`: an
    ``EventsExecutor`` spun by ``spin_once`` in a loop; its ``spin()`` polls, a whole core)."""
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from gravsnake_control.ros.ros_util import JOINT_STATES, JOINT_STATES_READER_QOS

    node = Node(BARE_NAME)
    node.count = 0

    def count(_msg):
        node.count += 1

    node.create_subscription(JointState, JOINT_STATES, count, JOINT_STATES_READER_QOS)
    return node


def process_tree(pid: int):
    """``pid`` and its living descendants (the children of every thread), each with its threads:
    (pid, [tid, ...]) pairs."""
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            tids = [int(t) for t in os.listdir(f"/proc/{p}/task")]
            for tid in tids:
                with open(f"/proc/{p}/task/{tid}/children") as f:
                    todo += [int(c) for c in f.read().split()]
        except OSError:
            continue            # ended meanwhile
        yield p, tids


def cpu_seconds(pid: int) -> float:
    """User + system CPU of ``pid`` and its living descendants, s."""
    total = 0.0
    for p, _tids in process_tree(pid):
        try:
            with open(f"/proc/{p}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / TICK
    return total


def pin(pid: int, cpus: set[int]) -> None:
    """Every thread of ``pid`` and of its living descendants onto ``cpus``."""
    for _p, tids in process_tree(pid):
        for tid in tids:
            try:
                os.sched_setaffinity(tid, cpus)
            except OSError:
                continue


class Meter:
    """CPU fractions of named processes over windows of wall time."""

    def __init__(self, pids: dict[str, int]):
        self.pids = pids
        self.cpu = {n: 0.0 for n in pids}
        self.wall = 0.0
        self._t0 = self._c0 = None

    def start(self):
        self._t0, self._c0 = time.monotonic(), {n: cpu_seconds(p) for n, p in self.pids.items()}

    def stop(self):
        self.wall += time.monotonic() - self._t0
        for n, p in self.pids.items():
            self.cpu[n] += cpu_seconds(p) - self._c0[n]

    def fraction(self, name: str) -> float:
        return self.cpu[name] / self.wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--moves", type=int, default=10)
    ap.add_argument("--law", default="", help="the moves' law ('': the sequencer's default)")
    ap.add_argument("--no-pin", dest="pin", action="store_false",
                    help="leave the processes where the scheduler puts them")
    ap.add_argument("--bare", action="store_true", help="be the bare subscriber (started by the bench)")
    a = ap.parse_args()
    if a.bare:
        from gravsnake_control.ros.ros_util import run_node
        return run_node(bare_subscriber)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if "ROS_DOMAIN_ID" not in os.environ:
        from domain_coordinator import domain_id
        # the reservation is held for the whole run: a dropped one frees the id for another session
        global _RESERVATION
        _RESERVATION = domain_id()
        os.environ["ROS_DOMAIN_ID"] = str(_RESERVATION.__enter__())
    from gravsnake_interfaces.action import DeployLink
    from rostools import Client, System, wait_until

    print(f"gravsnake CPU bench (ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}): real time, 500 Hz joint_states")
    tmp = Path(tempfile.mkdtemp(prefix="gravsnake-cpu-"))
    s = bare = None
    try:
        # the sequencer idle as after watch_linger: no /joint_states reader (docs/sequencer.md)
        s = System(tmp, [40 * DEG, 30 * DEG], fast=False, sequencer_params={"watch_linger": 1.0})
        s.client.close()            # its recordings: readers of the topics measured
        s.client = Client()
        s.link = s.client.action_client(DeployLink, "/sequencer/deploy_link", timeout=30)
        print("nodes up", flush=True)
        bare = subprocess.Popen([sys.executable, __file__, "--bare"], cwd=ROOT)
        wait_until(lambda: BARE_NAME in
                   {i.node_name for i in s.client.node.get_subscriptions_info_by_topic("/joint_states")},
                   60, "the bare subscriber on the graph")
        pids = {"controller": s.proc("controller").proc.pid, "sequencer": s.proc("sequencer").proc.pid,
                "sim": s.proc("sim").proc.pid, "bare subscriber": bare.pid}
        print("bare subscriber up", flush=True)
        if a.pin and (os.cpu_count() or 1) > 1:
            # the controller and its baseline share one core, the rest of the system the others:
            # both pay the same cache and scheduling conditions, whichever core each would land on
            last = os.cpu_count() - 1
            for name in ("controller", "bare subscriber"):
                pin(pids[name], {last})
            rest = set(range(last))
            for name in ("sim", "sequencer"):
                pin(pids[name], rest)
            pin(os.getpid(), rest)
            print(f"pinned: controller and bare subscriber on cpu {last}, the rest on {sorted(rest)}")
        time.sleep(2.0)     # let start-up work (imports, discovery) end before measuring
        idle = Meter(pids)
        idle.start()
        time.sleep(a.seconds)
        idle.stop()
        moving = Meter(pids)
        for i in range(a.moves):
            fb = []
            target = 50 * DEG if i % 2 == 0 else 40 * DEG
            gh = s.client.send_goal(s.link, DeployLink.Goal(joint="joint_2", target=target, law=a.law), feedback=fb)
            assert gh.accepted
            wait_until(lambda: fb and fb[-1].phase == "MOVE" or gh.status >= 4, 60, "the move under way")
            moving.start()      # until the link locks: the controller's move
            wait_until(lambda: fb[-1].phase in ("LOCK", "VERIFY", "DONE") or gh.status >= 4, 120,
                       "the link locked")
            moving.stop()
            status, res = s.client.result(gh, 120)
            assert res.success, res.outcome.message
    finally:
        if bare is not None:
            bare.send_signal(signal.SIGINT)
            bare.wait(10)
        if s is not None:
            s.close()

    base_idle, base_move = idle.fraction("bare subscriber"), moving.fraction("bare subscriber")
    rows = [("controller, idle", idle.fraction("controller"), base_idle, IDLE_TARGET),
            ("controller, moving", moving.fraction("controller"), base_move, MOVING_TARGET),
            ("sequencer, idle", idle.fraction("sequencer"), base_idle, 0.3),
            ("sequencer, moving (not a target)", moving.fraction("sequencer"), base_move, math.inf),
            ("sim, idle (not a target)", idle.fraction("sim"), base_idle, math.inf),
            ("sim, moving (not a target)", moving.fraction("sim"), base_move, math.inf)]
    print(f"\nwindows: idle {idle.wall:.1f} s, moving {moving.wall:.1f} s ({a.moves} moves)")
    print(f"{'process':34s} {'core':>7s} {'bare':>7s} {'ratio':>7s} {'target':>7s}")
    missed = []
    for name, frac, base, target in rows:
        ratio = frac / base
        ok = ratio <= target
        print(f"{name:34s} {100 * frac:6.1f}% {100 * base:6.1f}% {ratio:7.2f} "
              f"{'' if math.isinf(target) else f'<= {target:g}':>7s} {'' if ok else 'MISSED'}")
        if not ok:
            missed.append(name)
    print(f"bench_cpu: {'all targets met' if not missed else 'MISSED: ' + ', '.join(missed)}")
    return 1 if missed else 0


if __name__ == "__main__":
    raise SystemExit(main())
