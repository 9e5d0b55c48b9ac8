"""Reader for GetSensorData logfiles (the Android app of the IPIN competitions).

Every line is counted: accepted lines by tag, rejected lines by reason, so nothing is lost
silently. AppTimestamp (field 2) is the common clock of all sensors.
"""

from __future__ import annotations

import copy
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ipin_loc_msgs_py.wifi_scan import AccessPoint, WifiScan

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


class LogfileError(ValueError):
    """A logfile with nothing usable in it; the message names the file (and line)."""


@dataclass
class SensorLog:
    """One parsed logfile. Arrays are float64 with the AppTimestamp (s) in column 0.

    acce, gyro, magn: (N, 4) t, x, y, z in m/s^2, rad/s, uT.
    ahrs: (N, 7) t, pitch, roll, yaw (deg), q2, q3, q4 (rotation-vector quaternion x, y, z).
    pres: (N, 2) t, mbar.   posi: (N, 6) t, counter, lat, lon, floor, building.
    """

    path: str
    manufacturer: str = ''
    phone_model: str = ''
    android_version: str = ''
    app_version: str = ''
    created: str = ''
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

    @property
    def missing_sensors(self) -> list[str]:
        return [tag for tag in SENSOR_TAGS if self.counts[tag] == 0]

    @property
    def t_start(self) -> float:
        starts = [a[0, 0] for a in (self.acce, self.gyro, self.magn) if len(a)]
        return float(min(starts)) if starts else 0.0

    @property
    def t_end(self) -> float:
        ends = [a[-1, 0] for a in (self.acce, self.gyro, self.magn, self.pres) if len(a)]
        ends += [s.stamp for s in self.wifi[-1:]]
        return float(max(ends)) if ends else 0.0

    @property
    def duration(self) -> float:
        return self.t_end - self.t_start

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


def parse_logfile(path: str | Path) -> SensorLog:
    """Parse a GetSensorData logfile; bad lines are counted by reason and skipped.

    Raises LogfileError (naming the file) when the file is missing, empty or has no sensor data.
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode('utf-8', errors='replace')
    except OSError as exc:
        raise LogfileError(f'{path}: cannot read logfile: {exc.strerror}') from None
    return parse_text(text, str(path))


def parse_text(text: str, name: str = '<text>') -> SensorLog:
    """Parse a whole logfile's text (LineParser over every line, then finish())."""
    parser = LineParser(name)
    for raw in text.splitlines():
        parser.feed(raw)
    return parser.finish(empty=not text.strip())


_WIDTHS = {'ACCE': 4, 'GYRO': 4, 'MAGN': 4, 'AHRS': 7, 'PRES': 2, 'POSI': 6}


class LineParser:
    """Incremental GetSensorData parser: one line at a time, the one code path of both the
    whole-file parser (`parse_text`) and live sources (the EvaalAPI client).

    `feed(line)` counts the line by tag or skips it by reason; `drain()` hands over what was
    accepted since the last drain as a SensorLog (arrays, completed WiFi scans; `end_scan`
    first closes the scan being read); `finish()` returns everything as one SensorLog. A
    line's numeric timestamps must not decrease per tag; the state (header, counts, the last
    stamp of each tag) lives across drains.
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

    @property
    def counts(self) -> Counter:
        return self.log.counts

    @property
    def skipped(self) -> Counter:
        return self.log.skipped

    def _skip(self, reason: str, line: str) -> None:
        _skip(self.log, reason, self.line_no, line)

    def end_scan(self) -> None:
        """Close the WiFi scan being read (its lines share one stamp): a live source calls
        it at the end of a chunk, whose lines cover whole stamps."""
        if self._wifi_t is not None:
            self._wifi.append(WifiScan(stamp=self._wifi_t, access_points=tuple(self._wifi_aps)))
        self._wifi_t, self._wifi_aps = None, []

    def feed(self, raw: str) -> None:
        """One line (without or with its newline)."""
        self.line_no += 1
        line = raw.strip()
        if not line:
            return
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
            values = [float(v) for v in fields[1:n + 1]]
        except ValueError:
            return self._skip('non-numeric field', line)
        if not all(math.isfinite(v) for v in values):
            return self._skip('non-finite field', line)
        if values[0] < self._last_t[tag]:
            return self._skip('non-monotonic timestamp', line)
        self._last_t[tag] = values[0]
        self._rows[tag].append(values)
        self.log.counts[tag] += 1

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
        if t < self._last_t['WIFI']:
            return self._skip('non-monotonic timestamp', line)
        bssid = fields[-3].strip().lower()
        if not bssid:
            return self._skip('empty BSSID', line)
        if t != self._wifi_t:
            self.end_scan()
            self._wifi_t = t
        self._last_t['WIFI'] = t
        self._wifi_aps.append(AccessPoint(bssid, ';'.join(fields[3:-3]), int(freq), rss))
        self.log.counts['WIFI'] += 1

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

    def finish(self, empty: bool = False) -> SensorLog:
        """Everything parsed, as one SensorLog. LogfileError when no line had sensor data
        (`empty`: the text was empty, which the message says)."""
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
        name = log.path
        if not any(log.counts[tag] for tag in SENSOR_TAGS):
            if empty:
                raise LogfileError(f'{name}: empty logfile')
            first = min(log.first_skipped.values(), default=None)
            where = f' (first bad line {first[0]}: {first[1]!r})' if first else ''
            raise LogfileError(f'{name}: no usable sensor line{where}')
        return log
