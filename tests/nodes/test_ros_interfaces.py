"""The live-ready ROS interfaces (issue 11), tried with outside publishers and subscribers:
QoS that sensor drivers and RViz match, a graph no stalled viewer can crash, parameters that
apply in any namespace. Each test has its own ROS_DOMAIN_ID (conftest `ros_env`).
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from ros_harness import Harness, imu_msg, mag_msg, start_node, stop_node, wait_for
from sensor_msgs.msg import FluidPressure, Image, Imu, MagneticField
from std_msgs.msg import Header

from ipin_loc_msgs_py import pose_layout, qos, topics

from ipin_loc_nodes import conversions
from ipin_loc_nodes.core.types import MapPose, OdomPose
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.diagnostics import NodeDiagnostics
from ipin_loc_nodes.node_common import GuardedPublisher
from ipin_loc_nodes.runtime.process_graph import node_command

TESTS = Path(__file__).resolve().parents[1]
CONFIG = TESTS.parent / 'ros2_ws' / 'src' / 'ipin_loc_nodes' / 'config'
# RViz's "2D Pose Estimate": RELIABLE, VOLATILE, depth 5.
RVIZ_INITIAL_POSE = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.VOLATILE)


@pytest.fixture
def harness(ros_env):
    h = Harness()
    yield h
    h.close()


def _diag(harness, node: str) -> dict:
    return harness.diagnostics.get(f'ipin_loc/{node}', {})


def test_live_nodes_take_best_effort_sensors_and_rviz_initial_pose(ros_env, harness,
                                                                   tiny_bundle):
    """A driver's BEST_EFFORT /imu and /magnetic_field reach a live imu_windower (a replay one
    never matches them); a BEST_EFFORT /pressure and RViz's VOLATILE /initialpose start a live
    kalman_fusion, whose poses carry the PDR heading as orientation."""
    harness.watch_diagnostics()
    windows = harness.collect(Image, topics.IMU_WINDOWS, qos.LIVE_STREAM)
    fused = harness.collect(PoseWithCovarianceStamped, topics.FUSED_POSE, qos.LIVE_STREAM)
    imu_pub = harness.node.create_publisher(Imu, topics.IMU, qos_profile_sensor_data)
    mag_pub = harness.node.create_publisher(MagneticField, topics.MAGNETIC_FIELD,
                                            qos_profile_sensor_data)
    replay_imu_pub = harness.node.create_publisher(Imu, '/r' + topics.IMU,
                                                   qos_profile_sensor_data)
    pres_pub = harness.node.create_publisher(FluidPressure, topics.PRESSURE,
                                             qos_profile_sensor_data)
    odom_pub = harness.publisher(PoseWithCovarianceStamped, topics.PDR_POSE, qos.LIVE_STREAM)
    init_pub = harness.node.create_publisher(PoseWithCovarianceStamped, topics.INITIAL_POSE,
                                             RVIZ_INITIAL_POSE)
    procs = [start_node('imu_windower', ros_env, qos='live'),
             start_node('kalman_fusion', ros_env, tiny_bundle, qos='live', lag=1.0),
             subprocess.Popen(node_command('imu_windower', namespace='r',
                                           overrides={'qos': 'replay'}), env=ros_env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)]
    try:
        wait_for(lambda: all(p.get_subscription_count() for p in (
            imu_pub, mag_pub, pres_pub, odom_pub, init_pub)), 90, 'live nodes matched')
        # the replay node is there (discovered) but its RELIABLE subscription refuses BEST_EFFORT
        wait_for(lambda: harness.node.count_subscribers('/r' + topics.IMU) >= 1, 60, '/r/imu')
        rng = np.random.default_rng(3)
        for i in range(400):  # 100 Hz for 4 s, paced like a phone at 20x
            t = 1000.0 + 0.01 * i
            imu_pub.publish(imu_msg(t, rng.normal(size=3) + [0, 0, 9.8], [0.0, 0.0, 0.1],
                                    [0.0, 0.0, 0.0, 1.0]))
            replay_imu_pub.publish(imu_msg(t, [0.0, 0.0, 9.8], [0.0, 0.0, 0.0],
                                           [0.0, 0.0, 0.0, 1.0]))
            if i % 2 == 0:
                mag_pub.publish(mag_msg(t, [2e-5, 0.0, -4e-5]))
            time.sleep(0.0005)
        wait_for(lambda: len(windows) >= 1, 30, 'windows from BEST_EFFORT sensors')
        assert replay_imu_pub.get_subscription_count() == 0  # incompatible QoS: RELIABILITY

        t0, yaw = 10.0, math.pi / 2  # walking north at 1 m/s
        init_pub.publish(PoseWithCovarianceStamped(header=conversions.header(t0, 'map')))
        for k in range(1, 101):  # 10 s of PDR poses and barometer, 2 Hz / 10 Hz
            t = t0 + 0.1 * k
            pres_pub.publish(FluidPressure(header=conversions.header(t, 'phone'),
                                           fluid_pressure=101325.0))
            if k % 5 == 0:
                pose = OdomPose(t=t, x=0.0, y=0.1 * k, yaw=yaw, cov=np.eye(2) * 0.01 * k)
                odom_pub.publish(conversions.odom_to_msg(pose, 'odom'))
            time.sleep(0.002)
        wait_for(lambda: len(fused) >= 10, 60, 'fused poses from the live kalman_fusion')
        # every other /initialpose publisher matches too: latched, and BEST_EFFORT
        for profile in (qos.LATCHED, QoSProfile(depth=1, durability=DurabilityPolicy.VOLATILE,
                                                reliability=ReliabilityPolicy.BEST_EFFORT)):
            other = harness.node.create_publisher(PoseWithCovarianceStamped,
                                                  topics.INITIAL_POSE, profile)
            wait_for(lambda o=other: o.get_subscription_count() >= 1, 30, f'{profile} matched')
        assert all(p.poll() is None for p in procs)
    finally:
        outs = [stop_node(p) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    last = fused[-1].pose
    heading = pose_layout.quaternion_to_yaw(last.pose.orientation.x, last.pose.orientation.y,
                                            last.pose.orientation.z, last.pose.orientation.w)
    # the PDR's heading, turned by the filter's heading-bias estimate when it has that state
    # (whose variance the orientation then carries)
    if Model.load(tiny_bundle).fusion.heading_bias_sigma_deg > 0:
        assert abs(heading - yaw) < 0.2
        assert 0 < last.covariance[pose_layout.IYAW] < 1.0
    else:
        assert abs(heading - yaw) < 1e-9
        assert last.covariance[pose_layout.IYAW] == pose_layout.UNKNOWN_VAR
    assert last.pose.position.y > 2.0 and abs(last.pose.position.x) < 3.0


def test_a_subscriber_that_never_reads_leaves_the_node_alive_and_counting(ros_env, harness,
                                                                           tiny_bundle):
    """A KEEP_ALL subscriber that never reads /projected_pose and its NavSatFix while 100 000
    outputs flow: the live projection node never blocks nor dies, and /diagnostics counts."""
    harness.watch_diagnostics()
    got = [0]
    harness.node.create_subscription(PoseWithCovarianceStamped, topics.PROJECTED_POSE,
                                     lambda _m: got.__setitem__(0, got[0] + 1), qos.LIVE_STREAM)
    stalled = subprocess.Popen(
        [sys.executable, str(TESTS / 'ros_stalled_subscriber.py'),
         f'{topics.PROJECTED_POSE}=geometry_msgs/msg/PoseWithCovarianceStamped',
         f'{topics.PROJECTED_FIX}=sensor_msgs/msg/NavSatFix'],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert stalled.stdout.readline().strip() == 'READY'
    pub = harness.publisher(PoseWithCovarianceStamped, topics.FUSED_POSE, qos.LIVE_STREAM)
    proc = start_node('projection', ros_env, tiny_bundle, qos='live')
    target = 100_000  # outputs: /projected_pose + /projected_pose/fix
    published = lambda: sum(int(_diag(harness, 'projection').get(f'published {t}', 0))  # noqa
                            for t in (topics.PROJECTED_POSE, topics.PROJECTED_FIX))
    try:
        wait_for(lambda: pub.get_subscription_count() >= 1
                 and harness.node.count_subscribers(topics.PROJECTED_POSE) >= 2, 90, 'matched')
        wait_for(lambda: _diag(harness, 'projection').get(
            f'matched {topics.PROJECTED_POSE}') == '2', 60, 'projection sees both readers')
        sent, lost, frame = 0, 0, Model.load(tiny_bundle).frame
        burst = qos.LIVE_DEPTH // 2  # what the live queues on the way hold whole
        while published() < target:
            for _ in range(burst):
                sent += 1
                pose = MapPose(0.01 * sent, 0.0, 0.0, 0, np.eye(2))
                pub.publish(conversions.map_pose_to_msg(pose, 'map', frame))
            # pace by what the reading subscriber gets: on once it has the burst, or has got
            # nothing for 0.2 s (a live reader may lose some: those count as lost, so the next
            # burst waits for its own messages only, not for the lost ones a second each)
            last, idle_since = got[0], time.monotonic()
            while got[0] + lost < sent and time.monotonic() - idle_since < 0.2:
                time.sleep(0.002)
                if got[0] != last:
                    last, idle_since = got[0], time.monotonic()
            lost = sent - got[0]
            assert proc.poll() is None, 'projection died'
            if sent > 4 * target:
                break
        wait_for(lambda: published() >= target, 30, f'{target} outputs on /diagnostics')
        assert proc.poll() is None
        count = published()
        wait_for(lambda: published() == count and _diag(harness, 'projection').get(
            f'matched {topics.PROJECTED_POSE}') == '2', 10, 'diagnostics still coming')
    finally:
        out = stop_node(proc)
        stalled.kill()
        stalled.communicate()
    assert proc.returncode == 0, out
    assert 'Traceback' not in out and 'RCLError' not in out, out


class _FullReader:
    """A publisher whose reader is full: every publish fails as rcl's does."""

    def __init__(self, fail: int) -> None:
        self.fail, self.calls = fail, 0

    def publish(self, msg) -> None:
        self.calls += 1
        if self.calls <= self.fail:
            raise RuntimeError('cannot publish data')  # rclpy's RCLError is a RuntimeError

    def get_subscription_count(self) -> int:
        return 1


def test_guarded_publish_retries_in_replay_then_counts_and_goes_on(harness):
    diag = NodeDiagnostics(harness.node, ())
    guarded = GuardedPublisher(harness.node, Header, '/x', qos.STREAM, diag, retries=3)
    guarded.publisher = _FullReader(fail=2)  # slow reader: the third try gets through
    assert guarded.publish(Header()) and diag.published['/x'] == 1 and not diag.failed
    guarded.publisher = _FullReader(fail=10)  # stalled reader: 4 tries, then counted
    assert not guarded.publish(Header()) and guarded.publisher.calls == 4
    assert diag.failed['/x'] == 1 and diag.published['/x'] == 1
    values = {kv.key: kv.value for kv in diag.status().values}
    assert values['publish failed /x'] == '1'


def _call(harness, client, request):
    assert client.wait_for_service(timeout_sec=60)
    future = client.call_async(request)
    wait_for(future.done, 30, 'service reply')
    return future.result()


def test_a_namespaced_node_reads_its_yaml_and_declares_typed_read_only_parameters(
        ros_env, harness, tmp_path):
    """The shipped imu_windower.yaml, with stale_after_s 7.5, applies under -r __ns:=/x; the
    parameters are typed, ranged and read-only (a change would be ignored)."""
    text = (CONFIG / 'imu_windower.yaml').read_text()
    assert 'stale_after_s: 5.0' in text
    params = tmp_path / 'imu_windower.yaml'
    params.write_text(text.replace('stale_after_s: 5.0', 'stale_after_s: 7.5'))
    proc = subprocess.Popen(node_command('imu_windower', params_file=params, namespace='x'),
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        node = '/x/imu_windower'
        got = _call(harness, harness.node.create_client(GetParameters, f'{node}/get_parameters'),
                    GetParameters.Request(names=['stale_after_s', 'qos']))
        assert got.values[0].double_value == 7.5 and got.values[1].string_value == 'live'
        described = _call(harness, harness.node.create_client(
            DescribeParameters, f'{node}/describe_parameters'),
            DescribeParameters.Request(names=['stale_after_s', 'stride_s']))
        for d in described.descriptors:
            assert d.type == ParameterType.PARAMETER_DOUBLE and d.read_only
            assert d.floating_point_range[0].to_value == math.inf
        refused = _call(harness, harness.node.create_client(
            SetParameters, f'{node}/set_parameters'), SetParameters.Request(parameters=[
                Parameter(name='stale_after_s', value=ParameterValue(
                    type=ParameterType.PARAMETER_DOUBLE, double_value=1.0))]))
        assert not refused.results[0].successful
        assert proc.poll() is None
    finally:
        out = stop_node(proc)
    assert proc.returncode == 0, out
