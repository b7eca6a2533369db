"""The package's ROS interfaces as data: message conversion to and from the core's numpy types,
marker and annotated-image messages, and the QoS profiles of its topics.

This layer imports ROS message packages and `rclpy.qos`, never a node: the simulator, the bag
tools, the baselines, the nodes and the command-line tools all build on it, and the core (pure
numpy) sits below it.
"""
