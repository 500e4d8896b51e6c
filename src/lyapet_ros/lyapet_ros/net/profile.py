"""The Fast DDS profiles of lyapet's hosts: the standard one (``config/fastdds_udp.xml``)
and what the DDS levers of ``wire: lean`` add to it (``config/fastdds_lean.xml``;
:mod:`lyapet_plant_sim.core.wire_mode`, ``docs/network.md``).

Standard: UDPv4 only, a reliable writer that announces what it has every 20 ms (the
default 3 s heartbeat would stall a lockstep loop for up to 3 s at every lost packet) and
repairs at once, a reader that answers a heartbeat at once. Lean adds, per lever:

* ``link_timing``: a participant announces itself every 20 s (Fast DDS: 3 s) with a lease
  of 60 s (20 s), after 2 initial announcements (5), and a reliable writer's heartbeat
  every :data:`LEAN_HEARTBEAT_MS` (1 s): on a slow link the periodic announcements of
  every participant and the heartbeats of every writer are what fills it when the
  controller is silent, and a heartbeat sooner than the link's queueing delay (1 s at
  20 kbit/s) is answered late and sent again and again;
* ``one_copy_control``: the control readers and the ROS graph's readers
  (``ros_discovery_info``; ``profile_name`` the topic name, as rmw_fastrtps looks
  profiles up) listen on the multicast group :data:`CONTROL_GROUP`, so that a writer
  sends one datagram for all of them (the bridge, or a switch, copies it).

The discovery server (``discovery_server``) is not in the profile: rmw_fastrtps makes a
participant a client of the servers ``ROS_DISCOVERY_SERVER`` names (:func:`lean_env`).
"""
from __future__ import annotations

from lyapet_plant_sim.core.wire_mode import levers

__all__ = ["FASTDDS_PROFILE", "fastdds_profile", "CONTROL_GROUP", "DISCOVERY_PORT",
           "LEAN_HEARTBEAT_MS", "lean_env"]

#: the multicast group and port of the control readers (``one_copy_control``)
CONTROL_GROUP = ("239.255.0.201", 7398)   # below every Fast DDS port (7400 + ...)
#: the ROS graph's topic (rmw_dds_common: every participant's nodes and endpoints)
GRAPH_TOPIC = "ros_discovery_info"
#: the discovery server's UDP port (Fast DDS's default)
DISCOVERY_PORT = 11811
#: a reliable writer's heartbeat period with ``link_timing`` [ms]
LEAN_HEARTBEAT_MS = 1000.0

_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>lyapet_udp</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="lyapet_participant" is_default_profile="true">
      <rtps>
        <userTransports><transport_id>lyapet_udp</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
{builtin}      </rtps>
    </participant>
    <data_writer profile_name="lyapet_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>{sec}</sec><nanosec>{nanosec}</nanosec></heartbeatPeriod>
        <nackResponseDelay><sec>0</sec><nanosec>0</nanosec></nackResponseDelay>
      </times>
    </data_writer>
{readers}  </profiles>
</dds>
"""

_READER = """    <data_reader profile_name="{name}"{default}>
      <times>
        <heartbeatResponseDelay><sec>0</sec><nanosec>0</nanosec></heartbeatResponseDelay>
      </times>
{locators}    </data_reader>
"""

_MULTICAST = """      <multicastLocatorList>
        <locator><udpv4><address>{address}</address><port>{port}</port></udpv4></locator>
      </multicastLocatorList>
"""

_TIMING = """        <builtin>
          <discovery_config>
            <leaseDuration><sec>60</sec></leaseDuration>
            <leaseAnnouncement><sec>20</sec></leaseAnnouncement>
            <initialAnnouncements>
              <count>2</count>
              <period><sec>0</sec><nanosec>200000000</nanosec></period>
            </initialAnnouncements>
          </discovery_config>
        </builtin>
"""


def fastdds_profile(heartbeat_ms: float = 20.0, wire: str = "standard",
                    control_topics: tuple = ("/control",)) -> str:
    """The Fast DDS profile of the bed (and of real hosts): UDPv4 only, NACKs answered at
    once, a reliable writer's heartbeat every ``heartbeat_ms`` (with ``link_timing``: at
    least :data:`LEAN_HEARTBEAT_MS`), and the DDS levers of ``wire`` (see the module
    docstring; ``control_topics``: the fully qualified control topics, one per vehicle)."""
    on = levers(wire)
    if "link_timing" in on:
        heartbeat_ms = max(heartbeat_ms, LEAN_HEARTBEAT_MS)
    ns = round(heartbeat_ms * 1e6)
    readers = _READER.format(name="lyapet_reader", default=' is_default_profile="true"',
                             locators="")
    if "one_copy_control" in on:
        group = _MULTICAST.format(address=CONTROL_GROUP[0], port=CONTROL_GROUP[1])
        readers += "".join(_READER.format(name=t, default="", locators=group)
                           for t in (*control_topics, GRAPH_TOPIC))
    return _PROFILE.format(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000,
                           builtin=_TIMING if "link_timing" in on else "", readers=readers)


def lean_env(wire: str, server_address: str) -> dict:
    """The environment of a node of set-up ``wire``: with ``discovery_server``, a client of
    the server at ``server_address`` (``ROS_DISCOVERY_SERVER``)."""
    if "discovery_server" not in levers(wire):
        return {}
    return {"ROS_DISCOVERY_SERVER": f"{server_address}:{DISCOVERY_PORT}"}


#: the profile with the default 20 ms heartbeat (``config/fastdds_udp.xml``)
FASTDDS_PROFILE = fastdds_profile()
