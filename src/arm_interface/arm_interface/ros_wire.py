"""ROS side of the wire contract: rclpy QoS profiles and message packing (DESIGN.md section 6).

Topic/joint names, QoS descriptions and time arithmetic are in ``arm_interface.wire`` (pure).
Stamps travel as integer nanoseconds ``round(t * 1e9)``: a stamp packed from ``t`` and unpacked
gives the float nearest that nanosecond, and ``stamp_ns(msg)`` gives the integer exactly (use it to
match a command to the state it answers).

Packing runs several times per simulation step, so the per-message work avoids Python loops over
joint names: name lists are cached per node tuple, value arrays go through ``array.array`` from
bytes, and received name lists are parsed once and cached (``wire.name_layout``).
"""
from __future__ import annotations

import array
from typing import Iterable, Sequence

import numpy as np
from builtin_interfaces.msg import Duration, Time
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from arm_interface import wire
from arm_interface.wire import (
    ACTUATION_COMPONENTS,
    STRAIN_COMPONENTS,
    QosSpec,
    WireError,
    name_layout,
)

__all__ = [
    "WireError",
    "qos_profile",
    "time_msg",
    "time_msg_from_ns",
    "time_seconds",
    "time_ns",
    "stamp_ns",
    "duration_msg_from_ns",
    "duration_ns",
    "pack_state",
    "unpack_state",
    "channel_names",
    "pack_measurement",
    "unpack_measurement",
    "pack_command",
    "unpack_command",
    "pack_reference",
    "unpack_reference",
]

_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE,
                "best_effort": ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {"volatile": DurabilityPolicy.VOLATILE,
               "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}
_HISTORY = {"keep_last": HistoryPolicy.KEEP_LAST, "keep_all": HistoryPolicy.KEEP_ALL}


def qos_profile(kind: str | QosSpec, depth: int | None = None) -> QoSProfile:
    """rclpy QoSProfile of a wire topic kind ('state', 'command', 'reference', 'clock',
    'diagnostics', 'markers', 'backbone') or of a QosSpec; ``depth`` overrides the history depth."""
    spec = kind if isinstance(kind, QosSpec) else wire.qos_spec(kind)
    return QoSProfile(
        reliability=_RELIABILITY[spec.reliability],
        durability=_DURABILITY[spec.durability],
        history=_HISTORY[spec.history],
        depth=int(spec.depth if depth is None else depth),
    )


# ---- time -------------------------------------------------------------------------------------
def time_msg_from_ns(ns: int, msg: Time | None = None) -> Time:
    """builtin_interfaces/Time of integer nanoseconds (sec may be negative, 0 <= nanosec < 1e9)."""
    sec, nanosec = wire.split_nanoseconds(ns)
    if msg is None:
        return Time(sec=sec, nanosec=nanosec)
    msg.sec = sec
    msg.nanosec = nanosec
    return msg


def time_msg(t: float, msg: Time | None = None) -> Time:
    """builtin_interfaces/Time of float seconds, via integer nanoseconds round(t * 1e9)."""
    return time_msg_from_ns(wire.seconds_to_nanoseconds(t), msg)


def time_ns(msg: Time) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time (exact)."""
    return msg.sec * wire.NS_PER_S + msg.nanosec


def time_seconds(msg: Time) -> float:
    """Float seconds of a builtin_interfaces/Time (nearest float to the nanosecond count)."""
    return (msg.sec * wire.NS_PER_S + msg.nanosec) / 1e9


def stamp_ns(msg) -> int:
    """Integer nanoseconds of ``msg.header.stamp``."""
    s = msg.header.stamp
    return s.sec * wire.NS_PER_S + s.nanosec


def duration_msg_from_ns(ns: int) -> Duration:
    sec, nanosec = wire.split_nanoseconds(ns)
    return Duration(sec=sec, nanosec=nanosec)


def duration_ns(msg: Duration) -> int:
    return msg.sec * wire.NS_PER_S + msg.nanosec


# ---- packing helpers --------------------------------------------------------------------------
_NAME_LISTS: dict[tuple[tuple[int, ...], tuple[str, ...]], list[str]] = {}


def _name_list(nodes: Iterable[int],
               components: tuple[str, ...]) -> tuple[tuple[int, ...], list[str]]:
    key_nodes = nodes if type(nodes) is tuple else tuple(int(j) for j in nodes)
    key = (key_nodes, components)
    names = _NAME_LISTS.get(key)
    if names is None:
        names = list(wire.cached_names(tuple(int(j) for j in key_nodes), components))
        if len(_NAME_LISTS) > 1024:
            _NAME_LISTS.clear()
        _NAME_LISTS[key] = names
    return key_nodes, names


def _values(x, n: int, what: str) -> array.array:
    a = np.ascontiguousarray(x, dtype=np.float64)
    if a.shape != (n, 6):
        raise WireError(f"{what} must have shape ({n}, 6), got {a.shape}")
    if not np.isfinite(a).all():
        raise WireError(f"{what} contains NaN or Inf")
    return array.array("d", a.tobytes())


def _check_finite(a: np.ndarray, what: str) -> None:
    if not np.isfinite(a).all():
        bad = np.flatnonzero(~np.isfinite(a))
        raise WireError(f"{what} contains NaN or Inf (at flat index {bad[:5].tolist()})")


def _gather(flat: np.ndarray, index: np.ndarray | None, n: int) -> np.ndarray:
    if index is None:
        return flat.reshape(n, 6).copy()
    return flat[index]


def pack_state(
    msg: JointState | None,
    stamp_s: float,
    nodes: Sequence[int],
    strain: np.ndarray,
    strain_rate: np.ndarray,
) -> JointState:
    """sensor_msgs/JointState of one segment's state.

    stamp_s: sample time (s); nodes: the segment's global node indices (n,); strain: (n, 6)
    ``[vx, vy, vz, ux, uy, uz]`` (1, rad/m); strain_rate: (n, 6) (1/s, rad/(m s)). ``msg`` is
    reused when given (its name list is shared with a cache: do not mutate it). Raises WireError.
    """
    nodes_t, names = _name_list(nodes, STRAIN_COMPONENTS)
    n = len(nodes_t)
    if msg is None:
        msg = JointState()
    position = _values(strain, n, "strain")
    velocity = _values(strain_rate, n, "strain_rate")
    time_msg(stamp_s, msg.header.stamp)
    if msg.name is not names:
        msg.name = names
    msg.position = position
    msg.velocity = velocity
    if len(msg.effort):
        msg.effort = array.array("d")
    return msg


def unpack_state(msg: JointState) -> tuple[float, tuple[int, ...], np.ndarray, np.ndarray]:
    """(stamp_s, nodes, strain (n, 6), strain_rate (n, 6)) of a state message; raises WireError on
    unknown/duplicate names, wrong array lengths or non-finite values."""
    nodes, index = name_layout(msg.name, STRAIN_COMPONENTS)
    n = len(nodes)
    position = np.frombuffer(msg.position, dtype=np.float64) if len(msg.position) else np.empty(0)
    velocity = np.frombuffer(msg.velocity, dtype=np.float64) if len(msg.velocity) else np.empty(0)
    if position.size != 6 * n or velocity.size != 6 * n:
        raise WireError(
            f"state message has {6 * n} names but {position.size} positions and "
            f"{velocity.size} velocities"
        )
    _check_finite(position, "state position")
    _check_finite(velocity, "state velocity")
    return (time_seconds(msg.header.stamp), nodes, _gather(position, index, n),
            _gather(velocity, index, n))


def channel_names(spans: Sequence[tuple[int, int]]) -> list[str]:
    """Wire names of sensed channels: ``"<j>/vx"`` for a point (first == last), else
    ``"<first>-<last>/vx"`` (the mean over nodes first..last), six components per channel."""
    return [(f"{a}/{c}" if a == b else f"{a}-{b}/{c}")
            for a, b in spans for c in STRAIN_COMPONENTS]


def pack_measurement(
    msg: JointState | None,
    stamp_s: float,
    spans: Sequence[tuple[int, int]],
    strain: np.ndarray | None,
    strain_rate: np.ndarray | None,
) -> JointState:
    """sensor_msgs/JointState of one segment's *measurement* (sparse / noisy sensing).

    spans: (k,) (first, last) global node spans of the channels; strain (k, 6); strain_rate
    (k, 6) or None (empty ``velocity``: the driver sends no rates). ``strain is None`` packs a
    gap (a dropped sample in lockstep): the stamp with empty name, position and velocity.
    Full point sensing with rates gives the same names as :func:`pack_state`. Raises WireError.
    """
    if msg is None:
        msg = JointState()
    time_msg(stamp_s, msg.header.stamp)
    if strain is None:
        msg.name, msg.position, msg.velocity = [], array.array("d"), array.array("d")
    else:
        spans = tuple((int(a), int(b)) for a, b in spans)
        msg.name = channel_names(spans)
        msg.position = _values(strain, len(spans), "strain")
        msg.velocity = (array.array("d") if strain_rate is None else
                        _values(strain_rate, len(spans), "strain_rate"))
    if len(msg.effort):
        msg.effort = array.array("d")
    return msg


def unpack_measurement(
    msg: JointState,
) -> tuple[float, tuple[tuple[int, int], ...], np.ndarray, np.ndarray | None]:
    """(stamp_s, spans (k,) sorted, strain (k, 6), strain_rate (k, 6) or None) of a state message in
    either form (``"<j>/vx"`` or ``"<first>-<last>/vx"`` channels); k = 0 (no names) is a gap.
    velocity may be empty (no rates). Raises WireError."""
    names = list(msg.name)
    position = np.frombuffer(msg.position, dtype=np.float64) if len(msg.position) else np.empty(0)
    velocity = np.frombuffer(msg.velocity, dtype=np.float64) if len(msg.velocity) else np.empty(0)
    spans: list[tuple[int, int]] = []
    where: dict[tuple[int, int], list[int]] = {}
    column = {c: i for i, c in enumerate(STRAIN_COMPONENTS)}
    for flat, name in enumerate(names):
        head, _, comp = str(name).partition("/")
        first, dash, last = head.partition("-")
        try:
            span = (int(first), int(last) if dash else int(first))
        except ValueError:
            raise WireError(f"state name {name!r} is not '<node>/<component>' or "
                            f"'<first>-<last>/<component>'") from None
        if comp not in column or span[0] > span[1] or span[0] < 0:
            raise WireError(f"state name {name!r}: bad span or component")
        if span not in where:
            spans.append(span)
            where[span] = [-1] * 6
        if where[span][column[comp]] >= 0:
            raise WireError(f"duplicate state name {name!r}")
        where[span][column[comp]] = flat
    spans.sort()  # channels in increasing node order, whatever the order of the names
    k = len(spans)
    if any(i < 0 for span in spans for i in where[span]):
        raise WireError("a state channel lacks some of its six components")
    if position.size != 6 * k or velocity.size not in (0, 6 * k):
        raise WireError(f"state message has {6 * k} names but {position.size} positions and "
                        f"{velocity.size} velocities")
    _check_finite(position, "state position")
    _check_finite(velocity, "state velocity")
    index = np.array([where[span] for span in spans], dtype=int).reshape(k, 6)
    rate = velocity[index] if velocity.size else None
    return time_seconds(msg.header.stamp), tuple(spans), position[index], rate


def pack_command(
    stamp_s: float,
    nodes: Sequence[int],
    actuation: np.ndarray,
    msg: JointState | None = None,
) -> JointState:
    """sensor_msgs/JointState of one segment's command.

    stamp_s: the stamp of the state it answers (s); nodes (n,); actuation (n, 6)
    ``[fx, fy, fz, mx, my, mz]``, N and N m (active_stress) or N/m and N m/m (distributed_load),
    local frame, in ``effort``. Raises WireError.
    """
    nodes_t, names = _name_list(nodes, ACTUATION_COMPONENTS)
    if msg is None:
        msg = JointState()
    effort = _values(actuation, len(nodes_t), "actuation")
    time_msg(stamp_s, msg.header.stamp)
    if msg.name is not names:
        msg.name = names
    msg.effort = effort
    if len(msg.position):
        msg.position = array.array("d")
    if len(msg.velocity):
        msg.velocity = array.array("d")
    return msg


def unpack_command(msg: JointState, expected_nodes: Sequence[int]) -> tuple[float, np.ndarray]:
    """(stamp_s, actuation (n, 6)) in the order of ``expected_nodes``.

    Raises WireError when the names are not exactly the actuation names of ``expected_nodes`` (any
    order), the effort length differs, or a value is NaN/Inf.
    """
    nodes, index = name_layout(msg.name, ACTUATION_COMPONENTS)
    expected = tuple(int(j) for j in expected_nodes)
    n = len(expected)
    if nodes != expected:
        if set(nodes) != set(expected) or len(nodes) != n:
            raise WireError(
                f"command names cover nodes {sorted(nodes)}, expected {sorted(expected)}"
            )
        # same node set, another order: reorder the rows
        row = {j: i for i, j in enumerate(nodes)}
        base = np.arange(6 * n).reshape(n, 6) if index is None else index
        index = base[[row[j] for j in expected]]
    effort = np.frombuffer(msg.effort, dtype=np.float64) if len(msg.effort) else np.empty(0)
    if effort.size != 6 * n:
        raise WireError(f"command message has {6 * n} names but {effort.size} efforts")
    _check_finite(effort, "command effort")
    return time_seconds(msg.header.stamp), _gather(effort, index, n)


def pack_reference(
    times: np.ndarray,
    nodes: Sequence[int],
    strain: np.ndarray,
    strain_rate: np.ndarray | None = None,
    strain_accel: np.ndarray | None = None,
) -> JointTrajectory:
    """trajectory_msgs/JointTrajectory of one segment's reference over sample times.

    times: (T,) s, strictly increasing; header.stamp = times[0], each point's time_from_start =
    times[i] - times[0] (exact integer nanoseconds). strain / strain_rate / strain_accel:
    (T, n, 6) in positions / velocities / accelerations (rate and accel optional). Raises WireError.
    """
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    nodes_t, names = _name_list(nodes, STRAIN_COMPONENTS)
    n = len(nodes_t)
    T = t.size
    if T == 0:
        raise WireError("reference needs at least one sample time")
    _check_finite(t, "reference times")
    ns = [wire.seconds_to_nanoseconds(x) for x in t]
    if any(b <= a for a, b in zip(ns, ns[1:])):
        raise WireError("reference times must be strictly increasing (at nanosecond resolution)")

    def block(x, what):
        if x is None:
            return None
        a = np.ascontiguousarray(x, dtype=np.float64)
        if a.shape != (T, n, 6):
            raise WireError(f"{what} must have shape ({T}, {n}, 6), got {a.shape}")
        _check_finite(a, what)
        return a.reshape(T, 6 * n)

    pos, vel, acc = (block(strain, "reference strain"),
                     block(strain_rate, "reference strain_rate"),
                     block(strain_accel, "reference strain_accel"))
    if pos is None:
        raise WireError("reference strain is required")
    msg = JointTrajectory()
    time_msg_from_ns(ns[0], msg.header.stamp)
    msg.joint_names = list(names)
    points = []
    for i in range(T):
        p = JointTrajectoryPoint()
        p.positions = array.array("d", pos[i].tobytes())
        if vel is not None:
            p.velocities = array.array("d", vel[i].tobytes())
        if acc is not None:
            p.accelerations = array.array("d", acc[i].tobytes())
        sec, nanosec = wire.split_nanoseconds(ns[i] - ns[0])
        p.time_from_start.sec = sec
        p.time_from_start.nanosec = nanosec
        points.append(p)
    msg.points = points
    return msg


def unpack_reference(
    msg: JointTrajectory,
) -> tuple[np.ndarray, tuple[int, ...], np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(times (T,) s, nodes, strain (T, n, 6), strain_rate (T, n, 6) | None, strain_accel | None).

    A field is None when every point leaves it empty; a field present in some points but not in
    others, a wrong length, non-increasing times or a NaN/Inf raise WireError.
    """
    nodes, index = name_layout(msg.joint_names, STRAIN_COMPONENTS)
    n = len(nodes)
    m = 6 * n
    T = len(msg.points)
    if T == 0:
        raise WireError("reference trajectory has no points")
    start = time_ns(msg.header.stamp)
    t_ns = np.array([start + duration_ns(p.time_from_start) for p in msg.points], dtype=np.int64)
    if T > 1 and not (np.diff(t_ns) > 0).all():
        raise WireError("reference points' time_from_start must be strictly increasing")

    def field(attr: str, required: bool):
        lengths = {len(getattr(p, attr)) for p in msg.points}
        if lengths == {0} and not required:
            return None
        if lengths != {m}:
            raise WireError(f"reference {attr} lengths {sorted(lengths)} do not match "
                            f"{m} joint names")
        flat = np.frombuffer(b"".join(getattr(p, attr).tobytes() for p in msg.points),
                             dtype=np.float64)
        flat = flat.reshape(T, m)
        _check_finite(flat, f"reference {attr}")
        if index is None:
            return flat.reshape(T, n, 6).copy()
        return flat[:, index]

    times = t_ns / 1e9
    return (times, nodes, field("positions", True), field("velocities", False),
            field("accelerations", False))


# ---- signed diagnostics (arm_interface.command_auth, the run's documents) ----------------------
def _statuses(msg) -> list[tuple]:
    out = []
    for st in msg.status:
        level = st.level
        level = int.from_bytes(level, "little") if isinstance(level, (bytes, bytearray)) \
            else int(level)
        out.append((level, st.name, st.message, st.hardware_id,
                    tuple((kv.key, kv.value) for kv in st.values)))
    return out


def sign_diagnostics(key: bytes, msg) -> None:
    """Put the run's tag of a diagnostic_msgs/DiagnosticArray in its header.frame_id."""
    from arm_interface import command_auth

    msg.header.frame_id = command_auth.diagnostics_tag(key, stamp_ns(msg), _statuses(msg))


def diagnostics_signed_by(key: bytes, msg) -> bool:
    """Whether a DiagnosticArray carries the run's tag (sign_diagnostics) under ``key``. Never
    raises: a message that cannot be read as statuses is not signed."""
    from arm_interface import command_auth

    try:
        statuses = _statuses(msg)
        stamp = stamp_ns(msg)
    except (TypeError, ValueError, AttributeError, OverflowError):
        return False
    return command_auth.verify_diagnostics(key, stamp, statuses, msg.header.frame_id)
