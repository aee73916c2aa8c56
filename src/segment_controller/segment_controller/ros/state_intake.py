"""State intake of a segment controller node (segment_controller.ros.controller_node): a
state's bytes read (the full layout from numpy views, anything else deserialized), its tag and
freshness checked, its layout checked, then handed to the node's answer."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sensor_msgs.msg import JointState

from arm_interface import command_auth, intake
from arm_interface.ros_wire import WireError, stamp_ns, unpack_measurement, unpack_state
from arm_interface.wire_bytes import all_finite


@dataclass(frozen=True)
class Measurement:
    """One segment's received sample, as SegmentEstimator.update takes it (the fields of
    cosserat_sim.sensors.SegmentMeasurement; the controller does not import the plant).
    t (s); spans (k,) (first, last) global nodes; strain (k, 6) (1, 1/m); rate (k, 6) (per s)
    or None."""

    t: float
    segment: int
    spans: tuple
    strain: np.ndarray
    rate: np.ndarray | None


class StateIntake:
    """The state callbacks of SegmentControllerNode (a mixin of the node: it uses the node's
    key, freshness, last_stamp_ns, estimator, state_reader, nodes, segment_index, driver,
    _rejected and _answer)."""

    def _measurement(self, msg: JointState):
        """(t, SegmentMeasurement or None for a gap) of a state, for the estimator.
        Raises WireError."""
        t, spans, strain, rate = unpack_measurement(msg)
        if not spans:
            return t, None
        if spans[0][0] < self.nodes[0] or spans[-1][1] > self.nodes[-1] or any(
                a > b for a, b in spans):
            raise WireError(f"state channels {spans} are not within this segment's nodes "
                            f"{self.nodes[0]}..{self.nodes[-1]}")
        return t, Measurement(t, self.segment_index, spans, strain, rate)

    def _on_state_bytes(self, data: bytes) -> None:
        """A state's bytes: the expected full layout (every node, with rates) is read from numpy
        views; anything else (sparse or rate-less sensing, gaps, a stranger) is deserialized
        and goes through _on_state, which names what is wrong."""
        fast = None
        if self.estimator is None:
            try:
                fast = self.state_reader.read(data)
            except Exception:  # noqa: BLE001 - any bytes: the general path names what is wrong
                fast = None
        if fast is None:
            from rclpy.serialization import deserialize_message

            try:
                msg = deserialize_message(data, JointState)
            except Exception as exc:  # noqa: BLE001 - bytes no JointState
                self._rejected(intake.MALFORMED, f"rejected state: not a JointState ({exc})")
                return
            self._on_state(msg)
            return
        view, strain = fast
        t_ns = view.stamp_ns
        if self.key is not None:
            if not self.state_reader.tagged_by(self.key, view):
                self._untagged_state(t_ns)
                return
            if not self._fresh_state(t_ns):
                return
        elif t_ns == self.last_stamp_ns:
            return  # a repeat: answered already
        self.driver.arm()
        rate = view.velocity.reshape(-1, 6)  # read-only, on the bytes: the law keeps no rate
        if not all_finite(strain, rate):
            self._rejected(intake.NONFINITE, f"rejected state at t = {t_ns / 1e9:.6f} s: NaN or "
                                             f"Inf")
            return
        self._answer(t_ns, strain, rate, None)

    def _fresh_state(self, t_ns: int) -> bool:
        """Whether a tagged state stamped ``t_ns`` is newer than every one accepted (then it is
        accepted); else it is a replay, counted, and the law does not restart on it."""
        if self.freshness.is_fresh("state", t_ns):
            self.freshness.accept("state", t_ns)
            return True
        self._rejected(intake.REPLAYED, (
            f"rejected state at t = {t_ns / 1e9:.6f} s: not newer than the newest accepted "
            f"(t = {self.freshness.newest('state') / 1e9:.6f} s), a replay"))
        return False

    def _untagged_state(self, t_ns: int) -> None:
        self._rejected(intake.UNTAGGED, f"dropped a state at t = {t_ns / 1e9:.6f} s not tagged "
                                        f"by the matched driver")

    def _on_state(self, msg: JointState) -> None:
        t_ns = stamp_ns(msg)
        if self.key is not None:
            if not command_auth.verify(self.key, t_ns, msg.name,
                                       bytes(msg.position) + bytes(msg.velocity),
                                       msg.header.frame_id):
                self._untagged_state(t_ns)
                return
            if not self._fresh_state(t_ns):
                return
        elif t_ns == self.last_stamp_ns:
            return  # a repeat: answered already
        self.driver.arm()
        strain = rate = measurement = None
        try:
            if self.estimator is not None:
                _, measurement = self._measurement(msg)
            else:
                _, nodes, strain, rate = unpack_state(msg)
                if nodes != self.nodes:
                    raise WireError(f"state covers nodes {nodes}, this segment owns {self.nodes}")
        except WireError as exc:
            self._rejected(intake.LAYOUT, f"rejected state at t = {t_ns / 1e9:.6f} s: {exc}")
            return
        self._answer(t_ns, strain, rate, measurement)
