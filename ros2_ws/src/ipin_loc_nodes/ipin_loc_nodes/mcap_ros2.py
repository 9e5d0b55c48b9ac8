"""MCAP files as rosbag2 (Jazzy) writes them, and the reader side the player and tests share.

rosbag2's MCAP plugin writes: header profile `ros2`; one `ros2msg` schema per type whose text is
the type's .msg file, then each dependency once, depth first, sorted per level, behind a
delimiter (`rosbag2_cpp` LocalMessageDefinitionSource); `cdr` channels whose metadata carries
`offered_qos_profiles` (YAML, version-9 strings) and `topic_type_hash`; zstd chunks of 768 KiB.
Every other reader (rosbags, Foxglove, `ros2 bag`) relies on this layout, so it is copied exactly.
`rosbags`' own `generate_msgdef` gives ROS 1 style text (`time stamp`, no comments, no
builtin_interfaces block): decodable, but not what rosbag2 writes, so it is not used here.

Pure Python: no rclpy, no project code (the player imports this module).
"""

from __future__ import annotations

import functools
import os
import re
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import yaml
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
CHUNK_SIZE = 768 * 1024  # mcap::McapWriterOptions default, as rosbag2 uses it
DELIMITER = '=' * 80
# RMW_DURATION_INFINITE as rosbag2 serializes it.
INFINITE_DURATION = {'sec': 9223372036, 'nsec': 854775807}

# rosbag2's regex for field types in .msg text ("foo_msgs/Bar" in "foo_msgs/Bar[] bar").
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                         'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string'})


class McapFormatError(ValueError):
    """A file that is not a readable rosbag2-style MCAP, or a type whose definition is missing."""


# ---------------------------------------------------------------- message definitions


def share_dirs() -> list[Path]:
    """Where interface files live: AMENT_PREFIX_PATH entries, then this interpreter's prefix."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) / 'share' for p in dict.fromkeys(prefixes)]


def _split_type(msgtype: str) -> tuple[str, str, str]:
    parts = msgtype.split('/')
    if len(parts) == 2:
        return parts[0], 'msg', parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise McapFormatError(f'invalid message type name {msgtype!r}')


def full_type_name(msgtype: str) -> str:
    """'pkg/Type' or 'pkg/msg/Type' -> 'pkg/msg/Type'."""
    return '/'.join(_split_type(msgtype))


@functools.lru_cache(maxsize=None)
def msg_file_text(msgtype: str) -> str:
    """The installed .msg file of a type, byte for byte (rosbag2 stores it with comments)."""
    package, namespace, name = _split_type(msgtype)
    for share in share_dirs():
        path = share / package / namespace / f'{name}.msg'
        if path.is_file():
            return path.read_text(encoding='utf-8')
    raise McapFormatError(f'no .msg file for {msgtype} under {[str(s) for s in share_dirs()]}')


def msg_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of .msg text, qualified with the package, sorted (std::set)."""
    deps = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name in _PRIMITIVES:
            continue
        deps.add(name if '/' in name else f'{package}/{name}')
    return sorted(deps)


@functools.lru_cache(maxsize=None)
def message_definition(msgtype: str) -> str:
    """The `ros2msg` schema text of a type, built exactly as rosbag2's get_full_text builds it."""
    seen: set[str] = set()

    def append(name: str) -> str:
        text = msg_file_text(name)
        out = text
        for dep in msg_dependencies(text, _split_type(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out += f'\n{DELIMITER}\nMSG: {dep}\n' + append(dep)
        return out

    return append(msgtype)


def type_closure(msgtypes: Iterable[str]) -> list[str]:
    """The types and all their dependencies, full names, each once."""
    out: dict[str, None] = {}

    def visit(name: str) -> None:
        full = full_type_name(name)
        if full in out:
            return
        out[full] = None
        for dep in msg_dependencies(msg_file_text(full), _split_type(full)[0]):
            visit(dep)

    for name in msgtypes:
        visit(name)
    return list(out)


@functools.lru_cache(maxsize=None)
def typestore_for(msgtypes: tuple[str, ...]):
    """A rosbags typestore holding exactly the installed definitions of these types.

    Built from the same .msg files as the schema text, so serializer and schema cannot disagree.
    Its CDR serializer zeroes alignment padding: repeated conversions are byte-identical.
    """
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    types: dict = {}
    for name in type_closure(msgtypes):
        types.update(get_types_from_msg(msg_file_text(name), name))
    store.register(types)
    return store


# ---------------------------------------------------------------- QoS metadata


def qos_profile_dict(durability: str = 'volatile', reliability: str = 'reliable',
                     history: str = 'keep_all', depth: int = 0) -> dict:
    """One offered QoS profile in rosbag2's (metadata version 9) field order and spelling."""
    return {
        'history': history,
        'depth': depth,
        'reliability': reliability,
        'durability': durability,
        'deadline': dict(INFINITE_DURATION),
        'lifespan': dict(INFINITE_DURATION),
        'liveliness': 'automatic',
        'liveliness_lease_duration': dict(INFINITE_DURATION),
        'avoid_ros_namespace_conventions': False,
    }


def qos_profiles_yaml(profiles: list[dict]) -> str:
    """YAML as yaml-cpp's Dump writes rosbag2's offered_qos_profiles (block style, no
    final newline)."""
    return yaml.safe_dump(profiles, sort_keys=False, default_flow_style=False).rstrip('\n')


def parse_qos_profiles(text: str) -> list[dict]:
    """offered_qos_profiles YAML -> list of dicts; '' -> []. Integer enums of old bags kept."""
    if not text:
        return []
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise McapFormatError(f'bad offered_qos_profiles YAML: {exc}') from None
    if not isinstance(data, list):
        raise McapFormatError('offered_qos_profiles must be a YAML list')
    return [d for d in data if isinstance(d, dict)]


def offers_transient_local(profiles: list[dict]) -> bool:
    """True when the recorded publishers offered transient_local (latched) durability."""
    # Before metadata version 9, enums were integers: RMW durability 1 = transient_local.
    return any(p.get('durability') in ('transient_local', 1) for p in profiles)


# ---------------------------------------------------------------- writer


class Ros2McapWriter:
    """Streaming writer of a rosbag2-style MCAP. Deterministic: no wall clock in the file."""

    def __init__(self, stream: BinaryIO, library: str = 'ipin-loc'):
        self._writer = Writer(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=library)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self.message_counts: dict[str, int] = {}

    def add_topic(self, topic: str, msgtype: str, qos_profiles: list[dict] | None = None,
                  type_hash: str = '') -> int:
        """Register a topic (schema once per type); returns the channel id."""
        if topic in self._channels:
            raise ValueError(f'topic {topic} added twice')
        msgtype = full_type_name(msgtype)
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._writer.register_schema(
                name=msgtype, encoding=SCHEMA_ENCODING,
                data=message_definition(msgtype).encode('utf-8'))
        profiles = qos_profiles if qos_profiles is not None else [qos_profile_dict()]
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=self._schemas[msgtype],
            metadata={'offered_qos_profiles': qos_profiles_yaml(profiles),
                      'topic_type_hash': type_hash})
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

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def finish(self) -> None:
        self._writer.finish()


# ---------------------------------------------------------------- reader


@dataclass(frozen=True)
class TopicInfo:
    """One channel of a bag: topic, full type name, recorded QoS offers, message count."""

    topic: str
    msgtype: str
    qos_profiles: list[dict] = field(default_factory=list)
    message_count: int = 0
    channel_id: int = 0


@dataclass(frozen=True)
class BagSummary:
    topics: dict[str, TopicInfo]
    start_ns: int
    end_ns: int
    message_count: int
    metadata: dict[str, dict[str, str]]


def _open_reader(stream: BinaryIO, path: str | Path):
    try:
        reader = make_reader(stream)
        header = reader.get_header()
    except Exception as exc:  # mcap raises several unrelated types on a bad file
        raise McapFormatError(f'{path}: not an MCAP file ({exc})') from None
    if header.profile != PROFILE:
        raise McapFormatError(f'{path}: MCAP profile {header.profile!r}, expected {PROFILE!r}')
    return reader


def read_summary(path: str | Path) -> BagSummary:
    """Topics, types, QoS, counts and time range from the summary section (no message reads)."""
    with open(path, 'rb') as stream:
        reader = _open_reader(stream, path)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            raise McapFormatError(f'{path}: MCAP has no summary/statistics section')
        topics = {}
        for cid, channel in sorted(summary.channels.items()):
            schema = summary.schemas.get(channel.schema_id)
            if schema is None or channel.message_encoding != MESSAGE_ENCODING:
                raise McapFormatError(f'{path}: channel {channel.topic} is not ROS 2 CDR')
            topics[channel.topic] = TopicInfo(
                topic=channel.topic, msgtype=full_type_name(schema.name),
                qos_profiles=parse_qos_profiles(channel.metadata.get('offered_qos_profiles', '')),
                message_count=summary.statistics.channel_message_counts.get(cid, 0),
                channel_id=cid)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        stats = summary.statistics
        return BagSummary(topics=topics, start_ns=stats.message_start_time,
                          end_ns=stats.message_end_time, message_count=stats.message_count,
                          metadata=metadata)


def iter_raw_messages(path: str | Path, topics: Iterable[str] | None = None,
                      start_ns: int | None = None,
                      end_ns: int | None = None) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log_time_ns, CDR bytes) in log-time order (file order for equal times),
    start inclusive, end exclusive. Streams chunk by chunk."""
    with open(path, 'rb') as stream:
        reader = _open_reader(stream, path)
        for _schema, channel, message in reader.iter_messages(
                topics=list(topics) if topics is not None else None, log_time_order=True,
                starting_at=start_ns, ending_before=end_ns):
            yield channel.topic, message.log_time, message.data
