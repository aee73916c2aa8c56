"""A minimal driver speaking all of docs/hardware_driver.md: copy it, replace Plant by your arm.
It publishes no /clock (optional: every node of soft-arm launch runs with use_sim_time false)."""
import json
import os
import signal
import sys
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Empty, Int64, String

from arm_interface import command_auth, description, ros_liveness, ros_params, ros_wire, wire
from arm_interface.ros_wire import pack_state, qos_profile, stamp_ns, unpack_command

TAU_S = 0.3  #: s, the plant's strain time constant
REST = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])  #: x* of an undeformed section (vz = 1)
#: section 9's parameters (times in s; duration or n_steps required: the plant knows no scenario)
PARAMETERS = dict(mode="lockstep", command_timeout_s=2.0, staleness_s=0.0, duration=0.0,
                  n_steps=0, wait_for_subscribers=["controllers", "recorder"],
                  startup_timeout_s=60.0, settle_s=0.3, record_window=2, record_timeout_s=30.0)
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


class Plant:
    """Strains x = (v, u) relax (TAU_S, exact over dt) to x* + sigma / K (K: N and N m^2)."""
    def __init__(self, arm, nodes):
        sec = description.section_properties(arm.material, arm.radius(arm.arc_length(nodes)), 1.0)
        self.K = np.hstack([sec.shear_extension_stiffness, sec.bending_torsion_stiffness])
        self.strain = np.tile(REST, (len(nodes), 1))
        self.rate = self.stress = np.zeros_like(self.strain)  # rebound, never written in place

    def step(self, stress, dt):
        target = REST + stress / self.K
        self.strain = target + (self.strain - target) * np.exp(-dt / TAU_S)
        self.rate = (target - self.strain) / TAU_S


class MinimalDriver(Node):
    def __init__(self):
        super().__init__("minimal_driver")
        ap = ros_params.declare_arm_parameters(self)  # arm, n_nodes, dt, ...: 0 = the preset's
        self.arm, ns = ros_params.arm_from_parameters(ap), wire.normalize_namespace(ap.namespace)
        self.p = p = {name: self.declare_parameter(name, v).value for name, v in PARAMETERS.items()}
        self.mode, self.dt, self.window = p["mode"], self.arm.dt, p["record_window"]
        self.n_steps = int(p["n_steps"]) or round(float(p["duration"]) / self.dt)
        self.segments = list(range(1, self.arm.n_segments + 1))
        self.nodes = {k: tuple(int(j) for j in self.arm.segment_nodes(k)) for k in self.segments}
        self.plants = {k: Plant(self.arm, self.nodes[k]) for k in self.segments}
        run_key = os.environ.get(command_auth.RUN_KEY_ENV)  # never logged, never on the wire
        self.keys = run_key and {k: command_auth.segment_key(run_key, k) for k in self.segments}
        self.doc_key = run_key and command_auth.document_key(run_key)
        self.state_pubs = {k: self.create_publisher(JointState, wire.state_topic(k, ns),
                                                    qos_profile("state")) for k in self.segments}
        self.command_subs = {k: self.create_subscription(
            JointState, wire.command_topic(k, ns), lambda m, k=k: self.on_command(k, m),
            qos_profile("command", wire.ACTING_READER_DEPTH)) for k in self.segments}
        self.diag_pub = self.create_publisher(DiagnosticArray, wire.DIAGNOSTICS_TOPIC,
                                              qos_profile("diagnostics"))
        self.alive_pub = self.create_publisher(Empty, ns + wire.DRIVER_ALIVE_SUFFIX,
                                               ros_liveness.driver_alive_qos())  # 1 s lease
        self.create_subscription(Int64, ns + wire.RECORDER_ACK_SUFFIX, self.ack,
                                 ros_liveness.leased_qos())
        self.create_timer(wire.DRIVER_HEARTBEAT_PERIOD_S, lambda: self.alive_pub.publish(Empty()))
        self.create_timer(0.5, lambda: self.started and self.exit_code is None and self.status(
            WARN if self.failed else OK, "running"))
        self.step, self.t_ns, self.started, self.waiting, self.exit_code = 0, 0, False, False, None
        self.pending, self.failed, self.answer_stamp, self.matched_since = set(), set(), {}, None
        self.counts, self.acked = dict(command_timeouts=0, rejected_commands=0, late_commands=0), -2
        self.created = self.ack_wall = time.monotonic()
        doc = dict(arm=ap.arm, n_segments=len(self.segments), dt=self.dt, n_steps=self.n_steps)
        topic = ns + wire.DESCRIPTION_SUFFIX  # latched: a recorder or report joining later gets it
        self.create_publisher(String, topic, qos_profile(wire.DOCUMENT_QOS)).publish(String(data=(
            command_auth.sign_json(self.doc_key, topic, doc) if self.doc_key else json.dumps(doc))))
        self.create_timer(0.005, self.loop)

    def measure(self, k):  # (nodes, strain, rate) of segment k's state: every node, with rates
        return self.nodes[k], self.plants[k].strain, self.plants[k].rate

    def ready_for_step_0(self, now):
        """Section 6: by node name, observers read every state, controllers theirs, and write."""
        wait = self.p["wait_for_subscribers"]
        observers = {n for n in wait if n != "controllers" and "segment_controller_" not in n}
        matched = True
        for k in self.segments:
            state, command = self.state_pubs[k], self.command_subs[k]
            readers = {e.node_name for e in self.get_subscriptions_info_by_topic(state.topic_name)}
            both = readers & {e.node_name for e in self.get_publishers_info_by_topic(
                command.topic_name)}
            ctl = both if "controllers" in wait else both & {f"segment_controller_{k}"}
            has_ctl = "controllers" in wait or f"segment_controller_{k}" in wait
            matched &= observers <= readers and (bool(ctl) or not has_ctl) and (
                state.get_subscription_count() >= len(observers) + has_ctl
                and command.get_publisher_count() >= has_ctl)
        self.matched_since = (self.matched_since or now) if matched else None
        if not matched and now - self.created > self.p["startup_timeout_s"]:
            self.status(ERROR, f"subscribers {wait} not matched before step 0", code=2)
        settle = self.p["settle_s"] if "recorder" not in wait or self.acked >= -1 else 5.0
        return matched and now - self.matched_since >= settle

    def on_command(self, k, msg):
        stamp, newest = stamp_ns(msg), self.answer_stamp.get(k, -1)
        try:
            if self.keys and not command_auth.verify(self.keys[k], stamp, list(msg.name),
                                                     bytes(msg.effort), msg.header.frame_id):
                raise wire.WireError("not segment k's tag")  # checked first: never an answer
            if stamp < self.t_ns and (self.mode == "lockstep" or stamp <= newest):
                self.counts["late_commands"] += 1  # never applied, but the segment is alive
                return self.failed.discard(k)
            if stamp > self.t_ns or stamp == newest:
                raise wire.WireError(f"stamp {stamp} ns: a future sample or a second answer")
            _, self.plants[k].stress = unpack_command(msg, self.nodes[k])  # names, lengths, finite
        except wire.WireError as exc:
            self.counts["rejected_commands"] += 1
            return self.get_logger().warning(f"segment {k}: {exc}", throttle_duration_sec=1.0)
        self.answer_stamp[k] = stamp
        self.failed, self.pending = self.failed - {k}, self.pending - {k}

    def ack(self, msg):  # self.acked: -2 none yet, -1 READY, else the newest held stamp (ns)
        if -1 <= msg.data <= self.t_ns:  # a stamp never published is no recorder's
            self.acked, self.ack_wall = max(msg.data, self.acked), time.monotonic()

    def publish_sample(self, now):
        self.t_ns = wire.seconds_to_nanoseconds(t := self.step * self.dt)
        for k in self.segments:
            msg = pack_state(None, t, *self.measure(k))
            if self.keys:  # tag last, over the values exactly as sent
                msg.header.frame_id = command_auth.tag(self.keys[k], self.t_ns, list(msg.name),
                                                       bytes(msg.position) + bytes(msg.velocity))
            self.state_pubs[k].publish(msg)
        self.pending, self.waiting, self.published_at = set(self.segments) - self.failed, True, now

    def advance(self):  # the commands over t_i -> t_i+1: zero for a failed or stale one
        oldest = self.t_ns - wire.seconds_to_nanoseconds(self.p["staleness_s"] or self.dt)
        for k in self.segments:
            fresh = self.answer_stamp.get(k, -1) >= oldest and k not in self.failed
            self.plants[k].step(self.plants[k].stress if fresh else 0.0, self.dt)
        self.step, self.waiting = self.step + 1, False

    def loop(self):
        now = time.monotonic()
        if self.exit_code is not None or not (self.started or self.ready_for_step_0(now)):
            return
        if not self.started:
            self.started, self.next_tick = True, now + self.dt
            return self.publish_sample(now)
        if self.mode == "realtime":
            if now < self.next_tick:
                return
            self.next_tick = max(self.next_tick + self.dt, now + 0.5 * self.dt)  # late: no burst
            if self.step >= self.n_steps:
                return self.status(OK, f"finished {self.n_steps} steps", code=0)
            self.advance()
            return self.publish_sample(now)
        if self.waiting and self.pending and now - self.published_at > self.p["command_timeout_s"]:
            self.counts["command_timeouts"] += len(self.pending)  # failed: not waited for again
            self.failed, self.pending = self.failed | self.pending, set()
        if self.waiting and not self.pending and self.step < self.n_steps:
            self.advance()
        need = self.t_ns if self.waiting else wire.seconds_to_nanoseconds(  # sample i once
            (self.step - self.window) * self.dt)  # i - record_window is held, the end once i is
        held = self.acked >= -1 and self.window > 0 and self.acked < need
        if self.waiting and not self.pending and not held:  # the last sample, answered and held
            return self.status(OK, f"finished {self.n_steps} steps", code=0)
        if not self.waiting and not held:
            self.publish_sample(now)
        if held and now - self.ack_wall > self.p["record_timeout_s"]:
            self.status(ERROR, f"step {self.step}: the recorder stopped acknowledging", code=1)

    def status(self, level, message, code=None, **extra):
        values = dict(step=self.step, time_s=self.step * self.dt, mode=self.mode,
                      failed_segments=",".join(map(str, sorted(self.failed))), **self.counts)
        msg = DiagnosticArray(status=[DiagnosticStatus(
            level=level, name="soft_arm/minimal_driver", message=message,
            values=[KeyValue(key=k, value=str(v)) for k, v in {**values, **extra}.items()])])
        if self.doc_key:
            ros_wire.sign_diagnostics(self.doc_key, msg)  # the recorder keeps only the run's own
        self.diag_pub.publish(msg)
        self.exit_code = self.exit_code if code is None else code


def main(driver_class=MinimalDriver):
    rclpy.init(args=sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    node = driver_class()
    for sig in (signal.SIGINT, signal.SIGTERM):  # a clean stop: a final WARN status, exit 0
        signal.signal(sig, lambda *_: node.status(WARN, "stopped", 0, stopped_by="signal"))
    while rclpy.ok() and node.exit_code is None:
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.2)  # the final status leaves before the participant goes
    rclpy.try_shutdown()
    return node.exit_code


if __name__ == "__main__":
    sys.exit(main())
