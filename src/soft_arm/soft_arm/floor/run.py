"""Start the floor's twin processes as soft_arm.launcher starts the system, and end them by PID.

``run_floor(FloorSettings(steps=2000, record=True))``: the twin recorder (with ``record``),
eight twin controllers and the twin driver, each ``sys.executable -m soft_arm.floor.ros.<node>
--ros-args -r __node:=<name> -r __ns:=<ns> -p ...`` with the launcher's environment
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, the run's ROS_DOMAIN_ID, the same PYTHONPATH, the
parent PID for die_with_parent) and the launcher's wait list for the driver. Once the driver
exits, the others are given ``exit_grace_s`` to see it gone and exit by themselves; whatever is
left then gets SIGINT, SIGTERM, SIGKILL (by PID, ``stop_grace_s`` apart) and is named in
``FloorResult.escalated``. Each process's stdout and stderr go to ``<out>/logs/<name>.log``;
its result line (soft_arm.floor.ros.lifecycle) is read back from there.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..launcher import child_pythonpath, ros_args
from .ros.lifecycle import parse_result

DRIVER_MODULE = "soft_arm.floor.ros.driver_node"
CONTROLLER_MODULE = "soft_arm.floor.ros.controller_node"
RECORDER_MODULE = "soft_arm.floor.ros.recorder_node"


@dataclass
class FloorSettings:
    """One floor run: ``steps`` lockstep steps on ``arm`` (0 = the preset's N and dt)."""

    steps: int = 2000
    record: bool = True  #: with the twin recorder (and its back-pressure)
    out: Path = Path("out/floor")
    arm: str = "hydrogel"
    n_nodes: int = 0
    dt: float = 0.0
    namespace: str = "/arm"
    domain_id: int | None = None  #: None: the environment's ROS_DOMAIN_ID
    executor: str = "events"
    tagged: bool = True  #: frame_ids of an authentication tag's length (the launcher's default)
    command_timeout_s: float = 2.0
    startup_timeout_s: float = 120.0
    run_timeout_s: float = 600.0  #: wall s after which the driver itself is stopped
    exit_grace_s: float = 10.0  #: s the others get to exit by themselves after the driver
    stop_grace_s: float = 5.0


@dataclass
class FloorResult:
    driver_code: int | None
    driver: dict | None  #: the driver's result line (steps_per_s, commands matched, acks)
    controllers: dict[int, dict | None]
    recorder: dict | None
    exit_codes: dict[str, int | None]
    pids: dict[str, int]
    escalated: list[str] = field(default_factory=list)  #: stopped by a signal, not by themselves
    logs: Path = Path()

    @property
    def steps_per_s(self) -> float | None:
        return None if self.driver is None else self.driver.get("steps_per_s")


def floor_commands(s: FloorSettings, n_segments: int) -> list[tuple[str, list[str]]]:
    """(name, argv) of every twin process, in start order (the driver last)."""
    py = sys.executable
    ns = s.namespace or "/"
    arm = {"arm": s.arm, "n_nodes": int(s.n_nodes), "dt": float(s.dt), "namespace": s.namespace}
    cmds = []
    if s.record:
        cmds.append(("recorder", [py, "-m", RECORDER_MODULE] + ros_args(
            "recorder", ns, {"namespace": s.namespace, "arm.n_segments": int(n_segments),
                             "executor": s.executor, "use_sim_time": True})))
    for k in range(1, n_segments + 1):
        name = f"segment_controller_{k}"
        cmds.append((name, [py, "-m", CONTROLLER_MODULE] + ros_args(
            name, ns, {"executor": s.executor, **arm, "segment": k, "tagged": s.tagged,
                       "command_readers": 2 if s.record else 1, "use_sim_time": False})))
    wait = [f"segment_controller_{k}" for k in range(1, n_segments + 1)]
    if s.record:
        wait.append("recorder")
    cmds.append(("simulator", [py, "-m", DRIVER_MODULE] + ros_args(
        "simulator", ns, {"executor": s.executor, **arm, "n_steps": int(s.steps),
                          "tagged": s.tagged, "command_timeout_s": float(s.command_timeout_s),
                          "startup_timeout_s": float(s.startup_timeout_s),
                          "wait_for_subscribers": wait})))
    return cmds


def _env(s: FloorSettings) -> dict[str, str]:
    from arm_interface.ros_lifecycle import PARENT_PID_ENV

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=child_pythonpath(), PYTHONUNBUFFERED="1")
    env[PARENT_PID_ENV] = str(os.getpid())
    if s.domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(int(s.domain_id))
    return env


def _stop(procs: dict[str, subprocess.Popen], grace_s: float) -> list[str]:
    """SIGINT, SIGTERM, SIGKILL (by PID) to whatever is still running; the names signalled.
    First SIGUSR1: each stuck twin prints its threads' stacks to its log."""
    signalled: list[str] = []
    stuck = [p for p in procs.values() if p.poll() is None]
    for p in stuck:
        try:
            os.kill(p.pid, signal.SIGUSR1)
        except ProcessLookupError:
            pass
    if stuck:
        time.sleep(0.5)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        alive = {n: p for n, p in procs.items() if p.poll() is None}
        if not alive:
            break
        for name, p in alive.items():
            if name not in signalled:
                signalled.append(name)
            try:
                os.kill(p.pid, sig)
            except ProcessLookupError:
                pass
        end = time.monotonic() + grace_s
        for p in alive.values():
            try:
                p.wait(timeout=max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
    return signalled


def _wait_all(procs: dict[str, subprocess.Popen], timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    for p in procs.values():
        try:
            p.wait(timeout=max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            return


def run_floor(s: FloorSettings) -> FloorResult:
    """Run the twin system once (see the module docstring)."""
    from arm_interface.ros_params import ArmParameters, arm_from_parameters

    arm = arm_from_parameters(ArmParameters(arm=s.arm, n_nodes=int(s.n_nodes), dt=float(s.dt),
                                            namespace=s.namespace))
    logs = Path(s.out) / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    env = _env(s)
    procs: dict[str, subprocess.Popen] = {}
    escalated: list[str] = []
    try:
        for name, argv in floor_commands(s, arm.n_segments):
            with open(logs / f"{name}.log", "wb") as fh:
                procs[name] = subprocess.Popen(argv, env=env, stdout=fh,
                                               stderr=subprocess.STDOUT,
                                               start_new_session=True)
        try:
            procs["simulator"].wait(timeout=s.run_timeout_s)
        except subprocess.TimeoutExpired:
            escalated += _stop({"simulator": procs["simulator"]}, s.stop_grace_s)
        _wait_all(procs, s.exit_grace_s)
    finally:
        escalated += [n for n in _stop(procs, s.stop_grace_s) if n not in escalated]
    results = {name: parse_result(_read(logs / f"{name}.log")) for name in procs}
    return FloorResult(
        driver_code=procs["simulator"].returncode, driver=results["simulator"],
        controllers={k: results.get(f"segment_controller_{k}")
                     for k in range(1, arm.n_segments + 1)},
        recorder=results.get("recorder"),
        exit_codes={name: p.returncode for name, p in procs.items()},
        pids={name: p.pid for name, p in procs.items()}, escalated=escalated, logs=logs)


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""
