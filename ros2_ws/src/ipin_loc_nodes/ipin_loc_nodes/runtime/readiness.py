"""What a runner knows of a graph from its /diagnostics: who is ready, who failed, whether the
fusion has applied the end of the log."""

from __future__ import annotations

import threading

from diagnostic_msgs.msg import DiagnosticArray

from ipin_loc_msgs_py import topics

from ipin_loc_nodes.diagnostics import diagnostic_values

STATUS_PREFIX = 'ipin_loc/'  # DiagnosticStatus.name of a node: ipin_loc/<node name>


class GraphStatus:
    """The latest DiagnosticStatus values of each node of the graph in `namespace`, fed by a
    /diagnostics subscription."""

    def __init__(self, namespace: str = '') -> None:
        self._lock = threading.Lock()
        self._by_node: dict[str, dict[str, str]] = {}
        self._prefix = STATUS_PREFIX + (namespace.strip('/') + '/' if namespace.strip('/')
                                        else '')

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        with self._lock:
            for status in msg.status:
                if not status.name.startswith(self._prefix):
                    continue
                name = status.name.removeprefix(self._prefix)
                if '/' not in name:  # not a node of another namespace below ours
                    self._by_node[name] = diagnostic_values(status)

    def values(self, node: str) -> dict[str, str]:
        with self._lock:
            return dict(self._by_node.get(node, {}))

    def not_ready(self, need: dict[str, tuple[str, int]]) -> list[str]:
        """Nodes whose publisher on `topic` is not yet matched by `count` subscribers, for
        need = {node: (topic, count)}."""
        waiting = []
        for node, (topic, count) in need.items():
            values = self.values(node)
            if not values or int(values.get(f'matched {topic}', 0)) < count:
                waiting.append(node)
        return waiting

    def activity(self) -> int:
        """All messages the nodes say they received and published: it grows while the graph
        works, even when no row comes out (a busy node catching up)."""
        with self._lock:
            items = [v for values in self._by_node.values() for k, v in values.items()
                     if k.startswith(('received ', 'published '))]
        return sum(int(v) for v in items if v.isdigit())

    def error(self) -> str:
        """The first error a node reports, as '<node>: <reason>' ('' if none)."""
        with self._lock:
            items = list(self._by_node.items())
        for node, values in items:
            if values.get('error'):
                return f'{node}: {values["error"]}'
        return ''

    def fusion_rows(self) -> int | None:
        """How many poses kalman_fusion published in all, once it has applied /end_of_log;
        None before."""
        values = self.values('kalman_fusion')
        if not values.get('end of log'):
            return None
        return int(values.get(f'published {topics.FUSED_POSE}', 0))
