"""The run's DDS transport (arm_interface.dds_transport): the environment each choice gives a
child, and the loopback profile's content (UDPv4 on 127.0.0.1 only, no built-in transports, no
multicast)."""
from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

from arm_interface.dds_transport import LOOPBACK_UDP_PROFILE, transport_environment

NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def test_udp_names_the_loopback_profile_and_leaves_discovery_to_it():
    env = transport_environment({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "X": "1"}, "udp")
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(LOOPBACK_UDP_PROFILE)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    assert env["X"] == "1"


def test_shm_is_rmw_localhost_setup():
    env = transport_environment({"FASTRTPS_DEFAULT_PROFILES_FILE": ""}, "shm")
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert not env["FASTRTPS_DEFAULT_PROFILES_FILE"]


def test_a_profile_of_the_user_is_kept():
    for var in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
        env = transport_environment({var: "/etc/mine.xml"}, "udp")
        assert env[var] == "/etc/mine.xml"
        assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"


def test_the_loopback_profile_inherited_is_not_a_users():
    env = transport_environment({"FASTRTPS_DEFAULT_PROFILES_FILE": str(LOOPBACK_UDP_PROFILE)},
                                "udp")
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    env = transport_environment(env, "shm")
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in env
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"


def test_an_unknown_transport_is_an_error():
    with pytest.raises(ValueError, match="unknown DDS transport 'tcp'"):
        transport_environment({}, "tcp")


def test_the_profile_is_loopback_udp_only():
    root = ET.parse(LOOPBACK_UDP_PROFILE).getroot()
    (descriptor,) = root.findall("f:transport_descriptors/f:transport_descriptor", NS)
    assert descriptor.findtext("f:type", namespaces=NS) == "UDPv4"
    assert [a.text for a in descriptor.findall("f:interfaceWhiteList/f:address", NS)] == \
        ["127.0.0.1"]
    (participant,) = root.findall("f:participant", NS)
    assert participant.get("is_default_profile") == "true"
    rtps = participant.find("f:rtps", NS)
    assert rtps.findtext("f:useBuiltinTransports", namespaces=NS) == "false"
    assert [t.text for t in rtps.findall("f:userTransports/f:transport_id", NS)] == \
        [descriptor.findtext("f:transport_id", namespaces=NS)]
    builtin = rtps.find("f:builtin", NS)
    assert builtin.find("f:metatrafficMulticastLocatorList", NS) is None
    for where in ("metatrafficUnicastLocatorList", "initialPeersList"):
        assert [a.text for a in builtin.findall(f"f:{where}/f:locator/f:udpv4/f:address", NS)] \
            == ["127.0.0.1"], where
