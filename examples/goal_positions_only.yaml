# A goal of positions only, for the lecture's 2R (config/lecture_2r.yaml) on a running stack:
#   .venv/bin/robot-control controller send-trajectory examples/goal_positions_only.yaml
# Positions only: the trajectory publisher gives the points monotone cubic velocities (zero at
# the end), so the velocity never steps; a goal past a limit is refused (docs/trajectory_goals.md).
joint_names: [joint1, joint2]
points:
  - {time_from_start: 1.0, positions: [0.40, 2.30]}
  - {time_from_start: 2.0, positions: [0.55, 2.05]}
  - {time_from_start: 3.0, positions: [0.50, 2.10]}
