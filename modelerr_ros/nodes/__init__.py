"""The ROS 2 nodes: ``estimator`` (learns tolerances) and ``rmi_monitor`` (intervals, alarms)."""
