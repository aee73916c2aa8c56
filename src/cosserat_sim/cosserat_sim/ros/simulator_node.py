"""Node ``simulator``: the rod simulator on the wire contract (DESIGN.md section 6).

Publishes /clock (sim time), ``<ns>/segment_<k>/state`` (the strains and strain rates of segment
k's nodes, stamp = sample time), ``<ns>/backbone`` (PoseArray of the node poses) and
``<ns>/markers`` (a line strip and segment-boundary spheres) every ``visualization_every`` steps,
``/diagnostics`` (solver iterations and residual, segments heard from, rejected commands, step
rate) and, once, ``<ns>/description`` (std_msgs/String, JSON: arm, scenario, actuation model, N,
dt: what ``soft-arm report`` reads). Subscribes to ``<ns>/segment_<k>/command``.

Modes:

- ``lockstep``: publish the state at t_i, wait until a command stamped t_i came from every
  segment, set the actuation (sampled timing: offset = command, gains none), step, repeat. The
  step is triggered from the command callback of the last segment to answer, so one
  single-threaded (events) executor does everything without a spin loop. A segment that has not
  answered within ``command_timeout_s`` (wall) is marked failed: zero actuation, counted and
  reported; later steps do not wait for it, but use its command again as soon as one answers in
  time (it is then marked recovered).
- ``realtime``: a wall-clock timer at dt steps with the latest command of each segment; a command
  older than ``staleness_s`` (sim time; 0 = one dt) counts as missing (zero actuation). Ticks that
  come late by more than half a period, or steps slower than dt, count as deadline misses.

Commands (docs/hardware_driver.md section 7): a command is checked before anything uses it;
wrong length, unknown/missing names, NaN/Inf, or a stamp that is not the current sample (future,
off the sample grid, a second answer) is *rejected*: it is no answer (lockstep keeps waiting for a
valid one until the timeout), counted per kind (``rejected_length``, ``rejected_names``,
``rejected_nonfinite``, ``rejected_stamp``, total ``rejected_commands``). An answer to an earlier
sample is *late* (``late_commands``), never applied; a failed segment's late answer to the previous
sample shows its controller is alive, so it rejoins: the wait for the current sample includes it
again. A valid command beyond ``max_force`` (N, fx fy fz) or ``max_moment`` (N m, mx my mz), per
component, is clamped to the limit and applied (``clamped_commands``); 0 = no limit (default: a
simulator has no actuator, and an unlimited plant stays equal to the in-process loop).

Test-only fault: ``test_tip_force`` (N, global [fx, fy, fz]; default zero = off) is applied at
the tip from ``test_tip_force_from_s`` (sim time) on, to make the solver fail mid-run.

Both: the area scale of every step is the scenario's isovolumetric rule at the time the step
reaches (reference_gen: A/A0 = 1/|v_bar(t_{i+1})|), as in the in-process loop
(soft_arm.experiment.ClosedLoop), and the run starts from the static equilibrium at t_0.

Before step 0 the node waits until everything in ``wait_for_subscribers`` is matched (volatile
QoS drops what is published before): a name ``segment_controller_<k>`` must be a subscriber of
state k and a publisher of command k; any other name (the recorder) a subscriber of every state
topic; and the matched counts of the node's own publishers/subscriptions must agree.

Exit status: 0 after the last step (a final diagnostics message says so); 1 on a SolverError or
another failure during the run (an ERROR diagnostics message names the step); 2 when the
subscribers never matched within ``startup_timeout_s`` or a parameter is invalid.

Progress goes to stdout, one line per ``progress_period_s``:
``progress <steps done>/<total> <steps/s> steps/s t=<sim time> s`` (the launcher parses it).
"""
from __future__ import annotations

import json
import sys
import time as wallclock

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, PoseArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker, MarkerArray

from arm_interface import wire
from arm_interface.ros_wire import WireError, pack_state, qos_profile, stamp_ns, time_msg, unpack_command
from cosserat_sim.errors import SolverError
from cosserat_sim.ros.startup import WaitList, missing_subscribers
from cosserat_sim.simulator import RodSimulator
from segment_controller.law import SegmentController
from segment_controller.ros import declare_gain_parameters
from reference_gen.ros import (
    declare_run_parameters,
    exit_on_config_error,
    make_executor,
    run_scenario,
    spin_until,
)

MODES = ("lockstep", "realtime")
#: kinds of rejected commands, counted apart on /diagnostics as rejected_<kind>
REJECTION_KINDS = ("length", "names", "nonfinite", "stamp")

EXIT_OK, EXIT_RUN_FAILED, EXIT_STARTUP_FAILED, EXIT_INTERRUPTED = 0, 1, 2, 130


class SimulatorNode(Node):
    """See the module docstring. ``done`` resolves to the process exit status."""

    def __init__(self) -> None:
        super().__init__("simulator")
        self.params = declare_run_parameters(self)
        ns = self.params.namespace
        self.mode = str(self.declare_parameter("mode", "lockstep").value)
        timing = str(self.declare_parameter("timing", "sampled").value)
        self.command_timeout_s = float(self.declare_parameter("command_timeout_s", 2.0).value)
        # the name docs/hardware_driver.md and `soft-arm conformance` use; wins when set
        alias = float(self.declare_parameter("command_timeout", 0.0).value)
        if alias > 0.0:
            self.command_timeout_s = alias
        staleness = float(self.declare_parameter("staleness_s", 0.0).value)
        n_steps = int(self.declare_parameter("n_steps", 0).value)
        duration = float(self.declare_parameter("duration", 0.0).value)
        self.startup_timeout_s = float(self.declare_parameter("startup_timeout_s", 60.0).value)
        self.settle_s = float(self.declare_parameter("settle_s", 0.3).value)
        self.visualization_every = int(self.declare_parameter("visualization_every", 10).value)
        self.diagnostics_period_s = float(self.declare_parameter("diagnostics_period_s", 1.0).value)
        self.progress_period_s = float(self.declare_parameter("progress_period_s", 0.5).value)
        self.frame_id = str(self.declare_parameter("frame_id", "world").value)
        if self.mode not in MODES:
            raise ValueError(f"parameter 'mode' must be one of {MODES}, got {self.mode!r}")
        if timing != "sampled":
            raise ValueError(f"parameter 'timing' must be 'sampled' in a distributed run (the "
                             f"implicit law needs the controller inside the solver), got {timing!r}")
        if not self.command_timeout_s > 0.0:
            raise ValueError(f"command_timeout_s must be > 0, got {self.command_timeout_s}")

        self.scenario = run_scenario(self.params)
        arm = self.arm = self.scenario.arm
        self.dt = arm.dt
        self.staleness_ns = wire.seconds_to_nanoseconds(staleness if staleness > 0.0 else arm.dt)
        if n_steps <= 0:
            n_steps = int(round((duration if duration > 0.0 else self.scenario.duration) / arm.dt))
        if n_steps <= 0:
            raise ValueError("the run has no steps (n_steps or duration must be > 0)")
        self.n_steps = n_steps
        self.n_segments = arm.n_segments
        self.segments = list(range(1, self.n_segments + 1))
        self.rows = {k: np.asarray(arm.segment_nodes(k)) for k in self.segments}
        self.node_tuples = {k: tuple(int(j) for j in self.rows[k]) for k in self.segments}
        self.wait = WaitList.parse(
            self.declare_parameter("wait_for_subscribers", ["controllers", "recorder"]).value,
            self.n_segments)

        # ---- the plant -------------------------------------------------------------------
        self.sim = RodSimulator(arm)
        if arm.actuation_model == "distributed_load":
            # paper-literal -f_e compensation needs R inside the sweep: implicit timing only
            self.sim.set_environment_compensation(False)
        self.all_nodes = np.arange(arm.n_nodes + 1)
        self.offset = np.zeros((arm.n_nodes + 1, 6))
        initial = str(self.declare_parameter("initial_condition", "reference").value)
        gains = declare_gain_parameters(self)
        if initial == "reference":
            self._hold_reference(gains)
        elif initial != "rest":
            raise ValueError(f"parameter 'initial_condition' must be 'reference' or 'rest', got "
                             f"{initial!r}")
        self.sim.set_area_scale(self.scenario.area_scale(0.0, self.all_nodes))
        self.sim.solve_static()

        # ---- wire ------------------------------------------------------------------------
        self.clock_pub = self.create_publisher(Clock, wire.CLOCK_TOPIC, qos_profile("clock"))
        self.state_pubs = {k: self.create_publisher(JointState, wire.state_topic(k, ns),
                                                    qos_profile("state")) for k in self.segments}
        self.backbone_pub = self.create_publisher(PoseArray, wire.backbone_topic(ns),
                                                  qos_profile("backbone"))
        self.markers_pub = self.create_publisher(MarkerArray, wire.markers_topic(ns),
                                                 qos_profile("markers"))
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, wire.DIAGNOSTICS_TOPIC,
                                                     qos_profile("diagnostics"))
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.description_pub = self.create_publisher(String, wire.normalize_namespace(ns) +
                                                     "/description", latched)
        self.command_subs = {}
        for k in self.segments:
            self.command_subs[k] = self.create_subscription(
                JointState, wire.command_topic(k, ns),
                (lambda msg, k=k: self._on_command(k, msg)), qos_profile("command"))
        self.state_msgs = {k: JointState() for k in self.segments}
        self.clock_msg = Clock()
        self._init_visualization()

        # ---- run bookkeeping -------------------------------------------------------------
        self.done: Future = Future()
        self.started = False
        self.step_index = 0
        self.t_ns = 0
        self.waiting = False
        self.answered = {k: False for k in self.segments}
        self.pending: set[int] = set()
        self.failed: set[int] = set()
        self.heard_last_step: list[int] = []
        self.latest: dict[int, tuple[int, np.ndarray]] = {}
        self.rejections = {k: dict.fromkeys(REJECTION_KINDS, 0) for k in self.segments}
        self.last_rejection = {k: "" for k in self.segments}
        self.late = {k: 0 for k in self.segments}
        self.clamped = {k: 0 for k in self.segments}
        self.rejoins = {k: 0 for k in self.segments}
        self.prev_t_ns = -1
        self._declare_fault_parameters()
        self.timeouts = {k: 0 for k in self.segments}
        self.zeroed_steps = {k: 0 for k in self.segments}
        self.deadline_misses = 0
        self.iterations_total = 0
        self.iterations_max = 0
        self.retries_total = 0
        self.last_report = None
        self.residual_max = 0.0
        self.wall_start = 0.0
        self.publish_wall = 0.0
        self.last_tick = 0.0
        self.next_progress = 0.0
        self.next_diagnostics = 0.0
        self.progress_mark = (0, 0.0)
        self.recent_rate = 0.0
        self.created_wall = wallclock.perf_counter()
        self.matched_since: float | None = None

        self._publish_description()
        self.startup_timer = self.create_timer(0.05, self._check_startup)
        self.watchdog = self.create_timer(min(0.05, self.command_timeout_s / 5.0), self._watchdog)
        self.tick_timer = None
        self.get_logger().info(
            f"{self.scenario.name} on {arm.name} ({arm.actuation_model}), N = {arm.n_nodes}, "
            f"dt = {arm.dt} s, {self.n_steps} steps, {self.mode}; waiting for "
            f"{self.wait.describe()}")

    def _declare_fault_parameters(self) -> None:
        """Actuator limits (max_force N, max_moment N m; 0 = none) and the test-only tip load."""
        from arm_interface.config import ParameterError
        from reference_gen.ros import declare_typed

        self.max_force = declare_typed(self, "max_force", 0.0, "a number >= 0 (N; 0 = no limit)")
        self.max_moment = declare_typed(self, "max_moment", 0.0,
                                        "a number >= 0 (N m; 0 = no limit)")
        for name, value in (("max_force", self.max_force), ("max_moment", self.max_moment)):
            if not (np.isfinite(value) and value >= 0.0):
                raise ParameterError(name, f"expected a finite number >= 0 (0 = no limit), got "
                                           f"{value}")
        force = self.declare_parameter("test_tip_force", [0.0, 0.0, 0.0]).value
        self.test_tip_force_from_s = declare_typed(self, "test_tip_force_from_s", 0.0)
        force = np.asarray(list(force), dtype=float)
        if force.shape != (3,) or not np.isfinite(force).all():
            raise ParameterError("test_tip_force", f"expected 3 finite numbers (N), got "
                                                   f"{force.tolist()}")
        self.test_tip_force = force if np.any(force != 0.0) else None
        self.test_tip_force_applied = False

    def _hold_reference(self, gains) -> None:
        """Initial condition of the in-process loop (soft_arm.experiment.ClosedLoop): the arm at
        rest, held at the reference of t_0 by each segment's law in implicit form (a static
        solve cannot go over the wire; the first sampled step replaces it)."""
        strain_gain = np.zeros_like(self.offset)
        rate_gain = np.zeros_like(self.offset)
        for k in self.segments:
            rows = self.rows[k]
            ref = self.scenario.reference(0.0, rows)
            holder = SegmentController(self.arm.segment(k), gains, "implicit")
            holder.reset(ref)
            self.offset[rows], strain_gain[rows], rate_gain[rows] = holder.affine_law(ref)
        self.sim.set_actuation(self.offset, strain_gain, rate_gain)

    # ---- start-up: wait until every expected subscriber is matched ------------------------
    def missing_subscribers(self) -> list[str]:
        """What is not matched yet (empty: ready for step 0)."""
        return missing_subscribers(self, self.wait, self.segments, self.params.namespace,
                                   self.state_pubs, self.command_subs, self.clock_pub,
                                   self.diagnostics_pub)

    def _check_startup(self) -> None:
        if self.started:
            return
        now = wallclock.perf_counter()
        missing = self.missing_subscribers()
        if missing:
            self.matched_since = None
            if now - self.created_wall > self.startup_timeout_s:
                message = (f"subscribers not matched after {self.startup_timeout_s:.0f} s: "
                           + "; ".join(missing))
                self.get_logger().error(message)
                self._publish_diagnostics(DiagnosticStatus.ERROR, message)
                self._finish(EXIT_STARTUP_FAILED)
            return
        if self.matched_since is None:
            self.matched_since = now
            return
        if now - self.matched_since < self.settle_s:
            return
        self.startup_timer.cancel()
        self._start()

    def _start(self) -> None:
        self.started = True
        self.wall_start = self.last_tick = wallclock.perf_counter()
        self.next_progress = self.wall_start + self.progress_period_s
        self.next_diagnostics = self.wall_start + self.diagnostics_period_s
        print(f"started {self.n_steps} steps ({self.mode}): all subscribers matched", flush=True)
        self.get_logger().info("all subscribers matched: step 0")
        self._publish_sample()
        self._publish_diagnostics(*self._status())
        if self.mode == "realtime":
            from rclpy.clock import Clock as RosClock, ClockType

            self.tick_timer = self.create_timer(self.dt, self._tick,
                                                clock=RosClock(clock_type=ClockType.STEADY_TIME))

    # ---- per step ---------------------------------------------------------------------------
    def _publish_sample(self) -> None:
        """Publish /clock and every segment's state at t_i = step_index * dt."""
        t = self.step_index * self.dt
        self.prev_t_ns = self.t_ns if self.step_index > 0 else -1
        self.t_ns = wire.seconds_to_nanoseconds(t)
        time_msg(t, self.clock_msg.clock)
        self.clock_pub.publish(self.clock_msg)
        strain, rate = self.sim.strains, self.sim.strain_rates
        for k in self.segments:
            self.answered[k] = False
        self.pending = set(self.segments) - self.failed
        self.waiting = self.mode == "lockstep"
        self.publish_wall = wallclock.perf_counter()
        for k in self.segments:
            rows = self.rows[k]
            msg = pack_state(self.state_msgs[k], t, self.node_tuples[k], strain[rows], rate[rows])
            self.state_pubs[k].publish(msg)
        if self.visualization_every > 0 and (self.step_index % self.visualization_every == 0
                                             or self.step_index >= self.n_steps):
            self._publish_visualization(t)

    def _check_command(self, k: int, msg: JointState) -> tuple[np.ndarray | None, str, str]:
        """(actuation (n, 6), "", "") of a well-formed command, else (None, kind, reason)."""
        n6 = 6 * len(self.node_tuples[k])
        try:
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

    def _on_command(self, k: int, msg: JointState) -> None:
        actuation, kind, why = self._check_command(k, msg)
        t_ns = stamp_ns(msg)
        if actuation is None:
            self._reject(k, kind, f"{why} (stamp {t_ns / 1e9:.9f} s)")
            return
        if self.mode == "realtime":
            if t_ns > self.t_ns or not self._on_grid(t_ns):
                self._reject(k, "stamp", f"stamp {t_ns / 1e9:.9f} s is ahead of the state "
                                         f"{self.t_ns / 1e9:.9f} s or off the sample grid")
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
        if not self.waiting or t_ns != self.t_ns:
            self._reject(k, "stamp", f"stamp {t_ns / 1e9:.9f} s while waiting for "
                                     f"{self.t_ns / 1e9:.9f} s" if self.waiting else
                         f"stamp {t_ns / 1e9:.9f} s outside a wait")
            return
        if self.answered[k]:
            self._reject(k, "stamp", f"a second answer to t = {t_ns / 1e9:.9f} s")
            return
        self.offset[self.rows[k]] = self._clamp(k, actuation)
        self.answered[k] = True
        if k in self.failed:
            self._rejoin(k, "answers in time again")
        self.pending.discard(k)
        if not self.pending:
            self._advance()

    def _clamp(self, k: int, actuation: np.ndarray) -> np.ndarray:
        """The command limited per component to max_force (fx fy fz) and max_moment (mx my mz)."""
        if self.max_force <= 0.0 and self.max_moment <= 0.0:
            return actuation
        limited = actuation.copy()
        for cols, limit in ((slice(0, 3), self.max_force), (slice(3, 6), self.max_moment)):
            if limit > 0.0:
                np.clip(limited[:, cols], -limit, limit, out=limited[:, cols])
        if not np.array_equal(limited, actuation):
            self.clamped[k] += 1
            self.get_logger().warning(
                f"segment {k}: command clamped to max_force = {self.max_force} N, max_moment = "
                f"{self.max_moment} N m (largest |value| {np.abs(actuation).max():.3g})",
                throttle_duration_sec=1.0)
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

    def _watchdog(self) -> None:
        if not (self.started and self.waiting):
            return
        if wallclock.perf_counter() - self.publish_wall < self.command_timeout_s:
            return
        for k in sorted(self.pending):
            self.timeouts[k] += 1
            self.failed.add(k)
            self.get_logger().error(
                f"segment {k}: no command for t = {self.t_ns / 1e9:.6f} s within "
                f"{self.command_timeout_s} s: marked failed (zero actuation)")
        self.pending.clear()
        self._publish_diagnostics(*self._status())
        self._advance()

    def _tick(self) -> None:
        if self.done.done():
            return
        now = wallclock.perf_counter()
        late = now - self.last_tick > 1.5 * self.dt
        self.last_tick = now
        for k in self.segments:
            item = self.latest.get(k)
            if item is not None and 0 <= self.t_ns - item[0] <= self.staleness_ns:
                self.offset[self.rows[k]] = item[1]
                self.answered[k] = True
        self._advance()
        # at most one miss per tick (late, or a step slower than dt), so misses/ticks is a rate
        if late or wallclock.perf_counter() - now > self.dt:
            self.deadline_misses += 1

    def _advance(self) -> None:
        """Step t_i -> t_{i+1} with the commands gathered for t_i, then publish t_{i+1}."""
        self.waiting = False
        heard = []
        for k in self.segments:
            if self.answered[k]:
                heard.append(k)
            else:
                self.offset[self.rows[k]] = 0.0
                self.zeroed_steps[k] += 1
        self.heard_last_step = heard
        t_next = (self.step_index + 1) * self.dt
        try:
            if (self.test_tip_force is not None and not self.test_tip_force_applied
                    and t_next >= self.test_tip_force_from_s - 1e-9):
                self.sim.set_tip_load(self.test_tip_force, np.zeros(3))
                self.test_tip_force_applied = True
                self.get_logger().warning(f"test_tip_force {self.test_tip_force.tolist()} N "
                                          f"applied from t = {t_next:.6g} s")
            self.sim.set_actuation(self.offset)
            self.sim.set_area_scale(self.scenario.area_scale(t_next, self.all_nodes))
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
        self._publish_sample()
        now = wallclock.perf_counter()
        if self.step_index >= self.n_steps:
            self._finish_run(now)
            return
        if now >= self.next_progress:
            self._progress(now)
        if now >= self.next_diagnostics:
            self.next_diagnostics = now + self.diagnostics_period_s
            self._publish_diagnostics(*self._status())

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
        if self.failed:
            problems.append(f"failed segments {sorted(self.failed)}")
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
            "scenario": self.scenario.name,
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
            "clamped_commands": sum(self.clamped.values()),
            "rejoins": sum(self.rejoins.values()),
            "max_force": self.max_force,
            "max_moment": self.max_moment,
            "command_timeouts": sum(self.timeouts.values()),
            "deadline_misses": self.deadline_misses,
            "steps_per_s": (self.step_index / wall) if wall > 0 else 0.0,
            "recent_steps_per_s": self.recent_rate,
            "wall_time_s": wall,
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
            "rejected_commands": self._rejected(k),
            **{f"rejected_{c}": self.rejections[k][c] for c in REJECTION_KINDS},
            "late_commands": self.late[k],
            "clamped_commands": self.clamped[k],
            "rejoins": self.rejoins[k],
            "last_rejection": self.last_rejection[k],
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
        self.diagnostics_pub.publish(msg)

    def _publish_description(self) -> None:
        arm = self.arm
        text = json.dumps({
            "arm": self.params.arm, "arm_name": arm.name, "scenario": self.scenario.name,
            "actuation_model": arm.actuation_model, "timing": "sampled", "mode": self.mode,
            "n_nodes": arm.n_nodes, "n_segments": arm.n_segments, "dt": arm.dt,
            "length": arm.length, "amplitude_scale": self.scenario.amplitude_scale,
            "n_steps": self.n_steps, "damping_time_s": arm.resolved_damping_time,
        })
        self.description_pub.publish(String(data=text))

    def _finish_run(self, now: float) -> None:
        wall = now - self.wall_start
        rate = self.step_index / max(wall, 1e-9)
        self.recent_rate = rate
        level, message = self._status()
        message = (f"finished: {self.step_index} steps in {wall:.2f} s ({rate:.1f} steps/s)"
                   + message[len("running"):])
        self._publish_diagnostics(level, message)
        print(f"progress {self.step_index}/{self.n_steps} {rate:.1f} steps/s "
              f"t={self.step_index * self.dt:.3f} s", flush=True)
        print(message, flush=True)
        self.get_logger().info(message)
        self._finish(EXIT_OK)

    def _fail(self, message: str, step: int | None = None, t: float | None = None) -> None:
        """ERROR status naming the step that failed (stopped_at_step / stopped_at_time_s: the
        step the run could not reach; step / time_s: the last one done), then exit status 1."""
        self.get_logger().error(message)
        print(f"error: {message}", file=sys.stderr, flush=True)
        extra = {"error": message}
        if step is not None:
            extra.update(stopped_at_step=int(step), stopped_at_time_s=float(t))
        self._publish_diagnostics(DiagnosticStatus.ERROR, message, extra)
        self._finish(EXIT_RUN_FAILED)

    def _finish(self, code: int) -> None:
        self.waiting = False
        if self.tick_timer is not None:
            self.tick_timer.cancel()
        self.watchdog.cancel()
        self.startup_timer.cancel()
        if not self.done.done():
            self.done.set_result(code)

    # ---- visualization -----------------------------------------------------------------------
    def _init_visualization(self) -> None:
        n = self.arm.n_nodes
        self.backbone_msg = PoseArray()
        self.backbone_msg.header.frame_id = self.frame_id
        self.poses = [Pose() for _ in range(n + 1)]
        self.backbone_msg.poses = self.poses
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

    def _publish_visualization(self, t: float) -> None:
        p = self.sim.positions.tolist()
        q = self.sim.quaternions.tolist()  # (w, x, y, z)
        for pose, point, (x, y, z), (qw, qx, qy, qz) in zip(self.poses, self.line_points, p, q):
            pose.position.x, pose.position.y, pose.position.z = x, y, z
            o = pose.orientation
            o.w, o.x, o.y, o.z = qw, qx, qy, qz
            point.x, point.y, point.z = x, y, z
        for point, j in zip(self.sphere_points, self.boundaries):
            point.x, point.y, point.z = p[j]
        time_msg(t, self.backbone_msg.header.stamp)
        self.backbone_pub.publish(self.backbone_msg)
        for m in self.markers_msg.markers:
            time_msg(t, m.header.stamp)
        self.markers_pub.publish(self.markers_msg)


def main(argv: list[str] | None = None) -> int:
    rclpy.init(args=sys.argv if argv is None else argv)
    node = None
    code = EXIT_OK
    try:
        try:
            node = exit_on_config_error("simulator", SimulatorNode)
        except SolverError as exc:
            print(f"simulator: initial static solve failed: {exc}", file=sys.stderr, flush=True)
            return EXIT_RUN_FAILED
        except Exception as exc:  # bad parameters / arm / scenario
            print(f"simulator: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
            return EXIT_STARTUP_FAILED
        executor = exit_on_config_error("simulator", lambda: make_executor(node))
        if spin_until(executor, node.done):
            code = int(node.done.result())
            # let reliable writers deliver the last samples before the process goes away
            spin_until(executor, None, timeout_s=0.5)
        else:
            code = EXIT_INTERRUPTED  # SIGINT: rclpy shut the context down
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        code = EXIT_INTERRUPTED if node is None or not node.done.done() else code
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
