"""Options that several commands share, defined once so that they have one name and one
meaning everywhere (old names stay as aliases)."""

from __future__ import annotations

import argparse

from ipin_loc_nodes.commands.errors import UsageError


def add_simulation_options(group, train_walks: int, test_walks: int, route_repeats: int,
                           old_names: bool = False) -> None:
    """--train-walks, --test-walks, --walk-duration, --route-repeats of `simulate` and `demo`;
    `simulate` also takes its first names --train-logs, --test-logs and --duration."""
    def names(new: str, old: str) -> tuple[str, ...]:
        return (new, old) if old_names else (new,)

    group.add_argument(*names('--train-walks', '--train-logs'), dest='train_walks', type=int,
                       default=train_walks, metavar='K',
                       help='simulated training walks, sim_train_XX.txt')
    group.add_argument(*names('--test-walks', '--test-logs'), dest='test_walks', type=int,
                       default=test_walks, metavar='M',
                       help='simulated test walks, sim_test_XX.txt')
    group.add_argument(*names('--walk-duration', '--duration'), dest='walk_duration',
                       type=float, default=200.0, metavar='S',
                       help='approximate length of each walk in seconds, the 40-80 s '
                       'calibration phase included (at least 100)')
    group.add_argument('--route-repeats', type=int, default=route_repeats, metavar='R',
                       help='training walks per route, like the repetitions of a real trial; '
                       'every test walk repeats a training route (1: every walk on a route of '
                       'its own)')


def positive(name: str, value: float | None) -> None:
    """A speed, a horizon, a fraction: refuse 0, negatives and NaN as a usage error."""
    if value is not None and not value > 0:
        raise UsageError(f'{name} must be > 0, got {value:g}')


def speed_options(parser: argparse.ArgumentParser, default_rate: float | None,
                  max_help: str) -> None:
    """--rate R | --max of `run`, `demo` and `evaal` (`play` has the player's own, the same)."""
    speed = parser.add_mutually_exclusive_group()
    speed.add_argument('--rate', type=float, default=default_rate, metavar='R',
                       help='replay speed, log seconds per wall second'
                       + ('' if default_rate else ' (default: --max)'))
    speed.add_argument('--max', action='store_true', help=max_help)


LAST_DOMAIN_ID = 101  # the last ROS_DOMAIN_ID whose DDS ports Linux allows


def domain_id(value: int | None) -> None:
    """--domain-id of `run`, `evaal` and `graph`: refuse one DDS cannot use (usage error)."""
    if value is not None and not 0 <= value <= LAST_DOMAIN_ID:
        raise UsageError(f'--domain-id must be in 0..{LAST_DOMAIN_ID}, got {value}')
