"""imu_windower: /imu + /magnetic_field -> /imu/windows (sensor_msgs/Image 32FC1, 16 x 50).

Windows end on the absolute grid k * stride_s of header-stamp time (core.windows), so the
output depends on the data only, never on wall time or on how the two topics interleave. A
sample stamped far ahead of its stream waits for the next one (stamps.StampGuard): a glitch is
dropped and counted ('glitched_stamp') without the samples after it; a sample older than the
last one is dropped as out of order.
"""

from __future__ import annotations

import math

from sensor_msgs.msg import Image, Imu, MagneticField

from ipin_loc_msgs_py import MessageError, topics
from ipin_loc_msgs_py.stamps import MAX_STAMP_JUMP_S, StampGuard

from ipin_loc_nodes import conversions
from ipin_loc_nodes.core.windows import WindowBuffer, WindowConfig
from ipin_loc_nodes.diagnostics import NodeDiagnostics
from ipin_loc_nodes.node_common import (
    GuardedNode,
    declare,
    declare_config,
    declare_qos,
    declare_stale_after,
    guarded_publisher,
    load_model,
    relative,
    run_node,
)
from ipin_loc_nodes.stream_end import StreamEnd

POSITIVE = (1e-6, math.inf)
WINDOW_BOUNDS = {'rate_hz': POSITIVE, 'window_s': POSITIVE, 'stride_s': POSITIVE,
                 'max_gap_s': POSITIVE, 'mag_delay_s': (0.0, math.inf)}


class ImuWindower(GuardedNode):
    def __init__(self, **node_options) -> None:  # options: see runtime.container
        super().__init__('imu_windower', **node_options)
        model = load_model(self, required=False)
        self.config = declare_config(
            self, WindowConfig, defaults=model.window if model is not None else None,
            descriptions={
                'rate_hz': 'Resampling rate of a window (Hz); must match the model.',
                'window_s': 'Window length (s); window_s * rate_hz samples per window.',
                'stride_s': 'Spacing of window ends on the absolute grid k * stride_s (s).',
                'max_gap_s': 'A window with a larger hole in a stream is skipped (s).',
                'mag_delay_s': 'The magnetometer rows are sampled this much earlier (s), so the '
                               'IMU sample after a window end closes it; must match the model.',
            }, bounds=WINDOW_BOUNDS)
        profiles = declare_qos(self)
        stale_after = declare_stale_after(self)
        self.frame_id = declare(self, 'frame_id', topics.PHONE_FRAME, 'Frame of the windows.')
        self.windower = WindowBuffer(self.config)
        self._last_t = {topics.IMU: -math.inf, topics.MAGNETIC_FIELD: -math.inf}
        self._stamp_guards = {t: StampGuard(MAX_STAMP_JUMP_S) for t in self._last_t}

        self.diag = NodeDiagnostics(self, (topics.IMU, topics.MAGNETIC_FIELD), stale_after)
        self.diag.extra['skipped gaps'] = lambda: self.windower.skipped_gaps
        self.pub = guarded_publisher(self, Image, topics.IMU_WINDOWS, profiles, self.diag,
                                     watch=True)
        self.end = StreamEnd(self, self.diag, (topics.IMU, topics.MAGNETIC_FIELD),
                             (topics.IMU_WINDOWS,))
        # Serialized (raw): the two busiest topics are read straight from their CDR bytes
        # (conversions.imu_from_cdr), not built into Python messages first.
        self.create_subscription(Imu, relative(topics.IMU),
                                 self.end.counting(topics.IMU, self.on_imu), profiles.sensor,
                                 raw=True)
        self.create_subscription(MagneticField, relative(topics.MAGNETIC_FIELD),
                                 self.end.counting(topics.MAGNETIC_FIELD, self.on_mag),
                                 profiles.sensor, raw=True)

    def on_imu(self, data: bytes) -> None:
        try:
            t, accel, gyro, quat = conversions.imu_from_cdr(data)
        except MessageError as exc:
            self.diag.got(topics.IMU)
            return self.diag.drop('imu_malformed', str(exc))
        for t_imu, values in self._accept(topics.IMU, t, (accel, gyro, quat)):
            self._publish(self.windower.add_imu(t_imu, *values))

    def on_mag(self, data: bytes) -> None:
        try:
            t, field = conversions.mag_from_cdr(data)
        except MessageError as exc:
            self.diag.got(topics.MAGNETIC_FIELD)
            return self.diag.drop('mag_malformed', str(exc))
        for t_mag, values in self._accept(topics.MAGNETIC_FIELD, t, field):
            self._publish(self.windower.add_mag(t_mag, values))

    def _accept(self, topic: str, t: float, values) -> list:
        """The (stamp, values) of `topic` to window now, in order: none while a sample far
        ahead waits for the next, both once it is confirmed."""
        self.diag.got(topic, t)
        if t < self._last_t[topic]:
            self.diag.drop('out_of_order', f'{topic} stamp {t:.3f} < {self._last_t[topic]:.3f}')
            return []
        passed, glitches = self._stamp_guards[topic].offer(t, (t, values))
        for glitch_t, _ in glitches:
            self.diag.drop('glitched_stamp', f'{topic} stamp {glitch_t:.3f}: more than '
                           f'{MAX_STAMP_JUMP_S:g} s ahead of the samples around it')
        out = []
        for item in passed:
            if item[0] < self._last_t[topic]:  # behind a confirmed jump
                self.diag.drop('out_of_order', f'{topic} stamp {item[0]:.3f} < '
                               f'{self._last_t[topic]:.3f}')
                continue
            self._last_t[topic] = item[0]
            out.append(item)
        return out

    def _publish(self, windows: list) -> None:
        for window in windows:
            self.pub.publish(conversions.window_to_msg(window, self.frame_id))


def main(args: list[str] | None = None) -> int:
    return run_node(ImuWindower, args)


if __name__ == '__main__':
    raise SystemExit(main())
