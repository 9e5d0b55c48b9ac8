"""Player: lossless and in order at --max across processes; pacing, ranges, errors, any bag."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from ipin_loc_nodes.bag.converter import convert
from ipin_loc_nodes.bag.player import PlayError, PlayOptions, play
from ipin_loc_nodes.bag.reader import iter_raw_messages, read_summary

HERE = Path(__file__).resolve().parents[1]  # tests/
IPIN_LOC = str(Path(sys.executable).with_name('ipin-loc'))
SUBSCRIBER = str(HERE / 'ros_count_subscriber.py')


def stop_process(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    """SIGINT, then SIGKILL if it does not exit (a process in a long callback may ignore it)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(grace_s)


@pytest.fixture(scope='module')
def bag(sim_logfile, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp('bag') / 'sim.mcap'
    convert(sim_logfile, out)
    return out


def test_max_speed_is_lossless_and_ordered_across_processes(bag, ros_env):
    summary = read_summary(bag)
    sub = subprocess.Popen([sys.executable, SUBSCRIBER, str(bag), '10'], env=ros_env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert sub.stdout.readline().strip() == 'READY', sub.stderr.read()
        player = subprocess.run(
            [IPIN_LOC, 'play', str(bag), '--max', '--wait-for-subscribers', *summary.topics,
             '--wait-timeout', '20'], env=ros_env, capture_output=True, text=True, timeout=120)
        assert player.returncode == 0, player.stderr
        out, err = sub.communicate(timeout=30)
    finally:
        stop_process(sub)
    result = json.loads(out.strip().splitlines()[-1])
    expected = {t: info.message_count for t, info in summary.topics.items()}
    assert result['counts'] == expected, err
    assert result['order_errors'] == []
    assert f'played {summary.message_count} messages' in player.stdout
    assert 'real-time factor' in player.stdout


def test_rate_paces_playback(bag, ros_env):
    options = PlayOptions(rate=20.0, duration=10.0, topics=('/pressure', '/wifi'))
    stats = play(bag, options)
    summary = read_summary(bag)
    start = summary.start_ns
    expected = sum(1 for _ in iter_raw_messages(bag, ['/pressure', '/wifi'], start,
                                                start + 10_000_000_000))
    assert stats.messages == expected
    assert set(stats.per_topic) == {'/pressure', '/wifi'}
    assert 0.45 < stats.wall_s < 2.0, stats.summary()  # 10 s of log at 20x = 0.5 s
    assert 15 < stats.real_time_factor < 22
    assert stats.clock_messages >= 150  # 20 Hz of log time over 10 s


def test_start_duration_topics_and_stop(bag, ros_env):
    summary = read_summary(bag)
    start = summary.start_ns + 30_000_000_000
    stats = play(bag, PlayOptions(max_speed=True, start=30.0, duration=5.0, topics=('/imu',),
                                  clock_hz=0))
    assert stats.clock_messages == 0
    assert stats.messages == sum(1 for _ in iter_raw_messages(bag, ['/imu'], start,
                                                              start + 5_000_000_000))
    stop = threading.Event()
    threading.Timer(0.3, stop.set).start()
    stats = play(bag, PlayOptions(rate=1.0), stop=stop)
    assert stats.interrupted and stats.messages < summary.message_count / 10


def test_errors_are_clear(bag, tmp_path, ros_env):
    with pytest.raises(PlayError, match='/nope'):
        play(bag, PlayOptions(topics=('/nope',)))
    t0 = time.monotonic()
    with pytest.raises(PlayError, match='no subscriber on /imu after 0.3 s'):
        play(bag, PlayOptions(wait_for_subscribers=('/imu',), wait_timeout=0.3))
    assert time.monotonic() - t0 < 5
    with pytest.raises(PlayError, match='not played'):
        play(bag, PlayOptions(topics=('/wifi',), wait_for_subscribers=('/imu',)))
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'not an mcap at all')
    rc = subprocess.run([IPIN_LOC, 'play', str(junk)], env=ros_env, capture_output=True,
                        text=True)
    assert rc.returncode == 1 and 'junk.mcap' in rc.stderr and 'not an MCAP' in rc.stderr


def test_plays_any_rosbag2_mcap_and_imports_no_project_code(tmp_path, ros_env):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    Int32 = store.types['std_msgs/msg/Int32']
    with Writer(tmp_path / 'other', version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection('/counter', Int32.__msgtype__, typestore=store)
        for k in range(20):
            writer.write(conn, 1_000_000_000 + k * 1_000_000,
                         store.serialize_cdr(Int32(data=k), Int32.__msgtype__))
    (mcap_file,) = (tmp_path / 'other').glob('*.mcap')
    stats = play(mcap_file, PlayOptions(max_speed=True))
    assert stats.per_topic == {'/counter': 20}

    code = ('import sys, ipin_loc_nodes.bag.player; '
            'print([m for m in sys.modules if m.startswith("ipin_loc_nodes.") and m not in '
            '("ipin_loc_nodes.bag", "ipin_loc_nodes.bag.player", "ipin_loc_nodes.bag.format", '
            '"ipin_loc_nodes.bag.reader")])')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         env={**os.environ, **ros_env})
    assert out.stdout.strip() == '[]', out.stderr


def test_plays_a_split_rosbag2_bag_directory_in_order(tmp_path, ros_env):
    """A bag directory of two .db3 files (a split bag, as `ros2 bag record --max-bag-size`
    writes it), read through rosbags: both files, in log-time order; `--qos live` too."""
    import yaml
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    Int32 = store.types['std_msgs/msg/Int32']
    for part, first in (('a', 0), ('b', 10)):
        with Writer(tmp_path / part, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
            conn = writer.add_connection('/counter', Int32.__msgtype__, typestore=store)
            for k in range(first, first + 10):
                writer.write(conn, 1_000_000_000 + k * 1_000_000,
                             store.serialize_cdr(Int32(data=k), Int32.__msgtype__))
    (b_file,) = (tmp_path / 'b').glob('*.db3')
    b_file.rename(tmp_path / 'a' / 'part_1.db3')
    meta_path = tmp_path / 'a' / 'metadata.yaml'
    meta = yaml.safe_load(meta_path.read_text())
    info = meta['rosbag2_bagfile_information']
    b_info = yaml.safe_load((tmp_path / 'b' / 'metadata.yaml').read_text())[
        'rosbag2_bagfile_information']
    info['relative_file_paths'].append('part_1.db3')
    info['files'].append({**b_info['files'][0], 'path': 'part_1.db3'})
    info['message_count'] = 20
    info['topics_with_message_count'][0]['message_count'] = 20
    info['duration']['nanoseconds'] = 19_000_000
    meta_path.write_text(yaml.safe_dump(meta))

    summary = read_summary(tmp_path / 'a')
    assert summary.topics['/counter'].message_count == 20
    assert summary.topics['/counter'].msgtype == 'std_msgs/msg/Int32'
    stamps = [t for _, t, _ in iter_raw_messages(tmp_path / 'a')]
    assert stamps == [1_000_000_000 + k * 1_000_000 for k in range(20)]
    values = [store.deserialize_cdr(d, Int32.__msgtype__).data
              for _, _, d in iter_raw_messages(tmp_path / 'a')]
    assert values == list(range(20))
    for mode in ('replay', 'live'):
        stats = play(tmp_path / 'a', PlayOptions(max_speed=True, qos=mode))
        assert stats.per_topic == {'/counter': 20} and not stats.unacked_topics
