"""Node ``segment_controller_<k>``: the decentralized law of one segment over DDS.

Structurally local (DESIGN.md section 1): the law object is built from ``arm.segment(k)`` alone,
and the node subscribes to nothing but its own ``<ns>/segment_<k>/state`` and
``<ns>/segment_<k>/reference`` (plus /clock, for sim time). On each state sample (stamp t_i) it
computes SegmentController.command(strain, rate, reference(t_i), reference(t_{i+1})) from the
reference trajectory it holds and publishes ``<ns>/segment_<k>/command`` stamped t_i.

Rejoin: the law starts on the first sample this process answers (t_0, or any t_i when it was
started mid-run to replace a failed controller) and restarts the same way after a gap in the
sample stamps: BDF reference history at rest on the current reference, error integral zero.

Parameters: ``segment`` (1..n_segments), the gains ``p1 v1 p2 v2 km1 km2 i1 i2``,
``reference_rate`` (bdf | analytic), ``law_backend`` (compiled | python: the same floats,
segment_controller.law_kernel; default compiled) and the arm parameters
(arm_interface.ros_params.ARM_PARAMETERS: arm, actuation, n_nodes, dt, tip_radius, namespace:
the controller's model of the arm). It never reads its clock (everything is keyed on the state
stamps), so it runs without ``use_sim_time``: a /clock subscription would only wake it once more
per step.
``answer_deadline_s`` (s, default 0 = off; soft-arm launch sets the sample period dt in real-time
mode): the integral skips a sample whose answer this process estimates to go out late
(segment_controller.deadline: from the state stamps and its own monotonic clock), as the driver
does not apply it. The node is named ``segment_controller_<segment>``
unless remapped (``-r __node:=...``), so config/nodes.yaml's per-node keys apply to
``ros2 run segment_controller segment_controller --ros-args -p segment:=3``.
Run: ``python -m segment_controller.ros.controller_node --ros-args -p segment:=3
-r __ns:=/arm``

Only the matched driver, only once: with a segment key (environment, arm_interface.command_auth)
a state or reference whose tag does not verify is dropped, and so is a tagged state whose stamp
is not newer than the newest accepted, or a tagged reference window that does not start after
the newest held (a replay: arm_interface.intake.Freshness); every command is tagged. Without a
key a state stamp that is not the next sample (a jump ahead or back) restarts the law and only
an exact repeat is skipped, so no untagged stamp, however far in the future, silences the
controller. Every callback survives any bytes (arm_interface.intake.guarded); rejections are
counted per kind and published on /diagnostics (``soft_arm/segment_controller_<k>``, signed
with the segment key) at most once a second while they grow, and at exit. The node exits (0)
when the driver has been gone from the graph for 1 s, and on SIGINT/SIGTERM.
"""
from __future__ import annotations

from arm_interface.early_stop import stop_quietly_while_starting

# a stop while the imports below run: one line, no traceback
stop_quietly_while_starting("segment_controller.ros.controller_node", "segment_controller")

import os
import sys
import time
from dataclasses import asdict

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from arm_interface import command_auth, intake, wire
from arm_interface.config import ParameterError
from arm_interface.ros_executor import make_executor, spin_until
from arm_interface.ros_lifecycle import StopSignal, close_node, freeze_heap
from arm_interface.ros_liveness import DriverWatch
from arm_interface.ros_params import (
    arm_from_parameters,
    declare_arm_parameters,
    declare_typed,
    exit_on_config_error,
)
from arm_interface.ros_wire import WireError, qos_profile
from arm_interface.wire_bytes import SegmentCommandWriter, SegmentReader
from reference_gen.scenarios import SegmentReference
from segment_controller.deadline import DeadlineMonitor
from segment_controller.law import LAW_BACKENDS, SegmentController
from segment_controller.ros import declare_gain_parameters
from segment_controller.ros.command_readers import CommandReaders
from segment_controller.ros.parameters import declare_estimator, declare_law_options, retune
from segment_controller.ros.reference_windows import (
    STAMP_TOLERANCE_NS,
    ReferenceWindow,
    ReferenceWindows,
    UntaggedWindow,
)
from segment_controller.ros.state_intake import Measurement, StateIntake
from segment_controller.ros.status import NODE_NAME, StatusReporting


def node_name(args: list[str] | None = None) -> str:
    """``segment_controller_<segment>`` from the ``segment`` parameter of the command line or
    params file (read by a short-lived probe node), or NODE_NAME when the name is remapped or
    no segment is given."""
    from rclpy.parameter import Parameter

    if any(a.startswith("__node:=") or ":__node:=" in a or a.startswith("__name:=")
           for a in (sys.argv if args is None else args)):
        # remapped: the name is given. No probe node: it would carry the remapped name, and a
        # driver that saw it appear and vanish would take this controller for dead
        return NODE_NAME
    probe = rclpy.create_node(NODE_NAME, allow_undeclared_parameters=True,
                              automatically_declare_parameters_from_overrides=True)
    try:
        if probe.get_name() != NODE_NAME:  # -r __node:=... wins
            return NODE_NAME
        param = probe.get_parameter_or("segment", Parameter("segment", value=None))
        value = param.value
        if isinstance(value, int) and not isinstance(value, bool) and value >= 1:
            return f"{NODE_NAME}_{value}"
        return NODE_NAME
    finally:
        probe.destroy_node()


class SegmentControllerNode(StateIntake, StatusReporting, CommandReaders, Node):
    """The law of one segment over DDS (module docstring); the state callbacks, the status
    reporting and the command-reader wait are its mixins (state_intake, status,
    command_readers)."""


    def __init__(self, name: str = NODE_NAME) -> None:
        super().__init__(name)
        self.segment_index = declare_typed(self, "segment", 0, "an integer in 1..n_segments")
        gains = declare_gain_parameters(self)
        timing = declare_typed(self, "timing", "sampled",
                              "sampled: the law on the state at t_i, held over the step")
        if timing != "sampled":
            raise ParameterError("timing", f"expected 'sampled' over the wire, got {timing!r}")
        reference_rate = declare_typed(self, "reference_rate", "bdf",
                                      "bdf (the reference's rate by BDF2 over its samples) or "
                                      "analytic")
        law_backend = declare_typed(self, "law_backend", "compiled",
                                   "compiled (segment_controller.law_kernel) or python (numpy): "
                                   "the same floats")
        if law_backend not in LAW_BACKENDS:
            raise ParameterError("law_backend", f"expected one of {', '.join(LAW_BACKENDS)}, got "
                                                f"{law_backend!r}")
        self.params = declare_arm_parameters(self)
        arm = arm_from_parameters(self.params)
        if not 1 <= self.segment_index <= arm.n_segments:
            raise ParameterError("segment", (
                "missing: expected" if self.segment_index == 0 else "expected") +
                f" an integer in 1..{arm.n_segments} (this arm's segments), got "
                f"{self.segment_index}")
        # the only part of the arm this controller is given: its own sections
        self.controller = SegmentController(arm.segment(self.segment_index), gains, "sampled",
                                            reference_rate, options=declare_law_options(self),
                                            law_backend=law_backend)
        self.estimator = declare_estimator(self, arm.segment(self.segment_index))
        deadline = declare_typed(self, "answer_deadline_s", 0.0, "a number >= 0 (s)")
        if not deadline >= 0.0:
            raise ParameterError("answer_deadline_s", f"expected a number >= 0 (s), got {deadline}")
        self.deadline = DeadlineMonitor(deadline) if deadline > 0.0 else None
        del arm
        self.nodes = tuple(self.controller.nodes)
        ns, k = self.params.namespace, self.segment_index
        self.windows = ReferenceWindows()
        self.rejections = intake.Rejections()
        self.freshness = intake.Freshness()  # tagged states and reference windows
        self.next_rejections_report = 0.0
        self.last_stamp_ns: int | None = None
        self.answered = 0
        self.skipped = 0
        self.rejoins = 0  #: law restarts after a gap in the samples (or a start mid-run)
        # the hot path: states read from their bytes, commands published as bytes
        self.state_reader = SegmentReader(self.nodes, "state")
        self.pub = self.create_publisher(JointState, wire.command_topic(k, ns),
                                         qos_profile("command"))
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, wire.DIAGNOSTICS_TOPIC,
                                                     qos_profile("diagnostics"))
        self.create_subscription(JointTrajectory, wire.reference_topic(k, ns),
                                 self._guard(self._on_reference),
                                 qos_profile("reference", wire.ACTING_READER_DEPTH))
        self.state_subscription = None
        self.reference_received = Future()
        key = os.environ.get(command_auth.SEGMENT_KEY_ENV, "")
        try:
            self.key = bytes.fromhex(key) if key else None
        except ValueError:
            raise ParameterError(command_auth.SEGMENT_KEY_ENV, "expected a hex key") from None
        self.command_writer = SegmentCommandWriter(self.nodes, tagged=self.key is not None)
        self.no_reference_said = False
        #: the newest state, while no window covers it and the next sample: (t_ns, strain,
        #: rate, measurement), answered when such a window arrives
        self.waiting_state: tuple | None = None
        self.driver = DriverWatch(self, wire.state_topic(k, ns), ns)
        self.command_readers = declare_typed(self, "command_readers", -1,
                                             "an integer >= -1 (-1: the driver, and the "
                                             "recorder when one is on the graph)")
        if self.command_readers < -1:
            raise ParameterError("command_readers", f"expected an integer >= -1, got "
                                                    f"{self.command_readers}")
        self.readers_wait_start: float | None = None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(
            f"segment {k}: nodes {self.nodes[0]}..{self.nodes[-1]}, {gains}, law "
            f"{self.controller.law_build}"
            + ("" if self.deadline is None else
               f", answers due within {1e3 * self.deadline.deadline_s:g} ms (real time)"))

    def _on_reference(self, msg: JointTrajectory) -> None:
        try:
            trajectory = ReferenceWindow(msg, self.nodes, self.key)
        except UntaggedWindow as exc:
            self._rejected(intake.UNTAGGED, f"rejected reference: {exc}")
            return
        except (WireError, ValueError) as exc:
            self._rejected(intake.LAYOUT, f"rejected reference: {exc}")
            return
        if self.key is not None:
            start = int(trajectory.t_ns[0])
            if not self.freshness.is_fresh("reference", start):
                self._rejected(intake.REPLAYED, (
                    f"rejected reference window from t = {start / 1e9:.6f} s: it does not start "
                    f"after the newest held (t = {self.freshness.newest('reference') / 1e9:.6f}"
                    f" s), a replay"))
                return
            self.freshness.accept("reference", start)
        self.windows.add(trajectory, -1 if self.last_stamp_ns is None else self.last_stamp_ns)
        waiting, self.waiting_state = self.waiting_state, None
        if waiting is not None:
            # the newest state came before the window that covers it: answer it now (a
            # lockstep driver is still waiting for this answer)
            self._answer(*waiting)
        if self.estimator is not None:
            self.estimator.widen_reference_range(trajectory.strain)
        if not self.reference_received.done():
            self.reference_received.set_result(True)

    def _on_set_parameters(self, parameters):
        """A live retune (``ros2 param set``, segment_controller.ros.parameters.retune): the
        law uses the new gains from the next state on; said in the log and on /diagnostics
        (recorded; /parameter_events carries the change too)."""
        from rcl_interfaces.msg import SetParametersResult

        before = self.controller.gains
        gains, reason = retune(before, [(p.name, p.value) for p in parameters])
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        if gains != before:
            self.controller.set_gains(gains)
            t = ("the start" if self.last_stamp_ns is None
                 else f"t = {self.last_stamp_ns / 1e9:.6f} s")
            old, new = asdict(before), asdict(gains)
            said = ", ".join(f"{k} {old[k]:g} -> {new[k]:g}" for k in new if new[k] != old[k])
            self.get_logger().info(f"segment {self.segment_index}: gains set after {t}: {said}")
            self._publish_status(DiagnosticStatus.OK, f"gains set: {said}", {
                "gains_set_after_t_s": -1.0 if self.last_stamp_ns is None
                else self.last_stamp_ns / 1e9, **new})
        return SetParametersResult(successful=True)

    def subscribe_state(self) -> None:
        """Subscribe to the own state topic: called once the reference is held, so a simulator
        that sees this subscription matched knows the controller can answer step 0."""
        if self.state_subscription is None:
            self.state_subscription = self.create_subscription(
                JointState, wire.state_topic(self.segment_index, self.params.namespace),
                self._guard(self._on_state_bytes),
                qos_profile("state", wire.ACTING_READER_DEPTH), raw=True)

    def _restart_law(self, reference: SegmentReference, t_ns: int) -> None:
        """Start (or rejoin) on this sample: the BDF reference history at rest on its reference
        and the error integral at zero. At t_0 that is the in-process loop's start; after a gap
        (this process restarted mid-run, stalled, or lost samples while the simulator treated
        the segment as failed, zero actuation) it keeps the integral from carrying error that
        built up while the commands were not applied, so the segment rejoins without a kick."""
        if self.last_stamp_ns is not None or t_ns > 0:
            self.rejoins += 1
            since = ("the start" if self.last_stamp_ns is None
                     else f"t = {self.last_stamp_ns / 1e9:.6f} s")
            self.get_logger().warning(
                f"state at t = {t_ns / 1e9:.6f} s after a gap (last answered {since}): law "
                f"restarted (reference history at rest, integral zero)")
        self.controller.reset(reference)
        if self.estimator is not None:
            self.estimator.reset()  # its filter state belongs to the samples before the gap
        if self.deadline is not None:
            self.deadline.reset()

    def _late(self, t: float, taken_up: float) -> bool:
        """Whether the answer to the state stamped t (s), taken up at ``taken_up`` (monotonic
        s), goes out late (DeadlineMonitor); says so, throttled."""
        late = self.deadline.is_late(t, taken_up)
        if late:
            self.get_logger().warning(
                f"answer to t = {t:.6f} s goes out late (the state taken up "
                f"{1e3 * self.deadline.delay_s:.1f} ms behind its rhythm, due within "
                f"{1e3 * self.deadline.deadline_s:.1f} ms): integral frozen for this sample "
                f"({self.deadline.late} late so far)",
                throttle_duration_sec=1.0)
        return late

    def _answer(self, t_ns: int, strain: np.ndarray | None, rate: np.ndarray | None,
                measurement: "Measurement | None") -> None:
        """Run the law on the state stamped ``t_ns`` (ns): strain and rate (n, 6) of every
        node, or the estimator's ``measurement`` (None: a gap); publish the command."""
        t = t_ns / 1e9
        taken_up = time.monotonic()
        now = self.windows.lookup(t_ns)
        nxt = None
        dt_ns = wire.seconds_to_nanoseconds(self.controller.segment.dt)
        if now is not None:
            nxt = self.windows.lookup(t_ns + dt_ns)
        if now is None or nxt is None:
            self.waiting_state = (t_ns, strain, rate, measurement)
            self.skipped += 1
            if not self.no_reference_said:
                self.no_reference_said = True
                self.get_logger().error(
                    f"segment {self.segment_index}: no reference for t = {t:.6f} s and the next "
                    f"sample (reference node gone, or its horizon ran out): not answering; the "
                    f"driver marks this segment failed (zero actuation)")
            return
        self.no_reference_said = False
        self.waiting_state = None
        try:
            if (self.last_stamp_ns is None
                    or abs(t_ns - self.last_stamp_ns - dt_ns) > STAMP_TOLERANCE_NS):
                self._restart_law(now, t_ns)
            in_time = self.deadline is None or not self._late(t, taken_up)
            if self.estimator is None:
                actuation = self.controller.command(strain, rate, now, nxt, integrate=in_time)
            else:
                x, xt = self.estimator.update(measurement, now.strain,
                                              self.controller.law_rate(now))
                self.controller.set_feedback_scale(self.estimator.feedback_scale)
                # a gap is answered from the prediction, the integral frozen (anti-windup)
                actuation = self.controller.command(
                    x, xt, now, nxt, integrate=in_time and measurement is not None,
                    adaptation_error=self.estimator.adaptation_error)
        except ValueError as exc:
            self.get_logger().error(f"law failed at t = {t:.6f} s: {exc}")
            return
        try:
            # stamped with the state's own stamp (exact nanoseconds): the simulator matches it
            data = self.command_writer.encode(t_ns, actuation, self.key)
        except WireError as exc:
            self.get_logger().error(f"law failed at t = {t:.6f} s: {exc}")
            return
        self.last_stamp_ns = t_ns
        self.pub.publish(data)
        self.answered += 1


SUMMARY = """\
One segment's decentralized inverse-dynamics controller: local sensing and local actuation.
Takes its segment's strain state from <ns>/segment_<k>/state and reference from
<ns>/segment_<k>/reference, and answers every state with the segment's actuation (force and
moment per node) on <ns>/segment_<k>/command, from its own gains and its own model of its
sections. One process per segment; its node name is segment_controller_<k>."""


def main(argv: list[str] | None = None) -> int:
    from arm_interface.ros_lifecycle import start_node_process

    start_node_process("segment_controller", argv, package="segment_controller",
                       summary=SUMMARY, example="--ros-args -r __ns:=/arm -r "
                       "__node:=segment_controller_3 -p segment:=3 -p arm:=hydrogel")
    stop = StopSignal()
    node = executor = None
    code = 0
    try:
        name = exit_on_config_error("segment_controller",
                                    lambda: node_name(sys.argv if argv is None else argv))
        node = exit_on_config_error("segment_controller", lambda: SegmentControllerNode(name))
        executor = exit_on_config_error("segment_controller", lambda: make_executor(node))
        gone = Future()

        def watch() -> None:
            node.publish_rejections(time.monotonic())
            if node.driver.check() and not gone.done():
                print(f"{node.get_name()}: the driver is gone ({node.driver.reason}): exiting",
                      file=sys.stderr, flush=True)
                gone.set_result(True)

        readers = Future()

        def watch_readers() -> None:
            watch()
            if gone.done() or node.command_readers_matched(time.monotonic()):
                readers.set_result(not gone.done())

        if (spin_until(executor, node.reference_received, between=watch, stop=stop)
                and spin_until(executor, readers, between=watch_readers, stop=stop,
                               slice_s=0.02) and readers.result()):
            freeze_heap()
            node.subscribe_state()
            spin_until(executor, gone, between=watch, stop=stop)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    except Exception as exc:  # bad parameters or arm: a clear message and a non-zero exit
        print(f"segment_controller: error: {type(exc).__name__}: {exc}", file=sys.stderr,
              flush=True)
        code = 1
    finally:
        if node is not None:
            node.publish_rejections(time.monotonic(), final=True)
        close_node(node, stop, executor, code)
    return code


if __name__ == "__main__":
    sys.exit(main())
