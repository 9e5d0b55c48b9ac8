"""WiFi input handling and the pieces of the VAE's model that need no network: bad readings
dropped and counted, the per-scan RSS offset estimator, the per-phone offsets of training logs,
soft labels, the latent-neighbour regressor, the encoder input."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from ipin_loc_msgs_py.wifi_scan import AccessPoint, WifiScan

from ipin_loc_nodes.core.wifi.features import (
    DROP_DUPLICATE_BSSID,
    DROP_RSS_OUT_OF_RANGE,
    MISSING_DBM,
    ApVocabulary,
    RssOffsetEstimator,
    clean_scan,
    shift_heard,
)
from ipin_loc_nodes.core.wifi.vae import LatentNeighbours, VaeInput
from ipin_loc_nodes.offline.wifi_training import ScanTable, phone_offsets, soft_labels


def scan(t: float, *aps: tuple[str, float]) -> WifiScan:
    return WifiScan(t, tuple(AccessPoint(b, 'ssid', 2412, rss) for b, rss in aps))


# --- bad readings -------------------------------------------------------------------------

def test_clean_scan_drops_impossible_and_duplicate_readings_and_counts_them():
    dropped: Counter = Counter()
    s = scan(3.0, ('a', -60), ('b', 5.0), ('a', -40), ('c', -121), ('d', -120), ('e', 0.0),
             ('a', -70))
    out = clean_scan(s, dropped)
    assert out.stamp == 3.0
    assert [(ap.bssid, ap.rss_dbm) for ap in out.access_points] == [('a', -40), ('d', -120),
                                                                   ('e', 0.0)]
    assert dropped == {DROP_RSS_OUT_OF_RANGE: 2, DROP_DUPLICATE_BSSID: 2}
    clean = scan(1.0, ('a', -60), ('b', -70))
    assert clean_scan(clean, dropped) is clean
    assert dropped == {DROP_RSS_OUT_OF_RANGE: 2, DROP_DUPLICATE_BSSID: 2}
    assert clean_scan(scan(2.0)).access_points == ()


# --- RSS offsets ----------------------------------------------------------------------------

def fingerprint_grid(rng: np.random.Generator, n: int = 60, d: int = 30) -> np.ndarray:
    """Scans along a corridor: each AP heard within 8 places of its own, path loss with noise."""
    pos = np.arange(n)[:, None]
    ap_pos = np.linspace(0, n, d)[None]
    dist = np.abs(pos - ap_pos)
    dbm = -40.0 - 4.0 * dist + rng.normal(0.0, 1.0, (n, d))
    return np.where(dist < 8, np.maximum(dbm, -95.0), MISSING_DBM)


def test_shift_heard_moves_only_heard_aps():
    v = np.array([[-60.0, MISSING_DBM, -98.0]])
    np.testing.assert_array_equal(shift_heard(v, 5.0), [[-55.0, MISSING_DBM, -93.0]])
    np.testing.assert_array_equal(shift_heard(v, np.array([-5.0])),
                                  [[-65.0, MISSING_DBM, MISSING_DBM]])


def test_offset_estimator_recovers_a_phone_gain_and_leaves_a_reference_scan():
    rng = np.random.default_rng(0)
    fp = fingerprint_grid(rng)
    est = RssOffsetEstimator(fp, neighbours=5)
    queries = fingerprint_grid(rng)  # the same places read again, same gain
    weak = shift_heard(queries, -7.0)  # a phone reading 7 dB lower
    np.testing.assert_allclose(np.median(est.offsets(queries)), 0.0, atol=0.5)
    off = est.offsets(weak)
    assert np.median(off) == pytest.approx(7.0, abs=0.7)
    assert np.percentile(np.abs(off - 7.0), 90) < 2.0
    corrected = est.correct(weak)
    heard_q = weak > MISSING_DBM
    np.testing.assert_array_equal(corrected > MISSING_DBM, heard_q)
    assert abs(np.median((corrected - queries)[heard_q])) < 1.0
    # Clipped, and no common AP: no offset.
    assert est.offsets(shift_heard(queries[:3], -40.0)).max() == est.max_offset_db
    alien = np.full((1, fp.shape[1]), MISSING_DBM)
    assert est.offsets(alien)[0] == 0.0
    again = RssOffsetEstimator.from_meta(fp, est.meta())
    np.testing.assert_array_equal(again.offsets(weak), off)
    with pytest.raises(ValueError, match='fingerprints'):
        RssOffsetEstimator(np.zeros(3))


def corridor_table(rng, n_logs: int = 4, per_log: int = 60) -> tuple[ScanTable, np.ndarray]:
    """Logs walking the same corridor (positions 0..59 m), with their dBm rows."""
    rows, log_index, xy = [], [], []
    for i in range(n_logs):
        rows.append(fingerprint_grid(rng, per_log))
        log_index.append(np.full(per_log, i))
        xy.append(np.column_stack([np.arange(per_log, dtype=float), np.zeros(per_log)]))
    n = n_logs * per_log
    table = ScanTable([scan(float(t)) for t in range(n)], np.concatenate(log_index),
                      np.arange(n, dtype=float), np.ones(n, bool), np.concatenate(xy),
                      np.zeros(n, int))
    return table, np.concatenate(rows)


def test_phone_offsets_bring_each_phone_to_the_most_common_one():
    rng = np.random.default_rng(1)
    table, dbm = corridor_table(rng, n_logs=5)
    groups = np.array([0, 0, 1, 0, 1])  # logs 2 and 4: another phone, 6 dB weaker
    dbm = np.where((groups[table.log_index] == 1)[:, None], shift_heard(dbm, -6.0), dbm)
    off = phone_offsets(table, dbm, groups)
    assert off[0] == 0.0 and off[1] == pytest.approx(6.0, abs=0.5)
    # One group, or nothing shared: nothing to do.
    np.testing.assert_array_equal(phone_offsets(table, dbm, np.zeros(5, int)), [0.0])
    far = ScanTable(table.scans, table.log_index, table.t, table.labelled,
                    table.xy + (groups[table.log_index] * 1000.0)[:, None], table.floor)
    np.testing.assert_array_equal(phone_offsets(far, dbm, groups), [0.0, 0.0])


# --- soft labels ----------------------------------------------------------------------------

def test_soft_labels_interpolate_between_labelled_scans_with_a_growing_sigma():
    t = np.arange(0.0, 21.0, 2.0)  # 11 scans of one log, walking 1 m/s along x
    xy = np.column_stack([t, np.zeros_like(t)])
    table = ScanTable([scan(v) for v in t], np.zeros(len(t), int), t, np.ones(len(t), bool),
                      xy, np.zeros(len(t), int))
    hard = np.array([1, 6, 9])  # labelled at t = 2, 12, 18
    soft = soft_labels(table, hard, 'anchors', [np.array([0.0, 20.0])], speed_sigma=0.5,
                       sigma0_m=3.0)
    np.testing.assert_array_equal(soft.idx, [2, 3, 4, 5, 7, 8])  # between the anchors only
    np.testing.assert_allclose(soft.xy, xy[soft.idx])  # straight walk: exact
    gap = np.array([2.0, 4.0, 4.0, 2.0, 2.0, 2.0])  # time to the nearer anchor
    np.testing.assert_allclose(soft.weight, 9.0 / (9.0 + (0.5 * gap) ** 2))
    track = soft_labels(table, hard, 'track', [np.array([0.0, 10.0, 20.0])], 0.5, 3.0)
    assert set(track.idx) == set(range(11)) - set(hard)
    i = list(track.idx).index(5)  # t = 10: on a landmark, as sure as a label
    assert track.weight[i] == pytest.approx(1.0)
    assert len(soft_labels(table, hard, 'none', [], 0.5, 3.0).idx) == 0


# --- latent neighbours ----------------------------------------------------------------------

def test_latent_neighbours_match_rss_among_the_latent_candidates():
    """Candidates by latent distance; the scan's offset from the nearest of them; weights
    1 / RSS distance (missing and weak readings censored) times the label weight."""
    mu = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [50.0, 0.0]])
    dbm = np.array([[-50.0, -60.0, MISSING_DBM],
                    [-52.0, -70.0, -80.0],
                    [-60.0, -60.0, -97.0],
                    [-50.0, -60.0, MISSING_DBM]])  # like row 0, but far away in the latent
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [99.0, 99.0]])
    reg = LatentNeighbours(mu, dbm, xy, np.array([0, 1, 1, 0]),
                           np.array([1.0, 0.5, 1.0, 1.0]), candidates=3, offset_neighbours=1,
                           k=2, censor_dbm=-95.0)
    q = np.array([[-56.0, -66.0, MISSING_DBM]])  # row 0 read 6 dB weaker
    got_xy, cov, floor_prob = reg.predict(np.array([[0.1, 0.0]]), q, n_floors=2)
    # offset from candidate 0: +6 dB, so the scan is row 0 exactly
    d = np.linalg.norm(np.maximum(dbm[:3], -95.0) - np.array([-50.0, -60.0, -95.0]), axis=1)
    assert d[0] == 0.0 and np.argsort(d)[1] == 2  # row 2's -97 counts as -95
    w = np.array([1.0 / 1e-3, 1.0 / (d[2] + 1e-3)])
    w /= w.sum()
    np.testing.assert_allclose(got_xy[0], w @ xy[[0, 2]])
    dev = xy[[0, 2]] - w @ xy[[0, 2]]
    np.testing.assert_allclose(cov[0], (w[:, None] * dev).T @ dev + 1e-6 * np.eye(2))
    np.testing.assert_allclose(floor_prob[0], w)
    again = LatentNeighbours.from_state(reg.state('n.'), 'n.', reg.meta())
    np.testing.assert_array_equal(again.predict(np.array([[0.1, 0.0]]), q, 2)[0], got_xy)


# --- encoder input --------------------------------------------------------------------------

def test_vae_input_normalises_corrects_and_appends_the_heard_flags():
    vocab = ApVocabulary(('a', 'b', 'c'))
    dbm = np.array([[-65.0, MISSING_DBM, -30.0]])
    plain = VaeInput(vocab)
    np.testing.assert_allclose(plain.features(dbm), [[0.5, 0.0, 1.0]])
    assert plain.width == 3 and VaeInput.from_meta(vocab, None, None) == plain
    masked = VaeInput(vocab, mask=True)
    np.testing.assert_allclose(masked.features(dbm), [[0.5, 0.0, 1.0, 1.0, 0.0, 1.0]])
    assert masked.width == 6
    fp = np.array([[-58.0, MISSING_DBM, -23.0], [-50.0, -60.0, MISSING_DBM]])
    corrected = VaeInput(vocab, RssOffsetEstimator(fp, neighbours=1))
    np.testing.assert_allclose(corrected.features(dbm), [[0.6, 0.0, 1.0]])  # +7 dB
    np.testing.assert_allclose(corrected.features(dbm, correct=False), plain.features(dbm))
    meta = corrected.meta()
    assert VaeInput.from_meta(vocab, meta, fp).offsets.neighbours == 1
    with pytest.raises(ValueError, match='offset estimator'):
        VaeInput.from_meta(vocab, meta, None)
