"""The pose filter: PDR prediction, WiFi updates with gating, output grid, streaming=batch."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from ipin_loc_msgs_py.stamps import quantize_seconds

from ipin_loc_nodes.core.fusion.config import FusionConfig
from ipin_loc_nodes.core.fusion.events import (
    EVENT_ORDER,
    OdomEvent,
    PressureEvent,
    WifiEvent,
    pressure_event,
    sort_events,
    wifi_event_of_fix,
)
from ipin_loc_nodes.core.fusion.filter import PoseFilter, fuse_events
from ipin_loc_nodes.core.fusion.floor import FloorConfig
from ipin_loc_nodes.core.projection import OutsideModelError, PathProjector
from ipin_loc_nodes.core.types import WifiFix, floor_probability

WIFI_COV = np.eye(2) * 9.0  # 3 m fixes
ODOM_DT = 0.5


def straight_walk(duration_s: float, speed: float = 1.0, heading_bias_deg: float = 0.0,
                  t_start: float = 0.0):
    """Truth walks east at `speed` from (0, 0) at t_start; the PDR sees a rotated heading.
    Returns odom events on the absolute grid k * 0.5 s and the truth at those times."""
    t = quantize_seconds(np.arange(0.0, duration_s + 1e-9, ODOM_DT))
    walked = np.clip(t - t_start, 0.0, None) * speed
    truth = np.column_stack([walked, np.zeros_like(walked)])
    b = math.radians(heading_bias_deg)
    odom = np.column_stack([walked * math.cos(b), walked * math.sin(b)])
    cov = [np.eye(2) * 0.01 * w for w in walked]
    events = [OdomEvent(float(ti), float(ox), float(oy), c)
              for ti, (ox, oy), c in zip(t, odom, cov)]
    return events, t, truth


def wifi_fixes(t_first: float, t_last: float, truth_at, sigma: float = 3.0, seed: int = 1,
               period: float = 4.0):
    rng = np.random.default_rng(seed)
    out = []
    for t in quantize_seconds(np.arange(t_first, t_last, period)):
        x, y = truth_at(t) + rng.normal(0.0, sigma, 2)
        out.append(WifiEvent(float(t), float(x), float(y), WIFI_COV, 0))
    return out


def test_fusion_pulls_drifting_pdr_back_toward_wifi():
    t0 = 10.0
    odom, t, truth = straight_walk(130.0, heading_bias_deg=8.0, t_start=t0)
    fixes = wifi_fixes(t0 + 1.3, 130.0, lambda s: np.array([max(s - t0, 0.0), 0.0]))
    pdr_only = fuse_events(PoseFilter(FusionConfig(), t0, 0.0, 0.0, 0), odom)
    fused_filter = PoseFilter(FusionConfig(), t0, 0.0, 0.0, 0)
    fused = fuse_events(fused_filter, odom + fixes)
    end_truth = np.array([120.0, 0.0])
    err_pdr = np.hypot(pdr_only[-1].x - end_truth[0], pdr_only[-1].y - end_truth[1])
    err_fused = np.hypot(fused[-1].x - end_truth[0], fused[-1].y - end_truth[1])
    assert err_pdr == pytest.approx(120.0 * 2 * math.sin(math.radians(4.0)), rel=1e-6)  # 16.7 m
    assert err_fused < 5.0
    errs = [np.hypot(p.x - (p.t - t0), p.y) for p in fused]
    assert np.mean(errs[-100:]) < 4.0
    assert fused_filter.counters['wifi_applied'] >= len(fixes) - 1  # 3 sigma noise: rare gate


def test_covariance_grows_without_wifi_and_shrinks_with_it():
    odom, _, _ = straight_walk(40.0, t_start=0.0)
    fusion = PoseFilter(FusionConfig(), 0.0, 0.0, 0.0, 0)
    poses = fuse_events(fusion, odom)
    trace = np.array([np.trace(p.cov) for p in poses])
    assert np.all(np.diff(trace) > 0)
    fusion2 = PoseFilter(FusionConfig(), 0.0, 0.0, 0.0, 0)
    poses2 = fuse_events(fusion2, odom + [WifiEvent(20.0, 20.0, 0.0, WIFI_COV, 0)])
    trace2 = np.array([np.trace(p.cov) for p in poses2])
    i = [p.t for p in poses2].index(20.0)
    assert trace2[i] < trace2[i - 1]
    assert trace2[i] < trace[i]
    # The update can never leave more uncertainty than the fix itself.
    assert np.all(np.linalg.eigvalsh(poses2[i].cov) < 9.0)


def test_gating_rejects_a_50_m_outlier():
    odom, _, _ = straight_walk(30.0)
    good = [WifiEvent(8.0, 8.5, 0.5, WIFI_COV, 0), WifiEvent(12.0, 11.5, -0.5, WIFI_COV, 0)]
    outlier = WifiEvent(16.0, 16.0, 50.0, WIFI_COV, 0)
    with_outlier = PoseFilter(FusionConfig(), 0.0, 0.0, 0.0, 0)
    a = fuse_events(with_outlier, odom + good + [outlier])
    without = PoseFilter(FusionConfig(), 0.0, 0.0, 0.0, 0)
    b = fuse_events(without, odom + good)
    assert with_outlier.counters['wifi_gated'] == 1
    assert with_outlier.counters['wifi_applied'] == 2
    assert [(p.x, p.y) for p in a] == [(p.x, p.y) for p in b]


def test_consecutive_outliers_eventually_force_an_update():
    odom, _, _ = straight_walk(40.0)
    far = [WifiEvent(float(t), t + 60.0, 0.0, WIFI_COV, 0) for t in (4.0, 8.0, 12.0, 16.0)]
    fusion = PoseFilter(FusionConfig(max_consecutive_gated=3), 0.0, 0.0, 0.0, 0)
    poses = fuse_events(fusion, odom + far)
    assert fusion.counters['wifi_gated'] == 3
    assert fusion.counters['wifi_forced'] == 1
    after = next(p for p in poses if p.t == 16.0)
    assert after.x > 16.0 + 40.0  # jumped most of the way to the fixes


def test_outputs_exactly_on_the_grid_and_none_before_t0():
    t0 = quantize_seconds(61.468)
    odom, _, _ = straight_walk(80.0)  # walking at 1 m/s all along
    fusion = PoseFilter(FusionConfig(), t0, 5.0, -3.0, 0)
    poses = fuse_events(fusion, odom)
    expected = [quantize_seconds(t0 + k * 0.5) for k in range(len(poses))]
    assert [p.t for p in poses] == expected
    assert poses[0].t == t0 and (poses[0].x, poses[0].y) == (5.0, -3.0)
    assert poses[-1].t <= 80.0 < poses[-1].t + 0.5
    assert fusion.counters['odom_before_start'] == int(t0 / 0.5) + 1
    # the increment straddling t0 is split: only the walk after t0 counts
    assert poses[-1].x == pytest.approx(5.0 + (poses[-1].t - t0), abs=1e-9)


def test_linear_split_matches_a_finer_odom_stream():
    """Odom at 0.5 s with a fix and grid times between samples == odom at 0.1 s."""
    t0 = 3.27
    coarse, _, _ = straight_walk(30.0, heading_bias_deg=5.0)
    fine_t = quantize_seconds(np.arange(0.0, 30.0 + 1e-9, 0.1))
    b = math.radians(5.0)
    fine = [OdomEvent(float(t), t * math.cos(b), t * math.sin(b), np.eye(2) * 0.01 * t)
            for t in fine_t]
    fix = [WifiEvent(13.13, 13.0, 0.0, WIFI_COV, 0)]
    cfg = FusionConfig(process_noise_per_m=0.0)  # per-metre noise is not additive over splits
    a = fuse_events(PoseFilter(cfg, t0, 0.0, 0.0, 0), coarse + fix)
    f = fuse_events(PoseFilter(cfg, t0, 0.0, 0.0, 0), fine + fix)
    assert [p.t for p in a] == [p.t for p in f]
    np.testing.assert_allclose([(p.x, p.y) for p in a], [(p.x, p.y) for p in f], atol=1e-9)
    np.testing.assert_allclose([p.cov for p in a], [p.cov for p in f], atol=1e-9)


def _all_events():
    odom, _, _ = straight_walk(60.0, heading_bias_deg=6.0, t_start=7.3)
    fixes = wifi_fixes(8.0, 60.0, lambda s: np.array([max(s - 7.3, 0.0), 0.0]), seed=3)
    fixes.append(WifiEvent(20.0, 12.0, 1.0, WIFI_COV, 0))  # same stamp as an odom pose
    rng = np.random.default_rng(5)
    pressure = [PressureEvent(float(t), 100000.0 + rng.normal(0.0, 1.0))
                for t in quantize_seconds(np.arange(0.0, 60.0, 0.1))]
    pressure.append(PressureEvent(20.0, 100000.0))
    return odom + fixes + pressure


def test_streaming_equals_batch_bit_for_bit():
    events = _all_events()
    batch = fuse_events(PoseFilter(FusionConfig(), 7.3, 0.0, 0.0, 0),
                        random.Random(0).sample(events, len(events)))
    stream_filter = PoseFilter(FusionConfig(), 7.3, 0.0, 0.0, 0)
    stream = []
    for e in sort_events(events):
        if e.kind == 'odom':
            stream += stream_filter.add_odom(e)
        elif e.kind == 'wifi':
            stream += stream_filter.add_wifi(e)
        else:
            stream += stream_filter.add_pressure(e)
    assert len(stream) == len(batch) > 100
    for s, b in zip(stream, batch):
        assert (s.t, s.x, s.y, s.floor) == (b.t, b.x, b.y, b.floor)
        assert np.array_equal(s.cov, b.cov)
    assert stream_filter.counters['late_same_stamp'] == 0


def test_event_order_and_sorting():
    assert EVENT_ORDER == ('pressure', 'wifi', 'odom')
    events = [OdomEvent(1.0, 0.0, 0.0, np.zeros((2, 2))), WifiEvent(1.0, 0.0, 0.0, WIFI_COV, 0),
              PressureEvent(1.0, 1e5), PressureEvent(0.5, 1e5)]
    assert [(e.t, e.kind) for e in sort_events(events)] == [
        (0.5, 'pressure'), (1.0, 'pressure'), (1.0, 'wifi'), (1.0, 'odom')]


def test_a_late_event_at_an_emitted_stamp_is_counted():
    fusion = PoseFilter(FusionConfig(), 0.0, 0.0, 0.0, 0)
    assert len(fusion.add_odom(OdomEvent(1.0, 1.0, 0.0, np.zeros((2, 2))))) == 3
    fusion.add_wifi(WifiEvent(1.0, 1.0, 0.0, WIFI_COV, 0))
    assert fusion.counters['late_same_stamp'] == 1
    assert fusion.counters['wifi_applied'] == 1


def test_pressure_drives_the_floor():
    cfg = FusionConfig(floor=FloorConfig(floor_z={0: 0.0, -1: -3.4, -2: -5.7}))
    fusion = PoseFilter(cfg, 5.0, 0.0, 0.0, 0)
    events, _, _ = straight_walk(40.0)
    t = quantize_seconds(np.arange(0.0, 40.0, 0.1))
    pa = 100000.0 + 40.0 * np.clip((t - 15.0) / 10.0, 0.0, 1.0)  # down 3.4 m between 15 and 25 s
    events += [PressureEvent(float(a), float(b)) for a, b in zip(t, pa)]
    poses = fuse_events(fusion, events)
    floors = {p.t: p.floor for p in poses}
    assert floors[10.0] == 0
    assert floors[30.0] == -1
    assert fusion.diagnostics()['floor_changes'] == 1
    assert fusion.floor_tracker.z == pytest.approx(-3.4, abs=0.2)  # barometric height


@pytest.mark.parametrize('delay', [0.5, 2.0])
def test_pressure_delay_moves_the_floor_change_by_exactly_the_delay(delay):
    floors = FloorConfig(floor_z={0: 0.0, -1: -3.4})
    t = quantize_seconds(np.arange(0.0, 40.0, 0.1))
    pa = 100000.0 + 40.0 * np.clip((t - 15.0) / 10.0, 0.0, 1.0)

    def first_floor_minus_1(cfg: FusionConfig) -> float:
        events, _, _ = straight_walk(40.0)
        events += [pressure_event(a, b, cfg) for a, b in zip(t, pa)]
        poses = fuse_events(PoseFilter(cfg, 5.0, 0.0, 0.0, 0), events)
        return min(p.t for p in poses if p.floor == -1)

    undelayed = first_floor_minus_1(FusionConfig(floor=floors, pressure_delay_s=0.0))
    assert 15.0 < undelayed < 30.0
    assert first_floor_minus_1(FusionConfig(floor=floors, pressure_delay_s=delay)) == (
        undelayed + delay)
    assert pressure_event(12.3, 1e5, FusionConfig(pressure_delay_s=0.5)) == PressureEvent(
        12.8, 1e5)
    with pytest.raises(ValueError, match='pressure_delay_s'):
        FusionConfig(pressure_delay_s=-1.0)


def test_invalid_and_early_fixes_are_counted_not_applied():
    fusion = PoseFilter(FusionConfig(), 10.0, 0.0, 0.0, 0)
    fusion.add_wifi(WifiEvent(5.0, 50.0, 50.0, WIFI_COV, 0))
    fusion.add_wifi(WifiEvent(10.5, float('nan'), float('nan'), -np.ones((2, 2)), 0, valid=False))
    poses = fusion.add_odom(OdomEvent(11.0, 0.0, 0.0, np.zeros((2, 2))))
    assert [p.t for p in poses] == [10.0, 10.5, 11.0]
    assert fusion.counters['wifi_before_start'] == 1 and fusion.counters['wifi_invalid'] == 1
    assert fusion.counters['wifi_applied'] == 0
    assert (poses[-1].x, poses[-1].y) == (0.0, 0.0)


def test_a_fix_on_another_floor_than_the_filters_moves_only_the_floor_vote():
    """The filter is on floor 0 (barometer); a fix for floor -2 lies on the basement's paths:
    by default its x, y are not applied (counted); with wifi_same_floor_only off they are."""
    fix_b = WifiEvent(0.5, 3.0, 0.0, WIFI_COV, -2)
    fix_0 = WifiEvent(1.5, 3.0, 0.0, WIFI_COV, 0)
    odom = [OdomEvent(t, 0.0, 0.0, np.zeros((2, 2))) for t in (1.0, 2.0)]
    fusion = PoseFilter(FusionConfig(), 0.0, 0.0, 0.0, 0)
    poses = fuse_events(fusion, [fix_b, fix_0, *odom])
    assert (fusion.counters['wifi_other_floor'], fusion.counters['wifi_applied']) == (1, 1)
    assert poses[1].x == 0.0 and poses[-1].x > 0.0  # t = 0.5 unmoved; t = 2 pulled by fix_0
    anyfloor = PoseFilter(FusionConfig(wifi_same_floor_only=False), 0.0, 0.0, 0.0, 0)
    poses = fuse_events(anyfloor, [fix_b, fix_0, *odom])
    assert anyfloor.counters['wifi_applied'] == 2 and poses[1].x > 0.0


def test_bad_input_raises_clear_errors():
    fusion = PoseFilter(FusionConfig(), 0.0, 0.0, 0.0, 0)
    fusion.add_odom(OdomEvent(1.0, 0.0, 0.0, np.zeros((2, 2))))
    with pytest.raises(ValueError, match='non-decreasing'):
        fusion.add_pressure(PressureEvent(0.5, 1e5))
    with pytest.raises(ValueError, match='2x2'):
        fusion.add_odom(OdomEvent(2.0, 0.0, 0.0, [1.0, 2.0]))
    with pytest.raises(ValueError, match='non-finite'):
        fusion.add_odom(OdomEvent(3.0, float('nan'), 0.0, np.zeros((2, 2))))
    with pytest.raises(ValueError, match='gate_probability'):
        FusionConfig(gate_probability=1.0)
    with pytest.raises(ValueError, match='t0'):
        PoseFilter(FusionConfig(), float('inf'), 0.0, 0.0, 0)


def test_a_wifi_fix_with_a_floor_distribution_travels_as_its_own_floor_probability():
    assert floor_probability({0: 0.3, -2: 0.7}, -2) == 0.7
    assert floor_probability({0: 1.0}, -1) == 0.0 and floor_probability({}, 0) == 1.0
    fix = WifiFix(2.0, 2.0, 0.0, 0, WIFI_COV, True, {0: 0.9, -2: 0.1})
    assert fix.own_floor_prob == 0.9
    event = wifi_event_of_fix(fix, floor_height_m=4.0)
    assert (event.t, event.x, event.y, event.floor, event.valid) == (2.0, 2.0, 0.0, 0, True)
    assert event.floor_prob == pytest.approx(0.9, abs=1e-12)
    np.testing.assert_array_equal(event.cov, WIFI_COV)
    fusion = PoseFilter(FusionConfig(), 0.0, 0.0, 0.0, 0)
    fusion.add_wifi(event)
    fusion.add_odom(OdomEvent(2.5, 2.5, 0.0, np.zeros((2, 2))))
    assert fusion.counters['wifi_applied'] == 1
    no_fix = wifi_event_of_fix(WifiFix.invalid(3.0, 1), floor_height_m=4.0)
    assert not no_fix.valid and math.isnan(no_fix.x)


def test_path_constraint_pulls_a_drifting_track_onto_the_paths():
    """With training paths, heading drift no longer carries the state away from them."""
    corridor = {0: np.column_stack([np.arange(0.0, 60.0, 0.5), np.zeros(120)])}
    t0 = 0.0
    # PDR walks east at 1 m/s with a 10 degree heading error: 7 m off after 40 m.
    ang = np.radians(10.0)
    odom = [OdomEvent(k * 0.5, 0.5 * k * np.cos(ang), 0.5 * k * np.sin(ang), np.eye(2) * 0.01)
            for k in range(1, 81)]
    free = fuse_events(PoseFilter(FusionConfig(), t0, 0.0, 0.0, 0), odom)
    paths = PathProjector(corridor, n_neighbours=3, max_spread_m=3.0, max_distance_m=10.0)
    fusion = PoseFilter(FusionConfig(path_sigma_m=2.0), t0, 0.0, 0.0, 0, paths=paths)
    held = fuse_events(fusion, odom)
    assert abs(free[-1].y) > 6.0
    assert abs(held[-1].y) < 1.5
    assert fusion.counters['path_updates'] == len(held)
    off = PoseFilter(FusionConfig(path_sigma_m=0.0), t0, 0.0, 0.0, 0, paths=paths)
    assert fuse_events(off, odom)[-1].y == pytest.approx(free[-1].y)


def test_path_constraint_lets_go_where_the_paths_are_implausibly_far():
    """A walk parallel to the only training corridor: 1 m beside it the constraint pulls with
    its full weight; 3.5 m beside it (between path_hold_m 2 and path_release_m 5) with
    weight 0.5, i.e. variance path_sigma_m^2 / 0.5; 8 m beside it not at all (counted)."""
    corridor = {0: np.column_stack([np.arange(-10.0, 80.0, 0.5), np.zeros(180)])}
    odom = [OdomEvent(k * 0.5, 0.5 * k, 0.0, np.zeros((2, 2))) for k in range(1, 41)]
    cfg = FusionConfig(path_sigma_m=2.0, path_hold_m=2.0, path_release_m=5.0,
                       process_noise_per_m=0.0, process_noise_per_s=0.0,
                       use_odom_covariance=False, initial_sigma_m=1.0)

    def first_pull(y0: float) -> tuple[float, PoseFilter]:
        paths = PathProjector(corridor, n_neighbours=1, max_distance_m=None)
        fusion = PoseFilter(cfg, 0.0, 0.0, y0, 0, paths=paths)
        return fuse_events(fusion, odom)[0].y, fusion

    # One Kalman update of y0 toward 0 with P = 1 and R = 4 / w: y0 * R / (P + R).
    y, fusion = first_pull(1.0)
    assert y == pytest.approx(1.0 * 4.0 / 5.0)
    y, _ = first_pull(3.5)
    assert y == pytest.approx(3.5 * 8.0 / 9.0)
    y, fusion = first_pull(8.0)
    assert y == 8.0
    assert fusion.counters['path_updates'] == 0
    assert fusion.counters['path_released'] == fusion.counters['outputs'] > 0
    with pytest.raises(ValueError, match='path_release_m must be above path_hold_m'):
        FusionConfig(path_hold_m=5.0, path_release_m=3.0)


def test_wifi_fixes_lose_weight_where_the_state_is_off_the_training_coverage():
    """8 m beside the only training corridor (beyond path_release_m: no path pull), a fix on the
    corridor gains (8 - path_hold_m)^2 = 36 m^2 of variance: with P = 1 and R = 9 + 36 the
    update moves y by 8 / 46 instead of 8 / 10."""
    corridor = {0: np.column_stack([np.arange(-10.0, 80.0, 0.5), np.zeros(180)])}
    base = dict(path_sigma_m=2.0, path_hold_m=2.0, path_release_m=5.0, process_noise_per_m=0.0,
                process_noise_per_s=0.0, use_odom_covariance=False, initial_sigma_m=1.0,
                heading_bias_sigma_deg=0.0)
    events = [WifiEvent(0.25, 0.0, 0.0, WIFI_COV, 0), OdomEvent(0.5, 0.0, 0.0, np.zeros((2, 2)))]

    def y_after_fix(**cfg) -> float:
        paths = PathProjector(corridor, n_neighbours=1, max_distance_m=None)
        fusion = PoseFilter(FusionConfig(**{**base, **cfg}), 0.0, 0.0, 8.0, 0, paths=paths)
        poses = fuse_events(fusion, events)
        assert fusion.counters['wifi_applied'] == 1
        return poses[-1].y

    assert y_after_fix(wifi_coverage_scale=1.0) == pytest.approx(8.0 * 45.0 / 46.0)
    assert y_after_fix(wifi_coverage_scale=2.0) == pytest.approx(8.0 * 153.0 / 154.0)
    assert y_after_fix() == pytest.approx(8.0 * 9.0 / 10.0)  # off by default


def test_a_start_far_from_every_training_position_is_refused():
    """A log of another building than the model: the filter refuses to start, naming the
    distance and the setting; 0 turns the check off; without paths there is nothing to check."""
    paths = PathProjector({0: np.column_stack([np.arange(0.0, 60.0, 0.5), np.zeros(120)]),
                           1: np.array([[0.0, 40.0]])})
    PoseFilter(FusionConfig(), 0.0, 30.0, 499.0, 0, paths=paths)  # 459 m from floor 1's point
    with pytest.raises(OutsideModelError, match=r'is 501 m from .*max_start_distance_m = 500 m'):
        PoseFilter(FusionConfig(), 0.0, 0.0, 541.0, 0, paths=paths)
    with pytest.raises(OutsideModelError, match=r'\(912000\.0, 0\.0\) m is 911\.9 km from'):
        PoseFilter(FusionConfig(), 0.0, 912_000.0, 0.0, 1, paths=paths)
    PoseFilter(FusionConfig(max_start_distance_m=0.0), 0.0, 912_000.0, 0.0, 1, paths=paths)
    PoseFilter(FusionConfig(), 0.0, 912_000.0, 0.0, 1)
    with pytest.raises(ValueError, match='max_start_distance_m must be >= 0'):
        FusionConfig(max_start_distance_m=-1.0)


def test_heading_bias_state_learns_a_constant_pdr_heading_error():
    """PDR 15 deg off, WiFi at the truth every 4 s: the EKF's bias state finds the error."""
    rng = np.random.default_rng(0)
    ang = np.radians(15.0)
    odom = [OdomEvent(k * 0.5, 0.5 * k * np.cos(ang), 0.5 * k * np.sin(ang), np.eye(2) * 0.01)
            for k in range(1, 241)]  # 1 m/s east (truth) for 120 s
    fixes = [WifiEvent(t, t * 1.0 + rng.normal(0, 2.0), rng.normal(0, 2.0), np.eye(2) * 4.0, 0)
             for t in np.arange(4.0, 120.0, 4.0)]
    plain = PoseFilter(FusionConfig(), 0.0, 0.0, 0.0, 0)
    ekf = PoseFilter(FusionConfig(heading_bias_sigma_deg=20.0), 0.0, 0.0, 0.0, 0)
    out_plain = fuse_events(plain, odom + fixes)
    out_ekf = fuse_events(ekf, odom + fixes)
    assert ekf.kf.x.shape == (3, 1) and plain.kf.x.shape == (2, 1)
    assert math.degrees(ekf.kf.x[2, 0]) == pytest.approx(-15.0, abs=3.0)
    err = lambda poses: np.mean([abs(p.y) for p in poses[-80:]])  # noqa: E731
    assert err(out_ekf) < 0.5 * err(out_plain)
    assert out_ekf[-1].cov.shape == (2, 2)


@pytest.mark.parametrize('bias_sigma_deg', [0.0, 10.0])
def test_outputs_carry_the_heading_and_the_map_to_odom_transform(bias_sigma_deg):
    """The fused pose's heading is the PDR's (turned by the estimated bias, whose variance it
    carries); map -> odom applied to the odom position at t gives the fused position."""
    from ipin_loc_nodes.core.fusion.events import OdomEvent

    cfg = FusionConfig(heading_bias_sigma_deg=bias_sigma_deg, path_sigma_m=0.0)
    pf = PoseFilter(cfg, 0.0, 5.0, -3.0, 0)
    yaw = math.pi / 2  # north
    odom = [OdomEvent(t=0.3 * k, x=0.05 * k, y=0.8 * k, cov=np.eye(2) * 0.01 * k, yaw=yaw)
            for k in range(1, 40)]
    fixes = [wifi_event_of_fix(WifiFix(t=3.1 * k, x=5.0, y=-3.0 + 2.5 * k, floor=0,
                                       cov=np.eye(2) * 4.0, valid=True, floor_prob={0: 1.0}),
                               4.0) for k in range(1, 4)]
    poses = fuse_events(pf, [*odom, *fixes])
    assert len(poses) > 10
    t_odom = [e.t for e in odom]
    for p in poses:
        tx, ty, bias = p.map_to_odom
        ox = np.interp(p.t, t_odom, [e.x for e in odom])
        oy = np.interp(p.t, t_odom, [e.y for e in odom])
        c, s = math.cos(bias), math.sin(bias)
        assert abs(tx + c * ox - s * oy - p.x) < 1e-9 and abs(ty + s * ox + c * oy - p.y) < 1e-9
        assert abs(math.remainder(p.yaw - (yaw + bias), math.tau)) < 1e-12
        if bias_sigma_deg == 0.0:
            assert bias == 0.0 and math.isnan(p.yaw_var)
        else:
            assert 0.0 < p.yaw_var < 1.0  # the bias state's variance (rad^2), random walk
    if bias_sigma_deg > 0:
        assert poses[-1].yaw_var != poses[0].yaw_var
