"""Train the deep PDR, the WiFi VAE, the classic baselines and the projection paths on
GetSensorData logs with landmarks, and write a model bundle (manifest.json + weights)."""

from __future__ import annotations

import argparse

from ipin_loc_nodes.commands.errors import CommandError, UsageError, failure
from ipin_loc_nodes.offline.training import TrainConfig, find_logs, load_logs, train_bundle


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--logs', nargs='+', required=True, metavar='DIR',
                        help='folders of GetSensorData logs (every *.txt) or single logs')
    parser.add_argument('--out', required=True, metavar='MODEL_DIR', help='bundle to write')
    parser.add_argument('--pdr', choices=('cnn', 'lstm'), default='lstm',
                        help='deep PDR network: CNN or bidirectional LSTM (lstm: the better one '
                        'on the validation split)')
    parser.add_argument('--input', choices=('raw', 'rp'), default='raw',
                        help='PDR input: raw window or recurrence plots')
    parser.add_argument('--labels', choices=('segments', 'steps', 'constant'),
                        default='segments',
                        help='deep PDR supervision: segments (the displacements summed over '
                        "each landmark-to-landmark segment must equal it), or the paper's "
                        'per-window pseudo labels: speed following detected steps, or constant '
                        'speed')
    parser.add_argument('--labelled-fraction', type=float, default=0.15, metavar='F',
                        help='fraction of WiFi scans whose position the VAE may use')
    parser.add_argument('--seed', type=int, default=0, help='random seed')
    parser.add_argument('--epochs', type=int, default=30, help='max deep PDR epochs')
    parser.add_argument('--pdr-members', type=int, default=1, metavar='N',
                        help='deep PDR ensemble: N networks (seeds seed + 1000 i, each with '
                        'its own early-stopping logs) whose predictions are averaged')
    parser.add_argument('--heading', choices=('gyro', 'ahrs'), default='gyro',
                        help="both PDRs' phone heading: the gyroscope yaw blended toward the "
                        'AHRS yaw (gyro), or the AHRS yaw alone (ahrs)')
    parser.add_argument('--default-pdr', choices=('deep', 'weinberg'), default='deep',
                        help='the PDR the graph and run --batch use (deep: the better one inside '
                        'the full system on the validation split; Weinberg stays in the bundle: '
                        "deep_pdr's parameter pdr:=weinberg)")
    parser.add_argument('--exclude', nargs='*', default=[], metavar='PATTERN',
                        help='leave out logs whose file name contains PATTERN '
                        '(e.g. repetition03 for the validation split)')


def run(args: argparse.Namespace) -> int:
    if not 0.0 < args.labelled_fraction <= 1.0:
        raise UsageError(f'--labelled-fraction must be in (0, 1], got {args.labelled_fraction}')
    if args.pdr_members < 1:
        raise UsageError(f'--pdr-members must be >= 1, got {args.pdr_members}')
    if args.epochs < 1:
        raise UsageError(f'--epochs must be >= 1, got {args.epochs}')
    try:
        paths = [p for p in find_logs(args.logs)
                 if not any(pat in p.name for pat in args.exclude)]
    except FileNotFoundError as exc:
        raise failure(exc) from None
    if not paths:
        raise CommandError('no logfile left to train on (after --exclude)', ' '.join(args.logs))
    try:
        logs = load_logs(paths)
    except ValueError as exc:
        raise failure(exc) from None
    config = TrainConfig(pdr_arch='bilstm' if args.pdr == 'lstm' else 'cnn',
                         pdr_input=args.input, pdr_labels=args.labels, pdr_epochs=args.epochs,
                         labelled_fraction=args.labelled_fraction, seed=args.seed,
                         pdr_members=args.pdr_members, heading_source=args.heading,
                         default_pdr=args.default_pdr)
    train_bundle(logs, args.out, config)
    return 0
