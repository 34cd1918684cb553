<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS 2.14 (the version in the ros-jazzy-rclpy[fastrtps] wheels) default participant profile
  for robot_control.  Loaded through FASTRTPS_DEFAULT_PROFILES_FILE, which
  robot_control.ros.env.ros_environment() sets for every child process.

  It complements ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, it does not replace it: rmw_fastrtps
  (Jazzy) loads this profile first and then, for LOCALHOST, clears the metatraffic multicast
  locators and adds 127.0.0.1 as the initial peer.  Nothing here sets multicast locators or
  initial peers, so that stays in force.

  What it changes:
  * transports: a UDPv4 transport restricted to the loopback interface (interfaceWhiteList
    127.0.0.1), builtin transports off.  Jazzy's rmw_fastrtps, for LOCALHOST, *appends* its own
    shared-memory transport and a UDPv4 transport without whitelist (maxInitialPeersRange 32) to
    the profile's transports; the profile cannot remove those, so SHM is not declared here (it
    would be registered twice).  Ours is registered first and takes the participant's
    well-known ports on 127.0.0.1; the rmw's UDPv4 can then no longer bind them on 0.0.0.0 and
    is left with send sockets on ephemeral ports.  Measured with `ss -uanp` while a node runs:
    every receiving socket on 127.0.0.1 (without the profile: 0.0.0.0); with strace, every
    datagram sent goes to 127.0.0.1 (with and without the profile); no multicast socket.
    SPDP still announces this host's eth0 address as a second locator (from the rmw's
    transport); nothing listens there, peers reach us on 127.0.0.1 or SHM.
  * maxInitialPeersRange 32, like the rmw's transport: the 127.0.0.1 initial peer then covers 32
    participants (processes) per domain on this transport too.
  * initial announcements: 10 SPDP announcements 50 ms apart (default: 5 at 100 ms).
  * lease: announce every 0.5 s, lease 5 s (defaults 3 s / 20 s).  Measured: a process joining
    a domain whose participants are past their initial announcements is often only discovered
    at their next periodic announcement; that wait was up to ~1.8 s with the defaults and is
    below 0.5 s with this profile.  A dead process leaves the graph after 5 s instead of 20 s.
  * reliable writers: a heartbeat every 0.1 s (default 3 s).  A reader that lost a sample asks
    for it again only when a heartbeat comes; with the default, one datagram dropped under
    load stalled a lockstep run for the plant's whole command timeout (2 s) and answered that
    state after it had moved on.  rmw_fastrtps takes the default data_writer profile as the
    base of every writer's QoS and sets the ROS QoS on top; the heartbeat is not among them.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>robot_control_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>

  <participant profile_name="robot_control_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>robot_control_udp_loopback</transport_id>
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

  <data_writer profile_name="robot_control_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
