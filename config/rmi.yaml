# RMI node for the F-16 reference case (ros2 run modelerr_ros rmi_monitor --ros-args
# --params-file config/rmi.yaml). Signals must match config/estimator.yaml.
/**:                               # any node name and namespace (-r __ns:=/f16, -r __node:=...)
  ros__parameters:
    model_file: ''                 # empty: the shipped F-16 model (config/f16_longitudinal.yaml)
    estimate_file: ''              # empty: take the estimator's latched modelerr/estimate
    follow_topic: true             # switch to every new estimate (re-runs the current record)
    k: 3                           # alarm after k consecutive samples outside
    margin: 0.0                    # 0: the estimate's own (calibrated) margin
    qos_depth: 1000
    record_start: model            # model: records start at the model's x0 (trim, at takeoff);
                                   # estimate: fit x0 to the first warmup_s (start mid-flight)
    warmup_s: 20.0
    gap_start: estimate            # a record after a gap, drop or time reset starts mid-flight
                                   # (x0 fitted to its first warmup_s); model: from x0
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
