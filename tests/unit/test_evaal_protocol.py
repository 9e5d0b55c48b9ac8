"""EvaalAPI wire formats, the timeout rule, and the causal-estimate helpers (no HTTP, no ROS)."""

from __future__ import annotations

import numpy as np
import pytest

from ipin_loc_nodes.bag.converter import ChunkConverter
from ipin_loc_nodes.core.types import MapPose
from ipin_loc_nodes.core.windows import WindowBuffer, WindowConfig, last_closed_window_end
from ipin_loc_nodes.evaal.causal import (
    WINDOW_MARGIN_S,
    aligned_horizon,
    extrapolate,
    last_grid_time,
)
from ipin_loc_nodes.evaal.protocol import (
    Position,
    ProtocolError,
    line_timestamp,
    next_slack,
    parse_estimates,
    parse_position,
    parse_state,
)


def test_state_line_with_a_comma_position_and_a_semicolon_position():
    state = parse_state('0.000,-1.000,3.000,15.000,0.000,0.000,0.000,10.422057,43.718278,1\n')
    assert state.not_started and not state.offline and not state.finished
    assert (state.V, state.S) == (3.0, 15.0)
    assert state.position == Position(10.422057, 43.718278, 1)
    offline = parse_state('0.000,-2.000,0.000,600.000,0.000,0.000,0.000,10.5;43.7;-1')
    assert offline.not_started and offline.offline
    assert offline.position == Position(10.5, 43.7, -1)
    done = parse_state('-1.000,0.000,1.000,2.000,1630239724.795,66.000,7.600,10.42,43.71,1')
    assert done.finished and done.pts == 7.6 and done.p == 1630239724.795
    assert parse_state(done.to_line()) == done


@pytest.mark.parametrize('text', ['', '1,2,3', '0,-1,3,15,0,0,x,1,2,3',
                                  '0,-1,3,15,0,0,nan,1,2,3'])
def test_malformed_state_lines_are_refused(text):
    with pytest.raises(ProtocolError):
        parse_state(text)


@pytest.mark.parametrize('text', ['1,2', '1,2,3,4', 'a,2,3', '1,2,1.5', '1,95,0', '200,2,0'])
def test_malformed_positions_are_refused(text):
    with pytest.raises(ProtocolError):
        parse_position(text)


def test_position_round_trip_and_line_timestamps():
    pos = Position(-3.123456789, 40.987654321, -2)
    assert parse_position(pos.to_text()) == pos
    assert parse_position(' -3.123456789 ; 40.987654321 ; -2 ') == pos
    assert line_timestamp('ACCE;12.5;100.1;0.1;9.8;0.0;3') == 12.5
    assert line_timestamp('WIFI;abc;7.25;ssid;aa:bb;2412;-70') == 7.25
    assert line_timestamp('% header line') is None


def test_estimates_body_is_parsed_with_commas_in_the_position():
    rows = parse_estimates('pts,c,h,s,pos\n1.000,2.000,0.500,15.000,10.1,43.2,1\n')
    assert rows == [(1.0, 2.0, 0.5, 15.0, '10.1,43.2,1')]


def test_the_timeout_rule_gains_up_to_the_slack_and_loses_below_it():
    assert next_slack(15.0, 3.0, 15.0, 0.5, 0.1) == 15.0  # capped at S
    assert next_slack(2.0, 1.0, 2.0, 0.5, 1.5) == pytest.approx(1.0)
    assert next_slack(1.0, 1.0, 2.0, 0.5, 2.0) == pytest.approx(-0.5)  # a timeout


def test_last_closed_window_end_follows_the_windower():
    """Feed a WindowBuffer sample by sample; after each sample the last window it has
    emitted or skipped ends where last_closed_window_end says."""
    cfg = WindowConfig()
    rng = np.random.default_rng(0)
    buffer = WindowBuffer(cfg)
    t_imu = np.cumsum(rng.uniform(0.015, 0.025, 400)) + 100.013
    t_mag = np.cumsum(rng.uniform(0.015, 0.025, 400)) + 100.027
    events = sorted([(t, 0) for t in t_imu] + [(t, 1) for t in t_mag])
    last_end, seen = None, {0: [], 1: []}
    for t, kind in events:
        out = (buffer.add_imu(t, [0, 0, 9.8], [0, 0, 0], [0, 0, 0, 1]) if kind == 0
               else buffer.add_mag(t, [2e-5, 0, 4e-5]))
        seen[kind].append(t)
        if out:
            last_end = out[-1].t_end
        if not seen[0] or not seen[1]:
            continue
        got = last_closed_window_end(cfg, seen[0][0], seen[1][0], seen[0][-1], seen[1][-1])
        assert got == last_end
    assert buffer.skipped_gaps == 0 and last_end is not None and last_end > 106


def test_last_grid_time_and_extrapolation():
    assert last_grid_time(10.0, 0.5, 9.9) is None
    assert last_grid_time(10.0, 0.5, 10.0) == 10.0
    assert last_grid_time(10.0, 0.5, 11.49) == 11.0
    rows = [MapPose(10.0, 0.0, 0.0, 1), MapPose(10.5, 1.0, 0.5, 1), MapPose(11.0, 2.0, 1.0, 2)]
    pose = extrapolate(rows, 11.5)
    assert (pose.t, pose.x, pose.y, pose.floor) == (11.5, 3.0, 1.5, 2)
    assert extrapolate(rows, 10.5).x == 1.0  # a row at t itself: no extrapolation
    assert extrapolate(rows, 20.0).x == pytest.approx(2.0 + 2.0 * 1.5)  # capped at 1.5 s
    assert extrapolate(rows[:1], 12.0).x == 0.0  # one row: held


def test_aligned_horizon_lands_just_after_a_window_end():
    assert aligned_horizon(61.8976, 0.5) == pytest.approx(0.1824)  # -> 62.08
    assert aligned_horizon(62.0, 0.5) == pytest.approx(0.08)
    assert aligned_horizon(62.08, 0.5) == pytest.approx(0.5)  # already aligned: one stride
    assert aligned_horizon(62.079, 0.5) == pytest.approx(0.001)
    assert 0 < aligned_horizon(7.31, 0.5, margin_s=0.0) <= 0.5


def test_lines_before_an_aligned_time_close_the_window_just_before_it(real_logs_dir):
    """On a real log, chunked like the server does from the aligned trial times: the IMU and
    magnetometer messages published from the lines before T = e + margin close the window
    ending at e (as the windower decides from their stamps) nearly always."""
    cfg = WindowConfig()
    path = real_logs_dir / 'IPIN2023_T3_TrainingTrial01_repetition03.txt'
    lines = [ln for ln in path.read_text(errors='replace').splitlines() if ln.strip()]
    lines = [ln for ln in lines if line_timestamp(ln) is not None and ln[:4] != 'POSI']
    stamps = np.array([line_timestamp(ln) for ln in lines])
    converter = ChunkConverter('test')
    done, t = 0, stamps[0] + 0.5

    def serve_to(t: float) -> None:  # the server's chunks: the next lines stamped before t
        nonlocal done
        end = done
        while end < len(lines) and stamps[end] < t:
            end += 1
        converter.feed(lines[done:end])
        done = end

    serve_to(t)
    t = round(t + aligned_horizon(t, cfg.stride_s), 6)
    hits, times = 0, 0
    while t < stamps[-1] - 1.0:
        serve_to(t)
        first, last = converter.first_stamp, converter.last_stamp
        reached = last_closed_window_end(cfg, first['/imu'], first['/magnetic_field'],
                                         last['/imu'], last['/magnetic_field'])
        t = round(t + cfg.stride_s, 6)
        if reached is None:  # before the first window (1 s of data)
            assert t < stamps[0] + 2.5
            continue
        assert reached <= t - cfg.stride_s - WINDOW_MARGIN_S + 1e-9
        hits += abs(reached - (t - cfg.stride_s - WINDOW_MARGIN_S)) < 1e-6
        times += 1
    assert times > 250 and hits >= 0.99 * times
