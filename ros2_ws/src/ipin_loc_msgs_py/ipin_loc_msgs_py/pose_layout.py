"""How a pose travels in geometry_msgs/PoseWithCovarianceStamped: the covariance slots, the
floor <-> z rule of the `map` frame, and the floor probability a WiFi fix carries.

Pure functions of plain numbers: the nodes (through `ipin_loc_nodes.conversions`) and the
offline batch path apply the same ones, so both see bit for bit the same values.

- Covariance: 6x6 row-major over (x, y, z, roll, pitch, yaw). The 2x2 horizontal block is the
  estimate's; a dimension a stage does not estimate carries UNKNOWN_VAR.
- Floor <-> z, the single rule for every pose in `map` (/initialpose, /ground_truth,
  /wifi/pose, /fused_pose, /projected_pose, EST.csv): z = floor * floor_height_m, with the
  map frame's floor_height_m (`frame.LocalFrame`, 4 m); the floor is read back as the nearest
  integer of z / floor_height_m. The barometric height of each floor is the floor tracker's
  own model and is never encoded in z.
- A WiFi fix's probability p of its own floor rides in its z variance:
  var_z = (1 - p) * floor_height_m^2, so a sure floor is a sure z. A scan without a fix (too
  few known access points) is no pose: it goes out on /wifi/no_fix (topics), so the fusion
  knows it was handled and other consumers (robot_localization) never fuse it.
- Orientation: a yaw about z (ENU, rad) as the quaternion (0, 0, sin(yaw/2), cos(yaw/2));
  `yaw_round_trip` is what a receiver decodes, which the batch path applies too.
"""

from __future__ import annotations

import math

import numpy as np

DIM = 6  # x, y, z, roll, pitch, yaw
UNKNOWN_VAR = 1e6  # variance of a dimension the stage does not estimate (m^2 or rad^2)
IX, IXY, IYX, IY = 0, 1, DIM, DIM + 1  # the horizontal 2x2 block
IZ = 2 * DIM + 2
IROLL, IPITCH, IYAW = 3 * DIM + 3, 4 * DIM + 4, 5 * DIM + 5


def floor_to_z(floor, floor_height_m: float):
    """z (m) of a floor in the map frame (scalar or array)."""
    return np.asarray(floor, dtype=float) * floor_height_m


def z_to_floor(z, floor_height_m: float):
    """The floor whose z is nearest to z (int, or an int array)."""
    f = np.rint(np.asarray(z, dtype=float) / floor_height_m).astype(int)
    return int(f) if f.ndim == 0 else f


def floor_prob_to_z_var(p: float, floor_height_m: float) -> float:
    return (1.0 - float(p)) * floor_height_m * floor_height_m


def z_var_to_floor_prob(var_z: float, floor_height_m: float) -> float:
    return 1.0 - float(var_z) / (floor_height_m * floor_height_m)


def floor_prob_round_trip(p: float, floor_height_m: float) -> float:
    """The floor probability that a receiver decodes from a fix published with p."""
    return z_var_to_floor_prob(floor_prob_to_z_var(p, floor_height_m), floor_height_m)


def pose_covariance(cov_xy, z_var: float, yaw_var: float = UNKNOWN_VAR) -> list[float]:
    """The 36 covariance values of a pose with horizontal covariance cov_xy (2x2)."""
    cov = np.zeros(DIM * DIM)
    cov[[IROLL, IPITCH]] = UNKNOWN_VAR
    c = np.asarray(cov_xy, dtype=float).reshape(2, 2)
    cov[IX], cov[IXY], cov[IYX], cov[IY] = c[0, 0], c[0, 1], c[1, 0], c[1, 1]
    cov[IZ], cov[IYAW] = z_var, yaw_var
    return cov.tolist()


def horizontal_covariance(cov36) -> np.ndarray:
    """The 2x2 horizontal block of 36 covariance values."""
    cov = np.asarray(cov36, dtype=float)
    return np.array([[cov[IX], cov[IXY]], [cov[IYX], cov[IY]]])


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by yaw (rad) about z."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """The yaw (rad, in (-pi, pi]) of a quaternion (its rotation about z)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_round_trip(yaw: float) -> float:
    """The yaw a receiver decodes from a pose published with `yaw` (NaN stays NaN)."""
    return yaw if math.isnan(yaw) else quaternion_to_yaw(*yaw_to_quaternion(yaw))
