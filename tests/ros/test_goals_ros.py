"""Goals over real DDS between real processes (issue 20, "Live over ROS").

Each run is a short lockstep `soft-arm launch goal` (hydrogel, dt = 0.1 s: a few dozen steps);
the goals are sent while its processes start (the simulator waits for eight controllers, so a
goal sent as soon as the reference node subscribes arrives before step 0 or within its first
steps):

- `soft-arm goal X Y Z` to a running launch: its status is `reached` (judged by the measured
  tip), exit 0; the goal and its statuses are in the bag with the contract's QoS, and the
  report scores the goal's tip error;
- an unreachable goal (`soft-arm goal`, exit 1, the nearest pose in the reason), a NaN goal and
  a fuzz of random bytes and mutated goals on <ns>/goal and <ns>/goal_path (as `ros2 topic pub`
  would send them: plain messages, stamp 0): every decodable one rejected with its reason, the
  reference node still answering afterwards and exiting cleanly, and the arm's strains equal to
  a run given no goal at all, to the last bit;
- `soft-arm goal` exits 2 on bad input and when no system runs.
"""
from __future__ import annotations

import json
import math
import random
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from arm_interface import wire  # noqa: E402

PYTHON = sys.executable
GOAL_DURATION_S = 1.0  #: s of each move (goal_duration_s): ten samples
#: a reachable tip position (m): the tip of the arm bent by 5 rad/m about x in every segment
REACHABLE = (0.0, -0.005041, 0.044621)
PACE_S = 0.02  #: s between two fuzz messages


def _launch(out: Path, domain_id: int, duration: float) -> subprocess.Popen:
    return subprocess.Popen(
        [PYTHON, "-m", "soft_arm.launcher", "goal", "--duration", str(duration), "--out",
         str(out), "--domain-id", str(domain_id), "--no-figures", "--reference-param",
         f"goal_duration_s:={GOAL_DURATION_S}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _goal_cli(*args: str, domain_id: int | None = None) -> subprocess.Popen:
    import os

    env = dict(os.environ, **({} if domain_id is None else {"ROS_DOMAIN_ID": str(domain_id)}))
    return subprocess.Popen([PYTHON, "-m", "soft_arm.goal_cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def _finish(proc: subprocess.Popen, timeout: float = 240.0) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()  # this test's own child, by its handle
        out, err = proc.communicate()
        pytest.fail(f"{proc.args} did not finish in {timeout} s:\n{out}\n{err}")
    return proc.returncode, out or "", err or ""


class GoalSender:
    """A node in this process that sends goals (and bytes) as `ros2 topic pub` would and
    collects every goal status."""

    def __init__(self, domain_id: int):
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path as PathMsg
        from rclpy.node import Node
        from std_msgs.msg import String

        from arm_interface.ros_wire import qos_profile

        self.rclpy, self.PoseStamped, self.Path = rclpy, PoseStamped, PathMsg
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node("goal_test_sender", context=self.context)
        self.statuses: list[dict] = []
        self.node.create_subscription(String, wire.goal_status_topic(), self._on_status,
                                      qos_profile("goal_status"))
        self.goal_pub = self.node.create_publisher(PoseStamped, wire.goal_topic(),
                                                   qos_profile("goal"))
        self.path_pub = self.node.create_publisher(PathMsg, wire.goal_path_topic(),
                                                   qos_profile("goal_path"))
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self.node)
        while not self._stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    def _on_status(self, msg) -> None:
        self.statuses.append(json.loads(msg.data))

    def wait_for_reference(self, timeout: float = 120.0) -> None:
        """Until the reference node (the publisher of goal statuses) subscribes to both goal
        topics (the recorder subscribes there too, earlier)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            pubs = {(i.node_name, i.node_namespace)
                    for i in self.node.get_publishers_info_by_topic(wire.goal_status_topic())}
            subs = [{(i.node_name, i.node_namespace)
                     for i in self.node.get_subscriptions_info_by_topic(t)}
                    for t in (wire.goal_topic(), wire.goal_path_topic())]
            if pubs and all(pubs & s for s in subs):
                time.sleep(0.5)  # the reference node's readers match this node's writers too
                return
            time.sleep(0.05)
        pytest.fail("the reference node never subscribed to the goal topics")

    def fresh_goal_writer(self):
        from arm_interface.ros_wire import qos_profile

        pub = self.node.create_publisher(self.PoseStamped, wire.goal_topic(), qos_profile("goal"))
        end = time.monotonic() + 10.0
        while pub.get_subscription_count() < 2 and time.monotonic() < end:  # reference, recorder
            time.sleep(0.05)
        time.sleep(0.5)
        return pub

    def pose(self, position, orientation=(0.0, 0.0, 0.0, 0.0), frame=wire.BASE_FRAME,
             stamp_ns: int = 0):
        msg = self.PoseStamped()
        msg.header.frame_id = frame
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
        p, q = msg.pose.position, msg.pose.orientation
        p.x, p.y, p.z = position
        q.x, q.y, q.z, q.w = orientation
        return msg

    def path(self, points, frame=wire.BASE_FRAME):
        msg = self.Path()
        msg.header.frame_id = frame
        for xyz in points:
            ps = self.PoseStamped()
            ps.header.frame_id = frame
            ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = xyz
            msg.poses.append(ps)
        return msg

    def wait_for(self, predicate, timeout: float = 30.0) -> dict:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for s in list(self.statuses):
                if predicate(s):
                    return s
            time.sleep(0.05)
        pytest.fail(f"no such goal status in {timeout} s; got {self.statuses}")

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def _states(bag: Path) -> tuple[np.ndarray, np.ndarray]:
    from soft_arm.bag_series import read_series

    series = read_series(bag)
    return series.time, series.strain


def _topic_metadata(bag: Path) -> dict[str, dict]:
    from arm_interface.config import parse_yaml

    meta = parse_yaml((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}


def test_goal_over_dds_is_reached_recorded_and_scored(tmp_path, ros_domain_id):
    out = tmp_path / "run"
    launch = _launch(out, ros_domain_id, 6.0)
    cli = _goal_cli(*(str(x) for x in REACHABLE), "--timeout", "180")
    code, stdout, stderr = _finish(cli)
    launch_code, launch_out, _ = _finish(launch)
    assert launch_code == 0, launch_out
    assert code == 0, f"{stdout}\n{stderr}\n{launch_out}"
    status = json.loads(stdout.strip().splitlines()[-1])
    assert status["state"] == "reached" and status["judged_by"] == "measured_tip"
    assert status["t_end"] - status["t_start"] == pytest.approx(GOAL_DURATION_S)
    assert status["position_error_m"] < 0.01 * 0.045  # the default tolerance: 1 % of L

    topics = _topic_metadata(out / "bag")
    assert topics[wire.goal_topic()]["message_count"] >= 1
    assert topics[wire.goal_status_topic()]["message_count"] == 2  # accepted, reached
    qos = topics[wire.goal_status_topic()]["topic_metadata"]["offered_qos_profiles"]
    assert "transient_local" in str(qos)

    metrics = json.loads((out / "metrics.json").read_text())
    (goal,) = metrics["goals"]["list"]
    assert goal["state"] == "reached" and goal["measured_at_s"] == pytest.approx(status["t_end"])
    # the verdict's sample is the first within the tolerance from the move's end on; the report
    # scores the move's end itself, where the plant may still lag the reference (how far depends
    # on how settled the arm was when the goal came, i.e. on the machine's speed)
    assert status["t"] >= status["t_end"] - 1e-9
    if status["t"] == pytest.approx(status["t_end"]):
        assert goal["tip_position_error_percent_L"] < 1.0
        assert goal["tip_position_error_mm"] == pytest.approx(1e3 * status["position_error_m"],
                                                              rel=1e-6)
    else:
        assert goal["tip_position_error_percent_L"] < 5.0
    assert metrics["goals"]["summary"]["reached"] == 1


def _mutants(data: bytes, rng: random.Random) -> list[bytes]:
    out = [data[: rng.randrange(0, len(data))] for _ in range(3)]  # truncated
    for _ in range(4):
        flipped = bytearray(data)
        for _ in range(rng.randrange(1, 6)):
            i = rng.randrange(4, len(flipped))
            flipped[i] ^= 1 << rng.randrange(8)
        out.append(bytes(flipped))
    out += [b"\x00\x01\x00\x00" + rng.randbytes(rng.randrange(0, 200)) for _ in range(4)]
    out.append(b"")
    return out


def test_rejected_goals_and_a_fuzz_move_nothing(tmp_path, domain_ids):
    from rclpy.serialization import serialize_message

    duration = 6.0
    rest = tmp_path / "rest"
    code, text, _ = _finish(_launch(rest, domain_ids(), duration))
    assert code == 0, text

    domain_id = domain_ids()
    out = tmp_path / "refused"
    launch = _launch(out, domain_id, duration)
    sender = GoalSender(domain_id)
    try:
        # 11 L from the base: unreachable
        cli = _goal_cli("0", "0", "0.5", "--timeout", "180", domain_id=domain_id)
        sender.wait_for_reference()
        sender.goal_pub.publish(sender.pose((float("nan"), 0.0, 0.04)))
        nan = sender.wait_for(lambda s: "not finite" in s.get("reason", ""))
        rng = random.Random(20)
        # decodable goals that must all be refused: other frames, NaN / inf, bad quaternions
        wrong = [sender.pose(REACHABLE, frame="zzzzzzzz"),
                 sender.pose(REACHABLE, frame=""),
                 sender.pose((0.0, math.inf, 0.04)),
                 sender.pose(REACHABLE, orientation=(0.0, 0.0, 0.0, 3.0)),
                 sender.pose(REACHABLE, orientation=(math.nan, 0.0, 0.0, 1.0))]
        paths = [sender.path([REACHABLE], frame="zzzzzzzz"), sender.path([]),
                 sender.path([(0.0, 0.0, math.nan)])]
        # paced: a writer of depth 10 (the goal QoS) drops what a burst of more overwrites
        for msg in wrong:
            sender.goal_pub.publish(msg)
            time.sleep(PACE_S)
        for msg in paths:
            sender.path_pub.publish(msg)
            time.sleep(PACE_S)
        for pub, msg in [(sender.goal_pub, m) for m in wrong[:1]] + \
                [(sender.path_pub, m) for m in paths[:1]]:
            for data in _mutants(serialize_message(msg), rng):
                try:
                    pub.publish(data)
                except Exception:  # noqa: BLE001 - the RMW refuses some raw bytes: not sent
                    pass
                time.sleep(PACE_S)
        for frame, reason in [("zzzzzzzz", "frame_id 'zzzzzzzz'"), ("", "frame_id ''")]:
            sender.wait_for(lambda s: reason in s.get("reason", ""))
        for text in ("not finite", "norm 3", "1 to", "finite (x, y, z)"):
            sender.wait_for(lambda s: text in s.get("reason", ""))
        # the node still answers after all of it; from a writer of its own: an empty payload
        # stalls the reliable stream of the writer that sent it (the sender's, not the node's)
        sender.fresh_goal_writer().publish(sender.pose(REACHABLE, frame="after_the_fuzz"))
        sender.wait_for(lambda s: s["target"].get("frame_id") == "after_the_fuzz", timeout=60.0)
        code, stdout, stderr = _finish(cli)
        launch_code, launch_out, _ = _finish(launch)
        statuses = list(sender.statuses)
    finally:
        sender.close()
    assert launch_code == 0, launch_out  # the reference node among them exited cleanly
    assert code == 1, f"{stdout}\n{stderr}"
    unreachable = json.loads(stdout.strip().splitlines()[-1])
    assert unreachable["state"] == "rejected"
    assert "unreachable" in unreachable["reason"] and "nearest reachable tip" in \
        unreachable["reason"]
    assert len(unreachable["nearest_position_m"]) == 3
    assert nan["state"] == "rejected"
    assert all(s["state"] == "rejected" for s in statuses), statuses
    assert len(statuses) >= 1 + len(wrong) + len(paths) + 1
    log = (out / "logs" / "reference.log").read_text()
    assert "could not be read" in log  # the undecodable bytes: counted, not answered

    t_rest, s_rest = _states(rest / "bag")
    t_refused, s_refused = _states(out / "bag")
    assert np.array_equal(t_rest, t_refused)
    assert float(np.abs(s_rest[:, 1:] - s_refused[:, 1:]).max()) == 0.0  # nothing moved


def test_goal_cli_bad_input_and_no_system(tmp_path, ros_domain_id):
    code, _, err = _finish(_goal_cli("0", "0"), timeout=60)
    assert code == 2 and "expected X Y Z" in err
    code, _, err = _finish(_goal_cli("nan", "0", "0.04"), timeout=60)
    assert code == 2 and "not finite" in err
    bad = tmp_path / "shape.yaml"
    bad.write_text("points: [[0, 0]]\n")
    code, _, err = _finish(_goal_cli("--shape", str(bad)), timeout=60)
    assert code == 2 and "point 0" in err
    t0 = time.monotonic()
    code, _, err = _finish(_goal_cli("0", "0", "0.04", "--timeout", "2"), timeout=60)
    assert code == 2 and "no reference node takes goals" in err
    assert time.monotonic() - t0 < 30


def test_reach_distributed_equals_in_process(tmp_path, ros_domain_id):
    """`soft-arm reach --distributed` (soft_arm.reach_distributed): one reachable goal and the
    ten unreachable ones, replayed through `soft-arm launch goal` (100 lockstep steps), give the
    in-process run's strains to 1e-9."""
    from soft_arm.experiment import RunSettings, nominal_arm, run
    from soft_arm.reach import case_run_settings, reach_schedule
    from soft_arm.reach_distributed import DISTRIBUTED_TOLERANCE, compare, run_distributed

    arm = nominal_arm(RunSettings(scenario="goal", arm="hydrogel"))
    schedule = reach_schedule(arm, 1, 0)
    result = run(case_run_settings(None, schedule.reference, "hydrogel"),
                 reference=schedule.reference)
    launched = run_distributed(schedule, "hydrogel", tmp_path / "distributed", ros_domain_id)
    verdict = compare(schedule, result, launched)
    assert verdict["exit_code"] == 0
    assert verdict["max_abs_strain_difference"] <= DISTRIBUTED_TOLERANCE, verdict
    goals = verdict["launch_goals"]
    assert (goals["reached"], goals["rejected"]) == (1, len(schedule.unreachable))
    # and the arm moved: the comparison is not between two resting arms
    assert np.abs(result.strain[-1, 1:, 3:] - result.strain[0, 1:, 3:]).max() > 1.0
