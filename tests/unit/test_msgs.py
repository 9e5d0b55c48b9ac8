"""Message contracts: WifiScan JSON round trip and strict decoding; the local frame and stamps."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ipin_loc_msgs_py import SCHEMA_VERSION, AccessPoint, MessageError, WifiScan
from ipin_loc_msgs_py.frame import LocalFrame
from ipin_loc_msgs_py.stamps import quantize_seconds, seconds_to_stamp, stamp_to_seconds

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
access_points = st.builds(
    AccessPoint,
    bssid=st.text(min_size=1, max_size=20),
    ssid=st.text(max_size=20),
    frequency_mhz=st.integers(-2**31, 2**31 - 1),
    rss_dbm=finite,
)
log_times = st.floats(0.0, 2.0**31 - 1.0, exclude_max=True)  # what stamps.is_log_time accepts
scans = st.builds(WifiScan, stamp=log_times, access_points=st.lists(access_points, max_size=8))


@given(scans)
def test_wifi_scan_round_trips_exactly(scan):
    text = scan.to_json()
    assert WifiScan.from_json(text) == scan
    assert WifiScan.from_json(text.encode()) == scan


def _valid_obj() -> dict:
    return json.loads(WifiScan(1.5, (AccessPoint('aa:bb', 'net', 2437, -60.0),)).to_json())


@pytest.mark.parametrize('mutate', [
    lambda o: o.pop('version'),
    lambda o: o.pop('stamp'),
    lambda o: o.pop('access_points'),
    lambda o: o['access_points'][0].pop('bssid'),
    lambda o: o['access_points'][0].pop('rss_dbm'),
    lambda o: o.update(version=2),
    lambda o: o.update(version=True),
    lambda o: o.update(stamp='1.5'),
    lambda o: o.update(stamp=None),
    lambda o: o.update(access_points={}),
    lambda o: o.update(access_points=[1]),
    lambda o: o['access_points'][0].update(bssid=''),
    lambda o: o['access_points'][0].update(bssid=5),
    lambda o: o['access_points'][0].update(ssid=None),
    lambda o: o['access_points'][0].update(frequency_mhz=2437.0),
    lambda o: o['access_points'][0].update(frequency_mhz=True),
    lambda o: o['access_points'][0].update(rss_dbm='-60'),
    lambda o: o['access_points'][0].update(rss_dbm=False),
])
def test_wifi_scan_bad_fields_raise_message_error(mutate):
    obj = _valid_obj()
    mutate(obj)
    with pytest.raises(MessageError):
        WifiScan.from_json(json.dumps(obj))


@pytest.mark.parametrize('text', [
    '', 'null', '[]', '"scan"', '{', b'\xff\xfe', 5, None,
    '{"version":1,"stamp":NaN,"access_points":[]}',
    '{"version":1,"stamp":Infinity,"access_points":[]}',
    '{"version":1,"stamp":1,"access_points":[{"bssid":"a","ssid":"","frequency_mhz":1,'
    '"rss_dbm":-Infinity}]}',
    '[' * 100_000,
])
def test_wifi_scan_junk_raises_message_error(text):
    with pytest.raises(MessageError):
        WifiScan.from_json(text)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                 max_size=4),
    max_leaves=12)


@settings(max_examples=300)
@given(st.one_of(st.text(), st.binary(),
                 st.dictionaries(st.sampled_from(['version', 'stamp', 'access_points', 'x']),
                                 json_values).map(json.dumps)))
def test_wifi_scan_fuzz_only_message_error(data):
    try:
        scan = WifiScan.from_json(data)
    except MessageError:
        return
    assert all(math.isfinite(ap.rss_dbm) for ap in scan.access_points)


def test_wifi_scan_constructor_is_strict():
    with pytest.raises(MessageError):
        WifiScan(float('nan'), ())
    with pytest.raises(MessageError):
        WifiScan(1.0, ('not an access point',))
    assert WifiScan(2, [AccessPoint('a', '', 1, -50)]).access_points[0].rss_dbm == -50.0
    assert json.loads(WifiScan(1.0, ()).to_json())['version'] == SCHEMA_VERSION


@given(st.floats(-80, 80), st.floats(-179, 179), st.floats(-500, 500), st.floats(-500, 500))
def test_local_frame_round_trip(lat0, lon0, x, y):
    frame = LocalFrame(lat0, lon0)
    lat, lon = frame.to_wgs84(x, y)
    x2, y2 = frame.to_enu(lat, lon)
    assert abs(x2 - x) < 1e-6 and abs(y2 - y) < 1e-6
    assert LocalFrame.from_dict(frame.to_dict()) == frame


def test_local_frame_scale_and_floors():
    frame = LocalFrame(49.4612, 11.1116, 4.0)
    x, y = frame.to_enu(49.4612 + 1e-5, 11.1116 + 1e-5)
    assert abs(y - 1.112) < 0.01 and abs(x - 0.724) < 0.01  # metres per 1e-5 degree at 49.5 N
    assert frame.floor_to_z(-2) == -8.0
    np.testing.assert_array_equal(frame.z_to_floor([-8.1, 0.2, 3.9]), [-2, 0, 1])
    assert LocalFrame.from_dict({'lat0': 1, 'lon0': 2}).floor_height_m == 4.0


@given(st.floats(0, 1e6))
def test_stamps_round_trip_through_quantize(t):
    sec, nanosec = seconds_to_stamp(t)
    assert 0 <= nanosec < 1_000_000_000
    back = stamp_to_seconds(sec, nanosec)
    assert back == quantize_seconds(t)
    assert seconds_to_stamp(back) == (sec, nanosec)
    assert abs(back - t) <= 1e-9
