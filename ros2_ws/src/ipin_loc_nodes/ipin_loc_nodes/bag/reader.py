"""Reader of rosbag2-style MCAP files and rosbag2 bag directories: the summary and the raw CDR
messages in log-time order.

A directory is read through `rosbags` (a metadata.yaml and its files: split bags, .mcap or
.db3). Pure Python: no rclpy, no project code but `bag.format` (the player imports it).
A damaged file (cut short, flipped bits, a bad chunk), a channel whose type is not one of
format.MESSAGE_PACKAGES, or a bag directory whose metadata.yaml disagrees with its files is a
McapFormatError (one line naming the file), whether it shows in the summary or in the middle
of the messages.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from mcap.reader import make_reader
from rosbags.rosbag2 import Reader as Rosbag2Reader
from rosbags.rosbag2 import ReaderError

from ipin_loc_nodes.bag.format import (
    MESSAGE_ENCODING,
    PROFILE,
    McapFormatError,
    check_message_type,
    parse_qos_profiles,
)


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


@contextlib.contextmanager
def _damage_is_format_error(path: str | Path) -> Iterator[None]:
    """Whatever a damaged file makes the mcap or rosbags readers raise (struct.error,
    RecordLengthLimitExceeded, ZstdError, EndOfFile, KeyError...) -> McapFormatError."""
    try:
        yield
    except (McapFormatError, OSError):
        raise
    except Exception as exc:
        reason = ' '.join(str(exc).split())[:160]
        raise McapFormatError(f'{path}: damaged ({type(exc).__name__}: {reason})') from None


def _open_bag_dir(path: str | Path) -> Rosbag2Reader:
    try:
        reader = Rosbag2Reader(Path(path))
        reader.open()
    except ReaderError as exc:
        raise McapFormatError(f'{path}: not a readable rosbag2 bag directory ({exc})') from None
    except Exception as exc:  # a metadata.yaml of the wrong shape
        raise McapFormatError(f'{path}: not a readable rosbag2 bag directory '
                              f'({type(exc).__name__}: {exc})') from None
    return reader


def _qos_dict(q) -> dict:
    """A rosbags Qos -> the dict of `format.parse_qos_profiles`."""
    return {'history': q.history.name.lower(), 'depth': q.depth,
            'reliability': q.reliability.name.lower(),
            'durability': q.durability.name.lower()}


def _bag_dir_summary(path: str | Path) -> BagSummary:
    reader = _open_bag_dir(path)
    try:
        topics = {}
        with _damage_is_format_error(path):
            for conn in reader.connections:
                if conn.ext.serialization_format != MESSAGE_ENCODING:
                    raise McapFormatError(f'{path}: topic {conn.topic} is not ROS 2 CDR')
                topics[conn.topic] = TopicInfo(
                    topic=conn.topic, msgtype=_checked_type(path, conn.topic, conn.msgtype),
                    qos_profiles=[_qos_dict(q) for q in conn.ext.offered_qos_profiles],
                    message_count=conn.msgcount, channel_id=conn.id)
            # metadata.yaml says what the files hold; it may lie (counts of 0: nothing would
            # play, and the player would say it played everything). The files decide.
            counts = dict.fromkeys(topics, 0)
            first = last = None
            for conn, log_ns, _ in reader.messages():
                counts[conn.topic] += 1
                first = log_ns if first is None else min(first, log_ns)
                last = log_ns if last is None else max(last, log_ns)
        said = {t: info.message_count for t, info in topics.items()}
        if said != counts:
            raise McapFormatError(f'{path}: metadata.yaml says {sum(said.values())} messages '
                                  f'but its files hold {sum(counts.values())}: it does not '
                                  'describe them')
        end_ns = max(reader.start_time, reader.end_time - 1)  # rosbags: after the last message
        if counts and first is not None and (first < reader.start_time or last > end_ns):
            raise McapFormatError(f'{path}: metadata.yaml gives the time range '
                                  f'{reader.start_time}..{end_ns} ns, its messages span '
                                  f'{first}..{last}')
        return BagSummary(topics=topics, start_ns=reader.start_time, end_ns=end_ns,
                          message_count=reader.message_count, metadata={})
    finally:
        reader.close()


def _checked_type(path, topic: str, msgtype: str) -> str:
    try:
        return check_message_type(msgtype)
    except McapFormatError as exc:
        raise McapFormatError(f'{path}: topic {topic}: {exc}') from None


def read_summary(path: str | Path) -> BagSummary:
    """Topics, types, QoS, counts and time range from the summary section (no message reads);
    a directory: from its rosbag2 metadata."""
    if Path(path).is_dir():
        return _bag_dir_summary(path)
    with open(path, 'rb') as stream, _damage_is_format_error(path):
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
                topic=channel.topic, msgtype=_checked_type(path, channel.topic, schema.name),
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
    start inclusive, end exclusive. Streams chunk by chunk (a bag directory: file by file)."""
    if Path(path).is_dir():
        with _damage_is_format_error(path):
            yield from _iter_bag_dir(path, topics, start_ns, end_ns)
        return
    with open(path, 'rb') as stream, _damage_is_format_error(path):
        reader = _open_reader(stream, path)
        for _schema, channel, message in reader.iter_messages(
                topics=list(topics) if topics is not None else None, log_time_order=True,
                starting_at=start_ns, ending_before=end_ns):
            yield channel.topic, message.log_time, message.data


def _iter_bag_dir(path, topics, start_ns, end_ns) -> Iterator[tuple[str, int, bytes]]:
    reader = _open_bag_dir(path)
    try:
        wanted = None if topics is None else set(topics)
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for conn, log_ns, data in reader.messages(connections=connections, start=start_ns,
                                                  stop=end_ns):
            yield conn.topic, log_ns, bytes(data)
    finally:
        reader.close()
