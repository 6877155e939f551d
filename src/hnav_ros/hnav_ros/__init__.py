"""ROS 2 plumbing shared by the harmonic_nav nodes: the topic/QoS table, the lifecycle base, spin_node,
parameter specs and descriptors, message conversions and the trial-report codec.

``params`` is importable without rclpy (the ROS-free cores and the CLI read parameter tables from it).
"""
