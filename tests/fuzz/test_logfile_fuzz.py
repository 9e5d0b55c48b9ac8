"""GetSensorData logs under hostile lines and damaged bytes: the parser counts every line,
keeps nothing it should not (non-finite values, stamps no header carries, stamps out of
order), splits lines at '\\n' only, and a damaged file is LogfileError or counted skips."""

from __future__ import annotations

import pytest
from corpus.badfiles import imu_lines, walk_lines
from fuzz.hostile import both, damaged, number_texts, separators
from hypothesis import strategies as st
from parse_checks import parsed_keeping_only_good_values

from ipin_loc_msgs_py.stamps import is_log_time

from ipin_loc_nodes.data.getsensordata import (
    SENSOR_TAGS,
    LogfileError,
    parse_logfile,
    parse_text,
    summarize_logfile,
)

BASE = imu_lines(50.0, 200) + ['WIFI;50.5;1;net;aa:bb;2437;-60', 'POSI;50.6;1;38.1;16.5;0;1']
TAGS = st.sampled_from([*SENSOR_TAGS, 'POSI', 'BLUE', 'FOO', '%', ''])
fields = st.lists(st.one_of(number_texts, st.text(max_size=6), separators), max_size=9)
hostile_line = st.tuples(TAGS, fields).map(lambda tf: ';'.join([tf[0], *tf[1]]))
edits = st.lists(st.tuples(st.integers(0, len(BASE)), hostile_line), max_size=12)


def _parser_keeps_only_good_values(edit_list) -> None:
    lines = list(BASE)
    for index, line in edit_list:
        lines.insert(index % (len(lines) + 1), line)
    log = parsed_keeping_only_good_values('\n'.join(lines))
    if log is None:
        return
    assert all(is_log_time(s.stamp) for s in log.wifi)
    if not any(_near_the_clock(line) for _, line in edit_list):
        assert len(log.acce) == 40  # hostile lines far from the clock cost only themselves


def _near_the_clock(line: str) -> bool:
    """An ACCE line stamped within MAX_STAMP_JUMP_S of the log (50-52 s): not a glitch the
    parser can tell, it may push the lines before it out of order."""
    fields = line.split(';')
    try:
        return fields[0] == 'ACCE' and abs(float(fields[1]) - 51.0) < 62.0
    except (IndexError, ValueError):
        return False


test_hostile_lines, test_hostile_lines_long = both(_parser_keeps_only_good_values, edits)


def _separator_keeps_its_line(sep, position) -> None:
    ssid = 'ab' + sep + 'cd'
    lines = list(BASE)
    lines.insert(position % len(lines), f'WIFI;{50.2:.4f};1;{ssid};11:22;2412;-70')
    log = parse_text('\n'.join(lines))
    assert log.counts['WIFI'] in (1, 2) and not log.skipped.get('truncated line')
    assert any(ap.ssid == ssid for scan in log.wifi for ap in scan.access_points) or \
        log.skipped['non-monotonic timestamp'] == 1


test_separators, test_separators_long = both(_separator_keeps_its_line, separators,
                                             st.integers(0, 300))


@pytest.fixture(scope='module')
def walk_bytes() -> bytes:
    return ('\n'.join(walk_lines(seconds=8.0)) + '\n').encode()


def _damaged_file_is_logfile_error_or_skips(tmp_path_factory, data: bytes) -> None:
    path = tmp_path_factory.mktemp('damaged') / 'log.txt'
    path.write_bytes(data)
    try:
        log = parse_logfile(path)
    except LogfileError as exc:
        assert str(path) in str(exc)
        return
    summary = summarize_logfile(path)  # the flat reader agrees with the whole-file one
    assert summary.counts == log.counts and summary.skipped == log.skipped
    assert summary.t_end == log.t_end


def test_damaged_files(walk_bytes, tmp_path_factory):
    both(lambda d: _damaged_file_is_logfile_error_or_skips(tmp_path_factory, d),
         damaged(walk_bytes))[0]()


@pytest.mark.fuzz
def test_damaged_files_long(walk_bytes, tmp_path_factory):
    both(lambda d: _damaged_file_is_logfile_error_or_skips(tmp_path_factory, d),
         damaged(walk_bytes))[1]()
