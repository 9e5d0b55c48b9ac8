"""The ablation of the paper's Table 1 on a train / validation split of logs.

Trains the base configuration (the default: BiLSTM deep PDR on the segment loss, WiFi VAE)
once, retrains only the deep PDR for each PDR variant (the paper's step pseudo labels among
them), runs every configuration through the batch pipeline on every validation log, and pools
the IPIN errors per row.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ipin_loc_nodes.core.pdr.heading import HeadingConfig
from ipin_loc_nodes.core.windows import WindowConfig, windows_from_streams
from ipin_loc_nodes.data.getsensordata import SensorLog
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.data.model_bundle import Component, save_bundle
from ipin_loc_nodes.data.sensor_streams import imu_stream, mag_stream
from ipin_loc_nodes.offline.evaluation import pooled, stage_errors
from ipin_loc_nodes.offline.metrics import ErrorStats
from ipin_loc_nodes.offline.pdr_training import train_pdr
from ipin_loc_nodes.offline.pipeline import Localizer, run_batch
from ipin_loc_nodes.offline.plotting import plot_stages
from ipin_loc_nodes.offline.training import TrainConfig, pdr_train_config, train_bundle

AHRS = HeadingConfig('ahrs')  # the phone heading of the PDRs before the gyro heading


@dataclass(frozen=True)
class Variant:
    """A deep PDR trained differently from the base one."""

    name: str
    arch: str = 'bilstm'
    input: str = 'raw'
    labels: str = 'segments'
    output: str = 'gain'
    history_s: float = 0.0
    sideways: bool = False


BASE = Variant('BiLSTM, segment loss, gain on the Weinberg step length')
VARIANTS = (
    Variant('BiLSTM, step pseudo labels (the paper)', labels='steps'),
    Variant('BiLSTM, constant-speed pseudo labels', labels='constant'),
    Variant('CNN, step pseudo labels', arch='cnn', labels='steps'),
    Variant('CNN, recurrence plots, step pseudo labels', arch='cnn', input='rp', labels='steps'),
    Variant('CNN, segment loss', arch='cnn'),
    Variant('BiLSTM, segment loss, direct stride length', output='direct'),
    Variant('BiLSTM, segment loss, + walking-direction head', sideways=True),
    Variant('BiLSTM, segment loss, + heading-correction head (8 s history)', history_s=8.0),
    Variant('BiLSTM, segment loss, + both heading heads', sideways=True, history_s=8.0),
)

@dataclass
class AblationRow:
    group: str
    name: str
    stats: ErrorStats


def _variant_bundle(model: Model, out_dir: Path, train_logs: list[SensorLog], v: Variant,
                    config: TrainConfig, progress) -> Path:
    base = model.bundle
    progress(f'[ablate] training deep PDR variant: {v.name}')
    pdr_config = dataclasses.replace(
        pdr_train_config(config), arch=v.arch, input=v.input, labels=v.labels, output=v.output,
        history_s=v.history_s, sideways=v.sideways)
    pdr = train_pdr(train_logs, base.frame, pdr_config, progress=progress,
                    step_model=model.weinberg_config())
    comps = dict(base.components)
    comps['pdr'] = Component(*pdr.model_state(), arrays=True)
    manifest = {k: v_ for k, v_ in base.manifest.items()
                if k not in ('components', 'format_version', 'created_utc')}
    manifest['train_config'] = {**manifest.get('train_config', {}),
                                'pdr_arch': v.arch, 'pdr_input': v.input, 'pdr_labels': v.labels,
                                'pdr_output': v.output, 'pdr_history_s': v.history_s,
                                'pdr_sideways': v.sideways}
    return save_bundle(out_dir, manifest, comps)


_WINDOWS: dict[tuple[str, WindowConfig], list] = {}  # every row windows a log the same way


def _windows(log: SensorLog, window: WindowConfig) -> list:
    key = (str(log.path), window)
    if key not in _WINDOWS:
        _WINDOWS[key] = windows_from_streams(imu_stream(log), mag_stream(log), window)
    return _WINDOWS[key]


def localizer(model: Model, pdr: str, wifi: str, paths: bool = True, bias: bool = True,
              heading_map: bool = True, heading: HeadingConfig | None = None) -> Localizer:
    """One configuration of the ablation: paths=False turns the path constraint off,
    bias=False the heading-bias state, heading_map=False the heading map; `heading` replaces
    the model's phone heading."""
    loc_ = Localizer.from_model(model, pdr, wifi, heading=heading)
    if not heading_map:
        loc_.fusion = dataclasses.replace(loc_.fusion, heading_map_weight=0.0)
    if not paths:
        loc_.fusion = dataclasses.replace(loc_.fusion, path_sigma_m=0.0)
    if not bias:
        loc_.fusion = dataclasses.replace(loc_.fusion, heading_bias_sigma_deg=0.0)
    return loc_


def evaluate_logs(loc: Localizer, val_logs: list[SensorLog]):
    """(pooled stats per stage, per-log stage errors, batch results) of `loc` on the logs,
    each run with its first landmark only."""
    per_log, results = [], []
    for log in val_logs:
        res = run_batch(loc, log.without_landmarks(), _windows(log, loc.window))
        per_log.append(stage_errors(res, log, loc.frame))
        results.append(res)
    return pooled(per_log), per_log, results


def run_ablation(train_logs: list[SensorLog], val_logs: list[SensorLog], out_dir: str | Path,
                 config: TrainConfig = TrainConfig(),
                 progress: Callable[[str], None] = print) -> tuple[list[AblationRow], Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    base_dir = out / 'model_base'
    config = dataclasses.replace(config, pdr_arch=BASE.arch, pdr_input=BASE.input,
                                 pdr_labels=BASE.labels, pdr_output=BASE.output,
                                 pdr_history_s=BASE.history_s, pdr_sideways=BASE.sideways)
    train_bundle(train_logs, base_dir, config, progress=progress)
    model = Model.load(base_dir)
    base = model.bundle
    rows: list[AblationRow] = []

    def loc(pdr: str, wifi: str, paths: bool = True, bias: bool = True, heading_map: bool = True,
            heading: HeadingConfig | None = None) -> Localizer:
        return localizer(model, pdr, wifi, paths, bias, heading_map, heading)

    progress('[ablate] classic pipeline (Weinberg PDR + kNN fingerprinting)')
    classic, _, _ = evaluate_logs(loc('weinberg', 'knn', paths=False, bias=False), val_logs)
    classic_paths, _, _ = evaluate_logs(loc('weinberg', 'knn', bias=False), val_logs)
    classic_full, _, _ = evaluate_logs(loc('weinberg', 'knn'), val_logs)
    rows += [AblationRow('classic', 'Weinberg PDR alone', classic['pdr']),
             AblationRow('classic', 'kNN WiFi alone', classic['wifi']),
             AblationRow('classic', 'KF (Weinberg + kNN)', classic['kf']),
             AblationRow('classic', 'KF + projection (Weinberg + kNN)', classic['projected']),
             AblationRow('classic', 'KF with path constraint + projection (Weinberg + kNN)',
                 classic_paths['projected']),
             AblationRow('classic', '+ heading-bias state: full classic system',
                 classic_full['projected'])]

    progress(f'[ablate] deep pipeline ({BASE.name} + WiFi VAE)')
    deep, _, _ = evaluate_logs(loc('deep', 'vae', paths=False, bias=False), val_logs)
    deep_paths, _, _ = evaluate_logs(loc('deep', 'vae', bias=False), val_logs)
    full, per_log, results = evaluate_logs(loc('deep', 'vae'), val_logs)
    rows += [AblationRow('deep', f'deep PDR alone ({BASE.name})', deep['pdr']),
             AblationRow('deep', 'WiFi VAE alone', deep['wifi']),
             AblationRow('deep', 'KF (deep PDR + VAE)', deep['kf']),
             AblationRow('deep', 'KF + projection (deep PDR + VAE)', deep['projected']),
             AblationRow('deep', 'KF with path constraint + projection (deep PDR + VAE)',
                 deep_paths['projected']),
             AblationRow('deep', '+ heading-bias state (EKF): KF alone', full['kf']),
             AblationRow('deep', '+ heading-bias state (EKF) + projection: full system',
                 full['projected'])]
    mixed, _, _ = evaluate_logs(loc('deep', 'knn'), val_logs)
    rows.append(AblationRow('mixed', 'full system with kNN instead of the VAE',
                            mixed['projected']))
    mixed, _, _ = evaluate_logs(loc('weinberg', 'vae'), val_logs)
    rows.append(AblationRow('mixed', 'full system with Weinberg instead of the deep PDR',
                    mixed['projected']))
    # What the heading work bought (issue 9): the heading map, then the gyro heading.
    no_map, _, _ = evaluate_logs(loc('deep', 'vae', heading_map=False), val_logs)
    ahrs, _, _ = evaluate_logs(loc('deep', 'vae', heading_map=False, heading=AHRS), val_logs)
    w_ahrs, _, _ = evaluate_logs(loc('weinberg', 'vae', heading_map=False, heading=AHRS), val_logs)
    rows += [AblationRow('variant', 'deep PDR alone with the AHRS heading', ahrs['pdr']),
             AblationRow('variant', 'Weinberg PDR alone with the AHRS heading', w_ahrs['pdr']),
             AblationRow('variant', 'full system without the heading map', no_map['projected']),
             AblationRow('variant', 'full system with the AHRS heading, no heading map',
                         ahrs['projected']),
             AblationRow('variant', 'full system with Weinberg, the AHRS heading, no heading map',
                         w_ahrs['projected'])]

    pngs = out / 'trajectories'
    for log, res, errs in zip(val_logs, results, per_log):
        stem = Path(log.path).stem
        plot_stages(pngs / f'{stem}.png', stem, log, res, errs, base.frame)

    for v in VARIANTS:
        vdir = _variant_bundle(model, out / f'model_{_slug(v.name)}',
                               train_logs, v, config, progress)
        stats, _, _ = evaluate_logs(Localizer.from_model(Model.load(vdir), 'deep', 'vae'),
                                val_logs)
        rows += [AblationRow('variant', f'deep PDR alone ({v.name})', stats['pdr']),
                 AblationRow('variant', f'full system with {v.name}', stats['projected'])]
    _WINDOWS.clear()
    progress(f'[ablate] done in {time.perf_counter() - started:.0f} s')
    return rows, pngs


def _slug(name: str) -> str:
    return ''.join(c if c.isalnum() else '_' for c in name.lower()).strip('_')


def format_rows(rows: list[AblationRow], markdown: bool = True) -> str:
    head = '| group | configuration | n | mean (m) | median (m) | p75 (m) | p90 (m) |'
    lines = [head, '| --- | --- | ---: | ---: | ---: | ---: | ---: |']
    for r in rows:
        s = r.stats
        lines.append(f'| {r.group} | {r.name} | {s.n} | {s.mean:.2f} | {s.median:.2f} | '
                     f'{s.p75:.2f} | {s.p90:.2f} |')
    return '\n'.join(lines)


def rows_json(rows: list[AblationRow]) -> list[dict]:
    return [{'group': r.group, 'name': r.name, **dataclasses.asdict(r.stats)} for r in rows]
