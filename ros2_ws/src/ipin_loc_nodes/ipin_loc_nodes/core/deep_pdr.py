"""Deep PDR: training on pseudo labels, one-window-at-a-time prediction, odometry integration.

Heading frame: the network never sees the absolute heading. Its input (`pdr_features`) is the
window with acceleration and rotation rate rotated into the frame of the window's phone heading
h (heading of the phone's +y axis over the stride, `imu_windows.window_heading`), the
orientation relative to h, and |m|; it predicts the stride's displacement in that frame
(forward, left). A world-frame variant was not tried: with the absolute heading in the input a
network can only learn the training routes. The map displacement is that
vector rotated by h + offset, where the constant offset (fitted on the training logs by
`pseudo_labels.fit_heading_offset`) absorbs how the phone is held and the magnetic declination.
On these logs the offset differs by route (magnetic disturbances) far more than by phone, so one
offset serves all phones; per-phone values are kept in the metadata for information.

Loss: L2 on the displacement + alpha * cross-entropy on walking/still. Adam, early stopping on
the loss of held-out training logs, seeded and repeatable (deterministic CPU kernels).
Chosen on the validation split (benchmarks/eval_pdr.py, 3 seeds): the amplitude-normalised
features, the per-phone stratified early-stopping split, and the BiLSTM as default (CNN raw /
RP and the constant-speed labels were worse on average; all are within the seed spread of the
Weinberg baseline, see the eval script).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Callable

import numpy as np
import torch
from torch import nn

from ipin_loc_msgs_py.local_frame import LocalFrame

from ipin_loc_nodes.core.getsensordata import SensorLog
from ipin_loc_nodes.core.imu_windows import (ACC, GYRO, MAG, QUAT, ImuWindow, WindowConfig,
                                             window_heading, windows_from_streams)
from ipin_loc_nodes.core.pdr_models import build_model
from ipin_loc_nodes.core.pseudo_labels import fit_heading_offset, window_labels
from ipin_loc_nodes.core.sensor_streams import imu_stream, mag_stream

META_VERSION = 1
MIN_ACC_STD = 0.1  # m/s^2: below this a window is standing still, do not amplify noise
FEATURES = 'heading_frame_normalised_v2'  # stored in meta: what pdr_features computes
N_FEATURES = 13  # heading-frame acc xyz, |a|, gyro xyz, |g|; |m|; heading-relative quat xyzw


@dataclass(frozen=True)
class PdrStep:
    """One window's displacement over its stride in map axes (m), P(walking), and the
    variance (m^2, per axis) of the displacement."""

    dx: float
    dy: float
    walking_prob: float
    var: float


@dataclass(frozen=True)
class OdomPose:
    """Cumulative dead-reckoning pose in the odom frame; cov (2, 2) m^2."""

    t: float
    x: float
    y: float
    yaw: float
    cov: np.ndarray


class PdrIntegrator:
    """Sums PdrSteps into odom poses from (0, 0). The covariance grows by each step's variance
    plus cov_growth (m^2 per metre walked), isotropic; yaw is the direction of the last move."""

    def __init__(self, cov_growth: float = 0.02) -> None:
        if cov_growth < 0:
            raise ValueError(f'cov_growth must be >= 0, got {cov_growth}')
        self.cov_growth = cov_growth
        self.x = self.y = self.yaw = 0.0
        self.cov = np.zeros((2, 2))

    def step(self, t: float, step: PdrStep) -> OdomPose:
        dist = math.hypot(step.dx, step.dy)
        self.x += step.dx
        self.y += step.dy
        if dist > 1e-3:
            self.yaw = math.atan2(step.dy, step.dx)
        self.cov = self.cov + (step.var + self.cov_growth * dist) * np.eye(2)
        return OdomPose(t=float(t), x=self.x, y=self.y, yaw=self.yaw, cov=self.cov.copy())


def _quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (3, n) by unit quaternions q (4, n) x, y, z, w."""
    u, w = q[:3], q[3]
    t = 2.0 * np.cross(u, v, axis=0)
    return v + w * t + np.cross(u, t, axis=0)


def pdr_features(data: np.ndarray, stride_n: int) -> tuple[np.ndarray, float]:
    """Window (16, n) -> heading-free network input (13, n) float32 and the phone heading h.

    Acceleration and rotation rate are expressed in the heading frame (forward = phone heading,
    up = up), so the input does not depend on how the phone is held or where it points. The
    acceleration rows lose their window mean and are scaled by the window's std of |a|, and |m|
    loses its mean: the two phones of the data differ in gravity scale, dynamics amplitude and
    magnetometer calibration, and without this the network underestimated the distance by
    15-30 % on the phone it saw less in training (validation split)."""
    h = window_heading(data, last_n=stride_n)
    qx, qy, qz, qw = np.asarray(data[QUAT], dtype=np.float64)
    s, c = math.sin(-h / 2.0), math.cos(-h / 2.0)  # q_rel = rot_z(-h) * q
    q_rel = np.stack([c * qx - s * qy, c * qy + s * qx, c * qz + s * qw, c * qw - s * qz])
    q_rel = np.where(q_rel[3:4] < 0, -q_rel, q_rel)
    acc = _quat_rotate(q_rel, np.asarray(data[ACC][:3], np.float64))
    gyro = _quat_rotate(q_rel, np.asarray(data[GYRO][:3], np.float64))
    acc = np.concatenate([acc, data[ACC][3:4]])
    acc -= acc.mean(axis=1, keepdims=True)
    acc /= max(float(acc[3].std()), MIN_ACC_STD)
    mag = data[MAG][3:4] - data[MAG][3:4].mean()
    out = np.concatenate([acc, gyro, data[GYRO][3:4], mag, q_rel])
    return out.astype(np.float32), h


def _rotate(v: np.ndarray, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]])


@dataclass(frozen=True)
class PdrTrainConfig:
    arch: str = 'bilstm'  # 'cnn' | 'bilstm' (best mean over 3 seeds on the validation split)
    input: str = 'raw'  # 'raw' | 'rp' (recurrence plots, CNN only)
    labels: str = 'steps'  # pseudo labels: 'steps' | 'constant'
    rp_eps: float = 0.5  # recurrence threshold, in training standard deviations
    epochs: int = 30
    patience: int = 5
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-5
    alpha: float = 1.0  # weight of the activity cross-entropy
    val_fraction: float = 0.2  # share of the training logs held out for early stopping
    seed: int = 0
    # One thread: with two, the result depended on the run (same seed and data, this 2-core
    # machine: best val loss 0.1129 in two of nine runs, 0.1142 in the others; validation
    # p75 2.40 vs 2.43 m); one thread gave 0.1142 in each of three runs, one of them beside
    # two other trainings, and trains ~12 % slower.
    threads: int = 1
    gate_still: bool = True  # predictor: zero displacement when P(walking) < 0.5
    window: WindowConfig = WindowConfig()
    sample_every_s: float | None = None  # training windows every ... s (None: every stride)


@dataclass
class PdrModel:
    """Trained weights plus everything needed to use them (JSON-able meta)."""

    state_dict: dict[str, torch.Tensor]
    meta: dict = field(default_factory=dict)

    def model_state(self) -> tuple[dict[str, torch.Tensor], dict]:
        return self.state_dict, self.meta


@dataclass
class _LogData:
    features: np.ndarray  # (N, 13, n) float32
    heading: np.ndarray  # (N,)
    disp: np.ndarray  # (N, 2) map
    walking: np.ndarray  # (N,) bool
    phone: str


def prepare_log(log: SensorLog, frame: LocalFrame, window: WindowConfig = WindowConfig(),
                labels: str = 'steps', sample_every_s: float | None = None) -> _LogData:
    """Windows of a training log between its first and last landmark, with labels (the
    displacement over the last window.stride_s). `sample_every_s` < stride: denser training
    windows (overlapping labels), e.g. 0.25 s doubles the training set."""
    grid = window if sample_every_s is None else replace(
        window, stride_s=sample_every_s)
    windows = windows_from_streams(imu_stream(log), mag_stream(log), grid)
    t_end = np.array([w.t_end for w in windows])
    lab = window_labels(log, frame, t_end, window.stride_s, labels)
    stride_n = int(round(window.stride_s * window.rate_hz))
    feats, heads = [], []
    for w, ok in zip(windows, lab.valid):
        if ok:
            f, h = pdr_features(w.data, stride_n)
            feats.append(f)
            heads.append(h)
    shape = (0, N_FEATURES, window.n_samples)
    return _LogData(np.stack(feats) if feats else np.empty(shape, np.float32),
                    np.array(heads), lab.disp[lab.valid], lab.walking[lab.valid],
                    log.phone_model)


def _model_input(x: torch.Tensor, kind: str, eps: float) -> torch.Tensor:
    """Normalised features (B, C, n) -> network input: as is, or recurrence plots (B, C, n, n)
    (the same as imu_windows.recurrence_plots with mean 0, std 1)."""
    if kind == 'rp':
        return (torch.abs(x[..., :, None] - x[..., None, :]) <= eps).float()
    return x


def _split_logs(phones: list[str], fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Held-out logs for early stopping, the same share of each phone's logs (seeded): which
    logs of the rarer phone are held out otherwise swings the result more than anything."""
    n_logs = len(phones)
    if n_logs < 2:
        return list(range(n_logs)), []
    rng = np.random.default_rng(seed)
    val: list[int] = []
    for phone in sorted(set(phones)):
        idx = [i for i, p in enumerate(phones) if p == phone]
        val += rng.permutation(idx)[:int(round(fraction * len(idx)))].tolist()
    if not val:
        val = [int(rng.integers(n_logs))]
    if len(val) == n_logs:
        val = val[:-1]
    return sorted(set(range(n_logs)) - set(val)), sorted(val)


class _Deterministic:
    """Seeded, deterministic, fixed-thread torch for the duration of a training."""

    def __init__(self, seed: int, threads: int) -> None:
        self.seed, self.threads = seed, threads

    def __enter__(self):
        self._saved = (torch.get_num_threads(), torch.are_deterministic_algorithms_enabled())
        torch.set_num_threads(self.threads)
        torch.use_deterministic_algorithms(True)
        torch.manual_seed(self.seed)
        return self

    def __exit__(self, *exc) -> None:
        torch.set_num_threads(self._saved[0])
        torch.use_deterministic_algorithms(self._saved[1])


def train_pdr(logs: list[SensorLog], frame: LocalFrame, config: PdrTrainConfig = PdrTrainConfig(),
              progress: Callable[[str], None] = print,
              prepared: list[_LogData] | None = None) -> PdrModel:
    """Train the deep PDR on the pseudo labels of `logs` (each with >= 2 landmarks).

    `prepared`: `prepare_log` results for these logs, to share windowing across trainings.
    """
    t_start = time.monotonic()
    data = prepared if prepared is not None else [
        prepare_log(log, frame, config.window, config.labels, config.sample_every_s)
        for log in logs]
    data = [d for d in data if len(d.heading)]
    if not data:
        raise ValueError('train_pdr: no labelled window in the training logs')
    heading = np.concatenate([d.heading for d in data])
    disp = np.concatenate([d.disp for d in data])
    walking = np.concatenate([d.walking for d in data])
    offset = fit_heading_offset(heading, disp, walking)
    phone_offsets = {}
    for phone in sorted({d.phone for d in data}):
        ds = [d for d in data if d.phone == phone]
        phone_offsets[phone] = fit_heading_offset(
            np.concatenate([d.heading for d in ds]), np.concatenate([d.disp for d in ds]),
            np.concatenate([d.walking for d in ds]))
    train_idx, val_idx = _split_logs([d.phone for d in data], config.val_fraction, config.seed)

    def stack(idx: list[int]):
        x = np.concatenate([data[i].features for i in idx])
        y = np.concatenate([_rotate(data[i].disp, -(data[i].heading + offset)) for i in idx])
        a = np.concatenate([data[i].walking for i in idx]).astype(np.int64)
        return x, y.astype(np.float32), a

    x_tr, y_tr, a_tr = stack(train_idx)
    x_va, y_va, a_va = stack(val_idx) if val_idx else (x_tr, y_tr, a_tr)
    mean = x_tr.mean(axis=(0, 2))
    std = np.maximum(x_tr.std(axis=(0, 2)), 1e-6)

    def tensors(x, y, a):
        xn = (x - mean[None, :, None]) / std[None, :, None]
        return (torch.from_numpy(xn.astype(np.float32)), torch.from_numpy(y),
                torch.from_numpy(a))

    tr, va = tensors(x_tr, y_tr, a_tr), tensors(x_va, y_va, a_va)
    progress(f'deep PDR {config.arch}/{config.input}/{config.labels}: {len(x_tr)} train + '
             f'{len(x_va)} validation windows ({len(train_idx)} + {len(val_idx)} logs), '
             f'heading offset {math.degrees(offset):.1f} deg')
    with _Deterministic(config.seed, config.threads):
        net = build_model(config.arch, config.input, N_FEATURES, config.window.n_samples)
        opt = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        gen = torch.Generator().manual_seed(config.seed)
        ce = nn.CrossEntropyLoss()

        def run_epoch(x, y, a, train: bool) -> tuple[float, float, float]:
            net.train(train)
            order = torch.randperm(len(x), generator=gen) if train else torch.arange(len(x))
            total = err = correct = 0.0
            for i in range(0, len(x), config.batch_size):
                b = order[i:i + config.batch_size]
                with torch.set_grad_enabled(train):
                    d_hat, logits = net(_model_input(x[b], config.input, config.rp_eps))
                    l2 = ((d_hat - y[b]) ** 2).sum(dim=1).mean()
                    loss = l2 + config.alpha * ce(logits, a[b])
                if train:
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                total += loss.item() * len(b)
                err += torch.linalg.norm(d_hat - y[b], dim=1).sum().item()
                correct += float((logits.argmax(dim=1) == a[b]).sum())
            return total / len(x), err / len(x), correct / len(x)

        best = (math.inf, 0, None)
        for epoch in range(1, config.epochs + 1):
            t0 = time.monotonic()
            tr_loss, _, _ = run_epoch(*tr, train=True)
            va_loss, va_err, va_acc = run_epoch(*va, train=False)
            progress(f'  epoch {epoch:3d}  train loss {tr_loss:.4f}  val loss {va_loss:.4f}  '
                     f'val disp err {va_err:.3f} m  val activity acc {va_acc:.3f}  '
                     f'({time.monotonic() - t0:.1f} s)')
            if va_loss < best[0]:
                best = (va_loss, epoch, {k: v.clone() for k, v in net.state_dict().items()})
            elif epoch - best[1] >= config.patience:
                progress(f'  early stop: best epoch {best[1]}')
                break
        net.load_state_dict(best[2])
        net.eval()
        with torch.inference_mode():
            d_hat, logits = net(_model_input(va[0], config.input, config.rp_eps))
        res2 = ((d_hat - va[1]) ** 2).numpy()
        walk_va = a_va.astype(bool)
    var_walk = float(res2[walk_va].mean() / 2) if walk_va.any() else 0.01
    var_still = float(res2[~walk_va].mean() / 2) if (~walk_va).any() else 0.0001
    meta = {
        'version': META_VERSION,
        'kind': 'deep_pdr',
        'arch': config.arch,
        'input': config.input,
        'labels': config.labels,
        'rp_eps': config.rp_eps,
        'gate_still': config.gate_still,
        'in_channels': N_FEATURES,
        'features': FEATURES,
        'window': asdict(config.window),
        'feature_mean': [float(v) for v in mean],
        'feature_std': [float(v) for v in std],
        'heading_offset': offset,
        'phone_heading_offsets': phone_offsets,
        'var_walk': var_walk,
        'var_still': var_still,
        'train': {'best_epoch': best[1], 'val_loss': best[0], 'n_train': len(x_tr),
                  'n_val': len(x_va), 'seed': config.seed,
                  'seconds': round(time.monotonic() - t_start, 1)},
    }
    progress(f'deep PDR trained in {meta["train"]["seconds"]} s (best epoch {best[1]}, '
             f'val loss {best[0]:.4f})')
    return PdrModel(state_dict=best[2], meta=meta)


_META_KEYS = ('arch', 'input', 'in_channels', 'window', 'feature_mean', 'feature_std',
              'heading_offset', 'var_walk', 'var_still', 'rp_eps', 'gate_still')


def load_pdr(state_dict: dict[str, torch.Tensor], meta: dict) -> PdrModel:
    """A PdrModel from saved parts; checks that the weights fit the described network."""
    missing = [k for k in _META_KEYS if k not in meta]
    if missing or meta.get('kind', 'deep_pdr') != 'deep_pdr':
        raise ValueError(f'not a deep PDR model (meta lacks {missing})')
    if meta.get('features', FEATURES) != FEATURES:
        raise ValueError(f'deep PDR model built for features {meta["features"]!r}, this code '
                         f'computes {FEATURES!r}: retrain it')
    net = build_model(meta['arch'], meta['input'], int(meta['in_channels']),
                      WindowConfig(**meta['window']).n_samples)
    net.load_state_dict(state_dict)  # strict: raises on mismatched weights
    return PdrModel(state_dict=dict(state_dict), meta=dict(meta))


class PdrPredictor:
    """Loads the weights once and predicts one window at a time (CPU, inference mode).

    `predict_many` is a loop over `predict`, so the batch path gives bit for bit what the node
    gives (a batched forward pass may round differently)."""

    def __init__(self, model: PdrModel) -> None:
        meta = model.meta
        self.meta = meta
        self.window = WindowConfig(**meta['window'])
        self._stride_n = int(round(self.window.stride_s * self.window.rate_hz))
        self.net = build_model(meta['arch'], meta['input'], int(meta['in_channels']),
                               self.window.n_samples)
        self.net.load_state_dict(model.state_dict)
        self.net.eval()
        self._mean = np.asarray(meta['feature_mean'], np.float32)[:, None]
        self._std = np.asarray(meta['feature_std'], np.float32)[:, None]
        self.heading_offset = float(meta['heading_offset'])

    def predict(self, window_data: np.ndarray) -> PdrStep:
        data = np.asarray(window_data, dtype=np.float32)
        if data.shape != (16, self.window.n_samples):
            raise ValueError(f'window data must have shape (16, {self.window.n_samples}), '
                             f'got {data.shape}')
        if not np.all(np.isfinite(data)):
            raise ValueError('window data has non-finite values (no AHRS orientation?)')
        feats, h = pdr_features(data, self._stride_n)
        xn = torch.from_numpy(((feats - self._mean) / self._std).astype(np.float32))[None]
        with torch.inference_mode():
            d_hat, logits = self.net(_model_input(xn, self.meta['input'], self.meta['rp_eps']))
            p_walk = float(torch.softmax(logits, dim=1)[0, 1])
        fwd, left = (float(v) for v in d_hat[0])
        if self.meta['gate_still'] and p_walk < 0.5:
            fwd = left = 0.0
        yaw = h + self.heading_offset
        c, s = math.cos(yaw), math.sin(yaw)
        var = p_walk * self.meta['var_walk'] + (1 - p_walk) * self.meta['var_still']
        return PdrStep(dx=c * fwd - s * left, dy=s * fwd + c * left, walking_prob=p_walk,
                       var=float(var))

    def predict_many(self, windows: list[ImuWindow] | list[np.ndarray]) -> list[PdrStep]:
        return [self.predict(w.data if isinstance(w, ImuWindow) else w) for w in windows]
