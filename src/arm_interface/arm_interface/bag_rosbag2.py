"""What rosbag2 (Jazzy, storage ``mcap``, metadata version 9) records about a bag, in its form.

rosbag2 keeps the bag's metadata in three places, and a tool may read any one of them:

- ``metadata.yaml`` beside the ``.mcap``: the metadata under ``rosbag2_bagfile_information``;
- in the ``.mcap``, a Metadata record named ``rosbag2`` whose only key, ``serialized_metadata``,
  holds the same metadata as YAML (without the outer key), so the file alone still says what it
  holds. rosbag2 writes one record when the file opens (no topics, no messages yet) and one when
  it closes; a reader takes the last. ``ros_distro`` is a field of that YAML: the separate
  ``ROS_DISTRO`` key of earlier plugins is still read by Jazzy but no longer written;
- per MCAP channel, the metadata ``offered_qos_profiles`` (the topic's offered QoS list as YAML,
  version 9 form, ``[]`` when none) and ``topic_type_hash`` (the type's RIHS01 hash, ``''`` when
  unknown).

The three are made here from one description of the topics, so they cannot disagree.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import yaml

ROSBAG2_VERSION = 9
ROS_DISTRO = "jazzy"
STORAGE = "mcap"
METADATA_RECORD = "rosbag2"  #: the name of rosbag2's Metadata record in the .mcap
SERIALIZED_METADATA = "serialized_metadata"  #: its key
QOS_KEY = "offered_qos_profiles"  #: channel metadata keys
TYPE_HASH_KEY = "topic_type_hash"

# Jazzy's rmw reports an unbounded deadline, lifespan or lease as RMW_DURATION_INFINITE, so that
# is what a bag recorded from live publishers holds (the Foxy-era Fast DDS value {2147483647,
# 4294967295} is only translated to it when a bag is read)
_INFINITE = {"sec": 9223372036, "nsec": 854775807}

# rosbag2's starting time of a bag (or file) without messages: the largest time point, where it
# starts looking for the earliest message; readers go by message_count then
NO_START_NS = 2**63 - 1

# libyaml's emitter and parser when PyYAML has them: the same text in a third of the time, and
# the recorder rewrites metadata.yaml every second of a run
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def offered_qos(reliability: str, durability: str, history: str = "keep_last",
                depth: int = 10) -> list[dict]:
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


def qos_text(profiles: Iterable[dict]) -> str:
    """The ``offered_qos_profiles`` channel metadata: the profile list as YAML."""
    return yaml.dump(list(profiles), Dumper=_DUMPER, sort_keys=False)


def parse_qos(text: str) -> list[dict]:
    """The profile list of an ``offered_qos_profiles`` text; [] for none or an unreadable one
    (a bag written before the key was filled, or by a tool that leaves it empty)."""
    try:
        profiles = yaml.load(text, Loader=_LOADER) if text else []
    except yaml.YAMLError:
        return []
    return [p for p in profiles if isinstance(p, dict)] if isinstance(profiles, list) else []


@dataclass
class Topic:
    """One recorded topic as rosbag2 describes it; ``count``: its messages in the file."""

    name: str
    type: str  #: pkg/msg/Type
    channel_id: int
    qos: list[dict] = field(default_factory=list)
    type_hash: str = ""  #: RIHS01_..., '' when unknown
    count: int = 0

    def channel_metadata(self) -> dict[str, str]:
        """The MCAP channel metadata rosbag2's plugin writes for this topic."""
        return {QOS_KEY: qos_text(self.qos), TYPE_HASH_KEY: self.type_hash}


def bag_information(mcap_name: str, topics: Iterable[Topic], start_ns: int | None,
                    end_ns: int | None) -> dict[str, Any]:
    """The bag's metadata (rosbag2's fields, in its order) for one file holding ``topics``;
    start/end: the first and last log time (ns), None without messages (NO_START_NS then)."""
    topics = list(topics)
    count = sum(t.count for t in topics)
    has_span = start_ns is not None and end_ns is not None and count > 0
    start = int(start_ns) if has_span else NO_START_NS
    duration = int(end_ns - start_ns) if has_span else 0
    return {
        "version": ROSBAG2_VERSION,
        "storage_identifier": STORAGE,
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.type,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": list(t.qos),
                    "type_description_hash": t.type_hash,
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
        "ros_distro": ROS_DISTRO,
    }


def metadata_record(info: dict[str, Any]) -> tuple[str, dict[str, str]]:
    """(name, data) of the ``rosbag2`` MCAP Metadata record describing ``info``."""
    return METADATA_RECORD, {SERIALIZED_METADATA: yaml.dump(info, Dumper=_DUMPER, sort_keys=False)}


def write_metadata_yaml(bag_dir: Path, info: dict[str, Any]) -> None:
    """Replace ``bag_dir/metadata.yaml`` at once (a reader never sees half a file)."""
    text = yaml.dump({"rosbag2_bagfile_information": info}, Dumper=_DUMPER, sort_keys=False)
    tmp = bag_dir / "metadata.yaml.tmp"
    tmp.write_text(text)
    os.replace(tmp, bag_dir / "metadata.yaml")
