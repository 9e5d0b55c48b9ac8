"""Synthetic logs: parse cleanly, real-log rates and protocol, deterministic, physically sane."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ipin_loc_msgs_py.frame import LocalFrame

from ipin_loc_nodes.cli import main
from ipin_loc_nodes.data.getsensordata import SensorLog, parse_logfile
from ipin_loc_nodes.data.landmarks import interpolate_constant_speed, landmarks_of
from ipin_loc_nodes.data.sensor_streams import ahrs_quaternion, imu_stream
from ipin_loc_nodes.sim import simulate
from ipin_loc_nodes.sim.building import WIFI_CUTOFF_DBM
from ipin_loc_nodes.sim.log_writer import PA_PER_M, RATES_HZ


@pytest.fixture(scope='module')
def sim(tmp_path_factory):
    out = tmp_path_factory.mktemp('sim')
    paths = simulate(out, seed=7, n_train=2, n_test=1, duration_s=160.0)
    building = json.loads((out / 'building.json').read_text())
    return paths, [parse_logfile(p) for p in paths], building


def _frame(building: dict) -> LocalFrame:
    return LocalFrame.from_dict(building['datum'])


def _segments(log: SensorLog, frame: LocalFrame, margin_s: float = 1.5):
    """(t0, t1, bearing rad CCW from east) of every walked segment between landmarks."""
    lm = landmarks_of(log, frame)
    for i in range(len(lm) - 1):
        d = lm.xy[i + 1] - lm.xy[i]
        if np.hypot(*d) > 1.0 and lm.t[i + 1] - lm.t[i] > 2 * margin_s + 1.0:
            yield lm.t[i] + margin_s, lm.t[i + 1] - margin_s, np.arctan2(d[1], d[0])


def _wrap_deg(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def _segment_offsets(log: SensorLog, frame: LocalFrame) -> np.ndarray:
    """Circular mean of AHRS yaw minus the landmark bearing per segment, degrees."""
    offsets = []
    for t0, t1, bearing in _segments(log, frame):
        sel = (log.ahrs[:, 0] > t0) & (log.ahrs[:, 0] < t1)
        diff = np.radians(log.ahrs[sel, 3]) - bearing
        offsets.append(np.degrees(np.angle(np.mean(np.exp(1j * diff)))))
    return np.array(offsets)


def test_files_and_names(sim):
    paths, logs, building = sim
    assert [p.name for p in paths] == ['sim_train_01.txt', 'sim_train_02.txt', 'sim_test_01.txt']
    assert building['logs'] == {'train': ['sim_train_01.txt', 'sim_train_02.txt'],
                                'test': ['sim_test_01.txt']}
    assert 'routes' not in building  # route_repeats 1: every walk on a route of its own
    assert 2 <= len(building['floors']) <= 3
    assert 20 <= len(building['access_points']) <= 80
    assert any(e['kind'] == 'stairs' for e in building['edges'])
    for log in logs:
        assert not log.skipped, log.first_skipped
        assert log.missing_sensors == []
        assert log.phone_model == 'SIM-PHONE'
        assert log.app_version == '2.21 July 2021'
        assert 130.0 < log.duration < 200.0


def test_rates_and_scans_like_real_logs(sim):
    _, logs, _ = sim
    for log in logs:
        for tag, nominal in RATES_HZ.items():
            arr = getattr(log, tag.lower())
            rate = (len(arr) - 1) / (arr[-1, 0] - arr[0, 0])
            assert abs(rate / nominal - 1.0) < 0.1, (tag, rate)
        stamps = np.array([s.stamp for s in log.wifi])
        assert 3.6 < np.mean(np.diff(stamps)) < 4.4
        rss = np.array([ap.rss_dbm for s in log.wifi for ap in s.access_points])
        assert rss.min() >= WIFI_CUTOFF_DBM and np.all(rss == np.rint(rss))
        freqs = {ap.frequency_mhz for s in log.wifi for ap in s.access_points}
        assert min(freqs) < 2500 and max(freqs) > 5000


def test_calibration_phase_then_static(sim):
    _, logs, _ = sim
    for log in logs:
        first = log.posi[0, 0]
        assert 40.0 <= first <= 81.0
        acc = log.acce
        wild = acc[acc[:, 0] < 15.0, 1:].std(axis=0)
        still = acc[(acc[:, 0] > first - 15.0) & (acc[:, 0] < first - 1.0), 1:].std(axis=0)
        assert wild.min() > 2.0 and still.max() < 0.6, (wild, still)


def test_same_seed_identical_other_seed_different(tmp_path):
    a = simulate(tmp_path / 'a', seed=3, n_train=1, n_test=1, duration_s=110.0)
    b = simulate(tmp_path / 'b', seed=3, n_train=1, n_test=1, duration_s=110.0)
    c = simulate(tmp_path / 'c', seed=4, n_train=1, n_test=1, duration_s=110.0)
    for pa, pb, pc in zip(a, b, c):
        assert pa.read_bytes() == pb.read_bytes()
        assert pa.read_bytes() != pc.read_bytes()
    building = [(tmp_path / d / 'building.json').read_bytes() for d in 'ab']
    assert building[0] == building[1]
    assert a[0].read_bytes() != a[1].read_bytes()  # train and test are different walks


def test_repeated_routes_walk_the_same_landmarks_like_trial_repetitions(tmp_path):
    paths = simulate(tmp_path, seed=5, n_train=4, n_test=2, duration_s=120.0, route_repeats=2)
    logs = {p.name: parse_logfile(p) for p in paths}
    routes = json.loads((tmp_path / 'building.json').read_text())['routes']
    assert routes == {'sim_train_01.txt': 0, 'sim_train_02.txt': 0, 'sim_train_03.txt': 1,
                      'sim_train_04.txt': 1, 'sim_test_01.txt': 0, 'sim_test_02.txt': 1}

    def landmarks(name):  # (lat, lon, floor) of every POSI row, in order
        return logs[name].posi[:, 2:5]

    pairs = [('train_01', 'train_02'), ('train_01', 'test_01'), ('train_03', 'train_04'),
             ('train_03', 'test_02')]
    for a, b in ((f'sim_{a}.txt', f'sim_{b}.txt') for a, b in pairs):
        assert len(landmarks(a)) >= 5 and np.array_equal(landmarks(a), landmarks(b)), (a, b)
        # another walker: its own calibration phase, pace and sensors
        assert abs(logs[a].posi[0, 0] - logs[b].posi[0, 0]) > 0.01
        assert not np.allclose(np.diff(logs[a].posi[:, 0]), np.diff(logs[b].posi[:, 0]),
                               atol=0.05)
        assert not logs[a].acce[:100, 1:].tolist() == logs[b].acce[:100, 1:].tolist()
    assert not np.array_equal(landmarks('sim_train_01.txt')[:5], landmarks('sim_train_03.txt')[:5])
    # a repetition keeps the protocol: straight legs between landmarks, pauses where it paused
    for log in logs.values():
        assert not log.skipped and log.missing_sensors == []
        assert np.all(np.diff(log.posi[:, 0]) > 0.0)
    again = simulate(tmp_path / 'again', seed=5, n_train=4, n_test=2, duration_s=120.0,
                     route_repeats=2)
    assert [p.read_bytes() for p in again] == [p.read_bytes() for p in paths]
    with pytest.raises(ValueError, match='route_repeats'):
        simulate(tmp_path, seed=1, route_repeats=0)


def test_straight_between_landmarks_and_turns_at_landmarks(sim):
    _, logs, building = sim
    frame = _frame(building)
    nodes = {(round(n['lat'], 9), round(n['lon'], 9), n['floor']): n['id']
             for n in building['nodes']}
    edges = {frozenset((e['a'], e['b'])) for e in building['edges']}
    for log in logs:
        ids = [nodes[(round(la, 9), round(lo, 9), int(f))] for la, lo, f in log.posi[:, 2:5]]
        for a, b in zip(ids, ids[1:]):
            assert a == b or frozenset((a, b)) in edges  # a pause, or one straight corridor
        # the phone heading is steady within each segment, so every turn happens at a landmark
        spreads = []
        for t0, t1, _ in _segments(log, frame):
            sel = (log.ahrs[:, 0] > t0) & (log.ahrs[:, 0] < t1)
            yaw = np.radians(log.ahrs[sel, 3])
            spreads.append(np.degrees(np.sqrt(-2.0 * np.log(np.abs(np.mean(np.exp(1j * yaw)))))))
        assert max(spreads) < 12.0, spreads
        bearings = np.degrees([b for *_, b in _segments(log, frame)])
        assert np.max(np.abs(_wrap_deg(np.diff(bearings)))) > 45.0


def test_pressure_difference_matches_floor_change(sim):
    _, logs, _ = sim
    mbar_per_floor = PA_PER_M * 4.0 / 100.0
    changed = 0
    for log in logs:
        floors = log.posi[:, 4]
        pres = np.array([np.median(log.pres[np.abs(log.pres[:, 0] - t) < 0.6, 1])
                         for t in log.posi[:, 0]])
        for i, j in zip(range(len(floors)), range(1, len(floors))):
            if floors[i] != floors[j]:
                changed += 1
                step = (pres[j] - pres[i]) / (floors[j] - floors[i])
                assert step == pytest.approx(-mbar_per_floor, abs=0.1)
        same = floors[:-1] == floors[1:]
        assert np.all(np.abs(np.diff(pres)[same]) < 0.1)
    assert changed >= len(logs)  # every walk takes the stairs at least once


def test_wifi_rss_decreases_with_distance(sim):
    _, logs, building = sim
    frame = _frame(building)
    aps = {a['bssid']: a for a in building['access_points']}
    dist, rss = [], []
    for log in logs:
        lm = landmarks_of(log, frame)
        scans = [s for s in log.wifi if lm.t[0] < s.stamp < lm.t[-1]]
        xy, floor = interpolate_constant_speed(lm, np.array([s.stamp for s in scans]))
        for scan, p, f in zip(scans, xy, floor):
            here = np.array([p[0], p[1], frame.floor_to_z(f) + 1.2])
            for ap in scan.access_points:
                if aps[ap.bssid]['floor'] == f:  # walls only: other floors add ~15 dB each
                    a = aps[ap.bssid]
                    dist.append(np.linalg.norm([a['x'], a['y'], a['z']] - here))
                    rss.append(ap.rss_dbm)
        assert 8 < sum(len(s.access_points) for s in scans) / len(scans) < 40
    log_dist = np.log10(np.maximum(dist, 1.0))
    assert np.corrcoef(log_dist, rss)[0, 1] < -0.55
    slope = np.polyfit(log_dist, rss, 1)[0]  # dB per decade: 10 x path-loss exponent
    assert -40.0 < slope < -15.0, slope


def test_ahrs_yaw_constant_offset_to_landmark_bearing(sim):
    _, logs, building = sim
    frame = _frame(building)
    means = []
    for log in logs:
        offsets = _segment_offsets(log, frame)
        assert len(offsets) >= 5
        mean = np.degrees(np.angle(np.mean(np.exp(1j * np.radians(offsets)))))
        assert np.max(np.abs(_wrap_deg(offsets - mean))) < 20.0, offsets
        assert abs(_wrap_deg(mean + 90.0)) < 25.0  # yaw is CCW from north, as on real logs
        means.append(mean)
    assert np.ptp(means) > 0.5  # the offset is per log


def test_ahrs_quaternion_consistent_with_yaw_and_gravity(sim):
    _, logs, _ = sim
    from scipy.spatial.transform import Rotation

    log = logs[0]
    rot = Rotation.from_quat(ahrs_quaternion(log.ahrs))
    m = rot.as_matrix()
    yaw = np.degrees(np.arctan2(-m[:, 0, 1], m[:, 1, 1]))
    assert np.max(np.abs(_wrap_deg(yaw - log.ahrs[:, 3]))) < 0.01
    imu = imu_stream(log)
    walking = imu.t > log.posi[0, 0]
    enu = Rotation.from_quat(imu.quat[walking]).apply(imu.accel[walking])
    assert enu[:, 2].mean() == pytest.approx(9.81, abs=0.15)
    assert np.abs(enu[:, :2].mean(axis=0)).max() < 0.3
    # gravity split over phone y and z: held in front of the chest, tilted 30-50 degrees
    assert imu.accel[walking, 1].mean() > 4.0 and imu.accel[walking, 2].mean() > 4.0


def _gait_stats(log: SensorLog) -> dict:
    from scipy.signal import welch

    imu = imu_stream(log)
    t0, t1 = log.posi[0, 0], log.posi[-1, 0]
    sel = (imu.t > t0) & (imu.t < t1)
    norm = np.linalg.norm(imu.accel[sel], axis=1)
    f, p = welch(norm - norm.mean(), fs=50.0, nperseg=512)
    return {'step_hz': f[np.argmax(p)], 'acc_norm_std': norm.std(),
            'gyro_std': imu.gyro[sel].std(axis=0).max()}


def test_gait_close_to_a_real_log(sim, real_logs_dir):
    _, logs, _ = sim
    real = _gait_stats(parse_logfile(
        real_logs_dir / 'IPIN2023_T3_TrainingTrial01_repetition01.txt'))
    for log in logs:
        stats = _gait_stats(log)
        assert 1.4 < stats['step_hz'] < 2.1 and 1.4 < real['step_hz'] < 2.1
        assert 0.5 < stats['acc_norm_std'] / real['acc_norm_std'] < 2.0, (stats, real)
        assert 0.5 < stats['gyro_std'] / real['gyro_std'] < 2.0, (stats, real)


def test_bad_arguments_are_refused(tmp_path, capsys):
    with pytest.raises(ValueError, match='at least one log'):
        simulate(tmp_path, seed=1, n_train=0, n_test=0)
    with pytest.raises(ValueError, match='shorter than'):
        simulate(tmp_path, seed=1, duration_s=50.0)
    assert main(['simulate', '--out', str(tmp_path), '--train-logs', '-1']) == 2
    assert 'at least one log' in capsys.readouterr().err


def test_cli_writes_the_logs(tmp_path, capsys):
    out = tmp_path / 'sim'
    assert main(['simulate', '--out', str(out), '--seed', '5', '--train-logs', '1',
                 '--test-logs', '1', '--duration', '110']) == 0
    printed = capsys.readouterr().out.split()
    assert printed == [str(out / n) for n in ('sim_train_01.txt', 'sim_test_01.txt',
                                              'building.json')]
    assert main(['simulate', '--out', str(tmp_path / 'rep'), '--seed', '5', '--train-logs', '2',
                 '--test-logs', '1', '--duration', '110', '--route-repeats', '2']) == 0
    routes = json.loads((tmp_path / 'rep' / 'building.json').read_text())['routes']
    assert routes == {'sim_train_01.txt': 0, 'sim_train_02.txt': 0, 'sim_test_01.txt': 0}
