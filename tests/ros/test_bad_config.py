"""Bad configuration fails loudly before anything starts (DESIGN.md 6, 7).

Every executable (simulator, segment_controller, reference, recorder, replay, `soft-arm launch`,
`soft-arm run`) is started as a real subprocess with one bad parameter or a bad arm YAML; each
must exit with status 2 before it steps or publishes, quickly (no waiting for peers), with the
last line on stderr naming the key and saying what is expected.
"""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from ros_support import child_env

pytest.importorskip("rclpy")

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("arm_interface", "cosserat_sim", "segment_controller", "reference_gen", "soft_arm")
SIMULATOR = "cosserat_sim.ros.simulator_node"
CONTROLLER = "segment_controller.ros.controller_node"
REFERENCE = "reference_gen.ros.reference_node"
RECORDER = "cosserat_sim.ros.recorder_node"
REPLAY = "cosserat_sim.ros.replay_node"
CLI = "soft_arm.cli"
FAST_S = 10.0  # a bad parameter must not wait for peers (rclpy itself starts in ~1 s)


def _preset_text() -> str:
    return (REPO / "config" / "arms" / "hydrogel.yaml").read_text()


def _bad_preset(tmp_path: Path, key: str, value: str | None) -> str:
    """hydrogel.yaml with ``key: value`` (None: the key removed), written under tmp_path."""
    lines = []
    for line in _preset_text().splitlines():
        if line.split(":")[0].strip() == key:
            if value is None:
                continue
            line = f"{key}: {value}"
        lines.append(line)
    path = tmp_path / f"bad_{key}.yaml"
    path.write_text("\n".join(lines) + "\n")
    return str(path)


# (id, module, args, key named on the last stderr line, a word of what is expected)
# "{bad:KEY=VALUE}" in args becomes arm:=<hydrogel.yaml with KEY: VALUE>; "{bad:KEY}" removes KEY.
CASES = [
    ("sim-n-not-divisible", SIMULATOR, ["-p", "n_nodes:=81"], "n_nodes", "multiple"),
    ("sim-n-wrong-type", SIMULATOR, ["-p", "n_nodes:=forty"], "n_nodes", "integer"),
    ("sim-n-negative", SIMULATOR, ["-p", "n_nodes:=-8"], "n_nodes", ">= 1"),
    ("sim-dt-negative", SIMULATOR, ["-p", "dt:=-0.1"], "dt", "> 0"),
    # the plant knows neither the scenario nor the gains (DESIGN.md 1): its own keys only
    ("sim-duration-missing", SIMULATOR, [], "duration", "missing"),
    ("sim-bad-mode", SIMULATOR, ["-p", "duration:=1.0", "-p", "mode:=fast"], "mode", "lockstep"),
    ("sim-unknown-preset", SIMULATOR, ["-p", "arm:=nope"], "arm", "hydrogel, silicone_paper"),
    ("sim-yaml-negative-radius", SIMULATOR, ["{bad:base_radius=-0.003}"], "base_radius", "> 0"),
    ("sim-yaml-missing-key", SIMULATOR, ["{bad:density}"], "density", "missing"),
    ("sim-yaml-wrong-type", SIMULATOR, ["{bad:youngs_modulus=soft}"], "youngs_modulus", "number"),
    ("sim-yaml-dt-zero", SIMULATOR, ["{bad:dt=0.0}"], "dt", "> 0"),
    ("ctl-segment-out-of-range", CONTROLLER, ["-p", "segment:=9"], "segment", "1..8"),
    ("ctl-segment-missing", CONTROLLER, [], "segment", "missing"),
    ("ctl-negative-gain", CONTROLLER, ["-p", "segment:=1", "-p", "v2:=-0.5"], "v2", ">= 0"),
    ("ctl-unknown-gains", CONTROLLER, ["-p", "segment:=1", "-p", "gains:=fast"], "gains", "paper"),
    ("ctl-unknown-law-backend", CONTROLLER, ["-p", "segment:=1", "-p", "law_backend:=fortran"],
     "law_backend", "python, compiled"),
    ("ctl-negative-adaptation-time", CONTROLLER,
     ["-p", "segment:=1", "-p", "adaptation_time:=-8.0"], "adaptation_time", ">= 0"),
    ("ctl-negative-filter-noise-share", CONTROLLER,
     ["-p", "segment:=1", "-p", "filter_noise_share:=-1.0"], "estimator parameters",
     "filter_noise_share must be finite and >= 0"),
    ("ctl-n-not-divisible", CONTROLLER, ["-p", "segment:=1", "-p", "n_nodes:=50"], "n_nodes",
     "multiple"),
    ("ctl-yaml-negative-radius", CONTROLLER, ["-p", "segment:=1", "{bad:tip_radius=-0.0005}"],
     "tip_radius", "> 0"),
    ("ref-dt-wrong-type", REFERENCE, ["-p", "dt:=fast"], "dt", "number"),
    ("ref-unknown-scenario", REFERENCE, ["-p", "scenario:=twist"], "scenario", "torsion"),
    ("rec-output-missing", RECORDER, [], "output", "missing"),
    ("rec-segments-zero", RECORDER, ["-p", "output:={tmp}/bag", "-p", "arm.n_segments:=0"],
     "arm.n_segments", ">= 1"),
    ("replay-bag-missing", REPLAY, [], "bag", "missing"),
    ("replay-bad-mode", REPLAY, ["-p", "bag:={tmp}", "-p", "mode:=fast"], "mode", "lockstep"),
]

CLI_CASES = [
    ("launch-n-not-divisible", ["launch", "bending", "--N", "81"], "n_nodes", "multiple"),
    ("launch-unknown-preset", ["launch", "bending", "--arm", "nope"], "arm", "hydrogel"),
    ("launch-unknown-gains", ["launch", "bending", "--gains", "nope"], "gains", "integral"),
    ("launch-negative-gain", ["launch", "bending", "--v", "-2"], "v1", ">= 0"),
    ("launch-dt-negative", ["launch", "bending", "--dt", "-0.1"], "dt", "> 0"),
    ("launch-yaml-negative-radius", ["launch", "bending", "--arm", "{bad:base_radius=-1}"],
     "base_radius", "> 0"),
    ("launch-unknown-scenario", ["launch", "bogus"], "scenario", "bending"),
    ("run-n-not-divisible", ["run", "bending", "--N", "81", "--no-figures"], "n_nodes", "multiple"),
    ("run-negative-gain", ["run", "bending", "--p", "-1", "--no-figures"], "p1", ">= 0"),
    ("run-unknown-preset", ["run", "bending", "--arm", "nope", "--no-figures"], "arm", "hydrogel"),
]


def _expand(args: list[str], tmp_path: Path, ros: bool) -> list[str]:
    out = []
    for arg in args:
        if arg.startswith("{bad:"):
            key, _, value = arg[5:-1].partition("=")
            path = _bad_preset(tmp_path, key, value if value else None)
            out += ["-p", f"arm:={path}"] if ros else [path]
        else:
            out.append(arg.replace("{tmp}", str(tmp_path)))
    return out


def _run(argv: list[str], env: dict[str, str], cwd: Path):
    start = time.monotonic()
    proc = subprocess.run(argv, env=env, cwd=cwd, capture_output=True, text=True, timeout=60)
    return proc, time.monotonic() - start


def _check(proc, elapsed: float, key: str, expected: str) -> None:
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert lines, "nothing on stderr"
    last = lines[-1]
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert f"'{key}'" in last or f"{key}:" in last or f"argument {key}" in last, last
    assert expected in last, last
    assert elapsed < FAST_S, f"took {elapsed:.1f} s"
    assert "progress" not in proc.stdout and "started" not in proc.stdout, proc.stdout[-500:]


@pytest.mark.parametrize("module,args,key,expected",
                         [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_node_rejects_bad_config(module, args, key, expected, tmp_path, ros_domain_id):
    argv = [sys.executable, "-m", module, "--ros-args"] + _expand(args, tmp_path, ros=True)
    proc, elapsed = _run(argv, child_env(ros_domain_id), tmp_path)
    _check(proc, elapsed, key, expected)


@pytest.mark.parametrize("args,key,expected", [c[1:] for c in CLI_CASES],
                         ids=[c[0] for c in CLI_CASES])
def test_cli_rejects_bad_config(args, key, expected, tmp_path, ros_domain_id):
    out = tmp_path / "out"
    argv = [sys.executable, "-m", CLI] + _expand(args, tmp_path, ros=False) + ["--out", str(out)]
    proc, elapsed = _run(argv, child_env(ros_domain_id), tmp_path)
    _check(proc, elapsed, key, expected)
    assert not (out / "logs").exists(), "a process was started"
