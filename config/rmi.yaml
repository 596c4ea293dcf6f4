# RMI node for the F-16 reference case (ros2 run modelerr_ros rmi_monitor --ros-args
# --params-file config/signals.yaml --params-file config/rmi.yaml). The signals are in
# config/signals.yaml, shared with the estimator.
/**:                               # any node name and namespace (-r __ns:=/f16, -r __node:=...)
  ros__parameters:
    # the F-16 with its observer, found wherever the package is installed; open loop (the
    # paper's method): package://modelerr_ros/config/f16_longitudinal.yaml (or '')
    model_file: package://modelerr_ros/config/f16_observer.yaml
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
