"""Tag a state and check a command the way a soft-arm hardware driver must (docs/hardware_driver.md
section 12), with the standard library only: no soft-arm import, so it ports to any language.

The launcher (`soft-arm launch --driver EXE`) and `soft-arm conformance` give the driver the run
key, 64 hex digits, in the environment variable SOFT_ARM_RUN_KEY. Segment k's key is
HMAC-SHA256(run key, "soft-arm segment k"). A message's tag is HMAC-SHA256 under that key over

    stamp (int64 ns, little-endian) | names joined by "\\n" (UTF-8) | values (little-endian float64)

where the values are, for a state, every ``position`` then every ``velocity`` and, for a command,
every ``effort``; it goes in ``header.frame_id`` as ``"hmac-sha256:" + 64 lowercase hex digits``.

``msg`` below is anything shaped like sensor_msgs/msg/JointState (rclpy's message works as is).
"""
from __future__ import annotations

import hashlib
import hmac
import os
import struct
from typing import Sequence

RUN_KEY_ENV = "SOFT_ARM_RUN_KEY"
PREFIX = "hmac-sha256:"


def run_key_from_environment() -> str | None:
    """The run key (hex) the launcher gave this driver, or None (then send no tags)."""
    return os.environ.get(RUN_KEY_ENV) or None


def segment_key(run_key_hex: str, k: int) -> bytes:
    """Segment k's key (32 bytes): what tags segment k's states and its controller's commands."""
    return hmac.new(bytes.fromhex(run_key_hex), f"soft-arm segment {int(k)}".encode(),
                    hashlib.sha256).digest()


def message_tag(key: bytes, stamp_ns: int, names: Sequence[str],
                *value_lists: Sequence[float]) -> str:
    """``"hmac-sha256:<hex>"`` over the stamp (ns), the names and the value lists, in order."""
    mac = hmac.new(key, struct.pack("<q", int(stamp_ns)), hashlib.sha256)
    mac.update("\n".join(names).encode())
    for values in value_lists:
        mac.update(struct.pack(f"<{len(values)}d", *values))
    return PREFIX + mac.hexdigest()


def stamp_ns(msg) -> int:
    """The message's header stamp in integer nanoseconds."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def tag_state(msg, key: bytes) -> None:
    """Write the tag of a filled state (stamp, names, position, velocity) into its frame_id:
    the last thing done before publishing it."""
    msg.header.frame_id = message_tag(key, stamp_ns(msg), list(msg.name),
                                      list(msg.position), list(msg.velocity))


def command_is_authentic(msg, key: bytes) -> bool:
    """Whether a received command carries its segment's tag (constant-time compare). Never
    raises: a frame_id of any other text, length or type is simply not the tag."""
    text = msg.header.frame_id
    if not isinstance(text, str):
        return False
    try:
        expected = message_tag(key, stamp_ns(msg), list(msg.name), list(msg.effort))
    except (TypeError, ValueError, OverflowError, struct.error):
        return False
    return hmac.compare_digest(expected.encode(), text.encode("utf-8", "replace"))


if __name__ == "__main__":
    from types import SimpleNamespace

    key = segment_key("00" * 32, 1)
    header = SimpleNamespace(stamp=SimpleNamespace(sec=0, nanosec=100_000_000), frame_id="")
    state = SimpleNamespace(header=header, name=[f"1/{c}" for c in "vx vy vz ux uy uz".split()],
                            position=[0.0, 0.0, 1.0, 0.0, 0.0, 0.0], velocity=[0.0] * 6)
    tag_state(state, key)
    print(state.header.frame_id)
