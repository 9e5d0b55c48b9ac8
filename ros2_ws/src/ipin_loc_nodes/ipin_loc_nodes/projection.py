"""projection: /fused_pose -> /projected_pose (map), snapped toward the training paths.

core.projection.PathProjector moves each fused pose onto the walkable paths learned from the
training trajectories (map-free: no floor plan needed). Floor, heading and covariance pass
through. The final pose also goes out as sensor_msgs/NavSatFix (/projected_pose/fix: lat, lon
from the model's datum, as in EST.csv) and, every path_period_s wall seconds when it grew, the
track as nav_msgs/Path (/projected_pose/path, its last path_max_poses poses).
"""

from __future__ import annotations

import math
from collections import deque

from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Path
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import NavSatFix

from ipin_loc_msgs_py import MessageError, topics

from ipin_loc_nodes import conversions
from ipin_loc_nodes.diagnostics import NodeDiagnostics
from ipin_loc_nodes.node_common import (
    GuardedNode,
    declare,
    declare_qos,
    declare_stale_after,
    guarded_publisher,
    load_model,
    relative,
    run_node,
)
from ipin_loc_nodes.stream_end import StreamEnd


class Projection(GuardedNode):
    def __init__(self, **node_options) -> None:  # options: see runtime.container
        super().__init__('projection', **node_options)
        model = load_model(self)
        profiles = declare_qos(self)
        stale_after = declare_stale_after(self)
        self.frame_id = declare(self, 'frame_id', topics.MAP_FRAME, 'Frame of /projected_pose.')
        self.frame = model.frame
        self.projector = model.path_projector()
        path_period_s = declare(self, 'path_period_s', 2.0, 'Wall seconds between two '
                                'nav_msgs/Path messages of the track (only when it grew).',
                                bounds=(0.1, math.inf))
        path_max_poses = declare(self, 'path_max_poses', 10_000, 'Most poses in the Path '
                                 '(the latest; 2 poses/s: 10 000 = 83 min).',
                                 bounds=(1, math.inf))
        self.track = deque(maxlen=path_max_poses)
        self.track_changed = False

        self.diag = NodeDiagnostics(self, (topics.FUSED_POSE,), stale_after)
        self.pub = guarded_publisher(self, PoseWithCovarianceStamped, topics.PROJECTED_POSE,
                                     profiles, self.diag, watch=True)
        self.fix_pub = guarded_publisher(self, NavSatFix, topics.PROJECTED_FIX, profiles,
                                         self.diag)
        self.path_pub = guarded_publisher(self, Path, topics.PROJECTED_PATH, profiles, self.diag)
        self.end = StreamEnd(self, self.diag, (topics.FUSED_POSE,), (topics.PROJECTED_POSE,),
                             on_progress=self.on_stream_progress)
        self.create_subscription(PoseWithCovarianceStamped, relative(topics.FUSED_POSE),
                                 self.end.counting(topics.FUSED_POSE, self.on_fused),
                                 profiles.stream)
        self.create_timer(path_period_s, self.publish_path,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))

    def on_fused(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            pose = conversions.map_pose_from_msg(msg, self.frame)
        except MessageError as exc:
            self.diag.got(topics.FUSED_POSE)
            return self.diag.drop('pose_malformed', str(exc))
        self.diag.got(topics.FUSED_POSE, pose.t)
        projected = self.projector.project_pose(pose)
        self.pub.publish(conversions.map_pose_to_msg(projected, self.frame_id, self.frame))
        self.fix_pub.publish(conversions.navsat_fix_to_msg(projected, self.frame_id, self.frame))
        self.track.append(projected)
        self.track_changed = True

    def on_stream_progress(self) -> None:
        """The end of the input publishes the whole track at once: a replay at --max can end
        before the first tick of the path timer."""
        if not self.end.finished and self.end.progress.all_ended():
            self.publish_path()

    def publish_path(self) -> None:
        if self.track_changed:
            self.track_changed = False
            self.path_pub.publish(conversions.path_to_msg(list(self.track), self.frame_id,
                                                          self.frame))


def main(args: list[str] | None = None) -> int:
    return run_node(Projection, args)


if __name__ == '__main__':
    raise SystemExit(main())
