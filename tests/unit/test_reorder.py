"""kalman_fusion's reorder buffer: stamp order whatever the arrival, pending fixes, silent
inputs, bounded memory."""

from __future__ import annotations

import pytest

from ipin_loc_nodes.core.fusion.reorder import ReorderBuffer


def test_reorder_buffer_releases_in_stamp_order_and_waits_for_pending_fix():
    now = [0.0]
    buf = ReorderBuffer(('pressure', 'wifi', 'odom', 'end'), gating=('odom', 'pressure'),
                        wifi_kind='wifi', lag_s=2.0, clock=lambda: now[0])
    buf.announce_scan(int(1.0e9))
    assert buf.push('pressure', 0.5, 'p0.5')
    assert buf.push('odom', 1.5, 'o1.5')  # pressure only at 0.5: nothing beyond it yet
    assert buf.pop_ready() == [('pressure', 'p0.5')]
    assert buf.push('pressure', 1.5, 'p1.5')
    assert buf.pop_ready() == []  # the fix of the scan at 1.0 is pending
    assert buf.push('wifi', 1.0, 'w1.0')
    assert buf.pop_ready() == [('wifi', 'w1.0'), ('pressure', 'p1.5'), ('odom', 'o1.5')]
    assert not buf.push('odom', 1.2, 'late')  # its place was passed
    assert buf.late['odom'] == 1


def test_reorder_buffer_goes_on_without_a_silent_input():
    now = [0.0]
    buf = ReorderBuffer(('pressure', 'wifi', 'odom'), gating=('odom', 'pressure'),
                        wifi_kind='wifi', lag_s=2.0, clock=lambda: now[0])
    buf.push('pressure', 1.0, 'p1')
    buf.push('odom', 1.0, 'o1')
    buf.announce_scan(int(2.0e9))
    buf.push('pressure', 3.0, 'p3')
    buf.push('odom', 3.0, 'o3')
    assert buf.pop_ready() == [('pressure', 'p1'), ('odom', 'o1')]
    now[0] = 1.0
    assert buf.pop_ready() == []  # waiting for the fix of the scan at 2.0
    now[0] = 2.5  # no fix for more than lag: the locator is gone
    assert buf.pop_ready() == [('pressure', 'p3'), ('odom', 'o3')]
    assert buf.waived['scan'] == 1
    buf.push('odom', 3.5, 'o3.5')
    buf.push('pressure', 4.0, 'p4')  # then the PDR stream falls silent (end of the log)
    assert buf.pop_ready() == [('odom', 'o3.5')]
    now[0] = 4.0
    assert buf.pop_ready() == []
    now[0] = 4.6
    assert buf.pop_ready() == [('pressure', 'p4')]


def test_reorder_buffer_holds_at_most_max_events_dropping_the_oldest():
    buf = ReorderBuffer(('pressure', 'wifi', 'odom'), gating=('odom', 'pressure'),
                        wifi_kind='wifi', max_events=3, clock=lambda: 0.0)
    for t, kind in ((2.0, 'odom'), (1.0, 'pressure'), (3.0, 'pressure'), (4.0, 'odom')):
        assert buf.push(kind, t, f'{kind[0]}{t:g}')
    assert len(buf) == 3 and buf.overflow == {'pressure': 1}  # the oldest stamp went
    assert not buf.push('odom', 0.5, 'o0.5')  # older than what was dropped: late, as if released
    assert buf.pop_ready() == [('odom', 'o2'), ('pressure', 'p3')]  # o4 waits for pressure
    with pytest.raises(ValueError, match='max_events must be >= 1'):
        ReorderBuffer(('odom',), gating=('odom',), wifi_kind='wifi', max_events=0)


def test_replay_never_goes_on_without_an_input_and_waits_for_scans_on_marks():
    """Replay: however long an input is silent, the buffer waits; a scan that is still on its
    way holds back what comes after it until the marks say none is missing."""
    now = [0.0]
    buf = ReorderBuffer(('pressure', 'wifi', 'odom', 'end'), gating=('odom', 'pressure'),
                        wifi_kind='wifi', lag_s=2.0, clock=lambda: now[0], replay=True)
    buf.complete('scan', int(1.0e9))  # the player: the next scan is stamped 1.0
    buf.push('pressure', 0.5, 'p0.5')
    buf.push('odom', 0.5, 'o0.5')
    buf.push('pressure', 2.0, 'p2')
    buf.push('odom', 1.5, 'o1.5')
    assert buf.pop_ready() == [('pressure', 'p0.5'), ('odom', 'o0.5')]
    now[0] = 100.0  # a busy machine: the scan at 1.0 is late, not absent
    assert buf.pop_ready() == []
    assert not buf.waived
    buf.push('wifi', 1.0, 'w1.0')  # its fix overtakes the scan (other writer, other path)
    buf.announce_scan(int(1.0e9))
    assert buf.pending_scans == 0
    buf.complete('scan', int(3.0e9))  # next scan at 3.0
    assert buf.pop_ready() == [('wifi', 'w1.0'), ('odom', 'o1.5')]  # p2 waits for the PDR
    now[0] = 1000.0
    assert buf.pop_ready() == []
    buf.complete('odom', 2**63 - 1)  # deep_pdr's final mark
    assert buf.pop_ready() == [('pressure', 'p2')]
    assert not buf.waived and not buf.late


def test_a_fix_before_its_scan_is_not_waited_for_again():
    buf = ReorderBuffer(('pressure', 'wifi', 'odom'), gating=('odom',), wifi_kind='wifi',
                        clock=lambda: 0.0)
    buf.push('wifi', 1.0, 'w1')
    assert buf.announce_scan(int(1.0e9)) and buf.pending_scans == 0
    buf.push('odom', 2.0, 'o2')
    assert buf.pop_ready() == [('wifi', 'w1'), ('odom', 'o2')]
