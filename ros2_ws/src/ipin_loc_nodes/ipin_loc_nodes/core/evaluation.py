"""Per-stage IPIN errors of a batch result: PDR alone, WiFi alone, Kalman fusion, projected.

Each stage is scored like the final output: the estimate in force at each landmark (except the
first, which is the given initial pose), 15 m per floor of error. PDR alone is the dead
reckoning started at the initial pose; having no floor of its own it is given the filter's
(barometric) floor, so its number measures the horizontal track.
"""

from __future__ import annotations

import numpy as np

from ipin_loc_nodes.core.landmarks import landmarks_of
from ipin_loc_nodes.core.metrics import ErrorStats, estimate_at, ipin_errors
from ipin_loc_nodes.core.pipeline import BatchResult
from ipin_loc_nodes.core.plotting import Track, WifiFixes, plot_trajectory

STAGES = ('pdr', 'wifi', 'kf', 'projected')


def stage_tracks(res: BatchResult) -> tuple[dict[str, Track], WifiFixes]:
    """Every stage as a map-frame Track, and the valid WiFi fixes (for plots and errors)."""
    fused_t = np.array([p.t for p in res.fused])
    fused_floor = np.array([p.floor for p in res.fused], dtype=int)
    tracks: dict[str, Track] = {}
    if res.odom:
        ot = np.array([p.t for p in res.odom])
        oxy = np.array([[p.x, p.y] for p in res.odom])
        ref = np.array([np.interp(res.t0, ot, oxy[:, 0]), np.interp(res.t0, ot, oxy[:, 1])])
        keep = ot >= res.t0
        xy = oxy[keep] - ref + np.asarray(res.xy0)
        if len(fused_t):
            _, floor = estimate_at(ot[keep], fused_t, np.zeros((len(fused_t), 2)), fused_floor)
        else:
            floor = np.full(int(keep.sum()), res.floor0)
        tracks['pdr'] = Track(ot[keep], xy, np.asarray(floor, int))
    if res.fused:
        tracks['kf'] = Track(fused_t, np.array([[p.x, p.y] for p in res.fused]), fused_floor)
    if res.estimates is not None and len(res.estimates):
        e = res.estimates
        tracks['projected'] = Track(e.t, e.xy, np.asarray(e.floor, int))
    valid = [f for f in res.wifi if f.valid]
    wifi = WifiFixes(np.array([f.t for f in valid]),
                     np.array([[f.x, f.y] for f in valid]).reshape(-1, 2),
                     np.array([f.floor for f in valid], dtype=int),
                     np.array([f.cov for f in valid]).reshape(-1, 2, 2))
    if len(valid):
        tracks['wifi'] = Track(wifi.t, wifi.xy, wifi.floor)
    return tracks, wifi


def stage_errors(res: BatchResult, full_log, frame) -> dict[str, np.ndarray]:
    """IPIN errors per stage at the landmarks of `full_log` (the log with all its POSI)."""
    lm = landmarks_of(full_log, frame)
    t, gt_xy, gt_floor = lm.t[1:], lm.xy[1:], lm.floor[1:]
    tracks, _ = stage_tracks(res)
    out = {}
    for name in STAGES:
        tr = tracks.get(name)
        if tr is None or len(tr.t) == 0:
            continue
        xy, floor = estimate_at(t, tr.t, tr.xy, tr.floor)
        if name == 'wifi':  # before the first fix, the initial pose is what is known
            before = t < tr.t[0]
            xy = np.where(before[:, None], np.asarray(res.xy0), xy)
            floor = np.where(before, res.floor0, floor)
        out[name] = ipin_errors(xy, floor, gt_xy, gt_floor)
    return out


def pooled(per_log: list[dict[str, np.ndarray]]) -> dict[str, ErrorStats]:
    names = [s for s in STAGES if any(s in d for d in per_log)]
    return {s: ErrorStats.of(np.concatenate([d[s] for d in per_log if s in d])) for s in names}


def plot_stages(path, title: str, full_log, res: BatchResult,
                errors: dict[str, np.ndarray], frame):
    """Trajectory PNG of a batch result: the landmarks of `full_log`, every stage's track, the
    WiFi fixes, and each stage's p75 from `errors` in the legend. Returns the path."""
    tracks, wifi = stage_tracks(res)
    lm = landmarks_of(full_log, frame)
    p75 = {k: float(np.percentile(v, 75)) for k, v in errors.items()}
    return plot_trajectory(path, title, Track(lm.t, lm.xy, lm.floor), tracks, wifi, p75)
