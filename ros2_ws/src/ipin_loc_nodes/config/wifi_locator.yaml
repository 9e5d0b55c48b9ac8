# wifi_locator: /wifi (WifiScan JSON in std_msgs/String) -> /wifi/pose (map). Every decoded
# scan gets a pose; an invalid fix (too few known access points) has covariance[0] = -1.
# Load with --ros-args --params-file config/wifi_locator.yaml
/**/wifi_locator:  # this node in any namespace (-r __ns:=/x); '/**:' would apply to every node
  ros__parameters:
    qos: live             # 'live' (BEST_EFFORT sensor subscriptions, VOLATILE /initialpose,
                          # KEEP_LAST 200 outputs) or 'replay' (RELIABLE + KEEP_ALL, lossless;
                          # what ipin-loc run uses); read only
    model_dir: ''         # REQUIRED: trained model directory (ipin-loc train); exit 2 if missing
    frame_id: map         # frame of /wifi/pose; z = the z of the floor
    stale_after_s: 30.0   # scans come every few seconds: stale after this many wall seconds
    use_sim_time: false
    executor: events      # 'events': rclpy's C++ EventsExecutor (less CPU per message,
                          # README 'Benchmarks'); 'single': the SingleThreadedExecutor
    # Novelty of a scan (its VAE latent's distance to the training scans over the held-out
    # logs' 90 % quantile, a ratio r fitted at training; bundles without it: not scored):
    # novelty_power: 1.0          # a fix with r > 1 gets its standard deviations x r^power
    # novelty_reject_ratio: 3.0   # beyond this ratio the fix is rejected (no fix, counted)
