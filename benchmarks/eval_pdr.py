"""What each PDR controls, per seed, on the validation split: distance, heading, the full system.

Train on repetitions 01/02 + trials 51/52 (one bundle per seed, `ipin-loc train`'s
`train_bundle`), validate on every *_repetition03.txt, each log localised from its first
landmark only. For the Weinberg PDR and the deep PDR of the same bundle:

- segment distance error: median over the validation logs' landmark segments (consecutive
  landmarks on one floor, at least 1 m apart) of |travelled - true| / true, travelled being the
  distance between the PDR track's positions at the two landmark times (the integrated track,
  linearly interpolated between window ends, timed by the PDR's own step latency);
- PDR alone, oracle heading: each PDR step's length laid along the true bearing of the segment
  it falls in, integrated from the first landmark, p75 of the IPIN error at the landmarks: what
  the PDR's distance alone gives;
- PDR alone, tracked heading: the PDR's own track from the first landmark (the system's
  `pdr` stage), p75;
- full system: the final output (Kalman fusion with the WiFi VAE, heading map, path
  constraint, projection), p75, and the share of landmarks inside the output's 1-sigma and
  2-sigma covariance ellipses (39.3 % and 86.5 % for a calibrated 2-D Gaussian).

Each figure has a 95 % bootstrap interval over the validation logs (logs resampled with
replacement, the same draws for every seed and PDR, so the mean over seeds and the deep /
Weinberg ratios get intervals too).

    .venv/bin/python benchmarks/eval_pdr.py --seeds 0 1 2 [--model-dir out/eval_pdr]
        [--config pdr_labels=steps ...] [--markdown F] [--json F]
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_file import provenance, write_section  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / 'shared' / 'data' / 'ipin2023' / 'logfiles'
PDRS = ('weinberg', 'deep')
METRICS = (  # (key, label, unit, better)
    ('segment_distance_error', 'segment distance error (median)', '%', 'lower'),
    ('pdr_oracle_heading_p75', 'PDR alone, oracle heading (p75)', 'm', 'lower'),
    ('pdr_tracked_heading_p75', 'PDR alone, tracked heading (p75)', 'm', 'lower'),
    ('full_p75', 'full system (p75)', 'm', 'lower'),
    ('full_inside_1sigma', 'full system inside 1-sigma', '%', 'near 39.3'),
    ('full_inside_2sigma', 'full system inside 2-sigma', '%', 'near 86.5'),
)
TARGETS = {'segment_distance_error': 0.7, 'pdr_tracked_heading_p75': 0.85, 'full_p75': 0.9}
MIN_SEGMENT_M = 1.0


# --- per-log measurements -------------------------------------------------------------------

def track_at(times: np.ndarray, t: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """The track (t, xy) linearly interpolated at `times` (held at its ends)."""
    return np.column_stack([np.interp(times, t, xy[:, 0]), np.interp(times, t, xy[:, 1])])


def segment_distance_errors(odom_t: np.ndarray, odom_xy: np.ndarray, latency_s: float,
                            lm) -> np.ndarray:
    """|travelled - true| / true of each landmark segment on one floor, >= MIN_SEGMENT_M long;
    the track is timed back by the PDR's step latency."""
    if len(odom_t) < 2:
        return np.empty(0)
    pos = track_at(lm.t, odom_t - latency_s, odom_xy)
    true = np.linalg.norm(np.diff(lm.xy, axis=0), axis=1)
    travelled = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    keep = (true >= MIN_SEGMENT_M) & (lm.floor[:-1] == lm.floor[1:])
    return np.abs(travelled[keep] - true[keep]) / true[keep]


def oracle_heading_errors(odom_t: np.ndarray, odom_xy: np.ndarray, latency_s: float, stride_s,
                          lm) -> np.ndarray:
    """IPIN errors (no floor term) at landmarks 2.. of a track that takes each PDR step's
    length along the true bearing of the segment its stride falls in."""
    from ipin_loc_nodes.offline.metrics import estimate_at

    steps = np.linalg.norm(np.diff(odom_xy, axis=0), axis=1)
    t_step = odom_t[1:]
    mid = t_step - latency_s - stride_s / 2
    seg = np.clip(np.searchsorted(lm.t, mid, side='right') - 1, 0, len(lm) - 2)
    d = np.diff(lm.xy, axis=0)[seg]
    bearing = np.arctan2(d[:, 1], d[:, 0])
    after = mid >= lm.t[0]
    move = np.where(after, steps, 0.0)[:, None] * np.column_stack([np.cos(bearing),
                                                                  np.sin(bearing)])
    xy = lm.xy[0] + np.cumsum(move, axis=0)
    est_t = np.concatenate([[lm.t[0]], t_step])
    est_xy = np.vstack([lm.xy[:1], xy])
    at, _ = estimate_at(lm.t[1:], est_t, est_xy, np.zeros(len(est_t), int))
    return np.linalg.norm(at - lm.xy[1:], axis=1)


def coverage(res, lm) -> tuple[np.ndarray, np.ndarray]:
    """Squared Mahalanobis distance of the final output's error at landmarks 2.. under its
    covariance (inf where the floor is wrong), and whether each landmark is scored."""
    from ipin_loc_nodes.offline.metrics import estimate_at

    est = res.estimates
    cov = np.array([p.cov for p in res.fused])
    if len(est) == 0 or len(cov) != len(est):
        return np.full(len(lm) - 1, np.inf), np.ones(len(lm) - 1, bool)
    idx_xy, floor = estimate_at(lm.t[1:], est.t, np.column_stack([est.xy,
                                                                   np.arange(len(est))]),
                                est.floor)
    out = []
    for (x, y, i), f, gt, gf in zip(idx_xy, floor, lm.xy[1:], lm.floor[1:]):
        if f != gf:
            out.append(math.inf)
            continue
        e = np.array([x, y]) - gt
        c = cov[int(i)] + 1e-9 * np.eye(2)
        out.append(float(e @ np.linalg.solve(c, e)))
    return np.array(out), np.ones(len(out), bool)


def measure_log(model, kind: str, log, frame) -> dict:
    """Every measurement of one PDR of `model` on one validation log."""
    from ipin_loc_nodes.data.landmarks import landmarks_of
    from ipin_loc_nodes.offline.ablation import evaluate_logs
    from ipin_loc_nodes.offline.pipeline import Localizer

    loc = Localizer.from_model(model, kind, 'vae')
    _, per_log, results = evaluate_logs(loc, [log])
    res, errs = results[0], per_log[0]
    lm = landmarks_of(log, frame)
    odom_t = np.array([p.t for p in res.odom])
    odom_xy = np.array([[p.x, p.y] for p in res.odom]).reshape(-1, 2)
    latency = step_latency(model, kind)
    d2, _ = coverage(res, lm)
    return {'segment': segment_distance_errors(odom_t, odom_xy, latency, lm),
            'oracle': oracle_heading_errors(odom_t, odom_xy, latency, model.window.stride_s, lm),
            'tracked': errs['pdr'], 'full': errs['projected'], 'd2': d2}


def step_latency(model, kind: str) -> float:
    """How late a PDR's step is stamped after the stride it measures (s): Weinberg, and deep
    models that correct Weinberg's length, count the steps whose peaks lie `lag_s` before the
    window end."""
    if kind == 'weinberg':
        return model.weinberg_config().lag_s
    meta = model._shared_deep_pdr.meta
    if meta.get('output') == 'gain':
        return float(meta['step_model'].get('lag_s', 0.25))
    return 0.0


# --- statistics -----------------------------------------------------------------------------

def statistic(key: str, logs: list[dict]) -> float:
    if key == 'segment_distance_error':
        v = np.concatenate([d['segment'] for d in logs])
        return float(np.median(v)) if len(v) else math.nan
    if key.endswith('_p75'):
        name = {'pdr_oracle_heading_p75': 'oracle', 'pdr_tracked_heading_p75': 'tracked',
                'full_p75': 'full'}[key]
        return float(np.percentile(np.concatenate([d[name] for d in logs]), 75))
    d2 = np.concatenate([d['d2'] for d in logs])
    return float(np.mean(d2 <= (1.0 if key == 'full_inside_1sigma' else 4.0)))


def bootstrap_draws(n_logs: int, n: int, seed: int = 12345) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, n_logs, size=(n, n_logs))


def summarise(per_seed: dict, seeds: list[int], draws: np.ndarray) -> dict:
    """{pdr: {metric: {'seeds': [...], 'mean': m, 'ci': (lo, hi)}}} and the deep / Weinberg
    ratio of the seed means with its interval."""
    out: dict = {}
    boot: dict = {}
    for kind in PDRS:
        out[kind] = {}
        for key, *_ in METRICS:
            vals = [statistic(key, per_seed[s][kind]) for s in seeds]
            reps = np.array([np.mean([statistic(key, [per_seed[s][kind][i] for i in draw])
                                      for s in seeds]) for draw in draws])
            boot[(kind, key)] = reps
            out[kind][key] = {'seeds': vals, 'mean': float(np.mean(vals)),
                              'ci': (float(np.percentile(reps, 2.5)),
                                     float(np.percentile(reps, 97.5)))}
    out['ratio'] = {}
    for key, *_ in METRICS:
        ratio = out['deep'][key]['mean'] / out['weinberg'][key]['mean']
        reps = boot[('deep', key)] / boot[('weinberg', key)]
        out['ratio'][key] = {'mean': ratio, 'ci': (float(np.percentile(reps, 2.5)),
                                                   float(np.percentile(reps, 97.5))),
                             'target': TARGETS.get(key)}
    out['ratio']['full_p75_no_seed_worse'] = all(
        d <= w for d, w in zip(out['deep']['full_p75']['seeds'],
                               out['weinberg']['full_p75']['seeds']))
    return out


def fmt(v: float, unit: str) -> str:
    return f'{100 * v:.1f}' if unit == '%' else f'{v:.2f}'


def markdown(summary: dict, seeds: list[int], header: str) -> str:
    lines = [header, '',
             '| PDR | measure | ' + ' | '.join(f'seed {s}' for s in seeds)
             + ' | mean [95 % CI] |',
             '| --- | --- |' + ' ---: |' * (len(seeds) + 1)]
    for kind, label in (('weinberg', 'Weinberg'), ('deep', 'deep')):
        for key, text, unit, _ in METRICS:
            r = summary[kind][key]
            lines.append(f'| {label} | {text} ({unit}) | '
                         + ' | '.join(fmt(v, unit) for v in r['seeds'])
                         + f' | {fmt(r["mean"], unit)} [{fmt(r["ci"][0], unit)}, '
                         f'{fmt(r["ci"][1], unit)}] |')
    lines += ['', '| deep / Weinberg (mean of seeds) | ratio [95 % CI] | target | met |',
              '| --- | ---: | ---: | --- |']
    for key, text, _unit, _ in METRICS:
        r = summary['ratio'][key]
        target = r['target']
        met = '' if target is None else ('yes' if r['mean'] <= target else 'no')
        lines.append(f'| {text} | {r["mean"]:.2f} [{r["ci"][0]:.2f}, {r["ci"][1]:.2f}] | '
                     f'{"" if target is None else f"<= {target:g}"} | {met} |')
    lines.append(f'| full system: no seed worse than Weinberg | | | '
                 f'{"yes" if summary["ratio"]["full_p75_no_seed_worse"] else "no"} |')
    return '\n'.join(lines) + '\n'


# --- main -----------------------------------------------------------------------------------

def parse_overrides(items: list[str]) -> dict:
    from ipin_loc_nodes.offline.training import TrainConfig

    fields = {f.name: f for f in dataclasses.fields(TrainConfig)}
    out = {}
    for item in items:
        key, _, value = item.partition('=')
        if key not in fields:
            raise SystemExit(f'eval_pdr: unknown TrainConfig field {key!r}')
        default = fields[key].default
        if isinstance(default, bool):
            out[key] = value.lower() in ('1', 'true', 'yes')
        elif isinstance(default, (int, float)):
            out[key] = type(default)(value)
        else:
            out[key] = value
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--data', type=Path, default=DEFAULT_DATA, help='folder of the logs')
    parser.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2])
    parser.add_argument('--model-dir', type=Path, default=REPO / 'out' / 'eval_pdr',
                        help='bundles go to DIR/<TrainConfig hash>/seed<N> (an existing one is '
                        'reused)')
    parser.add_argument('--config', nargs='*', default=[], metavar='FIELD=VALUE',
                        help='TrainConfig fields to change, e.g. pdr_labels=steps')
    parser.add_argument('--bootstrap', type=int, default=1000, help='bootstrap draws')
    parser.add_argument('--json', type=Path, help='write the results here')
    parser.add_argument('--markdown', type=Path, help='write the markdown tables here')
    parser.add_argument('--no-results', action='store_true',
                        help='do not write the eval_pdr section of benchmarks/RESULTS.md')
    args = parser.parse_args(argv)

    from ipin_loc_nodes.data.model import Model
    from ipin_loc_nodes.offline.training import (
        TrainConfig,
        find_logs,
        load_logs,
        split_validation,
        train_bundle,
    )

    overrides = parse_overrides(args.config)
    # Bundles are cached per TrainConfig (a changed default trains anew; a changed code does
    # not: give another --model-dir then).
    tag = hashlib.sha256(json.dumps(dataclasses.asdict(TrainConfig(**overrides)),
                                    sort_keys=True).encode()).hexdigest()[:10]
    train_paths, val_paths = split_validation(find_logs([args.data]), 'repetition03')
    if not val_paths:
        print(f'eval_pdr: no *repetition03 logs in {args.data}', file=sys.stderr)
        return 1
    quiet = lambda _m: None  # noqa: E731
    val = load_logs(val_paths, quiet)
    train = None
    per_seed: dict = {}
    started = time.perf_counter()
    for seed in args.seeds:
        out = args.model_dir / tag / f'seed{seed}'
        if not (out / 'manifest.json').exists():
            train = train or load_logs(train_paths, quiet)
            t0 = time.perf_counter()
            train_bundle(train, out, TrainConfig(seed=seed, **overrides), progress=quiet)
            print(f'[seed {seed}] trained in {time.perf_counter() - t0:.0f} s', flush=True)
        model = Model.load(out)
        per_seed[seed] = {}
        for kind in PDRS:
            per_seed[seed][kind] = [measure_log(model, kind, log, model.frame) for log in val]
            print(f'[seed {seed}] {kind}: ' + ', '.join(
                f'{key} {statistic(key, per_seed[seed][kind]):.3f}' for key, *_ in METRICS),
                flush=True)
    draws = bootstrap_draws(len(val), args.bootstrap)
    summary = summarise(per_seed, args.seeds, draws)
    command = (f'.venv/bin/python benchmarks/eval_pdr.py --seeds {" ".join(map(str, args.seeds))}'
               + (f' --config {" ".join(args.config)}' if args.config else ''))
    config = ('train on repetitions 01-02 + trials 51, 52 (TrainConfig defaults'
              + (f', {", ".join(args.config)}' if args.config else '') + f'), validate on the '
              f'{len(val)} repetition03 logs; {args.bootstrap} bootstrap draws over logs')
    minutes = (time.perf_counter() - started) / 60
    text = markdown(summary, args.seeds, provenance(command, config, minutes))
    print()
    print(text)
    if args.markdown:
        args.markdown.write_text(text)
    if not args.no_results and not overrides:
        write_section('eval_pdr', text, 'benchmarks/eval_pdr.py')
    if args.json:
        args.json.write_text(json.dumps({'config': overrides, 'seeds': args.seeds,
                                         'summary': summary}, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
