"""Synthetic GetSensorData logs: a multi-floor building, a walker and a phone, from one seed.

Why: the pipeline must be trainable and testable without the real IPIN data, and the synthetic
logs must look like real ones to every consumer (same header, tags, rates, units, landmark
protocol), so an algorithm tuned here is not trivially broken on real logs.

The model, all in the local ENU frame of a made-up WGS84 datum (`LocalFrame`):
- building: 2-3 floors 4 m apart, the same jittered, rotated corridor grid on each floor (some
  corridors removed), switchback stairs between floors (a stairs edge to a landing, then back);
- route: shortest paths on that graph between random targets, straight between nodes, a
  landmark (POSI) at every node reached, pauses at some of them (POSI on arrival and departure);
- walker: step-synchronous vertical bounce, forward surge, lateral sway; phone held in front of
  the chest, tilted 30-50 deg, with per-step wobble and hand tremor; a calibration phase of
  arbitrary phone motion and a static phase before the first landmark, like the real logs;
- sensors: accelerometer (specific force, bias, noise), gyroscope (body rate, bias, noise),
  AHRS (true attitude with a constant per-log yaw offset, slow drift and noise), magnetometer
  (Earth field + building disturbances, rotated into the phone), barometer (12 Pa per metre,
  drift, noise), WiFi (log-distance path loss, floor attenuation, spatially correlated
  shadowing shared by all logs of a building, fast fading, -95 dBm cut-off).

Every random draw comes from `numpy.random.SeedSequence(seed)`, and nothing reads the clock, so
one seed gives byte-identical files.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial.transform import Rotation

from ipin_loc_msgs_py.local_frame import DEFAULT_FLOOR_HEIGHT_M, LocalFrame

GRAVITY = 9.80665  # m/s^2
PA_PER_M = 12.0  # barometric gradient near sea level
FINE_HZ = 200.0  # internal simulation grid; sensors are interpolated from it
RATES_HZ = {'ACCE': 50.0, 'GYRO': 100.0, 'MAGN': 50.0, 'AHRS': 50.0, 'PRES': 10.0}
WIFI_PERIOD_S = 4.0
WIFI_CUTOFF_DBM = -95.0
STAIRS_RUN_M = 6.0  # horizontal length of one flight
STAIRS_STEPS = 24  # steps per flight (4 m / ~0.17 m risers)
CALIBRATION_S = (20.0, 40.0)  # arbitrary phone motion, then the same range static
MIN_DURATION_S = 100.0
BUILDING_ID = 1
PHONE = {'manufacturer': 'ipin-loc', 'model': 'SIM-PHONE', 'api': 26, 'release': '8.0.0'}
CHANNELS_24 = (2412, 2427, 2437, 2452, 2462)
CHANNELS_5 = (5180, 5200, 5240, 5500, 5560)

_DAYS = ('Mon', 'Tue', 'Wed', 'Thu', 'Fri', 'Sat', 'Sun')
_MONTHS = ('Jan', 'Feb', 'Mar', 'Apr', 'May', 'Jun', 'Jul', 'Aug', 'Sep', 'Oct', 'Nov', 'Dec')


@dataclass(frozen=True)
class AccessPoints:
    """One radio per row: xyz (K, 3) ENU metres, tx_dbm (K,) RSS at 1 m, exponent (K,)
    path-loss exponent; shadowing is a random-Fourier-feature field per radio (omega (K, F, 3),
    phase (K, F)) so that every log of the building sees the same radio map."""

    bssid: tuple[str, ...]
    ssid: tuple[str, ...]
    freq_mhz: np.ndarray
    xyz: np.ndarray
    floor: np.ndarray
    tx_dbm: np.ndarray
    exponent: np.ndarray
    omega: np.ndarray
    phase: np.ndarray
    floor_height_m: float = DEFAULT_FLOOR_HEIGHT_M
    shadow_db: float = 4.0
    floor_loss_db: float = 15.0

    def mean_rss(self, points: np.ndarray, radio: np.ndarray | None = None) -> np.ndarray:
        """Noise-free RSS (dBm): path loss + floors crossed + shadowing. points (N, 3) -> (N, K),
        or with radio (N,) indices the RSS of that radio at each point, (N,)."""
        if radio is None:
            return np.stack([self.mean_rss(points, np.full(len(points), k))
                             for k in range(len(self.bssid))], axis=1)
        d = np.linalg.norm(points - self.xyz[radio], axis=1)
        floors_crossed = np.abs(np.rint(points[:, 2] / self.floor_height_m) - self.floor[radio])
        arg = np.einsum('nd,nfd->nf', points, self.omega[radio]) + self.phase[radio]
        shadow = self.shadow_db * np.sqrt(2.0 / self.omega.shape[1]) * np.cos(arg).sum(axis=1)
        return (self.tx_dbm[radio] - 10.0 * self.exponent[radio] * np.log10(np.maximum(d, 1.0))
                - self.floor_loss_db * floors_crossed + shadow)


@dataclass(frozen=True)
class Building:
    """nodes (N, 3): x, y (ENU m), floor; edges (E, 2) node indices; kind per edge
    ('corridor' or 'stairs'); z of a node = floor * floor_height_m."""

    frame: LocalFrame
    floors: tuple[int, ...]
    nodes: np.ndarray
    edges: np.ndarray
    edge_kind: tuple[str, ...]
    aps: AccessPoints
    earth_field_ut: np.ndarray  # (3,) ENU
    mag_centres: np.ndarray  # (D, 3) ENU of local magnetic disturbances
    mag_moments: np.ndarray  # (D, 3) uT at the centre
    mag_scale_m: np.ndarray  # (D,)

    def node_xyz(self) -> np.ndarray:
        z = self.nodes[:, 2] * self.frame.floor_height_m
        return np.column_stack([self.nodes[:, :2], z])

    def edge_length(self) -> np.ndarray:
        xyz = self.node_xyz()
        return np.linalg.norm(xyz[self.edges[:, 0]] - xyz[self.edges[:, 1]], axis=1)

    def magnetic_field(self, points: np.ndarray) -> np.ndarray:
        """Earth field + local disturbances (uT, ENU) at points (N, 3)."""
        d2 = np.sum((points[:, None, :] - self.mag_centres[None]) ** 2, axis=2)
        weight = np.exp(-0.5 * d2 / self.mag_scale_m[None] ** 2)
        return self.earth_field_ut[None] + weight @ self.mag_moments

    def to_dict(self) -> dict:
        lat, lon = self.frame.to_wgs84(self.nodes[:, 0], self.nodes[:, 1])
        lengths = self.edge_length()
        return {
            'datum': self.frame.to_dict(),
            'building_id': BUILDING_ID,
            'floors': list(self.floors),
            'nodes': [
                {'id': i, 'x': round(float(n[0]), 3), 'y': round(float(n[1]), 3),
                 'floor': int(n[2]), 'lat': round(float(la), 12), 'lon': round(float(lo), 12)}
                for i, (n, la, lo) in enumerate(zip(self.nodes, lat, lon))
            ],
            'edges': [
                {'a': int(a), 'b': int(b), 'kind': k, 'length_m': round(float(length), 3)}
                for (a, b), k, length in zip(self.edges, self.edge_kind, lengths)
            ],
            'access_points': [
                {'bssid': b, 'ssid': s, 'freq_mhz': int(f), 'x': round(float(p[0]), 3),
                 'y': round(float(p[1]), 3), 'z': round(float(p[2]), 3), 'floor': int(fl),
                 'tx_dbm': round(float(tx), 2), 'path_loss_exponent': round(float(n), 3)}
                for b, s, f, p, fl, tx, n in zip(
                    self.aps.bssid, self.aps.ssid, self.aps.freq_mhz, self.aps.xyz,
                    self.aps.floor, self.aps.tx_dbm, self.aps.exponent)
            ],
            'wifi_model': {'shadowing_db': self.aps.shadow_db,
                           'floor_loss_db': self.aps.floor_loss_db,
                           'cutoff_dbm': WIFI_CUTOFF_DBM},
            'earth_field_ut_enu': [round(float(v), 3) for v in self.earth_field_ut],
        }


def make_building(rng: np.random.Generator) -> Building:
    """A rotated, jittered corridor grid repeated on 2-3 floors, joined by switchback stairs."""
    n_floors = int(rng.integers(2, 4))
    nx, ny = int(rng.integers(3, 5)), 3
    sx, sy = rng.uniform(8.0, 13.0, size=2)
    gx, gy = np.meshgrid(np.arange(nx) * sx, np.arange(ny) * sy, indexing='ij')
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    grid -= grid.mean(axis=0)
    grid += rng.uniform(-1.0, 1.0, size=grid.shape)
    ij = [(i, j) for i in range(nx) for j in range(ny)]
    grid_edges = [(a, b) for a, (ia, ja) in enumerate(ij) for b, (ib, jb) in enumerate(ij)
                  if a < b and abs(ia - ib) + abs(ja - jb) == 1]
    # stairs core at a grid corner (column 0): flights go outward along -x of the grid
    stair_cell = int(rng.integers(0, ny))
    stair_node = ij.index((0, stair_cell))
    n_grid = len(grid)
    nodes, edges, kinds = [], [], []
    for f in range(n_floors):
        keep = _drop_edges(rng, n_grid, grid_edges, fraction=0.25)
        nodes += [(x, y, f) for x, y in grid]
        edges += [(a + f * n_grid, b + f * n_grid) for a, b in keep]
        kinds += ['corridor'] * len(keep)
    outward = np.array([-1.0, 0.0]) * STAIRS_RUN_M
    for f in range(1, n_floors):
        landing = len(nodes)
        x, y = grid[stair_node] + outward
        nodes.append((x, y, f))
        edges += [(stair_node + (f - 1) * n_grid, landing), (landing, stair_node + f * n_grid)]
        kinds += ['stairs', 'corridor']
    nodes = np.array(nodes, dtype=float)
    angle = rng.uniform(0.0, 2.0 * np.pi)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    nodes[:, :2] = nodes[:, :2] @ rot.T
    frame = LocalFrame(round(float(rng.uniform(35.0, 55.0)), 5),
                       round(float(rng.uniform(-5.0, 20.0)), 5), DEFAULT_FLOOR_HEIGHT_M)
    lo, hi = nodes[:, :2].min(axis=0) - 3.0, nodes[:, :2].max(axis=0) + 3.0
    aps = _make_access_points(rng, n_floors, lo, hi, frame.floor_height_m)
    declination = np.radians(rng.uniform(-5.0, 5.0))
    horizontal, vertical = rng.uniform(18.0, 28.0), -rng.uniform(35.0, 48.0)
    earth = np.array([horizontal * np.sin(declination), horizontal * np.cos(declination),
                      vertical])
    n_dist = 15 * n_floors
    centres = np.column_stack([rng.uniform(lo[0], hi[0], n_dist),
                               rng.uniform(lo[1], hi[1], n_dist),
                               rng.integers(0, n_floors, n_dist) * frame.floor_height_m
                               + rng.uniform(-0.5, 1.5, n_dist)])
    return Building(
        frame=frame, floors=tuple(range(n_floors)), nodes=nodes,
        edges=np.array(edges, dtype=int), edge_kind=tuple(kinds), aps=aps, earth_field_ut=earth,
        mag_centres=centres, mag_moments=rng.normal(0.0, 9.0, size=(n_dist, 3)),
        mag_scale_m=rng.uniform(1.5, 3.5, n_dist),
    )


def _drop_edges(rng: np.random.Generator, n: int, edges: list[tuple[int, int]],
                fraction: float) -> list[tuple[int, int]]:
    """Remove about `fraction` of the corridors, never disconnecting the floor."""
    keep = list(edges)
    for k in rng.permutation(len(edges))[: int(round(fraction * len(edges)))]:
        trial = [e for e in keep if e != edges[k]]
        a, b = np.array(trial).T
        graph = csr_matrix((np.ones(len(trial)), (a, b)), shape=(n, n))
        if connected_components(graph, directed=False)[0] == 1:
            keep = trial
    return keep


def _make_access_points(rng: np.random.Generator, n_floors: int, lo: np.ndarray, hi: np.ndarray,
                        floor_height: float) -> AccessPoints:
    """8-11 AP sites per floor, each with a 2.4 GHz radio, about 60 % also with a 5 GHz one."""
    bssid, ssid, freq, xyz, floor, tx, expo = [], [], [], [], [], [], []
    site = 0
    for f in range(n_floors):
        for _ in range(int(rng.integers(8, 12))):
            site += 1
            p = (rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1]), f * floor_height + 2.5)
            bands = [int(rng.choice(CHANNELS_24))]
            if rng.random() < 0.6:
                bands.append(int(rng.choice(CHANNELS_5)))
            for mhz in bands:
                radio = len(bssid) + 1
                bssid.append(f'20:23:00:00:{radio // 100:02d}:{radio % 100:02d}')
                ssid.append(f'SIM_{site:04d}')
                freq.append(mhz)
                xyz.append(p)
                floor.append(f)
                five = mhz > 5000
                tx.append(rng.uniform(-42.0, -34.0) - (6.0 if five else 0.0))
                expo.append(rng.uniform(2.6, 3.2) + (0.3 if five else 0.0))
    k, n_features = len(bssid), 12
    omega = rng.normal(0.0, 1.0 / 4.0, size=(k, n_features, 3))  # ~4 m correlation length
    return AccessPoints(
        bssid=tuple(bssid), ssid=tuple(ssid), freq_mhz=np.array(freq), xyz=np.array(xyz),
        floor=np.array(floor), tx_dbm=np.array(tx), exponent=np.array(expo), omega=omega,
        phase=rng.uniform(0.0, 2.0 * np.pi, size=(k, n_features)), floor_height_m=floor_height,
    )


@dataclass(frozen=True)
class Walker:
    """Per-log gait and phone holding."""

    step_hz: float
    step_m: float
    stairs_hz: float
    tilt_rad: float  # phone pitch: top edge raised above horizontal
    hold_yaw_rad: float  # phone yaw relative to the walking direction
    bounce: float  # vertical acceleration amplitude, m/s^2

    @classmethod
    def draw(cls, rng: np.random.Generator) -> Walker:
        return cls(step_hz=rng.uniform(1.6, 2.0), step_m=rng.uniform(0.55, 0.75),
                   stairs_hz=rng.uniform(1.3, 1.6), tilt_rad=np.radians(rng.uniform(30.0, 50.0)),
                   hold_yaw_rad=np.radians(rng.normal(0.0, 4.0)), bounce=rng.uniform(1.2, 1.8))


@dataclass(frozen=True)
class Route:
    """Knots of a piecewise-linear walk: t (M,), xyz (M, 3); moving (M-1,) and step_hz (M-1,)
    per interval; landmarks: times, node ids (POSI rows)."""

    t: np.ndarray
    xyz: np.ndarray
    moving: np.ndarray
    step_hz: np.ndarray
    landmark_t: np.ndarray
    landmark_node: np.ndarray
    calibration_end: float


def plan_route(building: Building, walker: Walker, rng: np.random.Generator,
               duration_s: float) -> Route:
    """Calibration + static at a start node, then shortest paths to random targets (the first
    on another floor) until the walking budget is used; pauses at ~20 % of the landmarks."""
    xyz = building.node_xyz()
    lengths = building.edge_length()
    n = len(xyz)
    a, b = building.edges.T
    graph = csr_matrix((np.r_[lengths, lengths], (np.r_[a, b], np.r_[b, a])), shape=(n, n))
    stairs = {frozenset(map(int, e)) for e, k in zip(building.edges, building.edge_kind)
              if k == 'stairs'}
    calib = rng.uniform(*CALIBRATION_S)
    static = rng.uniform(*CALIBRATION_S)
    t_walk0 = calib + static
    tail = rng.uniform(1.5, 4.0)
    budget = duration_s - t_walk0 - tail
    if budget < 20.0:
        raise ValueError(f'duration {duration_s:.0f} s leaves {budget:.0f} s of walking after '
                         f'the calibration phase; use at least {MIN_DURATION_S:.0f} s')
    node = int(rng.integers(0, n))
    knots_t, knots_node, moving, hz = [0.0, t_walk0], [node, node], [False], []
    hz.append(0.0)
    lm_t, lm_node = [t_walk0], [node]
    t = t_walk0
    first = True
    while t - t_walk0 < budget:
        floor = building.nodes[node, 2]
        choices = [k for k in range(n) if k != node
                   and (not first or len(building.floors) == 1 or building.nodes[k, 2] != floor)]
        target = int(rng.choice(choices))
        first = False
        _, pred = dijkstra(graph, indices=node, return_predecessors=True)
        path = [target]
        while path[-1] != node:
            path.append(int(pred[path[-1]]))
        for nxt in reversed(path[:-1]):
            on_stairs = frozenset((node, nxt)) in stairs
            speed_var = rng.uniform(0.94, 1.06)
            if on_stairs:
                step_hz = walker.stairs_hz * speed_var
                speed = step_hz * STAIRS_RUN_M / STAIRS_STEPS
                dist = np.linalg.norm(xyz[nxt, :2] - xyz[node, :2])
            else:
                step_hz = walker.step_hz * speed_var
                speed = step_hz * walker.step_m
                dist = np.linalg.norm(xyz[nxt] - xyz[node])
            t += dist / speed
            knots_t.append(t)
            knots_node.append(nxt)
            moving.append(True)
            hz.append(step_hz)
            lm_t.append(t)
            lm_node.append(nxt)
            node = nxt
            if t - t_walk0 >= budget:
                break
            if rng.random() < 0.2:
                t += rng.uniform(3.0, 15.0)
                knots_t.append(t)
                knots_node.append(node)
                moving.append(False)
                hz.append(0.0)
                lm_t.append(t)
                lm_node.append(node)
    knots_t.append(t + tail)
    knots_node.append(node)
    moving.append(False)
    hz.append(0.0)
    return Route(t=np.array(knots_t), xyz=xyz[knots_node], moving=np.array(moving),
                 step_hz=np.array(hz), landmark_t=np.array(lm_t),
                 landmark_node=np.array(lm_node), calibration_end=calib)


def _band_noise(rng: np.random.Generator, n: int, lo_hz: float | None, hi_hz: float,
                std: float, dims: int = 3) -> np.ndarray:
    """Gaussian noise with a spectrum of about [lo_hz, hi_hz] at FINE_HZ, scaled to `std`,
    (n, dims): a difference of Gaussian smoothings, free of the start-up transients that a
    recursive filter this narrow has."""
    x = gaussian_filter1d(rng.normal(size=(n, dims)), FINE_HZ / (2.0 * np.pi * hi_hz), axis=0)
    if lo_hz is not None:
        x -= gaussian_filter1d(x, FINE_HZ / (2.0 * np.pi * lo_hz), axis=0, mode='nearest')
    return x * (std / np.maximum(x.std(axis=0), 1e-12))


def _slow_noise(rng: np.random.Generator, t: np.ndarray, corr_s: float, std: float,
                dims: int = 1) -> np.ndarray:
    """Smooth noise with correlation time ~corr_s at times t, (len(t), dims); made on a coarse
    grid because a filter that slow at FINE_HZ is numerically poor and costly."""
    step = corr_s / 4.0
    knots = np.arange(-4.0 * corr_s, t[-1] + 4.0 * corr_s + step, step)
    x = gaussian_filter1d(rng.normal(size=(len(knots), dims)), sigma=4.0, axis=0)
    x *= std / np.maximum(x.std(axis=0), 1e-12)
    return np.column_stack([np.interp(t, knots, x[:, k]) for k in range(dims)])


@dataclass(frozen=True)
class Motion:
    """Truth on the fine grid: t (N,), xyz (N, 3), rot (phone -> ENU), specific force in the
    phone frame (N, 3), body rate (N, 3) rad/s, heading (N,) of travel (rad, CCW from east)."""

    t: np.ndarray
    xyz: np.ndarray
    rot: Rotation
    force: np.ndarray
    rate: np.ndarray
    heading: np.ndarray


def simulate_motion(route: Route, walker: Walker, rng: np.random.Generator) -> Motion:
    """Walker + phone kinematics along the route, vectorised on a FINE_HZ grid."""
    dt = 1.0 / FINE_HZ
    t = np.arange(0.0, route.t[-1], dt)
    n = len(t)
    xyz = np.column_stack([np.interp(t, route.t, route.xyz[:, k]) for k in range(3)])
    seg = np.clip(np.searchsorted(route.t, t, side='right') - 1, 0, len(route.moving) - 1)
    moving = route.moving[seg].astype(float)
    step_hz = route.step_hz[seg]

    # heading of travel per interval; standing keeps the previous (or first) heading
    delta = np.diff(route.xyz[:, :2], axis=0)
    raw = np.arctan2(delta[:, 1], delta[:, 0])
    seg_heading = np.empty(len(raw))
    current = raw[np.argmax(route.moving)] if route.moving.any() else 0.0
    for i, h in enumerate(raw):
        if route.moving[i]:
            turn = (h - current + np.pi) % (2.0 * np.pi) - np.pi
            if abs(abs(turn) - np.pi) < 1e-6:  # U-turn: either way round
                turn = np.pi if rng.random() < 0.5 else -np.pi
            current += turn
        seg_heading[i] = current
    heading = gaussian_filter1d(seg_heading[seg], sigma=0.3 * FINE_HZ, mode='nearest')

    envelope = gaussian_filter1d(moving, sigma=0.25 * FINE_HZ, mode='nearest')
    phase = 2.0 * np.pi * np.cumsum(step_hz * moving) * dt
    on_stairs = (step_hz > 0) & (np.abs(np.gradient(xyz[:, 2], dt)) > 0.05)
    bounce = walker.bounce * np.where(on_stairs, 1.3, 1.0)
    harmonic = rng.uniform(0.0, 2.0 * np.pi)
    vertical = bounce * envelope * (np.sin(phase) + 0.3 * np.sin(2.0 * phase + harmonic))
    surge = 0.8 * walker.bounce * envelope * np.sin(phase - 0.5 * np.pi)
    sway = 0.5 * walker.bounce * envelope * np.sin(0.5 * phase)
    forward = np.column_stack([np.cos(heading), np.sin(heading), np.zeros(n)])
    left = np.column_stack([-np.sin(heading), np.cos(heading), np.zeros(n)])
    accel = vertical[:, None] * np.array([0.0, 0.0, 1.0]) + surge[:, None] * forward \
        + sway[:, None] * left

    # phone attitude: yaw (phone y axis CCW from north), pitch (tilt), roll; wobble per step,
    # hand tremor, and the large arbitrary motion of the calibration phase
    calib = route.calibration_end
    wild = np.clip((calib - t) / 3.0, 0.0, 1.0)
    wild = 0.5 - 0.5 * np.cos(np.pi * wild)
    tremor = _band_noise(rng, n, 0.5, 6.0, np.radians(0.25))
    wander = _slow_noise(rng, t, 10.0, np.radians(2.0), 3)
    big = _slow_noise(rng, t, 0.35, 1.0, 3) * np.radians([90.0, 50.0, 60.0])
    yaw = heading - 0.5 * np.pi + walker.hold_yaw_rad + wander[:, 0] + tremor[:, 0] \
        + np.radians(2.5) * envelope * np.sin(0.5 * phase) + wild * big[:, 0]
    pitch = walker.tilt_rad + wander[:, 1] + tremor[:, 1] \
        + np.radians(2.0) * envelope * np.sin(phase + 1.0) + wild * big[:, 1]
    roll = wander[:, 2] + tremor[:, 2] + np.radians(4.0) * envelope * np.sin(0.5 * phase + 0.5) \
        + wild * big[:, 2]
    rot = Rotation.from_euler('ZXY', np.column_stack([yaw, pitch, roll]))
    accel += wild[:, None] * _band_noise(rng, n, 0.2, 4.0, 4.0)
    accel += _band_noise(rng, n, 0.5, 8.0, 0.25)
    force = rot.inv().apply(accel + np.array([0.0, 0.0, GRAVITY]))
    step = (rot[:-1].inv() * rot[1:]).as_rotvec() / dt
    rate = np.vstack([step[:1], 0.5 * (step[1:] + step[:-1]), step[-1:]])
    return Motion(t=t, xyz=xyz, rot=rot, force=force, rate=rate, heading=heading)


def _sample_times(rng: np.random.Generator, rate_hz: float, t_end: float,
                  start: float | None = None) -> np.ndarray:
    """Sensor clock: a slightly slow nominal rate with sub-millisecond jitter."""
    rate = rate_hz * rng.uniform(0.993, 1.0)
    t0 = rng.uniform(0.04, 0.1) if start is None else start
    t = t0 + np.arange(int((t_end - t0) * rate)) / rate
    return np.sort(t + rng.normal(0.0, 2e-4, size=len(t)))


def _app_times(rng: np.random.Generator, t: np.ndarray) -> np.ndarray:
    """AppTimestamp: sensor time + delivery latency, never decreasing."""
    return np.maximum.accumulate(t + 0.0008 + rng.exponential(0.002, size=len(t)))


def _interp(t: np.ndarray, grid: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t, grid, values[:, k]) for k in range(values.shape[1])])


def _lines(fmt: str, *columns) -> list[str]:
    return [fmt % row for row in zip(*(np.asarray(c).tolist() for c in columns))]


def _ahrs_angles(rot: Rotation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GetSensorData convention (checked on the real logs): pitch = asin(R21),
    roll = atan2(-R20, R22), yaw = atan2(-R01, R11), degrees, yaw CCW from north."""
    m = rot.as_matrix()
    pitch = np.degrees(np.arcsin(np.clip(m[:, 2, 1], -1.0, 1.0)))
    roll = np.degrees(np.arctan2(-m[:, 2, 0], m[:, 2, 2]))
    yaw = np.degrees(np.arctan2(-m[:, 0, 1], m[:, 1, 1]))
    return pitch, roll, yaw


def _header(created: str) -> list[str]:
    fmt_lines = [
        ("Accelerometer data: \t", "'ACCE;AppTimestamp(s);SensorTimestamp(s);Acc_X(m/s^2);"
         "Acc_Y(m/s^2);Acc_Z(m/s^2);Accuracy(integer)'"),
        ("Gyroscope data:     \t", "'GYRO;AppTimestamp(s);SensorTimestamp(s);Gyr_X(rad/s);"
         "Gyr_Y(rad/s);Gyr_Z(rad/s);Accuracy(integer)'"),
        ("Magnetometer data:  \t", "'MAGN;AppTimestamp(s);SensorTimestamp(s);Mag_X(uT);;Mag_Y(uT);"
         "Mag_Z(uT);Accuracy(integer)'"),
        ("Pressure data:      \t", "'PRES;AppTimestamp(s);SensorTimestamp(s);Pres(mbar);"
         "Accuracy(integer)'"),
        ("Orientation data:   \t", "'AHRS;AppTimestamp(s);SensorTimestamp(s);PitchX(deg);"
         "RollY(deg);YawZ(deg);Quat(2);Quat(3);Quat(4);Accuracy(int)'"),
        ("WIFI data:          \t", "'WIFI;AppTimestamp(s);SensorTimeStamp(s);Name_SSID;MAC_BSSID;"
         "Frequency;RSS(dBm);'"),
        ("POSI Reference:    \t\t", "'POSI;Timestamp(s);Counter;Latitude(degrees); "
         "Longitude(degrees);floor ID(0,1,2..4);Building ID(0,1,2..3);'"),
    ]
    return [
        "% LogFile created by the 'GetSensorData' App for Android.",
        f'% Date of creation: {created}',
        '% Developed by LOPSI research group at CAR-CSIC, Spain '
        '(http://www.car.upm-csic.es/lopsi)',
        '% Version 2.21 July 2021',
        '% Synthetic logfile written by ipin-loc simulate (same format as GetSensorData 2.21)',
        '%',
        '% Phone used for this logfile:',
        f"% Manufacturer:            \t{PHONE['manufacturer']}",
        f"% Model:                   \t{PHONE['model']}",
        f"% API Android version:     \t{PHONE['api']}",
        f"% Android version Release: \t{PHONE['release']}",
        '%',
        '% LogFile Data format:',
        *[f'% {name}{spec}' for name, spec in fmt_lines],
        '% ',
        '% Note that there are two timestamps: ',
        "%  -'AppTimestamp' is set by the Android App as data is read. It is not representative "
        'of when data is actually captured by the sensor (but has a common time reference for '
        'all sensors)',
        "%  -'SensorTimestamp' is set by the sensor itself (the delta_time=SensorTimestamp(k)-"
        'SensorTimestamp(k-1) between two consecutive samples is an accurate estimate of the '
        'sampling interval). This timestamp is better for integrating inertial data. ',
        '',
    ]


def _creation_date(seed: int, index: int) -> str:
    """A made-up but fixed date, so the files do not depend on the clock."""
    day = (seed * 7 + index) % 28 + 1
    minutes = 9 * 60 + (seed * 37 + index * 11) % 480
    weekday = _DAYS[(day + 3) % 7]  # 1 March 2024 was a Friday
    return f'{weekday} Mar {day:02d} {minutes // 60:02d}:{minutes % 60:02d}:00 GMT+01:00 2024'


def simulate_log(building: Building, rng: np.random.Generator, created: str,
                 duration_s: float = 200.0) -> str:
    """One GetSensorData logfile (text) of a new walker on a new route in `building`."""
    walker = Walker.draw(rng)
    route = plan_route(building, walker, rng, duration_s)
    motion = simulate_motion(route, walker, rng)
    t_end = motion.t[-1]
    boot = rng.uniform(1000.0, 90000.0)  # SensorTimestamp: seconds since phone boot
    out_t, out_rank, out_lines = [], [], []

    def emit(rank: int, app: np.ndarray, lines: list[str]) -> None:
        out_t.append(np.round(np.asarray(app, dtype=float), 4))
        out_rank.append(np.full(len(lines), rank))
        out_lines.extend(lines)

    # accelerometer (+ AHRS on the same sensor clock, as the rotation vector is fused from it)
    t_acc = _sample_times(rng, RATES_HZ['ACCE'], t_end)
    app_acc = _app_times(rng, t_acc)
    force = _interp(t_acc, motion.t, motion.force)
    force += rng.normal(0.0, 0.05, size=3) + rng.normal(0.0, 0.03, size=force.shape)
    emit(2, app_acc, _lines('ACCE;%.4f;%.4f;%.5f;%.5f;%.5f;3', app_acc, boot + t_acc, *force.T))

    t_gyr = _sample_times(rng, RATES_HZ['GYRO'], t_end)
    app_gyr = _app_times(rng, t_gyr)
    rate = _interp(t_gyr, motion.t, motion.rate)
    rate += rng.normal(0.0, 0.005, size=3) + rng.normal(0.0, 0.01, size=rate.shape)
    emit(1, app_gyr, _lines('GYRO;%.4f;%.4f;%.5f;%.5f;%.5f;3', app_gyr, boot + t_gyr, *rate.T))

    t_mag = _sample_times(rng, RATES_HZ['MAGN'], t_end)
    app_mag = _app_times(rng, t_mag)
    idx = np.clip(np.rint(t_mag * FINE_HZ).astype(int), 0, len(motion.t) - 1)
    pos_mag = _interp(t_mag, motion.t, motion.xyz)
    field = motion.rot[idx].inv().apply(building.magnetic_field(pos_mag))
    field += rng.normal(0.0, 3.0, size=3) + rng.normal(0.0, 0.3, size=field.shape)
    field = np.round(field / 0.06) * 0.06  # the real magnetometers' resolution
    emit(0, app_mag, _lines('MAGN;%.4f;%.4f;%.5f;%.5f;%.5f;3', app_mag, boot + t_mag, *field.T))

    # AHRS: true attitude, yaw rotated in ENU by offset + slow drift + noise, small tilt error
    idx = np.clip(np.rint(t_acc * FINE_HZ).astype(int), 0, len(motion.t) - 1)
    n = len(t_acc)
    # the AHRS heading follows the magnetometer: a constant offset per log, the local field
    # disturbances (through the gyro fusion's lag; the fusion rejects large ones), a slow
    # drift and wander, small fast noise
    field_enu = building.magnetic_field(_interp(t_acc, motion.t, motion.xyz))
    earth = building.earth_field_ut
    bent = np.angle((field_enu[:, 0] + 1j * field_enu[:, 1]) * (earth[0] - 1j * earth[1]))
    wander = _slow_noise(rng, t_acc, 20.0, np.radians(rng.uniform(2.0, 4.0)))
    yaw_err = (np.radians(rng.uniform(-15.0, 15.0))
               - 0.4 * gaussian_filter1d(np.clip(bent, -0.5, 0.5), 2.0 * RATES_HZ['AHRS'],
                                         mode='nearest')
               + np.radians(rng.normal(0.0, 1.0)) / 60.0 * t_acc
               + wander[:, 0]
               + gaussian_filter1d(rng.normal(0.0, np.radians(2.0), n), 5.0))
    tilt_err = gaussian_filter1d(rng.normal(0.0, np.radians(1.5), (n, 2)), 5.0, axis=0)
    est = (Rotation.from_euler('z', yaw_err[:, None]) * motion.rot[idx]
           * Rotation.from_euler('XY', tilt_err))
    quat = est.as_quat()
    quat *= np.where(quat[:, 3:] < 0.0, -1.0, 1.0)
    pitch, roll, yaw = _ahrs_angles(est)
    app_ahrs = app_acc + 0.0004
    emit(3, app_ahrs, _lines('AHRS;%.4f;%.4f;%.6f;%.6f;%.6f;%.8f;%.8f;%.8f;3', app_ahrs,
                             boot + t_acc, pitch, roll, yaw, *quat[:, :3].T))

    # barometer: 12 Pa per metre, offset, slow drift, noise
    t_pre = _sample_times(rng, RATES_HZ['PRES'], t_end)
    app_pre = _app_times(rng, t_pre)
    z = np.interp(t_pre, motion.t, motion.xyz[:, 2])
    mbar = (rng.uniform(960.0, 1025.0) - PA_PER_M * z / 100.0
            + rng.normal(0.0, 0.01) * t_pre / 60.0
            + 0.02 * np.sin(2.0 * np.pi * t_pre / rng.uniform(200.0, 500.0) + rng.uniform(0, 6))
            + rng.normal(0.0, 0.005, len(t_pre)))
    emit(4, app_pre, _lines('PRES;%.4f;%.4f;%.4f;3', app_pre, boot + t_pre, mbar))

    emit(5, *_wifi_lines(building, motion, rng, boot))

    # landmarks: node positions, logged with a small click jitter
    lm_t = route.landmark_t + np.clip(rng.normal(0.0, 0.08, len(route.landmark_t)), -0.2, 0.2)
    lm_t = np.maximum.accumulate(lm_t)
    node = building.nodes[route.landmark_node]
    lat, lon = building.frame.to_wgs84(node[:, 0], node[:, 1])
    emit(6, lm_t, _lines('POSI;%.4f;%d;%.12f;%.12f;%d;%d', lm_t, np.arange(1, len(lm_t) + 1),
                         lat, lon, node[:, 2].astype(int), np.full(len(lm_t), BUILDING_ID)))

    times, ranks = np.concatenate(out_t), np.concatenate(out_rank)
    order = np.lexsort((np.arange(len(times)), ranks, times))
    body = [out_lines[i] for i in order.tolist()]
    return '\n'.join(_header(created) + body) + '\n'


def _wifi_lines(building: Building, motion: Motion, rng: np.random.Generator,
                boot: float) -> tuple[np.ndarray, list[str]]:
    """Scans every ~4 s; each radio measured at a random moment of the ~1.5 s scan before
    delivery; fast fading, random misses, the cut-off, sorted by RSS like the app."""
    aps = building.aps
    t_end = motion.t[-1]
    scan_t = rng.uniform(0.5, 3.0) + np.cumsum(rng.uniform(3.7, 4.4, size=int(t_end / 3.5) + 2))
    scan_t = scan_t[scan_t < t_end - 0.05]
    k = len(aps.bssid)
    heard_t = np.clip(scan_t[:, None] - rng.uniform(0.0, 1.5, size=(len(scan_t), k)), 0.0, None)
    radio = np.tile(np.arange(k), len(scan_t))
    mean = aps.mean_rss(_interp(heard_t.ravel(), motion.t, motion.xyz), radio)
    rss = np.rint(mean.reshape(len(scan_t), k) + rng.normal(0.0, 2.5, size=(len(scan_t), k)))
    heard = (rss >= WIFI_CUTOFF_DBM) & (rng.random((len(scan_t), k)) > 0.05)
    app, lines = [], []
    for i, t in enumerate(scan_t.tolist()):
        cols = np.flatnonzero(heard[i])
        cols = cols[np.argsort(-rss[i, cols], kind='stable')]
        sensor = boot + t - 0.03 + 0.0001 * np.arange(len(cols))
        for c, s in zip(cols.tolist(), sensor.tolist()):
            lines.append(f'WIFI;{t:.3f};{s:.4f};{aps.ssid[c]};{aps.bssid[c]};'
                         f'{aps.freq_mhz[c]};{int(rss[i, c])}')
            app.append(t)
    return np.array(app), lines


def simulate(out_dir: Path, seed: int, n_train: int = 4, n_test: int = 1,
             duration_s: float = 200.0) -> list[Path]:
    """Write `sim_train_XX.txt`, `sim_test_XX.txt` and `building.json` into out_dir; return the
    logfile paths (train first). Logs last about duration_s (landmarks end at a node)."""
    if n_train < 0 or n_test < 0 or n_train + n_test == 0:
        raise ValueError(f'need at least one log (got {n_train} train, {n_test} test)')
    if duration_s < MIN_DURATION_S:
        raise ValueError(f'duration {duration_s:g} s is shorter than {MIN_DURATION_S:g} s: the '
                         'calibration phase alone takes 40-80 s')
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    streams = np.random.SeedSequence(seed).spawn(1 + n_train + n_test)
    building = make_building(np.random.default_rng(streams[0]))
    names = [f'sim_train_{i + 1:02d}.txt' for i in range(n_train)]
    names += [f'sim_test_{i + 1:02d}.txt' for i in range(n_test)]
    paths = []
    for index, (name, stream) in enumerate(zip(names, streams[1:])):
        text = simulate_log(building, np.random.default_rng(stream),
                            _creation_date(seed, index), duration_s)
        path = out_dir / name
        path.write_text(text, encoding='utf-8')
        paths.append(path)
    info = building.to_dict()
    info['seed'] = seed
    info['logs'] = {'train': names[:n_train], 'test': names[n_train:]}
    (out_dir / 'building.json').write_text(json.dumps(info, indent=1) + '\n', encoding='utf-8')
    return paths
