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

import numpy as np
import torch
from torch.nn import functional as F

from ipin_loc_msgs_py.frame import LocalFrame
from ipin_loc_msgs_py.wifi_scan import WifiScan

from ipin_loc_nodes.core.wifi.features import (
    DEFAULT_MIN_KNOWN_APS,
    ApVocabulary,
    calibrate_covariance,
    coverage,
)
from ipin_loc_nodes.core.wifi.knn import KnnLocator
from ipin_loc_nodes.core.wifi.novelty import NoveltyScorer
from ipin_loc_nodes.core.wifi.vae import (
    META_FORMAT,
    SAMPLE_SEED,
    ScanPredictions,
    WifiModel,
    WifiVae,
    predict_scans,
)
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


def _augment(x: torch.Tensor, cfg: WifiTrainConfig, span_db: float,
             gen: torch.Generator) -> torch.Tensor:
    """Perturb heard APs (normalised RSS > 0): per-scan offset, per-AP noise, dropout."""
    heard = x > 0
    offset = torch.randn(x.shape[0], 1, generator=gen) * (cfg.rss_offset_db / span_db)
    noise = torch.randn(x.shape, generator=gen) * (cfg.rss_noise_db / span_db)
    keep = torch.rand(x.shape, generator=gen) >= cfg.ap_dropout
    return torch.where(heard & keep, (x + offset + noise).clamp(0.0, 1.0), torch.zeros_like(x))


def _scan_metric(pred: ScanPredictions, floors: tuple[int, ...], xy: np.ndarray,
                 floor: np.ndarray) -> float:
    """Mean IPIN-style error of scans: horizontal error + 15 m per floor of floor error."""
    est_floor = np.asarray(floors)[np.argmax(pred.floor_prob, axis=1)]
    return float(np.mean(np.linalg.norm(pred.xy - xy, axis=1)
                         + FLOOR_PENALTY_M * np.abs(est_floor - floor)))


def _usable(table: ScanTable, vocab: ApVocabulary, min_known: int) -> np.ndarray:
    return np.array([vocab.known_count(s) >= min_known for s in table.scans], dtype=bool)


def train_wifi_vae(logs: Sequence[SensorLog], frame: LocalFrame,
                   config: WifiTrainConfig = WifiTrainConfig(),
                   progress: Callable[[str], None] | None = print,
                   label_fn: LabelFn | None = None) -> WifiModel:
    """Train on `logs` (positions between landmarks from `label_fn`), seeded and repeatable.

    A seeded `val_fraction` of the logs (per floor group) is held out: it picks the epoch
    (early stopping on its mean scan error) and calibrates the covariance. Of the other logs'
    labelled candidates, a seeded `labelled_fraction` trains the regressor; every scan of them
    trains the encoder and decoder.
    """
    cfg = config
    say = progress or (lambda _msg: None)
    t_start = time.perf_counter()
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)

    if len(logs) < 2:
        raise ValueError(f'train_wifi_vae: need at least two logs (one held out), got {len(logs)}')
    val_logs = held_out_logs(logs, cfg.val_fraction, cfg.seed)
    table = scan_table(logs, frame, label_fn or LABEL_FNS[cfg.labels])
    is_val = val_logs[table.log_index]
    vocab = ApVocabulary.from_scans([s for s, v in zip(table.scans, is_val) if not v],
                                    cfg.min_ap_scans)
    usable = _usable(table, vocab, cfg.min_known_aps)
    train = table.subset(~is_val & usable)
    val = table.subset(is_val & usable & table.labelled)
    candidates = np.flatnonzero(train.labelled)
    n_lab = max(1, int(round(cfg.labelled_fraction * len(candidates))))
    if len(candidates) == 0 or len(val) < 10:
        raise ValueError(f'train_wifi_vae: {len(candidates)} labelled training scans and '
                         f'{len(val)} held-out ones (need >= 1 and >= 10)')
    lab_idx = np.sort(rng.choice(candidates, n_lab, replace=False))
    floors = tuple(sorted({int(f) for f in train.floor[train.labelled]}
                          | {int(f) for f in val.floor}))
    floor_id = {f: i for i, f in enumerate(floors)}
    xy_mean = train.xy[lab_idx].mean(axis=0)
    xy_scale = float(max(train.xy[lab_idx].std(axis=0).max(), 1.0))

    x_all = torch.from_numpy(vocab.normalise(vocab.matrix(train.scans)))
    x_lab = x_all[lab_idx]
    y_lab = torch.from_numpy(((train.xy[lab_idx] - xy_mean) / xy_scale).astype(np.float32))
    f_lab = torch.tensor([floor_id[int(f)] for f in train.floor[lab_idx]])
    x_val = torch.from_numpy(vocab.normalise(vocab.matrix(val.scans)))
    span = vocab.strongest_dbm - vocab.missing_dbm
    say(f'wifi_vae: {len(vocab)} APs, {len(train)} training scans ({n_lab} labelled of '
        f'{len(candidates)}), {len(val)} held-out labelled scans from {int(val_logs.sum())} logs, '
        f'floors {list(floors)}')

    net = WifiVae(len(vocab), len(floors), cfg.latent_dim, cfg.hidden)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    eps_val = torch.randn(cfg.n_latent_samples, cfg.latent_dim,
                          generator=torch.Generator().manual_seed(SAMPLE_SEED))
    best = (math.inf, 0, copy.deepcopy(net.state_dict()))
    history: list[dict] = []
    n_batches = max(1, math.ceil(len(x_all) / cfg.batch_size))
    for epoch in range(1, cfg.max_epochs + 1):
        net.train()
        order = torch.randperm(len(x_all), generator=gen)
        sums = np.zeros(4)
        for b in range(n_batches):
            xb = x_all[order[b * cfg.batch_size:(b + 1) * cfg.batch_size]]
            li = torch.randint(len(x_lab), (min(cfg.labelled_batch, len(x_lab)),), generator=gen)
            x_in = torch.cat([xb, x_lab[li]])
            mu, logvar = net.encode(_augment(x_in, cfg, span, gen))
            z = mu + torch.exp(0.5 * logvar) * torch.randn(mu.shape, generator=gen)
            recon = F.binary_cross_entropy_with_logits(net.decoder(z), x_in)
            kl = -0.5 * torch.mean(torch.sum(1 + logvar - mu**2 - logvar.exp(), dim=1))
            out = net.regressor(z[len(xb):])
            sup = F.mse_loss(out[:, :2], y_lab[li], reduction='none').sum(1).mean()
            floor_ce = F.cross_entropy(out[:, 2:], f_lab[li])
            loss = (cfg.recon_weight * recon + cfg.beta_kl * kl + cfg.sup_weight * sup
                    + cfg.floor_weight * floor_ce)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sums += [loss.item(), recon.item(), sup.item(), floor_ce.item()]
        net.eval()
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
    val_pred = predict_scans(net, x_val, eps_val, xy_mean, xy_scale)
    calibration = calibrate_covariance(val_pred.xy - val.xy, val_pred.raw_cov)
    cov1, cov2 = coverage(val_pred.xy - val.xy, calibration.apply(val_pred.raw_cov))
    train_latents = predict_scans(net, x_all, eps_val, xy_mean, xy_scale).latent
    x_held = torch.from_numpy(vocab.normalise(vocab.matrix(table.subset(is_val & usable).scans)))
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
                 'hidden': cfg.hidden},
        'vocabulary': vocab.to_dict(),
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
        'training': {'best_epoch': best[1], 'best_val_error_m': best[0], 'seconds': seconds,
                     'n_scans': len(train), 'n_labelled': n_lab, 'n_val': len(val),
                     'val_logs': [logs[i].path for i in np.flatnonzero(val_logs)],
                     'history': history},
    }
    return WifiModel(net, meta, train_latents)


def fit_knn(logs: Sequence[SensorLog], frame: LocalFrame, k: int = 5,
            min_known_aps: int = DEFAULT_MIN_KNOWN_APS,
            labels: str = 'constant', label_fn: LabelFn | None = None) -> KnnLocator:
    """kNN on every labelled scan of `logs` (positions from LABEL_FNS[labels] unless
    `label_fn`); covariance calibrated on leave-one-log-out predictions."""
    table = scan_table(logs, frame, label_fn or LABEL_FNS[labels])
    vocab = ApVocabulary.from_scans(table.scans)
    keep = table.labelled & np.array([vocab.known_count(s) >= min_known_aps for s in table.scans])
    lab = table.subset(keep)
    if len(np.unique(lab.log_index)) < 2:
        raise ValueError('fit_knn: need labelled scans from at least two logs to calibrate')
    fp = vocab.matrix(lab.scans)
    loc = KnnLocator(vocab, fp, lab.xy, lab.floor, k, min_known_aps=min_known_aps)
    held_out = loc.predict_dbm(fp, exclude=lab.log_index[:, None] == lab.log_index[None, :])
    loc.calibration = calibrate_covariance(held_out.xy - lab.xy, held_out.raw_cov)
    return loc
