"""The end of a replayed log, passed down the graph on /stream_marks behind its last message.

A node's `StreamEnd` counts what arrives on its input topics and reads the marks of their
publishers (ipin_loc_msgs_py.stream_marks). Once every input has ended (all messages the
marks announce are in), the node has published everything it ever will, and it says so with
the final mark of its own outputs, counted by its NodeDiagnostics. A live phone never ends:
then nothing here happens.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from rclpy.node import Node
from std_msgs.msg import String

from ipin_loc_msgs_py import MessageError, qos, topics
from ipin_loc_msgs_py.stream_marks import StreamMark, StreamProgress

from ipin_loc_nodes.diagnostics import NodeDiagnostics


def _relative(topic: str) -> str:
    return topic.lstrip('/')  # as node_common.relative: a namespace moves it


class StreamEnd:
    """inputs: the topics whose end ends this node; outputs: the topics it then ends.
    auto=False: the node calls finish() itself (kalman_fusion, once its buffer is empty);
    on_progress() runs after every mark that concerns an input."""

    def __init__(self, node: Node, diag: NodeDiagnostics, inputs: Iterable[str],
                 outputs: Iterable[str], auto: bool = True,
                 on_progress: Callable[[], None] | None = None) -> None:
        self.diag = diag
        self.progress = StreamProgress(inputs)
        self.outputs = tuple(outputs)
        self.auto = auto
        self.on_progress = on_progress
        self.finished = False
        self._context = node.context
        self._pub = node.create_publisher(String, _relative(topics.STREAM_MARKS), qos.MARKS)
        node.create_subscription(String, _relative(topics.STREAM_MARKS), self._on_mark,
                                 qos.MARKS)
        diag.extra['inputs ended'] = lambda: self.finished

    def counting(self, topic: str, callback: Callable) -> Callable:
        """`callback` of an input's subscription, then the count (malformed messages too)."""
        def counted(msg) -> None:
            callback(msg)
            self.got(topic)
        return counted

    def got(self, topic: str) -> None:
        """One message of an input arrived and was handled."""
        self.progress.got(topic)
        if self.on_progress is not None:
            self.on_progress()
        if self.auto and not self.finished and self.progress.all_ended():
            self.finish()

    def _on_mark(self, msg: String) -> None:
        try:
            mark = StreamMark.from_json(msg.data)
        except MessageError as exc:
            return self.diag.drop('mark_malformed', str(exc))
        if not self.progress.on_mark(mark):
            return
        if self.on_progress is not None:
            self.on_progress()
        if self.auto and not self.finished and self.progress.all_ended():
            self.finish()

    def finish(self) -> None:
        """Publish the final mark of the outputs (once)."""
        if self.finished:
            return
        self.finished = True
        counts = {t: self.diag.published.get(t, 0) for t in self.outputs}
        try:
            self._pub.publish(String(data=StreamMark.ended(counts).to_json()))
        except (RuntimeError, OSError) as exc:  # RCLError: the context went down under us
            if self._context.ok():
                self.diag.publish_failed(topics.STREAM_MARKS, str(exc))
            return
        self.diag.publish()
