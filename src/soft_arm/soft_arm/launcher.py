"""`soft-arm launch SCENARIO`: the distributed system, one process per node, over DDS.

Starts the bag recorder, the reference node, one segment controller per segment and the
simulator (or ``--driver EXE``, any executable that speaks the wire contract) as separate
processes (soft_arm.launch_settings: their command lines and keys; soft_arm.launch_children:
their logs and stops), each on this host only (arm_interface.dds_transport: loopback UDP by
default, ``--transport shm`` for rmw's LOCALHOST setup) and with the run's ``ROS_DOMAIN_ID``.
The driver waits until every controller and the recorder are matched before step 0. The
launcher follows the run on the wire, not on anyone's stdout (soft_arm.launch_monitor: the
driver's heartbeat, states and driver status on /diagnostics), so a driver that prints nothing
is shown starting, progressing and finishing like the simulator. A driver
silent for the bound (no heartbeat, state or status: stopped, hung) is stopped (SIGTERM, then
SIGKILL), then the other nodes, and the run ends incomplete. At the end (the driver exits) or on
Ctrl-C every process is stopped by PID: SIGINT, then SIGTERM, then SIGKILL after a timeout each.
Then the report is written from the bag alone (soft_arm.report) and the summary said
(soft_arm.launch_summary): an incomplete run leads with its reason, the first failing node's
own line, and its figures are marked partial.

Each run draws a key (arm_interface.command_auth): the simulator or the ``--driver`` gets the run
key, controller k its own segment key, through the environment, so a process outside the run
cannot steer a segment; the launcher then believes only the driver's signed statuses and tagged
states. A driver whose states do not carry the run key's tags stops the run with one line
(soft_arm.driver_auth); ``--insecure`` runs without keys, and metrics.json says
``"authenticated": false``.

`soft-arm launch goal` holds the rest pose and takes goals while it runs (`soft-arm goal`,
reference_gen.goal_server; ``--goals FILE`` adds a schedule before step 0), for ``--duration``
(default reference_gen.ros.GOAL_DEFAULT_DURATION_S) or until Ctrl-C (then, as for any
interrupted run, ``soft-arm report BAG --allow-incomplete``); `soft-arm launch trajectory
--trajectory FILE` plays a keyframes file.

Exit status (soft_arm.exit_codes): 0 when the driver finished, every node exited cleanly and
the bag holds every sample (n_steps + 1 states per segment, and as many backbones), or on Ctrl-C
(a clean stop, the bag closed, no report); 1 when the driver failed (its own status 2 at
start-up is kept); 2 for a bad setting; 3 when the report failed or no bag was written; 4 when
the run is incomplete (the bag lacks samples, no segment was controlled) or another node failed;
5 when a required node exited during start-up or the driver gave no sign of life in time; 6 when
the driver's states are not tagged with the run key; 7 when the driver stalled mid-run.

Output directory layout (``--out DIR``): ``DIR/bag`` (rosbag2 MCAP), ``DIR/metrics.json`` and
figures (the report), ``DIR/logs/<node>.log`` (each process's stdout and stderr).
"""
from __future__ import annotations

import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from . import exit_codes
from .launch_children import STALLED_STOP, Child, Children, ends_within, exit_text, tail
from .launch_settings import (  # noqa: F401
    CONTROLLER_MODULE,
    MODES,
    PACKAGES,
    RECORDER_MODULE,
    REFERENCE_MODULE,
    SCENARIOS,
    SIMULATOR_MODULE,
    LaunchSettings,
    build_parser,
    check_settings,
    child_pythonpath,
    keyed_env,
    node_commands,
    resolve_settings,
    ros_args,
    settings_from_args,
)

#: s a stalled driver is given to act on SIGTERM before SIGKILL (one stopped by SIGSTOP cannot)
STALL_TERM_GRACE_S = 2.0
#: s beyond the driver's own start-up timeout before a driver that never gave a sign of life is
#: taken for hung (it exits by itself when its handshake times out)
SILENT_START_MARGIN_S = 30.0
#: s a driver that gave its last status (finished, failed, stopped) is given to exit, and one
#: that published its last step may be silent (its statuses may not be believed: unsigned)
ENDING_GRACE_S = 15.0
#: s a recorder is given to close its bag by itself after the driver ended (it does once the
#: driver is gone from the graph for 1.2 s)
RECORDER_DRAIN_S = 4.0
#: s a node that exited cleanly is given to be followed by the driver (it saw the driver go)
FOLLOW_S = 2.0


@dataclass
class LaunchResult:
    """What a run left behind."""

    exit_code: int  #: the launcher's exit status (soft_arm.exit_codes)
    simulator_code: int | None
    bag: Path | None
    report_dir: Path | None
    metrics: dict | None
    steps_done: int
    steps_total: int
    steps_per_s: float | None
    wall_time_s: float
    logs: Path
    authenticated: bool = True  #: whether the run had a run key (tags on)
    error: str | None = None  #: the one line that ended the run early, if any


def stall_bound_s(view, command_timeout_s: float) -> float:
    """s of silence after which the driver is taken for stalled: the heartbeat's timeout, as
    every other node takes it; a driver without a heartbeat may be silent through a whole
    lockstep wait for a command, so it gets that wait on top."""
    from arm_interface.ros_liveness import DRIVER_HEARTBEAT_TIMEOUT_S

    if view.beats:
        return DRIVER_HEARTBEAT_TIMEOUT_S
    return DRIVER_HEARTBEAT_TIMEOUT_S + command_timeout_s


@dataclass
class _Plan:
    """What Launch.run starts from (Launch._prepare)."""

    arm: object  #: the checked ArmDescription
    resolved: dict  #: the run's resolved settings (duration, ...)
    n_steps: int
    lock: object  #: soft_arm.domain_lock.DomainLock, held for the run
    logs: Path
    bag: Path | None
    env: dict[str, str]
    run_key: str | None


class Launch:
    """The processes of one run; ``run()`` starts, follows and stops them."""

    def __init__(self, settings: LaunchSettings):
        self.s = settings
        self.procs = Children(self._say, settings.mode == "realtime",
                              settings.realtime_priority)
        self.children = self.procs.all
        self.progress = (0, 0, None)  #: done, total, steps/s (from the wire)
        #: time.monotonic() when the last step was seen (None before): the end of the stepping,
        #: which the processes' exit follows by a second or more
        self.stepped_until: float | None = None
        self.interrupted = False
        self.killed = None  #: the fault drill's (step, t) once done
        self._shown = (-1, 0.0, False, False)  # step, when, started said, end said
        self._exited_at: dict[str, float] = {}

    def _env(self) -> dict[str, str]:
        from arm_interface.dds_transport import transport_environment

        env = transport_environment(dict(os.environ), self.s.transport)
        if self.s.domain_id is not None:
            env["ROS_DOMAIN_ID"] = str(int(self.s.domain_id))
        env["PYTHONPATH"] = child_pythonpath()
        env["PYTHONUNBUFFERED"] = "1"
        from arm_interface.ros_lifecycle import PARENT_PID_ENV

        env[PARENT_PID_ENV] = str(os.getpid())  # the children stop when the launcher dies
        return env

    def _say(self, text: str) -> None:
        if not self.s.quiet:
            print(f"[soft-arm launch] {text}", flush=True)

    def stop(self, children, grace_s: float = 5.0) -> None:
        """SIGINT, then SIGTERM, then SIGKILL (each after ``grace_s``), by PID."""
        self.procs.stop(children, grace_s)

    def _show(self, view, driver: str) -> None:
        """The progress lines: the start, a step line at most every 0.5 s, the end."""
        step, when, started, ended = self._shown
        now = time.monotonic()
        self.progress = (max(view.step, 0), view.total, view.rate)
        self.stepped_until = view.stepped_until
        if view.started and not started:
            started = True
            self._say(f"{driver}: started (its step 0 is on the wire)")
        if view.step > step and (now - when >= 0.5 or view.step >= view.total):
            step, when = view.step, now
            pct = 100.0 * step / view.total if view.total else 0.0
            rate = "" if view.rate is None else f", {view.rate:.1f} steps/s"
            self._say(f"step {step}/{view.total} ({pct:.0f} %){rate}")
        if not ended and (view.finished or view.failed or view.stopped):
            ended = True
            self._say(f"{driver}: {view.status['message']}")
        self._shown = (step, when, started, ended)

    def _maybe_kill(self, view) -> None:
        """Fault drill (--kill-segment K --kill-at T): SIGKILL controller K, by PID, once."""
        s = self.s
        if not s.kill_segment or self.killed is not None:
            return
        done = max(view.step, 0)
        t = done * (s.dt or self._dt)
        if t < s.kill_at_s:
            return
        c = self.procs.kill_for_drill(f"segment_controller_{s.kill_segment}")
        if c is not None:
            self.killed = (done, t)
            self._say(f"fault drill: SIGKILL {c.name} (pid {c.proc.pid}) at step {done}, "
                      f"t = {t:.3f} s")

    def _watch_nodes(self, sim: Child, view, failures: list[Child]) -> bool:
        """Say each node that exited before the driver; True when one did during start-up (the
        run cannot go on: stop at once)."""
        now = time.monotonic()
        for c in self.children:
            if c is sim or c.reported or c.proc.poll() is None:
                continue
            if c.proc.returncode == 0:
                # a node that saw the driver go: the driver's own exit normally follows
                first = self._exited_at.setdefault(c.name, now)
                if now - first < FOLLOW_S:
                    continue
            c.reported = True
            line = f"{c.name} {exit_text(c.proc.returncode)} (log: {c.log})"
            if not view.started:
                self._say(f"{line} during start-up: stopping the run")
                self._say("".join(tail(c.log, 5)).rstrip())
                failures.append(c)
                return True
            self._say(f"{c.name} {exit_text(c.proc.returncode)} early (log: {c.log})")
            if c.proc.returncode != 0:
                failures.append(c)
        return False

    def _stalled(self, view, since: float) -> str | None:
        """The line on a driver silent for the bound (None: it is not)."""
        now = time.monotonic()
        silent = view.silent_for(now)
        if silent is None:
            if now - since > self.s.startup_timeout_s + SILENT_START_MARGIN_S:
                return (f"the driver gave no sign of life (heartbeat, state or status) in "
                        f"{now - since:.0f} s")
            return None
        bound = stall_bound_s(view, self.s.command_timeout_s)
        if view.step >= view.total > 0:
            bound = max(bound, ENDING_GRACE_S)
        if silent <= bound:
            return None
        where = (f"after step {max(view.step, 0)} of {view.total}" if view.started else
                 "during start-up")
        return (f"the driver stalled: no heartbeat, state or status for {silent:.1f} s "
                f"{where} (bound {bound:.1f} s)")

    def _prepare(self) -> "_Plan":
        """Every check of the settings, the domain's lock, the output folders and the run key,
        before any process starts."""
        s = self.s
        if s.scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {s.scenario!r}; expected one of {SCENARIOS}")
        if s.mode not in MODES:
            raise ValueError(f"unknown mode {s.mode!r}; expected one of {MODES}")
        if s.timing != "sampled":
            raise ValueError("a distributed run uses sampled timing (implicit timing puts the law "
                             "inside the solver: run it in-process with `soft-arm run`)")
        arm = check_settings(s)  # every parameter, before any process starts
        resolved = resolve_settings(s)
        self._dt = arm.dt
        n_steps = int(round(resolved["duration"] / arm.dt))
        if s.kill_segment and not 1 <= s.kill_segment <= arm.n_segments:
            raise ValueError(f"--kill-segment must be in 1..{arm.n_segments}, got {s.kill_segment}")
        from .domain_lock import DomainLock

        # before anything is made or started: a second run on this domain and namespace would
        # share every topic (soft_arm.domain_lock)
        domain = s.domain_id if s.domain_id is not None else os.environ.get("ROS_DOMAIN_ID")
        lock = DomainLock(int(domain or 0), s.namespace)
        out = Path(s.out)
        out.mkdir(parents=True, exist_ok=True)
        logs = out / "logs"
        logs.mkdir(exist_ok=True)
        bag = out / "bag" if s.record else None
        if bag is not None and bag.exists():
            raise FileExistsError(f"{bag} exists: choose another --out or remove it")
        env = self._env()
        from arm_interface import command_auth

        run_key = command_auth.new_run_key() if s.authenticate else None
        if run_key is None:
            from .driver_auth import INSECURE_WARNING

            print(f"[soft-arm launch] {INSECURE_WARNING}", file=sys.stderr, flush=True)
        return _Plan(arm, resolved, n_steps, lock, logs, bag, env, run_key)

    def run(self) -> LaunchResult:
        s = self.s
        plan = self._prepare()
        arm, resolved, n_steps, lock = plan.arm, plan.resolved, plan.n_steps, plan.lock
        logs, bag, env, run_key = plan.logs, plan.bag, plan.env, plan.run_key
        monitor = None
        untagged: str | None = None
        stalled: str | None = None
        t0 = time.monotonic()
        sim = None
        failures: list[Child] = []  #: nodes that failed, in the order seen
        startup_failed = False
        previous = signal.getsignal(signal.SIGINT)
        previous_term = signal.getsignal(signal.SIGTERM)

        def on_signal(signum, frame):
            self.interrupted = True

        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
        try:
            self._say(f"{s.scenario} on {s.arm} ({s.mode}), ROS_DOMAIN_ID="
                      f"{env.get('ROS_DOMAIN_ID', '0')}, logs in {logs}")
            from .launch_monitor import WireMonitor

            # before the driver starts, so that its first heartbeat, states and status count
            monitor = WireMonitor(arm.n_segments, s.namespace,
                                  int(env.get("ROS_DOMAIN_ID", "0") or 0), n_steps, run_key,
                                  every_step=bool(s.kill_segment))
            for name, argv in node_commands(s, arm.n_segments, bag, resolved):
                child = self.procs.start(name, argv, keyed_env(name, env, run_key), logs)
                if name == "simulator":
                    sim = child
            since = time.monotonic()
            ended_at = None
            while not self.interrupted:
                view = monitor.poll(arm.dt)
                self._show(view, sim.name)
                if sim.proc.poll() is not None:
                    break
                untagged = monitor.verdict()
                if untagged is not None:  # said in full once, as the run's last line (main)
                    self._say("the driver's states do not verify under the run key: stopping")
                    break
                self._maybe_kill(view)
                startup_failed = self._watch_nodes(sim, view, failures)
                if startup_failed:
                    break
                if view.finished or view.failed is not None or view.stopped is not None:
                    # its last status came: silent from here on, it is exiting
                    ended_at = ended_at or time.monotonic()
                    if time.monotonic() - ended_at > ENDING_GRACE_S:
                        self._say(f"{sim.name} gave its last status but did not exit within "
                                  f"{ENDING_GRACE_S:.0f} s: stopping it")
                        break
                else:
                    stalled = self._stalled(view, since)
                    if stalled is not None:
                        self._say(f"{stalled}: stopping it (SIGTERM, then SIGKILL)")
                        break
                # the drill's step is taken at the poll: closer before it
                time.sleep(0.02 if s.kill_segment and self.killed is None else 0.1)
            if self.interrupted:
                self._say("interrupted: stopping every process (a clean stop)")
        finally:
            if stalled is not None and sim is not None:
                self.procs.stop([sim], STALL_TERM_GRACE_S, STALLED_STOP)
            recorder = [c for c in self.children if c.name == "recorder"]
            order = ([sim] if sim is not None else []) + \
                [c for c in self.children if c.name not in ("simulator", "recorder")]
            self.stop([c for c in order if c is not None])
            if recorder and not self.interrupted and sim is not None \
                    and sim.proc.returncode is not None:
                # it closes the bag itself once the driver is gone, after taking in what its
                # readers still hold (the driver's last status among it); a stop now could cut
                # that off on a loaded machine
                ends_within(recorder[0].proc, RECORDER_DRAIN_S)
            self.stop(recorder)
            if monitor is not None:
                # the driver's last status may trail its exit
                if sim is not None and sim.proc.returncode == 0 and not monitor.view.finished:
                    time.sleep(0.3)
                self._show(monitor.poll(arm.dt), sim.name if sim is not None else "driver")
                monitor.close()
            lock.release()
            signal.signal(signal.SIGINT, previous)
            signal.signal(signal.SIGTERM, previous_term)
        return self._summary(monitor.view, sim, failures, stalled, untagged, startup_failed,
                             bag, arm.n_segments, n_steps, run_key is not None,
                             time.monotonic() - t0, logs)

    def _summary(self, view, sim: Child, failures: list[Child], stalled: str | None,
                 untagged: str | None, startup_failed: bool, bag: Path | None, n_segments: int,
                 n_steps: int, authenticated: bool, wall: float, logs: Path) -> LaunchResult:
        from .launch_summary import RunEnd, bag_has_states, summarize

        s = self.s
        sim_code = sim.proc.returncode if sim is not None else None
        for c in self.children:
            if c is sim or c.reported or c.killed_by_drill or c in failures:
                continue
            rc = c.proc.returncode
            if rc not in (0, None) and not (rc < 0 and c.escalated):
                failures.append(c)
        details = []  # said after the reason of an incomplete run, which leads
        if sim_code not in (0, None) and not self.interrupted and stalled is None:
            details.append(f"{sim.name} {exit_text(sim_code)}; its log: {sim.log}")
            details.append("".join(tail(sim.log)).rstrip())
        details += [f"failed: {c.name} {exit_text(c.proc.returncode)} (log: {c.log})"
                    for c in failures]
        done = max(view.step, 0)
        rate = view.run_rate()
        result = dict(simulator_code=sim_code, bag=bag, steps_done=done, steps_total=view.total,
                      steps_per_s=rate, wall_time_s=wall, logs=logs, authenticated=authenticated)
        if stalled is not None:
            code = exit_codes.EXIT_DRIVER_STALLED
        elif startup_failed:
            code = exit_codes.EXIT_STARTUP_FAILED
        elif sim_code not in (0, None):
            # the driver's own status is kept (2: its start-up failed); a signal is a failure
            code = sim_code if sim_code > 0 else exit_codes.EXIT_DRIVER_FAILED
        elif view.failed is not None:
            code = exit_codes.EXIT_DRIVER_FAILED
        else:
            code = exit_codes.EXIT_OK
        # a run that ended within its first moments may be over before the monitor heard it:
        # states in the bag say it started all the same
        never_started = startup_failed or (not view.started and code != 0
                                           and not bag_has_states(bag, s.namespace))
        if self.interrupted or untagged is not None or never_started:
            for line in details:
                self._say(line)
        if self.interrupted:
            if bag is not None and (bag / "metadata.yaml").exists():
                self._say(f"no report of an interrupted run; for the part recorded: soft-arm "
                          f"report {bag} --allow-incomplete")
            return LaunchResult(exit_codes.EXIT_OK, report_dir=None, metrics=None, **result)
        if untagged is not None:
            self._say("no report: the controllers acted on none of the driver's states")
            return LaunchResult(exit_codes.EXIT_DRIVER_UNTAGGED, report_dir=None, metrics=None,
                                error=untagged, **result)
        if never_started:
            self._say("the run never started: no report")
            return LaunchResult(code, report_dir=None, metrics=None,
                                error=stalled, **result)
        end = RunEnd(sim, list(self.children), view, stalled, failures)
        summary = summarize(s, end, bag, n_segments, n_steps, authenticated, code, self._say,
                            details)
        result["steps_done"] = max(view.step, 0)  # the bag may show more than was heard
        return LaunchResult(summary.exit_code, report_dir=summary.report_dir,
                            metrics=summary.metrics, error=summary.error, **result)

    def _check_complete(self, bag: Path, n_segments: int, n_steps: int,
                        sim_code: int | None) -> list[str]:
        """What the bag of a finished run lacks (soft_arm.launch_summary.check_complete)."""
        from .launch_summary import check_complete

        if sim_code != 0:
            return []  # the run stopped early: the report says where
        return check_complete(bag, n_segments, n_steps, self.s.namespace, self.s.mode,
                              self.s.driver is not None, self._say)


def main(argv: list[str] | None = None) -> int:
    from .domain_lock import LockRefused

    args = build_parser().parse_args(argv)
    settings = settings_from_args(args)
    try:
        result = Launch(settings).run()
    except (ValueError, FileExistsError, LockRefused) as exc:
        from arm_interface.ros_params import one_line

        print(f"soft-arm launch: error: {one_line(exc)}", file=sys.stderr)
        return exit_codes.EXIT_BAD_SETTING
    if result.steps_per_s is not None:
        print(f"[soft-arm launch] {result.steps_done}/{result.steps_total} steps, "
              f"{result.steps_per_s:.1f} steps/s, {result.wall_time_s:.1f} s wall")
    if result.bag is not None:
        print(f"[soft-arm launch] bag: {result.bag}")
    if result.report_dir is not None:
        print(f"[soft-arm launch] report: {result.report_dir / 'metrics.json'}")
    print("[soft-arm launch] authenticated: " + (
        "yes (run key: states, commands and references tagged)" if result.authenticated else
        "NO (--insecure): any process on the ROS domain could steer a segment"))
    if result.error is not None:
        print(f"soft-arm launch: error: {result.error}", file=sys.stderr)
    return result.exit_code


if __name__ == "__main__":
    sys.exit(main())
