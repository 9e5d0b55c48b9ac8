"""Ablation in the layout of the paper's Table 1 on the IPIN 2023 validation split: train on
repetitions 01-02 plus trials 51 and 52, validate on every repetition 03. Prints and writes a
Markdown table (classic baseline, deep PDR alone, WiFi alone, KF, KF + projection, CNN vs
BiLSTM, raw vs recurrence plots, step vs constant-speed pseudo labels) and one trajectory PNG
per validation log."""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

from ipin_loc_nodes.commands.errors import CommandError, UsageError, failure
from ipin_loc_nodes.offline.ablation import format_rows, rows_json, run_ablation
from ipin_loc_nodes.offline.training import TrainConfig, find_logs, load_logs, split_validation

REPO = Path(__file__).resolve().parents[5]
DEFAULT_DATA = REPO.parent / 'shared' / 'data' / 'ipin2023' / 'logfiles'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--data', default=str(DEFAULT_DATA), metavar='DIR',
                        help='folder of GetSensorData logs (default: ../shared/data/ipin2023/'
                        'logfiles next to the repository)')
    parser.add_argument('--val-pattern', default='repetition03', metavar='TEXT',
                        help='logs whose name contains TEXT are validation; the others train')
    parser.add_argument('--out', default='out/ablation', metavar='DIR',
                        help='where models, ablation.md, ablation.json and trajectories/ go')
    parser.add_argument('--epochs', type=int, default=30, help='max deep PDR epochs')
    parser.add_argument('--seed', type=int, default=0, help='training seed')


def run(args: argparse.Namespace) -> int:
    data = Path(args.data)
    if args.epochs < 1:
        raise UsageError(f'--epochs must be >= 1, got {args.epochs}')
    if not data.is_dir():
        raise CommandError('no such folder of logs', data)
    train_paths, val_paths = split_validation(find_logs([data]), args.val_pattern)
    if not train_paths or not val_paths:
        raise CommandError(f'need training logs and validation logs (names with '
                           f'{args.val_pattern!r})', data)
    try:
        train, val = load_logs(train_paths), load_logs(val_paths)
    except ValueError as exc:
        raise failure(exc) from None
    print(f'[ablate] {len(train)} training logs, {len(val)} validation logs '
          f'({sum(len(v.posi) - 1 for v in val)} scored landmarks)')
    started = time.perf_counter()
    rows, pngs = run_ablation(train, val, args.out,
                              TrainConfig(pdr_epochs=args.epochs, seed=args.seed))
    minutes = (time.perf_counter() - started) / 60
    table = format_rows(rows)
    machine = f'{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}'
    footer = (f'\nValidation: {len(val)} logs matching {args.val_pattern!r}; pooled IPIN metric '
              f'(15 m per floor). Made by `ipin-loc ablate --data {args.data}` in '
              f'{minutes:.1f} min on {machine}, {time.strftime("%Y-%m-%d")}.\n')
    out = Path(args.out)
    (out / 'ablation.md').write_text(table + '\n' + footer)
    (out / 'ablation.json').write_text(json.dumps(rows_json(rows), indent=2) + '\n')
    print(table)
    print(footer)
    print(f'trajectory PNGs: {pngs}/')
    return 0
