"""Starting the stack: the runner that launches the nodes as processes with their parameters.

May import everything up to nodes (and sim_bridge), and rclpy; not studies, testing or cli.
"""
