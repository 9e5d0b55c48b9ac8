# kalman_fusion: /pdr/pose + /wifi/pose + /pressure (+ /wifi announcements, /initialpose,
# /end_of_log) -> /fused_pose (map) every output_period_s of log time.
# Filter defaults come from the model (fusion config stored at training); set a key here to
# override it (the result then differs from `ipin-loc run --batch`, which uses the model's).
# Load with --ros-args --params-file config/kalman_fusion.yaml
/**/kalman_fusion:  # this node in any namespace (-r __ns:=/x); '/**:' would apply to every node
  ros__parameters:
    qos: live             # 'live' (BEST_EFFORT sensor subscriptions, VOLATILE /initialpose,
                          # KEEP_LAST 200 outputs) or 'replay' (RELIABLE + KEEP_ALL, lossless;
                          # what ipin-loc run uses); read only
    model_dir: ''         # REQUIRED: trained model directory (ipin-loc train); exit 2 if missing
    lag: 2.0              # wall seconds to wait for a slower input (PDR, pressure, a pending
                          # WiFi fix) before going on without it; events older than what was
                          # applied are dropped and counted as 'late'
    frame_id: map         # frame of /fused_pose
    stale_after_s: 5.0    # wall seconds without input before /diagnostics reports it stale
    max_buffered_events: 200000  # most events waiting in the reorder buffer (~4 h of a phone
                          # before an /initialpose); beyond it the oldest are dropped and
                          # counted as 'dropped overflow' on /diagnostics
    use_sim_time: false
    executor: events      # 'events': rclpy's C++ EventsExecutor (less CPU per message,
                          # README 'Benchmarks'); 'single': the SingleThreadedExecutor
    # Overrides of the model's fusion config (uncomment to change; units in the names):
    # output_period_s: 0.5        # spacing of the output grid from the initial pose (s)
    # initial_sigma_m: 0.5        # std of the initial pose (m)
    # process_noise_per_m: 0.05   # variance added per metre walked, per axis (m^2/m)
    # process_noise_per_s: 0.005  # variance added per second, per axis (m^2/s)
    # use_odom_covariance: true   # also add the growth of the PDR covariance
    # wifi_cov_scale: 1.0         # R = wifi_cov_scale * WiFi covariance
    # wifi_min_sigma_m: 1.0       # floor on R's standard deviations (m)
    # gate_probability: 0.999     # Mahalanobis gate on WiFi fixes (chi-square, 2 dof)
    # max_consecutive_gated: 3    # after this many rejections in a row, the next fix is applied
    # heading_bias_sigma_deg: 10.0  # EKF heading-bias state, initial std (deg); 0: off
    # heading_bias_walk_deg: 0.5    # its random walk (deg per sqrt(s))
    # heading_map_weight: 1.0     # share of the heading map's correction (the PDR heading error
                                  # learned by position from the training logs); 0: off
    # pressure_delay_s: 0.5       # a barometer sample stamped t counts from t + delay (s), so a
                                  # pose need not wait for the next sample; 0: no delay
    # path_sigma_m: 3.0           # path constraint: the projection of the state onto the
                                  # training paths updates the filter with this std (m); 0: off
    # path_hold_m: 2.0            # path constraint let-go: full weight up to this distance
                                  # from the nearest training position (m), falling to none at
    # path_release_m: 5.0         # this distance (a route not walked in training); 0: no let-go
    # wifi_same_floor_only: true  # a fix on another floor than the filter's moves only the
                                  # floor vote, not the position (counted)
    # wifi_coverage_scale: 0.0    # > 0: fixes gain (scale * (d - path_hold_m))^2 m^2 where the
                                  # state is d m off the training paths; 0: off
    # max_start_distance_m: 500.0 # an /initialpose farther than this from every training
                                  # position is refused (ERROR on /diagnostics): a log of
                                  # another building than the model; 0: no check
