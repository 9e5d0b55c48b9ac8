"""Deep PDR: training reduces loss, seeded repeatability, predictor, save/load, integrator."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from ipin_loc_nodes.core.pdr.features import pdr_features
from ipin_loc_nodes.core.pdr.integrator import PdrIntegrator
from ipin_loc_nodes.core.pdr.models import build_model
from ipin_loc_nodes.core.pdr.predictor import PdrModel, PdrPredictor, load_pdr, model_input
from ipin_loc_nodes.core.types import PdrStep
from ipin_loc_nodes.core.windows import recurrence_plots
from ipin_loc_nodes.offline.pdr_training import LogWindows, PdrTrainConfig, train_pdr

FRAME = None  # train_pdr only needs the frame to label raw logs; these tests pass `prepared`


def synthetic_window(rng: np.random.Generator, walking: bool, yaw: float) -> np.ndarray:
    """A phone held flat, yawed by `yaw`; walking bounces |a| at 2 Hz."""
    t = np.arange(50) / 50.0
    data = np.zeros((16, 50), np.float32)
    bounce = (2.0 * np.sin(2 * np.pi * 2.0 * t + rng.uniform(0, 6))) if walking else 0.0
    data[0:3] = rng.normal(0, 0.05, (3, 50))
    data[2] += 9.8 + bounce
    data[1] += 0.5 * bounce
    data[3] = np.linalg.norm(data[0:3], axis=0)
    data[4:7] = rng.normal(0, 0.02, (3, 50))
    data[7] = np.linalg.norm(data[4:7], axis=0)
    data[8:11] = np.array([20.0, 0.0, -40.0])[:, None]
    data[11] = np.linalg.norm(data[8:11], axis=0)
    data[12:16] = np.array([0, 0, math.sin(yaw / 2), math.cos(yaw / 2)])[:, None]
    return data


def synthetic_logs(n_logs: int = 3, n: int = 60, seed: int = 0) -> list[LogWindows]:
    """Walk forward 0.5 m per stride along the phone heading when walking, else stand."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_logs):
        walking = rng.random(n) < 0.6
        yaw = rng.uniform(-np.pi, np.pi, n)
        feats, heads = zip(*(pdr_features(synthetic_window(rng, w, y), 25)
                             for w, y in zip(walking, yaw)))
        heads = np.array(heads)
        disp = 0.5 * walking[:, None] * np.column_stack([np.cos(heads), np.sin(heads)])
        out.append(LogWindows(np.stack(feats), heads, disp, walking, 'synthetic'))
    return out


TINY = PdrTrainConfig(arch='cnn', labels='steps', epochs=6, patience=10, batch_size=32, seed=3,
                      val_fraction=0.34)  # the paper's step pseudo labels


def quiet(_: str) -> None:
    pass


@pytest.fixture(scope='module')
def data() -> list[LogWindows]:
    return synthetic_logs()


@pytest.fixture(scope='module')
def model(data) -> PdrModel:
    return train_pdr([], FRAME, TINY, progress=quiet, prepared=data)


def test_training_reduces_loss_and_reports_progress(data):
    lines = []
    train_pdr([], FRAME, TINY, progress=lines.append, prepared=data)
    epochs = [line for line in lines if line.strip().startswith('epoch')]
    assert len(epochs) == TINY.epochs
    losses = [float(line.split('train loss')[1].split()[0]) for line in epochs]
    assert losses[-1] < 0.7 * losses[0]


def test_seeded_training_is_repeatable(data, model):
    again = train_pdr([], FRAME, TINY, progress=quiet, prepared=data)
    for k, v in model.state_dict.items():
        assert torch.equal(v, again.state_dict[k]), k
    other = train_pdr([], FRAME, PdrTrainConfig(**{**TINY.__dict__, 'seed': 4}),
                      progress=quiet, prepared=data)
    assert any(not torch.equal(v, other.state_dict[k]) for k, v in model.state_dict.items())


def test_predictor_learns_walking_and_direction(model):
    rng = np.random.default_rng(9)
    predictor = PdrPredictor(model)
    for yaw in (0.3, 2.0, -2.5):
        walk = predictor.predict(synthetic_window(rng, True, yaw))
        still = predictor.predict(synthetic_window(rng, False, yaw))
        assert walk.walking_prob > 0.5 > still.walking_prob
        assert (still.dx, still.dy) == (0.0, 0.0)  # gated
        heading = math.pi / 2 + yaw + model.meta['heading_offset']
        direction = math.atan2(walk.dy, walk.dx)
        assert abs(math.remainder(direction - heading, 2 * math.pi)) < 0.5
        assert 0.2 < math.hypot(walk.dx, walk.dy) < 0.8
        assert walk.var > 0


def test_predict_many_equals_one_at_a_time(model):
    rng = np.random.default_rng(2)
    windows = [synthetic_window(rng, i % 2 == 0, 0.1 * i) for i in range(12)]
    predictor = PdrPredictor(model)
    single = [predictor.predict(w) for w in windows]
    assert predictor.predict_many(windows) == single  # bit for bit


def test_save_load_round_trip(model, tmp_path):
    state, meta = model.model_state()
    path = tmp_path / 'pdr.pt'
    torch.save(state, path)
    (tmp_path / 'meta.json').write_text(json.dumps(meta))
    loaded = load_pdr(torch.load(path, weights_only=True),
                      json.loads((tmp_path / 'meta.json').read_text()))
    w = synthetic_window(np.random.default_rng(5), True, 1.0)
    assert PdrPredictor(loaded).predict(w) == PdrPredictor(model).predict(w)
    with pytest.raises(ValueError, match='not a deep PDR'):
        load_pdr(state, {'arch': 'cnn'})
    with pytest.raises(ValueError, match='weights lack'):
        load_pdr({k: v for k, v in list(state.items())[1:]}, meta)


def test_predictor_rejects_bad_windows(model):
    predictor = PdrPredictor(model)
    with pytest.raises(ValueError, match='shape'):
        predictor.predict(np.zeros((16, 40), np.float32))
    bad = synthetic_window(np.random.default_rng(0), True, 0.0)
    bad[12:16] = np.nan
    with pytest.raises(ValueError, match='non-finite'):
        predictor.predict(bad)


@pytest.mark.parametrize('arch,kind', [('cnn', 'rp'), ('bilstm', 'raw')])
def test_other_variants_train_and_predict(data, arch, kind):
    cfg = PdrTrainConfig(**{**TINY.__dict__, 'arch': arch, 'input': kind, 'epochs': 2})
    m = train_pdr([], FRAME, cfg, progress=quiet, prepared=data[:2])
    step = PdrPredictor(m).predict(synthetic_window(np.random.default_rng(1), True, 0.0))
    assert math.isfinite(step.dx) and 0.0 <= step.walking_prob <= 1.0


def test_rp_input_matches_recurrence_plots():
    x = np.random.default_rng(0).normal(size=(13, 50)).astype(np.float32)
    rp = model_input(torch.from_numpy(x)[None], 'rp', 0.5)[0].numpy()
    assert np.array_equal(rp, recurrence_plots(x, 0.5, mean=np.zeros(13), std=np.ones(13)))
    with pytest.raises(ValueError, match='raw windows only'):
        build_model('bilstm', 'rp', 13, 50)


def test_integrator_sums_steps_and_grows_covariance():
    integ = PdrIntegrator(cov_growth=0.1)
    steps = [PdrStep(0.5, 0.0, 0.9, 0.01), PdrStep(0.0, 0.0, 0.1, 0.001),
             PdrStep(0.0, 0.4, 0.9, 0.01)]
    poses = [integ.step(0.5 * (i + 1), s) for i, s in enumerate(steps)]
    assert (poses[-1].x, poses[-1].y) == pytest.approx((0.5, 0.4))
    assert poses[0].yaw == pytest.approx(0.0)
    assert poses[1].yaw == pytest.approx(0.0)  # standing keeps the last direction
    assert poses[2].yaw == pytest.approx(math.pi / 2)
    variances = [p.cov[0, 0] for p in poses]
    assert variances == pytest.approx([0.01 + 0.05, 0.061, 0.061 + 0.01 + 0.04])
    assert np.all(np.diff(variances) > 0)
    assert poses[2].cov[0, 1] == 0.0 and poses[2].t == 1.5
    with pytest.raises(ValueError):
        PdrIntegrator(cov_growth=-1)
