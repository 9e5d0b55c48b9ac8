"""StreamMark: in-band progress and end of the graph's streams, JSON in std_msgs/String.

Every publisher of a replayed stream says on /stream_marks how many messages it has sent on
each of its topics and, where it knows, the stamp of each topic's next message (None: the
topic has ended). Marks are cumulative, so a lost or superseded one costs nothing. A
subscriber that has received `counts[topic]` messages of a topic (per-writer order is
guaranteed by RELIABLE QoS) knows that no message of it stamped before `next_ns[topic]` is
still on its way: evidence in the data, not a wall-clock guess. `StreamProgress` keeps that
knowledge for one subscriber. The player sends the first marks, each node that ends its own
outputs once its inputs have ended (imu_windower, deep_pdr, kalman_fusion, projection), so the
end of a log travels down the graph behind its last message.

Topics are named as in `topics` (unprefixed): a graph and its player share one namespace.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from ipin_loc_msgs_py.wifi_scan import MessageError, decode_json

SCHEMA_VERSION = 1
MAX_JSON_CHARS = 1024 * 1024  # a mark names a handful of topics
INT64_MAX = 2**63 - 1


@dataclass(frozen=True)
class StreamMark:
    """counts: topic -> messages published on it so far; next_ns: topic -> stamp (ns) of its
    next message, None once it has ended (topics left out: not known)."""

    counts: Mapping[str, int]
    next_ns: Mapping[str, int | None] = field(default_factory=dict)

    @classmethod
    def ended(cls, counts: Mapping[str, int]) -> StreamMark:
        """The final mark of topics that will publish nothing more."""
        return cls(dict(counts), dict.fromkeys(counts))

    def to_json(self) -> str:
        return json.dumps({'version': SCHEMA_VERSION, 'counts': dict(self.counts),
                           'next_ns': dict(self.next_ns)}, separators=(',', ':'))

    @classmethod
    def from_json(cls, text: str) -> StreamMark:
        """MessageError for anything malformed (counts and stamps are int64 >= 0)."""
        d = decode_json(text, 'stream mark', MAX_JSON_CHARS)
        if not isinstance(d, dict) or d.get('version') != SCHEMA_VERSION:
            raise MessageError(f'stream mark: expected version {SCHEMA_VERSION}, got {d!r:.80}')
        counts, next_ns = d.get('counts'), d.get('next_ns', {})
        if not isinstance(counts, dict) or not isinstance(next_ns, dict):
            raise MessageError('stream mark: counts and next_ns must be objects')
        for value in counts.values():
            if not _int64(value):
                raise MessageError(f'stream mark: count {value!r:.40} is not a count')
        for value in next_ns.values():
            if value is not None and not _int64(value):
                raise MessageError(f'stream mark: next_ns {value!r:.40} is not a stamp')
        return cls(counts, next_ns)


def _int64(value) -> bool:
    return not isinstance(value, bool) and isinstance(value, int) and 0 <= value <= INT64_MAX


class StreamProgress:
    """What one subscriber knows of its input topics: the messages it received and the latest
    marks of their publishers."""

    def __init__(self, topics: Iterable[str]) -> None:
        self.topics = tuple(topics)
        self.received = dict.fromkeys(self.topics, 0)
        self.last_ns: dict[str, int] = {}
        self._count: dict[str, int] = {}
        self._next: dict[str, int | None] = {}

    def got(self, topic: str, stamp_ns: int | None = None) -> None:
        """One message of `topic` arrived (malformed ones count too: they were sent)."""
        self.received[topic] += 1
        if stamp_ns is not None:
            self.last_ns[topic] = max(self.last_ns.get(topic, stamp_ns), stamp_ns)

    def on_mark(self, mark: StreamMark) -> bool:
        """Take in a mark; True when it concerns one of our topics."""
        mine = False
        for topic, count in mark.counts.items():
            if topic in self.received and count >= self._count.get(topic, 0):
                mine = True
                self._count[topic] = count
                if topic in mark.next_ns:
                    self._next[topic] = mark.next_ns[topic]
        return mine

    def sent(self, topic: str) -> int | None:
        """Messages of `topic` its publisher has sent so far, by its latest mark."""
        return self._count.get(topic)

    def announced(self, topic: str) -> bool:
        """A mark has named `topic` (before that we do not know that it is published)."""
        return topic in self._count

    def complete_before(self, topic: str) -> int | None:
        """Every message of `topic` stamped before this (ns) is in; None: not known. A topic
        that has ended gives a huge value."""
        if topic not in self._count or self.received[topic] < self._count[topic]:
            return None
        if topic not in self._next:
            return None
        nxt = self._next[topic]
        return END_NS if nxt is None else nxt

    def ended(self, topic: str) -> bool:
        return self.complete_before(topic) == END_NS

    def all_ended(self) -> bool:
        """Every topic has ended (a topic no mark names is not published: nothing to wait)."""
        return bool(self._count) and all(self.ended(t) for t in self.topics if t in self._count)


END_NS = 2**63 - 1  # 'complete before' of an ended topic: after any stamp
