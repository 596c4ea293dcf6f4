# Node tests: the open-loop F-16 model in place of the shipped configs' observer model (its
# predictor masks the first ~86 s of every record, longer than most test flights).
/**:
  ros__parameters:
    model_file: package://modelerr_ros/config/f16_longitudinal.yaml
