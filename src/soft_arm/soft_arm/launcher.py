"""`soft-arm launch SCENARIO`: the distributed system, one process per node, over DDS.

Starts the bag recorder, the reference node, one segment controller per segment and the
simulator (or ``--driver EXE``, any executable that speaks the wire contract) as separate
processes ``sys.executable -m <module> --ros-args -p ... -r __node:=... -r __ns:=...``, each with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the run's ``ROS_DOMAIN_ID``. The simulator waits
until every controller and the recorder are matched before step 0, and prints progress lines
(``progress <done>/<total> <rate> steps/s ...``) that the launcher shows. At the end (the
simulator exits) or on Ctrl-C every process is stopped by PID: SIGINT, then SIGTERM, then SIGKILL
after a timeout each. Then ``soft_arm.report.write_report(bag, out)`` writes metrics.json and the
figures from the bag alone.

The plant is given the arm parameters and the step count only (arm_interface.ros_params), the
controllers the arm parameters and their gains, the reference node the scenario; the launcher
resolves what the scenario implies for the arm (the shear scenario's uniform arm: ``tip_radius``)
and the duration, and passes them to every node. Each run draws a key
(arm_interface.command_auth): the simulator or the ``--driver`` gets the run key, controller k
its own segment key, through the environment, so a process outside the run cannot steer a
segment. A driver whose states do not carry the run key's tags stops the run with one line
(soft_arm.driver_auth); ``--insecure`` runs without keys, and metrics.json says
``"authenticated": false``.

`soft-arm launch goal` holds the rest pose and takes goals while it runs (`soft-arm goal`,
reference_gen.goal_server; ``--goals FILE`` adds a schedule before step 0), for ``--duration``
(default reference_gen.ros.GOAL_DEFAULT_DURATION_S) or until Ctrl-C (then, as for any
interrupted run, ``soft-arm report BAG --allow-incomplete``); `soft-arm launch trajectory
--trajectory FILE` plays a keyframes file.

Exit status: 0 when the simulator finished, every node exited cleanly and the bag holds every
sample (n_steps + 1 states per segment, and as many backbones), or on Ctrl-C (a clean stop, the
bag closed, no report); 1 when the simulator failed; 2 for a bad setting; 3 when the report
failed or no bag was written; 4 when the bag is incomplete or another node failed (its log is
named); 5 when a required node exited during start-up; 6 when the driver's states are not tagged
with the run key.

Output directory layout (``--out DIR``): ``DIR/bag`` (rosbag2 MCAP), ``DIR/metrics.json`` and
figures (the report), ``DIR/logs/<node>.log`` (each process's stdout and stderr).
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

MODES = ("lockstep", "realtime")
#: the paper's scenarios, then the reference sources: "goal" holds the rest pose and takes goals
#: on <ns>/goal and <ns>/goal_path (`soft-arm goal`), "trajectory" plays --trajectory FILE
SCENARIOS = ("bending", "torsion", "shear", "extension", "goal", "trajectory")
PACKAGES = ("arm_interface", "cosserat_sim", "segment_controller", "reference_gen", "soft_arm")
_PROGRESS = re.compile(r"^progress (\d+)/(\d+) ([0-9.eE+-]+) steps/s")

SIMULATOR_MODULE = "cosserat_sim.ros.simulator_node"
CONTROLLER_MODULE = "segment_controller.ros.controller_node"
REFERENCE_MODULE = "reference_gen.ros.reference_node"
RECORDER_MODULE = "cosserat_sim.ros.recorder_node"


@dataclass
class LaunchSettings:
    """One distributed run. Times in s; 0 / None mean "the preset's / the scenario's"."""

    scenario: str = "bending"
    arm: str = "hydrogel"
    actuation: str = ""
    timing: str = "sampled"
    mode: str = "lockstep"
    duration: float = 0.0
    n_nodes: int = 0
    dt: float = 0.0
    amplitude_scale: float = 0.0
    gains_preset: str = ""  #: segment_controller.law.GAIN_PRESETS name; "" = DEFAULT_GAINS
    gains: dict[str, float] = field(default_factory=dict)  #: p1 v1 p2 v2 km1 km2 i1 i2 overrides
    out: Path = Path("out/launch")
    domain_id: int | None = None
    driver: str | None = None  #: command line of a driver replacing the simulator
    namespace: str = "/arm"
    command_timeout_s: float = 2.0
    startup_timeout_s: float = 120.0
    record: bool = True
    report: bool = True
    figures: bool = True
    quiet: bool = False
    reference_horizon_s: float = 0.0  #: reference published this far ahead; 0 = the whole run
    executor: str = "events"  #: executor of the simulator, controllers, reference: events | single
    #: extra ROS parameters of the simulator (max_force, max_moment, test_tip_force, ...)
    simulator_params: dict = field(default_factory=dict)
    #: extra parameters of every segment controller (e.g. estimator: True)
    controller_params: dict = field(default_factory=dict)
    kill_segment: int = 0  #: fault drill: SIGKILL this segment's controller (0: none) ...
    kill_at_s: float = 0.0  #: ... once the simulator reports sim time >= this (s)
    ramp_time: float | None = None  #: s of the reference's ramp-in; None: the default (rest start)
    #: a run key for the driver (simulator or --driver), the controllers, reference and recorder;
    #: False (--insecure): nothing is tagged or checked
    authenticate: bool = True
    trajectory_file: str = ""  #: the keyframes of scenario "trajectory"
    goals_file: str = ""  #: scenario "goal": goals added at their t_start (JSON list)
    #: extra parameters of the reference node (goal_duration_s, goal_tolerance_m, ...)
    reference_params: dict = field(default_factory=dict)


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen
    log: Path


@dataclass
class LaunchResult:
    """What a run left behind."""

    exit_code: int  #: the launcher's exit status (0: the simulator finished and the report exists)
    simulator_code: int | None
    bag: Path | None
    report_dir: Path | None
    metrics: dict | None
    steps_done: int
    steps_total: int
    steps_per_s: float | None
    wall_time_s: float
    logs: Path
    authenticated: bool = True  #: whether the run had a run key (tags on)
    error: str | None = None  #: the one line that ended the run early, if any


def child_pythonpath() -> str:
    """PYTHONPATH entries that make the children import the same packages as this process."""
    paths: list[str] = []
    for name in PACKAGES:
        spec = importlib.util.find_spec(name)
        if spec is None or not spec.submodule_search_locations:
            continue
        parent = str(Path(list(spec.submodule_search_locations)[0]).resolve().parent)
        if parent not in paths:
            paths.append(parent)
    old = os.environ.get("PYTHONPATH", "")
    return os.pathsep.join(paths + ([old] if old else []))


def _arg(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_arg(v) for v in value) + "]"
    return "'" + str(value).replace("'", "") + "'"


def ros_args(node: str, namespace: str, params: dict) -> list[str]:
    """The --ros-args of a node: its name, namespace and parameters (one -p per key)."""
    out = ["--ros-args", "-r", f"__node:={node}", "-r", f"__ns:={namespace}"]
    for key, value in params.items():
        out += ["-p", f"{key}:={_arg(value)}"]
    return out


def node_commands(s: LaunchSettings, n_segments: int, bag_dir: Path | None,
                  resolved: dict | None = None) -> list[tuple[str, list[str]]]:
    """(name, argv) of every process of the run, in start order (the simulator or driver last).
    ``resolved``: what check_settings derived from the scenario (duration s, tip_radius m);
    computed here when not given."""
    py = sys.executable
    if resolved is None:
        resolved = resolve_settings(s)
    arm_params = {"arm": s.arm, "actuation": s.actuation, "n_nodes": int(s.n_nodes),
                  "dt": float(s.dt), "tip_radius": float(resolved["tip_radius"]),
                  "namespace": s.namespace}
    ex = {"executor": s.executor}
    ns = s.namespace or "/"
    from segment_controller.law import DEFAULT_GAINS

    gains = {"gains": s.gains_preset or DEFAULT_GAINS, **{g: float(v) for g, v in s.gains.items()}}
    cmds: list[tuple[str, list[str]]] = []
    if bag_dir is not None:
        cmds.append(("recorder", [py, "-m", RECORDER_MODULE] + ros_args(
            "recorder", ns, {"output": str(bag_dir), "namespace": s.namespace,
                             "arm.n_segments": int(n_segments), "use_sim_time": False})))
    cmds.append(("reference", [py, "-m", REFERENCE_MODULE] + ros_args(
        "reference", ns, {**ex, **arm_params, "scenario": s.scenario,
                          "amplitude_scale": float(s.amplitude_scale),
                          **({} if s.ramp_time is None else {"ramp_time": float(s.ramp_time)}),
                          "duration": float(resolved["duration"]),
                          "horizon_s": float(s.reference_horizon_s),
                          **({"trajectory_file": s.trajectory_file} if s.trajectory_file else {}),
                          **({"goals_file": s.goals_file} if s.goals_file else {}),
                          # it takes sim time from the driver's tagged states, not /clock
                          "use_sim_time": False,
                          **s.reference_params})))
    # real time: an answer is due one sample period after its state; the controllers freeze
    # their integral on a sample they estimate to answer late (segment_controller.deadline)
    deadline = ({"answer_deadline_s": float(resolved["arm"].dt)} if s.mode == "realtime" else {})
    for k in range(1, n_segments + 1):
        name = f"segment_controller_{k}"
        cmds.append((name, [py, "-m", CONTROLLER_MODULE] + ros_args(
            # no sim time: a controller keys everything on its state stamps, and a /clock
            # subscription would wake eight more processes every step for nothing
            name, ns, {**ex, **arm_params, "segment": k, **gains, "use_sim_time": False,
                       **deadline, **s.controller_params})))
    wait = [f"segment_controller_{k}" for k in range(1, n_segments + 1)]
    if bag_dir is not None:
        wait.append("recorder")
    sim_params = {**ex, **arm_params, "mode": s.mode, "timing": s.timing,
                  "duration": float(resolved["duration"]),
                  "command_timeout_s": float(s.command_timeout_s),
                  "startup_timeout_s": float(s.startup_timeout_s),
                  "wait_for_subscribers": wait,
                  **({"progress_period_s": 0.05} if s.kill_segment else {}),
                  **s.simulator_params}
    driver = [py, "-m", SIMULATOR_MODULE] if s.driver is None else shlex.split(s.driver)
    cmds.append(("simulator", driver + ros_args("simulator", ns, sim_params)))
    return cmds


def resolve_settings(s: LaunchSettings) -> dict:
    """What the scenario implies for the nodes that do not know it: ``duration`` (s) and the
    arm's ``tip_radius`` (m; 0 = the preset's, the shear scenario's uniform arm otherwise)."""
    from reference_gen.ros import RunParameters, run_scenario, scenario_tip_radius

    p = RunParameters(arm=s.arm, scenario=s.scenario, actuation=s.actuation,
                      n_nodes=int(s.n_nodes), dt=float(s.dt),
                      amplitude_scale=float(s.amplitude_scale), namespace=s.namespace,
                      trajectory_file=s.trajectory_file,
                      **({} if s.ramp_time is None else {"ramp_time": float(s.ramp_time)}))
    scenario = run_scenario(p, float(s.duration))
    return {"duration": float(s.duration) if s.duration > 0.0 else float(scenario.duration),
            "tip_radius": scenario_tip_radius(p), "arm": scenario.arm}


def check_settings(s: LaunchSettings):
    """Validate what the nodes will be given, exactly as they will (reference_gen.ros.run_scenario,
    the gain checks of segment_controller.ros.declare_gain_parameters), so a bad setting fails
    here before any process starts. Returns the run's arm. Raises ConfigError (one line)."""
    from arm_interface.config import ParameterError
    from segment_controller.law import DEFAULT_GAINS
    from segment_controller.ros import check_gains

    arm = resolve_settings(s)["arm"]
    check_gains(s.gains_preset or DEFAULT_GAINS, s.gains)
    for name, value in (("duration", s.duration), ("reference_horizon_s", s.reference_horizon_s)):
        if not value >= 0.0:
            raise ParameterError(name, f"expected a number >= 0 (s; 0 = the default), got {value}")
    for name, value in (("command_timeout_s", s.command_timeout_s),
                        ("startup_timeout_s", s.startup_timeout_s)):
        if not value > 0.0:
            raise ParameterError(name, f"expected a number > 0 (s), got {value}")
    return arm


def keyed_env(name: str, env: dict[str, str], run_key: str | None) -> dict[str, str]:
    """The environment of process ``name`` of a run keyed with ``run_key`` (hex; None: no
    keys): the driver, reference node and recorder get the run key, controller k its own
    segment key only (arm_interface.command_auth); any key inherited from ``env`` is dropped."""
    from arm_interface import command_auth

    out = {k: v for k, v in env.items()
           if k not in (command_auth.RUN_KEY_ENV, command_auth.SEGMENT_KEY_ENV)}
    if run_key is None:
        return out
    # the reference node tags the references; the recorder checks tags, it signs nothing
    if name in ("simulator", "reference", "recorder"):
        out[command_auth.RUN_KEY_ENV] = run_key
    elif name.startswith("segment_controller_"):
        k = int(name.rsplit("_", 1)[1])
        out[command_auth.SEGMENT_KEY_ENV] = command_auth.segment_key(run_key, k).hex()
    return out


class Launch:
    """The processes of one run; ``run()`` starts, monitors and stops them."""

    def __init__(self, settings: LaunchSettings):
        self.s = settings
        self.children: list[Child] = []
        self.priority_refused = False  #: said once: a real-time run could not be raised
        self.progress = (0, 0, None)  # done, total, steps/s
        #: time.monotonic() when the last step's progress line arrived (None before): the end
        #: of the stepping, which the processes' exit follows by a second or more
        self.stepped_until: float | None = None
        self.lock = threading.Lock()
        self.interrupted = False
        self.started_seen = False
        self._last_print = 0.0

    def _env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        if self.s.domain_id is not None:
            env["ROS_DOMAIN_ID"] = str(int(self.s.domain_id))
        env["PYTHONPATH"] = child_pythonpath()
        env["PYTHONUNBUFFERED"] = "1"
        from arm_interface.ros_params import PARENT_PID_ENV

        env[PARENT_PID_ENV] = str(os.getpid())  # the children stop when the launcher dies
        return env

    def _say(self, text: str) -> None:
        if not self.s.quiet:
            print(f"[soft-arm launch] {text}", flush=True)

    def _start(self, name: str, argv: list[str], env: dict[str, str], logs: Path) -> Child:
        log = logs / f"{name}.log"
        with open(log, "wb") as fh:
            fh.write(("$ " + shlex.join(argv) + "\n").encode())
        if name == "simulator":
            proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    start_new_session=True)
            threading.Thread(target=self._pump, args=(proc, log), daemon=True).start()
        else:
            with open(log, "ab") as fh:
                # own session: Ctrl-C reaches the launcher only, which stops the children in order
                proc = subprocess.Popen(argv, env=env, stdout=fh, stderr=subprocess.STDOUT,
                                        start_new_session=True)
        child = Child(name, argv, proc, log)
        self.children.append(child)
        if self.s.mode == "realtime" and (name in ("simulator", "recorder")
                                          or name.startswith("segment_controller_")):
            from .realtime_priority import REALTIME_NICE, raise_priority

            refused = raise_priority(proc.pid)
            if refused is not None and not self.priority_refused:
                self.priority_refused = True
                self._say(f"real time at the normal CPU priority ({refused}): deadlines may be "
                          f"missed beside busy processes (nice {REALTIME_NICE} needs "
                          f"CAP_SYS_NICE)")
        return child

    def _pump(self, proc: subprocess.Popen, log: Path) -> None:
        """Copy the simulator's output to its log and pick out the progress lines."""
        fh = open(log, "ab")
        first = fh
        try:
            for raw in iter(proc.stdout.readline, b""):
                if fh is not None:
                    try:
                        fh.write(raw)
                        fh.flush()
                    except OSError as exc:  # a full disk: keep reading, or the simulator blocks
                        self._say(f"cannot write {log}: {exc}; the simulator's output is no "
                                  f"longer logged")
                        fh = None
                line = raw.decode(errors="replace").strip()
                m = _PROGRESS.match(line)
                if m:
                    with self.lock:
                        self.progress = (int(m.group(1)), int(m.group(2)), float(m.group(3)))
                        if self.progress[0] >= self.progress[1] > 0 and self.stepped_until is None:
                            self.stepped_until = time.monotonic()
                    self._show_progress()
                elif line.startswith(("started", "finished", "error", "stopped")):
                    if line.startswith("started"):
                        self.started_seen = True
                    self._say(f"simulator: {line}")
        finally:
            try:
                first.close()
            except OSError:
                pass

    def _show_progress(self) -> None:
        done, total, rate = self.progress
        now = time.monotonic()
        if self.s.quiet or (now - self._last_print < 0.5 and done < total):
            return
        self._last_print = now
        pct = 100.0 * done / total if total else 0.0
        print(f"[soft-arm launch] step {done}/{total} ({pct:.0f} %), {rate:.1f} steps/s", flush=True)

    def stop(self, children: Sequence[Child], grace_s: float = 5.0) -> None:
        """SIGINT, then SIGTERM, then SIGKILL (each after ``grace_s``), by PID."""
        for sig, wait in ((signal.SIGINT, grace_s), (signal.SIGTERM, grace_s), (signal.SIGKILL, 5.0)):
            alive = [c for c in children if c.proc.poll() is None]
            if not alive:
                return
            for c in alive:
                if sig != signal.SIGINT:
                    c.escalated = True  # type: ignore[attr-defined]
                try:
                    os.kill(c.proc.pid, sig)
                except ProcessLookupError:
                    pass
            end = time.monotonic() + wait
            for c in alive:
                try:
                    c.proc.wait(timeout=max(0.0, end - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
            if sig != signal.SIGINT:
                left = [c.name for c in alive if c.proc.poll() is None]
                self._say(f"sent {signal.Signals(sig).name} to {[c.name for c in alive]}"
                          + (f"; still alive: {left}" if left else ""))

    def _maybe_kill(self) -> None:
        """Fault drill (--kill-segment K --kill-at T): SIGKILL controller K, by PID, once."""
        s = self.s
        if not s.kill_segment or getattr(self, "killed", None) is not None:
            return
        done, _, _ = self.progress
        t = done * (s.dt or self._dt)
        if t < s.kill_at_s:
            return
        for c in self.children:
            if c.name == f"segment_controller_{s.kill_segment}" and c.proc.poll() is None:
                os.kill(c.proc.pid, signal.SIGKILL)
                c.reported = True  # type: ignore[attr-defined]
                c.killed_by_drill = True  # type: ignore[attr-defined]
                self.killed = (done, t)
                self._say(f"fault drill: SIGKILL {c.name} (pid {c.proc.pid}) at step {done}, "
                          f"t = {t:.3f} s")

    def run(self) -> LaunchResult:
        s = self.s
        if s.scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {s.scenario!r}; expected one of {SCENARIOS}")
        if s.mode not in MODES:
            raise ValueError(f"unknown mode {s.mode!r}; expected one of {MODES}")
        if s.timing != "sampled":
            raise ValueError("a distributed run uses sampled timing (implicit timing puts the law "
                             "inside the solver: run it in-process with `soft-arm run`)")
        arm = check_settings(s)  # every parameter, before any process starts
        resolved = resolve_settings(s)
        self._dt = arm.dt
        n_steps = int(round(resolved["duration"] / arm.dt))
        if s.kill_segment and not 1 <= s.kill_segment <= arm.n_segments:
            raise ValueError(f"--kill-segment must be in 1..{arm.n_segments}, got {s.kill_segment}")
        from .domain_lock import DomainLock

        # before anything is made or started: a second run on this domain and namespace would
        # share every topic (soft_arm.domain_lock)
        domain = s.domain_id if s.domain_id is not None else os.environ.get("ROS_DOMAIN_ID")
        lock = DomainLock(int(domain or 0), s.namespace)
        out = Path(s.out)
        out.mkdir(parents=True, exist_ok=True)
        logs = out / "logs"
        logs.mkdir(exist_ok=True)
        bag = out / "bag" if s.record else None
        if bag is not None and bag.exists():
            raise FileExistsError(f"{bag} exists: choose another --out or remove it")
        env = self._env()
        from arm_interface import command_auth

        run_key = command_auth.new_run_key() if s.authenticate else None
        if run_key is None:
            from .driver_auth import INSECURE_WARNING

            print(f"[soft-arm launch] {INSECURE_WARNING}", file=sys.stderr, flush=True)
        watch = None  #: an external driver's states under the run key (soft_arm.driver_auth)
        untagged: str | None = None
        t0 = time.monotonic()
        sim = None
        code = None
        failures: list[str] = []  #: one line per node that failed
        startup_failed = False
        previous = signal.getsignal(signal.SIGINT)
        previous_term = signal.getsignal(signal.SIGTERM)

        def on_signal(signum, frame):
            self.interrupted = True

        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
        try:
            self._say(f"{s.scenario} on {s.arm} ({s.mode}), ROS_DOMAIN_ID="
                      f"{env.get('ROS_DOMAIN_ID', '0')}, logs in {logs}")
            if run_key is not None and s.driver is not None:
                from .driver_auth import StateTagWatch

                # before the driver starts, so that its first states are read too
                watch = StateTagWatch(run_key, arm.n_segments, s.namespace,
                                      int(env.get("ROS_DOMAIN_ID", "0") or 0))
            for name, argv in node_commands(s, arm.n_segments, bag, resolved):
                child = self._start(name, argv, keyed_env(name, env, run_key), logs)
                if name == "simulator":
                    sim = child
            while not self.interrupted:
                code = sim.proc.poll()
                if code is not None:
                    break
                untagged = watch.verdict() if watch is not None else None
                if untagged is not None:  # said in full once, as the run's last line (main)
                    self._say("the driver's states do not verify under the run key: stopping")
                    break
                self._maybe_kill()
                for c in self.children:
                    if c is sim or c.proc.poll() is None or getattr(c, "reported", False):
                        continue
                    if c.proc.returncode == 0 and _ends_within(sim.proc, 2.0):
                        break  # the run's normal end: a node saw the driver go first
                    c.reported = True  # type: ignore[attr-defined]
                    line = f"{c.name} exited with code {c.proc.returncode} (log: {c.log})"
                    started = self.progress[1] > 0 or self.started_seen
                    if not started:
                        # a required node gone before step 0: nothing can run; stop at once
                        self._say(f"{line} during start-up: stopping the run")
                        self._say("".join(_tail(c.log, 5)).rstrip())
                        failures.append(line)
                        startup_failed = True
                        break
                    self._say(f"{c.name} exited early with code {c.proc.returncode} "
                              f"(log: {c.log})")
                    if c.proc.returncode != 0:
                        failures.append(line)
                if startup_failed:
                    break
                time.sleep(0.05)
            if self.interrupted:
                self._say("interrupted: stopping every process (a clean stop)")
        finally:
            order = ([sim] if sim is not None else []) + \
                [c for c in self.children if c.name not in ("simulator", "recorder")] + \
                [c for c in self.children if c.name == "recorder"]
            self.stop([c for c in order if c is not None])
            if watch is not None:
                watch.close()
            lock.release()
            signal.signal(signal.SIGINT, previous)
            signal.signal(signal.SIGTERM, previous_term)
        wall = time.monotonic() - t0
        done, total, rate = self.progress
        sim_code = sim.proc.returncode if sim is not None else None
        for c in self.children:
            if c is sim or getattr(c, "reported", False) or getattr(c, "killed_by_drill", False):
                continue
            rc = c.proc.returncode
            if rc not in (0, None) and not (rc < 0 and getattr(c, "escalated", False)):
                failures.append(f"{c.name} exited with code {rc} (log: {c.log})")
        if sim_code not in (0, None) and not self.interrupted:
            self._say(f"simulator exited with code {sim_code}; its log: {sim.log}")
            self._say("".join(_tail(sim.log)))
        for line in failures:
            self._say(f"failed: {line}")
        # the simulator's own start-up failure (EXIT_STARTUP_FAILED, exit 2 kept): nothing to score
        never_started = startup_failed or (sim_code == 2 and done == 0)
        if self.interrupted:
            exit_code = 0
        elif untagged is not None:
            from .driver_auth import EXIT_UNTAGGED

            exit_code = EXIT_UNTAGGED
            never_started = True
        elif startup_failed:
            exit_code = 5
        elif sim_code:
            exit_code = sim_code
        else:
            exit_code = 4 if failures else 0
        metrics = None
        report_dir = None
        if never_started:
            self._say("no report: the controllers acted on none of the driver's states"
                      if untagged is not None else "the run never started: no report")
        elif bag is not None and (bag / "metadata.yaml").exists():
            lacking = self._check_complete(bag, arm.n_segments, n_steps, sim_code)
            if lacking and not self.interrupted and sim_code == 0:
                exit_code = exit_code or 4
            if self.interrupted:
                self._say(f"no report of an interrupted run; for the part recorded: soft-arm "
                          f"report {bag} --allow-incomplete")
            elif s.report:
                # soft_arm.report is its own module (another engineer's): fail loudly if missing
                from soft_arm.report import write_report

                try:
                    # a run that stopped with an error is scored up to where it stopped
                    metrics = write_report(bag, out, s.namespace, figures=s.figures,
                                           allow_incomplete=sim_code not in (0, None))
                    from .driver_auth import record_authentication

                    metrics = record_authentication(out / "metrics.json", run_key is not None)
                    report_dir = out
                    self._say("NRMSE %: " + ", ".join(
                        f"{c} {v:.2f}" for c, v in metrics.get("nrmse_percent", {}).items()))
                except Exception as exc:  # noqa: BLE001 - the bag is still there; say why
                    self._say(f"report failed: {type(exc).__name__}: {exc}")
                    exit_code = exit_code or 3
        elif bag is not None and not never_started:
            self._say(f"no bag was written at {bag} (recorder log: {logs / 'recorder.log'})")
            exit_code = exit_code or 3
        return LaunchResult(exit_code, sim_code, bag, report_dir, metrics, done, total, rate, wall,
                            logs, authenticated=run_key is not None, error=untagged)

    def _check_complete(self, bag: Path, n_segments: int, n_steps: int,
                        sim_code: int | None) -> list[str]:
        """What the bag lacks (empty: complete): every segment's n_steps + 1 state samples and
        as many backbones when the simulator finished, and in lockstep as many /clock messages
        (the simulator waits for the recorder's /clock reader and publishes /clock every step:
        none may be missing); one line each, said here."""
        import yaml

        from arm_interface.config import parse_yaml

        try:
            meta = parse_yaml((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
            counts = {t["topic_metadata"]["name"]: int(t["message_count"])
                      for t in meta["topics_with_message_count"]}
        except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError) as exc:
            line = f"cannot read {bag / 'metadata.yaml'}: {exc}"
            self._say(f"incomplete bag: {line}")
            return [line]
        from arm_interface import wire

        if sim_code != 0:
            return []  # the run stopped early: the report says where
        want = n_steps + 1
        topics = [wire.state_topic(k, self.s.namespace) for k in range(1, n_segments + 1)]
        lost_clock = []
        if self.s.driver is None:
            topics.append(wire.backbone_topic(self.s.namespace))
            if self.s.mode == "lockstep" and counts.get(wire.CLOCK_TOPIC, 0) < want:
                lost_clock = [f"{wire.CLOCK_TOPIC}: {counts.get(wire.CLOCK_TOPIC, 0)} of {want}"]
        short = [f"{t}: {counts.get(t, 0)} of {want}" for t in topics if counts.get(t, 0) < want]
        if lost_clock:  # no sensor drop explains a missing /clock: lost, with whatever else is short
            self._say("incomplete bag: " + "; ".join(lost_clock + short))
            return lost_clock + short
        extra = [f"{t}: {counts[t]}" for t in topics if counts.get(t, 0) > want]
        if extra:  # not a loss: someone else published there too (see /diagnostics)
            self._say(f"more than {want} messages on " + "; ".join(extra))
        if short:
            # fewer messages than steps: the bag's own account decides (real-time samples the
            # sensor dropped were never published: soft_arm.completeness explains them)
            from soft_arm.bag_series import read_series
            from soft_arm.completeness import check, summary

            try:
                verdict = check(read_series(bag, self.s.namespace), str(bag), self.s.namespace)
            except Exception as exc:  # noqa: BLE001 - unreadable: the counts stand
                self._say(f"incomplete bag: {'; '.join(short)} (cannot read it: {exc})")
                return short
            if verdict.complete:
                drops = sum(v.get("explained_by_sensor_drops", 0)
                            for t, v in verdict.details.get("topics", {}).items()
                            if t.endswith("/state"))
                self._say(f"bag complete: {'; '.join(short)}, every absent sample explained "
                          f"({drops} dropped by the sensor model)")
                return []
            self._say("incomplete bag: " + summary(verdict.problems))
            return verdict.problems
        else:
            self._say(f"bag complete: {want} samples on each of {len(topics)} topics")
        return short


def _ends_within(proc, timeout_s: float) -> bool:
    """Whether ``proc`` exits within ``timeout_s`` (s)."""
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return False
    return True


def _tail(path: Path, n: int = 15) -> list[str]:
    try:
        return path.read_text(errors="replace").splitlines(keepends=True)[-n:]
    except OSError:
        return []


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="soft-arm launch", description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", choices=SCENARIOS)
    p.add_argument("--arm", default="hydrogel", help="preset name or arm YAML (default hydrogel)")
    p.add_argument("--actuation", default="", choices=("", "active_stress", "distributed_load"),
                   help="actuation model (default: the preset's)")
    p.add_argument("--timing", default="sampled", choices=("sampled",),
                   help="control timing: a distributed run is sampled")
    p.add_argument("--mode", default="lockstep", choices=MODES)
    p.add_argument("--duration", type=float, default=0.0, help="s of sim time (default: the scenario's)")
    p.add_argument("--N", dest="n_nodes", type=int, default=0, help="spatial nodes (default: preset)")
    p.add_argument("--dt", type=float, default=0.0, help="time step, s (default: preset)")
    p.add_argument("--amplitude-scale", type=float, default=0.0)
    p.add_argument("--ramp-time", type=float, default=None,
                   help="s of the reference's ramp-in from the undeformed strain (default: "
                        "reference_gen.scenarios.DEFAULT_RAMP_TIME; the arm starts at rest)")
    p.add_argument("--gains", default="", help="gain preset of segment_controller.law."
                   "GAIN_PRESETS (default: its DEFAULT_GAINS, as `soft-arm run`)")
    p.add_argument("--p", type=float, default=None, help="feedback gain p1 = p2")
    p.add_argument("--v", type=float, default=None, help="feedback gain v1 = v2")
    p.add_argument("--out", type=Path, default=Path("out/launch"), help="output directory")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID of every process (default: the environment's)")
    p.add_argument("--driver", default=None,
                   help="command line of a driver to run instead of the simulator; it gets the "
                        "run key in SOFT_ARM_RUN_KEY and must tag its states "
                        "(docs/hardware_driver.md section 12)")
    p.add_argument("--insecure", action="store_true",
                   help="no run key: nothing is tagged or checked (a driver that does not tag); "
                        "metrics.json records \"authenticated\": false")
    p.add_argument("--namespace", default="/arm")
    p.add_argument("--command-timeout", type=float, default=2.0,
                   help="lockstep: wall seconds to wait for a segment's command")
    p.add_argument("--startup-timeout", type=float, default=120.0)
    p.add_argument("--no-record", action="store_true", help="run without the bag recorder")
    p.add_argument("--no-report", action="store_true")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--reference-horizon", type=float, default=0.0,
                   help="s of reference per trajectory message, renewed at half horizon "
                        "(default 0: the whole run at once)")
    p.add_argument("--sim-param", action="append", default=[], metavar="NAME:=VALUE",
                   help="extra simulator parameter (YAML value), e.g. max_moment:=1e-4; repeatable")
    p.add_argument("--controller-param", action="append", default=[], metavar="NAME:=VALUE",
                   help="extra parameter of every segment controller, e.g. estimator:=true; "
                        "repeatable")
    p.add_argument("--trajectory", default="", metavar="FILE",
                   help="scenario trajectory: the keyframes file (config/trajectory_example.yaml)")
    p.add_argument("--goals", default="", metavar="FILE",
                   help="scenario goal: a JSON list of goals added at their t_start (s); live "
                        "goals: `soft-arm goal X Y Z` (default duration of a goal run: "
                        "reference_gen.ros.GOAL_DEFAULT_DURATION_S)")
    p.add_argument("--reference-param", action="append", default=[], metavar="NAME:=VALUE",
                   help="extra reference node parameter, e.g. goal_duration_s:=2; repeatable")
    p.add_argument("--kill-segment", type=int, default=0, metavar="K",
                   help="fault drill: SIGKILL segment K's controller at --kill-at (not restarted)")
    p.add_argument("--kill-at", type=float, default=0.0, metavar="T",
                   help="sim time (s) of the --kill-segment drill")
    p.add_argument("--executor", default="events", choices=("events", "single"),
                   help="rclpy executor of the nodes (default events)")
    return p


def settings_from_args(args: argparse.Namespace) -> LaunchSettings:
    gains: dict[str, float] = {}
    if args.p is not None:
        gains.update(p1=args.p, p2=args.p)
    if args.v is not None:
        gains.update(v1=args.v, v2=args.v)
    return LaunchSettings(
        scenario=args.scenario, arm=args.arm, actuation=args.actuation, timing=args.timing,
        mode=args.mode, duration=args.duration, n_nodes=args.n_nodes, dt=args.dt,
        amplitude_scale=args.amplitude_scale, ramp_time=args.ramp_time, gains_preset=args.gains,
        gains=gains, out=args.out,
        domain_id=args.domain_id, driver=args.driver, namespace=args.namespace,
        command_timeout_s=args.command_timeout, startup_timeout_s=args.startup_timeout,
        record=not args.no_record, report=not (args.no_report or args.no_record),
        figures=not args.no_figures, quiet=args.quiet, executor=args.executor,
        reference_horizon_s=args.reference_horizon,
        simulator_params=_sim_params(args.sim_param),
        controller_params=_sim_params(args.controller_param, "--controller-param"),
        kill_segment=args.kill_segment,
        kill_at_s=args.kill_at, authenticate=not args.insecure,
        trajectory_file=args.trajectory, goals_file=args.goals,
        reference_params=_sim_params(args.reference_param, "--reference-param"))


def _sim_params(items: list[str], flag: str = "--sim-param") -> dict:
    import yaml

    out = {}
    for item in items:
        name, sep, value = item.partition(":=")
        if not sep or not name.strip():
            raise SystemExit(f"soft-arm launch: {flag} {item!r}: expected NAME:=VALUE")
        parsed = yaml.safe_load(value)
        if isinstance(parsed, str):  # YAML 1.1 reads 1e-4 as a string
            try:
                parsed = float(parsed)
            except ValueError:
                pass
        out[name.strip()] = parsed
    return out


def main(argv: list[str] | None = None) -> int:
    from .domain_lock import LockRefused

    args = build_parser().parse_args(argv)
    settings = settings_from_args(args)
    try:
        result = Launch(settings).run()
    except (ValueError, FileExistsError, LockRefused) as exc:
        from arm_interface.ros_params import EXIT_CONFIG, one_line

        print(f"soft-arm launch: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_CONFIG
    if result.steps_per_s is not None:
        print(f"[soft-arm launch] {result.steps_done}/{result.steps_total} steps, "
              f"{result.steps_per_s:.1f} steps/s, {result.wall_time_s:.1f} s wall")
    if result.bag is not None:
        print(f"[soft-arm launch] bag: {result.bag}")
    if result.report_dir is not None:
        print(f"[soft-arm launch] report: {result.report_dir / 'metrics.json'}")
    print("[soft-arm launch] authenticated: " + (
        "yes (run key: states, commands and references tagged)" if result.authenticated else
        "NO (--insecure): any process on the ROS domain could steer a segment"))
    if result.error is not None:
        print(f"soft-arm launch: error: {result.error}", file=sys.stderr)
    return result.exit_code


if __name__ == "__main__":
    sys.exit(main())
