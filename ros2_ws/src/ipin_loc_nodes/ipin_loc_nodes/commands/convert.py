"""Convert GetSensorData logfiles to rosbag2-style MCAP (LOG.txt OUT.mcap, or LOGDIR OUTDIR).

Topics /imu, /magnetic_field, /pressure, /wifi, /initialpose (first landmark) and /ground_truth
(all landmarks). Without --datum or --model the local-frame datum is the first landmark of each
log; the datum used is stored in the MCAP metadata record "ipin_loc".
"""

from __future__ import annotations

import argparse

HELP = 'convert GetSensorData logfile(s) to rosbag2-style MCAP'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ipin_loc_nodes.logfile_to_mcap import add_arguments as converter_arguments

    converter_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from ipin_loc_nodes.logfile_to_mcap import run as convert_run

    return convert_run(args)
