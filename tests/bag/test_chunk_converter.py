"""The EvaalAPI source's messages: a log fed chunk by chunk gives, byte for byte, the sensor
messages `convert` writes for it; bad lines are counted and skipped like the parser's."""

from __future__ import annotations

from collections import defaultdict

from ipin_loc_msgs_py import topics
from ipin_loc_msgs_py.frame import LocalFrame

from ipin_loc_nodes.bag.converter import SENSOR_TOPICS, ChunkConverter, convert
from ipin_loc_nodes.bag.reader import iter_raw_messages
from ipin_loc_nodes.data.getsensordata import parse_logfile
from ipin_loc_nodes.evaal.protocol import line_timestamp


def chunks_of(lines: list[str], horizon: float) -> list[list[str]]:
    """The lines as an EvaalAPI server cuts them: T <= stamp < T + horizon."""
    out, t_end = [[]], None
    for line in lines:
        t = line_timestamp(line)
        if t is not None:
            t_end = t + horizon if t_end is None else t_end
            while t >= t_end:
                out.append([])
                t_end += horizon
        out[-1].append(line)
    return out


def test_chunks_give_the_converters_messages_byte_for_byte(sim_logfile, tmp_path):
    mcap = tmp_path / 'log.mcap'
    convert(sim_logfile, mcap)
    want = defaultdict(list)
    for topic, ns, data in iter_raw_messages(mcap, topics=list(SENSOR_TOPICS)):
        want[topic].append((ns, bytes(data)))
    converter = ChunkConverter()
    got = defaultdict(list)
    pieces = chunks_of(sim_logfile.read_text().splitlines(), 0.5)
    held = []
    for i, piece in enumerate(pieces):
        for ns, topic, data in converter.feed(piece, final=i == len(pieces) - 1):
            got[topic].append((ns, data))
        held.append(converter.held)
    for topic in SENSOR_TOPICS:
        assert len(got[topic]) == len(want[topic]) > 0
        assert got[topic] == want[topic], topic
    assert max(held) <= 3  # an accelerometer sample waits for one gyro / AHRS sample at most
    # Causal within a chunk: nothing comes out before its lines have.
    assert converter.last_stamp[topics.IMU] == want[topics.IMU][-1][0] * 1e-9


def test_bad_and_non_ascii_lines_are_counted_and_skipped():
    converter = ChunkConverter()
    out = converter.feed(['ACCE;1.0;1;0.1;9.8;0.2;3', 'GYRO;1.0;1;0;0;0;3',
                          'AHRS;1.0;1;0;0;0;0;0;0;3', 'ACCE;x;1;0;0;0;3', 'ZZZZ;1;2',
                          'WIFI;1.1;2;caf\ufffd;AA:BB;2412;-70', 'MAGN;1.0;1;20;0;40',
                          'PRES;1.0;1;1013.2;3', '\ufffd\ufffd;;'])
    assert dict(converter.parser.skipped) == {'non-numeric field': 1, 'unknown tag': 2}
    assert {topic for _, topic, _ in out} == set(SENSOR_TOPICS)


def test_the_initial_pose_is_the_one_convert_writes(sim_logfile, tmp_path):
    log = parse_logfile(sim_logfile)
    frame = LocalFrame(float(log.posi[0, 2]) + 1e-4, float(log.posi[0, 3]))
    mcap = tmp_path / 'log.mcap'
    convert(sim_logfile, mcap, datum=frame)
    want = next(iter_raw_messages(mcap, topics=[topics.INITIAL_POSE]))[2]
    t, _, lat, lon, floor, _ = log.posi[0]
    got = ChunkConverter().initial_pose(float(t), float(lat), float(lon), int(floor), frame)
    assert got == bytes(want)
