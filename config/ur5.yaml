# Universal Robots UR5 (6 joints) from example-robot-data's URDF, in ROS 2 params-file form:
# `--ros-args --params-file config/ur5.yaml`. Joint names, position / velocity / effort
# limits and the tip frame come from the URDF (robot_description convention: the model is
# the URDF; `robot.urdf` names the file). Gravity -Z, the URDF's convention (base z up).
/**:
  ros__parameters:
    robot:
      urdf: example-robot-data:ur_description/urdf/ur5_robot.urdf
      joints: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint, wrist_2_joint, wrist_3_joint]
      tip_frame: tool0                # the URDF's tool flange
      gravity: [0.0, 0.0, -9.81]
    trajectory:
      # the start of every case: elbow up, tool pointing down
      kind: joint
      points: [0.0, -1.571, 1.571, -1.571, -1.571, 0.0,
               0.8, -1.2, 1.2, -1.2, -1.0, 0.6,
               0.0, -1.571, 1.571, -1.571, -1.571, 0.0]
      time_scaling: cubic
      duration: 4.0
      ik_seed: [0.0, -1.571, 1.571, -1.571, -1.571, 0.0]   # damped least squares starts here
      cases:
        # joint-space via points: start -> via -> start; cubic peak speed 1.5 dq / T per segment
        via: 4.0                       # 2 s a segment
        via_fast: 2.0                  # 1 s a segment
        # Cartesian straight lines of tool0 (x, y, z in m), out and back, by the core's
        # general IK (damped least squares from ik_seed; null space from the IK map)
        line:
          duration: 4.0
          kind: cartesian
          ik: dls
          points: [0.4868, 0.1091, 0.4319,
                   0.35, 0.40, 0.25,
                   0.4868, 0.1091, 0.4319]
        line_fast:
          duration: 2.0
          kind: cartesian
          ik: dls
          points: [0.4868, 0.1091, 0.4319,
                   0.35, 0.40, 0.25,
                   0.4868, 0.1091, 0.4319]
    controller:
      law: computed_torque
      # Per joint, chosen as for the Panda (config/panda.yaml): computed torque at w = 30 rad/s,
      # zeta = 1 (Kv dt = 0.30 of the sampled limit 2); joint_inertia for pd / pd_gravity
      # is the smallest effective inertia 1 / (M^-1)_ii over the cases (URDF; see
      # test/test_arm_configs.py for both gain margins).
      natural_frequency: [30.0, 30.0, 30.0, 30.0, 30.0, 30.0]
      damping_ratio: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
      joint_inertia: [0.92, 1.58, 0.34, 0.165, 0.24, 0.0167]
      model_error:
        mass: 0.0
        com: 0.0
        sign: 1.0
    plant:
      rate_hz: 200.0
      substeps: 10
