"""Messages <-> core types: every round trip exact, the batch path's round trip the same,
malformed messages refused with MessageError."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipin_loc_msgs_py import MessageError, pose_layout
from ipin_loc_msgs_py.frame import LocalFrame

from ipin_loc_nodes import conversions
from ipin_loc_nodes.core.fusion.events import odom_event, wifi_event_of_fix
from ipin_loc_nodes.core.types import MapPose, OdomPose, PdrStep, WifiFix
from ipin_loc_nodes.core.windows import ImuWindow


def test_conversions_round_trip_exact():
    rng = np.random.default_rng(0)
    data = rng.normal(size=(16, 50)).astype(np.float32)
    back = conversions.window_from_msg(conversions.window_to_msg(ImuWindow(12.5, data), 'phone'))
    assert back.t_end == 12.5 and np.array_equal(back.data, data)

    cov = np.array([[0.3, 0.01], [0.01, 0.2]])
    odom = conversions.odom_from_msg(conversions.odom_to_msg(
        OdomPose(t=3.25, x=1.0 / 3, y=-2.0, yaw=0.5, cov=cov), 'odom'))
    assert (odom.t, odom.x, odom.y) == (3.25, 1.0 / 3, -2.0) and np.array_equal(odom.cov, cov)
    batch_odom = odom_event(OdomPose(t=3.25, x=1.0 / 3, y=-2.0, yaw=0.5, cov=cov))
    assert odom.yaw == batch_odom.yaw and abs(odom.yaw - 0.5) < 1e-12  # the batch path's yaw

    frame = LocalFrame(49.45, 11.08)
    fix = WifiFix(t=7.125, x=4.2, y=-1.1, floor=2, cov=cov, valid=True,
                  floor_prob={0: 0.1, 1: 0.2, 2: 0.7})
    msg = conversions.wifi_fix_to_msg(fix, 'map', frame)
    assert msg.pose.pose.position.z == 8.0  # the map frame's z of floor 2
    event = conversions.wifi_fix_from_msg(msg, frame)
    assert (event.t, event.x, event.y, event.floor, event.valid) == (7.125, 4.2, -1.1, 2, True)
    assert abs(event.floor_prob - 0.7) < 1e-12
    assert_same_event(event, wifi_event_of_fix(fix, frame.floor_height_m))  # the batch path's
    with pytest.raises(ValueError, match='no_fix'):  # no fix is never a pose
        conversions.wifi_fix_to_msg(WifiFix.invalid(8.0, 2), 'map', frame)
    no_fix = conversions.no_fix_from_msg(conversions.no_fix_to_msg(WifiFix.invalid(8.0, 2),
                                                                   'map'))
    batch = wifi_event_of_fix(WifiFix.invalid(8.0, 2), frame.floor_height_m)
    assert (no_fix.t, no_fix.valid) == (batch.t, batch.valid) == (8.0, False)

    pose = MapPose(t=9.5, x=-3.25, y=7.0, floor=-2, cov=cov, yaw=2.5, yaw_var=0.04)
    msg = conversions.map_pose_to_msg(pose, 'map', frame)
    assert msg.pose.covariance[pose_layout.IYAW] == 0.04  # the heading's variance
    back = conversions.map_pose_from_msg(msg, frame)
    assert (back.t, back.x, back.y, back.floor) == (9.5, -3.25, 7.0, -2)
    assert np.array_equal(back.cov, cov)
    assert abs(back.yaw - 2.5) < 1e-12 and back.yaw_var == 0.04
    unknown = conversions.map_pose_to_msg(MapPose(9.5, 0.0, 0.0, 0, cov), 'map', frame)
    assert unknown.pose.covariance[pose_layout.IYAW] == pose_layout.UNKNOWN_VAR
    assert unknown.pose.pose.orientation.w == 1.0
    for floor in (-3, -1, 0, 1, 2, 7):
        assert frame.z_to_floor(frame.floor_to_z(floor)) == floor


def test_ros_tool_outputs_carry_the_pose_twist_heading_and_geography():
    cov = np.array([[0.3, 0.01], [0.01, 0.2]])
    yaw = math.pi / 2  # walking north
    pose = OdomPose(t=3.25, x=1.0, y=2.0, yaw=yaw, cov=cov)
    msg = conversions.odometry_to_msg(pose, PdrStep(dx=0.0, dy=0.7, walking_prob=0.9, var=0.01),
                                      0.5, 'odom', 'phone')
    assert (msg.header.frame_id, msg.child_frame_id) == ('odom', 'phone')
    assert (msg.pose.pose.position.x, msg.pose.pose.position.y) == (1.0, 2.0)
    assert msg.pose.covariance[0] == 0.3 and msg.pose.covariance[7] == 0.2
    # 0.7 m north in 0.5 s = 1.4 m/s forward in the phone frame, whose x is the heading
    assert abs(msg.twist.twist.linear.x - 1.4) < 1e-12 and abs(msg.twist.twist.linear.y) < 1e-12
    assert abs(msg.twist.covariance[0] - 0.04) < 1e-12  # 0.01 m^2 / (0.5 s)^2
    assert abs(msg.pose.pose.orientation.z - math.sin(yaw / 2)) < 1e-12

    frame = LocalFrame(49.45, 11.08)
    final = MapPose(t=9.5, x=10.0, y=-20.0, floor=2, cov=cov)
    fix = conversions.navsat_fix_to_msg(final, 'map', frame)
    lat, lon = frame.to_wgs84(10.0, -20.0)
    assert (fix.latitude, fix.longitude, fix.altitude) == (lat, lon, 8.0)
    assert fix.position_covariance[0] == 0.3 and fix.position_covariance[4] == 0.2
    assert fix.position_covariance_type == fix.COVARIANCE_TYPE_KNOWN
    assert fix.status.status == fix.status.STATUS_FIX

    track = conversions.path_to_msg([final, MapPose(10.0, 11.0, -20.0, 2, cov)], 'map', frame)
    assert [p.pose.position.x for p in track.poses] == [10.0, 11.0]
    assert track.header.stamp.sec == 10 and track.poses[0].pose.position.z == 8.0

    tf = conversions.map_to_odom_transform(MapPose(9.5, 3.0, 4.0, 0, cov,
                                                   map_to_odom=(2.0, 1.0, 0.0)), 'map', 'odom')
    assert (tf.header.frame_id, tf.child_frame_id) == ('map', 'odom')
    assert (tf.transform.translation.x, tf.transform.translation.y) == (2.0, 1.0)
    assert conversions.map_to_odom_transform(MapPose(9.5, 3.0, 4.0, 0, cov), 'map',
                                             'odom') is None


def assert_same_event(a, b) -> None:
    assert (a.t, a.x, a.y, a.floor, a.valid, a.floor_prob) == (
        b.t, b.x, b.y, b.floor, b.valid, b.floor_prob)
    assert np.array_equal(a.cov, b.cov)


def test_malformed_pose_messages_raise_message_error():
    frame = LocalFrame(49.45, 11.08)
    msg = conversions.map_pose_to_msg(MapPose(1.0, 0.0, 0.0, 0, np.eye(2)), 'map', frame)
    msg.pose.pose.position.x = math.nan
    with pytest.raises(MessageError, match='non-finite'):
        conversions.map_pose_from_msg(msg, frame)
    image = conversions.window_to_msg(ImuWindow(1.0, np.zeros((16, 50), np.float32)), 'phone')
    image.encoding = 'mono8'
    with pytest.raises(MessageError, match='encoding'):
        conversions.window_from_msg(image)


def _imu(rng, frame_id: str, orientation_unknown: bool = False):
    from sensor_msgs.msg import Imu

    msg = Imu()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(rng.integers(0, 2**31)), \
        int(rng.integers(0, 10**9))
    q = rng.normal(size=4)
    o = msg.orientation
    o.x, o.y, o.z, o.w = q / np.linalg.norm(q)
    g, a = rng.normal(size=3), rng.normal(size=3) * 9.8
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = g
    msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = a
    msg.orientation_covariance[0] = -1.0 if orientation_unknown else 0.01
    msg.angular_velocity_covariance[4] = 0.5
    msg.linear_acceleration_covariance[8] = 0.25
    return msg


def _same(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True) for x, y in zip(a, b))


@pytest.mark.parametrize('frame_id', ['', 'p', 'phone', 'phone_0', 'a' * 13])
def test_sensor_messages_read_from_their_cdr_bytes_as_from_the_message(frame_id):
    """imu_windower's raw subscriptions decode every field as rclpy's message gives it,
    whatever the frame_id's length (the alignment of the float64 fields after it)."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import MagneticField

    rng = np.random.default_rng(len(frame_id))
    for unknown in (False, True):
        msg = _imu(rng, frame_id, unknown)
        got = conversions.imu_from_cdr(bytes(serialize_message(msg)))
        assert _same(got, conversions.imu_from_msg(msg))
        assert np.isnan(got[3]).all() == unknown
    mag = MagneticField()
    mag.header.frame_id = frame_id
    mag.header.stamp.sec, mag.header.stamp.nanosec = 1700000000, 123456789
    mag.magnetic_field.x, mag.magnetic_field.y, mag.magnetic_field.z = 2e-5, -1e-5, 4e-5
    mag.magnetic_field_covariance[0] = 1e-12
    assert _same(conversions.mag_from_cdr(bytes(serialize_message(mag))),
                 conversions.mag_from_msg(mag))


def test_malformed_sensor_bytes_raise_message_error():
    from rclpy.serialization import serialize_message

    msg = _imu(np.random.default_rng(1), 'phone')
    data = bytes(serialize_message(msg))
    with pytest.raises(MessageError, match='too short'):
        conversions.imu_from_cdr(data[:60])
    with pytest.raises(MessageError, match='too short'):
        conversions.mag_from_cdr(data[:30])
    msg.angular_velocity.y = math.nan
    with pytest.raises(MessageError, match='non-finite'):
        conversions.imu_from_cdr(bytes(serialize_message(msg)))
    with pytest.raises(MessageError, match='cannot deserialize'):
        conversions.imu_from_cdr(b'\x01\x07' + data[2:20])  # another encoding: rclpy's way
