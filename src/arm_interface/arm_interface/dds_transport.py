"""The DDS transport of a run's nodes on one host: loopback UDP, or rmw's LOCALHOST setup.

``udp`` (the default of `soft-arm launch`): every node's Fast DDS participant uses UDPv4 on
127.0.0.1 only, discovery by unicast to this host's ports (fastdds_loopback_udp.xml, given as the
default profile through FASTRTPS_DEFAULT_PROFILES_FILE, with ROS_AUTOMATIC_DISCOVERY_RANGE set to
SYSTEM_DEFAULT so that rmw_fastrtps adds no transport of its own). Nothing leaves the host, as
with LOCALHOST.

``shm``: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, under which rmw_fastrtps always adds the
shared-memory transport beside UDP. Fast DDS's shared memory stalls the other processes of a run
when one of them is killed by a signal it cannot handle (SIGKILL, a crash): a sender that meets
the dead process's port waits out a port health check (1 s) in its publishing thread, and
samples to the live nodes can stay undelivered for seconds or not at all (docs/dds_transport.md
has the measurements). A run that must survive a killed node therefore uses ``udp``.

Processes on the two transports still talk to each other (over UDP): a `ros2 topic echo` or a
hardware driver started with the LOCALHOST range sees a ``udp`` run.
"""
from __future__ import annotations

from pathlib import Path

TRANSPORTS = ("udp", "shm")
#: the Fast DDS XML profile of ``udp``
LOOPBACK_UDP_PROFILE = Path(__file__).with_name("fastdds_loopback_udp.xml")
#: environment variables through which Fast DDS 2.x reads a default XML profile
PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def transport_environment(env: dict[str, str], transport: str) -> dict[str, str]:
    """``env`` with the variables that give a child process ``transport`` (one of TRANSPORTS).
    A Fast DDS profile the user named already (PROFILE_VARIABLES) is theirs: ``udp`` then
    leaves the transport to it and only keeps discovery on this host."""
    if transport not in TRANSPORTS:
        raise ValueError(f"unknown DDS transport {transport!r}: one of {TRANSPORTS}")
    out = dict(env)
    ours = str(LOOPBACK_UDP_PROFILE)
    users = [out[v] for v in PROFILE_VARIABLES if out.get(v) and out[v] != ours]
    if transport == "shm" or users:
        if transport == "shm":
            for v in PROFILE_VARIABLES:
                if out.get(v) == ours:
                    del out[v]
        out["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        return out
    if not LOOPBACK_UDP_PROFILE.is_file():
        raise FileNotFoundError(f"the loopback UDP profile {LOOPBACK_UDP_PROFILE} is missing "
                                f"(a broken install of arm_interface)")
    out["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(LOOPBACK_UDP_PROFILE)
    out["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
    return out
