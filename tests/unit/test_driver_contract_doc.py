"""docs/hardware_driver.md and the code agree on every QoS (issue #26: one contract, one source).

- Every row of the topic table (section 1) names a topic of arm_interface.wire.CONTRACT_QOS, and
  its QoS column, parsed, equals that QosSpec; every contract topic has a row.
- The profiles the nodes build equal those specs: ros_wire.qos_profile for the per-step kinds,
  ros_liveness.driver_alive_qos / leased_qos for the heartbeat and the recorder's acknowledgements
  (liveliness and lease included), the recorder's latched documents; and the constants the nodes
  use (topic suffixes, heartbeat period and timeout, lease) are wire's.
- docs/interfaces.md names the wire definitions for the rows that state a QoS in words.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from arm_interface import wire

ROOT = Path(__file__).resolve().parents[2]
DRIVER_DOC = ROOT / "docs" / "hardware_driver.md"
INTERFACES_DOC = ROOT / "docs" / "interfaces.md"

#: the doc's topic spelling -> the contract kind
TOPIC_KINDS = {
    "<ns>/segment_<k>/state": "state",
    "<ns>/segment_<k>/command": "command",
    "<ns>/segment_<k>/reference": "reference",
    wire.CLOCK_TOPIC: "clock",
    wire.DIAGNOSTICS_TOPIC: "diagnostics",
    "<ns>/markers": "markers",
    "<ns>/backbone": "backbone",
    "<ns>" + wire.DESCRIPTION_SUFFIX: "description",
    "<ns>" + wire.SCENARIO_SUFFIX: "scenario",
    "<ns>" + wire.DRIVER_ALIVE_SUFFIX: "driver_alive",
    "<ns>" + wire.RECORDER_ACK_SUFFIX: "recorder_ack",
    "<ns>" + wire.RECORDER_HELD_SUFFIX: "recorder_held",
}

_QOS_TEXT = re.compile(
    r"^(?P<rel>reliable|best_effort), (?P<dur>volatile|transient_local), "
    r"(?P<hist>keep_last|keep_all) (?P<depth>[0-9]+)"
    r"(?:, liveliness (?P<live>automatic), lease (?P<lease>[0-9.]+) s)?$")


def parse_qos(text: str) -> wire.QosSpec:
    """'reliable, volatile, keep_last 1, liveliness automatic, lease 1 s' -> QosSpec."""
    m = _QOS_TEXT.match(text.strip())
    if m is None:
        raise ValueError(f"QoS text {text!r} is not 'reliability, durability, history depth"
                         f"[, liveliness automatic, lease S s]'")
    return wire.QosSpec(m["rel"], m["dur"], m["hist"], int(m["depth"]),
                        m["live"] or "system_default", float(m["lease"] or 0.0))


def topic_table(text: str) -> dict[str, str]:
    """Topic -> QoS column of the table in section 1 of docs/hardware_driver.md."""
    section = text.split("## 1. Topics", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("|")]
    header = [c.strip() for c in rows[0].strip("|").split("|")]
    topic_col, qos_col = header.index("topic"), header.index("QoS")
    out = {}
    for row in rows[2:]:
        cells = [c.strip() for c in row.strip("|").split("|")]
        out[cells[topic_col].strip("`")] = cells[qos_col]
    return out


def test_the_doc_table_is_the_code():
    table = topic_table(DRIVER_DOC.read_text())
    unknown = sorted(set(table) - set(TOPIC_KINDS))
    assert not unknown, f"rows for topics outside the contract: {unknown}"
    missing = sorted(set(wire.CONTRACT_QOS) - {TOPIC_KINDS[t] for t in table})
    assert not missing, f"contract topics without a row: {missing}"
    for topic, text in table.items():
        assert parse_qos(text) == wire.CONTRACT_QOS[TOPIC_KINDS[topic]], (topic, text)


def test_parse_qos_rejects_what_it_cannot_read():
    with pytest.raises(ValueError):
        parse_qos("reliable, depth 1")
    assert parse_qos("reliable, volatile, keep_last 1, liveliness automatic, lease 1 s") == \
        wire.DRIVER_ALIVE_QOS


def _fields(profile) -> wire.QosSpec:
    """The QosSpec of an rclpy QoSProfile."""
    from rclpy.qos import LivelinessPolicy

    automatic = profile.liveliness == LivelinessPolicy.AUTOMATIC
    return wire.QosSpec(profile.reliability.name.lower(), profile.durability.name.lower(),
                        profile.history.name.lower(), int(profile.depth),
                        "automatic" if automatic else "system_default",
                        profile.liveliness_lease_duration.nanoseconds / 1e9 if automatic else 0.0)


def test_the_nodes_profiles_are_the_specs():
    pytest.importorskip("rclpy")
    from arm_interface import ros_liveness
    from arm_interface.ros_wire import qos_profile
    from cosserat_sim.ros import recorder_node

    for kind, spec in wire.QOS.items():
        assert _fields(qos_profile(kind)) == spec, kind
    assert _fields(ros_liveness.driver_alive_qos()) == wire.DRIVER_ALIVE_QOS
    assert _fields(ros_liveness.leased_qos()) == wire.RECORDER_ACK_QOS
    assert recorder_node.LATCHED == wire.DOCUMENT_QOS
    assert _fields(qos_profile(wire.DOCUMENT_QOS)) == wire.DOCUMENT_QOS


def test_the_nodes_constants_are_wires():
    pytest.importorskip("rclpy")
    from arm_interface import ros_liveness
    from cosserat_sim.ros import record_coverage, startup

    assert ros_liveness.DRIVER_ALIVE_SUFFIX == wire.DRIVER_ALIVE_SUFFIX
    assert ros_liveness.DRIVER_HEARTBEAT_PERIOD_S == wire.DRIVER_HEARTBEAT_PERIOD_S
    assert ros_liveness.DRIVER_HEARTBEAT_TIMEOUT_S == wire.DRIVER_HEARTBEAT_TIMEOUT_S
    assert ros_liveness.DRIVER_LEASE_S == wire.LEASE_S
    assert startup.RECORDER_ACK_SUFFIX == wire.RECORDER_ACK_SUFFIX
    assert record_coverage.RECORDER_HELD_SUFFIX == wire.RECORDER_HELD_SUFFIX


def test_interfaces_doc_names_the_definitions():
    """interfaces.md says a leased topic's QoS by its wire name (it lives once, in the driver
    doc's table); a row stating a QoS in words with a wire name agrees with it."""
    text = INTERFACES_DOC.read_text()
    for suffix, name in ((wire.DRIVER_ALIVE_SUFFIX, "DRIVER_ALIVE_QOS"),
                         (wire.RECORDER_ACK_SUFFIX, "RECORDER_ACK_QOS")):
        row = next(line for line in text.splitlines() if line.startswith(f"| `<ns>{suffix}`"))
        assert f"`wire.{name}`" in row, row
    for row in (line for line in text.splitlines() if line.startswith("|")):
        for name in re.findall(r"`wire\.([A-Z_]+_QOS)`", row):
            spec = getattr(wire, name)
            words = re.search(r"(reliable|best_effort), (volatile|transient-local|transient_local)"
                              r", depth ([0-9]+)", row)
            if words:
                assert (words[1], words[2].replace("-", "_"), int(words[3])) == \
                    (spec.reliability, spec.durability, spec.depth), row
