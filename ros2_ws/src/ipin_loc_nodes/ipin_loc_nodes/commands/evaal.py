"""Compete live: run the node graph against an EvaalAPI server (the IPIN competitions').

Online (default): pulls the trial's sensor lines in --horizon steps, feeds them to the graph
as the converter's messages, and sends with each call the graph's causal estimate for the
current trial time (the pose from every line stamped before it). --rate R paces the calls
like a phone (one per horizon / R wall seconds; 1 by default); --max asks as fast as the graph
keeps up (testing trials). --offline takes every line at once and POSTs the whole track.
The initial position of the trial's state is published as /initialpose. At the end a summary
line: estimates sent, log and wall seconds, real-time factor, minimum remaining slack,
retries, lines skipped. Exits non-zero with a one-line reason on a timeout or an unusable
server.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ipin_loc_nodes.commands.errors import CommandError, failure
from ipin_loc_nodes.commands.options import domain_id, positive
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.data.model_bundle import BundleError
from ipin_loc_nodes.evaal.client import EvaalError
from ipin_loc_nodes.evaal.protocol import DEFAULT_HORIZON_S, ProtocolError
from ipin_loc_nodes.evaal.session import EvaalTimeout, run_evaal
from ipin_loc_nodes.runtime.runner import RunError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--server', required=True, metavar='URL',
                        help='the EvaalAPI base URL, e.g. http://127.0.0.1:5000/evaalapi/')
    parser.add_argument('--trial', required=True, metavar='NAME', help='trial name')
    parser.add_argument('--model', required=True, metavar='MODEL_DIR', help='trained model')
    speed = parser.add_mutually_exclusive_group()
    speed.add_argument('--max', action='store_true',
                       help='ask as fast as the graph keeps up (testing trials)')
    speed.add_argument('--rate', type=float, default=1.0, metavar='R',
                       help='pace: trial seconds per wall second, one call per horizon / R '
                       'wall seconds (1: real time, like a phone)')
    parser.add_argument('--horizon', type=float, default=DEFAULT_HORIZON_S, metavar='S',
                        help='seconds of data per call')
    parser.add_argument('--offline', action='store_true',
                        help='offline protocol: all lines at once, estimates POSTed')
    parser.add_argument('--out', type=Path, metavar='EST.csv',
                        help='also write the estimates sent (t,x,y,z,floor,lat,lon)')
    parser.add_argument('--record', type=Path, metavar='poses.mcap',
                        help='record every pose topic of the graph to this MCAP')
    parser.add_argument('--domain-id', type=int, metavar='N',
                        help='ROS_DOMAIN_ID of the graph (default: a free one)')
    parser.add_argument('--quiet', action='store_true', help="hide the nodes' log lines")


def run(args: argparse.Namespace) -> int:
    if args.max:
        args.rate = None
    positive('--rate', args.rate)
    positive('--horizon', args.horizon)
    domain_id(args.domain_id)
    if not (Path(args.model) / 'manifest.json').is_file():
        raise CommandError('model manifest not found', Path(args.model) / 'manifest.json')
    try:
        model = Model.load(args.model)
        result = run_evaal(args, model)
    except (EvaalError, EvaalTimeout, RunError, BundleError, ProtocolError, OSError) as exc:
        raise failure(exc) from None
    print(result.summary())
    return 0
