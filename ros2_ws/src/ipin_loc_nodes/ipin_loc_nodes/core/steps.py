"""Step detection on the acceleration norm: the peaks that the Weinberg PDR counts and the
step-following pseudo labels follow."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.signal import butter, find_peaks, sosfiltfilt

GRAVITY = 9.80665


@dataclass(frozen=True)
class StepDetectorConfig:
    """Peaks of the low-passed |a|: above gravity + min_height, prominence, spacing."""

    lowpass_hz: float = 3.0
    min_height: float = 0.3  # m/s^2 above gravity
    prominence: float = 1.0  # m/s^2
    min_interval_s: float = 0.3
    amplitude_half_s: float = 0.35  # a_max - a_min of a step over +- this around its peak


@lru_cache(maxsize=16)
def _lowpass_sos(rate_hz: float, cutoff_hz: float) -> np.ndarray:
    """The filter design, made once per rate (designing it for every window cost more than
    the filtering); callers get a copy, as scipy's filter wants a writable array."""
    return butter(4, cutoff_hz, fs=rate_hz, output='sos')


def _lowpass(acc_norm: np.ndarray, rate_hz: float, cutoff_hz: float) -> np.ndarray:
    return sosfiltfilt(_lowpass_sos(float(rate_hz), float(cutoff_hz)).copy(),
                       np.asarray(acc_norm, dtype=float))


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
