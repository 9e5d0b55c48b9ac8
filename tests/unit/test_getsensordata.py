"""GetSensorData parser: every line counted, bad lines skipped by reason, clear errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from parse_checks import parsed_keeping_only_good_values

from ipin_loc_nodes.commands.info import format_info
from ipin_loc_nodes.data.getsensordata import (
    SENSOR_TAGS,
    LineParser,
    LogfileError,
    parse_logfile,
    parse_text,
)

IPIN_LOC = str(Path(sys.executable).with_name('ipin-loc'))

GOOD = """% LogFile created by the 'GetSensorData' App for Android.
% Date of creation: Wed Jun 14 12:55:22 GMT+02:00 2023
% Version 2.21 July 2021
% Manufacturer:            	samsung
% Model:                   	SM-G930F
% Android version Release: 	8.0.0
ACCE;0.0688;9609.0652;-2.10936;7.62098;5.78457;3
MAGN;0.0699;9609.0652;-10.70000;-26.50000;-4.80000;3
GYRO;0.0709;9609.0652;-0.21270;-0.60626;0.04498;3
AHRS;0.0721;9609.0652;47.979519;8.738847;-142.990005;0.19467300;-0.36234000;-0.85403001;3
PRES;0.0742;9609.0968;976.8699;3
ACCE;0.0757;9609.1052;-1.87951;7.75266;6.96016;3
GYRO;0.0767;9609.1252;-0.06426;-0.67284;0.12928;3
MAGN;0.0764;9609.1252;-10.90000;-26.50000;-4.70000;3
AHRS;0.0771;9609.1252;47.133327;5.670623;-142.041809;0.17274500;-0.36287299;-0.85927302;3
LIGH;0.0800;9609.13;120.0;3
WIFI;2.477;9611.5094;SSID2023_0006;20:23:00:00:00:12;2417;-76
WIFI;2.477;9611.5095;SSID;with;semicolons;20:23:00:00:01:03;5520;-81
WIFI;6.480;9615.5;SSID2023_0006;20:23:00:00:00:12;2417;-70
POSI;61.468;1;49.461221918752;11.111590101028;0;100
"""
DATA_LINES = sum(1 for line in GOOD.splitlines() if line and not line.startswith('%'))


def test_good_text_values_and_header():
    log = parse_text(GOOD, 'good.txt')
    assert (log.manufacturer, log.phone_model, log.android_version) == ('samsung', 'SM-G930F',
                                                                        '8.0.0')
    assert log.app_version.startswith('2.21')
    np.testing.assert_array_equal(log.acce[0], [0.0688, -2.10936, 7.62098, 5.78457])
    assert log.ahrs.shape == (2, 7) and log.pres.shape == (1, 2) and log.posi.shape == (1, 6)
    assert [len(s.access_points) for s in log.wifi] == [2, 1]
    assert log.wifi[0].access_points[1].ssid == 'SSID;with;semicolons'
    assert log.wifi[0].access_points[1].rss_dbm == -81.0
    assert log.other == {'LIGH': [['0.0800', '9609.13', '120.0', '3']]}
    assert sum(log.counts.values()) == DATA_LINES and not log.skipped
    assert log.missing_sensors == []


BAD_LINES = {
    'truncated line': ['ACCE;0.5;1;2', 'WIFI;3.0;1;ssid'],
    'non-numeric field': ['GYRO;0.5;9609;x;0.1;0.2;3', 'WIFI;7.0;1;s;aa:bb;24x;-60'],
    'non-finite field': ['MAGN;0.5;9609;nan;1;2;3', 'PRES;0.5;1;inf;3', 'WIFI;7.0;1;s;a;2437;nan',
                         'WIFI;7.0;1;s;a;inf;-60', 'WIFI;7.0;1;s;a;1e400;-60'],
    'unknown tag': ['FOO;1;2;3', 'acce;1;2;3;4;5'],
    'non-monotonic timestamp': ['ACCE;0.01;9609;1;2;3;3', 'WIFI;1.0;1;s;aa;2437;-50'],
    'empty BSSID': ['WIFI;8.0;1;s; ;2437;-50'],
}


def test_bad_lines_are_counted_by_reason_and_skipped():
    bad = [line for lines in BAD_LINES.values() for line in lines]
    text = GOOD + '\n'.join(bad) + '\n'
    log = parse_text(text, 'bad.txt')
    assert dict(log.skipped) == {reason: len(lines) for reason, lines in BAD_LINES.items()}
    assert sum(log.counts.values()) + sum(log.skipped.values()) == DATA_LINES + len(bad)
    line_no, line = log.first_skipped['truncated line']
    assert line == 'ACCE;0.5;1;2' and text.splitlines()[line_no - 1] == line
    # Nothing bad reached the arrays.
    assert len(log.acce) == 2 and np.all(np.isfinite(log.magn)) and len(log.pres) == 1
    assert all(np.all(np.diff(a[:, 0]) >= 0) for a in (log.acce, log.gyro, log.magn))


def test_missing_sensor_is_reported():
    text = '\n'.join(line for line in GOOD.splitlines() if not line.startswith('PRES'))
    log = parse_text(text)
    assert log.missing_sensors == ['PRES'] and log.pres.shape == (0, 2)
    assert '(missing)' in format_info(log).split('PRES')[1].splitlines()[0]


@pytest.mark.parametrize('text, match', [
    ('', 'empty logfile'),
    ('\n \n', 'empty logfile'),
    ('% only a header\n%\n', 'no usable sensor line'),
    ('% h\nFOO;1\nACCE;x;1;2;3;4;5\n', r'no usable sensor line \(first bad line 2'),
    ('POSI;1;1;49.4;11.1;0;100\nLIGH;1;1;5;3\n', 'no usable sensor line'),
])
def test_nothing_usable_raises_logfile_error_naming_file(text, match, tmp_path):
    path = tmp_path / 'x.txt'
    path.write_text(text)
    with pytest.raises(LogfileError, match=match) as err:
        parse_logfile(path)
    assert str(path) in str(err.value)


def test_missing_file_raises_logfile_error(tmp_path):
    with pytest.raises(LogfileError, match='nope.txt: cannot read'):
        parse_logfile(tmp_path / 'nope.txt')


def test_non_utf8_bytes_do_not_crash(tmp_path):
    path = tmp_path / 'latin.txt'
    path.write_bytes(GOOD.replace('SSID2023_0006', 'Caf\xe9').encode('latin-1'))
    assert parse_logfile(path).wifi[0].access_points[0].ssid == 'Caf\ufffd'


_GOOD_LINES = GOOD.splitlines()
mutations = st.sampled_from(['drop_char', 'insert', 'replace_field', 'truncate', 'swap'])
field_text = st.one_of(st.sampled_from(['inf', '-inf', 'nan', '1e400', '', ';', '%', '0x1']),
                       st.text(max_size=6))


@settings(max_examples=250, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(0, len(_GOOD_LINES) - 1), mutations,
                          st.integers(0, 200), field_text), max_size=12))
def test_fuzzed_lines_raise_nothing_but_logfile_error(edits):
    lines = list(_GOOD_LINES)
    for index, kind, pos, text in edits:
        line = lines[index]
        fields = line.split(';')
        if kind == 'drop_char' and line:
            line = line[:pos % len(line)] + line[pos % len(line) + 1:]
        elif kind == 'insert':
            cut = pos % (len(line) + 1)
            line = line[:cut] + text + line[cut:]
        elif kind == 'replace_field':
            fields[pos % len(fields)] = text
            line = ';'.join(fields)
        elif kind == 'truncate':
            line = line[:pos % (len(line) + 1)]
        elif kind == 'swap':
            lines[index], lines[pos % len(lines)] = lines[pos % len(lines)], line
            continue
        lines[index] = line
    parsed_keeping_only_good_values('\n'.join(lines))


def test_info_command_output(tmp_path):
    path = tmp_path / 'good.txt'
    path.write_text(GOOD + 'FOO;1;2\n')
    bad = tmp_path / 'empty.txt'
    bad.write_text('')
    rc = subprocess.run([IPIN_LOC, 'info', str(path), str(bad)], capture_output=True, text=True)
    assert rc.returncode == 1
    assert f'ipin-loc info: empty logfile: {bad}' in rc.stderr
    out = rc.stdout
    assert 'samsung SM-G930F (Android 8.0.0)' in out
    assert 'ACCE        2 samples' in out
    assert 'WIFI        2 scans    every  4.0 s, 2 access points, 1.5 per scan' in out
    assert 'landmarks:   1 POSI, floors [0]' in out
    assert "unknown tag: 1 (first at line 21: 'FOO;1;2')" in out
    assert 'other: LIGH 1' in out


def test_every_real_log_parses(real_logs_dir):
    logs = sorted(real_logs_dir.glob('*.txt'))
    assert len(logs) == 38
    for path in logs:
        log = parse_logfile(path)
        assert log.missing_sensors == [], path.name
        assert len(log.posi) >= 2 and 140 < log.duration < 310, path.name
        assert all(np.all(np.diff(a[:, 0]) >= 0) for a in (log.acce, log.gyro, log.magn))


def test_largest_real_log_parses_completely(real_logs_dir):
    """Its parse time is a benchmark row (benchmarks/run_benchmarks.py), not a test."""
    largest = max(real_logs_dir.glob('*.txt'), key=lambda p: p.stat().st_size)
    log = parse_logfile(largest)
    assert len(log.acce) > 10_000
    assert set(SENSOR_TAGS) <= set(log.counts)
    assert not log.skipped


def test_line_parser_drained_in_pieces_gives_the_whole_file(sim_logfile):
    """The live sources' path: the same lines fed to one LineParser and drained in pieces
    give, concatenated, what parse_logfile gives for the file."""
    whole = parse_logfile(sim_logfile)
    parser = LineParser('live')
    parts = []
    for i, line in enumerate(sim_logfile.read_text().splitlines()):
        parser.feed(line)
        if i % 997 == 996:
            parts.append(parser.drain(keep=False))
    parser.end_scan()  # the end of the input ends the last scan
    parts.append(parser.drain(keep=False))
    for tag in ('acce', 'gyro', 'magn', 'ahrs', 'pres', 'posi'):
        got = np.concatenate([getattr(p, tag) for p in parts])
        assert np.array_equal(got, getattr(whole, tag)), tag
    # A drain does not end the scan being read: it comes out whole with the next piece.
    assert [s for p in parts for s in p.wifi] == whole.wifi and len(whole.wifi) > 10
    assert parser.counts == whole.counts and parser.skipped == whole.skipped
