"""What the heading work of issue 9 buys on the validation split, per training seed: the deep
and the Weinberg PDR with the AHRS or the gyro heading, with and without the heading map,
alone and inside the full system (WiFi VAE, heading-bias EKF, path constraint, projection).

A lighter companion of `ipin-loc ablate` (one training per seed, no PDR variants): train on
repetitions 01/02 + trials 51/52 with the default TrainConfig, validate on every
*_repetition03.txt, pooled IPIN metric (p75, and mean in brackets).

    .venv/bin/python benchmarks/eval_heading.py --seeds 0 1 2 [--model-dir out/eval_heading]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / 'shared' / 'data' / 'ipin2023' / 'logfiles'

# (row name, PDR kind, heading source ('model': the trained default), heading map on)
ROWS = (
    ('deep, gyro heading + heading map (default)', 'deep', 'model', True),
    ('deep, gyro heading, no heading map', 'deep', 'model', False),
    ('deep, AHRS heading, no heading map (before)', 'deep', 'ahrs', False),
    ('Weinberg, gyro heading + heading map', 'weinberg', 'model', True),
    ('Weinberg, AHRS heading, no heading map (before)', 'weinberg', 'ahrs', False),
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--data', type=Path, default=DEFAULT_DATA, help='folder of the logs')
    parser.add_argument('--seeds', type=int, nargs='+', default=[0])
    parser.add_argument('--model-dir', type=Path, default=REPO / 'out' / 'eval_heading',
                        help='bundles go to DIR/seed<N> (an existing one is reused)')
    parser.add_argument('--json', type=Path, help='write the results here')
    args = parser.parse_args(argv)

    from ipin_loc_nodes.core.pdr.heading import HeadingConfig
    from ipin_loc_nodes.data.model import Model
    from ipin_loc_nodes.offline.ablation import evaluate_logs
    from ipin_loc_nodes.offline.pipeline import Localizer
    from ipin_loc_nodes.offline.training import (
        TrainConfig,
        find_logs,
        load_logs,
        split_validation,
        train_bundle,
    )

    train_paths, val_paths = split_validation(find_logs([args.data]), 'repetition03')
    quiet = lambda _m: None  # noqa: E731
    val = load_logs(val_paths, quiet)
    train = None
    results = {}
    for seed in args.seeds:
        out = args.model_dir / f'seed{seed}'
        if not (out / 'manifest.json').exists():
            train = train or load_logs(train_paths, quiet)
            started = time.perf_counter()
            train_bundle(train, out, TrainConfig(seed=seed),
                         progress=lambda m: print(m, flush=True) if 'WARNING' in m else None)
            print(f'[seed {seed}] trained in {time.perf_counter() - started:.0f} s', flush=True)
        model = Model.load(out)
        for name, pdr, source, heading_map in ROWS:
            heading = HeadingConfig('ahrs') if source == 'ahrs' else None
            loc = Localizer.from_model(model, pdr, 'vae', heading=heading)
            if not heading_map:
                loc.fusion = dataclasses.replace(loc.fusion, heading_map_weight=0.0)
            stats, _, _ = evaluate_logs(loc, val)
            row = {k: {'p75': round(stats[k].p75, 2), 'mean': round(stats[k].mean, 2)}
                   for k in ('pdr', 'kf', 'projected')}
            results.setdefault(name, {})[seed] = row
            print(f'[seed {seed}] {name}: PDR alone {row["pdr"]["p75"]:.2f} '
                  f'({row["pdr"]["mean"]:.2f}), KF {row["kf"]["p75"]:.2f}, full system '
                  f'{row["projected"]["p75"]:.2f} ({row["projected"]["mean"]:.2f})', flush=True)
    print('\n| configuration | stage | ' + ' | '.join(f'seed {s}' for s in args.seeds)
          + ' | mean |')
    print('| --- | --- |' + ' ---: |' * (len(args.seeds) + 1))
    for name, by_seed in results.items():
        for stage, label in (('pdr', 'PDR alone'), ('projected', 'full system')):
            vals = [by_seed[s][stage]['p75'] for s in args.seeds]
            print(f'| {name} | {label} | ' + ' | '.join(f'{v:.2f}' for v in vals)
                  + f' | {sum(vals) / len(vals):.2f} |')
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
