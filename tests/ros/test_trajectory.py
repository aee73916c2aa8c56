"""reference_gen.trajectory: keyframe files, minimum-jerk interpolation, and the refusal of bad
files with one line naming the keyframe and the field."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from arm_interface.config import load_arm
from reference_gen.sources import build_source
from reference_gen.trajectory import TrajectoryError, load_trajectory

ARM = load_arm("hydrogel")
NODES = np.arange(ARM.n_nodes + 1)
EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "trajectories" / "wave.yaml"


def write(tmp_path: Path, text: str, name: str = "t.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_the_example_file_loads_starts_at_rest_and_hits_every_keyframe():
    tr = load_trajectory(EXAMPLE, ARM)
    assert tr.times[0] == 0.0 and np.all(tr.strains[0] == [0, 0, 1, 0, 0, 0])
    x, xt, xtt = tr.evaluate(tr.times, NODES)
    assert np.array_equal(x, tr.strains)
    assert not xt.any() and not xtt.any()
    assert tr.duration == 16.0
    # per-segment values are constant across a segment's nodes
    for k in range(1, ARM.n_segments + 1):
        rows = ARM.segment_nodes(k)
        assert np.all(tr.strains[:, rows] == tr.strains[:, rows[:1]])


def test_between_keyframes_the_path_is_minimum_jerk_with_analytic_derivatives():
    tr = load_trajectory(EXAMPLE, ARM)
    t = np.linspace(0.0, 12.0, 12001)
    x, v, a = tr.evaluate(t, [5, 45, 75])
    dt = t[1] - t[0]
    assert np.abs(np.gradient(x, dt, axis=0) - v)[2:-2].max() < 1e-4 * np.abs(v).max()
    assert np.abs(np.gradient(v, dt, axis=0) - a)[2:-2].max() < 5e-3 * np.abs(a).max()
    # the midpoint of a rest-to-rest quintic is halfway, with the peak rate 15/8 of the mean
    i, j = 1, 2
    mid = 0.5 * (tr.times[i] + tr.times[j])
    xm, vm, _ = tr.evaluate(mid, NODES)
    assert np.allclose(xm, 0.5 * (tr.strains[i] + tr.strains[j]), atol=1e-13)
    assert np.allclose(vm, 15 / 8 * (tr.strains[j] - tr.strains[i]) / (tr.times[j] - tr.times[i]),
                       atol=1e-12)


def test_csv_and_yaml_of_the_same_keyframes_agree(tmp_path):
    yaml_path = write(tmp_path, "per: segment\nkeyframes:\n  - t: 1.5\n"
                      "    ux: [1, 2, 3, 4, 5, 6, 7, 8]\n    uz: 2.5\n")
    rows = "\n".join(f"1.5,{k},{k},{2.5}" for k in range(1, 9))
    csv_path = write(tmp_path, f"# comment\nt,segment,ux,uz\n{rows}\n", "t.csv")
    a, b = load_trajectory(yaml_path, ARM), load_trajectory(csv_path, ARM)
    assert np.array_equal(a.times, b.times) and np.array_equal(a.strains, b.strains)


def test_per_node_keyframes_and_the_rebuild_from_the_description(tmp_path):
    values = ", ".join(str(0.1 * j) for j in range(1, ARM.n_nodes + 1))
    tr = load_trajectory(write(tmp_path, f"per: node\nduration: 4\nkeyframes:\n  - t: 2\n"
                               f"    uy: [{values}]\n"), ARM)
    assert tr.strains[-1, 7, 4] == pytest.approx(0.7)
    assert np.array_equal(tr.strain_field(2.0, ARM.arc_length(NODES)), tr.evaluate(2.0, NODES)[0])
    rebuilt = build_source(json.loads(json.dumps(tr.description())), ARM)
    t = np.linspace(0, 4, 41)
    for p, q in zip(tr.evaluate(t, NODES), rebuilt.evaluate(t, NODES)):
        assert np.array_equal(p, q)


@pytest.mark.parametrize("text, where, field", [
    ("keyframes:\n  - t: 1\n    uw: 3\n", "keyframe 0 (t = 1 s)", "field uw"),
    ("keyframes:\n  - t: 2\n    ux: 1\n  - t: 2\n    ux: 2\n", "keyframe 1 (t = 2 s)", "field t"),
    ("keyframes:\n  - t: 2\n    ux: 1\n  - t: 1\n    ux: 2\n", "keyframe 1 (t = 1 s)", "field t"),
    ("keyframes:\n  - t: 1\n    ux: 9000\n", "keyframe 0 (t = 1 s)", "field ux"),
    ("keyframes:\n  - t: 1\n  - t: 3\n    vx: 30\n", "keyframe 1 (t = 3 s)", "field vx"),
    ("keyframes:\n  - t: 1\n    vz: 0\n", "keyframe 0 (t = 1 s)", "field vz"),
    ("keyframes:\n  - t: 1\n    uy: .nan\n", "keyframe 0 (t = 1 s)", "field uy"),
    ("keyframes:\n  - t: 1\n    uy: [1, 2]\n", "keyframe 0 (t = 1 s)", "field uy"),
    ("keyframes:\n  - ux: 1\n", "keyframe 0", "field t"),
    ("keyframes:\n  - t: .nan\n    ux: 1\n", "keyframe 0", "field t"),
    ("per: segment\n", "", "field keyframes"),
    ("per: joint\nkeyframes:\n  - t: 1\n", "", "field per"),
    ("keyframes:\n  - t: 0\n    ux: 1\n", "keyframe 0 (t = 0 s)", "at rest"),
])
def test_a_bad_yaml_file_is_refused_naming_the_keyframe_and_the_field(tmp_path, text, where,
                                                                      field):
    path = write(tmp_path, text)
    with pytest.raises(TrajectoryError) as info:
        load_trajectory(path, ARM)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    assert where in message and field in message


@pytest.mark.parametrize("text, expected", [
    ("t,segment,ux\n1,1,2\n", "keyframe 0 (t = 1 s): field ux: missing or NaN for segment 2"),
    ("t,segment,ux\n1,9,2\n", "keyframe 0 (t = 1 s): field segment: 9 is not in 1..8"),
    ("t,segment,qx\n1,1,2\n", "header: field qx: unknown component"),
    ("t,segment,ux\n1,1,abc\n", "line 2: not a number"),
])
def test_a_bad_csv_file_is_refused_naming_the_keyframe_and_the_field(tmp_path, text, expected):
    with pytest.raises(TrajectoryError, match=expected.replace("(", r"\(").replace(")", r"\)")):
        load_trajectory(write(tmp_path, text, "t.csv"), ARM)


def test_the_cli_refuses_a_bad_file_with_one_line_and_exit_2(tmp_path):
    path = write(tmp_path, "keyframes:\n  - t: 1\n    ux: [1, 2, 3]\n")
    proc = subprocess.run([sys.executable, "-m", "soft_arm.cli", "run", "trajectory",
                           "--reference", str(path), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "keyframe 0 (t = 1 s)" in lines[0] and "field ux" in lines[0]
    assert not (tmp_path / "out" / "metrics.json").exists()
