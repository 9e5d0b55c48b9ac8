"""The values that flow between the run-time stages (and over the graph's topics)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PdrStep:
    """One window's displacement over its stride in map axes (m), P(walking), and the
    variance (m^2, per axis) of the displacement."""

    dx: float
    dy: float
    walking_prob: float
    var: float


@dataclass(frozen=True)
class OdomPose:
    """Cumulative dead-reckoning pose in the odom frame; cov (2, 2) m^2."""

    t: float
    x: float
    y: float
    yaw: float
    cov: np.ndarray


def floor_probability(floor_prob: float | Mapping[int, float], floor: int) -> float:
    """The probability of `floor`: floor_prob is that number, or a distribution floor ->
    probability (WifiFix.floor_prob), where a missing floor has probability 0 and an empty
    distribution means unknown, taken as sure."""
    if isinstance(floor_prob, Mapping):
        return float(floor_prob.get(int(floor), 0.0)) if floor_prob else 1.0
    return float(floor_prob)


@dataclass(frozen=True)
class WifiFix:
    """One WiFi position fix in the map frame.

    t: scan time (s); x, y: metres; floor: most probable floor; cov: (2, 2) m^2, calibrated;
    floor_prob: probability of each floor seen in training. valid=False (fewer than the
    model's minimum of known APs, or rejected as unlike every training scan): the fix must not
    be used, x, y and cov are NaN. novelty: the scan's novelty ratio (core.wifi.novelty; NaN:
    not scored).
    """

    t: float
    x: float
    y: float
    floor: int
    cov: np.ndarray
    valid: bool
    floor_prob: dict[int, float]
    n_known_aps: int = 0
    novelty: float = math.nan

    @classmethod
    def invalid(cls, t: float, n_known_aps: int) -> WifiFix:
        return cls(float(t), math.nan, math.nan, 0, np.full((2, 2), math.nan), False, {},
                   n_known_aps)

    @property
    def own_floor_prob(self) -> float:
        """P(the fix's own floor): what a /wifi/pose carries."""
        return floor_probability(self.floor_prob, self.floor)


@dataclass(frozen=True, eq=False)
class MapPose:
    """A pose in the map frame: t (s), x, y (m), floor; cov (2, 2) m^2 of x, y where known.
    What the fusion emits, the projection returns, and EST.csv holds (with z and lat, lon
    from the map frame)."""

    t: float
    x: float
    y: float
    floor: int
    cov: np.ndarray | None = None
    yaw: float = math.nan  # heading (rad, ENU), NaN: unknown; its variance (rad^2), NaN: unknown
    yaw_var: float = math.nan
    # Where the odom frame sits in the map at t (x, y m, yaw rad): the map -> odom transform.
    map_to_odom: tuple[float, float, float] | None = None
