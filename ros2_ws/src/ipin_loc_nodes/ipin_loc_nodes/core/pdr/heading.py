"""The phone heading of each stride: the AHRS yaw, or the gyroscope-integrated yaw.

The AHRS orientation of the logs is magnetometer-referenced, and indoors its yaw error depends
on where the walker is (-25 to +3 degrees per trial on the validation split: magnetic
disturbances). The gyroscope does not see the magnetic field: rotated into the earth frame with
the AHRS orientation (whose tilt comes from gravity and is good), its vertical component is the
yaw rate, and integrating it gives a relative heading whose error grows only slowly (gyro bias),
like Android's game rotation vector. `HeadingTracker` follows one log's windows in order:

- source 'ahrs': the stride's AHRS heading (`core.windows.window_heading`), as before;
- source 'gyro': the previous heading plus the integrated yaw rate over the stride, blended
  toward the AHRS heading with time constant `gyro_blend_tau_s` (a complementary filter: the
  gyroscope for the short term, the magnetometer-referenced yaw for the long term); 0 means no
  blend: pure gyroscope, whose absolute offset is the first window's AHRS heading and is left to
  the fusion's heading-bias state (`core.fusion.filter`).

It restarts from the AHRS heading on the first window and after a hole in the windows (a
skipped window), so the same windows give the same headings in the node and the batch path.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ipin_loc_nodes.core.settings import setting
from ipin_loc_nodes.core.windows import GYRO, QUAT, WindowConfig, window_heading

SOURCES = ('ahrs', 'gyro')


@dataclass(frozen=True)
class HeadingConfig:
    """The PDR's phone heading; each field's description is its node parameter's."""

    source: str = setting(
        'gyro', "Phone heading of each stride: 'ahrs' (the AHRS yaw of the stride) or 'gyro' "
        '(the gyroscope yaw rate in the earth frame integrated from stride to stride, blended '
        'toward the AHRS yaw); must match the model to reproduce `ipin-loc run --batch`.')
    gyro_blend_tau_s: float = setting(
        2.0, "Time constant of the gyro heading's blend toward the AHRS yaw (s); 0: pure "
        "gyroscope, the absolute offset left to the fusion's heading-bias state.")

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f'heading source must be one of {SOURCES}, got {self.source!r}')
        if not self.gyro_blend_tau_s >= 0:
            raise ValueError(f'gyro_blend_tau_s must be >= 0, got {self.gyro_blend_tau_s}')

    def to_dict(self) -> dict:
        return asdict(self)


def wrap_angle(a: float) -> float:
    """Angle in [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def earth_yaw_rate(data: np.ndarray) -> np.ndarray:
    """Yaw rate (rad/s, CCW about up) at each sample of a window (16, n): the gyroscope
    (phone frame) rotated into ENU by the AHRS quaternion, vertical component."""
    x, y, z, w = np.asarray(data[QUAT], dtype=np.float64)
    gx, gy, gz = np.asarray(data[GYRO][:3], dtype=np.float64)
    # Third row of the rotation matrix of q (phone -> ENU).
    return (2.0 * (x * z - w * y) * gx + 2.0 * (y * z + w * x) * gy
            + (1.0 - 2.0 * (x * x + y * y)) * gz)


class HeadingTracker:
    """The heading (rad, CCW from east) of the phone's +y axis over each window's stride
    samples [lo, hi), for one log's windows in order (window ends stride_s apart)."""

    def __init__(self, config: HeadingConfig, window: WindowConfig, lo: int, hi: int) -> None:
        if not 0 <= lo < hi <= window.n_samples:
            raise ValueError(f'stride samples [{lo}, {hi}) outside a window of '
                             f'{window.n_samples}')
        self.config = config
        self.window = window
        self.lo, self.hi = lo, hi
        self._alpha = (1.0 - math.exp(-window.stride_s / config.gyro_blend_tau_s)
                       if config.gyro_blend_tau_s > 0 else 0.0)
        self._t_end: float | None = None
        self._heading = 0.0
        self.restarts = 0

    def update(self, t_end: float, data: np.ndarray) -> float:
        ahrs = window_heading(data[:, self.lo:self.hi])
        if self.config.source == 'ahrs':
            return ahrs
        consecutive = (self._t_end is not None
                       and abs(t_end - self._t_end - self.window.stride_s) < 1e-6)
        if not consecutive:
            self.restarts += 1
            self._heading = ahrs
        else:
            rate = earth_yaw_rate(data[:, self.lo:self.hi])
            h = self._heading + float(np.sum(rate)) / self.window.rate_hz
            self._heading = wrap_angle(h + self._alpha * wrap_angle(ahrs - h))
        self._t_end = float(t_end)
        return self._heading
