"""The pose filter's inputs, and the one place each is made from what a stage outputs.

The nodes decode their messages into these events (`conversions`), and the batch path makes
them from the same values after the same round trip (`pose_layout`), so the filter sees bit
for bit the same events on both paths. Events with equal stamps are applied in EVENT_ORDER.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ipin_loc_msgs_py import pose_layout
from ipin_loc_msgs_py.stamps import quantize_seconds

from ipin_loc_nodes.core.fusion.config import FusionConfig
from ipin_loc_nodes.core.types import OdomPose, WifiFix

# Order of events with equal stamps: the floor first, then the WiFi update, then the odom step
# that emits the output pose at that stamp (so it already includes the others).
EVENT_ORDER = ('pressure', 'wifi', 'odom')


@dataclass(frozen=True, eq=False)
class OdomEvent:
    """A cumulative PDR pose in the odom frame (m; cov 2x2 m^2); yaw: its heading (rad, ENU;
    NaN: unknown), which the filter turns into the fused pose's orientation."""

    t: float
    x: float
    y: float
    cov: np.ndarray
    kind: str = 'odom'
    yaw: float = math.nan


@dataclass(frozen=True, eq=False)
class WifiEvent:
    """A WiFi fix in the map frame (m; cov 2x2 m^2), its floor and the probability of that
    floor; valid=False: the scan gave no fix (counted, not applied)."""

    t: float
    x: float
    y: float
    cov: np.ndarray
    floor: int
    valid: bool = True
    floor_prob: float = 1.0
    kind: str = 'wifi'


@dataclass(frozen=True)
class PressureEvent:
    t: float  # when the filter applies it: the sample's stamp + FusionConfig.pressure_delay_s
    pascal: float
    kind: str = 'pressure'


Event = OdomEvent | WifiEvent | PressureEvent


def odom_event(pose: OdomPose) -> OdomEvent:
    """The batch path's event of a PDR pose (its yaw after the round trip of /pdr/pose)."""
    return OdomEvent(float(pose.t), float(pose.x), float(pose.y), np.asarray(pose.cov),
                     yaw=pose_layout.yaw_round_trip(float(pose.yaw)))


def pressure_event(stamp: float, pascal: float, config: FusionConfig) -> PressureEvent:
    """The event of a barometer sample stamped `stamp`."""
    return PressureEvent(quantize_seconds(float(stamp) + config.pressure_delay_s), float(pascal))


def no_fix_event(t: float) -> WifiEvent:
    """The event of a scan that gave no fix (/wifi/no_fix): counted by the filter, not applied."""
    return WifiEvent(t, math.nan, math.nan, np.full((2, 2), np.nan), 0, False, 0.0)


def wifi_pose_fields(fix: WifiFix, floor_height_m: float
                     ) -> tuple[float, float, float, float, list[float]]:
    """A valid fix as a /wifi/pose carries it: (t, x, y, z, 36 covariance values); z is its
    floor's (pose_layout), the z variance carries its floor probability."""
    if not fix.valid:
        raise ValueError(f'the scan at t={fix.t} gave no fix: it goes out on /wifi/no_fix')
    z_var = pose_layout.floor_prob_to_z_var(fix.own_floor_prob, floor_height_m)
    return (float(fix.t), float(fix.x), float(fix.y),
            float(pose_layout.floor_to_z(int(fix.floor), floor_height_m)),
            pose_layout.pose_covariance(fix.cov, z_var))


def wifi_event(t: float, x: float, y: float, z: float, cov36,
               floor_height_m: float) -> WifiEvent:
    """The filter's event of a /wifi/pose (its stamp in log seconds and pose fields)."""
    return WifiEvent(t, x, y, pose_layout.horizontal_covariance(cov36),
                     pose_layout.z_to_floor(z, floor_height_m), True,
                     pose_layout.z_var_to_floor_prob(cov36[pose_layout.IZ], floor_height_m))


def wifi_event_of_fix(fix: WifiFix, floor_height_m: float) -> WifiEvent:
    """The batch path's event of a fix: the round trip through /wifi/pose (or /wifi/no_fix)
    without ROS."""
    if not fix.valid:
        return no_fix_event(quantize_seconds(fix.t))
    t, x, y, z, cov = wifi_pose_fields(fix, floor_height_m)
    return wifi_event(quantize_seconds(t), x, y, z, cov, floor_height_m)


def sort_events(events: Iterable[Event]) -> list[Event]:
    """Events by (t, EVENT_ORDER); the input order is kept among equal keys."""
    return sorted(events, key=lambda e: (e.t, EVENT_ORDER.index(e.kind)))
