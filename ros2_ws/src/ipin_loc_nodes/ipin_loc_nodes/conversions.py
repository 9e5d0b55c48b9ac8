"""Messages <-> core types: the only module that knows both ROS messages and the pure core.

Every decoder validates and raises `MessageError` on malformed or non-finite input, so a node can
count the drop and go on. Stamps go through `ipin_loc_msgs_py.stamps` and pose fields through
`ipin_loc_msgs_py.pose_layout` (covariance slots, floor <-> z), which the batch path applies
too, so every stage and the batch path see the same float64 values.
"""

from __future__ import annotations

import math
import struct

import numpy as np
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, Quaternion, TransformStamped
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import FluidPressure, Image, Imu, MagneticField, NavSatFix, NavSatStatus
from std_msgs.msg import Header

try:
    from tf2_msgs.msg import TFMessage
except ImportError:  # no tf2_msgs wheel on PyPI: /tf goes into recordings only (bag.recorder)
    TFMessage = None

from rclpy.serialization import deserialize_message

from ipin_loc_msgs_py import MessageError, WifiScan, pose_layout
from ipin_loc_msgs_py.frame import LocalFrame
from ipin_loc_msgs_py.stamps import seconds_to_ns, seconds_to_stamp, stamp_to_seconds

from ipin_loc_nodes.core.fusion.config import FusionConfig
from ipin_loc_nodes.core.fusion.events import (
    OdomEvent,
    PressureEvent,
    WifiEvent,
    no_fix_event,
    pressure_event,
    wifi_event,
    wifi_pose_fields,
)
from ipin_loc_nodes.core.types import MapPose, OdomPose, PdrStep, WifiFix
from ipin_loc_nodes.core.windows import QUAT, ImuWindow

WINDOW_ENCODING = '32FC1'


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


# The two sensor streams come at ~100 messages per second of log each: imu_windower takes
# them serialized (a raw subscription) and reads the fields straight from the CDR bytes, a
# fiftieth of what building the Python message costs. The layout is the message's, in the
# little-endian XCDR1 encoding every ROS 2 RMW sends: a 4-byte encapsulation header, then
# std_msgs/Header (int32 sec, uint32 nanosec, uint32 length + frame_id bytes), then the
# float64 fields, 8-byte aligned from the end of the encapsulation header. Any other encoding
# goes through rclpy's deserializer.
_CDR_LE = b'\x00\x01'
_STAMP = struct.Struct('<iII')  # sec, nanosec, frame_id length
# orientation 4, its covariance 9, angular_velocity 3 + 9, linear_acceleration 3 + 9
_IMU_DOUBLES = struct.Struct('<37d')
_MAG_DOUBLES = struct.Struct('<12d')  # magnetic_field 3, its covariance 9


def _cdr_fields(data: bytes, doubles: struct.Struct, what: str
                ) -> tuple[float, tuple[float, ...]] | None:
    """(stamp, the message's float64 fields) of little-endian XCDR1 bytes; None for another
    encoding; MessageError when the bytes are too short for the message."""
    if data[:2] != _CDR_LE:
        return None
    try:
        sec, nanosec, length = _STAMP.unpack_from(data, 4)
        start = 16 + length
        values = doubles.unpack_from(data, start + -(start - 4) % 8)
    except struct.error:
        raise MessageError(f'{what}: {len(data)} bytes, too short for the message') from None
    return stamp_to_seconds(sec, nanosec), values


def _all_finite(values) -> bool:
    return all(map(math.isfinite, values))


def imu_from_cdr(data: bytes) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Serialized sensor_msgs/Imu -> what imu_from_msg gives for the message."""
    fields = _cdr_fields(data, _IMU_DOUBLES, 'Imu')
    if fields is None:
        return imu_from_msg(_deserialize(data, Imu))
    t, v = fields
    gyro, accel = v[13:16], v[25:28]
    if not (math.isfinite(t) and _all_finite(gyro) and _all_finite(accel)):
        raise MessageError('Imu: non-finite value')
    quat = v[0:4]  # unknown: orientation_covariance[0] == -1, or not finite
    quat = np.full(4, np.nan) if v[4] == -1.0 or not _all_finite(quat) else np.array(quat)
    return t, np.array(accel), np.array(gyro), quat


def mag_from_cdr(data: bytes) -> tuple[float, np.ndarray]:
    """Serialized sensor_msgs/MagneticField -> what mag_from_msg gives for the message."""
    fields = _cdr_fields(data, _MAG_DOUBLES, 'MagneticField')
    if fields is None:
        return mag_from_msg(_deserialize(data, MagneticField))
    t, v = fields
    if not (math.isfinite(t) and _all_finite(v[0:3])):
        raise MessageError('MagneticField: non-finite value')
    return t, np.array(v[0:3])


def _deserialize(data: bytes, msg_type):
    try:
        return deserialize_message(data, msg_type)
    except Exception as exc:  # rclpy raises a bare RuntimeError-like for bad bytes
        raise MessageError(f'{msg_type.__name__}: cannot deserialize: {exc}') from None


def pressure_from_msg(msg: FluidPressure) -> tuple[float, float]:
    """FluidPressure -> (t, pascal)."""
    t = stamp_of(msg)
    _finite('FluidPressure', t, msg.fluid_pressure)
    if msg.fluid_pressure <= 0.0:
        raise MessageError(f'FluidPressure: non-positive pressure {msg.fluid_pressure}')
    return t, float(msg.fluid_pressure)


def pressure_event_from_msg(msg: FluidPressure, config: FusionConfig) -> PressureEvent:
    """FluidPressure -> the filter's PressureEvent under FusionConfig `config`."""
    return pressure_event(*pressure_from_msg(msg), config)


def scan_from_msg(msg) -> WifiScan:
    """std_msgs/String with WifiScan JSON -> WifiScan (MessageError when malformed)."""
    return WifiScan.from_json(msg.data)


def scan_stamp_ns(scan: WifiScan) -> int:
    """The scan's stamp as integer nanoseconds: the key that matches it to its fix."""
    return seconds_to_ns(scan.stamp)


# ----------------------------------------------------------------------------- IMU windows


def window_to_msg(window: ImuWindow, frame_id: str) -> Image:
    """ImuWindow -> sensor_msgs/Image 32FC1: one row per channel, one column per sample."""
    data = np.ascontiguousarray(window.data, dtype='<f4')
    rows, cols = data.shape
    msg = Image(header=header(window.t_end, frame_id), height=rows, width=cols,
                encoding=WINDOW_ENCODING, is_bigendian=0, step=cols * 4)
    msg.data = data.tobytes()
    return msg


def window_from_msg(msg: Image, shape: tuple[int, int] | None = None) -> ImuWindow:
    """sensor_msgs/Image 32FC1 -> ImuWindow; wrong encoding, size or NaN -> MessageError."""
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
    x, y, z, w = pose_layout.yaw_to_quaternion(yaw)
    return Quaternion(x=x, y=y, z=z, w=w)


def _yaw_of(q: Quaternion) -> float:
    return pose_layout.quaternion_to_yaw(q.x, q.y, q.z, q.w)


def _set_pose(p, x: float, y: float, z: float, yaw: float) -> None:
    """geometry_msgs/Pose p at (x, y, z) with heading yaw (NaN: unknown, identity)."""
    p.position.x, p.position.y, p.position.z = float(x), float(y), float(z)
    p.orientation = _yaw_quaternion(0.0 if math.isnan(yaw) else yaw)


def _pose_msg(t: float, frame_id: str, x: float, y: float, z: float, cov36: list[float],
              yaw: float = 0.0) -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped(header=header(t, frame_id))
    _set_pose(msg.pose.pose, x, y, z, yaw)
    msg.pose.covariance = cov36
    return msg


def _pose_fields(msg: PoseWithCovarianceStamped):
    """(t, x, y, z, 36 covariance values) of a pose message."""
    p = msg.pose.pose.position
    return stamp_of(msg), p.x, p.y, p.z, np.asarray(msg.pose.covariance, dtype=float)


def _var(v: float) -> float:
    return pose_layout.UNKNOWN_VAR if math.isnan(v) else float(v)


def odom_to_msg(pose: OdomPose, frame_id: str) -> PoseWithCovarianceStamped:
    """OdomPose -> PoseWithCovarianceStamped in `odom` (z and yaw variance unknown)."""
    cov = pose_layout.pose_covariance(pose.cov, pose_layout.UNKNOWN_VAR)
    return _pose_msg(pose.t, frame_id, pose.x, pose.y, 0.0, cov, yaw=pose.yaw)


def odom_from_msg(msg: PoseWithCovarianceStamped) -> OdomEvent:
    """Pose in `odom` -> the filter's OdomEvent (with the PDR's heading)."""
    t, x, y, _, cov = _pose_fields(msg)
    cov2 = pose_layout.horizontal_covariance(cov)
    _finite('odom pose', t, x, y, *cov2.ravel())
    return OdomEvent(t=t, x=x, y=y, cov=cov2, yaw=_yaw_of(msg.pose.pose.orientation))


def odometry_to_msg(pose: OdomPose, step: PdrStep, dt: float, frame_id: str,
                    child_frame_id: str) -> Odometry:
    """nav_msgs/Odometry of a PDR pose: the pose in `odom` with its covariance, and the twist
    of its last step (displacement / dt, in the child frame, whose x axis is the heading)
    with the step's variance / dt^2 per axis."""
    msg = Odometry(header=header(pose.t, frame_id), child_frame_id=child_frame_id)
    _set_pose(msg.pose.pose, pose.x, pose.y, 0.0, pose.yaw)
    msg.pose.covariance = pose_layout.pose_covariance(pose.cov, pose_layout.UNKNOWN_VAR)
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    vx, vy = step.dx / dt, step.dy / dt
    msg.twist.twist.linear.x, msg.twist.twist.linear.y = c * vx + s * vy, -s * vx + c * vy
    v_var = float(step.var) / (dt * dt)
    msg.twist.covariance = pose_layout.pose_covariance(np.eye(2) * v_var,
                                                       pose_layout.UNKNOWN_VAR)
    return msg


def transform_msg(t: float, frame_id: str, child_frame_id: str, x: float, y: float,
                  yaw: float, z: float = 0.0) -> TransformStamped:
    """geometry_msgs/TransformStamped frame_id -> child_frame_id (a translation and a yaw)."""
    msg = TransformStamped(header=header(t, frame_id), child_frame_id=child_frame_id)
    tr = msg.transform.translation
    tr.x, tr.y, tr.z = float(x), float(y), float(z)
    msg.transform.rotation = _yaw_quaternion(yaw)
    return msg


def odom_transform(pose: OdomPose, frame_id: str, child_frame_id: str) -> TransformStamped:
    """The odom -> phone transform of a PDR pose (what /tf carries for /pdr/odom)."""
    return transform_msg(pose.t, frame_id, child_frame_id, pose.x, pose.y, pose.yaw)


def map_to_odom_transform(pose: MapPose, map_frame: str,
                          odom_frame: str) -> TransformStamped | None:
    """The map -> odom transform at a fused pose (None when the pose does not carry one)."""
    if pose.map_to_odom is None:
        return None
    x, y, yaw = pose.map_to_odom
    return transform_msg(pose.t, map_frame, odom_frame, x, y, yaw)


def wifi_fix_to_msg(fix: WifiFix, frame_id: str, frame: LocalFrame) -> PoseWithCovarianceStamped:
    """A valid WifiFix -> pose in `map` (core.fusion.events.wifi_pose_fields: z of its floor,
    the floor probability in the z variance)."""
    t, x, y, z, cov = wifi_pose_fields(fix, frame.floor_height_m)
    return _pose_msg(t, frame_id, x, y, z, cov)


def wifi_fix_from_msg(msg: PoseWithCovarianceStamped, frame: LocalFrame) -> WifiEvent:
    """Pose in `map` from wifi_locator -> the filter's WifiEvent."""
    t, x, y, z, cov = _pose_fields(msg)
    _finite('wifi pose', t, x, y, z, cov[pose_layout.IZ],
            *pose_layout.horizontal_covariance(cov).ravel())
    return wifi_event(t, x, y, z, cov, frame.floor_height_m)


def no_fix_to_msg(fix: WifiFix, frame_id: str) -> Header:
    """A scan that gave no fix -> its /wifi/no_fix Header (the scan's stamp)."""
    return header(fix.t, frame_id)


def no_fix_from_msg(msg: Header) -> WifiEvent:
    """/wifi/no_fix -> the filter's event of a scan without a fix."""
    t = stamp_to_seconds(msg.stamp.sec, msg.stamp.nanosec)
    _finite('no fix', t)
    return no_fix_event(t)


def map_pose_to_msg(pose: MapPose, frame_id: str,
                    frame: LocalFrame) -> PoseWithCovarianceStamped:
    """A fused or projected pose -> pose in `map`, z = the z of its floor (pose_layout), the
    orientation its heading (identity and UNKNOWN_VAR when unknown)."""
    cov = pose_layout.pose_covariance(pose.cov, pose_layout.UNKNOWN_VAR, _var(pose.yaw_var))
    return _pose_msg(pose.t, frame_id, pose.x, pose.y, frame.floor_to_z(pose.floor), cov,
                     yaw=pose.yaw)


def map_pose_from_msg(msg: PoseWithCovarianceStamped, frame: LocalFrame) -> MapPose:
    """Pose in `map` -> MapPose (the floor read back from z, the heading from the
    orientation when its variance is known)."""
    t, x, y, z, cov = _pose_fields(msg)
    cov2 = pose_layout.horizontal_covariance(cov)
    _finite('pose', t, x, y, z, *cov2.ravel())
    yaw_var = float(cov[pose_layout.IYAW])
    known = math.isfinite(yaw_var) and yaw_var < pose_layout.UNKNOWN_VAR
    yaw = _yaw_of(msg.pose.pose.orientation)
    return MapPose(t, x, y, frame.z_to_floor(z), cov2, yaw=yaw,
                   yaw_var=yaw_var if known else math.nan)


def navsat_fix_to_msg(pose: MapPose, frame_id: str, frame: LocalFrame) -> NavSatFix:
    """A final pose -> sensor_msgs/NavSatFix: lat, lon from the map frame's datum (as EST.csv),
    altitude = the z of its floor above the datum (m), position covariance in ENU m^2 (the
    horizontal block and the floor's z variance), status STATUS_FIX."""
    lat, lon = frame.to_wgs84(pose.x, pose.y)
    msg = NavSatFix(header=header(pose.t, frame_id), latitude=float(lat), longitude=float(lon),
                    altitude=float(frame.floor_to_z(pose.floor)))
    msg.status.status = NavSatStatus.STATUS_FIX
    msg.status.service = 0  # no satellite service: WiFi, PDR and the barometer
    c = np.full((2, 2), pose_layout.UNKNOWN_VAR) if pose.cov is None else pose.cov
    msg.position_covariance = [float(c[0][0]), float(c[0][1]), 0.0,
                               float(c[1][0]), float(c[1][1]), 0.0,
                               0.0, 0.0, float(frame.floor_height_m ** 2 / 12.0)]
    msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_KNOWN
    return msg


def path_to_msg(poses: list[MapPose], frame_id: str, frame: LocalFrame) -> Path:
    """nav_msgs/Path of poses in `map` (stamped by the last one)."""
    msg = Path(header=header(poses[-1].t if poses else 0.0, frame_id))
    for pose in poses:
        ps = PoseStamped(header=header(pose.t, frame_id))
        _set_pose(ps.pose, pose.x, pose.y, frame.floor_to_z(pose.floor), pose.yaw)
        msg.poses.append(ps)
    return msg


def tf_message(transforms: list[TransformStamped]):
    """tf2_msgs/TFMessage of transforms (None where tf2_msgs is not importable)."""
    return None if TFMessage is None else TFMessage(transforms=transforms)


def initial_pose_from_msg(msg: PoseWithCovarianceStamped,
                          frame: LocalFrame) -> tuple[float, float, float, int]:
    """/initialpose in `map` -> (t, x, y, floor)."""
    t, x, y, z, _ = _pose_fields(msg)
    _finite('initial pose', t, x, y, z)
    return t, x, y, frame.z_to_floor(z)
