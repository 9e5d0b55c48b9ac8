"""Damaged and hostile MCAP files: the reader gives a McapFormatError naming the file, whether
the damage is in the summary or in the middle of the messages, and a schema name imports
nothing (issue 19: RecordLengthLimitExceeded, ZstdError, and `this/msg/X` printed the Zen of
Python)."""

from __future__ import annotations

import pytest
from corpus.badfiles import bad_mcaps, lying_bag_dir, walk_lines, write_log
from fuzz.hostile import both, damaged

from ipin_loc_nodes.bag.converter import convert
from ipin_loc_nodes.bag.format import McapFormatError, check_message_type
from ipin_loc_nodes.bag.player import PlayError, PlayOptions, check_options, message_class
from ipin_loc_nodes.bag.reader import iter_raw_messages, read_summary


@pytest.fixture(scope='module')
def good(tmp_path_factory):
    folder = tmp_path_factory.mktemp('mcap')
    convert(write_log(folder / 'walk.txt', walk_lines(seconds=20.0)), folder / 'walk.mcap')
    return folder / 'walk.mcap'


@pytest.fixture(scope='module')
def corpus(good, tmp_path_factory):
    return bad_mcaps(tmp_path_factory.mktemp('bad_mcaps'), good)


def read_everything(path) -> int:
    read_summary(path)
    return sum(1 for _ in iter_raw_messages(path))


def test_every_damaged_mcap_is_one_format_error(corpus, capfd):
    for name, path in corpus.items():
        with pytest.raises(McapFormatError) as err:
            read_everything(path)
        assert str(path) in str(err.value) and '\n' not in str(err.value), name
    out = capfd.readouterr()
    assert 'Beautiful is better than ugly' not in out.out + out.err  # nothing was imported


def test_a_foreign_schema_is_refused_by_name(corpus):
    with pytest.raises(McapFormatError, match='this/msg/X is not one ipin-loc plays'):
        read_summary(corpus['foreign_schema'])
    with pytest.raises(McapFormatError, match='invalid message type name'):
        read_summary(corpus['bad_type_name'])


def test_the_allow_list_decides_what_the_player_imports(capfd):
    assert message_class('sensor_msgs/msg/Imu').__name__ == 'Imu'
    assert check_message_type('tf2_msgs/TFMessage') == 'tf2_msgs/msg/TFMessage'
    for name in ('this/msg/X', 'os/msg/path', 'antigravity/msg/X', '../x/msg/Y', 'a/b/c/d'):
        with pytest.raises(PlayError):
            message_class(name)
    out = capfd.readouterr()
    assert 'Beautiful' not in out.out + out.err


def test_a_bag_directory_that_lies_is_refused(good, tmp_path):
    """Main played 0 of its messages and exited 0."""
    with pytest.raises(McapFormatError, match='metadata.yaml says 0 messages but its files '
                       'hold'):
        read_summary(lying_bag_dir(tmp_path / 'lying', good))


@pytest.mark.parametrize('field, value', [('clock_hz', 1e12), ('clock_hz', float('nan')),
                                          ('rate', float('nan')), ('rate', 0.0),
                                          ('start', float('inf')), ('duration', -1.0),
                                          ('wait_timeout', float('nan'))])
def test_player_options_no_replay_can_follow_are_refused(field, value):
    """Main: --clock-hz 1e12 divided by zero."""
    with pytest.raises(PlayError, match='must be'):
        check_options(PlayOptions(**{field: value}))


def _damaged_mcap_is_format_error(tmp_path_factory, data: bytes) -> None:
    path = tmp_path_factory.mktemp('fuzzed') / 'x.mcap'
    path.write_bytes(data)
    try:
        read_everything(path)
    except McapFormatError as exc:
        assert str(path) in str(exc)


def _fuzz(good, tmp_path_factory, which: int) -> None:
    both(lambda d: _damaged_mcap_is_format_error(tmp_path_factory, d),
         damaged(good.read_bytes()))[which]()


def test_fuzzed_mcaps_are_format_errors(good, tmp_path_factory):
    _fuzz(good, tmp_path_factory, 0)


@pytest.mark.fuzz
def test_fuzzed_mcaps_are_format_errors_long(good, tmp_path_factory):
    _fuzz(good, tmp_path_factory, 1)
