"""The driver start-up rule (docs/hardware_driver.md, start-up), shared by every driver node.

Before step 0 a driver waits until everything in its ``wait_for_subscribers`` list is matched
(volatile QoS drops what is published before a subscriber matches):

- ``controllers``: for every segment k, some node subscribes to state k and publishes command k;
- ``segment_controller_<k>`` (or ``segment_<k>_controller``): that node does, for segment k;
- any other name (an observer such as the recorder): that node subscribes to every state topic,
  and /clock and /diagnostics are matched as often as the observers there ask;
- and the driver's own publishers/subscriptions report the matched counts this implies;
- (the simulator's own rule) an observer named ``recorder`` that publishes
  ``<ns>/recorder/ack`` is waited for in lockstep (back-pressure, DESIGN.md section 6).

A required node that was seen on the graph and then vanishes before step 0 has exited:
``vanished`` names it, and the driver stops at once.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Iterable

from arm_interface import wire

#: topic (under the namespace) of the recorder's acknowledgements, std_msgs/Int64: the stamp (ns)
#: of the newest state sample it holds from every segment
RECORDER_ACK_SUFFIX = "/recorder/ack"

CONTROLLER_NAME = re.compile(
    r"^(?:.*/)?(?:segment_controller_([1-9][0-9]*)|segment_([1-9][0-9]*)_controller)$")


def wait_descriptor():
    """The ``wait_for_subscribers`` parameter's descriptor (read-only, described)."""
    from rcl_interfaces.msg import ParameterDescriptor

    return ParameterDescriptor(read_only=True, description=(
        "who must be matched before step 0: controllers (every segment's), "
        "segment_controller_<k>, recorder or any node's name; [''] for none"))


@dataclass
class WaitList:
    """A parsed ``wait_for_subscribers`` list."""

    any_controller: bool = False  #: "controllers": one controller per segment, any name
    controllers: dict[int, str] = field(default_factory=dict)  #: segment -> named controller
    observers: list[str] = field(default_factory=list)  #: subscribers of every state topic

    @classmethod
    def parse(cls, names: Iterable[str], n_segments: int) -> "WaitList":
        wait = cls()
        for name in (str(x).strip() for x in names):
            if not name:
                continue
            m = CONTROLLER_NAME.match(name)
            if name == "controllers":
                wait.any_controller = True
            elif m and 1 <= int(m.group(1) or m.group(2)) <= n_segments:
                wait.controllers[int(m.group(1) or m.group(2))] = name
            else:
                wait.observers.append(name)
        return wait

    def names(self) -> list[str]:
        """The required nodes named in the list (controllers named, observers)."""
        return sorted(self.controllers.values()) + self.observers

    def describe(self) -> list[str]:
        return (["controllers"] if self.any_controller else []) + \
            sorted(self.controllers.values()) + self.observers


def _has(endpoints, name: str) -> bool:
    for e in endpoints:
        full = e.node_namespace.rstrip("/") + "/" + e.node_name
        if e.node_name == name or full == name or full.lstrip("/") == name.lstrip("/"):
            return True
    return False


def missing_subscribers(node, wait: WaitList, segments: Iterable[int], namespace: str,
                        state_pubs: dict, command_subs: dict, clock_pub,
                        diagnostics_pub) -> list[str]:
    """What is not matched yet for ``node`` (an rclpy Node); empty: ready for step 0."""
    missing: list[str] = []
    for k in segments:
        topic, ctopic = wire.state_topic(k, namespace), wire.command_topic(k, namespace)
        subs = node.get_subscriptions_info_by_topic(topic)
        needed = len(wait.observers)
        missing += [f"{name} on {topic}" for name in wait.observers if not _has(subs, name)]
        controller = wait.controllers.get(k)
        if controller is not None or wait.any_controller:
            needed += 1
            pubs = node.get_publishers_info_by_topic(ctopic)
            if controller is not None:
                if not (_has(subs, controller) and _has(pubs, controller)):
                    missing.append(f"{controller} on {topic} and {ctopic}")
            else:
                both = ({(e.node_namespace, e.node_name) for e in subs}
                        & {(e.node_namespace, e.node_name) for e in pubs})
                if not both:
                    missing.append(f"a controller subscribing {topic} and publishing {ctopic}")
            if command_subs[k].get_publisher_count() < 1:
                missing.append(f"{ctopic}: no matched publisher")
        if state_pubs[k].get_subscription_count() < needed:
            missing.append(f"{topic}: {state_pubs[k].get_subscription_count()} of "
                           f"{needed} subscriptions matched")
    if wait.observers:
        for pub, topic in ((clock_pub, wire.CLOCK_TOPIC),
                           (diagnostics_pub, wire.DIAGNOSTICS_TOPIC)):
            subs = node.get_subscriptions_info_by_topic(topic)
            want = sum(1 for name in wait.observers if _has(subs, name))
            if pub.get_subscription_count() < want:
                missing.append(f"{topic}: observers not matched yet")
    return missing


def node_present(node_names: Iterable[tuple[str, str]], name: str) -> bool:
    """Whether ``name`` (bare or with namespace) is among (name, namespace) pairs."""
    for n, ns in node_names:
        full = ns.rstrip("/") + "/" + n
        if n == name or full == name or full.lstrip("/") == name.lstrip("/"):
            return True
    return False


def vanished(node, wait: WaitList, seen: set[str]) -> list[str]:
    """Required nodes seen before (``seen`` is updated) and gone from the graph now."""
    present = node.get_node_names_and_namespaces()
    gone = []
    for name in wait.names():
        if node_present(present, name):
            seen.add(name)
        elif name in seen:
            gone.append(name)
    return gone


def command_publishers(node, wait: WaitList, k: int, namespace: str) -> set[bytes]:
    """Endpoint gids of the command-k publishers of segment k's matched controller (the node
    named in the list, or the one that subscribes state k and publishes command k)."""
    topic, ctopic = wire.state_topic(k, namespace), wire.command_topic(k, namespace)
    pubs = node.get_publishers_info_by_topic(ctopic)
    name = wait.controllers.get(k)
    if name is not None:
        return {bytes(e.endpoint_gid) for e in pubs if _has([e], name)}
    subs = {(e.node_namespace, e.node_name) for e in node.get_subscriptions_info_by_topic(topic)}
    return {bytes(e.endpoint_gid) for e in pubs if (e.node_namespace, e.node_name) in subs}
