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
from arm_interface.ros_wire import pack_command, pack_state, qos_profile, time_msg_from_ns  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PYTHONPATH = os.pathsep.join(
    str(ROOT / "src" / p) for p in ("arm_interface", "cosserat_sim", "segment_controller", "reference_gen", "soft_arm")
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
                             1.0 / np.linalg.norm(strain[i][:, :3], axis=1)) for i, t in enumerate(times)]


def _write_bag(path: Path) -> dict[tuple[int, int], np.ndarray]:
    """States near the reference, the law's commands for them; returns (step, segment) -> command."""
    from cosserat_sim.ros.bag_writer import BagWriter
    from segment_controller.law import ControlGains, SegmentController

    scenario = _scenario()
    arm = scenario.arm
    times = np.arange(N_STEPS + 2) * arm.dt
    commands = {}
    with BagWriter(path) as bag:
        for k in range(1, arm.n_segments + 1):
            bag.add_topic(wire.state_topic(k), wire.STATE_TYPE)
            bag.add_topic(wire.command_topic(k), wire.COMMAND_TYPE)
        log = time.time_ns()
        controllers = {k: SegmentController(arm.segment(k), ControlGains(), "sampled") for k in range(1, 9)}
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


def test_load_run_reads_complete_steps(tmp_path):
    from cosserat_sim.ros.bag_writer import BagWriter
    from cosserat_sim.ros.replay_node import load_run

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
                bag.write_message(wire.state_topic(k), pack_state(None, 0.1 * i, nd, np.full((2, 6), i), np.zeros((2, 6))), i)
                bag.write_message(wire.command_topic(k), pack_command(0.1 * i, nd, np.full((2, 6), -i)), i)
    run = load_run(str(bag_dir))
    assert run.segments == [1, 2] and run.nodes == {1: (1, 2), 2: (3, 4)}
    assert run.stamps.tolist() == [0, 100_000_000, 300_000_000] and run.dropped_steps == 1
    assert run.difference(2, 300_000_000, np.full((2, 6), -3.0)) == 0.0
    assert run.difference(1, 100_000_000, np.zeros((2, 6))) == 1.0
    assert run.difference(1, 123, np.zeros((2, 6))) is None
    with pytest.raises(ValueError, match="no state messages"):
        load_run(str(bag_dir), namespace="/other")


def test_replay_compares_controller_commands_with_recording(tmp_path, ros_domain_id):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    bag_dir = tmp_path / "bag"
    recorded = _write_bag(bag_dir)
    env = dict(os.environ, PYTHONPATH=PYTHONPATH, ROS_DOMAIN_ID=str(ros_domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    run_args = ["-p", "arm:=hydrogel", "-p", "scenario:=bending"]

    # this process is the recorder the replay waits for: it sees the replayed states and /diagnostics
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    node = rclpy.create_node("recorder", context=context)
    states: dict[int, list] = {k: [] for k in range(1, 9)}
    statuses: list = []
    for k in states:
        node.create_subscription(JointState, wire.state_topic(k), lambda m, k=k: states[k].append(m),
                                 qos_profile("state", 1000))
    node.create_subscription(DiagnosticArray, wire.DIAGNOSTICS_TOPIC,
                             lambda m: statuses.extend(s for s in m.status if s.name == "soft_arm/replay"),
                             qos_profile("diagnostics", 1000))
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin)
    spinner.start()

    procs = []
    try:
        procs.append(_start(["-m", "reference_gen.ros.reference_node", "--ros-args", *run_args,
                             "-p", f"duration:={N_STEPS * 0.1}"], env, tmp_path / "reference.log"))
        for k in range(1, 9):
            procs.append(_start(["-m", "segment_controller.ros.controller_node", "--ros-args", *run_args,
                                 "-p", f"segment:={k}", "-p", "use_sim_time:=true",
                                 "-r", f"__node:=segment_controller_{k}"], env, tmp_path / f"controller_{k}.log"))
        replay = _start(["-m", "cosserat_sim.ros.replay_node", "--ros-args", "-p", f"bag:={bag_dir}",
                         "-p", "command_timeout_s:=5.0", "-p", "startup_timeout_s:=90.0"], env, tmp_path / "replay.log")
        procs.append(replay)
        code = replay.wait(timeout=120)
        time.sleep(0.3)
    finally:
        _stop(procs)
        stop.set()
        spinner.join(timeout=5)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    out = (tmp_path / "replay.log").read_text()
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-800:]}" for p in sorted(tmp_path.glob("*.log")))
    assert code == 0, logs

    # the recorded states, unchanged, in order, each once
    for k, msgs in states.items():
        assert [m.header.stamp.sec * wire.NS_PER_S + m.header.stamp.nanosec for m in msgs] == \
               [wire.seconds_to_nanoseconds(i * 0.1) for i in range(N_STEPS)], k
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
    assert f"{8 * N_STEPS} commands compared" in out and "max |command - recorded| = 0.25" in out, out
