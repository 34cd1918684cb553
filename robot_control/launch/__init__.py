"""Starting the stack: the runner that launches the nodes as processes with their parameters.

May import everything up to nodes (and sim_bridge), and rclpy; not studies, testing or cli.
"""

#: The stack's nodes: name -> the module each runs as ``python -m`` (sim_bridge: the plant).
NODES = {
    'bag_recorder': 'robot_control.nodes.bag_recorder',
    'computed_torque_controller': 'robot_control.nodes.computed_torque_controller',
    'trajectory_publisher': 'robot_control.nodes.trajectory_publisher',
    'sim_plant': 'sim_bridge.sim_plant',
}
