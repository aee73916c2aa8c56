"""`soft-arm conformance --driver EXE`: check a driver (simulator, replay, real hardware) against
the wire contract of docs/hardware_driver.md, without any controller of ours.

The suite starts the driver as a subprocess with the ROS arguments `soft-arm launch --driver`
gives it (``driver_command``: the launcher's own ``wait_for_subscribers`` list among them),
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and its own ``ROS_DOMAIN_ID``, and itself plays the
eight segment controllers and the recorder (soft_arm.conformance_harness, rclpy, in this
process). One run of a few dozen lockstep steps exercises every check:

- steps 0 .. S-1: nominal; every controller answers each state with a zero command stamped with
  the state's stamp, except that the last segment answers step ``DELAY_STEP`` ``DELAY_S`` late
  (lockstep must wait for it), segment ``AUTH_SEGMENT`` first sends a command with another
  segment's tag at step ``AUTH_STEP`` (no answer: the genuine one follows ``DELAY_S`` later), at
  step S // 2 two segments first send malformed commands (NaN, wrong length, unknown names, a
  stale stamp), then the good one, and the recorder holds its acknowledgement at step
  S // 2 + 1 for ``STALL_S`` (lockstep must stop within ``record_window``);
- from step S on, segment ``SILENT_SEGMENT`` stops answering: after its bounded wait the driver
  must count it failed and keep stepping.

Throughout, the heartbeat is read on the readers' QoS and the description on the recorder's.
``realtime=True`` starts the driver a second time with ``mode:=realtime`` and judges its pace
with one segment silent. The driver is given a fresh run key (``SOFT_ARM_RUN_KEY``, as
`soft-arm launch` gives it), the suite tags every command it sends (the malformed ones too, so
that the driver rejects them for what they are) and verifies each state's tag with its segment's
key (``states_tagged``); ``authenticate=False`` (``--insecure``) gives no key and checks no tag.

Checks are named (``CHECKS``); each passes or fails with a one-line reason. ``run_conformance``
returns a :class:`ConformanceReport`; ``main`` prints its table, then, if any check failed, the
first failing rule in one line, and exits 1. What is received is judged without ROS in
soft_arm.conformance_checks, soft_arm.conformance_states and soft_arm.conformance_contract.
"""
from __future__ import annotations

import argparse
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Sequence

import rclpy
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy, qos_check_compatible

from arm_interface import command_auth, wire
from arm_interface.config import load_arm

from .conformance_checks import (  # noqa: F401 - CHECKS, CheckResult... re-exported (tests, users)
    BAD_KINDS,
    BAD_SEGMENTS,
    CHECKS,
    DELAY_S,
    DELAY_STEP,
    DIAGNOSTIC_KEYS,
    SILENT_SEGMENT,
    STAMP_TOLERANCE_NS,
    CheckResult,
    ConformanceReport,
    evaluate,
    rejections,
    reported_failed,
)
from .conformance_contract import (
    FIRST_STATE_S,
    description_result,
    heartbeat_result,
    realtime_result,
)
from .conformance_harness import (  # noqa: F401 - re-exported (tests, users)
    CONTROLLER_NODE,
    RECORDER_NODE,
    Harness,
    _State,
)
from .conformance_states import state_layout_problem  # noqa: F401 - re-exported (tests, users)

#: a command line starting the simulator node with this interpreter
DEFAULT_DRIVER = f"{shlex.quote(sys.executable)} -m cosserat_sim.ros.simulator_node"
#: s of wall time the real-time phase (--realtime) is observed after its first state
REALTIME_OBSERVE_S = 4.0
#: s of the run the driver is asked for: longer than the suite, so it is stepping at the end
RUN_DURATION_S = 3600.0


# ---- the run ----------------------------------------------------------------------------------
def driver_command(driver_cmd: str | Sequence[str], arm: str, namespace: str,
                   command_timeout: float, duration: float, mode: str = "lockstep") -> list[str]:
    """The driver's argv exactly as `soft-arm launch --driver` builds it (soft_arm.launcher.
    node_commands: ``-r __node:=simulator``, the arm parameters with 0 / '' for "the preset's",
    ``executor``, ``timing``, ``wait_for_subscribers`` naming the eight controllers and the
    recorder, ...), with this suite's mode, command timeout and duration."""
    from .launcher import LaunchSettings, node_commands

    text = driver_cmd if isinstance(driver_cmd, str) else shlex.join(driver_cmd)
    settings = LaunchSettings(arm=arm, namespace=namespace, mode=mode, duration=float(duration),
                              command_timeout_s=float(command_timeout), driver=text)
    n_segments = load_arm(arm).n_segments
    name, argv = node_commands(settings, n_segments, Path("conformance"))[-1]
    assert name == "simulator", name
    return argv


def launcher_wait_list(argv: Sequence[str]) -> str:
    """The ``wait_for_subscribers`` value in a driver's argv (as the launcher passes it)."""
    for arg in argv:
        if arg.startswith("wait_for_subscribers:="):
            return arg.split(":=", 1)[1]
    return "(none)"


def _tail(path: Path, n: int = 3000) -> str:
    try:
        return path.read_text(errors="replace")[-n:]
    except OSError:
        return ""


def _wait(pred, timeout: float, proc: subprocess.Popen | None = None, poll: float = 0.02) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        if proc is not None and proc.poll() is not None:
            return bool(pred())
        time.sleep(poll)
    return bool(pred())


def run_conformance(driver_cmd: str | Sequence[str] = DEFAULT_DRIVER, *, arm: str = "hydrogel",
                    domain_id: int = 90, steps: int = 24, namespace: str = wire.DEFAULT_NAMESPACE,
                    command_timeout: float = 0.6, startup_timeout: float = 120.0,
                    grace_s: float = 1.5, extra_env: dict[str, str] | None = None,
                    log_dir: str | Path | None = None, authenticate: bool = True,
                    realtime: bool = False, estimator: bool = False,
                    duration: float = RUN_DURATION_S) -> ConformanceReport:
    """Run the conformance suite against a driver command line.

    driver_cmd: the driver's command line (string, shell-split, or argv list); the suite appends
    the ROS arguments `soft-arm launch --driver` gives it (driver_command), with mode lockstep
    and a duration long enough that the driver is still stepping when the suite stops it.
    arm: preset name or YAML path (the driver and the suite must agree on the segments and dt).
    steps: nominal lockstep steps S (>= 8) before the silent-segment phase.
    command_timeout: the bounded lockstep wait asked of the driver, s.
    startup_timeout: how long the driver may take to advertise its state topics, s.
    grace_s: how long the suite waits after the driver advertises before subscribing, s (a driver
    that does not wait for its subscribers has lost its first states by then).
    extra_env: added to the driver's environment. log_dir: where the driver's stdout/stderr go
    (default: a new temporary directory, removed when every check passed).
    authenticate: give the driver a fresh run key (SOFT_ARM_RUN_KEY), tag the commands and
    check the states' tags (states_tagged); False: no key, no tag checked.
    realtime: start the driver a second time with mode:=realtime and judge its pacing.
    estimator: the controllers will run with estimator:=true (sparse layouts, gaps and states
    without rates are then taken: controller_layout is not judged).
    duration: the run's duration given to the driver, s (its description must say as many
    steps); the default outlasts the suite. A replay of a recorded run is given its length.
    """
    if steps < 8:
        raise ValueError(f"steps must be >= 8, got {steps}")
    t_start = time.monotonic()
    desc = load_arm(arm)
    text = driver_cmd if isinstance(driver_cmd, str) else shlex.join(driver_cmd)
    report = ConformanceReport(driver=text, arm=arm)
    results: dict[str, tuple] = {}
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.update(extra_env or {})
    for name in (command_auth.RUN_KEY_ENV, command_auth.SEGMENT_KEY_ENV):
        env.pop(name, None)  # the driver holds this run's key or none, never an inherited one
    run_key = command_auth.new_run_key() if authenticate else None
    if run_key is not None:
        env[command_auth.RUN_KEY_ENV] = run_key
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # for this process's own participant
    own_log_dir = log_dir is None
    log_dir = (Path(tempfile.mkdtemp(prefix="soft_arm_conformance_")) if own_log_dir
               else Path(log_dir))
    log_dir.mkdir(parents=True, exist_ok=True)
    err_path = log_dir / "driver.stderr"
    argv = driver_command(driver_cmd, arm, namespace, command_timeout, duration)

    def lockstep(h, proc):
        _exercise(h, proc, desc, namespace, steps, command_timeout, startup_timeout, grace_s,
                  results, launcher_wait_list(argv), duration)

    harness = _phase(argv, env, log_dir / "driver", domain_id, desc, namespace, steps, run_key,
                     results, lockstep, estimator=estimator)
    if realtime:
        rt_argv = driver_command(driver_cmd, arm, namespace, command_timeout, duration,
                                "realtime")
        rt = {}
        _phase(rt_argv, env, log_dir / "driver_realtime", domain_id, desc, namespace, steps,
               run_key, rt, lambda h, proc: _exercise_realtime(h, proc, namespace,
                                                               startup_timeout, rt),
               realtime=True, estimator=estimator)
        ok, reason = rt.get("realtime", (False, "not reached"))
        if not rt["shutdown"][0]:
            ok, reason = False, f"{reason}; mode:=realtime: {rt['shutdown'][1]}"
        results["realtime"] = (ok, reason)
    else:
        results["realtime"] = (True, "not checked (lockstep only: --realtime checks it)")
    report.driver_log = _tail(err_path)
    if harness is not None and harness.errors:
        report.driver_log = ("suite callback errors: " + "; ".join(harness.errors[:3]) + "\n"
                             + report.driver_log)
    for name, _ in CHECKS:
        ok, reason, *warn = results.get(name, (False, "not reached (an earlier stage failed)"))
        report.checks.append(CheckResult(name, ok, reason, bool(warn and warn[0])))
    report.steps_seen = len(harness.states[1]) if harness is not None else 0
    report.wall_time_s = time.monotonic() - t_start
    if report.passed and own_log_dir:
        shutil.rmtree(log_dir, ignore_errors=True)
    else:
        report.log_dir = str(log_dir)
    return report


def _phase(argv, env, log_stem: Path, domain_id, desc, namespace, steps, run_key, results,
           exercise, realtime: bool = False, estimator: bool = False) -> Harness | None:
    """Start the driver, play the roles in a context of their own, run ``exercise(h, proc)``,
    then stop the driver (``results["shutdown"]``). Returns the harness (None: it never came)."""
    with open(f"{log_stem}.stdout", "wb") as out, open(f"{log_stem}.stderr", "wb") as err:
        proc = subprocess.Popen(argv, env=env, stdout=out, stderr=err, start_new_session=True)
    context = rclpy.Context()
    harness = None
    try:
        rclpy.init(context=context, domain_id=domain_id)
        harness = Harness(context, desc, namespace, steps, run_key, realtime=realtime,
                          estimator=estimator)
        exercise(harness, proc)
    finally:
        results["shutdown"] = _stop_driver(proc)
        if harness is not None:
            harness.close()
        rclpy.try_shutdown(context=context)
    return harness


def _stop_driver(proc: subprocess.Popen) -> tuple[bool, str]:
    if proc.poll() is not None:
        return False, f"the driver had already exited (code {proc.returncode}) before SIGINT"
    proc.send_signal(signal.SIGINT)
    try:
        code = proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5)
        return False, "the driver did not exit within 10 s of SIGINT (killed)"
    return True, f"exited with code {code} after SIGINT"


def _advertised(h: Harness, ns: str) -> bool:
    return all(h.observer.get_publishers_info_by_topic(wire.state_topic(k, ns)) for k in h.segments)


def _exercise(h: Harness, proc, desc, ns, steps, command_timeout, startup_timeout, grace_s, results,
              wait_list: str, duration: float = RUN_DURATION_S) -> None:
    """Drive the phases and fill ``results`` (check name -> (passed, reason))."""
    probe = h.observer
    state_topics = {k: wire.state_topic(k, ns) for k in h.segments}

    def unadvertised():  # the first state topics without a publisher
        return [t for t in state_topics.values() if not probe.get_publishers_info_by_topic(t)][:3]

    if not _wait(lambda: _advertised(h, ns), startup_timeout, proc):
        why = (f"driver exited with code {proc.returncode}" if proc.poll() is not None
               else f"no publisher on {unadvertised()} "
                    f"after {startup_timeout:.0f} s")
        results["driver_starts"] = (False, why)
        return
    results["driver_starts"] = (True, f"{len(state_topics)} state topics advertised")
    _check_endpoints(h, ns, results)

    time.sleep(grace_s)  # a driver that does not wait for subscribers starts stepping now
    h.subscribe_controllers()
    time.sleep(0.5)  # controllers matched, recorder not yet: the driver must still wait
    h.subscribe_recorder()
    subscribed = time.monotonic()
    stall = max(10.0, 6.0 * command_timeout)

    def progress_wait(target: int, segments=None) -> bool:
        """Wait until step ``target`` is received on ``segments``; False on a stall or an exit."""
        while h.max_step(segments) < target:
            last = h.last_state_wall()
            if proc.poll() is not None:
                return False
            if not last and time.monotonic() - subscribed > FIRST_STATE_S:
                h.first_state_problem = (
                    f"no state {FIRST_STATE_S:g} s after the controllers and the recorder "
                    f"subscribed: wait_for_subscribers:={wait_list} is matched with one "
                    f"controller and the recorder on each state topic (2 readers) and a "
                    f"controller on each command topic (section 6)")
                return False
            if last and time.monotonic() - last > stall:
                return False
            time.sleep(0.02)
        return True

    nominal_ok = progress_wait(steps - 1)
    others = [k for k in h.segments if k != SILENT_SEGMENT]
    extra = 3
    silent_ok = nominal_ok and progress_wait(steps + extra, others)
    if silent_ok:  # diagnostics come at their own period: wait (stepping on) for the evidence
        _wait(lambda: reported_failed(h) and rejections(h)[0] >= 3 * len(BAD_SEGMENTS), 3.0, proc)
    evaluate(h, proc, desc, steps, extra, command_timeout, nominal_ok, silent_ok, results)
    results["heartbeat"] = _heartbeat(h)
    with h.lock:
        texts = list(h.description)
    results["description"] = description_result(
        texts, wire.normalize_namespace(ns) + wire.DESCRIPTION_SUFFIX, h.document_key, desc.dt,
        round(duration / desc.dt), desc.n_segments)


def _heartbeat(h: Harness) -> tuple[bool, str]:
    publishers = []
    for info in h.observer.get_publishers_info_by_topic(h.alive_topic):
        compatible, why = qos_check_compatible(info.qos_profile, h.alive_qos)
        publishers.append((info.node_name, info.topic_type,
                           compatible.name != "ERROR", why))
    with h.lock:
        beats = list(h.beats)
        first = min((v[0].wall for v in h.states.values() if v), default=None)
    return heartbeat_result(publishers, beats, first, time.monotonic())


def _exercise_realtime(h: Harness, proc, ns, startup_timeout, results) -> None:
    """mode:=realtime: every role at once, SILENT_SEGMENT never answering; observe the pace."""
    if not _wait(lambda: _advertised(h, ns), startup_timeout, proc):
        results["realtime"] = (False, f"mode:=realtime: the driver did not advertise its states "
                                      f"(exit code {proc.poll()})")
        return
    h.subscribe_controllers()
    h.subscribe_recorder()
    if not _wait(lambda: h.max_step() >= 0, FIRST_STATE_S, proc):
        results["realtime"] = (False, "mode:=realtime: no state after the handshake")
        return
    first = time.monotonic()
    _wait(lambda: False, REALTIME_OBSERVE_S, proc)
    with h.lock:
        states = {k: list(v) for k, v in h.states.items()}
    results["realtime"] = realtime_result(states, h.dt_ns, SILENT_SEGMENT, time.monotonic() - first)


def _check_endpoints(h: Harness, ns: str, results) -> None:
    bad = []
    for k in h.segments:
        for info in h.observer.get_publishers_info_by_topic(wire.state_topic(k, ns)):
            q = info.qos_profile
            if info.topic_type != wire.STATE_TYPE:
                bad.append(f"segment {k}: type {info.topic_type}")
            if q.reliability != ReliabilityPolicy.RELIABLE:
                bad.append(f"segment {k}: reliability {q.reliability.name}")
            if q.durability != DurabilityPolicy.VOLATILE:
                bad.append(f"segment {k}: durability {q.durability.name}")
    results["state_topics"] = (not bad,
                               "; ".join(bad[:4])
                               or "JointState, reliable, volatile on every segment")

    def subscribed() -> bool:
        return all(h.observer.get_subscriptions_info_by_topic(wire.command_topic(k, ns))
                   for k in h.segments)

    _wait(subscribed, 5.0)
    bad = []
    for k in h.segments:
        infos = h.observer.get_subscriptions_info_by_topic(wire.command_topic(k, ns))
        if not infos:
            bad.append(f"segment {k}: nobody subscribes to {wire.command_topic(k, ns)}")
        for info in infos:
            if info.topic_type != wire.COMMAND_TYPE:
                bad.append(f"segment {k}: type {info.topic_type}")
            if info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL:
                bad.append(f"segment {k}: transient-local reader does not match volatile commands")
    results["command_topics"] = (not bad,
                                 "; ".join(bad[:4]) or "JointState readers on every command topic")


def first_failure_line(report: ConformanceReport) -> str:
    """The CLI's last line when a check failed: the first failing rule (the others often follow
    from it), in one line."""
    tags = report.check("states_tagged")
    if not tags.passed:  # what a driver author must fix first
        return f"soft-arm conformance: {tags.reason}"
    first = report.failed[0]
    return f"soft-arm conformance: FAIL {first.name} ({dict(CHECKS)[first.name]}): {first.reason}"


# ---- CLI --------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="soft-arm conformance",
                                description="Check a driver against the wire contract "
                                            "(docs/hardware_driver.md).")
    p.add_argument("--driver", default=DEFAULT_DRIVER,
                   help="command line starting the driver (default: the simulator node)")
    p.add_argument("--arm", default="hydrogel", help="arm preset or YAML path (default hydrogel)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID of the run (default: $ROS_DOMAIN_ID, else 90 + pid %% 10)")
    p.add_argument("--steps", type=int, default=24,
                   help="nominal lockstep steps (default 24, >= 8)")
    p.add_argument("--namespace", default=wire.DEFAULT_NAMESPACE)
    p.add_argument("--command-timeout", type=float, default=0.6,
                   help="bounded lockstep wait asked of the driver, s")
    p.add_argument("--log-dir", default=None,
                   help="keep the driver's stdout/stderr here (default: a temporary "
                        "directory, removed when every check passed)")
    p.add_argument("--insecure", action="store_true",
                   help="give the driver no run key and check no tag (default: a fresh key in "
                        "SOFT_ARM_RUN_KEY; every state must carry its segment's tag)")
    p.add_argument("--realtime", action="store_true",
                   help="also start the driver with mode:=realtime and check its pacing")
    p.add_argument("--estimator", action="store_true",
                   help="the controllers will run with estimator:=true: sparse layouts, gaps and "
                        "states without rates are taken")
    args = p.parse_args(argv)
    if args.domain_id is None:
        env = os.environ.get("ROS_DOMAIN_ID", "")
        args.domain_id = int(env) if env.isdigit() else 90 + os.getpid() % 10
    report = run_conformance(args.driver, arm=args.arm, domain_id=args.domain_id, steps=args.steps,
                             namespace=args.namespace, command_timeout=args.command_timeout,
                             log_dir=args.log_dir,
                             authenticate=not args.insecure, realtime=args.realtime,
                             estimator=args.estimator)
    print(report.table())
    if not report.passed:
        print(f"\ndriver output: {report.log_dir}/driver.std{{out,err}}; stderr tail:\n"
              + report.driver_log[-1500:])
        print(first_failure_line(report))
    return 0 if report.passed else 1


if __name__ == "__main__":
    sys.exit(main())
