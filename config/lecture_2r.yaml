# The lecture's planar 2R arm (NPTEL "Control of multi-link manipulators", slides 15-19),
# in ROS 2 params-file form: `--ros-args --params-file config/lecture_2r.yaml`.
# Link 1 and the 2.5 kg payload are stated in the lecture. Link 2 is NOT given there:
# l2 = 1 m, r2 = 0.4 m, m2 = 8 kg, Izz2 = 8/12 kg m^2 are our ASSUMPTION
# (docs/studies.md). Gravity along -Y: the arm moves in a vertical plane.
/**:
  ros__parameters:
    robot:
      joints: [joint1, joint2]
      gravity: [0.0, -9.81, 0.0]
      tip: [1.0, 0.0, 0.0]            # tip point in link 2's frame (l2 = 1 m, assumed)
      payload:
        mass: 2.5                     # stated
        position: [1.0, 0.0, 0.0]     # a point mass at the tip (assumed)
      joint1:
        type: revolute
        origin: [0.0, 0.0, 0.0]
        axis: [0.0, 0.0, 1.0]         # angles measured from +X
        mass: 12.456                  # stated
        com: [0.773, 0.0, 0.0]        # stated r1
        inertia: [0.01, 1.042, 1.042, 0.0, 0.0, 0.0]   # [ixx iyy izz ixy ixz iyz] about CG; izz stated
        effort_limit: 1000.0
      joint2:
        type: revolute
        origin: [1.0, 0.0, 0.0]       # l1 = 1 m, stated; joint 2 is relative to link 1
        axis: [0.0, 0.0, 1.0]
        mass: 8.0                     # assumed
        com: [0.4, 0.0, 0.0]          # assumed r2
        inertia: [0.01, 0.6666666667, 0.6666666667, 0.0, 0.0, 0.0]  # izz assumed = m2 / 12
        effort_limit: 1000.0
    trajectory:
      kind: cartesian                 # straight tip lines, cubic time scaling, IK to joints
      ik: planar_2r
      elbow: 1                        # branch of the closed-form IK (+1 or -1)
      task_axes: [0, 1]               # x, y
      points: [0.0, 0.55, 0.0, 1.45, 0.0, 0.55]   # (x, y) start, via, end; stated
      time_scaling: cubic
      duration: 2.0                   # total, there and back
      cases:
        fast: 2.0                     # stated: 2 s
        slow: 120.0                   # stated: 2 min
        fast_x10:                     # the fast case ten times over: adaptive_computed_torque's passes
          duration: 20.0
          points: [0.0, 0.55,                          # (x, y) start, then via and back, ten times
                   0.0, 1.45, 0.0, 0.55,
                   0.0, 1.45, 0.0, 0.55,
                   0.0, 1.45, 0.0, 0.55,
                   0.0, 1.45, 0.0, 0.55,
                   0.0, 1.45, 0.0, 0.55,
                   0.0, 1.45, 0.0, 0.55,
                   0.0, 1.45, 0.0, 0.55,
                   0.0, 1.45, 0.0, 0.55,
                   0.0, 1.45, 0.0, 0.55,
                   0.0, 1.45, 0.0, 0.55]
        excitation:                   # for robot-control identify: a Fourier series per joint
          kind: excitation            # about the fast case's start, at rest at both ends
          duration: 10.0
          points: [0.2785897, 2.5844133]
    controller:
      law: computed_torque
      natural_frequency: [85.0, 75.0]   # stated
      damping_ratio: [2.0, 2.0]         # stated: over-damped
      model_error:
        mass: 0.0                     # fraction; the lecture's uncertain case is 0.10
        com: 0.0                      # fraction; the lecture's uncertain case is 0.05
        sign: 1.0
    plant:
      rate_hz: 200.0
      substeps: 10
