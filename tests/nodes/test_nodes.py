"""Node tests: each node alone in its own process, fed and read by a test node in this process.

Fresh rclpy context and ROS_DOMAIN_ID per test (conftest `ros_env`). Model-backed nodes use the
tiny trained bundle of the `tiny_bundle` fixture.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped
from ros_harness import Harness, imu_msg, mag_msg, start_node, stop_node, wait_for
from sensor_msgs.msg import FluidPressure, Image, Imu, MagneticField
from std_msgs.msg import Float32, Header, String

from ipin_loc_msgs_py import AccessPoint, WifiScan, qos, topics

from ipin_loc_nodes import conversions
from ipin_loc_nodes.core.fusion.filter import PoseFilter, fuse_events
from ipin_loc_nodes.core.types import MapPose, OdomPose, WifiFix
from ipin_loc_nodes.core.windows import WindowBuffer, WindowConfig, windows_from_streams
from ipin_loc_nodes.data.getsensordata import parse_logfile
from ipin_loc_nodes.data.landmarks import interpolate_constant_speed, landmarks_of
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.data.sensor_streams import imu_stream, mag_stream


@pytest.fixture
def harness(ros_env):
    h = Harness()
    yield h
    h.close()


# ----------------------------------------------------------------------------- imu_windower


@pytest.mark.parametrize('executor', ['events', 'single'])
def test_imu_windower_node_matches_core_and_counts_bad_input(ros_env, harness, executor):
    rng = np.random.default_rng(1)
    t_imu = 1000.0 + np.arange(400) * 0.01  # 100 Hz for 4 s
    t_mag = 1000.0 + np.arange(200) * 0.02
    acc = rng.normal(size=(400, 3)) + [0, 0, 9.8]
    gyro = rng.normal(scale=0.1, size=(400, 3))
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (400, 1))
    field = rng.normal(scale=1e-6, size=(200, 3)) + [2e-5, 0, -4e-5]

    core = WindowBuffer(WindowConfig())
    expected = []
    for i in np.argsort(np.concatenate([t_imu, t_mag]), kind='stable'):
        expected += (core.add_imu(t_imu[i], acc[i], gyro[i], quat[i]) if i < 400
                     else core.add_mag(t_mag[i - 400], field[i - 400]))

    harness.watch_diagnostics()
    windows = harness.collect(Image, topics.IMU_WINDOWS)
    imu_pub = harness.publisher(Imu, topics.IMU)
    mag_pub = harness.publisher(MagneticField, topics.MAGNETIC_FIELD)
    proc = start_node('imu_windower', ros_env, executor=executor)
    try:
        wait_for(lambda: imu_pub.get_subscription_count() and mag_pub.get_subscription_count()
                 and harness.node.count_publishers(topics.IMU_WINDOWS), 30, 'imu_windower')
        time.sleep(0.3)
        for i in range(200):
            mag_pub.publish(mag_msg(t_mag[i], field[i]))
        for i in range(400):
            imu_pub.publish(imu_msg(t_imu[i], acc[i], gyro[i], quat[i]))
            if i == 100:
                imu_pub.publish(imu_msg(t_imu[i] + 0.001, [math.nan, 0, 9.8], gyro[i], quat[i]))
                imu_pub.publish(imu_msg(t_imu[i] - 0.5, acc[i], gyro[i], quat[i]))
        wait_for(lambda: len(windows) >= len(expected), 20, 'windows')
        name = 'ipin_loc/imu_windower'
        # the snapshot that has every input and every window (one taken while the last windows
        # were still on their way would lack them)
        wait_for(lambda: harness.diagnostics.get(name, {}).get('received /imu') == '402'
                 and harness.diagnostics[name].get(f'published {topics.IMU_WINDOWS}')
                 == str(len(expected)), 10, 'diagnostics')
        diag = harness.diagnostics[name]
        assert proc.poll() is None, 'the node must survive bad input'
    finally:
        out = stop_node(proc)
    assert proc.returncode == 0, out
    assert len(expected) == 5 and len(windows) == len(expected)  # 1001.5 .. 1003.5
    for msg, win in zip(windows, expected):
        assert (msg.height, msg.width, msg.encoding) == (16, 50, '32FC1')
        assert msg.header.frame_id == topics.PHONE_FRAME
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        assert abs(t - win.t_end) < 1e-9
        assert np.array_equal(np.frombuffer(bytes(msg.data), '<f4').reshape(16, 50), win.data)
    assert diag['dropped imu_malformed'] == '1' and diag['dropped out_of_order'] == '1'
    assert diag[f'published {topics.IMU_WINDOWS}'] == str(len(expected))
    assert 'dropped (out_of_order' in out and 'dropped (imu_malformed' in out


def test_model_nodes_exit_with_the_missing_file_named(ros_env, tmp_path):
    names = ('deep_pdr', 'wifi_locator', 'kalman_fusion', 'projection')
    procs = [start_node(name, ros_env, tmp_path / 'no_model') for name in names]
    for proc in procs:
        out = stop_node(proc, wait_exit=True)
        assert proc.returncode == 2, out
        assert 'no_model' in out and 'cannot start' in out and 'Traceback' not in out
    proc = start_node('imu_windower', ros_env, executor='bogus')
    out = stop_node(proc, wait_exit=True)
    assert proc.returncode == 2 and "executor 'bogus'" in out and 'Traceback' not in out, out
    (tmp_path / 'empty').mkdir()
    proc = start_node('deep_pdr', ros_env, tmp_path / 'empty')
    out = stop_node(proc, wait_exit=True)
    assert proc.returncode == 2 and 'manifest.json' in out, out


# ----------------------------------------------------------------------------- model nodes


def _stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _wait_matched(harness, pubs, out_topic: str, timeout: float = 90.0) -> None:
    wait_for(lambda: all(p.get_subscription_count() for p in pubs)
             and harness.node.count_publishers(out_topic), timeout, f'node publishing {out_topic}')
    time.sleep(0.3)


def test_deep_pdr_node_integrates_windows_like_the_core(ros_env, harness, sim_dir,
                                                        tiny_bundle):
    model = Model.load(tiny_bundle)
    log = parse_logfile(sim_dir / 'sim_test_01.txt')
    windows = windows_from_streams(imu_stream(log), mag_stream(log), model.window)[60:100]
    pdr, integrator = model.pdr_stepper(), model.integrator()  # the model's default PDR
    expected = [integrator.step(w.t_end, pdr.step(w)) for w in windows]

    poses = harness.collect(PoseWithCovarianceStamped, topics.PDR_POSE)
    activity = harness.collect(Float32, topics.PDR_ACTIVITY)
    pub = harness.publisher(Image, topics.IMU_WINDOWS)
    proc = start_node('deep_pdr', ros_env, tiny_bundle)
    try:
        _wait_matched(harness, [pub], topics.PDR_POSE)
        for i, w in enumerate(windows):
            pub.publish(conversions.window_to_msg(w, topics.PHONE_FRAME))
            if i == 5:
                bad = conversions.window_to_msg(w, topics.PHONE_FRAME)
                bad.encoding = 'rgb8'
                pub.publish(bad)
        wait_for(lambda: len(poses) == len(expected) and len(activity) == len(expected), 30,
                 'PDR poses')
    finally:
        out = stop_node(proc)
    assert proc.returncode == 0, out
    for msg, pose in zip(poses, expected):
        assert msg.header.frame_id == topics.ODOM_FRAME and _stamp(msg) == pose.t
        p = msg.pose.pose.position
        assert (p.x, p.y) == (pose.x, pose.y)  # cumulative, bit for bit the core's
    cov = [m.pose.covariance[0] for m in poses]
    assert all(b >= a for a, b in zip(cov, cov[1:])) and cov[-1] > cov[0]
    assert all(0.0 <= a.data <= 1.0 for a in activity)
    assert 'dropped (window_malformed' in out


def test_wifi_locator_node_fixes_every_scan_near_the_truth(ros_env, harness, sim_dir,
                                                           tiny_bundle):
    log = parse_logfile(sim_dir / 'sim_test_01.txt')
    scans = [s for s in log.wifi if log.posi[0, 0] <= s.stamp <= log.posi[-1, 0]]
    harness.watch_diagnostics()
    fixes = harness.collect(PoseWithCovarianceStamped, topics.WIFI_POSE)
    no_fix = harness.collect(Header, topics.WIFI_NO_FIX)
    pub = harness.publisher(String, topics.WIFI)
    proc = start_node('wifi_locator', ros_env, tiny_bundle)
    try:
        _wait_matched(harness, [pub], topics.WIFI_POSE)
        pub.publish(String(data='{"version": 1, "stamp": 1.0'))  # malformed: dropped
        for scan in scans:
            pub.publish(String(data=scan.to_json()))
        # Bad readings (a BSSID twice, an RSS no receiver reports): dropped and counted.
        bad = WifiScan(stamp=scans[-1].stamp + 0.5, access_points=scans[-1].access_points + (
            scans[-1].access_points[0], AccessPoint('aa:bb:cc:dd:ee:01', 'x', 2437, 40.0)))
        pub.publish(String(data=bad.to_json()))
        empty = WifiScan(stamp=scans[-1].stamp + 1.0, access_points=(
            AccessPoint('aa:bb:cc:dd:ee:ff', 'unknown', 2437, -50.0),))
        pub.publish(String(data=empty.to_json()))
        wait_for(lambda: len(fixes) + len(no_fix) == len(scans) + 2, 60, 'an answer per scan')
        wait_for(lambda: harness.diagnostics.get('ipin_loc/wifi_locator', {})
                 .get('dropped scan_malformed') == '1', 10, 'malformed scan counted')
        wait_for(lambda: harness.diagnostics['ipin_loc/wifi_locator']
                 .get('readings dropped (duplicate bssid)') == '1', 10, 'bad readings counted')
        diag = harness.diagnostics['ipin_loc/wifi_locator']
        assert proc.poll() is None
    finally:
        out = stop_node(proc)
    assert proc.returncode == 0, out
    # a scan without a fix is no pose (robot_localization would fuse it): /wifi/no_fix
    no_fix_stamps = [h.stamp.sec + h.stamp.nanosec * 1e-9 for h in no_fix]
    assert no_fix_stamps[-1] == pytest.approx(empty.stamp, abs=1e-9)
    assert diag['invalid fixes'] == str(len(no_fix))
    assert diag['readings dropped (rss out of range)'] == '1'
    assert sorted([_stamp(m) for m in fixes] + no_fix_stamps[:-1]) == pytest.approx(
        [s.stamp for s in scans] + [bad.stamp], abs=1e-9)
    assert len(fixes) > 0.8 * len(scans)
    truth, _ = interpolate_constant_speed(landmarks_of(log, Model.load(tiny_bundle).frame),
                                          np.array([_stamp(m) for m in fixes]))
    xy = np.array([[m.pose.pose.position.x, m.pose.pose.position.y] for m in fixes])
    assert all(m.pose.covariance[0] > 0 for m in fixes)
    assert float(np.median(np.hypot(*(xy - truth).T))) < 15.0


def test_kalman_fusion_node_pulls_drifting_pdr_toward_wifi(ros_env, harness, tiny_bundle):
    model = Model.load(tiny_bundle)
    cfg = model.fusion
    t0, speed, drift = 10.0, 1.0, 1.3  # walks east at 1 m/s; the PDR says 1.3 m/s
    truth = lambda t: speed * max(0.0, t - t0)  # noqa: E731
    events = []  # (t, kind, message, core event)
    for k in range(1, 501):
        t = k * 0.1
        msg = FluidPressure(header=conversions.header(t, 'phone'), fluid_pressure=101325.0)
        events.append((t, 0, topics.PRESSURE, msg))
        if k % 5 == 0:
            x = drift * truth(t)
            pose = OdomPose(t=t, x=x, y=0.0, yaw=0.0, cov=np.eye(2) * (0.01 + 0.05 * x))
            events.append((t, 2, topics.PDR_POSE, conversions.odom_to_msg(pose, 'odom')))
        if k % 20 == 0:
            scan = WifiScan(stamp=t, access_points=(AccessPoint('a', 'b', 2437, -60.0),))
            fix = WifiFix(t=t, x=truth(t), y=0.0, floor=0, cov=np.eye(2) * 4.0, valid=True,
                          floor_prob={0: 1.0})
            events.append((t - 1e-6, 1, topics.WIFI, String(data=scan.to_json())))
            events.append((t, 1, topics.WIFI_POSE,
                           conversions.wifi_fix_to_msg(fix, 'map', model.frame)))
    core_events = []
    for _, _, topic, msg in events:
        if topic == topics.PRESSURE:
            core_events.append(conversions.pressure_event_from_msg(msg, cfg))
        elif topic == topics.PDR_POSE:
            core_events.append(conversions.odom_from_msg(msg))
        elif topic == topics.WIFI_POSE:
            core_events.append(conversions.wifi_fix_from_msg(msg, model.frame))
    paths = model.path_projector()  # the node's path constraint
    expected = fuse_events(PoseFilter(cfg, t0, 0.0, 0.0, 0, paths=paths,
                                      heading_map=model.heading_map()), core_events)

    fused = harness.collect(PoseWithCovarianceStamped, topics.FUSED_POSE)
    pubs = {topic: harness.publisher(msg_type, topic) for topic, msg_type in (
        (topics.PRESSURE, FluidPressure), (topics.PDR_POSE, PoseWithCovarianceStamped),
        (topics.WIFI, String), (topics.WIFI_POSE, PoseWithCovarianceStamped))}
    init_pub = harness.publisher(PoseWithCovarianceStamped, topics.INITIAL_POSE, qos.LATCHED)
    end_pub = harness.publisher(Header, topics.END_OF_LOG, qos.LATCHED)
    proc = start_node('kalman_fusion', ros_env, tiny_bundle, lag=1.0)
    try:
        _wait_matched(harness, [*pubs.values(), init_pub, end_pub], topics.FUSED_POSE)
        init = PoseWithCovarianceStamped(header=conversions.header(t0, 'map'))
        init_pub.publish(init)
        for _, _, topic, msg in sorted(events, key=lambda e: e[:2]):
            pubs[topic].publish(msg)
        end_pub.publish(conversions.header(50.0, 'map'))
        wait_for(lambda: len(fused) == len(expected), 30, 'fused poses')
        time.sleep(0.5)
    finally:
        out = stop_node(proc)
    assert proc.returncode == 0, out
    assert len(fused) == len(expected) == 81  # 10 s .. 50 s every 0.5 s
    for msg, pose in zip(fused, expected):
        assert _stamp(msg) == pose.t
        assert (msg.pose.pose.position.x, msg.pose.pose.position.y) == (pose.x, pose.y)
    end_x = fused[-1].pose.pose.position.x
    assert abs(end_x - truth(50.0)) < 0.25 * abs(drift * truth(50.0) - truth(50.0))


def test_kalman_fusion_node_does_not_wait_for_the_next_barometer_sample(ros_env, harness,
                                                                          tiny_bundle):
    """With pressure_delay_s, a pose goes out as soon as its PDR step arrives: the barometer
    samples it needs are those stamped up to t - delay, already in. One beyond that is held."""
    delay = Model.load(tiny_bundle).fusion.pressure_delay_s
    assert delay == 0.5
    fused = harness.collect(PoseWithCovarianceStamped, topics.FUSED_POSE)
    pres_pub = harness.publisher(FluidPressure, topics.PRESSURE)
    odom_pub = harness.publisher(PoseWithCovarianceStamped, topics.PDR_POSE)
    init_pub = harness.publisher(PoseWithCovarianceStamped, topics.INITIAL_POSE, qos.LATCHED)

    def pressure(t):
        pres_pub.publish(FluidPressure(header=conversions.header(t, 'phone'),
                                       fluid_pressure=101325.0))

    def odom(t):
        pose = OdomPose(t=t, x=t - 10.0, y=0.0, yaw=0.0, cov=np.eye(2) * 0.01)
        odom_pub.publish(conversions.odom_to_msg(pose, 'odom'))

    proc = start_node('kalman_fusion', ros_env, tiny_bundle, lag=30.0)
    try:
        _wait_matched(harness, [pres_pub, odom_pub, init_pub], topics.FUSED_POSE)
        init_pub.publish(PoseWithCovarianceStamped(header=conversions.header(10.0, 'map')))
        for t in np.round(np.arange(9.0, 11.65, 0.1), 1):  # the last sample is at 11.6
            pressure(float(t))
        for t in (10.0, 10.5, 11.0, 11.5, 12.0, 12.5):
            odom(t)
        wait_for(lambda: len(fused) == 5, 10, 'poses up to 11.6 + delay')
        time.sleep(2.0)  # far less than lag: the pose at 12.5 needs a sample >= 12.0
        held = len(fused)
        pressure(12.0)
        wait_for(lambda: len(fused) == 6, 10, 'the pose at 12.5')
    finally:
        out = stop_node(proc)
    assert proc.returncode == 0, out
    assert held == 5
    assert [_stamp(m) for m in fused] == [10.0, 10.5, 11.0, 11.5, 12.0, 12.5]


def test_kalman_fusion_node_refuses_a_start_in_another_building(ros_env, harness, tiny_bundle):
    """An /initialpose 6 km from the model's paths: ERROR on /diagnostics with the reason, no
    pose out, the events waiting meanwhile bounded by max_buffered_events; a later /initialpose
    in the building starts the filter and clears the error."""
    harness.watch_diagnostics()
    fused = harness.collect(PoseWithCovarianceStamped, topics.FUSED_POSE)
    odom_pub = harness.publisher(PoseWithCovarianceStamped, topics.PDR_POSE)
    init_pub = harness.publisher(PoseWithCovarianceStamped, topics.INITIAL_POSE, qos.LATCHED)
    name = 'ipin_loc/kalman_fusion'

    def initial_pose(t, y):
        msg = PoseWithCovarianceStamped(header=conversions.header(t, 'map'))
        msg.pose.pose.position.y = y
        init_pub.publish(msg)

    def walk(t_from):
        for t in np.arange(t_from, t_from + 3.01, 0.5):
            pose = OdomPose(t=float(t), x=float(t - t_from), y=0.0, yaw=0.0, cov=np.eye(2) * 0.01)
            odom_pub.publish(conversions.odom_to_msg(pose, 'odom'))

    proc = start_node('kalman_fusion', ros_env, tiny_bundle, lag=0.5, max_buffered_events=4)
    try:
        _wait_matched(harness, [odom_pub, init_pub], topics.FUSED_POSE)
        initial_pose(10.0, 6000.0)
        wait_for(lambda: harness.diagnostics.get(name, {}).get('error'), 10, 'the error')
        refused = dict(harness.diagnostics[name])
        walk(10.0)  # 7 PDR poses wait for a filter; the buffer keeps the newest 4
        wait_for(lambda: harness.diagnostics[name].get('dropped overflow') == '3', 10,
                 'the overflow counted')
        assert harness.diagnostics[name]['buffered events'] == '4'
        time.sleep(1.0)  # lag 0.5 s: any pose would be out by now
        n_refused = len(fused)
        initial_pose(20.0, 0.0)
        walk(20.0)
        wait_for(lambda: len(fused) >= 6, 10, 'poses after a good initial pose')
        wait_for(lambda: not harness.diagnostics[name].get('error'), 10, 'the error cleared')
        cleared = dict(harness.diagnostics[name])
    finally:
        out = stop_node(proc)
    assert proc.returncode == 0, out
    assert refused['_level'] == 2  # ERROR
    assert 'km from the nearest training position' in refused['error']
    assert refused['_message'] == refused['error']
    assert refused['initialised'] == 'False'
    assert n_refused == 0
    assert cleared['_level'] < 2 and 'error' not in cleared  # OK, or WARN if an input is stale
    assert cleared['initialised'] == 'True'
    assert min(_stamp(m) for m in fused) >= 20.0
    assert 'initial pose refused' in out and 'another building' in out


def test_projection_node_lands_on_a_training_path(ros_env, harness, tiny_bundle):
    model = Model.load(tiny_bundle)
    projector = model.path_projector()
    paths = projector.positions
    floor = sorted(paths)[0]
    rng = np.random.default_rng(2)
    on_path = paths[floor][rng.choice(len(paths[floor]), 10, replace=False)]
    queries = on_path + rng.normal(scale=1.5, size=on_path.shape)

    out_msgs = harness.collect(PoseWithCovarianceStamped, topics.PROJECTED_POSE)
    pub = harness.publisher(PoseWithCovarianceStamped, topics.FUSED_POSE)
    proc = start_node('projection', ros_env, tiny_bundle)
    try:
        _wait_matched(harness, [pub], topics.PROJECTED_POSE)
        for i, (x, y) in enumerate(queries):
            pub.publish(conversions.map_pose_to_msg(MapPose(100.0 + i, x, y, floor, np.eye(2)),
                                                    'map', model.frame))
        wait_for(lambda: len(out_msgs) == len(queries), 30, 'projected poses')
    finally:
        out = stop_node(proc)
    assert proc.returncode == 0, out

    def off_path(x: float, y: float) -> float:
        return float(np.min(np.hypot(*(paths[floor] - [x, y]).T)))

    after = []
    for i, msg in enumerate(out_msgs):
        p = msg.pose.pose.position
        assert (p.x, p.y) == projector.project(100.0 + i, *queries[i], floor)
        assert p.z == model.frame.floor_to_z(floor)
        after.append(off_path(p.x, p.y))
    before = np.array([off_path(*q) for q in queries])
    after = np.array(after)
    near = before <= projector.hold_distance_m  # pulled onto the paths in full
    far = before >= projector.release_distance_m  # implausibly far: let go
    assert near.sum() >= 5
    assert max(after[near]) < 1.0 and np.mean(after[near]) < 0.5 * np.mean(before[near])
    assert np.allclose(after[far], before[far])
    assert np.all(after <= before + 1e-9)
