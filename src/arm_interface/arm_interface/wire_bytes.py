"""The wire contract's state and command messages as bytes: the hot path of every node.

Same messages as ``arm_interface.ros_wire`` (sensor_msgs/JointState, names ``"<j>/vx"`` ...
``"<j>/mz"``, stamps in exact nanoseconds, HMAC tags in ``header.frame_id``), built and read
with ``arm_interface.cdr`` instead of rclpy's per-field conversion. A node publishes the bytes
(``Publisher.publish(bytes)``) and subscribes with ``raw=True``. Reading is a fast path: a
message whose names are exactly the expected ones (one vectorized compare) is read from numpy
views; any other message (another layout, a sparse driver, a rogue) returns None and the caller
takes ``ros_wire``'s general path, which names what is wrong.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from arm_interface import cdr, command_auth, wire

#: characters of an HMAC tag in header.frame_id
TAG_LENGTH = len(command_auth.PREFIX) + 64


def _split(t_ns: int) -> tuple[int, int]:
    return wire.split_nanoseconds(int(t_ns))


def _value_parts(view: cdr.JointStateView, kind: str) -> tuple:
    """The buffers a state's ("state": position, velocity) or command's ("command": effort)
    tag covers, as views on the received bytes."""
    return ((view.position.data, view.velocity.data) if kind == "state"
            else (view.effort.data,))


def all_finite(*arrays: np.ndarray) -> bool:
    """Whether every value of the float arrays is finite: one sum each (finite iff every
    element is), the elementwise test only when a sum is not (an overflow of finite values)."""
    for a in arrays:
        if not math.isfinite(a.sum()) and not np.isfinite(a).all():
            return False
    return True


class SegmentStateWriter:
    """One segment's state bytes: strain (n, 6) ``[vx, vy, vz, ux, uy, uz]`` (1, rad/m) and
    strain rate (n, 6) (1/s, rad/(m s)) at the stamp ``t_ns`` (ns), tagged with ``key`` when
    given (then every message must be tagged)."""

    def __init__(self, nodes: Sequence[int], tagged: bool) -> None:
        names = list(wire.cached_names(tuple(int(j) for j in nodes), wire.STRAIN_COMPONENTS))
        n = 6 * len(nodes)
        self.encoder = cdr.JointStateEncoder(names, n, n, 0, TAG_LENGTH if tagged else 0)

    def encode(self, t_ns: int, strain: np.ndarray, rate: np.ndarray,
               key: bytes | None = None) -> bytes:
        strain = np.ascontiguousarray(strain, dtype=np.float64)
        rate = np.ascontiguousarray(rate, dtype=np.float64)
        if not all_finite(strain, rate):
            raise wire.WireError("state contains NaN or Inf")
        frame_id = "" if key is None else command_auth.tag_parts(
            key, t_ns, self.encoder.names_bytes, (strain.data, rate.data))
        return self.encoder.encode(*_split(t_ns), strain, rate, frame_id=frame_id)


class SegmentCommandWriter:
    """One segment's command bytes: actuation (n, 6) ``[fx, fy, fz, mx, my, mz]`` (N, N m, or per
    metre for distributed_load) answering the state stamped ``t_ns``."""

    def __init__(self, nodes: Sequence[int], tagged: bool) -> None:
        names = list(wire.cached_names(tuple(int(j) for j in nodes), wire.ACTUATION_COMPONENTS))
        self.encoder = cdr.JointStateEncoder(names, 0, 0, 6 * len(nodes),
                                             TAG_LENGTH if tagged else 0)

    def encode(self, t_ns: int, actuation: np.ndarray, key: bytes | None = None) -> bytes:
        actuation = np.ascontiguousarray(actuation, dtype=np.float64)
        if not all_finite(actuation):
            raise wire.WireError("actuation contains NaN or Inf")
        frame_id = "" if key is None else command_auth.tag_parts(
            key, t_ns, self.encoder.names_bytes, (actuation.data,))
        return self.encoder.encode(*_split(t_ns), effort=actuation, frame_id=frame_id)


class SegmentReader:
    """Reads one segment's states or commands of the expected node layout.

    ``read(data)`` returns ``(view, values)`` for a message with exactly the expected names and
    array lengths: ``values`` (n, 6) float64 (position for states, effort for commands; copies),
    plus the velocity (n, 6) for states with rates in ``view.velocity``; None for anything else
    (the caller then deserializes it and takes the general path). Raises cdr.CdrError on bytes
    that are no JointState at all."""

    def __init__(self, nodes: Sequence[int], kind: str) -> None:
        components = {"state": wire.STRAIN_COMPONENTS,
                      "command": wire.ACTUATION_COMPONENTS}[kind]
        self.kind = kind
        self.n = len(nodes)
        self.names = list(wire.cached_names(tuple(int(j) for j in nodes), components))
        self.names_bytes = "\n".join(self.names).encode()
        self.matcher = cdr.NamesMatcher(self.names)
        n6 = 6 * self.n
        lengths = (n6, n6, 0) if kind == "state" else (0, 0, n6)
        # the expected layouts, tagged or not, read without a parse
        self.layouts = [cdr.FixedLayoutReader(cdr.JointStateEncoder(self.names, *lengths, frame))
                        for frame in (TAG_LENGTH, 0)]

    def read(self, data: bytes) -> tuple[cdr.JointStateView, np.ndarray] | None:
        for layout in self.layouts:
            view = layout.read(data)
            if view is not None:
                values = view.position if self.kind == "state" else view.effort
                return view, values.reshape(self.n, 6).copy()
        view = cdr.decode_joint_state(data, self.matcher)
        n6 = 6 * self.n
        if self.kind == "state":
            ok = view.position.size == n6 and view.velocity.size == n6 and not view.effort.size
            values = view.position
        else:
            ok = view.effort.size == n6 and not view.position.size and not view.velocity.size
            values = view.effort
        if not ok or not view.names_matched:
            return None
        return view, values.reshape(self.n, 6).copy()

    def tagged_by(self, key: bytes, view: cdr.JointStateView) -> bool:
        """Whether the view's frame_id is its tag under ``key`` (the values' bytes as sent)."""
        return command_auth.verify_parts(key, view.stamp_ns, self.names_bytes,
                                         _value_parts(view, self.kind), view.frame_id)


class TagCheck:
    """Is a state's or command's bytes tagged with its segment's key? For a reader that knows
    the keys but not the layouts (the recorder: any layout, sparse included). The names' bytes
    are parsed once per layout: each topic's last names are recognized in one compare."""

    def __init__(self, keys: dict[int, bytes]) -> None:
        self.keys = dict(keys)
        #: per (segment, kind): the last layout's names matcher, names bytes and reader
        self._last: dict[tuple[int, str],
                         tuple[cdr.NamesMatcher, bytes, cdr.FixedLayoutReader]] = {}

    def authentic(self, k: int, kind: str, data: bytes) -> bool:
        """Whether ``data`` (JointState bytes on segment ``k``'s ``kind`` topic, "state" or
        "command") carries the tag of segment k's key; False for malformed bytes too."""
        key = self.keys.get(k)
        if key is None:
            return False
        last = self._last.get((k, kind))
        view = None if last is None else last[2].read(data)
        if view is not None:
            names = last[1]
        else:
            try:
                view = cdr.decode_joint_state(data, None if last is None else last[0])
            except cdr.CdrError:
                return False
            if view.names_matched:
                names = last[1]
            else:
                try:
                    parsed = view.names()
                except cdr.CdrError:
                    return False
                names = "\n".join(parsed).encode()
                encoder = cdr.JointStateEncoder(parsed, view.position.size, view.velocity.size,
                                                view.effort.size, len(view.frame_id.encode()))
                self._last[(k, kind)] = (cdr.NamesMatcher(parsed), names,
                                         cdr.FixedLayoutReader(encoder))
        return command_auth.verify_parts(key, view.stamp_ns, names, _value_parts(view, kind),
                                         view.frame_id)
