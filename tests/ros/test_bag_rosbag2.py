"""The records rosbag2's MCAP storage plugin (Jazzy) keeps inside a bag, in ours (issue 22 item 3).

rosbag2 stores in the ``.mcap`` itself: a Metadata record named ``rosbag2`` whose only key,
``serialized_metadata``, is the bag's metadata as YAML (the fields of ``metadata.yaml`` without
its outer key; ``ros_distro`` among them), written when the file opens and again when it closes;
and per channel the metadata ``offered_qos_profiles`` (the QoS list as YAML) and
``topic_type_hash`` (the type's RIHS01 hash). Everything here is read back with the ``mcap``
package's own readers (the seeking one, through the summary's metadata index, and the stream
one), not with ours. The hashes are checked against published values, against a recomputation
from the type description, and against what the middleware announces for a live publisher.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import yaml

pytest.importorskip("rclpy")
pytest.importorskip("mcap")

#: RIHS01 hashes of Jazzy's interfaces, as published (they appear in Jazzy graphs and bags)
KNOWN_HASHES = {
    "std_msgs/msg/String":
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "std_msgs/msg/Header":
        "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
    "sensor_msgs/msg/JointState":
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    "rosgraph_msgs/msg/Clock":
        "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
}

#: rosbag2's BagMetadata fields as it serializes them (rosbag2_storage yaml.hpp), in its order
BAG_FIELDS = ["version", "storage_identifier", "duration", "starting_time", "message_count",
              "topics_with_message_count", "compression_format", "compression_mode",
              "relative_file_paths", "files", "custom_data", "ros_distro"]
TOPIC_FIELDS = ["name", "type", "serialization_format", "offered_qos_profiles",
                "type_description_hash"]
QOS_FIELDS = ["history", "depth", "reliability", "durability", "deadline", "lifespan",
              "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions"]
CHANNEL_KEYS = {"offered_qos_profiles", "topic_type_hash"}
T0 = 1_700_000_000 * 10**9


def _rosbag2_records(mcap_file: Path) -> list[dict]:
    """The parsed ``serialized_metadata`` of every ``rosbag2`` record, via the summary index."""
    from mcap.reader import make_reader

    with open(mcap_file, "rb") as f:
        reader = make_reader(f)
        indexed = [i.name for i in reader.get_summary().metadata_indexes]
        records = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
    assert indexed.count("rosbag2") == len(records)
    for m in records:
        assert set(m.metadata) == {"serialized_metadata"}  # Jazzy: ROS_DISTRO lives inside it
    return [yaml.safe_load(m.metadata["serialized_metadata"]) for m in records]


def _file_facts(mcap_file: Path) -> tuple[dict, dict, dict[str, int], int | None, int | None]:
    """(channels by topic, schema name by topic, count by topic, first and last log time) of
    the messages really in the file."""
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    first = last = None
    with open(mcap_file, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        schemas = {c.topic: summary.schemas[c.schema_id].name for c in channels.values()}
        for _, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            first = message.log_time if first is None else min(first, message.log_time)
            last = message.log_time if last is None else max(last, message.log_time)
    return channels, schemas, counts, first, last


def _check_information(info: dict, mcap_file: Path) -> None:
    """``info`` has rosbag2's fields and describes ``mcap_file``'s content exactly."""
    channels, schemas, counts, first, last = _file_facts(mcap_file)
    assert list(info) == BAG_FIELDS
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["ros_distro"] == "jazzy" and info["custom_data"] is None
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    total = sum(counts.values())
    start = first if total else 2**63 - 1  # rosbag2's start without messages: the largest
    duration = last - first if total else 0
    assert info["message_count"] == total
    assert info["starting_time"] == {"nanoseconds_since_epoch": start}
    assert info["duration"] == {"nanoseconds": duration}
    assert info["relative_file_paths"] == [mcap_file.name]
    assert info["files"] == [{"path": mcap_file.name,
                              "starting_time": {"nanoseconds_since_epoch": start},
                              "duration": {"nanoseconds": duration}, "message_count": total}]
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert set(topics) == set(channels)
    for name, t in topics.items():
        meta, channel = t["topic_metadata"], channels[name]
        assert list(t) == ["topic_metadata", "message_count"] and list(meta) == TOPIC_FIELDS
        assert t["message_count"] == counts.get(name, 0)
        assert meta["type"] == schemas[name]
        assert meta["serialization_format"] == channel.message_encoding == "cdr"
        assert set(channel.metadata) == CHANNEL_KEYS
        assert meta["type_description_hash"] == channel.metadata["topic_type_hash"]
        assert meta["offered_qos_profiles"] == yaml.safe_load(
            channel.metadata["offered_qos_profiles"])
        for profile in meta["offered_qos_profiles"]:
            assert list(profile) == QOS_FIELDS
            assert all(isinstance(profile[k], str) for k in
                       ("history", "reliability", "durability", "liveliness"))  # v9: names
            for k in ("deadline", "lifespan", "liveliness_lease_duration"):
                assert profile[k] == {"sec": 9223372036, "nsec": 854775807}  # infinite


def _write_bag(path: Path, n: int = 20, close: bool = True, note: dict | None = None):
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String

    from arm_interface import ros_wire
    from arm_interface.bag_writer import BagWriter, offered_qos

    bag = BagWriter(path, chunk_size=1024)
    bag.add_topic("/arm/scenario", "std_msgs/msg/String",
                  offered_qos("reliable", "transient_local"))
    bag.add_topic("/clock", "rosgraph_msgs/msg/Clock",
                  offered_qos("best_effort", "volatile", depth=1))
    bag.add_topic("/arm/segment_1/state", "sensor_msgs/msg/JointState")  # silent, no QoS given
    if note is not None:  # another tool's record, before the messages
        bag._writer.add_metadata("operator_note", note)
    bag.write_message("/arm/scenario", String(data="name: torsion"), T0 - 5)
    for i in range(n):
        bag.write_message("/clock", Clock(clock=ros_wire.time_msg(0.01 * i)), T0 + 1000 * i)
    if close:
        bag.close()
    return bag


def test_a_closed_bag_holds_rosbag2_metadata_record_and_channel_metadata(tmp_path):
    _write_bag(tmp_path / "bag")
    mcap_file = tmp_path / "bag" / "bag_0.mcap"
    opening, closing = _rosbag2_records(mcap_file)  # one at open, one at close, as rosbag2
    assert list(opening) == BAG_FIELDS
    assert opening["message_count"] == 0 and opening["topics_with_message_count"] == []
    assert opening["starting_time"]["nanoseconds_since_epoch"] == 2**63 - 1
    _check_information(closing, mcap_file)
    assert closing["message_count"] == 21
    assert closing["starting_time"]["nanoseconds_since_epoch"] == T0 - 5
    topics = {t["topic_metadata"]["name"]: t for t in closing["topics_with_message_count"]}
    assert {n: t["message_count"] for n, t in topics.items()} == {
        "/arm/scenario": 1, "/clock": 20, "/arm/segment_1/state": 0}
    hashes = {n: t["topic_metadata"]["type_description_hash"] for n, t in topics.items()}
    assert hashes == {"/arm/scenario": KNOWN_HASHES["std_msgs/msg/String"],
                      "/clock": KNOWN_HASHES["rosgraph_msgs/msg/Clock"],
                      "/arm/segment_1/state": KNOWN_HASHES["sensor_msgs/msg/JointState"]}
    qos = {n: t["topic_metadata"]["offered_qos_profiles"] for n, t in topics.items()}
    assert qos["/arm/segment_1/state"] == []
    assert (qos["/arm/scenario"][0]["reliability"], qos["/arm/scenario"][0]["durability"]) == (
        "reliable", "transient_local")
    assert (qos["/clock"][0]["history"], qos["/clock"][0]["depth"]) == ("keep_last", 1)
    # the record inside the file and metadata.yaml beside it say the same
    beside = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())
    assert beside == {"rosbag2_bagfile_information": closing}


def test_an_empty_bag_has_both_records(tmp_path):
    from arm_interface.bag_writer import BagWriter

    with BagWriter(tmp_path / "empty") as bag:
        bag.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    records = _rosbag2_records(tmp_path / "empty" / "empty_0.mcap")
    assert len(records) == 2
    _check_information(records[-1], tmp_path / "empty" / "empty_0.mcap")
    assert records[-1]["topics_with_message_count"][0]["message_count"] == 0


def test_a_killed_file_keeps_the_opening_record_and_repair_writes_one_for_what_it_saved(tmp_path):
    from mcap.records import Metadata
    from mcap.stream_reader import StreamReader

    from arm_interface.bag_writer import repair_bag

    src = _write_bag(tmp_path / "src", n=300, close=False, note={"note": "kept"})
    src.flush()
    data = (tmp_path / "src" / "src_0.mcap").read_bytes()  # as SIGKILL leaves it: no summary
    src.close()
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "cut_0.mcap").write_bytes(data[: int(len(data) * 0.7)])

    seen = []
    with open(cut / "cut_0.mcap", "rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Metadata):
                    seen.append(record)
        except Exception:
            pass  # the torn tail
    assert [m.name for m in seen] == ["rosbag2", "operator_note"]
    assert yaml.safe_load(seen[0].metadata["serialized_metadata"])["message_count"] == 0

    report = repair_bag(cut)
    assert not report.was_complete and 0 < report.messages < 301
    (repaired,) = _rosbag2_records(cut / "cut_0.mcap")
    _check_information(repaired, cut / "cut_0.mcap")
    assert repaired["message_count"] == report.messages
    assert repaired["starting_time"]["nanoseconds_since_epoch"] == report.start_ns
    assert yaml.safe_load((cut / "metadata.yaml").read_text()) == {
        "rosbag2_bagfile_information": repaired}
    from mcap.reader import make_reader
    with open(cut / "cut_0.mcap", "rb") as f:
        notes = [m.metadata for m in make_reader(f).iter_metadata() if m.name == "operator_note"]
    assert notes == [{"note": "kept"}]
    # a complete bag repaired again still has exactly one record, the same information
    again = repair_bag(cut)
    assert again.was_complete and _rosbag2_records(cut / "cut_0.mcap") == [repaired]


def test_repair_fills_the_rosbag2_keys_of_an_older_bag(tmp_path):
    """A bag written before the records existed (channel QoS '' and no type hash, no rosbag2
    record) gets them from repair: the installed type's hash, no QoS as []."""
    from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
    from mcap.writer import Writer
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from arm_interface.bag_writer import message_definition, repair_bag

    old = tmp_path / "old"
    old.mkdir()
    with open(old / "old_0.mcap", "wb") as f:
        w = Writer(f)
        w.start(profile=Profile.ROS2, library="older")
        sid = w.register_schema("std_msgs/msg/String", SchemaEncoding.ROS2,
                                message_definition("std_msgs/msg/String").encode())
        cid = w.register_channel("/chatter", MessageEncoding.CDR, sid,
                                 {"offered_qos_profiles": ""})
        for i in range(3):
            w.add_message(cid, T0 + i, serialize_message(String(data=str(i))), T0 + i)
        w.finish()
    assert _rosbag2_records(old / "old_0.mcap") == []
    repair_bag(old)
    (info,) = _rosbag2_records(old / "old_0.mcap")
    _check_information(info, old / "old_0.mcap")
    (topic,) = info["topics_with_message_count"]
    assert topic["topic_metadata"]["type_description_hash"] == KNOWN_HASHES["std_msgs/msg/String"]
    assert topic["topic_metadata"]["offered_qos_profiles"] == [] and topic["message_count"] == 3


def test_type_hashes_are_the_rihs01_of_the_installed_types(tmp_path):
    """The installed hash matches the published one, and a recomputation from the type
    description next to it (REP 2011: SHA-256 of its JSON without default values); an unknown
    type has '' (as rosbag2 writes then); a hash given by the caller is kept."""
    from rosidl_generator_type_description import calculate_type_hash

    from arm_interface import wire
    from arm_interface.bag_types import _msg_file, _split_type
    from arm_interface.bag_writer import BagWriter, type_description_hash

    for type_str, expected in KNOWN_HASHES.items():
        assert type_description_hash(type_str) == expected
    recorded = {v for k, v in vars(wire).items() if k.endswith("_TYPE") and isinstance(v, str)}
    assert {"sensor_msgs/msg/JointState", "rosgraph_msgs/msg/Clock"} <= recorded
    for type_str in recorded | set(KNOWN_HASHES):
        description = json.loads(_msg_file(*_split_type(type_str), ".json").read_text())
        assert type_description_hash(type_str) == calculate_type_hash(
            description["type_description_msg"]), type_str
    assert type_description_hash("no_such_pkg/msg/Nothing") == ""

    with BagWriter(tmp_path / "bag") as bag:
        bag.add_topic("/given", "std_msgs/msg/String", type_hash="RIHS01_" + "ab" * 32)
    (_, closing) = _rosbag2_records(tmp_path / "bag" / "bag_0.mcap")
    (topic,) = closing["topics_with_message_count"]
    assert topic["topic_metadata"]["type_description_hash"] == "RIHS01_" + "ab" * 32


def test_type_hashes_are_what_the_middleware_announces(ros_domain_id):
    """The hash a live publisher of each recorded type offers on the graph (where ``ros2 bag
    record`` learns it) is the one the bag writes."""
    import rclpy

    from arm_interface import wire
    from arm_interface.bag_writer import message_class, type_description_hash

    types = sorted({v for k, v in vars(wire).items() if k.endswith("_TYPE") and isinstance(v, str)}
                   | set(KNOWN_HASHES))
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("type_hash_probe", context=context)
        topics = {f"/type_hash_probe/t{i}": t for i, t in enumerate(types)}
        for topic, type_str in topics.items():
            node.create_publisher(message_class(type_str), topic, 1)
        announced: dict[str, str] = {}
        deadline = time.monotonic() + 20.0
        while len(announced) < len(topics) and time.monotonic() < deadline:
            for topic, type_str in topics.items():
                infos = node.get_publishers_info_by_topic(topic)
                if infos:
                    announced[type_str] = str(infos[0].topic_type_hash)
            time.sleep(0.05)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    assert announced == {t: type_description_hash(t) for t in types}
    assert all(h.startswith("RIHS01_") and len(h) == 7 + 64 for h in announced.values())
