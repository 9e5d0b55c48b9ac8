"""Classic PDR baseline: step detection on |a|, Weinberg step length, AHRS heading.

Streams on the same IMU windows as the deep PDR and gives the same `PdrStep`s at the same
stamps (window ends), so both go through the same integrator and filter. Each window counts the
steps whose peak lies in [t_end - stride - lag, t_end - lag): consecutive windows tile time, so
a step is counted once, and every counted peak has `lag` seconds of signal after it.
Step length L = K * (a_max - a_min) ** 0.25 (Weinberg 2002), K fitted on training logs
(`offline.pdr_training.fit_weinberg`); heading = phone +y axis heading + the constant offset
fitted on training logs.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from ipin_loc_nodes.core.pdr.heading import HeadingConfig, HeadingTracker
from ipin_loc_nodes.core.steps import StepDetectorConfig, detect_steps
from ipin_loc_nodes.core.types import PdrStep
from ipin_loc_nodes.core.windows import ACC_NORM_ROW, ImuWindow, WindowConfig, window_heading


@dataclass(frozen=True)
class WeinbergPdrConfig:
    k_weinberg: float = 0.45
    heading_offset: float = 0.0  # rad, added to the phone heading
    lag_s: float = 0.25
    step_var: float = 0.01  # m^2 per step and axis, for PdrStep.var
    window: WindowConfig = WindowConfig()
    steps: StepDetectorConfig = StepDetectorConfig()
    heading: HeadingConfig = HeadingConfig(source='ahrs')
    heading_map: dict | None = field(default=None, compare=False)  # HeadingMap.to_dict()
    fit_info: dict = field(default_factory=dict, compare=False)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> WeinbergPdrConfig:
        d = dict(d)
        d['window'] = WindowConfig(**d.get('window', {}))
        d['steps'] = StepDetectorConfig(**d.get('steps', {}))
        d['heading'] = HeadingConfig(**d.get('heading', {'source': 'ahrs'}))
        return cls(**d)


class WeinbergPdr:
    """Weinberg PDR, one window at a time: `step(window) -> PdrStep` (displacement in map axes)."""

    def __init__(self, config: WeinbergPdrConfig = WeinbergPdrConfig()) -> None:
        self.config = config
        w = config.window
        n = w.n_samples
        lag = int(round(config.lag_s * w.rate_hz))
        stride = int(round(w.stride_s * w.rate_hz))
        self._lo, self._hi = n - stride - lag, n - lag
        if self._lo < 0:
            raise ValueError(f'window too short for stride + lag: {config}')
        self.n_steps = 0
        self.tracker = HeadingTracker(config.heading, w, self._lo, self._hi)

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
        yaw = self.tracker.update(window.t_end, window.data) + self.config.heading_offset
        return PdrStep(dx=length * math.cos(yaw), dy=length * math.sin(yaw),
                       walking_prob=1.0 if n else 0.0, var=n * self.config.step_var)
