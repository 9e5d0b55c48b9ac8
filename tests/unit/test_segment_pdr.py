"""The segment-loss deep PDR: exact landmark supervision, the heads, the heading history."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ipin_loc_nodes.core.pdr.features import N_HISTORY, HeadingHistory
from ipin_loc_nodes.core.pdr.predictor import (
    PdrPredictor,
    StreamingDeepPdr,
    load_pdr,
    segment_motion,
)
from ipin_loc_nodes.core.pdr.weinberg import WeinbergPdr, WeinbergPdrConfig
from ipin_loc_nodes.core.windows import ImuWindow
from ipin_loc_nodes.offline.pdr_training import (
    LogSequence,
    PdrTrainConfig,
    segment_error,
    segment_loss,
    segment_shares,
    train_pdr,
)
from tests.unit.test_deep_pdr import synthetic_window


def curved_walk(n: int = 40, radius: float = 5.0):
    """A walk along a half circle from (0, 0) to (2 r, 0): n strides of equal arc length."""
    angles = np.linspace(math.pi, 0.0, n + 1)
    xy = radius * np.column_stack([np.cos(angles) + 1.0, np.sin(angles)])
    return xy, np.diff(xy, axis=0)


def test_the_segment_loss_is_zero_for_the_true_steps_of_a_curved_walk():
    xy, true_steps = curved_walk()
    share = np.ones((1, len(true_steps)), np.float32)
    seg = torch.tensor(xy[-1:] - xy[:1], dtype=torch.float32)
    length = torch.linalg.norm(seg, dim=1)

    def loss(steps):
        pred = torch.from_numpy(share) @ torch.tensor(steps, dtype=torch.float32)
        return float(segment_loss(pred, seg, length))

    assert loss(true_steps) == pytest.approx(0.0, abs=1e-9)
    # Straight-line labels: each stride's true length, along the chord (what interpolating
    # between the landmarks assumes): their sum overshoots the chord of the curve.
    chord = (xy[-1] - xy[0]) / np.linalg.norm(xy[-1] - xy[0])
    straight = np.linalg.norm(true_steps, axis=1)[:, None] * chord[None, :]
    assert loss(straight) > 1.0
    # A walk of the right length in a wrong direction is penalised too.
    c, s = math.cos(0.2), math.sin(0.2)
    rotated = true_steps @ np.array([[c, s], [-s, c]])
    assert loss(rotated) > 0.1


def test_a_stride_across_a_landmark_is_shared_between_its_segments():
    lm_t = np.array([10.0, 12.2, 15.0])
    t_end = np.array([10.5, 12.0, 12.5, 14.0, 15.5])
    share = segment_shares(t_end, 0.5, 0.0, lm_t, np.array([True, True]))
    assert share.shape == (2, 5)
    np.testing.assert_allclose(share[:, 0], [1.0, 0.0])  # [10.0, 10.5]
    np.testing.assert_allclose(share[:, 2], [0.4, 0.6])  # [12.0, 12.5] crosses 12.2
    np.testing.assert_allclose(share[:, 4], [0.0, 0.0])  # [15.0, 15.5] after the last
    # A masked segment (stairs) keeps no row; a lag shifts the strides earlier.
    assert segment_shares(t_end, 0.5, 0.0, lm_t, np.array([True, False])).shape == (1, 5)
    np.testing.assert_allclose(segment_shares(t_end, 0.5, 0.25, lm_t, np.array([True, True]))
                               [:, 2], [0.9, 0.1])  # [11.75, 12.25]


def test_segment_motion_is_the_same_in_numpy_and_torch():
    rng = np.random.default_rng(0)
    raw = rng.normal(0, 1, (4, 20))
    logits = rng.normal(0, 1, (20, 2))
    length, heading = rng.uniform(0, 0.8, 20), rng.uniform(-3, 3, 20)
    for output in ('gain', 'direct'):
        a = segment_motion(*raw[:3], logits, length, heading, output, np)
        b = segment_motion(*(torch.tensor(r) for r in raw[:3]), torch.tensor(logits),
                           torch.tensor(length), torch.tensor(heading), output, torch)
        for x, y in zip(a, b):
            np.testing.assert_allclose(x, y.numpy(), rtol=1e-12, atol=1e-12)
    # Zero raw heads: the Weinberg length along the heading, P(walking) one half.
    dx, dy, fwd, p, yaw = segment_motion(0.0, 0.0, 0.0, np.zeros(2), 0.7, 0.3, 'gain', np)
    assert (fwd, p, yaw) == (pytest.approx(0.7), 0.5, 0.3)
    assert (dx, dy) == (pytest.approx(0.7 * math.cos(0.3)), pytest.approx(0.7 * math.sin(0.3)))


def test_the_heading_history_is_causal_and_restarts_after_a_hole():
    rng = np.random.default_rng(1)
    hist = HeadingHistory(4, 0.5, 50.0, 25, 50)
    rows = [hist.update(10.0 + 0.5 * k, synthetic_window(rng, True, 0.1 * k), 0.1 * k)
            for k in range(6)]
    assert rows[0].shape == (4, N_HISTORY)
    assert np.all(rows[0][:3] == 0) and rows[0][3, -1] == 1.0  # only the first stride so far
    np.testing.assert_array_equal(rows[5][:3], rows[4][1:])  # a shift: oldest first
    assert rows[0][3, 1] == 0.0  # no AHRS increment for the first stride
    after_hole = hist.update(20.0, synthetic_window(rng, True, 0.0), 0.0)
    assert np.all(after_hole[:3] == 0) and after_hole[3, -1] == 1.0


def synthetic_sequences(n_logs: int = 4, n: int = 80, seed: int = 0, gain: float = 1.25):
    """Logs of windows whose true stride is `gain` times the Weinberg length of the window,
    along the tracked heading, with landmark segments every 10 strides."""
    rng = np.random.default_rng(seed)
    weinberg = WeinbergPdr(WeinbergPdrConfig())
    from ipin_loc_nodes.core.pdr.features import pdr_features, side_features

    out, windows = [], []
    for i in range(n_logs):
        heading = np.cumsum(rng.normal(0, 0.1, n))
        walking = rng.random(n) < 0.8
        feats, side, length = [], [], []
        windows.append([])
        for w, h in zip(walking, heading):
            data = synthetic_window(rng, bool(w), float(h))
            windows[-1].append(data)
            f, _ = pdr_features(data, 25)
            k, units = weinberg.step_units(data)
            feats.append(f)
            side.append(side_features(data, units, k))
            length.append(weinberg.config.k_weinberg * units)
        length = np.array(length)
        steps = gain * length[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
        bounds = np.arange(0, n + 1, 10)
        share = np.zeros((len(bounds) - 1, n))
        for s, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
            share[s, a:b] = 1.0
        out.append(LogSequence(
            name=f'synthetic{i}', phone='phone A' if i % 2 else 'phone B',
            t_end=10.0 + 0.5 * np.arange(n),
            features=np.stack(feats), side=np.stack(side), history=None,
            step_length=length, heading=heading, walking=walking, labelled=np.ones(n, bool),
            step_disp=steps, xy=np.cumsum(steps, axis=0), floor=np.zeros(n, int),
            seg_share=share, seg_disp=share @ steps))
    return out, windows


TINY = PdrTrainConfig(arch='cnn', epochs=8, patience=8, seed=2, val_fraction=0.25,
                      history_s=0.0, gyro_noise=0.0)


@pytest.fixture(scope='module')
def synthetic():
    return synthetic_sequences()


@pytest.fixture(scope='module')
def sequences(synthetic):
    return synthetic[0]


TRAINING_LINES: list[str] = []


@pytest.fixture(scope='module')
def segment_model(sequences):
    return train_pdr([], None, TINY, progress=TRAINING_LINES.append, prepared=sequences,
                     step_model=WeinbergPdrConfig())


def test_an_untrained_gain_model_starts_at_the_weinberg_step(sequences):
    model = train_pdr([], None, PdrTrainConfig(**{**TINY.__dict__, 'epochs': 0}),
                      progress=lambda _m: None, prepared=sequences,
                      step_model=WeinbergPdrConfig())
    predictor = PdrPredictor(model)
    rng = np.random.default_rng(5)
    data = synthetic_window(rng, True, 0.4)
    step = predictor.predict(data, heading=0.4)
    n, units = WeinbergPdr(WeinbergPdrConfig()).step_units(data)
    yaw = 0.4 + model.meta['heading_offset']
    length = WeinbergPdrConfig().k_weinberg * units
    assert length > 0.1
    assert step.dx == pytest.approx(length * math.cos(yaw), abs=1e-5)
    assert step.dy == pytest.approx(length * math.sin(yaw), abs=1e-5)


def test_training_learns_the_gain_the_segments_ask_for(synthetic, segment_model):
    sequences, windows = synthetic
    errors = [float(line.split('segment error')[1].split()[0]) for line in TRAINING_LINES
              if line.strip().startswith('epoch')]
    assert errors[-1] < 0.6 * errors[0]
    predictor = PdrPredictor(segment_model)

    def error(step_of):  # integrated segment error of a PDR on two of the synthetic logs
        preds = [seq.seg_share @ np.array([step_of(w, h) for w, h in zip(ws, seq.heading)])
                 for seq, ws in zip(sequences[:2], windows)]
        return segment_error(preds, sequences[:2])

    offset = predictor.heading_offset

    def deep(w, h):
        s = predictor.predict(w, h - offset)
        return s.dx, s.dy

    weinberg = WeinbergPdr(WeinbergPdrConfig())

    def classic(w, h):
        length = weinberg.config.k_weinberg * weinberg.step_units(w)[1]
        return length * math.cos(h), length * math.sin(h)

    assert error(classic) == pytest.approx(0.2, abs=0.01)  # Weinberg is 20 % short
    assert error(deep) < 0.5 * error(classic)


def test_the_bundle_keeps_the_segment_model_and_an_old_model_still_loads(segment_model):
    state, meta = segment_model.model_state()
    loaded = PdrPredictor(load_pdr(state, meta))
    w = synthetic_window(np.random.default_rng(3), True, 0.2)
    assert loaded.predict(w, 0.2) == PdrPredictor(segment_model).predict(w, 0.2)
    with pytest.raises(ValueError, match='meta lacks'):
        load_pdr(state, {k: v for k, v in meta.items() if k != 'step_model'})


def test_training_without_segments_says_so_with_numbers(sequences):
    empty = [LogSequence(**{**s.__dict__, 'seg_share': s.seg_share[:0],
                            'seg_disp': s.seg_disp[:0]}) for s in sequences]
    with pytest.raises(ValueError, match=r'segment loss needs landmark segments, the training '
                                         r'logs have 0 \(in 4 logs'):
        train_pdr([], None, TINY, progress=lambda _m: None, prepared=empty,
                  step_model=WeinbergPdrConfig())


def test_a_streaming_segment_model_with_history_feeds_its_history(sequences):
    cfg = PdrTrainConfig(**{**TINY.__dict__, 'history_s': 2.0, 'epochs': 1})
    seqs = [LogSequence(**{**s.__dict__, 'history': np.zeros((len(s.heading), 4, N_HISTORY),
                                                              np.float32)}) for s in sequences]
    model = train_pdr([], None, cfg, progress=lambda _m: None, prepared=seqs,
                      step_model=WeinbergPdrConfig())
    predictor = PdrPredictor(model)
    assert model.meta['history_len'] == 4
    with pytest.raises(ValueError, match='heading history'):
        predictor.predict(synthetic_window(np.random.default_rng(0), True, 0.0), 0.0)
    pdr = StreamingDeepPdr(predictor)
    rng = np.random.default_rng(4)
    steps = [pdr.step(ImuWindow(10.0 + 0.5 * k, synthetic_window(rng, True, 0.05 * k)))
             for k in range(6)]
    assert all(math.isfinite(s.dx) and s.var > 0 for s in steps)
    assert pdr.history._t_end == pytest.approx(12.5)
