"""Controllers on another host (DESIGN.md 7): two network namespaces joined by a veth pair.

The simulator, the reference node and the recorder run in one namespace ("host A"), the eight
segment controllers in the other ("host B"). Each namespace has only its loopback and its end of
the veth, so everything between them (DDS discovery by multicast, then the state and command
samples) crosses the veth. Fast DDS's shared-memory transport is switched off
(FASTDDS_BUILTIN_TRANSPORTS=UDPv4): the namespaces still share /dev/shm, which would otherwise
carry the samples around the network. Discovery is not limited to localhost here (that is the
point); it cannot leave the machine, since the namespaces hold no other interface.

The shortened lockstep bending run (N = 40, 3 s of sim time) must reproduce the in-process
sampled loop (soft_arm.experiment.run, the same physics and control code) to 1e-9 in every
strain, as the one-host run does (tests/ros/test_distributed.py).

Root only; skipped with the reason when not root, when `ip` is missing, or when the namespaces
cannot be created. The namespaces (and with them the veth pair) are always deleted afterwards.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("rosbags")

from arm_interface import wire  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("arm_interface", "cosserat_sim", "segment_controller", "reference_gen", "soft_arm")
SCENARIO = "bending"
DURATION_S = 3.0  # hydrogel dt = 0.1 s: 30 lockstep steps
N_NODES = 40
SUBNET = ("169.254.77.1", "169.254.77.2")  # a link-local /30 that exists only in the namespaces


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


@pytest.fixture
def netns_pair():
    """Two namespaces (host A, host B) joined by a veth pair, multicast routed over it."""
    if shutil.which("ip") is None:
        pytest.skip("`ip` (iproute2) is not installed")
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    tag = f"{os.getpid() % 100000}"
    hosts = (f"sa{tag}a", f"sa{tag}b")
    veths = (f"sav{tag}a", f"sav{tag}b")
    created: list[str] = []

    def delete() -> None:
        for ns in reversed(created):
            _ip("netns", "del", ns)  # removes the veth end inside it, and so the pair

    try:
        for ns in hosts:
            result = _ip("netns", "add", ns)
            if result.returncode != 0:
                pytest.skip(f"cannot create a network namespace: {result.stderr.strip()}")
            created.append(ns)
        steps = [("link", "add", veths[0], "type", "veth", "peer", "name", veths[1])]
        for ns, veth, address in zip(hosts, veths, SUBNET):
            steps += [("link", "set", veth, "netns", ns),
                      ("-n", ns, "addr", "add", f"{address}/30", "dev", veth),
                      ("-n", ns, "link", "set", "lo", "up"),
                      ("-n", ns, "link", "set", veth, "up", "multicast", "on"),
                      ("-n", ns, "route", "add", "224.0.0.0/4", "dev", veth)]
        for step in steps:
            result = _ip(*step)
            if result.returncode != 0:
                delete()
                pytest.skip(f"cannot set up the veth pair (ip {' '.join(step)}): "
                            f"{result.stderr.strip()}")
        yield hosts, veths
    finally:
        delete()
        left = set(_ip("netns", "list").stdout.split()) & set(hosts)
        assert not left, f"namespaces left behind: {left}"


def _env(domain_id: int) -> dict[str, str]:
    paths = [str(REPO / "src" / p) for p in PACKAGES]
    old = os.environ.get("PYTHONPATH", "")
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), FASTDDS_BUILTIN_TRANSPORTS="UDPv4",
               ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET", PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join(paths + ([old] if old else [])))
    env.pop("ROS_STATIC_PEERS", None)
    return env


def _stop(proc: subprocess.Popen) -> None:
    """SIGINT, then SIGTERM, then SIGKILL, by PID (`ip netns exec` execs the child itself)."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            return
        proc.send_signal(sig)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass


def _read_states(bag: Path) -> dict[tuple[int, int], np.ndarray]:
    from rosbags.highlevel import AnyReader

    states = {}
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            parsed = wire.parse_segment_topic(conn.topic)
            if parsed is not None and parsed[2] == "state":
                msg = reader.deserialize(raw, conn.msgtype)
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                states[(parsed[1], stamp)] = np.asarray(msg.position, dtype=float).reshape(-1, 6)
    return states


def test_controllers_on_another_host_reproduce_in_process(netns_pair, tmp_path, ros_domain_id):
    from soft_arm.experiment import RunSettings, run
    from soft_arm.launcher import LaunchSettings, node_commands

    (host_a, host_b), (_, veth_b) = netns_pair
    bag = tmp_path / "bag"
    settings = LaunchSettings(scenario=SCENARIO, duration=DURATION_S, n_nodes=N_NODES,
                              startup_timeout_s=60.0, command_timeout_s=5.0)
    env = _env(ros_domain_id)
    procs: dict[str, subprocess.Popen] = {}
    logs: dict[str, Path] = {}
    try:
        for name, argv in node_commands(settings, 8, bag):
            host = host_b if name.startswith("segment_controller_") else host_a
            if name == "recorder":
                # the recorder is the observer here, not under test: its plain executor
                argv = argv + ["-p", "executor:=single"]
            logs[name] = tmp_path / f"{name}.log"
            with open(logs[name], "wb") as log:
                procs[name] = subprocess.Popen(["ip", "netns", "exec", host] + argv, env=env,
                                               stdout=log, stderr=subprocess.STDOUT)
        try:
            code = procs["simulator"].wait(timeout=150)
        except subprocess.TimeoutExpired:
            code = None
    finally:
        for name in ["simulator"] + [n for n in procs if n not in ("simulator", "recorder")] + \
                ["recorder"]:
            if name in procs:
                _stop(procs[name])
    sim_log = logs["simulator"].read_text(errors="replace")
    # the samples crossed the veth: 30 steps x 8 segments of states and commands, both ways
    counters = json.loads(_ip("-n", host_b, "-s", "-j", "link", "show", veth_b).stdout)[0]
    rx, tx = counters["stats64"]["rx"]["bytes"], counters["stats64"]["tx"]["bytes"]
    assert code == 0, f"simulator exit {code}:\n{sim_log[-3000:]}"
    assert "finished: 30 steps" in sim_log, sim_log[-2000:]
    print(f"host B veth: rx {rx} B, tx {tx} B")
    assert rx > 50_000 and tx > 50_000, f"host B's veth: rx {rx} B, tx {tx} B"

    result = run(RunSettings(scenario=SCENARIO, arm="hydrogel", timing="sampled",
                             n_nodes=N_NODES, duration=DURATION_S))
    states = _read_states(bag)
    per = result.arm.nodes_per_segment
    assert result.arm.n_nodes == N_NODES and per == 5
    worst = 0.0
    for i, t in enumerate(result.time):
        stamp = wire.seconds_to_nanoseconds(t)
        for k in range(1, 9):
            assert (k, stamp) in states, f"no recorded state of segment {k} at t = {t} s"
            rows = slice((k - 1) * per + 1, k * per + 1)
            worst = max(worst, float(np.abs(states[(k, stamp)] - result.strain[i, rows]).max()))
    assert worst <= 1e-9, f"max |two hosts - in-process| = {worst:.3e}"
    # the arm moved: the comparison is not between two resting arms
    assert np.abs(result.strain[-1, 1:, 3:5] - result.strain[0, 1:, 3:5]).max() > 1.0


def test_namespaces_are_isolated_from_each_other_without_the_veth(netns_pair):
    """The namespaces are really separate hosts: host B sees none of host A's addresses."""
    (host_a, host_b), _ = netns_pair
    a = _ip("-n", host_a, "-4", "addr").stdout
    b = _ip("-n", host_b, "-4", "addr").stdout
    assert SUBNET[0] in a and SUBNET[0] not in b
    assert SUBNET[1] in b and SUBNET[1] not in a
