"""Kalman fusion of PDR odometry (prediction) and WiFi fixes (update), with the floor.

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
from dataclasses import dataclass
from typing import Iterable, Mapping, Union

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2

from ipin_loc_msgs_py.local_frame import quantize_seconds

from ipin_loc_nodes.core.floor import BarometricFloorTracker, FloorConfig, setting

STATE_X = 0  # east (m), map frame
STATE_Y = 1  # north (m), map frame
STATE_BIAS = 2  # heading bias of the PDR (rad), only with FusionConfig.heading_bias_sigma_deg
DIM_X = 2
DIM_Z = 2  # a WiFi fix measures (x, y) directly: H = I

# Order of events with equal stamps: the floor first, then the WiFi update, then the odom step
# that emits the output pose at that stamp (so it already includes the others).
EVENT_ORDER = ('pressure', 'wifi', 'odom')


@dataclass(frozen=True)
class FusionConfig:
    """Filter settings; each field's description is its node parameter's documentation."""

    output_period_s: float = setting(0.5, 'Spacing of the output grid t0 + k * period (s).')
    initial_sigma_m: float = setting(
        0.5, 'Standard deviation of the initial pose, the first landmark (m).')
    process_noise_per_m: float = setting(
        0.05, 'Variance added per metre walked, per axis (m^2/m).')
    process_noise_per_s: float = setting(
        0.005, 'Variance added per second, per axis, walking or not (m^2/s).')
    use_odom_covariance: bool = setting(
        True, 'Also add the growth of the PDR cumulative covariance to Q.')
    wifi_cov_scale: float = setting(1.0, 'R = wifi_cov_scale * WiFi fix covariance.')
    wifi_min_sigma_m: float = setting(
        1.0, 'Lower bound on the standard deviations of R (m): no fix is trusted to cm.')
    gate_probability: float = setting(
        0.999, 'Mahalanobis gate: a fix beyond the chi-square quantile (2 dof) at this '
        'probability is rejected (0.999: d^2 > 13.8).')
    max_consecutive_gated: int = setting(
        3, 'After this many rejected fixes in a row the next one is applied anyway, with P '
        'inflated by the innovation, so a filter that drifted away comes back (0: never).')
    heading_bias_sigma_deg: float = setting(
        0.0, 'Estimate a constant-ish PDR heading bias as a third state (an extended Kalman '
        'filter: each odom increment is rotated by it), with this initial standard deviation '
        '(deg); 0: position-only filter.')
    heading_bias_walk_deg: float = setting(
        0.5, 'Random walk of the heading bias, standard deviation per sqrt(second) (deg).')
    path_sigma_m: float = setting(
        3.0, 'Map-free path constraint: at each output the projection of the state onto the '
        'training paths (PathProjector) updates the filter as a measurement with this standard '
        'deviation per axis (m), so heading drift cannot carry the state off the walkable '
        'paths; 0: off. Only applies when the filter is given paths.')
    pressure_delay_s: float = setting(
        0.5, 'The barometer is applied this late (s): a sample stamped t counts from '
        't + delay on. Longer than the longest gap between barometer samples, it lets the '
        'streaming fusion emit a pose as soon as its PDR step arrives instead of waiting for '
        'the next barometer sample to prove none is missing (the floor changes over seconds, '
        'so it costs nothing in accuracy); 0: no delay.')
    max_start_distance_m: float = setting(
        500.0, 'An initial pose farther than this from every training position of the model is '
        'refused (OutsideModelError): the log is of another building than the model, and every '
        'estimate would be as far off (m); 0: no check.')
    floor: FloorConfig = setting(FloorConfig(),
                                 'Barometric floor tracking and the z of each floor.')

    def __post_init__(self) -> None:
        if not self.output_period_s > 0:
            raise ValueError(f'output_period_s must be > 0, got {self.output_period_s}')
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f'gate_probability must be in (0, 1), got {self.gate_probability}')
        for name in ('initial_sigma_m', 'process_noise_per_m', 'process_noise_per_s',
                     'wifi_cov_scale', 'wifi_min_sigma_m', 'path_sigma_m',
                     'heading_bias_sigma_deg', 'heading_bias_walk_deg', 'pressure_delay_s',
                     'max_start_distance_m'):
            if not getattr(self, name) >= 0:
                raise ValueError(f'{name} must be >= 0, got {getattr(self, name)}')
        if self.max_consecutive_gated < 0:
            raise ValueError('max_consecutive_gated must be >= 0')

    @property
    def gate_chi2(self) -> float:
        return float(chi2.ppf(self.gate_probability, DIM_Z))


@dataclass(frozen=True, eq=False)
class FusedPose:
    """One output pose: t (s, on the grid), x, y (m, map), floor, z (m), cov (2, 2) of x, y."""

    t: float
    x: float
    y: float
    floor: int
    z: float
    cov: np.ndarray


@dataclass(frozen=True, eq=False)
class OdomEvent:
    t: float
    x: float
    y: float
    cov: np.ndarray
    kind: str = 'odom'


@dataclass(frozen=True, eq=False)
class WifiEvent:
    t: float
    x: float
    y: float
    cov: np.ndarray
    floor: int
    valid: bool = True
    floor_prob: float = 1.0
    kind: str = 'wifi'


@dataclass(frozen=True)
class PressureEvent:
    t: float  # when the filter applies it: the sample's stamp + FusionConfig.pressure_delay_s
    pascal: float
    kind: str = 'pressure'


def pressure_event(stamp: float, pascal: float, config: FusionConfig) -> PressureEvent:
    """The event of a barometer sample stamped `stamp` (both the batch and streaming paths)."""
    return PressureEvent(quantize_seconds(float(stamp) + config.pressure_delay_s), float(pascal))


Event = Union[OdomEvent, WifiEvent, PressureEvent]


def _cov2(cov, what: str) -> np.ndarray:
    try:
        c = np.array(cov, dtype=float).reshape(2, 2)
    except (TypeError, ValueError):
        raise ValueError(f'{what}: covariance must be 2x2, got {cov!r}') from None
    if not np.all(np.isfinite(c)):
        raise ValueError(f'{what}: non-finite covariance {c.tolist()}')
    return 0.5 * (c + c.T)


def floor_probability(floor_prob, floor: int) -> float:
    """The probability of `floor`: floor_prob is that number, or a dict floor -> probability
    (the WiFi locator's WifiFix.floor_prob); an empty dict means unknown, taken as sure."""
    if isinstance(floor_prob, Mapping):
        return float(floor_prob.get(floor, 0.0)) if floor_prob else 1.0
    return float(floor_prob)


def _clip_psd(c: np.ndarray, min_var: float = 0.0) -> np.ndarray:
    w, v = np.linalg.eigh(c)
    return (v * np.maximum(w, min_var)) @ v.T


class OutsideModelError(ValueError):
    """The initial pose is nowhere near the model's training positions."""


def check_start_in_model_area(paths, x0: float, y0: float, config: FusionConfig) -> None:
    """Raise OutsideModelError when (x0, y0) is farther than config.max_start_distance_m from
    every position of `paths` (a core.projection.PathProjector; None: no check)."""
    limit = config.max_start_distance_m
    if paths is None or limit <= 0:
        return
    d = paths.distance_to_paths(x0, y0)
    if d > limit:
        where = f'{d / 1000:.1f} km' if d >= 1000 else f'{d:.0f} m'
        raise OutsideModelError(
            f'initial pose ({x0:.1f}, {y0:.1f}) m is {where} from the nearest training position '
            f'of the model (limit max_start_distance_m = {limit:g} m): is the log of another '
            'building than the model?')


class KalmanFusion:
    """Streaming PDR + WiFi + barometer fusion; every add_* returns the poses it completed."""

    def __init__(self, config: FusionConfig, t0: float, x0: float, y0: float,
                 floor0: int, paths=None) -> None:
        """paths: a core.projection.PathProjector of the training paths, for the path
        constraint (config.path_sigma_m) and the start check (config.max_start_distance_m,
        OutsideModelError); None: neither."""
        for name, v in (('t0', t0), ('x0', x0), ('y0', y0)):
            if not math.isfinite(v):
                raise ValueError(f'{name} must be finite, got {v!r}')
        check_start_in_model_area(paths, float(x0), float(y0), config)
        self.config = config
        self.paths = paths if config.path_sigma_m > 0 else None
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
        self._pending: list[tuple[float, int, Event]] = []  # after _t_state, awaiting odom
        self._next_k = 0
        self._last_t = -math.inf
        self._consecutive_gated = 0
        self.counters = dict.fromkeys(
            ('odom', 'odom_before_start', 'wifi', 'wifi_applied', 'wifi_gated', 'wifi_forced',
             'wifi_invalid', 'wifi_before_start', 'pressure', 'outputs', 'late_same_stamp',
             'path_updates'), 0)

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

    def add_odom(self, t, x_odom: float | None = None, y_odom: float | None = None,
                 cov=None) -> list[FusedPose]:
        """A cumulative PDR pose (odom frame, m; cov 2x2 m^2) -> poses on the grid up to t.

        Also add_odom(pose) with anything that has t, x, y, cov (the PDR's OdomPose)."""
        if x_odom is None:
            t, x_odom, y_odom, cov = t.t, t.x, t.y, t.cov
        t = self._check_time(t, 'odom')
        xy = np.array([x_odom, y_odom], dtype=float)
        if not np.all(np.isfinite(xy)):
            raise ValueError(f'odom at t={t}: non-finite pose {xy.tolist()}')
        cov = _cov2(cov, f'odom at t={t}')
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
        out = self._advance(ref, (t, xy, cov))
        self._odom_ref = (t, xy, cov)
        return out

    def add_wifi(self, t, x: float | None = None, y: float | None = None, cov=None,
                 floor: int | None = None, valid: bool = True,
                 floor_prob: float | Mapping[int, float] = 1.0) -> list[FusedPose]:
        """A WiFi fix (map frame, m; cov 2x2 m^2). Applied once odom reaches t.

        Also add_wifi(fix) with anything that has t, x, y, cov, floor, valid (and optionally
        floor_prob): the WiFi locator's WifiFix. floor_prob: see floor_probability."""
        if x is None:
            fix = t
            t, x, y, cov, floor, valid = fix.t, fix.x, fix.y, fix.cov, fix.floor, fix.valid
            floor_prob = getattr(fix, 'floor_prob', 1.0)
        floor_prob = floor_probability(floor_prob, floor)
        t = self._check_time(t, 'wifi')
        self.counters['wifi'] += 1
        if not valid:
            self.counters['wifi_invalid'] += 1
            return []
        if not (math.isfinite(x) and math.isfinite(y)) or floor is None:
            raise ValueError(f'wifi at t={t}: needs a finite position and a floor, got '
                             f'({x!r}, {y!r}) floor {floor!r}')
        event = WifiEvent(t, float(x), float(y), _cov2(cov, f'wifi at t={t}'), int(floor), True,
                          float(floor_prob))
        if t < self.t0:
            self.counters['wifi_before_start'] += 1
            return []
        self._enqueue(event)
        return []

    def add_pressure(self, t: float, pascal: float) -> list[FusedPose]:
        """A barometer sample (Pa). Samples before t0 set the reference pressure."""
        t = self._check_time(t, 'pressure')
        if not (math.isfinite(pascal) and pascal > 0):
            raise ValueError(f'pressure at t={t}: bad value {pascal!r} Pa')
        self.counters['pressure'] += 1
        self._enqueue(PressureEvent(t, float(pascal)))
        return []

    def flush(self, t_end: float) -> list[FusedPose]:
        """End of input: apply what is pending and emit the grid up to t_end, standing still
        after the last odom pose."""
        if self._odom_ref is not None:
            _, xy, cov = self._odom_ref
        else:
            xy, cov = np.zeros(2), np.zeros((2, 2))
        out = self.add_odom(t_end, float(xy[0]), float(xy[1]), cov)
        self.counters['odom'] -= 1  # the stand-still step is not an odom message
        return out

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

    def _advance(self, ref, new) -> list[FusedPose]:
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
        z = np.array([[fix.x], [fix.y]])
        R = _clip_psd(cfg.wifi_cov_scale * fix.cov, cfg.wifi_min_sigma_m**2)  # noqa: N806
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

    def _constrain_to_paths(self, t: float) -> None:
        """Pull the state toward the nearest training paths of its floor (a measurement of
        the projected position); nothing where the projector leaves the state unchanged."""
        before = self.paths.unprojected
        px, py = self.paths.project(t, float(self.kf.x[STATE_X, 0]), float(self.kf.x[STATE_Y, 0]),
                                    self.floor_tracker.floor)
        if self.paths.unprojected != before:
            return
        self.kf.update(np.array([[px], [py]]), R=np.eye(DIM_Z) * self.config.path_sigma_m**2)
        self.counters['path_updates'] += 1

    def _output(self, t: float) -> FusedPose:
        if self.paths is not None:
            self._constrain_to_paths(t)
        self._next_k += 1
        self.counters['outputs'] += 1
        floor = self.floor_tracker.floor
        return FusedPose(t=t, x=float(self.kf.x[STATE_X, 0]), y=float(self.kf.x[STATE_Y, 0]),
                         floor=floor, z=self.config.floor.z_of(floor),
                         cov=self.kf.P[:DIM_X, :DIM_X].copy())


def sort_events(events: Iterable[Event]) -> list[Event]:
    """Events by (t, EVENT_ORDER); the input order is kept among equal keys."""
    return sorted(events, key=lambda e: (e.t, EVENT_ORDER.index(e.kind)))


def fuse_events(fusion: KalmanFusion, events: Iterable[Event],
                t_end: float | None = None) -> list[FusedPose]:
    """The batch path: sort the events, feed them one by one, and flush at t_end if given."""
    out: list[FusedPose] = []
    for e in sort_events(events):
        if isinstance(e, OdomEvent):
            out += fusion.add_odom(e.t, e.x, e.y, e.cov)
        elif isinstance(e, WifiEvent):
            out += fusion.add_wifi(e.t, e.x, e.y, e.cov, e.floor, e.valid, e.floor_prob)
        else:
            out += fusion.add_pressure(e.t, e.pascal)
    if t_end is not None:
        out += fusion.flush(t_end)
    return out


def events_from(odom_poses: Iterable = (), wifi_fixes: Iterable = (),
                pressure_t: Iterable[float] = (), pressure_pa: Iterable[float] = (),
                config: FusionConfig = FusionConfig()) -> list[Event]:
    """Events from the PDR's OdomPose and the WiFi locator's WifiFix objects (duck-typed: t, x,
    y, cov; fixes also floor, valid, floor_prob) and a pressure stream."""
    events: list[Event] = [OdomEvent(float(p.t), float(p.x), float(p.y), np.asarray(p.cov))
                           for p in odom_poses]
    events += [WifiEvent(float(f.t), float(f.x), float(f.y), np.asarray(f.cov), int(f.floor),
                         bool(f.valid), floor_probability(getattr(f, 'floor_prob', 1.0),
                                                         int(f.floor)))
               for f in wifi_fixes]
    events += [pressure_event(t, p, config) for t, p in zip(pressure_t, pressure_pa)]
    return events
