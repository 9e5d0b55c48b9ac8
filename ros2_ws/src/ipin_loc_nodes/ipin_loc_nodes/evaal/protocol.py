"""EvaalAPI wire formats: the state line, positions, estimates, data-line timestamps.

The state line is `trialts,rem,V,S,p,h,pts,pos`: seven numbers, then the position string, which
may itself contain commas. For the smartphone tracks a position is `longitude,latitude,floor`
(degrees, degrees, integer floor, 0 the ground floor); the same three fields separated by `;`
are accepted wherever a position is read. Every parser raises ProtocolError and nothing else
(an inf floor, a number of 5000 digits); bodies split into lines at '\n' only, as logs do.
Pure: no HTTP, no ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ipin_loc_nodes.data.getsensordata import split_lines

STATE_NUMBERS = ('trialts', 'rem', 'V', 'S', 'p', 'h', 'pts')
ESTIMATES_HEADER = 'pts,c,h,s,pos'
DEFAULT_HORIZON_S = 0.5
NOT_STARTED_ONLINE = -1.0  # `rem` of a trial not started yet
NOT_STARTED_OFFLINE = -2.0
MAX_FLOOR = 1000  # |floor| of a position (a building's storeys)


class ProtocolError(ValueError):
    """A server answer that does not follow the EvaalAPI formats; the message quotes it."""


@dataclass(frozen=True)
class Position:
    """WGS84 longitude and latitude (degrees) and an integer floor."""

    lon: float
    lat: float
    floor: int

    def to_text(self) -> str:
        """`lon,lat,floor` as the server records it (nine decimals: ~0.1 mm)."""
        return f'{self.lon:.9f},{self.lat:.9f},{self.floor:d}'


def parse_position(text: str) -> Position:
    """`lon,lat,floor` or `lon;lat;floor` -> Position; ProtocolError when malformed."""
    parts = [p.strip() for p in text.strip().replace(';', ',').split(',')]
    if len(parts) != 3:
        raise ProtocolError(f'position {text[:80]!r}: want lon,lat,floor')
    try:
        lon, lat, floor = float(parts[0]), float(parts[1]), float(parts[2])
    except ValueError:
        raise ProtocolError(f'position {text[:80]!r}: non-numeric field') from None
    if not (math.isfinite(lon) and math.isfinite(lat) and abs(lat) <= 90 and abs(lon) <= 180):
        raise ProtocolError(f'position {text[:80]!r}: longitude/latitude out of range')
    if not (math.isfinite(floor) and abs(floor) < MAX_FLOOR) or floor != int(floor):
        raise ProtocolError(f'position {text[:80]!r}: floor must be an integer')
    return Position(lon, lat, int(floor))


@dataclass(frozen=True)
class TrialState:
    """One state line. trialts: trial time (s; -1 once finished); rem: seconds left before a
    timeout (-1 / -2: online / offline trial not started); V: slowdown factor (0 offline);
    S: slack (s); p, h: wall time and horizon of the previous call; pts, pos: the last
    estimate's trial time and position (the initial position before the start)."""

    trialts: float
    rem: float
    V: float
    S: float
    p: float
    h: float
    pts: float
    pos: str

    @property
    def not_started(self) -> bool:
        return self.rem in (NOT_STARTED_ONLINE, NOT_STARTED_OFFLINE) and self.trialts == 0

    @property
    def offline(self) -> bool:
        return self.V == 0

    @property
    def finished(self) -> bool:
        return self.trialts == -1

    @property
    def position(self) -> Position:
        return parse_position(self.pos)

    def to_line(self) -> str:
        numbers = ','.join(f'{getattr(self, k):.3f}' for k in STATE_NUMBERS)
        return f'{numbers},{self.pos}'


def parse_state(text: str) -> TrialState:
    """The state line (the first non-empty line of a body) -> TrialState."""
    line = next((ln.strip() for ln in split_lines(text) if ln.strip()), '')
    parts = line.split(',', len(STATE_NUMBERS))
    if len(parts) != len(STATE_NUMBERS) + 1:
        raise ProtocolError(f'state {line[:120]!r}: want {",".join(STATE_NUMBERS)},pos')
    try:
        numbers = [float(v) for v in parts[:-1]]
    except ValueError:
        raise ProtocolError(f'state {line[:120]!r}: non-numeric field') from None
    if not all(math.isfinite(v) for v in numbers):
        raise ProtocolError(f'state {line[:120]!r}: non-finite field')
    return TrialState(*numbers, pos=parts[-1].strip())


def line_timestamp(line: str, sep: str = ';') -> float | None:
    """A data line's timestamp: its first numeric field (None: no numeric field)."""
    for field in line.strip().split(sep):
        try:
            value = float(field)
        except ValueError:
            continue
        if math.isfinite(value):
            return value
    return None


def estimate_line(pts: float, position: Position) -> str:
    """One line of an offline estimates POST: `pts,pos`."""
    return f'{pts:.3f},{position.to_text()}'


def parse_estimates(text: str) -> list[tuple[float, float, float, float, str]]:
    """The body of GET estimates (header first) -> (pts, c, h, s, pos) rows."""
    rows = []
    for line in split_lines(text):
        line = line.strip()
        if not line or line == ESTIMATES_HEADER:
            continue
        parts = line.split(',', 4)
        if len(parts) != 5:
            raise ProtocolError(f'estimate {line[:120]!r}: want {ESTIMATES_HEADER}')
        try:
            pts, c, h, s = (float(v) for v in parts[:4])
        except ValueError:
            raise ProtocolError(f'estimate {line[:120]!r}: non-numeric field') from None
        rows.append((pts, c, h, s, parts[4]))
    return rows


def next_slack(s: float, V: float, S: float, h: float, dt: float) -> float:
    """The online timeout rule: slack s after a call dt wall seconds after the previous one,
    whose horizon was h: s + V*h - dt, capped at S (below 0: the trial timed out)."""
    return min(s + V * h - dt, S)
