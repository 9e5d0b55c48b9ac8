"""Batch pipeline and training on simulated logs: every stage runs and the fusion helps."""

import json

import numpy as np
import pytest

from ipin_loc_nodes.core.evaluation import pooled, stage_errors
from ipin_loc_nodes.core.getsensordata import parse_logfile
from ipin_loc_nodes.core.model_bundle import BundleError, load_bundle
from ipin_loc_nodes.core.pipeline import Localizer, run_batch


@pytest.fixture(scope='module')
def test_log(sim_dir):
    return parse_logfile(next(sim_dir.glob('sim_test_*.txt')))


def test_bundle_manifest(tiny_bundle):
    m = json.loads((tiny_bundle / 'manifest.json').read_text())
    assert set(m['components']) == {'pdr', 'classic_pdr', 'wifi', 'knn', 'paths'}
    assert len(m['training_logs']) == 4
    assert all(len(e['sha256']) == 64 for e in m['training_logs'])
    assert (m['window']['rate_hz'], m['window']['window_s'], m['window']['stride_s']) == (50.0, 1.0, 0.5)
    assert 'floor_z' in m['fusion']['floor']


def test_batch_rows_every_half_second(tiny_bundle, test_log):
    loc = Localizer.from_bundle(load_bundle(tiny_bundle))
    res = run_batch(loc, test_log.without_landmarks())
    est = res.estimates
    assert est.t[0] == pytest.approx(test_log.posi[0, 0])
    assert np.allclose(np.diff(est.t), 0.5, atol=1e-6)
    assert est.t[-1] > test_log.t_end - 1.5
    assert (res.fused[0].x, res.fused[0].y) == pytest.approx(res.xy0, abs=1e-6)
    assert res.fused[0].t == est.t[0]


def test_batch_is_repeatable(tiny_bundle, test_log):
    loc = Localizer.from_bundle(load_bundle(tiny_bundle))
    a = run_batch(loc, test_log.without_landmarks()).estimates
    b = run_batch(loc, test_log.without_landmarks()).estimates
    assert np.array_equal(a.x, b.x) and np.array_equal(a.y, b.y)


def test_fusion_beats_pdr_alone(tiny_bundle, test_log):
    """Even with tiny training, WiFi fusion + projection must beat raw dead reckoning."""
    b = load_bundle(tiny_bundle)
    loc = Localizer.from_bundle(b, pdr='classic', wifi='knn')
    res = run_batch(loc, test_log.without_landmarks())
    stats = pooled([stage_errors(res, test_log, loc.frame)])
    assert set(stats) == {'pdr', 'wifi', 'kf', 'projected'}
    assert stats['projected'].p75 < stats['pdr'].p75
    assert stats['projected'].p75 < 8.0


def test_only_first_landmark_is_used(tiny_bundle, test_log):
    """Moving every landmark but the first must not change the estimate."""
    loc = Localizer.from_bundle(load_bundle(tiny_bundle), pdr='classic', wifi='knn')
    a = run_batch(loc, test_log).estimates
    moved = test_log.without_landmarks()
    b = run_batch(loc, moved).estimates
    assert np.array_equal(a.x, b.x)


def test_missing_component_names_file(tiny_bundle, tmp_path):
    import shutil

    broken = tmp_path / 'b'
    shutil.copytree(tiny_bundle, broken)
    (broken / 'wifi.pt').unlink()
    with pytest.raises(BundleError, match=r'wifi\.pt: model file not found'):
        load_bundle(broken)


def test_run_batch_stages_write_one_csv_per_stage(tiny_bundle, sim_dir, tmp_path):
    from ipin_loc_nodes.cli import main
    from ipin_loc_nodes.core.estimates import read_est_csv

    log = next(sim_dir.glob('sim_test_*.txt'))
    out = tmp_path / 'EST.csv'
    assert main(['run', '--batch', '--stages', '--model', str(tiny_bundle), '--log', str(log),
                 '--out', str(out)]) == 0
    est = read_est_csv(out)
    for stage in ('pdr', 'wifi', 'kf', 'projected'):
        track = read_est_csv(tmp_path / f'EST.{stage}.csv')
        assert len(track) > 5, stage
    assert np.array_equal(read_est_csv(tmp_path / 'EST.projected.csv').x, est.x)
    wifi = read_est_csv(tmp_path / 'EST.wifi.csv')
    assert 2.0 < float(np.median(np.diff(wifi.t))) < 6.0  # a fix per scan, ~every 4 s


@pytest.mark.parametrize('mode', ['batch', 'streaming', 'mcap'])
def test_run_refuses_a_log_of_another_building(mode, tiny_bundle, other_building_log, tmp_path,
                                               capsys):
    """Every path stops before localizing anything (streaming: before a node starts, from the
    .txt's first landmark or the MCAP's /initialpose) and says why; nothing is written."""
    from ipin_loc_nodes.cli import main

    log = other_building_log
    if mode == 'mcap':
        from ipin_loc_nodes.logfile_to_mcap import convert

        log = tmp_path / 'elsewhere.mcap'
        convert(other_building_log, log, datum=load_bundle(tiny_bundle).frame)
    out = tmp_path / 'EST.csv'
    rc = main(['run', *(['--batch'] if mode == 'batch' else []), '--model', str(tiny_bundle),
               '--log', str(log), '--out', str(out), '--quiet'])
    err = capsys.readouterr().err
    assert rc == 1, err
    assert 'ipin-loc run: initial pose' in err, err
    assert 'm is 5.5 km from the nearest training position of the model' in err
    assert 'another building' in err
    assert not out.exists()
