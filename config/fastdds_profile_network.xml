<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS 2.14 participant profile for robot_control nodes allowed on the network
  (ROBOT_CONTROL_ALLOW_NETWORK=1 with ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET or non-loopback
  ROS_STATIC_PEERS; robot_control.ros.env picks it unless the user set a profile).

  * transports: one UDPv4 transport on every interface, builtin transports off, so no
    shared-memory transport: every message goes through a UDP socket, also between two
    processes on one machine (Fast DDS's SHM transport would otherwise connect processes in
    different network namespaces through the shared /dev/shm and bypass the network under
    test). With static peers, Jazzy's rmw_fastrtps appends its own UDPv4 and SHM transports
    to the profile's (see fastdds_profile.xml), so the no-SHM guarantee holds for SUBNET
    without static peers. test/stack/test_two_hosts.py checks it (no /dev/shm segment opened,
    and the data stops when the link is down).
  * maxInitialPeersRange 32: a static peer covers 32 participants on its host.
  * writers announce a heartbeat every 100 ms (default 3 s): over a network a lost datagram
    of a reliable topic, or the samples a reader missed during a link cut, are repaired
    (or declared gone) within about 0.1 s; until then a reliable reader holds back every
    later sample. Measured in test_two_hosts.py: with the default, a recorder once lost the
    last 64 states of a run after a link cut, the plant having exited before the next
    heartbeat.
  * discovery timings as fastdds_profile.xml (10 initial announcements 50 ms apart, announce
    every 0.5 s, lease 5 s): a peer that comes back after a link cut is found within about
    0.5 s; one that is gone leaves the graph after 5 s.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>robot_control_udp_network</transport_id>
      <type>UDPv4</type>
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>

  <participant profile_name="robot_control_participant_network" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>robot_control_udp_network</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <discovery_config>
          <leaseDuration>
            <sec>5</sec>
          </leaseDuration>
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>500000000</nanosec>
          </leaseAnnouncement>
          <initialAnnouncements>
            <count>10</count>
            <period>
              <sec>0</sec>
              <nanosec>50000000</nanosec>
            </period>
          </initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>

  <data_writer profile_name="robot_control_writer_network" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
