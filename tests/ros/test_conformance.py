"""`soft-arm conformance`: the suite against real drivers over DDS.

- a tiny reference driver (this file, run as a script: ``python tests/ros/test_conformance.py
  --ros-args -p defect:=none``) that speaks docs/hardware_driver.md with no physics, its tags
  made by examples/tag_state.py (the standard-library example for hardware drivers): it must pass
  every check, and each deliberate defect (``wrong_names``, ``no_wait``, ``no_lockstep``,
  ``crash_on_nan``, ``no_tags``) must fail the check that looks for it;
- the simulator node, which must pass every check.
"""
from __future__ import annotations

import json
import os
import shlex
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
PYTHONPATH = os.pathsep.join(
    str(ROOT / "src" / p) for p in ("arm_interface", "cosserat_sim", "segment_controller",
                                    "reference_gen", "soft_arm")
)
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"
PYTHON = str(VENV_PYTHON if VENV_PYTHON.exists() else sys.executable)
DEFECTS = ("none", "wrong_names", "no_wait", "no_lockstep", "crash_on_nan", "no_tags")


# ---- the tiny driver (a process of its own) ---------------------------------------------------
def _driver_main() -> int:
    """A driver with no physics: strains are a fixed function of time plus the last command."""
    import time

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Empty, Int64, String

    from arm_interface import command_auth, wire
    from arm_interface.config import load_arm
    from arm_interface.ros_liveness import driver_alive_qos, leased_qos
    from arm_interface.ros_wire import (
        WireError,
        pack_state,
        qos_profile,
        stamp_ns,
        time_msg,
        unpack_command,
    )

    sys.path.insert(0, str(ROOT / "examples"))
    import tag_state  # what a hardware driver would copy: the standard library only

    class TinyDriver(Node):
        def __init__(self) -> None:
            super().__init__("tiny_driver")
            self.defect = self.declare_parameter("defect", "none").value
            assert self.defect in DEFECTS, self.defect
            arm = load_arm(self.declare_parameter("arm", "hydrogel").value)
            ns = self.declare_parameter("namespace", "/arm").value
            self.timeout = float(self.declare_parameter("command_timeout_s", 1.0).value)
            self.declare_parameter("mode", "lockstep")
            self.declare_parameter("duration", 0.0)
            self.dt = arm.dt
            self.segments = list(range(1, arm.n_segments + 1))
            run_key = tag_state.run_key_from_environment()
            self.keys = None if run_key is None else {
                k: tag_state.segment_key(run_key, k) for k in self.segments}
            self.nodes = {k: tuple(int(j) for j in arm.segment_nodes(k)) for k in self.segments}
            self.offset = {k: np.zeros((len(v), 6)) for k, v in self.nodes.items()}
            self.state_pubs = {k: self.create_publisher(JointState, wire.state_topic(k, ns),
                                                        qos_profile("state"))
                               for k in self.segments}
            self.subs = {k: self.create_subscription(JointState, wire.command_topic(k, ns),
                                                     lambda m, k=k: self.on_command(k, m),
                                                     qos_profile("command"))
                         for k in self.segments}
            self.clock_pub = self.create_publisher(Clock, wire.CLOCK_TOPIC, qos_profile("clock"))
            self.diag_pub = self.create_publisher(DiagnosticArray, wire.DIAGNOSTICS_TOPIC,
                                                  qos_profile("diagnostics"))
            ns = wire.normalize_namespace(ns)
            self.alive_pub = self.create_publisher(Empty, ns + wire.DRIVER_ALIVE_SUFFIX,
                                                   driver_alive_qos())
            self.create_timer(wire.DRIVER_HEARTBEAT_PERIOD_S,
                              lambda: self.alive_pub.publish(Empty()))
            self.acked = None  # the recorder's newest acknowledged stamp (ns); -1: READY
            self.create_subscription(Int64, ns + wire.RECORDER_ACK_SUFFIX, self.on_ack,
                                     leased_qos())
            self.blocked = False
            n_steps = round(float(self.get_parameter("duration").value) / self.dt)
            doc = {"arm": "hydrogel", "n_steps": n_steps, "dt": self.dt,
                   "n_segments": arm.n_segments}
            topic = ns + wire.DESCRIPTION_SUFFIX
            self.doc_pub = self.create_publisher(String, topic, qos_profile(wire.DOCUMENT_QOS))
            self.doc_pub.publish(String(
                data=command_auth.sign_json(command_auth.document_key(run_key), topic, doc)
                if run_key else json.dumps(doc)))
            self.step = 0
            self.started = False
            self.waiting = False
            self.pending: set[int] = set()
            self.failed: set[int] = set()
            self.timeouts = {k: 0 for k in self.segments}
            self.rejected = self.late = 0
            self.published_at = 0.0
            self.matched_at = None
            self.create_timer(0.02, self.tick)
            self.create_timer(0.2, self.diagnostics)

        def ready(self) -> bool:
            # controller k and the recorder, by name (other nodes read the states too), on every
            # state topic, and matched; a controller on every command topic
            def readers(k):
                return {e.node_name for e in
                        self.get_subscriptions_info_by_topic(self.state_pubs[k].topic_name)}

            return all({f"segment_controller_{k}", "recorder"} <= readers(k)
                       and self.state_pubs[k].get_subscription_count() >= 2
                       and self.subs[k].get_publisher_count() >= 1 for k in self.segments)

        def on_ack(self, msg) -> None:
            self.acked = max(msg.data, -1 if self.acked is None else self.acked)

        def tick(self) -> None:
            if self.blocked:
                self.advance_publish()
                return
            if not self.started:
                if self.defect != "no_wait" and not self.ready():
                    self.matched_at = None
                elif (self.defect == "no_wait"
                      or time.monotonic() - (self.matched_at or time.monotonic()) >= 0.3):
                    self.started = True  # matched for settle_s = 0.3 s, as the simulator
                    self.publish()
                elif self.matched_at is None:
                    self.matched_at = time.monotonic()
                return
            late = time.monotonic() - self.published_at
            if self.defect == "no_lockstep" and late >= 0.05:
                self.advance()
            elif self.waiting and late > self.timeout:
                for k in self.pending:
                    self.timeouts[k] += 1
                self.failed |= self.pending
                self.advance()

        def publish(self) -> None:
            t = self.step * self.dt
            self.t_ns = wire.seconds_to_nanoseconds(t)
            self.clock_pub.publish(Clock(clock=time_msg(t)))
            for k in self.segments:
                n = len(self.nodes[k])
                strain = (np.tile([0.0, 0.0, 1.0, 0.0, 0.0, 0.0], (n, 1)) + 0.01 * np.sin(t)
                          + 1e-3 * self.offset[k])
                nodes = (tuple(j - 1 for j in self.nodes[k]) if self.defect == "wrong_names"
                         else self.nodes[k])
                msg = pack_state(None, t, nodes, strain, np.full((n, 6), 0.01 * np.cos(t)))
                if self.keys is not None and self.defect != "no_tags":
                    tag_state.tag_state(msg, self.keys[k])
                self.state_pubs[k].publish(msg)
            self.pending = set(self.segments) - self.failed
            self.waiting = True
            self.published_at = time.monotonic()

        def on_command(self, k: int, msg: JointState) -> None:
            if self.defect == "crash_on_nan" and not np.isfinite(np.asarray(msg.effort)).all():
                raise RuntimeError("NaN in a command")
            if self.keys is not None and not tag_state.command_is_authentic(msg, self.keys[k]):
                self.rejected += 1
                return
            if stamp_ns(msg) != self.t_ns:
                self.late += 1
                return
            try:
                _, actuation = unpack_command(msg, self.nodes[k])
            except WireError:
                self.rejected += 1
                return
            self.offset[k] = actuation
            self.failed.discard(k)
            self.pending.discard(k)
            if self.waiting and not self.pending and self.defect != "no_lockstep":
                self.advance()

        def advance(self) -> None:
            self.waiting = False
            self.step += 1
            self.advance_publish()

        def advance_publish(self) -> None:
            """Lockstep back-pressure: sample i once the recorder holds sample i - 2."""
            need = wire.seconds_to_nanoseconds((self.step - 2) * self.dt)
            self.blocked = self.acked is not None and self.step >= 2 and self.acked < need
            if not self.blocked:
                self.publish()

        def diagnostics(self) -> None:
            level = DiagnosticStatus.WARN if self.failed or self.rejected else DiagnosticStatus.OK
            values = {"step": self.step, "failed_segments": ",".join(map(str, sorted(self.failed))),
                      "command_timeouts": sum(self.timeouts.values()),
                      "rejected_commands": self.rejected, "late_commands": self.late}
            status = DiagnosticStatus(level=level, name="tiny_driver", message="running",
                                      values=[KeyValue(key=k, value=str(v))
                                              for k, v in values.items()])
            self.diag_pub.publish(DiagnosticArray(status=[status]))

    rclpy.init(args=sys.argv)
    node = TinyDriver()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(_driver_main())


# ---- tests ------------------------------------------------------------------------------------
conformance = pytest.importorskip("soft_arm.conformance")
pytest.importorskip("rclpy")


def _tiny(defect: str) -> str:
    return f"{shlex.quote(PYTHON)} {shlex.quote(__file__)} --ros-args -p defect:={defect}"


def _run(driver: str, domain_id: int, log_dir, **kw):
    report = conformance.run_conformance(driver, domain_id=domain_id,
                                         extra_env={"PYTHONPATH": PYTHONPATH},
                                         log_dir=log_dir, **kw)
    print(report.table())
    return report


#: defect -> the checks it must fail
EXPECTED_FAILURES = {
    "wrong_names": {"joint_names"},
    "no_wait": {"waits_for_subscribers"},
    "no_lockstep": {"lockstep"},
    "crash_on_nan": {"bad_commands_survive"},
    "no_tags": {"states_tagged"},
}


def test_reference_driver_passes(ros_domain_id, tmp_path):
    """With the run key (the default): its states verify, and it takes the suite's tagged
    commands (it rejects any other)."""
    report = _run(_tiny("none"), ros_domain_id, tmp_path, steps=16)
    assert [c.name for c in report.checks] == [n for n, _ in conformance.CHECKS]
    assert report.passed, report.table() + "\n" + report.driver_log
    assert "each tagged with its segment's key" in report.check("states_tagged").reason


@pytest.mark.parametrize("defect", ["no_wait", "no_lockstep", "crash_on_nan"])
def test_suite_catches_defect(defect, ros_domain_id, tmp_path):
    report = _run(_tiny(defect), ros_domain_id, tmp_path, steps=12)
    failed = {c.name for c in report.failed}
    assert EXPECTED_FAILURES[defect] <= failed, report.table()


def test_cli_catches_wrong_names(ros_domain_id, capsys, monkeypatch, tmp_path):
    """Through the CLI: exit status 1, and a defect of one kind fails that check alone."""
    monkeypatch.setenv("PYTHONPATH", PYTHONPATH)
    code = conformance.main(["--driver", _tiny("wrong_names"), "--domain-id", str(ros_domain_id),
                             "--steps", "8", "--log-dir", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 1, out
    rows = {line.split()[0]: line.split()[1] for line in out.splitlines()
            if line.split() and line.split()[0] in dict(conformance.CHECKS)}
    assert len(rows) == len(conformance.CHECKS), out
    assert ({name for name, result in rows.items() if result == "FAIL"}
            == EXPECTED_FAILURES["wrong_names"]), out


def test_suite_catches_a_driver_that_does_not_tag(ros_domain_id, capsys, monkeypatch, tmp_path):
    """Given the run key, a driver that sends its states untagged fails states_tagged alone,
    and the CLI ends on one line saying so; with --insecure the same driver passes."""
    monkeypatch.setenv("PYTHONPATH", PYTHONPATH)
    code = conformance.main(["--driver", _tiny("no_tags"), "--domain-id", str(ros_domain_id),
                             "--steps", "8", "--log-dir", str(tmp_path / "keyed")])
    out = capsys.readouterr().out
    assert code == 1, out
    last = out.strip().splitlines()[-1]
    assert last.startswith("soft-arm conformance: states not tagged with the run key: "), out
    rows = {line.split()[0]: line.split()[1] for line in out.splitlines()
            if line.split() and line.split()[0] in dict(conformance.CHECKS)}
    assert {name for name, result in rows.items() if result == "FAIL"} == {"states_tagged"}, out

    report = _run(_tiny("no_tags"), ros_domain_id, tmp_path / "insecure", steps=8,
                  authenticate=False)
    assert report.passed, report.table()
    assert report.check("states_tagged").reason.startswith("not checked (--insecure")


def test_driver_that_does_not_start(ros_domain_id, tmp_path):
    report = _run(f"{shlex.quote(PYTHON)} -c 'import sys; sys.exit(3)'", ros_domain_id, tmp_path,
                  steps=8, startup_timeout=5.0)
    assert not report.passed
    assert "exited with code 3" in report.check("driver_starts").reason


def test_simulator_passes(ros_domain_id, tmp_path):
    report = _run(conformance.DEFAULT_DRIVER.replace(shlex.quote(sys.executable),
                                                     shlex.quote(PYTHON)),
                  ros_domain_id, tmp_path, steps=16)
    assert report.passed, report.table() + "\n" + report.driver_log
    assert "each tagged with its segment's key" in report.check("states_tagged").reason


# ---- the snapshot the checks judge (no DDS) ---------------------------------------------------
def _harness_after_step(last_step: int, clock_steps: list[int]):
    """A stand-in for the suite's harness: states of steps 0..last_step received, /clock of
    ``clock_steps`` received, dt = 0.1 s."""
    import threading
    from types import SimpleNamespace

    from soft_arm.conformance import _State

    dt_ns = 100_000_000
    states = {1: [_State(0.0, i * dt_ns, [], np.zeros(0), np.zeros(0))
                  for i in range(last_step + 1)]}
    return SimpleNamespace(lock=threading.Lock(), states=states,
                           clock=[i * dt_ns for i in clock_steps],
                           sent={}, recorder_first_stamp={}, dt_ns=dt_ns)


def test_snapshot_waits_for_a_clock_still_in_flight():
    """The executor took step 5's state before step 5's /clock: the snapshot holds that /clock."""
    import threading

    from soft_arm.conformance_checks import settled_snapshot

    h = _harness_after_step(5, [0, 1, 2, 3, 4])

    def deliver():
        with h.lock:
            h.clock.append(5 * h.dt_ns)

    threading.Timer(0.3, deliver).start()
    states, clock, _, _ = settled_snapshot(h, settle_s=5.0)
    assert clock == [i * h.dt_ns for i in range(6)]
    assert len(states[1]) == 6


def test_snapshot_does_not_wait_forever_for_a_clock_never_sent():
    import time

    from soft_arm.conformance_checks import settled_snapshot

    h = _harness_after_step(5, [0, 1, 2, 3, 4])
    start = time.monotonic()
    _, clock, _, _ = settled_snapshot(h, settle_s=0.3)
    assert 0.3 <= time.monotonic() - start < 3.0
    assert max(clock) == 4 * h.dt_ns
