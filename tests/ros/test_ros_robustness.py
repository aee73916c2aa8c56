"""Nothing lost, nothing hangs, nobody else steers (issue 10), through `soft-arm launch` over
real DDS between real processes:

- the recorder stopped (SIGSTOP) for 1 s mid-run: lockstep waits for it and the bag still holds
  every state sample of every segment (the recorder's acknowledgements are the back-pressure);
- a controller stopped (SIGSTOP) for 0.45 s in real time: it counts its answers to the queued
  samples late and does not integrate them (the node's integral itself, read around each
  answer, in this process: unchanged on exactly the answers it counts late);
- the recorder killed mid-run: the run stops with a clear error and a non-zero exit;
- the launcher killed (SIGKILL): every node of the run exits by itself;
- the simulator killed: every other node exits by itself (graph watch of the driver);
- Ctrl-C: a clean stop, exit 0, the bag closed;
- the reference node killed with a short horizon: every segment fails, and lockstep steps on at
  full speed with zero actuation instead of one step per command timeout;
- a rogue process answering segment 2's states with well-formed commands, and sending segment
  3's controller states stamped far in the future: no strain changes by more than 1e-9.

Bounds on wall time are generous (a busy 2-core machine); the measured figures are printed.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("rosbags")

from ros_support import PYTHON, REPO, Launch, alive, child_env, run_processes  # noqa: E402

N_NODES = 40  # 8 segments of 5 nodes, dt = 0.1 s


def _stop_for(pid: int, seconds: float) -> None:
    """SIGSTOP the process, and SIGCONT it ``seconds`` later."""
    os.kill(pid, signal.SIGSTOP)
    time.sleep(seconds)
    os.kill(pid, signal.SIGCONT)


def _describe(pid: int) -> str:
    """A live process's module, state and kernel wait channel (for a failure message)."""
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        wchan = Path(f"/proc/{pid}/wchan").read_text()
    except OSError as exc:
        return f"gone ({exc})"
    module = cmd[cmd.index(b"-m") + 1].decode() if b"-m" in cmd else b" ".join(cmd).decode()
    return f"{module} state {state} wchan {wchan}"


def _wait_gone(domain_id: int, timeout: float, pids: list[int] | None = None) -> float | None:
    """Seconds until every process of ``pids`` (default: the run's, found now) has exited."""
    pids = run_processes(domain_id) if pids is None else pids
    start = time.monotonic()
    while time.monotonic() - start < timeout:
        if not any(alive(p) for p in pids):
            return time.monotonic() - start
        time.sleep(0.05)
    return None


class _Launch(Launch):
    def __init__(self, domain_id: int, out: Path, *args: str):
        super().__init__(domain_id, out, *args, n_nodes=N_NODES)

def _states(bag: Path) -> dict[int, dict[int, np.ndarray]]:
    """{segment: {stamp ns: (n, 6) strains}}, read with rosbags (independent of ROS)."""
    from rosbags.highlevel import AnyReader

    from arm_interface import wire

    out: dict[int, dict[int, np.ndarray]] = {}
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            parsed = wire.parse_segment_topic(conn.topic)
            if parsed is not None and parsed[2] == "state":
                msg = reader.deserialize(raw, conn.msgtype)
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                out.setdefault(parsed[1], {})[stamp] = np.asarray(msg.position).reshape(-1, 6)
    return out


def _simulator_status(bag: Path) -> list[dict]:
    from rosbags.highlevel import AnyReader

    out = []
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            if conn.topic == "/diagnostics":
                msg = reader.deserialize(raw, conn.msgtype)
                for st in msg.status:
                    if st.name.startswith("soft_arm/simulator"):
                        d = {kv.key: kv.value for kv in st.values}
                        d.update(name=st.name, message=st.message, level=int(st.level))
                        out.append(d)
    return out


def _grid(n_steps: int) -> list[int]:
    from arm_interface import wire

    return [wire.seconds_to_nanoseconds(i * 0.1) for i in range(n_steps + 1)]


def test_recorder_stalled_for_1s_loses_nothing(tmp_path, ros_domain_id):
    duration, n_steps = 40.0, 400
    run = _Launch(ros_domain_id, tmp_path / "run", "--duration", str(duration))
    try:
        run.wait_step(30)
        (recorder,) = run_processes(ros_domain_id, "recorder_node")
        stopped_at = run.step
        _stop_for(recorder, 1.0)
        code = run.wait(timeout=300)
    finally:
        run.cleanup()
    assert code == 0, run.text()[-3000:]
    assert stopped_at < n_steps, "the run ended before the stall"
    states = _states(tmp_path / "run" / "bag")
    for k in range(1, 9):
        assert sorted(states[k]) == _grid(n_steps), (k, len(states[k]))
    final = [d for d in _simulator_status(tmp_path / "run" / "bag")
             if d["name"] == "soft_arm/simulator"][-1]
    assert int(final["recorder_stalls"]) >= 1, final  # lockstep did wait for the recorder
    assert "bag complete" in run.text()


def test_stalled_controller_in_real_time_freezes_its_integral_on_its_late_answers(
        tmp_path, ros_domain_id):
    """Real time (dt = 0.1 s): segment 3's controller stopped for 0.45 s. The states queued
    meanwhile are answered after their deadline (the driver has stepped on with zero actuation);
    the controller tells so from the stamps and its own clock (segment_controller.deadline)
    and does not integrate those samples; the run completes."""
    run = _Launch(ros_domain_id, tmp_path / "run", "--mode", "realtime", "--duration", "5",
                 "--no-report")
    try:
        run.wait_step(20)
        (controller,) = [p for p in run_processes(ros_domain_id, "controller_node")
                         if b"segment:=3" in Path(f"/proc/{p}/cmdline").read_bytes()]
        _stop_for(controller, 0.45)
        code = run.wait(timeout=120)
    finally:
        run.cleanup()
    assert code == 0, run.text()[-3000:]
    log = (tmp_path / "run" / "logs" / "segment_controller_3.log").read_text()
    late = [line for line in log.splitlines() if "goes out late" in line]
    assert late and "integral frozen for this sample" in late[0], log[-3000:]
    print(late[0])


def test_killed_recorder_stops_the_run(tmp_path, ros_domain_id):
    run = _Launch(ros_domain_id, tmp_path / "run", "--duration", "60")
    try:
        run.wait_step(30)
        (recorder,) = run_processes(ros_domain_id, "recorder_node")
        os.kill(recorder, signal.SIGKILL)
        killed_at = run.step
        code = run.wait(timeout=120)
    finally:
        run.cleanup()
    assert code != 0, run.text()[-3000:]
    log = (tmp_path / "run" / "logs" / "simulator.log").read_text()
    assert "the recorder (a required node) is gone" in log, log[-2000:]
    # the step the launcher saw last (the simulator may stop before its first progress line)
    m = re.search(r"\] (\d+)/600 steps, ", run.text())
    assert m, run.text()[-3000:]
    done = int(m.group(1))
    print(f"recorder killed at step {killed_at}; the simulator stopped at step {done}")
    assert done < 600


def test_launcher_killed_leaves_no_node(tmp_path, ros_domain_id):
    run = _Launch(ros_domain_id, tmp_path / "run", "--duration", "120")
    try:
        run.wait_step(30)
        pids = run_processes(ros_domain_id)
        assert len(pids) == 11
        os.kill(run.proc.pid, signal.SIGKILL)
        gone_after = _wait_gone(ros_domain_id, timeout=30.0, pids=pids)
        lingering = {p: _describe(p) for p in pids if alive(p)}  # before cleanup kills them
    finally:
        run.cleanup()
    print(f"every node gone {gone_after} s after the launcher's SIGKILL")
    assert gone_after is not None, lingering
    # the bag was closed (SIGTERM from the kernel: a clean stop), so it is readable
    assert (tmp_path / "run" / "bag" / "metadata.yaml").exists()
    assert _states(tmp_path / "run" / "bag")[1]


def test_killed_simulator_every_node_exits_by_itself(tmp_path, ros_domain_id):
    """Without a launcher: the nodes themselves watch the driver on the graph."""
    from soft_arm.launcher import LaunchSettings, node_commands

    settings = LaunchSettings(scenario="bending", n_nodes=N_NODES, duration=120.0,
                              simulator_params={"progress_period_s": 0.05})
    commands = node_commands(settings, 8, tmp_path / "bag")
    env = child_env(ros_domain_id)
    procs, logs = {}, {}
    for name, argv in commands:
        if name == "simulator":
            out = subprocess.PIPE
        else:
            logs[name] = tmp_path / f"{name}.log"
            out = logs[name].open("w")
        procs[name] = subprocess.Popen(argv, env=env, stdout=out, stderr=subprocess.STDOUT,
                                       text=True, start_new_session=True)
    try:
        sim = procs["simulator"]
        for line in sim.stdout:
            if line.startswith("progress ") and int(line.split()[1].split("/")[0]) >= 30:
                break
        os.kill(sim.pid, signal.SIGKILL)
        sim.wait(timeout=10)
        t0 = time.monotonic()
        left = {}
        for name, p in procs.items():
            try:
                p.wait(timeout=max(0.1, 30.0 - (time.monotonic() - t0)))
            except subprocess.TimeoutExpired:
                left[name] = p
        gone_after = time.monotonic() - t0
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    print(f"every node gone {gone_after:.2f} s after the simulator's SIGKILL")
    assert not left, sorted(left)
    # the driver's heartbeat stops: every watcher gives up DRIVER_HEARTBEAT_TIMEOUT_S (3 s)
    # later (the target is 5 s; a bound with room for a loaded machine, far below the graph
    # fallback's ~20 s, Fast DDS's participant lease)
    assert gone_after < 12.0
    for name, log in logs.items():
        assert "the driver is gone (no heartbeat for" in log.read_text(), (name, log.read_text())
    failed = {n: (p.returncode, logs[n].read_text()[-1500:]) for n, p in procs.items()
              if n != "simulator" and p.returncode != 0}
    assert not failed, failed


def test_ctrl_c_is_a_clean_stop(tmp_path, ros_domain_id):
    run = _Launch(ros_domain_id, tmp_path / "run", "--duration", "120")
    try:
        run.wait_step(30)
        pids = run_processes(ros_domain_id)
        run.proc.send_signal(signal.SIGINT)
        code = run.wait(timeout=60)
    finally:
        run.cleanup()
    text = run.text()
    assert code == 0, text[-3000:]
    assert "exit code 130" not in text and "Traceback" not in text, text[-3000:]
    assert "stopped by SIGINT" in (tmp_path / "run" / "logs" / "simulator.log").read_text()
    assert _states(tmp_path / "run" / "bag")[1]  # closed: an independent reader opens it
    assert _wait_gone(ros_domain_id, timeout=10.0, pids=pids) is not None


def test_lost_reference_fails_segments_and_steps_on_at_full_speed(tmp_path, ros_domain_id):
    duration, n_steps = 60.0, 600  # one step per command timeout would take 300 s
    run = _Launch(ros_domain_id, tmp_path / "run", "--duration", str(duration),
                 "--reference-horizon", "1.0", "--command-timeout", "0.5")
    try:
        run.wait_step(20)
        # loopback UDP, no shared memory: Fast DDS's stalls the survivors of a SIGKILL
        # (arm_interface.dds_transport)
        for pid in run_processes(ros_domain_id, "_node"):
            maps = Path(f"/proc/{pid}/maps").read_text()
            assert "/dev/shm/fastrtps_" not in maps, f"pid {pid} maps Fast DDS shared memory"
        (reference,) = run_processes(ros_domain_id, "reference_node")
        os.kill(reference, signal.SIGKILL)
        code = run.wait(timeout=200)
    finally:
        run.cleanup()
    assert code == 4, run.text()[-3000:]  # the run finished; a node (the reference) failed
    assert "reference exited" in run.text()
    bag = tmp_path / "run" / "bag"
    states = _states(bag)
    assert all(sorted(states[k]) == _grid(n_steps) for k in range(1, 9))
    final = [d for d in _simulator_status(bag) if d["name"] == "soft_arm/simulator"][-1]
    assert final["message"].startswith("finished"), final["message"]
    assert final["all_segments_failed"] == "true"
    # a bounded wait or a few per segment (a loaded machine can time one out and let it rejoin
    # while its reference lasts), then no crawl: one per step would be hundreds
    assert 8 <= int(final["command_timeouts"]) <= 40, final["command_timeouts"]
    log = "".join((tmp_path / "run" / "logs" / f"segment_controller_{k}.log").read_text()
                  for k in range(1, 9))
    assert "no reference for t" in log


# ---- a rogue process on the domain --------------------------------------------------------
ROGUE_DURATION_S = 4.0


def test_rogue_publisher_changes_no_strain(tmp_path, ros_domain_id):
    from soft_arm.experiment import ClosedLoop, RunSettings

    rogue = subprocess.Popen([PYTHON, str(REPO / "tests" / "ros" / "test_faults.py"), "--rogue",
                              "0:documents,2:good,3:future_state,4:reference"],
                             env=child_env(ros_domain_id),
                             stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
                             start_new_session=True)
    try:
        # the simulator waits for the rogue too (it subscribes every state topic): a run of 40
        # steps takes half a second, which a rogue still discovering the graph would miss
        wait = [f"segment_controller_{k}" for k in range(1, 9)] + ["recorder", "rogue"]
        run = _Launch(ros_domain_id, tmp_path / "run", "--duration", str(ROGUE_DURATION_S),
                     "--sim-param", f"wait_for_subscribers:={wait}")
        try:
            code = run.wait(timeout=200)
        finally:
            run.cleanup()
    finally:
        rogue.send_signal(signal.SIGINT)
        try:
            rogue.wait(timeout=10)
        except subprocess.TimeoutExpired:
            rogue.kill()
    assert code == 0, run.text()[-3000:]
    loop = ClosedLoop(RunSettings(scenario="bending", n_nodes=N_NODES, duration=ROGUE_DURATION_S,
                                  initial="rest"))
    strain = [loop.sim.strains.copy()]
    for _ in range(loop.n_steps):
        loop.step()
        strain.append(loop.sim.strains.copy())
    states = _states(tmp_path / "run" / "bag")
    worst = 0.0
    for i, stamp in enumerate(_grid(loop.n_steps)):
        for k in range(1, 9):
            worst = max(worst, float(np.abs(states[k][stamp]
                                            - strain[i][loop.arm.segment_nodes(k)]).max()))
    print(f"max |run with a rogue - clean run| = {worst:.3e}")
    assert worst <= 1e-9
    status = _simulator_status(tmp_path / "run" / "bag")
    seg2 = [d for d in status if d["name"] == "soft_arm/simulator/segment_2"][-1]
    assert int(seg2["foreign_publishers"]) >= 1, seg2
    assert int(seg2["rejected_auth"]) >= 10, seg2
    seg3 = [d for d in status if d["name"] == "soft_arm/simulator/segment_3"][-1]
    assert seg3["failed"] == "false" and int(seg3["command_timeouts"]) == 0, seg3
    # the rogue's references reached segment 4's controller, which refused them
    log4 = (tmp_path / "run" / "logs" / "segment_controller_4.log").read_text()
    assert "rejected reference: not tagged with this segment's key" in log4, log4[-2000:]
    # the rogue's latched scenario and description and its ERROR in the simulator's name did not
    # reach the bag (only the run's signed documents are recorded): the report is the run's own
    import json

    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "run" / "bag"]) as reader:
        wanted = [c for c in reader.connections
                  if c.topic in ("/arm/scenario", "/arm/description", "/diagnostics")]
        documents, messages = [], []
        for conn, _t, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/diagnostics":
                messages += [st.message for st in msg.status]
            else:
                documents.append((conn.topic, json.loads(msg.data)))
    assert sorted(t for t, _ in documents) == ["/arm/description", "/arm/scenario"], documents
    assert dict(documents)["/arm/scenario"]["scenario"] == "bending"
    assert not any(m.startswith("rogue") for m in messages)
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["settings"]["scenario"] == "bending" and metrics["stopped_with_error"] is None


def test_required_node_exiting_during_startup_stops_the_simulator_at_once(tmp_path,
                                                                          ros_domain_id):
    """The simulator waits for the controllers and the recorder; one controller appears on the
    graph and exits (SIGTERM: a clean exit, as after a refused bag directory or a bad
    parameter) before the handshake completes: the simulator stops at once (exit 2, naming it),
    not after startup_timeout_s. (After a SIGKILL the graph takes Fast DDS's participant lease,
    ~20 s, to drop the node; `soft-arm launch` sees its child exit at once either way.)"""
    from soft_arm.launcher import LaunchSettings, node_commands

    settings = LaunchSettings(scenario="bending", n_nodes=N_NODES, duration=10.0,
                              startup_timeout_s=120.0)
    commands = dict(node_commands(settings, 8, tmp_path / "bag"))
    env = child_env(ros_domain_id)
    logs = {name: tmp_path / f"{name}.log" for name in ("segment_controller_1", "simulator")}
    procs = {}
    for name, log in logs.items():
        with open(log, "w") as fh:
            procs[name] = subprocess.Popen(commands[name], env=env, stdout=fh,
                                           stderr=subprocess.STDOUT, start_new_session=True)
    try:
        names = set()
        import rclpy
        from rclpy.node import Node

        context = rclpy.Context()
        rclpy.init(context=context, domain_id=ros_domain_id)
        probe = Node("startup_probe", context=context)
        end = time.monotonic() + 60
        while time.monotonic() < end and not {"segment_controller_1", "simulator"} <= names:
            names = {n for n, _ in probe.get_node_names_and_namespaces()}
            time.sleep(0.1)
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
        assert {"segment_controller_1", "simulator"} <= names, names
        # on the graph is not yet checking it: the simulator builds its rod first (seconds on a
        # loaded machine), says "waiting for [...]", then checks its start-up every slice
        while time.monotonic() < end and "waiting for" not in logs["simulator"].read_text():
            time.sleep(0.1)
        time.sleep(1.0)  # the simulator's start-up check has seen the controller
        os.kill(procs["segment_controller_1"].pid, signal.SIGTERM)
        t0 = time.monotonic()
        code = procs["simulator"].wait(timeout=60)
        after = time.monotonic() - t0
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    print(f"simulator stopped {after:.2f} s after the controller's exit (exit {code})")
    assert code == 2
    assert after < 15.0  # far below startup_timeout_s = 120 s


def test_a_second_driver_on_the_domain_is_refused_before_step_0(ros_domain_id):
    """Another run's simulator on the same domain and namespace (its states on
    /arm/segment_1/state): the simulator refuses to start, with one line saying why, instead of
    two runs steering each other's segments."""
    other = subprocess.Popen(
        [PYTHON, "-c", "import rclpy, time; from sensor_msgs.msg import JointState; "
                       "from arm_interface import wire; from arm_interface.ros_wire import "
                       "qos_profile; rclpy.init(); n = rclpy.create_node('simulator', "
                       "namespace='/arm'); p = n.create_publisher(JointState, "
                       "wire.state_topic(1), qos_profile('state')); time.sleep(60)"],
        env=child_env(ros_domain_id), stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
        start_new_session=True)
    try:
        time.sleep(2.0)
        proc = subprocess.run(
            [PYTHON, "-m", "cosserat_sim.ros.simulator_node", "--ros-args", "-r", "__ns:=/arm",
             "-p", "duration:=5.0", "-p", "n_nodes:=16", "-p", "startup_timeout_s:=30.0"],
            env=child_env(ros_domain_id), capture_output=True, text=True, timeout=60)
    finally:
        other.kill()
        other.wait(timeout=10)
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert last.startswith("error: 1 other publisher(s) of states on /arm/segment_1/state"), last
    assert "another run on this ROS_DOMAIN_ID" in last


def test_a_controller_node_leaves_its_integral_as_it_was_on_each_answer_that_goes_out_late(
        monkeypatch, ros_domain_id):
    """The node itself, in this process (no other process, no traffic): a bending reference
    window and segment 3's states handed to its callbacks, taken up on time for 20 samples and
    then, after a 0.45 s stall, the ones queued meanwhile all at once; its clock is the test's.
    The error integral of its law, read before and after every answer, grows by exactly
    dt (xbar - x) on each sample answered in time and stays as it was on each one its deadline
    monitor counts late; and the stall makes some late."""
    rclpy = pytest.importorskip("rclpy")
    from arm_interface import command_auth
    from arm_interface.config import load_arm
    from arm_interface.ros_wire import pack_reference, pack_state
    from reference_gen.scenarios import get_scenario
    from segment_controller.ros import controller_node

    arm = load_arm("hydrogel")
    dt, k = arm.dt, 3
    nodes = tuple(int(j) for j in arm.segment_nodes(k))
    scenario = get_scenario("bending", arm)
    times = np.arange(40) * dt
    refs = [scenario.reference(t, np.asarray(nodes)) for t in times]
    window = pack_reference(times, nodes, np.array([r.strain for r in refs]),
                            np.array([r.strain_rate for r in refs]),
                            np.array([r.strain_accel for r in refs]))
    stall_from, stall_s = 20, 0.45
    wall = [0.0]

    class Clock:  # the node's monotonic clock: when it takes a state up
        @staticmethod
        def monotonic() -> float:
            return wall[0]

    monkeypatch.delenv(command_auth.SEGMENT_KEY_ENV, raising=False)
    monkeypatch.setattr(controller_node, "time", Clock)
    rclpy.init(args=["--ros-args", "-p", f"segment:={k}", "-p", f"answer_deadline_s:={dt}"])
    node = None
    try:
        node = controller_node.SegmentControllerNode(f"segment_controller_{k}")
        node._on_reference(window)
        assert node.controller.nodes == nodes and node.deadline is not None
        rng = np.random.default_rng(2)
        frozen, integrated = [], []
        for i in range(35):
            queued = stall_from <= i and times[i] <= times[stall_from] + stall_s
            wall[0] = 100.0 + (times[stall_from] + stall_s if queued else times[i])
            x = refs[i].strain - 0.01 * (1.0 + rng.random(refs[i].strain.shape))
            before, late_before = node.controller.error_integral, node.deadline.late
            node._on_state(pack_state(None, times[i], nodes, x, np.zeros_like(x)))
            after = node.controller.error_integral
            assert node.answered == i + 1
            if node.deadline.late > late_before:
                frozen.append(i)
                np.testing.assert_array_equal(after, before, err_msg=f"sample {i} (late)")
            else:
                integrated.append(i)
                np.testing.assert_allclose(after - before, dt * (refs[i].strain - x),
                                           rtol=1e-12, atol=1e-15, err_msg=f"sample {i}")
        assert frozen and frozen[0] == stall_from, frozen
        assert frozen == list(range(stall_from, frozen[-1] + 1)) and integrated[-1] == 34
        print(f"\nlate, integral frozen: samples {frozen}")
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.shutdown()
