<?xml version="1.0" encoding="UTF-8" ?>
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
        <builtin>
          <discovery_config>
            <leaseDuration><sec>60</sec></leaseDuration>
            <leaseAnnouncement><sec>20</sec></leaseAnnouncement>
            <initialAnnouncements>
              <count>2</count>
              <period><sec>0</sec><nanosec>200000000</nanosec></period>
            </initialAnnouncements>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="lyapet_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod>
        <nackResponseDelay><sec>0</sec><nanosec>0</nanosec></nackResponseDelay>
      </times>
    </data_writer>
    <data_reader profile_name="lyapet_reader" is_default_profile="true">
      <times>
        <heartbeatResponseDelay><sec>0</sec><nanosec>0</nanosec></heartbeatResponseDelay>
      </times>
    </data_reader>
    <data_reader profile_name="/control">
      <times>
        <heartbeatResponseDelay><sec>0</sec><nanosec>0</nanosec></heartbeatResponseDelay>
      </times>
      <multicastLocatorList>
        <locator><udpv4><address>239.255.0.201</address><port>7398</port></udpv4></locator>
      </multicastLocatorList>
    </data_reader>
    <data_reader profile_name="ros_discovery_info">
      <times>
        <heartbeatResponseDelay><sec>0</sec><nanosec>0</nanosec></heartbeatResponseDelay>
      </times>
      <multicastLocatorList>
        <locator><udpv4><address>239.255.0.201</address><port>7398</port></udpv4></locator>
      </multicastLocatorList>
    </data_reader>
  </profiles>
</dds>
