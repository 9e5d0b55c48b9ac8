# imu_windower: /imu + /magnetic_field -> /imu/windows (sensor_msgs/Image 32FC1, 16 x n).
# Load with: imu_windower --ros-args --params-file config/imu_windower.yaml
# With model_dir set, the window defaults come from the model (they must match its training);
# values here override them.
/**/imu_windower:  # this node in any namespace (-r __ns:=/x); '/**:' would apply to every node
  ros__parameters:
    qos: live             # 'live' (BEST_EFFORT sensor subscriptions, VOLATILE /initialpose,
                          # KEEP_LAST 200 outputs) or 'replay' (RELIABLE + KEEP_ALL, lossless;
                          # what ipin-loc run uses); read only
    model_dir: ''         # trained model directory (optional for this node); '' = defaults below
    rate_hz: 50.0         # resampling rate of a window (Hz)
    window_s: 1.0         # window length (s); window_s * rate_hz must be an integer (50)
    stride_s: 0.5         # window ends lie on the absolute grid k * stride_s of log time (s)
    max_gap_s: 0.2        # a window with a larger hole in either stream is skipped (s)
    mag_delay_s: 0.05     # magnetometer rows sampled this much earlier (s): the IMU sample
                          # after a window's end closes it, not the next magnetometer sample
    frame_id: phone       # frame of the windows
    stale_after_s: 5.0    # wall seconds without input before /diagnostics reports it stale
    use_sim_time: false   # every computation uses header stamps; this only affects the clock
    executor: events      # 'events': rclpy's C++ EventsExecutor (less CPU per message,
                          # README 'Benchmarks'); 'single': the SingleThreadedExecutor
