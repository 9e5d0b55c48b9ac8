"""Deep PDR at run time: the trained network, loaded once, one window at a time.

The network (`core.pdr.models`) maps the heading-frame features of a window
(`core.pdr.features`) to the stride's displacement (forward, left) and walking/still logits;
the predictor rotates the displacement back into map axes with the window's phone heading plus
the fitted offset. It runs the network's numpy twin (core.nn_infer): torch is for training
(`offline.pdr_training`), never imported at run time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ipin_loc_nodes.core import nn_infer
from ipin_loc_nodes.core.pdr.features import FEATURES, pdr_features
from ipin_loc_nodes.core.pdr.heading import HeadingConfig, HeadingTracker
from ipin_loc_nodes.core.types import PdrStep
from ipin_loc_nodes.core.windows import ImuWindow, WindowConfig

META_VERSION = 1  # of the deep PDR's component metadata
MEMBER_PREFIX = 'm'  # an ensemble's state dict: member i's weights under 'm<i>.'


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


@dataclass
class PdrModel:
    """Trained weights plus everything needed to use them (JSON-able meta)."""

    state_dict: dict  # name -> torch tensor (training) or numpy array (a bundle's .npz)
    meta: dict = field(default_factory=dict)

    def model_state(self) -> tuple[dict, dict]:
        return self.state_dict, self.meta


_META_KEYS = ('arch', 'input', 'in_channels', 'window', 'feature_mean', 'feature_std',
              'heading_offset', 'var_walk', 'var_still', 'rp_eps', 'gate_still')


def load_pdr(state_dict: dict, meta: dict) -> PdrModel:
    """A PdrModel from saved parts; checks that the weights fit the described network
    (ValueError naming what does not)."""
    missing = [k for k in _META_KEYS if k not in meta]
    if missing or meta.get('kind', 'deep_pdr') != 'deep_pdr':
        raise ValueError(f'not a deep PDR model (meta lacks {missing})')
    if meta.get('features', FEATURES) != FEATURES:
        raise ValueError(f'deep PDR model built for features {meta["features"]!r}, this code '
                         f'computes {FEATURES!r}: retrain it')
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


def _build_members(meta: dict, state_dict: dict) -> list[nn_infer.PdrNet]:
    """The numpy twin of each member's network, its weights checked by a first forward pass
    on a window of the described shape."""
    nets = []
    n, channels = WindowConfig(**meta['window']).n_samples, int(meta['in_channels'])
    probe = numpy_input(np.zeros((1, channels, n), np.float32), meta['input'], meta['rp_eps'])
    for state in member_states(meta, state_dict):
        net = nn_infer.pdr_net(meta['arch'], meta['input'], state)
        try:
            net(probe)
        except ValueError as exc:  # numpy's 'shapes ... not aligned' and the like
            raise ValueError(f'deep PDR weights do not fit {channels} x {n} windows: '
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

    def check(self, window_data: np.ndarray) -> np.ndarray:
        """The window as float32; ValueError when it does not fit the model or is not finite."""
        data = np.asarray(window_data, dtype=np.float32)
        if data.shape != (16, self.window.n_samples):
            raise ValueError(f'window data must have shape (16, {self.window.n_samples}), '
                             f'got {data.shape}')
        if not np.all(np.isfinite(data)):
            raise ValueError('window data has non-finite values (no AHRS orientation?)')
        return data

    def predict(self, window_data: np.ndarray, heading: float | None = None) -> PdrStep:
        """The stride's step; `heading` (rad): the phone heading to rotate it with (a
        `core.pdr.heading.HeadingTracker`'s), default the window's AHRS heading."""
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


class StreamingDeepPdr:
    """The deep PDR of one log: the shared predictor plus the log's heading tracker."""

    def __init__(self, predictor: PdrPredictor, heading: HeadingConfig | None = None) -> None:
        self.predictor = predictor
        self.tracker = predictor.heading_tracker(heading)

    def step(self, window: ImuWindow) -> PdrStep:
        data = self.predictor.check(window.data)  # a rejected window leaves the tracker alone
        return self.predictor.predict(data, self.tracker.update(window.t_end, data))
