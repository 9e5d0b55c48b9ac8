"""Log time <-> message stamps: the one conversion every node, the converter and the batch
path use, so that all of them see bit for bit the same float64 times.

Log time is the GetSensorData AppTimestamp in seconds (float64). A stamp is
builtin_interfaces/Time (sec, nanosec); rounding to whole nanoseconds happens once, here.
A time that no stamp can carry (not finite, or whose seconds do not fit the int32 `sec`) is a
`StampError`, never a wrapped value; `is_log_time` says whether a parsed stamp can travel the
whole pipeline (a message header and an MCAP log time, which cannot be negative).
"""

from __future__ import annotations

import math

import numpy as np

NS_PER_S = 1_000_000_000
SEC_MIN, SEC_LIMIT = -2**31, 2**31  # builtin_interfaces/Time.sec is an int32
# quantize_seconds works in int64 nanoseconds: beyond this it would wrap.
_QUANTIZE_LIMIT_S = 2.0**33
# A stamp this far (s) ahead of a stream's clock waits for the next one to say whether the
# stream jumped or the stamp is a glitch (StampGuard); one this far behind is out of order.
# Real logs: every line within a third of a second of the one before.
MAX_STAMP_JUMP_S = 60.0


class StampError(ValueError):
    """A time that cannot be a message stamp (not finite, or out of the int32 seconds)."""


def is_log_time(t: float) -> bool:
    """A log time the pipeline can carry: finite, >= 0 (an MCAP log time) and below
    2**31 - 1 s (a stamp's int32 seconds, after rounding to nanoseconds)."""
    return 0.0 <= t < SEC_LIMIT - 1  # NaN compares False


def seconds_to_ns(t: float) -> int:
    """Log time (s) -> integer nanoseconds, rounded to the nearest; StampError when no stamp
    can carry it."""
    t = float(t)
    if not math.isfinite(t):
        raise StampError(f'time {t!r} is not finite')
    ns = int(round(t * 1e9)) if abs(t) <= SEC_LIMIT else None
    if ns is None or not SEC_MIN * NS_PER_S <= ns < SEC_LIMIT * NS_PER_S:
        raise StampError(f'time {t!r} s does not fit a stamp (int32 seconds)')
    return ns


def seconds_to_stamp(t: float) -> tuple[int, int]:
    """Log time in seconds -> (sec, nanosec) of builtin_interfaces/Time."""
    return divmod(seconds_to_ns(t), NS_PER_S)


def stamp_to_ns(sec: int, nanosec: int) -> int:
    return int(sec) * NS_PER_S + int(nanosec)


def stamp_to_seconds(sec: int, nanosec: int) -> float:
    """(sec, nanosec) -> log time (s); the one conversion back."""
    return float(sec) + float(nanosec) * 1e-9


def ns_to_seconds(ns: int) -> float:
    """Integer nanoseconds -> log time (s), as a stamp of those nanoseconds decodes."""
    return stamp_to_seconds(*divmod(int(ns), NS_PER_S))


def quantize_seconds(t):
    """Round log times to what survives a trip through a message header (scalar or array);
    StampError for a time that is not finite or too large for int64 nanoseconds (it would
    wrap)."""
    arr = np.asarray(t, dtype=float)
    if not np.all(np.abs(arr) < _QUANTIZE_LIMIT_S):  # NaN fails this too
        bad = arr.reshape(-1)[~(np.abs(arr.reshape(-1)) < _QUANTIZE_LIMIT_S)][0]
        raise StampError(f'time {float(bad)!r} cannot be quantized to a stamp')
    ns = np.rint(arr * 1e9).astype(np.int64)
    out = (ns // NS_PER_S).astype(float) + (ns % NS_PER_S).astype(float) * 1e-9
    return float(out) if out.ndim == 0 else out


class StampGuard:
    """Drops a glitched stamp without losing the good ones after it.

    Comparing each stamp with the largest so far lets one stamp far in the future (a
    corrupted `ACCE;1e12;...`) push every later sample out as 'out of order'. Here a stamp
    more than `max_jump_s` ahead of the last passed one is held back until the next one
    arrives: if that one is near it (within max_jump_s) the log really jumped and both pass;
    otherwise the held stamp was a glitch and is dropped. Stamps behind are the caller's
    business (its own order check). `hold_first`: the first stamp, with nothing to compare
    it with, is held too. Nothing is held on input without such jumps, so it changes nothing
    there.
    """

    def __init__(self, max_jump_s: float, hold_first: bool = False) -> None:
        self.max_jump_s = max_jump_s
        self.hold_first = hold_first
        self.last: float | None = None  # the largest stamp passed
        self._held: tuple[float, object] | None = None

    @property
    def holding(self) -> bool:
        return self._held is not None

    def offer(self, t: float, item: object) -> tuple[list, list]:
        """(items that pass now, in order; items dropped as glitches)."""
        passed, dropped = [], []
        if self._held is not None:
            held_t, held = self._held
            self._held = None
            if abs(t - held_t) <= self.max_jump_s:
                passed.append(held)
                self.last = held_t if self.last is None else max(self.last, held_t)
            else:
                dropped.append(held)
        if (self.last is None and self.hold_first) or (
                self.last is not None and t > self.last + self.max_jump_s):
            self._held = (t, item)
        else:
            passed.append(item)
            if self.last is None or t > self.last:
                self.last = t
        return passed, dropped

    def flush(self) -> tuple[list, list]:
        """At the end of the stream: a held stamp nothing came after. It passes when it is the
        only one; a jump that nothing confirms is dropped."""
        if self._held is None:
            return [], []
        held_t, held = self._held
        self._held = None
        if self.last is None:
            self.last = held_t
            return [held], []
        return [], [held]
