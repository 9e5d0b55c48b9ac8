"""projection: /fused_pose -> /projected_pose (map), snapped toward the training paths.

core.projection.PathProjector moves each fused pose onto the walkable paths learned from the
training trajectories (map-free: no floor plan needed). Floor and covariance pass through.
"""

from __future__ import annotations

from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node

from ipin_loc_msgs_py import MessageError, qos, topics

from ipin_loc_nodes import conversions
from ipin_loc_nodes.core import pipeline
from ipin_loc_nodes.node_common import (NodeDiagnostics, declare, load_model_bundle, relative,
                                        run_node)


class Projection(Node):
    def __init__(self) -> None:
        super().__init__('projection')
        bundle = load_model_bundle(self)
        stale_after = declare(self, 'stale_after_s', 5.0,
                              'Wall seconds of silence after which an input is reported stale.')
        self.frame_id = declare(self, 'frame_id', topics.MAP_FRAME, 'Frame of /projected_pose.')
        self.floors = pipeline.fusion_config_of(bundle).floor
        self.projector = pipeline.projector_factory(bundle)()

        self.diag = NodeDiagnostics(self, (topics.FUSED_POSE,), stale_after)
        self.pub = self.create_publisher(PoseWithCovarianceStamped,
                                         relative(topics.PROJECTED_POSE), qos.STREAM)
        self.diag.watch_publisher(topics.PROJECTED_POSE, self.pub)
        self.create_subscription(PoseWithCovarianceStamped, relative(topics.FUSED_POSE),
                                 self.on_fused, qos.STREAM)

    def on_fused(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            t, x, y, z, floor, cov = conversions.map_pose_from_msg(msg, self.floors)
        except MessageError as exc:
            self.diag.got(topics.FUSED_POSE)
            return self.diag.drop('pose_malformed', str(exc))
        self.diag.got(topics.FUSED_POSE, t)
        px, py = self.projector.project(t, x, y, floor)
        self.pub.publish(conversions.map_pose_to_msg(t, px, py, z, cov, self.frame_id))
        self.diag.sent(topics.PROJECTED_POSE)


def main(args: list[str] | None = None) -> int:
    return run_node(Projection, args)


if __name__ == '__main__':
    raise SystemExit(main())
