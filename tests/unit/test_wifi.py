"""WiFi locators: vocabulary, kNN, covariance calibration, semi-supervised VAE (tiny models on
simulated logs), save/load; one real-data check that skips without the IPIN logs."""

from __future__ import annotations

import dataclasses
import importlib.util
import io
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ipin_loc_msgs_py.wifi_scan import AccessPoint, WifiScan

from ipin_loc_nodes.core.wifi.features import (
    CHI2_2D_1SIGMA,
    CHI2_2D_2SIGMA,
    MISSING_DBM,
    ApVocabulary,
    CovCalibration,
    calibrate_covariance,
    coverage,
)
from ipin_loc_nodes.core.wifi.knn import KnnLocator
from ipin_loc_nodes.core.wifi.novelty import LATENTS_KEY, NoveltyConfig
from ipin_loc_nodes.core.wifi.vae import (
    LATENT_SAMPLES_KEY,
    VaeLocator,
    WifiEnsemble,
    load_wifi,
)
from ipin_loc_nodes.core.wifi.vae_net import predict_scans, torch_net
from ipin_loc_nodes.data.getsensordata import parse_logfile
from ipin_loc_nodes.data.landmarks import frame_for_logs, interpolate_constant_speed, landmarks_of
from ipin_loc_nodes.offline.wifi_training import (
    WifiTrainConfig,
    fit_knn,
    held_out_logs,
    scan_table,
    train_wifi_vae,
)
from ipin_loc_nodes.sim import simulate

EVAL_SCRIPT = Path(__file__).resolve().parents[2] / 'benchmarks' / 'eval_wifi.py'
TINY = dict(latent_dim=8, hidden=48, batch_size=32, max_epochs=100, min_epochs=10, patience=30,
            labelled_fraction=0.5, val_fraction=0.25)
# The VAE of the first bundle format: raw RSS input, the regressor head, no soft labels.
PLAIN = dict(phone_offset=False, regressor='head', soft_labels='none')


def scan(t: float, *aps: tuple[str, float]) -> WifiScan:
    return WifiScan(t, tuple(AccessPoint(b, 'ssid', 2412, rss) for b, rss in aps))


@pytest.fixture(scope='module')
def sim(tmp_path_factory):
    """8 training and 2 test logs of one simulated building, parsed, and their frame."""
    paths = simulate(tmp_path_factory.mktemp('wifi_sim'), seed=3, n_train=8, n_test=2,
                     duration_s=160.0)
    logs = [parse_logfile(p) for p in paths]
    return logs[:8], logs[8:], frame_for_logs(logs[:8])


@pytest.fixture(scope='module')
def tiny_model(sim):
    train, _, frame = sim
    return train_wifi_vae(train, frame, WifiTrainConfig(**TINY, **PLAIN), progress=None)


def scan_errors(locator, logs, frame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Horizontal errors (N, 2), calibrated covariances and floor hits at scan times."""
    errs, covs, floor_ok = [], [], []
    for log in logs:
        lm = landmarks_of(log, frame)
        for s in log.wifi:
            if lm.t[0] <= s.stamp <= lm.t[-1]:
                fix = locator.locate(s)
                assert fix.valid
                xy, floor = interpolate_constant_speed(lm, np.array([s.stamp]))
                errs.append([fix.x - xy[0, 0], fix.y - xy[0, 1]])
                covs.append(fix.cov)
                floor_ok.append(fix.floor == floor[0])
    return np.array(errs), np.array(covs), np.array(floor_ok)


# --- vocabulary and vectors ---------------------------------------------------------------

def test_vocabulary_keeps_aps_heard_often_enough_sorted():
    scans = [scan(0, ('b', -50), ('a', -60)), scan(1, ('a', -70), ('c', -80)), scan(2, ('b', -55))]
    vocab = ApVocabulary.from_scans(scans, min_scans=2)
    assert vocab.bssids == ('a', 'b')
    assert ApVocabulary.from_scans(scans, min_scans=1).bssids == ('a', 'b', 'c')
    with pytest.raises(ValueError, match='no access points'):
        ApVocabulary.from_scans(scans, min_scans=5)


def test_vector_fills_missing_keeps_strongest_duplicate_and_normalises():
    vocab = ApVocabulary(('a', 'b', 'c'))
    v = vocab.vector(scan(0, ('a', -60), ('a', -40), ('c', -120), ('zz', -30)))
    assert v.dtype == np.float32
    np.testing.assert_array_equal(v, [-40, MISSING_DBM, MISSING_DBM])
    assert vocab.known_count(scan(0, ('a', -60), ('a', -40), ('zz', -30))) == 1
    np.testing.assert_allclose(vocab.normalise(np.array([-100, -65, -30, -10])), [0, 0.5, 1, 1])
    assert vocab.matrix([]).shape == (0, 3)
    assert ApVocabulary.from_dict(json.loads(json.dumps(vocab.to_dict()))) == vocab


def test_scan_table_labels_scans_between_landmarks(sim):
    train, _, frame = sim
    table = scan_table(train[:2], frame)
    assert len(table) == len(train[0].wifi) + len(train[1].wifi)
    for i, log in enumerate(train[:2]):
        lm = landmarks_of(log, frame)
        mine = table.log_index == i
        inside = (table.t[mine] >= lm.t[0]) & (table.t[mine] <= lm.t[-1])
        np.testing.assert_array_equal(table.labelled[mine], inside)
        xy, _ = interpolate_constant_speed(lm, table.t[mine][inside])
        np.testing.assert_allclose(table.xy[mine][inside], xy)
        assert np.isnan(table.xy[mine][~inside]).all()


def test_held_out_logs_are_part_of_each_floor_group(sim):
    train, _, _ = sim
    val = held_out_logs(train, 0.25, seed=0)
    assert 1 <= val.sum() < len(train)
    np.testing.assert_array_equal(val, held_out_logs(train, 0.25, seed=0))


# --- kNN ------------------------------------------------------------------------------------

def test_knn_is_exact_on_a_toy_fingerprint_set():
    vocab = ApVocabulary(('a', 'b', 'c'))
    fps = np.array([[-40, -80, -100], [-80, -40, -100], [-100, -80, -40]], dtype=float)
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    loc = KnnLocator(vocab, fps, xy, np.array([0, 0, 1]), k=1)
    fix = loc.locate(scan(5.0, ('a', -80), ('b', -40), ('c', -100), ('zz', -30)))
    assert (fix.t, fix.x, fix.y, fix.floor, fix.valid) == (5.0, 10.0, 0.0, 0, True)
    # k = 2: inverse-distance weights of the two nearest fingerprints.
    loc2 = KnnLocator(vocab, fps, xy, np.array([0, 0, 1]), k=2)
    q = np.array([-50.0, -70.0, -100.0])
    d = np.linalg.norm(fps - q, axis=1)
    w = 1 / (d[:2] + 1e-3)
    w /= w.sum()
    fix2 = loc2.locate(scan(0.0, ('a', -50), ('b', -70), ('c', -100)))
    np.testing.assert_allclose([fix2.x, fix2.y], w @ xy[:2])
    assert fix2.floor_prob == pytest.approx({0: 1.0, 1: 0.0})
    dev = xy[:2] - w @ xy[:2]
    np.testing.assert_allclose(fix2.cov, (w[:, None] * dev).T @ dev + 1e-6 * np.eye(2))


def test_knn_on_simulated_logs_locates_near_truth(sim):
    train, test, frame = sim
    knn = fit_knn(train, frame, k=3)
    errs, _, floor_ok = scan_errors(knn, test, frame)
    assert np.median(np.linalg.norm(errs, axis=1)) < 6.0
    assert floor_ok.mean() > 0.9


# --- covariance calibration ---------------------------------------------------------------

def test_calibration_matches_chi_square_fractions_on_held_out_data():
    rng = np.random.default_rng(0)
    n = 4000
    sig = rng.uniform(1.0, 6.0, size=n)  # true per-fix std, raw covariances 4x too small
    raw = (sig**2 / 4.0)[:, None, None] * np.eye(2)
    errs = sig[:, None] * rng.standard_normal((n, 2))
    cal = calibrate_covariance(errs[:2000], raw[:2000])
    c1, c2 = coverage(errs[2000:], cal.apply(raw[2000:]))
    assert c1 == pytest.approx(CHI2_2D_1SIGMA, abs=0.03)
    assert c2 == pytest.approx(CHI2_2D_2SIGMA, abs=0.03)
    assert cal.scale == pytest.approx(4.0, rel=0.3)
    assert CovCalibration.from_dict(cal.to_dict()) == cal
    with pytest.raises(ValueError, match='at least 10'):
        calibrate_covariance(errs[:5], raw[:5])


# --- VAE ------------------------------------------------------------------------------------

def test_vae_training_reduces_loss_and_locates_simulated_scans(tiny_model, sim):
    _, test, frame = sim
    hist = tiny_model.meta['training']['history']
    assert hist[-1]['loss'] < 0.5 * hist[0]['loss']
    assert hist[-1]['recon'] < hist[0]['recon']
    errs, covs, floor_ok = scan_errors(VaeLocator(tiny_model), test, frame)
    dist = np.linalg.norm(errs, axis=1)
    lab = scan_table(test, frame)
    spread = np.median(np.linalg.norm(lab.xy[lab.labelled] - lab.xy[lab.labelled].mean(0), axis=1))
    assert np.median(dist) < min(4.0, 0.4 * spread)  # far better than guessing the centre
    assert floor_ok.mean() > 0.8
    c1, c2 = coverage(errs, covs)  # calibrated on other logs: loose tolerance, few scans
    assert abs(c1 - CHI2_2D_1SIGMA) < 0.2 and abs(c2 - CHI2_2D_2SIGMA) < 0.15


def test_vae_training_is_seeded_and_repeatable(tiny_model, sim):
    train, _, frame = sim
    again = train_wifi_vae(train, frame, WifiTrainConfig(**TINY, **PLAIN), progress=None)
    a, _ = tiny_model.model_state()
    b, _ = again.model_state()
    assert a.keys() == b.keys()
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert again.meta['calibration'] == tiny_model.meta['calibration']


def test_invalid_scans_give_invalid_fixes(tiny_model):
    loc = VaeLocator(tiny_model)
    known = tiny_model.vocab.bssids
    for bad in (scan(1.0), scan(2.0, ('unknown', -40), ('other', -50), ('more', -60)),
                scan(3.0, (known[0], -50), (known[1], -60))):
        fix = loc.locate(bad)
        assert not fix.valid and fix.t == bad.stamp
        assert math.isnan(fix.x) and np.isnan(fix.cov).all()
    good = loc.locate(scan(4.0, *[(b, -60.0) for b in known[:3]]))
    assert good.valid and good.n_known_aps == 3 and np.isfinite(good.cov).all()
    assert sum(good.floor_prob.values()) == pytest.approx(1.0)


def assert_round_trip_gives_identical_fixes(model, scans) -> None:
    """The model through a bundle's files (the .npz the run time reads, and the .pt through
    torch) and JSON and back locates every scan bit for bit alike."""
    state, meta = model.model_state()
    npz, pt = io.BytesIO(), io.BytesIO()
    np.savez(npz, **state)
    torch.save({k: torch.from_numpy(v) for k, v in state.items()}, pt)
    npz.seek(0)
    pt.seek(0)
    with np.load(npz, allow_pickle=False) as f:
        from_npz = {k: f[k] for k in f.files}
    a = VaeLocator(model)
    for loaded in (from_npz, torch.load(pt, weights_only=True)):
        b = VaeLocator(load_wifi(loaded, json.loads(json.dumps(meta))))
        for s in scans:
            fa, fb = a.locate(s), b.locate(s)
            assert ((fa.x, fa.y, fa.floor, fa.valid) == (fb.x, fb.y, fb.floor, fb.valid)
                    or not fa.valid)
            np.testing.assert_array_equal(fa.cov, fb.cov)


def test_save_load_round_trip_gives_identical_fixes(tiny_model, sim):
    _, test, _ = sim
    assert_round_trip_gives_identical_fixes(tiny_model, test[0].wifi)
    state, meta = tiny_model.model_state()
    with pytest.raises(ValueError, match='not a wifi_vae model'):
        load_wifi(state, {**meta, 'format': 'something else'})


def test_novel_scans_get_an_inflated_covariance_or_are_rejected(tiny_model, sim):
    """The novelty reference is the held-out logs' 90 % quantile; a scan unlike every training
    scan (every known AP at -30 dBm) gets sigma x ratio, or is rejected and counted; a model
    without the novelty record (older bundles) locates as before, unscored."""
    _, test, _ = sim
    meta = tiny_model.meta['novelty']
    assert meta['reference'] == pytest.approx(meta['held_out_score_quantiles']['0.9'])
    assert meta['n_train'] == len(tiny_model.novelty_latents) > 100
    state, old_meta = tiny_model.model_state()
    state.pop(LATENTS_KEY)
    old_meta.pop('novelty')
    old = VaeLocator(load_wifi(state, old_meta))
    assert old.scorer is None
    keep = VaeLocator(tiny_model, NoveltyConfig(novelty_power=1.0, novelty_reject_ratio=0.0))
    ratios = []
    for s in test[0].wifi:
        fix, plain = keep.locate(s), old.locate(s)
        if not fix.valid:
            continue
        assert math.isnan(plain.novelty) and (fix.x, fix.y) == (plain.x, plain.y)
        ratios.append(fix.novelty)
        np.testing.assert_allclose(fix.cov, plain.cov * max(1.0, fix.novelty) ** 2)
    assert np.median(ratios) < 1.5  # another walk of the same building: in distribution
    odd = scan(9.0, *[(b, -30.0) for b in tiny_model.vocab.bssids])
    fix = keep.locate(odd)
    assert fix.valid and fix.novelty > max(1.2, 2.0 * max(ratios))  # far beyond the walk's
    np.testing.assert_allclose(fix.cov, old.locate(odd).cov * fix.novelty**2)
    strict = VaeLocator(tiny_model, NoveltyConfig(novelty_reject_ratio=fix.novelty - 0.1))
    rejected = strict.locate(odd)
    assert not rejected.valid and rejected.novelty == pytest.approx(fix.novelty)
    assert strict.novelty_rejected == 1 and keep.novelty_rejected == 0


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match='labelled_fraction'):
        WifiTrainConfig(labelled_fraction=0.0)
    with pytest.raises(ValueError, match='labels'):
        WifiTrainConfig(labels='magic')
    with pytest.raises(ValueError, match='regressor'):
        WifiTrainConfig(regressor='magic')
    with pytest.raises(ValueError, match='soft_labels'):
        WifiTrainConfig(soft_labels='magic')


def test_a_bundle_of_the_first_format_loads_and_locates_as_before(tiny_model, sim):
    """Bundles written before the input options (format 1: raw RSS, the regressor head) and
    before the latent samples were stored (read through torch: they are drawn again)."""
    _, test, _ = sim
    state, meta = tiny_model.model_state()
    state = {k: torch.from_numpy(v) for k, v in state.items() if k != LATENT_SAMPLES_KEY}
    assert meta['input'] == {'mask': False, 'offsets': None}
    assert meta['regressor'] == {'kind': 'head'}
    old = {k: v for k, v in meta.items() if k not in ('input', 'regressor', 'phone_offsets_db')}
    old['format'] = 'ipin-loc wifi_vae 1'
    old['arch'] = {k: v for k, v in meta['arch'].items() if k != 'n_inputs'}
    a, b = VaeLocator(tiny_model), VaeLocator(load_wifi(state, old))
    for s in test[0].wifi[:30]:
        fa, fb = a.locate(s), b.locate(s)
        assert (fa.x, fa.y, fa.valid) == (fb.x, fb.y, fb.valid) or not fa.valid


def assert_fixes_equal_the_torch_path(model, scans) -> int:
    """Each member's fix, covariance and floor probabilities from the numpy twin equal those
    of the torch network (as MemberLocator computed them before the twin) on every scan. The
    head's fix is the regressor's output times xy_scale: equal within 1e-6 of its output
    (torch's float32 rounding); the latent neighbours' within 1e-6 m. Returns the scans
    compared."""
    loc = VaeLocator(model)
    members = model.members if isinstance(model, WifiEnsemble) else [model]
    n = 0
    for member, m in zip(loc.members, members, strict=True):
        net = torch_net(m)
        tol_m = 1e-6 * (m.meta['xy_scale'] if member.neighbours is None else 1.0)
        for s in scans:
            fix = member.answer(s)
            if fix is None:
                continue
            dbm = member.vocab.vector(s)
            p = predict_scans(net, torch.from_numpy(member.input.features(dbm)),
                              torch.from_numpy(m.latent_samples), member.xy_mean,
                              member.xy_scale, member.neighbours, dbm[None])
            assert np.max(np.abs(fix.xy - p.xy[0])) <= tol_m
            np.testing.assert_allclose(fix.cov, member.calibration.apply(p.raw_cov[0]),
                                       rtol=1e-4)
            np.testing.assert_allclose(list(fix.floor_prob.values()), p.floor_prob[0],
                                       atol=1e-6)
            n += 1
    return n


def test_the_numpy_twin_locates_as_the_torch_network(tiny_model, two_phones, sim):
    _, test, _ = sim
    assert assert_fixes_equal_the_torch_path(tiny_model, test[0].wifi) > 30  # the head
    _, phones_test, _, model = two_phones  # phone offsets and the latent neighbours
    assert assert_fixes_equal_the_torch_path(model, phones_test[0].wifi) > 30


def test_locators_drop_and_count_bad_readings(tiny_model, sim):
    """Duplicated BSSIDs and RSS outside [-120, 0] dBm: dropped and counted, the fix that of
    the clean scan; a scan of unknown APs only: no fix."""
    train, _, frame = sim
    knn = fit_knn(train, frame, k=3)
    known = tiny_model.vocab.bssids
    good = scan(5.0, *[(b, -60.0 - 3 * i) for i, b in enumerate(known[:6])])
    bad = WifiScan(5.0, good.access_points + (
        AccessPoint(known[0], 'ssid', 2412, -90.0), AccessPoint(known[1], 'ssid', 2412, 12.0),
        AccessPoint(known[2], 'ssid', 2412, -300.0)))
    for loc in (VaeLocator(tiny_model), knn):
        fa, fb = loc.locate(good), loc.locate(bad)
        assert fb.valid and (fa.x, fa.y, fa.floor) == (fb.x, fb.y, fb.floor)
        np.testing.assert_array_equal(fa.cov, fb.cov)
        assert loc.dropped == {'duplicate bssid': 1, 'rss out of range': 2}
        none = loc.locate(scan(6.0, ('unknown', -40), ('other', -50), ('more', -60)))
        assert not none.valid and none.n_known_aps == 0


def other_phone(log, gain_db: float, model: str):
    """The log as another phone would have recorded it: every reading gain_db lower."""
    scans = [WifiScan(s.stamp, tuple(AccessPoint(a.bssid, a.ssid, a.frequency_mhz,
                                                 a.rss_dbm - gain_db) for a in s.access_points
                                     if a.rss_dbm - gain_db >= -99.0)) for s in log.wifi]
    return dataclasses.replace(log, wifi=scans, phone_model=model)


@pytest.fixture(scope='module')
def two_phones(sim):
    """The simulated logs, half of the training ones and one test log read by a phone 7 dB
    weaker, and a tiny VAE with every input and model option trained on them."""
    train, test, frame = sim
    mixed = [other_phone(g, 7.0, 'weak') if i % 2 else g for i, g in enumerate(train)]
    cfg = WifiTrainConfig(**{**TINY, 'labelled_fraction': 0.3})  # the defaults: every option
    assert (cfg.phone_offset, cfg.regressor, cfg.soft_labels) == (True, 'latent_neighbours',
                                                                  'track')
    return mixed, [other_phone(test[0], 7.0, 'weak'), test[1]], frame, train_wifi_vae(
        mixed, frame, cfg, progress=None)


def test_phone_offsets_bring_a_weaker_phone_to_the_reference(two_phones):
    train, test, frame, model = two_phones
    offsets = model.meta['phone_offsets_db']  # the phone with more labelled scans: 0
    assert sorted(offsets) == sorted({train[0].phone_model, 'weak'}) and 0.0 in offsets.values()
    assert offsets['weak'] - offsets[train[0].phone_model] == pytest.approx(7.0, abs=1.0)
    assert model.meta['training']['n_soft_labels'] > model.meta['training']['n_labelled']
    assert model.meta['regressor']['kind'] == 'latent_neighbours'
    errs, covs, floor_ok = scan_errors(VaeLocator(model), test, frame)
    assert np.median(np.linalg.norm(errs, axis=1)) < 4.0 and floor_ok.mean() > 0.8
    c1, c2 = coverage(errs, covs)
    assert abs(c1 - CHI2_2D_1SIGMA) < 0.25 and abs(c2 - CHI2_2D_2SIGMA) < 0.2
    # The kNN with the same input handling, fitted on the same logs.
    knn = fit_knn(train, frame, k=3, phone_offset=True, censor_quantile=0.01)
    errs, _, _ = scan_errors(knn, test, frame)
    assert np.median(np.linalg.norm(errs, axis=1)) < 4.0
    again = KnnLocator.from_arrays(*knn.to_arrays())
    assert again.censor_dbm == knn.censor_dbm and again.offsets is not None
    for s in test[0].wifi[::10]:
        fa, fb = knn.locate(s), again.locate(s)
        assert (fa.x, fa.y, fa.floor) == (fb.x, fb.y, fb.floor) or not fa.valid


def test_every_option_survives_save_and_load_and_novelty_keeps_its_job(two_phones):
    _, test, _, model = two_phones
    assert_round_trip_gives_identical_fixes(model, test[0].wifi[::5])
    state, meta = model.model_state()
    keep = VaeLocator(model, NoveltyConfig(novelty_power=1.0, novelty_reject_ratio=0.0))
    ratios = [f.novelty for f in map(keep.locate, test[1].wifi) if f.valid]
    assert np.median(ratios) < 1.5
    # Every AP at -30 dBm: the offset estimator takes 15 dB of it for a phone's gain (its
    # clip), and the encoder, trained with random gains and dropped APs, sees less of the
    # rest than the plain model does: inflated beyond most scans of the walks, not all.
    odd = scan(9.0, *[(bssid, -30.0) for bssid in model.vocab.bssids])
    assert keep.locate(odd).novelty > max(1.0, np.percentile(ratios, 90))
    with pytest.raises(ValueError, match='offset estimator'):
        load_wifi({k: v for k, v in state.items() if k != 'offset_fingerprints_dbm'}, meta)


def test_an_ensemble_averages_its_members_and_round_trips(sim):
    """Two members, each with its own held-out logs, on the same labelled scans; the fix is
    the members' mean; save/load gives the same fixes; a member-less meta fails."""
    train, test, frame = sim
    cfg = WifiTrainConfig(**{**TINY, 'max_epochs': 30, 'patience': 10}, **PLAIN, n_members=2)
    ens = train_wifi_vae(train, frame, cfg, progress=None)
    assert isinstance(ens, WifiEnsemble) and len(ens.members) == 2
    seeds = [m.meta['training']['seed'] for m in ens.members]
    assert seeds == [0, 1000]
    assert (ens.members[0].meta['training']['val_logs']
            != ens.members[1].meta['training']['val_logs'])
    assert ens.members[0].meta['training']['n_labelled'] > 0
    loc = VaeLocator(ens)
    n = 0
    for s in test[0].wifi[::7]:
        fix, answers = loc.locate(s), [m.answer(s) for m in loc.members]
        if None in answers or not fix.valid:
            continue
        n += 1
        ratio = np.mean([a.novelty for a in answers])
        np.testing.assert_allclose([fix.x, fix.y], np.mean([a.xy for a in answers], axis=0))
        assert fix.novelty == pytest.approx(ratio)
        np.testing.assert_allclose(fix.cov, np.mean([a.cov for a in answers], axis=0)
                                   * max(1.0, ratio) ** 2)
    assert n > 3
    assert assert_fixes_equal_the_torch_path(ens, test[0].wifi[::7]) > 3
    assert_round_trip_gives_identical_fixes(ens, test[0].wifi[::5])
    state, meta = ens.model_state()
    with pytest.raises(ValueError, match='no members'):
        load_wifi(state, {**meta, 'members': []})


# --- real logs ------------------------------------------------------------------------------

def test_real_validation_split_vae_and_knn(real_logs_dir):
    """Train on rep 01/02 + trials 51, 52, judge on rep03: sane accuracy and calibration."""
    spec = importlib.util.spec_from_file_location('eval_wifi', EVAL_SCRIPT)
    eval_wifi = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = eval_wifi  # its dataclasses look their module up
    spec.loader.exec_module(eval_wifi)
    evaluate = eval_wifi.evaluate
    train, val = eval_wifi.load_split(real_logs_dir.parent)
    frame = frame_for_logs(train)
    knn = evaluate(fit_knn(train, frame), val, frame)
    better_knn = evaluate(fit_knn(train, frame, phone_offset=True, censor_quantile=0.01), val,
                          frame)
    vae = evaluate(VaeLocator(train_wifi_vae(train, frame, progress=None)), val, frame)
    assert vae['landmarks'].p75 < better_knn['landmarks'].p75 < knn['landmarks'].p75 < 15.0
    assert vae['floor_acc'] > 0.9
    assert 0.25 < vae['cov1'] < 0.6 and 0.7 < vae['cov2'] < 0.95
