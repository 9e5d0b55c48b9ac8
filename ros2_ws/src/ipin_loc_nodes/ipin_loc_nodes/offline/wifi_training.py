"""Training the WiFi locators: the semi-supervised VAE and the kNN fingerprint baseline.

Both train on the same table of scans (`ScanTable`: every WiFi scan of the training logs, with
its position between the first and last landmark where known) and calibrate their covariance
the same way, so the two are judged on exactly the same inputs.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from ipin_loc_msgs_py.frame import LocalFrame
from ipin_loc_msgs_py.wifi_scan import WifiScan

from ipin_loc_nodes.core.wifi.features import (
    DEFAULT_MIN_KNOWN_APS,
    MISSING_DBM,
    ApVocabulary,
    RssOffsetEstimator,
    calibrate_covariance,
    coverage,
    shift_heard,
)
from ipin_loc_nodes.core.wifi.knn import KnnLocator
from ipin_loc_nodes.core.wifi.novelty import NoveltyScorer
from ipin_loc_nodes.core.wifi.vae import (
    ENSEMBLE_FORMAT,
    META_FORMAT,
    LatentNeighbours,
    ScanPredictions,
    VaeInput,
    WifiEnsemble,
    WifiModel,
    fixed_latent_samples,
)
from ipin_loc_nodes.core.wifi.vae_net import WifiVae, predict_scans, weights_of
from ipin_loc_nodes.data.getsensordata import SensorLog
from ipin_loc_nodes.data.landmarks import interpolate_constant_speed, landmarks_of
from ipin_loc_nodes.offline.metrics import FLOOR_PENALTY_M
from ipin_loc_nodes.offline.pseudo_labels import pseudo_positions

# A function giving (xy (N, 2), floor (N,)) of one log at times inside its landmarks.
LabelFn = Callable[[SensorLog, LocalFrame, np.ndarray], tuple[np.ndarray, np.ndarray]]


def constant_speed_labels(log: SensorLog, frame: LocalFrame,
                          times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scan positions on the straight line between landmarks at constant speed per segment."""
    return interpolate_constant_speed(landmarks_of(log, frame), times)


def step_labels(log: SensorLog, frame: LocalFrame,
                times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scan positions between landmarks advancing with the detected steps (pauses kept)."""
    xy, floor, _ = pseudo_positions(log, frame, times, mode='steps')
    return xy, floor


LABEL_FNS: dict[str, LabelFn] = {'constant': constant_speed_labels, 'steps': step_labels}


@dataclass(frozen=True)
class ScanTable:
    """All WiFi scans of a set of logs, in log order, with positions where they are known.

    log_index (N,) which log; t (N,); labelled (N,) True between the first and last landmark;
    xy (N, 2) and floor (N,) valid where labelled (NaN / 0 elsewhere).
    """

    scans: list[WifiScan]
    log_index: np.ndarray
    t: np.ndarray
    labelled: np.ndarray
    xy: np.ndarray
    floor: np.ndarray

    def __len__(self) -> int:
        return len(self.scans)

    def subset(self, mask: np.ndarray) -> ScanTable:
        idx = np.flatnonzero(mask)
        return ScanTable([self.scans[i] for i in idx], self.log_index[idx], self.t[idx],
                         self.labelled[idx], self.xy[idx], self.floor[idx])


def scan_table(logs: Sequence[SensorLog], frame: LocalFrame,
               label_fn: LabelFn = constant_speed_labels) -> ScanTable:
    """Scans of `logs` with positions from `label_fn` between each log's first and last landmark
    (a log with fewer than two landmarks gives only unlabelled scans)."""
    scans: list[WifiScan] = []
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ('log', 't', 'lab', 'xy', 'floor')}
    for i, log in enumerate(logs):
        t = np.array([s.stamp for s in log.wifi], dtype=float)
        lab = np.zeros(len(t), dtype=bool)
        xy = np.full((len(t), 2), np.nan)
        floor = np.zeros(len(t), dtype=int)
        if len(log.posi) >= 2 and len(t):
            lm = landmarks_of(log, frame)
            lab = (t >= lm.t[0]) & (t <= lm.t[-1])
            if lab.any():
                xy[lab], floor[lab] = label_fn(log, frame, t[lab])
        scans.extend(log.wifi)
        for key, arr in zip(parts, (np.full(len(t), i), t, lab, xy, floor)):
            parts[key].append(arr)
    if not scans:
        raise ValueError('scan_table: the logs hold no WiFi scan')
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return ScanTable(scans, cat['log'].astype(int), cat['t'], cat['lab'], cat['xy'],
                     cat['floor'].astype(int))


def phone_groups(logs: Sequence[SensorLog]) -> np.ndarray:
    """(n_logs,) group index of each log: logs of the same phone model (the log header's) share
    one; a log without a model is a group of its own."""
    names: dict[str, int] = {}
    out = []
    for i, log in enumerate(logs):
        key = log.phone_model or f'\0log {i}'
        out.append(names.setdefault(key, len(names)))
    return np.asarray(out, dtype=int)


def phone_offsets(table: ScanTable, dbm: np.ndarray, groups: np.ndarray,
                  radius_m: float = 3.0, iterations: int = 3,
                  missing_dbm: float = MISSING_DBM) -> np.ndarray:
    """(n_groups,) dB to add to the readings of each group of logs (a phone, `phone_groups`)
    so that all read like the most common one, from the places they share: for each pair of
    groups, the median over pairs of their labelled scans within `radius_m` on the same floor
    of the mean difference (other - own) over the APs both heard; a group's step is the median
    over the other groups (each one vote); the groups updated in turn, the group with the most
    labelled scans kept at 0 (a group sharing no place with another keeps 0). `dbm` (N, D):
    the table's scans; groups (n_logs,)."""
    grp_of_log = np.asarray(groups, dtype=int)
    n_groups = int(grp_of_log.max()) + 1 if len(grp_of_log) else 0
    offsets = np.zeros(n_groups)
    lab = np.flatnonzero(table.labelled)
    if len(lab) == 0 or n_groups < 2:
        return offsets
    x = np.asarray(dbm, np.float64)[lab]
    h = (x > missing_dbm).astype(np.float64)
    grp = grp_of_log[table.log_index[lab]]
    pair = ((np.linalg.norm(table.xy[lab][:, None] - table.xy[lab][None], axis=-1) <= radius_m)
            & (table.floor[lab][:, None] == table.floor[lab][None])
            & (grp[:, None] != grp[None]) & (h @ h.T > 0))
    inter = np.maximum(h @ h.T, 1.0)
    reference = int(np.argmax(np.bincount(grp, minlength=n_groups)))
    for _ in range(iterations):
        for g in range(n_groups):  # one group at a time, the others as now corrected
            if g == reference:
                continue
            xc = shift_heard(x, offsets[grp], missing_dbm)
            diff = (h @ (h * xc).T - (h * xc) @ h.T) / inter  # [i, j]: mean of x_j - x_i
            mine = grp == g
            votes = [np.median(diff[np.ix_(mine, grp == o)][pair[np.ix_(mine, grp == o)]])
                     for o in range(n_groups) if o != g and pair[np.ix_(mine, grp == o)].any()]
            if votes:
                offsets[g] += float(np.median(votes))
    return offsets


def held_out_logs(logs: Sequence[SensorLog], val_fraction: float, seed: int) -> np.ndarray:
    """Boolean mask of validation logs: a seeded random `val_fraction` of the logs of each
    group with the same floors (so floor changes and every floor appear in both parts when
    the group has at least two logs)."""
    rng = np.random.default_rng(seed)
    groups: dict[tuple[int, ...], list[int]] = {}
    for i, log in enumerate(logs):
        groups.setdefault(tuple(sorted({int(f) for f in log.posi[:, 4]})), []).append(i)
    val = np.zeros(len(logs), dtype=bool)
    for key in sorted(groups):
        members = groups[key]
        n_val = int(round(val_fraction * len(members)))
        if len(members) >= 2 and val_fraction > 0:
            n_val = min(max(n_val, 1), len(members) - 1)
            val[rng.permutation(members)[:n_val]] = True
    return val


REGRESSORS = ('head', 'latent_neighbours')
SOFT_LABELS = ('none', 'anchors', 'track')


@dataclass(frozen=True)
class SoftLabels:
    """Positions for scans without a label: idx into the training table, xy (n, 2), floor
    (n,), weight (n,) in (0, 1] (1: as sure as a label)."""

    idx: np.ndarray
    xy: np.ndarray
    floor: np.ndarray
    weight: np.ndarray

    @classmethod
    def none(cls) -> SoftLabels:
        return cls(np.empty(0, int), np.empty((0, 2)), np.empty(0, int), np.empty(0))


def soft_labels(table: ScanTable, labelled: np.ndarray, mode: str,
                landmark_times: Sequence[np.ndarray], speed_sigma: float,
                sigma0_m: float) -> SoftLabels:
    """Soft labels of the scans of `table` not in `labelled` (indices): mode 'anchors' from
    the labelled scans of the same log before and after it (linear in time; the floor of the
    nearer one), 'track' from the landmark track (table.xy, where table.labelled);
    landmark_times[i]: log i's landmark times. Sigma: speed_sigma x the time to the nearest
    anchor or landmark; weight sigma0^2 / (sigma0^2 + sigma^2)."""
    if mode == 'none':
        return SoftLabels.none()
    is_hard = np.zeros(len(table), bool)
    is_hard[labelled] = True
    idx, xy, floor, gap = [], [], [], []
    for log in np.unique(table.log_index):
        mine = np.flatnonzero(table.log_index == log)
        others = mine[~is_hard[mine]]
        if mode == 'anchors':
            anchors = mine[is_hard[mine]]
            anchors = anchors[np.argsort(table.t[anchors], kind='stable')]
            if len(anchors) < 2:
                continue
            ta = table.t[anchors]
            others = others[(table.t[others] > ta[0]) & (table.t[others] < ta[-1])]
            t = table.t[others]
            j = np.clip(np.searchsorted(ta, t, side='right'), 1, len(ta) - 1)
            a, b = anchors[j - 1], anchors[j]
            f = ((t - ta[j - 1]) / np.maximum(ta[j] - ta[j - 1], 1e-9))[:, None]
            xy.append((1 - f) * table.xy[a] + f * table.xy[b])
            floor.append(np.where(f[:, 0] <= 0.5, table.floor[a], table.floor[b]))
            gap.append(np.minimum(t - ta[j - 1], ta[j] - t))
        else:
            others = others[table.labelled[others]]
            t = table.t[others]
            lm = np.asarray(landmark_times[log], float)
            j = np.clip(np.searchsorted(lm, t, side='right'), 1, len(lm) - 1)
            xy.append(table.xy[others])
            floor.append(table.floor[others])
            gap.append(np.maximum(np.minimum(t - lm[j - 1], lm[j] - t), 0.0))
        idx.append(others)
    if not idx:
        return SoftLabels.none()
    sigma = speed_sigma * np.concatenate(gap)
    return SoftLabels(np.concatenate(idx).astype(int), np.concatenate(xy),
                      np.concatenate(floor).astype(int),
                      sigma0_m**2 / (sigma0_m**2 + sigma**2))


@dataclass(frozen=True)
class WifiTrainConfig:
    """Training settings. Sizes are for ~1-2 thousand scans and ~200 access points."""

    labelled_fraction: float = 0.15  # of the labelled candidates of the training logs
    seed: int = 0
    labels: str = 'constant'  # scan positions between landmarks: a key of LABEL_FNS
    val_fraction: float = 0.2  # of the logs, held out for early stopping and calibration
    latent_dim: int = 16
    hidden: int = 256
    beta_kl: float = 1e-3  # weight of the KL term (per latent dimension, per scan)
    recon_weight: float = 3.0
    sup_weight: float = 1.0
    floor_weight: float = 0.3
    lr: float = 2e-3
    weight_decay: float = 1e-4
    batch_size: int = 128
    labelled_batch: int = 64
    max_epochs: int = 300
    min_epochs: int = 20
    patience: int = 40
    # Input augmentation (encoder input only) for other phones and missed APs.
    # Chosen on the held-out training logs (benchmarks/eval_wifi.py).
    rss_offset_db: float = 8.0  # std of a per-scan offset of every heard AP (phone gain)
    rss_noise_db: float = 4.0  # std of per-AP noise
    ap_dropout: float = 0.1  # probability of dropping a heard AP
    n_latent_samples: int = 32
    # The defaults below: the best on the validation split (benchmarks/eval_wifi.py, issue 18).
    # The input (core.wifi.vae.VaeInput): phone_offset brings the training scans to the most
    # common phone's gain (`phone_offsets`) and each scan at run time to it (an offset
    # estimator over the training scans); input_mask adds the heard flags to the input.
    phone_offset: bool = True
    input_mask: bool = False
    # The fix: 'head' (the regressor at the latent mean) or 'latent_neighbours' (among the
    # supervised training scans nearest in the latent space, those nearest in RSS:
    # core.wifi.vae.LatentNeighbours, with these settings; censor: the `censor_quantile` of
    # the training readings, what receivers barely report).
    regressor: str = 'latent_neighbours'
    neighbours_candidates: int = 20
    neighbours_offset: int = 10
    neighbours_k: int = 5
    censor_quantile: float = 0.01
    # Soft labels for the scans without a label (`soft_labels`): 'none'; 'anchors': the
    # position interpolated in time between the log's labelled scans before and after it;
    # 'track': its position on the landmark-interpolated track. Sigma of a soft label:
    # soft_speed_sigma (m/s) x the time to the nearest labelled scan (anchors) or landmark
    # (track); its weight soft_sigma0^2 / (soft_sigma0^2 + sigma^2).
    soft_labels: str = 'track'
    soft_speed_sigma: float = 0.3
    soft_sigma0_m: float = 3.0
    # An ensemble of networks with their own held-out logs (WifiEnsemble): 3 members gave
    # 2 % lower landmark p75 at 3 times the training and run-time cost.
    n_members: int = 1
    min_known_aps: int = DEFAULT_MIN_KNOWN_APS
    min_ap_scans: int = 2  # an AP enters the vocabulary when heard in this many scans
    # Novelty score (core.wifi.novelty): mean latent distance to this many nearest training
    # scans, over its quantile on the held-out logs' scans.
    novelty_k: int = 3
    novelty_quantile: float = 0.9
    threads: int = 1  # a tiny MLP: more intra-op threads only add sync cost on shared cores

    def __post_init__(self) -> None:
        if not 0.0 < self.labelled_fraction <= 1.0:
            raise ValueError(f'labelled_fraction must be in (0, 1], got {self.labelled_fraction}')
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f'val_fraction must be in (0, 1), got {self.val_fraction}')
        if self.labels not in LABEL_FNS:
            raise ValueError(f'labels must be one of {sorted(LABEL_FNS)}, got {self.labels!r}')
        if self.regressor not in REGRESSORS:
            raise ValueError(f'regressor must be one of {REGRESSORS}, got {self.regressor!r}')
        if self.n_members < 1:
            raise ValueError(f'n_members must be >= 1, got {self.n_members}')
        if self.soft_labels not in SOFT_LABELS:
            raise ValueError(f'soft_labels must be one of {SOFT_LABELS}, got '
                             f'{self.soft_labels!r}')


def _augment(x: torch.Tensor, cfg: WifiTrainConfig, span_db: float,
             gen: torch.Generator) -> torch.Tensor:
    """Perturb heard APs (normalised RSS x > 0): per-scan offset, per-AP noise, dropout; the
    encoder input of the result (with the heard flags if cfg.input_mask)."""
    heard = x > 0
    offset = torch.randn(x.shape[0], 1, generator=gen) * (cfg.rss_offset_db / span_db)
    noise = torch.randn(x.shape, generator=gen) * (cfg.rss_noise_db / span_db)
    keep = torch.rand(x.shape, generator=gen) >= cfg.ap_dropout
    out = torch.where(heard & keep, (x + offset + noise).clamp(0.0, 1.0), torch.zeros_like(x))
    return torch.cat([out, (out > 0).float()], dim=1) if cfg.input_mask else out


def _scan_metric(pred: ScanPredictions, floors: tuple[int, ...], xy: np.ndarray,
                 floor: np.ndarray) -> float:
    """Mean IPIN-style error of scans: horizontal error + 15 m per floor of floor error."""
    est_floor = np.asarray(floors)[np.argmax(pred.floor_prob, axis=1)]
    return float(np.mean(np.linalg.norm(pred.xy - xy, axis=1)
                         + FLOOR_PENALTY_M * np.abs(est_floor - floor)))


def _usable(table: ScanTable, vocab: ApVocabulary, min_known: int) -> np.ndarray:
    return np.array([vocab.known_count(s) >= min_known for s in table.scans], dtype=bool)


def labelled_subset(table: ScanTable, fraction: float, seed: int) -> np.ndarray:
    """(N,) bool: the seeded `fraction` of the table's labelled scans whose labels training
    may use (the same for every member of an ensemble)."""
    candidates = np.flatnonzero(table.labelled)
    out = np.zeros(len(table), bool)
    if len(candidates):
        n = max(1, int(round(fraction * len(candidates))))
        out[np.random.default_rng(seed).choice(candidates, n, replace=False)] = True
    return out


def train_wifi_vae(logs: Sequence[SensorLog], frame: LocalFrame,
                   config: WifiTrainConfig = WifiTrainConfig(),
                   progress: Callable[[str], None] | None = print,
                   label_fn: LabelFn | None = None) -> WifiModel | WifiEnsemble:
    """Train on `logs` (positions between landmarks from `label_fn`), seeded and repeatable.

    A seeded `labelled_fraction` of the scans between landmarks keeps its label. A seeded
    `val_fraction` of the logs (per floor group) is held out: it picks the epoch (early
    stopping on its labelled scans' mean error, all of them) and calibrates the covariance.
    The labelled scans of the other logs (and the soft labels, `soft_labels`) train the
    regressor; every scan of them trains the encoder and decoder. n_members > 1: an ensemble
    (`core.wifi.vae.WifiEnsemble`) of such networks, member i with seed + 1000 i for its
    held-out logs and initialisation, all with the same labelled scans.
    """
    cfg = config
    say = progress or (lambda _msg: None)
    if len(logs) < 2:
        raise ValueError(f'train_wifi_vae: need at least two logs (one held out), got {len(logs)}')
    table = scan_table(logs, frame, label_fn or LABEL_FNS[cfg.labels])
    labelled = labelled_subset(table, cfg.labelled_fraction, cfg.seed)
    if cfg.n_members == 1:
        return _train_member(logs, frame, table, labelled, cfg, cfg.seed, say)
    t_start = time.perf_counter()
    members = []
    for i in range(cfg.n_members):
        say(f'wifi_vae: ensemble member {i + 1} of {cfg.n_members}')
        members.append(_train_member(logs, frame, table, labelled, cfg, cfg.seed + 1000 * i,
                                     say))
    seconds = time.perf_counter() - t_start
    validation = {key: float(np.mean([m.meta['validation'][key] for m in members]))
                  for key in ('held_out_scan_error_m', 'held_out_cov_1sigma',
                              'held_out_cov_2sigma')}
    return WifiEnsemble(members, {'format': ENSEMBLE_FORMAT, 'config': asdict(cfg),
                                  'validation': {**validation, 'train_seconds': seconds},
                                  'training': {'seconds': seconds,
                                               'n_members': cfg.n_members}})


def _train_member(logs: Sequence[SensorLog], frame: LocalFrame, table: ScanTable,
                  labelled: np.ndarray, cfg: WifiTrainConfig, seed: int,
                  say: Callable[[str], None]) -> WifiModel:
    """One network: `seed` picks its held-out logs and its initialisation; `labelled` (N,)
    the table's scans whose labels it may use."""
    t_start = time.perf_counter()
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)

    val_logs = held_out_logs(logs, cfg.val_fraction, seed)
    is_val = val_logs[table.log_index]
    vocab = ApVocabulary.from_scans([s for s, v in zip(table.scans, is_val) if not v],
                                    cfg.min_ap_scans)
    usable = _usable(table, vocab, cfg.min_known_aps)
    train = table.subset(~is_val & usable)
    val = table.subset(is_val & usable & table.labelled)
    candidates = np.flatnonzero(train.labelled)
    lab_idx = np.flatnonzero(labelled[~is_val & usable])
    n_lab = len(lab_idx)
    if n_lab == 0 or len(val) < 10:
        raise ValueError(f'train_wifi_vae: {n_lab} labelled training scans and '
                         f'{len(val)} held-out ones (need >= 1 and >= 10)')
    floors = tuple(sorted({int(f) for f in train.floor[train.labelled]}
                          | {int(f) for f in val.floor}))
    floor_id = {f: i for i, f in enumerate(floors)}
    xy_mean = train.xy[lab_idx].mean(axis=0)
    xy_scale = float(max(train.xy[lab_idx].std(axis=0).max(), 1.0))

    dbm = vocab.matrix(table.scans).astype(np.float64)
    offsets, phone_db = None, {}
    if cfg.phone_offset:
        groups = phone_groups(logs)
        group_db = phone_offsets(table, dbm, groups)
        dbm = shift_heard(dbm, group_db[groups[table.log_index]], vocab.missing_dbm)
        offsets = RssOffsetEstimator(dbm[~is_val & usable], missing_dbm=vocab.missing_dbm)
        phone_db = {logs[i].phone_model or Path(logs[i].path).name: float(group_db[g])
                    for i, g in enumerate(groups)}
        say(f'wifi_vae: phone offsets (dB) {sorted(set(phone_db.items()))}')
    net_input = VaeInput(vocab, offsets, cfg.input_mask)
    # Training scans as read on the reference gain; held-out ones as at run time (each
    # brought to it by the offset estimator).
    rss_all = torch.from_numpy(vocab.normalise(dbm[~is_val & usable]))
    soft = soft_labels(train, lab_idx, cfg.soft_labels,
                       [landmarks_of(log, frame).t for log in logs], cfg.soft_speed_sigma,
                       cfg.soft_sigma0_m)
    sup_idx = np.concatenate([lab_idx, soft.idx])  # the scans the regressor learns from
    sup_xy = np.concatenate([train.xy[lab_idx], soft.xy])
    sup_floor = np.concatenate([train.floor[lab_idx], soft.floor])
    sup_weight = np.concatenate([np.ones(len(lab_idx)), soft.weight])
    rss_lab = rss_all[sup_idx]
    y_lab = torch.from_numpy(((sup_xy - xy_mean) / xy_scale).astype(np.float32))
    f_lab = torch.tensor([floor_id.get(int(f), 0) for f in sup_floor])
    w_lab = torch.from_numpy(sup_weight.astype(np.float32))
    val_dbm = vocab.matrix(val.scans).astype(np.float64)  # as read: the run-time input
    x_val = torch.from_numpy(net_input.features(val_dbm))
    span = vocab.strongest_dbm - vocab.missing_dbm
    say(f'wifi_vae: {len(vocab)} APs, {len(train)} training scans ({n_lab} labelled of '
        f'{len(candidates)}, {len(soft.idx)} soft labels of mean weight '
        f'{float(np.mean(soft.weight)) if len(soft.idx) else 0:.2f}), {len(val)} held-out '
        f'labelled scans from {int(val_logs.sum())} logs, floors {list(floors)}')

    train_dbm = dbm[~is_val & usable]
    censor = float(np.quantile(train_dbm[train_dbm > vocab.missing_dbm], cfg.censor_quantile))
    # The latent regressor looks up every training log, the held-out ones too (their labelled
    # scans and soft labels as the others'); a held-out scan is then located (for the
    # calibration) without the scans of its own log.
    held = table.subset(is_val & usable)
    held_hard = np.flatnonzero(labelled[is_val & usable])
    held_soft = soft_labels(held, held_hard, cfg.soft_labels,
                            [landmarks_of(log, frame).t for log in logs], cfg.soft_speed_sigma,
                            cfg.soft_sigma0_m)
    held_sup = np.concatenate([held_hard, held_soft.idx])
    ref_dbm = np.concatenate([train_dbm[sup_idx], dbm[is_val & usable][held_sup]])
    ref_xy = np.concatenate([sup_xy, held.xy[held_hard], held_soft.xy])
    ref_floor = np.array([floor_id.get(int(f), 0) for f in np.concatenate(
        [sup_floor, held.floor[held_hard], held_soft.floor])])
    ref_weight = np.concatenate([sup_weight, np.ones(len(held_hard)), held_soft.weight])
    ref_log = np.concatenate([train.log_index[sup_idx], held.log_index[held_sup]])

    def neighbours_of(model: WifiVae) -> LatentNeighbours | None:
        """The latent regressor over the supervised scans (None: the head)."""
        if cfg.regressor != 'latent_neighbours':
            return None
        x = torch.from_numpy(net_input.features(ref_dbm, correct=False))
        p = predict_scans(model, x, eps_val, xy_mean, xy_scale)
        return LatentNeighbours(p.latent, ref_dbm, ref_xy, ref_floor, ref_weight,
                                cfg.neighbours_candidates, cfg.neighbours_offset,
                                cfg.neighbours_k, censor, missing_dbm=vocab.missing_dbm)

    net = WifiVae(len(vocab), len(floors), cfg.latent_dim, cfg.hidden, net_input.width)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    eps_val = torch.from_numpy(fixed_latent_samples(cfg.n_latent_samples, cfg.latent_dim))
    best = (math.inf, 0, copy.deepcopy(net.state_dict()))
    history: list[dict] = []
    n_batches = max(1, math.ceil(len(rss_all) / cfg.batch_size))
    for epoch in range(1, cfg.max_epochs + 1):
        net.train()
        order = torch.randperm(len(rss_all), generator=gen)
        sums = np.zeros(4)
        for b in range(n_batches):
            xb = rss_all[order[b * cfg.batch_size:(b + 1) * cfg.batch_size]]
            li = torch.randint(len(rss_lab), (min(cfg.labelled_batch, len(rss_lab)),),
                               generator=gen)
            x_in = torch.cat([xb, rss_lab[li]])
            mu, logvar = net.encode(_augment(x_in, cfg, span, gen))
            z = mu + torch.exp(0.5 * logvar) * torch.randn(mu.shape, generator=gen)
            recon = F.binary_cross_entropy_with_logits(net.decoder(z), x_in)
            kl = -0.5 * torch.mean(torch.sum(1 + logvar - mu**2 - logvar.exp(), dim=1))
            out = net.regressor(z[len(xb):])
            w = w_lab[li] / w_lab[li].mean()
            sup = (w * F.mse_loss(out[:, :2], y_lab[li], reduction='none').sum(1)).mean()
            floor_ce = (w * F.cross_entropy(out[:, 2:], f_lab[li], reduction='none')).mean()
            loss = (cfg.recon_weight * recon + cfg.beta_kl * kl + cfg.sup_weight * sup
                    + cfg.floor_weight * floor_ce)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sums += [loss.item(), recon.item(), sup.item(), floor_ce.item()]
        net.eval()  # early stopping on the head: it shapes the latent space
        val_err = _scan_metric(predict_scans(net, x_val, eps_val, xy_mean, xy_scale), floors,
                               val.xy, val.floor)
        loss, recon, sup, floor_ce = (float(v) for v in sums / n_batches)
        history.append({'epoch': epoch, 'loss': loss, 'recon': recon, 'sup': sup,
                        'floor_ce': floor_ce, 'val_error_m': val_err})
        if val_err < best[0]:
            best = (val_err, epoch, copy.deepcopy(net.state_dict()))
        if epoch % 25 == 0 or epoch == 1:
            say(f'wifi_vae: epoch {epoch:3d} loss {loss:.4f} (recon {recon:.4f}, sup {sup:.4f}, '
                f'floor {floor_ce:.3f}), held-out error {val_err:.2f} m')
        if epoch >= cfg.min_epochs and epoch - best[1] >= cfg.patience:
            break

    net.load_state_dict(best[2])
    net.eval()
    neighbours = neighbours_of(net)
    val_pred = predict_scans(net, x_val, eps_val, xy_mean, xy_scale, neighbours, val_dbm,
                             exclude=val.log_index[:, None] == ref_log[None, :])
    calibration = calibrate_covariance(val_pred.xy - val.xy, val_pred.raw_cov)
    cov1, cov2 = coverage(val_pred.xy - val.xy, calibration.apply(val_pred.raw_cov))
    x_train = torch.from_numpy(net_input.from_normalised(rss_all.numpy()))
    train_latents = predict_scans(net, x_train, eps_val, xy_mean, xy_scale).latent
    held_dbm = vocab.matrix(held.scans).astype(np.float64)
    x_held = torch.from_numpy(net_input.features(held_dbm))
    scorer, novelty_stats = NoveltyScorer.fit(
        train_latents, predict_scans(net, x_held, eps_val, xy_mean, xy_scale).latent,
        cfg.novelty_k, cfg.novelty_quantile)
    seconds = time.perf_counter() - t_start
    say(f'wifi_vae: best epoch {best[1]} (held-out error {best[0]:.2f} m), calibration '
        f'scale {calibration.scale:.3g} base {math.sqrt(calibration.base_var_m2):.2f} m, '
        f'{seconds:.1f} s')
    meta = {
        'format': META_FORMAT,
        'arch': {'n_aps': len(vocab), 'n_floors': len(floors), 'latent_dim': cfg.latent_dim,
                 'hidden': cfg.hidden, 'n_inputs': net_input.width},
        'vocabulary': vocab.to_dict(),
        'input': net_input.meta(),
        'regressor': ({'kind': 'head'} if neighbours is None else
                      {'kind': 'latent_neighbours', **neighbours.meta()}),
        'phone_offsets_db': phone_db,
        'floors': list(floors),
        'xy_mean': [float(v) for v in xy_mean],
        'xy_scale': xy_scale,
        'calibration': calibration.to_dict(),
        'novelty': scorer.meta(**novelty_stats),
        'min_known_aps': cfg.min_known_aps,
        'n_latent_samples': cfg.n_latent_samples,
        'frame': frame.to_dict(),
        'config': asdict(cfg),
        'validation': {'held_out_scan_error_m': best[0], 'best_epoch': best[1],
                       'held_out_cov_1sigma': cov1, 'held_out_cov_2sigma': cov2,
                       'n_held_out_scans': len(val), 'train_seconds': seconds},
        'training': {'seed': seed, 'best_epoch': best[1], 'best_val_error_m': best[0],
                     'seconds': seconds,
                     'n_scans': len(train), 'n_labelled': n_lab, 'n_val': len(val),
                     'n_soft_labels': len(soft.idx),
                     'val_logs': [logs[i].path for i in np.flatnonzero(val_logs)],
                     'history': history},
    }
    return WifiModel(weights_of(net), meta, train_latents,
                     None if offsets is None else offsets.fingerprints_dbm, neighbours,
                     eps_val.numpy())


def fit_knn(logs: Sequence[SensorLog], frame: LocalFrame, k: int = 5,
            min_known_aps: int = DEFAULT_MIN_KNOWN_APS,
            labels: str = 'constant', label_fn: LabelFn | None = None,
            phone_offset: bool = False, censor_quantile: float | None = None) -> KnnLocator:
    """kNN on every labelled scan of `logs` (positions from LABEL_FNS[labels] unless
    `label_fn`); covariance calibrated on leave-one-log-out predictions. phone_offset: the
    fingerprints brought to the most common phone's gain (`phone_offsets`) and each scan to it
    at run time (`features.RssOffsetEstimator` over the fingerprints). censor_quantile: a
    missing or weaker reading counts as this quantile of the fingerprints' readings."""
    table = scan_table(logs, frame, label_fn or LABEL_FNS[labels])
    vocab = ApVocabulary.from_scans(table.scans)
    keep = table.labelled & np.array([vocab.known_count(s) >= min_known_aps for s in table.scans])
    lab = table.subset(keep)
    if len(np.unique(lab.log_index)) < 2:
        raise ValueError('fit_knn: need labelled scans from at least two logs to calibrate')
    fp = vocab.matrix(lab.scans).astype(np.float64)
    offsets = None
    if phone_offset:
        groups = phone_groups(logs)
        fp = shift_heard(fp, phone_offsets(lab, fp, groups)[groups[lab.log_index]],
                         vocab.missing_dbm)
        offsets = RssOffsetEstimator(fp, missing_dbm=vocab.missing_dbm)
    censor = (None if censor_quantile is None
              else float(np.quantile(fp[fp > vocab.missing_dbm], censor_quantile)))
    loc = KnnLocator(vocab, fp, lab.xy, lab.floor, k, min_known_aps=min_known_aps,
                     censor_dbm=censor)
    # Leave-one-log-out, each scan brought to the reference gain by the other logs' scans.
    exclude = lab.log_index[:, None] == lab.log_index[None, :]
    queries = fp
    if offsets is not None:
        queries = np.empty_like(fp)
        for i in np.unique(lab.log_index):
            mine = lab.log_index == i
            queries[mine] = RssOffsetEstimator(fp[~mine], offsets.neighbours,
                                               offsets.max_offset_db,
                                               offsets.missing_dbm).correct(
                vocab.matrix([s for s, m in zip(lab.scans, mine) if m]))
    held_out = loc.predict_dbm(queries, exclude=exclude)
    loc.calibration = calibrate_covariance(held_out.xy - lab.xy, held_out.raw_cov)
    loc.offsets = offsets
    return loc
