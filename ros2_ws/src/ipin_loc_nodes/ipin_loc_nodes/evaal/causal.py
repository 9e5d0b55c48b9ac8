"""The causal estimate for a trial time T from the graph's rows (pure: no ROS).

The fusion's rows lie on the grid quantize(t0 + k * period); the last one the lines before T
can give is at `last_grid_time(t0, period, e)`, e the end of the last IMU window closed
(core.windows.last_closed_window_end). `extrapolate` carries it on to T with its last step.
"""

from __future__ import annotations

from ipin_loc_msgs_py.stamps import quantize_seconds

from ipin_loc_nodes.core.types import MapPose

MAX_EXTRAPOLATION_S = 1.5  # carry the last step on for at most this long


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
