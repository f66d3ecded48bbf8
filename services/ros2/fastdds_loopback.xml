<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS (ROS 2 Jazzy's rmw_fastrtps_cpp) on this host only: UDPv4 bound to 127.0.0.1 and
     shared memory, no built-in transports (they would use every interface). The tests, benches and
     the default `ibvs ros2` run with it (FASTRTPS_DEFAULT_PROFILES_FILE) and WITHOUT
     ROS_LOCALHOST_ONLY / ROS_AUTOMATIC_DISCOVERY_RANGE: measured with `ss -uanp` (Jazzy, Fast DDS
     2.14), either of those makes rmw_fastrtps replace this profile's transports, and the
     participant then binds 0.0.0.0 and the host's own address again. With this profile alone every
     socket is on 127.0.0.1 (plus the discovery multicast group joined on lo).
     docs/ros2.md says how to open ROS 2 to a network. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>ibvs_loopback_udp</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>ibvs_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="ibvs_loopback" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>ibvs_loopback_udp</transport_id>
          <transport_id>ibvs_shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <!-- discovery also unicast to this host's participants (lo may carry no multicast) -->
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
