"""Any bytes, no harm (DESIGN.md section 6), over real DDS between real processes.

A lockstep run with tags on (a run key, as `soft-arm launch` gives it) and its reference in
short windows (so windows are renewed, and old ones can be replayed), beside a hostile process
on the same domain and namespace. The hostile process takes every genuine message of every
topic a node of the run subscribes to (states, commands, reference windows, /clock, the
recorder's acknowledgements, /diagnostics, the scenario and the description) and publishes on
the same topic, while the run goes on:

- replays: the genuine bytes again at once, and the ones captured a few samples earlier;
- mutants of the genuine message: ``header.frame_id`` replaced by non-ASCII text of the tag's
  length, a value made NaN, a name made non-ASCII, one value dropped, bytes flipped, the bytes
  truncated;
- random bytes behind a valid CDR header; and an ``Empty`` on the driver's heartbeat.

The run must not notice: no process exits or prints a traceback, the recorded strains equal
the clean in-process run's to 1e-9, and every node counts what it rejected (controllers and
recorder on /diagnostics, and so in the bag; the simulator per segment and kind).

Run as a script, this file is the hostile process: ``python tests/ros/test_hostile_wire.py
--hostile --segments 8 --namespace /arm`` (see :func:`hostile_main`).
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ros_support import stop_nodes

pytest.importorskip("rclpy")
pytest.importorskip("rosbags")

PYTHON = sys.executable
N_NODES = 40  # hydrogel at N = 40: 8 segments of 5 nodes, dt = 0.1 s
DURATION_S = 4.0
HORIZON_S = 1.0  # reference windows of 1 s, renewed every 0.5 s of sim time
#: a replay is the message captured this many messages earlier on its topic
REPLAY_LAG = 5


# ---- the hostile process -------------------------------------------------------------------
def _mutants(data: bytes, cls, rng: random.Random) -> list[tuple[str, bytes]]:
    """(kind, bytes) variants of one genuine message's CDR bytes ``data`` of type ``cls``."""
    from rclpy.serialization import deserialize_message, serialize_message

    out = [("replay_now", data)]
    msg = deserialize_message(data, cls)
    header = getattr(msg, "header", None)
    if header is not None:
        header.frame_id = "\u00e9" * max(1, len(header.frame_id))
        out.append(("frame_id_non_ascii", serialize_message(msg)))
        msg = deserialize_message(data, cls)
    for field in ("position", "effort"):
        values = getattr(msg, field, None)
        if values is not None and len(values):
            changed = list(values)
            changed[rng.randrange(len(changed))] = float("nan")
            setattr(msg, field, changed)
            out.append(("nan", serialize_message(msg)))
            msg = deserialize_message(data, cls)
            setattr(msg, field, list(values)[:-1])
            out.append(("short", serialize_message(msg)))
            msg = deserialize_message(data, cls)
            break
    names = getattr(msg, "name", None) or getattr(msg, "joint_names", None)
    if names:
        changed = list(names)
        changed[0] = "\u00e9/\u00e9"
        setattr(msg, "name" if hasattr(msg, "name") else "joint_names", changed)
        out.append(("name_non_ascii", serialize_message(msg)))
    flipped = bytearray(data)
    for _ in range(3):
        i = rng.randrange(4, len(flipped)) if len(flipped) > 4 else 0
        flipped[i] ^= 1 << rng.randrange(8)
    out.append(("bit_flips", bytes(flipped)))
    if len(data) > 8:
        out.append(("truncated", data[:rng.randrange(4, len(data))]))
    out.append(("random", b"\x00\x01\x00\x00" + rng.randbytes(rng.randrange(0, 96))))
    return out


def hostile_main(argv: list[str]) -> int:
    """Subscribe to every topic of the run; publish replays and mutants of what comes (see the
    module docstring) until the simulator is gone, or ``--max-s``; print the
    counts sent per topic and kind as one JSON line."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Empty, Int64, Int64MultiArray, String
    from trajectory_msgs.msg import JointTrajectory

    from arm_interface import wire
    from arm_interface.ros_liveness import DRIVER_ALIVE_SUFFIX, leased_qos
    from arm_interface.ros_wire import qos_profile
    from cosserat_sim.ros.record_coverage import RECORDER_HELD_SUFFIX
    from cosserat_sim.ros.startup import RECORDER_ACK_SUFFIX

    p = argparse.ArgumentParser()
    p.add_argument("--hostile", action="store_true")
    p.add_argument("--segments", type=int, default=8)
    p.add_argument("--namespace", default="/arm")
    p.add_argument("--max-s", type=float, default=120.0)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    ns = args.namespace
    rng = random.Random(args.seed)
    rclpy.init()
    node = rclpy.create_node("hostile")
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    topics: list[tuple[str, type, object]] = []
    for k in range(1, args.segments + 1):
        topics += [(wire.state_topic(k, ns), JointState, qos_profile("state")),
                   (wire.command_topic(k, ns), JointState, qos_profile("command")),
                   (wire.reference_topic(k, ns), JointTrajectory, qos_profile("reference"))]
    topics += [(wire.CLOCK_TOPIC, Clock, qos_profile("clock")),
               (wire.DIAGNOSTICS_TOPIC, DiagnosticArray, qos_profile("diagnostics")),
               (ns + "/scenario", String, latched), (ns + "/description", String, latched),
               (ns + RECORDER_ACK_SUFFIX, Int64, leased_qos()),
               (ns + RECORDER_HELD_SUFFIX, Int64MultiArray, leased_qos())]
    # publishers only once the run has started: a second state publisher before step 0 is
    # another run to the simulator, which then refuses to start
    pubs: dict[str, object] = {}
    heartbeat = None
    inbox: list[tuple[str, type, bytes]] = []
    history: dict[str, list[bytes]] = {}
    sent: dict[str, dict[str, int]] = {}
    refused = [0]
    own: set[bytes] = set()  # what this process published comes back to its subscriptions
    last_state = [time.monotonic()]
    started = [False]

    def take(topic: str, cls, data: bytes) -> None:
        if topic.endswith("/state"):
            last_state[0] = time.monotonic()
            started[0] = True
        inbox.append((topic, cls, bytes(data)))

    for topic, cls, qos in topics:
        if topic == wire.DIAGNOSTICS_TOPIC:
            continue  # its own mutants come back on it: a feedback loop, not a test
        node.create_subscription(cls, topic, lambda d, t=topic, c=cls: take(t, c, d), qos,
                                 raw=True)

    def send(topic: str, kind: str, data: bytes) -> None:
        own.add(data)
        try:
            pubs[topic].publish(data)
        except Exception:  # noqa: BLE001 - the RMW refuses some raw bytes: not sent
            refused[0] += 1
            return
        per = sent.setdefault(topic, {})
        per[kind] = per.get(kind, 0) + 1

    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor()
    executor.add_node(node)
    end = time.monotonic() + args.max_s
    print("hostile: up", flush=True)
    try:
        while time.monotonic() < end:  # SIGINT (the test's end) is the other way out
            executor.spin_once(timeout_sec=0.01)
            if started[0] and not pubs:
                pubs.update({topic: node.create_publisher(cls, topic, qos)
                             for topic, cls, qos in topics})
                heartbeat = node.create_publisher(Empty, ns + DRIVER_ALIVE_SUFFIX, leased_qos())
            while pubs and inbox:
                topic, cls, data = inbox.pop(0)
                if data in own:
                    continue
                past = history.setdefault(topic, [])
                past.append(data)
                for kind, bad in _mutants(data, cls, rng):
                    send(topic, kind, bad)
                if len(past) > REPLAY_LAG:
                    send(topic, "replay_old", past[-1 - REPLAY_LAG])
                    del past[:-REPLAY_LAG - 1]
                heartbeat.publish(Empty())
            if started[0] and time.monotonic() - last_state[0] > 1.0 and \
                    node.count_publishers(wire.state_topic(1, ns)) <= 1:
                break  # the simulator is gone (the one publisher left is this process's)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the test's SIGINT during the teardown
        print("hostile: sent " + json.dumps({"sent": sent, "refused_by_rmw": refused[0]}),
              flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# ---- the test ----------------------------------------------------------------------------------
def _env(domain_id: int) -> dict[str, str]:
    """The launcher's environment for its nodes: its transport (loopback UDP) included."""
    from arm_interface.dds_transport import transport_environment

    return transport_environment(dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
                                      PYTHONUNBUFFERED="1"), "udp")


def _in_process_strain() -> np.ndarray:
    """Strains (T, N+1, 6) of the clean in-process sampled loop."""
    from soft_arm.experiment import ClosedLoop, RunSettings

    loop = ClosedLoop(RunSettings(scenario="bending", n_nodes=N_NODES, duration=DURATION_S))
    strain = [loop.sim.strains.copy()]
    for _ in range(loop.n_steps):
        loop.step()
        strain.append(loop.sim.strains.copy())
    return np.array(strain)


def _bag_contents(bag: Path):
    """(strain (T, N+1, 6) over the state stamps, diagnostics statuses as dicts), read with
    `rosbags`, independent of ROS and of soft_arm."""
    from rosbags.highlevel import AnyReader

    from arm_interface import wire

    states: dict[int, dict[int, tuple[list[int], np.ndarray]]] = {}
    counts: dict[int, int] = {}
    statuses = []
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            parsed = wire.parse_segment_topic(conn.topic)
            if parsed is not None and parsed[2] == "state":
                msg = reader.deserialize(raw, conn.msgtype)
                nodes = sorted({int(n.split("/")[0]) for n in msg.name})
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                states.setdefault(stamp, {})[parsed[1]] = (
                    nodes, np.asarray(msg.position, dtype=float).reshape(-1, 6))
                counts[parsed[1]] = counts.get(parsed[1], 0) + 1
            elif conn.topic == wire.DIAGNOSTICS_TOPIC:
                msg = reader.deserialize(raw, conn.msgtype)
                for st in msg.status:
                    d = {kv.key: kv.value for kv in st.values}
                    d.update(name=st.name, message=st.message)
                    statuses.append(d)
    stamps = sorted(states)
    strain = np.full((len(stamps), N_NODES + 1, 6), np.nan)
    for i, stamp in enumerate(stamps):
        for nodes, values in states[stamp].values():
            strain[i, nodes] = values
    return strain, counts, statuses


@pytest.fixture(scope="module")
def hostile_run(tmp_path_factory, domain_ids):
    from arm_interface import command_auth
    from soft_arm.launcher import LaunchSettings, keyed_env, node_commands

    tmp = tmp_path_factory.mktemp("hostile")
    env = _env(domain_ids())
    run_key = command_auth.new_run_key()
    wait = [f"segment_controller_{k}" for k in range(1, 9)] + ["recorder", "hostile"]
    settings = LaunchSettings(scenario="bending", n_nodes=N_NODES, duration=DURATION_S,
                              reference_horizon_s=HORIZON_S, command_timeout_s=10.0,
                              startup_timeout_s=90.0,
                              simulator_params={"wait_for_subscribers": wait})
    commands = dict(node_commands(settings, 8, tmp / "bag"))
    commands = {"hostile": [PYTHON, str(Path(__file__).resolve()), "--hostile"], **commands}
    procs: dict[str, subprocess.Popen] = {}
    logs: dict[str, Path] = {}
    sim_code = None
    alive_at_end: dict[str, bool] = {}
    try:
        for name, argv in commands.items():
            logs[name] = tmp / f"{name}.log"
            with open(logs[name], "w") as log:
                procs[name] = subprocess.Popen(argv, env=keyed_env(name, env, run_key), stdout=log,
                                               stderr=subprocess.STDOUT, start_new_session=True)
        end = time.monotonic() + 240
        while procs["simulator"].poll() is None and time.monotonic() < end:
            for name, p in procs.items():
                if p.poll() is not None and name not in alive_at_end:
                    alive_at_end[name] = False  # exited while the run went on
            time.sleep(0.05)
        sim_code = procs["simulator"].poll()
        for name in procs:
            alive_at_end.setdefault(name, True)
        time.sleep(0.5)  # the recorder's readers may still hold the last samples
    finally:
        stop_nodes(procs)
    texts = {name: path.read_text(errors="replace") for name, path in logs.items()}
    return dict(sim_code=sim_code, alive=alive_at_end, codes={n: p.returncode
                                                              for n, p in procs.items()},
                logs=texts, bag=tmp / "bag")


def _sent(run) -> dict:
    line = next((ln for ln in run["logs"]["hostile"].splitlines()
                 if ln.startswith("hostile: sent ")), None)
    assert line is not None, run["logs"]["hostile"][-2000:]
    return json.loads(line[len("hostile: sent "):])["sent"]


def test_no_node_exits_or_prints_a_traceback(hostile_run):
    run = hostile_run
    assert run["sim_code"] == 0, run["logs"]["simulator"][-3000:]
    sent = _sent(run)
    total = sum(sum(v.values()) for v in sent.values())
    print(f"hostile messages published: {total} on {len(sent)} topics")
    assert len(sent) >= 8 * 3 + 4, sorted(sent)  # every state, command, reference topic, ...
    for name, alive in run["alive"].items():
        if name != "simulator":
            assert alive, f"{name} exited during the run: {run['logs'][name][-2000:]}"
    for name, code in run["codes"].items():
        if name != "hostile":  # stopped by the test's SIGINT: not a node of the run
            assert code == 0, f"{name} exited {code}: {run['logs'][name][-2000:]}"
    for name, text in run["logs"].items():
        assert "Traceback" not in text, f"{name}: {text[-3000:]}"


def test_strains_equal_the_clean_run(hostile_run):
    strain, counts, _ = _bag_contents(hostile_run["bag"])
    clean = _in_process_strain()
    assert counts == {k: clean.shape[0] for k in range(1, 9)}, counts  # no replay recorded
    assert strain.shape == clean.shape
    worst = float(np.max(np.abs(strain[:, 1:] - clean[:, 1:])))
    print(f"max |strain under hostile traffic - clean in-process run| = {worst:.3e}")
    assert worst <= 1e-9


def test_every_node_counts_what_it_rejected(hostile_run):
    _, _, statuses = _bag_contents(hostile_run["bag"])
    sent = _sent(hostile_run)
    for k in range(1, 9):
        final = [d for d in statuses if d["name"] == f"soft_arm/segment_controller_{k}"]
        assert final, f"segment_controller_{k} published no rejection counts"
        last = final[-1]
        state_sent = sent[f"/arm/segment_{k}/state"]
        print(f"segment_controller_{k}: {last}")
        # every tagged replay of a state is refused as such, never acted on
        assert int(last["rejected_replay"]) >= 1
        assert int(last["rejected_auth"]) >= state_sent.get("frame_id_non_ascii", 0) // 2
        assert int(last["rejected_messages"]) <= sum(state_sent.values()) + sum(
            sent[f"/arm/segment_{k}/reference"].values())
        segment = [d for d in statuses if d["name"] == f"soft_arm/simulator/segment_{k}"][-1]
        assert int(segment["rejected_replay"]) >= 1, segment
        assert int(segment["rejected_auth"]) >= 1, segment
    recorder = [d for d in statuses if d["name"] == "soft_arm/recorder"][-1]
    print(f"recorder: {recorder}")
    assert int(recorder["unauthentic_messages"]) >= 8
    assert int(recorder["replayed_messages"]) >= 8


if __name__ == "__main__":
    sys.exit(hostile_main(sys.argv[1:]))
