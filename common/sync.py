"""Time synchronisation of streams by their stamps (pure, no I/O).

:class:`StampBuffer` keeps the last few messages of one stream and finds the one nearest a
stamp; :class:`PairMatcher` pairs two streams that describe the same instants (a camera's
colour and registered depth) the way ROS ``message_filters``' approximate-time policy does
for two topics: a pair is two messages whose stamps differ by at most a tolerance, and once
a pair is made, everything older in both streams is dropped, since a newer pair exists.
Buffers are bounded, so a stream that stops never makes memory grow.

:class:`ApproximateTimeSynchronizer` is the N-stream policy with ``message_filters``'
semantics (its Python ``ApproximateTimeSynchronizer``): each stream keeps its newest
``queue_size`` messages by stamp, whatever order they arrive in; a message that arrives
completes a set when every other stream has a message within ``slop`` of it and the whole
set spans at most ``slop``, the candidates nearest the new message tried first; once a set
fires, every message at or before the one used is dropped from each stream.
"""

import bisect
import itertools
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")


class StampBuffer(Generic[T]):
    """The newest ``capacity`` (stamp, item) of a stream, in stamp order."""

    def __init__(self, capacity: int = 8) -> None:
        if capacity < 1:
            raise ValueError("capacity must be at least 1")
        self.capacity = capacity
        self._stamps: list[int] = []
        self._items: list[T] = []
        self.evicted = 0

    def __len__(self) -> int:
        return len(self._stamps)

    def push(self, stamp_ns: int, item: T) -> None:
        index = bisect.bisect_right(self._stamps, stamp_ns)
        self._stamps.insert(index, stamp_ns)
        self._items.insert(index, item)
        if len(self._stamps) > self.capacity:
            del self._stamps[0], self._items[0]
            self.evicted += 1

    def nearest(self, stamp_ns: int, tolerance_ns: int) -> tuple[int, T] | None:
        """The entry whose stamp is nearest ``stamp_ns``, if within the tolerance."""
        if not self._stamps:
            return None
        index = bisect.bisect_left(self._stamps, stamp_ns)
        candidates = [i for i in (index - 1, index) if 0 <= i < len(self._stamps)]
        best = min(candidates, key=lambda i: abs(self._stamps[i] - stamp_ns))
        if abs(self._stamps[best] - stamp_ns) > tolerance_ns:
            return None
        return self._stamps[best], self._items[best]

    def drop_through(self, stamp_ns: int) -> int:
        """Forget every entry stamped at or before ``stamp_ns``; returns how many."""
        index = bisect.bisect_right(self._stamps, stamp_ns)
        del self._stamps[:index], self._items[:index]
        return index

    def drop_after(self, stamp_ns: int) -> int:
        """Forget every entry stamped after ``stamp_ns``; returns how many."""
        index = bisect.bisect_right(self._stamps, stamp_ns)
        dropped = len(self._stamps) - index
        del self._stamps[index:], self._items[index:]
        return dropped

    def newest(self) -> tuple[int, T] | None:
        return (self._stamps[-1], self._items[-1]) if self._stamps else None


@dataclass(frozen=True)
class Pair(Generic[T]):
    stamp_ns: int  # the first stream's stamp
    first: T
    second: T
    skew_ns: int  # second's stamp − first's


class PairMatcher(Generic[T]):
    """Pairs the messages of two streams whose stamps lie within ``tolerance_ns``."""

    def __init__(self, tolerance_ns: int, capacity: int = 8) -> None:
        if tolerance_ns < 0:
            raise ValueError("tolerance_ns must not be negative")
        self.tolerance_ns = tolerance_ns
        self.buffers: dict[int, StampBuffer[T]] = {
            0: StampBuffer(capacity),
            1: StampBuffer(capacity),
        }
        self.unpaired = 0  # messages dropped without ever being paired
        self.restarts = {0: 0, 1: 0}

    def push(self, stream: Hashable, stamp_ns: int, item: T) -> Pair[T] | None:
        """Add a message of stream 0 or 1; returns the pair it completes, if any."""
        if stream not in (0, 1):
            raise ValueError("stream must be 0 or 1")
        mine, other = self.buffers[stream], self.buffers[1 - stream]
        found = other.nearest(stamp_ns, self.tolerance_ns)
        if found is None:
            before = mine.evicted
            mine.push(stamp_ns, item)
            self.unpaired += mine.evicted - before
            return None
        other_stamp, other_item = found
        # Both streams' older messages can no longer make a newer pair than this one.
        self.unpaired += other.drop_through(other_stamp) - 1 + mine.drop_through(stamp_ns)
        if stream == 0:
            return Pair(stamp_ns, item, other_item, other_stamp - stamp_ns)
        return Pair(other_stamp, other_item, item, stamp_ns - other_stamp)

    def restart(self, stream: int, stamp_ns: int) -> None:
        """Stream ``stream`` started over at ``stamp_ns`` with its clock set back.

        Its own buffer goes, and so does what the other stream sent on the old clock (stamped
        after the restart); what the other stream has already sent on the new clock stays:
        when the other stream restarted first, all it holds is on the new clock, however far
        past ``stamp_ns`` (a frame or two it sent before this stream's first one arrived).
        """
        capacity = self.buffers[stream].capacity
        self.unpaired += len(self.buffers[stream])
        self.buffers[stream] = StampBuffer(capacity)
        self.restarts[stream] += 1
        other = 1 - stream
        if self.restarts[other] < self.restarts[stream]:
            self.unpaired += self.buffers[other].drop_after(stamp_ns + self.tolerance_ns)


@dataclass(frozen=True)
class Synced(Generic[T]):
    stamps: tuple[int, ...]  # one per stream, in stream order
    items: tuple[T, ...]

    @property
    def spread_ns(self) -> int:
        return max(self.stamps) - min(self.stamps)


class ApproximateTimeSynchronizer(Generic[T]):
    """Sets of one message per stream, stamped within ``slop_ns`` of each other."""

    def __init__(self, streams: int, queue_size: int, slop_ns: int) -> None:
        if streams < 2:
            raise ValueError("synchronising needs at least two streams")
        if queue_size < 1:
            raise ValueError("queue_size must be at least 1")
        if slop_ns < 0:
            raise ValueError("slop_ns must not be negative")
        self.queue_size = queue_size
        self.slop_ns = slop_ns
        self.queues: list[dict[int, T]] = [{} for _ in range(streams)]
        self.dropped = 0  # messages that left a queue without being part of a set
        self.synced = 0

    def push(self, stream: int, stamp_ns: int, item: T) -> Synced[T] | None:
        """Add one message of ``stream``; returns the set it completes, if any."""
        if not 0 <= stream < len(self.queues):
            raise ValueError(f"stream must be 0…{len(self.queues) - 1}")
        queue = self.queues[stream]
        if stamp_ns in queue:
            self.dropped += 1  # the same instant again: the newer message replaces it
        queue[stamp_ns] = item
        while len(queue) > self.queue_size:
            del queue[min(queue)]
            self.dropped += 1
        if stamp_ns not in queue:
            return None  # older than everything the full queue keeps
        candidates: list[list[int]] = []
        for index, other in enumerate(self.queues):
            if index == stream:
                candidates.append([stamp_ns])
                continue
            near = [s for s in other if abs(s - stamp_ns) <= self.slop_ns]
            if not near:
                return None
            candidates.append(sorted(near, key=lambda s: (abs(s - stamp_ns), s)))
        for stamps in itertools.product(*candidates):
            if max(stamps) - min(stamps) <= self.slop_ns:
                return self._fire(stamps)
        return None

    def _fire(self, stamps: tuple[int, ...]) -> Synced[T]:
        items = tuple(queue[stamp] for queue, stamp in zip(self.queues, stamps, strict=True))
        for queue, used in zip(self.queues, stamps, strict=True):
            older = [s for s in queue if s <= used]
            for s in older:
                del queue[s]
            self.dropped += len(older) - 1
        self.synced += 1
        return Synced(stamps, items)

    def pending(self, stream: int) -> list[tuple[int, T]]:
        """The messages of ``stream`` waiting for partners, oldest first."""
        return sorted(self.queues[stream].items(), key=lambda entry: entry[0])

    def discard(self, stream: int, stamp_ns: int) -> bool:
        """Withdraw one waiting message (its partners will not come in time)."""
        if self.queues[stream].pop(stamp_ns, None) is None:
            return False
        self.dropped += 1
        return True
