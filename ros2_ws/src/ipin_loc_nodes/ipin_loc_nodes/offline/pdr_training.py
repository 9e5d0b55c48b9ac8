"""Training the PDRs: the deep PDR on step-following pseudo labels, and the Weinberg fit.

Deep PDR loss: L2 on the heading-frame displacement + alpha * cross-entropy on walking/still.
Adam, early stopping on the loss of held-out training logs, seeded and repeatable
(deterministic CPU kernels, one thread). Chosen on the validation split
(benchmarks/eval_pdr.py, three seeds): the amplitude-normalised features, the per-phone
stratified early-stopping split, and the BiLSTM as default (see the README's ablation). On
these logs the heading offset differs by route (magnetic disturbances) far more than by phone,
so one offset serves all phones; per-phone values are kept in the metadata for information.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace

import numpy as np
import torch
from torch import nn

from ipin_loc_msgs_py.frame import LocalFrame

from ipin_loc_nodes.core.fusion.heading_map import HeadingMap, fit_heading_map, heading_errors
from ipin_loc_nodes.core.pdr.features import FEATURES, N_FEATURES, pdr_features
from ipin_loc_nodes.core.pdr.heading import HeadingConfig, HeadingTracker
from ipin_loc_nodes.core.pdr.models import build_model
from ipin_loc_nodes.core.pdr.predictor import MEMBER_PREFIX, META_VERSION, PdrModel, model_input
from ipin_loc_nodes.core.pdr.weinberg import WeinbergPdr, WeinbergPdrConfig
from ipin_loc_nodes.core.windows import WindowConfig, windows_from_streams
from ipin_loc_nodes.data.getsensordata import SensorLog
from ipin_loc_nodes.data.landmarks import landmarks_of
from ipin_loc_nodes.data.sensor_streams import imu_stream, mag_stream
from ipin_loc_nodes.offline.pseudo_labels import (
    fit_heading_offset,
    pseudo_positions,
    step_times,
    window_labels,
)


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
    # One thread: with two, the same seed and data did not always give the same model (see
    # the README's accuracy notes); one thread is repeatable.
    threads: int = 1
    gate_still: bool = True  # predictor: zero displacement when P(walking) < 0.5
    window: WindowConfig = WindowConfig()
    sample_every_s: float | None = None  # training windows every ... s (None: every stride)
    heading: HeadingConfig = HeadingConfig()  # the phone heading the predictor rotates with
    heading_map_cell_m: float = 2.0  # cells of the heading map (core.fusion.heading_map)
    n_members: int = 1  # networks in the ensemble (their predictions are averaged)


@dataclass
class LogWindows:
    """The labelled windows of one training log, as the network sees them."""

    features: np.ndarray  # (N, 13, n) float32
    heading: np.ndarray  # (N,)
    disp: np.ndarray  # (N, 2) map
    walking: np.ndarray  # (N,) bool
    phone: str
    tracked_heading: np.ndarray | None = None  # (N,) the HeadingTracker's (stride grid only)
    xy: np.ndarray | None = None  # (N, 2) pseudo position at mid-stride (map)
    floor: np.ndarray | None = None  # (N,)


def prepare_log(log: SensorLog, frame: LocalFrame, window: WindowConfig = WindowConfig(),
                labels: str = 'steps', sample_every_s: float | None = None,
                heading: HeadingConfig = HeadingConfig()) -> LogWindows:
    """Windows of a training log between its first and last landmark, with labels (the
    displacement over the last window.stride_s). `sample_every_s` < stride: denser training
    windows (overlapping labels), e.g. 0.25 s doubles the training set. On the stride grid
    also the heading tracker's phone headings and the mid-stride positions (heading map)."""
    grid = window if sample_every_s is None else replace(
        window, stride_s=sample_every_s)
    windows = windows_from_streams(imu_stream(log), mag_stream(log), grid)
    t_end = np.array([w.t_end for w in windows])
    steps = step_times(log) if labels == 'steps' else None
    lab = window_labels(log, frame, t_end, window.stride_s, labels, steps)
    stride_n = int(round(window.stride_s * window.rate_hz))
    feats, heads = [], []
    for w, ok in zip(windows, lab.valid):
        if ok:
            f, h = pdr_features(w.data, stride_n)
            feats.append(f)
            heads.append(h)
    shape = (0, N_FEATURES, window.n_samples)
    tracked = xy = floor = None
    if sample_every_s is None and len(windows):
        n = window.n_samples
        tracker = HeadingTracker(heading, window, n - stride_n, n)
        tracked = np.array([tracker.update(w.t_end, w.data) for w in windows])[lab.valid]
        xy, floor, _ = pseudo_positions(log, frame, t_end[lab.valid] - window.stride_s / 2,
                                        labels, steps)
    return LogWindows(np.stack(feats) if feats else np.empty(shape, np.float32),
                      np.array(heads), lab.disp[lab.valid], lab.walking[lab.valid],
                      log.phone_model, tracked, xy, floor)


def fit_pdr_heading_map(data: list[LogWindows], offset: float,
                        cell_m: float = 2.0) -> HeadingMap | None:
    """The heading map of a PDR whose map heading is the tracked phone heading + offset, from
    the walking windows of prepared logs (None when no log has tracked headings)."""
    use = [d for d in data if d.tracked_heading is not None and len(d.heading)]
    if not use:
        return None
    err, dist = heading_errors(np.concatenate([d.disp for d in use]),
                               np.concatenate([d.tracked_heading for d in use]) + offset)
    walking = np.concatenate([d.walking for d in use])
    return fit_heading_map(np.concatenate([d.xy for d in use]),
                           np.concatenate([d.floor for d in use]), err,
                           np.where(walking, dist, 0.0), cell_m=cell_m)


def _early_stopping_split(phones: list[str], fraction: float,
                          seed: int) -> tuple[list[int], list[int]]:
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
              prepared: list[LogWindows] | None = None) -> PdrModel:
    """Train the deep PDR on the pseudo labels of `logs` (each with >= 2 landmarks).

    `prepared`: `prepare_log` results for these logs, to share windowing across trainings.
    """
    t_start = time.monotonic()
    data = prepared if prepared is not None else [
        prepare_log(log, frame, config.window, config.labels, config.sample_every_s,
                    config.heading)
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
    heading_map = fit_pdr_heading_map(data, offset, config.heading_map_cell_m)
    members = [_train_member(data, offset, config, i, progress)
               for i in range(config.n_members)]
    if config.n_members == 1:
        state = members[0].state
    else:  # one state dict, each member's keys under its prefix
        state = {f'{MEMBER_PREFIX}{i}.{k}': v for i, m in enumerate(members)
                 for k, v in m.state.items()}
    first = members[0]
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
        'feature_mean': first.mean,
        'feature_std': first.std,
        'heading_offset': offset,
        'phone_heading_offsets': phone_offsets,
        'heading': config.heading.to_dict(),
        'heading_map': heading_map.to_dict() if heading_map is not None else None,
        'var_walk': float(np.mean([m.var_walk for m in members])),
        'var_still': float(np.mean([m.var_still for m in members])),
        'n_members': config.n_members,
        'members': [{'feature_mean': m.mean, 'feature_std': m.std, **m.train}
                    for m in members],
        'train': {**first.train, 'seed': config.seed,
                  'seconds': round(time.monotonic() - t_start, 1)},
    }
    progress(f'deep PDR trained in {meta["train"]["seconds"]} s ({config.n_members} '
             f'network(s), best epochs {[m.train["best_epoch"] for m in members]})')
    return PdrModel(state_dict=state, meta=meta)


@dataclass
class _Member:
    state: dict
    mean: list[float]
    std: list[float]
    var_walk: float
    var_still: float
    train: dict


def _train_member(data: list[LogWindows], offset: float, config: PdrTrainConfig, index: int,
                  progress: Callable[[str], None]) -> _Member:
    """One network of the ensemble: member i trains with seed + 1000 i, which also picks the
    logs its early stopping holds out, so the members average over held-out choices."""
    seed = config.seed + 1000 * index
    train_idx, val_idx = _early_stopping_split([d.phone for d in data], config.val_fraction,
                                               seed)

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
    progress(f'deep PDR {config.arch}/{config.input}/{config.labels} #{index}: {len(x_tr)} '
             f'train + {len(x_va)} validation windows ({len(train_idx)} + {len(val_idx)} '
             f'logs), heading offset {math.degrees(offset):.1f} deg')
    with _Deterministic(seed, config.threads):
        net = build_model(config.arch, config.input, N_FEATURES, config.window.n_samples)
        opt = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        gen = torch.Generator().manual_seed(seed)
        ce = nn.CrossEntropyLoss()

        def run_epoch(x, y, a, train: bool) -> tuple[float, float, float]:
            net.train(train)
            order = torch.randperm(len(x), generator=gen) if train else torch.arange(len(x))
            total = err = correct = 0.0
            for i in range(0, len(x), config.batch_size):
                b = order[i:i + config.batch_size]
                with torch.set_grad_enabled(train):
                    d_hat, logits = net(model_input(x[b], config.input, config.rp_eps))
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
            d_hat, logits = net(model_input(va[0], config.input, config.rp_eps))
        res2 = ((d_hat - va[1]) ** 2).numpy()
        walk_va = a_va.astype(bool)
    return _Member(
        state=best[2], mean=[float(v) for v in mean], std=[float(v) for v in std],
        var_walk=float(res2[walk_va].mean() / 2) if walk_va.any() else 0.01,
        var_still=float(res2[~walk_va].mean() / 2) if (~walk_va).any() else 0.0001,
        train={'best_epoch': best[1], 'val_loss': best[0], 'n_train': len(x_tr),
               'n_val': len(x_va), 'member_seed': seed})


def fit_weinberg(logs: list[SensorLog], frame: LocalFrame,
                 base: WeinbergPdrConfig = WeinbergPdrConfig(), progress=print,
                 map_cell_m: float = 2.0) -> WeinbergPdrConfig:
    """Fit K (median over logs of path length / Weinberg units between landmarks), the heading
    offset (pseudo-label displacement bearings vs phone heading) and the heading map (of the
    tracked heading, `base.heading`) on training logs."""
    pdr = WeinbergPdr(base)
    k_logs = []
    headings, disps, walks = [], [], []
    tracked, xys, floors = [], [], []
    for log in logs:
        windows = windows_from_streams(imu_stream(log), mag_stream(log), base.window)
        lm = landmarks_of(log, frame)
        if len(lm) < 2 or not windows:
            continue
        t_end = np.array([w.t_end for w in windows])
        # Steps counted by window k peak in [t_end - stride - lag, t_end - lag).
        t_mid = t_end - base.lag_s - base.window.stride_s / 2
        units = np.array([pdr.step_units(w.data)[1] for w in windows])
        seg = np.searchsorted(lm.t, t_mid) - 1
        inside = (seg >= 0) & (seg < len(lm) - 1)
        units_sum = float(units[inside].sum())
        if units_sum > 0:
            k_logs.append(float(np.sum(np.linalg.norm(np.diff(lm.xy, axis=0), axis=1)))
                          / units_sum)
        steps = step_times(log)
        labels = window_labels(log, frame, t_end, base.window.stride_s, 'steps', steps)
        headings.append(np.array([pdr.phone_heading(w.data) for w in windows])[labels.valid])
        disps.append(labels.disp[labels.valid])
        walks.append(labels.walking[labels.valid])
        tracker = WeinbergPdr(base).tracker
        tracked.append(np.array([tracker.update(w.t_end, w.data)
                                 for w in windows])[labels.valid])
        xy, floor, _ = pseudo_positions(log, frame, t_mid[labels.valid], 'steps', steps)
        xys.append(xy)
        floors.append(floor)
    if not k_logs:
        raise ValueError('fit_weinberg: no steps between landmarks in the training logs')
    k = float(np.median(k_logs))  # median over logs: stairs trials have short 2-D steps
    offset = fit_heading_offset(np.concatenate(headings), np.concatenate(disps),
                                np.concatenate(walks))
    err, dist = heading_errors(np.concatenate(disps), np.concatenate(tracked) + offset)
    heading_map = fit_heading_map(np.concatenate(xys), np.concatenate(floors), err,
                                  np.where(np.concatenate(walks), dist, 0.0), cell_m=map_cell_m)
    progress(f'Weinberg PDR fit: K = {k:.3f}, heading offset = {math.degrees(offset):.1f} deg '
             f'({len(headings)} logs)')
    return WeinbergPdrConfig(k_weinberg=k, heading_offset=offset, lag_s=base.lag_s,
                             step_var=base.step_var, window=base.window, steps=base.steps,
                             heading=base.heading, heading_map=heading_map.to_dict(),
                             fit_info={'n_logs': len(headings), 'k_per_log': k_logs})
