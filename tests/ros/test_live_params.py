"""``ros2 param set`` on running controllers, through their real parameter services: a gain takes
effect at the next state (the commands equal an untouched run's up to it and differ after), a
wrong type or a read-only parameter is refused with its reason, the change is recorded on
/parameter_events. The processes are the launcher's own command lines
(tests/ros/test_faults.System).
"""
from __future__ import annotations

import re
import time

import numpy as np
import pytest
from test_faults import System

DURATION_S = 100.0  # 1000 lockstep steps: long enough to retune mid-run on a loaded machine
SEGMENT = 3
NODE = f"/arm/segment_controller_{SEGMENT}"
DT_NS = 100_000_000


class Tuner:
    """A parameter client of its own context on the run's domain."""

    def __init__(self, domain_id: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("tuner", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def call(self, service_type, name: str, request, timeout_s: float = 30.0):
        client = self.node.create_client(service_type, name)
        end = time.monotonic() + timeout_s
        while not client.wait_for_service(timeout_sec=0.2):
            assert time.monotonic() < end, f"no service {name}"
        future = client.call_async(request)
        self.executor.spin_until_future_complete(future, timeout_sec=timeout_s)
        assert future.done(), f"{name} did not answer"
        return future.result()

    def set(self, **values):
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        request = SetParameters.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
        return self.call(SetParameters, f"{NODE}/set_parameters", request).results

    def describe(self, name: str):
        from rcl_interfaces.srv import DescribeParameters

        return self.call(DescribeParameters, f"{NODE}/describe_parameters",
                         DescribeParameters.Request(names=[name])).descriptors[0]

    def close(self):
        self.node.destroy_node()
        self.executor.shutdown()
        self.context.try_shutdown()


def _commands(bag, segment: int) -> dict[int, np.ndarray]:
    """stamp (ns) -> the effort of segment's commands, read with the mcap package."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (path,) = list(bag.glob("*.mcap"))
    out = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(
                topics=[f"/arm/segment_{segment}/command"]):
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            out[stamp] = np.array(msg.effort)
    return out


def _parameter_events(bag) -> list:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (path,) = list(bag.glob("*.mcap"))
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        return [msg for _, _, _, msg in reader.iter_decoded_messages(
            topics=["/parameter_events"])]


def _run(tmp, domain_id: int, retune: bool):
    system = System(tmp, domain_id, DURATION_S)
    answers = {}
    try:
        if retune:
            tuner = Tuner(domain_id)  # discovered during the start-up, not in the run's window
            try:
                tuner.describe("p1")
                system.wait_step(100, timeout=120)
                answers["describe"] = tuner.describe("p1")
                answers["wrong_type"] = tuner.set(v1="hello")
                answers["read_only"] = tuner.set(segment=5)
                answers["negative"] = tuner.set(p2=-1.0)
                answers["gain"] = tuner.set(p1=3.0)
            finally:
                tuner.close()
        code = system.wait_simulator(timeout=240)
    finally:
        system.close()
    log = "".join(p.read_text() for p in tmp.glob(f"segment_controller_{SEGMENT}.*.log"))
    return code, system, answers, log


@pytest.fixture(scope="module")
def runs(tmp_path_factory, domain_ids):
    untouched = _run(tmp_path_factory.mktemp("untouched"), domain_ids(), retune=False)
    retuned = _run(tmp_path_factory.mktemp("retuned"), domain_ids(), retune=True)
    return untouched, retuned


def test_wrong_type_read_only_and_negative_are_refused_with_a_reason(runs):
    _, (code, _, answers, _) = runs
    assert code == 0
    (wrong,), (read_only,), (negative,) = (answers["wrong_type"], answers["read_only"],
                                            answers["negative"])
    assert not wrong.successful and "v1" in wrong.reason and "hello" in wrong.reason
    assert not read_only.successful and "read-only" in read_only.reason
    assert not negative.successful and "p2" in negative.reason
    assert "takes effect at the next state" in answers["describe"].description


def test_a_gain_takes_effect_at_the_next_state_and_is_recorded(runs):
    (code0, system0, _, _), (code, system, answers, log) = runs
    assert code0 == 0 and code == 0
    (gain,) = answers["gain"]
    assert gain.successful, gain.reason
    m = re.search(r"gains set after t = ([0-9.]+) s: p1 1 -> 3", log)
    assert m, log
    set_after_ns = round(float(m.group(1)) * 1e9)
    before, after = _commands(system0.bag, SEGMENT), _commands(system.bag, SEGMENT)
    # every state's answer but the last one's (never waited for) is in both bags
    stamps = [i * DT_NS for i in range(int(DURATION_S * 10))]
    assert set(stamps) <= set(before) and set(stamps) <= set(after)
    # lockstep is deterministic: bit-identical until the retune, different from the next state
    for t in stamps:
        if t <= set_after_ns:
            np.testing.assert_array_equal(after[t], before[t])
    first = set_after_ns + DT_NS
    assert np.abs(after[first] - before[first]).max() > 1e-3 * np.abs(before[first]).max()
    # the other segments' commands are untouched until the plant carries the change to them
    other0, other = _commands(system0.bag, 1), _commands(system.bag, 1)
    np.testing.assert_array_equal(other[first], other0[first])

    events = [e for e in _parameter_events(system.bag) if e.node == NODE]
    changed = [(p.name, p.value.double_value) for e in events for p in e.changed_parameters]
    assert changed == [("p1", 3.0)]
    assert not [e for e in _parameter_events(system0.bag) if e.changed_parameters]


def test_the_report_says_when_which_gain_changed(runs, tmp_path):
    from soft_arm.report import write_report

    (_, system0, _, _), (_, system, _, log) = runs
    set_after = float(re.search(r"gains set after t = ([0-9.]+) s", log).group(1))
    (change,) = write_report(system.bag, tmp_path / "retuned", figures=False)["gain_changes"]
    assert change["segment"] == SEGMENT and change["after_t_s"] == pytest.approx(set_after)
    assert change["gains"]["p1"] == 3.0 and change["gains"]["v1"] == 0.5
    assert write_report(system0.bag, tmp_path / "untouched", figures=False)["gain_changes"] == []
