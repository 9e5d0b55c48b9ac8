"""GetSensorData logs an attacker or bad luck wrote (issue 19): a glitched stamp costs its own
line only, a stamp no header can carry is a counted skip, lines end at '\\n' only, a huge line
is skipped unread, memory stays flat for `info`, a log without motion sensors says so, and
outputs never overwrite inputs or leave half a file."""

from __future__ import annotations

import json
import tracemalloc

import numpy as np
import pytest
from corpus.badfiles import glitched, imu_lines, write_log

from ipin_loc_nodes.bag.converter import ConvertError, convert
from ipin_loc_nodes.bag.reader import iter_raw_messages, read_summary
from ipin_loc_nodes.data.estimates import Estimates, read_est_csv, write_est_csv
from ipin_loc_nodes.data.files import OutputError, atomic_directory, check_outputs
from ipin_loc_nodes.data.getsensordata import (
    MAX_LINE_CHARS,
    LogfileError,
    parse_logfile,
    parse_text,
    summarize_logfile,
)

SEPARATORS = ('\x0b', '\x0c', '\x1c', '\x1d', '\x1e', '\x85', '\u2028', '\u2029')


@pytest.mark.parametrize('stamp, reason', [('1e12', 'stamp out of range'),
                                           ('1e9', 'glitched timestamp')])
def test_one_stamp_far_ahead_costs_only_its_line(stamp, reason):
    """Issue 19: one `ACCE;1e12` line dropped 990 of the 1001 lines after it."""
    lines = imu_lines(100.0, 1001, tags=('ACCE',))
    lines.insert(500, f'ACCE;{stamp};1;0.1;0.2;9.8;3')
    log = parse_text('\n'.join(lines))
    assert len(log.acce) == 1001 and log.skipped == {reason: 1}
    assert log.duration < 11 and log.first_skipped[reason][0] == 501


@pytest.mark.parametrize('where', [0, 300, 1000])
def test_a_glitch_anywhere_costs_one_line(where):
    """First line, middle, last line; far ahead (1e9) or behind (0.5) of the clock at 500."""
    for bad in (1e9, 0.5):
        lines = imu_lines(500.0, 1001)
        lines.insert(where, glitched(lines[where], bad))
        log = parse_text('\n'.join(lines))
        assert sum(log.skipped.values()) == 1, (bad, where, log.skipped)
        assert sum(log.counts.values()) == 1001 and 500 <= log.t_start < log.t_end < 520


def test_a_real_jump_of_the_whole_log_is_kept():
    lines = imu_lines(100.0, 300) + imu_lines(400.0, 300)
    log = parse_text('\n'.join(lines))
    assert not log.skipped and sum(log.counts.values()) == 600 and log.t_end > 400


def test_stamps_no_header_can_carry_are_counted_skips(tmp_path):
    lines = imu_lines(10.0, 200)
    bad = ['ACCE;1e10;1;0;0;9.8;3', 'ACCE;-1;1;0;0;9.8;3', 'PRES;2147483648;1;1000;3',
           'WIFI;3e9;1;s;aa:bb;2437;-60', 'WIFI;12.0;1;s;aa:bb;1e300;-60']
    log_path = write_log(tmp_path / 'stamps.txt', lines[:100] + bad + lines[100:])
    log = parse_logfile(log_path)
    assert log.skipped == {'stamp out of range': 4, 'value out of range': 1}
    stats = convert(log_path, tmp_path / 'stamps.mcap')  # main: struct.error
    assert stats.skipped_lines == dict(log.skipped)
    assert all(0 < ns < 2**31 * 10**9 for _, ns, _ in iter_raw_messages(tmp_path / 'stamps.mcap'))


@pytest.mark.parametrize('sep', SEPARATORS)
def test_lines_end_at_newline_only(sep):
    lines = imu_lines(10.0, 20)
    lines[10:10] = [f'WIFI;10.2;1;caf{sep}e;aa:bb:cc;2437;-60', 'FOO;unknown']
    text = '\n'.join(lines) + '\r\n'
    log = parse_text(text)
    assert log.counts['WIFI'] == 1 and log.wifi[0].access_points[0].ssid == f'caf{sep}e'
    assert log.first_skipped['unknown tag'] == (12, 'FOO;unknown')  # line numbers unshifted


def test_a_huge_line_is_skipped_without_holding_it(tmp_path):
    lines = imu_lines(10.0, 200)
    path = tmp_path / 'blue.txt'
    with open(path, 'w') as f:
        f.write('\n'.join(lines[:100]) + '\n')
        f.write('BLUE;10.5;1;' + 'ab;' * 2_000_000 + '\n')  # 6 MB
        f.write('\n'.join(lines[100:]) + '\n')
    tracemalloc.start()
    log = parse_logfile(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert log.skipped == {'line too long': 1} and sum(log.counts.values()) == 200
    assert log.first_skipped['line too long'][0] == 101
    assert peak < 4e6, f'{peak / 1e6:.1f} MB to parse a log with a 6 MB line'  # main: 66 MB
    text = lines[0] + '\nBLUE;1;' + 'x' * MAX_LINE_CHARS
    assert parse_text(text).skipped == {'line too long': 1}


def test_summary_memory_is_flat_in_log_length(tmp_path):
    """`info` reads through summarize_logfile: 4x the log, not 4x the memory."""
    peaks = []
    for n in (40_000, 160_000):
        path = write_log(tmp_path / f'{n}.txt', imu_lines(10.0, n))
        tracemalloc.start()
        summary = summarize_logfile(path)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        assert summary.samples['ACCE'] == n // 5
    assert peaks[1] < 1.3 * peaks[0], peaks


def test_a_log_without_motion_sensors_says_what_is_missing(tmp_path):
    text = 'POSI;1.0;1;49.4;11.1;0;100\nWIFI;2.0;1;s;aa:bb;2437;-60\nPOSI;9.0;2;49.4;11.1;0;100\n'
    log = parse_text(text, 'posi_wifi.txt')  # info and convert take it
    with pytest.raises(LogfileError, match='posi_wifi.txt: no ACCE and no MAGN line.*missing '
                       'sensors: ACCE, GYRO, MAGN, AHRS, PRES'):
        log.require_motion_sensors()
    summary = summarize_logfile(write_log(tmp_path / 'pw.txt', text.splitlines()))
    with pytest.raises(LogfileError, match='no ACCE and no MAGN'):
        summary.require_motion_sensors()


def test_unusable_files_are_one_logfile_error(tmp_path):
    (tmp_path / 'dir.txt').mkdir()
    (tmp_path / 'binary.txt').write_bytes(bytes(range(256)) * 64)
    (tmp_path / 'utf16.txt').write_text('ACCE;1;1;0;0;9.8;3\n', encoding='utf-16')
    for name in ('dir.txt', 'binary.txt', 'utf16.txt', 'missing.txt'):
        with pytest.raises(LogfileError, match=name):
            parse_logfile(tmp_path / name)
        with pytest.raises(LogfileError, match=name):
            summarize_logfile(tmp_path / name)


# ----------------------------------------------------------------------------- outputs


def test_convert_refuses_to_overwrite_its_input(tmp_path):
    log = write_log(tmp_path / 'same.txt', imu_lines(10.0, 100))
    before = log.read_bytes()
    with pytest.raises(ConvertError, match='is the input'):
        convert(log, log)
    assert log.read_bytes() == before


def test_check_outputs_names_the_clash(tmp_path):
    a, b = tmp_path / 'a' / 'x.txt', tmp_path / 'b' / 'x.txt'
    with pytest.raises(OutputError, match='is the input'):
        check_outputs([a], [tmp_path / 'a' / '..' / 'a' / 'x.txt'])
    with pytest.raises(OutputError, match='a/x.txt and .*b/x.txt would both be written to'):
        check_outputs([a, b], [tmp_path / 'x.csv', tmp_path / 'x.csv'], owners=[a, b])
    with pytest.raises(OutputError, match='is a folder'):
        check_outputs([a], [tmp_path])
    check_outputs([a, b], [tmp_path / 'a.csv', tmp_path / 'b.csv'])


def test_est_csv_is_replaced_whole_or_not_at_all(tmp_path, monkeypatch):
    out = tmp_path / 'EST.csv'
    est = Estimates(*(np.arange(3.0) + 1 for _ in range(4)), np.zeros(3, int),
                    np.full(3, 49.0), np.full(3, 11.0))
    write_est_csv(out, est)
    before = out.read_bytes()
    bad = Estimates(est.t, est.x, est.y, est.z, est.floor, est.lat, est.lon)

    class Boom(Exception):
        pass

    def fail(v):
        raise Boom
    monkeypatch.setattr('ipin_loc_nodes.data.estimates._fmt', fail)
    with pytest.raises(Boom):
        write_est_csv(out, bad)
    assert out.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ['EST.csv']
    monkeypatch.undo()
    assert len(read_est_csv(out)) == 3


def test_a_failed_convert_leaves_the_old_mcap(tmp_path):
    good = write_log(tmp_path / 'good.txt', imu_lines(10.0, 500))
    out = tmp_path / 'out.mcap'
    convert(good, out)
    before = out.read_bytes()
    with pytest.raises(LogfileError):
        convert(write_log(tmp_path / 'bad.txt', ['FOO;1']), out)
    assert out.read_bytes() == before and read_summary(out).message_count > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ['bad.txt', 'good.txt', 'out.mcap']


def test_atomic_directory_swaps_or_keeps_the_old_one(tmp_path):
    out = tmp_path / 'bundle'
    with atomic_directory(out) as new:
        (new / 'manifest.json').write_text(json.dumps({'v': 1}))
    with pytest.raises(RuntimeError):
        with atomic_directory(out) as new:
            (new / 'manifest.json').write_text(json.dumps({'v': 2}))
            raise RuntimeError('training interrupted')
    assert json.loads((out / 'manifest.json').read_text()) == {'v': 1}
    with atomic_directory(out) as new:
        (new / 'other.json').write_text('{}')
    assert [p.name for p in out.iterdir()] == ['other.json']  # nothing old left beside it
    assert sorted(p.name for p in tmp_path.iterdir()) == ['bundle']


def test_an_interrupted_save_bundle_leaves_the_old_bundle(tmp_path, monkeypatch):
    import torch

    from ipin_loc_nodes.data import model_bundle
    from ipin_loc_nodes.data.model_bundle import Component, load_bundle, save_bundle

    manifest = {'frame': {'lat0': 49.0, 'lon0': 11.0}}
    old = {'knn': Component({'w': torch.zeros(2)}, {'v': 1}, arrays=True)}
    out = save_bundle(tmp_path / 'model', manifest, old)
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def fail(*args, **kwargs):
        raise KeyboardInterrupt  # Ctrl-C in the middle of `ipin-loc train`
    monkeypatch.setattr(model_bundle.np, 'savez', fail)
    with pytest.raises(KeyboardInterrupt):
        save_bundle(out, manifest, {'knn': Component({'w': torch.ones(3)}, {'v': 2},
                                                     arrays=True)})
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # main: new .pt, old rest
    assert load_bundle(out).component('knn').meta == {'v': 1}
    assert [p.name for p in tmp_path.iterdir()] == ['model']
