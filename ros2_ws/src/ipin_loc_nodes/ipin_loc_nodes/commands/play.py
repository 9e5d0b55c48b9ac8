"""Play a rosbag2-style MCAP losslessly: every message on its recorded topic and type, in order.

RELIABLE + KEEP_ALL publishers, a wait for subscribers (--wait-for-subscribers), retries when a
reader queue is full and a wait for every acknowledgement at the end; /clock for use_sim_time.
"""

from __future__ import annotations

import argparse

HELP = 'play a rosbag2-style MCAP losslessly (any rate or --max)'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ipin_loc_nodes.player import add_arguments as player_arguments

    player_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from ipin_loc_nodes.player import run as play_run

    return play_run(args)
