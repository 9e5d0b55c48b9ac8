"""The graph's one place for topic names and frame ids (REP-103 ENU, REP-105 frames)."""

# Sensor inputs (player or live phone).
IMU = '/imu'
MAGNETIC_FIELD = '/magnetic_field'
PRESSURE = '/pressure'
WIFI = '/wifi'
INITIAL_POSE = '/initialpose'
GROUND_TRUTH = '/ground_truth'  # evaluation only: no node subscribes to it
CLOCK = '/clock'
# std_msgs/Header, latched, stamp = the log's end: the fusion applies what is left and emits
# the output grid up to it (published by `ipin-loc run` after the player; a live phone never ends).
END_OF_LOG = '/end_of_log'

# Between stages and out.
IMU_WINDOWS = '/imu/windows'
PDR_POSE = '/pdr/pose'
PDR_ACTIVITY = '/pdr/activity'
WIFI_POSE = '/wifi/pose'
FUSED_POSE = '/fused_pose'
PROJECTED_POSE = '/projected_pose'
DIAGNOSTICS = '/diagnostics'

# Topics the player feeds into the graph, and the pose topics a recorder keeps.
SENSOR_TOPICS = (IMU, MAGNETIC_FIELD, PRESSURE, WIFI, INITIAL_POSE)
POSE_TOPICS = (PDR_POSE, WIFI_POSE, FUSED_POSE, PROJECTED_POSE)

# Frames.
MAP_FRAME = 'map'  # absolute, may jump (WiFi, fused, projected)
ODOM_FRAME = 'odom'  # continuous dead reckoning (PDR)
PHONE_FRAME = 'phone'  # the smartphone body (sensor messages)
