"""ROS 2 message types as a bag needs them: the schema text, the RIHS01 type hash, the Python
class and the exact CDR bytes of a message.

Schemas: the ``.msg`` text of the type, then for each (recursive) dependency a line of 80 ``=``,
``MSG: pkg/msg/Type`` and its text, from the installed message packages' ``share/<pkg>/msg``.

Type hashes: rosidl generates a ``share/<pkg>/msg/<Type>.json`` beside each ``.msg`` at build
time, holding the type description and its RIHS01 hash (REP 2011). The generated type support
announces that same hash to the middleware, so it is the hash a publisher of the type offers and
the one ``ros2 bag record`` stores (it learns it from the publishers it discovers).
"""
from __future__ import annotations

import importlib
import importlib.util
import json
import os
import re
import sys
from functools import lru_cache
from pathlib import Path
from typing import Any

SEPARATOR = "=" * 80


class BagError(RuntimeError):
    """A bag directory or file that cannot be written, read or repaired; the message says why."""


_PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring", "time", "duration",
}


def _split_type(type_str: str) -> tuple[str, str]:
    """'pkg/msg/Type' or 'pkg/Type' -> (pkg, Type)."""
    parts = type_str.strip("/").split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise BagError(f"not a ROS 2 message type name: {type_str!r} (expected 'pkg/msg/Type')")


def _share_dirs(pkg: str) -> list[Path]:
    dirs: list[Path] = []
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / "share" / pkg)
    dirs.append(Path(sys.prefix) / "share" / pkg)
    try:
        spec = importlib.util.find_spec(pkg)
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.origin:
        # <prefix>/lib/python3.X/site-packages/<pkg>/__init__.py -> <prefix>/share/<pkg>
        dirs.append(Path(spec.origin).resolve().parents[4] / "share" / pkg)
    return dirs


def _msg_file(pkg: str, name: str, suffix: str = ".msg") -> Path:
    for d in _share_dirs(pkg):
        p = d / "msg" / (name + suffix)
        if p.is_file():
            return p
    raise BagError(
        f"no {name}{suffix} for {pkg}/msg/{name} in {[str(d / 'msg') for d in _share_dirs(pkg)]}"
    )


def _field_dependencies(pkg: str, text: str) -> list[str]:
    deps: list[str] = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        ftype = line.split()[0]
        base = re.sub(r"\[.*\]$", "", ftype)
        base = re.sub(r"<=\d+$", "", base)
        if base in _PRIMITIVES:
            continue
        if base == "Header":
            deps.append("std_msgs/msg/Header")
        elif "/" in base:
            dpkg, dname = _split_type(base)
            deps.append(f"{dpkg}/msg/{dname}")
        else:
            deps.append(f"{pkg}/msg/{base}")
    return deps


@lru_cache(maxsize=None)
def message_definition(type_str: str) -> str:
    """The ros2msg schema text of ``pkg/msg/Type``: its .msg text, then each dependency (depth
    first, each once) after a line of 80 '=' and 'MSG: pkg/msg/Type'. Raises BagError."""
    pkg, name = _split_type(type_str)
    root = f"{pkg}/msg/{name}"
    texts: dict[str, str] = {}

    def visit(t: str) -> None:
        if t in texts:
            return
        p, n = _split_type(t)
        text = _msg_file(p, n).read_text()
        texts[t] = text
        for dep in _field_dependencies(p, text):
            visit(dep)

    visit(root)
    parts = [texts.pop(root).rstrip("\n")]
    for t, text in texts.items():
        parts.append(f"{SEPARATOR}\nMSG: {t}\n{text.rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


@lru_cache(maxsize=None)
def type_description_hash(type_str: str) -> str:
    """The RIHS01 hash of ``pkg/msg/Type`` ('RIHS01_' and 64 hex digits) from the package's
    generated .json; '' when the type is not installed with one, which is what rosbag2 records
    for a type whose hash it does not know."""
    try:
        pkg, name = _split_type(type_str)
        data = json.loads(_msg_file(pkg, name, ".json").read_text())
        for entry in data.get("type_hashes", []):
            if entry.get("type_name") == f"{pkg}/msg/{name}":
                return str(entry["hash_string"])
    except (BagError, OSError, ValueError, KeyError, AttributeError, TypeError):
        pass
    return ""


def message_class(type_str: str) -> type:
    """The Python message class of ``pkg/msg/Type`` (imports ``pkg.msg``)."""
    pkg, name = _split_type(type_str)
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError) as exc:
        raise BagError(f"message type {type_str!r} is not installed: {exc}") from None


def serialize_exact(msg: Any) -> bytes:
    """CDR bytes of a message, exactly as DDS carries them.

    rclpy's ``serialize_message`` returns rmw_fastrtps' *estimated* buffer size, which can exceed
    the payload by a few bytes of garbage (8 for an effort-less JointState); the ``rosbags``
    reader rejects more than 3. The exact end is the shortest prefix that still deserializes
    (deserialization is monotone in the prefix length), found by a galloping then binary search.
    """
    from rclpy.serialization import deserialize_message, serialize_message

    data = serialize_message(msg)
    cls = type(msg)

    def ok(k: int) -> bool:
        try:
            deserialize_message(data[:k], cls)
            return True
        except Exception:
            return False

    hi, step = len(data), 4
    lo = hi - step
    while lo > 4 and ok(lo):  # gallop down while still decodable
        hi, step = lo, step * 2
        lo = hi - step
    lo = max(lo, 4)
    while hi - lo > 1:  # invariant: ok(hi), not ok(lo) (or lo is the 4-byte header)
        mid = (lo + hi) // 2
        if ok(mid):
            hi = mid
        else:
            lo = mid
    return data[:hi]
