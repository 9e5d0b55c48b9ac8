"""Train every part of the system on a set of logs and write one model bundle.

Shared by `ipin-loc train`, `ipin-loc ablate` and the demo, so all three make the same bundle.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ipin_loc_nodes.core.fusion.config import FusionConfig
from ipin_loc_nodes.core.fusion.floor import FloorConfig
from ipin_loc_nodes.core.pdr.heading import HeadingConfig
from ipin_loc_nodes.core.pdr.weinberg import WeinbergPdrConfig
from ipin_loc_nodes.core.projection import PathProjector, training_positions
from ipin_loc_nodes.core.windows import WindowConfig
from ipin_loc_nodes.data.getsensordata import LogfileError, SensorLog, parse_logfile
from ipin_loc_nodes.data.landmarks import frame_for_logs, landmarks_of
from ipin_loc_nodes.data.model_bundle import Component, file_sha256, save_bundle
from ipin_loc_nodes.data.sensor_streams import pressure_stream
from ipin_loc_nodes.offline.floor_heights import estimate_floor_z
from ipin_loc_nodes.offline.pdr_training import PdrTrainConfig, fit_weinberg, train_pdr
from ipin_loc_nodes.offline.wifi_training import WifiTrainConfig, fit_knn, train_wifi_vae


@dataclass(frozen=True)
class TrainConfig:
    pdr_arch: str = 'bilstm'  # 'cnn' | 'bilstm' (bilstm: best mean on the validation split)
    pdr_input: str = 'raw'  # 'raw' | 'rp'
    pdr_labels: str = 'segments'  # 'segments' (segment loss) | 'steps' | 'constant' (paper)
    pdr_epochs: int = 30
    pdr_members: int = 1  # deep PDR ensemble: networks averaged (seeds seed + 1000 i)
    pdr_output: str = 'gain'  # segment models: 'gain' on Weinberg's step length | 'direct'
    pdr_sideways: bool = False  # segment models: the walking-direction (angle) head
    pdr_history_s: float = 0.0  # segment models: heading history of the correction head (0: none)
    pdr_augment_gain: float = 0.0  # segment models: acceleration gain augmentation
    labelled_fraction: float = 0.15
    wifi_max_epochs: int = 300
    wifi_members: int = 1  # the WiFi VAE as an ensemble of this many networks (WifiTrainConfig)
    # The kNN baseline's input (offline.wifi_training.fit_knn): each phone brought to one gain,
    # a missing reading counted as the weakest ones (None: as MISSING_DBM).
    knn_phone_offset: bool = True
    knn_censor_quantile: float | None = 0.01
    seed: int = 0
    projection_neighbours: int = 3
    projection_spread_m: float = 3.0
    projection_max_distance_m: float = 5.0  # farther from every training position: unchanged
    projection_hold_m: float = 1.5  # let-go: full snap up to here from the nearest position,
    projection_release_m: float = 4.0  # none from here on (core.projection.let_go_weight)
    path_spacing_m: float = 0.5
    integrator_cov_growth: float = 0.02
    heading_bias_sigma_deg: float = 10.0  # the filter's PDR heading-bias state (0: off)
    heading_source: str = 'gyro'  # both PDRs' phone heading: 'ahrs' | 'gyro' (core.pdr.heading)
    heading_blend_tau_s: float = 2.0  # gyro heading blended toward the AHRS yaw (0: pure gyro)
    heading_map_weight: float = 1.0  # the filter's position-dependent heading correction (0: off)
    # What the graph and run --batch use: 'deep' | 'weinberg'. The segment-loss deep PDR: on
    # the validation split, inside the full system, it beat Weinberg on every seed
    # (benchmarks/eval_pdr.py, RESULTS.md), so it is the default; Weinberg stays selectable.
    default_pdr: str = 'deep'


# Below these a model is trained anyway, with a warning (the validation split has 26 logs,
# about 340 landmarks and 70 minutes between first and last landmarks).
MIN_LOGS = 6  # the deep PDR holds 20 % of the logs out for early stopping
MIN_LANDMARKS = 60  # the WiFi VAE is labelled by them, the projection walks between them
MIN_LANDMARKS_PER_FLOOR = 5
MIN_LABELLED_MINUTES = 10.0  # pseudo-labelled walking time for the deep PDR


def training_data_warnings(logs: list[SensorLog], frame) -> list[str]:
    """What is too little in these training logs, each with its numbers (empty: enough)."""
    lms = [landmarks_of(log, frame) for log in logs]
    n_landmarks = sum(len(lm) for lm in lms)
    minutes = sum(float(lm.t[-1] - lm.t[0]) for lm in lms if len(lm) >= 2) / 60.0
    out = []
    if len(logs) < MIN_LOGS:
        out.append(f"only {len(logs)} training logs (want >= {MIN_LOGS}): the deep PDR's "
                   'early stopping holds out few or none, and accuracy will vary with the seed')
    if n_landmarks < MIN_LANDMARKS:
        out.append(f'only {n_landmarks} landmarks in all training logs (want >= '
                   f'{MIN_LANDMARKS}): few labelled WiFi scans and training paths')
    if minutes < MIN_LABELLED_MINUTES:
        out.append(f'only {minutes:.1f} minutes between first and last landmarks (want >= '
                   f'{MIN_LABELLED_MINUTES:g}): few pseudo-labelled PDR windows')
    floors = np.concatenate([lm.floor for lm in lms]) if lms else np.empty(0, int)
    for floor in sorted(set(floors.tolist())):
        n = int(np.sum(floors == floor))
        if n < MIN_LANDMARKS_PER_FLOOR:
            out.append(f'floor {floor}: only {n} landmarks (want >= {MIN_LANDMARKS_PER_FLOOR}): '
                       'its paths and WiFi positions are barely known')
    return out


def warn_about_training_data(logs: list[SensorLog], frame,
                             progress: Callable[[str], None] = print) -> list[str]:
    """Say at training time what is too little (`[train] WARNING: ...` lines); returns them."""
    warnings = training_data_warnings(logs, frame)
    for w in warnings:
        progress(f'[train] WARNING: {w}')
    return warnings


def find_logs(paths: list[str | Path]) -> list[Path]:
    """Every *.txt under the given folders, plus the given files, sorted, de-duplicated."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(p.glob('*.txt'))
        elif p.is_file():
            out.append(p)
        else:
            raise FileNotFoundError(f'{p}: no such logfile or folder')
    seen, unique = set(), []
    for p in out:
        if p.resolve() not in seen:
            seen.add(p.resolve())
            unique.append(p)
    return unique


def split_validation(paths: list[Path], val_pattern: str) -> tuple[list[Path], list[Path]]:
    """(training, validation) logs: validation are those whose file name contains the pattern
    (repetition03 for the IPIN 2023 split of ../shared/data/ipin2023/README.md)."""
    return ([p for p in paths if val_pattern not in p.name],
            [p for p in paths if val_pattern in p.name])


def load_logs(paths: list[Path], progress: Callable[[str], None] = print) -> list[SensorLog]:
    logs = []
    for p in paths:
        try:
            log = parse_logfile(p)
        except LogfileError as exc:
            progress(f'  skipped {exc}')
            continue
        if len(log.posi) < 2:
            progress(f'  skipped {p}: fewer than two landmarks, nothing to learn from')
            continue
        logs.append(log)
    if not logs:
        raise ValueError('no usable training log (each needs sensor data and >= 2 landmarks)')
    return logs


def train_bundle(logs: list[SensorLog], out_dir: str | Path, config: TrainConfig = TrainConfig(),
                 progress: Callable[[str], None] = print, deep_pdr=None) -> Path:
    """Fit every component on `logs`, write the bundle, return its path. `deep_pdr`: a
    `core.pdr.predictor.PdrModel` already trained on these logs with this config, kept
    instead of training the network again (everything else is fitted)."""
    if config.default_pdr not in ('deep', 'weinberg'):
        raise ValueError(f"default_pdr must be 'deep' or 'weinberg', got {config.default_pdr!r}")
    started = time.perf_counter()
    timings: dict[str, float] = {}
    frame = frame_for_logs(logs)
    progress(f'[train] {len(logs)} logs, datum {frame.lat0:.5f}, {frame.lon0:.5f}')
    warnings = warn_about_training_data(logs, frame, progress)
    window = WindowConfig()

    def timed(name: str, fn):
        t = time.perf_counter()
        out = fn()
        timings[name] = round(time.perf_counter() - t, 1)
        return out

    heading = HeadingConfig(config.heading_source, config.heading_blend_tau_s)
    progress(f'[train] classic PDR (Weinberg step length, {heading.source} heading)')
    classic = timed('classic_pdr', lambda: fit_weinberg(
        logs, frame, WeinbergPdrConfig(window=window, heading=heading), progress=progress))
    progress(f'[train] deep PDR ({config.pdr_arch}, {config.pdr_input}, '
             f'{config.pdr_labels} labels)')
    pdr_cfg = pdr_train_config(config, window, heading)
    pdr = deep_pdr or timed('deep_pdr', lambda: train_pdr(logs, frame, pdr_cfg,
                                                        progress=progress, step_model=classic))
    progress(f'[train] WiFi VAE ({config.labelled_fraction:.0%} labelled scans)')
    wifi_cfg = WifiTrainConfig(labelled_fraction=config.labelled_fraction, seed=config.seed,
                               max_epochs=config.wifi_max_epochs,
                               n_members=config.wifi_members)
    wifi = timed('wifi_vae', lambda: train_wifi_vae(logs, frame, wifi_cfg, progress=progress))
    progress('[train] kNN fingerprinting baseline')
    knn = timed('wifi_knn', lambda: fit_knn(logs, frame, phone_offset=config.knn_phone_offset,
                                            censor_quantile=config.knn_censor_quantile))

    lms = [landmarks_of(log, frame) for log in logs]
    positions = training_positions([(lm.xy, lm.floor) for lm in lms], config.path_spacing_m)
    projector = PathProjector(positions, config.projection_neighbours,
                              config.projection_spread_m, config.projection_max_distance_m,
                              hold_distance_m=config.projection_hold_m,
                              release_distance_m=config.projection_release_m)
    pressures = [pressure_stream(log) for log in logs]
    floor_z = estimate_floor_z([(p.t, p.pascal, lm.t, lm.floor) for p, lm in zip(pressures, lms)])
    fusion = FusionConfig(heading_bias_sigma_deg=config.heading_bias_sigma_deg,
                          heading_map_weight=config.heading_map_weight,
                          floor=FloorConfig(floor_z=floor_z))
    progress(f'[train] floors {sorted(positions)}, z {floor_z}')

    knn_arrays, knn_meta = knn.to_arrays()
    components = {
        'pdr': Component(*pdr.model_state(), arrays=True),  # run time reads the .npz
        'classic_pdr': Component({}, {'kind': 'classic_pdr', 'config': classic.to_dict()},
                                 arrays=True),
        'wifi': Component(*wifi.model_state(), arrays=True),  # run time reads the .npz
        'knn': Component(knn_arrays, knn_meta, arrays=True),
        'paths': Component(projector.to_arrays(),
                           {'kind': 'paths', 'config': projector.config_dict()}, arrays=True),
    }
    timings['total'] = round(time.perf_counter() - started, 1)
    manifest = {
        'frame': frame.to_dict(),
        'window': dataclasses.asdict(window),
        'fusion': _jsonable(dataclasses.asdict(fusion)),
        'pdr_integrator': {'cov_growth': config.integrator_cov_growth},
        'train_config': dataclasses.asdict(config),
        'default_pdr': config.default_pdr,
        'training_logs': [{'name': Path(log.path).name, 'sha256': file_sha256(log.path),
                           'landmarks': int(len(log.posi))} for log in logs],
        'validation_metrics': {
            'deep_pdr': pdr.meta.get('train', {}),
            'wifi_vae': wifi.meta.get('train', wifi.meta.get('validation', {})),
            'classic_pdr': classic.fit_info,
        },
        'train_seconds': timings,
        'training_warnings': warnings,
    }
    out = save_bundle(out_dir, manifest, components)
    progress(f'[train] wrote {out} in {timings["total"]:.0f} s ({timings})')
    return out


def pdr_train_config(config: TrainConfig, window: WindowConfig = WindowConfig(),
                     heading: HeadingConfig | None = None) -> PdrTrainConfig:
    """The deep PDR's training settings of a bundle's TrainConfig."""
    heading = heading or HeadingConfig(config.heading_source, config.heading_blend_tau_s)
    return PdrTrainConfig(arch=config.pdr_arch, input=config.pdr_input,
                          labels=config.pdr_labels, epochs=config.pdr_epochs,
                          seed=config.seed, window=window, heading=heading,
                          n_members=config.pdr_members, output=config.pdr_output,
                          sideways=config.pdr_sideways, history_s=config.pdr_history_s,
                          augment_gain=config.pdr_augment_gain)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
