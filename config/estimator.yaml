# Estimator node for the F-16 reference case (ros2 run modelerr_ros estimator --ros-args
# --params-file config/signals.yaml --params-file config/estimator.yaml). The signals (which
# topic and field is which model input and output) are in config/signals.yaml, shared with the
# RMI node and the CLI.
/**:                               # any node name and namespace (-r __ns:=/f16, -r __node:=...)
  ros__parameters:
    # the F-16 with its observer, found wherever the package is installed; open loop (the
    # paper's method): package://modelerr_ros/config/f16_longitudinal.yaml (or '')
    model_file: package://modelerr_ros/config/f16_observer.yaml
    # estimate_file: default $XDG_STATE_HOME/modelerr_ros/<namespace>/estimator.json, one per
    #   node (~/.local/state/modelerr_ros/estimator.json at the root); '' for no file
    resume: false
    mode: adaptive                 # or learn_then_monitor
    learn_duration_s: 300.0
    solve_period_s: 120.0
    min_samples: 10
    correction: model              # model | on | off
    lp_method: generation
    pause_on_alarm: true
    time_folds: 0                  # >= 2: the live margin set for false_alarm_risk from
                                   # that many stretches in time left out (observer models)
    false_alarm_risk: 0.05
    alarm_hold_s: 30.0            # data seconds after an alarm clears before learning resumes
    qos_depth: 1000
    record_start: model            # model: records start at the model's x0 (trim, at takeoff);
                                   # estimate: fit x0 to the first warmup_s (start mid-flight)
    warmup_s: 20.0
    gap_start: estimate            # a record after a gap, drop or time reset starts mid-flight
                                   # (x0 fitted to its first warmup_s); model: from x0
