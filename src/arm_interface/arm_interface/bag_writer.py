"""rosbag2 bags (MCAP storage) written without rosbag2, and repaired after a crash.

A bag is a directory holding ``metadata.yaml`` (rosbag2 format version 9, storage ``mcap``) and
one ``<dir>_0.mcap`` file (profile ``ros2``, schemas ``ros2msg``, messages ``cdr``), as
``ros2 bag record -s mcap`` makes, with the records rosbag2's MCAP plugin keeps inside the file:
the ``rosbag2`` Metadata record and each channel's offered QoS and type hash (bag_rosbag2), so a
tool given the ``.mcap`` alone learns what rosbag2 would tell it. ``ros2 bag``, Foxglove and the
``rosbags`` package read it.

Crash safety: the writer closes the current chunk and flushes the file at least every
``flush_interval`` (0.25 s), so a recorder killed with SIGKILL loses at most that much. Chunks
close at 1 MiB otherwise: the MCAP writer keeps one chunk index per chunk in memory until the
summary is written, so small chunks would make a long recording's memory grow with its length.
``metadata.yaml`` is written at open time and refreshed every ``metadata_interval``, so a killed
bag is still recognisable. The ``rosbag2`` record is written when the file opens (no topics yet)
and when it closes, as rosbag2 does; a killed file holds only the first until ``repair_bag``
rewrites it into a complete one, with a record (and ``metadata.yaml``) for what it salvaged.

The schemas, type hashes and CDR bytes come from bag_types, reading from bag_reader; their public
names are importable from here as well.
"""
from __future__ import annotations

import dataclasses
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from mcap.records import Channel
from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
from mcap.writer import CompressionType, Writer

from arm_interface.bag_reader import BagMessage, _bag_file, _Scan, _scan, read_bag
from arm_interface.bag_rosbag2 import (
    METADATA_RECORD,
    QOS_KEY,
    ROSBAG2_VERSION,
    TYPE_HASH_KEY,
    Topic,
    bag_information,
    metadata_record,
    offered_qos,
    parse_qos,
    qos_text,
    write_metadata_yaml,
)
from arm_interface.bag_types import (
    SEPARATOR,
    BagError,
    _split_type,
    message_class,
    message_definition,
    serialize_exact,
    type_description_hash,
)

__all__ = [
    "BagError", "BagMessage", "BagWriter", "LIBRARY", "ROSBAG2_VERSION", "RepairReport",
    "SEPARATOR", "message_class", "message_definition", "offered_qos", "read_bag", "repair_bag",
    "repair_main", "serialize_exact", "type_description_hash",
]

LIBRARY = "soft-arm bag_writer"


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
        self._writer = Writer(self._file, chunk_size=int(chunk_size),
                              compression=CompressionType.NONE)
        self._writer.start(profile=Profile.ROS2, library=LIBRARY)
        self._writer.add_metadata(*metadata_record(bag_information(self.mcap_name, [], None, None)))
        self._file.flush()
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, Topic] = {}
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
    def add_topic(self, name: str, type_str: str, offered_qos_profiles: list[dict] | str = "",
                  type_hash: str | None = None) -> int:
        """Register a topic (idempotent for the same type); returns its MCAP channel id.

        ``offered_qos_profiles``: the publishers' QoS (``offered_qos``); ``type_hash``: the RIHS01
        hash the publishers announce, when known (the graph's endpoint info); by default the
        installed type's, which is the same as long as both sides run the same interfaces.
        """
        pkg, tname = _split_type(type_str)
        type_str = f"{pkg}/msg/{tname}"
        qos = parse_qos(offered_qos_profiles) if isinstance(offered_qos_profiles, str) \
            else list(offered_qos_profiles or [])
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
            topic = Topic(name, type_str, 0, qos,
                          type_description_hash(type_str) if type_hash is None else type_hash)
            topic.channel_id = self._writer.register_channel(
                topic=name, message_encoding=MessageEncoding.CDR, schema_id=schema_id,
                metadata=topic.channel_metadata(),
            )
            self._topics[name] = topic
            self._dirty = True
            return topic.channel_id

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
    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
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
            self._start_ns = log_time_ns if self._start_ns is None else \
                min(self._start_ns, log_time_ns)
            self._end_ns = log_time_ns if self._end_ns is None else max(self._end_ns, log_time_ns)
            self._dirty = True
            self._maybe_flush_locked(time.monotonic())

    def write_message(self, topic: str, msg: Any, log_time_ns: int,
                      publish_time_ns: int | None = None) -> None:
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

    def _information(self, flushed: bool) -> dict[str, Any]:
        """The bag's metadata: of what is on disk (flushed), or of everything written."""
        if flushed:
            topics = [dataclasses.replace(t, count=self._flushed_counts.get(t.name, 0))
                      for t in self._topics.values()]
            start, end = self._flushed_span
        else:
            topics, (start, end) = list(self._topics.values()), (self._start_ns, self._end_ns)
        return bag_information(self.mcap_name, topics, start, end)

    def _write_metadata_locked(self, flushed: bool) -> None:
        write_metadata_yaml(self.path, self._information(flushed))

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"bag {self.path} is closed")

    # -- closing --------------------------------------------------------------------------------
    def close(self) -> None:
        """Finish the MCAP file (the closing ``rosbag2`` record, summary, footer) and write the
        final metadata.yaml with the same metadata. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            info = self._information(flushed=False)
            try:
                self._writer.add_metadata(*metadata_record(info))
                self._writer.finish()
            finally:
                self._file.close()
                write_metadata_yaml(self.path, info)

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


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


def _copy_channel(writer: Writer, ch: Channel, scan: _Scan, schema_ids: dict[int, int]) -> Topic:
    """Register ``ch`` (and its schema, once) in the repaired file; its topic, no messages yet.

    A channel written before the rosbag2 keys were filled gets them now: the QoS it named (none
    is ``[]``) and the installed type's hash."""
    sc = scan.schemas[ch.schema_id]
    if sc.id not in schema_ids:
        schema_ids[sc.id] = writer.register_schema(sc.name, sc.encoding, sc.data)
    topic = Topic(ch.topic, sc.name, 0, parse_qos(ch.metadata.get(QOS_KEY, "")),
                  ch.metadata.get(TYPE_HASH_KEY, type_description_hash(sc.name)))
    metadata = dict(ch.metadata)
    if not metadata.get(QOS_KEY):
        metadata[QOS_KEY] = qos_text(topic.qos)
    metadata.setdefault(TYPE_HASH_KEY, topic.type_hash)
    topic.channel_id = writer.register_channel(ch.topic, ch.message_encoding, schema_ids[sc.id],
                                               metadata)
    return topic


def _write_repaired(mcap_file: Path, tmp: Path, scan: _Scan, topics: dict[int, Topic]
                    ) -> tuple[dict[str, Any], tuple[int | None, int | None]]:
    """Copy every readable message of ``mcap_file`` into a new complete MCAP file ``tmp``;
    fills ``topics`` (channel id -> counts); returns the repaired file's rosbag2 metadata and
    its (first, last) log times (ns)."""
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
                t = topics[m.channel_id] = _copy_channel(writer, ch, scan, schema_ids)
            writer.add_message(t.channel_id, m.log_time, m.data, m.publish_time, m.sequence)
            t.count += 1
            start = m.log_time if start is None else min(start, m.log_time)
            end = m.log_time if end is None else max(end, m.log_time)
        for ch in scan.channels.values():  # topics that were registered but stayed silent
            if ch.id not in topics and ch.schema_id in scan.schemas:
                topics[ch.id] = _copy_channel(writer, ch, scan, schema_ids)
        # the input's rosbag2 records described a file that is gone (the open-time one, or one
        # of the whole input): the repaired file gets one for what it holds; others pass through
        for record in scan.metadata:
            if record.name != METADATA_RECORD:
                writer.add_metadata(record.name, record.metadata)
        info = bag_information(mcap_file.name, topics.values(), start, end)
        writer.add_metadata(*metadata_record(info))
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
    return info, (start, end)


def repair_bag(path: str | os.PathLike) -> RepairReport:
    """Rewrite a bag's ``.mcap`` with every readable message and regenerate ``metadata.yaml``.

    Reads the file with mcap's non-seeking stream reader, which needs no summary or footer, and
    stops at a torn tail. Raises BagError for a directory that is not a bag.
    """
    bag_dir, mcap_file = _bag_file(path)
    scan = _Scan()
    tmp = mcap_file.with_name(mcap_file.name + ".repair")
    topics: dict[int, Topic] = {}
    try:
        info, span = _write_repaired(mcap_file, tmp, scan, topics)
    except OSError as exc:  # a full disk, a read-only directory: the bag stays as it was
        tmp.unlink(missing_ok=True)
        raise BagError(f"cannot write the repaired copy {tmp}: {exc.strerror or exc};"
                       f" {mcap_file.name} is unchanged") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, mcap_file)
    try:
        write_metadata_yaml(bag_dir, info)
    except OSError as exc:
        (bag_dir / "metadata.yaml.tmp").unlink(missing_ok=True)
        raise BagError(f"repaired {mcap_file.name} but cannot write {bag_dir / 'metadata.yaml'}:"
                       f" {exc.strerror or exc}; run repair-bag again with room on the disk") \
            from None
    start, end = span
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

    parser = argparse.ArgumentParser(prog="soft-arm repair-bag",
                                     description=repair_bag.__doc__.split("\n")[0])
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
