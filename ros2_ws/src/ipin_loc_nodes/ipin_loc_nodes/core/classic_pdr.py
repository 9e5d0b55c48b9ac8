"""Classic PDR baseline: step detection on |a|, Weinberg step length, AHRS heading.

Streams on the same IMU windows as the deep PDR and gives the same `PdrStep`s at the same
stamps (window ends), so both go through the same integrator and filter. Each window counts the
steps whose peak lies in [t_end - stride - lag, t_end - lag): consecutive windows tile time, so
a step is counted once, and every counted peak has `lag` seconds of signal after it.
Step length L = K * (a_max - a_min) ** 0.25 (Weinberg 2002), K fitted on training logs;
heading = phone +y axis heading + the constant offset fitted on training logs.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.signal import butter, find_peaks, sosfiltfilt

from ipin_loc_msgs_py.local_frame import LocalFrame

from ipin_loc_nodes.core.deep_pdr import PdrStep
from ipin_loc_nodes.core.getsensordata import SensorLog
from ipin_loc_nodes.core.imu_windows import (ACC_NORM_ROW, ImuWindow, WindowConfig,
                                             window_heading, windows_from_streams)
from ipin_loc_nodes.core.sensor_streams import imu_stream, mag_stream

GRAVITY = 9.80665


@dataclass(frozen=True)
class StepDetectorConfig:
    """Peaks of the low-passed |a|: above gravity + min_height, prominence, spacing."""

    lowpass_hz: float = 3.0
    min_height: float = 0.3  # m/s^2 above gravity
    prominence: float = 1.0  # m/s^2
    min_interval_s: float = 0.3
    amplitude_half_s: float = 0.35  # a_max - a_min of a step over +- this around its peak


def _lowpass(acc_norm: np.ndarray, rate_hz: float, cutoff_hz: float) -> np.ndarray:
    sos = butter(4, cutoff_hz, fs=rate_hz, output='sos')
    return sosfiltfilt(sos, np.asarray(acc_norm, dtype=float))


def detect_steps(acc_norm: np.ndarray, rate_hz: float,
                 config: StepDetectorConfig = StepDetectorConfig()
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Step peaks in an evenly sampled |a| signal: (sample indices, a_max - a_min per step)."""
    if len(acc_norm) < 30:
        raise ValueError(f'step detection needs at least 30 samples, got {len(acc_norm)}')
    filt = _lowpass(acc_norm, rate_hz, config.lowpass_hz)
    peaks, _ = find_peaks(filt, height=GRAVITY + config.min_height,
                          prominence=config.prominence,
                          distance=max(1, int(round(config.min_interval_s * rate_hz))))
    half = max(1, int(round(config.amplitude_half_s * rate_hz)))
    amp = np.array([np.ptp(filt[max(p - half, 0):p + half + 1]) for p in peaks])
    return peaks, amp


def step_times(log: SensorLog, rate_hz: float = 50.0,
               config: StepDetectorConfig = StepDetectorConfig()) -> np.ndarray:
    """Times of the steps of a whole log (|a| resampled to `rate_hz` first)."""
    imu = imu_stream(log)
    if len(imu.t) < 2:
        return np.empty(0)
    grid = np.arange(imu.t[0], imu.t[-1], 1.0 / rate_hz)
    acc_norm = np.interp(grid, imu.t, np.linalg.norm(imu.accel, axis=1))
    peaks, _ = detect_steps(acc_norm, rate_hz, config)
    return grid[peaks]


@dataclass(frozen=True)
class ClassicPdrConfig:
    k_weinberg: float = 0.45
    heading_offset: float = 0.0  # rad, added to the phone heading
    lag_s: float = 0.25
    step_var: float = 0.01  # m^2 per step and axis, for PdrStep.var
    window: WindowConfig = WindowConfig()
    steps: StepDetectorConfig = StepDetectorConfig()
    fit_info: dict = field(default_factory=dict, compare=False)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ClassicPdrConfig:
        d = dict(d)
        d['window'] = WindowConfig(**d.get('window', {}))
        d['steps'] = StepDetectorConfig(**d.get('steps', {}))
        return cls(**d)


class ClassicPdr:
    """Weinberg PDR, one window at a time: `step(window) -> PdrStep` (displacement in map axes)."""

    def __init__(self, config: ClassicPdrConfig = ClassicPdrConfig()) -> None:
        self.config = config
        w = config.window
        n = w.n_samples
        lag = int(round(config.lag_s * w.rate_hz))
        stride = int(round(w.stride_s * w.rate_hz))
        self._lo, self._hi = n - stride - lag, n - lag
        if self._lo < 0:
            raise ValueError(f'window too short for stride + lag: {config}')
        self.n_steps = 0

    def step_units(self, data: np.ndarray) -> tuple[int, float]:
        """Steps counted in this window and their sum of (a_max - a_min) ** 0.25."""
        peaks, amp = detect_steps(data[ACC_NORM_ROW], self.config.window.rate_hz,
                                  self.config.steps)
        mine = (peaks >= self._lo) & (peaks < self._hi)
        return int(mine.sum()), float(np.sum(amp[mine] ** 0.25))

    def phone_heading(self, data: np.ndarray) -> float:
        """Heading of the phone over the samples whose steps this window counts."""
        return window_heading(data[:, self._lo:self._hi])

    def step(self, window: ImuWindow) -> PdrStep:
        n, units = self.step_units(window.data)
        self.n_steps += n
        length = self.config.k_weinberg * units
        yaw = self.phone_heading(window.data) + self.config.heading_offset
        return PdrStep(dx=length * math.cos(yaw), dy=length * math.sin(yaw),
                       walking_prob=1.0 if n else 0.0, var=n * self.config.step_var)


def fit_classic_pdr(logs: list[SensorLog], frame: LocalFrame,
                    base: ClassicPdrConfig = ClassicPdrConfig(), progress=print
                    ) -> ClassicPdrConfig:
    """Fit K (median over logs of path length / Weinberg units between landmarks) and the heading
    offset (pseudo-label displacement bearings vs phone heading) on training logs."""
    from ipin_loc_nodes.core.landmarks import landmarks_of
    from ipin_loc_nodes.core.pseudo_labels import fit_heading_offset, window_labels

    pdr = ClassicPdr(base)
    k_logs = []
    headings, disps, walks = [], [], []
    for log in logs:
        windows = windows_from_streams(imu_stream(log), mag_stream(log), base.window)
        lm = landmarks_of(log, frame)
        if len(lm) < 2 or not windows:
            continue
        t_end = np.array([w.t_end for w in windows])
        # Steps counted by window k peak in [t_end - stride - lag, t_end - lag).
        t_mid = t_end - base.lag_s - base.window.stride_s / 2
        units = np.array([pdr.step_units(w.data)[1] for w in windows])
        seg = np.searchsorted(lm.t, t_mid) - 1
        inside = (seg >= 0) & (seg < len(lm) - 1)
        units_sum = float(units[inside].sum())
        if units_sum > 0:
            k_logs.append(float(np.sum(np.linalg.norm(np.diff(lm.xy, axis=0), axis=1)))
                          / units_sum)
        labels = window_labels(log, frame, t_end, base.window.stride_s)
        headings.append(np.array([pdr.phone_heading(w.data) for w in windows])[labels.valid])
        disps.append(labels.disp[labels.valid])
        walks.append(labels.walking[labels.valid])
    if not k_logs:
        raise ValueError('fit_classic_pdr: no steps between landmarks in the training logs')
    k = float(np.median(k_logs))  # median over logs: stairs trials have short 2-D steps
    offset = fit_heading_offset(np.concatenate(headings), np.concatenate(disps),
                                np.concatenate(walks))
    progress(f'classic PDR fit: K = {k:.3f}, heading offset = {math.degrees(offset):.1f} deg '
             f'({len(headings)} logs)')
    return ClassicPdrConfig(k_weinberg=k, heading_offset=offset, lag_s=base.lag_s,
                            step_var=base.step_var, window=base.window, steps=base.steps,
                            fit_info={'n_logs': len(headings), 'k_per_log': k_logs})
