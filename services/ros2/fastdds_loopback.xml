<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS (ROS 2 Jazzy's rmw_fastrtps_cpp) on this host only: UDPv4 bound to 127.0.0.1 and
     shared memory, no built-in transports (they would use every interface). The tests, benches and
     the default `ibvs ros2` run with it (FASTRTPS_DEFAULT_PROFILES_FILE) and ROS_LOCALHOST_ONLY=1.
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
      </rtps>
    </participant>
  </profiles>
</dds>
