"""The graph's JSON messages (WifiScan, StreamMark) under hostile text: MessageError or a valid
message, nothing else (issue 19: a 400-digit integer, a 5000-digit one or '[' * 100000 killed a
node)."""

from __future__ import annotations

import json

import pytest
from fuzz.hostile import both, deep, json_objects, json_texts, number_texts
from hypothesis import strategies as st

from ipin_loc_msgs_py import MessageError, WifiScan
from ipin_loc_msgs_py.stamps import is_log_time
from ipin_loc_msgs_py.stream_marks import StreamMark

ap_text = json_objects({'bssid': st.just('"aa:bb"'), 'ssid': st.just('""'),
                        'frequency_mhz': number_texts, 'rss_dbm': number_texts})
scan_text = json_objects({'version': st.sampled_from(['1', '2', 'true', '1.0']),
                          'stamp': number_texts,
                          'access_points': st.lists(ap_text, max_size=3).map(
                              lambda xs: '[' + ','.join(xs) + ']')})
mark_text = json_objects({'version': st.sampled_from(['1', '2']),
                          'counts': st.dictionaries(st.sampled_from(['/imu', '/wifi']),
                                                    number_texts, max_size=2).map(
                              lambda d: '{' + ','.join(f'"{k}":{v}' for k, v in d.items())
                              + '}'),
                          'next_ns': st.one_of(json_texts, st.just('{"/imu":null}'))})
hostile_text = st.one_of(json_texts, deep(), deep('{"a":', '}'), st.text(max_size=40),
                         st.binary(max_size=40))


def _scan_only_message_error(text) -> None:
    try:
        scan = WifiScan.from_json(text)
    except MessageError:
        return
    assert is_log_time(scan.stamp)
    assert WifiScan.from_json(scan.to_json()) == scan


def _mark_only_message_error(text) -> None:
    try:
        mark = StreamMark.from_json(text)
    except MessageError:
        return
    assert StreamMark.from_json(mark.to_json()) == mark


test_scan_fuzz, test_scan_fuzz_long = both(_scan_only_message_error,
                                           st.one_of(scan_text, hostile_text))
test_mark_fuzz, test_mark_fuzz_long = both(_mark_only_message_error,
                                           st.one_of(mark_text, hostile_text))


@pytest.mark.parametrize('stamp', ['9' * 400, '-' + '9' * 400, '9' * 5000, '1e12', '-1',
                                   '2147483648', '1e400'])
def test_scan_with_a_stamp_no_header_can_carry_is_a_message_error(stamp):
    with pytest.raises(MessageError):
        WifiScan.from_json(f'{{"version":1,"stamp":{stamp},"access_points":[]}}')


@pytest.mark.parametrize('field, value', [('rss_dbm', '9' * 400), ('rss_dbm', '9' * 5000),
                                          ('frequency_mhz', '9' * 400),
                                          ('frequency_mhz', str(2**31))])
def test_scan_with_a_huge_integer_is_a_message_error(field, value):
    ap = {'bssid': 'a', 'ssid': '', 'frequency_mhz': 2437, 'rss_dbm': -60}
    text = json.dumps({'version': 1, 'stamp': 1.0, 'access_points': [ap]})
    text = text.replace(f'"{field}": {ap[field]}', f'"{field}": {value}')
    with pytest.raises(MessageError):
        WifiScan.from_json(text)


@pytest.mark.parametrize('text', [
    '[' * 100_000, '{"version":1,"counts":' + '[' * 100_000,
    '{"version":1,"counts":{"/imu":' + '9' * 400 + '}}',
    '{"version":1,"counts":{"/imu":' + '9' * 5000 + '}}',
    '{"version":1,"counts":{},"next_ns":{"/imu":' + str(2**64) + '}}',
    '{"version":1,"counts":{}}' + ' ' * (2 * 1024 * 1024),
])
def test_mark_junk_is_a_message_error(text):
    with pytest.raises(MessageError):
        StreamMark.from_json(text)

