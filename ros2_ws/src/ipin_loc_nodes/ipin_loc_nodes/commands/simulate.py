"""Write synthetic GetSensorData logs of a made-up multi-floor building (train and test walks on
the same corridor graph, optionally repeating routes) plus building.json; one seed gives
byte-identical files."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ipin_loc_nodes.sim import simulate


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--out', required=True, type=Path, metavar='DIR',
                        help='output folder (created; sim_*.txt and building.json overwritten)')
    parser.add_argument('--seed', type=int, default=0, help='random seed (default 0)')
    parser.add_argument('--train-logs', type=int, default=4, metavar='K',
                        help='number of training logs, sim_train_XX.txt (default 4)')
    parser.add_argument('--test-logs', type=int, default=1, metavar='M',
                        help='number of test logs, sim_test_XX.txt (default 1)')
    parser.add_argument('--duration', type=float, default=200.0, metavar='S',
                        help='approximate length of each log in seconds, including the 40-80 s '
                        'calibration phase (default 200, at least 100)')
    parser.add_argument('--route-repeats', type=int, default=1, metavar='R',
                        help='training logs per route, like the repetitions of a real trial, '
                        'and every test log one more repetition of a training route (default '
                        '1: every log on a route of its own)')


def run(args: argparse.Namespace) -> int:
    try:
        paths = simulate(args.out, args.seed, n_train=args.train_logs, n_test=args.test_logs,
                         duration_s=args.duration, route_repeats=args.route_repeats)
    except (ValueError, OSError) as exc:
        print(f'ipin-loc simulate: {exc}', file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    print(args.out / 'building.json')
    return 0
