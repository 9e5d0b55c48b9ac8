"""Lossless player of rosbag2-style MCAP files and rosbag2 bag directories (split, .mcap or
.db3, read through rosbags): every message, on its topic and type, in order.

Unlike `ros2 bag play` (KEEP_LAST 10, no waiting for readers), it loses nothing at any rate:
RELIABLE + KEEP_ALL publishers (transient_local where the recording offered it), a wait for
matched subscribers before the first message, a retry when a full reader queue makes publish()
raise, and a wait for every subscriber's acknowledgement before it returns. The recorded CDR
bytes are published as they are (no deserialization). /clock is published for use_sim_time.
`--qos live` publishes like live drivers instead (sensor topics BEST_EFFORT KEEP_LAST, latched
topics still latched): not lossless, for trying a `--qos live` graph as a phone would feed it.
/stream_marks (ipin_loc_msgs_py.stream_marks) carries the replay's progress in-band: a mark
before the first message (the topics played), one after each message of `mark_topics` (the
messages sent so far and when each of those topics speaks next: a subscriber then knows that
no scan is still on its way) and a final one, every topic ended, before the acknowledgement
wait.

Works for any rosbag2-style MCAP: it imports no project node or core code.
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from ipin_loc_msgs_py import qos
from ipin_loc_msgs_py import topics as topic_names
from ipin_loc_msgs_py.qos import MARKS
from ipin_loc_msgs_py.stream_marks import StreamMark

from ipin_loc_nodes.bag.format import (
    McapFormatError,
    check_message_type,
    offers_transient_local,
)
from ipin_loc_nodes.bag.reader import BagSummary, iter_raw_messages, read_summary

DEFAULT_WAIT_S = 1.0  # without --wait-for-subscribers: wait this long for any subscriber
SETTLE_S = 0.1  # after matching: let the subscriber side finish matching too
RETRY_STALL_S = 60.0  # give up when one message cannot be published for this long
PROGRESS_TTY_S = 0.2
PROGRESS_LOG_S = 5.0
MAX_CLOCK_HZ = 1000.0  # /clock ticks per log second (a tick of 1 ms)
MAX_SECONDS = 2.0**31  # --start, --duration: what a stamp can carry


class PlayError(RuntimeError):
    """The bag cannot be played as asked (bad file, unknown type, no subscriber in time)."""


@dataclass(frozen=True)
class PlayOptions:
    """rate: log seconds per wall second (ignored with max_speed). start/duration: seconds
    after the first message of the bag. topics: subset to play (empty = all)."""

    rate: float = 1.0
    max_speed: bool = False
    start: float = 0.0
    duration: float | None = None
    topics: tuple[str, ...] = ()
    wait_for_subscribers: tuple[str, ...] = ()
    subscriber_counts: tuple[tuple[str, int], ...] = ()  # (topic, n): wait for n, not one
    wait_timeout: float = 10.0
    clock_hz: float = 20.0  # /clock ticks per log second; 0 disables /clock
    ack_timeout: float = 30.0
    progress: bool = False
    qos: str = 'replay'  # ipin_loc_msgs_py.qos mode of the publishers
    mark_topics: tuple[str, ...] = (topic_names.WIFI,)  # a mark after each of their messages
    namespace: str = ''  # play every topic under this namespace


@dataclass
class PlayStats:
    messages: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    clock_messages: int = 0
    log_duration_s: float = 0.0
    wall_s: float = 0.0
    publish_retries: int = 0
    ack_wait_s: float = 0.0  # after the last message, until every subscriber acknowledged
    unacked_topics: list[str] = field(default_factory=list)
    interrupted: bool = False

    @property
    def real_time_factor(self) -> float:
        return self.log_duration_s / self.wall_s if self.wall_s > 0 else float('inf')

    def summary(self) -> str:
        text = (f'played {self.messages} messages ({len(self.per_topic)} topics, '
                f'{self.clock_messages} /clock) of {self.log_duration_s:.1f} s log in '
                f'{self.wall_s:.2f} s wall: real-time factor {self.real_time_factor:.2f}; '
                f'acknowledged {self.ack_wait_s:.2f} s after the last message')
        if self.publish_retries:
            text += f', {self.publish_retries} publish retries (reader queue full)'
        if self.unacked_topics:
            text += f'; NOT acknowledged by all subscribers: {", ".join(self.unacked_topics)}'
        if self.interrupted:
            text += ' (interrupted)'
        return text


def message_class(msgtype: str):
    """'pkg/msg/Type' -> the rclpy message class, imported from `pkg.msg`, for a package of
    format.MESSAGE_PACKAGES only (a schema name never picks what is imported)."""
    try:
        package, namespace, name = check_message_type(msgtype).split('/')
    except McapFormatError as exc:
        raise PlayError(str(exc)) from None
    try:
        cls = getattr(importlib.import_module(f'{package}.{namespace}'), name)
    except (ImportError, AttributeError):
        raise PlayError(f'message type {msgtype} is not installed (cannot import '
                        f'{package}.{namespace}.{name})') from None
    if not hasattr(cls, 'get_fields_and_field_types'):
        raise PlayError(f'{msgtype} is not a message type')
    return cls


def check_options(options: PlayOptions) -> None:
    """PlayError (one line) for options no replay can follow (they would divide by zero,
    wait forever or overflow)."""
    if not options.max_speed and not (math.isfinite(options.rate) and options.rate > 0):
        raise PlayError(f'--rate must be a number > 0, got {options.rate}')
    if not (math.isfinite(options.clock_hz) and 0 <= options.clock_hz <= MAX_CLOCK_HZ):
        raise PlayError(f'--clock-hz must be between 0 and {MAX_CLOCK_HZ:g}, got '
                        f'{options.clock_hz}')
    for name, value in (('--start', options.start), ('--duration', options.duration),
                        ('--wait-timeout', options.wait_timeout),
                        ('ack timeout', options.ack_timeout)):
        if value is not None and not (math.isfinite(value) and 0 <= value <= MAX_SECONDS):
            raise PlayError(f'{name} must be between 0 and {MAX_SECONDS:g} s, got {value}')


class _Progress:
    def __init__(self, stream: TextIO | None, log_duration_s: float):
        self.stream = stream
        self.tty = bool(stream and stream.isatty())
        self.total = log_duration_s
        self.last = time.monotonic()

    def update(self, now: float, log_s: float, count: int, wall: float, final: bool = False):
        if self.stream is None:
            return
        period = PROGRESS_TTY_S if self.tty else PROGRESS_LOG_S
        if not final and now - self.last < period:
            return
        self.last = now
        rtf = log_s / wall if wall > 0 else 0.0
        line = (f'[play] {log_s:7.1f} / {self.total:.1f} s log  {count:8d} msgs  '
                f'{wall:6.1f} s wall  x{rtf:.1f}')
        if self.tty:
            self.stream.write('\r' + line + ('\n' if final else ''))
        elif not final:
            self.stream.write(line + '\n')
        self.stream.flush()


def _qos_for(recorded_profiles: list[dict], mode: str = qos.REPLAY):
    if offers_transient_local(recorded_profiles):
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
    return qos.sensor_publisher(mode)


def _wait_for_subscribers(publishers: dict, options: PlayOptions,
                          stop: threading.Event) -> None:
    required = list(options.wait_for_subscribers)
    missing_topics = [t for t in required if t not in publishers]
    if missing_topics:
        raise PlayError(f'--wait-for-subscribers: topic(s) {missing_topics} not played '
                        f'(played: {sorted(publishers)})')
    timeout = options.wait_timeout if required else DEFAULT_WAIT_S
    deadline = time.monotonic() + timeout
    while not stop.is_set():
        if required:
            least = dict(options.subscriber_counts)
            waiting = [t for t in required
                       if publishers[t].get_subscription_count() < least.get(t, 1)]
            if not waiting:
                break
        elif any(p.get_subscription_count() > 0 for p in publishers.values()):
            break
        if time.monotonic() > deadline:
            if required:
                raise PlayError(f'no subscriber on {", ".join(waiting)} after {timeout:g} s '
                                f'(check ROS_DOMAIN_ID and that the graph is running)')
            return  # default: nobody listening, play anyway
        time.sleep(0.01)
    time.sleep(SETTLE_S)


class _Interrupted(Exception):
    """The context was shut down (Ctrl-C) or `stop` was set while publishing."""


def _publish(publisher, data: bytes, stats: PlayStats, stop: threading.Event, context) -> None:
    """Publish, retrying while a full KEEP_ALL reader queue makes rmw refuse the sample."""
    first_fail = None
    while True:
        try:
            publisher.publish(data)
            return
        except RCLError:
            if not context.ok() or stop.is_set():
                raise _Interrupted from None
            now = time.monotonic()
            first_fail = first_fail or now
            if now - first_fail > RETRY_STALL_S:
                raise PlayError(f'{publisher.topic_name}: subscribers took no message for '
                                f'{RETRY_STALL_S:g} s') from None
            stats.publish_retries += 1


def _wait_until(log_ns: int, start_ns: int, wall0: float, options: PlayOptions,
                stop: threading.Event) -> bool:
    """Sleep until the wall time of log_ns at the playback rate; False when stopped."""
    if options.max_speed:
        return not stop.is_set()
    delay = wall0 + (log_ns - start_ns) * 1e-9 / options.rate - time.monotonic()
    return not stop.wait(delay) if delay > 0 else not stop.is_set()


def _time_range(summary: BagSummary, options: PlayOptions) -> tuple[int, int]:
    start_ns = summary.start_ns + int(round(options.start * 1e9))
    if options.duration is None:
        return start_ns, summary.end_ns + 1
    return start_ns, start_ns + int(round(options.duration * 1e9))


def play(path: str | Path, options: PlayOptions = PlayOptions(), node=None, context=None,
         stop: threading.Event | None = None, progress_stream: TextIO | None = None) -> PlayStats:
    """Play a bag on `node` (or a node of its own, in `context` or a fresh one).

    Returns when every message is published and acknowledged by every matched subscriber
    (or `stop` is set). Raises PlayError for a bad file, option or missing subscriber.
    """
    check_options(options)
    try:
        summary = read_summary(path)
    except OSError as exc:
        raise PlayError(f'{path}: {exc.strerror or exc}') from None
    except McapFormatError as exc:
        raise PlayError(str(exc) if str(path) in str(exc) else f'{path}: {exc}') from None
    selected = [t for t in summary.topics if not options.topics or t in options.topics]
    unknown = [t for t in options.topics if t not in summary.topics]
    if unknown:
        raise PlayError(f'--topics: {unknown} not in {path} (has {sorted(summary.topics)})')
    classes = {t: message_class(summary.topics[t].msgtype) for t in selected}
    stop = stop or threading.Event()

    own_context = None
    if node is None:
        if context is None:
            own_context = context = rclpy.Context()
            rclpy.init(context=context)
        node = rclpy.create_node('ipin_loc_player', context=context)
        own_node = True
    else:
        own_node = False
    publishers = {}
    ns = '/' + options.namespace.strip('/') if options.namespace.strip('/') else ''
    marks = None
    try:
        for topic in selected:
            publishers[topic] = node.create_publisher(
                classes[topic], ns + topic, _qos_for(summary.topics[topic].qos_profiles,
                                                     options.qos))
        clock_pub = None
        if options.clock_hz > 0 and topic_names.CLOCK not in summary.topics:
            clock_pub = node.create_publisher(
                Clock, ns + topic_names.CLOCK,
                QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
            clock_msg = Clock()
        try:
            if topic_names.STREAM_MARKS not in summary.topics:
                marks = _Marks(node.create_publisher(String, ns + topic_names.STREAM_MARKS,
                                                     MARKS), path, summary, options, selected)
            stats = _play_loop(path, summary, options, publishers, clock_pub,
                               clock_msg if clock_pub else None, stop, progress_stream,
                               node.context, marks)
        except McapFormatError as exc:  # damage past the summary, found while reading
            raise PlayError(str(exc)) from None
        _check_complete(path, summary, options, selected, stats)
        return stats
    finally:
        for pub in publishers.values():
            node.destroy_publisher(pub)
        if marks is not None:
            node.destroy_publisher(marks.pub)
        if own_node:
            node.destroy_node()
        if own_context is not None:
            own_context.try_shutdown()


def _check_complete(path, summary: BagSummary, options: PlayOptions, selected: list[str],
                    stats: PlayStats) -> None:
    """A whole bag played must be every message its summary counts (a file that lies about
    itself would otherwise 'play' nothing and succeed)."""
    if stats.interrupted or options.start or options.duration is not None:
        return
    want = sum(summary.topics[t].message_count for t in selected)
    if stats.messages != want:
        raise PlayError(f'{path}: played {stats.messages} messages, its summary counts {want}')


class _Marks:
    """The player's stream marks; the stamps of the mark topics are read ahead once."""

    def __init__(self, pub, path, summary: BagSummary, options: PlayOptions,
                 selected: list[str]) -> None:
        self.pub = pub
        self.topics = [t for t in options.mark_topics if t in selected]
        start_ns, end_ns = _time_range(summary, options)
        self._stamps: dict[str, list[int]] = {t: [] for t in self.topics}
        if self.topics:
            for topic, log_ns, _ in iter_raw_messages(path, self.topics, start_ns, end_ns):
                self._stamps[topic].append(log_ns)
        self._next = dict.fromkeys(self.topics, 0)

    def sent(self, topic: str, per_topic: dict[str, int], first: bool = False) -> None:
        """After a message of `topic` (first: before any message)."""
        if topic in self._next or first:
            if not first:
                self._next[topic] += 1
            nxt = {t: (s[self._next[t]] if self._next[t] < len(s) else None)
                   for t, s in self._stamps.items()}
            self.pub.publish(String(data=StreamMark(dict(per_topic), nxt).to_json()))

    def publishers(self) -> dict:
        return {topic_names.STREAM_MARKS: self.pub}

    def ended(self, per_topic: dict[str, int]) -> None:
        self.pub.publish(String(data=StreamMark.ended(per_topic).to_json()))


def _play_loop(path, summary: BagSummary, options: PlayOptions, publishers: dict, clock_pub,
               clock_msg, stop: threading.Event, progress_stream, context,
               marks: _Marks | None = None) -> PlayStats:
    stats = PlayStats(per_topic=dict.fromkeys(publishers, 0))
    start_ns, end_ns = _time_range(summary, options)
    stats.log_duration_s = max(0.0, (min(end_ns - 1, summary.end_ns) - start_ns) * 1e-9)
    progress = _Progress(progress_stream if options.progress else None, stats.log_duration_s)
    _wait_for_subscribers({**publishers, **marks.publishers()} if marks else publishers,
                          options, stop)
    clock_period_ns = int(1e9 / options.clock_hz) if clock_pub else 0
    next_clock_ns = start_ns
    if marks is not None:
        marks.sent('', stats.per_topic, first=True)
    wall0 = time.monotonic()
    last_ns = start_ns
    try:
        for topic, log_ns, data in iter_raw_messages(path, publishers, start_ns, end_ns):
            if stop.is_set():
                raise _Interrupted
            if clock_pub is not None and log_ns >= next_clock_ns:
                # Paced: every tick of the log-time grid at its wall time; --max: the latest.
                ticks = ([log_ns - (log_ns - start_ns) % clock_period_ns] if options.max_speed
                         else range(next_clock_ns, log_ns + 1, clock_period_ns))
                for tick_ns in ticks:
                    if not _wait_until(tick_ns, start_ns, wall0, options, stop):
                        raise _Interrupted
                    clock_msg.clock.sec, clock_msg.clock.nanosec = divmod(tick_ns,
                                                                          1_000_000_000)
                    clock_pub.publish(clock_msg)
                    stats.clock_messages += 1
                    next_clock_ns = tick_ns + clock_period_ns
            if not _wait_until(log_ns, start_ns, wall0, options, stop):
                raise _Interrupted
            now = time.monotonic()
            _publish(publishers[topic], data, stats, stop, context)
            stats.messages += 1
            stats.per_topic[topic] += 1
            if marks is not None:
                marks.sent(topic, stats.per_topic)
            last_ns = log_ns
            progress.update(now, (log_ns - start_ns) * 1e-9, stats.messages, now - wall0)
    except (KeyboardInterrupt, _Interrupted):
        stats.interrupted = True
    if marks is not None and not stats.interrupted:
        marks.ended(stats.per_topic)
    # Interrupted: a short grace for what is in flight; otherwise wait for every ack.
    ack_timeout = min(options.ack_timeout, 1.0) if stats.interrupted else options.ack_timeout
    ack0 = time.monotonic()
    for topic, pub in {**publishers, **(marks.publishers() if marks else {})}.items():
        try:
            acked = context.ok() and pub.wait_for_all_acked(Duration(seconds=ack_timeout))
        except (KeyboardInterrupt, Exception):  # context torn down under us by Ctrl-C
            acked = False
        if not acked:
            stats.unacked_topics.append(topic)
    stats.wall_s = time.monotonic() - wall0
    stats.ack_wait_s = time.monotonic() - ack0
    if stats.interrupted:
        stats.log_duration_s = (last_ns - start_ns) * 1e-9
    progress.update(time.monotonic(), (last_ns - start_ns) * 1e-9, stats.messages,
                    stats.wall_s, final=True)
    return stats


def add_arguments(parser) -> None:
    parser.add_argument('bag', metavar='BAG',
                        help='rosbag2-style MCAP file, or a rosbag2 bag directory')
    speed = parser.add_mutually_exclusive_group()
    speed.add_argument('--rate', type=float, default=1.0,
                       help='playback speed, log seconds per wall second (default 1.0)')
    speed.add_argument('--max', action='store_true',
                       help='as fast as the subscribers take messages (still lossless)')
    parser.add_argument('--start', type=float, default=0.0, metavar='S',
                        help='start S seconds after the first message')
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help='play only S seconds of log')
    parser.add_argument('--topics', nargs='+', default=(), metavar='T',
                        help='play only these topics')
    parser.add_argument('--wait-for-subscribers', nargs='+', default=(), metavar='TOPIC',
                        help='before the first message, wait until each TOPIC has a subscriber '
                        f'(default: wait up to {DEFAULT_WAIT_S:g} s for any subscriber)')
    parser.add_argument('--wait-timeout', type=float, default=10.0, metavar='S',
                        help='give up waiting for subscribers after S seconds (default 10)')
    parser.add_argument('--clock-hz', type=float, default=20.0,
                        help='/clock messages per log second (default 20; 0: no /clock)')
    parser.add_argument('--qos', choices=qos.MODES, default=qos.REPLAY,
                        help="'replay' (default: RELIABLE + KEEP_ALL, lossless) or 'live' "
                        '(BEST_EFFORT KEEP_LAST like a sensor driver; may drop messages)')
    parser.add_argument('--namespace', default='', metavar='NS',
                        help='play every topic under /NS (a graph started with --namespace NS)')


def options_from_args(args) -> PlayOptions:
    return PlayOptions(rate=args.rate, max_speed=args.max, start=args.start,
                       duration=args.duration, topics=tuple(args.topics),
                       wait_for_subscribers=tuple(args.wait_for_subscribers),
                       wait_timeout=args.wait_timeout, clock_hz=args.clock_hz, progress=True,
                       qos=args.qos, namespace=args.namespace)


def run(args) -> int:
    try:
        stats = play(args.bag, options_from_args(args), progress_stream=sys.stderr)
    except PlayError as exc:
        print(f'ipin-loc play: {exc}', file=sys.stderr)
        return 1
    print(stats.summary())
    if stats.unacked_topics:
        return 1
    return 130 if stats.interrupted else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='player', description=__doc__.split('\n')[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
