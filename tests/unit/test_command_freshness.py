"""The simulator's command intake against replays (cosserat_sim.ros.command_intake), without
DDS: the intake's own code on a host that holds only the state it reads and writes.

With a run key a genuine command (its tag verifies) moves the plant once: in lockstep only the
current sample's first answer is taken, in real time only a command newer than the one held; a
replay of an earlier genuine command is rejected as ``replay`` and never replaces what is held.
Without a key, a real-time command older than the one held is rejected as ``stamp``."""
from __future__ import annotations

import logging

import numpy as np
import pytest

pytest.importorskip("rclpy")

from arm_interface import command_auth, intake, wire  # noqa: E402
from arm_interface.wire_bytes import SegmentCommandWriter, SegmentReader  # noqa: E402
from cosserat_sim.ros.command_intake import CommandIntake  # noqa: E402
from cosserat_sim.ros.sim_reporting import REJECTION_KINDS  # noqa: E402

NODES = (1, 2, 3, 4, 5)
DT = 0.1
KEY = command_auth.segment_key("cd" * 32, 1)


class _Done:
    def done(self) -> bool:
        return False


class _Logger:
    def warning(self, text, **_):
        logging.getLogger("intake").warning(text)

    info = error = warning


class Host(CommandIntake):
    """What SimulatorNode holds for its command intake, for one segment (k = 1)."""

    def __init__(self, mode: str, keyed: bool) -> None:
        self.mode = mode
        self.keys = {1: KEY} if keyed else None
        self.segments = [1]
        self.node_tuples = {1: NODES}
        self.row_slices = {1: slice(1, 6)}
        self.command_readers = {1: SegmentReader(NODES, "command")}
        self.command_freshness = intake.Freshness()
        self.limits = np.full((6, 6), 1e9)
        self.limit_source = "test"
        self.offset = np.zeros((6, 6))
        self.done, self.finishing, self.started = _Done(), False, True
        self.dt, self.t_ns, self.prev_t_ns = DT, 0, -1
        self.waiting, self.to_publish = mode == "lockstep", False
        self.answered, self.pending, self.failed = {1: False}, {1}, set()
        self.latest: dict[int, tuple[int, np.ndarray]] = {}
        self.rejections = {1: dict.fromkeys(REJECTION_KINDS, 0)}
        self.last_rejection = {1: ""}
        self.late, self.clamped, self.rejoins = {1: 0}, {1: 0}, {1: 0}
        self.advanced = 0

    def get_logger(self):
        return _Logger()

    def _advance(self) -> None:
        self.advanced += 1
        self.waiting = False

    def _pump(self) -> None:
        pass

    def _publish_diagnostics(self, *_args) -> None:
        pass

    def sample(self, step: int) -> None:
        """The state of ``step`` is out: its answer is waited for."""
        self.prev_t_ns, self.t_ns = self.t_ns, wire.seconds_to_nanoseconds(step * DT)
        self.waiting = self.mode == "lockstep"
        self.answered, self.pending = {1: False}, {1}


def _command(step: int, value: float, keyed: bool = True) -> bytes:
    writer = SegmentCommandWriter(NODES, tagged=keyed)
    return writer.encode(wire.seconds_to_nanoseconds(step * DT), np.full((5, 6), value),
                         KEY if keyed else None)


def test_realtime_replay_never_replaces_the_newer_command():
    host = Host("realtime", keyed=True)
    host.sample(2)
    host._on_command_bytes(1, _command(2, 2.0))
    host.sample(3)
    host._on_command_bytes(1, _command(3, 3.0))
    assert host.latest[1][0] == wire.seconds_to_nanoseconds(0.3)
    for replay in (_command(2, 2.0), _command(3, 3.0)):  # genuine bytes, sent again
        host._on_command_bytes(1, replay)
    assert host.latest[1][0] == wire.seconds_to_nanoseconds(0.3)
    assert np.all(host.latest[1][1] == 3.0)
    assert host.rejections[1]["replay"] == 2 and host._rejected() == 2


def test_realtime_without_key_an_older_command_is_refused():
    host = Host("realtime", keyed=False)
    host.sample(3)
    host._on_command_bytes(1, _command(3, 3.0, keyed=False))
    host._on_command_bytes(1, _command(2, 2.0, keyed=False))
    assert np.all(host.latest[1][1] == 3.0)
    assert host.rejections[1]["stamp"] == 1


def test_lockstep_takes_the_first_genuine_answer_once():
    host = Host("lockstep", keyed=True)
    host.sample(0)
    host._on_command_bytes(1, _command(0, 1.0))
    assert host.advanced == 1 and np.all(host.offset[1:6] == 1.0)
    host.sample(1)
    host._on_command_bytes(1, _command(0, 7.0))  # an old genuine answer: a replay now
    assert host.advanced == 1 and host.rejections[1]["replay"] == 1 and host.late[1] == 0
    host._on_command_bytes(1, _command(1, 2.0))
    host._on_command_bytes(1, _command(1, 2.0))  # the same again
    assert host.advanced == 2 and np.all(host.offset[1:6] == 2.0)
    assert host.rejections[1]["replay"] == 2
    bad = bytearray(_command(1, 9.0))
    bad[-1] ^= 0x40  # a value changed: the tag no longer verifies
    host._on_command_bytes(1, bytes(bad))
    assert host.rejections[1]["auth"] == 1 and np.all(host.offset[1:6] == 2.0)
