"""The wire contract (DESIGN.md section 6): topic names, joint names, QoS, time conversion.

Pure Python: imports no rclpy, so it is usable (and tested) without ROS. Building ROS messages and
rclpy QoS profiles from these descriptions lives in ``arm_interface.ros_wire``.

Topics (``ns`` defaults to ``/arm``; segments k = 1..n_segments from base to tip):

- ``<ns>/segment_<k>/state``      sensor_msgs/JointState, names ``"<node>/vx" .. "<node>/uz"``,
  position = strains (1, rad/m), velocity = strain rates (1/s, rad/(m s)), stamp = sample time.
- ``<ns>/segment_<k>/command``    sensor_msgs/JointState, names ``"<node>/fx" .. "<node>/mz"``,
  effort = actuator force (N) and moment (N m), stamp = the stamp of the state it answers.
- ``<ns>/segment_<k>/reference``  trajectory_msgs/JointTrajectory over the strain names,
  transient-local, published ahead of time.
- ``/clock``, ``<ns>/markers``, ``<ns>/backbone``, ``/diagnostics``.
- Goals (docs/interfaces.md, "Goals"): ``<ns>/goal`` geometry_msgs/PoseStamped (a tip pose in
  BASE_FRAME, m; orientation all zeros = position only), ``<ns>/goal_path`` nav_msgs/Path (a
  backbone shape, points in BASE_FRAME, m), ``<ns>/goal_status`` std_msgs/String (one JSON
  object per status, transient-local depth 10).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from functools import lru_cache
from typing import Iterable, Sequence

import numpy as np

DEFAULT_NAMESPACE = "/arm"

#: Strain components of a cross-section, local frame: shear/extension v, bending/torsion u.
STRAIN_COMPONENTS: tuple[str, ...] = ("vx", "vy", "vz", "ux", "uy", "uz")
#: Actuation components of a cross-section, local frame: force (N) and moment (N m).
ACTUATION_COMPONENTS: tuple[str, ...] = ("fx", "fy", "fz", "mx", "my", "mz")

CLOCK_TOPIC = "/clock"
DIAGNOSTICS_TOPIC = "/diagnostics"
MARKERS_TOPIC = DEFAULT_NAMESPACE + "/markers"
BACKBONE_TOPIC = DEFAULT_NAMESPACE + "/backbone"

STATE_TYPE = "sensor_msgs/msg/JointState"
COMMAND_TYPE = "sensor_msgs/msg/JointState"
REFERENCE_TYPE = "trajectory_msgs/msg/JointTrajectory"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
MARKERS_TYPE = "visualization_msgs/msg/MarkerArray"
BACKBONE_TYPE = "geometry_msgs/msg/PoseArray"
GOAL_TYPE = "geometry_msgs/msg/PoseStamped"
GOAL_PATH_TYPE = "nav_msgs/msg/Path"
GOAL_STATUS_TYPE = "std_msgs/msg/String"
#: frame_id of every goal: the arm's base frame (the clamped node 0; the plant's and the
#: planner's world frame). A goal in any other frame is rejected, not transformed.
BASE_FRAME = "arm_base"
#: topics under the namespace: goals in, their statuses out (the reference node)
GOAL_SUFFIX = "/goal"
GOAL_PATH_SUFFIX = "/goal_path"
GOAL_STATUS_SUFFIX = "/goal_status"


class WireError(ValueError):
    """A message or name list that violates the wire contract (names, lengths, non-finite
    values)."""


# ---- topic names ------------------------------------------------------------------------------
def normalize_namespace(ns: str) -> str:
    """'/arm', 'arm', '/arm/' -> '/arm'; '' or '/' -> '' (root)."""
    ns = ns.strip()
    if ns in ("", "/"):
        return ""
    return "/" + ns.strip("/")


def _check_segment(k: int) -> int:
    if isinstance(k, bool) or int(k) != k or k < 1:
        raise WireError(f"segment index must be an integer >= 1, got {k!r}")
    return int(k)


def segment_namespace(k: int, ns: str = DEFAULT_NAMESPACE) -> str:
    """``<ns>/segment_<k>``."""
    return f"{normalize_namespace(ns)}/segment_{_check_segment(k)}"


def state_topic(k: int, ns: str = DEFAULT_NAMESPACE) -> str:
    """``<ns>/segment_<k>/state`` (sensor_msgs/JointState)."""
    return segment_namespace(k, ns) + "/state"


def command_topic(k: int, ns: str = DEFAULT_NAMESPACE) -> str:
    """``<ns>/segment_<k>/command`` (sensor_msgs/JointState)."""
    return segment_namespace(k, ns) + "/command"


def reference_topic(k: int, ns: str = DEFAULT_NAMESPACE) -> str:
    """``<ns>/segment_<k>/reference`` (trajectory_msgs/JointTrajectory, transient-local)."""
    return segment_namespace(k, ns) + "/reference"


def markers_topic(ns: str = DEFAULT_NAMESPACE) -> str:
    """``<ns>/markers`` (visualization_msgs/MarkerArray)."""
    return normalize_namespace(ns) + "/markers"


def backbone_topic(ns: str = DEFAULT_NAMESPACE) -> str:
    """``<ns>/backbone`` (geometry_msgs/PoseArray)."""
    return normalize_namespace(ns) + "/backbone"


def goal_topic(ns: str = DEFAULT_NAMESPACE) -> str:
    """``<ns>/goal``: tip-pose goals (geometry_msgs/PoseStamped in BASE_FRAME)."""
    return normalize_namespace(ns) + GOAL_SUFFIX


def goal_path_topic(ns: str = DEFAULT_NAMESPACE) -> str:
    """``<ns>/goal_path``: backbone shape goals (nav_msgs/Path in BASE_FRAME)."""
    return normalize_namespace(ns) + GOAL_PATH_SUFFIX


def goal_status_topic(ns: str = DEFAULT_NAMESPACE) -> str:
    """``<ns>/goal_status``: the reference node's goal statuses (std_msgs/String, JSON)."""
    return normalize_namespace(ns) + GOAL_STATUS_SUFFIX


def segment_topics(n_segments: int, ns: str = DEFAULT_NAMESPACE) -> dict[str, str]:
    """Every per-segment topic of an arm -> its type, plus markers/backbone/clock/diagnostics."""
    topics: dict[str, str] = {}
    for k in range(1, int(n_segments) + 1):
        topics[state_topic(k, ns)] = STATE_TYPE
        topics[command_topic(k, ns)] = COMMAND_TYPE
        topics[reference_topic(k, ns)] = REFERENCE_TYPE
    topics[markers_topic(ns)] = MARKERS_TYPE
    topics[backbone_topic(ns)] = BACKBONE_TYPE
    topics[CLOCK_TOPIC] = CLOCK_TYPE
    topics[DIAGNOSTICS_TOPIC] = DIAGNOSTICS_TYPE
    return topics


_SEGMENT_TOPIC = re.compile(
    r"^(?P<ns>.*)/segment_(?P<k>[1-9][0-9]*)/(?P<kind>state|command|reference)$")


def parse_segment_topic(topic: str) -> tuple[str, int, str] | None:
    """``'/arm/segment_3/state'`` -> ``('/arm', 3, 'state')``; None for any other topic."""
    m = _SEGMENT_TOPIC.match(topic)
    if m is None:
        return None
    return m.group("ns"), int(m.group("k")), m.group("kind")


# ---- joint names ------------------------------------------------------------------------------
def _node_tuple(nodes: Iterable[int]) -> tuple[int, ...]:
    out = []
    for j in nodes:
        jj = int(j)
        if jj != j or jj < 0:
            raise WireError(f"node indices must be non-negative integers, got {j!r}")
        out.append(jj)
    if len(set(out)) != len(out):
        raise WireError(f"duplicate node indices in {out}")
    return tuple(out)


@lru_cache(maxsize=256)
def _names(nodes: tuple[int, ...], components: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(f"{j}/{c}" for j in nodes for c in components)


def strain_names(nodes: Iterable[int]) -> list[str]:
    """``["<node>/vx", "<node>/vy", ..., "<node>/uz"]`` for each node in order (6 per node)."""
    return list(_names(_node_tuple(nodes), STRAIN_COMPONENTS))


def actuation_names(nodes: Iterable[int]) -> list[str]:
    """``["<node>/fx", ..., "<node>/mz"]`` for each node in order (6 per node)."""
    return list(_names(_node_tuple(nodes), ACTUATION_COMPONENTS))


def cached_names(nodes: tuple[int, ...], components: tuple[str, ...]) -> tuple[str, ...]:
    """The name tuple for ``nodes`` (a tuple of ints), cached: for the per-step packing path."""
    return _names(nodes, components)


_NAME = re.compile(r"^(0|[1-9][0-9]*)/([a-z]{2})$")


def parse_names(
    names: Sequence[str],
    components: Sequence[str] = STRAIN_COMPONENTS,
    expected_nodes: Iterable[int] | None = None,
) -> list[tuple[int, str]]:
    """Validate joint names and map each to ``(node, component)``.

    Raises WireError for a malformed name, a component not in ``components``, a duplicate name,
    a node lacking any of the 6 components, or (with ``expected_nodes``) a node set different from
    the expected one.
    """
    comps = tuple(components)
    parsed: list[tuple[int, str]] = []
    seen: set[str] = set()
    for name in names:
        if not isinstance(name, str):
            raise WireError(f"joint name must be a string, got {name!r}")
        m = _NAME.match(name)
        if m is None or m.group(2) not in comps:
            raise WireError(
                f"unknown joint name {name!r}: expected '<node>/<component>' with component in "
                f"{comps}"
            )
        if name in seen:
            raise WireError(f"duplicate joint name {name!r}")
        seen.add(name)
        parsed.append((int(m.group(1)), m.group(2)))
    per_node: dict[int, set[str]] = {}
    for j, c in parsed:
        per_node.setdefault(j, set()).add(c)
    for j, cs in per_node.items():
        if len(cs) != len(comps):
            missing = [c for c in comps if c not in cs]
            raise WireError(f"node {j} lacks components {missing}")
    if expected_nodes is not None:
        exp = set(_node_tuple(expected_nodes))
        got = set(per_node)
        if got != exp:
            raise WireError(
                f"joint names cover nodes {sorted(got)}, expected {sorted(exp)}"
                f" (unexpected {sorted(got - exp)}, missing {sorted(exp - got)})"
            )
    return parsed


@lru_cache(maxsize=512)
def _layout(names: tuple[str, ...],
            components: tuple[str, ...]) -> tuple[tuple[int, ...], np.ndarray | None]:
    parsed = parse_names(names, components)
    nodes_t = tuple(dict.fromkeys(j for j, _ in parsed))
    if names == _names(nodes_t, components):
        return nodes_t, None
    col = {c: i for i, c in enumerate(components)}
    row = {j: i for i, j in enumerate(nodes_t)}
    index = np.empty((len(nodes_t), len(components)), dtype=np.intp)
    for flat, (j, c) in enumerate(parsed):
        index[row[j], col[c]] = flat
    index.setflags(write=False)
    return nodes_t, index


def name_layout(names: Sequence[str], components: Sequence[str] = STRAIN_COMPONENTS
                ) -> tuple[tuple[int, ...], np.ndarray | None]:
    """Nodes (in order of first appearance) and the gather index for a flat value array.

    Returns ``(nodes, index)``: ``values[index]`` is the ``(n, 6)`` array in component order, or
    ``index is None`` when the names are already in canonical order (``values.reshape(n, 6)``).
    Cached per name list, so repeated messages cost one tuple hash. Raises WireError.
    """
    return _layout(tuple(names), tuple(components))


# ---- QoS (plain data; ros_wire.qos_profile builds the rclpy QoSProfile) ------------------------
@dataclass(frozen=True)
class QosSpec:
    reliability: str  #: "reliable" | "best_effort"
    durability: str  #: "volatile" | "transient_local"
    history: str  #: "keep_last" | "keep_all"
    depth: int
    #: "system_default" | "automatic"; with "automatic" a reader demands a writer lease of at
    #: most ``lease_s`` (s). ros_wire.qos_profile does not apply these two: the leased profiles
    #: are built by arm_interface.ros_liveness.leased_qos / driver_alive_qos.
    liveliness: str = "system_default"
    lease_s: float = 0.0


#: Per-step traffic: reliable (lockstep must not lose a sample), volatile (a late joiner does not
#: want stale steps).
STATE_QOS = QosSpec("reliable", "volatile", "keep_last", 10)
COMMAND_QOS = QosSpec("reliable", "volatile", "keep_last", 10)
#: Published once ahead of time; a late-joining controller or recorder still receives it.
REFERENCE_QOS = QosSpec("reliable", "transient_local", "keep_last", 1)
#: Publisher side; rclpy's own sim-time subscription is best-effort, which matches reliable.
#: Depth 10, not 1: a reliable writer of depth 1 may drop a sample a slow reader has not yet
#: acknowledged when the next step's is written, and every recorded state needs its /clock.
CLOCK_QOS = QosSpec("reliable", "volatile", "keep_last", 10)
DIAGNOSTICS_QOS = QosSpec("reliable", "volatile", "keep_last", 10)
VISUALIZATION_QOS = QosSpec("reliable", "volatile", "keep_last", 1)
#: History depth of the readers that act on what they take (a controller's state and reference,
#: the simulator's commands): the depth of a reader is its own (it does not enter QoS matching),
#: and a reader of depth 1 loses the genuine message when any other message on the topic (a
#: stranger's, a replay) arrives before its callback takes the first.
ACTING_READER_DEPTH = 100
#: Goals: reliable, volatile (a goal is acted on when it arrives, never replayed to a late
#: joiner), depth 10 (a burst of goals is queued, not dropped; each is answered in order).
GOAL_QOS = QosSpec("reliable", "volatile", "keep_last", 10)
#: Statuses: transient-local depth 10, so a `soft-arm goal` or `ros2 topic echo` that starts
#: late still sees the last ten.
GOAL_STATUS_QOS = QosSpec("reliable", "transient_local", "keep_last", 10)

#: Documents published once at start-up (``<ns>/description``, ``<ns>/scenario``): latched, so a
#: recorder or report that joins later still gets them.
DOCUMENT_QOS = QosSpec("reliable", "transient_local", "keep_last", 1)
#: The driver's heartbeat and the recorder's acknowledgements: AUTOMATIC liveliness with a 1 s
#: lease, so a writer whose process died lapses within the lease (the graph forgets a crashed
#: participant only after ~20 s). Every reader demands this lease: a writer without one (the
#: default QoS) is incompatible and none of its messages is delivered.
LEASE_S = 1.0
DRIVER_ALIVE_QOS = QosSpec("reliable", "volatile", "keep_last", 1, "automatic", LEASE_S)
RECORDER_ACK_QOS = QosSpec("reliable", "volatile", "keep_last", 10, "automatic", LEASE_S)
#: topics under the namespace: the driver's heartbeat (std_msgs/Empty), the recorder's
#: acknowledgements (std_msgs/Int64) and what it holds (std_msgs/Int64MultiArray), the arm's
#: description (std_msgs/String, JSON)
DRIVER_ALIVE_SUFFIX = "/driver/alive"
RECORDER_ACK_SUFFIX = "/recorder/ack"
RECORDER_HELD_SUFFIX = "/recorder/held"
DESCRIPTION_SUFFIX = "/description"
SCENARIO_SUFFIX = "/scenario"
#: wall-clock period of the heartbeat (s), and how long its readers wait for one before they
#: take the driver for gone (s)
DRIVER_HEARTBEAT_PERIOD_S = 0.25
DRIVER_HEARTBEAT_TIMEOUT_S = 3.0

QOS: dict[str, QosSpec] = {
    "state": STATE_QOS,
    "command": COMMAND_QOS,
    "reference": REFERENCE_QOS,
    "clock": CLOCK_QOS,
    "diagnostics": DIAGNOSTICS_QOS,
    "markers": VISUALIZATION_QOS,
    "backbone": VISUALIZATION_QOS,
    "goal": GOAL_QOS,
    "goal_path": GOAL_QOS,
    "goal_status": GOAL_STATUS_QOS,
}


#: Every topic of the driver contract (docs/hardware_driver.md section 1) -> its QoS. The
#: leased kinds are not in QOS: ros_wire.qos_profile would drop their lease.
CONTRACT_QOS: dict[str, QosSpec] = {
    **{kind: QOS[kind] for kind in ("state", "command", "reference", "clock", "diagnostics",
                                    "markers", "backbone")},
    "description": DOCUMENT_QOS,
    "scenario": DOCUMENT_QOS,
    "driver_alive": DRIVER_ALIVE_QOS,
    "recorder_ack": RECORDER_ACK_QOS,
    "recorder_held": RECORDER_ACK_QOS,
}


def qos_spec(kind: str) -> QosSpec:
    """QoS of a topic kind: state, command, reference, clock, diagnostics, markers, backbone,
    goal, goal_path, goal_status."""
    try:
        return QOS[kind]
    except KeyError:
        raise WireError(f"unknown QoS kind {kind!r}; known: {sorted(QOS)}") from None


def topic_kind(topic: str, ns: str = DEFAULT_NAMESPACE) -> str | None:
    """The QoS kind of a wire topic name, or None for a topic outside the contract."""
    if topic == CLOCK_TOPIC:
        return "clock"
    if topic == DIAGNOSTICS_TOPIC:
        return "diagnostics"
    if topic == markers_topic(ns):
        return "markers"
    if topic == backbone_topic(ns):
        return "backbone"
    for kind, name in (("goal", goal_topic(ns)), ("goal_path", goal_path_topic(ns)),
                       ("goal_status", goal_status_topic(ns))):
        if topic == name:
            return kind
    seg = parse_segment_topic(topic)
    if seg is not None and seg[0] == normalize_namespace(ns):
        return seg[2]
    return None


# ---- time -------------------------------------------------------------------------------------
NS_PER_S = 1_000_000_000


def seconds_to_nanoseconds(t: float) -> int:
    """Integer nanoseconds round(t * 1e9): the exact representation used on the wire."""
    if not math.isfinite(t):
        raise WireError(f"time must be finite, got {t!r}")
    return int(round(float(t) * 1e9))


def nanoseconds_to_seconds(ns: int) -> float:
    """Float seconds nearest to ``ns`` nanoseconds (exact inverse on the nanosecond grid)."""
    return int(ns) / 1e9


def split_nanoseconds(ns: int) -> tuple[int, int]:
    """ns -> (sec, nanosec) with 0 <= nanosec < 1e9 (builtin_interfaces/Time layout)."""
    sec, nanosec = divmod(int(ns), NS_PER_S)
    return sec, nanosec


def join_nanoseconds(sec: int, nanosec: int) -> int:
    """(sec, nanosec) -> integer nanoseconds."""
    return int(sec) * NS_PER_S + int(nanosec)
