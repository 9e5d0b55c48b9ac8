"""What makes a recording open well in Foxglove and rosbag2 tools: RIHS01 type hashes computed
as rosidl does, the `rosbag2` metadata record, and /tf written without a tf2_msgs wheel."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from ipin_loc_nodes.bag.format import type_hash
from ipin_loc_nodes.bag.recorder import TfConverter
from ipin_loc_nodes.bag.writer import ROSBAG2_METADATA_NAME, Ros2McapWriter

SHARE = Path(sys.prefix) / 'share'


@pytest.mark.parametrize('msgtype', [
    'geometry_msgs/msg/PoseWithCovarianceStamped', 'geometry_msgs/msg/TransformStamped',
    'nav_msgs/msg/Odometry', 'nav_msgs/msg/Path', 'sensor_msgs/msg/NavSatFix',
    'diagnostic_msgs/msg/DiagnosticArray', 'std_msgs/msg/String', 'sensor_msgs/msg/Imu'])
def test_type_hash_is_the_one_rosidl_generated(msgtype):
    """Recomputed from the type description, it equals the hash rosidl wrote into the installed
    .json (Path and DiagnosticArray have unbounded sequences of messages, like TFMessage)."""
    package, _, name = msgtype.split('/')
    installed = json.loads((SHARE / package / 'msg' / f'{name}.json').read_text())
    assert type_hash(msgtype) == installed['type_hashes'][0]['hash_string']


def test_tf_and_the_rosbag2_metadata_record_without_tf2_msgs(tmp_path):
    from geometry_msgs.msg import TransformStamped
    from rclpy.serialization import serialize_message

    from ipin_loc_nodes.conversions import header

    tf_hash = type_hash('tf2_msgs/msg/TFMessage')
    assert tf_hash.startswith('RIHS01_') and len(tf_hash) == 7 + 64
    transform = TransformStamped(header=header(12.5, 'map'), child_frame_id='odom')
    transform.transform.translation.x = 3.0
    transform.transform.rotation.w = 1.0
    path = tmp_path / 'tf.mcap'
    with open(path, 'wb') as stream:
        writer = Ros2McapWriter(stream)
        writer.add_topic('/tf', 'tf2_msgs/msg/TFMessage')
        writer.write('/tf', 12_500_000_000, TfConverter().of_transform(
            serialize_message(transform)))
        writer.write('/tf', 13_000_000_000, TfConverter().of_transform(
            serialize_message(transform)))
        writer.finish()
    with open(path, 'rb') as stream:
        reader = make_reader(stream)
        (channel,) = reader.get_summary().channels.values()
        assert channel.metadata['topic_type_hash'] == tf_hash
        records = {m.name: m.metadata for m in reader.iter_metadata()}
    meta = yaml.safe_load(records[ROSBAG2_METADATA_NAME]['serialized_metadata'])
    assert records[ROSBAG2_METADATA_NAME]['ROS_DISTRO'] == 'jazzy'
    assert meta['storage_identifier'] == 'mcap' and meta['message_count'] == 2
    assert meta['duration'] == {'nanoseconds': 500_000_000}
    (topic,) = meta['topics_with_message_count']
    assert topic['topic_metadata']['type_description_hash'] == tf_hash
    with AnyReader([path]) as reader:
        msgs = [reader.deserialize(raw, conn.msgtype) for conn, _, raw in reader.messages()]
    (tf,) = msgs[0].transforms
    assert (tf.header.frame_id, tf.child_frame_id, tf.transform.translation.x) == (
        'map', 'odom', 3.0)
    assert tf.header.stamp.sec == 12 and tf.header.stamp.nanosec == 500_000_000
