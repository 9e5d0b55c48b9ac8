"""The main job, end to end: simulate a small building (or take --data logs), train every model,
stream each test log through the ROS 2 graph with the MCAP player (`ipin-loc run`, not
--batch), and print the error of every stage plus a trajectory PNG per test log.

Simulated (the default): one building, --train-walks training walks in groups of
--route-repeats on one route each (like the repetitions of a real trial) and --test-walks test
walks that repeat those routes, as the IPIN 2023 repetition03 logs repeat repetitions 01 and 02.

With --data DIR (a folder of GetSensorData logs with landmarks, e.g. the IPIN 2023 logs, or the
dataset folder holding them in logfiles/) it trains on the validation split's training logs and
tests on the logs matching --val-pattern.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ipin_loc_nodes.commands.errors import CommandError, UsageError, failure
from ipin_loc_nodes.commands.options import add_simulation_options, positive, speed_options
from ipin_loc_nodes.data.estimates import read_est_csv
from ipin_loc_nodes.data.getsensordata import parse_logfile
from ipin_loc_nodes.data.landmarks import landmarks_of
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.offline.evaluation import pooled, stage_errors
from ipin_loc_nodes.offline.metrics import ErrorStats, estimate_at, ipin_errors
from ipin_loc_nodes.offline.pipeline import Localizer, run_batch
from ipin_loc_nodes.offline.plotting import plot_stages
from ipin_loc_nodes.offline.training import (
    TrainConfig,
    find_logs,
    load_logs,
    split_validation,
    train_bundle,
)
from ipin_loc_nodes.sim import simulate


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--data', metavar='DIR',
                        help='folder of real GetSensorData logs instead of the simulator')
    parser.add_argument('--val-pattern', default='repetition03', metavar='TEXT',
                        help='with --data: test logs are those whose name contains TEXT')
    parser.add_argument('--out', default='demo_out', metavar='DIR', help='work folder')
    parser.add_argument('--seed', type=int, default=0, help='simulator and training seed')
    parser.add_argument('--epochs', type=int, default=30, help='max deep PDR epochs')
    speed_options(parser, None, 'replay as fast as the graph takes it')
    parser.add_argument('--max-test-logs', type=int, default=None, metavar='N',
                        help='stream at most N test logs (default: all)')
    parser.add_argument('--markdown', type=Path, metavar='FILE',
                        help='also write the table of results as Markdown '
                        '(benchmarks/eval_demo.py copies it into benchmarks/RESULTS.md)')
    sim = parser.add_argument_group('simulated data (without --data)')
    add_simulation_options(sim, train_walks=16, test_walks=3, route_repeats=4)


def _step(n: int, total: int, text: str) -> None:
    print(f'\n=== [{n}/{total}] {text}', flush=True)


def run(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    positive('--rate', args.rate)
    if args.epochs < 1:
        raise UsageError(f'--epochs must be >= 1, got {args.epochs}')
    out = Path(args.out)  # created by the first step that writes into it, once args are good
    total = 5
    if args.data:
        data = Path(args.data)
        if not data.is_dir():
            raise CommandError('no such folder of logs', data)
        if not any(data.glob('*.txt')) and (data / 'logfiles').is_dir():
            data = data / 'logfiles'  # the dataset folder of ../shared/data/ipin2023/README.md
        train_paths, test_paths = split_validation(find_logs([data]), args.val_pattern)
        if not train_paths or not test_paths:
            raise CommandError(f'need training logs and test logs (names with '
                               f'{args.val_pattern!r})', data)
        _step(1, total, f'logs from {data}')
    else:
        _step(1, total, f'simulating a building and {args.train_walks + args.test_walks} walks '
              f'(seed {args.seed})')
        try:
            paths = simulate(out / 'sim', seed=args.seed, n_train=args.train_walks,
                             n_test=args.test_walks, duration_s=args.walk_duration,
                             route_repeats=args.route_repeats)
        except ValueError as exc:  # checked before anything is written
            raise UsageError(str(exc)) from None
        train_paths = [p for p in paths if 'train' in p.name]
        test_paths = [p for p in paths if 'test' in p.name]
        if not train_paths or not test_paths:
            raise UsageError('need at least one training walk and one test walk')
    if args.max_test_logs:
        test_paths = test_paths[:args.max_test_logs]
    print(f'{len(train_paths)} training logs, {len(test_paths)} test logs')

    _step(2, total, 'training deep PDR, WiFi VAE, baselines and projection paths')
    model = out / 'model'
    # The default PDR of the bundle: on real logs the one chosen on the validation split
    # (TrainConfig.default_pdr); on the simulator's walks the network is the better one
    # (CHANGELOG.md, 2026-12-17, Demo).
    default_pdr = TrainConfig.default_pdr if args.data else 'deep'
    try:
        logs = load_logs(train_paths)
    except ValueError as exc:
        raise failure(exc) from None
    train_bundle(logs, model,
                 TrainConfig(pdr_epochs=args.epochs, seed=args.seed, default_pdr=default_pdr))

    _step(3, total, 'streaming each test log through the ROS 2 graph (ipin-loc run)')
    est_dir = out / 'est'
    est_dir.mkdir(exist_ok=True)
    speed = ['--rate', str(args.rate)] if args.rate else ['--max']
    for i, p in enumerate(test_paths, 1):
        print(f'--- log {i}/{len(test_paths)}: {p.name}', flush=True)
        cmd = [sys.executable, '-m', 'ipin_loc_nodes.cli', 'run', '--model', str(model),
               '--log', str(p), '--out', str(est_dir / f'{p.stem}.csv'), '--quiet', *speed]
        if subprocess.call(cmd) != 0:
            raise CommandError('the streaming run failed', p)

    _step(4, total, 'scoring every stage (batch replay of the same core objects)')
    bundle = Model.load(model)
    loc = Localizer.from_model(bundle)
    per_log, max_diff = [], 0.0
    png_dir = out / 'trajectories'
    for p in test_paths:
        full = parse_logfile(p)
        res = run_batch(loc, full.without_landmarks())
        errs = stage_errors(res, full, loc.frame)
        est = read_est_csv(est_dir / f'{p.stem}.csv')
        lm = landmarks_of(full, loc.frame)
        xy, floor = estimate_at(lm.t[1:], est.t, est.xy, est.floor)
        errs['graph'] = ipin_errors(xy, floor, lm.xy[1:], lm.floor[1:])
        n = min(len(est), len(res.estimates))
        diff = np.hypot(est.x[:n] - res.estimates.x[:n], est.y[:n] - res.estimates.y[:n])
        max_diff = max(max_diff, float(diff.max()) if n else 0.0)
        if len(est) != len(res.estimates):
            print(f'  {p.name}: graph wrote {len(est)} rows, batch {len(res.estimates)}')
        per_log.append(errs)
        plot_stages(png_dir / f'{p.stem}.png', p.stem, full, res, errs, loc.frame)

    _step(5, total, 'results')
    stats = pooled(per_log)
    stats['graph'] = ErrorStats.of(np.concatenate([d['graph'] for d in per_log]))
    pdr_name = 'deep PDR' if bundle.default_pdr == 'deep' else 'Weinberg PDR'
    names = {'pdr': f'{pdr_name} alone', 'wifi': 'WiFi VAE alone', 'kf': 'Kalman fusion',
             'projected': 'KF + projection (batch)', 'graph': 'ROS 2 graph output (EST.csv)'}
    rows = [(label, stats[key]) for key, label in names.items() if stats.get(key) is not None]
    print(f'{"stage":32s} {"n":>4s} {"mean":>7s} {"median":>7s} {"p75":>7s} {"p90":>7s}')
    for label, st in rows:
        print(f'{label:32s} {st.n:4d} {st.mean:7.2f} {st.median:7.2f} {st.p75:7.2f} '
              f'{st.p90:7.2f}')
    same = f'streaming vs batch: max position difference {max_diff:.2e} m over all rows'
    print(f'\n{same}')
    if args.markdown:
        lines = ['| stage | n | mean (m) | median (m) | p75 (m) | p90 (m) |',
                 '| --- | ---: | ---: | ---: | ---: | ---: |']
        lines += [f'| {label} | {st.n} | {st.mean:.2f} | {st.median:.2f} | {st.p75:.2f} | '
                  f'{st.p90:.2f} |' for label, st in rows]
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text('\n'.join(lines) + f'\n\n{same}.\n')
    print(f'estimates: {est_dir}/   trajectory PNGs: {png_dir}/')
    print(f'demo finished in {time.perf_counter() - started:.0f} s')
    return 0
