# projection: /fused_pose -> /projected_pose (map), pulled onto the paths walked in training.
# Load with --ros-args --params-file config/projection.yaml
/**/projection:  # this node in any namespace (-r __ns:=/x); '/**:' would apply to every node
  ros__parameters:
    qos: live             # 'live' (BEST_EFFORT sensor subscriptions, VOLATILE /initialpose,
                          # KEEP_LAST 200 outputs) or 'replay' (RELIABLE + KEEP_ALL, lossless;
                          # what ipin-loc run uses); read only
    model_dir: ''         # REQUIRED: trained model directory (ipin-loc train); exit 2 if missing
    frame_id: map         # frame of /projected_pose
    stale_after_s: 5.0    # wall seconds without input before /diagnostics reports it stale
    use_sim_time: false
    executor: events      # 'events': rclpy's C++ EventsExecutor (less CPU per message,
                          # README 'Benchmarks'); 'single': the SingleThreadedExecutor
