"""Node ``replay``: a driver that plays the per-segment states of a recorded bag
(docs/hardware_driver.md), so controllers can be exercised offline against recorded data.

It speaks the simulator's contract: waits for its subscribers before step 0, publishes /clock and
every segment's recorded state message (unchanged: names, values and stamp as recorded) for each
recorded step t_i, and

- ``lockstep``: waits for a command stamped t_i from every segment (bounded by
  ``command_timeout_s``, then the segment is counted failed and not waited for until it answers
  in time again), then plays t_{i+1};
- ``realtime``: plays one step per recorded dt of wall time; a command is compared when it comes,
  if its stamp is a step already played.

Given the run key (environment SOFT_ARM_RUN_KEY, as `soft-arm launch --driver` and `soft-arm
conformance` give it), each state is re-tagged with this run's segment key (the recorded tags are
the recording run's) and a command whose tag does not verify is rejected before any other check,
as the simulator does (docs/hardware_driver.md section 12).

It applies nothing and records nothing. Every command is compared with the command the bag holds
for the same segment and stamp: ``/diagnostics`` carries, after each step, the largest absolute
difference |command - recorded| of that step (``step_max_abs_diff``, N or N m, and per segment
``diff_segment_<k>``), the running maximum (``max_abs_diff``, and ``max_rel_diff`` relative to
the largest recorded magnitude of that segment), and the driver keys of every driver
(``step``, ``failed_segments``, ``command_timeouts``, ``rejected_commands``, ``late_commands``),
plus one status ``soft_arm/replay/segment_<k>`` per segment (``failed``, ``command_timeouts``,
``diff``).
Level WARN when ``max_abs_diff`` exceeds ``command_tolerance`` or a segment failed. The last line
on stdout is the summary: ``replay: <n> steps, <m> commands compared, max |command - recorded| =
<x> (relative <y>), <f> failed segments``.

Parameters: ``bag`` (required), ``namespace`` (/arm), ``mode`` (lockstep | realtime),
``command_timeout_s`` (2.0), ``wait_for_subscribers`` (["controllers", "recorder"], as the
simulator), ``startup_timeout_s`` (60), ``settle_s`` (0.3), ``command_tolerance`` (1e-9, N / N m),
``first_step`` / ``n_steps`` (0 / 0: the whole bag), ``duration`` (s, 0: the whole bag; at most
that many seconds of it: what a launcher passes), ``record_window`` / ``record_timeout_s`` (2, 30:
in lockstep sample i goes out once a recorder that acknowledges (soft-arm's) has acknowledged
sample i - record_window, as the simulator does; silent that long, it stops the replay, exit 1).
It publishes the driver heartbeat and ``<ns>/description`` (the recorded run's, with this
replay's n_steps, dt and segments, signed with the run's document key).
Exit status: 0 after the last step, 1 when the bag cannot be played, 2 when the subscribers never
matched or a parameter is invalid (one line on stderr naming it, before anything is published).
Run: ``python -m cosserat_sim.ros.replay_node --ros-args -p bag:=out/run1/bag``

The bag's steps and the comparison with them: cosserat_sim.ros.recorded_run.
"""
from __future__ import annotations

import json
import os
import sys
import time as wallclock

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Int64, String

from arm_interface import command_auth, wire
from arm_interface.config import ParameterError
from arm_interface.ros_executor import make_executor, spin_until
from arm_interface.ros_liveness import advertise_driver, leased_qos
from arm_interface.ros_params import declare_typed, exit_on_config_error, resolve_namespace
from arm_interface.ros_wire import (
    WireError,
    qos_profile,
    stamp_ns,
    time_msg_from_ns,
    unpack_command,
)
from cosserat_sim.ros.recorded_run import Comparison, load_run
from cosserat_sim.ros.startup import WaitList, missing_subscribers, wait_descriptor

EXIT_OK, EXIT_RUN_FAILED, EXIT_STARTUP_FAILED = 0, 1, 2


#: name: (default, what it is: its --help and ``ros2 param describe``)
REPLAY_PARAMETERS: dict[str, tuple[object, str]] = {
    "bag": ("", "the recorded bag directory"),
    "namespace": ("", "the wire namespace ('': the node's own, /arm at the root)"),
    "mode": ("lockstep", "lockstep or realtime"),
    "command_timeout_s": (2.0, "a number > 0 (s): a step's wait for every command"),
    "startup_timeout_s": (60.0, "a number > 0 (s): the wait for every subscriber"),
    "settle_s": (0.3, "a number >= 0 (s): from every subscriber matched to step 0"),
    "command_tolerance": (1e-9, "a number >= 0 (N, N m): commands further from the recorded "
                                "ones are reported"),
    "first_step": (0, "an integer >= 0: the recorded step to start at"),
    "n_steps": (0, "an integer >= 0: steps to replay (0: the whole bag)"),
    "record_window": (2, "an integer >= 0 (samples): lockstep waits for the recorder to hold "
                         "sample i - record_window (0: no back-pressure)"),
    "record_timeout_s": (30.0, "a number > 0 (s): silence of the recorder that stops the "
                               "replay"),
    "duration": (0.0, "a number >= 0 (s): at most this much of the bag (0: all of it)"),
}


class ReplayNode(Node):
    """See the module docstring. ``done`` resolves to the process exit status."""

    def __init__(self) -> None:
        super().__init__("replay")
        p = {name: declare_typed(self, name, default, text)
             for name, (default, text) in REPLAY_PARAMETERS.items()}
        p["wait_for_subscribers"] = self.declare_parameter(
            "wait_for_subscribers", ["controllers", "recorder"], wait_descriptor()).value
        if not p["bag"]:
            raise ParameterError("bag", "missing: expected the recorded bag directory")
        if p["mode"] not in ("lockstep", "realtime"):
            raise ParameterError("mode", f"expected lockstep or realtime, got {p['mode']!r}")
        for name in ("command_timeout_s", "startup_timeout_s", "record_timeout_s"):
            if not p[name] > 0.0:
                raise ParameterError(name, f"expected a number > 0 (s), got {p[name]}")
        for name in ("settle_s", "command_tolerance", "first_step", "n_steps", "record_window",
                     "duration"):
            if not p[name] >= 0:
                raise ParameterError(name, f"expected a number >= 0, got {p[name]}")
        self.mode, self.ns = p["mode"], resolve_namespace(self, p["namespace"])
        self.timeout_s, self.startup_timeout_s = (float(p["command_timeout_s"]),
                                                  float(p["startup_timeout_s"]))
        self.settle_s, self.tolerance = float(p["settle_s"]), float(p["command_tolerance"])
        self.record_window, self.record_timeout_s = (int(p["record_window"]),
                                                     float(p["record_timeout_s"]))
        try:
            self.run = load_run(p["bag"], self.ns, int(p["first_step"]), int(p["n_steps"]))
        except (ValueError, OSError) as exc:  # exit 1 (the bag cannot be played), not 2
            raise RuntimeError(f"cannot play bag {p['bag']}: {exc}") from None
        if p["duration"] > 0.0:  # a launcher's run length, s: as many steps at most
            self.run = self.run.first(round(p["duration"] / self.run.dt) + 1)
        self.segments = self.run.segments
        run_key = os.environ.get(command_auth.RUN_KEY_ENV, "")
        try:
            self.keys = ({k: command_auth.segment_key(run_key, k) for k in self.segments}
                         if run_key else None)
            self.document_key = command_auth.document_key(run_key) if run_key else None
        except ValueError:
            raise ParameterError(command_auth.RUN_KEY_ENV, "expected a hex key") from None
        if self.keys is not None:  # tagged once here: the hot path publishes them as they are
            for k in self.segments:
                for msg in self.run.states[k]:
                    msg.header.frame_id = command_auth.tag(
                        self.keys[k], stamp_ns(msg), list(msg.name),
                        bytes(msg.position) + bytes(msg.velocity))
        self.wait = WaitList.parse(p["wait_for_subscribers"], max(self.segments))

        self.clock_pub = self.create_publisher(Clock, wire.CLOCK_TOPIC, qos_profile("clock"))
        self.state_pubs = {k: self.create_publisher(JointState, wire.state_topic(k, self.ns),
                                                    qos_profile("state"))
                           for k in self.segments}
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, wire.DIAGNOSTICS_TOPIC,
                                                     qos_profile("diagnostics"))
        self.command_subs = {k: self.create_subscription(JointState, wire.command_topic(k, self.ns),
                                                         lambda m, k=k: self._on_command(k, m),
                                                         qos_profile("command"))
                             for k in self.segments}
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.description_pub = self.create_publisher(
            String, wire.normalize_namespace(self.ns) + "/description", latched)
        self.description_pub.publish(String(data=self._description()))
        self.heartbeat = advertise_driver(self, self.ns)  # the other nodes watch it
        # lockstep back-pressure: sample i goes out once the recorder holds i - record_window
        self.recorder = "recorder" in self.wait.observers
        self.record_ack_ns = -1
        self.blocked_since: float | None = None
        self.to_play = False
        self.ack_sub = None
        if self.recorder:
            self.ack_sub = self.create_subscription(
                Int64, wire.normalize_namespace(self.ns) + wire.RECORDER_ACK_SUFFIX,
                self._on_record_ack, leased_qos())

        self.done = Future()
        self.index = -1
        self.t_ns = -1
        self.started = self.waiting = False
        self.pending: set[int] = set()
        self.answered: set[int] = set()
        self.failed: set[int] = set()
        self.timeouts = {k: 0 for k in self.segments}
        self.rejected = self.late = 0
        self.cmp = Comparison()
        self.created = wallclock.monotonic()
        self.matched_since: float | None = None
        self.published_at = 0.0
        self.clock_msg = Clock()
        self.startup_timer = self.create_timer(0.05, self._check_startup)
        self.watchdog = self.create_timer(min(0.05, self.timeout_s / 5.0), self._watchdog)
        self.tick_timer = None
        self.get_logger().info(
            f"replaying {self.run.stamps.size} steps of {p['bag']} ({len(self.segments)} segments, "
            f"dt = {self.run.dt:g} s, {self.mode}); "
            f"{sum(map(len, self.run.commands.values()))} recorded "
            f"commands; waiting for {self.wait.describe()}")

    # ---- start-up: the shared driver rule (cosserat_sim.ros.startup) ------------------------
    def missing_subscribers(self) -> list[str]:
        return missing_subscribers(self, self.wait, self.segments, self.ns, self.state_pubs,
                                   self.command_subs, self.clock_pub, self.diagnostics_pub)

    def _check_startup(self) -> None:
        now = wallclock.monotonic()
        missing = self.missing_subscribers()
        if missing:
            self.matched_since = None
            if now - self.created > self.startup_timeout_s:
                self._finish(EXIT_STARTUP_FAILED, DiagnosticStatus.ERROR,
                             f"subscribers not matched after {self.startup_timeout_s:.0f} s: "
                             + "; ".join(missing[:4]))
            return
        if self.matched_since is None:
            self.matched_since = now
        elif now - self.matched_since >= self.settle_s:
            self.startup_timer.cancel()
            self.started = True
            print(f"started {self.run.stamps.size} steps ({self.mode}): all subscribers matched",
                  flush=True)
            self._play_next()
            if self.mode == "realtime":
                self.tick_timer = self.create_timer(self.run.dt, self._tick)

    def _description(self) -> str:
        """``<ns>/description`` of this replay: the recorded run's, with this replay's steps,
        dt and segments (what the recorder's bag and the report need), signed with this run's
        document key."""
        document = {}
        if self.run.description is not None:
            try:
                document = json.loads(self.run.description)
            except ValueError:
                document = {}
            if not isinstance(document, dict):
                document = {}
            document.pop(command_auth.AUTH_FIELD, None)  # the recorded run's, not this one's
        document.update(n_steps=int(self.run.stamps.size) - 1, dt=float(self.run.dt),
                        n_segments=len(self.segments), mode=self.mode, driver="replay")
        document.setdefault("n_nodes", max(max(n) for n in self.run.nodes.values()))
        topic = self.description_pub.topic_name
        return (command_auth.sign_json(self.document_key, topic, document)
                if self.document_key is not None else json.dumps(document))

    def _on_record_ack(self, msg: Int64) -> None:
        if msg.data > self.t_ns or msg.data <= self.record_ack_ns:
            return  # ahead of the newest sample published: not the recorder's; or old
        self.record_ack_ns = int(msg.data)
        if self.to_play and not self.done.done():
            self._play_next()

    def _recorder_holds(self, index: int) -> bool:
        """Whether sample ``index`` may go out: always in real time, without a recorder, or with
        one that does not acknowledge (nothing on its ack topic: a bare bag writer)."""
        if (self.ack_sub is None or self.mode != "lockstep" or index - self.record_window < 0
                or self.ack_sub.get_publisher_count() < 1):
            return True
        return self.record_ack_ns >= int(self.run.stamps[index - self.record_window])

    # ---- per step ---------------------------------------------------------------------------
    def _play_next(self) -> None:
        """Report the step just answered, then publish the next recorded step (or finish) once
        the recorder holds the sample ``record_window`` before it."""
        self.heartbeat.beat()
        if self.index + 1 < self.run.stamps.size and not self._recorder_holds(self.index + 1):
            self.to_play = True
            if self.blocked_since is None:
                self.blocked_since = wallclock.monotonic()
            return
        self.to_play, self.blocked_since = False, None
        if self.index >= 0:
            self._publish_diagnostics()
        self.index += 1
        if self.index >= self.run.stamps.size:
            self._finish(EXIT_OK, *self._status(), summary=True)
            return
        self.t_ns = int(self.run.stamps[self.index])
        self.cmp.step = {}
        time_msg_from_ns(self.t_ns, self.clock_msg.clock)
        self.clock_pub.publish(self.clock_msg)
        self.pending = set(self.segments) - self.failed  # all failed: the watchdog steps on
        self.answered: set[int] = set()
        self.waiting = self.mode == "lockstep"
        self.published_at = wallclock.monotonic()
        for k in self.segments:
            self.state_pubs[k].publish(self.run.states[k][self.index])

    def _on_command(self, k: int, msg: JointState) -> None:
        t_ns = stamp_ns(msg)
        if self.keys is not None and not command_auth.verify(
                self.keys[k], t_ns, msg.name, bytes(msg.effort), msg.header.frame_id):
            self.rejected += 1  # not from segment k's controller of this run
            return
        if not self.started or t_ns > self.t_ns:
            self.rejected += 1  # not a stamp of a step played so far
            return
        if self.mode == "lockstep" and (t_ns != self.t_ns or k in self.answered):
            if t_ns < self.t_ns:
                self.late += 1
            else:
                self.rejected += 1  # a second answer to the same step
            return
        try:
            _, actuation = unpack_command(msg, self.run.nodes[k])
        except WireError as exc:
            self.rejected += 1
            self.get_logger().warning(f"segment {k}: rejected command: {exc}",
                                      throttle_duration_sec=1.0)
            return
        self.cmp.add(self.run, k, t_ns, actuation)
        if self.mode == "realtime":
            return
        self.answered.add(k)
        self.failed.discard(k)  # answered in time again
        self.pending.discard(k)
        if self.waiting and not self.pending:
            self.waiting = False
            self._play_next()

    def _watchdog(self) -> None:
        self.heartbeat.beat()
        if (self.blocked_since is not None and not self.done.done()
                and wallclock.monotonic() - self.blocked_since > self.record_timeout_s):
            self._finish(EXIT_RUN_FAILED, DiagnosticStatus.ERROR,
                         f"the recorder acknowledged nothing for {self.record_timeout_s:.0f} s "
                         f"(last: t = {self.record_ack_ns / 1e9:.6f} s): stopping, the replay "
                         f"would go unrecorded")
            return
        if not self.waiting or wallclock.monotonic() - self.published_at < self.timeout_s:
            return
        for k in self.pending:
            self.timeouts[k] += 1
        self.failed |= self.pending
        self.get_logger().error(f"segments {sorted(self.pending)}: no command for "
                                f"t = {self.t_ns / 1e9:.6f} s "
                                f"within {self.timeout_s} s: marked failed")
        self.waiting = False
        self._play_next()

    def _tick(self) -> None:
        if not self.done.done():
            self._play_next()

    # ---- reporting ---------------------------------------------------------------------------
    def _status(self) -> tuple[bytes, str]:
        problems = []
        if self.cmp.max_abs > self.tolerance:
            problems.append(f"commands differ from the recording by up to {self.cmp.max_abs:.3g}")
        if self.failed:
            problems.append(f"failed segments {sorted(self.failed)}")
        if self.rejected:
            problems.append(f"{self.rejected} rejected commands")
        return ((DiagnosticStatus.WARN, "; ".join(problems)) if problems
                else (DiagnosticStatus.OK, "commands match the recording"))

    def _publish_diagnostics(self, level: bytes | None = None, message: str | None = None) -> None:
        if level is None:
            level, message = self._status()
        values = {
            "mode": self.mode, "step": self.index, "n_steps": int(self.run.stamps.size),
            "time_s": f"{self.t_ns / 1e9:.9g}",
            "failed_segments": ",".join(map(str, sorted(self.failed))),
            "command_timeouts": sum(self.timeouts.values()),
            "rejected_commands": self.rejected, "late_commands": self.late,
            "step_max_abs_diff": f"{max(self.cmp.step.values(), default=0.0):.6g}",
            "max_abs_diff": f"{self.cmp.max_abs:.6g}", "max_rel_diff": f"{self.cmp.max_rel:.6g}",
            "commands_compared": self.cmp.compared,
            "commands_not_recorded": self.cmp.missing_recorded,
        }
        values.update({f"diff_segment_{k}": f"{d:.6g}" for k, d in sorted(self.cmp.step.items())})
        msg = DiagnosticArray()
        time_msg_from_ns(max(self.t_ns, 0), msg.header.stamp)
        msg.status = [DiagnosticStatus(level=level, name="soft_arm/replay", hardware_id="replay",
                                       message=message,
                                       values=[KeyValue(key=k, value=str(v))
                                               for k, v in values.items()])]
        for k in self.segments:
            seg = {"failed": k in self.failed, "command_timeouts": self.timeouts[k],
                   "diff": f"{self.cmp.step[k]:.6g}" if k in self.cmp.step else ""}
            msg.status.append(DiagnosticStatus(
                level=DiagnosticStatus.WARN if k in self.failed else DiagnosticStatus.OK,
                name=f"soft_arm/replay/segment_{k}", hardware_id="replay",
                message="failed: no command within the timeout" if k in self.failed else "ok",
                values=[KeyValue(key=key, value=str(v)) for key, v in seg.items()]))
        self.diagnostics_pub.publish(msg)

    def summary(self) -> str:
        return (f"replay: {max(self.index, 0)} steps, {self.cmp.compared} commands compared, "
                f"max |command - recorded| = {self.cmp.max_abs:.3g} "
                f"(relative {self.cmp.max_rel:.3g}), "
                f"{len(self.failed)} failed segments, {self.rejected} rejected, "
                f"{self.cmp.missing_recorded} not in the recording")

    def _finish(self, code: int, level: bytes, message: str, summary: bool = False) -> None:
        for timer in (self.startup_timer, self.watchdog, self.tick_timer):
            if timer is not None:
                timer.cancel()
        self.waiting = False
        self._publish_diagnostics(level, ("finished: " if summary else "") + message)
        print(self.summary() if summary else f"error: {message}", flush=True)
        if not self.done.done():
            self.done.set_result(code)


def spin(node: ReplayNode) -> int:
    """Spin until the replay is over (or SIGINT); give reliable writers a moment to deliver the
    last samples. Exit status of the run."""
    executor = make_executor(node)
    done = spin_until(executor, node.done, between=node.heartbeat.beat)
    spin_until(executor, None, timeout_s=0.3)
    return int(node.done.result()) if done else EXIT_RUN_FAILED


SUMMARY = """\
A driver that plays a recorded run's states back to the controllers, step by step (lockstep)
or on the wall clock (realtime), and compares their commands with the recorded ones
(command_tolerance): the controllers, checked without the plant."""


def main(argv: list[str] | None = None) -> int:
    from arm_interface.ros_lifecycle import start_node_process

    start_node_process("replay", argv, package="cosserat_sim", summary=SUMMARY,
                       example="--ros-args -r __ns:=/arm -p bag:=out/demo/bag",
                       ros_signal_handlers=True)
    node = None
    try:
        node = exit_on_config_error("replay", ReplayNode)
        return spin(node)
    except (ValueError, OSError, RuntimeError) as exc:  # no bag, an unreadable one, a bad parameter
        print(f"replay: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        return EXIT_RUN_FAILED
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        return EXIT_RUN_FAILED
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
