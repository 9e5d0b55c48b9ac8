"""The numpy twins of the networks (core.nn_infer) equal torch within 1e-6 on every window:
each layer, every architecture `core.pdr.models.build_model` and `build_segment_model` make
(random weights, synthetic and real windows), the predictor end to end, and the WiFi VAE's
run-time forward (random weights, every scan of a real log); a twin that misses a layer
fails at load."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from ipin_loc_nodes.core import nn_infer
from ipin_loc_nodes.core.pdr.features import HEADING_HISTORY, N_FEATURES, SIDE, pdr_features
from ipin_loc_nodes.core.pdr.models import ARCHS, INPUTS, build_model, build_segment_model
from ipin_loc_nodes.core.pdr.predictor import (
    PdrModel,
    PdrPredictor,
    load_pdr,
    model_input,
    numpy_input,
)
from ipin_loc_nodes.core.wifi.features import ApVocabulary
from ipin_loc_nodes.core.wifi.vae import LOGVAR_RANGE, VaeInput, fixed_latent_samples
from ipin_loc_nodes.core.wifi.vae_net import WifiVae
from ipin_loc_nodes.core.windows import WindowConfig, windows_from_streams
from ipin_loc_nodes.data.getsensordata import parse_logfile
from ipin_loc_nodes.data.sensor_streams import imu_stream, mag_stream

TOL = 1e-6
WINDOW = WindowConfig()
N = WINDOW.n_samples
STRIDE_N = int(round(WINDOW.stride_s * WINDOW.rate_hz))


def _buildable() -> list[tuple[str, str]]:
    """Every (arch, input) build_model accepts: a new one without a numpy twin fails below."""
    out = []
    for arch, kind in itertools.product(ARCHS, INPUTS):
        try:
            build_model(arch, kind, N_FEATURES, N)
        except ValueError:
            continue
        out.append((arch, kind))
    return out


ARCHITECTURES = _buildable()
# (arch, heading-history length): every segment model build_segment_model makes
SEGMENT_ARCHITECTURES = [(arch, hist) for arch in ARCHS for hist in (0, 6)]


@pytest.fixture(autouse=True, scope='module')
def one_torch_thread():
    """torch's reference on one thread, as the run time ran it (two threads on a busy
    two-core machine spin against numpy's BLAS)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _numpy_state(net: nn.Module) -> dict[str, np.ndarray]:
    return {k: v.detach().numpy().copy() for k, v in net.state_dict().items()}


def _torch_outputs(net: nn.Module, x: np.ndarray, kind: str) -> list[np.ndarray]:
    with torch.inference_mode():
        out = net(model_input(torch.from_numpy(x), kind, 0.5))
    return [o.double().numpy() for o in out]


def _assert_twin_equal(net: nn.Module, arch: str, kind: str, x: np.ndarray) -> None:
    twin = nn_infer.pdr_net(arch, kind, _numpy_state(net))
    ref = _torch_outputs(net, x, kind)
    got = twin(numpy_input(x, kind, 0.5))
    assert len(got) == len(ref), 'the twin has other heads than the torch network'
    for r, g in zip(ref, got):
        assert g.shape == r.shape
        assert np.max(np.abs(g - r)) <= TOL


def _synthetic_features(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, 1.0, (n, N_FEATURES, N)).astype(np.float32)


@pytest.fixture(scope='module')
def real_features(real_logs_dir: Path) -> np.ndarray:
    """Every window of one validation log, as the network sees it (normalised features)."""
    log = parse_logfile(sorted(real_logs_dir.glob('*repetition03.txt'))[0])
    windows = windows_from_streams(imu_stream(log), mag_stream(log), WINDOW)
    feats = np.stack([pdr_features(w.data, STRIDE_N)[0] for w in windows]).astype(np.float32)
    mean, std = feats.mean(axis=(0, 2), keepdims=True), feats.std(axis=(0, 2), keepdims=True)
    return ((feats - mean) / std).astype(np.float32)


def test_every_architecture_of_build_model_is_listed():
    assert {arch for arch, _ in ARCHITECTURES} == set(ARCHS)
    assert ('cnn', 'raw') in ARCHITECTURES and ('cnn', 'rp') in ARCHITECTURES


@pytest.mark.parametrize('arch,kind', ARCHITECTURES)
@pytest.mark.parametrize('seed', [0, 1])
def test_twin_equals_torch_on_random_weights(arch, kind, seed):
    torch.manual_seed(seed)
    net = build_model(arch, kind, N_FEATURES, N).eval()
    x = _synthetic_features(16, seed)
    _assert_twin_equal(net, arch, kind, x)  # a batch
    for window in x[:4]:  # one window at a time, as the predictor runs it
        _assert_twin_equal(net, arch, kind, window[None])


@pytest.mark.parametrize('arch,kind', ARCHITECTURES)
def test_twin_equals_torch_on_every_real_window(arch, kind, real_features):
    torch.manual_seed(7)
    net = build_model(arch, kind, N_FEATURES, N).eval()
    twin = nn_infer.pdr_net(arch, kind, _numpy_state(net))
    worst = 0.0
    for window in real_features:
        x = window[None]
        ref = _torch_outputs(net, x, kind)
        got = twin(numpy_input(x, kind, 0.5))
        worst = max(worst, *(float(np.max(np.abs(g - r))) for r, g in zip(ref, got)))
    assert worst <= TOL, f'{len(real_features)} windows, worst |numpy - torch| {worst:.2e}'


def _segment_net(arch: str, hist: int, seed: int) -> nn.Module:
    torch.manual_seed(seed)
    net = build_segment_model(arch, N_FEATURES, N, len(SIDE),
                              (hist, len(HEADING_HISTORY)) if hist else None).eval()
    with torch.no_grad():  # the heads start at zero: random weights test them too
        for p in net.parameters():
            if not p.any():
                p.normal_(0.0, 0.3)
    return net


def _segment_inputs(n: int, hist: int, seed: int):
    rng = np.random.default_rng(seed)
    return (_synthetic_features(n, seed), rng.normal(0, 1, (n, len(SIDE))).astype(np.float32),
            rng.normal(0, 1, (n, hist, len(HEADING_HISTORY))).astype(np.float32) if hist
            else None)


def _assert_segment_equal(net: nn.Module, twin, inputs) -> float:
    with torch.inference_mode():
        ref = net(*(None if a is None else torch.from_numpy(a) for a in inputs))
    got = twin(*inputs)
    assert len(got) == len(ref), 'the twin has other heads than the torch network'
    worst = 0.0
    for r, g in zip(ref, got):
        assert g.shape == tuple(r.shape)
        worst = max(worst, float(np.max(np.abs(g - r.double().numpy()))))
    assert worst <= TOL
    return worst


@pytest.mark.parametrize('arch,hist', SEGMENT_ARCHITECTURES)
@pytest.mark.parametrize('seed', [0, 1])
def test_segment_twin_equals_torch_on_random_weights(arch, hist, seed):
    net = _segment_net(arch, hist, seed)
    twin = nn_infer.segment_pdr_net(arch, _numpy_state(net))
    inputs = _segment_inputs(12, hist, seed)
    _assert_segment_equal(net, twin, inputs)
    for i in range(3):  # one window at a time, as the predictor runs it
        _assert_segment_equal(net, twin, tuple(None if a is None else a[i:i + 1]
                                               for a in inputs))


@pytest.mark.parametrize('arch', ARCHS)
def test_segment_twin_equals_torch_on_every_real_window(arch, real_features):
    net = _segment_net(arch, 6, 9)
    twin = nn_infer.segment_pdr_net(arch, _numpy_state(net))
    _, side, hist = _segment_inputs(len(real_features), 6, 9)
    for i in range(len(real_features)):
        _assert_segment_equal(net, twin, (real_features[i:i + 1], side[i:i + 1],
                                          hist[i:i + 1]))


@pytest.mark.parametrize('bidirectional', [False, True])
def test_lstm_equals_torch(bidirectional):
    torch.manual_seed(3)
    lstm = nn.LSTM(5, 7, batch_first=True, bidirectional=bidirectional).eval()
    x = np.random.default_rng(3).normal(0, 2.0, (3, 11, 5)).astype(np.float32)
    with torch.inference_mode():
        ref = lstm(torch.from_numpy(x))[0].double().numpy()
    state = nn_infer.StateDict({f'lstm.{k}': v for k, v in lstm.state_dict().items()})
    got = nn_infer.Lstm(state, 'lstm')(x.astype(np.float64))
    assert got.shape == ref.shape == (3, 11, 7 * (2 if bidirectional else 1))
    assert np.max(np.abs(got - ref)) <= TOL


@pytest.mark.parametrize('nd,kernel,padding,size', [(1, 5, 2, 23), (1, 3, 0, 9), (2, 3, 1, 13),
                                                     (2, 5, 2, 8)])
def test_conv_and_pool_equal_torch(nd, kernel, padding, size):
    torch.manual_seed(nd * 10 + kernel)
    conv = (nn.Conv1d if nd == 1 else nn.Conv2d)(4, 6, kernel, padding=padding).eval()
    pool = (nn.MaxPool1d if nd == 1 else nn.MaxPool2d)(2)
    x = np.random.default_rng(kernel).normal(0, 1, (2, 4, *([size] * nd))).astype(np.float32)
    with torch.inference_mode():
        ref = pool(torch.relu(conv(torch.from_numpy(x)))).double().numpy()
    state = nn_infer.StateDict({f'c.{k}': v for k, v in conv.state_dict().items()})
    got = nn_infer.MaxPool(2, nd)(nn_infer.relu(nn_infer.Conv(state, 'c', padding)(
        x.astype(np.float64))))
    assert got.shape == ref.shape
    assert np.max(np.abs(got - ref)) <= TOL


def test_elu_and_softmax_equal_torch():
    x = np.linspace(-8, 8, 101).reshape(-1, 1) * np.ones((1, 3)) + np.arange(3)
    assert np.max(np.abs(nn_infer.elu(x) - nn.functional.elu(torch.from_numpy(x)).numpy())) \
        <= 1e-12
    assert np.max(np.abs(nn_infer.softmax(x, axis=1)
                         - torch.softmax(torch.from_numpy(x), dim=1).numpy())) <= 1e-12


def test_a_changed_network_fails_at_load():
    torch.manual_seed(0)
    state = _numpy_state(build_model('cnn', 'raw', N_FEATURES, N))
    with pytest.raises(ValueError, match=r"\['extra.weight'\] are not used by its numpy twin"):
        nn_infer.pdr_net('cnn', 'raw', {**state, 'extra.weight': np.zeros((2, 2))})
    with pytest.raises(ValueError, match="weights lack 'disp.bias'"):
        nn_infer.pdr_net('cnn', 'raw', {k: v for k, v in state.items() if k != 'disp.bias'})
    with pytest.raises(ValueError, match='no numpy twin'):
        nn_infer.pdr_net('transformer', 'raw', state)


def _random_pdr_model(arch: str, kind: str, seed: int) -> PdrModel:
    torch.manual_seed(seed)
    net = build_model(arch, kind, N_FEATURES, N).eval()
    rng = np.random.default_rng(seed)
    meta = {'arch': arch, 'input': kind, 'in_channels': N_FEATURES,
            'window': WINDOW.__dict__, 'rp_eps': 0.5, 'gate_still': False,
            'feature_mean': rng.normal(0, 0.1, N_FEATURES).tolist(),
            'feature_std': rng.uniform(0.5, 2.0, N_FEATURES).tolist(),
            'heading_offset': 0.1, 'var_walk': 0.01, 'var_still': 0.001}
    return PdrModel(state_dict=dict(net.state_dict()), meta=meta), net


def _torch_step(net: nn.Module, model: PdrModel, data: np.ndarray) -> tuple[float, ...]:
    """What the predictor computed with torch before its numpy twin (fwd, left, P(walk))."""
    meta = model.meta
    feats, _ = pdr_features(data, STRIDE_N)
    mean = np.asarray(meta['feature_mean'], np.float32)[:, None]
    std = np.asarray(meta['feature_std'], np.float32)[:, None]
    x = torch.from_numpy(((feats - mean) / std).astype(np.float32))[None]
    with torch.inference_mode():
        d_hat, logits = net(model_input(x, meta['input'], meta['rp_eps']))
    return float(d_hat[0, 0]), float(d_hat[0, 1]), float(torch.softmax(logits, dim=1)[0, 1])


@pytest.mark.parametrize('arch,kind', ARCHITECTURES)
def test_predictor_equals_its_torch_computation(arch, kind):
    model, net = _random_pdr_model(arch, kind, 5)
    predictor = PdrPredictor(load_pdr(model.state_dict, model.meta))
    rng = np.random.default_rng(11)
    for _ in range(6):
        data = rng.normal(0, 1, (16, N)).astype(np.float32)
        data[12:16] /= np.linalg.norm(data[12:16], axis=0)  # a unit quaternion
        heading = float(rng.uniform(-math.pi, math.pi))
        step = predictor.predict(data, heading)
        fwd, left, p_walk = _torch_step(net, model, data)
        yaw = heading + model.meta['heading_offset']
        c, s = math.cos(yaw), math.sin(yaw)
        assert abs(step.walking_prob - p_walk) <= TOL
        assert abs(step.dx - (c * fwd - s * left)) <= TOL
        assert abs(step.dy - (s * fwd + c * left)) <= TOL


# --- the WiFi VAE ----------------------------------------------------------------------------

def _wifi_vae(n_aps: int, n_inputs: int, seed: int, n_floors: int = 3, latent: int = 16,
              hidden: int = 256) -> WifiVae:
    torch.manual_seed(seed)
    net = WifiVae(n_aps, n_floors, latent, hidden, n_inputs).eval()
    with torch.no_grad():  # wider than the default init: log-variances reach their clamp
        net.encoder[4].weight.mul_(4.0)
    return net


def _wifi_twin(net: WifiVae) -> nn_infer.WifiVaeNet:
    enc, reg, dec = net.encoder, net.regressor, net.decoder
    return nn_infer.wifi_vae_net(
        _numpy_state(net), n_inputs=enc[0].in_features, hidden=enc[0].out_features,
        latent_dim=reg[0].in_features, n_outputs=reg[4].out_features,
        n_aps=dec[4].out_features, logvar_range=LOGVAR_RANGE)


def _assert_wifi_equal(net: WifiVae, twin: nn_infer.WifiVaeNet, x: np.ndarray,
                       eps: np.ndarray) -> float:
    """The run-time forward of torch and of the twin (mu, logvar, regressor at mu, its x, y at
    the samples); the largest difference."""
    with torch.inference_mode():
        ref = net.runtime_forward(torch.from_numpy(x), torch.from_numpy(eps))
    got = twin(x, eps)
    worst = 0.0
    for r, g in zip(ref, got, strict=True):
        assert g.shape == tuple(r.shape)
        worst = max(worst, float(np.max(np.abs(g - r.double().numpy()), initial=0.0)))
    assert worst <= TOL
    return worst


def _rss_rows(rng: np.random.Generator, n: int, n_aps: int, mask: bool) -> np.ndarray:
    """Normalised RSS rows as VaeInput makes them: most APs unheard (0), the rest in (0, 1]."""
    rss = np.where(rng.random((n, n_aps)) < 0.3, rng.uniform(0.01, 1.0, (n, n_aps)), 0.0)
    return VaeInput(ApVocabulary(tuple(f'ap{i}' for i in range(n_aps))),
                    mask=mask).from_normalised(rss)


@pytest.mark.parametrize('mask', [False, True])
@pytest.mark.parametrize('seed', [0, 1])
def test_wifi_vae_twin_equals_torch_on_random_weights(mask, seed):
    n_aps = 40
    net = _wifi_vae(n_aps, 2 * n_aps if mask else n_aps, seed, hidden=64, latent=8)
    twin = _wifi_twin(net)
    rng = np.random.default_rng(seed)
    x = _rss_rows(rng, 12, n_aps, mask)
    eps = fixed_latent_samples(32, 8)
    _assert_wifi_equal(net, twin, x, eps)  # a batch
    for row in x[:4]:  # one scan at a time, as the locator runs it, with and without samples
        _assert_wifi_equal(net, twin, row[None], eps)
        _assert_wifi_equal(net, twin, row[None], eps[:0])
    with torch.inference_mode():
        decoded = net.decoder(torch.from_numpy(eps)).double().numpy()
    assert np.max(np.abs(twin.decoder(eps.astype(np.float64)) - decoded)) <= TOL


def test_wifi_vae_twin_equals_torch_on_every_real_scan(real_logs_dir):
    """Every scan of a validation log, as the encoder sees it (its own vocabulary), through a
    network of the bundles' size (256 hidden, 16 latent), with the 32 fixed latent samples."""
    log = parse_logfile(sorted(real_logs_dir.glob('*repetition03.txt'))[0])
    vocab = ApVocabulary.from_scans(log.wifi)
    net_input = VaeInput(vocab)
    net = _wifi_vae(len(vocab), net_input.width, 7)
    twin = _wifi_twin(net)
    eps = fixed_latent_samples(32, 16)
    worst = max(_assert_wifi_equal(net, twin, net_input.features(vocab.vector(s)), eps)
                for s in log.wifi)
    assert len(log.wifi) > 50, f'{len(log.wifi)} scans, worst |numpy - torch| {worst:.2e}'


def test_a_changed_wifi_vae_fails_at_load():
    net = _wifi_vae(10, 10, 0, hidden=32, latent=4)
    state = _numpy_state(net)
    want = dict(n_inputs=10, hidden=32, latent_dim=4, n_outputs=5, n_aps=10,
                logvar_range=LOGVAR_RANGE)
    nn_infer.wifi_vae_net(state, **want)
    with pytest.raises(ValueError, match=r"\['extra.weight'\] are not used by its numpy twin"):
        nn_infer.wifi_vae_net({**state, 'extra.weight': np.zeros((2, 2))}, **want)
    with pytest.raises(ValueError, match="weights lack 'decoder.4.bias'"):
        nn_infer.wifi_vae_net({k: v for k, v in state.items() if k != 'decoder.4.bias'},
                              **want)
    with pytest.raises(ValueError, match='WiFi VAE: weights of 4 latent, the meta says 6'):
        nn_infer.wifi_vae_net(state, **{**want, 'latent_dim': 6})
    with pytest.raises(ValueError, match='WiFi VAE: .*mismatch'):  # inputs that do not chain
        nn_infer.wifi_vae_net(state, **{**want, 'n_inputs': 20})
