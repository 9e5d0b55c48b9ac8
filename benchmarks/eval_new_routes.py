"""New routes: the system on a route no training log walked, against its own dead reckoning.

For each validation trial X (01-05, 21-27) of ../shared/data/ipin2023/README.md's split: train
on the split's training logs (repetitions 01-02 and trials 51, 52) minus every log of trial X,
localise trial X's repetition 03 with its first landmark as the initial pose (as `ipin-loc
ablate` does), and score every stage (PDR alone, WiFi alone, KF, final output) with the IPIN
metric, per trial and pooled. The deep system is the default configuration (deep PDR + WiFi VAE
+ EKF with path constraint + projection); "Weinberg" is the same system with the Weinberg PDR
instead of the deep one (its PDR alone is the Weinberg PDR's); the classic one is the
ablation's Weinberg + kNN + KF + projection. All come from `offline.ablation.localizer` and
`offline.ablation.evaluate_logs`, the code paths of `ipin-loc ablate`. With several `--seeds`
a summary table gives the pooled p75 per seed and their mean.

One training per trial (~1 min alone): trained bundles are kept under --cache and reused while
their training logs and TrainConfig match. Prints the table and writes it into
benchmarks/RESULTS.md between the markers of its own section.

Usage: nice -n 10 .venv/bin/python benchmarks/eval_new_routes.py [--trials 01 21] [--seeds 0 1 2]
           [--cache out/new_routes] [--data DIR] [--no-results]
           [--fusion NAME=VALUE ...] [--novelty NAME=VALUE ...] [--projection NAME=VALUE ...]
The overrides change the deep system only (what each new-route setting buys), e.g.
`--fusion wifi_coverage_scale=0 path_release_m=0 wifi_same_floor_only=false --novelty
novelty_power=0 novelty_reject_ratio=0 --projection release_distance_m=null` is the system
without any of them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = Path(os.environ.get('IPIN_DATA', REPO.parent / 'shared' / 'data' / 'ipin2023'))
sys.path.insert(0, str(REPO / 'benchmarks'))
from results_file import RESULTS, machine, now_utc, write_section  # noqa: E402

TRIALS = ('01', '02', '03', '04', '05', '21', '22', '23', '24', '25', '26', '27')
STAGE_COLUMNS = (('pdr', 'PDR'), ('wifi', 'WiFi'), ('kf', 'KF'), ('projected', 'final'))
VAL_PATTERN = 'repetition03'


def trial_of(path: Path) -> str | None:
    m = re.search(r'Trial(\d+)_', path.name)
    return m.group(1) if m else None


def cached_bundle(cache: Path, trial: str, train_paths: list[Path], config,
                  progress) -> tuple[Path, bool]:
    """(the bundle trained without `trial`, whether it was trained now: it is unless the cache
    has one of the same training logs and TrainConfig)."""
    from ipin_loc_nodes.offline.training import load_logs, train_bundle

    out = cache / f'seed{config.seed}' / f'without_trial{trial}'
    manifest = out / 'manifest.json'
    wanted = {'logs': sorted(p.name for p in train_paths),
              'train_config': dataclasses.asdict(config)}
    if manifest.is_file():
        m = json.loads(manifest.read_text())
        have = {'logs': sorted(e['name'] for e in m.get('training_logs', [])),
                'train_config': m.get('train_config')}
        if have == wanted:
            progress(f'[new-routes] trial {trial}: cached model {out}')
            return out, False
    progress(f'[new-routes] trial {trial}: training on {len(train_paths)} logs -> {out}')
    train_bundle(load_logs(train_paths, progress), out, config, progress=lambda _m: None)
    return out, True


def parse_overrides(items: list[str]) -> dict:
    """['name=value', ...] -> {name: value}, values as JSON (true, 0, 1.5, null) or text."""
    out = {}
    for item in items:
        name, sep, value = item.partition('=')
        if not sep:
            raise SystemExit(f'eval_new_routes: expected NAME=VALUE, got {item!r}')
        try:
            out[name] = json.loads(value)
        except json.JSONDecodeError:
            out[name] = value
    return out


def evaluate_trial(model_dir: Path, log, overrides: dict | None = None) -> dict:
    """Stage errors of the deep and the classic system on one log, and the WiFi counters.
    overrides (deep system only, to measure what each setting buys): 'fusion' FusionConfig
    fields, 'novelty' NoveltyConfig fields, 'projection' PathProjector attributes."""
    from ipin_loc_nodes.core.wifi.novelty import NoveltyConfig
    from ipin_loc_nodes.data.model import Model
    from ipin_loc_nodes.offline.ablation import evaluate_logs, localizer

    overrides = overrides or {}
    model = Model.load(model_dir)
    deep = localizer(model, 'deep', 'vae')
    if overrides.get('fusion'):
        deep.fusion = dataclasses.replace(deep.fusion, **overrides['fusion'])
    if overrides.get('novelty'):
        locator = model.vae_locator(NoveltyConfig(**overrides['novelty']))
        deep.make_wifi = lambda: locator.locate
    if overrides.get('projection'):
        def projector():
            p = model.path_projector()
            for name, value in overrides['projection'].items():
                setattr(p, name, value)
            return p
        deep.make_projector = projector
    _, deep_errs, deep_res = evaluate_logs(deep, [log])
    classic = localizer(model, 'weinberg', 'knn', paths=False, bias=False)
    _, classic_errs, _ = evaluate_logs(classic, [log])
    _, weinberg_errs, _ = evaluate_logs(localizer(model, 'weinberg', 'vae'), [log])
    fixes = deep_res[0].wifi
    return {'deep': deep_errs[0], 'classic': classic_errs[0], 'weinberg': weinberg_errs[0],
            'wifi_scans': len(fixes), 'wifi_valid': int(sum(f.valid for f in fixes)),
            'wifi_novel_rejected': int(sum((not f.valid) and bool(np.isfinite(f.novelty))
                                           for f in fixes))}


def p75(errors) -> float:
    return float(np.percentile(errors, 75)) if len(errors) else float('nan')


def format_table(per_trial: dict[str, dict]) -> str:
    head = ['trial', 'n'] + [f'deep {c}' for _, c in STAGE_COLUMNS] + \
        ['Weinberg PDR', 'Weinberg final'] + \
        [f'classic {c}' for _, c in STAGE_COLUMNS] + ['WiFi fixes (rejected as novel)']
    lines = ['| ' + ' | '.join(head) + ' |', '| --- |' + ' ---: |' * (len(head) - 1)]

    def row(name, deep, weinberg, classic, fixes):
        n = len(deep['projected'])
        cells = [name, str(n)] + [f'{p75(deep[s]):.2f}' for s, _ in STAGE_COLUMNS] + \
            [f'{p75(weinberg["pdr"]):.2f}', f'{p75(weinberg["projected"]):.2f}'] + \
            [f'{p75(classic[s]):.2f}' for s, _ in STAGE_COLUMNS] + [fixes]
        return '| ' + ' | '.join(cells) + ' |'

    for trial, r in per_trial.items():
        lines.append(row(trial, r['deep'], r['weinberg'], r['classic'],
                         f"{r['wifi_valid']} of {r['wifi_scans']} ({r['wifi_novel_rejected']})"))
    pool = pooled_errors(per_trial)
    tot = [sum(r[k] for r in per_trial.values())
           for k in ('wifi_valid', 'wifi_scans', 'wifi_novel_rejected')]
    lines.append(row('**pooled**', pool['deep'], pool['weinberg'], pool['classic'],
                     f'{tot[0]} of {tot[1]} ({tot[2]})'))
    return '\n'.join(lines)


def pooled_errors(per_trial: dict[str, dict]) -> dict:
    return {k: {s: np.concatenate([r[k][s] for r in per_trial.values()]) for s, _ in STAGE_COLUMNS}
            for k in SYSTEMS}


SYSTEMS = ('deep', 'weinberg', 'classic')
SUMMARY = (('deep', 'pdr', 'deep PDR alone'), ('weinberg', 'pdr', 'Weinberg PDR alone'),
           ('deep', 'projected', 'full system, deep PDR'),
           ('weinberg', 'projected', 'full system, Weinberg PDR'),
           ('classic', 'projected', 'classic system'))


def summary_table(by_seed: dict[int, dict[str, dict]]) -> str:
    """Pooled p75 per seed and the mean, with the deep / Weinberg ratios."""
    seeds = list(by_seed)
    pools = {seed: pooled_errors(per_trial) for seed, per_trial in by_seed.items()}
    lines = ['| pooled p75 (m) | ' + ' | '.join(f'seed {s}' for s in seeds) + ' | mean |',
             '| --- |' + ' ---: |' * (len(seeds) + 1)]
    means = {}
    for system, stage, label in SUMMARY:
        vals = [p75(pools[s][system][stage]) for s in seeds]
        means[(system, stage)] = float(np.mean(vals))
        lines.append(f'| {label} | ' + ' | '.join(f'{v:.2f}' for v in vals)
                     + f' | {means[(system, stage)]:.2f} |')
    lines.append('| deep / Weinberg, PDR alone (target <= 0.85) | | '
                 + '| ' * (len(seeds) - 1)
                 + f'{means[("deep", "pdr")] / means[("weinberg", "pdr")]:.2f} |')
    lines.append('| deep / Weinberg, full system (target <= 1) | | '
                 + '| ' * (len(seeds) - 1)
                 + f'{means[("deep", "projected")] / means[("weinberg", "projected")]:.2f} |')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--data', type=Path, default=DEFAULT_DATA, help='ipin2023 data folder')
    ap.add_argument('--trials', nargs='+', default=list(TRIALS), metavar='NN')
    ap.add_argument('--seeds', '--seed', type=int, nargs='+', default=[0],
                    help='training seeds (one bundle per trial and seed)')
    ap.add_argument('--cache', type=Path, default=REPO / 'out' / 'new_routes',
                    help='trained bundles, one per left-out trial (out/new_routes)')
    ap.add_argument('--json', type=Path, help='also write the per-trial errors here')
    ap.add_argument('--no-results', action='store_true', help='do not touch RESULTS.md')
    ap.add_argument('--fusion', nargs='+', default=[], metavar='NAME=VALUE',
                    help='override FusionConfig fields of the deep system (e.g. '
                    'wifi_coverage_scale=0); implies --no-results')
    ap.add_argument('--novelty', nargs='+', default=[], metavar='NAME=VALUE',
                    help='override NoveltyConfig fields (e.g. novelty_power=0); implies '
                    '--no-results')
    ap.add_argument('--projection', nargs='+', default=[], metavar='NAME=VALUE',
                    help='override PathProjector attributes (e.g. release_distance_m=null); '
                    'implies --no-results')
    args = ap.parse_args(argv)
    overrides = {k: parse_overrides(getattr(args, k)) for k in ('fusion', 'novelty', 'projection')}
    if any(overrides.values()):
        args.no_results = True
        print(f'[new-routes] overrides of the deep system: {overrides}')

    from ipin_loc_nodes.offline.training import (
        TrainConfig,
        find_logs,
        load_logs,
        split_validation,
    )

    logs_dir = args.data / 'logfiles'
    if not logs_dir.is_dir():
        print(f'eval_new_routes: {logs_dir}: no such folder of logs', file=sys.stderr)
        return 2
    unknown = sorted(set(args.trials) - set(TRIALS))
    if unknown:
        print(f'eval_new_routes: unknown trials {unknown} (choose from {TRIALS})', file=sys.stderr)
        return 2
    started = time.perf_counter()
    train_paths, val_paths = split_validation(find_logs([logs_dir]), VAL_PATTERN)
    by_seed: dict[int, dict[str, dict]] = {}
    trained = 0
    for seed in args.seeds:
        config = TrainConfig(seed=seed)
        per_trial: dict[str, dict] = {}
        for trial in [t for t in TRIALS if t in args.trials]:
            val = [p for p in val_paths if trial_of(p) == trial]
            if len(val) != 1:
                print(f'eval_new_routes: trial {trial}: {len(val)} validation logs',
                      file=sys.stderr)
                return 2
            train = [p for p in train_paths if trial_of(p) != trial]
            model_dir, new = cached_bundle(args.cache, trial, train, config, print)
            trained += new
            per_trial[trial] = evaluate_trial(model_dir, load_logs(val, print)[0], overrides)
            r = per_trial[trial]
            print(f'[new-routes] seed {seed} trial {trial}: p75 deep PDR '
                  f'{p75(r["deep"]["pdr"]):.2f}, Weinberg PDR {p75(r["weinberg"]["pdr"]):.2f}, '
                  f'final deep {p75(r["deep"]["projected"]):.2f}, Weinberg '
                  f'{p75(r["weinberg"]["projected"]):.2f}, classic '
                  f'{p75(r["classic"]["projected"]):.2f} m', flush=True)
        by_seed[seed] = per_trial
    minutes = (time.perf_counter() - started) / 60
    seeds = ' '.join(map(str, args.seeds))
    subset = '' if set(per_trial) == set(TRIALS) else ' --trials ' + ' '.join(per_trial)
    tables = '\n\n'.join(f'Seed {seed}:\n\n{format_table(pt)}' for seed, pt in by_seed.items())
    section = (f'**New routes (trained without the trial).** '
               f"p75 (m) of the IPIN metric per stage: train on the validation split's training "
               f'logs minus every log of the trial, localise its repetition 03 from its first '
               f'landmark. Deep: the default system; Weinberg: the same with the Weinberg PDR; '
               f'classic: Weinberg + kNN + KF + projection. Seeds {seeds}, trials '
               f'{" ".join(per_trial)}'
               f'{"" if set(per_trial) == set(TRIALS) else " (a subset of the 12)"}. Command: '
               f'`nice -n 10 .venv/bin/python benchmarks/eval_new_routes.py --seeds {seeds}'
               f'{subset}` ({minutes:.1f} min, {trained} of the {len(per_trial) * len(by_seed)} '
               f'trainings included, the others from its cache) on {machine()}, {now_utc()}.'
               f'\n\n{summary_table(by_seed)}\n\n{tables}\n')
    print(section)
    if args.json:
        args.json.write_text(json.dumps(
            {seed: {t: {k: ({s: v.tolist() for s, v in r[k].items()} if isinstance(r[k], dict)
                            else r[k]) for k in r} for t, r in pt.items()}
             for seed, pt in by_seed.items()}, indent=1) + '\n')
    if not args.no_results:
        write_section('eval_new_routes', section, 'benchmarks/eval_new_routes.py')
        print(f'wrote {RESULTS.relative_to(REPO)}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
