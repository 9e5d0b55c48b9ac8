"""The runner's ROS side: one node per phone that hears the graph's rows, marks and
/diagnostics, records on request, plays the log (bag.player) and says /end_of_log."""

from __future__ import annotations

from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from std_msgs.msg import Header, String

from ipin_loc_msgs_py import qos, topics
from ipin_loc_msgs_py.frame import LocalFrame
from ipin_loc_msgs_py.stream_marks import StreamMark, StreamProgress

from ipin_loc_nodes import conversions
from ipin_loc_nodes.bag.recorder import PoseRecorder
from ipin_loc_nodes.core.types import MapPose
from ipin_loc_nodes.node_common import OwnedContext, relative, spin_in_thread
from ipin_loc_nodes.runtime.readiness import GraphStatus


class RunListener:
    """The runner's ROS node for one phone (its graph's namespace): the rows, t0, the graph's
    status, the recorder, the /end_of_log publisher; the player plays on it too. Nodes of
    several phones share one context and one executor (`Listeners`)."""

    def __init__(self, frame: LocalFrame, stages: bool, record: Path | None,
                 namespace: str = '', context=None) -> None:
        self.frame = frame
        self.namespace = namespace
        self.rows: list[MapPose] = []
        self.progress = StreamProgress((topics.PROJECTED_POSE,))
        self.fused: list[MapPose] = []
        self.t0: list[float] = []
        self.status = GraphStatus(namespace)
        self._context = OwnedContext(context)
        self.context = self._context.context
        self.node = rclpy.create_node('ipin_loc_run', namespace=namespace, context=self.context)
        sub = self.node.create_subscription
        sub(PoseWithCovarianceStamped, relative(topics.PROJECTED_POSE), self._on_row, qos.STREAM)
        sub(String, relative(topics.STREAM_MARKS), self._on_mark, qos.MARKS)
        if stages:
            sub(PoseWithCovarianceStamped, relative(topics.FUSED_POSE),
                lambda m: self.fused.append(self._pose(m)), qos.STREAM)
        sub(PoseWithCovarianceStamped, relative(topics.INITIAL_POSE),
            lambda m: self.t0.append(conversions.stamp_of(m)), qos.LATCHED)
        sub(DiagnosticArray, topics.DIAGNOSTICS, self.status.on_diagnostics, qos.DIAGNOSTICS)
        # The player's own node, never spun: play() makes and destroys its publishers there,
        # not under the executor spinning self.node ("Couldn't find sub-entities entry for
        # removed Waitable" ended the listener's thread, and with it the rows).
        self.player_node = rclpy.create_node('ipin_loc_player', namespace=namespace,
                                             context=self.context)
        self.recorder = PoseRecorder(self.node, record) if record else None
        self._end_pub = self.node.create_publisher(Header, relative(topics.END_OF_LOG),
                                                   qos.LATCHED)
        self.executor = None
        if self._context.owned:  # alone: its own executor (else `Listeners` spins it)
            self.executor = spin_in_thread(self.context, [self.node])

    def _pose(self, msg) -> MapPose:
        return conversions.map_pose_from_msg(msg, self.frame)

    def _on_row(self, msg) -> None:
        self.rows.append(self._pose(msg))
        self.progress.got(topics.PROJECTED_POSE)

    def _on_mark(self, msg) -> None:
        try:
            self.progress.on_mark(StreamMark.from_json(msg.data))
        except ValueError:
            pass  # not ours to judge: the nodes count malformed marks

    def rows_expected(self) -> int | None:
        """How many rows projection sent in all, once it has ended /projected_pose."""
        return self.progress.sent(topics.PROJECTED_POSE)

    def publish_end(self, t_end: float) -> None:
        self._end_pub.publish(conversions.header(t_end, topics.MAP_FRAME))

    def close(self) -> None:
        if self.executor is not None:
            self.executor.shutdown(timeout_sec=1.0)
        if self.recorder is not None:
            self.recorder.close()
        self.player_node.destroy_node()
        self.node.destroy_node()
        self._context.close()


class Listeners:
    """One RunListener per phone, in one context (one DDS participant) and one executor."""

    def __init__(self, frame: LocalFrame, stages: bool, record: Path | None,
                 namespaces: list[str]) -> None:
        self._context = OwnedContext()
        self.context = self._context.context
        self.all = [RunListener(frame, stages, record, ns, self.context) for ns in namespaces]
        self.executor = spin_in_thread(self.context, [listener.node for listener in self.all])

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        for listener in self.all:
            listener.close()  # its recorder and nodes (the context is ours)
        self._context.close()
