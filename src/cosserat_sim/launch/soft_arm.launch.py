"""ROS 2 launch file of the distributed system (for a ROS install with `launch` and `launch_ros`;
on the pip environment use `soft-arm launch`, which starts the same processes).

    ros2 launch cosserat_sim soft_arm.launch.py scenario:=bending arm:=hydrogel \
        driver:=simulator output:=out/bag

Starts the bag recorder, the reference node, one segment controller per segment (8) and the
simulator -- or, with ``driver_package``/``driver``, any other executable that speaks the wire
contract (a hardware driver) -- in namespace ``/arm``, every node but the simulator on sim time.
The simulator waits for the eight controllers and the recorder before step 0. Set
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID in the environment (DESIGN.md 7).
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

N_SEGMENTS = 8
NAMESPACE = "arm"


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
    ]
    scenario, arm = LaunchConfiguration("scenario"), LaunchConfiguration("arm")
    duration, gains = LaunchConfiguration("duration"), LaunchConfiguration("gains")
    shared = {"scenario": scenario, "arm": arm, "namespace": "/" + NAMESPACE}

    recorder = Node(package="cosserat_sim", executable="recorder", name="recorder",
                    namespace=NAMESPACE, output="screen",
                    parameters=[{"output": LaunchConfiguration("output"),
                                 "namespace": "/" + NAMESPACE, "arm.n_segments": N_SEGMENTS,
                                 "use_sim_time": True}])
    reference = Node(package="reference_gen", executable="reference", name="reference",
                     namespace=NAMESPACE, output="screen",
                     parameters=[{**shared, "duration": duration, "horizon_s": 0.0,
                                  "use_sim_time": True}])
    controllers = [
        Node(package="segment_controller", executable="segment_controller",
             name=f"segment_controller_{k}", namespace=NAMESPACE, output="screen",
             parameters=[{**shared, "segment": k, "gains": gains, "use_sim_time": True}])
        for k in range(1, N_SEGMENTS + 1)
    ]
    wait = [f"segment_controller_{k}" for k in range(1, N_SEGMENTS + 1)] + ["recorder"]
    driver = Node(package=LaunchConfiguration("driver_package"),
                  executable=LaunchConfiguration("driver"), name="simulator",
                  namespace=NAMESPACE, output="screen",
                  parameters=[{**shared, "mode": LaunchConfiguration("mode"), "timing": "sampled",
                               "duration": duration, "gains": gains,
                               "wait_for_subscribers": wait}])
    # the run ends when the driver does: shut the other nodes down (SIGINT, then SIGTERM)
    on_exit = RegisterEventHandler(OnProcessExit(target_action=driver,
                                                 on_exit=[EmitEvent(event=Shutdown())]))
    return LaunchDescription(args + [recorder, reference, *controllers, driver, on_exit])
