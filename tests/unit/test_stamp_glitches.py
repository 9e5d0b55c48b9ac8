"""One glitched stamp costs one sample, not the stream after it (issue 19), and a stream that
really jumps costs no time: stamps.StampGuard and the windower's holes."""

from __future__ import annotations

import numpy as np
import pytest

from ipin_loc_msgs_py.stamps import MAX_STAMP_JUMP_S, StampGuard

from ipin_loc_nodes.core.windows import WindowBuffer, WindowConfig, windows_from_streams
from ipin_loc_nodes.data.sensor_streams import ImuStream, MagStream


def _run(guard: StampGuard, stamps) -> tuple[list, list]:
    passed, dropped = [], []
    for t in stamps:
        p, d = guard.offer(t, t)
        passed += p
        dropped += d
    p, d = guard.flush()
    return passed + p, dropped + d


@pytest.mark.parametrize('stamps, glitches', [
    ([1, 2, 3, 1e9, 4, 5], [1e9]),  # far ahead, then back on the clock
    ([1, 2, 1e9, 1e9 + 1, 1e9 + 2], []),  # a real jump: confirmed by the next
    ([1, 2, 3, 1e9], [1e9]),  # far ahead at the very end: nothing confirms it
    ([1, 2, 3, 4], []),
])
def test_guard_drops_a_stamp_far_ahead_and_keeps_the_rest(stamps, glitches):
    passed, dropped = _run(StampGuard(MAX_STAMP_JUMP_S), stamps)
    assert dropped == glitches
    assert passed == [t for t in stamps if t not in glitches]


def test_guard_holding_the_first_judges_it_by_the_next():
    passed, dropped = _run(StampGuard(MAX_STAMP_JUMP_S, hold_first=True), [1e9, 1, 2, 3])
    assert dropped == [1e9] and passed == [1, 2, 3]
    assert _run(StampGuard(10.0, hold_first=True), [5.0]) == ([5.0], [])


def _streams(t_imu: np.ndarray, t_mag: np.ndarray) -> tuple[ImuStream, MagStream]:
    rng = np.random.default_rng(3)
    n, m = len(t_imu), len(t_mag)
    imu = ImuStream(t=t_imu, accel=rng.normal(size=(n, 3)) + [0, 0, 9.8],
                    gyro=rng.normal(scale=0.1, size=(n, 3)),
                    quat=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))
    return imu, MagStream(t=t_mag, field_t=rng.normal(scale=1e-6, size=(m, 3)))


def _jumping(jump_s: float) -> tuple[ImuStream, MagStream]:
    t_imu = np.concatenate([10 + np.arange(300) * 0.01, 10 + jump_s + np.arange(300) * 0.01])
    t_mag = np.concatenate([10 + np.arange(150) * 0.02, 10 + jump_s + np.arange(150) * 0.02])
    return _streams(t_imu, t_mag)


def test_windows_over_a_jump_are_the_slow_loops(monkeypatch):
    """Windows and gap count across a 2000 s hole: as when every skipped window is made."""
    imu, mag = _jumping(2000.0)
    fast = WindowBuffer(WindowConfig())
    got = windows_from_streams(imu, mag, windower=fast)
    monkeypatch.setattr(WindowBuffer, '_windows_in_hole', lambda self, k: 0)
    slow = WindowBuffer(WindowConfig())
    want = windows_from_streams(imu, mag, windower=slow)
    assert [w.t_end for w in got] == [w.t_end for w in want] and got[-1].t_end > 2010
    assert all(np.array_equal(a.data, b.data) for a, b in zip(got, want))
    assert fast.skipped_gaps == slow.skipped_gaps > 3900


def test_a_jump_of_a_billion_seconds_costs_no_time():
    """Main made 2e9 windows one by one (a hang) for a stream that jumped 1e9 s."""
    imu, mag = _jumping(1e9)
    windower = WindowBuffer(WindowConfig())
    windows = windows_from_streams(imu, mag, windower=windower)
    assert [w.t_end for w in windows][-1] > 1e9 and windower.skipped_gaps > 1e9


@pytest.mark.parametrize('t', [1e12, -1e12, float('nan'), float('inf'), 2.0**31])
def test_a_time_no_stamp_carries_is_an_error_not_a_wrapped_value(t):
    """Main: quantize_seconds(1e12) wrapped to a negative time, silently."""
    from ipin_loc_msgs_py.stamps import StampError, quantize_seconds, seconds_to_stamp

    with pytest.raises(StampError):
        seconds_to_stamp(t)
    if not abs(t) < 2.0**33:
        with pytest.raises(StampError):
            quantize_seconds(np.array([1.0, t]))
    assert quantize_seconds(1.0000000004) == 1.0
