"""`make demo` end to end: exactly what the Makefile runs, `.venv/bin/soft-arm launch bending
--out DIR` (the default scenario: bending on the hydrogel arm, 120 s at dt = 0.1 s, 1200
lockstep steps, the full system as separate processes over DDS), on this test's ROS domain.

The bag is read back with `rosbags` (independent of ROS) and the report's tracking figure is
held to the bound of the in-process run (bending ux NRMSE < 1 %, tests/unit/test_experiment.py).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("rosbags")

from rosbags.highlevel import AnyReader  # noqa: E402

from arm_interface import wire  # noqa: E402

N_SEGMENTS = 8
N_STEPS = 1200  # 120 s / 0.1 s
SOFT_ARM = Path(sys.executable).parent / "soft-arm"  # the console script `make venv` installs


@pytest.mark.skipif(not SOFT_ARM.exists(), reason=f"{SOFT_ARM} not installed (make venv)")
def test_make_demo_end_to_end(tmp_path, ros_domain_id):
    out = tmp_path / "demo"
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.run([str(SOFT_ARM), "launch", "bending", "--out", str(out)], env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert f"{N_STEPS}/{N_STEPS} steps" in proc.stdout, proc.stdout[-2000:]

    counts: Counter[int] = Counter()
    stamps: dict[int, set[int]] = {k: set() for k in range(1, N_SEGMENTS + 1)}
    with AnyReader([out / "bag"]) as reader:
        states = [c for c in reader.connections if (p := wire.parse_segment_topic(c.topic))
                  and p[2] == "state"]
        assert len(states) == N_SEGMENTS, [c.topic for c in reader.connections]
        for conn, _t, raw in reader.messages(connections=states):
            k = wire.parse_segment_topic(conn.topic)[1]
            msg = reader.deserialize(raw, conn.msgtype)
            counts[k] += 1
            stamps[k].add(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    for k in range(1, N_SEGMENTS + 1):
        assert counts[k] >= N_STEPS, (k, counts[k])
        assert len(stamps[k]) == N_STEPS + 1, (k, len(stamps[k]))  # t_0 .. t_1200, each once

    metrics = json.loads((out / "metrics.json").read_text())
    ux = metrics["nrmse_percent"]["ux"]
    assert 0.0 <= ux < 1.0, metrics["nrmse_percent"]
