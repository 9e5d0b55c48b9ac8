"""Heading: the gyroscope-integrated phone heading, the heading map and its use by the filter,
the deep PDR ensemble, and the training-data warnings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipin_loc_nodes.core.fusion.config import FusionConfig
from ipin_loc_nodes.core.fusion.events import OdomEvent
from ipin_loc_nodes.core.fusion.filter import PoseFilter, fuse_events
from ipin_loc_nodes.core.fusion.heading_map import HeadingMap, fit_heading_map, heading_errors
from ipin_loc_nodes.core.pdr.heading import (
    HeadingConfig,
    HeadingTracker,
    earth_yaw_rate,
    wrap_angle,
)
from ipin_loc_nodes.core.pdr.predictor import (
    PdrPredictor,
    StreamingDeepPdr,
    load_pdr,
    member_states,
)
from ipin_loc_nodes.core.pdr.weinberg import WeinbergPdr, WeinbergPdrConfig
from ipin_loc_nodes.core.windows import GYRO, QUAT, ImuWindow, WindowConfig
from ipin_loc_nodes.offline.pdr_training import PdrTrainConfig, train_pdr
from ipin_loc_nodes.offline.training import (
    MIN_LOGS,
    training_data_warnings,
    warn_about_training_data,
)
from tests.unit.test_deep_pdr import synthetic_logs, synthetic_window

WINDOW = WindowConfig()  # 50 Hz, 1 s windows every 0.5 s


def quat_z(heading: float) -> np.ndarray:
    """A flat phone whose +y axis points `heading` (rad, CCW from east)."""
    yaw = heading - math.pi / 2
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def turning_windows(n: int, ahrs_yaw, gyro_rate: float, t0: float = 10.0) -> list[ImuWindow]:
    """A flat phone whose gyroscope turns at gyro_rate (rad/s) while the AHRS says
    ahrs_yaw(k) for window k (its quaternion rows)."""
    out = []
    for k in range(n):
        data = np.zeros((16, WINDOW.n_samples), np.float32)
        data[QUAT] = quat_z(ahrs_yaw(k))[:, None]
        data[GYRO.start + 2] = gyro_rate
        out.append(ImuWindow(t_end=t0 + k * WINDOW.stride_s, data=data))
    return out


def tracker(config: HeadingConfig) -> HeadingTracker:
    return HeadingTracker(config, WINDOW, 25, 50)


def test_earth_yaw_rate_is_the_vertical_rotation_whatever_the_tilt():
    """A phone tilted 60 deg about x turning at 0.4 rad/s about the vertical: the gyro sees
    the vertical rate in phone axes, and the earth-frame yaw rate is 0.4 again."""
    tilt = math.radians(60.0)
    q = np.array([math.sin(tilt / 2), 0.0, 0.0, math.cos(tilt / 2)])  # phone -> ENU
    # The ENU vertical in phone axes: R^T e_z for a rotation about x by tilt.
    up_in_phone = np.array([0.0, math.sin(tilt), math.cos(tilt)])
    data = np.zeros((16, 4))
    data[QUAT] = q[:, None]
    data[GYRO.start:GYRO.start + 3] = 0.4 * up_in_phone[:, None]
    np.testing.assert_allclose(earth_yaw_rate(data), 0.4, atol=1e-12)
    data[GYRO.start:GYRO.start + 3] = np.array([1.0, 0.0, 0.0])[:, None]  # pitching only
    np.testing.assert_allclose(earth_yaw_rate(data), 0.0, atol=1e-12)


def test_pure_gyro_integrates_the_turn_the_ahrs_misses():
    """AHRS stuck at 0 (disturbed), gyro turning 0.2 rad/s: after 10 strides (5 s) the pure
    gyro heading has turned 1.0 rad from where it started (the first window's AHRS yaw)."""
    windows = turning_windows(11, lambda k: 0.0, 0.2)
    gyro, ahrs = tracker(HeadingConfig('gyro', 0.0)), tracker(HeadingConfig('ahrs'))
    h_gyro = [gyro.update(w.t_end, w.data) for w in windows]
    h_ahrs = [ahrs.update(w.t_end, w.data) for w in windows]
    assert h_gyro[0] == pytest.approx(0.0, abs=1e-6)
    assert h_gyro[-1] == pytest.approx(1.0, abs=1e-6)
    assert max(abs(h) for h in h_ahrs) < 1e-6


def test_the_blend_settles_where_gyro_increments_and_the_ahrs_pull_balance():
    """Complementary filter, AHRS at 0, gyro +0.1 rad per stride: h = (1 - a)(h + 0.1) with
    a = 1 - exp(-stride / tau) settles at (1 - a) 0.1 / a (0.352 rad for tau = 2 s)."""
    a = 1.0 - math.exp(-0.5 / 2.0)
    trk = tracker(HeadingConfig('gyro', 2.0))
    h = [trk.update(w.t_end, w.data) for w in turning_windows(80, lambda k: 0.0, 0.2)]
    assert h[-1] == pytest.approx((1 - a) * 0.1 / a, abs=1e-6)
    assert h[-1] == pytest.approx(0.352, abs=1e-3)


def test_a_magnetic_bump_in_the_ahrs_is_mostly_ignored_by_the_gyro_heading():
    """Walking straight (gyro 0) while the AHRS swings 20 deg for 2 s (4 strides): the
    blended heading follows only 1 - (1 - a)^4 = 63 % of it, and comes back after."""
    bump = lambda k: math.radians(20.0) if 20 <= k < 24 else 0.0  # noqa: E731
    trk = tracker(HeadingConfig('gyro', 2.0))
    h = [trk.update(w.t_end, w.data) for w in turning_windows(40, bump, 0.0)]
    a = 1.0 - math.exp(-0.5 / 2.0)
    assert max(h) == pytest.approx((1 - (1 - a) ** 4) * math.radians(20.0), abs=1e-6)
    assert abs(h[-1]) < 0.05 * max(h)


def test_a_hole_in_the_windows_restarts_from_the_ahrs():
    windows = turning_windows(6, lambda k: 0.3, 0.2)
    del windows[3]  # window 3 skipped (a gap in the data)
    trk = tracker(HeadingConfig('gyro', 0.0))
    h = [trk.update(w.t_end, w.data) for w in windows]
    assert h[2] == pytest.approx(0.3 + 0.2, abs=1e-6)
    assert h[3] == pytest.approx(0.3, abs=1e-6)  # restarted
    assert trk.restarts == 2
    with pytest.raises(ValueError, match='heading source'):
        HeadingConfig('compass')
    with pytest.raises(ValueError, match='gyro_blend_tau_s'):
        HeadingConfig('gyro', -1.0)


def test_weinberg_rotates_its_steps_with_the_tracked_heading():
    """Same windows, AHRS stuck at 0 and a gyro turn: with the gyro heading the Weinberg
    steps turn, with the AHRS heading they do not."""
    cfg = WeinbergPdrConfig(heading=HeadingConfig('gyro', 0.0))
    pdr, ahrs = WeinbergPdr(cfg), WeinbergPdr(WeinbergPdrConfig())
    for w in turning_windows(6, lambda k: 0.0, 0.4):
        pdr.step(w)
        ahrs.step(w)
    # 5 strides of 0.2 rad after the first window, over the Weinberg stride samples.
    assert pdr.tracker.update(13.0, turning_windows(1, lambda k: 0.0, 0.4)[0].data) == \
        pytest.approx(1.2, abs=1e-6)
    assert WeinbergPdrConfig.from_dict(cfg.to_dict()) == cfg


def test_heading_map_learns_where_the_heading_is_wrong():
    """Training windows: +0.3 rad error west of x = 10 m, -0.2 rad east of it, floor 0."""
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 20, 2000)
    xy = np.column_stack([x, rng.uniform(-1, 1, 2000)])
    truth = np.where(x < 10, 0.3, -0.2)
    heading = rng.uniform(-np.pi, np.pi, 2000)
    disp = 0.5 * np.column_stack([np.cos(heading + truth), np.sin(heading + truth)])
    err, dist = heading_errors(disp, heading)
    np.testing.assert_allclose(err, truth, atol=1e-9)
    hmap = fit_heading_map(xy, np.zeros(2000, int), err + rng.normal(0, 0.05, 2000), dist)
    assert hmap.correction(4.0, 0.0, 0) == pytest.approx(0.3, abs=0.02)
    assert hmap.correction(16.0, 0.0, 0) == pytest.approx(-0.2, abs=0.02)
    assert hmap.correction(4.0, 30.0, 0) == 0.0  # no training walk near
    assert hmap.correction(4.0, 0.0, 1) == 0.0  # nor on another floor
    again = HeadingMap.from_dict(hmap.to_dict())
    assert again.correction(4.0, 0.0, 0) == pytest.approx(hmap.correction(4.0, 0.0, 0),
                                                           abs=1e-4)
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi)


def test_filter_turns_the_pdr_increments_by_the_map_correction():
    """PDR says east, the map says its heading reads 0.5 rad too little there: odometry alone
    through the filter goes 0.5 rad north of east; weight 0 or no map: east."""
    hmap = HeadingMap({0: (np.array([[x, 0.0] for x in range(-5, 60)]),
                           np.full(65, 0.5), np.full(65, 5.0))}, radius_m=200.0)
    odom = [OdomEvent(k * 0.5, 0.5 * k, 0.0, np.eye(2) * 0.01) for k in range(1, 41)]

    def end(config, heading_map):
        out = fuse_events(PoseFilter(config, 0.0, 0.0, 0.0, 0, heading_map=heading_map), odom)
        return out[-1].x, out[-1].y

    x, y = end(FusionConfig(), hmap)
    assert math.atan2(y, x) == pytest.approx(0.5, abs=1e-6)
    assert math.hypot(x, y) == pytest.approx(19.5, abs=1e-6)  # from the first odom pose on
    assert end(FusionConfig(heading_map_weight=0.0), hmap) == pytest.approx((19.5, 0.0))
    assert end(FusionConfig(), None) == pytest.approx((19.5, 0.0))
    x, y = end(FusionConfig(heading_map_weight=0.5), hmap)
    assert math.atan2(y, x) == pytest.approx(0.25, abs=1e-6)
    with pytest.raises(ValueError, match='heading_map_weight'):
        FusionConfig(heading_map_weight=-1.0)


def test_an_ensemble_averages_its_members():
    data = synthetic_logs()
    cfg = PdrTrainConfig(arch='cnn', labels='steps', epochs=3, patience=10, batch_size=32, seed=3,
                         val_fraction=0.34, n_members=2)
    model = train_pdr([], None, cfg, progress=lambda _m: None, prepared=data)
    state, meta = model.model_state()
    assert meta['n_members'] == 2 and len(meta['members']) == 2
    assert {m['member_seed'] for m in meta['members']} == {3, 1003}
    parts = member_states(meta, state)
    singles = []
    for part, norm in zip(parts, meta['members']):
        single_meta = {**meta, 'n_members': 1, 'members': [norm], **norm}
        singles.append(PdrPredictor(load_pdr(part, single_meta)))
    both = PdrPredictor(load_pdr(state, meta))
    w = synthetic_window(np.random.default_rng(4), True, 0.7)
    steps = [p.predict(w) for p in singles]
    mean = both.predict(w)
    assert mean.dx == pytest.approx((steps[0].dx + steps[1].dx) / 2, abs=1e-6)
    assert mean.walking_prob == pytest.approx(
        (steps[0].walking_prob + steps[1].walking_prob) / 2, abs=1e-6)
    assert steps[0].dx != pytest.approx(steps[1].dx, abs=1e-6)  # two different networks


def test_streaming_deep_pdr_rotates_with_its_tracker():
    data = synthetic_logs(seed=1)
    cfg = PdrTrainConfig(arch='cnn', labels='steps', epochs=2, patience=10, batch_size=32, seed=1,
                         val_fraction=0.34, heading=HeadingConfig('ahrs'))
    predictor = PdrPredictor(train_pdr([], None, cfg, progress=lambda _m: None, prepared=data))
    rng = np.random.default_rng(3)
    windows = [ImuWindow(10.0 + 0.5 * k, synthetic_window(rng, True, 0.2)) for k in range(5)]
    ahrs = StreamingDeepPdr(predictor)  # the model's heading settings: AHRS
    assert [ahrs.step(w) for w in windows] == [predictor.predict(w.data) for w in windows]
    for w in windows:  # the gyro turns 0.4 rad/s: each stride rotates the steps 0.2 rad more
        w.data[GYRO.start + 2] = 0.4
    gyro = StreamingDeepPdr(predictor, HeadingConfig('gyro', 0.0))
    steps = [gyro.step(w) for w in windows]
    plain = [predictor.predict(w.data) for w in windows]
    for k, (s, p) in enumerate(zip(steps, plain)):
        turn = math.atan2(s.dy, s.dx) - math.atan2(p.dy, p.dx)
        assert wrap_angle(turn) == pytest.approx(0.2 * k, abs=1e-5)


def test_too_few_logs_or_landmarks_are_warned_with_numbers(sim_dir):
    from ipin_loc_nodes.data.landmarks import frame_for_logs
    from ipin_loc_nodes.offline.training import find_logs, load_logs

    logs = load_logs([p for p in find_logs([sim_dir]) if 'train' in p.name],
                     progress=lambda _m: None)
    frame = frame_for_logs(logs)
    one = training_data_warnings(logs[:1], frame)
    n_lm = len(logs[0].posi)
    assert any(f'only 1 training logs (want >= {MIN_LOGS})' in w for w in one)
    assert any(f'only {n_lm} landmarks in all training logs (want >= 60)' in w for w in one)
    four = training_data_warnings(logs, frame)
    assert any(f'only 4 training logs (want >= {MIN_LOGS})' in w for w in four)
    assert not any('landmarks in all' in w for w in four)  # 4 logs have enough of them
    assert not any('training logs' in w for w in training_data_warnings(logs * 2, frame))
    printed = []
    assert warn_about_training_data(logs[:1], frame, printed.append) == one
    assert printed == [f'[train] WARNING: {w}' for w in one]


def test_the_bundle_records_the_warnings(tiny_bundle):
    import json

    manifest = json.loads((tiny_bundle / 'manifest.json').read_text())
    assert any('training logs (want >= 6)' in w for w in manifest['training_warnings'])


def test_the_model_names_its_default_pdr_and_builds_either(tiny_bundle):
    from ipin_loc_nodes.data.model import Model
    from ipin_loc_nodes.offline.pipeline import Localizer
    from ipin_loc_nodes.offline.training import TrainConfig

    model = Model.load(tiny_bundle)
    assert model.default_pdr == TrainConfig().default_pdr
    assert isinstance(model.pdr_stepper('deep'), StreamingDeepPdr)
    assert isinstance(model.pdr_stepper('weinberg'), WeinbergPdr)
    assert model.pdr_stepper('deep').tracker.config == HeadingConfig()  # trained: gyro, 2 s
    assert model.heading_map('deep') is not None and model.heading_map('weinberg') is not None
    assert Localizer.from_model(model).name.startswith(f'{model.default_pdr} PDR')
    with pytest.raises(ValueError, match='unknown PDR kind'):
        model.pdr_stepper('compass')
    with pytest.raises(ValueError, match='default_pdr'):
        from ipin_loc_nodes.offline.training import train_bundle
        train_bundle([], tiny_bundle.parent / 'x', TrainConfig(default_pdr='compass'))
