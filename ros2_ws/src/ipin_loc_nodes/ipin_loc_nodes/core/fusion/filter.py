"""The pose filter: Kalman fusion of PDR odometry (prediction) and WiFi fixes (update), with
the floor.

State x = (east, north) in the map frame (m), covariance P (m^2). Like robot_localization's
differential mode, the cumulative PDR pose in the odom frame is not a measurement: its increment
since the previous odom pose is the control input u of predict (x = F x + B u, F = B = I), so
odom's own drift never fights WiFi. The PDR works in ENU (the AHRS orientation is in ENU), so
odom and map axes are parallel and the increment needs no rotation. WiFi fixes update with
their covariance as R after a Mahalanobis gate. The barometer drives the floor.

Events come one at a time in non-decreasing t (equal stamps in EVENT_ORDER). An odom increment
is split linearly at every WiFi / pressure stamp and at every output grid time inside it, so
everything is applied in timestamp order; output poses are emitted on the grid
quantize_seconds(t0 + k * output_period_s) once the odom stream has reached each grid time.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import replace

import numpy as np
from filterpy.kalman import KalmanFilter

from ipin_loc_msgs_py.stamps import quantize_seconds

from ipin_loc_nodes.core.fusion.config import DIM_Z, FusionConfig
from ipin_loc_nodes.core.fusion.events import (
    EVENT_ORDER,
    Event,
    OdomEvent,
    PressureEvent,
    WifiEvent,
    sort_events,
)
from ipin_loc_nodes.core.fusion.floor import BarometricFloorTracker
from ipin_loc_nodes.core.projection import check_start_in_model_area, let_go_weight
from ipin_loc_nodes.core.types import MapPose

STATE_X = 0  # east (m), map frame
STATE_Y = 1  # north (m), map frame
STATE_BIAS = 2  # heading bias of the PDR (rad), only with FusionConfig.heading_bias_sigma_deg
DIM_X = 2


def _cov2(cov, what: str) -> np.ndarray:
    try:
        c = np.array(cov, dtype=float).reshape(2, 2)
    except (TypeError, ValueError):
        raise ValueError(f'{what}: covariance must be 2x2, got {cov!r}') from None
    if not np.all(np.isfinite(c)):
        raise ValueError(f'{what}: non-finite covariance {c.tolist()}')
    return 0.5 * (c + c.T)


def _clip_psd(c: np.ndarray, min_var: float = 0.0) -> np.ndarray:
    w, v = np.linalg.eigh(c)
    return (v * np.maximum(w, min_var)) @ v.T


class PoseFilter:
    """Streaming PDR + WiFi + barometer fusion; every add returns the poses it completed."""

    def __init__(self, config: FusionConfig, t0: float, x0: float, y0: float,
                 floor0: int, paths=None, heading_map=None) -> None:
        """paths: a core.projection.PathProjector of the training paths, for the path
        constraint (config.path_sigma_m) and the start check (config.max_start_distance_m,
        OutsideModelError); None: neither. heading_map: a core.fusion.heading_map.HeadingMap
        of the PDR's heading error by position (config.heading_map_weight); None: none."""
        for name, v in (('t0', t0), ('x0', x0), ('y0', y0)):
            if not math.isfinite(v):
                raise ValueError(f'{name} must be finite, got {v!r}')
        check_start_in_model_area(paths, float(x0), float(y0), config)
        self.config = config
        self.paths = paths if config.path_sigma_m > 0 else None
        self.heading_map = heading_map if config.heading_map_weight > 0 else None
        self.t0 = quantize_seconds(float(t0))
        self.floor_tracker = BarometricFloorTracker(int(floor0), self.t0, config.floor)
        self._gate = config.gate_chi2
        self.dim_x = DIM_X + (1 if config.heading_bias_sigma_deg > 0 else 0)
        kf = KalmanFilter(dim_x=self.dim_x, dim_z=DIM_Z)
        kf.x = np.zeros((self.dim_x, 1))
        kf.x[STATE_X, 0], kf.x[STATE_Y, 0] = float(x0), float(y0)
        kf.P = np.eye(self.dim_x) * config.initial_sigma_m**2
        if self.dim_x > DIM_X:
            kf.P[STATE_BIAS, STATE_BIAS] = math.radians(config.heading_bias_sigma_deg) ** 2
        kf.F = np.eye(self.dim_x)
        kf.B = np.eye(self.dim_x, DIM_X)
        kf.H = np.eye(DIM_Z, self.dim_x)
        kf.Q = np.zeros((self.dim_x, self.dim_x))
        self.kf = kf
        self._t_state = self.t0  # time the filter state refers to
        self._odom_ref: tuple[float, np.ndarray, np.ndarray] | None = None  # (t, xy, cov)
        self._odom_at_state: np.ndarray | None = None  # odom xy interpolated at _t_state
        self._odom_yaw = math.nan  # heading of the odom move being applied (rad, odom frame)
        self._pending: list[tuple[float, int, Event]] = []  # after _t_state, awaiting odom
        self._next_k = 0
        self._last_t = -math.inf
        self._consecutive_gated = 0
        self.counters = dict.fromkeys(
            ('odom', 'odom_before_start', 'wifi', 'wifi_applied', 'wifi_gated', 'wifi_forced',
             'wifi_other_floor', 'wifi_invalid', 'wifi_before_start', 'pressure', 'outputs',
             'late_same_stamp', 'path_updates', 'path_released'), 0)

    # --- state -----------------------------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        """(2,) posterior position (m) at state_time."""
        return self.kf.x[:DIM_X, 0].copy()

    @property
    def P(self) -> np.ndarray:  # noqa: N802 (textbook name)
        return self.kf.P[:DIM_X, :DIM_X].copy()

    @property
    def state_time(self) -> float:
        return self._t_state

    @property
    def floor(self) -> int:
        return self.floor_tracker.floor

    def diagnostics(self) -> dict[str, int]:
        return {**self.counters, 'floor_changes': self.floor_tracker.floor_changes,
                'floor_wifi_corrections': self.floor_tracker.wifi_corrections,
                'pending': len(self._pending)}

    def grid_time(self, k: int) -> float:
        return quantize_seconds(self.t0 + k * self.config.output_period_s)

    # --- inputs ----------------------------------------------------------------------------
    def _check_time(self, t: float, what: str) -> float:
        if not math.isfinite(t):
            raise ValueError(f'{what}: non-finite time {t!r}')
        if t < self._last_t:
            raise ValueError(f'{what} at t={t} after an event at t={self._last_t}: events must '
                             'come in non-decreasing time (fuse_events sorts them)')
        self._last_t = t
        return float(t)

    def add(self, event: Event) -> list[MapPose]:
        """One event of any kind -> the poses on the output grid it completed."""
        if isinstance(event, OdomEvent):
            return self.add_odom(event)
        if isinstance(event, WifiEvent):
            return self.add_wifi(event)
        return self.add_pressure(event)

    def add_odom(self, event: OdomEvent) -> list[MapPose]:
        """A cumulative PDR pose (odom frame) -> the poses on the grid up to its time."""
        t = self._check_time(event.t, 'odom')
        xy = np.array([event.x, event.y], dtype=float)
        if not np.all(np.isfinite(xy)):
            raise ValueError(f'odom at t={t}: non-finite pose {xy.tolist()}')
        cov = _cov2(event.cov, f'odom at t={t}')
        self.counters['odom'] += 1
        if t < self.t0:
            self.counters['odom_before_start'] += 1
            self._odom_ref = (t, xy, cov)
            return []
        ref = self._odom_ref
        if ref is None:  # no odom before the start: the motion up to this pose is unknown
            ref = (self._t_state, xy, cov)
        elif ref[0] < self.t0:  # keep only the part of the increment after the start
            f = (self.t0 - ref[0]) / (t - ref[0])
            ref = (self.t0, ref[1] + f * (xy - ref[1]), ref[2] + f * (cov - ref[2]))
        if self._odom_at_state is None:
            self._odom_at_state = ref[1]
        self._odom_yaw = float(event.yaw)
        out = self._advance(ref, (t, xy, cov))
        self._odom_ref = (t, xy, cov)
        return out

    def add_wifi(self, event: WifiEvent) -> list[MapPose]:
        """A WiFi fix (map frame): applied once the odom stream reaches its time."""
        t = self._check_time(event.t, 'wifi')
        self.counters['wifi'] += 1
        if not event.valid:
            self.counters['wifi_invalid'] += 1
            return []
        if not (math.isfinite(event.x) and math.isfinite(event.y)):
            raise ValueError(f'wifi at t={t}: needs a finite position, got '
                             f'({event.x!r}, {event.y!r})')
        event = replace(event, cov=_cov2(event.cov, f'wifi at t={t}'))
        if t < self.t0:
            self.counters['wifi_before_start'] += 1
            return []
        self._enqueue(event)
        return []

    def add_pressure(self, event: PressureEvent) -> list[MapPose]:
        """A barometer sample (Pa). Samples before t0 set the reference pressure."""
        t = self._check_time(event.t, 'pressure')
        if not (math.isfinite(event.pascal) and event.pascal > 0):
            raise ValueError(f'pressure at t={t}: bad value {event.pascal!r} Pa')
        self.counters['pressure'] += 1
        self._enqueue(PressureEvent(t, float(event.pascal)))
        return []

    # --- filter ----------------------------------------------------------------------------
    def _enqueue(self, event: Event) -> None:
        if event.t <= self._t_state:  # the state is already there: apply at once
            if self._next_k > 0 and event.t <= self.grid_time(self._next_k - 1):
                self.counters['late_same_stamp'] += 1
            self._apply(event)
        else:
            self._pending.append((event.t, EVENT_ORDER.index(event.kind), event))

    def _apply(self, event: Event) -> None:
        if isinstance(event, PressureEvent):
            self.floor_tracker.add_pressure(event.t, event.pascal)
        else:
            self._update_wifi(event)

    def _advance(self, ref, new) -> list[MapPose]:
        """Move the state from _t_state to new[0], stopping at pending events and grid times."""
        t_ref, xy_ref, cov_ref = ref
        t_new, xy_new, cov_new = new
        span = t_new - t_ref
        q_odom = _clip_psd(cov_new - cov_ref) if self.config.use_odom_covariance else None
        due = sorted((p for p in self._pending if p[0] <= t_new), key=lambda p: p[:2])
        self._pending = [p for p in self._pending if p[0] > t_new]
        stops: list[tuple[float, int, Event | None]] = list(due)
        k = self._next_k
        while self.grid_time(k) <= t_new:
            stops.append((self.grid_time(k), len(EVENT_ORDER), None))  # after events at it
            k += 1
        stops.sort(key=lambda s: s[:2])
        out = []
        for t_stop, _, event in stops:
            self._predict_to(t_stop, t_ref, span, xy_ref, xy_new, q_odom)
            if event is not None:
                self._apply(event)
            else:
                out.append(self._output(t_stop))
        self._predict_to(t_new, t_ref, span, xy_ref, xy_new, q_odom)
        self._odom_at_state = xy_new
        return out

    def _predict_to(self, t: float, t_ref: float, span: float, xy_ref: np.ndarray,
                    xy_new: np.ndarray, q_odom: np.ndarray | None) -> None:
        if t <= self._t_state:
            return
        cfg = self.config
        frac = 1.0 if span <= 0 else min(1.0, (t - t_ref) / span)
        frac_prev = 0.0 if span <= 0 else max(0.0, (self._t_state - t_ref) / span)
        odom_t = xy_new if frac >= 1.0 else xy_ref + frac * (xy_new - xy_ref)
        u = odom_t - self._odom_at_state
        walked = float(np.hypot(u[0], u[1]))
        q = np.eye(DIM_X) * (cfg.process_noise_per_m * walked
                             + cfg.process_noise_per_s * (t - self._t_state))
        if q_odom is not None:
            q = q + (frac - frac_prev) * q_odom
        if self.heading_map is not None:  # the heading error learned where the state is
            a = cfg.heading_map_weight * self.heading_map.correction(
                float(self.kf.x[STATE_X, 0]), float(self.kf.x[STATE_Y, 0]),
                self.floor_tracker.floor)
            u = np.array([math.cos(a) * u[0] - math.sin(a) * u[1],
                          math.sin(a) * u[0] + math.cos(a) * u[1]])
        if self.dim_x == DIM_X:
            self.kf.predict(u=u.reshape(DIM_X, 1), Q=q)
        else:  # EKF step: x += R(b) u; F is the Jacobian of that in b
            b = float(self.kf.x[STATE_BIAS, 0])
            c, s_ = math.cos(b), math.sin(b)
            ur = np.array([c * u[0] - s_ * u[1], s_ * u[0] + c * u[1]])
            F = np.eye(self.dim_x)  # noqa: N806 (textbook name)
            F[STATE_X, STATE_BIAS], F[STATE_Y, STATE_BIAS] = -ur[1], ur[0]
            Q = np.zeros((self.dim_x, self.dim_x))  # noqa: N806
            Q[:DIM_X, :DIM_X] = q
            Q[STATE_BIAS, STATE_BIAS] = (math.radians(cfg.heading_bias_walk_deg) ** 2
                                         * (t - self._t_state))
            self.kf.x[STATE_X, 0] += ur[0]
            self.kf.x[STATE_Y, 0] += ur[1]
            self.kf.P = F @ self.kf.P @ F.T + Q
        self._odom_at_state = odom_t
        self._t_state = t

    def _update_wifi(self, fix: WifiEvent) -> None:
        cfg = self.config
        self.floor_tracker.add_wifi_floor(fix.t, fix.floor, fix.floor_prob)
        if cfg.wifi_same_floor_only and fix.floor != self.floor_tracker.floor:
            self.counters['wifi_other_floor'] += 1  # its x, y are on another floor's map
            return
        z = np.array([[fix.x], [fix.y]])
        R = _clip_psd(cfg.wifi_cov_scale * fix.cov, cfg.wifi_min_sigma_m**2)  # noqa: N806
        R = R + np.eye(DIM_Z) * self._coverage_var()  # noqa: N806
        y = z - self.kf.H @ self.kf.x
        S = self.kf.H @ self.kf.P @ self.kf.H.T + R  # noqa: N806
        d2 = float((y.T @ np.linalg.solve(S, y))[0, 0])
        if d2 > self._gate:
            limit = cfg.max_consecutive_gated
            if limit == 0 or self._consecutive_gated < limit:
                self._consecutive_gated += 1
                self.counters['wifi_gated'] += 1
                return
            self.kf.P[:DIM_X, :DIM_X] += y @ y.T  # we were lost: trust the fix
            self.counters['wifi_forced'] += 1
        self._consecutive_gated = 0
        self.kf.update(z, R=R)
        self.counters['wifi_applied'] += 1

    def _coverage_var(self) -> float:
        """Variance (m^2) a WiFi fix gains because the state is off the training coverage:
        a locator trained on the training paths can only answer with a place on them, so where
        the state is d metres from them (beyond path_hold_m), the fix is at least that far off:
        (wifi_coverage_scale * (d - path_hold_m))^2; 0 without paths."""
        cfg = self.config
        if self.paths is None or cfg.wifi_coverage_scale <= 0:
            return 0.0
        d = self.paths.distance_on_floor(float(self.kf.x[STATE_X, 0]),
                                         float(self.kf.x[STATE_Y, 0]), self.floor_tracker.floor)
        excess = max(0.0, d - cfg.path_hold_m)
        return (cfg.wifi_coverage_scale * excess) ** 2 if math.isfinite(excess) else 0.0

    def _constrain_to_paths(self, t: float) -> None:
        """Pull the state toward the nearest training paths of its floor (a measurement of
        the snapped position, variance path_sigma_m^2 / let_go_weight of the distance to the
        paths); nothing where the state is too far from every path (a route not walked in
        training) or the projector has no position."""
        cfg = self.config
        snapped = self.paths.snap(float(self.kf.x[STATE_X, 0]), float(self.kf.x[STATE_Y, 0]),
                                  self.floor_tracker.floor)
        if snapped is None:
            return
        px, py, distance = snapped
        w = let_go_weight(distance, cfg.path_hold_m, cfg.path_release_m or None)
        if w <= 0.0:
            self.counters['path_released'] += 1
            return
        self.kf.update(np.array([[px], [py]]), R=np.eye(DIM_Z) * cfg.path_sigma_m**2 / w)
        self.counters['path_updates'] += 1

    def _output(self, t: float) -> MapPose:
        if self.paths is not None:
            self._constrain_to_paths(t)
        self._next_k += 1
        self.counters['outputs'] += 1
        x, y = float(self.kf.x[STATE_X, 0]), float(self.kf.x[STATE_Y, 0])
        # The heading: the PDR's, turned by the estimated bias (whose variance is the heading's
        # as far as the filter knows; without the bias state the filter knows none: NaN).
        bias, bias_var = 0.0, math.nan
        if self.dim_x > DIM_X:
            bias, bias_var = float(self.kf.x[STATE_BIAS, 0]), float(self.kf.P[-1, -1])
        yaw = math.remainder(self._odom_yaw + bias, math.tau)
        c, s_ = math.cos(bias), math.sin(bias)
        ox, oy = self._odom_at_state  # map -> odom: x_map = T + R(bias) x_odom
        return MapPose(t=t, x=x, y=y, floor=self.floor_tracker.floor,
                       cov=self.kf.P[:DIM_X, :DIM_X].copy(), yaw=yaw, yaw_var=bias_var,
                       map_to_odom=(x - (c * ox - s_ * oy), y - (s_ * ox + c * oy), bias))


def fuse_events(pose_filter: PoseFilter, events: Iterable[Event]) -> list[MapPose]:
    """The batch path: sort the events and feed them one by one."""
    out: list[MapPose] = []
    for e in sort_events(events):
        out += pose_filter.add(e)
    return out
