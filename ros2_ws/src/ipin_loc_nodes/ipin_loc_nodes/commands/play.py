"""Play a rosbag2-style MCAP losslessly: every message on its recorded topic and type, in order.

RELIABLE + KEEP_ALL publishers, a wait for subscribers (--wait-for-subscribers), retries when a
reader queue is full and a wait for every acknowledgement at the end; /clock for use_sim_time.
"""

from __future__ import annotations

import argparse

from ipin_loc_nodes.bag.player import add_arguments as player_arguments
from ipin_loc_nodes.bag.player import run as play_run
from ipin_loc_nodes.runtime.dds_profile import use_profile


def add_arguments(parser: argparse.ArgumentParser) -> None:
    player_arguments(parser)


def run(args: argparse.Namespace) -> int:
    use_profile()  # the 100 ms heartbeat: acknowledgements in a fraction of a second
    return play_run(args)
