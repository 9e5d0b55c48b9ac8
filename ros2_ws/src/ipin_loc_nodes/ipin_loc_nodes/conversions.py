"""Messages <-> core types: the only module that knows both ROS messages and the pure core.

Every decoder validates and raises `MessageError` on malformed or non-finite input, so a node can
count the drop and go on. Stamps go through `seconds_to_stamp` / `stamp_to_seconds` only, so
every stage and the batch path see the same float64 times.

Pose covariance (PoseWithCovarianceStamped, 6x6 row-major x, y, z, roll, pitch, yaw): the 2x2
horizontal block is the core's `cov`; dimensions a stage does not estimate carry UNKNOWN_VAR. An
invalid WiFi fix carries covariance[0] = -1 (the ROS convention for 'unknown').
"""

from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped, Quaternion
from sensor_msgs.msg import FluidPressure, Image, Imu, MagneticField
from std_msgs.msg import Header

from ipin_loc_msgs_py import MessageError, WifiScan
from ipin_loc_msgs_py.local_frame import seconds_to_stamp, stamp_to_seconds

from ipin_loc_nodes.core.transport import (floor_of_z, floor_prob_to_z_var, own_floor_probability,
                                           z_var_to_floor_prob)

UNKNOWN_VAR = 1e6  # variance of a pose dimension the stage does not estimate (m^2 or rad^2)
WINDOW_ENCODING = '32FC1'
IX, IY, IZ, IYAW = 0, 7, 14, 35  # diagonal indices of the 6x6 covariance
IXY, IYX = 1, 6


def header(t: float, frame_id: str) -> Header:
    sec, nanosec = seconds_to_stamp(t)
    h = Header(frame_id=frame_id)
    h.stamp.sec, h.stamp.nanosec = sec, nanosec
    return h


def stamp_of(msg) -> float:
    """Header stamp of a message in log-time seconds."""
    return stamp_to_seconds(msg.header.stamp.sec, msg.header.stamp.nanosec)


def _finite(name: str, *values: float) -> None:
    if not all(math.isfinite(v) for v in values):
        raise MessageError(f'{name}: non-finite value')


# ----------------------------------------------------------------------------- sensor inputs


def imu_from_msg(msg: Imu) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Imu -> (t, accel (3,), gyro (3,), quat xyzw (4,)); quat is NaN when unknown
    (orientation_covariance[0] == -1, or NaN in the message: a log without AHRS)."""
    t = stamp_of(msg)
    a, g, q = msg.linear_acceleration, msg.angular_velocity, msg.orientation
    accel = np.array([a.x, a.y, a.z])
    gyro = np.array([g.x, g.y, g.z])
    _finite('Imu', t, *accel, *gyro)
    quat = np.array([q.x, q.y, q.z, q.w])
    if msg.orientation_covariance[0] == -1.0 or not np.all(np.isfinite(quat)):
        quat = np.full(4, np.nan)
    return t, accel, gyro, quat


def mag_from_msg(msg: MagneticField) -> tuple[float, np.ndarray]:
    """MagneticField -> (t, field (3,) tesla)."""
    t = stamp_of(msg)
    m = msg.magnetic_field
    field = np.array([m.x, m.y, m.z])
    _finite('MagneticField', t, *field)
    return t, field


def pressure_from_msg(msg: FluidPressure) -> tuple[float, float]:
    """FluidPressure -> (t, pascal)."""
    t = stamp_of(msg)
    _finite('FluidPressure', t, msg.fluid_pressure)
    if msg.fluid_pressure <= 0.0:
        raise MessageError(f'FluidPressure: non-positive pressure {msg.fluid_pressure}')
    return t, float(msg.fluid_pressure)


def scan_from_msg(msg) -> WifiScan:
    """std_msgs/String with WifiScan JSON -> WifiScan (MessageError when malformed)."""
    return WifiScan.from_json(msg.data)


def scan_stamp_ns(scan: WifiScan) -> int:
    """The scan's stamp as integer nanoseconds: the key that matches it to its fix."""
    sec, nanosec = seconds_to_stamp(scan.stamp)
    return sec * 1_000_000_000 + nanosec


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


# ----------------------------------------------------------------------------- IMU windows


def window_to_msg(window, frame_id: str) -> Image:
    """ImuWindow -> sensor_msgs/Image 32FC1: one row per channel, one column per sample."""
    data = np.ascontiguousarray(window.data, dtype='<f4')
    rows, cols = data.shape
    msg = Image(header=header(window.t_end, frame_id), height=rows, width=cols,
                encoding=WINDOW_ENCODING, is_bigendian=0, step=cols * 4)
    msg.data = data.tobytes()
    return msg


def window_from_msg(msg: Image, shape: tuple[int, int] | None = None):
    """sensor_msgs/Image 32FC1 -> ImuWindow; wrong encoding, size or NaN -> MessageError."""
    from ipin_loc_nodes.core.imu_windows import QUAT, ImuWindow

    if msg.encoding != WINDOW_ENCODING:
        raise MessageError(f'window: encoding {msg.encoding!r}, expected {WINDOW_ENCODING}')
    if shape is not None and (msg.height, msg.width) != tuple(shape):
        raise MessageError(f'window: {msg.height}x{msg.width}, expected {shape[0]}x{shape[1]}')
    if msg.step != msg.width * 4 or len(msg.data) != msg.height * msg.step:
        raise MessageError(f'window: step {msg.step} / {len(msg.data)} bytes do not match '
                           f'{msg.height}x{msg.width} float32')
    dtype = '>f4' if msg.is_bigendian else '<f4'
    data = np.frombuffer(bytes(msg.data), dtype=dtype).reshape(msg.height, msg.width)
    t = stamp_of(msg)
    _finite('window stamp', t)
    data = data.astype(np.float32)
    if not np.all(np.isfinite(data[:QUAT.start])):  # NaN orientation: a log without AHRS
        raise MessageError('window: non-finite sample')
    return ImuWindow(t_end=t, data=data)


# ----------------------------------------------------------------------------- poses


def _yaw_quaternion(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def _pose_msg(t: float, frame_id: str, x: float, y: float, z: float, cov2, z_var: float,
              yaw: float = 0.0, yaw_var: float = UNKNOWN_VAR) -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped(header=header(t, frame_id))
    p = msg.pose.pose
    p.position.x, p.position.y, p.position.z = float(x), float(y), float(z)
    p.orientation = _yaw_quaternion(yaw)
    cov = np.zeros(36)
    cov[[21, 28]] = UNKNOWN_VAR  # roll, pitch
    c = np.asarray(cov2, dtype=float).reshape(2, 2)
    cov[IX], cov[IXY], cov[IYX], cov[IY] = c[0, 0], c[0, 1], c[1, 0], c[1, 1]
    cov[IZ], cov[IYAW] = z_var, yaw_var
    msg.pose.covariance = cov.tolist()
    return msg


def _pose_fields(msg: PoseWithCovarianceStamped):
    t = stamp_of(msg)
    p = msg.pose.pose.position
    cov = np.asarray(msg.pose.covariance, dtype=float)
    return t, p.x, p.y, p.z, np.array([[cov[IX], cov[IXY]], [cov[IYX], cov[IY]]]), cov


def odom_to_msg(pose, frame_id: str) -> PoseWithCovarianceStamped:
    """OdomPose -> PoseWithCovarianceStamped in `odom` (z and yaw variance unknown)."""
    return _pose_msg(pose.t, frame_id, pose.x, pose.y, 0.0, pose.cov, UNKNOWN_VAR, yaw=pose.yaw)


def odom_from_msg(msg: PoseWithCovarianceStamped):
    """Pose in `odom` -> core.kalman_fusion.OdomEvent."""
    from ipin_loc_nodes.core.kalman_fusion import OdomEvent

    t, x, y, _, cov2, _ = _pose_fields(msg)
    _finite('odom pose', t, x, y, *cov2.ravel())
    return OdomEvent(t=t, x=x, y=y, cov=cov2)


def wifi_fix_to_msg(fix, frame_id: str, floors) -> PoseWithCovarianceStamped:
    """WifiFix -> pose in `map`, z = floors.z_of(floor); invalid -> covariance[0] = -1.

    The floor probability p rides in the z variance (core.transport: var_z = (1 - p) *
    floor_height^2; a sure floor is a sure z); the batch path makes the same round trip.
    """
    valid = bool(fix.valid)
    x, y = (fix.x, fix.y) if valid else (0.0, 0.0)
    floor = int(fix.floor) if valid else 0
    z_var = (floor_prob_to_z_var(own_floor_probability(fix), floors.floor_height_m) if valid
             else UNKNOWN_VAR)
    cov2 = np.asarray(fix.cov, dtype=float) if valid else np.zeros((2, 2))
    msg = _pose_msg(fix.t, frame_id, x, y, floors.z_of(floor), cov2, z_var)
    if not valid:
        cov = list(msg.pose.covariance)
        cov[IX] = -1.0
        msg.pose.covariance = cov
    return msg


def wifi_fix_from_msg(msg: PoseWithCovarianceStamped, floors):
    """Pose in `map` from wifi_locator -> core.kalman_fusion.WifiEvent."""
    from ipin_loc_nodes.core.kalman_fusion import WifiEvent

    t, x, y, z, cov2, cov = _pose_fields(msg)
    _finite('wifi pose', t)
    if cov[IX] == -1.0:
        return WifiEvent(t=t, x=math.nan, y=math.nan, cov=np.full((2, 2), np.nan), floor=0,
                         valid=False, floor_prob=0.0)
    _finite('wifi pose', x, y, z, cov[IZ], *cov2.ravel())
    return WifiEvent(t=t, x=x, y=y, cov=cov2, floor=floor_of_z(z, floors), valid=True,
                     floor_prob=z_var_to_floor_prob(cov[IZ], floors.floor_height_m))


def map_pose_to_msg(t: float, x: float, y: float, z: float, cov2,
                    frame_id: str) -> PoseWithCovarianceStamped:
    """A fused or projected pose -> pose in `map`; z = FusedPose.z (the z of its floor, as
    EST.csv has it), from which the floor is read back exactly (core.transport.floor_of_z)."""
    return _pose_msg(t, frame_id, x, y, z, cov2, UNKNOWN_VAR)


def fused_to_msg(pose, frame_id: str) -> PoseWithCovarianceStamped:
    return map_pose_to_msg(pose.t, pose.x, pose.y, pose.z, pose.cov, frame_id)


def map_pose_from_msg(msg: PoseWithCovarianceStamped, floors):
    """Pose in `map` -> (t, x, y, z, floor, cov 2x2)."""
    t, x, y, z, cov2, _ = _pose_fields(msg)
    _finite('pose', t, x, y, z, *cov2.ravel())
    return t, x, y, z, floor_of_z(z, floors), cov2


def pressure_event_from_msg(msg: FluidPressure, config):
    """FluidPressure -> the fusion's PressureEvent under FusionConfig `config`."""
    from ipin_loc_nodes.core.kalman_fusion import pressure_event

    return pressure_event(*pressure_from_msg(msg), config)


def initial_pose_from_msg(msg: PoseWithCovarianceStamped, frame):
    """/initialpose (z = floor * frame.floor_height_m, as the converter writes it)
    -> (t, x, y, floor)."""
    t, x, y, z, _, _ = _pose_fields(msg)
    _finite('initial pose', t, x, y, z)
    return t, x, y, int(frame.z_to_floor(z))
