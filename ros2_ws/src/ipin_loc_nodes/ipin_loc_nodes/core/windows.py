"""Fixed-rate IMU windows on an absolute time grid, built one sensor sample at a time.

A window ends at t_end = k * stride_s (quantized like a header stamp) and covers
[t_end - window_s, t_end) resampled to `rate_hz` by linear interpolation; the magnetometer is
resampled `mag_delay_s` earlier. It is emitted as soon as the IMU stream has a sample at or after
t_end and the magnetometer one at or after t_end - mag_delay_s, so what comes out depends only on
the data, never on how the two streams interleave. The delay (50 ms, 2.5 periods of a 50 Hz
magnetometer) means the window no longer waits for the magnetometer sample after t_end, which
comes up to one magnetometer period after the IMU sample: the IMU sample closes the window.
Rows of `ImuWindow.data` (float32, (16, n)): acc x, y, z, |a| (m/s^2); gyro x, y, z, |g|
(rad/s); mag x, y, z, |m| (uT); AHRS quaternion x, y, z, w (phone -> ENU).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from ipin_loc_msgs_py.stamps import quantize_seconds

N_CHANNELS = 16
ACC, GYRO, MAG, QUAT = slice(0, 4), slice(4, 8), slice(8, 12), slice(12, 16)
ACC_NORM_ROW = 3
T_TO_UT = 1e6
# Grid indices are computed from times with this slack so that k * stride lands on k.
_GRID_EPS = 1e-6


@dataclass(frozen=True)
class WindowConfig:
    """rate_hz: resampling rate; window_s: window length; stride_s: spacing of window ends;
    max_gap_s: a window whose data has a larger hole than this is skipped (and counted);
    mag_delay_s: the magnetometer rows are sampled this much earlier than the IMU rows."""

    rate_hz: float = 50.0
    window_s: float = 1.0
    stride_s: float = 0.5
    max_gap_s: float = 0.2
    mag_delay_s: float = 0.05

    def __post_init__(self) -> None:
        if self.rate_hz <= 0 or self.window_s <= 0 or self.stride_s <= 0 or self.max_gap_s <= 0:
            raise ValueError(f'WindowConfig values must be positive: {self}')
        if not 0.0 <= self.mag_delay_s < self.window_s:
            raise ValueError(f'mag_delay_s must be in [0, window_s): {self}')
        if abs(self.n_samples - self.window_s * self.rate_hz) > 1e-6:
            raise ValueError(f'window_s * rate_hz must be an integer: {self}')

    @property
    def n_samples(self) -> int:
        return int(round(self.window_s * self.rate_hz))

    def grid(self, t_end: float) -> np.ndarray:
        """Sample times of the window ending at t_end: n points in [t_end - window_s, t_end)."""
        return t_end - self.window_s + np.arange(self.n_samples) / self.rate_hz


@dataclass(frozen=True)
class ImuWindow:
    t_end: float
    data: np.ndarray  # float32 (16, n_samples)


class _Buffer:
    """Samples of one stream in arrival order (non-decreasing time), trimmed from the front."""

    def __init__(self, width: int, name: str) -> None:
        self.name = name
        self.t: list[float] = []
        self.v: list[np.ndarray] = []
        self.width = width
        self.first_t: float | None = None

    def add(self, t: float, values: np.ndarray) -> None:
        if self.t and t < self.t[-1]:
            raise ValueError(f'{self.name} sample at t={t} is older than the previous one '
                             f'(t={self.t[-1]}): streams must be in time order')
        if values.shape != (self.width,):
            raise ValueError(f'{self.name} sample must have {self.width} values, got '
                             f'shape {values.shape}')
        if self.first_t is None:
            self.first_t = t
        self.t.append(t)
        self.v.append(values)

    @property
    def last_t(self) -> float:
        return self.t[-1] if self.t else -math.inf

    def span(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """Samples from the last one at or before t0 to the first one at or after t1."""
        times = np.asarray(self.t)
        lo = max(int(np.searchsorted(times, t0, side='right')) - 1, 0)
        hi = int(np.searchsorted(times, t1, side='left'))
        return times[lo:hi + 1], np.asarray(self.v[lo:hi + 1])

    def trim_before(self, t0: float) -> None:
        """Drop samples not needed for windows starting at or after t0 (keep one before)."""
        times = np.asarray(self.t)
        lo = max(int(np.searchsorted(times, t0, side='right')) - 1, 0)
        if lo:
            del self.t[:lo]
            del self.v[:lo]


def _interp(grid: np.ndarray, t: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(grid, t, v[:, k]) for k in range(v.shape[1])])


def _interp_quat(grid: np.ndarray, t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Component-wise linear interpolation with neighbours on one hemisphere, renormalised."""
    q = q.copy()
    for i in range(1, len(q)):  # q and -q are the same rotation: keep consecutive ones close
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    out = _interp(grid, t, q)
    norm = np.linalg.norm(out, axis=0, keepdims=True)
    out = out / np.where(norm > 0, norm, 1.0)
    return np.where(out[3:4] < 0, -out, out)  # w >= 0 as in the stream


def first_window_k(cfg: WindowConfig, first_imu: float, first_mag: float) -> int:
    """Grid index of the first window: the first one that starts after both streams have."""
    start = max(first_imu, first_mag + cfg.mag_delay_s) + cfg.window_s
    return math.ceil(start / cfg.stride_s - _GRID_EPS)


def last_closed_window_end(cfg: WindowConfig, first_imu: float, first_mag: float,
                           last_imu: float, last_mag: float) -> float | None:
    """t_end of the last window a WindowBuffer fed with IMU samples first_imu..last_imu and
    magnetometer samples first_mag..last_mag has closed (emitted, or skipped for a gap);
    None before the first. What a live source knows the windower has done with its data."""
    k_first = first_window_k(cfg, first_imu, first_mag)
    bound = min(last_imu, last_mag + cfg.mag_delay_s)
    k = math.floor(bound / cfg.stride_s + _GRID_EPS)
    while k >= k_first and (quantize_seconds(k * cfg.stride_s) > last_imu or
                            quantize_seconds(k * cfg.stride_s) - cfg.mag_delay_s > last_mag):
        k -= 1
    return quantize_seconds(k * cfg.stride_s) if k >= k_first else None


class WindowBuffer:
    """Streaming windower: feed samples of each stream in time order, collect windows.

    `skipped_gaps` counts windows dropped because a stream had a hole > max_gap_s in them.
    """

    def __init__(self, config: WindowConfig = WindowConfig()) -> None:
        self.config = config
        self._imu = _Buffer(10, 'IMU')
        self._mag = _Buffer(3, 'magnetometer')
        self._next_k: int | None = None
        self._next_t_end = math.inf
        self.skipped_gaps = 0
        self.emitted = 0

    def add_imu(self, t: float, accel, gyro, quat_xyzw) -> list[ImuWindow]:
        values = np.concatenate([np.asarray(accel, float), np.asarray(gyro, float),
                                 np.asarray(quat_xyzw, float)])
        self._imu.add(float(t), values)
        return self._drain()

    def add_mag(self, t: float, field_tesla) -> list[ImuWindow]:
        self._mag.add(float(t), np.asarray(field_tesla, float) * T_TO_UT)
        return self._drain()

    def _t_end(self, k: int) -> float:
        return quantize_seconds(k * self.config.stride_s)

    def _drain(self) -> list[ImuWindow]:
        cfg = self.config
        if self._imu.first_t is None or self._mag.first_t is None:
            return []
        if self._next_k is None:
            self._next_k = first_window_k(cfg, self._imu.first_t, self._mag.first_t)
            self._next_t_end = self._t_end(self._next_k)
        out = []
        while True:
            t_end = self._next_t_end  # computed once per window, not once per sample
            if self._imu.last_t < t_end or self._mag.last_t < t_end - cfg.mag_delay_s:
                break
            window = self._make(t_end)
            if window is None:
                self.skipped_gaps += 1
                hole = self._windows_in_hole(self._next_k)  # a jump: skip them at once
                self.skipped_gaps += hole
                self._next_k += hole
            else:
                out.append(window)
                self.emitted += 1
            self._next_k += 1
            self._next_t_end = self._t_end(self._next_k)
            next_start = self._next_t_end - cfg.window_s
            self._imu.trim_before(next_start)
            self._mag.trim_before(next_start - cfg.mag_delay_s)
        return out

    def _windows_in_hole(self, k: int) -> int:
        """How many windows after the skipped window k a hole in a stream skips too, among
        those the data already reaches: they are counted at once, not made one by one (a
        stream that jumps by 1e9 s would otherwise cost 2e9 windows)."""
        cfg = self.config
        last = k
        for buf, offset in ((self._imu, 0.0), (self._mag, cfg.mag_delay_s)):
            i = bisect.bisect_left(buf.t, self._t_end(k) - offset)
            if not 0 < i < len(buf.t) or buf.t[i] - buf.t[i - 1] <= cfg.max_gap_s:
                continue
            after = buf.t[i]  # a window ending at or before it (for this stream) spans the hole
            bound = min(after + offset, self._imu.last_t, self._mag.last_t + cfg.mag_delay_s)
            j = max(math.floor(bound / cfg.stride_s + _GRID_EPS) + 1, k)
            while j > k and not self._in_hole(j, after, offset):
                j -= 1
            last = max(last, j)
        return last - k if last - k > 1 else 0  # a window or two: the loop makes them

    def _in_hole(self, j: int, after: float, offset: float) -> bool:
        """Window j is reached (both streams are past it) and spans the hole before `after`."""
        t_end = self._t_end(j)
        return (t_end - offset <= after and self._imu.last_t >= t_end
                and self._mag.last_t >= t_end - self.config.mag_delay_s)

    def _make(self, t_end: float) -> ImuWindow | None:
        cfg = self.config
        grid = cfg.grid(t_end)
        t_imu, v_imu = self._imu.span(grid[0], t_end)
        mag_grid = grid - cfg.mag_delay_s
        t_mag, v_mag = self._mag.span(mag_grid[0], t_end - cfg.mag_delay_s)
        for t, g in ((t_imu, grid), (t_mag, mag_grid)):
            if t[0] > g[0] or np.max(np.diff(t), initial=0.0) > cfg.max_gap_s:
                return None
        acc = _interp(grid, t_imu, v_imu[:, 0:3])
        gyro = _interp(grid, t_imu, v_imu[:, 3:6])
        mag = _interp(mag_grid, t_mag, v_mag)
        quat = _interp_quat(grid, t_imu, v_imu[:, 6:10])
        data = np.empty((N_CHANNELS, cfg.n_samples), dtype=np.float32)
        for rows, vec in ((ACC, acc), (GYRO, gyro), (MAG, mag)):
            data[rows.start:rows.start + 3] = vec
            data[rows.start + 3] = np.linalg.norm(vec, axis=0)
        data[QUAT] = quat
        return ImuWindow(t_end=t_end, data=data)


def windows_from_streams(imu, mag, config: WindowConfig = WindowConfig(),
                         windower: WindowBuffer | None = None) -> list[ImuWindow]:
    """Batch path: feed whole streams (`data.sensor_streams.ImuStream` and `MagStream`, or
    anything with their arrays), merged in time order (IMU first on ties), to the streaming
    windower. Pass `windower` to read its gap count afterwards."""
    windower = windower or WindowBuffer(config)
    order = np.argsort(np.concatenate([imu.t, mag.t]), kind='stable')
    n_imu = len(imu.t)
    out: list[ImuWindow] = []
    for i in order:
        if i < n_imu:
            out += windower.add_imu(imu.t[i], imu.accel[i], imu.gyro[i], imu.quat[i])
        else:
            j = i - n_imu
            out += windower.add_mag(mag.t[j], mag.field_t[j])
    return out


def window_heading(data: np.ndarray, last_n: int | None = None) -> float:
    """Heading (rad, CCW from east) of the phone's forward (+y) axis projected on the
    horizontal plane, circular mean over the last `last_n` samples (default: whole window).

    A phone held in front of the chest points +y roughly where the walker goes; the constant
    offset between the two is fitted on training data (`pseudo_labels.fit_heading_offset`).
    """
    q = np.asarray(data[QUAT], dtype=float)
    if last_n is not None:
        q = q[:, -last_n:]
    x, y, z, w = q
    # Second column of the rotation matrix (phone +y in ENU), its east and north parts.
    east = 2.0 * (x * y - w * z)
    north = 1.0 - 2.0 * (x * x + z * z)
    return float(math.atan2(np.sum(north), np.sum(east)))


def recurrence_plots(data: np.ndarray, eps: float = 0.5, mean: np.ndarray | None = None,
                     std: np.ndarray | None = None) -> np.ndarray:
    """Recurrence plots R_ij = Theta(eps - |v_i - v_j|) of every channel: (C, n, n) float32.

    Channels are standardised first, with the given per-channel mean/std (the training stats
    stored with a model) or, by default, the window's own; eps is in standard deviations, so
    eps = 0.5 marks two instants as recurrent when they differ by under half a std.
    """
    v = np.asarray(data, dtype=np.float64)
    if mean is None or std is None:
        mean = v.mean(axis=1)
        std = v.std(axis=1)
    std = np.where(np.asarray(std) > 1e-9, std, 1.0)
    z = (v - np.asarray(mean)[:, None]) / np.asarray(std)[:, None]
    dist = np.abs(z[:, :, None] - z[:, None, :])
    return (dist <= eps).astype(np.float32)
