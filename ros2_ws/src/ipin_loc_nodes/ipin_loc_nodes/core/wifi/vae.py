"""Semi-supervised VAE WiFi locator (after Antsfeld et al.): RSS vector -> latent -> position.

The encoder maps a normalised RSS vector to a Gaussian latent; the decoder reconstructs the
vector from it (trained on every training scan, labelled or not), and the regressor maps the
latent to (x, y) and floor logits (trained on the labelled fraction only). The per-fix
covariance is the spread of the regressor over fixed latent samples, calibrated on held-out
training logs so the 1- and 2-sigma ellipses hold 39.3 % and 86.5 % of the errors. Training
lives in `offline.wifi_training`.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import nn

from ipin_loc_msgs_py.wifi_scan import WifiScan

from ipin_loc_nodes.core.types import WifiFix
from ipin_loc_nodes.core.wifi.features import ApVocabulary, CovCalibration
from ipin_loc_nodes.core.wifi.novelty import LATENTS_KEY, NoveltyConfig, NoveltyScorer, inflate

META_FORMAT = 'ipin-loc wifi_vae 1'
SAMPLE_SEED = 1234  # the fixed latent samples of the covariance: same fixes on every load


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
    position normalisation, calibration, config, training record, novelty reference), and the
    latents of the training scans the novelty score compares with (None: bundles before it)."""

    net: WifiVae
    meta: dict
    novelty_latents: np.ndarray | None = None

    def model_state(self) -> tuple[dict[str, torch.Tensor], dict]:
        state = {k: v.detach().clone() for k, v in self.net.state_dict().items()}
        if self.novelty_latents is not None:
            state[LATENTS_KEY] = torch.from_numpy(np.asarray(self.novelty_latents, np.float32))
        return state, copy.deepcopy(self.meta)

    def novelty_scorer(self) -> NoveltyScorer | None:
        """The fitted novelty score, or None for a bundle trained without one."""
        if self.novelty_latents is None or 'novelty' not in self.meta:
            return None
        return NoveltyScorer.from_meta(self.novelty_latents, self.meta['novelty'])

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
    state = dict(state_dict)
    latents = state.pop(LATENTS_KEY, None)
    net = WifiVae(arch['n_aps'], arch['n_floors'], arch['latent_dim'], arch['hidden'])
    net.load_state_dict(state)  # raises on missing, unexpected or mis-shaped tensors
    net.eval()
    return WifiModel(net, copy.deepcopy(meta),
                     None if latents is None else latents.double().numpy())


@dataclass(frozen=True)
class ScanPredictions:
    xy: np.ndarray  # (N, 2) metres
    floor_prob: np.ndarray  # (N, F)
    raw_cov: np.ndarray  # (N, 2, 2) m^2, before calibration
    latent: np.ndarray  # (N, L) the encoder's latent means


def predict_scans(net: WifiVae, x: torch.Tensor, eps: torch.Tensor, xy_mean: np.ndarray,
                  xy_scale: float) -> ScanPredictions:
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
    return ScanPredictions(xy, floor_prob, raw_cov.numpy() + 1e-6 * np.eye(2),
                           mu.double().numpy())


class VaeLocator:
    """Streaming locator: one scan in, one `WifiFix` out. With a novelty score in the model,
    each fix's covariance is inflated by its novelty (core.wifi.novelty), or the fix rejected
    and counted in `novelty_rejected`."""

    def __init__(self, model: WifiModel, novelty: NoveltyConfig = NoveltyConfig()) -> None:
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
        self.novelty = novelty
        self.scorer = model.novelty_scorer()
        self.novelty_rejected = 0

    def locate(self, scan: WifiScan) -> WifiFix:
        n_known = self.vocab.known_count(scan)
        if n_known < self.min_known_aps:
            return WifiFix.invalid(scan.stamp, n_known)
        x = torch.from_numpy(self.vocab.normalise(self.vocab.vector(scan))[None])
        p = predict_scans(self.net, x, self.eps, self.xy_mean, self.xy_scale)
        probs = p.floor_prob[0]
        ratio = math.nan if self.scorer is None else self.scorer.ratio(p.latent[0])
        if self.novelty.rejects(ratio):
            self.novelty_rejected += 1
            return replace(WifiFix.invalid(scan.stamp, n_known), novelty=ratio)
        cov = inflate(self.calibration.apply(p.raw_cov[0]), ratio, self.novelty)
        return WifiFix(scan.stamp, float(p.xy[0, 0]), float(p.xy[0, 1]),
                       self.floors[int(np.argmax(probs))], cov,
                       True, {f: float(q) for f, q in zip(self.floors, probs)}, n_known, ratio)
