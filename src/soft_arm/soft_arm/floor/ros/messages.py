"""The twins' messages, as the real nodes' hot path sends them: serialized once with the
project's own CDR encoders (arm_interface.cdr, the templates of arm_interface.wire_bytes), so
names, array lengths, frame_id lengths and bytes are those of a real run; per step only the
stamp is written into them (``StampedBytes``) and the bytes are published as they are.

Sizes (hydrogel, N = 80, 8 segments of 10 nodes): a state carries 60 names, 60 positions and
60 velocities; a command 60 names and 60 efforts; the backbone N + 1 poses; the markers (a
message object, as the simulator publishes them) a line strip of N + 1 points and a sphere list
of n_segments + 1 points. With ``tagged`` the frame_id has the length of an
arm_interface.command_auth tag (wire_bytes.TAG_LENGTH), as every state and command of an
authenticated run (soft_arm.launcher's default) has; no HMAC is computed.
"""
from __future__ import annotations

import json
import struct

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker, MarkerArray

from arm_interface import cdr, command_auth, wire
from arm_interface.wire_bytes import TAG_LENGTH

#: frame_id of a tagged message: a command_auth tag's length
TAG_PLACEHOLDER = command_auth.PREFIX + "0" * (TAG_LENGTH - len(command_auth.PREFIX))
FRAME_ID = "world"  #: the simulator's default frame_id parameter
STAMP_AT = 4  #: byte offset of header.stamp (int32 sec, uint32 nanosec) after the CDR header


class StampedBytes:
    """Serialized message bytes that start with a std_msgs/Header; ``at(t_ns)`` gives them
    stamped ``t_ns`` (ns), ``like(data)`` stamped as the message ``data`` (bytes) is."""

    def __init__(self, data: bytes) -> None:
        self.buf = bytearray(data)

    def at(self, t_ns: int) -> bytes:
        struct.pack_into("<iI", self.buf, STAMP_AT, *wire.split_nanoseconds(t_ns))
        return bytes(self.buf)

    def like(self, data: bytes) -> bytes:
        self.buf[STAMP_AT:STAMP_AT + 8] = data[STAMP_AT:STAMP_AT + 8]
        return bytes(self.buf)


def rest_strain(n: int) -> np.ndarray:
    """(n, 6) strains of the straight, unstretched rod: v = (0, 0, 1), u = 0."""
    x = np.zeros((n, 6))
    x[:, 2] = 1.0
    return x


def _frame(tagged: bool) -> tuple[int, str]:
    return (TAG_LENGTH, TAG_PLACEHOLDER) if tagged else (0, "")


def state_bytes(nodes, tagged: bool) -> StampedBytes:
    """Segment state over ``nodes`` (global node indices): rest strains, zero rates."""
    nodes = tuple(int(j) for j in nodes)
    length, frame_id = _frame(tagged)
    encoder = cdr.JointStateEncoder(wire.strain_names(nodes), 6 * len(nodes), 6 * len(nodes), 0,
                                    length)
    return StampedBytes(encoder.encode(0, 0, rest_strain(len(nodes)),
                                       np.zeros((len(nodes), 6)), frame_id=frame_id))


def command_bytes(nodes, tagged: bool) -> StampedBytes:
    """Segment command over ``nodes``: zero effort (N, N m)."""
    nodes = tuple(int(j) for j in nodes)
    length, frame_id = _frame(tagged)
    encoder = cdr.JointStateEncoder(wire.actuation_names(nodes), 0, 0, 6 * len(nodes), length)
    return StampedBytes(encoder.encode(0, 0, effort=np.zeros((len(nodes), 6)),
                                       frame_id=frame_id))


def backbone_bytes(n_nodes: int, length_m: float) -> StampedBytes:
    """geometry_msgs/PoseArray of nodes 0..N of the straight arm along z (m)."""
    positions = np.zeros((n_nodes + 1, 3))
    positions[:, 2] = np.linspace(0.0, length_m, n_nodes + 1)
    quaternions = np.tile([1.0, 0.0, 0.0, 0.0], (n_nodes + 1, 1))  # (w, x, y, z)
    return StampedBytes(cdr.PoseArrayEncoder(n_nodes + 1, FRAME_ID).encode(
        0, 0, positions, quaternions))


def markers_message(n_nodes: int, n_segments: int, length_m: float) -> MarkerArray:
    """The simulator's two markers: a line strip over nodes 0..N and spheres at the base and
    at every segment's last node."""
    line = Marker(ns="backbone", id=0, type=Marker.LINE_STRIP, action=Marker.ADD)
    spheres = Marker(ns="segment_boundaries", id=1, type=Marker.SPHERE_LIST, action=Marker.ADD)
    for marker, color in ((line, ColorRGBA(r=0.9, g=0.5, b=0.2, a=1.0)),
                          (spheres, ColorRGBA(r=0.2, g=0.4, b=0.9, a=0.8))):
        marker.header.frame_id = FRAME_ID
        marker.pose.orientation.w = 1.0
        marker.scale.x = marker.scale.y = marker.scale.z = 1e-3
        marker.color = color
    line.points = [Point(z=length_m * j / n_nodes) for j in range(n_nodes + 1)]
    spheres.points = [Point(z=length_m * k / n_segments) for k in range(n_segments + 1)]
    return MarkerArray(markers=[line, spheres])


def description_message(arm, n_steps: int) -> String:
    """``<ns>/description`` (JSON), saying that this is the floor's twin."""
    return String(data=json.dumps({
        "arm_name": arm.name, "n_nodes": arm.n_nodes, "n_segments": arm.n_segments,
        "dt": arm.dt, "n_steps": n_steps, "timing": "sampled", "mode": "lockstep",
        "driver": "soft_arm.floor twin (no physics)"}))
