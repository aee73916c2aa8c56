"""CDR bytes of the wire contract's hot messages, built and read with numpy (no ROS import).

Every lockstep step moves 8 states and 8 commands (sensor_msgs/JointState, 60 names each for
N = 80) and one backbone (geometry_msgs/PoseArray). rclpy converts each message field by field
between Python and C: publishing a 60-name JointState took 70 us, publishing its bytes 17 us,
and taking one from DDS 42 us more than its bytes (measured on this machine). The names and the
array lengths of a segment never change during a run, so a node builds the message's bytes once
(``JointStateEncoder``) and patches stamp, frame_id and values in place, and it reads the
values of a received message as numpy views on the bytes (``decode_joint_state``). The bytes are
the standard message: ``rclpy.serialization.deserialize_message`` and every ROS tool read them,
and tests/unit/test_cdr.py checks them byte for byte against rclpy's serializer (but for padding
bytes, which rclpy leaves uninitialized and this module writes as zeros).

Layout (XCDR1 as Fast DDS writes it): a 4-byte encapsulation header (``00 01 00 00``: plain
CDR, little endian), then the fields in order, each primitive aligned to its size counted from
the end of that header; a string is a uint32 length (including the NUL), its bytes and a NUL; a
sequence is a uint32 count and its elements.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Sequence

import numpy as np

ENCAPSULATION_LE = b"\x00\x01\x00\x00"
_ORIGIN = 4  #: alignment is counted from the end of the encapsulation header


class CdrError(ValueError):
    """Bytes that are not a well-formed message of the expected type."""


def _pad(offset: int, size: int) -> int:
    return (-(offset - _ORIGIN)) % size


class _Builder:
    def __init__(self) -> None:
        self.buf = bytearray(ENCAPSULATION_LE)
        self.padding: list[int] = []  #: offsets of padding bytes (any value on the wire)

    def align(self, size: int) -> None:
        n = _pad(len(self.buf), size)
        self.padding.extend(range(len(self.buf), len(self.buf) + n))
        self.buf += b"\x00" * n

    def uint32(self, value: int) -> int:
        self.align(4)
        at = len(self.buf)
        self.buf += struct.pack("<I", value)
        return at

    def string(self, text: str) -> int:
        raw = text.encode()
        at = self.uint32(len(raw) + 1)
        self.buf += raw + b"\x00"
        return at

    def doubles(self, n: int) -> int:
        """A float64 sequence of ``n`` zeros; the offset of its first element."""
        self.uint32(n)
        if n:
            self.align(8)
        at = len(self.buf)
        self.buf += bytes(8 * n)
        return at


def names_block(names: Sequence[str]) -> bytes:
    """CDR of a ``string[]`` starting at a 4-aligned offset (its bytes do not depend on where),
    padding zero."""
    return NamesMatcher(names).block


class NamesMatcher:
    """Does a received ``string[]`` (JointStateView.names_raw) hold exactly ``names``? One
    vectorized compare that ignores the padding between strings: rclpy's serializer leaves
    those bytes uninitialized (measured: they differ from message to message)."""

    def __init__(self, names: Sequence[str]) -> None:
        b = _Builder()
        b.uint32(len(names))
        for name in names:
            b.string(name)
        skip = len(ENCAPSULATION_LE)
        self.names = list(names)
        self.block = bytes(b.buf[skip:])
        mask = np.full(len(self.block), 0xFF, dtype=np.uint8)
        mask[[i - skip for i in b.padding]] = 0
        self._expected = np.frombuffer(self.block, dtype=np.uint8)
        self._mask = mask

    def matches(self, raw: bytes) -> bool:
        if len(raw) != len(self.block):
            return False
        got = np.frombuffer(raw, dtype=np.uint8)
        return not np.any((got ^ self._expected) & self._mask)

    def matches_at(self, data: bytes, offset: int) -> bool:
        """Whether ``data`` holds exactly these names from ``offset`` (a 4-aligned offset of a
        ``string[]``): one compare, no parse."""
        end = offset + len(self.block)
        if end > len(data):
            return False
        got = np.frombuffer(data, dtype=np.uint8, count=len(self.block), offset=offset)
        return not np.any((got ^ self._expected) & self._mask)


class JointStateEncoder:
    """sensor_msgs/JointState bytes of fixed ``names``, array lengths and frame_id length.

    ``encode`` writes the stamp (s, ns), the frame_id (exactly ``frame_id_length`` ASCII
    characters) and the values (float64 arrays of the declared lengths, any shape) into a
    template and returns its bytes. Values in the units of the wire contract (strains 1 and
    rad/m, rates 1/s, efforts N and N m)."""

    def __init__(self, names: Sequence[str], n_position: int, n_velocity: int, n_effort: int,
                 frame_id_length: int = 0) -> None:
        self.names = list(names)
        self.names_bytes = "\n".join(self.names).encode()  #: what command_auth tags
        self.lengths = (int(n_position), int(n_velocity), int(n_effort))
        self.frame_id_length = int(frame_id_length)
        b = _Builder()
        b.uint32(0)  # stamp.sec (int32)
        b.uint32(0)  # stamp.nanosec
        #: offset of the frame_id's first character
        self.frame_at = b.string("\x00" * self.frame_id_length) + 4
        b.align(4)
        self.names_matcher = NamesMatcher(self.names)
        at = len(b.buf)
        b.buf += self.names_matcher.block
        b.padding.extend(at + i for i in np.flatnonzero(self.names_matcher._mask == 0))
        #: offsets of the first position/velocity/effort value
        self.array_at = tuple(b.doubles(n) for n in self.lengths)
        self.template = bytes(b.buf)
        self.padding = np.array(b.padding, dtype=np.int64)  #: offsets of padding bytes
        self._buf = bytearray(self.template)
        self._views = tuple(np.frombuffer(self._buf, dtype="<f8", count=n, offset=at)
                            if n else None for n, at in zip(self.lengths, self.array_at))
        self.size = len(self._buf)

    def encode(self, sec: int, nanosec: int, position=None, velocity=None, effort=None,
               frame_id: str = "") -> bytes:
        buf = self._buf
        struct.pack_into("<iI", buf, 4, sec, nanosec)
        if self.frame_id_length:
            raw = frame_id.encode()
            if len(raw) != self.frame_id_length:
                raise CdrError(f"frame_id of {len(raw)} bytes, the encoder holds "
                               f"{self.frame_id_length}")
            buf[self.frame_at:self.frame_at + self.frame_id_length] = raw
        elif frame_id:
            raise CdrError("this encoder has no frame_id")
        for view, values, n in zip(self._views, (position, velocity, effort), self.lengths):
            if n:
                flat = np.asarray(values, dtype=np.float64).reshape(-1)
                if flat.size != n:
                    raise CdrError(f"{flat.size} values for an array of {n}")
                view[:] = flat
        return bytes(buf)


class FixedLayoutReader:
    """Reads JointState bytes of exactly one layout (an encoder's: its names, array lengths and
    frame_id length) without a parse: the bytes must have the template's size and equal it
    everywhere but the stamp, the frame_id's characters and the values (a few slice compares).
    ``read`` returns a JointStateView, or None for any other bytes (other names or lengths, a
    sender whose padding bytes are not zero): the caller then takes decode_joint_state."""

    def __init__(self, encoder: JointStateEncoder) -> None:
        t = encoder.template
        self.size = encoder.size
        self.lengths = encoder.lengths
        self.array_at = encoder.array_at
        self.frame = (encoder.frame_at, encoder.frame_at + encoder.frame_id_length)
        self.names_raw = encoder.names_matcher.block
        # the constant byte ranges: the frame_id length, and everything between the frame_id's
        # characters and the first value, between the arrays, and after the last
        ends = [at + 8 * n for at, n in zip(self.array_at, self.lengths)]
        starts = [self.frame[1]] + ends
        stops = list(self.array_at) + [self.size]
        self._constant = [(12, 16, t[12:16])] + [(a, b, t[a:b]) for a, b in zip(starts, stops)
                                                  if b > a]

    def read(self, data: bytes) -> JointStateView | None:
        if len(data) != self.size or data[:2] != b"\x00\x01":
            return None
        for a, b, expected in self._constant:
            if data[a:b] != expected:
                return None
        try:
            frame_id = data[self.frame[0]:self.frame[1]].decode()
        except UnicodeDecodeError:
            return None
        sec, nanosec = struct.unpack_from("<iI", data, 4)
        arrays = [np.frombuffer(data, dtype="<f8", count=n, offset=at)
                  for at, n in zip(self.array_at, self.lengths)]
        return JointStateView(sec, nanosec, frame_id, self.names_raw, *arrays,
                              names_matched=True)


@dataclass(frozen=True)
class JointStateView:
    """A received sensor_msgs/JointState: its arrays are read-only float64 views on the bytes."""

    sec: int
    nanosec: int
    frame_id: str
    names_raw: bytes  #: the CDR of ``name`` (compare with ``names_block`` for a known layout)
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    names_matched: bool = False  #: the names are the ``expected`` ones given to the decoder

    @property
    def stamp_ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nanosec

    def names(self) -> list[str]:
        """The names as a list (slow path: parses ``names_raw``); raises CdrError when they are
        not UTF-8 strings."""
        try:
            return _parse_names(self.names_raw)
        except (struct.error, UnicodeDecodeError) as exc:
            raise CdrError(f"malformed JointState names: {exc}") from None


def _parse_names(raw: bytes) -> list[str]:
    (count,) = struct.unpack_from("<I", raw, 0)
    at, out = 4, []
    for _ in range(count):
        at += (-at) % 4
        (n,) = struct.unpack_from("<I", raw, at)
        out.append(raw[at + 4:at + 3 + n].decode())
        at += 4 + n
    return out


def decode_joint_state(data: bytes, expected: NamesMatcher | None = None) -> JointStateView:
    """The fields of JointState bytes (little-endian CDR); raises CdrError when malformed.
    ``expected``: names to recognize in one compare instead of a parse per name (the hot path;
    ``names_matched`` says whether they were found)."""
    try:
        if data[:2] != b"\x00\x01":
            raise CdrError(f"not little-endian plain CDR (encapsulation {bytes(data[:4])!r})")
        sec, nanosec, n = struct.unpack_from("<iII", data, 4)
        at = 16
        if n < 1 or at + n > len(data) or data[at + n - 1] != 0:
            raise CdrError("bad frame_id string")
        frame_id = bytes(data[at:at + n - 1]).decode()
        at += n
        at += _pad(at, 4)
        names_at = at
        matched = expected is not None and expected.matches_at(data, names_at)
        if matched:
            names_raw = expected.block
            at = names_at + len(names_raw)
        else:
            (count,) = struct.unpack_from("<I", data, at)
            at += 4
            for _ in range(count):
                at += _pad(at, 4)
                (n,) = struct.unpack_from("<I", data, at)
                if n < 1 or at + 4 + n > len(data):
                    raise CdrError("bad name string")
                at += 4 + n
            names_raw = bytes(data[names_at:at])
        arrays = []
        for _ in range(3):
            at += _pad(at, 4)
            (n,) = struct.unpack_from("<I", data, at)
            at += 4
            if n:
                at += _pad(at, 8)
            if at + 8 * n > len(data):
                raise CdrError("array beyond the end of the message")
            arrays.append(np.frombuffer(data, dtype="<f8", count=n, offset=at))
            at += 8 * n
    except (struct.error, UnicodeDecodeError, IndexError) as exc:
        raise CdrError(f"malformed JointState bytes: {exc}") from None
    return JointStateView(sec, nanosec, frame_id, names_raw, *arrays, names_matched=matched)


class PoseArrayEncoder:
    """geometry_msgs/PoseArray bytes of ``n`` poses with a fixed frame_id: ``encode`` takes
    positions (n, 3) m and quaternions (n, 4) ``(w, x, y, z)`` (the simulator's order) and writes
    each pose as position (x, y, z) and orientation (x, y, z, w)."""

    def __init__(self, n: int, frame_id: str) -> None:
        b = _Builder()
        b.uint32(0)
        b.uint32(0)
        b.string(frame_id)
        self.n = int(n)
        b.uint32(self.n)
        if self.n:
            b.align(8)
        at = len(b.buf)
        b.buf += bytes(56 * self.n)
        self._buf = b.buf
        self.padding = np.array(b.padding, dtype=np.int64)
        self._poses = np.frombuffer(self._buf, dtype="<f8", count=7 * self.n,
                                    offset=at).reshape(self.n, 7)
        self.size = len(self._buf)

    def encode(self, sec: int, nanosec: int, positions: np.ndarray,
               quaternions_wxyz: np.ndarray) -> bytes:
        struct.pack_into("<iI", self._buf, 4, sec, nanosec)
        self._poses[:, 0:3] = positions
        self._poses[:, 3:6] = quaternions_wxyz[:, 1:4]
        self._poses[:, 6] = quaternions_wxyz[:, 0]
        return bytes(self._buf)
