"""The parameters each soft-arm node declares, read from the running nodes themselves (their
list_parameters, describe_parameters and get_parameters services) and kept in
arm_interface/node_parameters.json, which every executable's ``--help`` prints.

    python -m soft_arm.node_catalog --bag BAG --check   # the catalog equals the nodes (exit 0)
    python -m soft_arm.node_catalog --bag BAG --write   # after a node's parameters changed

``BAG``: any recorded run (the replay node needs one to start). Each node is started as its own
process on this host, on ``--domain-id`` (default ROS_DOMAIN_ID), with its required parameters
only, and stopped by its PID once read. tests/ros/test_node_help.py runs ``--check``.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from arm_interface.node_help import CATALOG_PATH, load_catalog

#: rcl_interfaces/ParameterType codes
_TYPES = {1: "bool", 2: "integer", 3: "double", 4: "string", 5: "byte[]", 6: "bool[]",
          7: "integer[]", 8: "double[]", 9: "string[]"}
#: rclpy's own, the same in every node
_LEFT_OUT = ("start_type_description_service",)
_READ_ONLY_NOTE = " (read-only: set at start-up)"
START_TIMEOUT_S = 90.0  #: a cold start compiles the rod kernel first


@dataclass(frozen=True)
class NodeSpec:
    """How to start one executable for reading: its module, node name and required
    parameters (name -> value given; the catalog lists them as required)."""

    module: str
    node: str
    required: dict[str, str]


def node_specs(bag: Path, scratch: Path) -> dict[str, NodeSpec]:
    """The executables, by their ``ros2 run`` name."""
    return {
        "simulator": NodeSpec("cosserat_sim.ros.simulator_node", "simulator",
                              {"duration": "1.0"}),
        "segment_controller": NodeSpec("segment_controller.ros.controller_node",
                                       "segment_controller_1", {"segment": "1"}),
        "reference": NodeSpec("reference_gen.ros.reference_node", "reference", {}),
        "recorder": NodeSpec("cosserat_sim.ros.recorder_node", "recorder",
                             {"output": str(scratch / "bag")}),
        "replay": NodeSpec("cosserat_sim.ros.replay_node", "replay", {"bag": str(bag)}),
    }


def _value(v) -> object:
    """A ParameterValue as plain JSON."""
    kind = v.type
    return {1: lambda: v.bool_value, 2: lambda: v.integer_value, 3: lambda: v.double_value,
            4: lambda: v.string_value, 6: lambda: list(v.bool_array_value),
            7: lambda: list(v.integer_array_value), 8: lambda: list(v.double_array_value),
            9: lambda: list(v.string_array_value)}.get(kind, lambda: None)()


def read_node(spec: NodeSpec, domain_id: int) -> list[dict]:
    """Start ``spec``'s node, read every parameter it declared (name, type, default, tunable,
    description), stop it. RuntimeError (one line) when it does not come up."""
    import rclpy
    from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters
    from rclpy.executors import SingleThreadedExecutor

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    argv = [sys.executable, "-m", spec.module, "--ros-args", "-r", f"__node:={spec.node}",
            "-r", "__ns:=/arm"]
    for name, value in spec.required.items():
        argv += ["-p", f"{name}:={value}"]
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node("node_catalog", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def call(srv, suffix, request):
        client = node.create_client(srv, f"/arm/{spec.node}/{suffix}")
        end = time.monotonic() + START_TIMEOUT_S
        while not client.wait_for_service(timeout_sec=0.5):
            if proc.poll() is not None or time.monotonic() > end:
                err = proc.stderr.read().strip().splitlines() if proc.poll() is not None else []
                raise RuntimeError(f"{spec.module} did not come up: "
                                   f"{err[-1] if err else 'no parameter service'}")
        future = client.call_async(request)
        executor.spin_until_future_complete(future, timeout_sec=20.0)
        if not future.done():
            raise RuntimeError(f"{spec.module}: no answer from {suffix}")
        return future.result()

    try:
        names = sorted(n for n in call(ListParameters, "list_parameters",
                                       ListParameters.Request()).result.names
                       if n not in _LEFT_OUT)
        described = call(DescribeParameters, "describe_parameters",
                         DescribeParameters.Request(names=names)).descriptors
        values = call(GetParameters, "get_parameters", GetParameters.Request(names=names)).values
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    out = []
    for d, v in zip(described, values):
        text = d.description
        if text.endswith(_READ_ONLY_NOTE):
            text = text[:-len(_READ_ONLY_NOTE)]
        out.append({"name": d.name, "type": _TYPES.get(d.type, "any"),
                    "default": None if d.name in spec.required else _value(v),
                    "required": d.name in spec.required, "tunable": not d.read_only,
                    "description": text})
    return out


def read_all(bag: Path, domain_id: int) -> dict[str, list[dict]]:
    with tempfile.TemporaryDirectory(prefix="soft-arm-catalog-") as scratch:
        return {exe: read_node(spec, domain_id)
                for exe, spec in node_specs(bag, Path(scratch)).items()}


def differences(committed: dict, live: dict) -> list[str]:
    """One line per parameter that differs between the two catalogs."""
    lines = []
    for exe in sorted(set(committed) | set(live)):
        old = {p["name"]: p for p in committed.get(exe, [])}
        new = {p["name"]: p for p in live.get(exe, [])}
        for name in sorted(set(old) | set(new)):
            if name not in new:
                lines.append(f"{exe}: {name} is in the catalog, not declared by the node")
            elif name not in old:
                lines.append(f"{exe}: {name} is declared by the node, not in the catalog")
            elif old[name] != new[name]:
                lines.append(f"{exe}: {name}: catalog {old[name]} != node {new[name]}")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m soft_arm.node_catalog",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--bag", type=Path, required=True, help="a recorded run (for replay)")
    parser.add_argument("--domain-id", type=int,
                        default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0))
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check", action="store_true", help="exit 1 when the catalog differs")
    mode.add_argument("--write", action="store_true", help=f"rewrite {CATALOG_PATH.name}")
    args = parser.parse_args(argv)
    try:
        live = read_all(args.bag, args.domain_id)
    except RuntimeError as exc:
        print(f"node_catalog: error: {exc}", file=sys.stderr)
        return 2
    if args.write:
        CATALOG_PATH.write_text(json.dumps(live, indent=1) + "\n")
        print(f"wrote {CATALOG_PATH}: " + ", ".join(f"{k} {len(v)}" for k, v in live.items()))
        return 0
    lines = differences(load_catalog(), live)
    for line in lines:
        print(line)
    if lines:
        print(f"node_catalog: {len(lines)} differences: run `python -m soft_arm.node_catalog "
              f"--bag BAG --write`", file=sys.stderr)
        return 1
    print("node catalog matches every node: " + ", ".join(f"{k} {len(v)}"
                                                          for k, v in live.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
