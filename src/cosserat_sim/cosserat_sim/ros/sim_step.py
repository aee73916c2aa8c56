"""One step of the simulator node (cosserat_sim.ros.simulator_node): a mixin of SimulatorNode,
split off so that the lockstep round and the real-time tick read in one place.

Lockstep: ``_pump`` publishes the sample of t_i (``_publish_sample``: /clock, every segment's
state, the backbone) as soon as the recorder allows (cosserat_sim.ros.record_window); the last
segment to answer it triggers ``_advance`` (cosserat_sim.ros.command_intake), which steps the
rod to t_{i+1} with the commands gathered (zero actuation for a segment not heard). Real time:
``_tick`` runs every dt (wall) with the latest fresh command of each segment.

The host (SimulatorNode) owns the plant, the publishers and the run's bookkeeping, and provides
``_fail`` and the reporting (cosserat_sim.ros.sim_reporting).
"""
from __future__ import annotations

import time as wallclock

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus

from arm_interface import command_auth, wire
from arm_interface.ros_wire import pack_measurement, time_msg
from cosserat_sim.errors import SolverError


class SimulatorStep:
    """How SimulatorNode publishes a sample and steps the rod."""

    def _pump(self) -> None:
        """Publish the pending sample as soon as the recorder allows (lockstep: sample i once
        i - record_window is acknowledged; the end once the last one is); while no segment is
        waited for (all failed), step on at once. A loop, not a recursion."""
        while self.to_publish and not self.done.done():
            lockstep = self.mode == "lockstep"
            if lockstep and not self._recorder_holds(self.step_index - self.record_window):
                self._blocked()
                return
            self.blocked_since = None
            self.to_publish = False
            self._publish_sample()
            if self.step_index >= self.n_steps:
                self.finishing = True
                self._finish_when_recorded()
                return
            if lockstep and not self.pending:
                if not self.all_failed_said:
                    self.all_failed_said = True
                    message = (f"all segments failed {sorted(self.failed)}: stepping on at full "
                               f"speed with zero actuation")
                    self.get_logger().error(message)
                    self._publish_diagnostics(DiagnosticStatus.WARN, message)
                self._advance()

    def _publish_sample(self) -> None:
        """Publish /clock, every segment's state and the backbone at t_i = step_index * dt."""
        t = self.step_index * self.dt
        self.prev_t_ns = self.t_ns if self.step_index > 0 else -1
        self.t_ns = wire.seconds_to_nanoseconds(t)
        time_msg(t, self.clock_msg.clock)
        self.clock_pub.publish(self.clock_msg)
        self.heartbeat.beat()
        strain, rate = self.sim.strains, self.sim.strain_rates
        for k in self.segments:
            self.answered[k] = False
        self.pending = set(self.segments) - self.failed
        # the answers to the last sample are never waited for (nor warned about)
        self.waiting = self.mode == "lockstep" and self.step_index < self.n_steps
        self.publish_wall = wallclock.perf_counter()
        measured = None if self.sensors is None else self.sensors.measure(t, strain, rate)
        for k in self.segments:
            rows = self.row_slices[k]
            if measured is None:
                self.state_pubs[k].publish(self.state_writers[k].encode(
                    self.t_ns, strain[rows], rate[rows],
                    None if self.keys is None else self.keys[k]))
                continue
            if measured[k - 1] is None and self.mode == "realtime":
                self.sensor_dropped[k] += 1
                continue  # a dropped sample: nothing arrives
            # (a dropped sample in lockstep: a gap, the stamp and no channels, still answered)
            m = measured[k - 1]
            msg = pack_measurement(self.state_msgs[k], t, () if m is None else m.spans,
                                   None if m is None else m.strain,
                                   None if m is None else m.rate)
            if self.keys is not None:
                msg.header.frame_id = command_auth.tag(
                    self.keys[k], self.t_ns, msg.name,
                    bytes(msg.position) + bytes(msg.velocity))
            self.state_pubs[k].publish(msg)
        self._publish_backbone(t)
        if self.visualization_every > 0 and (self.step_index % self.visualization_every == 0
                                             or self.step_index >= self.n_steps):
            self._publish_markers(t)
        self._note_record_lag()

    def _tick(self) -> None:
        if self.done.done():
            return
        now = wallclock.perf_counter()
        late = now - self.last_tick > 1.5 * self.dt
        self.last_tick = now
        for k in self.segments:
            item = self.latest.get(k)
            if item is not None and 0 <= self.t_ns - item[0] <= self.staleness_ns:
                self.offset[self.row_slices[k]] = item[1]
                self.answered[k] = True
        self._advance()
        self._pump()
        # at most one miss per tick (late, or a step slower than dt), so misses/ticks is a rate
        if late or wallclock.perf_counter() - now > self.dt:
            self.deadline_misses += 1

    def _advance(self) -> None:
        """Step t_i -> t_{i+1} with the commands gathered for t_i; the sample of t_{i+1} is then
        published by ``_pump`` (at once, or when the recorder has caught up)."""
        self.waiting = False
        heard = []
        for k in self.segments:
            if self.answered[k]:
                heard.append(k)
            else:
                self.offset[self.row_slices[k]] = 0.0
                self.zeroed_steps[k] += 1
        self.heard_last_step = heard
        if self.coverage is not None and self.mode == "lockstep":
            self.coverage.took(self.t_ns, heard)
        t_next = (self.step_index + 1) * self.dt
        try:
            if (self.test_tip_force is not None and not self.test_tip_force_applied
                    and t_next >= self.test_tip_force_from_s - 1e-9):
                self.sim.set_tip_load(self.test_tip_force, np.zeros(3))
                self.test_tip_force_applied = True
                self.get_logger().warning(f"test_tip_force {self.test_tip_force.tolist()} N "
                                          f"applied from t = {t_next:.6g} s")
            self.sim.set_actuation(self.offset if self.actuators is None else
                                   self.actuators.step(self.offset))
            report = self.sim.step()
        except SolverError as exc:
            self._fail(f"solver error at step {self.step_index + 1} (t = {t_next:.6g} s): {exc}",
                       self.step_index + 1, t_next)
            return
        except Exception as exc:  # noqa: BLE001 - any failure stops the run loudly
            self._fail(f"{type(exc).__name__} at step {self.step_index + 1} "
                       f"(t = {t_next:.6g} s): {exc}", self.step_index + 1, t_next)
            return
        self.step_index += 1
        self.last_report = report
        self.iterations_total += report.iterations
        self.iterations_max = max(self.iterations_max, report.iterations)
        self.retries_total += report.retries
        self.residual_max = max(self.residual_max, report.residual)
        self.to_publish = True
        now = wallclock.perf_counter()
        if now >= self.next_progress:
            self._progress(now)
        if now >= self.next_diagnostics and self.step_index < self.n_steps:
            self.next_diagnostics = now + self.diagnostics_period_s
            self._publish_diagnostics(*self._status())

