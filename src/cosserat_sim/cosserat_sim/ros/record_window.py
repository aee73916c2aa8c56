"""Recorder back-pressure of the simulator node (cosserat_sim.ros.simulator_node): a mixin of
SimulatorNode, split off so that the lockstep's wait for the recorder reads in one place.

In lockstep, sample i is published only once the recorder acknowledged sample i -
``record_window`` on ``<ns>/recorder/ack`` (std_msgs/Int64, ns; READY = -1 before step 0) and,
when it says so on ``<ns>/recorder/held``, holds that sample's /clock and every command taken up
to it (cosserat_sim.ros.record_coverage); the run ends only once the last sample is held. A
stalled recorder thus pauses the run (``recorder_stalls``) instead of losing samples. In real
time the recorder never paces the run; only its lag (steps) is kept.

The host (SimulatorNode) owns ``t_ns``, ``step_index``, ``dt``, ``done``, ``started`` and the
``finishing`` / ``to_publish`` flags, and provides ``_pump`` and ``_finish_run``.
"""
from __future__ import annotations

import time as wallclock

from std_msgs.msg import Int64, Int64MultiArray

from arm_interface import intake, wire
from arm_interface.ros_liveness import leased_qos
from cosserat_sim.ros.record_coverage import RECORDER_HELD_SUFFIX, Coverage
from cosserat_sim.ros.startup import RECORDER_ACK_SUFFIX


class RecordWindow:
    """How SimulatorNode keeps at most ``record_window`` samples ahead of the recorder."""

    def _init_record_window(self, ns: str) -> None:
        """The recorder's subscriptions (when it is waited for) and the bookkeeping of its
        acknowledgements; ``ns``: the wire namespace."""
        # the recorder's acknowledgements (lockstep back-pressure, DESIGN.md section 6)
        self.recorder = "recorder" if "recorder" in self.wait.observers else None
        self.record_ack_ns = -1
        self.record_lag_max = 0
        self.last_ack_wall: float | None = None  # perf_counter of the newest acknowledgement
        self.recorder_ready = False  # an acknowledgement came (READY before step 0: -1)
        self.ready_warned = False
        self.ack_sub = None
        if self.recorder is not None:
            self.ack_sub = self.create_subscription(
                Int64, wire.normalize_namespace(ns) + RECORDER_ACK_SUFFIX,
                intake.guarded(self._on_record_ack, self._on_ack_error), leased_qos())
        # and what it holds of /clock and the commands (cosserat_sim.ros.record_coverage)
        self.coverage: Coverage | None = Coverage(self.n_segments)
        self.held_sub = None
        if self.recorder is not None:
            self.held_sub = self.create_subscription(
                Int64MultiArray, wire.normalize_namespace(ns) + RECORDER_HELD_SUFFIX,
                intake.guarded(self._on_record_held, self._on_ack_error), leased_qos())
        self.ignored_acks = 0
        self.finishing = False  #: the last sample is out; waiting for the recorder to hold it
        self.to_publish = False  #: stepped to step_index; its sample waits for the recorder
        self.blocked_since: float | None = None  #: waiting for the recorder since (wall, s)
        self.record_stalls = 0  #: times lockstep paused for the recorder

    def _recorder_holds(self, step: int) -> bool:
        """Whether the recorder acknowledged the sample of ``step`` (always, without one): its
        states, and its /clock and every command taken up to it when the recorder says what it
        holds of those (cosserat_sim.ros.record_coverage)."""
        if self.recorder is None or self.record_window <= 0 or step < 0:
            return True
        t_ns = wire.seconds_to_nanoseconds(step * self.dt)
        return self.record_ack_ns >= t_ns and (self.coverage is None or self.coverage.holds(t_ns))

    def _blocked(self) -> None:
        now = wallclock.perf_counter()
        if self.blocked_since is None:
            self.blocked_since = now
            self.record_stalls += 1

    def _finish_when_recorded(self) -> None:
        if self.done.done():
            return
        if self.mode == "lockstep" and not self._recorder_holds(self.step_index):
            self._blocked()
            return
        self.blocked_since = None
        self._finish_run(wallclock.perf_counter())

    def _on_ack_error(self, exc: BaseException) -> None:
        self.ignored_acks += 1
        self.get_logger().warning(f"ignored an unreadable acknowledgement ({type(exc).__name__}: "
                                  f"{exc})", throttle_duration_sec=1.0)

    def _on_record_ack(self, msg: Int64) -> None:
        if msg.data > self.t_ns or msg.data < -1:  # -1: the recorder's READY
            # no recorder acknowledges a sample not yet published: not the recorder's
            self.ignored_acks += 1
            self.get_logger().warning(
                f"ignored an acknowledgement of t = {msg.data / 1e9:.9f} s, beyond the newest "
                f"sample published (t = {self.t_ns / 1e9:.9f} s)", throttle_duration_sec=1.0)
            return
        self.last_ack_wall = wallclock.perf_counter()
        self.recorder_ready = True
        if msg.data <= self.record_ack_ns:
            return
        self.record_ack_ns = int(msg.data)
        if self.done.done() or not self.started:
            return
        if self.finishing:
            self._finish_when_recorded()
        elif self.to_publish:
            self._pump()

    def _on_record_held(self, msg: Int64MultiArray) -> None:
        if self.coverage is None:
            return
        advanced = self.coverage.update(msg.data, self.t_ns)
        if advanced is None:  # not a recorder's: the wrong length, or a stamp not yet published
            self.ignored_acks += 1
            return
        if not advanced or self.done.done() or not self.started:
            return
        if self.finishing:
            self._finish_when_recorded()
        elif self.to_publish:
            self._pump()

    def _note_record_lag(self) -> None:
        """The recorder's lag behind the sample just published (steps), for the reports."""
        if self.recorder is not None and self.record_ack_ns >= 0:
            lag = self.step_index - int(round(self.record_ack_ns / 1e9 / self.dt))
            self.record_lag_max = max(self.record_lag_max, lag)
