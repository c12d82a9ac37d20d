"""What a service counts and keeps: messages, refusals, rolling figures, sample stamps.

A :class:`~common.service.Service` holds one :class:`Counters` (reported in its status)
and one :class:`StampGuard` (a sample stamped before the previous one of its key is
refused); services keep their own :class:`RollingStats` for the figures they report (an
inference's time, a decision's overhead). All three are thread-safe: Zenoh calls the
handlers that update them from its own threads.
"""

import enum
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
        # Accepted but not used: the same message again, or a second sample of one instant.
        self.repeated = 0
        self.rejected_by_reason: Counter[str] = Counter()
        self._rejected_by_key: Counter[tuple[str, str]] = Counter()
        self.last_error: str | None = None

    def count_received(self) -> None:
        with self._lock:
            self.received += 1

    def count_foreign(self) -> None:
        with self._lock:
            self.foreign += 1

    def count_repeated(self) -> None:
        with self._lock:
            self.repeated += 1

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
                "repeated": self.repeated,
                "rejected_by_reason": dict(self.rejected_by_reason),
                "last_error": self.last_error,
            }


# A stamp this far back on a sample numbered 0: its publisher restarted (a new stream).
RESTART_BACKWARDS_NS = 1_000_000_000


class Seen(enum.Enum):
    """What a sample's stamp is, next to the last one accepted on its key."""

    NEW = "new"  # after the last stamp
    SAME = "same"  # the last stamp, on another message (a seq of its own)
    DUPLICATE = "duplicate"  # the last message again: its stamp and its seq
    BACK = "back"  # before the last stamp: refused (PROTOCOL.md, "Bad input")
    RESTARTED = "restarted"  # back, but numbered 0 and far back: a publisher that restarted


class StampRule(enum.Enum):
    """How a subscription takes a sample stamped like the last one of its key."""

    # Each message is its own (a decision, a command, an estimate, a detection): only the
    # same message delivered again (its stamp and its seq) is dropped.
    EVENTS = "events"
    # One sample per instant (joint states, a wrench, images): any second one is dropped.
    SAMPLES = "samples"
    # The handler checks the stamps itself (to let a restarted publisher through).
    UNCHECKED = "unchecked"


class StampGuard:
    """Tells, per key, whether a sample's ``stamp_ns`` goes on from the last one's.

    PROTOCOL.md refuses stamps that go *back*; a stamp that repeats the last one is no
    refusal. What a repeat means is the subscription's :class:`StampRule` to say: the same
    message delivered again is never used twice, and a stream of samples takes one per
    instant.
    """

    def __init__(self) -> None:
        self._last: dict[str, tuple[int, int]] = {}  # key: (stamp_ns, seq)
        self._lock = threading.Lock()

    def check(self, key: str, stamp_ns: int, seq: int, *, restarts: bool = False) -> Seen:
        """Judge one sample and remember it unless it goes back.

        ``restarts``: a sample numbered 0 whose stamp lies more than
        :data:`RESTART_BACKWARDS_NS` before the last (a replay that starts over, a driver
        restarted with its clock reset) starts the key afresh, as :attr:`Seen.RESTARTED`.
        """
        with self._lock:
            last = self._last.get(key)
            if last is None or stamp_ns > last[0]:
                self._last[key] = (stamp_ns, seq)
                return Seen.NEW
            if stamp_ns == last[0]:
                if seq == last[1]:
                    return Seen.DUPLICATE
                self._last[key] = (stamp_ns, seq)
                return Seen.SAME
            if restarts and seq == 0 and last[0] - stamp_ns > RESTART_BACKWARDS_NS:
                self._last[key] = (stamp_ns, seq)
                return Seen.RESTARTED
            return Seen.BACK

    def why_back(self, key: str, stamp_ns: int) -> str:
        """The refusal of a sample :meth:`check` found going back."""
        return f"stamp {stamp_ns} goes back from {self.last(key)}"

    def last(self, key: str) -> int | None:
        with self._lock:
            last = self._last.get(key)
            return None if last is None else last[0]
