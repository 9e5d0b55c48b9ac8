"""Reader for GetSensorData logfiles (the Android app of the IPIN competitions).

Every line is counted: accepted lines by tag, rejected lines by reason, so nothing is lost
silently. AppTimestamp (field 2) is the common clock of all sensors.

Hostile or broken files cost nothing but their bad lines: a file is read line by line (lines
end at '\n' or '\r\n' only, never at the other separators of str.splitlines, which an SSID
may hold), a line longer than MAX_LINE_CHARS is skipped unread, a stamp that no message header
can carry is skipped, and one glitched stamp (far ahead of or behind the log's clock) is
dropped without taking the good lines after it (stamps.StampGuard). Memory stays flat for
`summarize_logfile` and for `iter_parts` (what `info` and `convert` use); `parse_logfile`
returns the whole log as arrays.
"""

from __future__ import annotations

import copy
import math
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np

from ipin_loc_msgs_py.stamps import MAX_STAMP_JUMP_S, StampGuard, is_log_time
from ipin_loc_msgs_py.wifi_scan import FREQUENCY_LIMIT_MHZ, AccessPoint, WifiScan

# Tags the pipeline uses, with the number of numeric fields after the tag that it reads.
# ACCE/GYRO/MAGN: AppTs, SensorTs, x, y, z ; AHRS: AppTs, SensorTs, pitch, roll, yaw, q2, q3, q4
# PRES: AppTs, SensorTs, mbar ; POSI: Ts, counter, lat, lon, floor, building
NUMERIC_TAGS = {'ACCE': 5, 'GYRO': 5, 'MAGN': 5, 'AHRS': 8, 'PRES': 3, 'POSI': 6}
# Tags of the format header that the pipeline does not use: kept as raw fields.
OTHER_TAGS = frozenset(
    {'LIGH', 'PROX', 'HUMI', 'TEMP', 'GNSS', 'BLUE', 'BLE4', 'SOUN', 'RFID', 'IMUX', 'IMUL',
     'IMUI', 'GAME', 'RVEC', 'MAGU', 'GYRU', 'ACCU'}
)
SENSOR_TAGS = ('ACCE', 'GYRO', 'MAGN', 'AHRS', 'PRES', 'WIFI')
# What the PDR needs: without these a log gives no window, hence no estimate.
MOTION_TAGS = ('ACCE', 'MAGN')
# The longest line read: real lines have a few hundred characters; a BLUE line of megabytes
# is skipped ('line too long') without being held.
MAX_LINE_CHARS = 64 * 1024
# Lines parsed between two drains of the whole-file parser: its rows become arrays (~8 bytes
# a value, not a Python float in a list).
DRAIN_EVERY = 20_000
PART_LINES = 4096  # lines per part of the flat readers (iter_parts): ~1 MB in Python lists


class LogfileError(ValueError):
    """A logfile with nothing usable in it; the message names the file (and line)."""


@dataclass
class _LogBase:
    """What SensorLog and LogSummary share: the file and its header, and what they derive
    alike from `counts` and `stamps_of`."""

    path: str
    manufacturer: str = ''
    phone_model: str = ''
    android_version: str = ''
    app_version: str = ''
    created: str = ''

    @property
    def missing_sensors(self) -> list[str]:
        return [tag for tag in SENSOR_TAGS if self.counts[tag] == 0]

    def require_motion_sensors(self) -> None:
        """LogfileError (naming what is missing) for a log the PDR can make nothing of."""
        require_motion_sensors(self.path, self.counts, self.missing_sensors)

    @property
    def t_start(self) -> float:
        starts = [s[0] for tag in ('ACCE', 'GYRO', 'MAGN') if (s := self.stamps_of(tag))]
        return float(min(starts)) if starts else 0.0

    @property
    def t_end(self) -> float:
        ends = [s[1] for tag in ('ACCE', 'GYRO', 'MAGN', 'PRES', 'WIFI')
                if (s := self.stamps_of(tag))]
        return float(max(ends)) if ends else 0.0

    @property
    def duration(self) -> float:
        return self.t_end - self.t_start


_ARRAYS = {'ACCE': 'acce', 'GYRO': 'gyro', 'MAGN': 'magn', 'AHRS': 'ahrs', 'PRES': 'pres'}


@dataclass
class SensorLog(_LogBase):
    """One parsed logfile. Arrays are float64 with the AppTimestamp (s) in column 0.

    acce, gyro, magn: (N, 4) t, x, y, z in m/s^2, rad/s, uT.
    ahrs: (N, 7) t, pitch, roll, yaw (deg), q2, q3, q4 (rotation-vector quaternion x, y, z).
    pres: (N, 2) t, mbar.   posi: (N, 6) t, counter, lat, lon, floor, building.
    """

    acce: np.ndarray = field(default_factory=lambda: np.empty((0, 4)))
    gyro: np.ndarray = field(default_factory=lambda: np.empty((0, 4)))
    magn: np.ndarray = field(default_factory=lambda: np.empty((0, 4)))
    ahrs: np.ndarray = field(default_factory=lambda: np.empty((0, 7)))
    pres: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    posi: np.ndarray = field(default_factory=lambda: np.empty((0, 6)))
    wifi: list[WifiScan] = field(default_factory=list)
    other: dict[str, list[list[str]]] = field(default_factory=dict)
    counts: Counter = field(default_factory=Counter)
    skipped: Counter = field(default_factory=Counter)
    first_skipped: dict[str, tuple[int, str]] = field(default_factory=dict)

    def stamps_of(self, tag: str) -> tuple[float, float] | None:
        """(first, last) stamp of a sensor tag's samples (WIFI: its scans); None: none."""
        if tag == 'WIFI':
            return (self.wifi[0].stamp, self.wifi[-1].stamp) if self.wifi else None
        arr = getattr(self, _ARRAYS[tag])
        return (float(arr[0, 0]), float(arr[-1, 0])) if len(arr) else None

    def without_landmarks(self) -> SensorLog:
        """The run-time input of the protocol: every POSI but the first removed."""
        out = copy.copy(self)
        out.posi = self.posi[:1].copy()
        return out


_HEADER_KEYS = {
    'Manufacturer:': 'manufacturer',
    'Model:': 'phone_model',
    'Android version Release:': 'android_version',
    'Version': 'app_version',
    'Date of creation:': 'created',
}


def _header(log: SensorLog, line: str) -> None:
    body = line.lstrip('%').strip()
    for key, attr in _HEADER_KEYS.items():
        if body.startswith(key) and not getattr(log, attr):
            value = body[len(key):].strip()
            if attr == 'app_version' and not value[:1].isdigit():
                return
            setattr(log, attr, value)
            return


def _skip(log: SensorLog, reason: str, line_no: int, line: str) -> None:
    log.skipped[reason] += 1
    log.first_skipped.setdefault(reason, (line_no, line[:120]))


def require_motion_sensors(name: str, counts: Counter, missing: list[str]) -> None:
    """LogfileError when a log lacks what every estimate needs (MOTION_TAGS)."""
    lacking = [tag for tag in MOTION_TAGS if counts[tag] == 0]
    if lacking:
        raise LogfileError(f'{name}: no {" and no ".join(lacking)} line: nothing to localize '
                           f'from (missing sensors: {", ".join(missing)}; the PDR needs the '
                           'accelerometer and the magnetometer)')


class LineTooLong(str):
    """The first MAX_LINE_CHARS characters of a line that was longer (the rest unread)."""


def iter_lines(stream: BinaryIO, block_size: int = 1 << 18) -> Iterator[str]:
    """The lines of a binary stream, split at b'\n' only (a '\r' before it is stripped by
    the parser), decoded as UTF-8 with bad bytes replaced, read a block at a time; a line
    over MAX_LINE_CHARS comes as a LineTooLong of its beginning, and a line longer than a
    block is skipped to its end without being held."""
    pending = b''
    skipping: LineTooLong | None = None  # the head of a long line whose rest is skipped
    while block := stream.read(block_size):
        if skipping is not None:
            cut = block.find(b'\n')
            if cut < 0:
                continue
            yield skipping
            skipping, block = None, block[cut + 1:]
        data = pending + block
        cut = data.rfind(b'\n')
        if cut < 0:
            pending = data
        else:
            pending = data[cut + 1:]
            for line in data[:cut].decode('utf-8', errors='replace').split('\n'):
                yield line if len(line) <= MAX_LINE_CHARS else LineTooLong(line[:MAX_LINE_CHARS])
        if len(pending) > MAX_LINE_CHARS:
            skipping = LineTooLong(pending[:MAX_LINE_CHARS].decode('utf-8', errors='replace'))
            pending = b''
    if skipping is not None:
        yield skipping
    elif pending:
        line = pending.decode('utf-8', errors='replace')
        yield line if len(line) <= MAX_LINE_CHARS else LineTooLong(line[:MAX_LINE_CHARS])


def split_lines(text: str) -> list[str]:
    """Lines of a text, split at '\n' only (not at str.splitlines' other separators); a
    final newline gives no empty last line."""
    lines = text.split('\n')
    if lines and lines[-1] == '':
        lines.pop()
    return lines


def _open_log(path: Path) -> BinaryIO:
    try:
        return open(path, 'rb')
    except OSError as exc:
        raise LogfileError(f'{path}: cannot read logfile: {exc.strerror}') from None


def _read_lines(path: Path, stream: BinaryIO) -> Iterator[str]:
    try:
        yield from iter_lines(stream)
    except OSError as exc:  # a file that cannot be read to its end (EIO, a directory)
        raise LogfileError(f'{path}: cannot read logfile: {exc.strerror}') from None


def parse_logfile(path: str | Path) -> SensorLog:
    """Parse a GetSensorData logfile; bad lines are counted by reason and skipped.

    Raises LogfileError (naming the file) when the file is missing, empty or has no sensor data.
    """
    path = Path(path)
    parser = LineParser(str(path))
    with _open_log(path) as stream:
        for raw in _read_lines(path, stream):
            parser.feed(raw)
            if parser.line_no % DRAIN_EVERY == 0:
                parser.drain()
    return parser.finish()


def iter_parts(path: str | Path, lines_per_part: int = PART_LINES,
               parser: LineParser | None = None) -> Iterator[SensorLog]:
    """A logfile as consecutive SensorLogs of what each `lines_per_part` lines completed
    (LineParser.drain(keep=False)): memory flat in log length. WiFi scans are whole (a scan
    split over two parts comes in the later one); the last part is the rest, after finish()'s
    checks (LogfileError for a log without sensor lines)."""
    path = Path(path)
    parser = parser or LineParser(str(path))
    with _open_log(path) as stream:
        for raw in _read_lines(path, stream):
            parser.feed(raw)
            if parser.line_no % lines_per_part == 0:
                yield parser.drain(keep=False)
    parser.flush()
    parser.end_scan()
    last = parser.drain(keep=False)
    parser.check_usable()
    yield last


def summarize_logfile(path: str | Path) -> LogSummary:
    """What `info` reports (and the runner needs) of a logfile, read with flat memory."""
    summary = LogSummary(str(path))
    for part in iter_parts(path):
        summary.add(part)
    return summary


def parse_text(text: str, name: str = '<text>') -> SensorLog:
    """Parse a whole logfile's text (LineParser over every line, then finish())."""
    parser = LineParser(name)
    for raw in split_lines(text):
        parser.feed(raw if len(raw) <= MAX_LINE_CHARS else LineTooLong(raw[:MAX_LINE_CHARS]))
    return parser.finish()


_WIDTHS = {'ACCE': 4, 'GYRO': 4, 'MAGN': 4, 'AHRS': 7, 'PRES': 2, 'POSI': 6}


class LineParser:
    """Incremental GetSensorData parser: one line at a time, the one code path of both the
    whole-file parser (`parse_text`) and live sources (the EvaalAPI client).

    `feed(line)` counts the line by tag or skips it by reason; `drain()` hands over what was
    accepted since the last drain as a SensorLog (arrays, completed WiFi scans; `end_scan`
    first closes the scan being read); `finish()` returns everything as one SensorLog. A
    line's numeric timestamps must not decrease per tag, lie within MAX_STAMP_JUMP_S of the
    log's clock (a line far ahead waits for the next one: StampGuard) and fit a stamp; the
    state (header, counts, the last stamp of each tag) lives across drains.
    """

    def __init__(self, name: str = '<text>') -> None:
        self.log = SensorLog(path=name)
        self.line_no = 0
        self._rows: dict[str, list[list[float]]] = {tag: [] for tag in NUMERIC_TAGS}
        self._wifi: list[WifiScan] = []
        self._other: dict[str, list[list[str]]] = {}
        self._all: list[SensorLog] = []
        self._last_t = dict.fromkeys((*NUMERIC_TAGS, 'WIFI'), -math.inf)
        self._wifi_t: float | None = None
        self._wifi_aps: list[AccessPoint] = []
        self._guard = StampGuard(MAX_STAMP_JUMP_S, hold_first=True)
        self._empty = True  # no non-blank line yet

    @property
    def clock(self) -> float | None:
        """The log's clock: the largest stamp accepted so far (None before the first)."""
        return self._guard.last

    def last_stamp(self, tag: str) -> float:
        """The stamp of the last accepted line of `tag` (-inf: none yet)."""
        return self._last_t[tag]

    @property
    def wifi_scan_open(self) -> float | None:
        """The stamp of the scan being read (not yet in a drained part)."""
        return self._wifi_t

    @property
    def counts(self) -> Counter:
        return self.log.counts

    @property
    def skipped(self) -> Counter:
        return self.log.skipped

    def _skip(self, reason: str, line: str, line_no: int | None = None) -> None:
        _skip(self.log, reason, self.line_no if line_no is None else line_no, line)

    def end_scan(self) -> None:
        """Close the WiFi scan being read (its lines share one stamp): a live source calls
        it at the end of a chunk, whose lines cover whole stamps."""
        if self._wifi_t is not None:
            self._wifi.append(WifiScan(stamp=self._wifi_t, access_points=tuple(self._wifi_aps)))
        self._wifi_t, self._wifi_aps = None, []

    def feed(self, raw: str) -> None:
        """One line (without or with its newline)."""
        self.line_no += 1
        if isinstance(raw, LineTooLong):
            self._empty = False
            return self._skip('line too long', raw)
        line = raw.strip()
        if not line:
            return
        self._empty = False
        if line[0] == '%':
            _header(self.log, line)
            return
        fields = line.split(';')
        if fields[-1] == '':
            fields.pop()
        tag = fields[0]
        if tag in NUMERIC_TAGS:
            self._numeric(tag, fields, line)
        elif tag == 'WIFI':
            self._wifi_line(fields, line)
        elif tag in OTHER_TAGS:
            self._other.setdefault(tag, []).append(fields[1:])
            self.log.counts[tag] += 1
        else:
            self._skip('unknown tag', line)

    def _numeric(self, tag: str, fields: list[str], line: str) -> None:
        n = NUMERIC_TAGS[tag]
        if len(fields) < n + 1:
            return self._skip('truncated line', line)
        try:
            values = list(map(float, fields[1:n + 1]))
        except ValueError:
            return self._skip('non-numeric field', line)
        # A finite sum says all are finite at once; an infinite one may be an overflow.
        if not math.isfinite(sum(values)) and not all(map(math.isfinite, values)):
            return self._skip('non-finite field', line)
        t = values[0]
        if not is_log_time(t):
            return self._skip('stamp out of range', line)
        if tag == 'POSI' and not (abs(values[2]) <= 90 and abs(values[3]) <= 180
                                  and abs(values[4]) < 1000):
            return self._skip('value out of range', line)  # lat, lon, floor
        guard = self._guard
        last = guard.last
        if (not guard.holding and last is not None and last - MAX_STAMP_JUMP_S <= t
                <= last + MAX_STAMP_JUMP_S and t >= self._last_t[tag]):
            # The common case, inline (what _offer and _accept do for a line in order).
            if t > last:
                guard.last = t
            self._last_t[tag] = t
            self._rows[tag].append(values)
            self.log.counts[tag] += 1
            return
        self._offer(t, tag, values, line)

    def _wifi_line(self, fields: list[str], line: str) -> None:
        if len(fields) < 7:
            return self._skip('truncated line', line)
        try:
            t = float(fields[1])
            freq = float(fields[-2])
            rss = float(fields[-1])
        except ValueError:
            return self._skip('non-numeric field', line)
        if not (math.isfinite(t) and math.isfinite(freq) and math.isfinite(rss)):
            return self._skip('non-finite field', line)  # int(inf) would raise
        if not is_log_time(t):
            return self._skip('stamp out of range', line)
        if not abs(freq) < FREQUENCY_LIMIT_MHZ:
            return self._skip('value out of range', line)
        bssid = fields[-3].strip().lower()
        if not bssid:
            return self._skip('empty BSSID', line)
        ap = AccessPoint(bssid, ';'.join(fields[3:-3]), int(freq), rss)
        self._offer(t, 'WIFI', ap, line)

    def _offer(self, t: float, tag: str, value, line: str) -> None:
        """A valid line's stamp against the log's clock (StampGuard), then its tag's order."""
        guard, last = self._guard, self._guard.last
        if not guard.holding and last is not None and abs(t - last) <= MAX_STAMP_JUMP_S:
            if t > last:  # no jump, nothing held
                guard.last = t
            return self._accept(t, tag, value, line, self.line_no)
        if last is not None and t < last - MAX_STAMP_JUMP_S:
            return self._skip('non-monotonic timestamp', line)  # far behind the clock
        passed, dropped = guard.offer(t, (t, tag, value, line, self.line_no))
        self._resolve(passed, dropped)

    def _resolve(self, passed: list, dropped: list) -> None:
        for _t, _tag, _value, line, line_no in dropped:
            self._skip('glitched timestamp', line, line_no)
        for item in passed:
            self._accept(*item)

    def _accept(self, t: float, tag: str, value, line: str, line_no: int) -> None:
        if t < self._last_t[tag]:
            return self._skip('non-monotonic timestamp', line, line_no)
        self._last_t[tag] = t
        self.log.counts[tag] += 1
        if tag != 'WIFI':
            self._rows[tag].append(value)
            return
        if t != self._wifi_t:
            self.end_scan()
            self._wifi_t = t
        self._wifi_aps.append(value)

    def flush(self) -> None:
        """The end of the lines: a line still held for its jump ahead is decided (kept when
        it is the only one, else dropped as a glitch nothing confirmed)."""
        self._resolve(*self._guard.flush())

    def drain(self, keep: bool = True) -> SensorLog:
        """What was accepted since the last drain (header, counts and skips: all so far).
        keep=False: finish() will not need it (a live source, whose memory stays flat)."""
        part = copy.copy(self.log)
        part.counts, part.skipped = Counter(self.log.counts), Counter(self.log.skipped)
        part.first_skipped = dict(self.log.first_skipped)
        for tag, width in _WIDTHS.items():
            arr = np.array(self._rows[tag], dtype=np.float64).reshape(-1, NUMERIC_TAGS[tag])
            if tag != 'POSI':
                arr = np.delete(arr, 1, axis=1)  # drop SensorTimestamp: AppTimestamp is the clock
            setattr(part, tag.lower(), arr.reshape(-1, width))
            self._rows[tag] = []
        part.wifi, part.other = self._wifi, self._other
        self._wifi, self._other = [], {}
        if keep:
            self._all.append(part)
        return part

    def finish(self) -> SensorLog:
        """Everything parsed, as one SensorLog. LogfileError when no line had sensor data."""
        self.flush()
        self.end_scan()
        self.drain()
        log = self.log
        for tag in _WIDTHS:
            setattr(log, tag.lower(), np.concatenate([getattr(p, tag.lower())
                                                      for p in self._all]))
        log.wifi = [scan for p in self._all for scan in p.wifi]
        for part in self._all:
            for tag, rows in part.other.items():
                log.other.setdefault(tag, []).extend(rows)
        self._all = []
        self.check_usable()
        return log

    def check_usable(self) -> None:
        """LogfileError when no line had sensor data (saying so for an empty file)."""
        log = self.log
        if not any(log.counts[tag] for tag in SENSOR_TAGS):
            if self._empty:
                raise LogfileError(f'{log.path}: empty logfile')
            first = min(log.first_skipped.values(), default=None)
            where = f' (first bad line {first[0]}: {first[1]!r})' if first else ''
            raise LogfileError(f'{log.path}: no usable sensor line{where}')


@dataclass
class LogSummary(_LogBase):
    """What a logfile holds, gathered part by part (`add`) with flat memory: the header,
    counts and skips, per sensor tag its sample count and first and last stamp, the WiFi
    scans' count, stamps and access points, and every landmark (POSI rows: few)."""

    counts: Counter = field(default_factory=Counter)
    skipped: Counter = field(default_factory=Counter)
    first_skipped: dict[str, tuple[int, str]] = field(default_factory=dict)
    samples: dict[str, int] = field(default_factory=lambda: dict.fromkeys(_ARRAYS, 0))
    first_t: dict[str, float] = field(default_factory=dict)
    last_t: dict[str, float] = field(default_factory=dict)
    scans: int = 0
    scan_aps: int = 0
    bssids: set[str] = field(default_factory=set)
    first_scan_t: float | None = None
    last_scan_t: float | None = None
    posi: np.ndarray = field(default_factory=lambda: np.empty((0, 6)))

    @classmethod
    def of(cls, log: SensorLog) -> LogSummary:
        summary = cls(log.path)
        summary.add(log)
        return summary

    def add(self, part: SensorLog) -> None:
        """One drained part (header, counts and skips are cumulative in every part)."""
        for key in ('manufacturer', 'phone_model', 'android_version', 'app_version',
                    'created'):
            setattr(self, key, getattr(part, key))
        self.counts, self.skipped = Counter(part.counts), Counter(part.skipped)
        self.first_skipped = dict(part.first_skipped)
        for tag, attr in _ARRAYS.items():
            arr = getattr(part, attr)
            if len(arr):
                self.samples[tag] += len(arr)
                self.first_t.setdefault(tag, float(arr[0, 0]))
                self.last_t[tag] = float(arr[-1, 0])
        for scan in part.wifi:
            self.scans += 1
            self.scan_aps += len(scan.access_points)
            self.bssids.update(ap.bssid for ap in scan.access_points)
            if self.first_scan_t is None:
                self.first_scan_t = scan.stamp
            self.last_scan_t = scan.stamp
        if len(part.posi):
            self.posi = np.concatenate([self.posi, part.posi])

    def stamps_of(self, tag: str) -> tuple[float, float] | None:
        if tag == 'WIFI':
            return None if self.first_scan_t is None else (self.first_scan_t, self.last_scan_t)
        return (self.first_t[tag], self.last_t[tag]) if tag in self.first_t else None

    @property
    def other_tags(self) -> list[str]:
        return sorted(tag for tag in OTHER_TAGS if self.counts[tag])
