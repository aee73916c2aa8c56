"""What `soft-arm launch` says when a run has ended: whether the bag holds the whole run, the
report, and, for a run that is incomplete, why, first.

An incomplete run (the driver failed, stalled or stopped early, a node failed, no segment was
controlled, or the bag lacks samples) leads with one reason: the first failing node's own
error line, from its log (or the launcher's own line when the node could say nothing, e.g. a
driver killed or stopped by a signal). Its figures are printed only marked partial, and
metrics.json carries the reason (``run_incomplete``) beside the report's ``"complete": false``.

The launcher's monitor may miss the end of a short run (it looks a few times a second, and a
driver's samples leave with its participant); the bag, closed after the driver, then stands in:
the driver statuses it recorded are read back into the monitor's view, and a driver that sent
none is judged by the bag's states alone.
"""
from __future__ import annotations

import json
import os
import re
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from .launch_children import Child, exit_text

#: a ROS log line: [LEVEL] [stamp] [logger]: message
_ROS_LINE = re.compile(r"^\[(ERROR|FATAL|WARN)\] \[(\d+(?:\.\d+)?)\] \[([^\]]*)\]: (.*)$")
#: s before the launcher saw the stepping begin that a node may have seen it (its log's clock)
STARTED_MARGIN_S = 0.25
#: a plain error line a process prints itself ("error: ...", "simulator: error: ...")
_PLAIN_ERROR = re.compile(r"^(?:[\w./-]+: )?error: (.*)$")


def bag_has_states(bag: Path | None, namespace: str) -> bool:
    """Whether the closed bag at ``bag`` (its metadata.yaml) holds a state sample of the arm."""
    import yaml

    from arm_interface import wire

    try:
        info = yaml.safe_load((Path(bag) / "metadata.yaml").read_text())
        topics = info["rosbag2_bagfile_information"]["topics_with_message_count"]
        prefix = wire.normalize_namespace(namespace) + "/"
        return any(name.startswith(prefix) and name.endswith("/state")
                   and wire.parse_segment_topic(name) is not None and t["message_count"] > 0
                   for t in topics for name in [t["topic_metadata"]["name"]])
    except (OSError, TypeError, KeyError, AttributeError, yaml.YAMLError):
        return False


def first_error_line(log: Path, warnings: bool = True,
                     since: float | None = None) -> tuple[float, str] | None:
    """(stamp s, line) of the first ERROR (and, with ``warnings``, WARN) line a node logged at
    or after ``since`` (wall-clock s; None: any), the message only, or of its first plain
    ``error:`` line (stamp inf: no time)."""
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return None
    plain = None
    for line in text.splitlines()[1:]:  # the first line is the command
        m = _ROS_LINE.match(line.strip())
        if m and (warnings or m.group(1) != "WARN") and \
                (since is None or float(m.group(2)) >= since):
            return float(m.group(2)), m.group(4).strip()
        p = _PLAIN_ERROR.match(line.strip())
        if p and plain is None:
            plain = (float("inf"), p.group(1).strip())
    return plain


def node_reason(child: Child, warnings: bool = True) -> str:
    """``<name>: <its first error line>``, or how it exited when it logged none."""
    found = first_error_line(child.log, warnings)
    if found is not None:
        return f"{child.name}: {found[1]}"
    return f"{child.name} {exit_text(child.proc.returncode)} (log: {child.log})"


@dataclass
class RunEnd:
    """What the launcher knew when its loop ended."""

    driver: Child | None
    children: list[Child]
    view: object  #: soft_arm.launch_monitor.DriverView
    stalled: str | None = None  #: the launcher's line on a stalled driver
    failures: list[Child] = field(default_factory=list)  #: nodes that failed, in order seen


def incomplete_reason(end: RunEnd, fallback: str) -> str:
    """Why an ended run is incomplete: the stall, the driver's own error, the first failed
    node's, the failed segments' controllers', or ``fallback`` (the bag's account)."""
    view, driver = end.view, end.driver
    name = driver.name if driver is not None else "driver"
    if end.stalled is not None:
        return end.stalled
    code = None if driver is None else driver.proc.returncode
    if view.failed is not None:
        return f"{name}: {view.failed}"
    if code not in (0, None):
        if code < 0:  # a signal: the driver could not say anything
            return f"{name} {exit_text(code)} after step {max(view.step, 0)} of {view.total}"
        return node_reason(driver, warnings=False)
    if end.failures:
        stamped = [((first_error_line(c.log) or (float("inf"), ""))[0], i, c)
                   for i, c in enumerate(end.failures)]
        return node_reason(min(stamped, key=lambda item: item[:2])[2])
    found = []
    by_name = {c.name: c for c in end.children}
    # the driver steps on past a segment that does not answer; its controller knows why, in
    # its first complaint once the stepping began (what it said while matching is no reason)
    since = None if view.started_at is None else \
        time.time() - (time.monotonic() - view.started_at) - STARTED_MARGIN_S
    for k in view.failed_segments():
        c = by_name.get(f"segment_controller_{k}")
        if c is None:
            continue
        line = first_error_line(c.log, since=since) or first_error_line(c.log)
        if line is not None:
            found.append((line[0], f"{c.name}: {line[1]}"))
    if found:
        return min(found)[1]
    if view.stopped is not None:
        return f"{name}: {view.stopped}"
    if not (view.finished or view.step >= view.total > 0):
        return f"{name} ended after step {max(view.step, 0)} of {view.total} without finishing"
    return fallback


def record_reason(metrics_path: Path, reason: str) -> dict:
    """Add ``run_incomplete`` (the reason) to a report's metrics.json, rewritten whole and
    renamed over (the report's own way: its presence means it is whole)."""
    metrics = json.loads(metrics_path.read_text())
    metrics["run_incomplete"] = reason
    fd, tmp = tempfile.mkstemp(prefix=metrics_path.name + ".", suffix=".tmp",
                               dir=metrics_path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(metrics, f, indent=2)
        os.replace(tmp, metrics_path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return metrics


def figures_line(metrics: dict, partial: bool) -> str:
    """The NRMSE line of the summary; of an incomplete run, marked partial, with the time
    scored to when the report knows it."""
    figures = ", ".join(f"{c} {v:.2f}" for c, v in metrics.get("nrmse_percent", {}).items())
    if not partial:
        return f"NRMSE %: {figures}"
    return f"partial figures (run incomplete, not the run's result): NRMSE %: {figures}"


def check_complete(bag: Path, n_segments: int, n_steps: int, namespace: str, mode: str,
                   external_driver: bool, say: Callable[[str], None]) -> list[str]:
    """What a finished run's bag lacks (empty: complete): every segment's n_steps + 1 state
    samples and as many backbones, and in lockstep as many /clock messages (the simulator waits
    for the recorder's /clock reader and publishes /clock every step: none may be missing);
    one line each, said through ``say``."""
    import yaml

    from arm_interface import wire
    from arm_interface.config import parse_yaml

    try:
        meta = parse_yaml((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        counts = {t["topic_metadata"]["name"]: int(t["message_count"])
                  for t in meta["topics_with_message_count"]}
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError) as exc:
        line = f"cannot read {bag / 'metadata.yaml'}: {exc}"
        say(f"incomplete bag: {line}")
        return [line]
    want = n_steps + 1
    topics = [wire.state_topic(k, namespace) for k in range(1, n_segments + 1)]
    lost_clock = []
    if not external_driver:
        topics.append(wire.backbone_topic(namespace))
        if mode == "lockstep" and counts.get(wire.CLOCK_TOPIC, 0) < want:
            lost_clock = [f"{wire.CLOCK_TOPIC}: {counts.get(wire.CLOCK_TOPIC, 0)} of {want}"]
    short = [f"{t}: {counts.get(t, 0)} of {want}" for t in topics if counts.get(t, 0) < want]
    if lost_clock:  # no sensor drop explains a missing /clock: lost, with whatever else is short
        say("incomplete bag: " + "; ".join(lost_clock + short))
        return lost_clock + short
    extra = [f"{t}: {counts[t]}" for t in topics if counts.get(t, 0) > want]
    if extra:  # not a loss: someone else published there too (see /diagnostics)
        say(f"more than {want} messages on " + "; ".join(extra))
    if not short:
        say(f"bag complete: {want} samples on each of {len(topics)} topics")
        return []
    # fewer messages than steps: the bag's own account decides (real-time samples the sensor
    # dropped were never published: soft_arm.completeness explains them)
    from .bag_series import read_series
    from .completeness import check, summary

    try:
        verdict = check(read_series(bag, namespace), str(bag), namespace)
    except Exception as exc:  # noqa: BLE001 - unreadable: the counts stand
        say(f"incomplete bag: {'; '.join(short)} (cannot read it: {exc})")
        return short
    if verdict.complete:
        drops = sum(v.get("explained_by_sensor_drops", 0)
                    for t, v in verdict.details.get("topics", {}).items()
                    if t.endswith("/state"))
        say(f"bag complete: {'; '.join(short)}, every absent sample explained "
            f"({drops} dropped by the sensor model)")
        return []
    say("incomplete bag: " + summary(verdict.problems))
    return verdict.problems


def replay_driver_statuses(bag: Path, view) -> int:
    """Give ``view`` (a DriverView) the driver statuses the bag recorded on /diagnostics, in
    their order and at their receive times; how many. The recorder keeps only signed ones
    when the run has a key, as the monitor believes only those. An unreadable bag gives none."""
    from arm_interface import wire

    from .bag_records import Skips, recorded
    from .launch_monitor import driver_status_of

    n = 0
    offset = time.monotonic() - time.time()
    try:
        for log_ns, _, msg in recorded(bag, Skips(), frozenset({wire.DIAGNOSTICS_TOPIC})):
            status = driver_status_of(msg)
            if status is not None:
                view.driver_status(*status, log_ns / 1e9 + offset)
                n += 1
    except Exception:  # noqa: BLE001 - no statuses to read: the bag's counts still decide
        return n
    return n


@dataclass
class Summary:
    exit_code: int
    metrics: dict | None = None
    report_dir: Path | None = None
    error: str | None = None  #: the reason of an incomplete run, the run's last line


def summarize(s, end: RunEnd, bag: Path | None, n_segments: int, n_steps: int,
              authenticated: bool, code: int, say: Callable[[str], None],
              details: list[str] = ()) -> Summary:
    """Judge an ended run (not interrupted, started, its driver's tags fine), write its report
    and say so: the reason first when it is incomplete. ``s``: its LaunchSettings; ``code``:
    the exit status the run's end already implies (0, or the driver's failure); ``details``:
    the launcher's own lines on the nodes that failed."""
    from .exit_codes import EXIT_INCOMPLETE, EXIT_REPORT_FAILED

    lines: list[str] = list(details)  # said after the reason, which leads
    view = end.view
    exited_cleanly = end.stalled is None and end.driver is not None and \
        end.driver.proc.returncode == 0
    finished = exited_cleanly and (view.finished or view.step >= view.total > 0)
    lacking: list[str] = []
    metrics = report_dir = None
    report_failed = False
    have_bag = bag is not None and (bag / "metadata.yaml").exists()
    replayed = 0
    if have_bag and exited_cleanly and not finished and view.failed is None \
            and view.stopped is None:
        # the monitor takes what its readers hold a few times a second; a driver that ends
        # between two takes may be gone (its samples with it) before the last: the bag,
        # which the recorder closed after the driver, holds its statuses, failed segments
        # included
        seen = max(view.step, 0)
        replayed = replay_driver_statuses(bag, view)
        finished = view.finished or view.step >= view.total > 0
        if replayed:
            lines.append(f"the driver's final status was not heard here (last step seen: "
                         f"{seen}); {replayed} of its statuses read from the bag")
    if have_bag and finished:
        lacking = check_complete(bag, n_segments, n_steps, s.namespace, s.mode,
                                 s.driver is not None, lines.append)
    elif have_bag and exited_cleanly and view.failed is None and view.stopped is None:
        # nor did the bag hold a final status (a driver that does not send one): the bag's
        # states say whether the run got to its end
        heard: list[str] = []
        if not check_complete(bag, n_segments, n_steps, s.namespace, s.mode,
                              s.driver is not None, heard.append):
            finished = True
            if not replayed:
                lines.append(f"the driver's final status was not heard here (last step seen: "
                             f"{max(view.step, 0)}); it exited 0 and the bag holds the whole "
                             f"run")
            view.step = max(view.step, view.total)
            lines += heard
    if have_bag and s.report:
        from .driver_auth import record_authentication
        from .report import write_report

        try:
            # an incomplete run is scored up to where it stopped, and said to be partial
            metrics = write_report(bag, s.out, s.namespace, figures=s.figures,
                                   allow_incomplete=True)
            metrics = record_authentication(Path(s.out) / "metrics.json", authenticated)
            report_dir = Path(s.out)
        except Exception as exc:  # noqa: BLE001 - the bag is still there; say why
            lines.append(f"report failed: {type(exc).__name__}: {exc}")
            report_failed = True
    problems = list(lacking)
    if metrics is not None and not metrics.get("complete", True):
        problems += list(metrics.get("missing", [])) or ["the report finds the bag incomplete"]
    reason = None
    if not finished or end.failures or view.all_segments_failed() or problems:
        bag_line = ("the bag is incomplete: " + "; ".join(problems))[:400] if problems else \
            "the run did not finish"
        reason = incomplete_reason(end, bag_line)
    if bag is not None and not have_bag:
        lines.append(f"no bag was written at {bag} (recorder log: "
                     f"{Path(s.out) / 'logs' / 'recorder.log'})")
        report_failed = True
    # an incomplete run says so before a report that failed on what it lacks
    code = code or (EXIT_INCOMPLETE if reason is not None else
                    EXIT_REPORT_FAILED if report_failed else 0)
    if reason is not None:
        say(f"run incomplete: {reason}")
        if report_dir is not None:
            metrics = record_reason(report_dir / "metrics.json", reason)
    for line in lines:
        if reason is not None and line.startswith("bag complete: "):
            # the states are all there; the run is not (said first)
            line = "every state sample recorded: " + line[len("bag complete: "):]
        say(line)
    if metrics is not None:
        say(figures_line(metrics, partial=reason is not None))
    return Summary(code, metrics, report_dir, None if reason is None else
                   f"run incomplete: {reason}")
