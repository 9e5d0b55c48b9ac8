"""WiFi locators on the validation split: the semi-supervised VAE and its variants vs kNN.

Train on repetitions 01, 02 and trials 51, 52; judge on every *_repetition03 log, for each
training seed, each WiFi variant and each labelled fraction of the VAE:
- WiFi alone, landmark error (IPIN metric, 15 m per floor): the latest valid fix at or before
  each landmark except the first, as a real-time system would report it (the issue-18 table);
- WiFi alone, scan-time error: each fix against the interpolated ground truth at its own scan
  time (scans between the first and last landmark), the cleaner measure of the locator itself;
  floor accuracy at scan times;
- covariance calibration: the fraction of scan-time errors inside the 1- and 2-sigma ellipses
  (targets 39.3 % and 86.5 %);
- inside the full system: the final (projected) p75 of `offline.ablation.evaluate_logs` with
  that locator feeding the filter, the rest of the system (PDR: the bundle's default, fusion,
  paths) from a base bundle trained on the same training logs (--base-model; trained into it
  with the default TrainConfig when it has no manifest).

The mean over seeds is reported with a 95 % bootstrap interval over the validation logs (the
same resampled logs for every seed, pooled p75 per seed, then the mean over seeds). Trained
WiFi models are cached under --cache by variant, fraction, seed and a hash of their config.

Usage: nice -n 10 .venv/bin/python benchmarks/eval_wifi.py [--seeds 0 1 2]
           [--labelled 0.15 1.0] [--variants NAME ...] [--base-model DIR] [--no-system]
           [--markdown FILE] [--json FILE] [--data DIR] [--cache DIR] [--list]
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_file import provenance, write_section  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = Path(os.environ.get('IPIN_DATA', REPO.parent / 'shared' / 'data' / 'ipin2023'))
VAL_PATTERN = 'repetition03'
N_BOOT = 1000
CACHE_VERSION = 3  # bumped when the training code changes what a config trains


@dataclass(frozen=True)
class Variant:
    """One WiFi locator to train and judge. kind 'knn': `fit_knn(**options)` (no seed, no
    labelled fraction: every labelled scan); kind 'vae': `train_wifi_vae` with
    WifiTrainConfig(**options, labelled_fraction, seed)."""

    name: str
    kind: str
    options: dict = field(default_factory=dict)
    note: str = ''
    fractions: tuple[float, ...] | None = None  # None: every --labelled fraction


# The VAE as it was before issue 18 (every input and model option off).
BEFORE = dict(phone_offset=False, input_mask=False, regressor='head', soft_labels='none',
              n_members=1)
VARIANTS = (
    Variant('kNN', 'knn', dict(phone_offset=False), 'k = 5 on dBm, the reference before'),
    Variant('kNN + phone offset', 'knn', dict(phone_offset=True),
            'fingerprints on one phone gain, each scan brought to it (RssOffsetEstimator)'),
    Variant('kNN + phone offset + censored', 'knn',
            dict(phone_offset=True, censor_quantile=0.01),
            'and a missing or weaker reading counted as the 1 % quantile of the readings'),
    Variant('VAE (before)', 'vae', BEFORE, 'the VAE before issue 18'),
    Variant('VAE + phone offset', 'vae', {**BEFORE, 'phone_offset': True},
            'training scans on one phone gain, each scan brought to it'),
    Variant('VAE + phone offset + heard mask', 'vae',
            {**BEFORE, 'phone_offset': True, 'input_mask': True},
            'the encoder also sees which APs were heard'),
    Variant('VAE + phone offset + latent neighbours', 'vae',
            {**BEFORE, 'phone_offset': True, 'regressor': 'latent_neighbours'},
            'the fix from the training scans nearest in RSS among those nearest in the latent '
            'space (LatentNeighbours)'),
    Variant('VAE + phone offset + latent neighbours + track soft labels', 'vae',
            {**BEFORE, 'phone_offset': True, 'regressor': 'latent_neighbours',
             'soft_labels': 'track'},
            'the unlabelled scans with their landmark-track position as soft labels',
            fractions=(0.15,)),
    Variant('VAE + phone offset + latent neighbours + anchor soft labels', 'vae',
            {**BEFORE, 'phone_offset': True, 'regressor': 'latent_neighbours',
             'soft_labels': 'anchors'},
            'the unlabelled scans with soft labels interpolated between the labelled ones',
            fractions=(0.15,)),
    Variant('VAE default', 'vae', {},
            'WifiTrainConfig() as shipped: phone offset, latent neighbours, track soft labels'),
    Variant('VAE ensemble of 3 (phone offset, latent neighbours, track soft labels)', 'vae',
            {**BEFORE, 'phone_offset': True, 'regressor': 'latent_neighbours',
             'soft_labels': 'track', 'n_members': 3},
            'three networks, each with its own held-out logs, on the same labelled scans'),
)
VARIANT_BY_NAME = {v.name: v for v in VARIANTS}


def load_split(data_dir: Path):
    """(train logs, validation logs) of the protocol in the data README."""
    from ipin_loc_nodes.data.getsensordata import parse_logfile

    files = sorted((data_dir / 'logfiles').glob('*.txt'))
    if not files:
        raise SystemExit(f'no logfiles under {data_dir / "logfiles"} (set --data or IPIN_DATA)')
    val = [f for f in files if f.stem.endswith('_' + VAL_PATTERN)]
    train = [f for f in files if f not in val]
    return [parse_logfile(f) for f in train], [parse_logfile(f) for f in val]


def locate_log(locator, log) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stream every scan of `log`; (t, xy, floor, cov) of the valid fixes."""
    fixes = [locator.locate(scan) for scan in log.wifi]
    fixes = [f for f in fixes if f.valid]
    if not fixes:
        return np.empty(0), np.empty((0, 2)), np.empty(0, int), np.empty((0, 2, 2))
    return (np.array([f.t for f in fixes]), np.array([[f.x, f.y] for f in fixes]),
            np.array([f.floor for f in fixes]), np.stack([f.cov for f in fixes]))


def evaluate(locator, logs, frame) -> dict:
    """WiFi-alone errors of `locator` on `logs`: pooled stats and the per-log parts (for the
    bootstrap over logs)."""
    from ipin_loc_nodes.core.wifi.features import coverage
    from ipin_loc_nodes.data.landmarks import interpolate_constant_speed, landmarks_of
    from ipin_loc_nodes.offline.metrics import ErrorStats, estimate_at, ipin_errors

    at_landmarks, at_scans, horiz, floor_ok, errs, covs = [], [], [], [], [], []
    n_scans = n_valid = 0
    for log in logs:
        lm = landmarks_of(log, frame)
        t, xy, floor, cov = locate_log(locator, log)
        n_scans += len(log.wifi)
        n_valid += len(t)
        if not len(t):
            raise SystemExit(f'{log.path}: no valid WiFi fix')
        est_xy, est_floor = estimate_at(lm.t[1:], t, xy, floor)
        at_landmarks.append(ipin_errors(est_xy, est_floor, lm.xy[1:], lm.floor[1:]))
        inside = (t >= lm.t[0]) & (t <= lm.t[-1])
        gt_xy, gt_floor = interpolate_constant_speed(lm, t[inside])
        at_scans.append(ipin_errors(xy[inside], floor[inside], gt_xy, gt_floor))
        horiz.append(np.linalg.norm(xy[inside] - gt_xy, axis=1))
        floor_ok.append(floor[inside] == gt_floor)
        errs.append(xy[inside] - gt_xy)
        covs.append(cov[inside])
    cov1, cov2 = coverage(np.concatenate(errs), np.concatenate(covs))
    return {
        'landmarks': ErrorStats.of(np.concatenate(at_landmarks)),
        'scans': ErrorStats.of(np.concatenate(at_scans)),
        'scans_2d': ErrorStats.of(np.concatenate(horiz)),
        'floor_acc': float(np.mean(np.concatenate(floor_ok))),
        'cov1': cov1, 'cov2': cov2, 'valid': n_valid / max(n_scans, 1),
        'per_log': {'landmarks': at_landmarks, 'scans': at_scans, 'floor_ok': floor_ok,
                    'errors': errs, 'covs': covs},
    }


# --- training with a cache ------------------------------------------------------------------

def config_key(variant: Variant, fraction: float | None, seed: int | None) -> str:
    """The cache key: the kind and every training setting (the whole WifiTrainConfig of a
    VAE, so a changed default trains again)."""
    from ipin_loc_nodes.offline.wifi_training import WifiTrainConfig

    settings = dict(variant.options)
    if variant.kind == 'vae':
        settings = dataclasses.asdict(WifiTrainConfig(
            **{**variant.options, 'labelled_fraction': fraction, 'seed': seed}))
    blob = json.dumps({'kind': variant.kind, 'settings': settings, 'code': CACHE_VERSION},
                      sort_keys=True)
    return hashlib.sha1(blob.encode()).hexdigest()[:10]


def trained_locator(variant: Variant, train, frame, fraction: float | None, seed: int | None,
                    cache: Path | None, progress):
    """(component (state, meta, arrays) for a bundle, the locator, training seconds (of the
    cached training when cached))."""
    import torch

    from ipin_loc_nodes.core.wifi.knn import KnnLocator
    from ipin_loc_nodes.core.wifi.vae import VaeLocator, load_wifi
    from ipin_loc_nodes.offline.wifi_training import WifiTrainConfig, fit_knn, train_wifi_vae

    key = config_key(variant, fraction, seed)
    path = None if cache is None else cache / f'{variant.kind}_{key}'
    t0 = time.perf_counter()
    if variant.kind == 'knn':
        if path is not None and (path / 'fit.json').is_file():
            meta = json.loads((path / 'meta.json').read_text())
            with np.load(path / 'arrays.npz') as npz:
                arrays = {k: npz[k] for k in npz.files}
            seconds = json.loads((path / 'fit.json').read_text())['seconds']
            return (arrays, meta, True), KnnLocator.from_arrays(arrays, meta), seconds
        knn = fit_knn(train, frame, **variant.options)
        arrays, meta = knn.to_arrays()
        seconds = time.perf_counter() - t0
        if path is not None:
            path.mkdir(parents=True, exist_ok=True)
            np.savez(path / 'arrays.npz', **arrays)
            (path / 'meta.json').write_text(json.dumps(meta))
            (path / 'fit.json').write_text(json.dumps({'seconds': seconds}))
        return (arrays, meta, True), knn, seconds
    if path is not None and (path / 'meta.json').is_file():
        meta = json.loads((path / 'meta.json').read_text())
        state = torch.load(path / 'state.pt', weights_only=True)
        model = load_wifi(state, meta)
        return ((state, meta, False), VaeLocator(model),
                float(meta['validation']['train_seconds']))
    cfg = WifiTrainConfig(**{**variant.options, 'labelled_fraction': fraction, 'seed': seed})
    model = train_wifi_vae(train, frame, cfg, progress=progress)
    state, meta = model.model_state()
    if path is not None:
        path.mkdir(parents=True, exist_ok=True)
        torch.save(state, path / 'state.pt')
        (path / 'meta.json').write_text(json.dumps(meta))
    return (state, meta, False), VaeLocator(model), time.perf_counter() - t0


# --- the full system ------------------------------------------------------------------------

def base_model(path: Path, train, progress):
    """The bundle whose PDR, fusion and paths the full-system rows use (trained when absent)."""
    from ipin_loc_nodes.data.model import Model
    from ipin_loc_nodes.offline.training import TrainConfig, train_bundle

    if not (path / 'manifest.json').is_file():
        progress(f'[eval_wifi] training the base bundle into {path} (default TrainConfig)')
        train_bundle(train, path, TrainConfig(), progress=lambda _m: None)
    return Model.load(path)


def with_wifi_component(model, name: str, component):
    """`model` with its component `name` ('wifi' or 'knn') replaced, in memory."""
    from ipin_loc_nodes.data.model_bundle import Bundle, Component

    state, meta, arrays = component
    manifest = copy.deepcopy(model.bundle.manifest)
    manifest['components'][name] = {'file': f'{name}.pt', 'meta': meta}
    loaded = {k: v for k, v in model.bundle._loaded.items() if k != name}
    loaded[name] = Component(state, meta, arrays)
    return dataclasses.replace(model, bundle=Bundle(model.bundle.path, manifest, loaded))


def system_errors(model, kind: str, val) -> list[np.ndarray]:
    """Per-log final (projected) IPIN errors of the full system with WiFi `kind`."""
    from ipin_loc_nodes.offline.ablation import evaluate_logs
    from ipin_loc_nodes.offline.pipeline import Localizer

    _, per_log, _ = evaluate_logs(Localizer.from_model(model, None, kind), val)
    return [d['projected'] for d in per_log]


# --- statistics -----------------------------------------------------------------------------

def boot_mean_p75(per_seed: list[list[np.ndarray]], rng: np.random.Generator,
                  n_boot: int = N_BOOT) -> tuple[float, float, float]:
    """(mean over seeds of the pooled p75, 95 % interval over resampled logs) of per-seed,
    per-log error arrays."""
    n_logs = len(per_seed[0])
    point = float(np.mean([np.percentile(np.concatenate(s), 75) for s in per_seed]))
    boots = np.empty(n_boot)
    for b in range(n_boot):
        idx = rng.integers(0, n_logs, n_logs)
        boots[b] = np.mean([np.percentile(np.concatenate([s[i] for i in idx]), 75)
                            for s in per_seed])
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return point, float(lo), float(hi)


def summarise(runs: list[dict], system: list[list[np.ndarray]] | None, seed: int) -> dict:
    """The mean over seeds of one (variant, fraction)."""
    rng = np.random.default_rng(seed)
    out = {'n_seeds': len(runs),
           'landmark_p75': boot_mean_p75([r['per_log']['landmarks'] for r in runs], rng),
           'scan_p75': boot_mean_p75([r['per_log']['scans'] for r in runs], rng)}
    for key, fn in (('landmark_mean', lambda r: r['landmarks'].mean),
                    ('scan_mean', lambda r: r['scans'].mean),
                    ('floor_acc', lambda r: r['floor_acc']), ('cov1', lambda r: r['cov1']),
                    ('cov2', lambda r: r['cov2']), ('valid', lambda r: r['valid'])):
        vals = [fn(r) for r in runs]
        out[key] = float(np.mean(vals))
        out[key + '_per_seed'] = [float(v) for v in vals]
    out['landmark_p75_per_seed'] = [float(r['landmarks'].p75) for r in runs]
    out['train_s'] = float(np.mean([r['train_s'] for r in runs]))
    if system is not None:
        out['final_p75'] = boot_mean_p75(system, rng)
        out['final_p75_per_seed'] = [float(np.percentile(np.concatenate(s), 75))
                                     for s in system]
    return out


# --- output ---------------------------------------------------------------------------------

def _ci(t: tuple[float, float, float]) -> str:
    return f'{t[0]:.2f} [{t[1]:.2f}, {t[2]:.2f}]'


def table_rows(results: list[dict]) -> list[list[str]]:
    references = [r['summary']['landmark_p75'][0] for r in results if r['kind'] == 'knn']
    rows = []
    for r in results:
        s = r['summary']
        frac = '100 %' if r['fraction'] is None else f'{100 * r["fraction"]:.0f} %'
        ratios = ' / '.join(f'{s["landmark_p75"][0] / ref:.2f}' for ref in references)
        rows.append([r['variant'], frac, str(s['n_seeds']), _ci(s['landmark_p75']),
                     ratios or '-', f'{s["landmark_mean"]:.2f}', _ci(s['scan_p75']),
                     f'{s["scan_mean"]:.2f}', f'{100 * s["floor_acc"]:.1f}',
                     f'{100 * s["cov1"]:.0f} / {100 * s["cov2"]:.0f}',
                     _ci(s['final_p75']) if 'final_p75' in s else '-',
                     f'{s["train_s"]:.0f}'])
    return rows


COLUMNS = ('WiFi locator', 'labelled', 'seeds', 'landmark p75 (m)', 'p75 / kNN rows',
           'landmark mean', 'scan-time p75', 'scan-time mean', 'floor %', '1 / 2 sigma %',
           'full system final p75', 'train s')


def format_text(results: list[dict]) -> str:
    rows = [list(COLUMNS)] + table_rows(results)
    widths = [max(len(r[i]) for r in rows) for i in range(len(COLUMNS))]
    return '\n'.join('  '.join(c.ljust(w) if i < 2 else c.rjust(w)
                               for i, (c, w) in enumerate(zip(r, widths))) for r in rows)


def format_markdown(results: list[dict], command: str, minutes: float) -> str:
    head = '| ' + ' | '.join(COLUMNS) + ' |'
    align = '| ' + ' | '.join(['---'] * 2 + ['---:'] * (len(COLUMNS) - 2)) + ' |'
    body = ['| ' + ' | '.join(r) + ' |' for r in table_rows(results)]
    notes = [f'- **{r["variant"]}**: {r["note"]}' for r in results
             if r['note'] and (r['fraction'] in (None, 0.15))]
    configuration = (
        'train on repetitions 01/02 + trials 51/52, judge on the 12 *_repetition03 logs; '
        'mean over training seeds with a 95 % bootstrap interval over the logs. Landmark: '
        'IPIN metric of the latest fix at each landmark (WiFi alone); scan-time: each fix '
        'against the interpolated truth at its scan; 1 / 2 sigma: scan-time errors inside '
        'the reported ellipses (targets 39 / 86 %); p75 / kNN rows: the landmark p75 over '
        'that of each kNN row, in table order; full system: final p75 with that locator '
        "feeding the filter (the base bundle's default PDR)")
    return '\n'.join([
        '**WiFi locators (validation split).** ' + provenance(command, configuration, minutes),
        '', head, align, *body, '', *notes, ''])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--data', type=Path, default=DEFAULT_DATA)
    parser.add_argument('--labelled', type=float, nargs='+', default=[0.15, 1.0],
                        help='labelled fractions of the VAE training scans')
    parser.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2],
                        help='VAE seeds (labelled subset, held-out logs, initialisation)')
    parser.add_argument('--variants', nargs='+', default=None, metavar='NAME',
                        help='variant names (default all; --list shows them)')
    parser.add_argument('--list', action='store_true', help='list the variants and exit')
    parser.add_argument('--base-model', type=Path, default=REPO / 'out' / 'eval_wifi' / 'base',
                        help='bundle trained on the training logs for the full-system column '
                        '(trained there with the default TrainConfig when absent)')
    parser.add_argument('--no-system', action='store_true', help='skip the full-system column')
    parser.add_argument('--cache', type=Path, default=REPO / 'out' / 'eval_wifi' / 'cache',
                        help='trained WiFi models, reused while their config matches')
    parser.add_argument('--markdown', type=Path, help='write the table as markdown here')
    parser.add_argument('--no-results', action='store_true',
                        help='do not write the eval_wifi section of benchmarks/RESULTS.md '
                        '(written only when every variant ran)')
    parser.add_argument('--json', type=Path, help='write the results as JSON here')
    args = parser.parse_args(argv)
    if args.list:
        for v in VARIANTS:
            print(f'{v.name!r:45} {v.kind:4} {v.options}  {v.note}')
        return 0
    names = args.variants or [v.name for v in VARIANTS]
    unknown = [n for n in names if n not in VARIANT_BY_NAME]
    if unknown:
        print(f'eval_wifi: unknown variants {unknown} (see --list)', file=sys.stderr)
        return 2

    import torch

    from ipin_loc_nodes.data.landmarks import frame_for_logs

    torch.set_num_threads(1)
    started = time.perf_counter()
    train, val = load_split(args.data)
    frame = frame_for_logs(train)
    print(f'train: {len(train)} logs, {sum(len(g.wifi) for g in train)} scans; '
          f'validation: {len(val)} logs, {sum(len(g.wifi) for g in val)} scans, '
          f'{sum(len(g.posi) - 1 for g in val)} landmarks', flush=True)
    quiet = lambda msg: print('  ' + msg, file=sys.stderr)  # noqa: E731
    base = None if args.no_system else base_model(args.base_model, train, print)
    results = []
    for name in names:
        variant = VARIANT_BY_NAME[name]
        fractions = ([None] if variant.kind == 'knn' else
                     [f for f in args.labelled if variant.fractions is None
                      or f in variant.fractions])
        seeds = [None] if variant.kind == 'knn' else args.seeds
        for frac in fractions:
            runs, system = [], ([] if base is not None else None)
            for seed in seeds:
                component, locator, secs = trained_locator(variant, train, frame, frac, seed,
                                                           args.cache, quiet)
                r = evaluate(locator, val, frame)
                r['train_s'] = secs
                runs.append(r)
                if base is not None:
                    slot = 'knn' if variant.kind == 'knn' else 'wifi'
                    model = with_wifi_component(base, slot, component)
                    system.append(system_errors(model, 'knn' if slot == 'knn' else 'vae', val))
                final = (f', final p75 {np.percentile(np.concatenate(system[-1]), 75):.2f}'
                         if system else '')
                print(f'[eval_wifi] {name} {frac} seed {seed}: landmark p75 '
                      f'{r["landmarks"].p75:.2f} mean {r["landmarks"].mean:.2f}, scan p75 '
                      f'{r["scans"].p75:.2f}, cover {100 * r["cov1"]:.0f}/'
                      f'{100 * r["cov2"]:.0f}{final} ({secs:.0f} s)', flush=True)
            results.append({'variant': name, 'kind': variant.kind, 'fraction': frac,
                            'note': variant.note, 'options': variant.options,
                            'summary': summarise(runs, system, 0)})
    minutes = (time.perf_counter() - started) / 60
    print(format_text(results))
    command = 'nice -n 10 .venv/bin/python benchmarks/eval_wifi.py ' + ' '.join(
        a if ' ' not in a and a else repr(a) for a in (argv if argv is not None
                                                        else sys.argv[1:]))
    text = format_markdown(results, command.strip(), minutes)
    if args.markdown:
        args.markdown.write_text(text)
        print(f'wrote {args.markdown}')
    if not args.no_results and not args.variants:
        write_section('eval_wifi', text, 'benchmarks/eval_wifi.py')
    if args.json:
        args.json.write_text(json.dumps([{k: v for k, v in r.items()} for r in results],
                                        indent=1) + '\n')
        print(f'wrote {args.json}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
