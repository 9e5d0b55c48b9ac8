"""Streaming writer of a rosbag2-style MCAP (the layout of `bag.format`).

Each channel carries its type's RIHS01 `topic_type_hash`; at the end the file gets the
`rosbag2` metadata record rosbag2's MCAP plugin writes (`serialized_metadata`: the bag's
metadata.yaml content, and `ROS_DISTRO`), so `ros2 bag info` and Foxglove see a rosbag2 file.
"""

from __future__ import annotations

from typing import BinaryIO

import yaml
from mcap.writer import CompressionType, Writer

from ipin_loc_nodes.bag.format import (
    CHUNK_SIZE,
    MESSAGE_ENCODING,
    PROFILE,
    SCHEMA_ENCODING,
    McapFormatError,
    full_type_name,
    message_definition,
    qos_profile_dict,
    qos_profiles_yaml,
    type_hash,
)

ROS_DISTRO = 'jazzy'
ROSBAG2_METADATA_NAME = 'rosbag2'  # the record rosbag2_storage_mcap writes
ROSBAG2_METADATA_VERSION = 9


class Ros2McapWriter:
    """Streaming writer of a rosbag2-style MCAP. Deterministic: no wall clock in the file."""

    def __init__(self, stream: BinaryIO, library: str = 'ipin-loc'):
        self._writer = Writer(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=library)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self._topics: dict[str, dict] = {}  # topic -> its rosbag2 topic_metadata
        self._time_range: list[int] = []  # [first, last] log time (ns)
        self.message_counts: dict[str, int] = {}

    def add_topic(self, topic: str, msgtype: str, qos_profiles: list[dict] | None = None,
                  type_hash_text: str | None = None) -> int:
        """Register a topic (schema once per type); returns the channel id. The RIHS01 hash
        is computed from the installed type description unless given ('' where none is)."""
        if topic in self._channels:
            raise ValueError(f'topic {topic} added twice')
        msgtype = full_type_name(msgtype)
        if type_hash_text is None:
            try:
                type_hash_text = type_hash(msgtype)
            except McapFormatError:  # an interface installed without its .json
                type_hash_text = ''
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._writer.register_schema(
                name=msgtype, encoding=SCHEMA_ENCODING,
                data=message_definition(msgtype).encode('utf-8'))
        profiles = qos_profiles if qos_profiles is not None else [qos_profile_dict()]
        qos_yaml = qos_profiles_yaml(profiles)
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=self._schemas[msgtype],
            metadata={'offered_qos_profiles': qos_yaml, 'topic_type_hash': type_hash_text})
        self._topics[topic] = {'name': topic, 'type': msgtype,
                               'serialization_format': MESSAGE_ENCODING,
                               'offered_qos_profiles': qos_yaml,
                               'type_description_hash': type_hash_text}
        self._channels[topic] = channel_id
        self._sequence[channel_id] = 0
        self.message_counts[topic] = 0
        return channel_id

    def write(self, topic: str, log_time_ns: int, data: bytes,
              publish_time_ns: int | None = None) -> None:
        channel_id = self._channels[topic]
        self._sequence[channel_id] += 1
        self._writer.add_message(
            channel_id=channel_id, log_time=log_time_ns, data=data,
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
            sequence=self._sequence[channel_id])
        self.message_counts[topic] += 1
        if self._time_range:
            self._time_range = [min(self._time_range[0], log_time_ns),
                                max(self._time_range[1], log_time_ns)]
        else:
            self._time_range = [log_time_ns, log_time_ns]

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def rosbag2_metadata(self) -> dict:
        """The bag's metadata as rosbag2 serializes it (metadata.yaml's
        rosbag2_bagfile_information, version 9)."""
        first, last = self._time_range or [0, 0]
        return {
            'version': ROSBAG2_METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': last - first},
            'starting_time': {'nanoseconds_since_epoch': first},
            'message_count': sum(self.message_counts.values()),
            'topics_with_message_count': [
                {'topic_metadata': meta, 'message_count': self.message_counts[topic]}
                for topic, meta in self._topics.items()],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [],
            'files': [],
            'custom_data': {},
            'ros_distro': ROS_DISTRO,
        }

    def finish(self) -> None:
        self._writer.add_metadata(ROSBAG2_METADATA_NAME, {
            'serialized_metadata': yaml.safe_dump(self.rosbag2_metadata(), sort_keys=False),
            'ROS_DISTRO': ROS_DISTRO})
        self._writer.finish()
