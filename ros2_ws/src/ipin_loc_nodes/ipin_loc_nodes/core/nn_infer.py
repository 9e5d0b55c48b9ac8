"""Run-time inference of the project's small networks in plain numpy: no torch at run time.

The networks have a few thousand to a few hundred thousand weights; importing torch to run
them cost a node about 2.5 s and 220 MB at start-up, numpy costs nothing more (every node has
it). Training keeps torch (core.pdr.models, core.wifi.vae); each torch network has its numpy
twin here, built layer by layer from the same state dict (numpy arrays, the bundle's .npz),
every layer a torch module of the same name: Linear, Conv1d / Conv2d, MaxPool1d / MaxPool2d,
LSTM (bidirectional too), ReLU, ELU, Tanh, Flatten (Dropout is the identity at inference).
The twins: the deep PDR's networks (`pdr_net`, `segment_pdr_net`) and the WiFi VAE
(`wifi_vae_net`).

A twin reads every tensor of its state dict, with its shape checked on a first forward pass,
so weights of a changed architecture fail at load with the names the twin did not use. The
twins equal torch within 1e-6 on every window (tests/unit/test_nn_infer.py, over every
architecture `core.pdr.models.build_model` and `build_segment_model` make, and the WiFi VAE,
on real windows and scans and random weights). They
compute in float64 from the float32 weights and inputs, so their own rounding is far below
torch's float32 rounding.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

DTYPE = np.float64
Layer = Callable[[np.ndarray], np.ndarray]


class StateDict:
    """The tensors of one network as numpy arrays (torch tensors are converted), and which of
    them the twin has taken: `check_all_used` names the rest."""

    def __init__(self, state: Mapping[str, object]) -> None:
        self.arrays = {k: to_numpy(v) for k, v in state.items()}
        self.used: set[str] = set()

    def take(self, name: str) -> np.ndarray:
        if name not in self.arrays:
            raise ValueError(f'weights lack {name!r}')
        self.used.add(name)
        return self.arrays[name].astype(DTYPE)

    def shape(self, name: str) -> tuple[int, ...]:
        if name not in self.arrays:
            raise ValueError(f'weights lack {name!r}')
        return self.arrays[name].shape

    def check_all_used(self) -> None:
        unused = sorted(set(self.arrays) - self.used)
        if unused:
            raise ValueError(f'weights {unused[:8]} are not used by its numpy twin '
                             '(core.nn_infer): the network changed, add the layers there')


def to_numpy(value) -> np.ndarray:
    """An array or a torch tensor (a bundle read through torch) as a numpy array, without
    importing torch."""
    if hasattr(value, 'detach'):
        value = value.detach().cpu().numpy()
    return np.asarray(value)


# ----------------------------------------------------------------------------- layers


class Linear:
    def __init__(self, state: StateDict, name: str) -> None:
        self.weight_t = state.take(f'{name}.weight').T.copy()
        self.bias = state.take(f'{name}.bias')

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return x @ self.weight_t + self.bias


class Conv:
    """Conv1d or Conv2d (stride 1, zero padding `padding` on every side), by im2col: the
    weight's shape (out, in, *kernel) says which."""

    def __init__(self, state: StateDict, name: str, padding: int) -> None:
        weight = state.take(f'{name}.weight')
        self.kernel = weight.shape[2:]
        self.out_channels = weight.shape[0]
        self.weight_t = weight.reshape(self.out_channels, -1).T.copy()  # (in * kernel, out)
        self.bias = state.take(f'{name}.bias')
        self.padding = int(padding)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        nd = len(self.kernel)  # x: (B, C, *spatial)
        p = self.padding
        x = np.pad(x, [(0, 0), (0, 0)] + [(p, p)] * nd)
        cols = np.lib.stride_tricks.sliding_window_view(x, self.kernel, axis=tuple(
            range(2, 2 + nd)))  # (B, C, *out_spatial, *kernel)
        b = cols.shape[0]
        spatial = cols.shape[2:2 + nd]
        # (B, *out_spatial, C, *kernel) -> (B * prod(out_spatial), C * prod(kernel)): one
        # 2-D product (BLAS)
        order = (0, *range(2, 2 + nd), 1, *range(2 + nd, 2 + 2 * nd))
        cols = cols.transpose(order).reshape(b * int(np.prod(spatial)), -1)
        out = (cols @ self.weight_t + self.bias).reshape(b, -1, self.out_channels)
        return out.transpose(0, 2, 1).reshape(b, self.out_channels, *spatial)


class MaxPool:
    """MaxPool1d / MaxPool2d with kernel = stride = `size` over the last `nd` axes (floor)."""

    def __init__(self, size: int, nd: int) -> None:
        self.size, self.nd = int(size), int(nd)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        k = self.size
        lead, spatial = x.shape[:-self.nd], x.shape[-self.nd:]
        keep = tuple(slice(0, (s // k) * k) for s in spatial)
        x = x[(Ellipsis, *keep)]
        shape = list(lead)
        for s in spatial:
            shape += [s // k, k]
        x = x.reshape(shape)
        axes = tuple(len(lead) + 2 * i + 1 for i in range(self.nd))
        return x.max(axis=axes)


def relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0)


def elu(x: np.ndarray) -> np.ndarray:
    return np.where(x > 0.0, x, np.expm1(np.minimum(x, 0.0)))


def flatten(x: np.ndarray) -> np.ndarray:
    return x.reshape(x.shape[0], -1)


def identity(x: np.ndarray) -> np.ndarray:  # Dropout at inference
    return x


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def softmax(x: np.ndarray, axis: int = -1) -> np.ndarray:
    e = np.exp(x - x.max(axis=axis, keepdims=True))
    return e / e.sum(axis=axis, keepdims=True)


class Lstm:
    """torch.nn.LSTM, one layer, batch_first, uni- or bidirectional: (B, n, in) ->
    (B, n, directions * hidden). Both directions step together (one matmul per time step)."""

    def __init__(self, state: StateDict, name: str) -> None:
        suffixes = [''] + (['_reverse'] if f'{name}.weight_ih_l0_reverse' in state.arrays
                           else [])
        if f'{name}.weight_ih_l1' in state.arrays:
            raise ValueError(f'{name}: a multi-layer LSTM has no numpy twin yet')
        self.w_ih_t = [state.take(f'{name}.weight_ih_l0{s}').T for s in suffixes]
        self.bias = [state.take(f'{name}.bias_ih_l0{s}') + state.take(f'{name}.bias_hh_l0{s}')
                     for s in suffixes]
        self.w_hh_t = np.stack([state.take(f'{name}.weight_hh_l0{s}').T for s in suffixes])
        self.hidden = self.w_hh_t.shape[1]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        b, n, _ = x.shape
        d, hid = len(self.w_ih_t), self.hidden
        # Input projections of every step at once; the reverse direction reads time backwards.
        gx = np.stack([x @ w + bias for w, bias in zip(self.w_ih_t, self.bias)], axis=1)
        if d == 2:
            gx[:, 1] = gx[:, 1, ::-1]
        h = np.zeros((b, d, 1, hid), DTYPE)
        c = np.zeros((b, d, hid), DTYPE)
        out = np.empty((n, b, d, hid), DTYPE)
        for t in range(n):
            g = gx[:, :, t] + (h @ self.w_hh_t)[:, :, 0]  # (B, d, 4 hid): i, f, g, o
            s = sigmoid(g)
            c = s[..., hid:2 * hid] * c + s[..., :hid] * np.tanh(g[..., 2 * hid:3 * hid])
            h_t = s[..., 3 * hid:] * np.tanh(c)
            out[t] = h_t
            h = h_t[:, :, None, :]
        out = out.transpose(1, 0, 2, 3)  # (B, n, d, hid)
        if d == 2:
            out[:, :, 1] = out[:, ::-1, 1]
        return out.reshape(b, n, d * hid)


class Sequential:
    """torch.nn.Sequential `name` of the state dict, by the kinds of its layers in order:
    'linear', 'conv' (padding given), 'pool' (size, nd), 'relu', 'elu', 'tanh', 'flatten',
    'dropout'. Index i of a layer with weights reads `name.i.weight` / `name.i.bias`."""

    def __init__(self, state: StateDict, name: str,
                 layers: Sequence[str | tuple]) -> None:
        self.layers: list[Layer] = []
        for i, spec in enumerate(layers):
            kind, *args = (spec,) if isinstance(spec, str) else spec
            if kind == 'linear':
                self.layers.append(Linear(state, f'{name}.{i}'))
            elif kind == 'conv':
                self.layers.append(Conv(state, f'{name}.{i}', *args))
            elif kind == 'pool':
                self.layers.append(MaxPool(*args))
            else:
                self.layers.append({'relu': relu, 'elu': elu, 'tanh': np.tanh,
                                    'flatten': flatten, 'dropout': identity}[kind])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        for layer in self.layers:
            x = layer(x)
        return x


# ----------------------------------------------------------------------------- the networks


class PdrNet:
    """Numpy twin of a deep PDR network (core.pdr.models): a trunk, then one Linear per head
    (`HEADS`, in the order the torch forward returns them). __call__(x) -> the heads'
    outputs for a batch x ((B, C, n) raw, (B, C, n, n) recurrence plots)."""

    HEADS = ('disp', 'activity')

    def __init__(self, trunk: Layer, state: StateDict) -> None:
        self.trunk = trunk
        self.heads = [Linear(state, name) for name in self.HEADS]
        state.check_all_used()

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, ...]:
        h = self.trunk(np.asarray(x, DTYPE))
        return tuple(head(h) for head in self.heads)


def _conv_stack(state: StateDict, name: str, nd: int, last: str) -> Sequential:
    """The deep PDR's 3 convolutions (kernel k, padding k // 2) and 2 max-pools, then `last`
    ('dropout' in PdrCnn, 'flatten' in SegmentPdrNet)."""
    conv = ('conv', state.shape(f'{name}.0.weight')[-1] // 2)
    return Sequential(state, name, [conv, 'relu', ('pool', 2, nd), conv, 'relu', ('pool', 2, nd),
                                    conv, 'relu', last])


def _bilstm_embedding(state: StateDict) -> Layer:
    """A bidirectional LSTM over the window's time axis, then [mean over time, last step]."""
    lstm = Lstm(state, 'lstm')

    def embed(x: np.ndarray) -> np.ndarray:
        out = lstm(x.transpose(0, 2, 1))  # (B, n, 2 * hidden)
        return np.concatenate([out.mean(axis=1), out[:, -1]], axis=1)
    return embed


def _pdr_cnn(state: StateDict, two_d: bool) -> Layer:
    """PdrCnn: the convolutions, then Flatten, Linear, ReLU (dropouts are the identity)."""
    features = _conv_stack(state, 'features', 2 if two_d else 1, 'dropout')
    fc = Sequential(state, 'fc', ['flatten', 'linear', 'relu', 'dropout'])
    return lambda x: fc(features(x))


def _pdr_bilstm(state: StateDict) -> Layer:
    """PdrBiLstm: the LSTM embedding, then Linear, ReLU."""
    embed = _bilstm_embedding(state)
    fc = Sequential(state, 'fc', ['linear', 'relu', 'dropout'])
    return lambda x: fc(embed(x))


def pdr_net(arch: str, input_kind: str, state: Mapping[str, object]) -> PdrNet:
    """The numpy twin of core.pdr.models.build_model(arch, input_kind, ...) with these
    weights; ValueError when there is none or the weights do not fit it."""
    sd = StateDict(state)
    what = f'deep PDR {arch!r} on {input_kind!r} windows'
    if arch == 'cnn' and input_kind in ('raw', 'rp'):
        build = lambda: _pdr_cnn(sd, two_d=input_kind == 'rp')  # noqa: E731
    elif arch == 'bilstm' and input_kind == 'raw':
        build = lambda: _pdr_bilstm(sd)  # noqa: E731
    else:
        raise ValueError(f'{what}: no numpy twin in core.nn_infer')
    try:
        return PdrNet(build(), sd)
    except ValueError as exc:
        raise ValueError(f'{what}: {exc}') from None


class SegmentPdrNet:
    """Numpy twin of core.pdr.models.SegmentPdrNet: the window body (the convolutions or the
    LSTM embedding), Linear + ReLU over [embedding, side scalars], the heads `gain`, `angle`,
    `activity`, and the optional heading-history branch (Flatten, Linear, Tanh, Linear) for
    the correction. __call__(x, side, history) -> (gain (B,), angle (B,), correction (B,),
    activity logits (B, 2)), as the torch forward."""

    def __init__(self, arch: str, state: StateDict) -> None:
        if arch == 'cnn':
            self.embed = _conv_stack(state, 'body', 1, 'flatten')
        elif arch == 'bilstm':
            self.embed = _bilstm_embedding(state)
        else:
            raise ValueError('no numpy twin in core.nn_infer')
        self.fc = Sequential(state, 'fc', ['linear', 'relu'])
        self.gain, self.angle, self.activity = (Linear(state, name)
                                                for name in ('gain', 'angle', 'activity'))
        self.history = (Sequential(state, 'history', ['flatten', 'linear', 'tanh', 'linear'])
                        if 'history.1.weight' in state.arrays else None)
        state.check_all_used()

    def __call__(self, x: np.ndarray, side: np.ndarray, history: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        x = np.asarray(x, DTYPE)
        h = self.fc(np.concatenate([self.embed(x), np.asarray(side, DTYPE)], axis=1))
        if self.history is not None and history is not None:
            corr = self.history(np.asarray(history, DTYPE))[:, 0]
        else:
            corr = np.zeros(len(x), DTYPE)
        return self.gain(h)[:, 0], self.angle(h)[:, 0], corr, self.activity(h)


def segment_pdr_net(arch: str, state: Mapping[str, object]) -> SegmentPdrNet:
    """The numpy twin of core.pdr.models.build_segment_model(arch, ...) with these weights;
    ValueError when there is none or the weights do not fit it."""
    try:
        return SegmentPdrNet(arch, StateDict(state))
    except ValueError as exc:
        raise ValueError(f'segment deep PDR {arch!r}: {exc}') from None


def recurrence_plots(x: np.ndarray, eps: float) -> np.ndarray:
    """Normalised features (B, C, n) -> recurrence plots (B, C, n, n), as
    core.pdr.predictor.model_input computes them for torch (float32 differences)."""
    x = np.asarray(x, np.float32)
    return (np.abs(x[..., :, None] - x[..., None, :]) <= eps).astype(np.float32)


class WifiVaeNet:
    """Numpy twin of core.wifi.vae_net.WifiVae: encoder, decoder and regressor, each Linear,
    ELU, Linear, ELU, Linear. __call__(x, eps) is `WifiVae.runtime_forward`: for inputs x
    (N, n_inputs) and fixed standard-normal latent samples eps (K, L), the latent means and
    log-variances (N, L) each (clamped to `logvar_range`), the regressor at the means
    (N, 2 + n_floors) and its first two outputs at the K samples mu + exp(logvar / 2) eps
    (N, K, 2). The decoder is not used at run time: its twin checks its weights at load."""

    LAYERS = ('linear', 'elu', 'linear', 'elu', 'linear')

    def __init__(self, state: StateDict, logvar_range: tuple[float, float]) -> None:
        self.encoder, self.decoder, self.regressor = (
            Sequential(state, name, self.LAYERS) for name in ('encoder', 'decoder', 'regressor'))
        state.check_all_used()
        self.logvar_range = (float(logvar_range[0]), float(logvar_range[1]))

    def encode(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h = self.encoder(np.asarray(x, DTYPE))
        mu, logvar = np.split(h, 2, axis=-1)
        return mu, np.clip(logvar, *self.logvar_range)

    def __call__(self, x: np.ndarray, eps: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        mu, logvar = self.encode(x)
        out = self.regressor(mu)
        z = mu[:, None] + np.exp(0.5 * logvar)[:, None] * np.asarray(eps, DTYPE)[None]
        return mu, logvar, out, self.regressor(z)[..., :2]


def wifi_vae_net(state: Mapping[str, object], *, n_inputs: int, hidden: int, latent_dim: int,
                 n_outputs: int, n_aps: int, logvar_range: tuple[float, float]) -> WifiVaeNet:
    """The numpy twin of core.wifi.vae_net.WifiVae with these weights, checked against the
    network the meta describes (input width, hidden width, latent size, regressor outputs,
    APs reconstructed): ValueError naming what does not fit."""
    what = 'WiFi VAE'
    try:
        net = WifiVaeNet(StateDict(state), logvar_range)
        mu, _ = net.encode(np.zeros((1, n_inputs), DTYPE))
        out = net.regressor(mu)
        got = {'hidden': net.encoder.layers[0].bias.shape[0], 'latent': mu.shape[1],
               'outputs': out.shape[1], 'reconstructed APs': net.decoder(mu).shape[1]}
    except ValueError as exc:  # a missing or unused tensor, shapes that do not chain
        raise ValueError(f'{what}: {exc}') from None
    want = {'hidden': hidden, 'latent': latent_dim, 'outputs': n_outputs,
            'reconstructed APs': n_aps}
    bad = [k for k in want if got[k] != want[k]]
    if bad:
        raise ValueError(f'{what}: weights of {", ".join(f"{got[k]} {k}" for k in bad)}, '
                         f'the meta says {", ".join(str(want[k]) for k in bad)}')
    return net
