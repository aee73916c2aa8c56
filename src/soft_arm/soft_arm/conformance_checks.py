"""The checks of `soft-arm conformance` (soft_arm.conformance runs the driver and plays the
controllers and the recorder; this module judges what was received: the run's timing and
stream, its diagnostics, and the report). The checks on each state's content are in
soft_arm.conformance_states, those of what a whole run needs in soft_arm.conformance_contract.
Imports no ROS.

State names (docs/hardware_driver.md section 2): a state is a list of *channels*, 6 names each,
``"<c>/vx" "<c>/vy" "<c>/vz" "<c>/ux" "<c>/uy" "<c>/uz"`` in this order, where ``<c>`` is ``j``
(a point: node j) or ``first-last`` (first < last: the mean over nodes first..last), channels in
increasing node order, not overlapping, within the segment's own nodes. Full sensing is every
node of the segment as a point; sparse sensing any other such list; a state with no names, no
positions and no velocities is a *gap* (a lockstep sample the sensor lost). ``velocity`` is
one rate per name or empty (the driver measures no rates).
"""
from __future__ import annotations

import re
import time
from dataclasses import dataclass, field

import numpy as np

from arm_interface import wire

from .conformance_contract import (
    AUTH_SEGMENT,
    AUTH_STEP,
    auth_result,
    backpressure_result,
    layout_result,
)
from .conformance_states import check_names_and_values, state_layout_problem, tags_result

CHECKS: tuple[tuple[str, str], ...] = (
    ("driver_starts", "the driver advertises every segment's state topic"),
    ("state_topics", "state topics: sensor_msgs/JointState, reliable, volatile"),
    ("command_topics", "the driver subscribes to every command topic (JointState, QoS-compatible)"),
    ("heartbeat", "<ns>/driver/alive: std_msgs/Empty every 0.25 s on the readers' QoS (automatic "
                  "liveliness, lease 1 s), never 3 s without one"),
    ("waits_for_subscribers", "the launcher's wait_for_subscribers: no state before the "
                              "controllers and the recorder match (first stamp 0), step 0 once "
                              "they have"),
    ("joint_names", "per channel '<j>/c' or '<first>-<last>/c', c = vx vy vz ux uy uz in order; "
                    "channels in node order within the segment (full or sparse sensing), or none "
                    "(a gap)"),
    ("controller_layout", "the layout the controllers take: with estimator:=false (the default) "
                          "every node of the segment with strains and rates"),
    ("stamps", "stamps 0, dt, 2 dt, ... on every segment, no gap, no repeat"),
    ("values_finite", "position: one per name, velocity: one per name or empty (no rates); finite"),
    ("states_tagged", "given the run key (SOFT_ARM_RUN_KEY): every state's header.frame_id is its "
                      "segment's tag (docs/hardware_driver.md section 12)"),
    ("commands_authenticated", "given the run key: a command with another segment's tag is no "
                               "answer"),
    ("clock", "/clock (optional) non-decreasing and consistent with the state stamps"),
    ("lockstep",
     "the next state never comes before every segment answered (one answer 0.3 s late)"),
    ("recorder_backpressure", "lockstep waits for the recorder: no sample i before i - 2 is "
                              "acknowledged on <ns>/recorder/ack (the suite's recorder stalls "
                              "2 s)"),
    ("bad_commands_survive",
     "NaN / wrong length / unknown names / stale stamp: the driver keeps stepping"),
    ("bad_commands_counted", "the rejected commands are counted on /diagnostics"),
    ("failed_segment",
     "a segment that stops answering: bounded wait, then the driver keeps stepping"),
    ("failed_segment_reported",
     "the silent segment is reported failed on /diagnostics (level WARN)"),
    ("diagnostics",
     "/diagnostics: a driver status with step, failed_segments, command_timeouts, "
     "rejected_commands"),
    ("description", "<ns>/description: latched JSON with the run's n_steps, dt, n_segments (signed "
                    "given the run key): what soft-arm launch judges the bag by"),
    ("realtime", "mode:=realtime (with --realtime): one sample per dt of wall time, a silent "
                 "segment not waited for"),
    ("shutdown", "the driver is still running at the end and exits within 10 s of SIGINT"),
)

DELAY_STEP = 2
DELAY_S = 0.3
SILENT_SEGMENT = 3
BAD_SEGMENTS = (1, 2)
BAD_KINDS = ("nan", "wrong_length", "unknown_names", "stale")
STAMP_TOLERANCE_NS = 1000  #: 1 us: stamps are integer ns of i * dt
#: how long a /clock published before the newest state may still be on its way, s
CLOCK_SETTLE_S = 2.0


def settled_snapshot(h, settle_s: float = CLOCK_SETTLE_S) -> tuple[dict, list, dict, dict]:
    """(states, clock, sent, recorder_first) of the harness ``h``, the states taken first and the
    /clock values once they reach the newest state stamp (at most ``settle_s`` later).

    /clock and the states are different topics: the suite's executor may take step i's state
    before step i's /clock, though the driver wrote the clock first. A snapshot of both at one
    instant then judges a /clock still in flight as missing; one never sent stays missing.
    """
    with h.lock:
        states = {k: list(v) for k, v in h.states.items()}
        sent = dict(h.sent)
        recorder_first = dict(h.recorder_first_stamp)
    newest = max((s.stamp for v in states.values() for s in v), default=None)
    end = time.monotonic() + settle_s
    while True:
        with h.lock:
            clock = list(h.clock)
        if newest is None or (clock and max(clock) >= newest) or time.monotonic() >= end:
            return states, clock, sent, recorder_first
        time.sleep(0.01)

@dataclass(frozen=True)
class CheckResult:
    name: str
    passed: bool
    reason: str
    #: passed, with something a run may need to know (e.g. no /clock: use_sim_time must be off)
    warning: bool = False


@dataclass
class ConformanceReport:
    """Outcome of one conformance run: one CheckResult per entry of CHECKS, in order."""

    driver: str
    arm: str
    checks: list[CheckResult] = field(default_factory=list)
    steps_seen: int = 0  #: states (of segment 1) received
    wall_time_s: float = 0.0
    driver_log: str = ""  #: tail of the driver's stderr
    log_dir: str = ""  #: the driver's stdout/stderr files (kept when a check failed)

    @property
    def passed(self) -> bool:
        return bool(self.checks) and all(c.passed for c in self.checks)

    @property
    def failed(self) -> list[CheckResult]:
        return [c for c in self.checks if not c.passed]

    def check(self, name: str) -> CheckResult:
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(name)

    def table(self) -> str:
        width = max(len(n) for n, _ in CHECKS)
        lines = [f"conformance of: {self.driver}  (arm {self.arm}, {self.steps_seen} steps, "
                 f"{self.wall_time_s:.1f} s)", f"{'check':<{width}}  result  reason",
                 "-" * (width + 60)]
        for c in self.checks:
            result = ("WARN" if c.warning else "PASS") if c.passed else "FAIL"
            lines.append(f"{c.name:<{width}}  {result:<6}  {c.reason}")
        n_fail = len(self.failed)
        lines.append(f"{len(self.checks) - n_fail}/{len(self.checks)} checks passed")
        return "\n".join(lines)


#: keys every driver status on /diagnostics carries (docs/hardware_driver.md)
DIAGNOSTIC_KEYS = ("step", "failed_segments", "command_timeouts", "rejected_commands")


def driver_statuses(h):
    """(wall time, DiagnosticStatus, {key: value}) of every status carrying the driver keys."""
    with h.lock:
        items = [(w, st) for w, arr in h.diagnostics for st in arr.status]
    out = []
    for w, st in items:
        values = {kv.key: kv.value for kv in st.values}
        if "failed_segments" in values:  # per-segment statuses (optional) carry "failed" instead
            out.append((w, st, values))
    return out


def _segment_list(text: str) -> set[int]:
    return {int(x) for x in re.findall(r"[0-9]+", text or "")}


def reported_failed(h) -> str | None:
    """The status that reports SILENT_SEGMENT failed (level >= WARN), as text, or None: the
    driver status's failed_segments / command_timeouts, or a per-segment status
    ``.../segment_<k>`` with failed = true."""
    pat = re.compile(rf"segment_{SILENT_SEGMENT}$")
    with h.lock:
        items = [st for _, arr in h.diagnostics for st in arr.status]
    for st in items:
        v = {kv.key: kv.value for kv in st.values}
        if (pat.search(st.name) and _level(st) >= 1
                and str(v.get("failed", "")).lower() in ("true", "1")):
            return f"{st.name!r} level {_level(st)}: failed={v['failed']!r}"
    for _, st, v in driver_statuses(h):
        if _level(st) >= 1 and SILENT_SEGMENT in _segment_list(v.get("failed_segments", "")):
            return (f"{st.name!r} level {_level(st)}: "
                    f"failed_segments={v.get('failed_segments', '')!r}, "
                    f"command_timeouts={v.get('command_timeouts', '')!r}")
    return None


def rejections(h) -> tuple[float, float]:
    """Highest (rejected_commands, late_commands) reported."""
    rej = late = 0.0
    for _, _, v in driver_statuses(h):
        rej = max(rej, _number(v.get("rejected_commands", "")) or 0.0)
        late = max(late, _number(v.get("late_commands", "")) or 0.0)
    return rej, late


def _level(st) -> int:
    lv = st.level
    return int.from_bytes(lv, "little") if isinstance(lv, (bytes, bytearray)) else int(lv)


def _number(text: str) -> float | None:
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def evaluate(h, proc, desc, steps, extra, command_timeout, nominal_ok, silent_ok, results) -> None:
    """Fill ``results`` (check name -> (passed, one-line reason)) from what the harness ``h``
    (soft_arm.conformance's controllers and recorder) received from the driver ``proc``."""
    dt_ns = h.dt_ns
    states, clock, sent, recorder_first = settled_snapshot(h)
    alive = proc.poll() is None

    # waits_for_subscribers
    first = {k: (v[0].stamp if v else None) for k, v in states.items()}
    lost = {k: s for k, s in first.items() if s != 0}
    rec_lost = {k: recorder_first.get(k) for k in h.segments if recorder_first.get(k) != 0}
    if getattr(h, "first_state_problem", ""):
        results["waits_for_subscribers"] = (False, h.first_state_problem)
    elif lost:
        results["waits_for_subscribers"] = (False, "first state stamps (ns) not 0: " + ", ".join(
            f"segment {k}: {s}" for k, s in list(lost.items())[:4]))
    elif rec_lost:
        results["waits_for_subscribers"] = (
            False, "the recorder (matched last) missed the first states: " + ", ".join(
                f"segment {k}: first {s}" for k, s in list(rec_lost.items())[:4]))
    else:
        results["waits_for_subscribers"] = (
            True, "every controller and the recorder got the state at t = 0")

    # joint_names, values_finite, states_tagged
    check_names_and_values(h, states, results)
    results["states_tagged"] = tags_result(getattr(h, "keys", None) is not None, states)

    # stamps: 0, dt, 2dt ... (nanosecond grid of round(i * dt * 1e9), 1 us tolerance)
    bad = []
    for k, v in states.items():
        st = np.array([s.stamp for s in v], dtype=np.int64)
        if st.size == 0:
            bad.append(f"segment {k}: no state")
            continue
        idx = np.arange(st.size) + int(round(st[0] / dt_ns))
        expect = np.array([wire.seconds_to_nanoseconds(i * desc.dt) for i in idx], dtype=np.int64)
        off = np.flatnonzero(np.abs(st - expect) > STAMP_TOLERANCE_NS)
        if off.size:
            i = off[0]
            bad.append(f"segment {k}: state #{i} stamped {st[i] / 1e9:.9f} s, expected "
                       f"{expect[i] / 1e9:.9f} s")
    if not nominal_ok:
        bad.append(f"stepping stopped before step {steps - 1} (received up to step {h.max_step()})")
    results["stamps"] = (not bad,
                         "; ".join(bad[:3]) or f"consecutive multiples of dt = {desc.dt:g} s")

    # clock
    if not clock:
        results["clock"] = (True, "none published: every node must run with use_sim_time:=false "
                                  "(soft-arm launch's do; optional, section 4)", True)
    else:
        c = np.array(clock, dtype=np.int64)
        stamps = sorted({s.stamp for v in states.values() for s in v})
        decreasing = np.flatnonzero(np.diff(c) < 0)
        cs = np.sort(c)
        far = []
        for t in stamps:
            j = np.searchsorted(cs, t)
            near = min(abs(int(cs[m]) - t) for m in (j - 1, j) if 0 <= m < cs.size)
            if near > dt_ns // 2:
                far.append(t)
        if decreasing.size:
            i = decreasing[0]
            results["clock"] = (False,
                                f"/clock went back from {c[i] / 1e9:g} to {c[i + 1] / 1e9:g} s")
        elif far:
            results["clock"] = (False, f"{len(far)} state stamps (first {far[0] / 1e9:g} s) have "
                                       f"no /clock value within dt/2")
        else:
            results["clock"] = (True, f"{c.size} /clock messages cover every state stamp")

    # lockstep: state i+1 (any segment) after the last answer to state i (all segments answered)
    violations, checked = [], 0
    keyed = getattr(h, "keys", None) is not None
    for i in range(0, steps - 1):
        if keyed and i == AUTH_STEP:
            continue  # the forged command's step: commands_authenticated judges it
        answers = [sent.get((i, k)) for k in h.segments]
        nxt = [s.wall for v in states.values() for s in v if round(s.stamp / dt_ns) == i + 1]
        if None in answers or not nxt:
            continue
        checked += 1
        if min(nxt) < max(answers):
            violations.append(f"step {i + 1} came {1e3 * (max(answers) - min(nxt)):.0f} ms "
                              f"before the last answer to step {i}")
    if checked == 0:
        results["lockstep"] = (False, "no complete step observed")
    else:
        delayed = sent.get((DELAY_STEP, h.segments[-1]))
        if violations:
            results["lockstep"] = (False, "; ".join(violations[:2]))
        elif delayed is None:
            results["lockstep"] = (False, f"step {DELAY_STEP} never seen: its late answer could "
                                          "not be tested")
        else:
            results["lockstep"] = (True, f"{checked} steps waited for all answers "
                                         f"(incl. one {DELAY_S:g} s late)")

    # bad commands
    bad_step = steps // 2
    got_after = h.max_step() > bad_step
    if got_after and (alive or silent_ok):
        results["bad_commands_survive"] = (True, f"kept stepping after {len(BAD_KINDS)} bad "
                                                 f"commands at step {bad_step}")
    else:
        results["bad_commands_survive"] = (
            False, f"no state after step {bad_step} (driver "
                   f"{'alive' if alive else f'exited, code {proc.returncode}'})")
    rej, late = rejections(h)
    n_bad = len(BAD_SEGMENTS)
    results["bad_commands_counted"] = (
        rej >= 3 * n_bad and rej + late >= 4 * n_bad,
        f"rejected_commands = {rej:g}, late_commands = {late:g} (sent {3 * n_bad} malformed: "
        f"NaN/Inf, wrong length, unknown names; {n_bad} stale, counted in either)")

    # failed segment: kept stepping, and waited (bounded) before doing so
    others = [k for k in h.segments if k != SILENT_SEGMENT]
    ref = states[others[0]]
    walls = {round(s.stamp / dt_ns): s.wall for s in ref}
    if not silent_ok:
        results["failed_segment"] = (False, f"after segment {SILENT_SEGMENT} went silent at step "
                                            f"{steps} the driver reached step "
                                            f"{h.max_step(others)}, not {steps + extra}")
    elif steps in walls and steps + 1 in walls:
        gap = walls[steps + 1] - walls[steps]
        ok = gap >= 0.5 * command_timeout
        results["failed_segment"] = (ok, f"waited {gap:.2f} s (timeout {command_timeout:g} s) "
                                         f"at step {steps}, "
                                         f"then stepped on to {h.max_step(others)}"
                                     + ("" if ok else ": it did not wait for the missing answer"))
    else:
        results["failed_segment"] = (False, f"steps {steps}, {steps + 1} not both seen")
    reported = reported_failed(h)
    results["failed_segment_reported"] = (
        reported is not None,
        reported or f"no status with level >= WARN listing segment {SILENT_SEGMENT} in "
                    f"failed_segments (or a segment_{SILENT_SEGMENT} status with failed=true)")

    # what a run needs beyond the steps (soft_arm.conformance_contract)
    # judged on the states with section 2's names: a malformed one fails joint_names alone
    named = {k: [s for s in v if not state_layout_problem(s.names, h.nodes[k])]
             for k, v in states.items()}
    results["controller_layout"] = layout_result(named, getattr(h, "estimator", False),
                                                 any(states.values()))
    results["commands_authenticated"] = auth_result(
        keyed, getattr(h, "forged_sent", None), sent.get((AUTH_STEP, AUTH_SEGMENT)), states, dt_ns)
    with h.lock:
        stall = dict(getattr(h, "stall", {}))
    results["recorder_backpressure"] = backpressure_result(
        stall, states, dt_ns, getattr(h, "stall_ns", -1), h.max_step())

    # diagnostics
    with h.lock:
        n_diag = len(h.diagnostics)
    statuses = driver_statuses(h)
    missing = sorted({k for _, _, v in statuses for k in DIAGNOSTIC_KEYS if k not in v})
    results["diagnostics"] = (
        bool(statuses) and not missing,
        f"{n_diag} DiagnosticArray messages, {len(statuses)} driver statuses"
        + (f"; keys missing: {missing}" if missing else "") if n_diag
        else "no /diagnostics message")
    if lost:
        _not_judged(results)


#: the checks that follow the suite's schedule from step 0 (late answers, bad commands, the
#: stall, the silent segment at given steps): meaningless once the driver stepped before its
#: subscribers matched
SCHEDULED = ("commands_authenticated", "clock", "lockstep", "recorder_backpressure",
             "bad_commands_survive", "bad_commands_counted", "failed_segment",
             "failed_segment_reported")


def _not_judged(results: dict) -> None:
    """A driver that did not wait for its subscribers fails waits_for_subscribers alone: the
    scheduled checks it failed were not run as designed, and say so (a WARN, not a FAIL)."""
    for name in SCHEDULED:
        if name in results and not results[name][0]:
            results[name] = (True, "not judged: the driver stepped before its subscribers "
                                   "matched (waits_for_subscribers), so the suite's schedule "
                                   f"from step 0 did not apply ({results[name][1][:80]})", True)
