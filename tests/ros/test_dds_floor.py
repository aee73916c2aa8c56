"""The DDS floor (soft_arm.floor): the lockstep handshake without physics or law, as bookkeeping
and as real processes over real DDS.

Behaviour only, never timing: every step completed, every command matched its state's stamp,
the twin recorder received every sample and acknowledged every step, every process exited 0 by
itself (no signal needed) and is gone. The multi-process runs use this test's ROS domain
(``ros_domain_id``) with localhost discovery.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from arm_interface import wire
from soft_arm.floor.lockstep import DriverLockstep, RecorderAcks, cdr_stamp_ns

STEPS = 50
DT_S = 0.1  # the hydrogel preset's
SEGMENTS = tuple(range(1, 9))
#: the first samples, published while a recorder's reader that the start-up rule does not wait
#: for may still be matching (docs/bench_system.md); nothing after them may go unrecorded
STARTUP_SAMPLES = 10


def _stamp(i: int) -> int:
    return wire.seconds_to_nanoseconds(i * DT_S)


# ---- the handshake as bookkeeping ----------------------------------------------------------
def test_driver_lockstep_waits_for_every_segment_and_the_recorder_window():
    lock = DriverLockstep(3, DT_S, (1, 2), record_window=1, recorder=True)
    assert lock.next_sample() == 0 and lock.waiting
    assert lock.next_sample() is None  # already out
    assert not lock.answer(1, _stamp(1))  # a future stamp is not an answer
    assert not lock.answer(1, _stamp(0))
    assert not lock.answer(1, _stamp(0))  # a second answer
    assert lock.unmatched == {1: 2, 2: 0}
    assert lock.answer(2, _stamp(0)) and lock.step == 1
    # window 1: sample 1 goes out once sample 0 is held by the recorder
    assert lock.next_sample() is None and lock.awaiting_recorder and lock.stalls == 1
    lock.acknowledge(_stamp(0))
    assert lock.next_sample() == 1 and not lock.awaiting_recorder
    assert not lock.answer(1, _stamp(1)) and lock.answer(2, _stamp(1))
    assert lock.next_sample() is None and lock.stalls == 2
    lock.acknowledge(_stamp(1))
    assert lock.next_sample() == 2
    assert [lock.answer(k, _stamp(2)) for k in (2, 1)] == [False, True]
    lock.acknowledge(_stamp(2))
    assert lock.next_sample() == 3 and lock.finishing and not lock.waiting
    assert not lock.finished() and lock.awaiting_recorder  # the last sample is not held yet
    lock.answer(1, _stamp(3))  # an answer to the last sample: nobody waits for it
    assert lock.final_answers == {1: 1, 2: 0} and lock.unmatched == {1: 2, 2: 0}
    lock.acknowledge(_stamp(1))  # older: ignored
    assert not lock.finished()
    lock.acknowledge(_stamp(3))
    assert lock.finished() and lock.matched == {1: 3, 2: 3} and lock.acks == 4
    assert lock.stalls == 2


def test_driver_lockstep_without_a_recorder_never_waits_for_one():
    lock = DriverLockstep(2, DT_S, SEGMENTS, recorder=False)
    for i in range(2):
        assert lock.next_sample() == i
        assert [lock.answer(k, _stamp(i)) for k in SEGMENTS] == [False] * 7 + [True]
    assert lock.next_sample() == 2 and lock.finished() and not lock.awaiting_recorder


def test_recorder_acks_the_newest_stamp_held_from_every_segment():
    acks = RecorderAcks((1, 2))
    assert acks.state(1, _stamp(0)) is None  # segment 2 holds nothing yet
    assert acks.state(1, _stamp(1)) is None
    assert acks.state(2, _stamp(0)) == _stamp(0)
    assert acks.state(2, _stamp(1)) == _stamp(1)
    assert acks.state(2, _stamp(1)) is None and acks.out_of_sequence == {1: 0, 2: 1}
    assert acks.state(1, _stamp(4)) is None and acks.lost == {1: 2, 2: 0}
    assert acks.acks == 2 and acks.samples == {1: 3, 2: 3}


def test_cdr_stamp_is_read_as_the_recorder_reads_it():
    pytest.importorskip("rclpy")
    from rclpy.serialization import serialize_message

    from arm_interface.ros_wire import pack_state

    msg = pack_state(None, 123.456, range(1, 11), np.zeros((10, 6)), np.zeros((10, 6)))
    assert cdr_stamp_ns(serialize_message(msg)) == 123_456_000_000


def test_twin_messages_are_the_real_hot_path_bytes_but_for_values_and_tag():
    """The twin's state, command and backbone bytes of a segment are as long as the real nodes'
    authenticated ones (arm_interface.wire_bytes), rclpy reads them as the contract's messages,
    and restamping writes the stamp only."""
    pytest.importorskip("rclpy")
    from geometry_msgs.msg import PoseArray
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from arm_interface import cdr, command_auth
    from arm_interface.ros_params import ArmParameters, arm_from_parameters
    from arm_interface.wire_bytes import SegmentCommandWriter, SegmentStateWriter
    from soft_arm.floor.ros import messages

    arm = arm_from_parameters(ArmParameters())
    key = command_auth.segment_key(command_auth.new_run_key(), 3)
    nodes = tuple(int(j) for j in arm.segment_nodes(3))
    rng = np.random.default_rng(0)
    t_ns = _stamp(17)
    real_state = SegmentStateWriter(nodes, True).encode(t_ns, rng.random((10, 6)),
                                                        rng.random((10, 6)), key)
    real_command = SegmentCommandWriter(nodes, True).encode(t_ns, rng.random((10, 6)), key)
    real_backbone = cdr.PoseArrayEncoder(arm.n_nodes + 1, "world").encode(
        0, 0, rng.random((arm.n_nodes + 1, 3)), rng.random((arm.n_nodes + 1, 4)))
    twin_state = messages.state_bytes(nodes, tagged=True).at(t_ns)
    twin_command = messages.command_bytes(nodes, tagged=True).like(twin_state)
    twin_backbone = messages.backbone_bytes(arm.n_nodes, arm.length).at(t_ns)
    assert [len(b) for b in (twin_state, twin_command, twin_backbone)] == \
        [len(b) for b in (real_state, real_command, real_backbone)]
    state = deserialize_message(twin_state, JointState)
    command = deserialize_message(twin_command, JointState)
    assert list(state.name) == wire.strain_names(nodes) and len(state.velocity) == 60
    assert list(command.name) == wire.actuation_names(nodes) and len(command.effort) == 60
    assert len(state.header.frame_id) == len(deserialize_message(real_state,
                                                                 JointState).header.frame_id)
    assert cdr_stamp_ns(twin_state) == cdr_stamp_ns(twin_command) == t_ns
    assert len(deserialize_message(twin_backbone, PoseArray).poses) == arm.n_nodes + 1


# ---- the twin system: real processes over real DDS -----------------------------------------
def _gone(pid: int) -> bool:
    return not Path(f"/proc/{pid}").exists()


def _run(ros_domain_id: int, tmp_path: Path, record: bool):
    pytest.importorskip("rclpy")
    from soft_arm.floor.run import FloorSettings, run_floor

    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    result = run_floor(FloorSettings(steps=STEPS, record=record, domain_id=ros_domain_id,
                                     out=tmp_path, startup_timeout_s=90.0, run_timeout_s=240.0))
    logs = "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-1500:]}"
                     for p in sorted(result.logs.glob("*.log")))
    assert result.driver_code == 0, logs
    assert result.escalated == [], logs  # every process exited by itself
    assert set(result.exit_codes.values()) == {0}, (result.exit_codes, logs)
    assert all(_gone(pid) for pid in result.pids.values()), result.pids
    return result, logs


def _check_lockstep(result, logs: str, record: bool) -> None:
    d = result.driver
    assert d["steps"] == STEPS and d["n_steps"] == STEPS and d["steps_per_s"] > 0.0, logs
    assert d["recorder"] is record
    assert d["commands_matched"] == {str(k): STEPS for k in SEGMENTS}, logs
    assert d["commands_unmatched"] == {str(k): 0 for k in SEGMENTS}, logs
    for k in SEGMENTS:
        c = result.controllers[k]
        assert c is not None, logs
        # every sample answered once, the last one too (nobody waits for that answer)
        assert c["answered"] == STEPS + 1 and c["repeats"] == 0 and c["jumps"] == 0, c
        assert c["last_stamp_ns"] == _stamp(STEPS) and c["driver_gone"], c


def test_floor_with_recorder_completes_every_step_acknowledged(ros_domain_id, tmp_path):
    result, logs = _run(ros_domain_id, tmp_path, record=True)
    _check_lockstep(result, logs, record=True)
    rec, d = result.recorder, result.driver
    assert rec is not None, logs
    assert rec["state_samples"] == {str(k): STEPS + 1 for k in SEGMENTS}, rec
    assert rec["lost"] == {str(k): 0 for k in SEGMENTS}
    assert rec["out_of_sequence"] == {str(k): 0 for k in SEGMENTS}
    # one acknowledgement per step (t_0 .. t_n), the last one held by the driver
    assert rec["acks_published"] == STEPS + 1 and rec["acked_ns"] == _stamp(STEPS), rec
    assert d["last_ack_ns"] == _stamp(STEPS) == d["last_stamp_ns"], d
    messages = rec["messages"]
    # /clock: the start-up rule waits for the recorder's /clock reader too, and each recorded
    # state needs its /clock, so every one is recorded, once
    assert messages[wire.CLOCK_TOPIC] == STEPS + 1, messages
    # commands and backbone: the twin's driver paces on the recorder's state acknowledgements
    # only (it has no recorder/held, unlike the simulator), so the first samples a writer sent
    # before the recorder's reader matched it can be gone from its depth-10 history by then
    # (seen: 22 of 51 commands of one segment beside a CPU hog); none is recorded twice
    counts = {t: messages[t] for t in [wire.backbone_topic()]
              + [wire.command_topic(k) for k in SEGMENTS]}
    print(f"recorded of {STEPS + 1}: {counts}")
    assert all(1 <= n <= STEPS + 1 for n in counts.values()), counts
    assert messages[wire.backbone_topic()] >= STEPS + 1 - STARTUP_SAMPLES, counts
    markers = len([i for i in range(STEPS + 1) if i % 10 == 0 or i == STEPS])
    early = len([i for i in range(STARTUP_SAMPLES) if i % 10 == 0])
    assert markers - early <= messages[wire.markers_topic()] <= markers, messages
    assert rec["driver_gone"]


def test_floor_without_recorder_completes_every_step(ros_domain_id, tmp_path):
    result, logs = _run(ros_domain_id, tmp_path, record=False)
    _check_lockstep(result, logs, record=False)
    assert result.recorder is None and "recorder" not in result.exit_codes
    assert result.driver["acks_received"] == 0 and result.driver["recorder_stalls"] == 0
