"""What one `soft-arm launch` run is: its settings, checked before anything starts, and the
command line and environment of every process it starts (soft_arm.launcher runs them).

The plant is given the arm parameters and the step count only (arm_interface.ros_params), the
controllers the arm parameters and their gains, the reference node the scenario; what the
scenario implies for the arm (the shear scenario's uniform arm: ``tip_radius``) and the duration
are resolved here and passed to every node. Keys go through the environment only (keyed_env).
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path

DESCRIPTION = "`soft-arm launch SCENARIO`: the distributed system, one process per node, over DDS."
MODES = ("lockstep", "realtime")
#: the paper's scenarios, then the reference sources: "goal" holds the rest pose and takes goals
#: on <ns>/goal and <ns>/goal_path (`soft-arm goal`), "trajectory" plays --trajectory FILE
SCENARIOS = ("bending", "torsion", "shear", "extension", "goal", "trajectory")
PACKAGES = ("arm_interface", "cosserat_sim", "segment_controller", "reference_gen", "soft_arm")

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
    #: CPU priority of a real-time run's driver, controllers and recorder
    #: (soft_arm.realtime_priority: rr | nice | none)
    realtime_priority: str = "rr"
    #: DDS transport of the run's nodes (arm_interface.dds_transport: udp | shm)
    transport: str = "udp"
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
                       # the driver, and the recorder: both must hear the first command
                       "command_readers": 1 + (bag_dir is not None),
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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="soft-arm launch", description=DESCRIPTION)
    p.add_argument("scenario", choices=SCENARIOS)
    p.add_argument("--arm", default="hydrogel", help="preset name or arm YAML (default hydrogel)")
    p.add_argument("--actuation", default="", choices=("", "active_stress", "distributed_load"),
                   help="actuation model (default: the preset's)")
    p.add_argument("--timing", default="sampled", choices=("sampled",),
                   help="control timing: a distributed run is sampled")
    p.add_argument("--mode", default="lockstep", choices=MODES)
    p.add_argument("--duration", type=float, default=0.0,
                   help="s of sim time (default: the scenario's)")
    p.add_argument("--N", dest="n_nodes", type=int, default=0,
                   help="spatial nodes (default: preset)")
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
    p.add_argument("--realtime-priority", default="rr", choices=("rr", "nice", "none"),
                   help="CPU priority of a real-time run's driver, controllers and recorder: "
                        "SCHED_RR, nice -10, or unchanged (default rr)")
    p.add_argument("--transport", default="udp", choices=("udp", "shm"),
                   help="DDS transport of the run's nodes on this host: loopback UDP, or rmw's "
                        "LOCALHOST setup with shared memory (default udp; docs/dds_transport.md)")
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
        realtime_priority=args.realtime_priority, transport=args.transport,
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
