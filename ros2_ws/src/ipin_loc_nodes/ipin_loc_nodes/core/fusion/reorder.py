"""Reorder buffer of kalman_fusion: apply events in header-stamp order, whatever their arrival.

An event with stamp t is released only when every gating stream (PDR odometry, pressure) has
delivered a stamp >= t (or is known complete up to t, `complete`) and no announced WiFi scan
with stamp <= t still waits for its fix.

Live (`replay=False`): a stream that has been silent for `lag_s` wall seconds (a killed node)
stops gating until it speaks again; so does a scan whose fix has not come `lag_s` after both
its announcement and the last fix. A stream not heard from at all gets `startup_s` (counted
from the first event of any stream): the first PDR pose needs a whole IMU window first, and a
phone without a barometer never sends pressure.
Replay (`replay=True`): the wall clock never decides. A slow input is late, not absent: the
buffer waits for it until in-band evidence (`complete`, from the publishers' stream marks)
says nothing before t is still to come; the raw scans gate too (a scan that is still on its
way has not been announced), so the result cannot depend on timing.
Ties at equal stamps go in `order` (core.fusion.events.EVENT_ORDER); an event that arrives
after its place in that order was passed is refused as late. With every input alive this gives
exactly the sequence the batch path builds by sorting. At most `max_events` wait: beyond that
the oldest goes (counted in `overflow`), so a consumer that cannot start (kalman_fusion without
an /initialpose) holds bounded memory.
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections import Counter
from collections.abc import Callable, Sequence

from ipin_loc_msgs_py.stamps import seconds_to_ns

SCAN = 'scan'  # the stream of raw scan announcements


class ReorderBuffer:
    """Events (kind, t, payload) in; (kind, payload) out in (t, order of kind) order."""

    def __init__(self, order: Sequence[str], gating: Sequence[str], wifi_kind: str,
                 lag_s: float = 2.0, startup_s: float = 10.0, max_events: int = 200_000,
                 clock: Callable[[], float] = time.monotonic, replay: bool = False) -> None:
        if max_events < 1:
            raise ValueError(f'max_events must be >= 1, got {max_events}')
        self.rank = {kind: i for i, kind in enumerate(order)}
        self.replay = replay
        self.gating = tuple(gating) + ((SCAN,) if replay else ())
        self.wifi_kind = wifi_kind
        self.lag_s = lag_s
        self.startup_s = max(startup_s, lag_s)
        self.max_events = int(max_events)
        self.clock = clock
        self._heap: list[tuple[int, int, int, str, object]] = []
        self._seq = itertools.count()
        self._progress: dict[str, int] = {}
        self._last_rx: dict[str, float] = {}
        self._pending: dict[int, float] = {}  # announced scan stamp (ns) -> announced at
        self._early: set[int] = set()  # fixes in before their scan (other writers, other paths)
        self._start: float | None = None
        self.watermark: tuple[int, int] = (-1, -1)  # (stamp ns, rank) last released
        self.late: Counter[str] = Counter()
        self.waived: Counter[str] = Counter()  # releases that did not wait for a silent input
        self.overflow: Counter[str] = Counter()  # oldest events dropped beyond max_events

    def __len__(self) -> int:
        return len(self._heap)

    def progress_s(self) -> dict[str, float]:
        """How far each stream is known complete (log seconds; for diagnostics)."""
        return {k: round(v * 1e-9, 3) for k, v in self._progress.items()}

    @property
    def pending_scans(self) -> int:
        return len(self._pending)

    def _mark(self, stream: str) -> float:
        now = self.clock()
        if self._start is None:
            self._start = now
        self._last_rx[stream] = now
        return now

    def complete(self, stream: str, before_ns: int) -> None:
        """In-band evidence: no event of `stream` ('scan' for the raw scans) with a stamp
        before `before_ns` is still to come."""
        self._progress[stream] = max(self._progress.get(stream, -1), before_ns - 1)

    def announce_scan(self, stamp_ns: int) -> bool:
        """A raw scan was seen: its fix will follow. False when it is already too late."""
        now = self._mark(SCAN)
        self._progress[SCAN] = max(self._progress.get(SCAN, stamp_ns), stamp_ns)
        if (stamp_ns, self.rank[self.wifi_kind]) < self.watermark:
            self.late[SCAN] += 1
            return False
        if stamp_ns in self._early:
            self._early.discard(stamp_ns)  # its fix is in already
        else:
            self._pending.setdefault(stamp_ns, now)
        return True

    def push(self, kind: str, t: float, payload: object) -> bool:
        """Add one event; False (and counted) when its place in the order was already passed."""
        self._mark(kind)
        key = seconds_to_ns(t)
        if kind == self.wifi_kind and self._pending.pop(key, None) is None:
            self._early.add(key)
        if kind in self.gating:
            self._progress[kind] = max(self._progress.get(kind, key), key)
        rank = self.rank[kind]
        if (key, rank) < self.watermark:
            self.late[kind] += 1
            return False
        heapq.heappush(self._heap, (key, rank, next(self._seq), kind, payload))
        if len(self._heap) > self.max_events:
            old_key, old_rank, _, old_kind, _ = heapq.heappop(self._heap)
            self.watermark = max(self.watermark, (old_key, old_rank))  # as if released
            self.overflow[old_kind] += 1
        return True

    def _silent(self, stream: str, now: float, since: float | None = None) -> bool:
        if self.replay or self._start is None:
            return False
        if stream not in self._last_rx and since is None:
            return now - self._start > self.startup_s
        last = max(self._last_rx.get(stream, self._start), since or self._start)
        return now - last > self.lag_s

    def _waiting_for(self, key: int, now: float) -> tuple[str | None, list[str]]:
        """(the input an event at `key` must still wait for or None, inputs it goes without)."""
        waived = []
        for stream in self.gating:
            if self._progress.get(stream, -1) < key:
                if not self._silent(stream, now):
                    return stream, waived
                waived.append(stream)
        for scan_ns in sorted(s for s in self._pending if s <= key):
            if not self._silent(self.wifi_kind, now, since=self._pending[scan_ns]):
                return self.wifi_kind, waived
            del self._pending[scan_ns]  # its fix is not coming (or too slow): go on without
            self.waived[SCAN] += 1
        return None, waived

    def pop_ready(self) -> list[tuple[str, object]]:
        """Every event that may be applied now, in order."""
        now = self.clock()
        out = []
        while self._heap:
            blocker, waived = self._waiting_for(self._heap[0][0], now)
            if blocker is not None:
                break
            self.waived.update(waived)
            key, rank, _, kind, payload = heapq.heappop(self._heap)
            self.watermark = (key, rank)
            out.append((kind, payload))
        return out
