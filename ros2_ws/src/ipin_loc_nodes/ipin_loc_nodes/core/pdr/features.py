"""Deep PDR input: a window in the frame of the phone's own heading, normalised.

Heading frame: the network never sees the absolute heading. Its input (`pdr_features`) is the
window with acceleration and rotation rate rotated into the frame of the window's phone heading
h (heading of the phone's +y axis over the stride, `core.windows.window_heading`), the
orientation relative to h, and |m|; it predicts the stride's displacement in that frame
(forward, left). A world-frame variant was not tried: with the absolute heading in the input a
network can only learn the training routes. The map displacement is that vector rotated by
h + offset, where the constant offset (fitted on the training logs by
`offline.pseudo_labels.fit_heading_offset`) absorbs how the phone is held and the magnetic
declination.
"""

from __future__ import annotations

import math

import numpy as np

from ipin_loc_nodes.core.pdr.heading import earth_yaw_rate
from ipin_loc_nodes.core.windows import ACC, GYRO, MAG, QUAT, window_heading

MIN_ACC_STD = 0.1  # m/s^2: below this a window is standing still, do not amplify noise
FEATURES = 'heading_frame_normalised_v2'  # stored in meta: what pdr_features computes
N_FEATURES = 13  # heading-frame acc xyz, |a|, gyro xyz, |g|; |m|; heading-relative quat xyzw


def _quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (3, n) by unit quaternions q (4, n) x, y, z, w."""
    u, w = q[:3], q[3]
    t = 2.0 * np.cross(u, v, axis=0)
    return v + w * t + np.cross(u, t, axis=0)


def pdr_features(data: np.ndarray, stride_n: int) -> tuple[np.ndarray, float]:
    """Window (16, n) -> heading-free network input (13, n) float32 and the phone heading h.

    Acceleration and rotation rate are expressed in the heading frame (forward = phone heading,
    up = up), so the input does not depend on how the phone is held or where it points. The
    acceleration rows lose their window mean and are scaled by the window's std of |a|, and |m|
    loses its mean: the two phones of the data differ in gravity scale, dynamics amplitude and
    magnetometer calibration, and without this the network underestimated the distance on the
    phone it saw less in training (validation split, benchmarks/eval_pdr.py)."""
    h = window_heading(data, last_n=stride_n)
    qx, qy, qz, qw = np.asarray(data[QUAT], dtype=np.float64)
    s, c = math.sin(-h / 2.0), math.cos(-h / 2.0)  # q_rel = rot_z(-h) * q
    q_rel = np.stack([c * qx - s * qy, c * qy + s * qx, c * qz + s * qw, c * qw - s * qz])
    q_rel = np.where(q_rel[3:4] < 0, -q_rel, q_rel)
    acc = _quat_rotate(q_rel, np.asarray(data[ACC][:3], np.float64))
    gyro = _quat_rotate(q_rel, np.asarray(data[GYRO][:3], np.float64))
    acc = np.concatenate([acc, data[ACC][3:4]])
    acc -= acc.mean(axis=1, keepdims=True)
    acc /= max(float(acc[3].std()), MIN_ACC_STD)
    mag = data[MAG][3:4] - data[MAG][3:4].mean()
    out = np.concatenate([acc, gyro, data[GYRO][3:4], mag, q_rel])
    return out.astype(np.float32), h


# --- the segment model's extra inputs ---------------------------------------------------------

SIDE = ('log_acc_norm_std', 'log1p_step_units', 'n_steps', 'gyro_norm_mean')
N_SIDE = len(SIDE)


def side_features(data: np.ndarray, step_units: float, n_steps: int) -> np.ndarray:
    """Scalars of a window that the normalised features lose (N_SIDE,) float32: the amplitude
    of |a| (log of its std), the classic PDR's step units and count over the stride, and the
    mean rotation rate."""
    return np.array([math.log(max(float(np.std(data[ACC][3])), MIN_ACC_STD)),
                     math.log1p(step_units), float(n_steps), float(np.mean(data[GYRO][3]))],
                    dtype=np.float32)


HEADING_HISTORY = ('ahrs_minus_tracked', 'ahrs_minus_gyro_increment', 'gyro_yaw_increment',
                   'mag_norm', 'mag_dip', 'log_acc_norm_std', 'present')
N_HISTORY = len(HEADING_HISTORY)
MAG_NORM_REF_UT, MAG_DIP_REF_DEG, MAG_SCALE = 45.0, 60.0, 15.0  # centre and scale the cues


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def stride_cues(data: np.ndarray, lo: int, hi: int, tracked: float, gyro_increment: float,
                ahrs_increment: float | None) -> np.ndarray:
    """The heading cues of one stride (samples [lo, hi) of a window), (N_HISTORY,): how far
    the AHRS yaw is from the tracked heading and how it moved against the gyroscope (the
    magnetometer's pull), the turn, the magnetic field's norm and dip (a disturbed field is
    what makes the AHRS yaw wrong), and the step amplitude."""
    q = np.asarray(data[QUAT, lo:hi], dtype=np.float64)
    m = np.asarray(data[MAG][:3, lo:hi], dtype=np.float64)
    m_enu = _quat_rotate(q, m).mean(axis=1)
    dip = math.degrees(math.atan2(-m_enu[2], math.hypot(m_enu[0], m_enu[1])))
    ahrs = window_heading(data[:, lo:hi])
    inc = 0.0 if ahrs_increment is None else _wrap(ahrs_increment - gyro_increment)
    return np.array([_wrap(ahrs - tracked), inc, gyro_increment,
                     (float(np.mean(data[MAG][3, lo:hi])) - MAG_NORM_REF_UT) / MAG_SCALE,
                     (dip - MAG_DIP_REF_DEG) / MAG_SCALE,
                     math.log(max(float(np.std(data[ACC][3, lo:hi])), MIN_ACC_STD)), 1.0],
                    dtype=np.float32)


class HeadingHistory:
    """The last `length` strides' cues of one stream, oldest first, zero rows before the
    stream (or its last hole) began: the causal input of the heading-correction head. Fed
    every window in order, in the node and in the batch path alike."""

    def __init__(self, length: int, stride_s: float, rate_hz: float, lo: int, hi: int) -> None:
        if length < 1:
            raise ValueError(f'heading history length must be >= 1, got {length}')
        self.length, self.stride_s, self.rate_hz = int(length), float(stride_s), rate_hz
        self.lo, self.hi = lo, hi
        self._rows = np.zeros((self.length, N_HISTORY), np.float32)
        self._t_end: float | None = None
        self._ahrs: float | None = None

    def update(self, t_end: float, data: np.ndarray, tracked: float) -> np.ndarray:
        """The history including this window's stride (a copy, (length, N_HISTORY))."""
        consecutive = (self._t_end is not None
                       and abs(t_end - self._t_end - self.stride_s) < 1e-6)
        if not consecutive:
            self._rows[:] = 0.0
            self._ahrs = None
        ahrs = window_heading(data[:, self.lo:self.hi])
        gyro_inc = float(np.sum(earth_yaw_rate(data[:, self.lo:self.hi]))) / self.rate_hz
        ahrs_inc = None if self._ahrs is None else ahrs - self._ahrs
        row = stride_cues(data, self.lo, self.hi, tracked, gyro_inc, ahrs_inc)
        self._rows = np.roll(self._rows, -1, axis=0)
        self._rows[-1] = row
        self._t_end, self._ahrs = float(t_end), ahrs
        return self._rows.copy()
