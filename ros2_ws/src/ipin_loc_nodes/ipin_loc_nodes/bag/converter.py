"""GetSensorData logfile -> rosbag2-style MCAP that `ipin-loc play` (or `ros2 bag play`) replays.

Topics: /imu (sensor_msgs/Imu, one per accelerometer sample), /magnetic_field (tesla),
/pressure (pascal), /wifi (std_msgs/String holding WifiScan JSON), /initialpose (first landmark)
and /ground_truth (every landmark, for evaluation), all in log-time order. Values come from
`core.sensor_streams`, the functions the batch path uses, so both paths see the same numbers.

The output is byte-identical on repeat: rosbags' CDR serializer zeroes padding, the MCAP options
are fixed and no wall-clock time is written. Memory stays flat in log length: the log is read
part by part (getsensordata.iter_parts), each part's messages are built by the ChunkConverter the
live source uses, and a small reorder heap writes them in the order of one merge by (time, topic
rank) of the whole log (a line cannot lie more than MAX_STAMP_JUMP_S behind the log's clock, so
that bounds what the heap holds). The pose topics are added at the first landmark, the metadata
record "ipin_loc" (datum, skipped lines) at the end. An accelerometer sample waits for the
gyroscope and AHRS samples after it: in a log without either sensor, they wait to the end.

Pure: no rclpy. argparse lives only in `main()` and `add_arguments()`.
"""

from __future__ import annotations

import argparse
import bisect
import heapq
import json
import math
import operator
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ipin_loc_msgs_py import pose_layout, topics
from ipin_loc_msgs_py.frame import LocalFrame
from ipin_loc_msgs_py.stamps import (
    MAX_STAMP_JUMP_S,
    quantize_seconds,
    seconds_to_ns,
    seconds_to_stamp,
    stamp_to_ns,
)

from ipin_loc_nodes.bag.format import qos_profile_dict, typestore_for
from ipin_loc_nodes.bag.writer import Ros2McapWriter
from ipin_loc_nodes.data.files import OutputError, atomic_output, check_outputs
from ipin_loc_nodes.data.getsensordata import (
    LineParser,
    LogfileError,
    LogSummary,
    SensorLog,
    iter_parts,
)
from ipin_loc_nodes.data.sensor_streams import imu_stream, mag_stream, pressure_stream

IMU_TYPE = 'sensor_msgs/msg/Imu'
MAG_TYPE = 'sensor_msgs/msg/MagneticField'
PRESSURE_TYPE = 'sensor_msgs/msg/FluidPressure'
STRING_TYPE = 'std_msgs/msg/String'
POSE_TYPE = 'geometry_msgs/msg/PoseWithCovarianceStamped'

# Topic, type, latched; the order also breaks ties between equal stamps (fixed, so repeatable).
TOPIC_ORDER = (
    (topics.INITIAL_POSE, POSE_TYPE, True),
    (topics.IMU, IMU_TYPE, False),
    (topics.MAGNETIC_FIELD, MAG_TYPE, False),
    (topics.PRESSURE, PRESSURE_TYPE, False),
    (topics.WIFI, STRING_TYPE, False),
    (topics.GROUND_TRUTH, POSE_TYPE, False),
)
METADATA_NAME = 'ipin_loc'
METADATA_VERSION = '1'
# Landmarks are surveyed points (sigma 0.5 m horizontally, 0.1 m in z); their heading is
# unknown (pose_layout.UNKNOWN_VAR).
LANDMARK_VAR_XY = 0.25
LANDMARK_VAR_Z = 0.01


class ConvertError(RuntimeError):
    """A logfile that cannot be converted, or bad converter options; names the file."""


@dataclass
class ConvertStats:
    log_path: str
    out_path: str
    datum: LocalFrame | None
    datum_source: str
    messages: dict[str, int] = field(default_factory=dict)
    skipped_lines: dict[str, int] = field(default_factory=dict)
    log_duration_s: float = 0.0
    seconds: float = 0.0

    @property
    def total_messages(self) -> int:
        return sum(self.messages.values())

    def summary(self) -> str:
        counts = ', '.join(f'{t} {n}' for t, n in self.messages.items())
        datum = (f'datum {self.datum.lat0:.7f},{self.datum.lon0:.7f} ({self.datum_source})'
                 if self.datum else 'no datum (log has no landmark): no pose topics')
        skipped = (', '.join(f'{r} {n}' for r, n in sorted(self.skipped_lines.items()))
                   or 'none')
        return (f'{self.log_path} -> {self.out_path}: {self.total_messages} messages over '
                f'{self.log_duration_s:.1f} s in {self.seconds:.2f} s\n  {counts}\n  {datum}; '
                f'skipped lines: {skipped}')


def _ns(t: float) -> tuple[int, int, int]:
    """(log time ns, sec, nanosec) of a sample stamped t."""
    sec, nanosec = seconds_to_stamp(t)
    return stamp_to_ns(sec, nanosec), sec, nanosec


class _Messages:
    """Per-topic generators of (log_time_ns, rank, topic, cdr bytes)."""

    def __init__(self, log: SensorLog, datum: LocalFrame | None):
        self.log = log
        self.datum = datum
        self.store = typestore_for(tuple(sorted({t for _, t, _ in TOPIC_ORDER})))
        self.rank = {topic: i for i, (topic, _, _) in enumerate(TOPIC_ORDER)}
        T = self.store.types
        self.Time, self.Header = T['builtin_interfaces/msg/Time'], T['std_msgs/msg/Header']
        self.Vector3 = T['geometry_msgs/msg/Vector3']
        self.Quaternion = T['geometry_msgs/msg/Quaternion']

    def _header(self, sec: int, nanosec: int, frame_id: str):
        return self.Header(stamp=self.Time(sec=sec, nanosec=nanosec), frame_id=frame_id)

    def imu(self) -> Iterator[tuple]:
        Imu = self.store.types[IMU_TYPE]
        stream = imu_stream(self.log)
        zeros = np.zeros(9)
        no_orientation = np.zeros(9)
        no_orientation[0] = -1.0  # REP-145: orientation not available
        rank = self.rank[topics.IMU]
        for i in range(len(stream.t)):
            ns, sec, nanosec = _ns(stream.t[i])
            q = stream.quat[i]
            has_q = bool(np.all(np.isfinite(q)))
            a, g = stream.accel[i], stream.gyro[i]
            msg = Imu(
                header=self._header(sec, nanosec, topics.PHONE_FRAME),
                orientation=self.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                            w=float(q[3])) if has_q
                else self.Quaternion(x=0.0, y=0.0, z=0.0, w=0.0),
                orientation_covariance=zeros if has_q else no_orientation,
                angular_velocity=self.Vector3(x=float(g[0]), y=float(g[1]), z=float(g[2])),
                angular_velocity_covariance=zeros,
                linear_acceleration=self.Vector3(x=float(a[0]), y=float(a[1]), z=float(a[2])),
                linear_acceleration_covariance=zeros,
            )
            yield ns, rank, topics.IMU, self.store.serialize_cdr(msg, IMU_TYPE)

    def mag(self) -> Iterator[tuple]:
        Mag = self.store.types[MAG_TYPE]
        stream = mag_stream(self.log)
        zeros = np.zeros(9)
        rank = self.rank[topics.MAGNETIC_FIELD]
        for i in range(len(stream.t)):
            ns, sec, nanosec = _ns(stream.t[i])
            f = stream.field_t[i]
            msg = Mag(header=self._header(sec, nanosec, topics.PHONE_FRAME),
                      magnetic_field=self.Vector3(x=float(f[0]), y=float(f[1]), z=float(f[2])),
                      magnetic_field_covariance=zeros)
            yield ns, rank, topics.MAGNETIC_FIELD, self.store.serialize_cdr(msg, MAG_TYPE)

    def pressure(self) -> Iterator[tuple]:
        Pressure = self.store.types[PRESSURE_TYPE]
        stream = pressure_stream(self.log)
        rank = self.rank[topics.PRESSURE]
        for i in range(len(stream.t)):
            ns, sec, nanosec = _ns(stream.t[i])
            msg = Pressure(header=self._header(sec, nanosec, topics.PHONE_FRAME),
                           fluid_pressure=float(stream.pascal[i]), variance=0.0)
            yield ns, rank, topics.PRESSURE, self.store.serialize_cdr(msg, PRESSURE_TYPE)

    def wifi(self) -> Iterator[tuple]:
        String = self.store.types[STRING_TYPE]
        rank = self.rank[topics.WIFI]
        for scan in self.log.wifi:
            ns, _, _ = _ns(scan.stamp)
            yield ns, rank, topics.WIFI, self.store.serialize_cdr(String(data=scan.to_json()),
                                                                  STRING_TYPE)

    def poses(self, topic: str, posi: np.ndarray, var_xy: float) -> Iterator[tuple]:
        T = self.store.types
        Pose, PoseCov = T['geometry_msgs/msg/Pose'], T['geometry_msgs/msg/PoseWithCovariance']
        Point, Stamped = T['geometry_msgs/msg/Point'], T[POSE_TYPE]
        cov = np.zeros(36)
        cov[[pose_layout.IX, pose_layout.IY]] = var_xy
        cov[pose_layout.IZ] = LANDMARK_VAR_Z
        cov[[pose_layout.IROLL, pose_layout.IPITCH, pose_layout.IYAW]] = pose_layout.UNKNOWN_VAR
        rank = self.rank[topic]
        x, y = self.datum.to_enu(posi[:, 2], posi[:, 3])
        z = self.datum.floor_to_z(posi[:, 4])
        for i in range(len(posi)):
            ns, sec, nanosec = _ns(posi[i, 0])
            msg = Stamped(
                header=self._header(sec, nanosec, topics.MAP_FRAME),
                pose=PoseCov(pose=Pose(position=Point(x=float(x[i]), y=float(y[i]),
                                                      z=float(z[i])),
                                       orientation=self.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                             covariance=cov))
            yield ns, rank, topic, self.store.serialize_cdr(msg, POSE_TYPE)

    def merged(self, initial: bool = True) -> Iterator[tuple]:
        """Every message, merged by (time, topic rank); `initial`: the first landmark of
        the log's POSI rows is the log's first (so it is also /initialpose)."""
        streams = [self.imu(), self.mag(), self.pressure(), self.wifi()]
        if self.datum is not None and len(self.log.posi):
            if initial:
                streams.append(self.poses(topics.INITIAL_POSE, self.log.posi[:1],
                                          LANDMARK_VAR_XY))
            streams.append(self.poses(topics.GROUND_TRUTH, self.log.posi, LANDMARK_VAR_XY))
        # Stable: equal keys come out in generator order within a stream, topic rank across.
        return heapq.merge(*streams, key=lambda m: (m[0], m[1]))


SENSOR_TOPICS = (topics.IMU, topics.MAGNETIC_FIELD, topics.PRESSURE, topics.WIFI)
SENSOR_TYPES = {topics.IMU: IMU_TYPE, topics.MAGNETIC_FIELD: MAG_TYPE,
                topics.PRESSURE: PRESSURE_TYPE, topics.WIFI: STRING_TYPE}


class ChunkConverter:
    """A live source's lines, chunk by chunk -> the sensor messages `convert` writes for the
    same lines, byte for byte (the same LineParser, streams and message building).

    A chunk's lines cover whole timestamps (an EvaalAPI chunk: T <= stamp < T + H), so a WiFi
    scan ends with its chunk. An Imu message needs the gyroscope sample at or after its stamp
    (interpolation) and the AHRS sample at or after it (nearest orientation): an accelerometer
    sample waits, in `held`, until both have come (at most one sample period), or the last
    chunk (`final`). `first_*` / `last_*` stamps of what went out tell what the windower can
    have done with it.
    """

    def __init__(self, name: str = '<live>', datum: LocalFrame | None = None) -> None:
        self.parser = LineParser(name)
        self._messages = _Messages(SensorLog(path=name), datum)
        self._acc = np.empty((0, 4))
        self._gyro = np.empty((0, 4))
        self._ahrs = np.empty((0, 7))
        self._landmarks = 0  # POSI rows converted (a datum given: into pose messages)
        self.first_stamp: dict[str, float] = {}
        self.last_stamp: dict[str, float] = {}
        self.counts: dict[str, int] = dict.fromkeys(SENSOR_TOPICS, 0)

    @property
    def datum(self) -> LocalFrame | None:
        return self._messages.datum

    @datum.setter
    def datum(self, frame: LocalFrame | None) -> None:
        self._messages.datum = frame

    @property
    def held(self) -> int:
        return len(self._acc)

    @property
    def first_held(self) -> float | None:
        """The stamp (s) of the first accelerometer sample held back, None: none."""
        return float(self._acc[0, 0]) if len(self._acc) else None

    def feed(self, lines, final: bool = False) -> list[tuple[int, str, bytes]]:
        """Lines of one chunk -> (log time ns, topic, CDR bytes) in stamp order."""
        for line in lines:
            self.parser.feed(line)
        if final:
            self.parser.flush()  # as at the end of a file
        self.parser.end_scan()
        return self.take(self.parser.drain(keep=False), final)

    def take(self, part: SensorLog, final: bool = False,
             track: bool = True) -> list[tuple[int, str, bytes]]:
        """What this converter's parser drained -> its messages (feed, or a file read part by
        part, whose scans need not end with the part). track=False: the stamps and counts of
        what went out are not kept (a file's conversion does not need them)."""
        acc = np.concatenate([self._acc, part.acce])
        self._gyro = np.concatenate([self._gyro, part.gyro])
        self._ahrs = np.concatenate([self._ahrs, part.ahrs])
        if final:
            n = len(acc)
        elif len(self._gyro) and len(self._ahrs):
            n = int(np.searchsorted(acc[:, 0], min(self._gyro[-1, 0], self._ahrs[-1, 0]),
                                    side='right'))
        else:
            n = 0
        self._acc = acc[n:]
        self._messages.log = SensorLog(path=part.path, acce=acc[:n], gyro=self._gyro,
                                       ahrs=self._ahrs, magn=part.magn, pres=part.pres,
                                       wifi=part.wifi, posi=part.posi)
        initial = self._landmarks == 0
        self._landmarks += len(part.posi)
        merged = self._messages.merged(initial=initial)
        out = [(ns, topic, data if not track else bytes(data)) for ns, _, topic, data in merged]
        for ns, topic, _ in out if track else ():
            self.first_stamp.setdefault(topic, ns * 1e-9)
            self.last_stamp[topic] = ns * 1e-9
            self.counts[topic] = self.counts.get(topic, 0) + 1
        # Keep what the held and future samples interpolate from: two rows before them.
        t_next = self._acc[0, 0] if len(self._acc) else (acc[-1, 0] if len(acc) else None)
        if t_next is not None:
            i = max(int(np.searchsorted(self._gyro[:, 0], t_next, side='right')) - 2, 0)
            j = max(int(np.searchsorted(self._ahrs[:, 0], t_next, side='left')) - 2, 0)
            self._gyro, self._ahrs = self._gyro[i:], self._ahrs[j:]
        return out

    def initial_pose(self, t: float, lat: float, lon: float, floor: int,
                     frame: LocalFrame) -> bytes:
        """The /initialpose message `convert` writes for a first landmark at t."""
        messages = _Messages(SensorLog(path=self.parser.log.path), frame)
        posi = np.array([[t, 0.0, lat, lon, float(floor), 0.0]])
        return bytes(next(messages.poses(topics.INITIAL_POSE, posi, LANDMARK_VAR_XY))[3])


def datum_from_model(model_dir: str | Path) -> LocalFrame:
    """The local frame a model was trained in: `frame` of MODEL_DIR/manifest.json."""
    manifest = Path(model_dir) / 'manifest.json'
    try:
        return LocalFrame.from_dict(json.loads(manifest.read_text())['frame'])
    except OSError as exc:
        raise ConvertError(f'{manifest}: cannot read model manifest: {exc.strerror}') from None
    except (ValueError, KeyError, TypeError, AttributeError, RecursionError) as exc:
        raise ConvertError(f'{manifest}: no valid "frame" in manifest '
                           f'({type(exc).__name__}: {str(exc)[:120]})') from None


def parse_datum(text: str) -> LocalFrame:
    """'LAT,LON' -> LocalFrame (default floor height)."""
    try:
        lat, lon = (float(v) for v in text.split(','))
    except ValueError:
        raise ConvertError(f'--datum must be LAT,LON in degrees, got {text!r}') from None
    if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
        raise ConvertError(f'--datum out of range: {text!r}')
    return LocalFrame(lat, lon)


def convert(log_path: str | Path, out_path: str | Path,
            datum: LocalFrame | None = None, datum_source: str = 'given') -> ConvertStats:
    """Convert one logfile, part by part (flat memory). Without a datum, the first landmark
    of the log is the datum.

    Raises LogfileError for an unusable log, ConvertError for an output that is the log. The
    file is written to a temporary name and renamed, so a failed conversion leaves no
    half-written MCAP behind (and an existing one untouched).
    """
    t0 = time.perf_counter()
    log_path, out_path = Path(log_path), Path(out_path)
    try:
        check_outputs([log_path], [out_path])
    except OutputError as exc:
        raise ConvertError(str(exc)) from None
    with atomic_output(out_path) as stream:
        writer = Ros2McapWriter(stream)
        for topic, msgtype in SENSOR_TYPES.items():
            writer.add_topic(topic, msgtype, [qos_profile_dict()])
        conversion = _FileConversion(log_path.name, writer, datum)
        for part in iter_parts(log_path, parser=conversion.converter.parser):
            conversion.add(part)
        conversion.finish()
        if datum is None and conversion.converter.datum is not None:
            datum, datum_source = conversion.converter.datum, 'first landmark of the log'
        elif datum is None:
            datum_source = 'none'
        skipped = conversion.converter.parser.skipped
        writer.add_metadata(METADATA_NAME, {
            'version': METADATA_VERSION,
            'source_log': log_path.name,
            'datum': json.dumps(datum.to_dict()) if datum else '',
            'datum_source': datum_source,
            'skipped_lines': json.dumps(dict(sorted(skipped.items()))),
        })
        writer.finish()
    counts = writer.message_counts
    return ConvertStats(log_path=str(log_path), out_path=str(out_path), datum=datum,
                        datum_source=datum_source,
                        messages={t: counts[t] for t, _, _ in TOPIC_ORDER if t in counts},
                        skipped_lines=dict(skipped),
                        log_duration_s=conversion.summary.duration,
                        seconds=time.perf_counter() - t0)


POSE_TOPICS = tuple((t, m) for t, m, _ in TOPIC_ORDER if t not in SENSOR_TYPES)


class _FileConversion:
    """The parts of one logfile -> the MCAP writer, in the order of one merge of the whole
    log by (time, topic rank): each part's messages wait until no later part can bring one
    before them."""

    def __init__(self, name: str, writer: Ros2McapWriter, datum: LocalFrame | None) -> None:
        self.converter = ChunkConverter(name, datum)
        self.writer = writer
        self.summary = LogSummary(name)
        self.rank = {topic: i for i, (topic, _, _) in enumerate(TOPIC_ORDER)}
        self._pending: list[tuple[int, int, str, bytes]] = []  # (ns, rank, topic, data)
        self._landmarks = False

    def add(self, part: SensorLog) -> None:
        """The next part, as the parser drained it (the frontier is the parser's now)."""
        if len(part.posi) and not self._landmarks:
            self._landmarks = True
            if self.converter.datum is None:  # the first landmark is the datum
                self.converter.datum = LocalFrame(float(part.posi[0, 2]),
                                                  float(part.posi[0, 3]))
            for topic, msgtype in POSE_TOPICS:
                self.writer.add_topic(topic, msgtype, [qos_profile_dict(
                    durability='transient_local' if topic == topics.INITIAL_POSE
                    else 'volatile')])
        self.summary.add(part)
        self._push(self.converter.take(part, track=False))
        self._write_before(self._frontier_ns())

    def finish(self) -> None:
        """After the last part: the accelerometer samples still held, then every message."""
        self._push(self.converter.take(SensorLog(path=self.summary.path), final=True,
                                       track=False))
        self._write_before(None)

    def _push(self, messages) -> None:
        """A part's messages (in (time, rank) order) beside those still waiting (in order):
        a stable sort of the two runs is their merge, same-topic ties in arrival order."""
        rank = self.rank
        self._pending += [(ns, rank[topic], topic, data) for ns, topic, data in messages]
        self._pending.sort(key=_TIME_RANK)

    def _frontier_ns(self) -> int | None:
        """No later part brings a message stamped before this (ns); None: not known yet."""
        parser = self.converter.parser
        if parser.clock is None:
            return None
        floor = parser.clock - MAX_STAMP_JUMP_S  # a line further behind is skipped
        wifi = parser.wifi_scan_open
        next_t = [max(t, floor) for t in (
            parser.last_stamp('ACCE'), parser.last_stamp('MAGN'), parser.last_stamp('PRES'),
            wifi if wifi is not None else parser.last_stamp('WIFI'), parser.last_stamp('POSI'))]
        held = self.converter.first_held  # parsed already: the floor does not bound it
        if held is not None:
            next_t.append(held)
        return seconds_to_ns(quantize_seconds(min(next_t)))

    def _write_before(self, frontier_ns: int | None) -> None:
        """Write the waiting messages stamped before frontier_ns (None: all)."""
        pending = self._pending
        cut = len(pending) if frontier_ns is None else bisect.bisect_left(
            pending, frontier_ns, key=operator.itemgetter(0))
        write = self.writer.write
        for ns, _, topic, data in pending[:cut]:
            write(topic, ns, data)
        del pending[:cut]


_TIME_RANK = operator.itemgetter(0, 1)


def convert_folder(log_dir: str | Path, out_dir: str | Path, datum: LocalFrame | None = None,
                   datum_source: str = 'given') -> list[ConvertStats]:
    """Every LOG_DIR/*.txt -> OUT_DIR/<stem>.mcap, in name order."""
    logs = sorted(Path(log_dir).glob('*.txt'))
    if not logs:
        raise ConvertError(f'{log_dir}: no .txt logfile in folder')
    outs = [Path(out_dir) / f'{log.stem}.mcap' for log in logs]
    try:
        check_outputs(logs, outs, owners=logs)  # before the first is written
    except OutputError as exc:
        raise ConvertError(str(exc)) from None
    return [convert(log, out, datum, datum_source) for log, out in zip(logs, outs)]


DATUM_HELP = ('local frame datum: without --datum or --model it is the first landmark (POSI) of '
              'each log; the datum used is stored in the MCAP metadata record "ipin_loc"')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('source', help='GetSensorData logfile (.txt) or a folder of them')
    parser.add_argument('output', help='output .mcap (or folder: one .mcap per .txt)')
    group = parser.add_mutually_exclusive_group()
    group.add_argument('--datum', metavar='LAT,LON', help=f'{DATUM_HELP}; this sets it')
    group.add_argument('--model', metavar='MODEL_DIR',
                       help='take the datum from MODEL_DIR/manifest.json (key "frame") so poses '
                       'are in the frame the model was trained in')


def run(args: argparse.Namespace) -> int:
    try:
        if args.datum:
            datum, source = parse_datum(args.datum), '--datum'
        elif args.model:
            datum, source = datum_from_model(args.model), f'model {args.model}'
        else:
            datum, source = None, ''
        src = Path(args.source)
        if src.is_dir():
            stats = convert_folder(src, args.output, datum, source)
        else:
            if Path(args.output).is_dir():
                raise ConvertError(f'{args.output} is a folder; give the output .mcap file')
            stats = [convert(src, args.output, datum, source)]
    except (ConvertError, LogfileError) as exc:
        print(f'ipin-loc convert: {exc}', file=sys.stderr)
        return 1
    except OSError as exc:  # the output cannot be written (a folder missing rights, disk full)
        print(f'ipin-loc convert: cannot write {exc.filename or args.output}: '
              f'{exc.strerror or exc}', file=sys.stderr)
        return 1
    for s in stats:
        print(s.summary())
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='logfile_to_mcap', description=__doc__.split('\n')[0],
                                     epilog=DATUM_HELP)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
