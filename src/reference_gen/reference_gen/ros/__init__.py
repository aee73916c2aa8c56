"""ROS side of reference_gen: the reference node, and the one place a run's parameters become a
scenario.

Only the reference node (and tools that rebuild a reference, such as ``soft-arm launch`` and
``soft-arm report``) build the scenario. The plant gets the arm parameters alone
(arm_interface.ros_params.ARM_PARAMETERS), the controllers the arm parameters and their gains.
``run_scenario`` builds the scenario exactly as the in-process loop (soft_arm.experiment.ClosedLoop)
does, so the distributed and in-process runs see identical section properties.

The ROS helpers every package uses (declare_typed, one_line, config_errors, exit_on_config_error,
EXIT_CONFIG in arm_interface.ros_params; EXECUTORS, make_executor, spin_until in
arm_interface.ros_executor) are re-exported here for the importers outside the ROS packages
that have not moved yet.
"""
from __future__ import annotations

from arm_interface.early_stop import stop_quietly_while_starting

# the reference node's package: a stop while the imports below run, one line, no traceback
stop_quietly_while_starting("reference_gen.ros.reference_node", "reference")

from dataclasses import dataclass  # noqa: E402

from arm_interface.ros_executor import (  # noqa: F401 - re-exported (see the module docstring)
    EXECUTORS,
    make_executor,
    spin_until,
)
from arm_interface.ros_params import (  # noqa: F401 - re-exported (see the module docstring)
    ARM_PARAMETER_TEXT,
    ARM_PARAMETERS,
    EXIT_CONFIG,
    ArmParameters,
    arm_from_parameters,
    config_errors,
    declare_typed,
    exit_on_config_error,
    one_line,
    resolve_namespace,
    ros_parameter_args,
)
from reference_gen.scenarios import DEFAULT_RAMP_TIME

#: Parameters of the reference node (name -> default): the arm's, plus the scenario's.
#: 0 / "" mean "the preset's" / "the scenario's".
RUN_PARAMETERS: dict[str, object] = {
    **ARM_PARAMETERS,
    #: one of reference_gen.scenarios.SCENARIOS, or a source of SOURCES
    "scenario": "bending",
    "amplitude_scale": 0.0,  #: 0 = the scenario's default
    #: s of the ramp-in from the undeformed strain (the plant starts at rest); 0 = none
    "ramp_time": DEFAULT_RAMP_TIME,
    #: the keyframes file of scenario "trajectory" (reference_gen.trajectory)
    "trajectory_file": "",
}

#: what each run parameter is (its --help and ``ros2 param describe``)
RUN_PARAMETER_TEXT: dict[str, str] = {
    **ARM_PARAMETER_TEXT,
    "scenario": "bending, torsion, shear, extension, goal or trajectory",
    "amplitude_scale": "a number >= 0: the reference's deviation from the undeformed strain "
                       "times this (0: the scenario's own)",
    "ramp_time": "a number >= 0 (s): the ramp-in from the undeformed strain (0: none)",
    "trajectory_file": "the keyframes file of scenario trajectory (a YAML path)",
}

#: references that are none of the paper's scenarios: "goal" holds the rest pose and takes
#: goals while the run goes on (reference_gen.goal_server); "trajectory" plays a keyframes file
SOURCES = ("goal", "trajectory")
#: s of a goal run when no duration is given (a run that waits for goals has no end of its own)
GOAL_DEFAULT_DURATION_S = 300.0


@dataclass(frozen=True)
class RunParameters:
    """The parameters of a run's scenario (see RUN_PARAMETERS)."""

    arm: str = "hydrogel"
    scenario: str = "bending"
    actuation: str = ""
    n_nodes: int = 0
    dt: float = 0.0
    amplitude_scale: float = 0.0
    namespace: str = "/arm"
    tip_radius: float = 0.0
    ramp_time: float = DEFAULT_RAMP_TIME
    trajectory_file: str = ""


def check_run_parameters(p: RunParameters) -> None:
    """Checks of the run parameters that need no arm; ParameterError (one line) otherwise."""
    from arm_interface.config import ParameterError
    from arm_interface.ros_params import check_arm_parameters
    from reference_gen.scenarios import SCENARIOS

    if p.scenario not in SCENARIOS + SOURCES:
        raise ParameterError("scenario", f"unknown scenario {p.scenario!r}; expected one of "
                                         f"{', '.join(SCENARIOS + SOURCES)}")
    if (p.scenario == "trajectory") != bool(p.trajectory_file):
        raise ParameterError("trajectory_file", "scenario 'trajectory' needs a trajectory_file "
                                                "(and only it takes one)")
    check_arm_parameters(p)
    if p.amplitude_scale < 0.0 or p.amplitude_scale != p.amplitude_scale:
        raise ParameterError("amplitude_scale", f"expected a number > 0 (0 = the scenario's "
                                                f"default), got {p.amplitude_scale}")
    if not p.ramp_time >= 0.0:
        raise ParameterError("ramp_time", f"expected a number >= 0 (s; 0 = no ramp-in), got "
                                          f"{p.ramp_time}")


def run_arm(p):
    """The arm preset of a run with its overrides (arm_interface.ros_params.arm_from_parameters)."""
    return arm_from_parameters(p)


def run_scenario(p: RunParameters, duration: float = 0.0):
    """The Scenario (reference_gen.scenarios.Scenario) of a run, or for SOURCES its
    ReferenceSource (a goal run's empty GoalReference of ``duration`` s, 0 = the default);
    ``.arm`` is the arm the plant and the controllers must be given (its tip radius:
    ``scenario_arm_parameters``). Raises ConfigError (a ValueError, one line naming the
    parameter or the preset key)."""
    from arm_interface.config import ParameterError
    from reference_gen.scenarios import get_scenario

    check_run_parameters(p)
    base = run_arm(p)
    if p.scenario == "goal":
        from reference_gen.goal_server import new_goal_reference

        return new_goal_reference(base, duration if duration > 0.0 else GOAL_DEFAULT_DURATION_S)
    if p.scenario == "trajectory":
        from reference_gen.trajectory import load_trajectory

        try:
            return load_trajectory(p.trajectory_file, base)
        except (OSError, ValueError) as exc:
            raise ParameterError("trajectory_file", str(exc)) from None
    kwargs = {"amplitude_scale": float(p.amplitude_scale)} if p.amplitude_scale > 0.0 else {}
    kwargs["ramp_time"] = float(p.ramp_time)
    try:
        return get_scenario(p.scenario, base, **kwargs)
    except ValueError as error:
        if "amplitude_scale" in str(error):
            raise ParameterError("amplitude_scale", str(error)) from None
        raise


def scenario_tip_radius(p: RunParameters) -> float:
    """The ``tip_radius`` parameter (m; 0 = the preset's) that gives the plant and the
    controllers the scenario's arm: the shear scenario uses a uniform arm (tip = base radius)."""
    scenario_arm = run_scenario(p).arm
    return (0.0 if scenario_arm.tip_radius == run_arm(p).tip_radius
            else float(scenario_arm.tip_radius))


def declare_run_parameters(node) -> RunParameters:
    """Declare RUN_PARAMETERS on an rclpy node and return their values (types checked:
    ParameterError; the values themselves are checked by run_scenario)."""
    values = {name: declare_typed(node, name, default, RUN_PARAMETER_TEXT.get(name, ""))
              for name, default in RUN_PARAMETERS.items()}
    values["namespace"] = resolve_namespace(node, values["namespace"])
    return RunParameters(**values)
