"""The checks of `soft-arm conformance` for what a whole run needs beyond the per-step traffic
(docs/hardware_driver.md sections 5, 6 and 12): the heartbeat, the recorder's back-pressure, the
layout the default controllers accept, command authentication and real-time stepping. Each
judges plain data the harness collected and gives (passed, one line). Imports no ROS.
"""
from __future__ import annotations

import json

import numpy as np

from arm_interface import command_auth, wire

#: the step at which segment AUTH_SEGMENT first sends a command carrying another segment's tag,
#: then its genuine answer DELAY_S later (conformance_checks.DELAY_S)
AUTH_STEP = 3
AUTH_SEGMENT = 1
#: s of wall time the suite's recorder holds its acknowledgement at stall_step(steps)
STALL_S = 2.0
#: the driver's default record_window: sample i goes out once sample i - 2 is acknowledged
RECORD_WINDOW = 2
#: s after the controllers and the recorder matched within which step 0 must come: the
#: handshake's settle time and the recorder's READY wait (5 s) with room for a loaded machine
FIRST_STATE_S = 30.0

#: what to do about a layout the default controllers refuse
ESTIMATOR_HINT = ("a sparse layout, a gap or a state without rates needs the controllers' "
                  "estimator:=true (soft-arm launch --controller-param estimator:=true; check "
                  "with soft-arm conformance --estimator)")


def stall_step(steps: int) -> int:
    """The sample whose acknowledgement the suite's recorder holds back (after the bad
    commands of step steps // 2, before the silent phase at step ``steps``)."""
    return steps // 2 + 1


def _lease_text(spec: wire.QosSpec) -> str:
    return (f"{spec.reliability}, {spec.durability}, {spec.history} {spec.depth}, liveliness "
            f"{spec.liveliness}, lease {spec.lease_s:g} s")


def heartbeat_result(publishers: list[tuple[str, str, bool, str]], beats: list[float],
                     start: float | None, end: float) -> tuple[bool, str]:
    """The heartbeat on ``<ns>/driver/alive``: ``publishers`` as (node, type, QoS compatible
    with the readers', why not); ``beats``: wall times received on the readers' QoS between the
    first state (``start``) and ``end``. Passes when a publisher of std_msgs/Empty matches and
    no gap between beats reaches the readers' timeout."""
    rule = (f"std_msgs/Empty every {wire.DRIVER_HEARTBEAT_PERIOD_S:g} s, "
            f"{_lease_text(wire.DRIVER_ALIVE_QOS)}")
    if not publishers:
        return False, f"no publisher on <ns>{wire.DRIVER_ALIVE_SUFFIX} ({rule})"
    wrong_type = [(n, t) for n, t, _, _ in publishers if t != "std_msgs/msg/Empty"]
    if wrong_type:
        return False, f"heartbeat of type {wrong_type[0][1]} from {wrong_type[0][0]} ({rule})"
    incompatible = [(n, why) for n, _, ok, why in publishers if not ok]
    if incompatible:
        node, why = incompatible[0]
        return False, (f"QoS of {node}'s heartbeat does not match the readers' ({rule}): "
                       f"{why.strip()} (no heartbeat reaches any node)")
    if start is None:
        return False, "no state received: the heartbeat could not be judged"
    got = sorted(w for w in beats if start - 1.0 <= w <= end)
    if not got:
        return False, f"publisher matched, but no heartbeat arrived in {end - start:.1f} s ({rule})"
    gaps = np.diff([start] + got + [end])
    worst = float(gaps.max())
    if worst >= wire.DRIVER_HEARTBEAT_TIMEOUT_S:
        return False, (f"{worst:.1f} s without a heartbeat (the readers exit after "
                       f"{wire.DRIVER_HEARTBEAT_TIMEOUT_S:g} s; {rule})")
    return True, f"{len(got)} heartbeats in {end - start:.1f} s, longest gap {worst:.2f} s"


def backpressure_result(stall: dict, states: dict, dt_ns: int, stall_ns: int,
                        steps_reached: int) -> tuple[bool, str]:
    """Lockstep under the recorder's acknowledgements: while the suite's recorder held its
    acknowledgement at the stall sample, no sample beyond it + RECORD_WINDOW may go out; after
    the stall the driver steps on."""
    step = int(round(stall_ns / dt_ns))
    if "start" not in stall:
        return False, f"not tested: step {step} never reached the recorder from every segment"
    end = stall.get("end")
    if end is None:
        return False, f"the stall at step {step} did not end before the run stopped"
    during = [round(s.stamp / dt_ns) for v in states.values() for s in v
              if s.wall < end - 0.05]
    newest = max(during, default=-1)
    if newest > step + RECORD_WINDOW:
        return False, (f"published step {newest} while the recorder had acknowledged only step "
                       f"{step} for {end - stall['start']:.1f} s (lockstep: sample i only once "
                       f"i - record_window ({RECORD_WINDOW}) is acknowledged)")
    if steps_reached <= step + RECORD_WINDOW:
        return False, (f"did not step on after the recorder acknowledged again (at step "
                       f"{steps_reached})")
    return True, (f"held at step {newest} while step {step} was the newest acknowledged "
                  f"({end - stall['start']:.1f} s), then stepped on")


def layout_result(states: dict, estimator: bool, any_received: bool = True) -> tuple:
    """The layout the controllers take: with estimator:=false (the default) exactly the
    segment's nodes, 6 strains and 6 rates each (each state's ``refused`` holds the controller's
    own reason, '' when taken). ``states``: those with section 2's names; ``any_received``:
    whether any state came at all."""
    if estimator:
        return True, "not checked (--estimator: the controllers take any layout of joint_names)"
    received = [(k, s) for k, v in states.items() for s in v]
    if not received:
        if any_received:
            return True, "not judged: no state has section 2's names (joint_names)", True
        return False, "no state received"
    bad = [(k, s) for k, s in received if s.refused]
    if not bad:
        return True, f"{len(received)} states in the layout the default controllers take"
    k, first = bad[0]
    return False, (f"segment {k} at t = {first.stamp / 1e9:g} s: the controllers reject it "
                   f"({first.refused}) in {len(bad)} of {len(received)} states; {ESTIMATOR_HINT}")


def auth_result(keyed: bool, forged_sent: float | None, genuine: float | None, states: dict,
                dt_ns: int) -> tuple[bool, str]:
    """Given the run key, a command with another segment's tag is no answer: the next state
    comes only after the genuine answer, DELAY_S later."""
    if not keyed:
        return True, "not checked (--insecure: the driver was given no run key)"
    if forged_sent is None or genuine is None:
        return False, f"not tested: step {AUTH_STEP} never seen"
    nxt = [s.wall for v in states.values() for s in v if round(s.stamp / dt_ns) == AUTH_STEP + 1]
    if not nxt:
        return False, f"no state after step {AUTH_STEP} (the command with a wrong tag)"
    early = genuine - min(nxt)
    if early > 0:
        return False, (f"took segment {AUTH_SEGMENT}'s command tagged with another segment's key "
                       f"at step {AUTH_STEP}: stepped on {1e3 * early:.0f} ms before the genuine "
                       f"answer (check every command's tag first: section 12)")
    return True, f"a command tagged with another segment's key was no answer (step {AUTH_STEP})"


def realtime_result(states: dict, dt_ns: int, silent: int, observed_s: float) -> tuple[bool, str]:
    """mode:=realtime: one sample per dt of wall time (the median period within [dt/2, 2 dt]),
    on the stamp grid, with segment ``silent`` never answering (a driver that waits for it is
    not in real time)."""
    ref = next((v for k, v in sorted(states.items()) if k != silent and v), [])
    if len(ref) < 5:
        return False, (f"{len(ref)} states in {observed_s:.1f} s of mode:=realtime (expected "
                       f"~{observed_s / (dt_ns / 1e9):.0f})")
    stamps = np.array([s.stamp for s in ref], dtype=np.int64)
    steps = np.round(stamps / dt_ns)
    if np.any(np.diff(steps) <= 0) or np.any(np.abs(stamps - steps * dt_ns) > 1000):
        return False, "stamps not increasing on the grid i * dt"
    period = float(np.median(np.diff([s.wall for s in ref]) / np.diff(steps)))
    dt = dt_ns / 1e9
    if period > 2.0 * dt:
        return False, (f"one sample per {period:.3f} s of wall time, dt = {dt:g} s: it waits for "
                       f"answers (segment {silent} never answers), as in lockstep")
    if period < 0.5 * dt:
        return False, (f"one sample per {period:.3f} s of wall time, dt = {dt:g} s: not paced "
                       f"by the wall clock")
    return True, (f"{len(ref)} samples, one per {period:.3f} s of wall time (dt = {dt:g} s), "
                  f"segment {silent} silent")


def description_result(texts: list[str], topic: str, document_key: bytes | None, dt: float,
                       n_steps: int, n_segments: int) -> tuple[bool, str]:
    """``<ns>/description``: the run's n_steps, dt and n_segments, which the launcher checks the
    bag's completeness against (soft_arm.completeness); signed with the document key given a
    run key (the recorder records only a signed one)."""
    rule = ("std_msgs/String JSON, reliable, transient-local, depth 1, with n_steps, dt, "
            "n_segments: without it soft-arm launch finds the bag incomplete")
    if not texts:
        return False, f"no {topic} ({rule})"
    text = texts[-1]
    try:
        doc = json.loads(text)
    except ValueError:
        return False, f"{topic} is not JSON ({rule})"
    if not isinstance(doc, dict):
        return False, f"{topic} is not a JSON object ({rule})"
    wrong = [f"{key} = {doc.get(key)!r}, expected {want!r}" for key, want in
             (("n_steps", n_steps), ("n_segments", n_segments)) if doc.get(key) != want]
    try:
        if abs(float(doc.get("dt")) - dt) > 1e-12:
            wrong.append(f"dt = {doc.get('dt')!r}, expected {dt!r}")
    except (TypeError, ValueError):
        wrong.append(f"dt = {doc.get('dt')!r}, expected {dt!r}")
    if wrong:
        return False, f"{topic}: " + "; ".join(wrong)
    if document_key is not None and not command_auth.verify_json(document_key, topic, text):
        return False, (f"{topic} not signed with the run's document key (field "
                       f"'{command_auth.AUTH_FIELD}', section 12): the recorder does not record it")
    return True, f"n_steps {n_steps}, dt {dt:g} s, {n_segments} segments" + (
        ", signed" if document_key is not None else "")
