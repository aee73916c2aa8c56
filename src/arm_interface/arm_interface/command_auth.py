"""Message authentication of the per-step wire messages (imports no ROS).

rclpy on this install gives no publisher identity with a message (message info holds time stamps
and sequence numbers only; the EventsExecutor gives no message info at all), so "this command
came from segment k's matched controller" cannot be read off DDS. Instead a run may carry a secret:
the launcher draws a run key, gives the driver the run key (environment variable RUN_KEY_ENV) and
each controller its own segment key only (SEGMENT_KEY_ENV; ``segment_key(run_key, k)``), never
on a command line or on the wire. Each state and each command of segment k then carries
``header.frame_id = "hmac-sha256:<hex>"`` over its stamp, names and values, keyed with segment k's
key; a message whose tag does not verify is rejected before anything else looks at it. The
reference node gets the run key too and tags each segment's reference window the same way
(``reference_tag``): a reference steers a segment as surely as a command. The recorder gets it
to check tags (it records only the run's own messages); it signs nothing. Without keys nothing
is tagged and nothing is checked (a hardware driver that does not speak this).
See docs/threat_model.md.
"""
from __future__ import annotations

import hashlib
import hmac
import struct
from typing import Sequence

RUN_KEY_ENV = "SOFT_ARM_RUN_KEY"  #: driver: the run key (hex)
SEGMENT_KEY_ENV = "SOFT_ARM_SEGMENT_KEY"  #: controller: its own segment's key (hex)
PREFIX = "hmac-sha256:"


def new_run_key() -> str:
    """A fresh random run key (hex, 256 bits)."""
    import secrets

    return secrets.token_hex(32)


def segment_key(run_key: str, k: int) -> bytes:
    """Segment k's key, derived from the run key: a controller given it learns nothing of the
    other segments' keys."""
    return hmac.new(bytes.fromhex(run_key), f"soft-arm segment {int(k)}".encode(),
                    hashlib.sha256).digest()


def tag(key: bytes, stamp_ns: int, names: Sequence[str], values: bytes) -> str:
    """``hmac-sha256:<hex>`` over the stamp (int64 ns), the names and the value bytes."""
    return tag_bytes(key, stamp_ns, "\n".join(names).encode(), values)


def tag_bytes(key: bytes, stamp_ns: int, names_bytes: bytes, values: bytes) -> str:
    """``tag`` with the names already joined by newlines and encoded (a node's constant)."""
    return tag_parts(key, stamp_ns, names_bytes, (bytes(values),))


def tag_parts(key: bytes, stamp_ns: int, names_bytes: bytes, parts) -> str:
    """``tag_bytes`` over the concatenation of ``parts`` (buffers: bytes, memoryviews or
    C-contiguous arrays), taken as they are, without a copy (the hot path's own values)."""
    mac = hmac.new(key, struct.pack("<q", int(stamp_ns)), hashlib.sha256)
    mac.update(names_bytes)
    for part in parts:
        mac.update(part)
    return PREFIX + mac.hexdigest()


def matches(expected: str, text: object) -> bool:
    """Whether ``text`` equals the tag ``expected``, in constant time; False, never an exception,
    for anything that is not that tag: another type, non-ASCII or unpaired-surrogate text
    (``hmac.compare_digest`` raises TypeError on non-ASCII str, so both sides are compared as
    bytes)."""
    if not isinstance(text, str) or len(text) != len(expected):
        return False
    try:
        received = text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return hmac.compare_digest(expected.encode("ascii"), received)


def verify(key: bytes, stamp_ns: int, names: Sequence[str], values: bytes, text: object) -> bool:
    """Whether ``text`` is the tag of this message under ``key`` (constant-time compare). Never
    raises: names that are not text, a stamp out of int64 range, or a malformed ``text`` verify
    as False."""
    try:
        expected = tag(key, stamp_ns, names, values)
    except (TypeError, ValueError, OverflowError, struct.error, UnicodeEncodeError):
        return False
    return matches(expected, text)


def verify_parts(key: bytes, stamp_ns: int, names_bytes: bytes, parts, text: object) -> bool:
    """``verify`` with the names already joined and encoded and the values as ``tag_parts``
    takes them (buffers, not copied). Never raises."""
    try:
        expected = tag_parts(key, stamp_ns, names_bytes, parts)
    except (TypeError, ValueError, OverflowError, struct.error, BufferError):
        return False
    return matches(expected, text)


def reference_tag(key: bytes, times_ns, names: Sequence[str], strain, rate=None,
                  accel=None) -> str:
    """The tag of one segment's reference window (the reference node's, keyed like the
    segment's commands): over the sample times (int64 ns), the names and the float64 values
    (strain, rate and accel (T, n, 6); rate / accel None when absent)."""
    import numpy as np

    parts = [np.ascontiguousarray(times_ns, dtype="<i8").tobytes()]
    for values in (strain, rate, accel):
        parts.append(b"" if values is None else
                     np.ascontiguousarray(values, dtype="<f8").tobytes())
        parts.append(b"|")
    return tag(key, int(np.asarray(times_ns).reshape(-1)[0]), names, b"".join(parts))


def verify_reference(key: bytes, times_ns, names: Sequence[str], strain, rate, accel,
                     text: object) -> bool:
    """Whether ``text`` is ``reference_tag`` of this window under ``key``. Never raises."""
    try:
        expected = reference_tag(key, times_ns, names, strain, rate, accel)
    except (TypeError, ValueError, OverflowError, IndexError, struct.error, UnicodeEncodeError):
        return False
    return matches(expected, text)


# ---- the run's documents: <ns>/scenario, <ns>/description, the driver's /diagnostics ----------
# Latched descriptions and diagnostics decide how a bag is scored (soft_arm.report), so a
# stranger's (another run's, a rogue's) must not reach the bag: the run key signs them, under a
# key of their own (a segment key signs nothing here), and the recorder records only those that
# verify.
AUTH_FIELD = "auth"  #: the JSON documents' tag field


def document_key(run_key: str) -> bytes:
    """The key of the run's documents, derived from the run key (hex)."""
    return hmac.new(bytes.fromhex(run_key), b"soft-arm documents", hashlib.sha256).digest()


def _canonical(document: dict) -> bytes:
    import json

    body = {k: v for k, v in document.items() if k != AUTH_FIELD}
    return json.dumps(body, sort_keys=True, separators=(",", ":")).encode()


def sign_json(key: bytes, topic: str, document: dict) -> str:
    """The JSON text of ``document`` with its tag (over the topic and the canonical JSON) in
    AUTH_FIELD."""
    import json

    signed = dict(document)
    signed[AUTH_FIELD] = tag_bytes(key, 0, topic.encode(), _canonical(document))
    return json.dumps(signed)


def verify_json(key: bytes, topic: str, text: str) -> bool:
    """Whether ``text`` is a JSON object signed for ``topic`` under ``key``."""
    import json

    try:
        document = json.loads(text)
        if not isinstance(document, dict):
            return False
        expected = tag_bytes(key, 0, topic.encode(), _canonical(document))
    except (ValueError, TypeError, RecursionError, UnicodeEncodeError):
        return False  # not JSON, nested past the parser's depth, or unencodable text
    return matches(expected, document.get(AUTH_FIELD))


def diagnostics_tag(key: bytes, stamp_ns: int, statuses) -> str:
    """The tag of a diagnostics message: over its stamp (int64 ns) and every status as
    (level int, name, message, hardware_id, ((key, value), ...))."""
    lines = []
    for level, name, message, hardware_id, values in statuses:
        pairs = "\x1f".join(f"{k}\x1e{v}" for k, v in values)
        lines.append(f"{int(level)}\x1d{name}\x1d{message}\x1d{hardware_id}\x1d{pairs}")
    return tag_bytes(key, stamp_ns, b"diagnostics", "\x1c".join(lines).encode())


def verify_diagnostics(key: bytes, stamp_ns: int, statuses, text: object) -> bool:
    """Whether ``text`` is ``diagnostics_tag`` of these statuses under ``key``. Never raises."""
    try:
        expected = diagnostics_tag(key, stamp_ns, statuses)
    except (TypeError, ValueError, OverflowError, struct.error, UnicodeEncodeError):
        return False
    return matches(expected, text)
