"""Hostile messages on every input of the five nodes (one process: `--single-process`, as
`ipin-loc run --single-process` runs them): each is dropped and counted on /diagnostics and
the process goes on (issue 19: one WifiScan with a 400-digit stamp killed wifi_locator and
kalman_fusion, and with them, in one process, all five nodes). No FATAL, no traceback."""

from __future__ import annotations

import json
import math
import time

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from ros_harness import Harness, Lines, imu_msg, mag_msg, wait_for
from sensor_msgs.msg import FluidPressure, Image, Imu, MagneticField
from std_msgs.msg import Header, String

from ipin_loc_msgs_py import qos, topics

from ipin_loc_nodes.conversions import header, window_to_msg
from ipin_loc_nodes.core.windows import ImuWindow
from ipin_loc_nodes.runtime.process_graph import CONTAINER, ProcessGraph

SCAN = '{"version":1,"stamp":%s,"access_points":[]}'
HOSTILE_SCANS = [SCAN % ('9' * 400), SCAN % ('9' * 5000), SCAN % '1e12', '[' * 100_000,
                 '{"version":1,"stamp":1,"access_points":[{"bssid":"a","ssid":"",'
                 '"frequency_mhz":1,"rss_dbm":' + '9' * 400 + '}]}', 'x' * (5 << 20)]
HOSTILE_MARKS = ['[' * 100_000, '{"version":1,"counts":{"/imu":' + '9' * 5000 + '}}',
                 json.dumps({'version': 1, 'counts': {'/imu': 2**70}}), '{"version":1']


def _pose(t_sec: int, value: float) -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped()
    msg.header.stamp.sec = t_sec
    msg.pose.pose.position.x = value
    msg.pose.pose.orientation.w = 1.0
    msg.pose.covariance = [value] * 36
    return msg


def test_hostile_messages_are_counted_drops(ros_env, tiny_bundle):
    harness = Harness()
    lines: list[str] = []
    graph = ProcessGraph(tiny_bundle, env=ros_env, out=Lines(lines), single_process=True,
                         qos_mode=qos.REPLAY)
    try:
        harness.watch_diagnostics()
        harness.collect(PoseWithCovarianceStamped, topics.PROJECTED_POSE)  # its reader
        pubs = {t: harness.publisher(cls, t) for t, cls in (
            (topics.WIFI, String), (topics.IMU, Imu), (topics.MAGNETIC_FIELD, MagneticField),
            (topics.IMU_WINDOWS, Image), (topics.PDR_POSE, PoseWithCovarianceStamped),
            (topics.WIFI_POSE, PoseWithCovarianceStamped), (topics.PRESSURE, FluidPressure),
            (topics.FUSED_POSE, PoseWithCovarianceStamped), (topics.WIFI_NO_FIX, Header))}
        marks = harness.publisher(String, topics.STREAM_MARKS, qos.MARKS)
        initial = harness.publisher(PoseWithCovarianceStamped, topics.INITIAL_POSE,
                                    qos.LATCHED)
        graph.start()
        harness.wait_ready(topics.NODE_OUTPUT, timeout=180)
        wait_for(lambda: all(p.get_subscription_count() for p in pubs.values()), 30, 'inputs')
        for text in HOSTILE_SCANS:
            pubs[topics.WIFI].publish(String(data=text))
        for text in HOSTILE_MARKS:
            marks.publish(String(data=text))
        # a stream with one glitch far ahead: one sample dropped, not the rest
        for i in range(300):
            t = 100.0 + i * 0.02
            if i == 150:
                pubs[topics.IMU].publish(imu_msg(1e9, [0, 0, 9.8], [0, 0, 0], [0, 0, 0, 1]))
            pubs[topics.IMU].publish(imu_msg(t, [0.1, 0, 9.8], [0, 0, 0], [0, 0, 0, 1]))
            if i % 2 == 0:
                pubs[topics.MAGNETIC_FIELD].publish(mag_msg(t, [2e-5, 0, -4e-5]))
        pubs[topics.IMU].publish(imu_msg(106.0, [math.nan, 0, 9.8], [0, 0, 0], [0, 0, 0, 1]))
        window = Image(header=header(200.0, 'phone'), height=16, width=3, encoding='32FC1',
                       step=12, data=np.full(48, np.nan, '<f4').tobytes())
        pubs[topics.IMU_WINDOWS].publish(window)
        # windows on the stride grid, one of them stamped 1e9 s ahead: the PDR drops that one
        data = np.zeros((16, 50), np.float32)
        data[2], data[3], data[15] = 9.8, 9.8, 1.0  # gravity, |a|, quaternion w
        for k in range(20):
            t_end = 1e9 if k == 10 else 300.0 + 0.5 * k
            pubs[topics.IMU_WINDOWS].publish(window_to_msg(ImuWindow(t_end, data), 'phone'))
        for topic in (topics.PDR_POSE, topics.WIFI_POSE, topics.FUSED_POSE):
            pubs[topic].publish(_pose(2**31 - 1, math.inf))
            pubs[topic].publish(_pose(5, math.nan))
        initial.publish(_pose(5, math.nan))
        pubs[topics.PRESSURE].publish(FluidPressure(header=header(5.0, 'phone'),
                                                    fluid_pressure=math.inf))
        name = 'ipin_loc/{}'.format

        def dropped(node: str, reason: str) -> int:
            return int(harness.diagnostics.get(name(node), {}).get(f'dropped {reason}', 0))
        wait_for(lambda: dropped('wifi_locator', 'scan_malformed') == len(HOSTILE_SCANS)
                 and dropped('imu_windower', 'glitched_stamp') == 1
                 and dropped('imu_windower', 'imu_malformed') == 1
                 and dropped('deep_pdr', 'window_malformed') == 1
                 and dropped('deep_pdr', 'glitched_stamp') == 1
                 and dropped('kalman_fusion', 'odom_malformed') == 2
                 and dropped('kalman_fusion', 'wifi_malformed') == 2
                 and dropped('projection', 'pose_malformed') >= 1, 60, 'the drops counted')
        assert dropped('deep_pdr', 'mark_malformed') == len(HOSTILE_MARKS)
        windows = int(harness.diagnostics[name('imu_windower')]['published /imu/windows'])
        assert windows >= 8  # the samples after the glitch made their windows
        steps = int(harness.diagnostics[name('deep_pdr')].get('published /pdr/pose', 0))
        assert steps >= 19  # main: every window after the glitch dropped as out of order
        assert graph.dead() == {}, lines[-20:]  # main: the container died at the first scan
        time.sleep(1.5)
        assert graph.dead() == {}
    finally:
        codes = graph.stop()
        harness.close()
    log = ''.join(lines)
    assert codes == {CONTAINER: 0}, log[-2000:]
    assert 'Traceback' not in log and 'FATAL' not in log, log[-3000:]


def test_a_callback_that_raises_is_a_counted_drop_and_nothing_at_shutdown(ros_env):
    """GuardedNode: an exception no decoder foresaw is dropped and counted, the node goes on;
    once the context shuts down, what fails because of it is not reported at all."""
    import rclpy

    from ipin_loc_nodes.diagnostics import NodeDiagnostics
    from ipin_loc_nodes.node_common import GuardedNode

    context = rclpy.Context()
    rclpy.init(context=context, args=[])

    class Fragile(GuardedNode):
        def __init__(self) -> None:
            super().__init__('fragile', context=context)
            self.diag = NodeDiagnostics(self, ('/x',))
            self.sub = self.create_subscription(String, 'x', self.on_x, qos.STREAM)
            self.timer = self.create_timer(3600.0, self.tick)

        def on_x(self, msg) -> None:
            raise ZeroDivisionError(msg.data)

        def tick(self) -> None:
            raise RuntimeError("publisher's context is invalid")

    node = Fragile()
    try:
        node.sub.callback(String(data='unforeseen'))
        node.timer.callback()
        assert node.diag.dropped['callback_error'] == 2
        context.shutdown()
        node.sub.callback(String(data='at shutdown'))
        node.timer.callback()
        assert node.diag.dropped['callback_error'] == 2
    finally:
        node.destroy_node()
        context.try_shutdown()


def test_a_recording_is_renamed_into_place_when_complete(ros_env, tmp_path):
    """--record: the MCAP is written under a temporary name; an interrupted run leaves no
    torn file at the path (main wrote it in place)."""
    import rclpy

    from ipin_loc_nodes.bag.reader import read_summary
    from ipin_loc_nodes.bag.recorder import PoseRecorder

    context = rclpy.Context()
    rclpy.init(context=context, args=[])
    node = rclpy.create_node('recorder_test', context=context)
    out = tmp_path / 'poses.mcap'
    try:
        recorder = PoseRecorder(node, out)
        assert not out.exists() and len(list(tmp_path.iterdir())) == 1  # the temporary
        recorder.close()
        assert [p.name for p in tmp_path.iterdir()] == ['poses.mcap']
        assert topics.FUSED_POSE in read_summary(out).topics
    finally:
        node.destroy_node()
        context.try_shutdown()
