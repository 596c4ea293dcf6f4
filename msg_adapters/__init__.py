"""ROS messages to and from arrays: field extraction (``fields``) and encoders (``encode``).

Nothing here decides anything: the sampling rules live in :mod:`modelerr_ros.core.sampler`.
"""
