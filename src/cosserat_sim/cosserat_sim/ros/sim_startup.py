"""Start-up and graph watch of the simulator node (cosserat_sim.ros.simulator_node): a mixin of
SimulatorNode, split off so that when the run may start, and what on the graph stops it, read in
one place.

Before step 0: every expected subscriber matched (cosserat_sim.ros.startup), no other driver's
states on the same topics, no required node gone, and the recorder's READY (or a warning after
``RECORDER_READY_S``). During the run, every 0.5 s: the recorder still there, and publishers on
the command topics other than the controllers matched at start-up (reported).

The host (SimulatorNode) owns the state read here and provides ``_fail``, ``_pump``,
``_status`` and ``_publish_diagnostics``.
"""
from __future__ import annotations

import time as wallclock

from arm_interface import wire
from cosserat_sim.ros.startup import command_publishers, missing_subscribers, vanished

#: the process exit statuses (SimulatorNode.done resolves to one)
EXIT_OK, EXIT_RUN_FAILED, EXIT_STARTUP_FAILED = 0, 1, 2
#: s after every subscriber matched that the recorder's acknowledgement publisher is waited for
ACK_DISCOVERY_S = 2.0
#: s after that the recorder's READY (every command publisher matched) is waited for
RECORDER_READY_S = 5.0
#: s without an acknowledgement (the recorder repeats its newest every 0.25 s) before the
#: recorder is taken for gone and the run stops (a stall of a second or two comes back)
RECORDER_LAPSE_S = 5.0


class SimulatorStartup:
    """How SimulatorNode waits for its subscribers before step 0 and watches the graph after."""

    def missing_subscribers(self) -> list[str]:
        """What is not matched yet (empty: ready for step 0)."""
        missing = missing_subscribers(self, self.wait, self.segments, self.params.namespace,
                                      self.state_pubs, self.command_subs, self.clock_pub,
                                      self.diagnostics_pub)
        return missing

    def _check_startup(self) -> None:
        if self.started or self.done.done():
            return
        now = wallclock.perf_counter()
        topic = wire.state_topic(self.segments[0], self.params.namespace)
        publishers = self.get_publishers_info_by_topic(topic)
        if len(publishers) > 1:  # this node's own publisher is one of them
            names = ", ".join(sorted({f"{p.node_namespace.rstrip('/')}/{p.node_name}"
                                      for p in publishers}))
            self._fail(f"{len(publishers) - 1} other publisher(s) of states on {topic} (among "
                       f"{names}): another run on this ROS_DOMAIN_ID and namespace? Two would "
                       f"steer each other: use another --domain-id or --namespace",
                       code=EXIT_STARTUP_FAILED)
            return
        gone = vanished(self, self.wait, self.seen_nodes)
        if gone:
            message = (f"required node(s) {', '.join(gone)} exited during start-up: stopping "
                       f"before step 0")
            self._fail(message, code=EXIT_STARTUP_FAILED)
            return
        missing = self.missing_subscribers()
        if missing:
            self.matched_since = None
            if now - self.created_wall > self.startup_timeout_s:
                message = (f"subscribers not matched after {self.startup_timeout_s:.0f} s: "
                           + "; ".join(missing))
                self._fail(message, code=EXIT_STARTUP_FAILED)
            return
        if self.matched_since is None:
            self.matched_since = now
            return
        if now - self.matched_since < self.settle_s:
            return
        if (self.ack_sub is not None and self.ack_sub.get_publisher_count() < 1
                and now - self.matched_since < ACK_DISCOVERY_S):
            return  # the recorder is matched; its acknowledgement publisher may be on its way
        if (self.ack_sub is not None and self.ack_sub.get_publisher_count() >= 1
                and (not self.recorder_ready or self.backbone_pub.get_subscription_count() < 1
                     or not self.coverage.heard)):
            # the recorder says READY once every command publisher is matched (else a short
            # run's first commands could go unrecorded); its backbone subscription too
            if now - self.matched_since < RECORDER_READY_S:
                return
            if not self.ready_warned:
                self.ready_warned = True
                self.get_logger().warning(
                    f"the recorder has not said READY (every command publisher matched, the "
                    f"run's documents in the bag) and matched the backbone within "
                    f"{RECORDER_READY_S:g} s: starting; early messages may be missing from the "
                    f"bag")
        self.startup_timer.cancel()
        self._start()

    def _start(self) -> None:
        self.started = True
        if self.ack_sub is not None and self.ack_sub.get_publisher_count() < 1:
            # a recorder that does not acknowledge (another tool's): no back-pressure
            self.get_logger().warning(
                "the recorder publishes no acknowledgements: lockstep cannot wait for it, so "
                "samples can be lost if it stalls")
            self.destroy_subscription(self.ack_sub)
            self.ack_sub = None
            self.recorder = None
        if self.held_sub is not None and (self.recorder is None or (
                not self.coverage.heard and self.held_sub.get_publisher_count() < 1)):
            if self.recorder is not None:
                self.get_logger().warning(
                    f"the recorder does not say what it holds on {self.held_sub.topic_name}: "
                    f"lockstep waits for its states only, so a command it lags on can be lost")
            self.destroy_subscription(self.held_sub)
            self.held_sub = None
            self.coverage = None
        if self.wait.any_controller or self.wait.controllers:
            # segment k's controller, as matched now: later publishers on command k are foreign
            self.matched_command_gids = {
                k: command_publishers(self, self.wait, k, self.params.namespace)
                for k in self.segments}
        self.wall_start = self.last_tick = wallclock.perf_counter()
        self.next_progress = self.wall_start + self.progress_period_s
        self.next_diagnostics = self.wall_start + self.diagnostics_period_s
        print(f"started {self.n_steps} steps ({self.mode}): all subscribers matched", flush=True)
        self.get_logger().info("all subscribers matched: step 0")
        self._publish_diagnostics(*self._status())
        self.to_publish = True
        self._pump()
        if self.mode == "realtime":
            from rclpy.clock import Clock as RosClock
            from rclpy.clock import ClockType

            self.tick_timer = self.create_timer(self.dt, self._tick,
                                                clock=RosClock(clock_type=ClockType.STEADY_TIME))

    def _check_graph(self) -> None:
        """Every 0.5 s of the run: the recorder still there (else stop: nothing would be
        recorded), and foreign publishers on the command topics (reported)."""
        if self.recorder is not None and (
                (self.last_ack_wall is not None and wallclock.perf_counter()
                 - self.last_ack_wall > RECORDER_LAPSE_S)
                or self.ack_sub.get_publisher_count() < 1
                or any(p.get_subscription_count() < 1 for p in self.state_pubs.values())):
            self._fail("the recorder (a required node) is gone: stopping, the run would go "
                       "unrecorded", self.step_index, self.step_index * self.dt)
            return
        for k, gids in self.matched_command_gids.items():
            if not gids:
                continue
            pubs = self.get_publishers_info_by_topic(
                wire.command_topic(k, self.params.namespace))
            foreign = [e for e in pubs if bytes(e.endpoint_gid) not in gids]
            if len(foreign) > self.foreign[k]:
                names = ", ".join(f"{e.node_namespace.rstrip('/')}/{e.node_name}" for e in foreign)
                self.get_logger().warning(
                    f"segment {k}: {len(foreign)} publisher(s) on its command topic besides "
                    f"its matched controller: {names}" +
                    (" (their commands fail authentication)" if self.keys is not None else
                     " (no run key: commands cannot be told apart; see docs/threat_model.md)"))
            self.foreign[k] = max(self.foreign[k], len(foreign))
