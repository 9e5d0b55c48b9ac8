"""Converter: MCAP read back by two independent readers, values equal to the logfile's."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from ipin_loc_msgs_py import WifiScan, topics
from ipin_loc_msgs_py.frame import LocalFrame
from ipin_loc_msgs_py.stamps import stamp_to_seconds

from ipin_loc_nodes.bag.converter import (
    TOPIC_ORDER,
    ConvertError,
    convert,
    convert_folder,
    datum_from_model,
    parse_datum,
)
from ipin_loc_nodes.bag.format import (
    DELIMITER,
    message_definition,
    msg_file_text,
    parse_qos_profiles,
    typestore_for,
)
from ipin_loc_nodes.bag.reader import read_summary
from ipin_loc_nodes.data.getsensordata import parse_logfile
from ipin_loc_nodes.data.sensor_streams import imu_stream, mag_stream, pressure_stream

REPO = Path(__file__).resolve().parents[2]
IPIN_LOC = str(Path(sys.executable).with_name('ipin-loc'))


@pytest.fixture(scope='module')
def converted(sim_logfile, tmp_path_factory):
    out = tmp_path_factory.mktemp('mcap') / 'sim.mcap'
    stats = convert(sim_logfile, out)
    return sim_logfile, out, stats


def _read_anyreader(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([path]) as reader:
        for conn, log_time, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            out.setdefault(conn.topic, []).append((log_time, msg))
    return out


def test_values_equal_the_logfile(converted):
    log_path, out, stats = converted
    log = parse_logfile(log_path)
    msgs = _read_anyreader(out)
    imu, mag, pres = imu_stream(log), mag_stream(log), pressure_stream(log)
    assert stats.messages == {topic: len(msgs[topic]) for topic in msgs}

    got = msgs[topics.IMU]
    assert len(got) == len(imu.t) == len(log.acce)
    t = np.array([stamp_to_seconds(m.header.stamp.sec, m.header.stamp.nanosec) for _, m in got])
    np.testing.assert_array_equal(t, imu.t)
    np.testing.assert_array_equal([[m.linear_acceleration.x, m.linear_acceleration.y,
                                    m.linear_acceleration.z] for _, m in got], imu.accel)
    np.testing.assert_array_equal([[m.angular_velocity.x, m.angular_velocity.y,
                                    m.angular_velocity.z] for _, m in got], imu.gyro)
    np.testing.assert_array_equal([[m.orientation.x, m.orientation.y, m.orientation.z,
                                    m.orientation.w] for _, m in got], imu.quat)
    assert {m.header.frame_id for _, m in got} == {topics.PHONE_FRAME}
    assert all(m.orientation_covariance[0] == 0.0 for _, m in got)

    got = msgs[topics.MAGNETIC_FIELD]
    np.testing.assert_array_equal([[m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z]
                                   for _, m in got], mag.field_t)
    assert abs(np.linalg.norm(mag.field_t, axis=1).mean() - 50e-6) < 30e-6  # tesla, not uT
    got = msgs[topics.PRESSURE]
    np.testing.assert_array_equal([m.fluid_pressure for _, m in got], pres.pascal)
    np.testing.assert_array_equal(
        [stamp_to_seconds(m.header.stamp.sec, m.header.stamp.nanosec) for _, m in got], pres.t)

    scans = [WifiScan.from_json(m.data) for _, m in msgs[topics.WIFI]]
    assert scans == log.wifi
    assert [lt for lt, _ in msgs[topics.WIFI]] == [round(s.stamp * 1e9) for s in log.wifi]

    frame = LocalFrame(float(log.posi[0, 2]), float(log.posi[0, 3]))
    gt = msgs[topics.GROUND_TRUTH]
    assert len(gt) == len(log.posi)
    x, y = frame.to_enu(log.posi[:, 2], log.posi[:, 3])
    np.testing.assert_array_equal([m.pose.pose.position.x for _, m in gt], x)
    np.testing.assert_array_equal([m.pose.pose.position.y for _, m in gt], y)
    np.testing.assert_array_equal([m.pose.pose.position.z for _, m in gt], log.posi[:, 4] * 4.0)
    (lt0, init), = msgs[topics.INITIAL_POSE]
    assert init.header.frame_id == topics.MAP_FRAME
    assert (init.pose.pose.position.x, init.pose.pose.position.y) == (0.0, 0.0)
    assert init.pose.pose.position.z == log.posi[0, 4] * 4.0
    assert lt0 == round(log.posi[0, 0] * 1e9)
    assert 0 < init.pose.covariance[0] < 1 and init.pose.covariance[7] == init.pose.covariance[0]


def test_mcap_reader_sees_rosbag2_layout(converted):
    _, out, _ = converted
    types = {topic: t for topic, t, _ in TOPIC_ORDER}
    store = typestore_for(tuple(sorted(set(types.values()))))
    last = (-1, -1)
    rank = {topic: i for i, (topic, _, _) in enumerate(TOPIC_ORDER)}
    with open(out, 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert {c.topic for c in summary.channels.values()} == set(types)
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert schema.name == types[channel.topic]
            assert schema.encoding == 'ros2msg'
            assert schema.data.decode() == message_definition(schema.name)
            assert channel.message_encoding == 'cdr'
            (qos,) = parse_qos_profiles(channel.metadata['offered_qos_profiles'])
            assert (qos['reliability'], qos['history']) == ('reliable', 'keep_all')
            latched = channel.topic == topics.INITIAL_POSE
            assert qos['durability'] == ('transient_local' if latched else 'volatile')
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert json.loads(meta['ipin_loc']['datum'])['lat0'] != 0
        assert meta['ipin_loc']['datum_source'] == 'first landmark of the log'
        for _, channel, message in reader.iter_messages(log_time_order=False):
            assert message.log_time == message.publish_time
            msg = store.deserialize_cdr(message.data, types[channel.topic])
            if hasattr(msg, 'header'):
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                assert stamp == message.log_time
            key = (message.log_time, rank[channel.topic])
            assert key >= last, 'file order must be log-time order, fixed topic order on ties'
            last = key


def test_schema_text_is_what_rosbag2_writes():
    text = message_definition('geometry_msgs/msg/PoseWithCovarianceStamped')
    blocks = text.split(f'\n{DELIMITER}\n')
    assert blocks[0] == msg_file_text('geometry_msgs/msg/PoseWithCovarianceStamped')
    # Depth first, dependencies sorted on each level (rosbag2 keeps them in a std::set), once.
    assert [b.split('\n', 1)[0] for b in blocks[1:]] == [
        'MSG: geometry_msgs/PoseWithCovariance', 'MSG: geometry_msgs/Pose',
        'MSG: geometry_msgs/Point', 'MSG: geometry_msgs/Quaternion', 'MSG: std_msgs/Header',
        'MSG: builtin_interfaces/Time']
    assert blocks[-1] == 'MSG: builtin_interfaces/Time\n' + msg_file_text(
        'builtin_interfaces/msg/Time')
    assert message_definition('std_msgs/msg/String') == msg_file_text('std_msgs/msg/String')


def test_byte_identical_on_repeat(converted, tmp_path):
    log_path, out, _ = converted
    again = tmp_path / 'sim.mcap'
    convert(log_path, again)
    assert again.read_bytes() == out.read_bytes()


def test_datum_options_and_metadata(sim_dir, tiny_bundle, tmp_path):
    sim_logfile = sim_dir / 'sim_test_01.txt'  # the building tiny_bundle was trained in
    frame = LocalFrame(35.95, 4.517, 3.5)
    fake = tmp_path / 'model'
    fake.mkdir()
    (fake / 'manifest.json').write_text(json.dumps({'frame': frame.to_dict()}))
    assert datum_from_model(fake) == frame
    frame = datum_from_model(tiny_bundle)
    out = tmp_path / 'model.mcap'
    rc = subprocess.run([IPIN_LOC, 'convert', str(sim_logfile), str(out), '--model',
                         str(tiny_bundle)], capture_output=True, text=True)
    assert rc.returncode == 0, rc.stderr
    summary = read_summary(out)
    assert LocalFrame.from_dict(json.loads(summary.metadata['ipin_loc']['datum'])) == frame
    log = parse_logfile(sim_logfile)
    (_, init), = _read_anyreader(out)[topics.INITIAL_POSE]
    x, y = frame.to_enu(log.posi[0, 2], log.posi[0, 3])
    assert (init.pose.pose.position.x, init.pose.pose.position.y) == (float(x), float(y))
    assert init.pose.pose.position.z == log.posi[0, 4] * frame.floor_height_m

    assert parse_datum('35.95,4.517') == LocalFrame(35.95, 4.517)
    for bad in ('35.95', 'a,b', '95,0', 'nan,1'):
        with pytest.raises(ConvertError):
            parse_datum(bad)
    with pytest.raises(ConvertError, match='manifest.json'):
        datum_from_model(tmp_path)


def test_convert_with_a_model_refuses_a_log_of_another_building(other_building_log,
                                                                tiny_bundle, tmp_path):
    out = tmp_path / 'elsewhere.mcap'
    rc = subprocess.run([IPIN_LOC, 'convert', str(other_building_log), str(out), '--model',
                         str(tiny_bundle)], capture_output=True, text=True)
    assert rc.returncode == 1 and not out.exists()
    assert rc.stderr.startswith('ipin-loc convert: initial pose') and 'another building' in \
        rc.stderr and rc.stderr.rstrip().endswith(str(other_building_log)), rc.stderr


def test_folder_conversion_and_tool_script(sim_logfile, tmp_path):
    logs = tmp_path / 'logs'
    logs.mkdir()
    text = sim_logfile.read_text()
    (logs / 'a.txt').write_text(text)
    (logs / 'b.txt').write_text(text)
    (logs / 'notes.md').write_text('not a log')
    stats = convert_folder(logs, tmp_path / 'out', datum=LocalFrame(35.95, 4.517))
    assert [Path(s.out_path).name for s in stats] == ['a.mcap', 'b.mcap']
    assert sorted(p.name for p in (tmp_path / 'out').iterdir()) == ['a.mcap', 'b.mcap']
    with pytest.raises(ConvertError, match='no .txt'):
        convert_folder(tmp_path / 'out', tmp_path / 'x')

    out = tmp_path / 'tool.mcap'
    rc = subprocess.run([sys.executable, str(REPO / 'tools' / 'logfile_to_mcap.py'),
                         str(logs / 'a.txt'), str(out), '--log-frame'], capture_output=True,
                        text=True, cwd=REPO)
    assert rc.returncode == 0, rc.stderr
    assert 'first landmark' in rc.stdout
    convert(logs / 'a.txt', tmp_path / 'direct.mcap')
    assert out.read_bytes() == (tmp_path / 'direct.mcap').read_bytes()


def _small_log(with_ahrs: bool, with_posi: bool) -> str:
    lines = ['% LogFile created by test']
    for k in range(50):
        t = 0.02 * k
        lines.append(f'ACCE;{t:.4f};{t:.4f};0.1;0.2;9.8;3')
        lines.append(f'GYRO;{t:.4f};{t:.4f};0.01;0.02;0.03;3')
        lines.append(f'MAGN;{t:.4f};{t:.4f};10.0;-20.0;-30.0;3')
        if with_ahrs:
            lines.append(f'AHRS;{t:.4f};{t:.4f};1;2;3;0.1;0.2;0.3;3')
    if with_posi:
        lines.append('POSI;0.5;1;49.46;11.11;-2;100')
    return '\n'.join(lines) + '\n'


def test_no_ahrs_no_landmarks(tmp_path):
    log = tmp_path / 'bare.txt'
    log.write_text(_small_log(with_ahrs=False, with_posi=False))
    stats = convert(log, tmp_path / 'bare.mcap')
    assert stats.datum is None and 'no datum' in stats.summary()
    msgs = _read_anyreader(tmp_path / 'bare.mcap')
    assert set(msgs) == {topics.IMU, topics.MAGNETIC_FIELD}
    assert all(m.orientation_covariance[0] == -1.0 for _, m in msgs[topics.IMU])

    log.write_text(_small_log(with_ahrs=True, with_posi=True))
    stats = convert(log, tmp_path / 'full.mcap')
    (_, init), = _read_anyreader(tmp_path / 'full.mcap')[topics.INITIAL_POSE]
    assert init.pose.pose.position.z == -8.0


def test_bad_input_clear_error(tmp_path):
    bad = tmp_path / 'bad.txt'
    bad.write_text('% header only\nFOO;1;2\n')
    rc = subprocess.run([IPIN_LOC, 'convert', str(bad), str(tmp_path / 'bad.mcap'),
                         '--log-frame'], capture_output=True, text=True)
    assert rc.returncode == 1
    assert 'bad.txt' in rc.stderr and 'no usable sensor line' in rc.stderr
    assert not list(tmp_path.glob('*.mcap*')), 'no half-written output'


def test_largest_real_log(real_logs_dir, tmp_path):
    largest = max(real_logs_dir.glob('*.txt'), key=lambda p: p.stat().st_size)
    stats = convert(largest, tmp_path / 'real.mcap')
    log = parse_logfile(largest)
    assert stats.messages[topics.IMU] == len(log.acce)
    assert stats.messages[topics.GROUND_TRUTH] == len(log.posi)
    assert read_summary(tmp_path / 'real.mcap').message_count == stats.total_messages
    assert stats.seconds < 10
