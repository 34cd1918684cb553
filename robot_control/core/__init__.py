"""Pure maths of the stack: the robot model, trajectories, control laws, plant, simulation.

May import only numpy, scipy and pinocchio: no rclpy, and nothing else from robot_control
(every other layer builds on this one).
"""
