"""`soft-arm conformance --driver EXE`: check a driver (simulator, replay, real hardware) against the
wire contract of docs/hardware_driver.md, without any controller of ours.

The suite starts the driver as a subprocess (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, its own
``ROS_DOMAIN_ID``) and itself plays the eight segment controllers and the recorder (rclpy, in this
process). One run of a few dozen lockstep steps exercises every check:

- steps 0 .. S-1: nominal; every controller answers each state with a zero command stamped with the
  state's stamp, except that the last segment answers step ``DELAY_STEP`` ``DELAY_S`` late (lockstep
  must wait for it) and at step S // 2 two segments first send malformed commands (NaN, wrong
  length, unknown names, a stale stamp), then the good one;
- from step S on, segment ``SILENT_SEGMENT`` stops answering: after its bounded wait the driver must
  count it failed and keep stepping.

The driver is given a fresh run key (``SOFT_ARM_RUN_KEY``, as `soft-arm launch` gives it), the
suite tags every command it sends (the malformed ones too, so that the driver rejects them for
what they are) and verifies each state's tag with its segment's key (``states_tagged``);
``authenticate=False`` (``--insecure``) gives no key and checks no tag.

Checks are named (``CHECKS``); each passes or fails with a reason. ``run_conformance`` returns a
:class:`ConformanceReport`; ``main`` prints its table and exits 1 if any check failed. What is
received is judged in soft_arm.conformance_checks (no ROS): states in full or sparse sensing,
with or without rates, and gaps all conform (docs/hardware_driver.md section 2).
"""
from __future__ import annotations

import argparse
import array
import math
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from arm_interface import command_auth, wire
from arm_interface.config import load_arm
from arm_interface.ros_wire import pack_command, qos_profile, stamp_ns, time_msg_from_ns

from .conformance_checks import (  # noqa: F401 - CHECKS, CheckResult... re-exported (tests, users)
    BAD_KINDS, BAD_SEGMENTS, CHECKS, DELAY_S, DELAY_STEP, DIAGNOSTIC_KEYS, SILENT_SEGMENT,
    STAMP_TOLERANCE_NS, CheckResult, ConformanceReport, evaluate, rejections, reported_failed,
    state_layout_problem)

#: a command line starting the simulator node with this interpreter
DEFAULT_DRIVER = f"{shlex.quote(sys.executable)} -m cosserat_sim.ros.simulator_node"

#: node names of the roles the suite plays (the real nodes' names; a driver may match on them)
CONTROLLER_NODE = "segment_controller_{k}"
RECORDER_NODE = "recorder"


@dataclass
class _State:
    wall: float  #: time.monotonic() at the callback, s
    stamp: int  #: ns
    names: list[str]
    position: np.ndarray
    velocity: np.ndarray
    tagged: bool | None = None  #: whether its tag verified under the segment key (None: no key)
    frame_id: str = ""


def _values_bytes(values) -> bytes:
    """The bytes a tag covers of one value array: float64, little-endian (as on the wire)."""
    return np.asarray(values, dtype="<f8").tobytes()


def _verified(key: bytes, stamp: int, msg, values: bytes) -> bool:
    """command_auth.verify, False on a frame_id it cannot compare (any text must fail here,
    never raise in the suite's callback)."""
    try:
        return command_auth.verify(key, stamp, list(msg.name), values, msg.header.frame_id)
    except (TypeError, ValueError):
        return False


class _Harness:
    """The eight controllers and the recorder, as rclpy nodes of one context (one DDS participant).

    Callbacks run on one executor thread; delayed answers go out from timer threads.
    """

    def __init__(self, context, arm, namespace: str, steps: int, run_key: str | None = None):
        self.arm = arm
        #: segment -> key of its states and commands (None: no run key, nothing tagged)
        self.keys = None if run_key is None else {
            k: command_auth.segment_key(run_key, k) for k in range(1, arm.n_segments + 1)}
        self.ns = namespace
        self.steps = steps
        self.dt_ns = wire.seconds_to_nanoseconds(arm.dt)
        self.segments = list(range(1, arm.n_segments + 1))
        self.nodes = {k: tuple(int(j) for j in arm.segment_nodes(k)) for k in self.segments}
        self.lock = threading.Lock()
        self.states: dict[int, list[_State]] = {k: [] for k in self.segments}
        self.recorded: dict[str, list[int]] = {}  #: recorder: topic -> sizes (bytes) of what it received
        self.recorder_first_stamp: dict[int, int] = {}
        self.sent: dict[tuple[int, int], float] = {}  #: (step, segment) -> wall time the answer left
        self.clock: list[int] = []
        self.diagnostics: list[tuple[float, object]] = []  #: (wall, DiagnosticArray)
        self.silent_from = steps
        self.errors: list[str] = []
        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
        self.controllers = {k: Node(CONTROLLER_NODE.format(k=k), namespace=wire.normalize_namespace(namespace) or "/",
                                    context=context) for k in self.segments}
        self.recorder = Node(RECORDER_NODE, namespace=wire.normalize_namespace(namespace) or "/", context=context)
        self.observer = Node("conformance", context=context)
        self.cmd_pubs = {}
        for node in (*self.controllers.values(), self.recorder, self.observer):
            self.executor.add_node(node)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self._stop and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception as exc:  # a callback error must fail a check, not hang the suite
                self.errors.append(f"{type(exc).__name__}: {exc}")

    # ---- setup ------------------------------------------------------------------------------
    def subscribe_controllers(self) -> None:
        for k, node in self.controllers.items():
            self.cmd_pubs[k] = node.create_publisher(JointState, wire.command_topic(k, self.ns),
                                                     qos_profile("command"))
            node.create_subscription(JointState, wire.state_topic(k, self.ns),
                                     lambda msg, k=k: self._on_state(k, msg), qos_profile("state", 100))
        self.observer.create_subscription(Clock, wire.CLOCK_TOPIC, self._on_clock, qos_profile("clock", 1000))
        self.observer.create_subscription(DiagnosticArray, wire.DIAGNOSTICS_TOPIC, self._on_diagnostics,
                                          qos_profile("diagnostics", 1000))

    def subscribe_recorder(self) -> None:
        for k in self.segments:
            for kind, topic in (("state", wire.state_topic(k, self.ns)), ("command", wire.command_topic(k, self.ns))):
                self.recorder.create_subscription(JointState, topic,
                                                  lambda raw, t=topic, k=k, kind=kind: self._on_record(t, k, kind, raw),
                                                  qos_profile(kind, 100), raw=True)
        self.recorder.create_subscription(Clock, wire.CLOCK_TOPIC, lambda raw: self._on_record(wire.CLOCK_TOPIC, 0, "clock", raw),
                                          qos_profile("clock", 100), raw=True)
        self.recorder.create_subscription(DiagnosticArray, wire.DIAGNOSTICS_TOPIC,
                                          lambda raw: self._on_record(wire.DIAGNOSTICS_TOPIC, 0, "diagnostics", raw),
                                          qos_profile("diagnostics", 100), raw=True)

    # ---- callbacks --------------------------------------------------------------------------
    def _on_record(self, topic: str, k: int, kind: str, raw: bytes) -> None:
        with self.lock:
            self.recorded.setdefault(topic, []).append(len(raw))
            if kind == "state" and k not in self.recorder_first_stamp:
                self.recorder_first_stamp[k] = stamp_ns(deserialize_message(raw, JointState))

    def _on_clock(self, msg) -> None:
        with self.lock:
            self.clock.append(msg.clock.sec * wire.NS_PER_S + msg.clock.nanosec)

    def _on_diagnostics(self, msg) -> None:
        with self.lock:
            self.diagnostics.append((time.monotonic(), msg))

    def _on_state(self, k: int, msg) -> None:
        now = time.monotonic()
        stamp = stamp_ns(msg)
        tagged = None if self.keys is None else _verified(
            self.keys[k], stamp, msg, _values_bytes(msg.position) + _values_bytes(msg.velocity))
        with self.lock:
            self.states[k].append(_State(now, stamp, list(msg.name), np.array(msg.position, dtype=float),
                                         np.array(msg.velocity, dtype=float), tagged,
                                         str(msg.header.frame_id)))
        step = int(round(stamp / self.dt_ns)) if self.dt_ns > 0 else 0
        if k == SILENT_SEGMENT and step >= self.silent_from:
            return
        if step == self.steps // 2 and k in BAD_SEGMENTS:
            for kind in BAD_KINDS:
                self.cmd_pubs[k].publish(self._bad_command(k, stamp, kind))
        if step == DELAY_STEP and k == self.segments[-1]:
            threading.Timer(DELAY_S, self._answer, args=(k, stamp, step)).start()
            return
        self._answer(k, stamp, step)

    def _answer(self, k: int, stamp: int, step: int) -> None:
        msg = pack_command(stamp / 1e9, self.nodes[k], np.zeros((len(self.nodes[k]), 6)))
        time_msg_from_ns(stamp, msg.header.stamp)  # exactly the state's stamp, not via float seconds
        self._tag(k, msg)
        try:
            self.cmd_pubs[k].publish(msg)
        except Exception as exc:  # context shut down while a delayed answer was pending
            self.errors.append(f"publish: {exc}")
            return
        with self.lock:
            self.sent.setdefault((step, k), time.monotonic())

    def _bad_command(self, k: int, stamp: int, kind: str):
        nodes = self.nodes[k]
        msg = JointState()
        msg.name = wire.actuation_names(nodes)
        effort = np.zeros(6 * len(nodes))
        time_msg_from_ns(stamp, msg.header.stamp)
        if kind == "nan":
            effort[3] = math.nan
            effort[7] = math.inf
        elif kind == "wrong_length":
            effort = effort[:-1]
        elif kind == "unknown_names":
            msg.name = wire.actuation_names([j + 1000 for j in nodes])
        elif kind == "stale":
            time_msg_from_ns(stamp - self.dt_ns, msg.header.stamp)
            effort[:] = 1e-3
        msg.effort = array.array("d", effort.tobytes())
        self._tag(k, msg)
        return msg

    def _tag(self, k: int, msg) -> None:
        """Segment k's tag in a command's frame_id (the controller's, when a run key is given)."""
        if self.keys is not None:
            msg.header.frame_id = command_auth.tag(self.keys[k], stamp_ns(msg), list(msg.name),
                                                   _values_bytes(msg.effort))

    # ---- queries ----------------------------------------------------------------------------
    def max_step(self, segments=None) -> int:
        """Highest step index received on all of ``segments`` (-1: none yet)."""
        with self.lock:
            seg = self.segments if segments is None else segments
            return min((round(self.states[k][-1].stamp / self.dt_ns) if self.states[k] else -1) for k in seg)

    def last_state_wall(self) -> float:
        with self.lock:
            return max((s[-1].wall for s in self.states.values() if s), default=0.0)

    def close(self) -> None:
        self._stop = True
        self.thread.join(timeout=5)
        for node in (*self.controllers.values(), self.recorder, self.observer):
            node.destroy_node()
        self.executor.shutdown(timeout_sec=1)


# ---- the run ----------------------------------------------------------------------------------
def driver_command(driver_cmd: str | Sequence[str], arm: str, namespace: str, command_timeout: float,
                   duration: float) -> list[str]:
    """The driver's argv: its command line plus the contract's parameters (hardware_driver.md)."""
    argv = shlex.split(driver_cmd) if isinstance(driver_cmd, str) else list(driver_cmd)
    return argv + ["--ros-args", "-p", f"arm:={arm}", "-p", f"namespace:={namespace}",
                   "-p", "mode:=lockstep", "-p", f"command_timeout_s:={float(command_timeout)!r}",
                   "-p", f"duration:={float(duration)!r}"]


def _tail(path: Path, n: int = 3000) -> str:
    try:
        return path.read_text(errors="replace")[-n:]
    except OSError:
        return ""


def _wait(pred, timeout: float, proc: subprocess.Popen | None = None, poll: float = 0.02) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        if proc is not None and proc.poll() is not None:
            return bool(pred())
        time.sleep(poll)
    return bool(pred())


def run_conformance(driver_cmd: str | Sequence[str] = DEFAULT_DRIVER, *, arm: str = "hydrogel",
                    domain_id: int = 90, steps: int = 24, namespace: str = wire.DEFAULT_NAMESPACE,
                    command_timeout: float = 0.6, startup_timeout: float = 120.0,
                    grace_s: float = 1.5, extra_env: dict[str, str] | None = None,
                    log_dir: str | Path | None = None,
                    authenticate: bool = True) -> ConformanceReport:
    """Run the conformance suite against a driver command line.

    driver_cmd: the driver's command line (string, shell-split, or argv list); the suite appends
    ``--ros-args -p arm:=.. -p namespace:=.. -p mode:=lockstep -p command_timeout_s:=.. -p duration:=..``
    (duration: long enough that the driver is still stepping when the suite stops it).
    arm: preset name or YAML path (the driver and the suite must agree on the segments and dt).
    steps: nominal lockstep steps S (>= 8) before the silent-segment phase.
    command_timeout: the bounded lockstep wait asked of the driver, s.
    startup_timeout: how long the driver may take to advertise its state topics, s.
    grace_s: how long the suite waits after the driver advertises before subscribing, s (a driver
    that does not wait for its subscribers has lost its first states by then).
    extra_env: added to the driver's environment. log_dir: where the driver's stdout/stderr go
    (default: a new temporary directory, removed when every check passed).
    authenticate: give the driver a fresh run key (SOFT_ARM_RUN_KEY), tag the commands and
    check the states' tags (states_tagged); False: no key, no tag checked.
    """
    if steps < 8:
        raise ValueError(f"steps must be >= 8, got {steps}")
    t_start = time.monotonic()
    desc = load_arm(arm)
    text = driver_cmd if isinstance(driver_cmd, str) else shlex.join(driver_cmd)
    report = ConformanceReport(driver=text, arm=arm)
    results: dict[str, tuple[bool, str]] = {}
    duration = 3600.0
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.update(extra_env or {})
    for name in (command_auth.RUN_KEY_ENV, command_auth.SEGMENT_KEY_ENV):
        env.pop(name, None)  # the driver holds this run's key or none, never an inherited one
    run_key = command_auth.new_run_key() if authenticate else None
    if run_key is not None:
        env[command_auth.RUN_KEY_ENV] = run_key
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # for this process's own participant
    own_log_dir = log_dir is None
    log_dir = Path(tempfile.mkdtemp(prefix="soft_arm_conformance_")) if own_log_dir else Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    err_path = log_dir / "driver.stderr"
    with open(log_dir / "driver.stdout", "wb") as out, open(err_path, "wb") as err:
        proc = subprocess.Popen(driver_command(driver_cmd, arm, namespace, command_timeout, duration),
                                env=env, stdout=out, stderr=err, start_new_session=True)
    context = rclpy.Context()
    harness = None
    try:
        rclpy.init(context=context, domain_id=domain_id)
        harness = _Harness(context, desc, namespace, steps, run_key)
        _exercise(harness, proc, desc, namespace, steps, command_timeout, startup_timeout, grace_s, results)
    finally:
        results["shutdown"] = _stop_driver(proc)
        if harness is not None:
            harness.close()
        rclpy.try_shutdown(context=context)
    report.driver_log = _tail(err_path)
    if harness is not None and harness.errors:
        report.driver_log = "suite callback errors: " + "; ".join(harness.errors[:3]) + "\n" + report.driver_log
    for name, _ in CHECKS:
        ok, reason = results.get(name, (False, "not reached (an earlier stage failed)"))
        report.checks.append(CheckResult(name, ok, reason))
    report.steps_seen = len(harness.states[1]) if harness is not None else 0
    report.wall_time_s = time.monotonic() - t_start
    if report.passed and own_log_dir:
        shutil.rmtree(log_dir, ignore_errors=True)
    else:
        report.log_dir = str(log_dir)
    return report


def _stop_driver(proc: subprocess.Popen) -> tuple[bool, str]:
    if proc.poll() is not None:
        return False, f"the driver had already exited (code {proc.returncode}) before SIGINT"
    proc.send_signal(signal.SIGINT)
    try:
        code = proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5)
        return False, "the driver did not exit within 10 s of SIGINT (killed)"
    return True, f"exited with code {code} after SIGINT"


def _exercise(h: _Harness, proc, desc, ns, steps, command_timeout, startup_timeout, grace_s, results) -> None:
    """Drive the phases and fill ``results`` (check name -> (passed, reason))."""
    probe = h.observer
    state_topics = {k: wire.state_topic(k, ns) for k in h.segments}

    def advertised() -> bool:
        return all(probe.get_publishers_info_by_topic(t) for t in state_topics.values())

    if not _wait(advertised, startup_timeout, proc):
        why = (f"driver exited with code {proc.returncode}" if proc.poll() is not None
               else f"no publisher on {[t for t in state_topics.values() if not probe.get_publishers_info_by_topic(t)][:3]} "
                    f"after {startup_timeout:.0f} s")
        results["driver_starts"] = (False, why)
        return
    results["driver_starts"] = (True, f"{len(state_topics)} state topics advertised")
    _check_endpoints(h, ns, results)

    time.sleep(grace_s)  # a driver that does not wait for subscribers starts stepping now
    h.subscribe_controllers()
    time.sleep(0.5)  # controllers matched, recorder not yet: the driver must still wait
    h.subscribe_recorder()

    stall = max(10.0, 6.0 * command_timeout)

    started = time.monotonic()

    def progress_wait(target: int, segments=None) -> bool:
        """Wait until step ``target`` is received on ``segments``; False on a stall or an exit."""
        while h.max_step(segments) < target:
            last = h.last_state_wall()
            if proc.poll() is not None:
                return False
            if time.monotonic() - (last or started) > (stall if last else startup_timeout):
                return False
            time.sleep(0.02)
        return True

    nominal_ok = progress_wait(steps - 1)
    others = [k for k in h.segments if k != SILENT_SEGMENT]
    extra = 3
    silent_ok = nominal_ok and progress_wait(steps + extra, others)
    if silent_ok:  # diagnostics come at their own period: wait (stepping on) for the evidence
        _wait(lambda: reported_failed(h) and rejections(h)[0] >= 3 * len(BAD_SEGMENTS), 3.0, proc)
    evaluate(h, proc, desc, steps, extra, command_timeout, nominal_ok, silent_ok, results)


def _check_endpoints(h: _Harness, ns: str, results) -> None:
    bad = []
    for k in h.segments:
        for info in h.observer.get_publishers_info_by_topic(wire.state_topic(k, ns)):
            q = info.qos_profile
            if info.topic_type != wire.STATE_TYPE:
                bad.append(f"segment {k}: type {info.topic_type}")
            if q.reliability != ReliabilityPolicy.RELIABLE:
                bad.append(f"segment {k}: reliability {q.reliability.name}")
            if q.durability != DurabilityPolicy.VOLATILE:
                bad.append(f"segment {k}: durability {q.durability.name}")
    results["state_topics"] = (not bad, "; ".join(bad[:4]) or "JointState, reliable, volatile on every segment")

    def subscribed() -> bool:
        return all(h.observer.get_subscriptions_info_by_topic(wire.command_topic(k, ns)) for k in h.segments)

    _wait(subscribed, 5.0)
    bad = []
    for k in h.segments:
        infos = h.observer.get_subscriptions_info_by_topic(wire.command_topic(k, ns))
        if not infos:
            bad.append(f"segment {k}: nobody subscribes to {wire.command_topic(k, ns)}")
        for info in infos:
            if info.topic_type != wire.COMMAND_TYPE:
                bad.append(f"segment {k}: type {info.topic_type}")
            if info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL:
                bad.append(f"segment {k}: transient-local reader does not match volatile commands")
    results["command_topics"] = (not bad, "; ".join(bad[:4]) or "JointState readers on every command topic")


# ---- CLI --------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="soft-arm conformance",
                                description="Check a driver against the wire contract (docs/hardware_driver.md).")
    p.add_argument("--driver", default=DEFAULT_DRIVER,
                   help="command line starting the driver (default: the simulator node)")
    p.add_argument("--arm", default="hydrogel", help="arm preset or YAML path (default hydrogel)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID of the run (default: $ROS_DOMAIN_ID, else 90 + pid %% 10)")
    p.add_argument("--steps", type=int, default=24, help="nominal lockstep steps (default 24, >= 8)")
    p.add_argument("--namespace", default=wire.DEFAULT_NAMESPACE)
    p.add_argument("--command-timeout", type=float, default=0.6, help="bounded lockstep wait asked of the driver, s")
    p.add_argument("--log-dir", default=None, help="keep the driver's stdout/stderr here (default: a temporary "
                                                   "directory, removed when every check passed)")
    p.add_argument("--insecure", action="store_true",
                   help="give the driver no run key and check no tag (default: a fresh key in "
                        "SOFT_ARM_RUN_KEY; every state must carry its segment's tag)")
    args = p.parse_args(argv)
    if args.domain_id is None:
        env = os.environ.get("ROS_DOMAIN_ID", "")
        args.domain_id = int(env) if env.isdigit() else 90 + os.getpid() % 10
    report = run_conformance(args.driver, arm=args.arm, domain_id=args.domain_id, steps=args.steps,
                             namespace=args.namespace, command_timeout=args.command_timeout, log_dir=args.log_dir,
                             authenticate=not args.insecure)
    print(report.table())
    if not report.passed:
        print(f"\ndriver output: {report.log_dir}/driver.std{{out,err}}; stderr tail:\n" + report.driver_log[-1500:])
    tags = report.check("states_tagged")
    if not tags.passed:  # the last line: what a driver author must fix first
        print(f"soft-arm conformance: {tags.reason}")
    return 0 if report.passed else 1


if __name__ == "__main__":
    sys.exit(main())
