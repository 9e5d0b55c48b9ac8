"""projection: /fused_pose -> /projected_pose (map), snapped toward the training paths.

core.projection.PathProjector moves each fused pose onto the walkable paths learned from the
training trajectories (map-free: no floor plan needed). Floor and covariance pass through.
"""

from __future__ import annotations

from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node

from ipin_loc_msgs_py import MessageError, qos, topics

from ipin_loc_nodes import conversions
from ipin_loc_nodes.diagnostics import NodeDiagnostics
from ipin_loc_nodes.node_common import declare, load_model, relative, run_node
from ipin_loc_nodes.stream_end import StreamEnd


class Projection(Node):
    def __init__(self, **node_options) -> None:  # options: see runtime.container
        super().__init__('projection', **node_options)
        model = load_model(self)
        stale_after = declare(self, 'stale_after_s', 5.0,
                              'Wall seconds of silence after which an input is reported stale.')
        self.frame_id = declare(self, 'frame_id', topics.MAP_FRAME, 'Frame of /projected_pose.')
        self.frame = model.frame
        self.projector = model.path_projector()

        self.diag = NodeDiagnostics(self, (topics.FUSED_POSE,), stale_after)
        self.pub = self.create_publisher(PoseWithCovarianceStamped,
                                         relative(topics.PROJECTED_POSE), qos.STREAM)
        self.diag.watch_publisher(topics.PROJECTED_POSE, self.pub)
        self.end = StreamEnd(self, self.diag, (topics.FUSED_POSE,), (topics.PROJECTED_POSE,))
        self.create_subscription(PoseWithCovarianceStamped, relative(topics.FUSED_POSE),
                                 self.end.counting(topics.FUSED_POSE, self.on_fused),
                                 qos.STREAM)

    def on_fused(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            pose = conversions.map_pose_from_msg(msg, self.frame)
        except MessageError as exc:
            self.diag.got(topics.FUSED_POSE)
            return self.diag.drop('pose_malformed', str(exc))
        self.diag.got(topics.FUSED_POSE, pose.t)
        projected = self.projector.project_pose(pose)
        self.pub.publish(conversions.map_pose_to_msg(projected, self.frame_id, self.frame))
        self.diag.sent(topics.PROJECTED_POSE)


def main(args: list[str] | None = None) -> int:
    return run_node(Projection, args)


if __name__ == '__main__':
    raise SystemExit(main())
