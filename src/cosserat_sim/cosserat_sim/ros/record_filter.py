"""What of the wire the recorder writes as the run's own (cosserat_sim.ros.recorder_node).

With the run key (environment SOFT_ARM_RUN_KEY): a state or command whose HMAC tag is not its
segment's is not written, only counted (``unauthentic``); a genuine one whose stamp is not newer
than the newest written on its topic is a replay, counted (``replayed``), not written
(arm_interface.intake.Freshness). The run's documents (``<ns>/scenario``, ``<ns>/description``,
``<ns>/goal_status`` and ``/diagnostics``) are written only when signed with the run's document
key, or, for a segment controller's own diagnostics, with its segment key
(arm_interface.command_auth).
"""
from __future__ import annotations

import struct

from arm_interface import command_auth, intake, wire
from arm_interface.ros_wire import diagnostics_signed_by
from arm_interface.wire_bytes import TagCheck


class RunFilter:
    """Wraps the recorder's ``write(topic, data, log_ns, publish_ns, k)`` so that only the run's
    own reaches the bag. ``tags``: the run's segment tags (None: no run key, states and commands
    are not checked); ``document_key``: the run's document key (None: documents not checked);
    ``namespace``: the wire namespace."""

    def __init__(self, tags: TagCheck | None, document_key: bytes | None,
                 namespace: str) -> None:
        self.tags = tags
        self.document_key = document_key
        self.namespace = namespace
        self.unauthentic = 0
        self.replayed = 0
        self.freshness = intake.Freshness()  # per tagged state and command topic

    def authentic_writer(self, k: int, kind: str, write_through):
        """``write_through`` for segment k's ``kind`` topic that drops (and counts) what its tag
        does not prove to be the run's own, and a genuine message not newer than the newest
        written on the topic (a replay)."""
        authentic = self.tags.authentic
        freshness = self.freshness

        def write(topic: str, data: bytes, log_ns: int, publish_ns: int, seg: int) -> None:
            if not authentic(k, kind, data):
                self.unauthentic += 1
                return
            # a tag verified, so the bytes are a well-formed JointState: the stamp follows the
            # 4-byte encapsulation header (int32 sec, uint32 nanosec)
            sec, nanosec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
            stamp = sec * 1_000_000_000 + nanosec
            if not freshness.is_fresh(topic, stamp):
                self.replayed += 1
                return
            freshness.accept(topic, stamp)
            write_through(topic, data, log_ns, publish_ns, seg)
        return write

    def documents(self) -> tuple[str, ...]:
        """The topics whose messages must carry the run's document tag."""
        return (wire.DIAGNOSTICS_TOPIC, self.namespace + "/scenario",
                self.namespace + "/description", self.namespace + wire.GOAL_STATUS_SUFFIX)

    def document_writer(self, topic: str, cls, write_through):
        """``write_through`` for a run document's topic (messages of class ``cls``) that drops
        (and counts) what the run's document key did not sign."""
        from rclpy.serialization import deserialize_message

        key = self.document_key

        segment_keys = self.tags.keys if self.tags is not None else {}

        def signed(data: bytes) -> bool:
            try:
                msg = deserialize_message(data, cls)
            except Exception:  # noqa: BLE001 - bytes that are no such message: not the run's
                return False
            if topic == wire.DIAGNOSTICS_TOPIC:
                return diagnostics_signed_by(key, msg) or _controller_signed(msg, segment_keys)
            return command_auth.verify_json(key, topic, msg.data)

        def write(topic_: str, data: bytes, log_ns: int, publish_ns: int, seg: int) -> None:
            if signed(data):
                write_through(topic_, data, log_ns, publish_ns, seg)
            else:
                self.unauthentic += 1
        return write


def _controller_signed(msg, segment_keys: dict[int, bytes]) -> bool:
    """Whether a DiagnosticArray is segment controller k's own report (its statuses named
    ``soft_arm/segment_controller_<k>``), signed with segment k's key."""
    prefix = "soft_arm/segment_controller_"
    try:
        names = {st.name for st in msg.status}
        if len(names) != 1:
            return False
        name = next(iter(names))
        if not name.startswith(prefix) or not name[len(prefix):].isdigit():
            return False
        key = segment_keys.get(int(name[len(prefix):]))
    except (TypeError, ValueError, AttributeError):
        return False
    return key is not None and diagnostics_signed_by(key, msg)

