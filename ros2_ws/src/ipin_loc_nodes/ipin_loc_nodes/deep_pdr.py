"""deep_pdr: /imu/windows -> /pdr/pose (odom), /pdr/odom and /pdr/activity (walking probability).

It runs the model's default PDR (parameter `pdr`: the network, or the Weinberg baseline when
that was the better one on the validation split), with its per-stream heading tracker.

One network inference per window (core.pdr.predictor.PdrPredictor), integrated into a
cumulative odom pose whose covariance grows with distance walked (core.pdr.integrator).
/pdr/activity is a std_msgs/Float32: the walking probability of the latest window, in [0, 1];
it carries no stamp and is published right after the /pdr/pose of the same window. /pdr/odom
is the same pose as nav_msgs/Odometry (odom -> phone) with the step's twist; the odom -> phone
transform also goes on /tf where tf2_msgs is importable.
"""

from __future__ import annotations

import math

from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image
from std_msgs.msg import Float32

from ipin_loc_msgs_py import MessageError, topics
from ipin_loc_msgs_py.stamps import MAX_STAMP_JUMP_S, StampGuard

from ipin_loc_nodes import conversions
from ipin_loc_nodes.core.pdr.heading import HeadingConfig
from ipin_loc_nodes.core.windows import N_CHANNELS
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


class DeepPdr(GuardedNode):
    def __init__(self, **node_options) -> None:  # options: see runtime.container
        super().__init__('deep_pdr', **node_options)
        model = load_model(self)
        profiles = declare_qos(self)
        stale_after = declare_stale_after(self)
        self.frame_id = declare(self, 'frame_id', topics.ODOM_FRAME, 'Frame of /pdr/pose.')
        self.child_frame_id = declare(self, 'child_frame_id', topics.PHONE_FRAME,
                                      'Child frame of /pdr/odom and of the odom transform.')
        self.stride_s = model.window.stride_s  # a step is the displacement over one stride
        kind = declare(self, 'pdr', model.default_pdr,
                       "Which PDR turns the windows into steps: 'deep' (the network) or "
                       "'weinberg' (step detection + Weinberg length); default the model's, "
                       'the better one on the validation split. kalman_fusion must be told the '
                       'same (its heading map).')
        try:
            self.pdr = model.pdr_stepper(kind)  # this stream's PDR and heading tracker
        except ValueError as exc:
            raise StartupError(f'parameter pdr: {exc}') from None
        heading = declare_config(self, HeadingConfig, self.pdr.tracker.config,
                                 bounds={'gyro_blend_tau_s': (0.0, math.inf)}, prefix='heading_')
        self.pdr.tracker = self.pdr.tracker.with_config(heading)
        self.integrator = model.integrator()
        self.window_shape = (N_CHANNELS, model.window.n_samples)
        self.last_t = float('-inf')
        self.guard = StampGuard(MAX_STAMP_JUMP_S)  # a window far ahead waits for the next

        self.diag = NodeDiagnostics(self, (topics.IMU_WINDOWS,), stale_after)
        self.pose_pub = guarded_publisher(self, PoseWithCovarianceStamped, topics.PDR_POSE,
                                          profiles, self.diag, watch=True)
        self.odometry_pub = guarded_publisher(self, Odometry, topics.PDR_ODOM, profiles,
                                              self.diag)
        self.activity_pub = guarded_publisher(self, Float32, topics.PDR_ACTIVITY, profiles,
                                              self.diag)
        self.tf_pub = tf_publisher(self, self.diag)
        self.end = StreamEnd(self, self.diag, (topics.IMU_WINDOWS,),
                             (topics.PDR_POSE, topics.PDR_ACTIVITY))
        self.create_subscription(Image, relative(topics.IMU_WINDOWS),
                                 self.end.counting(topics.IMU_WINDOWS, self.on_window),
                                 profiles.stream)

    def on_window(self, msg: Image) -> None:
        try:
            window = conversions.window_from_msg(msg, self.window_shape)
        except MessageError as exc:
            self.diag.got(topics.IMU_WINDOWS)
            return self.diag.drop('window_malformed', str(exc))
        self.diag.got(topics.IMU_WINDOWS, window.t_end)
        if window.t_end <= self.last_t:
            return self.diag.drop('out_of_order', f'window {window.t_end:.3f} <= '
                                  f'{self.last_t:.3f}')
        passed, glitches = self.guard.offer(window.t_end, window)
        for glitch in glitches:
            self.diag.drop('glitched_stamp', f'window {glitch.t_end:.3f}: more than '
                           f'{MAX_STAMP_JUMP_S:g} s ahead of the windows around it')
        for item in passed:
            if item.t_end <= self.last_t:  # behind a confirmed jump
                self.diag.drop('out_of_order', f'window {item.t_end:.3f} <= {self.last_t:.3f}')
            else:
                self._step(item)

    def _step(self, window) -> None:
        self.last_t = window.t_end
        try:
            step = self.pdr.step(window)
        except ValueError as exc:  # e.g. a window without orientation (log without AHRS)
            return self.diag.drop('window_rejected', str(exc))
        pose = self.integrator.step(window.t_end, step)
        self.pose_pub.publish(conversions.odom_to_msg(pose, self.frame_id))
        self.odometry_pub.publish(conversions.odometry_to_msg(pose, step, self.stride_s,
                                                              self.frame_id, self.child_frame_id))
        if self.tf_pub is not None:
            self.tf_pub.publish(conversions.tf_message([conversions.odom_transform(
                pose, self.frame_id, self.child_frame_id)]))
        self.activity_pub.publish(Float32(data=float(step.walking_prob)))


def main(args: list[str] | None = None) -> int:
    return run_node(DeepPdr, args)


if __name__ == '__main__':
    raise SystemExit(main())
