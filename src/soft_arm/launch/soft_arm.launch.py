"""ROS 2 launch file of the distributed system (for a ROS install with `launch` and `launch_ros`;
on the pip environment use `soft-arm launch`, which starts the same processes).

    ros2 launch soft_arm soft_arm.launch.py scenario:=bending arm:=hydrogel \
        driver:=simulator output:=out/bag

Starts the bag recorder, the reference node, one segment controller per segment (8, named
``segment_controller_<k>``) and the simulator -- or, with ``driver_package``/``driver``, any other
executable that speaks the wire contract (a hardware driver) -- in namespace ``/arm``, every node
but the simulator on sim time. Every node loads ``params_file`` (default: the installed
``share/arm_interface/config/nodes.yaml``); the launch arguments override it. The simulator waits
for the eight controllers and the recorder before step 0. Set ROS_AUTOMATIC_DISCOVERY_RANGE=
LOCALHOST and a ROS_DOMAIN_ID in the environment (DESIGN.md 7).

Authentication (arm_interface.command_auth), as `soft-arm launch` does: with the simulator as
the driver, a fresh run key is drawn when the launch description is built; the simulator, the
reference node and the recorder get it in their environment, each controller only its own
segment's key. Every state, command and reference window is then tagged, and a process on the
domain without the keys cannot steer a segment. Another driver (hardware) runs without keys.

Exit status: when the driver exits the others are stopped (SIGINT, then SIGTERM). A node that
exits with an error (a non-zero status not caused by that stop) shuts the launch down with a
reason naming it, and `ros2 launch` then returns 1 (launch only returns non-zero for an error
inside the launch loop, so the handler raises one).
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

N_SEGMENTS = 8
NAMESPACE = "arm"
#: exit statuses of a node stopped by the launch itself (SIGINT/SIGTERM: -2/-15, or 130/143)
STOPPED = {-2, -15, 130, 143}


class NodeFailed(RuntimeError):
    """A node exited with an error; raised inside the launch loop so `ros2 launch` returns 1."""


def nodes_yaml() -> str:
    """The installed node parameters (shipped with arm_interface)."""
    return os.path.join(get_package_share_directory("arm_interface"), "config", "nodes.yaml")


def _check_exit(event, context):
    """OnProcessExit of any node: an error exit (not our own stop) fails the launch."""
    code = event.returncode
    if code == 0 or (code in STOPPED and context.is_shutdown):
        return None
    try:
        name = event.action.node_name  # /arm/segment_controller_3
    except Exception:  # noqa: BLE001 - not a ROS node, or its name is not expanded yet
        name = event.action.name
    raise NodeFailed(f"node {name} exited with status {code}")


def generate_launch_description() -> LaunchDescription:
    args = [
        DeclareLaunchArgument("scenario", default_value="bending",
                              description="bending | torsion | shear | extension"),
        DeclareLaunchArgument("arm", default_value="hydrogel",
                              description="arm preset name or arm YAML path"),
        DeclareLaunchArgument("mode", default_value="lockstep", description="lockstep | realtime"),
        DeclareLaunchArgument("duration", default_value="0.0",
                              description="s of sim time, a float (10.0); 0 = the scenario's"),
        DeclareLaunchArgument("gains", default_value="integral",
                              description="gain preset (segment_controller.law.GAIN_PRESETS)"),
        DeclareLaunchArgument("output", default_value="out/bag",
                              description="bag directory the recorder creates"),
        DeclareLaunchArgument("driver_package", default_value="cosserat_sim",
                              description="package of the driver executable"),
        DeclareLaunchArgument("driver", default_value="simulator",
                              description="driver executable (default: the simulator)"),
        DeclareLaunchArgument("params_file", default_value=nodes_yaml(),
                              description="ROS parameters of every node (rcl params file)"),
    ]
    return LaunchDescription(args + [OpaqueFunction(function=_nodes)])


def _resolved(context) -> dict:
    """What the scenario implies for the nodes that do not know it (as `soft-arm launch`):
    the duration (s; the simulator and recorder are not told the scenario) and the arm's
    tip_radius (0 = the preset's; the shear scenario's arm is uniform). A bad scenario or arm
    raises here, before any process starts (one line, `ros2 launch` returns 1)."""
    from reference_gen.ros import RunParameters, run_scenario, scenario_tip_radius

    value = {name: LaunchConfiguration(name).perform(context)
             for name in ("scenario", "arm", "duration")}
    p = RunParameters(arm=value["arm"], scenario=value["scenario"])
    duration = float(value["duration"])
    scenario = run_scenario(p, duration)
    return {"duration": duration if duration > 0.0 else float(scenario.duration),
            "tip_radius": scenario_tip_radius(p), "dt": float(scenario.arm.dt)}


def _keys(context) -> dict[str, dict[str, str]]:
    """The environment additions of each node (by name) that carry the run's keys; empty for a
    driver other than the simulator (which does not speak the tags)."""
    from arm_interface import command_auth

    driver = (LaunchConfiguration("driver_package").perform(context),
              LaunchConfiguration("driver").perform(context))
    if driver != ("cosserat_sim", "simulator"):
        return {}
    run_key = command_auth.new_run_key()
    keys = {name: {command_auth.RUN_KEY_ENV: run_key}
            for name in ("simulator", "reference", "recorder")}
    for k in range(1, N_SEGMENTS + 1):
        keys[f"segment_controller_{k}"] = {
            command_auth.SEGMENT_KEY_ENV: command_auth.segment_key(run_key, k).hex()}
    return keys


def _nodes(context):
    resolved = _resolved(context)
    keys = _keys(context)
    params = LaunchConfiguration("params_file")
    scenario, arm = LaunchConfiguration("scenario"), LaunchConfiguration("arm")
    gains = LaunchConfiguration("gains")
    shared = {"arm": arm, "namespace": "/" + NAMESPACE, "tip_radius": resolved["tip_radius"]}

    recorder = Node(package="cosserat_sim", executable="recorder", name="recorder",
                    namespace=NAMESPACE, output="screen", additional_env=keys.get("recorder"),
                    parameters=[params, {"output": LaunchConfiguration("output"),
                                         "namespace": "/" + NAMESPACE,
                                         "arm.n_segments": N_SEGMENTS, "use_sim_time": False}])
    reference = Node(package="reference_gen", executable="reference", name="reference",
                     namespace=NAMESPACE, output="screen", additional_env=keys.get("reference"),
                     parameters=[params, {**shared, "scenario": scenario,
                                          "duration": resolved["duration"], "horizon_s": 0.0,
                                          # the whole run at start-up; a goal run renews its
                                          # windows by the driver's state stamps, not /clock
                                          "use_sim_time": False}])
    # real time: an answer is due one sample period after its state (segment_controller.deadline)
    deadline = ({"answer_deadline_s": resolved["dt"]}
                if LaunchConfiguration("mode").perform(context) == "realtime" else {})
    controllers = [
        Node(package="segment_controller", executable="segment_controller",
             name=f"segment_controller_{k}", namespace=NAMESPACE, output="screen",
             additional_env=keys.get(f"segment_controller_{k}"),
             parameters=[params, {**shared, "segment": k, "gains": gains, **deadline,
                                  "command_readers": 2,  # the driver and the recorder
                                  "use_sim_time": False}])  # keyed on state stamps
        for k in range(1, N_SEGMENTS + 1)
    ]
    wait = [f"segment_controller_{k}" for k in range(1, N_SEGMENTS + 1)] + ["recorder"]
    driver = Node(package=LaunchConfiguration("driver_package"),
                  executable=LaunchConfiguration("driver"), name="simulator",
                  namespace=NAMESPACE, output="screen", additional_env=keys.get("simulator"),
                  parameters=[params, {**shared, "mode": LaunchConfiguration("mode"),
                                       "timing": "sampled", "duration": resolved["duration"],
                                       "wait_for_subscribers": wait}])
    # the run ends when the driver does: shut the other nodes down (SIGINT, then SIGTERM)
    on_driver_exit = RegisterEventHandler(OnProcessExit(
        target_action=driver,
        on_exit=[EmitEvent(event=Shutdown(reason="the driver exited: the run is over"))]))
    # any node's error exit fails the launch (`ros2 launch` returns 1)
    on_error = [RegisterEventHandler(OnProcessExit(target_action=node, on_exit=_check_exit))
                for node in (recorder, reference, *controllers, driver)]
    return [recorder, reference, *controllers, driver, on_driver_exit, *on_error]
