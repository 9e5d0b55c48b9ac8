#!/usr/bin/env python3
"""`ipin-loc evaal` against the local test server: speed, slack, and accuracy against batch.

Rows for benchmarks/RESULTS.md (`evaal_rows`, called by run_benchmarks.py): the online
real-time factor at --max (log seconds of the trial over the wall seconds from its first call
to its 405) on the largest log, and the slack margin at --rate 1 (the least remaining slack the
client saw, of S = 15 s, V = 3) over the first RATE1_S seconds of a log.
`--accuracy`: every validation log (`*_repetition03`) served by the test server, online at
--max and offline, against `run --batch` on the same logs and model, whole and on the served
lines only (from the first landmark on, as the server serves them): pooled IPIN errors.

    benchmarks/bench_evaal.py --model MODEL [--data LOGDIR] [--accuracy] [--out DIR]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from results_file import provenance, write_section

from ipin_loc_nodes.data.estimates import read_est_csv, write_est_csv
from ipin_loc_nodes.data.getsensordata import parse_logfile
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.evaal.protocol import line_timestamp, parse_position
from ipin_loc_nodes.evaal.server import EvaalServer, TrialConfig, trial_from_log
from ipin_loc_nodes.evaal.session import run_evaal
from ipin_loc_nodes.offline.evaluation import score_log
from ipin_loc_nodes.offline.pipeline import Localizer, run_batch

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / 'shared' / 'data' / 'ipin2023' / 'logfiles'
RATE1_S = 30.0


def say(msg: str) -> None:
    print(f'[bench_evaal] {msg}', flush=True)


def evaal_once(server: EvaalServer, trial: str, model_dir: Path, model: Model, out: Path,
               rate: float | None = None, offline: bool = False):
    args = SimpleNamespace(server=server.base_url, trial=trial, model=str(model_dir),
                           rate=rate, horizon=0.5, offline=offline, out=out, record=None,
                           quiet=True, domain_id=None)
    return run_evaal(args, model)


def first_seconds(trial: TrialConfig, seconds: float) -> TrialConfig:
    t0 = line_timestamp(trial.lines[0])
    lines = [ln for ln in trial.lines if (line_timestamp(ln) or t0) < t0 + seconds]
    return TrialConfig(f'{trial.name}_first{seconds:g}s', lines, trial.inipos, V=trial.V,
                       S=trial.S, reloadable=trial.reloadable)


def evaal_rows(model_dir: Path, logs: list[Path], workdir: Path) -> list[tuple[str, ...]]:
    """RESULTS.md rows: online real-time factor at --max, slack margin at --rate 1."""
    model = Model.load(model_dir)
    largest = max(logs, key=lambda p: p.stat().st_size)
    trial = trial_from_log(largest, V=3, S=15)
    short = first_seconds(trial, RATE1_S)
    server = EvaalServer([trial, short]).serve_in_thread()
    try:
        fast = evaal_once(server, trial.name, model_dir, model, workdir / 'evaal_max.csv')
        paced = evaal_once(server, short.name, model_dir, model, workdir / 'evaal_rate1.csv',
                           rate=1.0)
    finally:
        server.close()
    how = 'benchmarks/bench_evaal.py (test server on localhost, V = 3, S = 15 s)'
    return [
        ('EvaalAPI online real-time factor at --max', f'{fast.real_time_factor:.1f}x '
         f'({fast.log_s:.0f} s of log in {fast.wall_s:.1f} s, {len(fast.estimates)} '
         f'estimates, {fast.late} late)', '> 1x (V = 3 allows 1/3x)', how),
        ('EvaalAPI slack margin at --rate 1', f'{paced.min_slack_s:.2f} s of S = 15 s left '
         f'(worst call; {paced.log_s:.0f} s of log in {paced.wall_s:.1f} s)', '> 0 s', how),
    ]


def pooled(logs: list[Path], ests: list[Path]) -> dict[str, float]:
    errors = np.concatenate([score_log(parse_logfile(log), read_est_csv(est)).errors
                             for log, est in zip(logs, ests)])
    return {'n': len(errors), 'mean': float(np.mean(errors)),
            'median': float(np.median(errors)), 'p75': float(np.percentile(errors, 75)),
            'p90': float(np.percentile(errors, 90))}


def served_lines_log(trial: TrialConfig, path: Path) -> Path:
    """What the server serves of a trial, as a logfile for `run --batch`: its lines, the
    initial position as a POSI line at the first line's stamp."""
    pos = parse_position(trial.inipos)
    t0 = next(t for line in trial.lines if (t := line_timestamp(line)) is not None)
    posi = f'POSI;{t0!r};1;{pos.lat!r};{pos.lon!r};{pos.floor};0'
    path.write_text('\n'.join([posi, *trial.lines]) + '\n')
    return path


def accuracy(model_dir: Path, logs: list[Path], out: Path) -> dict[str, dict[str, float]]:
    model = Model.load(model_dir)
    trials = [trial_from_log(log, V=3, S=3600) for log in logs]
    offline = [trial_from_log(log, name=f'{log.stem}_offline', V=0, S=3600, offline=True)
               for log in logs]
    server = EvaalServer([*trials, *offline]).serve_in_thread()
    files: dict[str, list[Path]] = {'batch': [], 'batch, served lines': [],
                                    'online --max': [], 'offline': []}
    try:
        for log, trial in zip(logs, trials):
            t = time.monotonic()
            batch = out / f'{log.stem}.batch.csv'
            write_est_csv(batch, run_batch(Localizer.from_model(model),
                                           parse_logfile(log)).estimates)
            served = out / f'{log.stem}.served.csv'
            text = served_lines_log(trial, out / f'{log.stem}.served.txt')
            write_est_csv(served, run_batch(Localizer.from_model(model),
                                            parse_logfile(text)).estimates)
            files['batch, served lines'].append(served)
            online = out / f'{log.stem}.online.csv'
            result = evaal_once(server, log.stem, model_dir, model, online)
            off = out / f'{log.stem}.offline.csv'
            evaal_once(server, f'{log.stem}_offline', model_dir, model, off, offline=True)
            files['batch'].append(batch)
            files['online --max'].append(online)
            files['offline'].append(off)
            say(f'{log.stem}: {result.summary()} ({time.monotonic() - t:.0f} s)')
    finally:
        server.close()
    return {mode: pooled(logs, ests) for mode, ests in files.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--model', type=Path, required=True)
    parser.add_argument('--data', type=Path, default=DEFAULT_DATA)
    parser.add_argument('--accuracy', action='store_true')
    parser.add_argument('--out', type=Path, default=Path('out/bench_evaal'))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    logs = sorted(args.data.glob('*_repetition03*.txt'))
    if not logs:
        print(f'no *_repetition03 logs in {args.data}', file=sys.stderr)
        return 1
    if args.accuracy:
        started = time.perf_counter()
        table = accuracy(args.model, logs, args.out)
        lines = ['| mode | n | mean (m) | median (m) | p75 (m) | p90 (m) |',
                 '| --- | ---: | ---: | ---: | ---: | ---: |']
        lines += [f"| {mode} | {s['n']} | {s['mean']:.2f} | {s['median']:.2f} | "
                  f"{s['p75']:.2f} | {s['p90']:.2f} |" for mode, s in table.items()]
        print('\n'.join(lines))
        config = (f'each of the {len(logs)} *_repetition03 logs served by the local test server '
                  '(online at --max, offline) against `run --batch` on the whole log and on '
                  'the served lines only; model MODEL trained with `ipin-loc train --exclude '
                  'repetition03`; pooled IPIN metric')
        write_section('evaal_accuracy', provenance(
            'benchmarks/bench_evaal.py --model MODEL --accuracy', config,
            (time.perf_counter() - started) / 60) + '\n\n' + '\n'.join(lines) + '\n',
            'benchmarks/bench_evaal.py --accuracy')
        return 0
    for row in evaal_rows(args.model, logs, args.out):
        print(' | '.join(row))
    return 0


if __name__ == '__main__':
    sys.exit(main())
