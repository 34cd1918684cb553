# Overrides for starting the four nodes by hand, without the runner, on top of a robot's params
# file: what `robot-control run` would set. On one machine, loopback only:
#
#   export ROS_DOMAIN_ID=42 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
#   P="--ros-args --params-file config/lecture_2r.yaml --params-file config/by_hand.yaml"
#   .venv/bin/bag_recorder $P & .venv/bin/computed_torque_controller $P & .venv/bin/trajectory_publisher $P &
#   .venv/bin/sim_plant $P          # starts once the others are ready; prints "done: ..." at the end
#   kill -INT %3 %2 %1              # then the others, the recorder (%1) last: it finalises the bag
#
# plant.duration is the run's length in simulated seconds (0: run until stopped). The bag
# directory must not exist yet. Across machines, the same files on each host, plus
# ROBOT_CONTROL_ALLOW_NETWORK=1, ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET and
# FASTRTPS_DEFAULT_PROFILES_FILE=config/fastdds_profile_network.xml (docs/safety.md).
/**:
  ros__parameters:
    case: fast
/**/sim_plant:
  ros__parameters:
    plant: {timing: realtime, duration: 2.0}
    wait_for_subscribers: 3
    wait_for_ready: [/computed_torque_controller/ready, /trajectory_publisher/ready, /bag_recorder/ready]
/**/computed_torque_controller:
  ros__parameters: {wait_for_subscribers: 2, wait_for_tracking_subscribers: 1, announce_ready: true}
/**/trajectory_publisher:
  ros__parameters: {announce_ready: true, wait_for_setpoint_subscribers: 2}
/**/bag_recorder:
  ros__parameters: {bag_path: runs/by_hand, announce_ready: true}
