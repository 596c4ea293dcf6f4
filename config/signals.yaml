# The signals both nodes read: which topic, message type and field is which model input and
# output, and how messages become samples on the model's grid. Pass it with each node's own
# file (ros2 run modelerr_ros estimator --ros-args --params-file config/signals.yaml
# --params-file config/estimator.yaml); the CLI reads it too (modelerr estimate ... --signals
# config/signals.yaml, its default).
/**:                               # any node name and namespace (-r __ns:=/f16, -r __node:=...)
  ros__parameters:
    signals:
      elevator:                    # model input, deg; the surfaces topic carries rad
        topic: /fcs/surfaces
        type: sensor_msgs/msg/JointState
        field: position[elevator]
        scale: 57.29577951308232
      theta:                       # pitch angle, rad
        topic: /attitude
        type: geometry_msgs/msg/QuaternionStamped
        field: quaternion.pitch
        scale: 1.0
      q:                           # pitch rate, rad/s
        topic: /imu
        type: sensor_msgs/msg/Imu
        field: angular_velocity.y
        scale: 1.0
      alpha:                       # angle of attack, rad (air data: x airspeed, y alpha, z beta)
        topic: /air_data
        type: geometry_msgs/msg/Vector3Stamped
        field: vector.y
        scale: 1.0
    sampling:
      tolerance_s: 0.1             # output message within 0.1 s of the grid instant
      mode: nearest                # or linear
      max_gap_s: 1.0               # longer input gaps end the record
      wait_s: 2.0                  # longest wait for a lagging topic (stamp time)
