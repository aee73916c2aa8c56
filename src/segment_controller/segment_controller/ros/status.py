"""Status reporting of a segment controller node (segment_controller.ros.controller_node):
rejected messages counted per kind and said in the log, throttled, and the node's statuses on
/diagnostics (``soft_arm/segment_controller_<k>``, signed with the segment key)."""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from arm_interface import intake, wire
from arm_interface.ros_wire import sign_diagnostics

NODE_NAME = "segment_controller"
#: kinds of rejected message a controller reports (arm_interface.intake)
REJECTION_KINDS = (intake.MALFORMED, intake.UNTAGGED, intake.REPLAYED, intake.LAYOUT,
                   intake.NONFINITE)
#: s between two /diagnostics messages of a controller's rejections while they grow
REJECTIONS_PERIOD_S = 1.0


class StatusReporting:
    """The rejection counts and /diagnostics statuses of SegmentControllerNode (a mixin of the
    node: it uses the node's rejections, next_rejections_report, last_stamp_ns, key,
    segment_index, diagnostics_pub and logger)."""

    def _guard(self, callback):
        """``callback`` that survives any message (arm_interface.intake.guarded)."""
        return intake.guarded(callback, self._on_callback_error)

    def _on_callback_error(self, exc: BaseException) -> None:
        self._rejected(intake.MALFORMED, f"rejected a message that could not be read "
                                         f"({type(exc).__name__}: {exc})")

    def _rejected(self, kind: str, line: str) -> None:
        """Count one rejected message of ``kind`` and say so (throttled: a flood is one line a
        second, the counts go to /diagnostics)."""
        count = self.rejections.add(kind)
        self.get_logger().warning(f"{line} ({count} {kind} so far)", throttle_duration_sec=1.0)

    @property
    def rejected_states(self) -> int:
        """States dropped because their tag does not verify."""
        return self.rejections.counts[intake.UNTAGGED]

    def _publish_status(self, level: bytes, message: str, values: dict) -> None:
        """One status of this controller on /diagnostics, stamped with the newest state
        answered, signed with the segment key."""
        msg = DiagnosticArray()
        if self.last_stamp_ns is not None:
            msg.header.stamp.sec, msg.header.stamp.nanosec = wire.split_nanoseconds(
                self.last_stamp_ns)
        msg.status = [DiagnosticStatus(
            level=level, name=f"soft_arm/{NODE_NAME}_{self.segment_index}", message=message,
            hardware_id=f"{NODE_NAME}_{self.segment_index}",
            values=[KeyValue(key=key, value=str(v)) for key, v in values.items()])]
        if self.key is not None:
            sign_diagnostics(self.key, msg)
        self.diagnostics_pub.publish(msg)

    def publish_rejections(self, now: float, final: bool = False) -> None:
        """The rejection counts on /diagnostics (signed with the segment key), when they grew
        and REJECTIONS_PERIOD_S passed since the last report, or at exit (``final``)."""
        if not self.rejections.unpublished() and not (final and self.rejections.total):
            return
        if not final and now < self.next_rejections_report:
            return
        self.next_rejections_report = now + REJECTIONS_PERIOD_S
        self.rejections.published()
        values = self.rejections.as_values(REJECTION_KINDS)
        self._publish_status(DiagnosticStatus.WARN, f"{values['rejected_messages']} messages "
                             f"rejected" + (" (final)" if final else ""), values)
