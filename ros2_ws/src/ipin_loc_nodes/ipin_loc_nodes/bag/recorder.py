"""Record the graph's outputs into a rosbag2-compatible MCAP (`bag.writer`).

Pose topics, /pdr/odom, /wifi/no_fix, /map_to_odom, the final NavSatFix and Path, /diagnostics,
and /tf: the transforms the graph publishes on their own topics (map -> odom on /map_to_odom,
odom -> phone of each /pdr/odom) are written as tf2_msgs/TFMessage on /tf, so Foxglove and
RViz show one connected frame tree even where tf2_msgs has no wheel (rosbags serializes it from
its definition). Messages are kept as the CDR bytes that arrived (subscriptions with raw=True);
log_time is the message's header stamp, so the file lines up in log time with the sensor MCAP
it came from (a /diagnostics message, stamped by the wall clock, gets the latest log time
recorded before it), and publish_time is the wall-clock receive time, as rosbag2 would write it.
The file is written under a temporary name and renamed into place by close(): a run that dies
leaves no torn recording (and an older one untouched).
"""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.node import Node
from sensor_msgs.msg import NavSatFix
from std_msgs.msg import Header

from ipin_loc_msgs_py import qos, topics

from ipin_loc_nodes.bag.format import qos_profile_dict, typestore_for
from ipin_loc_nodes.bag.writer import Ros2McapWriter
from ipin_loc_nodes.data.files import AtomicFile

POSE_TYPE = 'geometry_msgs/msg/PoseWithCovarianceStamped'
TF_TYPE = 'tf2_msgs/msg/TFMessage'
TRANSFORM_TYPE = 'geometry_msgs/msg/TransformStamped'
ODOMETRY_TYPE = 'nav_msgs/msg/Odometry'
_CLASSES = {POSE_TYPE: PoseWithCovarianceStamped, ODOMETRY_TYPE: Odometry,
            'std_msgs/msg/Header': Header, TRANSFORM_TYPE: TransformStamped,
            'sensor_msgs/msg/NavSatFix': NavSatFix, 'nav_msgs/msg/Path': PathMsg,
            'diagnostic_msgs/msg/DiagnosticArray': DiagnosticArray}
TF_QOS = qos_profile_dict(history='keep_last', depth=100)


def header_stamp_ns(cdr: bytes) -> int:
    """Stamp of a CDR message whose first field is a std_msgs/Header (after the 4-byte
    encapsulation header: int32 sec, uint32 nanosec, in the byte order it names)."""
    order = '<' if cdr[1] & 1 else '>'
    sec, nanosec = struct.unpack_from(order + 'iI', cdr, 4)
    return sec * 1_000_000_000 + nanosec


class TfConverter:
    """CDR of a TransformStamped or an Odometry -> CDR of the tf2_msgs/TFMessage holding that
    transform (rosbags' serializer: the nested message's alignment changes, no byte copy)."""

    def __init__(self) -> None:
        self.store = typestore_for((TF_TYPE, ODOMETRY_TYPE))
        self._tf = self.store.types[TF_TYPE]
        self._transform = self.store.types[TRANSFORM_TYPE]
        self._geometry = self.store.types['geometry_msgs/msg/Transform']
        self._vector = self.store.types['geometry_msgs/msg/Vector3']

    def of_transform(self, cdr: bytes) -> bytes:
        transform = self.store.deserialize_cdr(cdr, TRANSFORM_TYPE)
        return self._serialize(transform)

    def of_odometry(self, cdr: bytes) -> bytes:
        odom = self.store.deserialize_cdr(cdr, ODOMETRY_TYPE)
        p = odom.pose.pose
        transform = self._transform(
            header=odom.header, child_frame_id=odom.child_frame_id,
            transform=self._geometry(translation=self._vector(
                x=p.position.x, y=p.position.y, z=p.position.z), rotation=p.orientation))
        return self._serialize(transform)

    def _serialize(self, transform) -> bytes:
        return bytes(self.store.serialize_cdr(self._tf(transforms=[transform]), TF_TYPE))


class PoseRecorder:
    """Subscribes on `node` to the graph's outputs and writes every message to `path` (the
    pose topics, topics.RECORDED_TOPICS and /tf)."""

    def __init__(self, node: Node, path: str | Path,
                 pose_topics: tuple[str, ...] = topics.POSE_TOPICS,
                 other_topics: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self._file = AtomicFile(self.path)
        self._writer = Ros2McapWriter(self._file.stream)
        self._lock = threading.Lock()
        self._closed = False
        self._subs = []
        self._node = node
        self._last_log_ns = 0
        self._tf = TfConverter()
        recorded = {topic: POSE_TYPE for topic in pose_topics}
        recorded.update(topics.RECORDED_TOPICS if other_topics is None else other_topics)
        for topic, msgtype in recorded.items():
            self._writer.add_topic(topic, msgtype, [qos_profile_dict()])
        if ODOMETRY_TYPE in recorded.values() or TRANSFORM_TYPE in recorded.values():
            self._writer.add_topic(topics.TF, TF_TYPE, [TF_QOS])
        for topic, msgtype in recorded.items():
            profile = qos.DIAGNOSTICS if topic == topics.DIAGNOSTICS else qos.STREAM
            self._subs.append(node.create_subscription(
                _CLASSES[msgtype], topic, self._callback(topic, msgtype), profile, raw=True))

    @property
    def counts(self) -> dict[str, int]:
        return dict(self._writer.message_counts)

    def _callback(self, topic: str, msgtype: str):
        to_tf = {TRANSFORM_TYPE: self._tf.of_transform,
                 ODOMETRY_TYPE: self._tf.of_odometry}.get(msgtype)
        stamped = topic != topics.DIAGNOSTICS

        def record(data: bytes) -> None:
            with self._lock:
                if self._closed:
                    return
                now = time.time_ns()
                log_ns = header_stamp_ns(data) if stamped else self._last_log_ns
                self._last_log_ns = max(self._last_log_ns, log_ns)
                self._writer.write(topic, log_ns, data, publish_time_ns=now)
                if to_tf is not None:
                    self._writer.write(topics.TF, log_ns, to_tf(data), publish_time_ns=now)
        return record

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for sub in self._subs:
                self._node.destroy_subscription(sub)
            try:
                self._writer.finish()
            except BaseException:
                self._file.discard()
                raise
            self._file.commit()
