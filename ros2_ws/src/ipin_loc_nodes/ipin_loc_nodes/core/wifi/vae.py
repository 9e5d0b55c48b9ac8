"""Semi-supervised VAE WiFi locator (after Antsfeld et al.): RSS vector -> latent -> position.

The encoder maps a scan's input (`VaeInput`: the RSS vector brought to the reference phone's
gain, normalised, and optionally which APs were heard) to a Gaussian latent; the decoder
reconstructs the normalised RSS from it (trained on every training scan, labelled or not), and
the regressor maps the latent to (x, y) and floor logits (trained on the labelled fraction
only). The per-fix covariance is the spread of the regressor over fixed latent samples,
calibrated on held-out training logs so the 1- and 2-sigma ellipses hold 39.3 % and 86.5 % of
the errors. The network's whole run-time computation is `WifiVae.runtime_forward`
(core.wifi.vae_net, torch, for training: `offline.wifi_training`); the run time (this module)
computes it with the numpy twin `core.nn_infer.WifiVaeNet` and imports no torch.
"""

from __future__ import annotations

import copy
import math
from collections import Counter
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
from scipy.spatial.distance import cdist

from ipin_loc_msgs_py.wifi_scan import WifiScan

from ipin_loc_nodes.core import nn_infer
from ipin_loc_nodes.core.types import WifiFix
from ipin_loc_nodes.core.wifi.features import (
    MISSING_DBM,
    ApVocabulary,
    CovCalibration,
    RssOffsetEstimator,
    clean_scan,
    mean_common_difference,
    median_offset,
    shift_heard,
)
from ipin_loc_nodes.core.wifi.novelty import LATENTS_KEY, NoveltyConfig, NoveltyScorer, inflate

META_FORMAT = 'ipin-loc wifi_vae 2'
READ_FORMATS = ('ipin-loc wifi_vae 1', META_FORMAT)  # 1: raw RSS input, no offsets
SAMPLE_SEED = 1234  # the fixed latent samples of the covariance: same fixes on every load
LATENT_SAMPLES_KEY = 'latent_samples'  # those samples (K, L) in the state (older: derived)
LOGVAR_RANGE = (-12.0, 6.0)  # the encoder's log-variance is clamped to it
OFFSET_FINGERPRINTS_KEY = 'offset_fingerprints_dbm'  # the offset estimator's reference scans
NEIGHBOURS_PREFIX = 'neighbours.'  # the latent regressor's arrays in the state
ENSEMBLE_FORMAT = 'ipin-loc wifi_vae ensemble 1'
MEMBER_PREFIX = 'member{}.'  # member i's tensors in an ensemble's state


@dataclass(frozen=True)
class VaeInput:
    """What the encoder sees of a scan: its dBm vector (ApVocabulary.vector) brought to the
    reference phone's gain by `offsets` (None: as read), normalised to [0, 1]; with `mask`, the
    (D,) heard flags appended (a missing AP as a flag, not only as the lowest reading)."""

    vocab: ApVocabulary
    offsets: RssOffsetEstimator | None = None
    mask: bool = False

    @property
    def width(self) -> int:
        return len(self.vocab) * (2 if self.mask else 1)

    def features(self, dbm: np.ndarray, correct: bool = True) -> np.ndarray:
        """(N, width) float32 encoder input of dBm rows (N, D); correct=False: the rows are
        already on the reference gain (training scans of a known phone)."""
        v = np.atleast_2d(np.asarray(dbm, np.float64))
        if correct and self.offsets is not None:
            v = self.offsets.correct(v)
        return self.from_normalised(self.vocab.normalise(v))

    def from_normalised(self, rss: np.ndarray) -> np.ndarray:
        """The encoder input of normalised RSS rows (0: not heard)."""
        rss = np.asarray(rss, np.float32)
        return np.concatenate([rss, (rss > 0).astype(np.float32)], axis=-1) if self.mask else rss

    def meta(self) -> dict:
        return {'mask': self.mask,
                'offsets': None if self.offsets is None else self.offsets.meta()}

    @classmethod
    def from_meta(cls, vocab: ApVocabulary, meta: dict | None,
                  offset_fingerprints: np.ndarray | None) -> VaeInput:
        """meta None: a bundle before the input options (raw RSS, no mask)."""
        if not meta:
            return cls(vocab)
        offsets = None
        if meta.get('offsets') is not None:
            if offset_fingerprints is None:
                raise ValueError(f'wifi_vae: meta names an offset estimator but the state has '
                                 f'no {OFFSET_FINGERPRINTS_KEY!r}')
            offsets = RssOffsetEstimator.from_meta(offset_fingerprints, meta['offsets'])
        return cls(vocab, offsets, bool(meta.get('mask', False)))


@dataclass(frozen=True)
class LatentNeighbours:
    """The multimodal regressor in the latent space: the supervised training scans' latent
    means with their RSS on the reference gain and positions. For a scan (its latent mean and
    its dBm as read):
    1. its `candidates` training scans nearest in the latent space (the encoder, trained with
       random gains and dropped APs, places a scan near training scans of the same place
       whatever the phone);
    2. its receiver offset: the median over the `offset_neighbours` nearest of them of the
       mean difference (theirs - its) over the APs both heard (`features.median_offset`);
    3. among the candidates, the `k` nearest in RSS to the scan brought to the reference gain
       (Euclidean over the vocabulary, a missing or weaker reading counted as `censor_dbm`:
       below what receivers report, unheard and barely heard are alike), weighted by
       label_weight / (distance + 1e-3 dB).
    The fix is their weighted mean position, the raw covariance their weighted spread, the
    floor probabilities their weighted vote (floor_index: into the model's floors)."""

    mu: np.ndarray  # (M, L)
    dbm: np.ndarray  # (M, D) on the reference gain, MISSING_DBM where not heard
    xy: np.ndarray  # (M, 2) metres
    floor_index: np.ndarray  # (M,) int
    label_weight: np.ndarray  # (M,) in (0, 1]: 1 for a labelled scan, less for a soft label
    candidates: int = 20
    offset_neighbours: int = 10
    k: int = 5
    censor_dbm: float = -95.0
    max_offset_db: float = 15.0
    missing_dbm: float = MISSING_DBM

    ARRAYS = ('mu', 'dbm', 'xy', 'floor_index', 'label_weight')
    SETTINGS = ('candidates', 'offset_neighbours', 'k', 'censor_dbm', 'max_offset_db',
                'missing_dbm')

    def predict(self, mu: np.ndarray, dbm: np.ndarray, n_floors: int,
                exclude: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(xy (N, 2), raw covariance (N, 2, 2), floor probabilities (N, F)) of scans with
        latent means mu (N, L) and readings dbm (N, D); exclude (N, M) bool: training scans
        a scan may not use (leave-one-log-out)."""
        mu = np.atleast_2d(np.asarray(mu, np.float64))
        q = np.atleast_2d(np.asarray(dbm, np.float64))
        n_cand = min(self.candidates, len(self.mu))
        d_lat = cdist(mu, self.mu)
        if exclude is not None:
            d_lat = np.where(exclude, np.inf, d_lat)
        cand = np.argsort(d_lat, axis=1, kind='stable')[:, :n_cand]  # (N, C)
        xy = np.empty((len(q), 2))
        raw_cov = np.empty((len(q), 2, 2))
        floor_prob = np.zeros((len(q), n_floors))
        for n in range(len(q)):
            c = cand[n]
            diff = mean_common_difference(q[n], self.dbm[c[:self.offset_neighbours]],
                                          self.missing_dbm)
            offset = median_offset(diff, self.max_offset_db)[0]
            qc = np.maximum(shift_heard(q[n:n + 1], offset, self.missing_dbm), self.censor_dbm)
            d = np.linalg.norm(np.maximum(self.dbm[c], self.censor_dbm) - qc, axis=1)
            best = np.argsort(d, kind='stable')[:min(self.k, len(c))]
            j = c[best]
            w = self.label_weight[j] / (d[best] + 1e-3)
            w /= w.sum()
            xy[n] = w @ self.xy[j]
            dev = self.xy[j] - xy[n]
            raw_cov[n] = (w[:, None] * dev).T @ dev + 1e-6 * np.eye(2)
            np.add.at(floor_prob[n], self.floor_index[j], w)
        return xy, raw_cov, floor_prob

    def state(self, prefix: str) -> dict[str, np.ndarray]:
        return {prefix + name: np.asarray(getattr(self, name)) for name in self.ARRAYS}

    def meta(self) -> dict:
        return {name: getattr(self, name) for name in self.SETTINGS}

    @classmethod
    def from_state(cls, state: dict, prefix: str, meta: dict) -> LatentNeighbours:
        a = {name: np.asarray(state[prefix + name]) for name in cls.ARRAYS}
        return cls(a['mu'].astype(np.float64), a['dbm'].astype(np.float64),
                   a['xy'].astype(np.float64), a['floor_index'].astype(int),
                   a['label_weight'].astype(np.float64),
                   **{name: meta[name] for name in cls.SETTINGS})


def fixed_latent_samples(n: int, dim: int) -> np.ndarray:
    """The covariance's fixed standard-normal latent samples (n, dim), float32: torch's normal
    numbers of SAMPLE_SEED, drawn at training and kept in the model's state; a bundle written
    before that (its weights in a .pt, read through torch anyway) draws them here again."""
    import torch  # deferred on purpose: training, or a bundle read through torch

    return torch.randn(n, dim, generator=torch.Generator().manual_seed(SAMPLE_SEED)).numpy()


@dataclass
class WifiModel:
    """A trained locator: the network's weights (its state dict as numpy arrays,
    vae_net.weights_of) and JSON-able meta (vocabulary, floors, position normalisation,
    calibration, config, training record, novelty reference), the latents of the training
    scans the novelty score compares with (None: bundles before it), and the fixed latent
    samples of the covariance (None: drawn now, `fixed_latent_samples`). The network runs as
    its numpy twin (`net`)."""

    weights: dict[str, np.ndarray]
    meta: dict
    novelty_latents: np.ndarray | None = None
    offset_fingerprints: np.ndarray | None = None  # (M, D) dBm: the offset estimator's
    neighbours: LatentNeighbours | None = None  # None: the regressor head gives the fix
    latent_samples: np.ndarray | None = None  # (K, L) float32

    def __post_init__(self) -> None:
        arch = self.meta['arch']
        shape = (int(self.meta['n_latent_samples']), int(arch['latent_dim']))
        if self.latent_samples is None:
            self.latent_samples = fixed_latent_samples(*shape)
        self.latent_samples = nn_infer.to_numpy(self.latent_samples).astype(np.float32)
        if self.latent_samples.shape != shape:
            raise ValueError(f'wifi_vae: {LATENT_SAMPLES_KEY!r} of shape '
                             f'{self.latent_samples.shape}, the meta says {shape}')

    @cached_property
    def net(self) -> nn_infer.WifiVaeNet:
        """The network's numpy twin, its weights checked against the meta's architecture."""
        arch = self.meta['arch']
        return nn_infer.wifi_vae_net(
            self.weights, n_inputs=arch.get('n_inputs') or arch['n_aps'], hidden=arch['hidden'],
            latent_dim=arch['latent_dim'], n_outputs=2 + arch['n_floors'], n_aps=arch['n_aps'],
            logvar_range=LOGVAR_RANGE)

    def model_state(self) -> tuple[dict[str, np.ndarray], dict]:
        """(state, meta) of the bundle: numpy arrays (save_bundle writes the .pt and the
        .npz), JSON-able meta."""
        state = {k: np.array(nn_infer.to_numpy(v)) for k, v in self.weights.items()}
        state[LATENT_SAMPLES_KEY] = self.latent_samples.copy()
        if self.neighbours is not None:
            state.update({k: np.ascontiguousarray(v)
                          for k, v in self.neighbours.state(NEIGHBOURS_PREFIX).items()})
        if self.novelty_latents is not None:
            state[LATENTS_KEY] = np.asarray(self.novelty_latents, np.float32)
        if self.offset_fingerprints is not None:
            state[OFFSET_FINGERPRINTS_KEY] = np.asarray(self.offset_fingerprints, np.float32)
        return state, copy.deepcopy(self.meta)

    @property
    def input(self) -> VaeInput:
        return VaeInput.from_meta(self.vocab, self.meta.get('input'), self.offset_fingerprints)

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


@dataclass
class WifiEnsemble:
    """Networks trained alike on the same labelled scans, each with its own held-out logs
    (early stopping, calibration) and initialisation; their fixes are averaged
    (`VaeLocator`). meta: format, config, the members' mean validation record; each member
    keeps its own meta."""

    members: list[WifiModel]
    meta: dict

    def model_state(self) -> tuple[dict[str, np.ndarray], dict]:
        state, metas = {}, []
        for i, member in enumerate(self.members):
            s, m = member.model_state()
            state.update({MEMBER_PREFIX.format(i) + k: v for k, v in s.items()})
            metas.append(m)
        return state, {**copy.deepcopy(self.meta), 'members': metas}

    @property
    def vocab(self) -> ApVocabulary:
        """Every member's APs (a scan is located when any member knows enough of them)."""
        return ApVocabulary(tuple(sorted({b for m in self.members for b in m.vocab.bssids})))

    @property
    def floors(self) -> tuple[int, ...]:
        return tuple(sorted({f for m in self.members for f in m.floors}))


def load_wifi(state_dict: dict, meta: dict) -> WifiModel | WifiEnsemble:
    """The inverse of `WifiModel.model_state` and `WifiEnsemble.model_state` (bundles of every
    format in READ_FORMATS, and ensembles of them; numpy arrays, a bundle's .npz, or the torch
    tensors of an older bundle's .pt); checks the format and the weights' names and shapes."""
    if meta.get('format') == ENSEMBLE_FORMAT:
        metas = meta.get('members') or []
        if not metas:
            raise ValueError('wifi_vae ensemble: no members')
        members = []
        for i, member_meta in enumerate(metas):
            prefix = MEMBER_PREFIX.format(i)
            members.append(load_wifi({k[len(prefix):]: v for k, v in state_dict.items()
                                      if k.startswith(prefix)}, member_meta))
        if any(not any(k.startswith(MEMBER_PREFIX.format(i)) for i in range(len(metas)))
               for k in state_dict):
            raise ValueError('wifi_vae ensemble: tensors of no member in the state')
        return WifiEnsemble(members, {k: v for k, v in meta.items() if k != 'members'})
    if meta.get('format') not in READ_FORMATS:
        raise ValueError(f'not a wifi_vae model: format {meta.get("format")!r}, '
                         f'expected one of {READ_FORMATS}')
    state = {k: nn_infer.to_numpy(v) for k, v in state_dict.items()}
    latents = state.pop(LATENTS_KEY, None)
    fingerprints = state.pop(OFFSET_FINGERPRINTS_KEY, None)
    samples = state.pop(LATENT_SAMPLES_KEY, None)  # None: a bundle before them
    neighbour_state = {k: state.pop(k) for k in list(state) if k.startswith(NEIGHBOURS_PREFIX)}
    regressor = meta.get('regressor') or {'kind': 'head'}
    if regressor['kind'] not in ('head', 'latent_neighbours'):
        raise ValueError(f'wifi_vae: unknown regressor {regressor["kind"]!r}')
    neighbours = None
    if regressor['kind'] == 'latent_neighbours':
        neighbours = LatentNeighbours.from_state(neighbour_state, NEIGHBOURS_PREFIX, regressor)
    model = WifiModel(state, copy.deepcopy(meta),
                      None if latents is None else latents.astype(np.float64),
                      None if fingerprints is None else fingerprints.astype(np.float64),
                      neighbours, samples)
    model.net  # noqa: B018 -- missing, unexpected or mis-shaped weights fail here
    model.input  # noqa: B018 -- a meta naming an estimator without its scans fails here
    return model


@dataclass(frozen=True)
class ScanPredictions:
    xy: np.ndarray  # (N, 2) metres
    floor_prob: np.ndarray  # (N, F)
    raw_cov: np.ndarray  # (N, 2, 2) m^2, before calibration
    latent: np.ndarray  # (N, L) the encoder's latent means
    latent_logvar: np.ndarray  # (N, L)


def samples_used(eps, neighbours: LatentNeighbours | None):
    """The latent samples the forward pass needs (K, L): none with the latent neighbours
    (they give the covariance)."""
    return eps if neighbours is None else eps[:0]


def scan_predictions(mu: np.ndarray, logvar: np.ndarray, out: np.ndarray, z_xy: np.ndarray,
                     xy_mean: np.ndarray, xy_scale: float,
                     neighbours: LatentNeighbours | None = None, dbm: np.ndarray | None = None,
                     exclude: np.ndarray | None = None) -> ScanPredictions:
    """The predictions of the network's run-time forward (WifiVae.runtime_forward: torch at
    training, its numpy twin at run time), over the latent samples `samples_used`. Without
    `neighbours`: point fix from the regressor at the latent mean, raw covariance from the
    regressor over the latent samples. With them (and the scans' dBm as read): fix, covariance
    and floor from the latent neighbours (the regressor head trained the latent space;
    exclude: LatentNeighbours.predict's)."""
    out = np.asarray(out, np.float64)
    xy = out[:, :2] * xy_scale + xy_mean
    floor_prob = nn_infer.softmax(out[:, 2:], axis=-1)
    n_samples = z_xy.shape[1]
    raw_cov = np.zeros((len(out), 2, 2))
    if n_samples:
        samples = np.asarray(z_xy, np.float64) * xy_scale  # (N, K, 2)
        dev = samples - samples.mean(axis=1, keepdims=True)
        raw_cov = np.einsum('nki,nkj->nij', dev, dev) / max(n_samples - 1, 1)
    mu, logvar = np.asarray(mu, np.float64), np.asarray(logvar, np.float64)
    if neighbours is not None:
        xy, raw_cov, floor_prob = neighbours.predict(mu, dbm, floor_prob.shape[1], exclude)
    return ScanPredictions(xy, floor_prob, raw_cov + 1e-6 * np.eye(2), mu, logvar)


@dataclass(frozen=True)
class MemberFix:
    """One network's answer to a scan: position, calibrated covariance (before the novelty
    inflation), floor probabilities over its floors, novelty ratio (NaN: not scored)."""

    xy: np.ndarray
    cov: np.ndarray
    floor_prob: dict[int, float]
    novelty: float


class MemberLocator:
    """One trained network at run time: its input, regressor, calibration and novelty."""

    def __init__(self, model: WifiModel) -> None:
        self.net = model.net
        meta = model.meta
        self.vocab = model.vocab
        self.input = model.input
        self.floors = model.floors
        self.xy_mean = np.asarray(meta['xy_mean'], float)
        self.xy_scale = float(meta['xy_scale'])
        self.calibration = CovCalibration.from_dict(meta['calibration'])
        self.min_known_aps = int(meta['min_known_aps'])
        self.neighbours = model.neighbours
        self.eps = samples_used(model.latent_samples, self.neighbours)
        self.scorer = model.novelty_scorer()

    def answer(self, scan: WifiScan) -> MemberFix | None:
        """The fix of a clean scan, None when it knows fewer than min_known_aps of its APs."""
        if self.vocab.known_count(scan) < self.min_known_aps:
            return None
        dbm = self.vocab.vector(scan)
        p = scan_predictions(*self.net(self.input.features(dbm), self.eps), self.xy_mean,
                             self.xy_scale, self.neighbours, dbm[None])
        ratio = math.nan if self.scorer is None else self.scorer.ratio(p.latent[0])
        return MemberFix(p.xy[0], self.calibration.apply(p.raw_cov[0]),
                         {f: float(q) for f, q in zip(self.floors, p.floor_prob[0])}, ratio)


class VaeLocator:
    """Streaming locator: one scan in, one `WifiFix` out, from one network or the mean of an
    ensemble's (position, calibrated covariance, floor probabilities, novelty ratio: each
    the members' mean). Readings no receiver reports are dropped first and counted in
    `dropped`. With a novelty score in the model, each fix's covariance is inflated by its
    novelty (core.wifi.novelty), or the fix rejected and counted in `novelty_rejected`."""

    def __init__(self, model: WifiModel | WifiEnsemble,
                 novelty: NoveltyConfig = NoveltyConfig()) -> None:
        models = model.members if isinstance(model, WifiEnsemble) else [model]
        self.members = [MemberLocator(m) for m in models]
        self.floors = tuple(sorted({f for m in self.members for f in m.floors}))
        self.novelty = novelty
        self.novelty_rejected = 0
        self.dropped: Counter = Counter()  # readings dropped by clean_scan, by reason

    @property
    def scorer(self) -> NoveltyScorer | None:
        """The first member's novelty score (None: a model trained without one)."""
        return self.members[0].scorer

    def locate(self, scan: WifiScan) -> WifiFix:
        scan = clean_scan(scan, self.dropped)
        answers = [a for a in (m.answer(scan) for m in self.members) if a is not None]
        n_known = max(m.vocab.known_count(scan) for m in self.members)
        if not answers:
            return WifiFix.invalid(scan.stamp, n_known)
        ratios = [a.novelty for a in answers]
        ratio = math.nan if any(math.isnan(r) for r in ratios) else float(np.mean(ratios))
        if self.novelty.rejects(ratio):
            self.novelty_rejected += 1
            return replace(WifiFix.invalid(scan.stamp, n_known), novelty=ratio)
        xy = np.mean([a.xy for a in answers], axis=0)
        cov = inflate(np.mean([a.cov for a in answers], axis=0), ratio, self.novelty)
        probs = np.mean([[a.floor_prob.get(f, 0.0) for f in self.floors] for a in answers],
                        axis=0)
        return WifiFix(scan.stamp, float(xy[0]), float(xy[1]),
                       self.floors[int(np.argmax(probs))], cov,
                       True, {f: float(q) for f, q in zip(self.floors, probs)}, n_known, ratio)
