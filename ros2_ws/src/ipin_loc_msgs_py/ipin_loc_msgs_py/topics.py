"""The graph's one place for topic names, frame ids (REP-103 ENU, REP-105 frames) and the
names of its nodes."""

# The five nodes of the graph, in data-flow order: each is a module, a console script and a
# ROS node of this name (ipin_loc_nodes/<name>.py).
NODES = ('imu_windower', 'deep_pdr', 'wifi_locator', 'kalman_fusion', 'projection')

# Sensor inputs (player or live phone).
IMU = '/imu'
MAGNETIC_FIELD = '/magnetic_field'
PRESSURE = '/pressure'
WIFI = '/wifi'
INITIAL_POSE = '/initialpose'
GROUND_TRUTH = '/ground_truth'  # evaluation only: no node subscribes to it
CLOCK = '/clock'
# std_msgs/Header, latched, stamp = the log's end (published by `ipin-loc run` after the
# player; a live phone never ends): the fusion applies every event up to it and reports the
# end on /diagnostics. No pose is made up after the last PDR step.
END_OF_LOG = '/end_of_log'

# std_msgs/String, a StreamMark (ipin_loc_msgs_py.stream_marks) as JSON: what each publisher
# has sent, and when a topic ends; the player's marks start it, each node forwards the end.
STREAM_MARKS = '/stream_marks'

# Between stages and out (geometry_msgs/PoseWithCovarianceStamped unless said).
IMU_WINDOWS = '/imu/windows'  # sensor_msgs/Image 32FC1
PDR_POSE = '/pdr/pose'  # odom
PDR_ODOM = '/pdr/odom'  # nav_msgs/Odometry: the same pose + the step's twist, odom -> phone
PDR_ACTIVITY = '/pdr/activity'  # std_msgs/Float32
WIFI_POSE = '/wifi/pose'  # map; only scans that gave a fix
# std_msgs/Header, stamp = a scan that gave no fix (too few known access points): no pose, so
# no consumer fuses it, but the fusion knows the scan was handled and need not wait for it.
WIFI_NO_FIX = '/wifi/no_fix'
FUSED_POSE = '/fused_pose'  # map; orientation = the fused heading
# geometry_msgs/TransformStamped map -> odom at each fused pose (the same goes on /tf where
# tf2_msgs is importable; recordings turn it into /tf).
MAP_TO_ODOM = '/map_to_odom'
PROJECTED_POSE = '/projected_pose'  # map: the final pose (EST.csv)
PROJECTED_FIX = '/projected_pose/fix'  # sensor_msgs/NavSatFix of the final pose
PROJECTED_PATH = '/projected_pose/path'  # nav_msgs/Path of the final track, at a low rate
DIAGNOSTICS = '/diagnostics'
TF = '/tf'  # tf2_msgs/TFMessage: map -> odom (kalman_fusion), odom -> phone (deep_pdr)

# The main output of each node (a runner waits for it to be matched before playing).
NODE_OUTPUT = {'imu_windower': IMU_WINDOWS, 'deep_pdr': PDR_POSE, 'wifi_locator': WIFI_POSE,
               'kalman_fusion': FUSED_POSE, 'projection': PROJECTED_POSE}

# The streamed inputs of each node (a player waits until each of them is matched: in replay a
# message lost before matching would be waited for forever).
NODE_INPUTS = {'imu_windower': (IMU, MAGNETIC_FIELD, STREAM_MARKS),
               'deep_pdr': (IMU_WINDOWS, STREAM_MARKS), 'wifi_locator': (WIFI,),
               'kalman_fusion': (WIFI, PDR_POSE, WIFI_POSE, WIFI_NO_FIX, PRESSURE, STREAM_MARKS),
               'projection': (FUSED_POSE, STREAM_MARKS)}


def graph_readers(topic: str) -> int:
    """How many of the graph's nodes subscribe to `topic` (a player waits for them all)."""
    return sum(topic in inputs for inputs in NODE_INPUTS.values())


# The pose topics a recorder keeps (PoseWithCovarianceStamped), and what else it records.
POSE_TOPICS = (PDR_POSE, WIFI_POSE, FUSED_POSE, PROJECTED_POSE)
RECORDED_TOPICS = {PDR_ODOM: 'nav_msgs/msg/Odometry', WIFI_NO_FIX: 'std_msgs/msg/Header',
                   MAP_TO_ODOM: 'geometry_msgs/msg/TransformStamped',
                   PROJECTED_FIX: 'sensor_msgs/msg/NavSatFix',
                   PROJECTED_PATH: 'nav_msgs/msg/Path',
                   DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray'}

# Frames.
MAP_FRAME = 'map'  # absolute, may jump (WiFi, fused, projected)
ODOM_FRAME = 'odom'  # continuous dead reckoning (PDR)
PHONE_FRAME = 'phone'  # the smartphone body (sensor messages)
