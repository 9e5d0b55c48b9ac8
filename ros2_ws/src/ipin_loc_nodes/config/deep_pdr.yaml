# deep_pdr: /imu/windows -> /pdr/pose (PoseWithCovarianceStamped, odom) and /pdr/activity
# (std_msgs/Float32 walking probability). Load with --ros-args --params-file config/deep_pdr.yaml
/**/deep_pdr:  # this node in any namespace (-r __ns:=/x); '/**:' would apply to every node
  ros__parameters:
    qos: live             # 'live' (BEST_EFFORT sensor subscriptions, VOLATILE /initialpose,
                          # KEEP_LAST 200 outputs) or 'replay' (RELIABLE + KEEP_ALL, lossless;
                          # what ipin-loc run uses); read only
    model_dir: ''         # REQUIRED: trained model directory (ipin-loc train); exit 2 if missing
    frame_id: odom        # frame of /pdr/pose (starts at 0, 0; covariance grows with distance)
    stale_after_s: 5.0    # wall seconds without input before /diagnostics reports it stale
    # Overrides of the model's heading settings (uncomment to change; the batch path uses the
    # model's):
    # heading_source: gyro        # 'gyro': gyroscope yaw integrated, blended toward the AHRS
                                  # yaw; 'ahrs': the AHRS yaw of each stride
    # heading_gyro_blend_tau_s: 2.0  # time constant of that blend (s); 0: pure gyroscope
    use_sim_time: false
    executor: events      # 'events': rclpy's C++ EventsExecutor (less CPU per message,
                          # README 'Benchmarks'); 'single': the SingleThreadedExecutor
