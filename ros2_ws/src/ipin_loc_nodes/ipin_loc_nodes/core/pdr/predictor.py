"""Deep PDR at run time: the trained network, loaded once, one window at a time.

Two kinds of models (the meta's `labels`):
- step-label models ('steps' | 'constant', the paper's scheme): the network (`core.pdr.models`
  PdrCnn / PdrBiLstm) maps the heading-frame features of a window (`core.pdr.features`) to the
  stride's displacement (forward, left) and walking/still logits; the displacement is rotated
  into map axes with the window's phone heading plus the fitted offset.
- segment models ('segments', `SegmentPdrNet`): trained so that their displacements summed over
  each landmark-to-landmark segment equal the segment (offline.pdr_training). The network gives
  a gain on the classic Weinberg step length of the window (or the stride length itself), the
  walking direction relative to the tracked phone heading and a heading correction from the
  stream's recent heading cues (`HeadingHistory`); `segment_motion` turns them into the step,
  the same function at training and at run time.
Both run their network's numpy twin (core.nn_infer): torch is for training
(`offline.pdr_training`), never imported at run time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ipin_loc_nodes.core import nn_infer
from ipin_loc_nodes.core.pdr.features import (
    FEATURES,
    HEADING_HISTORY,
    SIDE,
    HeadingHistory,
    pdr_features,
    side_features,
)
from ipin_loc_nodes.core.pdr.heading import HeadingConfig, HeadingTracker
from ipin_loc_nodes.core.pdr.weinberg import WeinbergPdr, WeinbergPdrConfig
from ipin_loc_nodes.core.types import PdrStep
from ipin_loc_nodes.core.windows import ImuWindow, WindowConfig

META_VERSION = 2  # of the deep PDR's component metadata (1: step-label models only)
MEMBER_PREFIX = 'm'  # an ensemble's state dict: member i's weights under 'm<i>.'
SEGMENT_LABELS = 'segments'
# Bounds of the segment model's heads (each a tanh/sigmoid of the raw output).
GAIN_MAX_LOG = 0.5  # gain on the Weinberg length in [exp(-0.5), exp(0.5)] = [0.61, 1.65]
DIRECT_MAX_M = 1.5  # output 'direct': at most 1.5 m per 0.5 s stride (3 m/s)
ANGLE_MAX_RAD = 0.35  # walking direction relative to the phone heading: within 20 degrees
CORRECTION_MAX_RAD = 0.5  # heading correction from the history: within 29 degrees
MIN_VAR = 1e-4  # m^2 per axis and step: no step is exact


def model_input(x, kind: str, eps: float):
    """Normalised features (B, C, n), a torch tensor (training) -> network input: as is, or
    recurrence plots (B, C, n, n) (the same as core.windows.recurrence_plots with mean 0, std
    1; at run time core.nn_infer.recurrence_plots)."""
    if kind == 'rp':
        return ((x[..., :, None] - x[..., None, :]).abs() <= eps).float()
    return x


def numpy_input(x: np.ndarray, kind: str, eps: float) -> np.ndarray:
    """model_input for the numpy twin: float32 features (B, C, n) -> its input."""
    return nn_infer.recurrence_plots(x, eps) if kind == 'rp' else x


def segment_motion(gain, angle, correction, logits, step_length, heading, output: str, lib):
    """The segment model's raw heads -> (dx, dy, forward length, P(walking), yaw) per window,
    for numpy (`lib=np`, run time) or torch (`lib=torch`, training) arrays alike. `heading`:
    the tracked phone heading plus the fitted offset (rad); `step_length`: the classic
    Weinberg length of the window (m, output 'gain')."""
    p_walk = 1.0 / (1.0 + lib.exp(logits[..., 0] - logits[..., 1]))
    if output == 'gain':
        forward = step_length * lib.exp(GAIN_MAX_LOG * lib.tanh(gain))
    else:
        forward = DIRECT_MAX_M * p_walk / (1.0 + lib.exp(-gain))
    yaw = heading + ANGLE_MAX_RAD * lib.tanh(angle) + CORRECTION_MAX_RAD * lib.tanh(correction)
    return forward * lib.cos(yaw), forward * lib.sin(yaw), forward, p_walk, yaw


@dataclass
class PdrModel:
    """Trained weights plus everything needed to use them (JSON-able meta)."""

    state_dict: dict  # name -> torch tensor (training) or numpy array (a bundle's .npz)
    meta: dict = field(default_factory=dict)

    def model_state(self) -> tuple[dict, dict]:
        return self.state_dict, self.meta


_META_KEYS = ('arch', 'input', 'in_channels', 'window', 'feature_mean', 'feature_std',
              'heading_offset', 'var_walk', 'var_still', 'rp_eps', 'gate_still')
_SEGMENT_META_KEYS = ('arch', 'in_channels', 'window', 'feature_mean', 'feature_std',
                      'side_mean', 'side_std', 'heading_offset', 'output', 'step_model',
                      'history_len', 'var_per_m')


def is_segment_model(meta: dict) -> bool:
    return meta.get('labels') == SEGMENT_LABELS


def load_pdr(state_dict: dict, meta: dict) -> PdrModel:
    """A PdrModel from saved parts; checks that the weights fit the described network
    (ValueError naming what does not)."""
    keys = _SEGMENT_META_KEYS if is_segment_model(meta) else _META_KEYS
    missing = [k for k in keys if k not in meta]
    if missing or meta.get('kind', 'deep_pdr') != 'deep_pdr':
        raise ValueError(f'not a deep PDR model (meta lacks {missing})')
    if meta.get('features', FEATURES) != FEATURES:
        raise ValueError(f'deep PDR model built for features {meta["features"]!r}, this code '
                         f'computes {FEATURES!r}: retrain it')
    if is_segment_model(meta):
        for name, have, want in (('side', meta.get('side', list(SIDE)), list(SIDE)),
                                 ('history', meta.get('history', list(HEADING_HISTORY)),
                                  list(HEADING_HISTORY))):
            if list(have) != want:
                raise ValueError(f'deep PDR model built for {name} inputs {have!r}, this code '
                                 f'computes {want!r}: retrain it')
    _build_members(meta, state_dict)  # strict: raises on mismatched weights
    return PdrModel(state_dict=dict(state_dict), meta=dict(meta))


def member_states(meta: dict, state_dict: dict) -> list[dict]:
    """The state dict of each network of the (ensemble) model."""
    n = int(meta.get('n_members', 1))
    if n == 1:
        return [state_dict]
    out = []
    for i in range(n):
        prefix = f'{MEMBER_PREFIX}{i}.'
        out.append({k[len(prefix):]: v for k, v in state_dict.items() if k.startswith(prefix)})
    return out


def build_network(meta: dict):
    """The (untrained) torch network the meta describes (training)."""
    # on purpose: torch is for training; the run time runs the numpy twin (_build_members)
    from ipin_loc_nodes.core.pdr.models import build_model, build_segment_model

    n_samples = WindowConfig(**meta['window']).n_samples
    if is_segment_model(meta):
        hist = int(meta['history_len'])
        return build_segment_model(meta['arch'], int(meta['in_channels']), n_samples,
                                   len(meta['side_mean']),
                                   (hist, len(HEADING_HISTORY)) if hist else None)
    return build_model(meta['arch'], meta['input'], int(meta['in_channels']), n_samples)


def _build_members(meta: dict, state_dict: dict) -> list:
    """The numpy twin of each member's network (core.nn_infer), its weights checked by a
    first forward pass on inputs of the described shapes."""
    nets = []
    n, channels = WindowConfig(**meta['window']).n_samples, int(meta['in_channels'])
    segment = is_segment_model(meta)
    x = np.zeros((1, channels, n), np.float32)
    if segment:
        hist = int(meta['history_len'])
        probe = (x, np.zeros((1, len(meta['side_mean'])), np.float32),
                 np.zeros((1, hist, len(HEADING_HISTORY)), np.float32) if hist else None)
    else:
        probe = (numpy_input(x, meta['input'], meta['rp_eps']),)
    for state in member_states(meta, state_dict):
        net = (nn_infer.segment_pdr_net(meta['arch'], state) if segment
               else nn_infer.pdr_net(meta['arch'], meta['input'], state))
        try:
            net(*probe)
        except ValueError as exc:  # numpy's 'matmul: ... mismatch' and the like
            raise ValueError(f'deep PDR weights do not fit its {channels} x {n} windows: '
                             f'{exc}') from None
        nets.append(net)
    return nets


class PdrPredictor:
    """Loads the weights once and predicts one window at a time (the numpy twin).

    `predict_many` is a loop over `predict`, so the batch path gives bit for bit what the node
    gives (a batched forward pass may round differently)."""

    def __init__(self, model: PdrModel) -> None:
        meta = model.meta
        self.meta = meta
        self.window = WindowConfig(**meta['window'])
        self._stride_n = int(round(self.window.stride_s * self.window.rate_hz))
        self.nets = _build_members(meta, model.state_dict)
        norms = meta.get('members') or [meta]  # each member's own feature normalisation
        self._norms = [(np.asarray(m['feature_mean'], np.float32)[:, None],
                        np.asarray(m['feature_std'], np.float32)[:, None]) for m in norms]
        self.heading_offset = float(meta['heading_offset'])
        self.segment = is_segment_model(meta)
        if self.segment:
            self._side_norms = [(np.asarray(m['side_mean'], np.float32),
                                 np.asarray(m['side_std'], np.float32)) for m in norms]
            self.steps = WeinbergPdr(WeinbergPdrConfig.from_dict(meta['step_model']))
            self.history_len = int(meta['history_len'])
            self.sideways = bool(meta.get('sideways', True))

    def check(self, window_data: np.ndarray) -> np.ndarray:
        """The window as float32; ValueError when it does not fit the model or is not finite."""
        data = np.asarray(window_data, dtype=np.float32)
        if data.shape != (16, self.window.n_samples):
            raise ValueError(f'window data must have shape (16, {self.window.n_samples}), '
                             f'got {data.shape}')
        if not np.all(np.isfinite(data)):
            raise ValueError('window data has non-finite values (no AHRS orientation?)')
        return data

    def predict(self, window_data: np.ndarray, heading: float | None = None,
                history: np.ndarray | None = None) -> PdrStep:
        """The stride's step; `heading` (rad): the phone heading to rotate it with (a
        `core.pdr.heading.HeadingTracker`'s), default the window's AHRS heading; `history`:
        the stream's `HeadingHistory` rows (segment models with a heading-correction head)."""
        if self.segment:
            return self.predict_segment(window_data, heading, history)[0]
        data = self.check(window_data)
        feats, h = pdr_features(data, self._stride_n)
        if heading is not None:
            h = float(heading)
        fwd = left = p_walk = 0.0
        for net, (mean, std) in zip(self.nets, self._norms):  # the ensemble's mean
            xn = ((feats - mean) / std).astype(np.float32)[None]  # displacement and P(walking)
            d_hat, logits = net(numpy_input(xn, self.meta['input'], self.meta['rp_eps']))
            p_walk += float(nn_infer.softmax(logits, axis=1)[0, 1]) / len(self.nets)
            fwd += float(d_hat[0, 0]) / len(self.nets)
            left += float(d_hat[0, 1]) / len(self.nets)
        if self.meta['gate_still'] and p_walk < 0.5:
            fwd = left = 0.0
        yaw = h + self.heading_offset
        c, s = math.cos(yaw), math.sin(yaw)
        var = p_walk * self.meta['var_walk'] + (1 - p_walk) * self.meta['var_still']
        return PdrStep(dx=c * fwd - s * left, dy=s * fwd + c * left, walking_prob=p_walk,
                       var=float(var))

    def predict_segment(self, window_data: np.ndarray, heading: float | None = None,
                        history: np.ndarray | None = None) -> tuple[PdrStep, float]:
        """A segment model's step and its walking direction (yaw, rad, map frame)."""
        data = self.check(window_data)
        feats, h = pdr_features(data, self._stride_n)
        if heading is not None:
            h = float(heading)
        n_steps, units = self.steps.step_units(data)
        side = side_features(data, units, n_steps)
        length = self.steps.config.k_weinberg * units
        hist = None
        if self.history_len:
            if history is None:
                raise ValueError('this deep PDR model needs the heading history of its stream '
                                 '(core.pdr.predictor.StreamingDeepPdr)')
            hist = np.asarray(history, np.float32)[None]
        dx = dy = p_walk = 0.0
        yaw = []
        for net, (mean, std), (s_mean, s_std) in zip(self.nets, self._norms, self._side_norms):
            xn = ((feats - mean) / std).astype(np.float32)[None]
            sn = ((side - s_mean) / s_std).astype(np.float32)[None]
            gain, angle, corr, logits = net(xn, sn, hist)
            mx, my, _, p, y = segment_motion(
                float(gain[0]), float(angle[0]) if self.sideways else 0.0, float(corr[0]),
                np.asarray(logits[0], np.float64), length, h + self.heading_offset,
                self.meta['output'], np)
            dx += float(mx) / len(self.nets)
            dy += float(my) / len(self.nets)
            p_walk += float(p) / len(self.nets)
            yaw.append(float(y))
        var = self.meta['var_per_m'] * math.hypot(dx, dy) + MIN_VAR
        yaw_mean = float(np.angle(np.sum(np.exp(1j * np.asarray(yaw)))))
        return PdrStep(dx=dx, dy=dy, walking_prob=p_walk, var=float(var)), yaw_mean

    def predict_many(self, windows: list[ImuWindow] | list[np.ndarray]) -> list[PdrStep]:
        return [self.predict(w.data if isinstance(w, ImuWindow) else w) for w in windows]

    def heading_config(self) -> HeadingConfig:
        """The model's heading settings (AHRS for models trained before the gyro heading)."""
        return HeadingConfig(**self.meta.get('heading', {'source': 'ahrs'}))

    def heading_tracker(self, config: HeadingConfig | None = None) -> HeadingTracker:
        """A fresh per-log heading tracker over this model's stride samples (the model's
        heading settings unless `config` is given)."""
        config = config or self.heading_config()
        n = self.window.n_samples
        return HeadingTracker(config, self.window, n - self._stride_n, n)

    def heading_history(self) -> HeadingHistory | None:
        """A fresh per-log heading history (None: the model has no heading-correction head)."""
        if not (self.segment and self.history_len):
            return None
        n = self.window.n_samples
        return HeadingHistory(self.history_len, self.window.stride_s, self.window.rate_hz,
                              n - self._stride_n, n)


class StreamingDeepPdr:
    """The deep PDR of one log: the shared predictor plus the log's heading tracker and
    heading history."""

    def __init__(self, predictor: PdrPredictor, heading: HeadingConfig | None = None) -> None:
        self.predictor = predictor
        self.tracker = predictor.heading_tracker(heading)
        self.history = predictor.heading_history()

    def step(self, window: ImuWindow) -> PdrStep:
        data = self.predictor.check(window.data)  # a rejected window leaves the state alone
        heading = self.tracker.update(window.t_end, data)
        history = None if self.history is None else self.history.update(window.t_end, data,
                                                                         heading)
        return self.predictor.predict(data, heading, history)
