"""ROS messages to and from arrays (field extraction and encoders), for the nodes (issue 3).

Nothing is implemented here yet; the package exists so the layout matches ROS conventions.
"""
