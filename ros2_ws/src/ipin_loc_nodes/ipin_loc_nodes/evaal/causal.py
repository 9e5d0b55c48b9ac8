"""The causal estimate for a trial time T from the graph's rows (pure: no ROS).

The fusion's rows lie on the grid quantize(t0 + k * period); the last one the lines before T
can give is at `last_grid_time(t0, period, e)`, e the end of the last IMU window closed
(core.windows.last_closed_window_end). `extrapolate` carries it on to T with its last step.

The lines before T can close the IMU window ending at e only when T >= e + WINDOW_MARGIN_S:
a window interpolates its last sample time (e - 1/rate) from the IMU sample at or after e,
and the converter publishes an accelerometer sample only with the gyro/AHRS sample at or
after it (about 0.02-0.06 s after e in the logs). `aligned_horizon` picks the one horizon
that puts every later T (at horizons of the window stride) on e + WINDOW_MARGIN_S, so the
newest row T can have is never older than the fusion grid's offset from the window grid
(plus the margin), instead of a whole stride.
"""

from __future__ import annotations

import math

from ipin_loc_msgs_py.stamps import quantize_seconds

from ipin_loc_nodes.core.types import MapPose

_GRID_EPS = 1e-6
MAX_EXTRAPOLATION_S = 1.5  # carry the last step on for at most this long
WINDOW_MARGIN_S = 0.08  # after a window end, the lines that close it (99.9 % of the windows
# of the 12 validation logs: the IMU sample at or after e with its gyro/AHRS partners)


def extrapolate(rows: list[MapPose], t: float, max_s: float = MAX_EXTRAPOLATION_S) -> MapPose:
    """The pose at t from the last row at or before t, carried on with the velocity of its
    last step (rows: increasing t, at least one)."""
    i = len(rows) - 1
    while i > 0 and rows[i].t > t + 1e-9:
        i -= 1
    last = rows[i]
    dt = min(max(t - last.t, 0.0), max_s)
    if i == 0 or dt == 0.0:
        return MapPose(t, last.x, last.y, last.floor)
    prev = rows[i - 1]
    step = last.t - prev.t
    vx, vy = (last.x - prev.x) / step, (last.y - prev.y) / step
    return MapPose(t, last.x + vx * dt, last.y + vy * dt, last.floor)


def last_grid_time(t0: float, period_s: float, t: float) -> float | None:
    """The last output grid time quantize(t0 + k * period) <= t (None: before t0)."""
    if t < t0:
        return None
    k = int((t - t0) / period_s) + 1
    while k > 0 and quantize_seconds(t0 + k * period_s) > t:
        k -= 1
    return quantize_seconds(t0 + k * period_s)


def aligned_horizon(t: float, stride_s: float, margin_s: float = WINDOW_MARGIN_S) -> float:
    """The horizon (0 < h <= stride) from trial time t to the next time k * stride + margin
    after t (on the window grid of core.windows, plus the margin)."""
    k = math.floor((t - margin_s) / stride_s + _GRID_EPS) + 1
    return round(quantize_seconds(k * stride_s + margin_s) - t, 6)
