"""`soft-arm goal X Y Z [--orientation QX QY QZ QW] [--shape FILE]`: one goal to a running system.

Publishes one geometry_msgs/PoseStamped on ``<ns>/goal`` (a tip position in m, in the arm's base
frame arm_interface.wire.BASE_FRAME; with ``--orientation`` also the tip's frame, a unit
quaternion) or, with ``--shape FILE``, one nav_msgs/Path on ``<ns>/goal_path`` (the backbone
through the file's points, m, base to tip), to the reference node of a running ``soft-arm launch
goal``; waits for the goal's final status on ``<ns>/goal_status`` and prints it as one JSON line.
The goal's header stamp (the wall clock, ns) is what the status echoes in ``goal_stamp_ns``: it
picks this goal's statuses out of the others'. Nothing here is special: ``ros2 topic pub --once
<ns>/goal geometry_msgs/msg/PoseStamped ...`` is answered the same way.

A shape FILE is YAML or JSON: a list of [x, y, z] points (m) or ``{points: [[x, y, z], ...]}``.

Exit status: 0 the goal was reached; 1 rejected (the reason printed) or aborted; 2 bad input, no
reference node subscribed to the goal topic, or no final status within ``--timeout`` s.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

EXIT_REACHED, EXIT_REFUSED, EXIT_USAGE = 0, 1, 2
#: s without any status of the goal after which it is sent again
RESEND_S = 3.0
FINAL_STATES = ("reached", "rejected", "aborted")
#: s without a subscriber on the goal topic after which the system is taken to be gone
GONE_S = 2.0
#: s the goal waits for every reader on the graph (the recorder's) to match its writer
READERS_WAIT_S = 3.0


class GoalInputError(ValueError):
    """A goal this command cannot send (one line)."""


def read_shape(path: Path) -> list[list[float]]:
    """The points (M, 3) m of a shape file; GoalInputError (one line) otherwise."""
    import yaml

    from arm_interface.config import parse_yaml
    from arm_interface.ros_params import one_line

    try:
        data = parse_yaml(Path(path).read_text())
    except OSError as exc:
        raise GoalInputError(f"--shape {path}: {exc.strerror or exc}") from None
    except (ValueError, yaml.YAMLError) as exc:
        raise GoalInputError(f"--shape {path}: not YAML or JSON: {one_line(exc)}") from None
    if isinstance(data, dict):
        data = data.get("points")
    if not isinstance(data, list) or not data:
        raise GoalInputError(f"--shape {path}: expected a list of [x, y, z] points (m)")
    points = []
    for i, p in enumerate(data):
        if not (isinstance(p, (list, tuple)) and len(p) == 3):
            raise GoalInputError(f"--shape {path}: point {i}: expected [x, y, z] (m), got {p!r}")
        try:
            xyz = [float(x) for x in p]
        except (TypeError, ValueError):
            raise GoalInputError(f"--shape {path}: point {i}: not numbers: {p!r}") from None
        if not all(math.isfinite(x) for x in xyz):
            raise GoalInputError(f"--shape {path}: point {i}: not finite: {p!r}")
        points.append(xyz)
    return points


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="soft-arm goal", description=__doc__.split("\n\n")[0])
    p.add_argument("position", nargs="*", type=float, metavar="X Y Z",
                   help="tip position, m, in the arm's base frame (not with --shape)")
    p.add_argument("--orientation", nargs=4, type=float, metavar=("QX", "QY", "QZ", "QW"),
                   help="tip orientation, a unit quaternion (default: position only)")
    p.add_argument("--shape", type=Path, default=None, metavar="FILE",
                   help="a backbone shape goal: YAML/JSON list of [x, y, z] points, m")
    p.add_argument("--namespace", default="/arm")
    p.add_argument("--timeout", type=float, default=120.0,
                   help="wall seconds to wait for the goal's final status (default 120)")
    return p


def goal_message(args, stamp_ns: int):
    """(topic suffix kind, message) of the goal the arguments give; GoalInputError otherwise."""
    from arm_interface import wire

    if args.shape is not None:
        if args.position or args.orientation:
            raise GoalInputError("--shape takes no X Y Z or --orientation")
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path as PathMsg

        msg = PathMsg()
        _header(msg.header, stamp_ns, wire.BASE_FRAME)
        for xyz in read_shape(args.shape):
            ps = PoseStamped()
            _header(ps.header, stamp_ns, wire.BASE_FRAME)
            ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = xyz
            ps.pose.orientation.w = 1.0
            msg.poses.append(ps)
        return "goal_path", msg
    if len(args.position) != 3:
        raise GoalInputError(f"expected X Y Z (m), got {len(args.position)} numbers")
    values = list(args.position) + list(args.orientation or [])
    if not all(math.isfinite(v) for v in values):
        raise GoalInputError(f"not finite: {values}")
    from geometry_msgs.msg import PoseStamped

    msg = PoseStamped()
    _header(msg.header, stamp_ns, wire.BASE_FRAME)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = args.position
    if args.orientation:  # all zeros (the message's default) means position only
        q = msg.pose.orientation
        q.x, q.y, q.z, q.w = args.orientation
    else:
        msg.pose.orientation.w = 0.0
    return "goal", msg


def _answerer(node, goal_topic: str, status_topic: str) -> bool:
    """Whether a node that publishes goal statuses (the reference node) subscribes to
    ``goal_topic``: the recorder subscribes there too, and a goal sent when only it listens is
    recorded and never answered."""
    publishers = {(i.node_name, i.node_namespace)
                  for i in node.get_publishers_info_by_topic(status_topic)}
    return any((i.node_name, i.node_namespace) in publishers
               for i in node.get_subscriptions_info_by_topic(goal_topic))


def _all_readers_matched(node, pub, goal_topic: str, namespace: str) -> bool:
    """Whether ``pub`` has matched every subscriber of ``goal_topic`` on the graph, and the
    namespace's recorder, when it is on the graph, is one of them."""
    from arm_interface import wire

    readers = node.get_subscriptions_info_by_topic(goal_topic)
    ns = wire.normalize_namespace(namespace)
    recorder_up = ("recorder", ns) in node.get_node_names_and_namespaces()
    recorder_reads = any((i.node_name, i.node_namespace) == ("recorder", ns) for i in readers)
    return pub.get_subscription_count() >= len(readers) and (recorder_reads or not recorder_up)


def _header(header, stamp_ns: int, frame: str) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    header.frame_id = frame


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not (args.timeout > 0 and math.isfinite(args.timeout)):
        print("soft-arm goal: error: --timeout must be a number > 0 (s)", file=sys.stderr)
        return EXIT_USAGE
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from arm_interface import wire
    from arm_interface.ros_wire import qos_profile

    stamp_ns = time.time_ns()
    try:
        kind, msg = goal_message(args, stamp_ns)
    except GoalInputError as exc:
        print(f"soft-arm goal: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        from std_msgs.msg import String

        node = rclpy.create_node(f"soft_arm_goal_{stamp_ns % 1_000_000_000}")
        topic = wire.goal_path_topic(args.namespace) if kind == "goal_path" \
            else wire.goal_topic(args.namespace)
        pub = node.create_publisher(type(msg), topic, qos_profile(kind))
        final: list[dict] = []
        status_seen: list[dict] = []

        def on_status(status_msg) -> None:
            try:
                status = json.loads(status_msg.data)
            except (ValueError, TypeError):
                return  # not a status: someone else's message
            if not isinstance(status, dict) or status.get("goal_stamp_ns") != stamp_ns:
                return
            status.pop("auth", None)
            status_seen.append(status)
            if status.get("state") == "accepted":
                print(f"soft-arm goal: accepted (goal {status.get('goal_id')}, move "
                      f"t = {status.get('t_start')} .. {status.get('t_end')} s)",
                      file=sys.stderr, flush=True)
            elif status.get("state") in FINAL_STATES and not final:
                final.append(status)

        node.create_subscription(String, wire.goal_status_topic(args.namespace), on_status,
                                 qos_profile("goal_status"))
        status_topic = wire.goal_status_topic(args.namespace)
        end = time.monotonic() + args.timeout
        while not _answerer(node, topic, status_topic) and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        if not _answerer(node, topic, status_topic):
            print(f"soft-arm goal: error: no reference node takes goals on {topic} (is "
                  f"`soft-arm launch goal` running on this ROS_DOMAIN_ID and namespace?)",
                  file=sys.stderr)
            return EXIT_USAGE
        for _ in range(10):  # both ends of the match settle before the goal goes out
            rclpy.spin_once(node, timeout_sec=0.02)
        # the goal is volatile: every reader on the graph (the recorder's too) must have matched
        # this writer, or the bag lacks the goal the run answered
        matched_by = time.monotonic() + READERS_WAIT_S
        while not _all_readers_matched(node, pub, topic, args.namespace) and \
                time.monotonic() < matched_by:
            rclpy.spin_once(node, timeout_sec=0.02)
        pub.publish(msg)
        sent = time.monotonic()
        end = time.monotonic() + args.timeout
        gone_since = None
        while not final and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
            if not status_seen and time.monotonic() - sent > RESEND_S:
                # a reader that had not yet matched this writer missed it: the same goal again
                # (the same stamp: the reference node takes each stamp once)
                pub.publish(msg)
                sent = time.monotonic()
            if pub.get_subscription_count() > 0:
                gone_since = None
            elif gone_since is None:
                gone_since = time.monotonic()
            elif time.monotonic() - gone_since > GONE_S:
                print(f"soft-arm goal: error: the reference node left {topic} before the goal's "
                      f"final status (the run ended?)", file=sys.stderr)
                return EXIT_USAGE
        if not final:
            print(f"soft-arm goal: error: no final status on "
                  f"{wire.goal_status_topic(args.namespace)} within {args.timeout:g} s",
                  file=sys.stderr)
            return EXIT_USAGE
        print(json.dumps(final[0]), flush=True)
        return EXIT_REACHED if final[0]["state"] == "reached" else EXIT_REFUSED
    except KeyboardInterrupt:
        return EXIT_USAGE
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
