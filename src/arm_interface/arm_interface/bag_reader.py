"""Reading a bag back: its ``.mcap`` file found from the directory, every record readable from the
start of the file (a file cut off by a crash included), and the messages deserialized.

The stream reader needs no summary or footer, so the same scan serves reading a complete bag and
salvaging a cut-off one (``bag_writer.repair_bag``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, NamedTuple, Sequence

import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from arm_interface.bag_types import BagError, message_class
from arm_interface.config import parse_yaml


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
    metadata: list[Metadata] = field(default_factory=list)  #: Metadata records, in file order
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
                elif isinstance(record, Metadata):
                    scan.metadata.append(record)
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
        yield BagMessage(topic, type_str, m.log_time, m.publish_time,
                         deserialize_message(m.data, cls))
    if not scan.complete and not allow_truncated:
        raise BagError(
            f"{mcap_file} is cut off after {scan.messages_read} messages"
            f" ({scan.error or 'no footer'}); run `soft-arm repair-bag {Path(path)}`"
        )
