"""kalman_fusion: PDR odometry + WiFi fixes + pressure -> /fused_pose (map) every 0.5 s log time.

Callbacks only decode and enqueue; a reorder buffer (core.fusion.reorder.ReorderBuffer) hands the
events to the pose filter (core.fusion.filter.PoseFilter) in header-stamp order, ties in
EVENT_ORDER, so the output is the one the batch path computes, whatever the replay rate. The raw
/wifi scans only announce which fixes are pending (answered by a /wifi/pose or a /wifi/no_fix); its
subscription is created first, so that a scan is seen before the poses stamped after it. Each
/fused_pose carries the filter's heading as its orientation; the map -> odom transform goes out on
/map_to_odom (and on /tf where tf2_msgs is importable). Nothing is published before an
/initialpose, nor after one far from every training position of the model (level ERROR on
/diagnostics). A stamp on /end_of_log is the last event (after everything at or before it): once it
is released every output is out, and /diagnostics says so at once ('end of log' and the published
count). Like the batch path, the filter is not flushed: the last row is the last grid time the
PDR reached.
With `wait_for_marks` (set by `ipin-loc run` and `ipin-loc evaal`; `replay` is its old name) the
wall clock never decides. The fusion waits for a slow input however long it takes, on in-band
evidence only: the player's marks on /stream_marks say how many scans were sent and when the next
one is stamped, and each stream's end (the player's for /wifi and /pressure, deep_pdr's for
/pdr/pose). Once every input has ended and every event is applied it ends /fused_pose with its own
final mark, at once, without waiting for /end_of_log or `lag`.
"""

from __future__ import annotations

import math

from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import FluidPressure
from std_msgs.msg import Header, String

from ipin_loc_msgs_py import MessageError, qos, topics
from ipin_loc_msgs_py.stamps import stamp_to_seconds
from ipin_loc_msgs_py.stream_marks import END_NS

from ipin_loc_nodes import conversions
from ipin_loc_nodes.core.fusion.config import FusionConfig
from ipin_loc_nodes.core.fusion.events import EVENT_ORDER
from ipin_loc_nodes.core.fusion.filter import PoseFilter
from ipin_loc_nodes.core.fusion.reorder import SCAN, ReorderBuffer
from ipin_loc_nodes.core.projection import OutsideModelError
from ipin_loc_nodes.diagnostics import NodeDiagnostics
from ipin_loc_nodes.node_common import (
    GuardedNode,
    StartupError,
    declare,
    declare_config,
    declare_qos,
    declare_stale_after,
    guarded_publisher,
    load_model,
    relative,
    run_node,
    tf_publisher,
)
from ipin_loc_nodes.stream_end import StreamEnd

ODOM, WIFI, PRESSURE, END = 'odom', 'wifi', 'pressure', 'end'
RELEASE_PERIOD_S = 0.05
LIVE_LAG_S = 2.0  # the `lag` parameter's default
NON_NEGATIVE = (0.0, math.inf)
# The ranges of FusionConfig's parameters (its __post_init__ checks the open bounds).
FUSION_BOUNDS = {name: NON_NEGATIVE for name in (
    'initial_sigma_m', 'process_noise_per_m', 'process_noise_per_s', 'wifi_cov_scale',
    'wifi_min_sigma_m', 'path_sigma_m', 'heading_bias_sigma_deg', 'heading_bias_walk_deg',
    'pressure_delay_s', 'max_start_distance_m', 'output_period_s', 'max_consecutive_gated',
    'heading_map_weight', 'path_hold_m', 'path_release_m', 'wifi_coverage_scale')}
FUSION_BOUNDS['gate_probability'] = (0.0, 1.0)


class KalmanFusion(GuardedNode):
    def __init__(self, **node_options) -> None:  # options: see runtime.container
        super().__init__('kalman_fusion', **node_options)
        model = load_model(self)
        profiles = declare_qos(self)
        self.config = declare_config(self, FusionConfig, model.fusion, bounds=FUSION_BOUNDS)
        wait_for_marks = declare(
            self, 'wait_for_marks', False, 'Wait for every input however slow, on the marks '
            'of /stream_marks (in-band), never on the wall clock (no `lag`), and end once every '
            'input has ended: for a recorded log or an EvaalAPI trial (ipin-loc run and '
            'ipin-loc evaal set it). false: live, `lag` decides.')
        wait_for_marks |= declare(self, 'replay', False, 'Old name of wait_for_marks (either '
                                  'true turns it on).')
        # Live only: waiting on the marks never goes on without an input, so it has no `lag`.
        lag_s = LIVE_LAG_S if wait_for_marks else declare(
            self, 'lag', LIVE_LAG_S, 'Without wait_for_marks (live): wall seconds to wait for a '
            'slower input (PDR, pressure, a pending WiFi fix) before going on without it.',
            bounds=NON_NEGATIVE)
        stale_after = declare_stale_after(self)
        max_buffered = declare(self, 'max_buffered_events', 200_000,
                               'Most events the reorder buffer holds (about 4 h of a phone '
                               'before an /initialpose); beyond it the oldest are dropped and '
                               "counted as 'dropped overflow'.", bounds=(1, math.inf))
        self.frame_id = declare(self, 'frame_id', topics.MAP_FRAME, 'Frame of /fused_pose.')
        self.odom_frame_id = declare(self, 'odom_frame_id', topics.ODOM_FRAME,
                                     'Child frame of the map -> odom transform (/map_to_odom).')
        self.frame = model.frame
        self.make_paths = model.path_projector  # the path constraint's paths
        self.make_paths()  # read now: a damaged file stops the start, not the first pose
        pdr = declare(self, 'pdr', model.default_pdr,
                      "Which PDR feeds /pdr/pose ('deep' or 'weinberg', as deep_pdr's `pdr`): "
                      "picks the heading map; default the model's.")
        if pdr not in ('deep', 'weinberg'):
            raise StartupError(f"parameter pdr: must be 'deep' or 'weinberg', got {pdr!r}")
        self.heading_map = model.heading_map(pdr)  # that PDR's heading error by place
        self.filter = None
        self.t0 = None
        self.ended_at = None
        self.inputs_ended = False
        try:
            self.buffer = ReorderBuffer((*EVENT_ORDER, END),
                                        gating=(ODOM, PRESSURE), wifi_kind=WIFI, lag_s=lag_s,
                                        max_events=max_buffered, replay=wait_for_marks)
        except ValueError as exc:
            raise StartupError(f'parameter max_buffered_events: {exc}') from None

        inputs = (topics.WIFI, topics.PDR_POSE, topics.WIFI_POSE, topics.PRESSURE)
        self.diag = NodeDiagnostics(self, inputs, stale_after)
        self.diag.extra['buffered events'] = lambda: len(self.buffer)
        self.diag.extra['pending wifi fixes'] = lambda: self.buffer.pending_scans
        self.diag.extra['inputs known complete to'] = self.buffer.progress_s
        self.diag.extra['went on without'] = lambda: dict(self.buffer.waived)
        self.diag.extra['initialised'] = lambda: self.filter is not None
        self.diag.extra['end of log'] = lambda: '' if self.ended_at is None else self.ended_at
        self.pub = guarded_publisher(self, PoseWithCovarianceStamped, topics.FUSED_POSE,
                                     profiles, self.diag, watch=True)
        self.transform_pub = guarded_publisher(self, TransformStamped, topics.MAP_TO_ODOM,
                                               profiles, self.diag)
        self.tf_pub = tf_publisher(self, self.diag)
        self.end = StreamEnd(self, self.diag, (topics.WIFI, topics.PRESSURE, topics.PDR_POSE),
                             (topics.FUSED_POSE,), auto=False, on_progress=self._on_progress)
        counting = self.end.counting
        # /wifi first: the SingleThreadedExecutor serves ready subscriptions in creation order
        # (the EventsExecutor serves them in arrival order, and a scan comes before its fix).
        self.create_subscription(String, relative(topics.WIFI),
                                 counting(topics.WIFI, self.on_scan), profiles.sensor)
        for profile in profiles.initial_pose:  # live: VOLATILE and latched publishers alike
            self.create_subscription(PoseWithCovarianceStamped, relative(topics.INITIAL_POSE),
                                     self.on_initial_pose, profile)
        self.create_subscription(PoseWithCovarianceStamped, relative(topics.PDR_POSE),
                                 counting(topics.PDR_POSE, self.on_odom), profiles.stream)
        self.create_subscription(PoseWithCovarianceStamped, relative(topics.WIFI_POSE),
                                 self.on_wifi, profiles.stream)
        self.create_subscription(Header, relative(topics.WIFI_NO_FIX), self.on_no_fix,
                                 profiles.stream)
        self.create_subscription(FluidPressure, relative(topics.PRESSURE),
                                 counting(topics.PRESSURE, self.on_pressure), profiles.sensor)
        self.create_subscription(Header, relative(topics.END_OF_LOG), self.on_end, qos.LATCHED)
        self.create_timer(RELEASE_PERIOD_S, self.release,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))

    def on_scan(self, msg: String) -> None:
        try:
            scan = conversions.scan_from_msg(msg)
        except MessageError:
            return self.diag.got(topics.WIFI)  # wifi_locator drops it too: no fix to wait for
        self.diag.got(topics.WIFI, scan.stamp)
        if not self.buffer.announce_scan(conversions.scan_stamp_ns(scan)):
            self.diag.drop('late', f'scan {scan.stamp:.3f} arrived after its time was passed')

    def on_initial_pose(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            t0, x0, y0, floor0 = conversions.initial_pose_from_msg(msg, self.frame)
        except MessageError as exc:
            return self.diag.drop('initial_pose_malformed', str(exc))
        if self.t0 == t0:
            return
        try:
            pose_filter = PoseFilter(self.config, t0, x0, y0, floor0, paths=self.make_paths(),
                                     heading_map=self.heading_map)
        except OutsideModelError as exc:  # nothing it estimated would be right
            if self.diag.error != str(exc):
                self.get_logger().error(f'initial pose refused: {exc}')
            self.diag.error = str(exc)
            self.diag.publish()
            return
        lat, lon = self.frame.to_wgs84(x0, y0)
        self.get_logger().info(
            f'initial pose t={t0:.3f} s: x={x0:.2f} y={y0:.2f} m floor {floor0} in frame '
            f"'{msg.header.frame_id or self.frame_id}' of the model (datum "
            f'{self.frame.lat0:.7f}, {self.frame.lon0:.7f}; the pose is at {float(lat):.7f}, '
            f'{float(lon):.7f})')
        self.diag.error = ''
        self.t0 = t0
        self.filter = pose_filter
        self.release()

    def on_odom(self, msg: PoseWithCovarianceStamped) -> None:
        self._enqueue(ODOM, topics.PDR_POSE, msg, conversions.odom_from_msg)

    def on_wifi(self, msg: PoseWithCovarianceStamped) -> None:
        self._enqueue(WIFI, topics.WIFI_POSE, msg,
                      lambda m: conversions.wifi_fix_from_msg(m, self.frame))

    def on_no_fix(self, msg: Header) -> None:
        self._enqueue(WIFI, topics.WIFI_NO_FIX, msg, conversions.no_fix_from_msg)

    def on_pressure(self, msg: FluidPressure) -> None:
        self._enqueue(PRESSURE, topics.PRESSURE, msg,
                      lambda m: conversions.pressure_event_from_msg(m, self.config))

    def on_end(self, msg: Header) -> None:
        t_end = stamp_to_seconds(msg.stamp.sec, msg.stamp.nanosec)
        self.get_logger().info(f'end of log at t={t_end:.3f}')
        if not self.buffer.push(END, t_end, t_end):  # everything up to it is out already
            return self._finish(t_end)
        self.release()

    def _on_progress(self) -> None:
        """Marks and counts -> what the reorder buffer may rely on; in replay, the end."""
        if not self.buffer.replay:
            return
        progress = self.end.progress
        player = progress.announced(topics.WIFI) or progress.announced(topics.PRESSURE)
        ended = []
        for topic, stream in ((topics.WIFI, SCAN), (topics.PRESSURE, PRESSURE),
                              (topics.PDR_POSE, ODOM)):
            before = progress.complete_before(topic)
            if before is None and player and topic != topics.PDR_POSE and not \
                    progress.announced(topic):
                before = END_NS  # the player does not play it (a phone without a barometer)
            if before is not None:
                self.buffer.complete(stream, before)
            ended.append(before == END_NS)
        self.inputs_ended = all(ended)
        self.release()

    def _enqueue(self, kind: str, topic: str, msg, decode) -> None:
        try:
            event = decode(msg)
        except MessageError as exc:
            self.diag.got(topic)
            return self.diag.drop(f'{kind}_malformed', str(exc))
        self.diag.got(topic, event.t)
        overflowed = self.buffer.overflow.total()
        if not self.buffer.push(kind, event.t, event):
            return self.diag.drop('late', f'{topic} stamp {event.t:.3f} arrived after its time')
        if self.buffer.overflow.total() > overflowed:
            why = 'no /initialpose yet' if self.filter is None else 'an input is slow'
            self.diag.drop('overflow', f'{self.buffer.max_events} events waiting ({why}): the '
                           'oldest was dropped')
        self.release()

    def release(self) -> None:
        if self.filter is None:
            return
        for kind, event in self.buffer.pop_ready():
            try:
                if kind == END:
                    self._finish(event)
                    continue
                poses = self.filter.add(event)
            except ValueError as exc:  # the filter refuses it (e.g. a singular covariance)
                self.diag.drop(f'{kind}_rejected', str(exc))
                continue
            for pose in poses:
                self._publish(pose)
        if (self.inputs_ended and not len(self.buffer) and not self.buffer.pending_scans
                and not self.end.finished):
            self._finish(self.buffer.watermark[0] * 1e-9)

    def _publish(self, pose) -> None:
        self.pub.publish(conversions.map_pose_to_msg(pose, self.frame_id, self.frame))
        transform = conversions.map_to_odom_transform(pose, self.frame_id, self.odom_frame_id)
        if transform is not None:
            self.transform_pub.publish(transform)
            if self.tf_pub is not None:
                self.tf_pub.publish(conversions.tf_message([transform]))

    def _finish(self, t_end: float) -> None:
        """Every pose is out: say so on /diagnostics and end /fused_pose on /stream_marks."""
        if self.ended_at is None:
            self.ended_at = t_end
        self.end.finish()


def main(args: list[str] | None = None) -> int:
    return run_node(KalmanFusion, args)


if __name__ == '__main__':
    raise SystemExit(main())
