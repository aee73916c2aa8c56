"""Command intake of the simulator node (cosserat_sim.ros.simulator_node): a mixin of
SimulatorNode, split off so that what a command must be to move the plant reads in one place.

Commands (docs/hardware_driver.md section 7): a command is checked before anything uses it;
wrong length, unknown/missing names, NaN/Inf, or a stamp that is not the current sample (future,
off the sample grid, a second answer) is *rejected*: it is no answer (lockstep keeps waiting for a
valid one until the timeout), counted per kind (``rejected_length``, ``rejected_names``,
``rejected_nonfinite``, ``rejected_stamp``, total ``rejected_commands``). With a run key, a
command whose tag verifies but whose stamp is not newer than the newest taken from that segment
in this run is a replay (``rejected_replay``): in lockstep only the current sample's first answer
moves the plant, in real time only a command newer than the last one taken (and within the
staleness bound); without a key, a real-time command older than the one held is rejected as
``stamp``. Bytes that cannot be read at all count as ``rejected_malformed``. An answer to an earlier
sample is *late* (``late_commands``), never applied; a failed segment's late answer to the previous
sample shows its controller is alive, so it rejoins: the wait for the current sample includes it
again. A valid command beyond the actuator limits, per node and component, is clamped to the
limit and applied (``clamped_commands``). The limits are ``max_force`` (N, fx fy fz) and
``max_moment`` (N m, mx my mz) when set (> 0), else the arm's: the stress that holds a surface
bound ``max_actuator_strain`` eps (preset key, default 25) in the undeformed section: K_se0 eps
and K_bt0 eps / r0 per node (the paper's shear scenario reaches |v - v*| = 4 with commands of
~12 K_se0, so the bound sits above that);
no paper scenario comes near them, so the plant stays equal to the in-process loop, and an
effort of 1e6 is clamped instead of making the solver fail.

The host (SimulatorNode) owns the state these methods read and write (the wait for the current
sample, the counters) and provides ``_advance`` and ``_pump``, which the last answer to a sample
triggers.
"""
from __future__ import annotations

import numpy as np
from sensor_msgs.msg import JointState

from arm_interface import command_auth, wire
from arm_interface.cdr import CdrError
from arm_interface.ros_wire import WireError, stamp_ns, unpack_command
from arm_interface.wire_bytes import all_finite
from cosserat_sim.ros.sim_reporting import REJECTION_KINDS


class CommandIntake:
    """How SimulatorNode checks, clamps and takes in its segments' commands."""

    def _check_command(self, k: int, msg: JointState) -> tuple[np.ndarray | None, str, str]:
        """(actuation (n, 6), "", "") of a well-formed command, else (None, kind, reason)."""
        n6 = 6 * len(self.node_tuples[k])
        try:
            if self.keys is not None and not command_auth.verify(
                    self.keys[k], stamp_ns(msg), msg.name, bytes(msg.effort),
                    msg.header.frame_id):
                return None, "auth", "not tagged with segment k's key (not its matched controller)"
            if len(msg.name) != n6 or len(msg.effort) != n6:
                return None, "length", (f"{len(msg.name)} names and {len(msg.effort)} efforts, "
                                        f"expected {n6} of each")
            effort = np.asarray(msg.effort, dtype=np.float64)
            bad = np.flatnonzero(~np.isfinite(effort))
            if bad.size:
                return None, "nonfinite", f"NaN or Inf in effort (flat index {bad[:5].tolist()})"
            _, actuation = unpack_command(msg, self.node_tuples[k])
        except (WireError, ValueError, TypeError) as exc:
            return None, "names", str(exc)
        return actuation, "", ""

    def _on_grid(self, t_ns: int) -> bool:
        i = int(round(t_ns / 1e9 / self.dt))
        return i >= 0 and wire.seconds_to_nanoseconds(i * self.dt) == t_ns

    def _check_command_bytes(self, k: int, data: bytes
                             ) -> tuple[int, np.ndarray | None, str, str]:
        """(stamp ns, actuation (n, 6) or None, kind, reason) of a command's bytes: the expected
        layout is read from numpy views; any other message goes through _check_command."""
        try:
            fast = self.command_readers[k].read(data)
        except CdrError:
            fast = None
        if fast is None:
            from rclpy.serialization import deserialize_message

            try:
                msg = deserialize_message(data, JointState)
            except Exception as exc:  # noqa: BLE001 - bytes no JointState: a rejected command
                return -1, None, "names", f"not a JointState ({type(exc).__name__}: {exc})"
            return (stamp_ns(msg), *self._check_command(k, msg))
        view, actuation = fast
        if self.keys is not None and not self.command_readers[k].tagged_by(self.keys[k], view):
            return (view.stamp_ns, None, "auth",
                    "not tagged with segment k's key (not its matched controller)")
        if not all_finite(actuation):
            bad = np.flatnonzero(~np.isfinite(actuation.reshape(-1)))
            return (view.stamp_ns, None, "nonfinite",
                    f"NaN or Inf in effort (flat index {bad[:5].tolist()})")
        return view.stamp_ns, actuation, "", ""

    def _on_command_bytes(self, k: int, data: bytes) -> None:
        if self.done.done() or self.finishing:
            return  # the run is over: the answer to the last sample is nobody's concern
        t_ns, actuation, kind, why = self._check_command_bytes(k, data)
        if actuation is None:
            self._reject(k, kind, f"{why} (stamp {t_ns / 1e9:.9f} s)")
            return
        if self.keys is not None:
            if not self.command_freshness.is_fresh(k, t_ns):
                self._reject(k, "replay", (
                    f"stamp {t_ns / 1e9:.9f} s is not newer than segment {k}'s newest "
                    f"({self.command_freshness.newest(k) / 1e9:.9f} s)"))
                return
            self.command_freshness.accept(k, t_ns)
        if self.mode == "realtime":
            if t_ns > self.t_ns or not self._on_grid(t_ns):
                self._reject(k, "stamp", f"stamp {t_ns / 1e9:.9f} s is ahead of the state "
                                         f"{self.t_ns / 1e9:.9f} s or off the sample grid")
                return
            held = self.latest.get(k)
            if held is not None and t_ns <= held[0]:
                self._reject(k, "stamp", f"stamp {t_ns / 1e9:.9f} s is not newer than the "
                                         f"command held ({held[0] / 1e9:.9f} s)")
                return
            self.latest[k] = (t_ns, self._clamp(k, actuation))
            return
        if self.started and t_ns < self.t_ns and self._on_grid(t_ns):
            # an answer to a sample already stepped over (it timed out): never applied
            self.late[k] += 1
            if k in self.failed and t_ns == self.prev_t_ns:
                self._rejoin(k, "answered the previous sample late")
                if self.waiting and not self.answered[k]:
                    self.pending.add(k)
            return
        if self.started and self.to_publish and t_ns == self.t_ns:
            # the sample is stepped over and the next one waits for the recorder: a second
            # answer to the current sample
            self._reject(k, "stamp", f"a second answer to t = {t_ns / 1e9:.9f} s")
            return
        if not self.waiting or t_ns != self.t_ns:
            self._reject(k, "stamp", f"stamp {t_ns / 1e9:.9f} s while waiting for "
                                     f"{self.t_ns / 1e9:.9f} s" if self.waiting else
                         f"stamp {t_ns / 1e9:.9f} s outside a wait")
            return
        if self.answered[k]:
            self._reject(k, "stamp", f"a second answer to t = {t_ns / 1e9:.9f} s")
            return
        self.offset[self.row_slices[k]] = self._clamp(k, actuation)
        self.answered[k] = True
        if k in self.failed:
            self._rejoin(k, "answers in time again")
        self.pending.discard(k)
        if not self.pending:
            self._advance()
            self._pump()

    def _on_command_error(self, k: int, exc: BaseException) -> None:
        """A command callback that raised (arm_interface.intake.guarded): bytes no check
        foresaw; rejected, the run goes on."""
        self._reject(k, "malformed", f"unreadable command ({type(exc).__name__}: {exc})")

    def _actuator_limits(self) -> np.ndarray:
        """(N+1, 6) per-node, per-component limits (N: fx fy fz; N m: mx my mz). ``max_force``
        / ``max_moment`` when set (> 0); else from the arm: the stress that holds the strain
        bound ``arm.max_actuator_strain`` eps in the undeformed section, K_se0 eps and
        K_bt0 eps / r0 (surface strain eps)."""
        from arm_interface.description import section_properties

        arm = self.arm
        s = arm.arc_length(np.arange(arm.n_nodes + 1))
        r = np.asarray(arm.radius(s), dtype=float)
        props = section_properties(arm.material, r, arm.resolved_damping_time, 1.0)
        eps = float(arm.max_actuator_strain)
        limits = np.empty((arm.n_nodes + 1, 6))
        limits[:, :3] = props.shear_extension_stiffness * eps
        limits[:, 3:] = props.bending_torsion_stiffness * (eps / r)[:, None]
        if self.max_force > 0.0:
            limits[:, :3] = self.max_force
        if self.max_moment > 0.0:
            limits[:, 3:] = self.max_moment
        return limits

    def _clamp(self, k: int, actuation: np.ndarray) -> np.ndarray:
        """The command limited per node and component to the actuator limits."""
        lim = self.limits[self.row_slices[k]]
        if np.all(np.abs(actuation) <= lim):
            return actuation
        limited = np.clip(actuation, -lim, lim)
        self.clamped[k] += 1
        self.get_logger().warning(
            f"segment {k}: command clamped to the actuator limits ({self.limit_source}; largest "
            f"|value| {np.abs(actuation).max():.3g})", throttle_duration_sec=1.0)
        return limited

    def _rejoin(self, k: int, why: str) -> None:
        self.failed.discard(k)
        self.rejoins[k] += 1
        self.get_logger().info(f"segment {k} {why} at t = {self.t_ns / 1e9:.6f} s: rejoins")
        self._publish_diagnostics(*self._status())

    def _reject(self, k: int, kind: str, why: str) -> None:
        self.rejections[k][kind] += 1
        self.last_rejection[k] = f"{kind}: {why}"
        self.get_logger().warning(f"segment {k}: rejected command ({kind}): {why}",
                                  throttle_duration_sec=1.0)

    def _rejected(self, k: int | None = None, kind: str | None = None) -> int:
        segs = self.segments if k is None else [k]
        kinds = REJECTION_KINDS if kind is None else (kind,)
        return sum(self.rejections[j][c] for j in segs for c in kinds)
