"""Driver liveness: the driver's heartbeat, and a watcher's judgement that the driver is gone.

The driver publishes DRIVER_ALIVE_SUFFIX (DriverHeartbeat, advertise_driver); every node that
depends on it watches that heartbeat and the graph (DriverWatch) and ends once the driver is
lost. The QoS profiles (leased_qos, driver_alive_qos) match the pure descriptions in
arm_interface.wire. Nothing here imports rclpy at module level.
"""
from __future__ import annotations

#: topic (under the namespace) of the driver's heartbeat: std_msgs/Empty, published every
#: DRIVER_HEARTBEAT_PERIOD_S of wall-clock time while the driver runs
DRIVER_ALIVE_SUFFIX = "/driver/alive"
DRIVER_LEASE_S = 1.0
DRIVER_HEARTBEAT_PERIOD_S = 0.25
#: s without a heartbeat after which a watcher takes the driver for gone (a driver stopped or
#: starved for this long is gone too: nothing it publishes can be trusted to come)
DRIVER_HEARTBEAT_TIMEOUT_S = 3.0


def leased_qos(depth: int = 10, lease_s: float = DRIVER_LEASE_S):
    """Reliable, volatile, KEEP_LAST ``depth`` with AUTOMATIC liveliness of ``lease_s``: a
    writer whose process dies lapses within ``lease_s`` (the graph takes ~20 s after SIGKILL).
    Used for the recorder's acknowledgements (cosserat_sim.ros.startup.RECORDER_ACK_SUFFIX)."""
    from rclpy.duration import Duration
    from rclpy.qos import LivelinessPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      liveliness=LivelinessPolicy.AUTOMATIC,
                      liveliness_lease_duration=Duration(seconds=lease_s))


def driver_alive_qos(lease_s: float = DRIVER_LEASE_S):
    """QoS of DRIVER_ALIVE_SUFFIX (driver and watchers alike): reliable, depth 1, AUTOMATIC
    liveliness of ``lease_s``."""
    return leased_qos(depth=1, lease_s=lease_s)


class DriverHeartbeat:
    """The driver's side of DriverWatch: ``beat()`` as often as convenient (it publishes at most
    every ``period_s`` of wall-clock time). A heartbeat, not only DDS liveliness: Fast DDS does
    not always deliver the liveliness-lost event (ros2/rmw_fastrtps#384; the graph then lags by
    the participant lease), and event callbacks on an EventsExecutor can crash on
    teardown (ros2/rclpy#1644). A message's absence is seen by every watcher's own clock."""

    def __init__(self, node, namespace: str, period_s: float = DRIVER_HEARTBEAT_PERIOD_S):
        import time

        from std_msgs.msg import Empty

        from arm_interface import wire

        self._clock = time.monotonic
        self.period_s = period_s
        self.publisher = node.create_publisher(
            Empty, wire.normalize_namespace(namespace) + DRIVER_ALIVE_SUFFIX, driver_alive_qos())
        self._msg = Empty()
        self._next = 0.0
        self.beats = 0

    def beat(self) -> None:
        now = self._clock()
        if now >= self._next:
            self._next = now + self.period_s
            self.publisher.publish(self._msg)
            self.beats += 1


def advertise_driver(node, namespace: str) -> DriverHeartbeat:
    """The driver's heartbeat publisher (keep it; call ``beat()`` periodically)."""
    return DriverHeartbeat(node, namespace)


class DriverWatch:
    """Is the driver still there? Two signs, either suffices once the driver was seen:

    - the heartbeat (DriverHeartbeat): none for ``timeout_s`` after one arrived (so a SIGKILL
      is seen within the timeout plus one check period, ``period_s``);
    - the graph (a driver that sends no heartbeat): no publisher left on ``topic`` for
      ``grace_s`` (quick after a clean exit; ~20 s after a crash, Fast DDS's participant lease).

    Call ``arm()`` once the driver's data arrived, then ``check()`` periodically (spin_until's
    ``between``); ``lost`` says the driver is gone.
    """

    def __init__(self, node, topic: str, namespace: str = "/arm", grace_s: float = 1.0,
                 period_s: float = 0.25, timeout_s: float = DRIVER_HEARTBEAT_TIMEOUT_S):
        import time

        from std_msgs.msg import Empty

        from arm_interface import wire

        self._clock = time.monotonic
        self.node, self.topic, self.grace_s, self.period_s = node, topic, grace_s, period_s
        self.timeout_s = timeout_s
        self.seen = False
        self.armed = False
        self.last_beat: float | None = None
        self.beats = 0
        self.absent_since: float | None = None
        self.lost = False
        self.reason = ""
        self._next = self._clock()
        self._alive_sub = node.create_subscription(
            Empty, wire.normalize_namespace(namespace) + DRIVER_ALIVE_SUFFIX, self._on_beat,
            driver_alive_qos())

    def arm(self) -> None:
        """Start judging: call once data from the driver arrived (a stale driver of another run
        on the same domain must not count)."""
        self.armed = True

    def _on_beat(self, _msg) -> None:
        self.last_beat = self._clock()
        self.beats += 1

    def check(self) -> bool:
        """True once the driver is lost (after the watch was armed and the driver seen)."""
        now = self._clock()
        if self.lost or not self.armed or now < self._next:
            return self.lost
        self._next = now + self.period_s
        if self.last_beat is not None and now - self.last_beat > self.timeout_s:
            self.lost = True
            self.reason = f"no heartbeat for {now - self.last_beat:.1f} s"
        elif self.node.count_publishers(self.topic) > 0:
            self.seen, self.absent_since = True, None
        elif self.seen:
            if self.absent_since is None:
                self.absent_since = now
            elif now - self.absent_since >= self.grace_s:
                self.lost = True
                self.reason = f"no publisher on {self.topic} for {now - self.absent_since:.1f} s"
        return self.lost

