"""Training the PDRs: the deep PDR (segment loss, or the paper's step pseudo labels) and the
Weinberg fit.

Segment loss (`labels='segments'`, the default): landmarks are exact but sparse. Between two
consecutive landmarks the network's displacements, rotated by the heading the predictor uses at
run time (the tracked phone heading plus the offset, plus the network's own angle and
correction heads), must add up to the segment's true displacement, whatever the shape of the
walk in between; a segment whose ends lie on different floors (stairs) is left out. Each window
counts by the share of its stride inside the segment. A small extra term follows the
step-following pseudo labels' stride length, and a cross-entropy trains walking/still. The
logs of each phone weigh the same in total. Early stopping and the ensemble members' choice
of epoch use the integrated segment error of held-out training logs (sum of |error| over sum of
segment lengths), not a per-window loss.

Step labels (`labels='steps' | 'constant'`): L2 on the heading-frame displacement of each
window + alpha * cross-entropy on walking/still, early stopping on that loss.

Adam, seeded and repeatable (deterministic CPU kernels, one thread).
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
from ipin_loc_nodes.core.pdr.features import (
    FEATURES,
    HEADING_HISTORY,
    N_FEATURES,
    SIDE,
    HeadingHistory,
    pdr_features,
    side_features,
)
from ipin_loc_nodes.core.pdr.heading import HeadingConfig, HeadingTracker
from ipin_loc_nodes.core.pdr.models import OUTPUTS, build_model, build_segment_model
from ipin_loc_nodes.core.pdr.predictor import (
    MEMBER_PREFIX,
    META_VERSION,
    SEGMENT_LABELS,
    PdrModel,
    build_network,
    member_states,
    model_input,
    segment_motion,
)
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


LABELS = (SEGMENT_LABELS, 'steps', 'constant')


@dataclass(frozen=True)
class PdrTrainConfig:
    arch: str = 'bilstm'  # 'cnn' | 'bilstm' (best mean over 3 seeds on the validation split)
    input: str = 'raw'  # 'raw' | 'rp' (recurrence plots, CNN, step labels only)
    labels: str = SEGMENT_LABELS  # 'segments' (segment loss) | 'steps' | 'constant' (paper)
    # --- segment models only ---
    output: str = 'gain'  # 'gain' on the Weinberg step length | 'direct' stride length
    # The two heading heads are off by default: on the validation split they bought nothing
    # inside the full system, and on routes not walked in training (eval_new_routes.py) they
    # made it worse; the ablation keeps them as variants.
    sideways: bool = False  # the angle head (walking direction relative to the phone heading)
    history_s: float = 0.0  # causal heading history of the correction head (s); 0: no head
    step_weight: float = 0.1  # weight of the step-following stride-length term
    mask_stairs: bool = True  # leave out segments whose landmarks are on different floors
    # ... and follow the step pseudo labels' 2-D stride length there with this weight instead
    # (a stairs segment's windows are otherwise left to what flat walking taught the network)
    stairs_step_weight: float = 1.0
    phone_balance: bool = True  # every phone's logs weigh the same in total
    augment_gain: float = 0.0  # acceleration gain drawn in [1 - a, 1 + a] per log and epoch
    gyro_noise: float = 0.05  # noise on the normalised gyroscope inputs (training only)
    rp_eps: float = 0.5  # recurrence threshold, in training standard deviations
    epochs: int = 30
    patience: int = 5  # epochs without a better held-out error before stopping
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-5
    alpha: float = 1.0  # weight of the activity cross-entropy
    val_fraction: float = 0.2  # share of the training logs held out for early stopping
    seed: int = 0
    # One thread: with two, the same seed and data did not always give the same model (see
    # CHANGELOG.md); one thread is repeatable.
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
              prepared: list | None = None,
              step_model: WeinbergPdrConfig | None = None) -> PdrModel:
    """Train the deep PDR on `logs` (each with >= 2 landmarks): through the segment loss
    (`config.labels == 'segments'`, `step_model`: the fitted Weinberg PDR whose step length a
    'gain' model corrects) or on step pseudo labels.

    `prepared`: `prepare_sequence` (segments) or `prepare_log` (step labels) results for these
    logs, to share windowing across trainings.
    """
    if config.labels not in LABELS:
        raise ValueError(f'PDR labels must be one of {LABELS}, got {config.labels!r}')
    if config.labels == SEGMENT_LABELS:
        return train_segment_pdr(logs, frame, config, step_model or WeinbergPdrConfig(),
                                 progress, prepared)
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
    state = ensemble_state([m.state for m in members])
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


def ensemble_state(states: list[dict]) -> dict:
    """One state dict for the ensemble: a single network's as is, else each member's keys
    under its prefix (`core.pdr.predictor.member_states` splits it again)."""
    if len(states) == 1:
        return states[0]
    return {f'{MEMBER_PREFIX}{i}.{k}': v for i, st in enumerate(states) for k, v in st.items()}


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


# --- the segment loss -----------------------------------------------------------------------

@dataclass
class LogSequence:
    """One training log for the segment loss: the windows the landmarks' span touches, with
    the inputs the predictor computes for them at run time (the same objects, fed in order),
    and the log's landmark segments."""

    name: str
    phone: str
    t_end: np.ndarray  # (N,) window ends (s)
    features: np.ndarray  # (N, 13, n) float32, heading-frame features
    side: np.ndarray  # (N, N_SIDE) float32
    history: np.ndarray | None  # (N, H, N_HISTORY) float32 (None: no correction head)
    step_length: np.ndarray  # (N,) the Weinberg step length of each window (m)
    heading: np.ndarray  # (N,) the tracked phone heading (rad, without the offset)
    walking: np.ndarray  # (N,) bool, step-following pseudo label
    labelled: np.ndarray  # (N,) bool: the pseudo labels are defined (inside the landmarks)
    step_disp: np.ndarray  # (N, 2) step-following pseudo-label displacement (map, m)
    xy: np.ndarray  # (N, 2) pseudo position at mid-stride (map; NaN outside), heading map
    floor: np.ndarray  # (N,)
    seg_share: np.ndarray  # (S, N) share of each window's stride inside each segment
    seg_disp: np.ndarray  # (S, 2) the segment's true displacement (map, m)
    stairs: np.ndarray | None = None  # (N,) bool: the stride lies in a masked (stairs) segment

    @property
    def seg_len(self) -> np.ndarray:
        return np.linalg.norm(self.seg_disp, axis=1)


def segment_shares(t_end: np.ndarray, stride_s: float, shift_s: float, lm_t: np.ndarray,
                   keep: np.ndarray) -> np.ndarray:
    """(S, N): the share of each window's stride [t_end - shift - stride, t_end - shift] that
    lies inside segment i = [lm_t[i], lm_t[i + 1]], for the segments with keep[i]."""
    t0 = np.asarray(t_end, float)[None, :] - shift_s - stride_s
    t1 = t0 + stride_s
    a, b = lm_t[:-1][keep][:, None], lm_t[1:][keep][:, None]
    return np.clip((np.minimum(t1, b) - np.maximum(t0, a)) / stride_s, 0.0, 1.0)


def prepare_sequence(log: SensorLog, frame: LocalFrame, config: PdrTrainConfig,
                     step_model: WeinbergPdrConfig) -> LogSequence:
    """The segment-loss inputs of one training log (`LogSequence`). Every window goes through
    the run-time objects (heading tracker, heading history, Weinberg step units) in order, so
    training sees what the node computes; the segments are its consecutive landmarks (those on
    two floors left out with `config.mask_stairs`)."""
    window = config.window
    n = window.n_samples
    stride_n = int(round(window.stride_s * window.rate_hz))
    tracker = HeadingTracker(config.heading, window, n - stride_n, n)
    history_len = history_length(config)
    history = HeadingHistory(history_len, window.stride_s, window.rate_hz, n - stride_n, n) \
        if history_len else None
    steps = WeinbergPdr(step_model)
    t_end, feats, side, hist, length, heading = [], [], [], [], [], []
    for w in windows_from_streams(imu_stream(log), mag_stream(log), window):
        if not np.all(np.isfinite(w.data)):  # rejected at run time, state untouched
            continue
        f, _ = pdr_features(w.data, stride_n)
        h = tracker.update(w.t_end, w.data)
        n_steps, units = steps.step_units(w.data)
        t_end.append(w.t_end)
        feats.append(f)
        side.append(side_features(w.data, units, n_steps))
        length.append(step_model.k_weinberg * units)
        heading.append(h)
        if history is not None:
            hist.append(history.update(w.t_end, w.data, h))
    lm = landmarks_of(log, frame)
    t_end = np.asarray(t_end, float)
    if len(lm) < 2 or len(t_end) == 0:
        raise ValueError(f'{log.path}: no segment to train on ({len(lm)} landmarks, '
                         f'{len(t_end)} windows)')
    keep = np.ones(len(lm) - 1, bool)
    if config.mask_stairs:
        keep &= lm.floor[:-1] == lm.floor[1:]
    keep &= np.diff(lm.t) > 0
    shift = step_model.lag_s if config.output == 'gain' else 0.0
    share = segment_shares(t_end, window.stride_s, shift, lm.t, keep)
    step_t = step_times(log)
    labels = window_labels(log, frame, t_end, window.stride_s, 'steps', step_t)
    use = share.sum(axis=0) > 0
    use |= labels.valid
    stairs = segment_shares(t_end, window.stride_s, shift, lm.t,
                            ~keep & (np.diff(lm.t) > 0)).sum(axis=0) > 0
    xy, floor, _ = pseudo_positions(log, frame, t_end - window.stride_s / 2, 'steps', step_t)
    idx = np.flatnonzero(use)
    return LogSequence(
        name=str(log.path), phone=log.phone_model, t_end=t_end[idx],
        features=np.stack(feats)[idx], side=np.stack(side)[idx],
        history=np.stack(hist)[idx] if hist else None,
        step_length=np.asarray(length)[idx], heading=np.asarray(heading)[idx],
        walking=labels.walking[idx], labelled=labels.valid[idx], step_disp=labels.disp[idx],
        xy=xy[idx], floor=np.asarray(floor)[idx], seg_share=share[:, idx],
        seg_disp=(lm.xy[1:] - lm.xy[:-1])[keep], stairs=stairs[idx])


def history_length(config: PdrTrainConfig) -> int:
    """Strides of heading history the correction head sees (0: no head)."""
    return int(round(config.history_s / config.window.stride_s)) if config.history_s > 0 else 0


def segment_loss(pred: torch.Tensor, seg_disp: torch.Tensor, seg_len: torch.Tensor
                 ) -> torch.Tensor:
    """The segment loss of one log: mean over its segments of |sum of the predicted
    displacements - true displacement|^2 / max(length, 1 m) (pred: (S, 2) sums, e.g.
    `seg_share @ displacements`)."""
    return (((pred - seg_disp) ** 2).sum(dim=1) / torch.clamp(seg_len, min=1.0)).mean()


def segment_error(pred: np.ndarray, seqs: list[LogSequence]) -> float:
    """Integrated segment error: sum over segments of |predicted - true displacement| over the
    sum of their lengths (pred: each sequence's (S, 2) predicted segment displacements)."""
    err = sum(float(np.linalg.norm(p - s.seg_disp, axis=1).sum()) for p, s in zip(pred, seqs))
    total = sum(float(s.seg_len.sum()) for s in seqs)
    return err / total if total > 0 else math.nan


def train_segment_pdr(logs: list[SensorLog], frame: LocalFrame, config: PdrTrainConfig,
                      step_model: WeinbergPdrConfig, progress: Callable[[str], None] = print,
                      prepared: list[LogSequence] | None = None) -> PdrModel:
    """The segment-loss deep PDR (see the module docstring); `prepared`: `prepare_sequence`
    results of these logs."""
    t_start = time.monotonic()
    if config.output not in OUTPUTS:
        raise ValueError(f'PDR output must be one of {OUTPUTS}, got {config.output!r}')
    if config.input != 'raw':
        raise ValueError("the segment-loss PDR takes raw windows only (input='raw')")
    data = prepared
    if data is None:
        data = []
        for log in logs:
            try:
                data.append(prepare_sequence(log, frame, config, step_model))
            except ValueError as exc:
                progress(f'[train] deep PDR: skipped {exc}')
    n_seg = sum(len(d.seg_disp) for d in data)
    if n_seg < 2:
        raise ValueError(f'train_pdr: the segment loss needs landmark segments, the training '
                         f'logs have {n_seg} (in {len(data)} logs with two landmarks or more)')
    walking = np.concatenate([d.walking & d.labelled for d in data])
    if not walking.any():
        raise ValueError('train_pdr: no walking window between landmarks in the training logs '
                         '(no step detected?)')
    offset = fit_heading_offset(np.concatenate([d.heading for d in data]),
                                np.concatenate([d.step_disp for d in data]), walking)
    members = [_train_segment_member(data, offset, config, i, progress)
               for i in range(config.n_members)]
    state = ensemble_state([m.state for m in members])
    first = members[0]
    meta = {
        'version': META_VERSION,
        'kind': 'deep_pdr',
        'arch': config.arch,
        'input': 'raw',
        'labels': SEGMENT_LABELS,
        'output': config.output,
        'sideways': config.sideways,
        'in_channels': N_FEATURES,
        'features': FEATURES,
        'side': list(SIDE),
        'history': list(HEADING_HISTORY),
        'history_len': history_length(config),
        'window': asdict(config.window),
        'feature_mean': first.mean,
        'feature_std': first.std,
        'side_mean': first.side_mean,
        'side_std': first.side_std,
        'heading_offset': offset,
        'heading': config.heading.to_dict(),
        'step_model': {k: v for k, v in step_model.to_dict().items()
                       if k not in ('heading_map', 'fit_info')},
        'var_per_m': float(np.mean([m.var_per_m for m in members])),
        'n_members': config.n_members,
        'members': [{'feature_mean': m.mean, 'feature_std': m.std,
                     'side_mean': m.side_mean, 'side_std': m.side_std, **m.train}
                    for m in members],
        'train': {**first.train, 'seed': config.seed, 'segments': n_seg,
                  'seconds': round(time.monotonic() - t_start, 1)},
    }
    model = PdrModel(state_dict=state, meta=meta)
    meta['heading_map'] = _segment_heading_map(model, data, config.heading_map_cell_m)
    progress(f'deep PDR trained in {meta["train"]["seconds"]} s ({config.n_members} '
             f'network(s), best epochs {[m.train["best_epoch"] for m in members]}, held-out '
             f'segment error {[round(m.train["val_segment_error"], 4) for m in members]})')
    return model


@dataclass
class _SegmentMember:
    state: dict
    mean: list[float]
    std: list[float]
    side_mean: list[float]
    side_std: list[float]
    var_per_m: float
    train: dict


class _Tensors:
    """One sequence as tensors (normalised inputs, targets)."""

    def __init__(self, d: LogSequence, mean, std, s_mean, s_std, offset: float) -> None:
        self.x = torch.from_numpy(((d.features - mean[None, :, None])
                                   / std[None, :, None]).astype(np.float32))
        self.side = torch.from_numpy(((d.side - s_mean) / s_std).astype(np.float32))
        self.side_mean = torch.from_numpy(np.asarray(s_mean, np.float32))
        self.side_std = torch.from_numpy(np.asarray(s_std, np.float32))
        self.history = None if d.history is None else torch.from_numpy(d.history)
        self.length = torch.from_numpy(d.step_length.astype(np.float32))
        self.heading = torch.from_numpy((d.heading + offset).astype(np.float32))
        self.share = torch.from_numpy(d.seg_share.astype(np.float32))
        self.seg_disp = torch.from_numpy(d.seg_disp.astype(np.float32))
        self.seg_len = torch.from_numpy(d.seg_len.astype(np.float32))
        lab = d.labelled
        self.lab_idx = torch.from_numpy(np.flatnonzero(lab))
        self.walk = torch.from_numpy(d.walking[lab].astype(np.int64))
        walk_lab = d.labelled & d.walking
        self.walk_idx = torch.from_numpy(np.flatnonzero(walk_lab))
        self.walk_len = torch.from_numpy(
            np.linalg.norm(d.step_disp[walk_lab], axis=1).astype(np.float32))
        stairs = d.stairs if d.stairs is not None else np.zeros(len(walk_lab), bool)
        self.stairs_idx = torch.from_numpy(np.flatnonzero(walk_lab[walk_lab] & stairs[walk_lab]))


def _segment_forward(net, t: _Tensors, config: PdrTrainConfig, sideways: bool,
                     gain_aug: float = 1.0, gyro_noise: torch.Tensor | None = None):
    x = t.x if gyro_noise is None else t.x + gyro_noise
    side = t.side
    length = t.length
    if gain_aug != 1.0:  # the acceleration scaled: |a|'s std by gain, Weinberg's units by
        length = length * gain_aug ** 0.25  # gain ** 0.25
        raw = side * t.side_std + t.side_mean
        raw = raw.clone()
        raw[:, 0] += math.log(gain_aug)
        raw[:, 1] = torch.log1p(torch.expm1(raw[:, 1]) * gain_aug ** 0.25)
        side = (raw - t.side_mean) / t.side_std
    gain, angle, corr, logits = net(x, side, t.history)
    if not sideways:
        angle = torch.zeros_like(angle)
    dx, dy, fwd, p_walk, _ = segment_motion(gain, angle, corr, logits, length, t.heading,
                                            config.output, torch)
    pred = t.share @ torch.stack([dx, dy], dim=1)
    return pred, fwd, logits


def _train_segment_member(data: list[LogSequence], offset: float, config: PdrTrainConfig,
                          index: int, progress: Callable[[str], None]) -> _SegmentMember:
    """One network of the ensemble: member i trains with seed + 1000 i, which also picks the
    logs its early stopping holds out."""
    seed = config.seed + 1000 * index
    train_idx, val_idx = _early_stopping_split([d.phone for d in data], config.val_fraction,
                                               seed)
    tr = [data[i] for i in train_idx]
    va = [data[i] for i in val_idx] or tr
    x_tr = np.concatenate([d.features for d in tr])
    mean = x_tr.mean(axis=(0, 2))
    std = np.maximum(x_tr.std(axis=(0, 2)), 1e-6)
    side_tr = np.concatenate([d.side for d in tr])
    s_mean = side_tr.mean(axis=0)
    s_std = np.maximum(side_tr.std(axis=0), 1e-3)
    tr_t = [_Tensors(d, mean, std, s_mean, s_std, offset) for d in tr]
    va_t = [_Tensors(d, mean, std, s_mean, s_std, offset) for d in va]
    phones = [d.phone for d in tr]
    n_phones = len(set(phones))
    weight = [len(tr) / (n_phones * phones.count(p)) if config.phone_balance else 1.0
              for p in phones]
    progress(f'deep PDR {config.arch}/{config.output}/segments #{index}: '
             f'{sum(len(d.seg_disp) for d in tr)} segments in {len(tr)} logs + '
             f'{sum(len(d.seg_disp) for d in va)} held out in {len(va)}, heading offset '
             f'{math.degrees(offset):.1f} deg, history {history_length(config)} strides')
    rng = np.random.default_rng(seed)
    with _Deterministic(seed, config.threads):
        net = build_segment_model(config.arch, N_FEATURES, config.window.n_samples, len(SIDE),
                                  (history_length(config), len(HEADING_HISTORY))
                                  if history_length(config) else None)
        opt = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        ce = nn.CrossEntropyLoss()

        def evaluate() -> tuple[float, list[np.ndarray]]:
            net.eval()
            with torch.inference_mode():
                preds = [_segment_forward(net, t, config, config.sideways)[0].numpy()
                         for t in va_t]
            return segment_error(preds, va), preds

        # Epoch 0, the untrained network (a 'gain' model is then the Weinberg PDR), is a
        # candidate too: training keeps a network only if it is better on held-out logs.
        va_err, _ = evaluate()
        best = (va_err, 0, {k: v.clone() for k, v in net.state_dict().items()}, None)
        progress(f'  epoch   0  held-out segment error {va_err:.4f}')
        for epoch in range(1, config.epochs + 1):
            t0 = time.monotonic()
            net.train(True)
            total = 0.0
            for i in rng.permutation(len(tr_t)):
                t = tr_t[i]
                gain_aug = (float(rng.uniform(1 - config.augment_gain, 1 + config.augment_gain))
                            if config.augment_gain > 0 else 1.0)
                noise = None
                if config.gyro_noise > 0:
                    noise = torch.zeros_like(t.x)
                    noise[:, 4:8] = torch.from_numpy(rng.normal(
                        0.0, config.gyro_noise, (len(t.x), 4, t.x.shape[2])).astype(np.float32))
                pred, fwd, logits = _segment_forward(net, t, config, config.sideways, gain_aug,
                                                     noise)
                loss = segment_loss(pred, t.seg_disp, t.seg_len)
                if len(t.walk_idx):
                    step_err = (fwd[t.walk_idx] - t.walk_len) ** 2
                    if config.step_weight > 0:
                        loss = loss + config.step_weight * step_err.mean()
                    if config.stairs_step_weight > 0 and len(t.stairs_idx):
                        loss = loss + config.stairs_step_weight * step_err[t.stairs_idx].mean()
                if config.alpha > 0 and len(t.lab_idx):
                    loss = loss + config.alpha * ce(logits[t.lab_idx], t.walk)
                loss = weight[i] * loss
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += loss.item()
            va_err, _ = evaluate()
            progress(f'  epoch {epoch:3d}  train loss {total / len(tr_t):.4f}  held-out segment '
                     f'error {va_err:.4f}  ({time.monotonic() - t0:.1f} s)')
            if va_err < best[0]:
                best = (va_err, epoch, {k: v.clone() for k, v in net.state_dict().items()}, None)
            elif epoch - best[1] >= config.patience:
                progress(f'  early stop: best epoch {best[1]}')
                break
        net.load_state_dict(best[2])
        va_err, preds = evaluate()
    # Along-track variance per metre walked, from the held-out segments (the heading part of
    # the error is the filter's heading-bias state's).
    along = np.concatenate([np.linalg.norm(p, axis=1) - d.seg_len for p, d in zip(preds, va)])
    lengths = np.concatenate([d.seg_len for d in va])
    var_per_m = float(np.sum(along ** 2) / max(float(lengths.sum()), 1e-9))
    return _SegmentMember(
        state=best[2], mean=[float(v) for v in mean], std=[float(v) for v in std],
        side_mean=[float(v) for v in s_mean], side_std=[float(v) for v in s_std],
        var_per_m=var_per_m,
        train={'best_epoch': best[1], 'val_segment_error': va_err, 'n_train_logs': len(tr),
               'n_val_logs': len(val_idx), 'member_seed': seed})


def _segment_heading_map(model: PdrModel, data: list[LogSequence], cell_m: float) -> dict | None:
    """The heading map of a segment model: the error of its own walking direction (tracked
    heading + offset + angle + correction) against the step-following labels' bearings, on
    the training windows."""
    nets = []
    for st in member_states(model.meta, model.state_dict):
        net = build_network(model.meta)
        net.load_state_dict(st)
        net.eval()
        nets.append(net)
    norms = model.meta['members']
    errs, dists, xys, floors = [], [], [], []
    with torch.inference_mode():
        for d in data:
            yaws = []
            for net, nm in zip(nets, norms):
                t = _Tensors(d, np.asarray(nm['feature_mean']), np.asarray(nm['feature_std']),
                             np.asarray(nm['side_mean']), np.asarray(nm['side_std']),
                             float(model.meta['heading_offset']))
                gain, angle, corr, logits = net(t.x, t.side, t.history)
                if not model.meta.get('sideways', True):
                    angle = torch.zeros_like(angle)
                yaws.append(segment_motion(gain, angle, corr, logits, t.length, t.heading,
                                           model.meta['output'], torch)[4].numpy())
            yaw = np.angle(np.mean(np.exp(1j * np.asarray(yaws)), axis=0))
            use = d.labelled & d.walking
            err, dist = heading_errors(d.step_disp[use], yaw[use])
            errs.append(err)
            dists.append(dist)
            xys.append(d.xy[use])
            floors.append(d.floor[use])
    if not errs or not sum(len(e) for e in errs):
        return None
    return fit_heading_map(np.concatenate(xys), np.concatenate(floors), np.concatenate(errs),
                           np.concatenate(dists), cell_m=cell_m).to_dict()
