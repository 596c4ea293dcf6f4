# Estimator node for the F-16 reference case (ros2 run modelerr_ros estimator --ros-args
# --params-file config/estimator.yaml). The same file tells `modelerr estimate --signals` which
# topic and field is which model input and output.
/**:                               # any node name and namespace (-r __ns:=/f16, -r __node:=...)
  ros__parameters:
    model_file: ''                 # empty: the shipped F-16 model (config/f16_longitudinal.yaml)
    # estimate_file: default $XDG_STATE_HOME/modelerr_ros/<namespace>_estimator.json
    #   (~/.local/state/modelerr_ros/estimator.json); '' for no file
    resume: false
    mode: adaptive                 # or learn_then_monitor
    learn_duration_s: 300.0
    solve_period_s: 120.0
    min_samples: 10
    correction: model              # model | on | off
    lp_method: generation
    pause_on_alarm: true
    alarm_hold_s: 30.0            # data seconds after an alarm clears before learning resumes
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
