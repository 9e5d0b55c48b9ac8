"""The phone's sensors sampled from the motion and written as a GetSensorData logfile:
accelerometer (specific force, bias, noise), gyroscope (body rate, bias, noise), AHRS (true
attitude with a constant per-log yaw offset, slow drift and noise), magnetometer (Earth field +
building disturbances, rotated into the phone), barometer (12 Pa per metre, drift, noise), WiFi
(the building's radio map, fast fading, -95 dBm cut-off), with the app's header and tags.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from ipin_loc_nodes.sim.building import BUILDING_ID, WIFI_CUTOFF_DBM, Building
from ipin_loc_nodes.sim.motion import FINE_HZ, Motion, simulate_motion, slow_noise
from ipin_loc_nodes.sim.route import Route, Walker, follow_route, plan_route

PA_PER_M = 12.0  # barometric gradient near sea level


RATES_HZ = {'ACCE': 50.0, 'GYRO': 100.0, 'MAGN': 50.0, 'AHRS': 50.0, 'PRES': 10.0}


PHONE = {'manufacturer': 'ipin-loc', 'model': 'SIM-PHONE', 'api': 26, 'release': '8.0.0'}


_DAYS = ('Mon', 'Tue', 'Wed', 'Thu', 'Fri', 'Sat', 'Sun')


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
        ('Accelerometer data: \t', "'ACCE;AppTimestamp(s);SensorTimestamp(s);Acc_X(m/s^2);"
         "Acc_Y(m/s^2);Acc_Z(m/s^2);Accuracy(integer)'"),
        ('Gyroscope data:     \t', "'GYRO;AppTimestamp(s);SensorTimestamp(s);Gyr_X(rad/s);"
         "Gyr_Y(rad/s);Gyr_Z(rad/s);Accuracy(integer)'"),
        ('Magnetometer data:  \t', "'MAGN;AppTimestamp(s);SensorTimestamp(s);Mag_X(uT);;Mag_Y(uT);"
         "Mag_Z(uT);Accuracy(integer)'"),
        ('Pressure data:      \t', "'PRES;AppTimestamp(s);SensorTimestamp(s);Pres(mbar);"
         "Accuracy(integer)'"),
        ('Orientation data:   \t', "'AHRS;AppTimestamp(s);SensorTimestamp(s);PitchX(deg);"
         "RollY(deg);YawZ(deg);Quat(2);Quat(3);Quat(4);Accuracy(int)'"),
        ('WIFI data:          \t', "'WIFI;AppTimestamp(s);SensorTimeStamp(s);Name_SSID;MAC_BSSID;"
         "Frequency;RSS(dBm);'"),
        ('POSI Reference:    \t\t', "'POSI;Timestamp(s);Counter;Latitude(degrees); "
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


def creation_date(seed: int, index: int) -> str:
    """A made-up but fixed date, so the files do not depend on the clock."""
    day = (seed * 7 + index) % 28 + 1
    minutes = 9 * 60 + (seed * 37 + index * 11) % 480
    weekday = _DAYS[(day + 3) % 7]  # 1 March 2024 was a Friday
    return f'{weekday} Mar {day:02d} {minutes // 60:02d}:{minutes % 60:02d}:00 GMT+01:00 2024'


def simulate_log(building: Building, rng: np.random.Generator, created: str,
                 duration_s: float = 200.0, follow: Route | None = None) -> tuple[str, Route]:
    """(GetSensorData logfile text, its route) of a new walker in `building`, on a new route
    of about duration_s, or walking `follow`'s route again (a repetition of that trial)."""
    walker = Walker.draw(rng)
    route = (plan_route(building, walker, rng, duration_s) if follow is None
             else follow_route(building, walker, rng, follow))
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
    wander = slow_noise(rng, t_acc, 20.0, np.radians(rng.uniform(2.0, 4.0)))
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
    return '\n'.join(_header(created) + body) + '\n', route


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
