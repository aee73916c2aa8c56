"""rosbag2 bags (MCAP storage) written without rosbag2, repaired after a crash, and read back.

A bag is a directory holding ``metadata.yaml`` (rosbag2 format version 9, storage ``mcap``) and
one ``<dir>_0.mcap`` file (profile ``ros2``, schemas ``ros2msg``, messages ``cdr``), as
``ros2 bag record -s mcap`` makes. ``ros2 bag``, Foxglove and the ``rosbags`` package read it.

Crash safety: the writer closes the current chunk and flushes the file at least every
``flush_interval`` (0.25 s), so a recorder killed with SIGKILL loses at most that much. Chunks
close at 1 MiB otherwise: the MCAP writer keeps one chunk index per chunk in memory until the
summary is written, so small chunks made a long recording grow by about 0.9 MB per 1000 lockstep
steps (64 KiB chunks). ``metadata.yaml`` is written at open time and refreshed every
``metadata_interval``, so a killed bag is still recognisable. ``repair_bag`` rewrites a cut-off ``.mcap`` (no summary,
truncated tail) into a complete one and regenerates ``metadata.yaml``.

Schemas: the ``.msg`` text of the type, then for each (recursive) dependency a line of 80 ``=``,
``MSG: pkg/msg/Type`` and its text, from the installed message packages' ``share/<pkg>/msg``.
"""
from __future__ import annotations

import importlib
import importlib.util
import json
import os
import re
import sys
import threading
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable, Iterator, NamedTuple, Sequence

import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
from mcap.writer import CompressionType, Writer

from arm_interface.config import parse_yaml

ROSBAG2_VERSION = 9
LIBRARY = "soft-arm bag_writer"
SEPARATOR = "=" * 80


class BagError(RuntimeError):
    """A bag directory or file that cannot be written, read or repaired; the message says why."""


# ---- message definitions ----------------------------------------------------------------------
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
    """RIHS01 type hash from the package's generated .json, or '' when not available."""
    pkg, name = _split_type(type_str)
    try:
        data = json.loads(_msg_file(pkg, name, ".json").read_text())
        for entry in data.get("type_hashes", []):
            if entry.get("type_name") == f"{pkg}/msg/{name}":
                return str(entry["hash_string"])
    except (BagError, OSError, ValueError, KeyError):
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


# ---- QoS in metadata (rosbag2 v9 form) --------------------------------------------------------
_INFINITE = {"sec": 2147483647, "nsec": 4294967295}


def offered_qos(reliability: str, durability: str, history: str = "keep_last", depth: int = 10) -> list[dict]:
    """One offered QoS profile in rosbag2 v9 metadata form (``ros2 bag play`` replays with it)."""
    return [{
        "history": history,
        "depth": int(depth),
        "reliability": reliability,
        "durability": durability,
        "deadline": dict(_INFINITE),
        "lifespan": dict(_INFINITE),
        "liveliness": "automatic",
        "liveliness_lease_duration": dict(_INFINITE),
        "avoid_ros_namespace_conventions": False,
    }]


# ---- metadata.yaml ----------------------------------------------------------------------------
@dataclass
class _Topic:
    name: str
    type: str
    channel_id: int
    qos: list[dict] | str = ""
    count: int = 0


def _write_metadata(bag_dir: Path, mcap_name: str, topics: Iterable[_Topic], start_ns: int | None,
                    end_ns: int | None) -> None:
    topics = list(topics)
    count = sum(t.count for t in topics)
    start = int(start_ns) if start_ns is not None and count else 0
    duration = int(end_ns - start_ns) if start_ns is not None and end_ns is not None and count else 0
    info = {
        "version": ROSBAG2_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.type,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": t.qos,
                    "type_description_hash": type_description_hash(t.type),
                },
                "message_count": t.count,
            }
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [mcap_name],
        "files": [{
            "path": mcap_name,
            "starting_time": {"nanoseconds_since_epoch": start},
            "duration": {"nanoseconds": duration},
            "message_count": count,
        }],
        "custom_data": None,
        "ros_distro": "jazzy",
    }
    # libyaml's dumper when PyYAML has it (the same text, a third of the time: the recorder
    # rewrites this every second of a run)
    text = yaml.dump({"rosbag2_bagfile_information": info}, sort_keys=False,
                     Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper))
    tmp = bag_dir / "metadata.yaml.tmp"
    tmp.write_text(text)
    os.replace(tmp, bag_dir / "metadata.yaml")


def _mcap_name(bag_dir: Path) -> str:
    return f"{bag_dir.name}_0.mcap"


# ---- writer -----------------------------------------------------------------------------------
class BagWriter:
    """Writes a rosbag2 (MCAP) bag directory from serialized CDR messages.

    ``BagWriter(path).add_topic(name, type_str)``, ``.write(topic, cdr_bytes, log_time_ns,
    publish_time_ns)``, ``.close()``. Thread-safe (one lock). ``maybe_flush()`` is called by
    ``write`` and should also be called from a timer so a quiet bag still reaches the disk.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        chunk_size: int = 1024 * 1024,
        flush_interval: float = 0.25,
        metadata_interval: float = 1.0,
    ) -> None:
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(f"bag output {self.path} already exists and is not an empty directory")
        self.path.mkdir(parents=True, exist_ok=True)
        self.mcap_name = _mcap_name(self.path)
        self.flush_interval = float(flush_interval)
        self.metadata_interval = float(metadata_interval)
        self._lock = threading.Lock()
        # buffered (mcap writes records piecewise); flushed explicitly in maybe_flush()
        self._file = open(self.path / self.mcap_name, "wb", buffering=1 << 16)
        self._writer = Writer(self._file, chunk_size=int(chunk_size), compression=CompressionType.NONE)
        self._writer.start(profile=Profile.ROS2, library=LIBRARY)
        self._file.flush()
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._flushed_counts: dict[str, int] = {}
        self._flushed_span: tuple[int | None, int | None] = (None, None)
        self._last_flush = time.monotonic()
        self._last_metadata = self._last_flush
        self._closed = False
        self._dirty = False
        self._write_metadata_locked(flushed=True)

    # -- topics ---------------------------------------------------------------------------------
    def add_topic(self, name: str, type_str: str, offered_qos_profiles: list[dict] | str = "") -> int:
        """Register a topic (idempotent for the same type); returns its MCAP channel id."""
        pkg, tname = _split_type(type_str)
        type_str = f"{pkg}/msg/{tname}"
        with self._lock:
            self._check_open()
            topic = self._topics.get(name)
            if topic is not None:
                if topic.type != type_str:
                    raise BagError(f"topic {name} already recorded as {topic.type}, not {type_str}")
                return topic.channel_id
            schema_id = self._schemas.get(type_str)
            if schema_id is None:
                schema_id = self._writer.register_schema(
                    name=type_str, encoding=SchemaEncoding.ROS2,
                    data=message_definition(type_str).encode(),
                )
                self._schemas[type_str] = schema_id
            qos_text = yaml.safe_dump(offered_qos_profiles, sort_keys=False) if offered_qos_profiles else ""
            channel_id = self._writer.register_channel(
                topic=name, message_encoding=MessageEncoding.CDR, schema_id=schema_id,
                metadata={"offered_qos_profiles": qos_text},
            )
            self._topics[name] = _Topic(name, type_str, channel_id, offered_qos_profiles)
            self._dirty = True
            return channel_id

    @property
    def topics(self) -> dict[str, str]:
        """Registered topic -> type."""
        return {t.name: t.type for t in self._topics.values()}

    @property
    def message_counts(self) -> dict[str, int]:
        return {t.name: t.count for t in self._topics.values()}

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self._topics.values())

    # -- messages -------------------------------------------------------------------------------
    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one serialized (CDR) message; log_time_ns: receive time, ns since the epoch."""
        with self._lock:
            self._check_open()
            t = self._topics.get(topic)
            if t is None:
                raise BagError(f"topic {topic} was not added to the bag")
            log_time_ns = int(log_time_ns)
            self._writer.add_message(
                channel_id=t.channel_id, log_time=log_time_ns,
                data=data if isinstance(data, bytes) else bytes(data),
                publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                sequence=t.count,
            )
            t.count += 1
            self._start_ns = log_time_ns if self._start_ns is None else min(self._start_ns, log_time_ns)
            self._end_ns = log_time_ns if self._end_ns is None else max(self._end_ns, log_time_ns)
            self._dirty = True
            self._maybe_flush_locked(time.monotonic())

    def write_message(self, topic: str, msg: Any, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Serialize a ROS message (``serialize_exact``) and append it."""
        self.write(topic, serialize_exact(msg), log_time_ns, publish_time_ns)

    def maybe_flush(self) -> None:
        """Flush if flush_interval has passed since the last flush (cheap otherwise)."""
        with self._lock:
            if not self._closed:
                self._maybe_flush_locked(time.monotonic())

    def flush(self) -> None:
        """Close the current chunk, write it and flush the file; refresh metadata.yaml."""
        with self._lock:
            if not self._closed:
                self._flush_locked(time.monotonic())
                self._write_metadata_locked(flushed=True)

    def _maybe_flush_locked(self, now: float) -> None:
        if now - self._last_flush >= self.flush_interval and self._dirty:
            self._flush_locked(now)
        if now - self._last_metadata >= self.metadata_interval:
            self._write_metadata_locked(flushed=True)
            self._last_metadata = now

    def _flush_locked(self, now: float) -> None:
        self._writer.flush()
        self._dirty = False
        self._last_flush = now
        self._flushed_counts = {name: t.count for name, t in self._topics.items()}
        self._flushed_span = (self._start_ns, self._end_ns)

    def _write_metadata_locked(self, flushed: bool) -> None:
        if flushed:
            topics = [
                _Topic(t.name, t.type, t.channel_id, t.qos, self._flushed_counts.get(t.name, 0))
                for t in self._topics.values()
            ]
            start, end = self._flushed_span
        else:
            topics, (start, end) = list(self._topics.values()), (self._start_ns, self._end_ns)
        _write_metadata(self.path, self.mcap_name, topics, start, end)

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"bag {self.path} is closed")

    # -- closing --------------------------------------------------------------------------------
    def close(self) -> None:
        """Finish the MCAP file (summary, footer) and write the final metadata.yaml. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.finish()
            finally:
                self._file.close()
                self._write_metadata_locked(flushed=False)

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---- reading ----------------------------------------------------------------------------------
def _bag_file(path: str | os.PathLike) -> tuple[Path, Path]:
    """(bag dir, its .mcap file); a path to the .mcap itself is accepted. Raises BagError."""
    p = Path(path)
    if p.is_file() and p.suffix == ".mcap":
        return p.parent, p
    if not p.is_dir():
        raise BagError(f"{p} is not a bag directory (no such directory)")
    meta = p / "metadata.yaml"
    if meta.is_file():
        try:
            info = parse_yaml(meta.read_text())["rosbag2_bagfile_information"]
            files = [p / Path(f).name for f in info["relative_file_paths"]]
            files = [f for f in files if f.suffix == ".mcap" and f.is_file()]
            if len(files) == 1:
                return p, files[0]
        except (yaml.YAMLError, KeyError, TypeError):
            pass
    files = sorted(p.glob("*.mcap"))
    if len(files) == 1:
        return p, files[0]
    if not files:
        raise BagError(f"{p} is not a bag directory: it holds no .mcap file")
    raise BagError(f"{p} holds several .mcap files {[f.name for f in files]}; expected one")


@dataclass
class _Scan:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    complete: bool = False  #: a footer was reached
    error: str = ""  #: why reading stopped early
    messages_read: int = 0


def _scan(mcap_file: Path, scan: _Scan) -> Iterator[Message]:
    """Every record readable from the start of an MCAP file, stopping at a cut-off tail."""
    with open(mcap_file, "rb") as f:
        head = f.read(8)
        if head[:5] != b"\x89MCAP":
            raise BagError(f"{mcap_file} is not an MCAP file (bad magic {head!r})")
        f.seek(0)
        reader = StreamReader(f, validate_crcs=True, record_size_limit=1 << 30)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    scan.schemas[record.id] = record
                elif isinstance(record, Channel):
                    scan.channels[record.id] = record
                elif isinstance(record, Message):
                    scan.messages_read += 1
                    yield record
                elif isinstance(record, Footer):
                    scan.complete = True
        except (McapError, Exception) as exc:  # EndOfFile, struct.error, CRC errors on a torn tail
            scan.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


class BagMessage(NamedTuple):
    topic: str
    type: str  #: pkg/msg/Type
    log_time_ns: int  #: when the recorder received it
    publish_time_ns: int  #: source timestamp when known, else the receive time
    msg: Any  #: the deserialized message (header stamps inside)


def read_bag(path: str | os.PathLike, topics: Sequence[str] | None = None, *,
             allow_truncated: bool = False) -> Iterator[BagMessage]:
    """Yield every message of a bag in file order (receive order) as BagMessage.

    Deserializes with rclpy's ``deserialize_message``. A bag cut off by a crash raises BagError
    at the cut unless ``allow_truncated`` (then it yields what is readable; see ``repair_bag``).
    """
    from rclpy.serialization import deserialize_message

    _, mcap_file = _bag_file(path)
    wanted = None if topics is None else set(topics)
    scan = _Scan()
    classes: dict[int, tuple[str, str, type]] = {}
    for m in _scan(mcap_file, scan):
        info = classes.get(m.channel_id)
        if info is None:
            ch = scan.channels.get(m.channel_id)
            if ch is None:
                raise BagError(f"{mcap_file}: message on unknown channel {m.channel_id}")
            type_str = scan.schemas[ch.schema_id].name
            info = classes[m.channel_id] = (ch.topic, type_str, message_class(type_str))
        topic, type_str, cls = info
        if wanted is not None and topic not in wanted:
            continue
        yield BagMessage(topic, type_str, m.log_time, m.publish_time, deserialize_message(m.data, cls))
    if not scan.complete and not allow_truncated:
        raise BagError(
            f"{mcap_file} is cut off after {scan.messages_read} messages ({scan.error or 'no footer'});"
            f" run `soft-arm repair-bag {Path(path)}`"
        )


# ---- repair -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class RepairReport:
    path: Path
    messages: int  #: messages in the repaired bag
    topics: dict[str, int]  #: topic -> message count
    was_complete: bool  #: the file already had a footer (rewritten anyway)
    stop_reason: str  #: why reading stopped ('' when complete)
    start_ns: int
    end_ns: int

    def __str__(self) -> str:
        state = "complete" if self.was_complete else f"cut off ({self.stop_reason or 'no footer'})"
        return (f"{self.path}: {self.messages} messages on {len(self.topics)} topics recovered;"
                f" the input was {state}")


def _write_repaired(mcap_file: Path, tmp: Path, scan: _Scan,
                    topics: dict[int, _Topic]) -> tuple[int | None, int | None]:
    """Copy every readable message of ``mcap_file`` into a new complete MCAP file ``tmp``;
    fills ``topics`` (channel id -> counts); returns the (first, last) log times (ns)."""
    start = end = None
    with open(tmp, "wb") as out:
        writer = Writer(out, chunk_size=1 << 20, compression=CompressionType.NONE)
        writer.start(profile=Profile.ROS2, library=LIBRARY + " (repaired)")
        schema_ids: dict[int, int] = {}
        for m in _scan(mcap_file, scan):
            t = topics.get(m.channel_id)
            if t is None:
                ch = scan.channels.get(m.channel_id)
                if ch is None or ch.schema_id not in scan.schemas:
                    continue
                sc = scan.schemas[ch.schema_id]
                if sc.id not in schema_ids:
                    schema_ids[sc.id] = writer.register_schema(sc.name, sc.encoding, sc.data)
                cid = writer.register_channel(ch.topic, ch.message_encoding, schema_ids[sc.id], ch.metadata)
                qos_text = ch.metadata.get("offered_qos_profiles", "")
                qos = parse_yaml(qos_text) if qos_text else ""
                t = topics[m.channel_id] = _Topic(ch.topic, sc.name, cid, qos or "")
            writer.add_message(t.channel_id, m.log_time, m.data, m.publish_time, m.sequence)
            t.count += 1
            start = m.log_time if start is None else min(start, m.log_time)
            end = m.log_time if end is None else max(end, m.log_time)
        for ch in scan.channels.values():  # topics that were registered but stayed silent
            if ch.id not in topics and ch.schema_id in scan.schemas:
                sc = scan.schemas[ch.schema_id]
                if sc.id not in schema_ids:
                    schema_ids[sc.id] = writer.register_schema(sc.name, sc.encoding, sc.data)
                cid = writer.register_channel(ch.topic, ch.message_encoding, schema_ids[sc.id], ch.metadata)
                topics[ch.id] = _Topic(ch.topic, sc.name, cid, "")
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
    return start, end


def repair_bag(path: str | os.PathLike) -> RepairReport:
    """Rewrite a bag's ``.mcap`` with every readable message and regenerate ``metadata.yaml``.

    Reads the file with mcap's non-seeking stream reader, which needs no summary or footer, and
    stops at a torn tail. Raises BagError for a directory that is not a bag.
    """
    bag_dir, mcap_file = _bag_file(path)
    scan = _Scan()
    tmp = mcap_file.with_name(mcap_file.name + ".repair")
    topics: dict[int, _Topic] = {}
    try:
        start, end = _write_repaired(mcap_file, tmp, scan, topics)
    except OSError as exc:  # a full disk, a read-only directory: the bag stays as it was
        tmp.unlink(missing_ok=True)
        raise BagError(f"cannot write the repaired copy {tmp}: {exc.strerror or exc};"
                       f" {mcap_file.name} is unchanged") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, mcap_file)
    try:
        _write_metadata(bag_dir, mcap_file.name, topics.values(), start, end)
    except OSError as exc:
        (bag_dir / "metadata.yaml.tmp").unlink(missing_ok=True)
        raise BagError(f"repaired {mcap_file.name} but cannot write {bag_dir / 'metadata.yaml'}:"
                       f" {exc.strerror or exc}; run repair-bag again with room on the disk") \
            from None
    return RepairReport(
        path=bag_dir,
        messages=sum(t.count for t in topics.values()),
        topics={t.name: t.count for t in topics.values()},
        was_complete=scan.complete,
        stop_reason=scan.error,
        start_ns=start or 0,
        end_ns=end or 0,
    )


def repair_main(argv: Sequence[str] | None = None) -> int:
    """``soft-arm repair-bag DIR``: repair a bag cut off by a crash. Returns the exit status."""
    import argparse

    parser = argparse.ArgumentParser(prog="soft-arm repair-bag", description=repair_bag.__doc__.split("\n")[0])
    parser.add_argument("bag", help="bag directory (holding metadata.yaml and/or one .mcap file)")
    args = parser.parse_args(argv)
    try:
        report = repair_bag(args.bag)
    except BagError as exc:
        print(f"soft-arm repair-bag: error: {exc}", file=sys.stderr)
        return 2
    print(report)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(repair_main())
