# A trajectory goal for the lecture's 2R arm (config/lecture_2r.yaml), for a running stack:
#   .venv/bin/robot-control controller send-trajectory examples/goal.yaml
# Times are from the goal's start (start: 0 is "now"), positions in rad. Velocities are given,
# so the goal is used as given; docs/trajectory_goals.md has the format.
joint_names: [joint1, joint2]
points:
  - {time_from_start: 2.0, positions: [0.40, 2.30], velocities: [0.05, -0.10]}
  - {time_from_start: 4.0, positions: [0.50, 2.10], velocities: [0.0, 0.0]}
