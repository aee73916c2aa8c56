"""A synthetic lockstep run written as a bag with the project's BagWriter (2 segments of 3
nodes, 30 steps of 0.1 s): the input of the report tests, which then cut, edit or lose parts
of it on disk. Shared by tests/unit and tests/ros (tests/ is on sys.path: tests/conftest.py).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseArray
from std_msgs.msg import String

from arm_interface import wire
from arm_interface.bag_writer import BagWriter
from arm_interface.ros_wire import pack_command, pack_reference, pack_state

N_SEG, PER_SEG, DT, N_STEPS = 2, 3, 0.1, 30
N = N_SEG * PER_SEG
NODES = np.arange(1, N + 1)
DESCRIPTION = "/arm/description"


def rows(k: int) -> slice:
    return slice((k - 1) * PER_SEG, k * PER_SEG)


def strain_at(t: float) -> np.ndarray:
    s = np.zeros((N, 6))
    s[:, 2] = 1.0
    s[:, 3] = np.sin(t) * NODES
    return s


def write_run(path: Path, *, last_step: int = N_STEPS, lost_states: dict | None = None,
              lost_commands: dict | None = None, zero_actuation: dict | None = None,
              positions: float | None = 0.0, close: bool = True, extra=None) -> BagWriter:
    """A lockstep run of N_STEPS on 2 segments of 3 nodes, states t_0 .. t_last_step.

    lost_states / lost_commands: segment -> steps left out; zero_actuation: segment -> the
    simulator's zero_actuation_steps in the final /diagnostics; positions: the backbone's x
    (None: no backbone topic; NaN: a NaN backbone); extra(bag, i, t_ns) adds messages per step.
    """
    lost_states, lost_commands = lost_states or {}, lost_commands or {}
    bag = BagWriter(path, chunk_size=2048)  # small chunks: a cut loses only the last one
    bag.add_topic(DESCRIPTION, "std_msgs/msg/String")
    bag.add_topic(wire.DIAGNOSTICS_TOPIC, wire.DIAGNOSTICS_TYPE)
    bag.add_topic(wire.BACKBONE_TOPIC, wire.BACKBONE_TYPE)
    for k in range(1, N_SEG + 1):
        for topic, type_str in ((wire.state_topic(k), wire.STATE_TYPE),
                                (wire.command_topic(k), wire.COMMAND_TYPE),
                                (wire.reference_topic(k), wire.REFERENCE_TYPE)):
            bag.add_topic(topic, type_str)
    bag.write_message(DESCRIPTION, String(data=json.dumps({
        "arm": "hydrogel", "scenario": "bending", "n_steps": N_STEPS, "dt": DT, "n_nodes": N,
        "n_segments": N_SEG, "actuation_model": "active_stress"})), 1)
    times = np.arange(N_STEPS + 1) * DT
    ref = np.stack([strain_at(t) for t in times])
    for k in range(1, N_SEG + 1):
        bag.write_message(wire.reference_topic(k), pack_reference(times, NODES[rows(k)],
                                                                   ref[:, rows(k)]), 2)
    for i in range(last_step + 1):
        t = i * DT
        t_ns = wire.seconds_to_nanoseconds(t)
        s = strain_at(t) + 0.01
        for k in range(1, N_SEG + 1):
            if i not in lost_states.get(k, ()):
                bag.write_message(wire.state_topic(k), pack_state(
                    None, t, NODES[rows(k)], s[rows(k)], np.zeros((PER_SEG, 6))), 10 + 2 * i)
            if i not in lost_commands.get(k, ()):
                bag.write_message(wire.command_topic(k), pack_command(
                    t, NODES[rows(k)], np.full((PER_SEG, 6), 0.5 * k)), 11 + 2 * i)
        if positions is not None:
            msg = PoseArray()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 10**9)
            msg.poses = [Pose() for _ in range(N + 1)]
            for j, pose in enumerate(msg.poses):
                pose.position.x, pose.position.z = float(positions), 0.01 * j
            bag.write_message(wire.BACKBONE_TOPIC, msg, 11 + 2 * i)
        if extra is not None:
            extra(bag, i, t_ns)
    diag = DiagnosticArray()
    for k in range(1, N_SEG + 1):
        diag.status.append(DiagnosticStatus(name=f"soft_arm/simulator/segment_{k}", values=[
            KeyValue(key="zero_actuation_steps", value=str((zero_actuation or {}).get(k, 0)))]))
    bag.write_message(wire.DIAGNOSTICS_TOPIC, diag, 10**6)
    if close:
        bag.close()
    else:
        bag.flush()  # on disk up to here, then the recorder "dies": no summary, no footer
    return bag


def error_line(err: str) -> str:
    """The single ``soft-arm report: error:`` line of ``err`` (asserted single, no traceback)."""
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("soft-arm report: error: "), lines[0]
    return lines[0]
