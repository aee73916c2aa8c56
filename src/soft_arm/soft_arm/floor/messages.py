"""The twins' messages, built once with the wire contract's own packing (arm_interface.ros_wire)
so names, array lengths and types are those the real nodes send; per step only stamps change.

Sizes (hydrogel, N = 80, 8 segments of 10 nodes): a state carries 60 names, 60 positions and
60 velocities; a command 60 names and 60 efforts; the backbone N + 1 poses; the markers a line
strip of N + 1 points and a sphere list of n_segments + 1 points. With ``tagged`` the frame_id
has the length of an arm_interface.command_auth tag ("hmac-sha256:" and 64 hex digits), as
every state and command of an authenticated run (soft_arm.launcher's default) has.
"""
from __future__ import annotations

import json

import numpy as np
from geometry_msgs.msg import Point, Pose, PoseArray
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker, MarkerArray

from arm_interface import command_auth
from arm_interface.ros_wire import pack_command, pack_state

#: frame_id of a tagged message: a command_auth tag's length, no HMAC computed
TAG_PLACEHOLDER = command_auth.PREFIX + "0" * 64
FRAME_ID = "world"  #: the simulator's default frame_id parameter


def rest_strain(n: int) -> np.ndarray:
    """(n, 6) strains of the straight, unstretched rod: v = (0, 0, 1), u = 0."""
    x = np.zeros((n, 6))
    x[:, 2] = 1.0
    return x


def state_message(nodes, tagged: bool) -> JointState:
    """Segment state over ``nodes`` (global node indices): rest strains, zero rates."""
    nodes = tuple(int(j) for j in nodes)
    msg = pack_state(None, 0.0, nodes, rest_strain(len(nodes)), np.zeros((len(nodes), 6)))
    if tagged:
        msg.header.frame_id = TAG_PLACEHOLDER
    return msg


def command_message(nodes, tagged: bool) -> JointState:
    """Segment command over ``nodes``: zero effort (N, N m)."""
    nodes = tuple(int(j) for j in nodes)
    msg = pack_command(0.0, nodes, np.zeros((len(nodes), 6)))
    if tagged:
        msg.header.frame_id = TAG_PLACEHOLDER
    return msg


def backbone_message(n_nodes: int, length_m: float) -> PoseArray:
    """Poses of nodes 0..N of the straight arm along z (m), identity orientations."""
    msg = PoseArray()
    msg.header.frame_id = FRAME_ID
    poses = []
    for j in range(n_nodes + 1):
        pose = Pose()
        pose.position.z = length_m * j / n_nodes
        pose.orientation.w = 1.0
        poses.append(pose)
    msg.poses = poses
    return msg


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
