"""Write synthetic GetSensorData logs of a made-up multi-floor building (train and test walks on
the same corridor graph, optionally repeating routes) plus building.json; one seed gives
byte-identical files."""

from __future__ import annotations

import argparse
from pathlib import Path

from ipin_loc_nodes.commands.errors import UsageError, failure
from ipin_loc_nodes.commands.options import add_simulation_options
from ipin_loc_nodes.sim import simulate


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--out', required=True, type=Path, metavar='DIR',
                        help='output folder (created; sim_*.txt and building.json overwritten)')
    parser.add_argument('--seed', type=int, default=0, help='random seed')
    add_simulation_options(parser, train_walks=4, test_walks=1, route_repeats=1,
                           old_names=True)


def run(args: argparse.Namespace) -> int:
    try:
        paths = simulate(args.out, args.seed, n_train=args.train_walks, n_test=args.test_walks,
                         duration_s=args.walk_duration, route_repeats=args.route_repeats)
    except ValueError as exc:  # checked before anything is written
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise failure(exc) from None
    for path in paths:
        print(path)
    print(args.out / 'building.json')
    return 0
