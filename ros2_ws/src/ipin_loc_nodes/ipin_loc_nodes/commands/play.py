"""Play a rosbag2-style MCAP losslessly: every message on its recorded topic and type, in order.

RELIABLE + KEEP_ALL publishers, a wait for subscribers (--wait-for-subscribers), retries when a
reader queue is full and a wait for every acknowledgement at the end. Stamps are log time; the
player also publishes /clock (log time) for nodes started with use_sim_time:=true.
Exit status 1 when a message was not acknowledged by every subscriber.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from ipin_loc_nodes.bag.player import PlayError, options_from_args, play
from ipin_loc_nodes.bag.player import add_arguments as player_arguments
from ipin_loc_nodes.commands.errors import CommandError, UsageError, failure
from ipin_loc_nodes.runtime.dds_profile import use_profile


def add_arguments(parser: argparse.ArgumentParser) -> None:
    player_arguments(parser)
    for action in parser._actions:  # the player's option, with the count this command adds
        if action.dest == 'wait_for_subscribers':
            action.metavar = 'TOPIC[=N]'
            action.help = ('before the first message, wait until each TOPIC has a subscriber '
                           '(N of them with TOPIC=N; default: wait up to 1 s for any '
                           'subscriber)')


def wait_counts(items: tuple[str, ...]) -> tuple[tuple[str, ...], tuple[tuple[str, int], ...]]:
    """('/imu', '/wifi=2') -> the topics and their subscriber counts; UsageError on a bad N."""
    topics, counts = [], []
    for item in items:
        topic, sep, n = item.partition('=')
        if sep and not (n.isdigit() and int(n) > 0):
            raise UsageError(f'--wait-for-subscribers: {item!r}: N must be a positive integer')
        topics.append(topic)
        if sep:
            counts.append((topic, int(n)))
    return tuple(topics), tuple(counts)


def run(args: argparse.Namespace) -> int:
    if args.rate is not None and not args.rate > 0:
        raise UsageError(f'--rate must be > 0, got {args.rate:g}')
    if not Path(args.bag).exists():
        raise CommandError('no such MCAP file or bag folder', args.bag)
    topics, counts = wait_counts(tuple(args.wait_for_subscribers))
    options = dataclasses.replace(options_from_args(argparse.Namespace(
        **{**vars(args), 'wait_for_subscribers': topics})), subscriber_counts=counts)
    use_profile()  # the 100 ms heartbeat: acknowledgements in a fraction of a second
    try:
        stats = play(args.bag, options, progress_stream=sys.stderr)
    except (PlayError, OSError, ValueError) as exc:
        raise failure(exc) from None
    print(stats.summary())
    if stats.unacked_topics:
        raise CommandError('not acknowledged by every subscriber',
                           ', '.join(stats.unacked_topics))
    return 130 if stats.interrupted else 0
