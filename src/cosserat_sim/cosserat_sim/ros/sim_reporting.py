"""/diagnostics, /arm/description, /arm/backbone and /arm/markers of the simulator node
(cosserat_sim.ros.simulator_node): a mixin of SimulatorNode, split off to keep the node's
control flow readable. Nothing here decides anything about the run."""
from __future__ import annotations

import json
import time as wallclock

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker, MarkerArray

from arm_interface import command_auth, wire
from arm_interface.cdr import PoseArrayEncoder
from arm_interface.ros_wire import sign_diagnostics, time_msg

REJECTION_KINDS = ("auth", "length", "names", "nonfinite", "stamp", "replay", "malformed")


class SimulatorReporting:
    """What SimulatorNode publishes about itself."""

    # ---- reporting ---------------------------------------------------------------------------
    def _progress(self, now: float) -> None:
        steps0, wall0 = self.progress_mark
        if now > wall0 and wall0 > 0.0:
            self.recent_rate = (self.step_index - steps0) / (now - wall0)
        else:
            self.recent_rate = self.step_index / max(now - self.wall_start, 1e-9)
        self.progress_mark = (self.step_index, now)
        self.next_progress = now + self.progress_period_s
        print(f"progress {self.step_index}/{self.n_steps} {self.recent_rate:.1f} steps/s "
              f"t={self.step_index * self.dt:.3f} s", flush=True)

    def _status(self) -> tuple[bytes, str]:
        problems = []
        if self.failed and self.failed >= set(self.segments):
            problems.append(f"all segments failed {sorted(self.failed)}: zero actuation")
        elif self.failed:
            problems.append(f"failed segments {sorted(self.failed)}")
        foreign = sum(self.foreign.values())
        if foreign:
            problems.append(f"{foreign} foreign command publishers (ignored)"
                            if self.keys is not None else
                            f"{foreign} foreign command publishers (no run key: not told apart)")
        rejected = self._rejected()
        if rejected:
            problems.append(f"{rejected} rejected commands")
        clamped = sum(self.clamped.values())
        if clamped:
            problems.append(f"{clamped} clamped commands")
        if self.deadline_misses:
            problems.append(f"{self.deadline_misses} deadline misses")
        if problems:
            return DiagnosticStatus.WARN, "running: " + ", ".join(problems)
        return DiagnosticStatus.OK, "running"

    @staticmethod
    def _key_values(values: dict) -> list[KeyValue]:
        return [KeyValue(key=k, value=(f"{v:.6g}" if isinstance(v, float) else
                                       str(v).lower() if isinstance(v, bool) else str(v)))
                for k, v in values.items()]

    def _values(self) -> dict:
        wall = max(wallclock.perf_counter() - self.wall_start, 1e-9) if self.started else 0.0
        rep = self.last_report
        steps = max(self.step_index, 1)
        return {
            "mode": self.mode,
            "step": self.step_index,
            "n_steps": self.n_steps,
            "time_s": self.step_index * self.dt,
            "iterations": rep.iterations if rep else 0,
            "mean_iterations": self.iterations_total / steps,
            "max_iterations": self.iterations_max,
            "residual": float(rep.residual) if rep else 0.0,
            "max_residual": float(self.residual_max),
            "retries": self.retries_total,
            "segments_heard": ",".join(str(k) for k in self.heard_last_step),
            "failed_segments": ",".join(str(k) for k in sorted(self.failed)),
            "rejected_commands": self._rejected(),
            **{f"rejected_{c}": self._rejected(kind=c) for c in REJECTION_KINDS},
            "late_commands": sum(self.late.values()),
            "ignored_acks": self.ignored_acks,
            "clamped_commands": sum(self.clamped.values()),
            "rejoins": sum(self.rejoins.values()),
            "max_force": self.max_force,
            "max_moment": self.max_moment,
            "actuator_limits": self.limit_source,
            "max_force_limit_n": float(self.limits[1:, :3].max()),
            "max_moment_limit_nm": float(self.limits[1:, 3:].max()),
            "command_timeouts": sum(self.timeouts.values()),
            "deadline_misses": self.deadline_misses,
            # the hardware models (off by default: -1): what the sensors and actuators did
            "sensor_dropped_samples": -1 if self.sensors is None else self.sensors.dropped,
            "actuator_saturated_samples": (-1 if self.actuators is None
                                           else self.actuators.saturated_samples),
            "actuator_rate_limited_samples": (-1 if self.actuators is None
                                              else self.actuators.rate_limited_samples),
            "steps_per_s": (self.step_index / wall) if wall > 0 else 0.0,
            "recent_steps_per_s": self.recent_rate,
            "wall_time_s": wall,
            "total_mass_kg": float(getattr(self.sim, "total_mass", float("nan"))),
            "authenticated_commands": self.keys is not None,
            "foreign_publishers": sum(self.foreign.values()),
            "recorder_ack_time_s": self.record_ack_ns / 1e9 if self.record_ack_ns >= 0 else -1.0,
            "recorder_lag_steps": (self.step_index - int(round(self.record_ack_ns / 1e9 / self.dt))
                                   if self.recorder is not None and self.record_ack_ns >= 0
                                   else -1),
            "recorder_lag_max_steps": self.record_lag_max,
            "recorder_stalls": self.record_stalls,
            "recorder_acknowledges": self.recorder is not None,
            "all_segments_failed": bool(self.failed) and self.failed >= set(self.segments),
        }

    def _segment_status(self, k: int) -> DiagnosticStatus:
        failed = k in self.failed
        level = DiagnosticStatus.WARN if failed else DiagnosticStatus.OK
        message = "failed: no command within the timeout, zero actuation" if failed else "ok"
        values = {
            "heard_last_step": k in self.heard_last_step,
            "failed": failed,
            "command_timeouts": self.timeouts[k],
            "zero_actuation_steps": self.zeroed_steps[k],
            "sensor_dropped_samples": self.sensor_dropped[k],
            "rejected_commands": self._rejected(k),
            **{f"rejected_{c}": self.rejections[k][c] for c in REJECTION_KINDS},
            "late_commands": self.late[k],
            "clamped_commands": self.clamped[k],
            "rejoins": self.rejoins[k],
            "last_rejection": self.last_rejection[k],
            "foreign_publishers": self.foreign[k],
        }
        return DiagnosticStatus(level=level, name=f"soft_arm/simulator/segment_{k}",
                                hardware_id="cosserat_sim", message=message,
                                values=self._key_values(values))

    def _publish_diagnostics(self, level: bytes, message: str, extra: dict | None = None) -> None:
        msg = DiagnosticArray()
        time_msg(self.step_index * self.dt, msg.header.stamp)
        msg.status = [DiagnosticStatus(level=level, name="soft_arm/simulator",
                                       hardware_id="cosserat_sim", message=message,
                                       values=self._key_values({**self._values(),
                                                                **(extra or {})}))]
        msg.status += [self._segment_status(k) for k in self.segments]
        key = getattr(self, "document_key", None)
        if key is not None:
            sign_diagnostics(key, msg)
        self.diagnostics_pub.publish(msg)

    def _publish_description(self) -> None:
        arm = self.arm
        document = ({
            "arm": self.params.arm, "arm_name": arm.name,
            "actuation_model": arm.actuation_model, "timing": "sampled", "mode": self.mode,
            "n_nodes": arm.n_nodes, "n_segments": arm.n_segments, "dt": arm.dt,
            "length": arm.length, "tip_radius": arm.tip_radius, "base_radius": arm.base_radius,
            "n_steps": self.n_steps, "damping_time_s": arm.resolved_damping_time,
            "total_mass_kg": float(getattr(self.sim, "total_mass", float("nan"))),
            "initial": "rest",
        })
        topic = self.description_pub.topic_name
        key = getattr(self, "document_key", None)
        text = (command_auth.sign_json(key, topic, document) if key is not None
                else json.dumps(document))
        self.description_pub.publish(String(data=text))

    # ---- visualization -----------------------------------------------------------------------
    def _init_visualization(self) -> None:
        n = self.arm.n_nodes
        self.backbone_encoder = PoseArrayEncoder(n + 1, self.frame_id)
        self.boundaries = [0] + [int(self.rows[k][-1]) for k in self.segments]
        line = Marker(ns="backbone", id=0, type=Marker.LINE_STRIP, action=Marker.ADD)
        line.header.frame_id = self.frame_id
        line.pose.orientation.w = 1.0
        line.scale.x = 0.5 * self.arm.tip_radius + 0.5 * self.arm.base_radius
        line.color = ColorRGBA(r=0.9, g=0.5, b=0.2, a=1.0)
        spheres = Marker(ns="segment_boundaries", id=1, type=Marker.SPHERE_LIST, action=Marker.ADD)
        spheres.header.frame_id = self.frame_id
        spheres.pose.orientation.w = 1.0
        d = 2.5 * self.arm.base_radius
        spheres.scale.x = spheres.scale.y = spheres.scale.z = d
        spheres.color = ColorRGBA(r=0.2, g=0.4, b=0.9, a=0.8)
        self.line_points = [Point() for _ in range(n + 1)]
        self.sphere_points = [Point() for _ in self.boundaries]
        line.points = self.line_points
        spheres.points = self.sphere_points
        self.markers_msg = MarkerArray(markers=[line, spheres])

    def _publish_backbone(self, t: float) -> None:
        """Every node's pose (position and orientation), every sample (as bytes: 81 Pose
        objects converted field by field cost more than the rod step)."""
        sec, nanosec = wire.split_nanoseconds(wire.seconds_to_nanoseconds(t))
        self.backbone_pub.publish(self.backbone_encoder.encode(
            sec, nanosec, self.sim.positions, self.sim.quaternions))  # quaternions (w, x, y, z)

    def _publish_markers(self, t: float) -> None:
        p = self.sim.positions.tolist()
        for point, (x, y, z) in zip(self.line_points, p):
            point.x, point.y, point.z = x, y, z
        for point, j in zip(self.sphere_points, self.boundaries):
            point.x, point.y, point.z = p[j]
        for m in self.markers_msg.markers:
            time_msg(t, m.header.stamp)
        self.markers_pub.publish(self.markers_msg)
