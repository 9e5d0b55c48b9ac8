"""Hand-made phone headings for the Weinberg PDR: which one is best, on the validation split.

The deep PDR's heading-correction head must be compared with the best hand-made heading the
classic PDR can have, not with a weak one. Candidates, all causal and all on the same stride
samples as the Weinberg PDR:

- `ahrs`: the AHRS yaw of each stride;
- `gyro tau T`: the gyroscope yaw rate (earth frame) integrated from stride to stride and blended
  toward the AHRS yaw with time constant T (`core.pdr.heading`, T = 2 s is the default);
- `gated tau T`: the same, with the blend scaled by how undisturbed the magnetic field looks
  (Gaussian in the deviation of |m| and of the dip from the log's medians so far, 3 uT / 3 deg):
  trust the AHRS only where the magnetometer it leans on is clean;
- `kf bias`: a two-state Kalman filter (heading, gyro bias) that takes the AHRS yaw as a
  measurement, its noise inflated where the field is disturbed.

For each: the offset (fitted on the training logs), the median and p75 of the per-segment
heading error on the validation logs (distance-weighted circular mean over a segment's steps
against the true segment bearing), and the Weinberg PDR alone (p75 of the IPIN error from the
first landmark, Weinberg's step lengths along that heading).

    .venv/bin/python benchmarks/eval_heading_sources.py [--data DIR] [--markdown F]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_file import provenance, write_section  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / 'shared' / 'data' / 'ipin2023' / 'logfiles'


def wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def stride_series(log, frame, config):
    """Per window of a log: t_end, AHRS yaw, gyro yaw increment, |m|, dip, Weinberg length,
    and the landmarks."""
    from ipin_loc_nodes.core.pdr.features import _quat_rotate
    from ipin_loc_nodes.core.pdr.heading import earth_yaw_rate
    from ipin_loc_nodes.core.pdr.weinberg import WeinbergPdr
    from ipin_loc_nodes.core.windows import MAG, QUAT, window_heading, windows_from_streams
    from ipin_loc_nodes.data.landmarks import landmarks_of
    from ipin_loc_nodes.data.sensor_streams import imu_stream, mag_stream

    pdr = WeinbergPdr(config)
    lo, hi = pdr.tracker.lo, pdr.tracker.hi
    rows = []
    for w in windows_from_streams(imu_stream(log), mag_stream(log), config.window):
        d = w.data
        m_enu = _quat_rotate(np.asarray(d[QUAT, lo:hi], float),
                             np.asarray(d[MAG][:3, lo:hi], float)).mean(axis=1)
        _, units = pdr.step_units(d)
        rows.append((w.t_end, window_heading(d[:, lo:hi]),
                     float(np.sum(earth_yaw_rate(d[:, lo:hi]))) / config.window.rate_hz,
                     float(np.mean(d[MAG][3, lo:hi])),
                     math.degrees(math.atan2(-m_enu[2], math.hypot(m_enu[0], m_enu[1]))),
                     config.k_weinberg * units))
    a = np.array(rows)
    return {'t': a[:, 0], 'ahrs': a[:, 1], 'gyro': a[:, 2], 'mnorm': a[:, 3], 'dip': a[:, 4],
            'length': a[:, 5], 'lm': landmarks_of(log, frame)}


def field_quality(s) -> np.ndarray:
    """1 where |m| and the dip are at the log's running medians, falling off with 3 uT / 3 deg
    (causal: medians of the samples so far)."""
    q = np.ones(len(s['t']))
    for i in range(len(q)):
        m0, d0 = np.median(s['mnorm'][:i + 1]), np.median(s['dip'][:i + 1])
        q[i] = math.exp(-0.5 * (((s['mnorm'][i] - m0) / 3.0) ** 2
                                + ((s['dip'][i] - d0) / 3.0) ** 2))
    return q


def blend(s, tau: float, gate: np.ndarray | None = None) -> np.ndarray:
    alpha = 1 - math.exp(-0.5 / tau) if tau > 0 else 0.0
    h = np.empty(len(s['t']))
    for i in range(len(h)):
        if i == 0 or abs(s['t'][i] - s['t'][i - 1] - 0.5) > 1e-6:
            h[i] = s['ahrs'][i]
            continue
        x = h[i - 1] + s['gyro'][i]
        a = alpha * (1.0 if gate is None else gate[i])
        h[i] = wrap(x + a * wrap(s['ahrs'][i] - x))
    return h


def kf_bias(s, meas_sigma: float = 0.2, bias_walk: float = 0.002) -> np.ndarray:
    q = field_quality(s)
    h = np.empty(len(s['t']))
    x = P = None
    for i in range(len(h)):
        if i == 0 or abs(s['t'][i] - s['t'][i - 1] - 0.5) > 1e-6:
            x, P = np.array([s['ahrs'][i], 0.0]), np.diag([0.01, math.radians(1) ** 2])
        else:
            F = np.array([[1.0, -0.5], [0.0, 1.0]])  # noqa: N806
            x = F @ x + np.array([s['gyro'][i], 0.0])
            P = F @ P @ F.T + np.diag([1e-4, bias_walk ** 2])  # noqa: N806
            r = meas_sigma * (1.0 + (1.0 - q[i]) * 4.0)
            k = P[:, 0] / (P[0, 0] + r ** 2)
            x = x + k * float(wrap(s['ahrs'][i] - x[0]))
            P = P - np.outer(k, P[0])  # noqa: N806
        h[i] = x[0]
    return h


CANDIDATES = {
    'ahrs': lambda s: s['ahrs'],
    'gyro tau 2 s (default)': lambda s: blend(s, 2.0),
    'gyro tau 5 s': lambda s: blend(s, 5.0),
    'gyro tau 10 s': lambda s: blend(s, 10.0),
    'gated tau 2 s': lambda s: blend(s, 2.0, field_quality(s)),
    'gated tau 5 s': lambda s: blend(s, 5.0, field_quality(s)),
    'kf heading + gyro bias': kf_bias,
}


def segments(s, heading, offset):
    """Per-segment heading errors (rad) of one log (segments >= 2 m on one floor)."""
    lm, t = s['lm'], s['t']
    mid = t - 0.25 - 0.25
    out = []
    for i in range(len(lm) - 1):
        d = lm.xy[i + 1] - lm.xy[i]
        if np.hypot(*d) < 2 or lm.floor[i] != lm.floor[i + 1]:
            continue
        m = (mid >= lm.t[i]) & (mid < lm.t[i + 1]) & (s['length'] > 0)
        if m.sum() < 3:
            continue
        z = np.sum(s['length'][m] * np.exp(1j * (math.atan2(d[1], d[0]) - heading[m] - offset)))
        out.append(float(np.angle(z)))
    return out


def pdr_alone(s, heading, offset) -> np.ndarray:
    from ipin_loc_nodes.offline.metrics import estimate_at

    lm = s['lm']
    yaw = heading + offset
    step = s['length'][:, None] * np.column_stack([np.cos(yaw), np.sin(yaw)])
    after = s['t'] > lm.t[0]
    xy = lm.xy[0] + np.cumsum(np.where(after[:, None], step, 0.0), axis=0)
    est_t = np.concatenate([[lm.t[0]], s['t']])
    est_xy = np.vstack([lm.xy[:1], xy])
    at, _ = estimate_at(lm.t[1:], est_t, est_xy, np.zeros(len(est_t), int))
    return np.linalg.norm(at - lm.xy[1:], axis=1)


def fit_offset(series, headings) -> float:
    z = 0j
    for s, h in zip(series, headings):
        for e in segments(s, h, 0.0):
            z += np.exp(1j * e)
    return float(np.angle(z))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--data', type=Path, default=DEFAULT_DATA, help='folder of the logs')
    parser.add_argument('--markdown', type=Path, help='write the table here')
    parser.add_argument('--no-results', action='store_true',
                        help='do not write the eval_heading_sources section of RESULTS.md')
    args = parser.parse_args(argv)
    started = time.perf_counter()

    from ipin_loc_nodes.core.pdr.weinberg import WeinbergPdrConfig
    from ipin_loc_nodes.data.landmarks import frame_for_logs
    from ipin_loc_nodes.offline.pdr_training import fit_weinberg
    from ipin_loc_nodes.offline.training import find_logs, load_logs, split_validation

    train_paths, val_paths = split_validation(find_logs([args.data]), 'repetition03')
    if not val_paths:
        print(f'eval_heading_sources: no validation logs in {args.data}', file=sys.stderr)
        return 1
    quiet = lambda _m: None  # noqa: E731
    train, val = load_logs(train_paths, quiet), load_logs(val_paths, quiet)
    frame = frame_for_logs(train + val)
    config = fit_weinberg(train, frame, WeinbergPdrConfig(), progress=quiet)
    tr = [stride_series(log, frame, config) for log in train]
    va = [stride_series(log, frame, config) for log in val]
    lines = ['| heading | offset (deg) | segment heading error, median / p75 (deg) | '
             'Weinberg PDR alone p75 (m) |', '| --- | ---: | ---: | ---: |']
    for name, make in CANDIDATES.items():
        offset = fit_offset(tr, [make(s) for s in tr])
        hv = [make(s) for s in va]
        err = np.abs(np.concatenate([segments(s, h, offset) for s, h in zip(va, hv)]))
        pdr = np.concatenate([pdr_alone(s, h, offset) for s, h in zip(va, hv)])
        lines.append(f'| {name} | {math.degrees(offset):.1f} | '
                     f'{math.degrees(np.median(err)):.1f} / '
                     f'{math.degrees(np.percentile(err, 75)):.1f} | '
                     f'{np.percentile(pdr, 75):.2f} |')
        print(lines[-1], flush=True)
    text = (provenance('.venv/bin/python benchmarks/eval_heading_sources.py',
                       'Weinberg PDR fitted on repetitions 01-02 + trials 51, 52, each '
                       'heading on the 12 repetition03 logs',
                       (time.perf_counter() - started) / 60)
            + '\n\n' + '\n'.join(lines) + '\n')
    print()
    print(text)
    if args.markdown:
        args.markdown.write_text(text)
    if not args.no_results:
        write_section('eval_heading_sources', text, 'benchmarks/eval_heading_sources.py')
    return 0


if __name__ == '__main__':
    sys.exit(main())
