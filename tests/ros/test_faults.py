"""Fault tolerance of the distributed system, over real DDS between real processes.

- A segment controller killed with SIGKILL mid-run (lockstep): the simulator marks the segment
  failed within ``command_timeout_s`` (zero actuation, on /diagnostics and so in the bag) and keeps
  stepping; the other segments keep tracking about as well as in the nominal run; a restarted
  controller process rejoins and its segment tracks again.
- Bad commands from a rogue process on a segment's command topic while the real controllers run:
  wrong length, unknown names, NaN/Inf, a stamp that is not the current sample: rejected and
  counted per kind, and the run equals the clean in-process run (the rejected commands changed
  nothing). A command beyond ``max_force``/``max_moment`` is clamped: the run equals the
  in-process loop with the same per-component clamp.
- An impossible load mid-run (the test-only ``test_tip_force``) through the launcher: the
  simulator exits 1 with an ERROR diagnostic naming the step, every process is stopped, the bag
  is readable and the report says where the run stopped.

The nominal references are the in-process loop (soft_arm.experiment.ClosedLoop), which the
distributed lockstep run reproduces to 1e-9 (tests/ros/test_distributed.py).

Run as a script, this file is the rogue publisher: ``python tests/ros/test_faults.py --rogue
'2:length,3:names' --domain-id D`` (see :func:`rogue_main`).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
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

PYTHON = sys.executable
REPO = Path(__file__).resolve().parents[2]
N_NODES = 40  # hydrogel preset at N = 40: 8 segments of 5 nodes, dt = 0.1 s
COMMAND_TIMEOUT_S = 0.5
BAD_SEGMENTS = {2: "length", 3: "names", 5: "nonfinite", 6: "stamp"}
#: samples ahead of a rogue's "future" command (kind ``stamp``)
FUTURE_STEPS = 100_000


# ---- the system, started process by process (the launcher's own command lines) ---------------
class System:
    """Recorder, reference, controllers and simulator as `soft-arm launch` starts them
    (soft_arm.launcher.node_commands), each its own process, plus extra processes; every process
    is ended by its PID."""

    def __init__(self, tmp: Path, domain_id: int, duration: float, sim_params: dict | None = None,
                 extra: list[tuple[str, list[str]]] | None = None, without: tuple[str, ...] = ()):
        from soft_arm.launcher import LaunchSettings, node_commands

        self.tmp = tmp
        self.bag = tmp / "bag"
        self.env = child_env(domain_id)
        settings = LaunchSettings(scenario="bending", n_nodes=N_NODES, duration=duration,
                                  command_timeout_s=COMMAND_TIMEOUT_S, startup_timeout_s=90.0,
                                  simulator_params={"progress_period_s": 0.05,
                                                    **(sim_params or {})})
        self.commands = dict(node_commands(settings, 8, self.bag))
        self.procs: dict[str, subprocess.Popen] = {}
        self.step = 0
        self.sim_lines: list[str] = []
        for name, argv in list(self.commands.items())[:-1] + list(extra or []):
            if name not in without:
                self.start(name, argv)
        self.start("simulator", self.commands["simulator"])

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        self.commands.setdefault(name, argv)
        if name == "simulator":
            proc = subprocess.Popen(argv, env=self.env, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True, start_new_session=True)
            threading.Thread(target=self._pump, args=(proc,), daemon=True).start()
        else:
            log = open(self.tmp / f"{name}.{len(self.procs)}.log", "w")
            proc = subprocess.Popen(argv, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                    start_new_session=True)
            log.close()
        self.procs[name] = proc
        return proc

    def _pump(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            self.sim_lines.append(line)
            if line.startswith("progress "):
                self.step = int(line.split()[1].split("/")[0])

    def wait_step(self, step: int, timeout: float) -> None:
        end = time.monotonic() + timeout
        while self.step < step:
            if self.procs["simulator"].poll() is not None or time.monotonic() > end:
                raise AssertionError(f"simulator did not reach step {step} (at {self.step}): "
                                     + "".join(self.sim_lines[-20:]))
            time.sleep(0.01)

    def wait_simulator(self, timeout: float) -> int:
        try:
            return self.procs["simulator"].wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError("simulator still running: " + "".join(self.sim_lines[-20:]))

    def kill(self, name: str) -> None:
        os.kill(self.procs[name].pid, signal.SIGKILL)
        self.procs[name].wait(timeout=10)

    def close(self) -> None:
        """Simulator first, then the other nodes, the recorder last (it finalises the bag)."""
        time.sleep(0.5)  # the recorder's readers may still hold the last samples
        order = ["simulator"] + [n for n in self.procs if n not in ("simulator", "recorder")] + \
            ["recorder"]
        for sig, grace in ((signal.SIGINT, 10.0), (signal.SIGKILL, 5.0)):
            for name in order:
                p = self.procs.get(name)
                if p is not None and p.poll() is None:
                    os.kill(p.pid, sig)
                    try:
                        p.wait(timeout=grace)
                    except subprocess.TimeoutExpired:
                        pass


def in_process(duration: float, clamp: tuple[float, float] | None = None):
    """Strains (T, N+1, 6) and applied actuation of the in-process sampled loop; with ``clamp``
    = (max_force, max_moment) every command is clamped per component as the simulator does.
    Returns (loop, strain, actuation, clamped count per segment)."""
    from cosserat_sim.simulator import RodSimulator
    from soft_arm.experiment import ClosedLoop, RunSettings

    loop = ClosedLoop(RunSettings(scenario="bending", n_nodes=N_NODES, duration=duration))
    clamped = {k: 0 for k in range(1, 9)}
    if clamp is not None:
        max_force, max_moment = clamp
        sim = loop.sim

        def set_actuation(offset, strain_gain=None, rate_gain=None):
            limited = np.array(offset, dtype=float)
            np.clip(limited[:, :3], -max_force, max_force, out=limited[:, :3])
            np.clip(limited[:, 3:], -max_moment, max_moment, out=limited[:, 3:])
            for k in clamped:
                rows = loop.arm.segment_nodes(k)
                clamped[k] += int(not np.array_equal(limited[rows], np.asarray(offset)[rows]))
            RodSimulator.set_actuation(sim, limited, strain_gain, rate_gain)

        sim.set_actuation = set_actuation  # after the initial hold (not a command)
    strain = [loop.sim.strains.copy()]
    actuation = []
    for _ in range(loop.n_steps):
        loop.step()
        actuation.append(loop.offset.copy())
        strain.append(loop.sim.strains.copy())
    return loop, np.array(strain), np.array(actuation), clamped


def _series(bag: Path):
    from soft_arm.report import read_series

    return read_series(bag)


def _read_independently(bag: Path):
    """(strain (T, N+1, 6) over the state stamps, diagnostics as dicts) read with `rosbags`,
    independent of ROS and of soft_arm.report (which parses every recorded command)."""
    from types import SimpleNamespace

    from rosbags.highlevel import AnyReader

    from arm_interface import wire

    states: dict[int, dict[int, np.ndarray]] = {}
    diagnostics = []
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            parsed = wire.parse_segment_topic(conn.topic)
            if parsed is not None and parsed[2] == "state":
                msg = reader.deserialize(raw, conn.msgtype)
                nodes = sorted({int(n.split("/")[0]) for n in msg.name})
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                states.setdefault(stamp, {})[parsed[1]] = (
                    nodes, np.asarray(msg.position, dtype=float).reshape(-1, 6))
            elif conn.topic == wire.DIAGNOSTICS_TOPIC:
                msg = reader.deserialize(raw, conn.msgtype)
                for st in msg.status:
                    d = {kv.key: kv.value for kv in st.values}
                    d.update(name=st.name, level=int(st.level), message=st.message,
                             stamp=msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)
                    diagnostics.append(d)
    stamps = sorted(states)
    strain = np.full((len(stamps), N_NODES + 1, 6), np.nan)
    for i, stamp in enumerate(stamps):
        for nodes, values in states[stamp].values():
            strain[i, nodes] = values
    return SimpleNamespace(time=np.array(stamps) / 1e9, strain=strain, diagnostics=diagnostics)


def _segment_statuses(series) -> dict[int, list[dict]]:
    out: dict[int, list[dict]] = {}
    for d in series.diagnostics:
        name = d["name"]
        if name.startswith("soft_arm/simulator/segment_"):
            out.setdefault(int(name.rsplit("_", 1)[1]), []).append(d)
    return out


def _driver_statuses(series) -> list[dict]:
    return [d for d in series.diagnostics if d["name"] == "soft_arm/simulator"]


# ---- 1. a failed segment: SIGKILL, passive, reported, the rest tracks, a restart rejoins ------
KILLED = 4
KILL_DURATION_S = 300.0  # 3000 lockstep steps: a restart takes ~5 s of wall time, i.e. up to
# ~2000 steps at 400 steps/s, and the check after it needs 200 (the run takes 8-30 s)
KILL_AT_STEP = 50


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory, domain_ids):
    domain_id = domain_ids()  # conftest: an id of its own
    tmp = tmp_path_factory.mktemp("kill")
    system = System(tmp, domain_id, KILL_DURATION_S)
    name = f"segment_controller_{KILLED}"
    try:
        system.wait_step(KILL_AT_STEP, timeout=120)
        kill_wall_ns = time.time_ns()
        system.kill(name)
        system.wait_step(system.step + 5, timeout=30)  # it went on without segment 4
        restart_step = system.step
        system.start(name, system.commands[name])  # the same command line: a fresh process
        code = system.wait_simulator(timeout=180)
    finally:
        system.close()
    return code, system, kill_wall_ns, restart_step


def test_killed_controller_is_failed_reported_and_bounded(killed_run):
    code, system, kill_wall_ns, _ = killed_run
    assert code == 0, "".join(system.sim_lines[-20:])
    from arm_interface.bag_writer import read_bag

    first_failed_ns = None
    for rec in read_bag(system.bag, ["/diagnostics"]):
        for st in rec.msg.status:
            values = {kv.key: kv.value for kv in st.values}
            if (st.name == "soft_arm/simulator"
                    and str(KILLED) in values["failed_segments"].split(",")):
                first_failed_ns = rec.log_time_ns
                break
        if first_failed_ns is not None:
            break
    assert first_failed_ns is not None, "the bag's /diagnostics never list the killed segment"
    # noticed within the configured bound (plus a generous allowance for a loaded machine)
    noticed_s = (first_failed_ns - kill_wall_ns) / 1e9
    print(f"segment {KILLED} killed: marked failed after {noticed_s:.2f} s (bound "
          f"command_timeout_s = {COMMAND_TIMEOUT_S} s)")
    assert noticed_s < COMMAND_TIMEOUT_S + 5.0
    series = _series(system.bag)
    seg = _segment_statuses(series)[KILLED]
    failed = [d for d in seg if d["failed"] == "true"]
    assert failed and all(d["level"] == 1 for d in failed)  # WARN while failed
    # one bounded wait, then it is not waited for; zero actuation meanwhile
    assert int(seg[-1]["command_timeouts"]) == 1
    assert int(seg[-1]["zero_actuation_steps"]) >= 5
    assert int(seg[-1]["rejoins"]) >= 1 and seg[-1]["failed"] == "false"
    last = _driver_statuses(series)[-1]
    assert last["message"].startswith("finished") and last["failed_segments"] == ""
    assert int(last["command_timeouts"]) == 1
    # every sample was published and recorded: the simulator never stopped
    assert len(series.time) == int(round(KILL_DURATION_S / 0.1)) + 1


def _nrmse_segments(series) -> dict[int, dict[str, float]]:
    from soft_arm.report import metrics_from_series

    return {int(k): v for k, v in metrics_from_series(series)["nrmse_percent_per_segment"].items()}


def test_other_segments_keep_tracking_and_restarted_one_rejoins(killed_run):
    code, system, _, restart_step = killed_run
    assert code == 0
    import dataclasses

    series = _series(system.bag)
    loop, strain, _, _ = in_process(KILL_DURATION_S)
    reference = series.reference
    failed_run = _nrmse_segments(series)
    nominal = _nrmse_segments(dataclasses.replace(series, strain=strain))
    print(f"NRMSE % per segment (ux, uy), nominal -> segment {KILLED} killed at step "
          f"{KILL_AT_STEP} and restarted:")
    for k in range(1, 9):
        print(f"  {k}: {nominal[k]['ux']:.2f}, {nominal[k]['uy']:.2f} -> "
              f"{failed_run[k]['ux']:.2f}, {failed_run[k]['uy']:.2f}")
    for k in range(1, 9):
        if k == KILLED:
            continue
        for c in ("ux", "uy"):
            assert failed_run[k][c] <= nominal[k][c] + 1.0 + 0.5 * nominal[k][c], \
                (k, c, failed_run[k][c], nominal[k][c])
    # the killed segment: lost while failed, tracks again after the restart
    rows = loop.arm.segment_nodes(KILLED)
    # (a sample the recorder missed is NaN: left out)
    err = np.abs(series.strain[:, rows, 3:5] - reference[:, rows, 3:5]).max(axis=(1, 2))
    err_nominal = np.abs(strain[:, rows, 3:5] - reference[:, rows, 3:5]).max(axis=(1, 2))
    seg = _segment_statuses(series)[KILLED]
    rejoined = [round(d["stamp"] / 0.1) for d in seg if d["failed"] == "false"
                and int(d["rejoins"]) >= 1]
    assert rejoined, "segment 4 never rejoined"
    back = rejoined[0]
    assert back < len(err) - 200, f"rejoined at step {back}: too late to check tracking"
    down = slice(KILL_AT_STEP + 10, back)
    # after the rejoin the error decays with the closed loop's time constant
    # (1 + v1) tau / (1 + p1) (Kelvin-Voigt damping time tau, a few s): judge the last 10 s
    after = slice(max(back + 30, len(err) - 100), None)
    amplitude = np.abs(reference[:, rows, 3:5]).max()
    assert np.nanmax(err[down]) > 0.2 * amplitude  # passive: it did lose the reference
    assert np.isfinite(err[after]).sum() >= 0.9 * err[after].size
    assert np.nanmax(err[after]) <= 2.0 * err_nominal[after].max() + 1e-3 * amplitude, \
        (np.nanmax(err[after]), err_nominal[after].max(), amplitude)
    print(f"segment {KILLED}: failed steps {KILL_AT_STEP}..{back}, max |error| "
          f"{np.nanmax(err[down]):.3g} 1/m while failed, {np.nanmax(err[after]):.3g} 1/m from "
          f"step {after.start} on (nominal {err_nominal[after].max():.3g}; amplitude "
          f"{amplitude:.3g})")


# ---- 2. bad commands from a rogue process -------------------------------------------------------
BAD_DURATION_S = 4.0


@pytest.fixture(scope="module")
def clean_in_process():
    return in_process(BAD_DURATION_S)


@pytest.fixture(scope="module")
def rogue_run(tmp_path_factory, domain_ids):
    domain_id = domain_ids()  # conftest: an id of its own (not killed_run's)
    tmp = tmp_path_factory.mktemp("rogue")
    spec = ",".join(f"{k}:{kind}" for k, kind in BAD_SEGMENTS.items())
    rogue = [PYTHON, str(Path(__file__).resolve()), "--rogue", spec]
    # the simulator also waits for the rogue (it subscribes every state topic), so the rogue
    # is there from step 0
    wait = [f"segment_controller_{k}" for k in range(1, 9)] + ["recorder", "rogue"]
    system = System(tmp, domain_id, BAD_DURATION_S, extra=[("rogue", rogue)],
                    sim_params={"wait_for_subscribers": wait})
    try:
        code = system.wait_simulator(timeout=150)
    finally:
        system.close()
    return code, system


def _bad_case(rogue_run, clean_in_process, segment: int, kind: str) -> None:
    code, system = rogue_run
    assert code == 0, "".join(system.sim_lines[-20:])
    series = _read_independently(system.bag)
    _, strain, _, _ = clean_in_process
    assert series.strain.shape == strain.shape
    worst = float(np.nanmax(np.abs(series.strain[:, 1:] - strain[:, 1:])))
    assert worst <= 1e-9, f"max |run with bad commands - clean run| = {worst:.3e}"
    last = _segment_statuses(series)
    final = last[segment][-1]
    print(f"segment {segment}: {final[f'rejected_{kind}']} '{kind}' commands rejected over "
          f"{len(series.time)} samples")
    assert int(final[f"rejected_{kind}"]) >= 10, final
    assert int(final["rejected_commands"]) >= int(final[f"rejected_{kind}"])
    assert final["last_rejection"].startswith(kind + ":"), final["last_rejection"]
    assert int(final["command_timeouts"]) == 0 and final["failed"] == "false"
    for k in range(1, 9):
        if k not in BAD_SEGMENTS:
            assert int(last[k][-1]["rejected_commands"]) == 0, (k, last[k][-1])
    driver = _driver_statuses(series)[-1]
    assert int(driver[f"rejected_{kind}"]) >= int(final[f"rejected_{kind}"])
    assert driver["message"].startswith("finished") and driver["level"] == 1  # WARN: rejected


def test_wrong_length_rejected(rogue_run, clean_in_process):
    _bad_case(rogue_run, clean_in_process, 2, "length")


def test_unknown_names_rejected(rogue_run, clean_in_process):
    _bad_case(rogue_run, clean_in_process, 3, "names")


def test_nan_inf_rejected(rogue_run, clean_in_process):
    _bad_case(rogue_run, clean_in_process, 5, "nonfinite")


def test_wrong_stamp_rejected_and_old_stamp_late(rogue_run, clean_in_process):
    _bad_case(rogue_run, clean_in_process, 6, "stamp")
    series = _read_independently(rogue_run[1].bag)
    # every third of the rogue's answers is two samples old: counted late, never applied (the
    # strains above). How many arrive while the run goes on depends on how far the rogue lags
    # behind on a loaded machine (4 of a 40-step run beside a CPU hog, 7 without it)
    late = int(_segment_statuses(series)[6][-1]["late_commands"])
    print(f"segment 6: {late} old-stamp commands counted late")
    assert late >= 1


def test_command_beyond_limit_is_clamped(tmp_path, ros_domain_id, clean_in_process):
    _, strain_free, actuation_free, _ = clean_in_process
    max_force = 0.5 * float(np.abs(actuation_free[:, 1:, :3]).max())
    max_moment = 0.5 * float(np.abs(actuation_free[:, 1:, 3:]).max())
    _, strain_clamped, _, clamped = in_process(BAD_DURATION_S, (max_force, max_moment))
    system = System(tmp_path, ros_domain_id, BAD_DURATION_S,
                    sim_params={"max_force": max_force, "max_moment": max_moment})
    try:
        code = system.wait_simulator(timeout=150)
    finally:
        system.close()
    assert code == 0, "".join(system.sim_lines[-20:])
    series = _series(system.bag)
    worst = float(np.abs(series.strain[:, 1:] - strain_clamped[:, 1:]).max())
    assert worst <= 1e-9, f"max |distributed - clamped in-process| = {worst:.3e}"
    # the clamp mattered: the unclamped run is far away
    assert np.abs(strain_free[:, 1:] - strain_clamped[:, 1:]).max() > 1e3 * max(worst, 1e-12)
    last = _segment_statuses(series)
    assert sum(clamped.values()) > 0
    for k in range(1, 9):
        assert int(last[k][-1]["clamped_commands"]) == clamped[k], (k, last[k][-1], clamped)
        assert int(last[k][-1]["rejected_commands"]) == 0
    driver = _driver_statuses(series)[-1]
    assert int(driver["clamped_commands"]) == sum(clamped.values())
    assert float(driver["max_moment"]) == pytest.approx(max_moment, rel=1e-5)


def test_huge_commands_are_clamped_by_the_default_limits(tmp_path, ros_domain_id):
    """No max_force/max_moment given: the arm's default limits clamp efforts of 1e6 (no run key,
    and the rogue is segment 2's only controller: its real one is not started, so every command
    segment 2 gets is 1e6; racing the real controller, the rogue stopped winning once the
    controllers got faster). The solver never sees 1e6: no
    NaN is ever published, and the run either copes or stops with a clear solver error naming
    the step (the limits are physical, not what the solver can take: every component of a
    segment at its limit at once can stall it; with a run key such commands never get in)."""
    rogue = [PYTHON, str(Path(__file__).resolve()), "--rogue", "2:huge"]
    wait = [f"segment_controller_{k}" for k in range(1, 9) if k != 2] + ["recorder", "rogue"]
    system = System(tmp_path, ros_domain_id, 2.0, extra=[("rogue", rogue)],
                    sim_params={"wait_for_subscribers": wait}, without=("segment_controller_2",))
    try:
        code = system.wait_simulator(timeout=150)
    finally:
        system.close()
    text = "".join(system.sim_lines)
    assert code in (0, 1), text[-2000:]
    if code == 1:
        assert "solver error at step" in text, text[-2000:]
    series = _read_independently(system.bag)
    assert np.isfinite(series.strain[:, 1:]).all()
    seg2 = _segment_statuses(series)[2][-1]
    assert int(seg2["clamped_commands"]) >= 1, seg2
    driver = _driver_statuses(series)[-1]
    assert "max_actuator_strain" in driver["actuator_limits"], driver["actuator_limits"]
    assert 0.0 < float(driver["max_moment_limit_nm"]) < 1e6
    assert 0.0 < float(driver["max_force_limit_n"]) < 1e6


# ---- 3. the solver fails mid-run: a clear stop through the launcher ----------------------------
def _processes_in_domain(domain_id: int) -> list[int]:
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"ROS_DOMAIN_ID={domain_id}".encode() in environ:
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
            except OSError:
                continue
            if b"soft_arm" in cmd or b"cosserat_sim" in cmd or b"segment_controller" in cmd \
                    or b"reference_gen" in cmd:
                found.append(int(pid))
    return found


def test_solver_failure_stops_the_run_cleanly(tmp_path, ros_domain_id):
    out = tmp_path / "run"
    proc = subprocess.run(
        [PYTHON, "-m", "soft_arm.launcher", "bending", "--N", str(N_NODES), "--duration", "3",
         "--out", str(out), "--domain-id", str(ros_domain_id), "--no-figures",
         "--sim-param", "test_tip_force:=[100.0, 0.0, 0.0]",
         "--sim-param", "test_tip_force_from_s:=1.0"],
        env=child_env(ros_domain_id), capture_output=True, text=True, timeout=180)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 1, text[-3000:]
    assert "simulator exited with code 1" in text
    sim_log = (out / "logs" / "simulator.log").read_text()
    assert "solver error at step 10 (t = 1 s)" in sim_log, sim_log[-2000:]
    # every process of the run is gone
    assert _processes_in_domain(ros_domain_id) == []
    # the bag is finalised: an independent reader opens it
    from rosbags.highlevel import AnyReader

    errors = []
    stamps = set()
    with AnyReader([out / "bag"]) as reader:
        for conn, _t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/diagnostics":
                errors += [st for st in msg.status if st.level == 2]
            elif conn.topic == "/arm/segment_1/state":
                stamps.add(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    assert max(stamps) == 900_000_000  # the last step done: 9 (t = 0.9 s)
    assert len(errors) == 1 and "step 10" in errors[0].message, [e.message for e in errors]
    metrics = json.loads((out / "metrics.json").read_text())
    stop = metrics["stopped_with_error"]
    assert stop is not None and stop["name"] == "soft_arm/simulator"
    assert int(stop["stopped_at_step"]) == 10 and float(stop["stopped_at_time_s"]) == 1.0
    assert int(stop["step"]) == 9 and "solver error at step 10" in stop["message"]
    # `soft-arm report` on the bag says the same
    # (the run stopped: the bag lacks the later steps, so the report needs --allow-incomplete)
    rep = subprocess.run([PYTHON, "-m", "soft_arm.cli", "report", str(out / "bag"), "--out",
                          str(tmp_path / "again"), "--no-figures", "--allow-incomplete"],
                         env=child_env(ros_domain_id),
                         capture_output=True, text=True, timeout=120)
    assert rep.returncode == 0, rep.stderr[-2000:]
    assert '"stopped_at_step": "10"' in rep.stdout


# ---- the rogue publisher (this file run as a script) -------------------------------------------
def rogue_main(argv: list[str]) -> int:
    """Node ``rogue``: for each state sample of segment k, publishes one bad command of its kind
    on ``/arm/segment_<k>/command``, stamped with the sample's stamp (so only the content is
    wrong), except kind ``stamp``: a well-formed command stamped FUTURE_STEPS samples ahead (beyond
    any run here, however far the rogue lags), then one off the
    sample grid, then one two samples back (late), in turn; kind ``good``: a well-formed command
    stamped for the current sample (only its sender is wrong); kind ``huge``: the same with
    efforts of 1e6 (N, N m); kind ``future_state``: a
    well-formed *state* on segment k's state topic stamped 50 s ahead (to lock its controller
    out); kind ``reference``: every third sample, a well-formed reference of the straight arm for
    the next 5 s on segment k's reference topic (newer than the run's); ``0:documents`` (no
    segment): a latched ``/arm/scenario`` (torsion) and ``/arm/description`` of its own, and on
    every tenth state of segment 1 an ERROR ``/diagnostics`` in the simulator's name.
    ``--rogue '2:length,3:names'``."""
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    from arm_interface import cdr, wire
    from arm_interface.ros_wire import pack_reference, qos_profile, stamp_ns, time_msg_from_ns

    p = argparse.ArgumentParser()
    p.add_argument("--rogue", required=True)
    args, ros_args = p.parse_known_args(argv)
    plan = {int(k): kind for k, kind in (item.split(":") for item in args.rogue.split(","))}
    documents = plan.pop(0, None) == "documents"
    rclpy.init(args=ros_args)
    node = Node("rogue")
    diagnostics_pub = None
    if documents:
        import json

        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String

        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        fake_scenario = {"scenario": "torsion", "amplitude_scale": 1.0, "ramp_time": 2.0,
                         "duration": 2.0, "dt": 0.1, "n_steps": 20, "arm": "hydrogel",
                         "arm_name": "hydrogel", "actuation": "active_stress", "n_nodes": 16,
                         "tip_radius": 0.0, "namespace": "/arm"}
        for topic, document in (("/arm/scenario", fake_scenario),
                                ("/arm/description", {"arm": "hydrogel", "n_steps": 20})):
            node.create_publisher(String, topic, latched).publish(
                String(data=json.dumps(document)))
        diagnostics_pub = node.create_publisher(DiagnosticArray, wire.DIAGNOSTICS_TOPIC,
                                                qos_profile("diagnostics"))
    dt_ns = 100_000_000
    pubs = {k: node.create_publisher(JointState, wire.command_topic(k), qos_profile("command"))
            for k in plan}
    sent = {k: 0 for k in plan}
    state_pubs = {k: node.create_publisher(JointState, wire.state_topic(k), qos_profile("state"))
                  for k, kind in plan.items() if kind == "future_state"}
    ref_pubs = {k: node.create_publisher(JointTrajectory, wire.reference_topic(k),
                                         qos_profile("reference"))
                for k, kind in plan.items() if kind == "reference"}

    def bad_command(kind: str, nodes: list[int]) -> tuple[list[str], np.ndarray]:
        """(names, efforts) of a command kind's answer for these nodes."""
        names = wire.actuation_names(nodes)
        effort = np.full(6 * len(nodes), 1e-3)  # a large command, if it were ever applied
        if kind == "length":
            effort = effort[:-1]
        elif kind == "names":
            names = wire.actuation_names([j + 1000 for j in nodes])
        elif kind == "nonfinite":
            effort[1], effort[4] = math.nan, math.inf
        elif kind == "huge":
            effort = np.full(6 * len(nodes), 1e6)  # far beyond any actuator
        return names, effort

    encoders: dict[int, tuple] = {}

    def answer(k: int, state_names, stamp: int) -> None:
        """A command kind's answer to the state stamped ``stamp`` (ns), as bytes from a template
        made on the first state (``state_names()``: its names). The rogue must keep pace with
        a lockstep run of a few ms per step: answering with rclpy messages, it fell behind on
        a loaded machine and answered after the run had ended."""
        if k not in encoders:
            nodes = sorted({int(n.split("/")[0]) for n in state_names()})
            names, effort = bad_command(plan[k], nodes)
            encoders[k] = (cdr.JointStateEncoder(names, 0, 0, effort.size), effort)
        encoder, effort = encoders[k]
        if plan[k] == "stamp":
            # far ahead, not 5 samples: a rogue lagging 5 samples behind (a loaded machine) once
            # sent the "future" command for exactly the current sample, which without a run key
            # is a valid answer (strains 703 off the clean run)
            stamp += (FUTURE_STEPS * dt_ns, dt_ns // 3, -2 * dt_ns)[sent[k] % 3]
        pubs[k].publish(encoder.encode(*wire.split_nanoseconds(stamp), effort=effort))
        sent[k] += 1

    def answer_state_bytes(k: int, data: bytes) -> None:
        view = cdr.decode_joint_state(data)
        answer(k, view.names, view.stamp_ns)

    def on_state(k: int, state: JointState) -> None:
        if state.header.frame_id == "rogue":
            return
        if diagnostics_pub is not None and k == 1 and stamp_ns(state) % (10 * dt_ns) == 0:
            fake = DiagnosticArray()
            fake.header.stamp = state.header.stamp
            fake.status = [DiagnosticStatus(level=DiagnosticStatus.ERROR,
                                            name="soft_arm/simulator", hardware_id="cosserat_sim",
                                            message="rogue: the solver failed")]
            diagnostics_pub.publish(fake)
        if k not in plan:
            return
        nodes = sorted({int(n.split("/")[0]) for n in state.name})
        stamp = stamp_ns(state)
        kind = plan[k]
        if kind not in ("reference", "future_state"):
            answer(k, lambda: list(state.name), stamp)
            return
        if kind == "reference":
            # a straight-arm reference for the next 5 s, newer than the run's: it would steer
            # the segment if its controller took it (the run's reference node tags its own)
            if sent[k] % 3 == 0:
                times = (stamp + dt_ns * np.arange(50)) / 1e9
                straight = np.zeros((times.size, len(nodes), 6))
                straight[:, :, 2] = 1.0
                ref_pubs[k].publish(pack_reference(times, nodes, straight))
        elif kind == "future_state":
            fake = JointState(name=list(state.name), position=state.position,
                              velocity=state.velocity)
            fake.header.frame_id = "rogue"  # (its own subscription sees it: not answered)
            time_msg_from_ns(stamp + 500 * dt_ns, fake.header.stamp)
            state_pubs[k].publish(fake)
        sent[k] += 1

    # The simulator's start-up waits for an observer's state subscriptions, not for its command
    # writers: a 40-step run is over in a fraction of a second, and a rogue whose commands had
    # not matched by then sent nothing (seen: 0 rejections, one clean-clone run in five). So
    # subscribe only once every command writer has matched each reader it sees, the simulator's
    # among them (as soft_arm.floor's twin controllers do).
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline and not all(
            any(info.node_name == "simulator" for info in node.get_subscriptions_info_by_topic(
                wire.command_topic(k)))
            and pub.get_subscription_count() >= node.count_subscribers(wire.command_topic(k))
            for k, pub in pubs.items() if plan[k] not in ("future_state", "reference")):
        time.sleep(0.05)
    # Every state topic (the simulator's start-up handshake waits for each). It must keep
    # pace with a lockstep run of a few ms per step: lagging, it answered after the simulator
    # had finished (8 of 40 bad commands arrived in one clean-clone suite). So command kinds
    # answer from the bytes, unanswered topics are ignored as bytes, and it spins the nodes'
    # EventsExecutor.
    for k in range(1, 9):
        topic, qos = wire.state_topic(k), qos_profile("state")
        if k in plan and plan[k] not in ("reference", "future_state") and not (
                diagnostics_pub is not None and k == 1):
            node.create_subscription(JointState, topic,
                                     (lambda d, k=k: answer_state_bytes(k, d)), qos, raw=True)
        elif k in plan or (diagnostics_pub is not None and k == 1):
            node.create_subscription(JointState, topic, (lambda m, k=k: on_state(k, m)), qos)
        else:
            node.create_subscription(JointState, topic, lambda _data: None, qos, raw=True)
    from arm_interface.ros_executor import make_executor, spin_until

    try:
        spin_until(make_executor(node), None)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(rogue_main(sys.argv[1:]))
