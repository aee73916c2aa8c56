"""``--help`` of the soft-arm node executables (``ros2 run <package> <executable> --help``): what
the node does, each parameter with its type, default and whether ``ros2 param set`` may change
it mid-run, and one way to start it. Printed before rclpy starts: asking for help joins no ROS
graph. Imports no ROS.

The parameters come from node_parameters.json, read from the running nodes by
``python -m soft_arm.node_catalog --write``; tests/ros/test_node_help.py checks it against
them.
"""
from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Sequence

HELP_FLAGS = ("-h", "--help")
CATALOG_PATH = Path(__file__).with_name("node_parameters.json")


@lru_cache(maxsize=1)
def load_catalog() -> dict[str, list[dict]]:
    """{executable: [{name, type, default, required, tunable, description}, ...]}."""
    return json.loads(CATALOG_PATH.read_text())


def help_requested(argv: Sequence[str]) -> bool:
    """Whether ``argv`` (sys.argv) asks for help: -h or --help before any ``--ros-args``."""
    args = list(argv[1:])
    if "--ros-args" in args:
        args = args[:args.index("--ros-args")]
    return any(a in HELP_FLAGS for a in args)


def help_text(package: str, executable: str, summary: str, example: str = "") -> str:
    """The help of ``ros2 run <package> <executable>``: usage, ``summary``, the parameters
    (from the catalog), and ``example`` (the arguments after the executable)."""
    lines = [f"usage: ros2 run {package} {executable} [--help] --ros-args [-p NAME:=VALUE ...] "
             f"[-r __ns:=NAMESPACE] [--params-file FILE]", "", summary.strip(), "",
             "parameters (-p NAME:=VALUE; tunable ones also by `ros2 param set` mid-run):"]
    parameters = load_catalog().get(executable, [])
    width = max((len(p["name"]) for p in parameters), default=0)
    for p in parameters:
        if p["required"]:
            default = "required"
        elif p["default"] == "":
            default = "default ''"
        else:
            default = f"default {json.dumps(p['default'])}"
        mode = "tunable" if p["tunable"] else "read-only"
        text = f": {p['description']}" if p["description"] else ""
        lines.append(f"  {p['name']:<{width}}  {p['type']}, {default}, {mode}{text}")
    lines += ["", "Topics are relative to the node's namespace (-r __ns:=/arm2 moves them). "
              "config/nodes.yaml holds every node's defaults (--params-file)."]
    if example:
        lines += ["", "example:", f"  ros2 run {package} {executable} {example}"]
    return "\n".join(lines)
