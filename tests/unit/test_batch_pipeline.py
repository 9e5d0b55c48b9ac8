"""Batch pipeline and training on simulated logs: every stage runs and the fusion helps."""

import json
import shutil

import numpy as np
import pytest

from ipin_loc_nodes.data.getsensordata import parse_logfile
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.data.model_bundle import BundleError
from ipin_loc_nodes.offline.evaluation import pooled, stage_errors
from ipin_loc_nodes.offline.pipeline import Localizer, run_batch


@pytest.fixture(scope='module')
def test_log(sim_dir):
    return parse_logfile(next(sim_dir.glob('sim_test_*.txt')))


@pytest.fixture(scope='module')
def model(tiny_bundle) -> Model:
    return Model.load(tiny_bundle)


def test_bundle_manifest(tiny_bundle):
    m = json.loads((tiny_bundle / 'manifest.json').read_text())
    assert set(m['components']) == {'pdr', 'classic_pdr', 'wifi', 'knn', 'paths'}
    assert len(m['training_logs']) == 4
    assert all(len(e['sha256']) == 64 for e in m['training_logs'])
    window = m['window']
    assert (window['rate_hz'], window['window_s'], window['stride_s']) == (50.0, 1.0, 0.5)
    assert 'floor_z' in m['fusion']['floor']


def test_batch_rows_every_half_second(model, test_log):
    loc = Localizer.from_model(model)
    res = run_batch(loc, test_log.without_landmarks())
    est = res.estimates
    assert est.t[0] == pytest.approx(test_log.posi[0, 0])
    assert np.allclose(np.diff(est.t), 0.5, atol=1e-6)
    assert est.t[-1] > test_log.t_end - 1.5
    assert (res.fused[0].x, res.fused[0].y) == pytest.approx(res.xy0, abs=1e-6)
    assert res.fused[0].t == est.t[0]


def test_batch_is_repeatable(model, test_log):
    loc = Localizer.from_model(model)
    a = run_batch(loc, test_log.without_landmarks()).estimates
    b = run_batch(loc, test_log.without_landmarks()).estimates
    assert np.array_equal(a.x, b.x) and np.array_equal(a.y, b.y)


def test_fusion_beats_pdr_alone(model, test_log):
    """Even with tiny training, WiFi fusion + projection must beat raw dead reckoning."""
    loc = Localizer.from_model(model, pdr='weinberg', wifi='knn')
    res = run_batch(loc, test_log.without_landmarks())
    stats = pooled([stage_errors(res, test_log, loc.frame)])
    assert set(stats) == {'pdr', 'wifi', 'kf', 'projected'}
    assert stats['projected'].p75 < stats['pdr'].p75
    assert stats['projected'].p75 < 8.0


def test_only_first_landmark_is_used(model, test_log):
    """Moving every landmark but the first must not change the estimate."""
    loc = Localizer.from_model(model, pdr='weinberg', wifi='knn')
    a = run_batch(loc, test_log).estimates
    moved = test_log.without_landmarks()
    b = run_batch(loc, moved).estimates
    assert np.array_equal(a.x, b.x)


def test_missing_component_names_file(tiny_bundle, tmp_path):
    broken = tmp_path / 'b'
    shutil.copytree(tiny_bundle, broken)
    (broken / 'wifi.npz').unlink()
    with pytest.raises(BundleError, match=r'wifi\.npz: model file not found'):
        Model.load(broken)
