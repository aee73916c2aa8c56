"""The launcher's view of a run, read from the wire alone: any driver (the simulator, the replay
node, a hardware driver started with ``--driver``) is judged the same, and none has to print
anything.

- *started* and *progress*: the driver's states (their stamps, t_i = i·dt) and its driver status
  on /diagnostics (docs/hardware_driver.md section 8: name ``soft_arm/<driver>``, keys ``step``,
  ``n_steps``, ``time_s``, ``steps_per_s``);
- *finished*: a driver status whose message starts with ``finished``; *failed*: one at level
  ERROR (its message is the reason); a clean stop: one starting with ``stopped``;
- *alive*: the heartbeat ``<ns>/driver/alive`` (section 6), a state or a status, whichever came
  last: silence for the bound is a stalled driver (the launcher then stops it).

With a run key only signed driver statuses (arm_interface.ros_wire.sign_diagnostics, the
document key) and states whose tag verifies are believed; the heartbeat is an empty message and
cannot be signed, so it only says "alive". The driver's tags are tallied as
soft_arm.driver_auth does (TagTally): a driver that does not tag is stopped with one line.

Kept light (the run's eleven processes share two cores): nothing spins the monitor's node, the
launcher's loop takes what its readers hold a few times a second, as raw bytes; a diagnostics
message is parsed only when its first status is not one of the other nodes' (a look at its
first bytes); states are read on every segment only until one verifies, then the newest of one
segment only (of every segment for the fault drill, which needs every step).
:class:`DriverView` holds the judgement and needs no DDS.
"""
from __future__ import annotations

import os
import re
import struct
import time
from dataclasses import dataclass, field

#: names of the other nodes' statuses on /diagnostics (never the driver's)
_OTHER_STATUS = re.compile(r"^soft_arm/(recorder|reference|segment_controller_\d+)(/|$)")
_DRIVER_STATUS = re.compile(r"^soft_arm/[^/]+$")
_ERROR = 2


@dataclass
class DriverView:
    """What the wire said about the driver. Times are time.monotonic() s."""

    total: int  #: steps of the run (a driver status's ``n_steps`` replaces it)
    step: int = -1  #: newest step seen (-1: none)
    started: bool = False
    started_at: float | None = None  #: when the first sign of stepping arrived
    last_sign: float | None = None  #: newest heartbeat, state or status
    beats: int = 0
    status: dict | None = None  #: newest believed driver status: name, level, message, values
    failed: str | None = None  #: an ERROR status's message
    finished: bool = False
    stopped: str | None = None  #: a clean stop's message (stopped by a signal)
    rate: float | None = None  #: steps/s, recent, as seen here
    finished_rate: float | None = None  #: steps/s over the run, from the final status
    stepped_until: float | None = None  #: when the run's last step was seen
    last_step_at: float | None = None  #: when the newest step was seen
    _mark: tuple[int, float] | None = field(default=None, repr=False)

    def beat(self, now: float) -> None:
        self.last_sign = now
        self.beats += 1

    def state(self, step: int, now: float) -> None:
        self.last_sign = now
        self._start(now)
        self._advance(step, now)

    def driver_status(self, name: str, level: int, message: str, values: dict[str, str],
                      now: float) -> None:
        self.last_sign = now
        self.status = {"name": name, "level": level, "message": message, "values": values}
        n_steps = _int(values.get("n_steps"))
        if n_steps:
            self.total = n_steps
        if level >= _ERROR:
            self.failed = message
            return
        self._start(now)
        step = _int(values.get("step"))
        if step is not None:
            self._advance(step, now)
        if message.startswith("finished"):
            self.finished = True
            self.finished_rate = _float(values.get("steps_per_s"))
            if self.stepped_until is None:
                self.stepped_until = now
        elif message.startswith("stopped"):
            self.stopped = message

    def _start(self, now: float) -> None:
        if not self.started:
            self.started, self.started_at = True, now

    def _advance(self, step: int, now: float) -> None:
        if step > self.step:
            self.step, self.last_step_at = step, now
            # measured here, over half a second or more: not every driver reports a rate
            if self._mark is None:
                self._mark = (step, now)
            elif now - self._mark[1] >= 0.5:
                self.rate = (step - self._mark[0]) / (now - self._mark[1])
                self._mark = (step, now)
        if self.step >= self.total > 0 and self.stepped_until is None:
            self.stepped_until = now

    def run_rate(self) -> float | None:
        """steps/s over the run: the driver's own final figure, else as seen here."""
        if self.finished_rate is not None:
            return self.finished_rate
        if self.started_at is not None and self.last_step_at is not None and self.step > 0 \
                and self.last_step_at > self.started_at:
            return self.step / (self.last_step_at - self.started_at)
        return self.rate

    def silent_for(self, now: float) -> float | None:
        """s since the driver's last sign of life (None: none yet)."""
        return None if self.last_sign is None else now - self.last_sign

    def failed_segments(self) -> list[int]:
        """Segments the newest driver status lists as failed."""
        text = (self.status or {}).get("values", {}).get("failed_segments", "")
        return [int(k) for k in re.findall(r"\d+", text)]

    def all_segments_failed(self) -> bool:
        return (self.status or {}).get("values", {}).get("all_segments_failed") == "true"


def driver_status_of(msg) -> tuple[str, int, str, dict[str, str]] | None:
    """(name, level, message, values) of the driver status in a diagnostic_msgs/DiagnosticArray
    (the first status named ``soft_arm/<driver>`` that carries ``step``), or None."""
    for st in msg.status:
        values = {kv.key: kv.value for kv in st.values}
        if _DRIVER_STATUS.match(st.name) and not _OTHER_STATUS.match(st.name) \
                and "step" in values:
            level = st.level
            level = int.from_bytes(level, "little") if isinstance(level, (bytes, bytearray)) \
                else int(level)
            return st.name, level, st.message, values
    return None


def _int(text) -> int | None:
    try:
        return int(float(text))
    except (TypeError, ValueError, OverflowError):
        return None


def _float(text) -> float | None:
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def first_status_name(data: bytes) -> str | None:
    """The first status's name in a CDR DiagnosticArray (None: unreadable or no status), read
    from its first bytes without parsing the rest."""
    try:
        order = "<" if data[1] == 1 else ">"
        pos = 8  # after the encapsulation header (4) and the stamp's sec (4) ...
        pos += 4  # ... and nanosec
        (n,) = struct.unpack_from(order + "I", data, pos)
        pos = _aligned(pos + 4 + n)
        (count,) = struct.unpack_from(order + "I", data, pos)
        if count == 0:
            return None
        pos = _aligned(pos + 4 + 1)  # the level octet, then the name's length
        (n,) = struct.unpack_from(order + "I", data, pos)
        return data[pos + 4:pos + 3 + n].decode("utf-8", "replace")
    except (struct.error, IndexError):
        return None


def _aligned(pos: int) -> int:
    """``pos`` rounded up to 4 bytes, counted from the CDR body after the 4-byte header."""
    return 4 + (pos - 4 + 3) // 4 * 4


class WireMonitor:
    """An rclpy node in the launcher's process, on the run's domain, that keeps a DriverView.
    Nothing spins it: ``poll()`` (the launcher's loop, a few times a second) takes what its
    readers hold, so a run's hundreds of states a second cost the launcher one take per poll
    (DDS keeps the newest). ``verdict()`` is the tag verdict (soft_arm.driver_auth.TagTally)
    with a run key; ``close()`` ends it."""

    def __init__(self, n_segments: int, namespace: str, domain_id: int, total: int,
                 run_key: str | None, every_step: bool = False) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Empty

        from arm_interface import command_auth, wire
        from arm_interface.ros_liveness import DRIVER_ALIVE_SUFFIX, driver_alive_qos
        from arm_interface.ros_wire import qos_profile
        from arm_interface.wire_bytes import TagCheck

        from .driver_auth import TagTally

        self.view = DriverView(total)
        self.n_segments = n_segments
        self.namespace = namespace
        self.every_step = every_step
        self.document_key = None if run_key is None else command_auth.document_key(run_key)
        self.tally = None if run_key is None else TagTally(n_segments)
        self.check = None if run_key is None else TagCheck(
            {k: command_auth.segment_key(run_key, k) for k in range(1, n_segments + 1)})
        self.verified = run_key is None  #: a state verified (or nothing to verify)
        self._shrunk = False
        self._types = (JointState, DiagnosticArray)
        self._state_qos = qos_profile
        self.topic = wire.state_topic(1, namespace)
        # the children discover one another on this host only: so must these readers
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.rclpy = rclpy
        self.context = rclpy.Context()
        # the launcher keeps its own SIGINT/SIGTERM handling (a clean stop of every child)
        rclpy.init(context=self.context, domain_id=int(domain_id),
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node("launcher_monitor", context=self.context)
        self.beat_sub = self.node.create_subscription(
            Empty, wire.normalize_namespace(namespace) + DRIVER_ALIVE_SUFFIX, _ignore,
            driver_alive_qos())
        self.diagnostics_sub = self.node.create_subscription(
            DiagnosticArray, wire.DIAGNOSTICS_TOPIC, _ignore, qos_profile("diagnostics", 50),
            raw=True)
        # every state until one verifies (the tag verdict counts them all), then the newest
        self.state_subs = {k: self._state_reader(k, 100) for k in range(1, n_segments + 1)}

    def _state_reader(self, k: int, depth: int):
        from arm_interface import wire

        return self.node.create_subscription(
            self._types[0], wire.state_topic(k, self.namespace), _ignore,
            self._state_qos("state", depth), raw=True)

    @staticmethod
    def _take(sub):
        """The next message ``sub`` holds (raw bytes or a message), or None."""
        with sub.handle:
            taken = sub.handle.take_message(sub.msg_type, sub.raw)
        return None if taken is None else taken[0]

    def _drain(self, sub, limit: int = 1000) -> list:
        out = []
        while len(out) < limit:
            data = self._take(sub)
            if data is None:
                break
            out.append(data)
        return out

    # ---- the launcher's loop --------------------------------------------------------------
    def poll(self, dt_s: float) -> DriverView:
        """Take in what arrived since the last call; ``dt_s``: the run's step (s)."""
        now = time.monotonic()
        view = self.view
        if self._drain(self.beat_sub):
            view.beat(now)
        for data in self._drain(self.diagnostics_sub):
            name = first_status_name(data)
            if name is None or not _OTHER_STATUS.match(name):
                self._take_diagnostics(data, now)
        newest = None
        for k, sub in list(self.state_subs.items()):
            if not self.verified:
                for data in self._drain(sub):
                    stamp = self._tally(k, data, now)
                    if stamp is not None:
                        newest = max(newest or 0, stamp)
            else:  # the newest only: its stamp is the step
                for data in self._drain(sub):
                    if self.check is None or self._authentic(k, data):
                        newest = max(newest or 0, _stamp_ns(data) or 0)
        if newest is not None:
            view.state(int(round(newest / (dt_s * 1e9))), now)
        if self.verified and not self.every_step and not self._shrunk:
            self._shrink()
        return view

    def _shrink(self) -> None:
        """Once a state verified: segment n_segments's newest state only."""
        for sub in self.state_subs.values():
            self.node.destroy_subscription(sub)
        self.state_subs = {self.n_segments: self._state_reader(self.n_segments, 1)}
        self._shrunk = True

    def _tally(self, k: int, data: bytes, now: float) -> int | None:
        """Count one state for the tag verdict; its stamp (ns) when it verifies."""
        authentic = self._authentic(k, data)
        empty = False
        if not authentic:
            from arm_interface.cdr import decode_joint_state

            try:
                empty = decode_joint_state(data).frame_id == ""
            except Exception:  # noqa: BLE001 - malformed: counted as unverified, not untagged
                empty = False
        self.tally.record(k, authentic, empty, now)
        if authentic:
            self.verified = True
            return _stamp_ns(data)
        return None

    def _authentic(self, k: int, data: bytes) -> bool:
        try:
            return self.check.authentic(k, "state", data)
        except Exception:  # noqa: BLE001 - bytes no verifier can read carry no valid tag
            return False

    def _take_diagnostics(self, data: bytes, now: float) -> None:
        from rclpy.serialization import deserialize_message

        from arm_interface.ros_wire import diagnostics_signed_by

        try:
            msg = deserialize_message(data, self._types[1])
        except Exception:  # noqa: BLE001 - bytes that are no DiagnosticArray say nothing
            return
        if self.document_key is not None and not diagnostics_signed_by(self.document_key, msg):
            return
        status = driver_status_of(msg)
        if status is not None:
            self.view.driver_status(*status, now)

    def verdict(self) -> str | None:
        """The tag verdict now (None: no key, or the driver tags), with the publisher count of
        segment 1's state topic."""
        if self.tally is None or self.tally.verdict(time.monotonic()) is None:
            return None
        try:
            publishers = self.node.count_publishers(self.topic)
        except Exception:  # noqa: BLE001 - the graph is not essential to the verdict
            publishers = None
        return self.tally.verdict(time.monotonic(), publishers)

    def close(self) -> None:
        try:
            self.node.destroy_node()
        finally:
            self.rclpy.try_shutdown(context=self.context)


def _ignore(_msg) -> None:
    """The readers' callback: never called (nothing spins the node; poll() takes)."""


def _stamp_ns(data: bytes) -> int | None:
    """A CDR JointState's header stamp, ns (None: too short to hold one)."""
    try:
        order = "<" if data[1] == 1 else ">"
        sec, nanosec = struct.unpack_from(order + "iI", data, 4)
    except (struct.error, IndexError):
        return None
    return sec * 1_000_000_000 + nanosec
