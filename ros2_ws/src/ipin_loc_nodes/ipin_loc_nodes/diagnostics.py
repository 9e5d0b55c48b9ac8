"""/diagnostics of every node: counters of what came in, went out and was dropped, by reason.

A node never loses an input silently: a malformed or late message is counted under its reason,
logged at most once per WARN_THROTTLE_S, and the counts go out as
diagnostic_msgs/DiagnosticArray every DIAGNOSTICS_PERIOD_S on a steady clock.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Iterable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from ipin_loc_msgs_py import qos, topics

# Seconds between two log lines for the same drop reason.
WARN_THROTTLE_S = 5.0
DIAGNOSTICS_PERIOD_S = 1.0
# While a watched publisher's matched count is changing (start-up), it is checked this often
# and a change is published at once: a runner waiting for the graph learns it is ready then,
# not up to a period later. Once every watched publisher has a subscriber and no count has
# changed for MATCH_SETTLED_S, the check stops (the period's status still reports it).
MATCH_POLL_S = 0.02
MATCH_SETTLED_S = 5.0
HARDWARE_ID = 'ipin-loc'


class NodeDiagnostics:
    """Counters of one node, published as diagnostic_msgs/DiagnosticArray on /diagnostics.

    received/published per topic, dropped per reason, publishes that failed per topic, and for
    every input: the last header stamp (log time) and the wall-clock silence since its last
    message; an input silent for more than `stale_after_s` while the node has seen data is
    reported stale (level WARN). A node that cannot do its job with the input it has (`error`,
    e.g. a start pose the model does not cover) reports level ERROR with that reason as the
    message, under the key 'error'.
    """

    def __init__(self, node: Node, inputs: Iterable[str], stale_after_s: float = 5.0) -> None:
        self._node = node
        self.inputs = tuple(inputs)
        self.stale_after_s = stale_after_s
        self.received: Counter[str] = Counter()
        self.published: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self.failed: Counter[str] = Counter()  # publishes that could not go out, per topic
        self.last_stamp: dict[str, float] = {}
        self.last_rx: dict[str, float] = {}
        self.extra: dict[str, Callable[[], object]] = {}
        self.error = ''
        self._publishers: dict[str, object] = {}
        self._matched: dict[str, int] = {}
        self._matched_at = 0.0
        self._match_timer = None
        self._warned_at: dict[str, float] = {}
        self._pub = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS)
        # Steady clock: diagnostics keep flowing with use_sim_time and no /clock.
        self._timer = node.create_timer(DIAGNOSTICS_PERIOD_S, self.publish,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def watch_publisher(self, topic: str, publisher) -> None:
        """Report the publisher's matched subscriber count (the runner waits on it)."""
        self._publishers[topic] = publisher
        if self._match_timer is None:
            self._match_timer = self._node.create_timer(
                MATCH_POLL_S, self._publish_match_change,
                clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _publish_match_change(self) -> None:
        counts = {t: p.get_subscription_count() for t, p in self._publishers.items()}
        now = time.monotonic()
        if counts != self._matched:
            self._matched, self._matched_at = counts, now
            self.publish()
        elif min(counts.values()) > 0 and now - self._matched_at > MATCH_SETTLED_S:
            self._match_timer.cancel()

    def got(self, topic: str, stamp: float | None = None) -> None:
        self.received[topic] += 1
        self.last_rx[topic] = time.monotonic()
        if stamp is not None and math.isfinite(stamp):
            self.last_stamp[topic] = stamp

    def sent(self, topic: str, n: int = 1) -> None:
        self.published[topic] += n

    def drop(self, reason: str, detail: str = '') -> None:
        """Count a dropped input and log it, at most once per WARN_THROTTLE_S per reason."""
        self.dropped[reason] += 1
        self._warn(reason, f'dropped ({reason}, {self.dropped[reason]} so far): {detail}')

    def publish_failed(self, topic: str, detail: str = '') -> None:
        """Count an output that could not be published (a full or stalled reader)."""
        self.failed[topic] += 1
        self._warn(f'publish {topic}', f'publish failed ({topic}, {self.failed[topic]} so far; '
                   f'a subscriber is not reading): {detail}')

    def _warn(self, key: str, line: str) -> None:
        now = time.monotonic()
        if now - self._warned_at.get(key, -math.inf) >= WARN_THROTTLE_S:
            self._warned_at[key] = now
            self._node.get_logger().warning(line)

    def stale_inputs(self, now: float | None = None) -> list[str]:
        if not self.last_rx:
            return []
        now = time.monotonic() if now is None else now
        first = min(self.last_rx.values())
        return [t for t in self.inputs
                if now - self.last_rx.get(t, first) > self.stale_after_s]

    def status(self) -> DiagnosticStatus:
        now = time.monotonic()
        values = [KeyValue(key=f'received {t}', value=str(n)) for t, n in self.received.items()]
        values += [KeyValue(key=f'published {t}', value=str(n)) for t, n in self.published.items()]
        values += [KeyValue(key=f'dropped {r}', value=str(n)) for r, n in self.dropped.items()]
        values.append(KeyValue(key='dropped total', value=str(sum(self.dropped.values()))))
        values += [KeyValue(key=f'publish failed {t}', value=str(n))
                   for t, n in self.failed.items()]
        for t in self.inputs:
            if t in self.last_stamp:
                values.append(KeyValue(key=f'last stamp {t}', value=f'{self.last_stamp[t]:.3f}'))
            if t in self.last_rx:
                values.append(KeyValue(key=f'silence_s {t}', value=f'{now - self.last_rx[t]:.2f}'))
        for t, pub in self._publishers.items():
            values.append(KeyValue(key=f'matched {t}', value=str(pub.get_subscription_count())))
        for key, fn in self.extra.items():
            values.append(KeyValue(key=key, value=str(fn())))
        stale = self.stale_inputs(now)
        level = DiagnosticStatus.WARN if stale else DiagnosticStatus.OK
        message = f'stale input: {", ".join(stale)}' if stale else 'ok'
        values.append(KeyValue(key='stale', value=','.join(stale)))
        if self.error:
            level, message = DiagnosticStatus.ERROR, self.error
            values.append(KeyValue(key='error', value=self.error))
        # ipin_loc/<node>, or ipin_loc/<namespace>/<node> for a namespaced graph (one per phone)
        name = f'ipin_loc{self._node.get_fully_qualified_name()}'
        return DiagnosticStatus(level=level, name=name,
                                message=message, hardware_id=HARDWARE_ID, values=values)

    def publish(self) -> None:
        msg = DiagnosticArray(status=[self.status()])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        try:
            self._pub.publish(msg)  # KEEP_LAST: never blocks, but never raise out of a timer
        except (RuntimeError, OSError) as exc:
            if self._node.context.ok():  # else shutting down: nobody to tell
                self.publish_failed(topics.DIAGNOSTICS, str(exc))


def diagnostic_values(status: DiagnosticStatus) -> dict[str, str]:
    """DiagnosticStatus.values as a dict (for the runner and tests)."""
    return {kv.key: kv.value for kv in status.values}
