"""Map-free projection: pull the fused estimate onto the paths walked in training.

There is no floor plan; the annotated training positions (landmarks and the pseudo-label
positions on the straight segments between them) stand in for the walkable space. The estimate
becomes the inverse-distance weighted mean of its few nearest training positions on its floor.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from ipin_loc_nodes.core.fusion.config import FusionConfig
from ipin_loc_nodes.core.types import MapPose

ARRAY_PREFIX = 'floor_'


class PathProjector:
    """IDW mean of the n_neighbours nearest training positions of the estimate's floor.

    Guard: only neighbours within max_spread_m of the nearest one are averaged, so two paths
    side by side (or the two ends of a U-turn) are not blended into a point between them that
    nobody walked. Estimates on a floor without positions, or farther than max_distance_m from
    every position (None: no limit), are returned unchanged and counted in `unprojected`.

    Let-go: an estimate farther from the nearest position than is plausible for one on a
    training path is probably on a route not walked in training; snapping it onto the nearest
    training path would move it onto the wrong corridor. The estimate moves by let_go_weight of
    that distance (1 up to hold_distance_m, 0 from release_distance_m on, smooth in between)
    times the way to its snapped point; release_distance_m None: no let-go.
    """

    def __init__(self, positions_by_floor: dict[int, np.ndarray], n_neighbours: int = 3,
                 max_spread_m: float = 3.0, max_distance_m: float | None = None,
                 power: float = 1.0, hold_distance_m: float = 1.5,
                 release_distance_m: float | None = 4.0) -> None:
        if n_neighbours < 1:
            raise ValueError(f'n_neighbours must be >= 1, got {n_neighbours}')
        if not max_spread_m >= 0 or (max_distance_m is not None and not max_distance_m > 0):
            raise ValueError('max_spread_m must be >= 0 and max_distance_m > 0')
        self.n_neighbours = int(n_neighbours)
        self.max_spread_m = float(max_spread_m)
        self.max_distance_m = None if max_distance_m is None else float(max_distance_m)
        self.power = float(power)
        if release_distance_m is not None and not release_distance_m > hold_distance_m >= 0:
            raise ValueError('need release_distance_m > hold_distance_m >= 0, got '
                             f'{release_distance_m}, {hold_distance_m}')
        self.hold_distance_m = float(hold_distance_m)
        self.release_distance_m = None if release_distance_m is None else float(
            release_distance_m)
        self.positions: dict[int, np.ndarray] = {}
        for floor, xy in positions_by_floor.items():
            arr = np.asarray(xy, dtype=float).reshape(-1, 2)
            if not np.all(np.isfinite(arr)):
                raise ValueError(f'floor {floor}: non-finite training positions')
            if len(arr):
                self.positions[int(floor)] = arr
        self._trees = {f: cKDTree(xy) for f, xy in self.positions.items()}
        self.projected = 0
        self.unprojected = 0

    def snap(self, x: float, y: float, floor: int) -> tuple[float, float, float] | None:
        """(px, py, distance to the nearest position): the IDW mean of the nearest positions of
        `floor`, without let-go; None on a floor without positions or beyond max_distance_m."""
        tree = self._trees.get(int(floor))
        if tree is None:
            return None
        k = min(self.n_neighbours, tree.n)
        dist, idx = tree.query([x, y], k=k)
        dist, idx = np.atleast_1d(dist), np.atleast_1d(idx)
        nearest = float(dist[0])
        if self.max_distance_m is not None and nearest > self.max_distance_m:
            return None
        pts = self.positions[int(floor)][idx]
        near = np.linalg.norm(pts - pts[0], axis=1) <= self.max_spread_m
        pts, dist = pts[near], dist[near]
        if dist[0] < 1e-9:
            return float(pts[0, 0]), float(pts[0, 1]), nearest
        w = 1.0 / dist**self.power
        px, py = (w @ pts) / w.sum()
        return float(px), float(py), nearest

    def project(self, t: float, x: float, y: float, floor: int) -> tuple[float, float]:
        snapped = self.snap(x, y, floor)
        w = 0.0 if snapped is None else let_go_weight(snapped[2], self.hold_distance_m,
                                                       self.release_distance_m)
        if w <= 0.0:
            self.unprojected += 1
            return float(x), float(y)
        self.projected += 1
        px, py, _ = snapped
        if w >= 1.0:
            return px, py
        return float(x + w * (px - x)), float(y + w * (py - y))

    def project_pose(self, pose: MapPose) -> MapPose:
        """The pose moved onto the paths; time, floor and covariance pass through."""
        x, y = self.project(pose.t, pose.x, pose.y, pose.floor)
        return replace(pose, x=x, y=y)

    def distance_to_paths(self, x: float, y: float) -> float:
        """Distance (m) from (x, y) to the nearest training position of any floor (inf: none):
        how far a pose is from everywhere the model has seen."""
        return min((float(tree.query([x, y], k=1)[0]) for tree in self._trees.values()),
                   default=math.inf)

    def distance_on_floor(self, x: float, y: float, floor: int) -> float:
        """Distance (m) from (x, y) to the nearest training position of `floor` (inf: the
        floor has none)."""
        tree = self._trees.get(int(floor))
        return math.inf if tree is None else float(tree.query([x, y], k=1)[0])

    # --- persistence: plain arrays (a model bundle stores them) --------------------------
    def config_dict(self) -> dict:
        return {'n_neighbours': self.n_neighbours, 'max_spread_m': self.max_spread_m,
                'max_distance_m': self.max_distance_m, 'power': self.power,
                'hold_distance_m': self.hold_distance_m,
                'release_distance_m': self.release_distance_m}

    def to_arrays(self) -> dict[str, np.ndarray]:
        """{'floor_<n>': (N, 2) positions}, for np.savez (names stay valid for negative n)."""
        return {f'{ARRAY_PREFIX}{f}': xy for f, xy in sorted(self.positions.items())}

    @classmethod
    def from_arrays(cls, arrays, **config) -> PathProjector:
        by_floor = {}
        for name in arrays:
            if not name.startswith(ARRAY_PREFIX):
                raise ValueError(f'unexpected array {name!r} (want {ARRAY_PREFIX}<floor>)')
            by_floor[int(name[len(ARRAY_PREFIX):])] = np.asarray(arrays[name])
        return cls(by_floor, **config)


class OutsideModelError(ValueError):
    """The initial pose is nowhere near the model's training positions."""


def check_start_in_model_area(paths, x0: float, y0: float, config: FusionConfig) -> None:
    """Raise OutsideModelError when (x0, y0) is farther than config.max_start_distance_m from
    every position of `paths` (a PathProjector; None: no check)."""
    limit = config.max_start_distance_m
    if paths is None or limit <= 0:
        return
    d = paths.distance_to_paths(x0, y0)
    if d > limit:
        where = f'{d / 1000:.1f} km' if d >= 1000 else f'{d:.0f} m'
        raise OutsideModelError(
            f'initial pose ({x0:.1f}, {y0:.1f}) m is {where} from the nearest training position '
            f'of the model (limit max_start_distance_m = {limit:g} m): is the log of another '
            'building than the model?')


def let_go_weight(distance_m: float, hold_m: float, release_m: float | None) -> float:
    """Weight of a pull toward the training paths at this distance from them: 1 up to hold_m,
    0 from release_m on, a raised cosine in between (release_m None: always 1)."""
    if release_m is None or distance_m <= hold_m:
        return 1.0
    if distance_m >= release_m:
        return 0.0
    return 0.5 * (1.0 + math.cos(math.pi * (distance_m - hold_m) / (release_m - hold_m)))


def training_positions(segments, spacing_m: float = 0.5) -> dict[int, np.ndarray]:
    """Positions every spacing_m along the straight segments between consecutive landmarks.

    segments: iterable of (xy (N, 2), floor (N,)) per log, e.g. (lm.xy, lm.floor) of
    data.landmarks.Landmarks. Spaced by distance, not time, so a slow stretch of a walk does
    not outweigh a fast one. Segments that change floor give only their end points (the stairs
    are not a straight line in the plane)."""
    if not spacing_m > 0:
        raise ValueError(f'spacing_m must be > 0, got {spacing_m}')
    out: dict[int, list[np.ndarray]] = {}
    for xy, floor in segments:
        xy = np.asarray(xy, float).reshape(-1, 2)
        floor = np.asarray(floor, int)
        for i in range(len(xy)):
            out.setdefault(int(floor[i]), []).append(xy[i:i + 1])
            if i + 1 < len(xy) and floor[i + 1] == floor[i]:
                n = int(np.ceil(np.linalg.norm(xy[i + 1] - xy[i]) / spacing_m))
                s = np.arange(1, n)[:, None] / max(n, 1)
                out[int(floor[i])].append(xy[i] + s * (xy[i + 1] - xy[i]))
    return {f: np.concatenate(parts) for f, parts in out.items()}
