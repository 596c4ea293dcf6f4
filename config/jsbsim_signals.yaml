# The signals of the JSBSim longitudinal models (config/c172p_longitudinal.yaml,
# config/737_longitudinal.yaml): the topics and fields of config/signals.yaml, with the
# model's units in degrees: every topic carries SI (rad, rad/s), the scale turns it into
# degrees. `modelerr simulate jsbsim --bag` writes with it by default; pass it to the nodes and
# to `modelerr estimate ... --signals` for those bags.
/**:
  ros__parameters:
    signals:
      elevator:                    # model input, deg from trim; the surfaces topic carries rad
        topic: /fcs/surfaces
        type: sensor_msgs/msg/JointState
        field: position[elevator]
        scale: 57.29577951308232
      theta:                       # pitch angle from trim, deg; the quaternion carries rad
        topic: /attitude
        type: geometry_msgs/msg/QuaternionStamped
        field: quaternion.pitch
        scale: 57.29577951308232
      q:                           # pitch rate, deg/s; the IMU carries rad/s
        topic: /imu
        type: sensor_msgs/msg/Imu
        field: angular_velocity.y
        scale: 57.29577951308232
      alpha:                       # angle of attack from trim, deg; air data carries rad
        topic: /air_data
        type: geometry_msgs/msg/Vector3Stamped
        field: vector.y
        scale: 57.29577951308232
    sampling:
      tolerance_s: 0.05            # output message within 0.05 s of the grid instant (dt 0.1)
      mode: nearest
      max_gap_s: 1.0
      wait_s: 2.0
