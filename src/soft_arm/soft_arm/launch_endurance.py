"""Launches in a row, alternately run to their end and stopped by Ctrl-C (SIGINT to the
launcher) mid-run, counting every launch that did not end cleanly: a non-zero exit, or a node
the launcher had to stop harder than SIGINT (its "sent SIGTERM/SIGKILL" line). A figure, not a
pass/fail: a loaded machine is part of what it measures.

    python -m soft_arm.launch_endurance --launches 30 [--launcher soft-arm|ros2] [--json FILE]

``--launcher ros2`` runs ``ros2 launch soft_arm soft_arm.launch.py`` (a ROS 2 install with
ros2cli and launch on PATH: they are not on PyPI). Each launch gets its own output folder and
ROS_DOMAIN_ID (from ``--domain-id``, default ROS_DOMAIN_ID); every process is ended by PID.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

#: a progress line: the launcher's "step i/n", or the simulator's own "progress i/n" (ros2 launch)
_STEP = re.compile(r"\b(?:step|progress) (\d+)/(\d+)")
#: a node stopped harder than SIGINT, by either launcher, or one that died
_HARDER = re.compile(r"sent (SIGTERM|SIGKILL) to|sending signal 'SIG(TERM|KILL)'|"
                     r"process has died")
LAUNCH_TIMEOUT_S = 300.0


@dataclass
class LaunchEnd:
    """One launch: how it was ended, its exit status, the lines that say a node was stopped
    harder than SIGINT, its wall time (s)."""

    index: int
    ending: str  #: "normal" or "ctrl-c"
    exit_code: int | None
    harder_stops: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    stopped_at_step: int | None = None

    @property
    def clean(self) -> bool:
        return self.exit_code == 0 and not self.harder_stops


def _command(launcher: str, scenario: str, mode: str, duration: float, n_nodes: int, out: Path,
             domain_id: int) -> list[str]:
    if launcher == "ros2":
        return ["ros2", "launch", "soft_arm", "soft_arm.launch.py", f"scenario:={scenario}",
                f"mode:={mode}", f"duration:={duration}", f"output:={out / 'bag'}"]
    return [sys.executable, "-m", "soft_arm.launcher", scenario, "--mode", mode, "--duration",
            str(duration), "--N", str(n_nodes), "--out", str(out), "--domain-id",
            str(domain_id), "--no-figures"]


def run_one(index: int, ending: str, command: list[str], env: dict[str, str],
            stop_step: int) -> LaunchEnd:
    """One launch, ended normally or by SIGINT once its progress passed ``stop_step``."""
    t0 = time.monotonic()
    proc = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    lines: list[str] = []
    stopped: list[int] = []

    def pump() -> None:
        for line in proc.stdout:
            lines.append(line)
            m = _STEP.search(line)
            if m and ending == "ctrl-c" and not stopped and int(m.group(1)) >= stop_step:
                stopped.append(int(m.group(1)))
                proc.send_signal(signal.SIGINT)

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    try:
        code = proc.wait(timeout=LAUNCH_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        code = None
    reader.join(timeout=5.0)
    try:  # whatever the launcher left behind, by its process group
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    harder = [ln.strip() for ln in lines if _HARDER.search(ln)]
    return LaunchEnd(index, ending, code, harder, time.monotonic() - t0,
                     stopped[0] if stopped else None)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m soft_arm.launch_endurance",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--launches", type=int, default=30)
    parser.add_argument("--launcher", choices=("soft-arm", "ros2"), default="soft-arm")
    parser.add_argument("--scenario", default="torsion")
    parser.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime",
                        help="realtime: each launch lasts its duration, so a Ctrl-C lands "
                             "mid-run")
    parser.add_argument("--duration", type=float, default=5.0, help="s of arm time per launch")
    parser.add_argument("--N", type=int, default=16, help="nodes (soft-arm launch only)")
    parser.add_argument("--stop-step", type=int, default=20,
                        help="the Ctrl-C launches are stopped once past this step")
    parser.add_argument("--domain-id", type=int,
                        default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0))
    parser.add_argument("--json", type=Path, help="write every launch's end here")
    args = parser.parse_args(argv)
    if args.launches < 1:
        parser.error("--launches must be >= 1")
    if args.launcher == "ros2" and shutil.which("ros2") is None:
        print("launch_endurance: error: ros2 not found on PATH (ros2cli and launch come with a "
              "ROS 2 install, not from PyPI)", file=sys.stderr)
        return 2
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_DOMAIN_ID=str(args.domain_id), PYTHONUNBUFFERED="1")
    ends = []
    with tempfile.TemporaryDirectory(prefix="soft-arm-endurance-") as scratch:
        for i in range(args.launches):
            ending = "normal" if i % 2 == 0 else "ctrl-c"
            out = Path(scratch) / f"run{i}"
            command = _command(args.launcher, args.scenario, args.mode, args.duration, args.N,
                               out, args.domain_id)
            end = run_one(i, ending, command, env, args.stop_step)
            ends.append(end)
            print(f"launch {i + 1}/{args.launches} ({ending}): exit {end.exit_code}, "
                  f"{len(end.harder_stops)} harder stops, {end.wall_s:.1f} s"
                  + ("" if end.clean else f": {end.harder_stops[:2]}"), flush=True)
    unclean = [e for e in ends if not e.clean]
    summary = {"launcher": args.launcher, "launches": len(ends),
               "normal": sum(e.ending == "normal" for e in ends),
               "ctrl_c": sum(e.ending == "ctrl-c" for e in ends),
               "nonzero_exits": sum(e.exit_code != 0 for e in ends),
               "harder_stops": sum(len(e.harder_stops) for e in ends),
               "unclean": len(unclean), "ends": [asdict(e) for e in ends]}
    if args.json:
        args.json.write_text(json.dumps(summary, indent=1) + "\n")
    print(f"{len(ends)} launches ({args.launcher}: {summary['normal']} normal ends, "
          f"{summary['ctrl_c']} Ctrl-C): {summary['nonzero_exits']} non-zero exits, "
          f"{summary['harder_stops']} nodes stopped harder than SIGINT")
    return 0


if __name__ == "__main__":
    sys.exit(main())
