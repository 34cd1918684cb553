# The lecture's five-axis servo experiment (NPTEL "Control of multi-link manipulators",
# slides 19-24), in ROS 2 params-file form: `--ros-args --params-file config/five_axis.yaml`.
#
# REPRESENTATIVE MODEL: the lecture gives NO masses, lengths or inertias for this robot.
# Every value under `robot` below is our own choice for a small gear-driven pick-and-place
# arm (about 0.95 m reach, 12.5 kg in all), NOT the real robot's data; results from it are
# representative only (docs/studies.md). What IS stated: five rotary joints,
# joint 1 vertical, joints 2-3 horizontal (shoulder, elbow) with motors on the platform
# turned by joint 1, large gear reduction with significant backlash and friction, encoders
# and tachos, 200 Hz set-points, and the trajectory and servo law below.
# Not modelled in effort mode: backlash (see servo below), the four-bar drive of joint 3 (treated as a serial joint), motor
# armature (the wrist links' inertias about their axes include a reflected motor inertia
# instead). Gear friction is lumped into friction_viscous / friction_coulomb (N m s/rad,
# N m, at the joint), assumed. friction_smoothing is raised from the 1e-3 default to
# 0.02 rad/s: with the wrist's small inertia a sharper tanh makes the Coulomb term stiff
# for the 0.5 ms RK4 substep (Fc h / (smoothing M_ii) must stay well below 2.8).
# Inertias are [ixx iyy izz ixy ixz iyz] about the link CG.
/**:
  ros__parameters:
    robot:
      joints: [joint1, joint2, joint3, joint4, joint5]
      gravity: [0.0, 0.0, -9.81]
      tip: [0.12, 0.0, 0.0]               # gripper centre in link 5's frame
      friction_smoothing: 0.02            # rad/s; see the note on friction above
      payload:
        mass: 0.5                         # a held part at the tip
        position: [0.12, 0.0, 0.0]
      joint1:                             # waist: vertical axis
        type: revolute
        origin: [0.0, 0.0, 0.0]
        axis: [0.0, 0.0, 1.0]
        mass: 6.0                         # turntable carrying the joint-2/3 motors
        com: [0.0, 0.0, 0.20]
        inertia: [0.09, 0.09, 0.06, 0.0, 0.0, 0.0]
        friction_viscous: 6.0
        friction_coulomb: 5.0
        effort_limit: 150.0
      joint2:                             # shoulder: horizontal axis; + lifts the upper arm
        type: revolute
        origin: [0.0, 0.0, 0.40]
        axis: [0.0, -1.0, 0.0]
        mass: 3.0                         # upper arm, 0.40 m
        com: [0.20, 0.0, 0.0]
        inertia: [0.004, 0.042, 0.042, 0.0, 0.0, 0.0]
        friction_viscous: 3.0
        friction_coulomb: 2.0
        effort_limit: 150.0
      joint3:                             # elbow: horizontal axis; + lifts the forearm
        type: revolute
        origin: [0.40, 0.0, 0.0]
        axis: [0.0, -1.0, 0.0]
        mass: 2.0                         # forearm, 0.35 m
        com: [0.17, 0.0, 0.0]
        inertia: [0.002, 0.021, 0.021, 0.0, 0.0, 0.0]
        friction_viscous: 2.0
        friction_coulomb: 1.5
        effort_limit: 100.0
      joint4:                             # wrist roll: about the forearm axis
        type: revolute
        origin: [0.35, 0.0, 0.0]
        axis: [1.0, 0.0, 0.0]
        mass: 0.5
        com: [0.04, 0.0, 0.0]
        inertia: [0.010, 0.006, 0.006, 0.0, 0.0, 0.0]    # ixx includes the reflected wrist-motor inertia
        friction_viscous: 0.4
        friction_coulomb: 0.3
        effort_limit: 20.0
      joint5:                             # wrist pitch: horizontal axis in the hand
        type: revolute
        origin: [0.08, 0.0, 0.0]
        axis: [0.0, -1.0, 0.0]
        mass: 0.5                         # gripper
        com: [0.06, 0.0, 0.0]
        inertia: [0.004, 0.010, 0.008, 0.0, 0.0, 0.0]    # iyy includes the reflected wrist-motor inertia
        friction_viscous: 0.4
        friction_coulomb: 0.3
        effort_limit: 20.0
    trajectory:
      kind: joint
      units: deg
      # start, via, end (= start), flattened; stated
      points: [0.0, 0.0, -90.0, 180.0, 0.0,
               30.0, 40.0, -60.0, 180.0, 0.0,
               0.0, 0.0, -90.0, 180.0, 0.0]
      time_scaling: cubic                 # stated: smooth cubics, zero velocity at the ends
      duration: 4.0                       # stated: 2 s out (against gravity), 2 s back
      cases:
        experiment: 4.0
        excitation:                       # for robot-control identify (with --law computed_torque):
          kind: excitation                # about the experiment's start, within the effort limits
          duration: 10.0                  # and trajectory.max_velocity (the chain states no limits)
          points: [0.0, 0.0, -90.0, 180.0, 0.0]
    controller:
      law: reference_shaping              # the existing servo V = Kp (theta_d* - theta) - Kv thetadot
      # The legacy servo's gains act on the real joint inertia, not a unit one, so the
      # loop's own natural frequency is w / sqrt(M_ii) and its damping xi / sqrt(M_ii).
      # Here M_ii is 0.44-1.6 kg m^2 (joints 1-3) and 0.014-0.019 kg m^2 (wrist) along
      # the trajectory; w puts every loop at 10-40 rad/s (wrist stiffest: it must hold
      # the gripper against gravity), far below the 200 Hz sampling, with Kv dt / M_ii
      # < 0.7 so the 5 ms hold stays well damped; xi makes every loop over-damped
      # (1.45-2.3), as in the lecture. Joint 1 is the softest loop (largest inertia,
      # no gravity to hold) and carries the most gear friction.
      # Stated per unit inertia (computed torque's meaning), with joint_inertia giving the servo
      # laws Kp J, Kv J: the servo keeps exactly its old gains (4.9 / 0.2 on the wrist, J = 1 on
      # joints 1-3), while computed torque gets w / sqrt(M_ii), zeta / sqrt(M_ii) on the wrist
      # (M44 0.014, M55 0.019 kg m^2 all along the case). Before, computed torque read the
      # servo's 4.9 rad/s, zeta 0.2 as unit-inertia gains (53x softer): joint 5 sagged 7.28 deg
      # under the model error (test/test_five_axis_joint5.py). Kv dt <= 0.70 of the limit 2.
      natural_frequency: [12.0, 20.0, 16.0, 41.41255848, 35.54833626]
      damping_ratio: [2.0, 2.0, 1.5, 1.69030851, 1.4509525]
      joint_inertia: [1.0, 1.0, 1.0, 0.014, 0.019]
      model_error:                        # the "CAD model" used for V_mdl is not exact
        mass: 0.10
        com: 0.05
        sign: 1.0
    # The servo as hardware (`plant.mode: servo`, the servo_* laws): the existing voltage loop
    # V = Kp (theta* - theta) - Kv thetadot of every joint, inside the plant at its substep rate
    # (2 kHz here), driving a DC motor through a gear (robot_control/core/servo.py). The lecture
    # gives NONE of these numbers: every value is ASSUMED, for small 24 V DC servo motors with
    # large gear reductions (stated: large reduction, significant backlash and friction):
    #   joints 1-3: Kt 0.05 N m/A, R 1.5 ohm, N 100, J_m 3e-5 kg m^2 -> 3.33 N m/V, 80 N m at
    #     stall, back-EMF damping 16.7 N m s/rad, reflected rotor inertia 0.30 kg m^2;
    #   wrist 4-5: Kt 0.02 N m/A, R 4 ohm, N 50, J_m 2e-6 kg m^2 -> 0.25 N m/V, 6 N m at stall,
    #     back-EMF damping 0.25 N m s/rad, reflected rotor inertia 0.005 kg m^2;
    #   backlash 0.5 deg at the joint (a dead zone on the servo's position error).
    # Gear friction is the robot's friction_viscous / friction_coulomb above (at the joint).
    # kp, kv give the same loop, in N m, as the legacy servo law `reference_shaping` has from
    # controller.* (Kp J = 144, 400, 256, 24, 24 N m/rad; Kv J = 48, 80, 48, 1.96, 1.96
    # N m s/rad, back-EMF damping included): kp = Kp J / (N Kt / R), kv = (Kv J - N^2 Kt^2 / R)
    # / (N Kt / R).
    servo:
      kp: [43.2, 120.0, 76.8, 96.0, 96.0]                 # V/rad
      kv: [9.4, 19.0, 9.4, 6.84, 6.84]                    # V s/rad
      motor_constant: [0.05, 0.05, 0.05, 0.02, 0.02]      # N m/A (= V s/rad)
      resistance: [1.5, 1.5, 1.5, 4.0, 4.0]               # ohm
      gear_ratio: [100.0, 100.0, 100.0, 50.0, 50.0]
      rotor_inertia: [3.0e-5, 3.0e-5, 3.0e-5, 2.0e-6, 2.0e-6]   # kg m^2 at the motor
      backlash: [0.008727, 0.008727, 0.008727, 0.008727, 0.008727]   # rad at the joint (0.5 deg)
      voltage_limit: [24.0, 24.0, 24.0, 24.0, 24.0]       # V
    plant:
      rate_hz: 200.0                      # stated: 5 ms sampling
      substeps: 10
