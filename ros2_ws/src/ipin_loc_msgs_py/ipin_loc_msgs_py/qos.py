"""QoS profiles of the graph, named once (imports rclpy; the rest of the package does not).

Two modes, chosen by every node's read-only `qos` parameter (`--qos` of the commands):

- 'replay' (the default under `ipin-loc run` and `ipin-loc play`): everything RELIABLE +
  KEEP_ALL. Under fast replay KEEP_LAST or BEST_EFFORT drop messages
  (../shared/notes/ros2-from-pypi.md), while KEEP_ALL throttles the publisher instead, so
  streaming == batch stays exact on every row.
- 'live' (the default for `ipin-loc graph` and standalone nodes), for real drivers and RViz:
  sensor subscriptions (/imu, /magnetic_field, /pressure, /wifi) are BEST_EFFORT, which matches
  BEST_EFFORT (sensor-data) and RELIABLE publishers alike; /initialpose is subscribed twice,
  VOLATILE + BEST_EFFORT (matches every publisher, e.g. RViz's "2D Pose Estimate", VOLATILE
  depth 5) and TRANSIENT_LOCAL + RELIABLE (still gets a latched pose published before the node
  started); every output and stage-to-stage stream is RELIABLE + KEEP_LAST LIVE_DEPTH, so a
  slow or stalled subscriber loses old messages instead of blocking the node.

In either mode a publish that fails (a full or stalled reader) is counted on /diagnostics and
the node goes on (`ipin_loc_nodes.node_common.GuardedPublisher`).
"""

from __future__ import annotations

from dataclasses import dataclass

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

REPLAY = 'replay'
LIVE = 'live'
MODES = (REPLAY, LIVE)
NODE_DEFAULT = LIVE  # a node started on its own (or by `ipin-loc graph`) runs live

# Messages a live publisher or subscription keeps per topic: 2 s of a 100 Hz IMU, 100 s of
# 2 Hz poses; beyond it the oldest are dropped (never a blocked publisher).
LIVE_DEPTH = 200

_RELIABLE, _BEST_EFFORT = ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT
_VOLATILE, _LATCHED = DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL


def _profile(reliability: ReliabilityPolicy, durability: DurabilityPolicy,
             depth: int | None) -> QoSProfile:
    """KEEP_ALL when depth is None, else KEEP_LAST depth."""
    if depth is None:
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=reliability,
                          durability=durability)
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=reliability,
                      durability=durability)


# Lossless streams (replay): sensor data, windows, poses.
STREAM = _profile(_RELIABLE, _VOLATILE, None)
# Latched: a late joiner still gets the initial pose (and the end of the log).
LATCHED = _profile(_RELIABLE, _LATCHED, 1)
# Diagnostics: lossy is fine.
DIAGNOSTICS = _profile(_RELIABLE, _VOLATILE, 10)
# /tf, as tf2_ros' TransformBroadcaster offers it (tf listeners subscribe depth 100).
TF = _profile(_RELIABLE, _VOLATILE, 100)
# Live outputs and stage-to-stage streams.
LIVE_STREAM = _profile(_RELIABLE, _VOLATILE, LIVE_DEPTH)
# Live sensor subscriptions and sensor publishers (rclpy's qos_profile_sensor_data, deeper).
LIVE_SENSOR = _profile(_BEST_EFFORT, _VOLATILE, LIVE_DEPTH)
# Live /initialpose: matches VOLATILE and TRANSIENT_LOCAL, RELIABLE and BEST_EFFORT publishers.
LIVE_INITIAL_POSE = _profile(_BEST_EFFORT, _VOLATILE, 5)


@dataclass(frozen=True)
class GraphQoS:
    """The profiles of one mode: what each kind of endpoint of a node uses."""

    mode: str
    sensor: QoSProfile  # subscriptions to /imu, /magnetic_field, /pressure, /wifi
    stream: QoSProfile  # subscriptions to another node's output
    output: QoSProfile  # every publisher of a node but /diagnostics and /tf
    initial_pose: tuple[QoSProfile, ...]  # subscriptions to /initialpose (one callback)


def profiles(mode: str) -> GraphQoS:
    """The profiles of `mode` ('replay' or 'live'); ValueError for anything else."""
    if mode == REPLAY:
        return GraphQoS(REPLAY, STREAM, STREAM, STREAM, (LATCHED,))
    if mode == LIVE:
        return GraphQoS(LIVE, LIVE_SENSOR, LIVE_STREAM, LIVE_STREAM,
                        (LIVE_INITIAL_POSE, LATCHED))
    raise ValueError(f'qos {mode!r}: expected one of {", ".join(MODES)}')


def sensor_publisher(mode: str) -> QoSProfile:
    """What a sensor source (the player, a phone bridge) publishes with in `mode`: lossless in
    replay, the sensor-data QoS of a live driver in live."""
    return STREAM if profiles(mode).mode == REPLAY else LIVE_SENSOR
