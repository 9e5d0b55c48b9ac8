"""WifiScan: one WiFi scan as JSON in the `data` field of std_msgs/String.

ROS 2 has no standard WiFi message, so the graph carries scans as versioned JSON. Decoding is
strict: every malformed input raises `MessageError` (and nothing else: not a huge integer, an
integer of thousands of digits, deep nesting or a huge text), so a node can count and drop it.
The stamp is a log time a message header can carry (`stamps.is_log_time`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from ipin_loc_msgs_py.stamps import is_log_time

SCHEMA_VERSION = 1
MAX_JSON_CHARS = 4 * 1024 * 1024  # a scan of thousands of access points is ~100 kB
FREQUENCY_LIMIT_MHZ = 2**31  # an int32 (WiFi bands lie between 2400 and 7200 MHz)


class MessageError(ValueError):
    """Any malformed ipin-loc message: bad JSON, missing field, wrong type, non-finite value."""


@dataclass(frozen=True)
class AccessPoint:
    """One access point heard in a scan."""

    bssid: str
    ssid: str
    frequency_mhz: int
    rss_dbm: float

    def __post_init__(self) -> None:
        if not isinstance(self.bssid, str) or not self.bssid:
            raise MessageError(f'bssid must be a non-empty string, got {self.bssid!r}')
        if not isinstance(self.ssid, str):
            raise MessageError(f'ssid must be a string, got {self.ssid!r}')
        if isinstance(self.frequency_mhz, bool) or not isinstance(self.frequency_mhz, int):
            raise MessageError(f'frequency_mhz must be an integer, got {self.frequency_mhz!r}')
        if not -FREQUENCY_LIMIT_MHZ <= self.frequency_mhz < FREQUENCY_LIMIT_MHZ:
            raise MessageError(f'frequency_mhz {str(self.frequency_mhz)[:20]} out of range')
        object.__setattr__(self, 'rss_dbm', _finite(self.rss_dbm, 'rss_dbm'))


@dataclass(frozen=True)
class WifiScan:
    """A WiFi scan: log-time stamp in seconds and the access points heard."""

    stamp: float
    access_points: tuple[AccessPoint, ...]

    def __post_init__(self) -> None:
        stamp = _finite(self.stamp, 'stamp')
        if not is_log_time(stamp):
            raise MessageError(f'stamp {stamp!r} is not a log time a stamp can carry')
        object.__setattr__(self, 'stamp', stamp)
        if not isinstance(self.access_points, (tuple, list)):
            raise MessageError('access_points must be a list')
        for ap in self.access_points:
            if not isinstance(ap, AccessPoint):
                raise MessageError(f'access_points must hold AccessPoint, got {ap!r}')
        object.__setattr__(self, 'access_points', tuple(self.access_points))

    def to_json(self) -> str:
        return json.dumps(
            {
                'version': SCHEMA_VERSION,
                'stamp': self.stamp,
                'access_points': [
                    {
                        'bssid': ap.bssid,
                        'ssid': ap.ssid,
                        'frequency_mhz': ap.frequency_mhz,
                        'rss_dbm': ap.rss_dbm,
                    }
                    for ap in self.access_points
                ],
            },
            separators=(',', ':'),
            allow_nan=False,
        )

    @classmethod
    def from_json(cls, text: str | bytes) -> WifiScan:
        obj = decode_json(text, 'WifiScan')
        if not isinstance(obj, dict):
            raise MessageError('WifiScan: top level must be an object')
        version = _field(obj, 'version')
        if version != SCHEMA_VERSION or isinstance(version, bool):
            raise MessageError(f'WifiScan: unsupported version {version!r}, '
                               f'expected {SCHEMA_VERSION}')
        aps = _field(obj, 'access_points')
        if not isinstance(aps, list):
            raise MessageError('WifiScan: access_points must be a list')
        parsed = []
        for item in aps:
            if not isinstance(item, dict):
                raise MessageError('WifiScan: each access point must be an object')
            parsed.append(
                AccessPoint(
                    bssid=_field(item, 'bssid'),
                    ssid=_field(item, 'ssid'),
                    frequency_mhz=_field(item, 'frequency_mhz'),
                    rss_dbm=_field(item, 'rss_dbm'),
                )
            )
        return cls(stamp=_field(obj, 'stamp'), access_points=tuple(parsed))


def decode_json(text: str | bytes, what: str, max_chars: int = MAX_JSON_CHARS):
    """json.loads for a message: MessageError for anything it cannot take (not text, too
    long, not JSON, an integer of more than 4300 digits, nesting too deep)."""
    if isinstance(text, (str, bytes, bytearray)) and len(text) > max_chars:
        raise MessageError(f'{what}: {len(text)} characters, more than {max_chars}')
    try:
        return json.loads(text)
    except (ValueError, TypeError) as exc:  # JSONDecodeError, UnicodeDecodeError, digits
        raise MessageError(f'{what}: not JSON: {str(exc)[:120]}') from None
    except RecursionError:  # e.g. '[[[[...' from a corrupted message
        raise MessageError(f'{what}: JSON nested too deeply') from None


def _finite(value, name: str) -> float:
    """A JSON number as a finite float; MessageError otherwise (a 400-digit integer too)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MessageError(f'{name} must be a number, got {value!r:.80}')
    try:
        number = float(value)
    except OverflowError:
        raise MessageError(f'{name}: integer too large') from None
    if not math.isfinite(number):
        raise MessageError(f'{name} must be finite, got {value!r}')
    return number


def _field(obj: dict, name: str):
    if name not in obj:
        raise MessageError(f'WifiScan: missing field {name!r}')
    return obj[name]
