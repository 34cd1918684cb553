# Franka Emika Panda (7 joints) from example-robot-data's URDF, in ROS 2 params-file form:
# `--ros-args --params-file config/panda.yaml`. Joint names, position / velocity / effort
# limits and the tip frame all come from the URDF (robot_description convention: the model
# is the URDF; `robot.urdf` names the file). The fingers are locked at 0 (not in robot.joints).
# Gravity -Z, the URDF's convention (base z up). The URDF's joint damping (0.003) is not
# modelled, in the plant or the controller: both are the rigid-body URDF model.
/**:
  ros__parameters:
    robot:
      urdf: example-robot-data:panda_description/urdf/panda.urdf
      joints: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6, panda_joint7]
      tip_frame: panda_hand_tcp       # the URDF's tool centre point
      gravity: [0.0, 0.0, -9.81]
    trajectory:
      # the start of every case: Franka's "ready" pose
      kind: joint
      points: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785,
               0.6, -0.3, 0.4, -1.9, 0.5, 1.9, 1.2,
               0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
      time_scaling: cubic
      duration: 4.0
      ik_seed: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]   # damped least squares starts here
      cases:
        # joint-space via points: ready -> via -> ready; cubic peak speed 1.5 dq / T per segment
        via: 4.0                       # 2 s a segment: peak |qd_d| 0.45 rad/s (21 % of 2.175)
        via_fast: 2.0                  # 1 s a segment: 0.9 rad/s (41 %); the stack test's case
        excitation:                    # for robot-control identify: about the ready pose, within
          kind: excitation             # the URDF's position, velocity and effort limits
          duration: 10.0
          points: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
        # Cartesian straight lines of the tool centre point (x, y, z in m), out and back, by the
        # core's general IK (damped least squares from ik_seed; null space from the IK map)
        line:
          duration: 4.0
          kind: cartesian
          ik: dls
          points: [0.307, 0.0, 0.4869,
                   0.45, 0.25, 0.30,
                   0.307, 0.0, 0.4869]
        line_fast:
          duration: 2.0
          kind: cartesian
          ik: dls
          points: [0.307, 0.0, 0.4869,
                   0.45, 0.25, 0.30,
                   0.307, 0.0, 0.4869]
    controller:
      law: computed_torque
      # Per joint. Under computed torque each joint is a unit double integrator sampled at
      # 200 Hz (dt 5 ms, torque held), stable for Kp dt^2 / 2 < Kv dt < 2. w = 30 rad/s,
      # zeta = 1: Kp 900 s^-2, Kv 60 s^-1, Kv dt = 0.30 (0.33 with the 10 % mass error): the
      # gains could grow 6.7x before the sampled loop goes unstable. pd and pd_gravity act on
      # the real, coupled inertia: joint_inertia J scales their gains (Kp J, Kv J). J is the
      # smallest effective inertia 1 / (M^-1)_ii over the cases (URDF; joints 1 and 3 line up
      # near q2 = 0, which leaves 0.04 kg m^2 on each), so the coupled sampled PD loop has a
      # gain margin of 3.3 over every case (test/test_arm_configs.py checks both margins).
      natural_frequency: [30.0, 30.0, 30.0, 30.0, 30.0, 30.0, 30.0]
      damping_ratio: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
      joint_inertia: [0.04, 0.89, 0.042, 0.30, 0.024, 0.027, 0.006]
      model_error:
        mass: 0.0
        com: 0.0
        sign: 1.0
    plant:
      rate_hz: 200.0
      substeps: 10
