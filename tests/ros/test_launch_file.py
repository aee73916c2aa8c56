"""The ROS launch file (src/soft_arm/launch/soft_arm.launch.py) driven through `launch`'s
Python API, as `ros2 launch` does. `launch` and `launch_ros` are not on PyPI: skipped unless a
ROS install provides them. Checks: the installed nodes.yaml is the default params file and a
params file reaches the nodes, a short run gives a complete bag (exit 0), and a failing node
makes the launch return 1."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

launch = pytest.importorskip("launch")
pytest.importorskip("launch_ros")

REPO = Path(__file__).resolve().parents[2]
LAUNCH_FILE = REPO / "src/soft_arm/launch/soft_arm.launch.py"


@pytest.fixture
def ament_prefix(monkeypatch):
    """The venv is the install prefix of the pip-installed packages (DESIGN.md 7)."""
    prefix = os.environ.get("AMENT_PREFIX_PATH", "")
    if sys.prefix not in prefix.split(os.pathsep):
        monkeypatch.setenv("AMENT_PREFIX_PATH",
                           os.pathsep.join(p for p in (sys.prefix, prefix) if p))


def _description(**arguments):
    from launch.actions import IncludeLaunchDescription
    from launch.launch_description_sources import PythonLaunchDescriptionSource

    return launch.LaunchDescription([IncludeLaunchDescription(
        PythonLaunchDescriptionSource(str(LAUNCH_FILE)),
        launch_arguments={k: str(v) for k, v in arguments.items()}.items())])


def test_short_run_returns_0_with_a_complete_bag(tmp_path, ament_prefix, ros_domain_id):
    """The default params file is the installed nodes.yaml; the simulator waits for
    /arm/segment_controller_1..8 by name, so a finished run means the names are right."""
    from soft_arm.report import main as report_main
    from soft_arm.report import read_series

    service = launch.LaunchService(argv=[])
    service.include_launch_description(_description(duration=0.5, output=tmp_path / "bag"))
    assert service.run() == 0
    assert report_main([str(tmp_path / "bag"), "--out", str(tmp_path / "r"), "--no-figures"]) == 0
    assert read_series(tmp_path / "bag").description["n_steps"] == 5
    # run keys as with soft-arm launch: every state and command is tagged (the simulator takes
    # only tagged commands, so a finished run means every controller had its own key)
    from rosbags.highlevel import AnyReader

    frames = {}
    with AnyReader([tmp_path / "bag"]) as reader:
        wanted = [c for c in reader.connections
                  if c.topic in ("/arm/segment_1/state", "/arm/segment_8/command")]
        for conn, _t, raw in reader.messages(connections=wanted):
            frames.setdefault(conn.topic, reader.deserialize(raw, conn.msgtype).header.frame_id)
    assert len(frames) == 2, frames
    assert all(f.startswith("hmac-sha256:") for f in frames.values()), frames


def test_params_file_reaches_the_nodes(tmp_path, ament_prefix, ros_domain_id):
    import yaml
    from ament_index_python.packages import get_package_share_directory

    from soft_arm.report import read_series

    installed = Path(get_package_share_directory("arm_interface")) / "config" / "nodes.yaml"
    params = yaml.safe_load(installed.read_text())
    params["/**/simulator"]["ros__parameters"]["n_steps"] = 7  # only the file sets it
    (tmp_path / "nodes.yaml").write_text(yaml.safe_dump(params))
    service = launch.LaunchService(argv=[])
    service.include_launch_description(_description(
        duration=0.5, output=tmp_path / "bag", params_file=tmp_path / "nodes.yaml"))
    assert service.run() == 0
    assert read_series(tmp_path / "bag").description["n_steps"] == 7


def test_a_failing_node_makes_the_launch_return_1(tmp_path, ament_prefix, ros_domain_id):

    service = launch.LaunchService(argv=[])
    service.include_launch_description(_description(duration=0.5, output=tmp_path / "bag",
                                                    mode="fast"))  # the simulator exits 2
    assert service.run() == 1
    service = launch.LaunchService(argv=[])
    service.include_launch_description(_description(duration=0.5, output=tmp_path / "bag2",
                                                    arm="no_such_preset"))
    assert service.run() == 1  # refused while resolving the scenario: no process started
    assert not (tmp_path / "bag2").exists()


def test_real_time_gives_the_controllers_their_answer_deadline(tmp_path, ament_prefix,
                                                               ros_domain_id):
    """mode:=realtime: every controller is told that an answer is due one sample period (the
    hydrogel's dt = 0.1 s) after its state (segment_controller.deadline), as soft-arm launch
    does; the run is paced and returns 0. In a process of its own, whose output is read whole
    (launch's screen handlers outlive one test's capture)."""
    import subprocess

    script = ("import sys, launch\n"
              "from launch.actions import IncludeLaunchDescription\n"
              "from launch.launch_description_sources import PythonLaunchDescriptionSource\n"
              "args = {'duration': '0.5', 'output': sys.argv[2], 'mode': 'realtime'}\n"
              "ld = launch.LaunchDescription([IncludeLaunchDescription(\n"
              "    PythonLaunchDescriptionSource(sys.argv[1]), launch_arguments=args.items())])\n"
              "service = launch.LaunchService(argv=[])\n"
              "service.include_launch_description(ld)\n"
              "sys.exit(service.run())\n")
    proc = subprocess.run([sys.executable, "-c", script, str(LAUNCH_FILE), str(tmp_path / "bag")],
                          env=dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id),
                                   ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"),
                          capture_output=True, text=True, timeout=300)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 0, text[-3000:]
    told = {k for k in range(1, 9) for line in text.splitlines()
            if f"segment {k}: nodes" in line and "answers due within 100 ms (real time)" in line}
    assert told == set(range(1, 9)), text[-3000:]
