"""Semi-supervised VAE WiFi locator (after Antsfeld et al.): RSS vector -> latent -> position.

The encoder maps a normalised RSS vector to a Gaussian latent; the decoder reconstructs the
vector from it (trained on every training scan, labelled or not), and the regressor maps the
latent to (x, y) and floor logits (trained on the labelled fraction only). The per-fix
covariance is the spread of the regressor over fixed latent samples, calibrated on held-out
training logs so the 1- and 2-sigma ellipses hold 39.3 % and 86.5 % of the errors.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from ipin_loc_msgs_py.local_frame import LocalFrame
from ipin_loc_msgs_py.wifi_scan import WifiScan

from ipin_loc_nodes.core.getsensordata import SensorLog
from ipin_loc_nodes.core.metrics import FLOOR_PENALTY_M
from ipin_loc_nodes.core.wifi_features import (
    DEFAULT_MIN_KNOWN_APS, LABEL_FNS, ApVocabulary, CovCalibration, LabelFn, ScanTable,
    WifiFix, calibrate_covariance, coverage, scan_table, split_logs)

__all__ = ['WifiFix', 'WifiLocator', 'WifiModel', 'WifiTrainConfig', 'WifiVae', 'load_wifi',
           'train_wifi_vae']

META_FORMAT = 'ipin-loc wifi_vae 1'
SAMPLE_SEED = 1234  # the fixed latent samples of the covariance: same fixes on every load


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
    # Chosen on the held-out training logs (mean scan error 6.6 m vs 9.5 m without any).
    rss_offset_db: float = 8.0  # std of a per-scan offset of every heard AP (phone gain)
    rss_noise_db: float = 4.0  # std of per-AP noise
    ap_dropout: float = 0.1  # probability of dropping a heard AP
    n_latent_samples: int = 32
    min_known_aps: int = DEFAULT_MIN_KNOWN_APS
    min_ap_scans: int = 2  # an AP enters the vocabulary when heard in this many scans
    threads: int = 1  # a tiny MLP: more intra-op threads only add sync cost on shared cores

    def __post_init__(self) -> None:
        if not 0.0 < self.labelled_fraction <= 1.0:
            raise ValueError(f'labelled_fraction must be in (0, 1], got {self.labelled_fraction}')
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f'val_fraction must be in (0, 1), got {self.val_fraction}')
        if self.labels not in LABEL_FNS:
            raise ValueError(f'labels must be one of {sorted(LABEL_FNS)}, got {self.labels!r}')


class WifiVae(nn.Module):
    """Encoder (RSS -> latent mean, log-variance), decoder (latent -> RSS logits), regressor
    (latent -> standardised x, y and floor logits)."""

    def __init__(self, n_aps: int, n_floors: int, latent_dim: int, hidden: int) -> None:
        super().__init__()
        half = hidden // 2
        self.encoder = nn.Sequential(nn.Linear(n_aps, hidden), nn.ELU(), nn.Linear(hidden, half),
                                     nn.ELU(), nn.Linear(half, 2 * latent_dim))
        self.decoder = nn.Sequential(nn.Linear(latent_dim, half), nn.ELU(),
                                     nn.Linear(half, hidden), nn.ELU(), nn.Linear(hidden, n_aps))
        self.regressor = nn.Sequential(nn.Linear(latent_dim, half), nn.ELU(),
                                       nn.Linear(half, half), nn.ELU(),
                                       nn.Linear(half, 2 + n_floors))

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, logvar = self.encoder(x).chunk(2, dim=-1)
        return mu, logvar.clamp(-12.0, 6.0)


@dataclass
class WifiModel:
    """A trained locator: the network's state dict and JSON-able meta (vocabulary, floors,
    position normalisation, calibration, config, training record)."""

    net: WifiVae
    meta: dict

    def model_state(self) -> tuple[dict[str, torch.Tensor], dict]:
        return {k: v.detach().clone() for k, v in self.net.state_dict().items()}, copy.deepcopy(
            self.meta)

    @property
    def vocab(self) -> ApVocabulary:
        return ApVocabulary.from_dict(self.meta['vocabulary'])

    @property
    def floors(self) -> tuple[int, ...]:
        return tuple(self.meta['floors'])


def load_wifi(state_dict: dict[str, torch.Tensor], meta: dict) -> WifiModel:
    """The inverse of `WifiModel.model_state`; checks the format and the tensor shapes."""
    if meta.get('format') != META_FORMAT:
        raise ValueError(f'not a wifi_vae model: format {meta.get("format")!r}, '
                         f'expected {META_FORMAT!r}')
    arch = meta['arch']
    net = WifiVae(arch['n_aps'], arch['n_floors'], arch['latent_dim'], arch['hidden'])
    net.load_state_dict(state_dict)  # raises on missing, unexpected or mis-shaped tensors
    net.eval()
    return WifiModel(net, copy.deepcopy(meta))


@dataclass(frozen=True)
class _Predictions:
    xy: np.ndarray  # (N, 2) metres
    floor_prob: np.ndarray  # (N, F)
    raw_cov: np.ndarray  # (N, 2, 2) m^2, before calibration


def _predict(net: WifiVae, x: torch.Tensor, eps: torch.Tensor, xy_mean: np.ndarray,
             xy_scale: float) -> _Predictions:
    """Point fix from the latent mean, raw covariance from the regressor over latent samples."""
    with torch.inference_mode():
        mu, logvar = net.encode(x)
        out = net.regressor(mu)
        z = mu[:, None] + torch.exp(0.5 * logvar)[:, None] * eps[None]  # (N, K, L)
        samples = net.regressor(z)[..., :2].double() * xy_scale  # (N, K, 2)
        dev = samples - samples.mean(dim=1, keepdim=True)
        raw_cov = torch.einsum('nki,nkj->nij', dev, dev) / max(eps.shape[0] - 1, 1)
        xy = out[:, :2].double().numpy() * xy_scale + xy_mean
        floor_prob = torch.softmax(out[:, 2:], dim=-1).double().numpy()
    return _Predictions(xy, floor_prob, raw_cov.numpy() + 1e-6 * np.eye(2))


class WifiLocator:
    """Streaming locator: one scan in, one `WifiFix` out."""

    def __init__(self, model: WifiModel) -> None:
        self.net = model.net.eval()
        meta = model.meta
        self.vocab = model.vocab
        self.floors = model.floors
        self.xy_mean = np.asarray(meta['xy_mean'], float)
        self.xy_scale = float(meta['xy_scale'])
        self.calibration = CovCalibration.from_dict(meta['calibration'])
        self.min_known_aps = int(meta['min_known_aps'])
        gen = torch.Generator().manual_seed(SAMPLE_SEED)
        self.eps = torch.randn(int(meta['n_latent_samples']), meta['arch']['latent_dim'],
                               generator=gen)

    def locate(self, scan: WifiScan) -> WifiFix:
        n_known = self.vocab.known_count(scan)
        if n_known < self.min_known_aps:
            return WifiFix.invalid(scan.stamp, n_known)
        x = torch.from_numpy(self.vocab.normalise(self.vocab.vector(scan))[None])
        p = _predict(self.net, x, self.eps, self.xy_mean, self.xy_scale)
        probs = p.floor_prob[0]
        return WifiFix(scan.stamp, float(p.xy[0, 0]), float(p.xy[0, 1]),
                       self.floors[int(np.argmax(probs))], self.calibration.apply(p.raw_cov[0]),
                       True, {f: float(q) for f, q in zip(self.floors, probs)}, n_known)


def _augment(x: torch.Tensor, cfg: WifiTrainConfig, span_db: float,
             gen: torch.Generator) -> torch.Tensor:
    """Perturb heard APs (normalised RSS > 0): per-scan offset, per-AP noise, dropout."""
    heard = x > 0
    offset = torch.randn(x.shape[0], 1, generator=gen) * (cfg.rss_offset_db / span_db)
    noise = torch.randn(x.shape, generator=gen) * (cfg.rss_noise_db / span_db)
    keep = torch.rand(x.shape, generator=gen) >= cfg.ap_dropout
    return torch.where(heard & keep, (x + offset + noise).clamp(0.0, 1.0), torch.zeros_like(x))


def _scan_metric(pred: _Predictions, floors: tuple[int, ...], xy: np.ndarray,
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
    val_logs = split_logs(logs, cfg.val_fraction, cfg.seed)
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
        val_err = _scan_metric(_predict(net, x_val, eps_val, xy_mean, xy_scale), floors,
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
    val_pred = _predict(net, x_val, eps_val, xy_mean, xy_scale)
    calibration = calibrate_covariance(val_pred.xy - val.xy, val_pred.raw_cov)
    cov1, cov2 = coverage(val_pred.xy - val.xy, calibration.apply(val_pred.raw_cov))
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
    return WifiModel(net, meta)
