"""The distributed system over real DDS between real processes (DESIGN.md sections 1, 6).

One lockstep run of the whole system through the launcher (`soft-arm launch`: recorder,
reference node, eight segment-controller processes, simulator), observed from this process:

- it finishes, writes a bag (read back with `rosbags`, independent of ROS) and a report, and the
  arm tracks the bending reference;
- the ROS graph during the run: every controller process subscribes to its own segment's state
  and reference only (and /clock), and publishes its own command only;
- the distributed lockstep run reproduces the in-process sampled loop
  (soft_arm.experiment.run, the same physics and control code) to 1e-9 in every strain.

Plus a short real-time run and a bad parameter failing loudly.
"""
from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ros_support import child_env

pytest.importorskip("rclpy")
pytest.importorskip("rosbags")

from rosbags.highlevel import AnyReader  # noqa: E402

from arm_interface import wire  # noqa: E402

PYTHON = sys.executable
SCENARIO = "bending"
DURATION_S = 10.0  # hydrogel: dt = 0.1 s, 100 lockstep steps
N_SEGMENTS = 8


class GraphProbe:
    """Polls the ROS graph from this process while the run goes on: per controller node, the
    union of the topics it subscribed to and published."""

    def __init__(self, domain_id: int):
        import rclpy
        from rclpy.node import Node

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node("graph_probe", context=self.context)
        self.subscriptions: dict[str, set[str]] = {}
        self.publications: dict[str, set[str]] = {}
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._poll, daemon=True)
        self.thread.start()

    def _poll(self) -> None:
        while not self._stop.is_set():
            try:
                for name, ns in self.node.get_node_names_and_namespaces():
                    if not re.fullmatch(r"segment_controller_\d+", name):
                        continue
                    subs = self.node.get_subscriber_names_and_types_by_node(name, ns)
                    pubs = self.node.get_publisher_names_and_types_by_node(name, ns)
                    self.subscriptions.setdefault(f"{ns}/{name}", set()).update(t for t, _ in subs)
                    self.publications.setdefault(f"{ns}/{name}", set()).update(t for t, _ in pubs)
            except Exception:  # a node vanishing between the two calls
                pass
            time.sleep(0.05)

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def read_bag(bag: Path):
    """(states {(segment, stamp_ns): (n, 6) strains}, diagnostics [DiagnosticArray]) via rosbags."""
    states: dict[tuple[int, int], np.ndarray] = {}
    diagnostics = []
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            parsed = wire.parse_segment_topic(conn.topic)
            if parsed is not None and parsed[2] == "state":
                msg = reader.deserialize(raw, conn.msgtype)
                names = list(msg.name)
                nodes = sorted({int(n.split("/")[0]) for n in names})
                assert names == wire.strain_names(nodes)
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                states[(parsed[1], stamp)] = np.asarray(msg.position, dtype=float).reshape(-1, 6)
            elif conn.topic == wire.DIAGNOSTICS_TOPIC:
                diagnostics.append(reader.deserialize(raw, conn.msgtype))
    return states, diagnostics


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory, domain_ids):
    domain_id = domain_ids()  # conftest: an id of its own
    out = tmp_path_factory.mktemp("launch") / "run"
    probe = GraphProbe(domain_id)
    try:
        proc = subprocess.run(
            [PYTHON, "-m", "soft_arm.launcher", SCENARIO, "--duration", str(DURATION_S),
             "--out", str(out), "--domain-id", str(domain_id), "--no-figures"],
            env=child_env(domain_id), capture_output=True, text=True, timeout=240)
    finally:
        probe.close()
    return proc, out, probe


def test_launch_finishes_records_and_tracks(lockstep_run):
    proc, out, _ = lockstep_run
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert (out / "bag" / "metadata.yaml").exists()
    assert (out / "metrics.json").exists()
    assert "bag: " in proc.stdout and "report: " in proc.stdout

    states, _ = read_bag(out / "bag")
    n_steps = int(round(DURATION_S / 0.1))
    stamps = [wire.seconds_to_nanoseconds(i * 0.1) for i in range(n_steps + 1)]
    for k in range(1, N_SEGMENTS + 1):
        missing = [s for s in stamps if (k, s) not in states]
        assert not missing, f"segment {k}: no recorded state at {missing[:5]} ns"

    from arm_interface.config import load_arm
    from reference_gen.scenarios import get_scenario

    scenario = get_scenario(SCENARIO, load_arm("hydrogel"))
    arm = scenario.arm
    amplitude = 0.0
    final_error = 0.0
    for k in range(1, N_SEGMENTS + 1):
        nodes = arm.segment_nodes(k)
        ref = scenario.reference(n_steps * arm.dt, nodes).strain
        final_error = max(final_error, np.abs(states[(k, stamps[-1])] - ref)[:, 3:5].max())
        amplitude = max(amplitude, np.abs(ref[:, 3:5]).max())
    # the unactuated arm stays straight: its error would be the whole amplitude (~20 1/m)
    assert amplitude > 10.0
    assert final_error < 0.01 * amplitude, (final_error, amplitude)


def test_controllers_subscribe_only_their_own_topics(lockstep_run):
    proc, _, probe = lockstep_run
    assert proc.returncode == 0
    ns = wire.DEFAULT_NAMESPACE
    seen = {name.rsplit("_", 1)[-1]: name for name in probe.subscriptions}
    assert sorted(int(k) for k in seen) == list(range(1, N_SEGMENTS + 1)), probe.subscriptions
    for k in range(1, N_SEGMENTS + 1):
        name = seen[str(k)]
        subs = probe.subscriptions[name]
        own = {wire.state_topic(k, ns), wire.reference_topic(k, ns)}
        assert own <= subs, f"{name} subscribes {sorted(subs)}"
        foreign = {t for t in subs if t.startswith(ns + "/")} - own - {ns + "/driver/alive"}
        assert not foreign, f"{name} also subscribes {sorted(foreign)}"
        # (and the driver's liveliness topic, which carries no data: it says the driver is up)
        assert subs - own <= {wire.CLOCK_TOPIC, "/parameter_events", ns + "/driver/alive"}, \
            sorted(subs)
        arm_pubs = {t for t in probe.publications[name] if t.startswith(ns + "/")}
        assert arm_pubs == {wire.command_topic(k, ns)}, sorted(arm_pubs)


def test_distributed_lockstep_equals_in_process(lockstep_run):
    proc, out, _ = lockstep_run
    assert proc.returncode == 0
    from soft_arm.experiment import RunSettings, run

    # both start at rest: zero actuation, passive static equilibrium (the plant knows no
    # reference to start on)
    result = run(RunSettings(scenario=SCENARIO, arm="hydrogel", timing="sampled",
                             duration=DURATION_S, initial="rest"))
    states, _ = read_bag(out / "bag")
    per = result.arm.nodes_per_segment
    worst = 0.0
    for i, t in enumerate(result.time):
        stamp = wire.seconds_to_nanoseconds(t)
        for k in range(1, N_SEGMENTS + 1):
            rows = slice((k - 1) * per + 1, k * per + 1)
            worst = max(worst, float(np.abs(states[(k, stamp)] - result.strain[i, rows]).max()))
    assert worst <= 1e-9, f"max |distributed - in-process| = {worst:.3e}"
    # and the run moved: the comparison is not between two resting arms
    assert np.abs(result.strain[-1, 1:, 3:5] - result.strain[0, 1:, 3:5]).max() > 1.0


def test_final_diagnostics_report_a_clean_run(lockstep_run):
    proc, out, _ = lockstep_run
    assert proc.returncode == 0
    _, diagnostics = read_bag(out / "bag")
    assert diagnostics, "no /diagnostics recorded"
    # the last message of the simulator's (the recorder publishes its own status too)
    last = [d for d in diagnostics if any(st.name == "soft_arm/simulator" for st in d.status)][-1]
    main = [st for st in last.status if st.name == "soft_arm/simulator"][0]
    values = {kv.key: kv.value for kv in main.values}
    assert main.message.startswith("finished"), main.message
    assert int(values["step"]) == int(round(DURATION_S / 0.1))
    assert values["segments_heard"] == ",".join(str(k) for k in range(1, N_SEGMENTS + 1))
    assert values["failed_segments"] == ""
    assert int(values["rejected_commands"]) == 0
    assert int(values["command_timeouts"]) == 0
    assert int(values["max_iterations"]) >= 1
    segment_names = {st.name for st in last.status} - {"soft_arm/simulator"}
    values_total = float(values["total_mass_kg"])
    assert values_total > 0 or values["total_mass_kg"] == "nan"
    recorder = [st for d in diagnostics for st in d.status if st.name == "soft_arm/recorder"]
    assert recorder and all(int({kv.key: kv.value for kv in st.values}["lost_samples"]) == 0
                            for st in recorder)
    # the recorder runs without sim time, yet stamps its status with the run's (newest /clock)
    stamps = [d.header.stamp.sec + 1e-9 * d.header.stamp.nanosec for d in diagnostics
              if any(st.name == "soft_arm/recorder" for st in d.status)]
    assert stamps == sorted(stamps) and 0.0 <= stamps[0] and stamps[-1] <= DURATION_S + 1e-9
    assert stamps[-1] >= DURATION_S - 0.1 - 1e-9, stamps  # its final status: the last sample
    assert segment_names == {f"soft_arm/simulator/segment_{k}" for k in range(1, N_SEGMENTS + 1)}


def test_realtime_mode_is_paced_and_records_every_step(tmp_path, ros_domain_id):
    out = tmp_path / "rt"
    duration = 1.0
    proc = subprocess.run(
        [PYTHON, "-m", "soft_arm.launcher", SCENARIO, "--mode", "realtime", "--duration",
         str(duration), "--out", str(out), "--domain-id", str(ros_domain_id), "--no-report"],
        env=child_env(ros_domain_id), capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    m = re.search(r"finished: (\d+) steps in ([0-9.]+) s", proc.stdout)
    assert m, proc.stdout[-2000:]
    assert int(m.group(1)) == 10
    # paced to the wall clock: 10 steps of dt = 0.1 s cannot finish in much less than 1 s
    assert float(m.group(2)) >= 0.9 * duration
    states, _ = read_bag(out / "bag")
    for k in range(1, N_SEGMENTS + 1):
        got = sorted(s for (j, s) in states if j == k)
        assert got == [wire.seconds_to_nanoseconds(i * 0.1) for i in range(11)], (k, got)


def test_realtime_controllers_get_the_sample_period_as_their_answer_deadline(tmp_path):
    from soft_arm.launcher import LaunchSettings, node_commands

    for mode, expected in (("realtime", "answer_deadline_s:=0.1"), ("lockstep", None)):
        commands = dict(node_commands(LaunchSettings(scenario=SCENARIO, mode=mode,
                                                     out=tmp_path), 8, None))
        for k in range(1, N_SEGMENTS + 1):
            argv = commands[f"segment_controller_{k}"]
            deadline = [a for a in argv if a.startswith("answer_deadline_s:=")]
            assert deadline == ([expected] if expected else []), (mode, argv)


def test_bad_scenario_fails_loudly(ros_domain_id):
    proc = subprocess.run(
        [PYTHON, "-m", "reference_gen.ros.reference_node", "--ros-args", "-p", "scenario:=nope"],
        env=child_env(ros_domain_id), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "unknown scenario 'nope'" in proc.stderr


def test_simulator_without_a_step_count_fails_loudly(ros_domain_id):
    """The plant does not know the scenario, so it cannot take the scenario's duration."""
    proc = subprocess.run(
        [PYTHON, "-m", "cosserat_sim.ros.simulator_node", "--ros-args", "-p", "arm:=hydrogel"],
        env=child_env(ros_domain_id), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "'duration'" in proc.stderr.strip().splitlines()[-1]


def test_description_and_scenario_topics_split(lockstep_run):
    """/arm/description (the plant's) names no scenario; /arm/scenario (the reference node's)
    carries what a report needs to rebuild the reference."""
    import json

    proc, out, _ = lockstep_run
    assert proc.returncode == 0
    texts = {}
    with AnyReader([out / "bag"]) as reader:
        for conn, _t, raw in reader.messages():
            if conn.topic in ("/arm/description", "/arm/scenario"):
                texts[conn.topic] = json.loads(reader.deserialize(raw, conn.msgtype).data)
    plant, scenario = texts["/arm/description"], texts["/arm/scenario"]
    assert "scenario" not in plant and "amplitude_scale" not in plant, plant
    assert plant["n_steps"] == int(round(DURATION_S / 0.1))
    assert scenario["scenario"] == SCENARIO and scenario["duration"] == DURATION_S
    assert scenario["n_steps"] == plant["n_steps"] and scenario["amplitude_scale"] > 0


def test_backbone_has_every_pose_at_every_sample(lockstep_run):
    proc, out, _ = lockstep_run
    assert proc.returncode == 0
    stamps = []
    with AnyReader([out / "bag"]) as reader:
        for conn, _t, raw in reader.messages():
            if conn.topic == wire.backbone_topic():
                msg = reader.deserialize(raw, conn.msgtype)
                assert len(msg.poses) == 80 + 1
                q = msg.poses[-1].orientation
                assert abs(q.w ** 2 + q.x ** 2 + q.y ** 2 + q.z ** 2 - 1.0) < 1e-9
                stamps.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    n_steps = int(round(DURATION_S / 0.1))
    assert sorted(stamps) == [wire.seconds_to_nanoseconds(i * 0.1) for i in range(n_steps + 1)]


def test_report_from_the_bag_equals_the_in_process_metrics(lockstep_run):
    """`soft-arm report` scores the bag alone (the reference rebuilt from /arm/scenario, the shape
    from /arm/backbone, the mass from /diagnostics) with the same metrics as the in-process run
    of the same settings: NRMSE after the settling time and over the whole run, the shape errors
    and the mass drift agree to 1e-9."""
    import json

    proc, out, _ = lockstep_run
    assert proc.returncode == 0
    from soft_arm.experiment import RunSettings, run

    live = run(RunSettings(scenario=SCENARIO, arm="hydrogel", timing="sampled",
                           duration=DURATION_S, initial="rest")).metrics()
    bag = json.loads((out / "metrics.json").read_text())
    assert bag["complete"] is True
    for key in ("nrmse_percent", "nrmse_percent_whole_run", "shape", "off_axis_rms"):
        assert set(bag[key]) == set(live[key]), key
        for name, value in live[key].items():
            assert bag[key][name] == pytest.approx(value, rel=1e-9, abs=1e-12), (key, name)
    assert bag["mass_drift_relative"] == live["mass_drift_relative"] == 0.0
    assert bag["settings"]["settling_time_s"] == live["settings"]["settling_time_s"]
    assert live["shape"]["tip_orientation_error_max_deg"] > 0.0  # a real comparison
