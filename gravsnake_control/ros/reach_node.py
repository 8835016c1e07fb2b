"""The sequencer's wing-box side: ``/sequencer/reach``, the wall check of Deploy goals and
``/wing_box/markers``.

The planning and its run are :mod:`gravsnake_control.core.reach` (no rclpy); this module only
translates: the Reach action, the ``wing_box`` and ``wall_margin`` parameters, and a
``visualization_msgs/MarkerArray`` of the box and the arm (one fixed frame, ``wing_box``: RViz
and Foxglove show it without TF).
"""

from __future__ import annotations

import math
import threading

from geometry_msgs.msg import Point
from rcl_interfaces.msg import ParameterType
from rclpy.action import ActionServer
from visualization_msgs.msg import Marker, MarkerArray

from gravsnake_control.core import reach as rc
from gravsnake_control.robot.description import DescriptionError
from gravsnake_control.errors import GoalRejected, OutcomeCode
from gravsnake_control.ros.ros_util import LATCHED_QOS, SEQUENCER_REACH, WING_BOX_MARKERS, float_param, other_param
from gravsnake_control.geometry.wing_box import (AZIMUTH, DEFAULT_MARGIN, Collision, ReachCode, ReachRefused, WingBox, check_moves,
                                        footprints, load_wing_box)
from gravsnake_interfaces.action import Reach
from gravsnake_interfaces.msg import Outcome

FRAME = "wing_box"
# ReachRefused codes -> Outcome codes: a point the arm cannot reach is a bad goal; a box the
# arm cannot enter, or a start already too close to a wall, is not a safe state to start from
REFUSAL_CODES = {ReachCode.INVALID: OutcomeCode.INVALID_GOAL, ReachCode.OUTSIDE_BOX: OutcomeCode.INVALID_GOAL,
                 ReachCode.IN_OBSTACLE: OutcomeCode.INVALID_GOAL, ReachCode.BEYOND_REACH: OutcomeCode.INVALID_GOAL,
                 ReachCode.BLOCKED: OutcomeCode.INVALID_GOAL, ReachCode.NOT_ADMISSIBLE: OutcomeCode.NOT_CERTIFIED,
                 ReachCode.DOES_NOT_FIT: OutcomeCode.NOT_SAFE, ReachCode.START_BLOCKED: OutcomeCode.NOT_SAFE}


class ReachServer:
    """Attached to the sequencer node: the Reach action and the wing box it knows."""

    def __init__(self, node):
        self.node = node
        other_param(node, "wing_box", "", ParameterType.PARAMETER_STRING,
                    "The wing box the arm works in: a name in config/wing_boxes/ or a YAML path; '' = "
                    "none (Deploy goals are then not checked against walls)", read_only=True)
        float_param(node, "wall_margin", DEFAULT_MARGIN, "Distance every link keeps from the box's walls and "
                    "obstacles, m", 0.0, 0.2, read_only=True)
        self.margin = node.p("wall_margin")
        self._boxes: dict[str, WingBox] = {}
        self._planners: dict[str, rc.ReachPlanner] = {}
        self.box = self.load(node.p("wing_box")) if node.p("wing_box") else None
        self._markers = node.create_publisher(MarkerArray, WING_BOX_MARKERS, LATCHED_QOS)
        if self.box is not None:      # the markers show the arm: joint_states all along
            node.watch_robot("markers", True)
            node.create_timer(0.5, self._publish_markers)
        self._server = ActionServer(node, Reach, SEQUENCER_REACH, execute_callback=self._execute,
                                    goal_callback=node._on_goal, cancel_callback=node._on_cancel)

    def load(self, name: str) -> WingBox:
        if name not in self._boxes:
            try:
                self._boxes[name] = load_wing_box(name)
            except (DescriptionError, OSError) as e:
                raise GoalRejected(OutcomeCode.INVALID_GOAL, f"wing box '{name}': {e}") from None
        return self._boxes[name]

    # ----------------------------------------------------------- Deploy goals
    def check_plans(self, plans) -> None:
        """Refuse a Deploy/DeployLink whose moves would bring a link within ``wall_margin`` of a
        wall or obstacle of the configured box (GoalRejected naming the link and the wall)."""
        if self.box is None:
            return
        n = self.node
        q = [n.positions.get(j, math.nan) for j in n.desc.passive_joint_names]
        moves = [(p.joint, p.target) for p in plans if not p.skip]
        try:
            check_moves(n.desc, self.box, q, moves, azimuth=n.positions.get(AZIMUTH, 0.0), margin=self.margin,
                        tilt_limit=n.p("tilt_limit"))
        except Collision as e:
            raise GoalRejected(OutcomeCode.NOT_SAFE, f"in wing box '{self.box.name}': {e}") from None
        except ReachRefused as e:
            raise GoalRejected(REFUSAL_CODES[e.code], f"in wing box '{self.box.name}': {e}") from None

    # ------------------------------------------------------------------ Reach
    async def _plan(self, name: str, g) -> rc.ReachPlan:
        """Plan in a worker thread (up to a few seconds of Python): the executor keeps serving
        joint_states meanwhile, polled every 20 ms."""
        n = self.node
        box = self.load(name)
        if name not in self._planners:
            self._planners[name] = rc.ReachPlanner(n.desc, box, params=n.params(), margin=self.margin)
        planner = self._planners[name]
        await n._configuration()
        start = rc.measured_state(n.desc, n_snapshot(n))
        if start is None:
            raise GoalRejected(OutcomeCode.NOT_READY, f"joint_states lack '{AZIMUTH}' or a passive joint")
        answer: dict = {}

        def work():
            try:
                answer["plan"] = planner.plan(g.x, g.y, g.heading if g.use_heading else None, start)
            except Exception as e:  # noqa: BLE001 - handed to the goal below
                answer["error"] = e

        worker = threading.Thread(target=work, name="reach-planner", daemon=True)
        worker.start()
        while worker.is_alive():
            await n.sleep(0.02)
        err = answer.get("error")
        if isinstance(err, ReachRefused):
            raise GoalRejected(REFUSAL_CODES[err.code], f"reach ({g.x:.3f}, {g.y:.3f}) m in '{name}': {err}")
        if err is not None:
            raise err
        return answer["plan"]

    async def _execute(self, goal_handle) -> Reach.Result:
        from gravsnake_control.ros.robot_port import RosPort

        n, g = self.node, goal_handle.request
        result = Reach.Result()
        name = g.wing_box or n.p("wing_box")
        try:
            if not name:
                raise GoalRejected(OutcomeCode.INVALID_GOAL, "no wing box: give one in the goal or set the sequencer's "
                                   "'wing_box' parameter")
            if g.law and g.law not in ("paper", "precise", "fast"):
                raise GoalRejected(OutcomeCode.INVALID_GOAL, f"law '{g.law}' must be '', 'paper', 'precise' or 'fast'")
            plan = await self._plan(name, g)
            result.planned_time = float(plan.total_time)
            lines = plan.summary().splitlines()[1:]
            n.get_logger().info(plan.summary())
            await n._controller_ready()
            state = {"step": 0, "joint": "", "done": 0.0}
            times = [s.time for s in plan.steps]
            total = max(sum(times), 1e-9)

            def send(phase: str, fraction_of_step: float = 0.0) -> None:
                i = state["step"]
                fb = Reach.Feedback(plan=lines, step=i, step_count=len(plan.steps), joint=state["joint"],
                                    phase=phase)
                done = sum(times[:i]) + fraction_of_step * times[i] if plan.steps else 0.0
                state["done"] = max(state["done"], done)     # monotone
                fb.fraction_done = min(1.0, state["done"] / total)
                fb.time_left = max(0.0, total - state["done"])
                goal_handle.publish_feedback(fb)

            def link_feedback(phase, joint, angle, reference, tilt, fraction, time_left, retries=0):
                send(phase.value, fraction)

            def on_step(i, step):
                state["step"], state["joint"] = i, step.joint
                send("TURN" if step.joint == AZIMUTH else "CHECK")

            port = n._port = RosPort(n, goal_handle, link_feedback)
            out = await rc.execute(port, n.desc, self.load(name), plan, n.params(), law=g.law,
                                   on_step=on_step, margin=self.margin)
            result.success = out.success
            result.outcome = Outcome(code=int(out.code), message=out.message)
            result.links = [n._report(o) for o in out.links]
            if out.tool is not None:
                result.tool = [float(v) for v in out.tool]
                result.error_mm = float(out.error * 1000.0)
            if out.success:
                state["done"] = total
                send("DONE", 1.0)
                n.get_logger().info(f"reach: {out.message}")
            else:
                n.get_logger().error(f"reach: {out.message}")
            n._finish(goal_handle, out.success, out.code)
        except GoalRejected as e:
            n.get_logger().warn(f"reach goal refused: {e}")
            result.success, result.outcome = False, Outcome(code=int(e.code), message=str(e))
            goal_handle.abort()
        except Exception as e:  # noqa: BLE001 - never leave a goal unanswered
            n.get_logger().error(f"reach failed: {type(e).__name__}: {e}")
            result.success = False
            result.outcome = Outcome(code=OutcomeCode.INTERNAL_ERROR, message=f"{type(e).__name__}: {e}")
            goal_handle.abort()
        finally:
            n.goal_ended()
            result.azimuth = float(n.positions.get(AZIMUTH, math.nan))
            result.final_joints = n.desc.passive_joint_names
            result.final_positions = [float(n.positions.get(j, math.nan)) for j in result.final_joints]
        return result

    # ---------------------------------------------------------------- markers
    def _publish_markers(self) -> None:
        n = self.node
        box = self.box
        stamp = n.get_clock().now().to_msg()
        out = MarkerArray()

        def outline(ns: str, i: int, pts, rgba, width=0.004) -> None:
            m = Marker(ns=ns, id=i, type=Marker.LINE_STRIP, action=Marker.ADD)
            m.header.frame_id, m.header.stamp = FRAME, stamp
            m.scale.x = width
            m.color.r, m.color.g, m.color.b, m.color.a = rgba
            m.pose.orientation.w = 1.0
            m.points = [Point(x=float(x), y=float(y), z=0.0) for x, y in [*pts, pts[0]]]
            out.markers.append(m)

        outline("box", 0, ((0.0, 0.0), (box.length, 0.0), (box.length, box.depth), (0.0, box.depth)),
                (0.6, 0.6, 0.6, 1.0))
        y0, y1 = box.porthole_y - box.porthole_width / 2, box.porthole_y + box.porthole_width / 2
        outline("porthole", 0, ((-box.wall_thickness, y0), (0.0, y0), (0.0, y1), (-box.wall_thickness, y1)),
                (0.2, 0.8, 0.3, 1.0))
        for i, ob in enumerate(box.obstacles):
            outline("obstacles", i, ob.footprint.vertices, (0.9, 0.3, 0.2, 1.0))
        q = [n.positions.get(j) for j in n.desc.passive_joint_names]
        if None not in q and AZIMUTH in n.positions:
            for i, poly in enumerate(footprints(n.desc, box, n.positions[AZIMUTH], q)):
                outline("arm", i, poly.vertices, (0.2, 0.5, 0.9, 1.0), 0.006)
        self._markers.publish(out)


def n_snapshot(node):
    """The sequencer's latest snapshot (positions include the azimuth)."""
    from gravsnake_control.ros.robot_port import RosPort
    return RosPort(node, None, None).snapshot()
