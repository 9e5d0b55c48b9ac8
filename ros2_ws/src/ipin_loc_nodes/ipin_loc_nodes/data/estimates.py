"""EST.csv: the estimated track, one row every 0.5 s from the first landmark to the end.

Header exactly `t,x,y,z,floor,lat,lon`; t is log time (AppTimestamp, s), x, y metres in the
map frame, z the map frame's z of the floor (`pose_layout.floor_to_z`), lat, lon WGS84
degrees. Floats are written with repr() (shortest round-trip form), so reading a file gives
back the very float64 values that were written.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ipin_loc_nodes.data.files import atomic_output

HEADER = ('t', 'x', 'y', 'z', 'floor', 'lat', 'lon')


class EstimatesError(ValueError):
    """A malformed EST.csv, or rows that cannot be written; the message names file and line."""


@dataclass(frozen=True, eq=False)
class Estimates:
    """Columns of EST.csv: t, x, y, z, lat, lon float64 (N,), floor int (N,)."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    floor: np.ndarray
    lat: np.ndarray
    lon: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    @property
    def xy(self) -> np.ndarray:
        return np.column_stack([self.x, self.y])

    @classmethod
    def from_poses(cls, poses: Iterable, frame) -> Estimates:
        """From poses with t, x, y, floor (core.types.MapPose) in the map frame `frame` (a
        LocalFrame), which gives z (the floor's) and lat, lon."""
        poses = list(poses)
        col = {k: np.array([getattr(p, k) for p in poses], dtype=float) for k in ('t', 'x', 'y')}
        floor = np.array([int(p.floor) for p in poses], dtype=int)
        lat, lon = frame.to_wgs84(col['x'], col['y'])
        return cls(col['t'], col['x'], col['y'], np.asarray(frame.floor_to_z(floor), float),
                   floor, np.asarray(lat, float).reshape(-1), np.asarray(lon, float).reshape(-1))


def _fmt(v: float) -> str:
    return repr(float(v))


def write_est_csv(path: str | Path, est: Estimates) -> None:
    """Write EST.csv; t must increase strictly and every value be finite."""
    n = len(est.t)
    cols = [np.asarray(getattr(est, k)) for k in HEADER]
    if any(len(c) != n for c in cols):
        raise EstimatesError(f'{path}: columns of unequal length {[len(c) for c in cols]}')
    if n > 1 and not np.all(np.diff(est.t) > 0):
        i = int(np.argmin(np.diff(est.t) > 0))
        raise EstimatesError(f'{path}: t does not increase at row {i + 1} '
                             f'({est.t[i]!r} -> {est.t[i + 1]!r})')
    for name, c in zip(HEADER, cols):
        if name != 'floor' and not np.all(np.isfinite(c)):
            row = int(np.argmin(np.isfinite(c)))
            raise EstimatesError(f'{path}: non-finite {name} at row {row}')
    path = Path(path)
    # A temporary file renamed into place: an interrupted run leaves the old EST.csv or none.
    with atomic_output(path, 'w', newline='') as fh:
        fh.write(','.join(HEADER) + '\n')
        for i in range(n):
            fh.write(f'{_fmt(est.t[i])},{_fmt(est.x[i])},{_fmt(est.y[i])},{_fmt(est.z[i])},'
                     f'{int(est.floor[i])},{_fmt(est.lat[i])},{_fmt(est.lon[i])}\n')


def read_est_csv(path: str | Path) -> Estimates:
    """Read EST.csv written by write_est_csv (or by hand: any float format, same header)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise EstimatesError(f'{path}: cannot read: {exc.strerror}') from None
    except UnicodeDecodeError:
        raise EstimatesError(f'{path}: not a text file') from None
    rows = list(csv.reader(text.split('\n')))  # lines end at '\n' only
    if not rows or tuple(h.strip() for h in rows[0]) != HEADER:
        got = ','.join(rows[0]) if rows else '(empty file)'
        raise EstimatesError(f'{path}: header must be {",".join(HEADER)!r}, got {got!r}')
    values = []
    for line_no, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(HEADER):
            raise EstimatesError(f'{path}:{line_no}: {len(row)} fields, want {len(HEADER)}')
        try:
            vals = [float(c) for c in row]
        except ValueError:
            raise EstimatesError(f'{path}:{line_no}: non-numeric field in {row!r}') from None
        if not all(math.isfinite(v) for v in vals) or vals[4] != int(vals[4]):
            raise EstimatesError(f'{path}:{line_no}: non-finite value or non-integer floor')
        values.append(vals)
    arr = np.array(values, dtype=float).reshape(-1, len(HEADER))
    if len(arr) > 1 and not np.all(np.diff(arr[:, 0]) > 0):
        i = int(np.argmin(np.diff(arr[:, 0]) > 0))
        raise EstimatesError(f'{path}: t does not increase after data row {i + 1}')
    return Estimates(t=arr[:, 0], x=arr[:, 1], y=arr[:, 2], z=arr[:, 3],
                     floor=arr[:, 4].astype(int), lat=arr[:, 5], lon=arr[:, 6])
