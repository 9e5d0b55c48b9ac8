"""A map of the PDR's heading error by position, learned from the training logs.

Indoors the magnetometer-referenced yaw is wrong by an amount that depends on where the phone
is (steel, cables: -25 to +3 degrees per trial on the validation split), and the same place
disturbs it the same way on every walk. Training windows give, at their pseudo-label positions,
the error of the PDR's heading (walking direction of the labels minus the PDR's heading plus its
offset); `fit_heading_map` averages it (distance-weighted circular mean) on a grid of cells per
floor. At run time the filter (`core.fusion.filter`) rotates each PDR increment by the map's
correction at its current position: a Gaussian-weighted circular mean of the cells within
`radius_m`, or 0 where no training walk passed (a new route is left to the heading-bias state).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree


class HeadingMap:
    """Per floor: cell centres xy (N, 2), correction (N,) rad, weight (N,) metres walked."""

    def __init__(self, cells: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]],
                 radius_m: float = 3.0) -> None:
        if not radius_m > 0:
            raise ValueError(f'radius_m must be > 0, got {radius_m}')
        self.radius_m = float(radius_m)
        self.cells: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        for floor, (xy, corr, weight) in cells.items():
            xy = np.asarray(xy, float).reshape(-1, 2)
            corr, weight = np.asarray(corr, float), np.asarray(weight, float)
            if not (len(xy) == len(corr) == len(weight)):
                raise ValueError(f'floor {floor}: cells, corrections and weights differ in '
                                 'length')
            if len(xy):
                self.cells[int(floor)] = (xy, corr, weight)
        self._trees = {f: cKDTree(c[0]) for f, c in self.cells.items()}

    def correction(self, x: float, y: float, floor: int) -> float:
        """Heading correction (rad) at (x, y) on `floor`; 0 away from every training walk."""
        tree = self._trees.get(int(floor))
        if tree is None:
            return 0.0
        idx = tree.query_ball_point([x, y], self.radius_m)
        if not idx:
            return 0.0
        xy, corr, weight = (a[idx] for a in self.cells[int(floor)])
        d2 = np.sum((xy - [x, y]) ** 2, axis=1)
        w = weight * np.exp(-0.5 * d2 / (0.5 * self.radius_m) ** 2)
        s = np.sum(w * np.exp(1j * corr))
        return float(np.angle(s)) if abs(s) > 0 else 0.0

    def to_dict(self) -> dict:
        """JSON-able (a model bundle stores it in a component's metadata)."""
        return {'radius_m': self.radius_m,
                'floors': {str(f): {'xy': xy.round(3).tolist(), 'correction': c.round(5).tolist(),
                                    'weight': w.round(3).tolist()}
                           for f, (xy, c, w) in sorted(self.cells.items())}}

    @classmethod
    def from_dict(cls, d: dict) -> HeadingMap:
        cells = {int(f): (np.asarray(v['xy'], float).reshape(-1, 2),
                          np.asarray(v['correction'], float), np.asarray(v['weight'], float))
                 for f, v in d.get('floors', {}).items()}
        return cls(cells, radius_m=float(d.get('radius_m', 3.0)))


def fit_heading_map(xy: np.ndarray, floor: np.ndarray, error: np.ndarray, dist: np.ndarray,
                    cell_m: float = 2.0, min_walked_m: float = 2.0,
                    radius_m: float = 3.0) -> HeadingMap:
    """Cells of `cell_m` with at least `min_walked_m` of walking: each the distance-weighted
    circular mean of the heading errors (rad) of the windows whose positions xy (N, 2) on
    `floor` (N,) fall in it; dist (N,) is each window's distance walked (m)."""
    if not cell_m > 0:
        raise ValueError(f'cell_m must be > 0, got {cell_m}')
    xy = np.asarray(xy, float).reshape(-1, 2)
    floor, error, dist = np.asarray(floor, int), np.asarray(error, float), np.asarray(dist, float)
    ok = np.all(np.isfinite(xy), axis=1) & np.isfinite(error) & (dist > 0)
    cells = {}
    for f in sorted(set(floor[ok].tolist())):
        sel = ok & (floor == f)
        keys = np.floor(xy[sel] / cell_m).astype(np.int64)
        uniq, inv = np.unique(keys, axis=0, return_inverse=True)
        inv = inv.ravel()
        s = np.zeros(len(uniq), complex)
        np.add.at(s, inv, dist[sel] * np.exp(1j * error[sel]))
        walked = np.bincount(inv, weights=dist[sel], minlength=len(uniq))
        keep = walked >= min_walked_m
        if keep.any():
            cells[f] = ((uniq[keep] + 0.5) * cell_m, np.angle(s[keep]), walked[keep])
    return HeadingMap(cells, radius_m=radius_m)


def heading_errors(disp: np.ndarray, heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(error rad, distance m) of each window: bearing of its displacement disp (N, 2) minus
    the PDR's heading (N,) (phone heading plus the offset), wrapped to [-pi, pi)."""
    disp = np.asarray(disp, float)
    bearing = np.arctan2(disp[:, 1], disp[:, 0])
    err = (bearing - np.asarray(heading, float) + math.pi) % (2 * math.pi) - math.pi
    return err, np.linalg.norm(disp, axis=1)
