"""Benchmark of the controller node (a printed report; exit 1 if a target is missed; not a test).

    .venv/bin/python bench/bench_controller.py [--duration 60] [--memory-minutes 10] [--quick]

(a) compute per joint_states message on the controller's callback path (parse, the move's
    update, building the two command messages), in process, publishers stubbed out, for the
    paper's LinkMove and the fast law's FastLinkMove (the sequencer's default): target median
    <= 50 us each. LinkMove with the real publishers is reported too.
(b) round trip joint_states -> /tilt/setpoint at 1 kHz between two processes, the controller
    running moves (sigmoid goals against a reduced plant the driver integrates), against a
    bare rclpy echo node (EventsExecutor, the same QoS, the same two messages published per
    joint_states) measured in the same run: target p99 <= 1.5 x the echo's, and no message
    lost over ``--duration`` s.
(c) resident memory (VmRSS) of the controller over ``--memory-minutes`` of (b)'s traffic:
    target flat, growth after the first minute <= max(2 MiB, 2 %).

The driver publishes from its own thread, receives on an EventsExecutor thread, and times
both ends with one clock, so a latency is send -> answer received, in the driver process.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "test"))      # rostools: NodeProcess, Client

DEG = math.pi / 180


# ------------------------------------------------------------------------- (a) compute
def bench_compute(n: int) -> dict:
    import rclpy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from gravsnake_control.laws import move as mv
    from gravsnake_control.laws.fast import FastLinkMove
    from gravsnake_control.ros.controller_node import ControllerNode
    from gravsnake_control.laws.law import Gains
    from gravsnake_sim.closed_loop import run_move
    from gravsnake_sim.reduced import ReducedDynamics

    # stall_counts at its top: a replayed trace does not answer the tilt, and a dwell of 0.25 s in
    # it would end the move in the stall check's safe stop
    rclpy.init(args=["--ros-args", "-p", "move_timeout:=0.0", "-p", "stall_counts:=1000.0"])
    node = ControllerNode()
    try:
        desc = node.desc
        # a realistic sample stream: experiment 1 on the reduced plant, replayed
        res, trace = run_move(ReducedDynamics(desc, q0=[35 * DEG, 30 * DEG]), "joint_2", 50 * DEG,
                              Gains(12.0, 1.2, 0.2))
        angles, vels = trace.angle, trace.velocity
        names = desc.joint_names
        msgs, samples = [], []
        for i in range(n):
            m = JointState()
            t = i * 2_000_000
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(t, 1_000_000_000)
            m.name = names
            k = i % len(angles)
            m.position = [0.0, float(angles[k]), 30 * DEG]
            m.velocity = [0.0, float(vels[k]), 0.0]
            msgs.append(serialize_message(m))       # the subscription is raw: the node gets bytes
            samples.append((float(angles[k]), float(vels[k])))

        def fresh_move(law):
            from gravsnake_control.robot.model import reduced_parameters
            rp = reduced_parameters(desc, [35 * DEG, 30 * DEG], "joint_2")
            # tf1 long: the paper's move stays in MOVING whatever the replayed samples do (the fast
            # law's goes through its stages, and a new one starts when it ends)
            spec = mv.admit("joint_2", 35 * DEG, 50 * DEG, rp.A, rp.offset, Gains(12.0, 1.2, 0.2, 60.0),
                            1.5 * DEG, False, position_tolerance=0.5 * DEG,
                            velocity_tolerance=0.5 * DEG, settle_time=0.3)
            node.core.move = mv.LinkMove(spec) if law == "paper" else FastLinkMove(spec)
            node.core.brake_cmd["joint_2"] = False

        out = {}
        for label, stub, law in (("stubbed", True, "paper"), ("publishing", False, "paper"),
                                 ("fast", True, "fast")):
            real = node._tilt_pub.publish, node._brake_pub.publish
            if stub:
                node._tilt_pub.publish = node._brake_pub.publish = lambda msg: None
            fresh_move(law)
            cb = node._on_joint_states
            for m in msgs[:200]:            # warm up
                cb(m)
            fresh_move(law)
            times = []
            pc = time.perf_counter_ns
            for m in msgs:
                t0 = pc()
                cb(m)
                times.append(pc() - t0)
                if node.core.move is None or node.core.move.phase == "DONE":
                    fresh_move(law)
            node._tilt_pub.publish, node._brake_pub.publish = real
            times.sort()
            out[label] = {"median_us": times[len(times) // 2] / 1e3,
                          "p99_us": times[int(len(times) * 0.99)] / 1e3, "n": len(times)}
        # the law alone
        for label, law in (("update_only", "paper"), ("fast_update_only", "fast")):
            fresh_move(law)
            move = node.core.move
            t = []
            pc = time.perf_counter_ns
            for i, (x, v) in enumerate(samples):
                if move.phase == "DONE":
                    break
                t0 = pc()
                move.update(i * 0.002, x, v)
                t.append(pc() - t0)
            t.sort()
            out[label] = {"median_us": t[len(t) // 2] / 1e3, "p99_us": t[int(len(t) * 0.99)] / 1e3}
        return out
    finally:
        node.core.move = None
        node.destroy_node()
        rclpy.try_shutdown()


# -------------------------------------------------------------------- the echo node
def echo_main() -> int:
    """A bare rclpy node: joint_states in, a Brakes and a TiltSetpoint out with its stamp."""
    import signal

    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from gravsnake_control.ros.ros_util import (BRAKES_COMMAND, CONTROL_QOS, JOINT_STATES, JOINT_STATES_READER_QOS,
                                            TILT_SETPOINT, TILT_WRITER_QOS)
    from gravsnake_interfaces.msg import Brakes, TiltSetpoint

    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    stop = []
    signal.signal(signal.SIGINT, lambda *a: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    node = Node("echo")
    tilt_pub = node.create_publisher(TiltSetpoint, TILT_SETPOINT, TILT_WRITER_QOS)
    brake_pub = node.create_publisher(Brakes, BRAKES_COMMAND, CONTROL_QOS)
    names = ["joint_2", "joint_3"]

    def cb(msg):
        b = Brakes()
        b.header.stamp = msg.header.stamp
        b.name = names
        b.engaged = [True, True]
        t = TiltSetpoint()
        t.header.stamp = msg.header.stamp
        brake_pub.publish(b)
        tilt_pub.publish(t)

    node.create_subscription(JointState, JOINT_STATES, cb, JOINT_STATES_READER_QOS)   # as the controller
    ex = EventsExecutor()
    ex.add_node(node)
    while not stop:
        ex.spin_once(timeout_sec=0.05)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# ------------------------------------------------------------------------- the driver
class Driver:
    """1 kHz joint_states out (own thread), answers in (EventsExecutor thread), a reduced plant."""

    def __init__(self):
        import rclpy
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import JointState

        from gravsnake_control.robot.description import load_description
        from gravsnake_control.robot.model import reduced_parameters
        from gravsnake_control.ros.ros_util import (
            BRAKES_COMMAND, BRAKES_STATE, CONTROL_QOS, JOINT_STATES, JOINT_STATES_READER_QOS, LATCHED_QOS,
            TILT_QOS, TILT_SETPOINT,
        )
        from gravsnake_interfaces.msg import Brakes, TiltSetpoint

        self.JointState, self.Brakes = JointState, Brakes
        self.desc = load_description("prototype")
        self.q3 = 30 * DEG
        rp = reduced_parameters(self.desc, [35 * DEG, self.q3], "joint_2")
        self.A, self.offset = rp.A, rp.offset
        self.th, self.dth = 35 * DEG + self.offset, 0.0
        self.tilt = 0.0
        self.brakes = {"joint_2": True, "joint_3": True}
        self.sent: dict[int, float] = {}
        self.lat: list[float] = []
        self.answered = 0
        self.recording = False
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = Node("bench_driver", context=self.ctx)
        self.js_pub = self.node.create_publisher(JointState, JOINT_STATES, CONTROL_QOS)
        self.bs_pub = self.node.create_publisher(Brakes, BRAKES_STATE, LATCHED_QOS)
        # the measuring side keeps every answer (a hiccup here is not a loss of the node's)
        self.node.create_subscription(TiltSetpoint, TILT_SETPOINT, self._on_tilt, TILT_QOS)
        self.node.create_subscription(Brakes, BRAKES_COMMAND, self._on_brakes, JOINT_STATES_READER_QOS)
        self.ex = EventsExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._stop = threading.Event()
        self._spin = threading.Thread(target=self._spin_loop, daemon=True)
        self._spin.start()
        # as the nodes do (ros_util.run_node): no full collection walks the start-up heap
        gc.collect()
        gc.freeze()
        self._pub = None

    def _spin_loop(self):
        while not self._stop.is_set():
            try:
                self.ex.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - shutting down
                return

    def _on_tilt(self, msg):
        t = time.perf_counter()
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.tilt = msg.position
        t0 = self.sent.pop(stamp, None)
        if t0 is not None:
            self.answered += 1
            if self.recording:
                self.lat.append(t - t0)

    def _on_brakes(self, msg):
        new = dict(zip(msg.name, msg.engaged))
        if new != self.brakes:
            self.brakes = new
            self._publish_brake_state()

    def _publish_brake_state(self):
        b = self.Brakes()
        b.header.stamp = self.node.get_clock().now().to_msg()
        b.name = list(self.brakes)
        b.engaged = [bool(v) for v in self.brakes.values()]
        self.bs_pub.publish(b)

    def start(self, rate: float = 1000.0):
        self._pub_stop = threading.Event()
        self._pub = threading.Thread(target=self._publish_loop, args=(rate,), daemon=True)
        self._pub.start()

    def _publish_loop(self, rate: float):
        dt = 1.0 / rate
        names = self.desc.joint_names
        clock = self.node.get_clock()
        nxt = time.perf_counter()
        i = 0
        while not self._pub_stop.is_set():
            # the plant: reduced model (10), no friction, the released link only
            if not self.brakes.get("joint_2", True):
                self.dth += self.A * math.sin(self.th) * math.sin(self.tilt) * dt
                self.th += self.dth * dt
            else:
                self.dth = 0.0
            m = self.JointState()
            now = clock.now().nanoseconds
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(now, 1_000_000_000)
            m.name = names
            m.position = [self.tilt, self.th - self.offset, self.q3]
            m.velocity = [0.0, self.dth, 0.0]
            self.sent[now] = time.perf_counter()
            self.js_pub.publish(m)
            i += 1
            if i % 100 == 0:
                self._publish_brake_state()
            nxt += dt
            left = nxt - time.perf_counter()
            if left > 0:
                time.sleep(left)
            elif left < -0.05:        # far behind: do not burst
                nxt = time.perf_counter()

    def measure(self, seconds: float) -> dict:
        """Latency percentiles and losses over ``seconds`` of 1 kHz traffic."""
        self.sent.clear()
        self.lat = []
        self.answered = 0
        self.recording = True
        t0 = time.perf_counter()
        n_sent0 = None
        time.sleep(seconds)           # the measurement window itself (not synchronisation)
        self.recording = False
        # a little while for the last answers, then whatever is still unanswered is lost
        deadline = time.perf_counter() + 1.0
        pending_cut = time.perf_counter() - 0.2
        while time.perf_counter() < deadline:
            time.sleep(0.05)
        lost = sum(1 for t in list(self.sent.values()) if t < pending_cut and t > t0)
        lat = sorted(self.lat)
        del n_sent0
        if not lat:
            return {"n": 0, "lost": lost}
        return {"n": len(lat), "lost": lost, "p50_us": lat[len(lat) // 2] * 1e6,
                "p99_us": lat[int(len(lat) * 0.99)] * 1e6, "max_us": lat[-1] * 1e6,
                "rate_hz": len(lat) / seconds}

    def close(self):
        import rclpy
        if self._pub is not None:
            self._pub_stop.set()
            self._pub.join(2.0)
        self._stop.set()
        self._spin.join(2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def mover_main() -> int:
    """Keeps the controller moving, from its own process (so that the driver's process does the
    same work in the echo's window and in the controller's): release joint_2, sigmoid goals
    back and forth; prints a line per result."""
    import signal

    from rostools import Client

    from gravsnake_control.ros.ros_util import BRAKES_STATE, LATCHED_QOS
    from gravsnake_interfaces.action import MoveLink, SetBrakes
    from gravsnake_interfaces.msg import Brakes

    stop = []
    signal.signal(signal.SIGINT, lambda *a: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    c = Client("bench_mover")
    c.record(Brakes, BRAKES_STATE, qos=LATCHED_QOS, keep=10)
    try:
        brake_ac = c.action_client(SetBrakes, "/controller/set_brakes", 120.0)
        move_ac = c.action_client(MoveLink, "/controller/move_link", 120.0)
        targets = [45 * DEG, 38 * DEG]
        i = 0
        while not stop:
            state = c.last(BRAKES_STATE)
            if state is None or dict(zip(state.name, state.engaged)).get("joint_2", True):
                gh = c.send_goal(brake_ac, SetBrakes.Goal(name=["joint_2", "joint_3"], engaged=[False, True]))
                c.result(gh, 10.0)
            goal = MoveLink.Goal(joint="joint_2", target=targets[i % 2],
                                 reference=MoveLink.Goal.REFERENCE_SIGMOID, duration=8.0, auto_k=True)
            gh = c.send_goal(move_ac, goal)
            if not gh.accepted:
                continue
            status, res = c.result(gh, 120.0)
            print(f"result {status} {res.outcome.code}", flush=True)
            i += 1
    except Exception:  # noqa: BLE001 - stopped while waiting
        if not stop:
            raise
    finally:
        c.close()
    return 0


class Mover:
    """The mover process and the results it reports."""

    def __init__(self):
        self.proc = subprocess.Popen([sys.executable, __file__, "--mover-node"], text=True,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        self.results = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            if line.startswith("result "):
                _, status, code = line.split()
                self.results.append((int(status), int(code), ""))

    def stop(self):
        self.proc.send_signal(2)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


def bench_round_trip(duration: float, memory_minutes: float) -> dict:
    from rostools import NodeProcess, wait_until

    out = {}
    driver = Driver()
    driver.start()
    mover = Mover()       # idle (no controller yet) during the echo's window
    try:
        # the echo baseline
        echo = subprocess.Popen([sys.executable, __file__, "--echo-node"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait_until(lambda: driver.answered > 100, 30.0, "the echo node answering")
            out["echo"] = driver.measure(duration)
        finally:
            echo.send_signal(2)
            echo.wait(10)
        # the controller, moving
        # joint_state_timeout relaxed: the driver itself hiccups on a shared machine, and a stale
        # abort would end the move under measurement (the safety path is tested elsewhere)
        # every sample answered, to time each answer (in real time a tilt the drive's extrapolation
        # meets is not sent again)
        ctl = NodeProcess("controller", {"move_timeout": 0.0, "joint_state_timeout": 0.5,
                                         "answer_every_sample": True}, name="bench-controller")
        try:
            n0 = driver.answered
            wait_until(lambda: driver.answered > n0 + 100, 30.0, "the controller answering")
            wait_until(lambda: not driver.brakes.get("joint_2", True), 30.0, "joint_2 released")
            out["controller"] = driver.measure(duration)
            out["moves"] = len(mover.results)
            # memory over the same traffic
            samples = []
            t_end = time.monotonic() + memory_minutes * 60.0
            period = min(10.0, max(1.0, memory_minutes * 60.0 / 30))
            while True:
                samples.append((time.monotonic(), rss_kib(ctl.proc.pid)))
                if time.monotonic() >= t_end:
                    break
                time.sleep(min(period, max(0.0, t_end - time.monotonic())))   # sampling period
            out["rss"] = samples
            out["moves_total"] = len(mover.results)
            out["move_outcomes"] = sorted({code for _, code, _ in mover.results})
            out["ctl_alive"] = ctl.alive()
        finally:
            mover.stop()
            out["ctl_exit"] = ctl.stop()
    finally:
        mover.stop()
        driver.close()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="round-trip window per node, s")
    ap.add_argument("--memory-minutes", type=float, default=10.0, help="memory watch, minutes")
    ap.add_argument("--quick", action="store_true", help="smoke run: 5 s windows, 0.5 min memory")
    ap.add_argument("--echo-node", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--mover-node", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--compute-only", type=int, default=0, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.echo_node:
        return echo_main()
    if a.mover_node:
        return mover_main()
    if a.compute_only:
        import json
        print(json.dumps(bench_compute(a.compute_only)))
        return 0
    if a.quick:
        a.duration, a.memory_minutes = 5.0, 0.5
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if "ROS_DOMAIN_ID" not in os.environ:
        from domain_coordinator import domain_id
        _res = domain_id()
        os.environ["ROS_DOMAIN_ID"] = str(_res.__enter__())

    ok = True
    print(f"gravsnake controller benchmark (ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}, "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f})")
    # (a) in its own process: a controller node in the driver's process would sit on the graph
    import json
    env = dict(os.environ, RCUTILS_LOGGING_SEVERITY_THRESHOLD="WARN")
    run = subprocess.run([sys.executable, __file__, "--compute-only", str(20000 if not a.quick else 3000)],
                         capture_output=True, text=True, env=env, check=True)
    comp = json.loads(run.stdout.strip().splitlines()[-1])
    s, p, u = comp["stubbed"], comp["publishing"], comp["update_only"]
    f, fu = comp["fast"], comp["fast_update_only"]
    for name, r in (("LinkMove", s), ("FastLinkMove (the default law)", f)):
        hit = r["median_us"] <= 50.0
        ok &= hit
        print(f"(a) compute per joint_states message (parse + {name}.update + messages): "
              f"median {r['median_us']:.1f} us, p99 {r['p99_us']:.1f} us  [target median <= 50 us: "
              f"{'ok' if hit else 'MISSED'}]")
    print(f"    the update alone: LinkMove median {u['median_us']:.1f} us, FastLinkMove median "
          f"{fu['median_us']:.1f} us; LinkMove with the two real publishes: "
          f"median {p['median_us']:.1f} us, p99 {p['p99_us']:.1f} us")

    rt = bench_round_trip(a.duration, a.memory_minutes)
    e, c = rt["echo"], rt["controller"]
    print(f"(b) round trip joint_states -> /tilt/setpoint at 1 kHz, {a.duration:g} s each:")
    for name, r in (("echo", e), ("controller", c)):
        print(f"    {name:10s}: n {r['n']}, {r.get('rate_hz', 0):.0f} Hz, p50 {r.get('p50_us', math.nan):.0f} us, "
              f"p99 {r.get('p99_us', math.nan):.0f} us, max {r.get('max_us', math.nan):.0f} us, lost {r['lost']}")
    ratio = c.get("p99_us", math.inf) / e.get("p99_us", math.nan)
    hit = ratio <= 1.5
    ok &= hit
    print(f"    p99 ratio controller/echo {ratio:.2f}  [target <= 1.5: {'ok' if hit else 'MISSED'}]")
    hit = c["lost"] == 0 and c["n"] > 0
    ok &= hit
    print(f"    controller messages lost: {c['lost']}  [target 0: {'ok' if hit else 'MISSED'}]; "
          f"moves during the window: {rt['moves']}")
    rss = rt["rss"]
    t0 = rss[0][0]
    warm = [r for t, r in rss if t - t0 >= min(60.0, 0.2 * a.memory_minutes * 60)] or [rss[-1][1]]
    growth = warm[-1] - warm[0]
    allowed = max(2048, 0.02 * warm[0])
    hit = growth <= allowed and rt["ctl_alive"]
    ok &= hit
    print(f"(c) controller RSS over {a.memory_minutes:g} min ({rt['moves_total']} moves, outcomes "
          f"{rt['move_outcomes']}): start {rss[0][1] / 1024:.1f} MiB, after warm-up {warm[0] / 1024:.1f} MiB, "
          f"end {rss[-1][1] / 1024:.1f} MiB, growth {growth / 1024:+.2f} MiB  [target <= "
          f"{allowed / 1024:.1f} MiB: {'ok' if hit else 'MISSED'}]")
    print(f"    controller exit code {rt['ctl_exit']}")
    ok &= rt["ctl_exit"] == 0
    print("all targets met" if ok else "TARGET MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
