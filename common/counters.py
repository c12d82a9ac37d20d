"""What a service counts and keeps: messages, refusals, rolling figures, sample stamps.

A :class:`~common.service.Service` holds one :class:`Counters` (reported in its status)
and one :class:`StampGuard` (a sample stamped at or before the previous one of its key is
refused); services keep their own :class:`RollingStats` for the figures they report (an
inference's time, a decision's overhead). All three are thread-safe: Zenoh calls the
handlers that update them from its own threads.
"""

import threading
from collections import Counter, deque
from typing import Any


class RollingStats:
    """The newest ``capacity`` values of a measure and their percentiles (thread-safe).

    For the figures a status reports (an inference's time, a decision's overhead): memory
    stays bounded however long the service runs, and the figures describe the recent past.
    """

    def __init__(self, capacity: int = 1000) -> None:
        if capacity < 1:
            raise ValueError("capacity must be at least 1")
        self._values: deque[float] = deque(maxlen=capacity)
        self._lock = threading.Lock()

    def add(self, value: float) -> None:
        with self._lock:
            self._values.append(value)

    def __len__(self) -> int:
        with self._lock:
            return len(self._values)

    def percentile(self, q: float) -> float | None:
        """The nearest-rank ``q`` quantile (0…1) of the values kept, or None if none are."""
        if not 0 <= q <= 1:
            raise ValueError(f"q must lie in [0, 1], got {q}")
        with self._lock:
            ordered = sorted(self._values)
        if not ordered:
            return None
        return round(ordered[min(len(ordered) - 1, int(q * len(ordered)))], 3)


class Counters:
    """Thread-safe message accounting shared by the status queryable."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.received = 0
        self.published = 0
        self.rejected = 0
        self.foreign = 0  # samples of robots not served, on a shared subscription
        self.rejected_by_reason: Counter[str] = Counter()
        self._rejected_by_key: Counter[tuple[str, str]] = Counter()
        self.last_error: str | None = None

    def count_received(self) -> None:
        with self._lock:
            self.received += 1

    def count_foreign(self) -> None:
        with self._lock:
            self.foreign += 1

    def count_published(self) -> None:
        with self._lock:
            self.published += 1

    def count_rejected(self, key: str, category: str, text: str) -> int:
        """Count one refusal; return how many of this key and category there were."""
        with self._lock:
            self.rejected += 1
            self.rejected_by_reason[category] += 1
            self._rejected_by_key[(key, category)] += 1
            self.last_error = text
            return self._rejected_by_key[(key, category)]

    def note_error(self, text: str) -> None:
        with self._lock:
            self.last_error = text

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {
                "received": self.received,
                "published": self.published,
                "rejected": self.rejected,
                "foreign": self.foreign,
                "rejected_by_reason": dict(self.rejected_by_reason),
                "last_error": self.last_error,
            }


# A stamp this far back on a sample numbered 0: its publisher restarted (a new stream).
RESTART_BACKWARDS_NS = 1_000_000_000


class StampGuard:
    """Refuses a sample whose ``stamp_ns`` is not after the previous one of its key."""

    def __init__(self) -> None:
        self._last: dict[str, int] = {}
        self._lock = threading.Lock()

    def check(self, key: str, stamp_ns: int) -> str | None:
        with self._lock:
            last = self._last.get(key)
            if last is not None and stamp_ns <= last:
                what = "repeats" if stamp_ns == last else "goes back from"
                return f"stamp {stamp_ns} {what} {last}"
            self._last[key] = stamp_ns
            return None

    def last(self, key: str) -> int | None:
        with self._lock:
            return self._last.get(key)

    def forget(self, key: str) -> None:
        """Start the key afresh (a publisher that restarted with a new clock)."""
        with self._lock:
            self._last.pop(key, None)

    def check_or_restart(self, key: str, stamp_ns: int, seq: int) -> tuple[str | None, bool]:
        """Like :meth:`check`, but a publisher that restarted is let through.

        A restart is a sample numbered 0 whose stamp lies more than
        :data:`RESTART_BACKWARDS_NS` before the last one (a replay that starts over, a
        driver restarted with its clock reset). Returns (problem, restarted).
        """
        problem = self.check(key, stamp_ns)
        if problem is None:
            return None, False
        last = self.last(key) or 0
        if seq != 0 or last - stamp_ns <= RESTART_BACKWARDS_NS:
            return problem, False
        self.forget(key)
        self.check(key, stamp_ns)
        return None, True
