"""QoS profiles of the graph, named once (imports rclpy; the rest of the package does not).

Everything is RELIABLE + KEEP_ALL: under fast replay KEEP_LAST or BEST_EFFORT drop messages
(../shared/notes/ros2-from-pypi.md), while KEEP_ALL throttles the publisher instead.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Lossless streams: sensor data, windows, poses.
STREAM = QoSProfile(
    history=HistoryPolicy.KEEP_ALL,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# Latched: a late joiner still gets the initial pose.
LATCHED = QoSProfile(
    depth=1,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

# Diagnostics: lossy is fine.
DIAGNOSTICS = QoSProfile(
    depth=10,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# Stream marks (ipin_loc_msgs_py.stream_marks): latched, so a late joiner gets each publisher's
# latest; deep enough that the marks of several publishers never displace one another.
MARKS = QoSProfile(
    depth=100,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
