"""The reference node's goal topics: ``<ns>/goal``, ``<ns>/goal_path`` in, ``<ns>/goal_status``
out (arm_interface.wire; docs/interfaces.md "Goals"). What a goal means is decided in
reference_gen.goal_server (no ROS); this is the ROS side: bytes to GoalRequest, statuses to JSON,
the measured tip from the plant's backbone.

Every goal subscription takes raw bytes and deserializes inside a guarded callback
(arm_interface.intake.guarded), so no message, however malformed, ends the node; what cannot be
read is counted (``rejections``) and answered with nothing (there is no goal to name).
Statuses are signed with the run's document key when the node has one (the recorder keeps only
signed statuses in the bag, as it does the scenario), one JSON object per message.
"""
from __future__ import annotations

import json
import struct

from arm_interface import command_auth, intake, wire
from arm_interface.ros_wire import qos_profile
from reference_gen.goal_server import pose_request, shape_request


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * wire.NS_PER_S + int(stamp.nanosec)


class GoalTopics:
    """Goal subscriptions and the status publisher of ``node`` (a ReferenceNode).

    ``on_goal(request)`` is called with each readable goal; ``publish(status)`` sends one."""

    def __init__(self, node, namespace: str, on_goal, document_key: bytes | None,
                 duration_s: float | None):
        from geometry_msgs.msg import PoseArray, PoseStamped
        from nav_msgs.msg import Path
        from std_msgs.msg import String

        self.node, self.on_goal, self.key = node, on_goal, document_key
        self.duration_s = duration_s
        self.rejections = intake.Rejections()
        self._String, self._PoseArray = String, PoseArray
        self.status_pub = node.create_publisher(String, wire.goal_status_topic(namespace),
                                                qos_profile("goal_status"))
        node.create_subscription(PoseStamped, wire.goal_topic(namespace),
                                 self._guard(lambda data: self._on_pose(data, PoseStamped)),
                                 qos_profile("goal"), raw=True)
        node.create_subscription(Path, wire.goal_path_topic(namespace),
                                 self._guard(lambda data: self._on_path(data, Path)),
                                 qos_profile("goal_path"), raw=True)
        self.backbone_topic = wire.backbone_topic(namespace)
        self.on_tip = None
        self.wants_tip = lambda t: False
        # subscribed from the start: a subscription made when a verdict needs it matched only
        # after a fast lockstep run had passed the move's end; each sample's stamp is read from
        # its bytes and only a sample a verdict needs is deserialized
        node.create_subscription(PoseArray, self.backbone_topic, self._guard(self._on_backbone),
                                 qos_profile("backbone"), raw=True)

    def _guard(self, callback):
        return intake.guarded(callback, self._on_error)

    def _on_error(self, exc: BaseException) -> None:
        count = self.rejections.add(intake.MALFORMED)
        self.node.get_logger().warning(
            f"rejected a goal message that could not be read ({type(exc).__name__}: {exc}; "
            f"{count} so far)", throttle_duration_sec=1.0)

    def _on_pose(self, data: bytes, cls) -> None:
        from rclpy.serialization import deserialize_message

        msg = deserialize_message(data, cls)
        p, q = msg.pose.position, msg.pose.orientation
        self.on_goal(pose_request(msg.header.frame_id, _stamp_ns(msg.header.stamp),
                                  (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), self.duration_s))

    def _on_path(self, data: bytes, cls) -> None:
        from rclpy.serialization import deserialize_message

        msg = deserialize_message(data, cls)
        frame = msg.header.frame_id
        # a point stamped in another frame than the path's makes the whole goal that frame's
        other = sorted({ps.header.frame_id for ps in msg.poses} - {"", frame})
        if other:
            frame = other[0]
        points = [(ps.pose.position.x, ps.pose.position.y, ps.pose.position.z)
                  for ps in msg.poses]
        self.on_goal(shape_request(frame, _stamp_ns(msg.header.stamp), points, self.duration_s))

    def publish(self, status: dict) -> None:
        topic = self.status_pub.topic_name
        text = (json.dumps(status) if self.key is None
                else command_auth.sign_json(self.key, topic, status))
        self.status_pub.publish(self._String(data=text))
        self.node.get_logger().info(f"goal {status['goal_id']} {status['state']}"
                                    + (f": {status['reason']}" if status.get("reason") else ""))

    # -- the measured tip --------------------------------------------------------------------
    def tip_measured(self) -> bool:
        """Whether a plant (or tracker) publishes the backbone the tip is measured from."""
        return self.node.count_publishers(self.backbone_topic) > 0

    def watch_tip(self, on_tip, wants_tip) -> None:
        """Call ``on_tip(t s, position (3,) m, orientation (x, y, z, w))`` for each backbone
        sample at a time t (s) for which ``wants_tip(t)``."""
        self.on_tip, self.wants_tip = on_tip, wants_tip

    def _on_backbone(self, data: bytes) -> None:
        from rclpy.serialization import deserialize_message

        if len(data) < 12 or self.on_tip is None:
            return
        # the header stamp follows the 4-byte encapsulation (int32 sec, uint32 nanosec)
        sec, nanosec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
        if not self.wants_tip((sec * wire.NS_PER_S + nanosec) / 1e9):
            return
        msg = deserialize_message(data, self._PoseArray)
        if not msg.poses:
            return
        tip = msg.poses[-1]
        self.on_tip(_stamp_ns(msg.header.stamp) / 1e9,
                    (tip.position.x, tip.position.y, tip.position.z),
                    (tip.orientation.x, tip.orientation.y, tip.orientation.z, tip.orientation.w))


class GoalSession:
    """A goal run's goals on ``node`` (a ReferenceNode): the GoalServer, its topics, the goals
    file, the verdicts. ``params``: goals_file, goal_duration_s, goal_tolerance_m,
    goal_tolerance_deg, goal_settle_s (see the reference node's docstring)."""

    def __init__(self, node, params: dict):
        from arm_interface.config import ParameterError
        from reference_gen.goal_server import GoalServer, GoalSettings, load_goals_file
        from reference_gen.planner import PlannerSettings, StrainPlanner

        for name in ("goal_duration_s", "goal_tolerance_m", "goal_settle_s"):
            if not params[name] >= 0.0:
                raise ParameterError(name, f"expected a number >= 0, got {params[name]}")
        if not params["goal_tolerance_deg"] > 0.0:
            raise ParameterError("goal_tolerance_deg",
                                 f"expected a number > 0 (deg), got {params['goal_tolerance_deg']}")
        self.node = node
        self.queue: list[dict] = []  #: statuses not yet due (sim time)
        self.stamps: set[int] = set()  #: non-zero header stamps of the goals taken
        settings = GoalSettings(base_frame=wire.BASE_FRAME,
                                tolerance_m=float(params["goal_tolerance_m"]),
                                tolerance_deg=float(params["goal_tolerance_deg"]),
                                settle_s=float(params["goal_settle_s"]))
        self.server = GoalServer(node.arm, node.scenario,
                                 StrainPlanner(node.arm, PlannerSettings()), settings)
        duration = float(params["goal_duration_s"]) or None
        self.topics = GoalTopics(node, node.params.namespace, self.on_goal, node.document_key,
                                 duration)
        self.topics.watch_tip(self.on_tip, self._wants_tip)
        if params["goals_file"]:
            try:
                scheduled = load_goals_file(params["goals_file"], wire.BASE_FRAME)
            except (OSError, ValueError) as exc:
                raise ParameterError("goals_file", str(exc)) from None
            for t_start, request in scheduled:
                self.queue.extend(self.server.submit(request, t_start))

    def _wants_tip(self, t: float) -> bool:
        return self.server.watching_tip(t, 0.0)

    def _say(self, statuses: list[dict], now: float | None = None) -> None:
        """Publish ``statuses``; one dated after ``now`` (s; a goals file's goal accepted ahead
        of time) waits until sim time reaches it, so the statuses come in the run's order and
        the transient-local depth holds the latest, not the first ten of a long file."""
        self.queue.extend(statuses)
        self.queue.sort(key=lambda s: s["t"])
        now = self.node.sim_time() if now is None else now
        while self.queue and self.queue[0]["t"] <= now + 0.5 * self.node.dt:
            self.topics.publish(self.queue.pop(0))

    def on_goal(self, request) -> None:
        if request.stamp_ns:  # a sender's resend of one it did not see answered: taken once
            if request.stamp_ns in self.stamps:
                return
            self.stamps.add(request.stamp_ns)
        node = self.node
        start = node.start_index()
        if start + 1 > node.last_index:
            self._say([self.server.reject(request, start * node.dt,
                                          f"the run ends at t = {node.duration:.3f} s")],
                      now=start * node.dt)
            return
        statuses = self.server.submit(request, start * node.dt)
        if any(s["state"] == "accepted" for s in statuses):
            node.republish_from(start)
        self._say(statuses, now=start * node.dt)  # a live goal's statuses go out at once

    def on_tip(self, t: float, position, orientation) -> None:
        statuses = self.server.on_tip(t, position, orientation)
        if statuses:
            self._say(statuses)

    def tick(self) -> None:
        now = self.node.sim_time()
        statuses = self.server.on_time(now, self.topics.tip_measured()) if self.server.open else []
        self._say(statuses, now)
