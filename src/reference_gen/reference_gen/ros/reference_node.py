"""Node ``reference``: publishes every segment's reference trajectory ahead of time.

Each ``<ns>/segment_<k>/reference`` (trajectory_msgs/JointTrajectory, transient-local, depth 1)
carries the segment's reference at the sample times t_i = i dt of the whole run (i = 0 .. n + 1,
so the controller's feedforward at t_{i+1} exists for the last state too), published once at
start-up. The node is therefore never on the per-step path, and reads no clock. With
``horizon_s`` > 0 it publishes a window [t_w, t_w + horizon] instead and renews it (a window
starting half a horizon later) when sim time passes the window's middle, sim time being the stamp
of the driver's newest state on segment 1 (tagged, with a run key: arm_interface.state_clock;
never /clock, which carries no tag);
controllers keep the previous window until the new one arrives.

It also publishes, once and transient-local (depth 1, reliable), ``<ns>/scenario``
(std_msgs/String, JSON; docs/interfaces.md): what a report needs to rebuild the reference, since
the plant knows no scenario: ``{"scenario", "amplitude_scale" (resolved), "ramp_time" (s of the
published reference's ramp-in; scored against the paper's, without it), "duration" (s),
"dt" (s), "n_steps", "arm", "arm_name", "actuation", "n_nodes", "tip_radius" (m, resolved),
"namespace"}``.

For a reference source (``scenario:=goal`` or ``scenario:=trajectory`` with
``trajectory_file:=PATH``) the JSON also has ``"source"``: the source's description(), from which
reference_gen.sources.build_source rebuilds it; a goal run republishes it after every accepted
goal, so the newest one in a bag is the whole run's reference.

Goals (``scenario:=goal``; reference_gen.goal_server, reference_gen.ros.goal_topics): the node
holds the rest pose and takes goals on ``<ns>/goal`` and ``<ns>/goal_path`` while the run goes
on, answering on ``<ns>/goal_status``. The whole run is not known ahead, so a goal run publishes
windows (``horizon_s``, default GOAL_HORIZON_S); an accepted goal starts at the first sample after
the newest sim time seen (and after the newest window's start, which a tagged controller
requires) and is published at once as a new window from there; windows are renewed from the
next sample once less than GOAL_LEAD_FRACTION of a horizon lies ahead. ``goals_file:=PATH`` adds a
JSON list of goals at their ``t_start`` (s) before the run starts (a replay: soft-arm reach
--distributed). ``goal_duration_s`` (s, 0 = the arm's limits decide), ``goal_tolerance_m``
(m, 0 = 1 % of L), ``goal_tolerance_deg``, ``goal_settle_s`` (s): reference_gen.goal_server.

Parameters: the shared run parameters (reference_gen.ros.RUN_PARAMETERS) plus
``duration`` (s, 0 = the scenario's) and ``horizon_s`` (s, 0 = the whole run). Exits (0) on
SIGINT/SIGTERM and when the driver has been gone from the graph for 1 s.
Run: ``python -m reference_gen.ros.reference_node --ros-args -p scenario:=bending -r __ns:=/arm``
"""
from __future__ import annotations

from arm_interface.early_stop import stop_quietly_while_starting

# a stop while the imports below run: one line, no traceback
stop_quietly_while_starting("reference_gen.ros.reference_node", "reference")

import json
import os
import sys

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from arm_interface import command_auth, wire
from arm_interface.config import ParameterError
from arm_interface.ros_executor import make_executor, spin_until
from arm_interface.ros_lifecycle import StopSignal, close_node, freeze_heap
from arm_interface.ros_liveness import DriverWatch
from arm_interface.ros_params import declare_typed, exit_on_config_error
from arm_interface.ros_wire import pack_reference, qos_profile
from reference_gen.ros import SOURCES, declare_run_parameters, run_scenario

#: topic (under the namespace) of the scenario description
SCENARIO_SUFFIX = "/scenario"
#: s of reference per window in a goal run when horizon_s is 0
GOAL_HORIZON_S = 20.0
#: a goal run renews its window once less than this (s, 3/4 of the horizon) lies ahead of sim
#: time: a lockstep run does not wait for this node, and a window renewed only at half a
#: horizon arrived after a loaded controller needed it
GOAL_LEAD_FRACTION = 0.75


class ReferenceNode(Node):
    def __init__(self) -> None:
        super().__init__("reference")
        self.params = declare_run_parameters(self)
        duration = declare_typed(self, "duration", 0.0, "a number >= 0 (s)")
        self.horizon_s = declare_typed(self, "horizon_s", 0.0, "a number >= 0 (s)")
        for name, value in (("duration", duration), ("horizon_s", self.horizon_s)):
            if not value >= 0.0:
                raise ParameterError(name, f"expected a number >= 0 (s; 0 = the default), "
                                           f"got {value}")
        goal_params = {name: declare_typed(self, name, default, what) for name, default, what in (
            ("goals_file", "", "a path"), ("goal_duration_s", 0.0, "a number >= 0 (s)"),
            ("goal_tolerance_m", 0.0, "a number >= 0 (m)"),
            ("goal_tolerance_deg", 2.0, "a number > 0 (deg)"),
            ("goal_settle_s", 2.0, "a number >= 0 (s)"))}
        self.scenario = run_scenario(self.params, duration)
        self.arm = self.scenario.arm
        self.dt = self.arm.dt
        duration = duration if duration > 0.0 else self.scenario.duration
        self.goals = None
        if self.params.scenario == "goal":
            if self.horizon_s <= 0.0:
                self.horizon_s = GOAL_HORIZON_S
        elif goal_params["goals_file"]:
            raise ParameterError("goals_file", "only scenario 'goal' takes goals")
        #: last sample index needed: n steps, plus t_{n+1} for the answer to the final state
        self.last_index = int(round(duration / self.dt)) + 1
        qos = qos_profile("reference")
        # the run key (soft-arm launch gives it): each segment's window carries its tag
        run_key = os.environ.get(command_auth.RUN_KEY_ENV, "")
        try:
            self.keys = ({k: command_auth.segment_key(run_key, k)
                          for k in range(1, self.arm.n_segments + 1)} if run_key else None)
            self.document_key = command_auth.document_key(run_key) if run_key else None
        except ValueError:
            raise ParameterError(command_auth.RUN_KEY_ENV, "expected a hex key") from None
        self.pubs = {
            k: self.create_publisher(JointTrajectory,
                                     wire.reference_topic(k, self.params.namespace), qos)
            for k in range(1, self.arm.n_segments + 1)
        }
        self.duration = duration
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.scenario_pub = self.create_publisher(
            String, wire.normalize_namespace(self.params.namespace) + SCENARIO_SUFFIX, latched)
        if self.params.scenario == "goal":
            from reference_gen.ros.goal_topics import GoalSession

            self.goals = GoalSession(self, goal_params)
        self._publish_scenario()
        self.driver = DriverWatch(self, wire.state_topic(1, self.params.namespace),
                                  self.params.namespace)
        self.window_start = 0
        self._publish_window(0)
        # Sim time, where windows are renewed or goals started, comes from the driver's tagged
        # states (arm_interface.state_clock), never from /clock: /clock carries no tag, and
        # rclpy's one-message /clock reader lets any message on it hide the driver's newest.
        # Each new sample renews what is due, so no timer is needed either.
        self.state_clock = None
        if self.goals is not None or (self.horizon_s > 0.0
                                      and self._window_end(0) < self.last_index):
            from arm_interface.state_clock import StateClock

            self.state_clock = StateClock(self, self.params.namespace, run_key or None,
                                          on_advance=lambda _t_ns: self._on_sample())
        if self.get_parameter("use_sim_time").value:
            self.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, False)])

    def description(self) -> dict:
        """The ``<ns>/scenario`` JSON (see the module docstring)."""
        p, arm = self.params, self.arm
        return {"scenario": self.scenario.name,
                # a reference source has no amplitude of its own (its description says all)
                "amplitude_scale": float(getattr(self.scenario, "amplitude_scale", 0.0)),
                "ramp_time": float(self.scenario.ramp_time),
                "duration": float(self.duration), "dt": float(arm.dt),
                "n_steps": int(round(self.duration / arm.dt)), "arm": p.arm,
                "arm_name": arm.name, "actuation": arm.actuation_model,
                "n_nodes": int(arm.n_nodes), "tip_radius": float(arm.tip_radius),
                "namespace": p.namespace,
                **({"source": self.scenario.description()} if p.scenario in SOURCES else {})}

    def _publish_scenario(self) -> None:
        topic = self.scenario_pub.topic_name
        self.scenario_pub.publish(String(data=json.dumps(self.description())
                                         if self.document_key is None else
                                         command_auth.sign_json(self.document_key, topic,
                                                                self.description())))

    def sim_time(self) -> float:
        """The newest sim time seen (s): the stamp of the driver's newest state (0 before the
        first, and when the whole run's reference went out at start-up)."""
        return 0.0 if self.state_clock is None else self.state_clock.seconds

    def _on_sample(self) -> None:
        """A newer state came: renew the window when due, and judge the goals."""
        if self.goals is not None:
            self._tick()
        else:
            self._renew()

    def start_index(self) -> int:
        """The first sample a change of the reference may start at: after the newest state
        (sim time), so no controller has used it yet, and after the newest window's start (a
        tagged controller drops a window that does not start after the newest it holds)."""
        newest = int(np.floor(self.sim_time() / self.dt + 1e-6))
        return max(newest + 1, self.window_start + 1)

    def republish_from(self, start: int) -> None:
        """The reference changed from sample ``start`` on: a window from there, and the
        scenario JSON that rebuilds it."""
        self._publish_window(start)
        self._publish_scenario()

    def _tick(self) -> None:
        end = self._window_end(self.window_start)
        start = self.start_index()
        if end < self.last_index and start < self.last_index and \
                self.sim_time() >= (end - GOAL_LEAD_FRACTION * self.horizon_s / self.dt) * self.dt:
            self._publish_window(start)
        self.goals.tick()

    def _window_end(self, start: int) -> int:
        if self.horizon_s <= 0.0:
            return self.last_index
        return min(self.last_index, start + max(2, int(round(self.horizon_s / self.dt))))

    def _publish_window(self, start: int) -> None:
        end = self._window_end(start)
        index = np.arange(start, end + 1)
        times = index * self.dt  # i * dt exactly as the in-process loop forms t_i
        for k, pub in self.pubs.items():
            nodes = self.arm.segment_nodes(k)
            strain, rate, accel = self.scenario.evaluate(times, nodes)
            msg = pack_reference(times, [int(j) for j in nodes], strain, rate, accel)
            if self.keys is not None:
                msg.header.frame_id = command_auth.reference_tag(
                    self.keys[k], [wire.seconds_to_nanoseconds(x) for x in times],
                    msg.joint_names, strain, rate, accel)
            pub.publish(msg)
        self.window_start = start
        self.get_logger().info(
            f"published {self.scenario.name} reference t = {times[0]:.3f} .. {times[-1]:.3f} s "
            f"({index.size} samples) for {len(self.pubs)} segments")

    def _renew(self) -> None:
        end = self._window_end(self.window_start)
        if end >= self.last_index:
            return
        now = self.sim_time()
        middle = 0.5 * (self.window_start + end) * self.dt
        if now >= middle:
            self._publish_window(self.window_start + max(1, (end - self.window_start) // 2))


SUMMARY = """\
The strain references of every segment: a scenario (bending, torsion, shear, extension), a
keyframes file (trajectory_file) or goals planned into strains (goals_file, or goals sent on
<ns>/goal), published ahead (horizon_s) on <ns>/segment_<k>/reference, transient-local."""


def main(argv: list[str] | None = None) -> int:
    from arm_interface.ros_lifecycle import start_node_process

    start_node_process("reference", argv, package="reference_gen", summary=SUMMARY,
                       example="--ros-args -r __ns:=/arm -p scenario:=bending")
    stop = StopSignal()
    node = executor = None
    try:
        node = exit_on_config_error("reference", ReferenceNode)
        executor = exit_on_config_error("reference", lambda: make_executor(node))
        gone = Future()

        def watch() -> None:
            # sim time runs, or the driver's heartbeat came: the driver is up. The heartbeat too:
            # a reference node once outlived a killed simulator by 30 s without a word (1 run in
            # about 25); armed on sim time alone, one that missed /clock would never judge
            if node.driver.beats > 0 or node.sim_time() > 0.0:
                node.driver.arm()
            if node.driver.check() and not gone.done():
                print(f"reference: the driver is gone ({node.driver.reason}): exiting",
                      file=sys.stderr, flush=True)
                gone.set_result(True)

        freeze_heap()
        spin_until(executor, gone, between=watch, stop=stop)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    except Exception as exc:  # a bad parameter: say so and exit non-zero
        print(f"reference: error: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        return 1
    finally:
        close_node(node, stop, executor)
    return 0


if __name__ == "__main__":
    sys.exit(main())
