"""The replay driver: a bag's recorded states played to the real controller nodes over DDS, and the
controllers' commands compared with the recorded ones on /diagnostics.

The bag is written with BagWriter from known states; its commands are what the sampled-timing law
(segment_controller.law, the controllers' own code) gives for those states and the bending
reference, computed in this process exactly as a controller node does it (reference samples at
i dt, area scale 1/|v_bar|). One recorded command (segment 4, step 7) is altered by a known
amount: the replay must report that difference there and (round-off) zero everywhere else.
"""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from arm_interface import wire  # noqa: E402
from arm_interface.ros_wire import pack_command, pack_state, qos_profile  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PYTHONPATH = os.pathsep.join(
    str(ROOT / "src" / p) for p in ("arm_interface", "cosserat_sim", "segment_controller",
                                    "reference_gen", "soft_arm")
)
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"
PYTHON = str(VENV_PYTHON if VENV_PYTHON.exists() else sys.executable)

N_STEPS = 20
ALTERED = (7, 4)  #: (step, segment) whose recorded command the bag alters
ALTERATION = 0.25  #: added to one component, N


def _scenario():
    from reference_gen.ros import RunParameters, run_scenario

    return run_scenario(RunParameters(arm="hydrogel", scenario="bending"))


def _reference(scenario, nodes, times):
    from reference_gen.scenarios import SegmentReference

    strain, rate, accel = scenario.evaluate(times, nodes)
    return [SegmentReference(float(t), tuple(nodes), strain[i], rate[i], accel[i],
                             1.0 / np.linalg.norm(strain[i][:, :3], axis=1))
            for i, t in enumerate(times)]


def _write_bag(path: Path) -> dict[tuple[int, int], np.ndarray]:
    """States near the reference, the law's commands for them; returns (step, segment) ->
    command."""
    from arm_interface.bag_writer import BagWriter
    from segment_controller.law import DEFAULT_GAINS, GAIN_PRESETS, SegmentController

    scenario = _scenario()
    arm = scenario.arm
    times = np.arange(N_STEPS + 2) * arm.dt
    commands = {}
    with BagWriter(path) as bag:
        for k in range(1, arm.n_segments + 1):
            bag.add_topic(wire.state_topic(k), wire.STATE_TYPE)
            bag.add_topic(wire.command_topic(k), wire.COMMAND_TYPE)
        log = time.time_ns()
        gains = GAIN_PRESETS[DEFAULT_GAINS]  # what a controller node uses by default
        controllers = {k: SegmentController(arm.segment(k), gains, "sampled") for k in range(1, 9)}
        refs = {k: _reference(scenario, arm.segment_nodes(k), times) for k in controllers}
        for i in range(N_STEPS):
            for k, ctl in controllers.items():
                nodes = [int(j) for j in arm.segment_nodes(k)]
                phase = np.arange(len(nodes))[:, None] + np.arange(6)[None, :] + i
                strain = refs[k][i].strain + 0.02 * np.sin(phase)
                rate = 0.1 * np.cos(phase)
                state = pack_state(None, times[i], nodes, strain, rate)
                command = ctl.command(strain, rate, refs[k][i], refs[k][i + 1])
                recorded = command.copy()
                if (i, k) == ALTERED:
                    recorded[2, 3] += ALTERATION
                commands[(i, k)] = recorded
                msg = pack_command(0.0, nodes, recorded)
                msg.header.stamp = state.header.stamp
                bag.write_message(wire.state_topic(k), state, log + 1000 * (16 * i + k))
                bag.write_message(wire.command_topic(k), msg, log + 1000 * (16 * i + 8 + k))
    return commands


def _start(argv: list[str], env: dict, log: Path) -> subprocess.Popen:
    out = open(log, "wb")
    return subprocess.Popen([PYTHON, *argv], env=env, stdout=out, stderr=subprocess.STDOUT)


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(2)
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)


class _Recorder:
    """A node named ``recorder`` in this process: every state topic and the replay's statuses."""

    def __init__(self, domain_id: int):
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("recorder", context=self.context)
        self.states: dict[int, list] = {k: [] for k in range(1, 9)}
        self.walls: dict[int, list[float]] = {k: [] for k in range(1, 9)}
        self.statuses: list = []
        for k in self.states:
            self.node.create_subscription(JointState, wire.state_topic(k),
                                          lambda m, k=k: self._on_state(k, m),
                                          qos_profile("state", 1000))
        self.node.create_subscription(
            DiagnosticArray, wire.DIAGNOSTICS_TOPIC,
            lambda m: self.statuses.extend(s for s in m.status if s.name == "soft_arm/replay"),
            qos_profile("diagnostics", 1000))
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._spin)
        self.thread.start()

    def _on_state(self, k: int, msg) -> None:
        self.states[k].append(msg)
        self.walls[k].append(time.monotonic())

    def _spin(self) -> None:
        while not self.stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _stamps(msgs) -> list[int]:
    return [m.header.stamp.sec * wire.NS_PER_S + m.header.stamp.nanosec for m in msgs]


def test_load_run_reads_complete_steps(tmp_path):
    from arm_interface.bag_writer import BagWriter
    from cosserat_sim.ros.recorded_run import load_run

    bag_dir = tmp_path / "bag"
    nodes = {1: list(range(1, 3)), 2: list(range(3, 5))}
    with BagWriter(bag_dir) as bag:
        for k in nodes:
            bag.add_topic(wire.state_topic(k), wire.STATE_TYPE)
            bag.add_topic(wire.command_topic(k), wire.COMMAND_TYPE)
        for i in range(4):
            for k, nd in nodes.items():
                if (i, k) == (2, 2):
                    continue  # step 2 lacks segment 2: not a complete step
                bag.write_message(wire.state_topic(k),
                                  pack_state(None, 0.1 * i, nd, np.full((2, 6), i),
                                             np.zeros((2, 6))), i)
                bag.write_message(wire.command_topic(k),
                                  pack_command(0.1 * i, nd, np.full((2, 6), -i)), i)
    run = load_run(str(bag_dir))
    assert run.segments == [1, 2] and run.nodes == {1: (1, 2), 2: (3, 4)}
    assert run.stamps.tolist() == [0, 100_000_000, 300_000_000] and run.dropped_steps == 1
    assert run.difference(2, 300_000_000, np.full((2, 6), -3.0)) == 0.0
    assert run.difference(1, 100_000_000, np.zeros((2, 6))) == 1.0
    assert run.difference(1, 123, np.zeros((2, 6))) is None
    with pytest.raises(ValueError, match="no state messages"):
        load_run(str(bag_dir), namespace="/other")


def test_replay_compares_controller_commands_with_recording(tmp_path, ros_domain_id):
    bag_dir = tmp_path / "bag"
    recorded = _write_bag(bag_dir)
    env = dict(os.environ, PYTHONPATH=PYTHONPATH, ROS_DOMAIN_ID=str(ros_domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    run_args = ["-p", "arm:=hydrogel", "-p", "scenario:=bending"]

    recorder = _Recorder(ros_domain_id)  # the recorder the replay waits for
    states, statuses = recorder.states, recorder.statuses
    procs = []
    try:
        procs.append(_start(["-m", "reference_gen.ros.reference_node", "--ros-args", *run_args,
                             "-p", f"duration:={N_STEPS * 0.1}"], env, tmp_path / "reference.log"))
        for k in range(1, 9):
            procs.append(_start(["-m", "segment_controller.ros.controller_node", "--ros-args",
                                 *run_args, "-p", f"segment:={k}", "-p", "use_sim_time:=true",
                                 "-r", f"__node:=segment_controller_{k}"],
                                env, tmp_path / f"controller_{k}.log"))
        replay = _start(["-m", "cosserat_sim.ros.replay_node", "--ros-args",
                         "-p", f"bag:={bag_dir}",
                         "-p", "command_timeout_s:=5.0", "-p", "startup_timeout_s:=90.0"],
                        env, tmp_path / "replay.log")
        procs.append(replay)
        code = replay.wait(timeout=120)
        time.sleep(0.3)
    finally:
        _stop(procs)
        recorder.close()
    out = (tmp_path / "replay.log").read_text()
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-800:]}"
                     for p in sorted(tmp_path.glob("*.log")))
    assert code == 0, logs

    # the recorded states, unchanged, in order, each once
    for k, msgs in states.items():
        assert _stamps(msgs) == [wire.seconds_to_nanoseconds(i * 0.1) for i in range(N_STEPS)], k
    # one status per replayed step; the altered command shows up at its step and segment only
    per_step = {int(v["step"]): v for v in ({kv.key: kv.value for kv in s.values} for s in statuses)
                if v["step"] != str(N_STEPS)}
    assert sorted(per_step) == list(range(N_STEPS)), logs
    scale = max(np.abs(c).max() for c in recorded.values())
    step, segment = ALTERED
    for i, values in per_step.items():
        assert values["failed_segments"] == "" and values["rejected_commands"] == "0"
        diffs = {k: float(values[f"diff_segment_{k}"]) for k in range(1, 9)}
        for k, d in diffs.items():
            if (i, k) == ALTERED:
                assert d == pytest.approx(ALTERATION, rel=1e-6)
            else:
                assert d <= 1e-9 * scale, (i, k, d)
    last = statuses[-1]
    assert "finished" in last.message and int.from_bytes(last.level, "little") == 1  # WARN: differs
    assert (f"{8 * N_STEPS} commands compared" in out
            and "max |command - recorded| = 0.25" in out), out


def test_replay_passes_conformance(tmp_path, ros_domain_id):
    """The replay is a driver like the simulator: the conformance suite passes it."""
    from arm_interface.bag_writer import BagWriter
    from soft_arm.conformance import run_conformance

    n_steps = 400  # more than the suite consumes (about 20): it must still be stepping when stopped
    bag_dir = tmp_path / "bag"
    rate = np.zeros((10, 6))
    with BagWriter(bag_dir) as bag:
        for k in range(1, 9):
            bag.add_topic(wire.state_topic(k), wire.STATE_TYPE)
        for i in range(n_steps):
            strain = np.tile([0.0, 0.0, 1.0, 0.0, 0.0, 0.0], (10, 1)) + 1e-3 * np.sin(0.1 * i)
            for k in range(1, 9):
                nodes = list(range(10 * k - 9, 10 * k + 1))
                bag.write_message(wire.state_topic(k),
                                  pack_state(None, 0.1 * i, nodes, strain, rate), i)
    driver = f"{PYTHON} -m cosserat_sim.ros.replay_node --ros-args -p bag:={bag_dir}"
    report = run_conformance(driver, domain_id=ros_domain_id, steps=12,
                             duration=0.1 * (n_steps - 1),  # the bag's length
                             extra_env={"PYTHONPATH": PYTHONPATH},
                             log_dir=tmp_path / "driver")
    print(report.table())
    assert report.passed, report.table() + "\n" + report.driver_log


def test_replay_realtime_paces_at_recorded_rate(tmp_path, ros_domain_id):
    """Realtime: one recorded step per recorded dt of wall time, no controllers needed, the
    handshake waits for the node named in wait_for_subscribers (here the recorder)."""
    recorded = _write_bag(tmp_path / "bag")
    env = dict(os.environ, PYTHONPATH=PYTHONPATH, ROS_DOMAIN_ID=str(ros_domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    recorder = _Recorder(ros_domain_id)
    replay = _start(["-m", "cosserat_sim.ros.replay_node", "--ros-args",
                     "-p", f"bag:={tmp_path / 'bag'}",
                     "-p", "mode:=realtime", "-p", "wait_for_subscribers:=['recorder']"],
                    env, tmp_path / "replay.log")
    try:
        code = replay.wait(timeout=60)
        time.sleep(0.3)
    finally:
        _stop([replay])
        recorder.close()
    out = (tmp_path / "replay.log").read_text()
    assert code == 0, out
    for k in range(1, 9):
        assert _stamps(recorder.states[k]) == [wire.seconds_to_nanoseconds(i * 0.1)
                                               for i in range(N_STEPS)]
    period = np.diff(recorder.walls[1])
    print(f"realtime replay: period mean {period.mean():.4f} s, min {period.min():.4f} s, "
          f"max {period.max():.4f} s")
    # paced, not free-running (which delivers the whole bag within milliseconds). Judged on the
    # receiving side, so one sample delivered late and its successor early are the test
    # process's scheduling, not the replay's (a CPU-bound neighbour made one period 0.032 s)
    span = recorder.walls[1][-1] - recorder.walls[1][0]
    assert span > 0.8 * (N_STEPS - 1) * 0.1 and np.median(period) > 0.05, period
    assert period.mean() < 0.3, period
    assert recorded and f"replay: {N_STEPS} steps, 0 commands compared" in out, out
