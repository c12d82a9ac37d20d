"""One thread that takes the samples of several subscriptions, for a service of many robots.

Zenoh's Python callbacks run each subscription on a thread of its own, and each sample
takes the GIL from the thread before it. A service of one robot lives with that; one of
200 robots takes 12 000 samples a second on four subscriptions, and the handing over of the
GIL between their threads cost it more than its own work did: fusion at 200 robots spent
about 90 µs of a core per sample, of which its own path was 37 µs (bench/bench_scale.py,
docs/measured.md). A :class:`SampleDrain` keeps each subscription's samples in Zenoh's own
FIFO channel and takes them on one thread: a burst of a topic, up to :data:`BATCH`, before
the next topic, so that none waits behind another for long; idle, it looks again after
:data:`IDLE_S`, and once nothing has come for :data:`QUIET_S`, less often, down to every
:data:`IDLE_MAX_S` (:class:`IdleWait`). A
subscription made ``urgent`` (what a decision waits on: fusion's triggers and the frames
they pair with) is taken up to :data:`URGENT_BATCH` a turn, so that it does not queue behind
a busier topic's turns. A subscription given ``first`` (the sources whose next samples
a decision waits on: the torque classifier's robots with an act's window open) is taken
through a :class:`Backlog`: whatever its channel holds is taken at once, and those sources'
samples are delivered before the others', each source's in order, so that an act's joint
states do not queue behind those of a hundred robots at rest.

A full channel holds up Zenoh's receiving of that session until the drain catches up (Zenoh
then drops at the sending end, as it did for a callback that could not keep up). A service
that falls behind sees its busiest topic late, as it did before: fusion refuses evidence
older than its freshness bound, so a late input keeps the object, never releases it.
"""

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Generic, TypeVar

import zenoh

# Samples a channel holds: at 200 robots a second of fusion's input, more than any pause
# of the drain that the service itself would not notice as stale input.
CAPACITY = 16384
BATCH = 8
# Fusion at 200 robots: a turn round the topics took up to 2 ms (p99), in which 12 frames
# come (6000 a second); at BATCH they queued behind the joint states' turns, router to
# drain p50 2.5, p99 9.1 ms, and a decision waiting for its frame waited that long
# (docs/measured.md, "the drain's turns"). 64 is more than a turn ever queued of them,
# and still bounds how long the other topics wait for their turn.
URGENT_BATCH = 64
IDLE_S = 0.0005  # how late an idle drain sees a sample: well inside a decision's budget
# An input that has gone quiet is looked at less often, up to this (at 0.5 ms throughout,
# an idle fusion of 16 robots kept 6 % of a core busy looking). The price: the first
# sample after QUIET_S or more of quiet waits up to 2 ms.
IDLE_MAX_S = 0.002
# Backing off only once nothing has come for this long: a 40 Hz stream leaves up to 25 ms
# between its samples, and a drain that backed off in such a gap made the next sample wait
# up to IDLE_MAX_S for it, in each of the classifier's and fusion's drains on a decision's
# way (50 robots: the decision's p50 5.1 → 4.1 ms, fusion's share 2.2 → 1.5-1.8 ms). The
# price: 4 % more of a core at 80 samples a second, 1 % at 640, none when nothing comes
# (docs/measured.md, "the drain's quiet spell").
QUIET_S = 0.025

# The longest a sample of a source not named first waits behind those that are: a robot at
# rest still has its onset found within one 40 Hz period of a backlog's.
BACKLOG_WAIT_S = 0.025

Deliver = Callable[[zenoh.Sample], None]
Item = TypeVar("Item")
LOG_EVERY_NTH_FAILURE = 1000
UNPLACED = "?"  # the source of items whose own could not be told (no robot id is "?")


class IdleWait:
    """How long a drain that found nothing waits before it looks again: :data:`IDLE_S`
    while samples came within the last :data:`QUIET_S`, then twice as long each time it
    finds nothing, up to :data:`IDLE_MAX_S`."""

    def __init__(self) -> None:
        self.wait_s = IDLE_S
        self.last_busy_s: float | None = None

    def after(self, busy: bool, now_s: float) -> float | None:
        """After a turn (``busy``: it delivered a sample), the wait before the next one:
        None for none."""
        if busy:
            self.wait_s, self.last_busy_s = IDLE_S, now_s
            return None
        wait_s = self.wait_s
        if self.last_busy_s is None or now_s - self.last_busy_s >= QUIET_S:
            self.wait_s = min(2 * wait_s, IDLE_MAX_S)
        return wait_s


class Backlog(Generic[Item]):
    """Items of several sources, delivered those of the sources ``first`` names before the
    others, each source's in the order they came.

    A source is placed when an item of it comes and none of its items is waiting: ``first``
    is asked then, and its later items join the same queue while any of its items wait
    (so its order holds). An item not named first is delivered ahead of those named once it
    has waited :data:`BACKLOG_WAIT_S`, so none starves. Where ``source`` or ``first``
    raises, the item is not named first (``on_error`` is told): the drain outlives it.
    """

    def __init__(
        self,
        source: Callable[[Item], str],
        first: Callable[[str], bool],
        max_wait_s: float = BACKLOG_WAIT_S,
        on_error: Callable[[str], None] | None = None,
    ) -> None:
        self.source = source
        self.first = first
        self.max_wait_s = max_wait_s
        self.on_error = on_error
        self._first: deque[tuple[str, Item, float]] = deque()
        self._rest: deque[tuple[str, Item, float]] = deque()
        self._waiting: dict[str, tuple[deque[tuple[str, Item, float]], int]] = {}
        self.served_first = 0  # items delivered ahead of others that came before them

    def __len__(self) -> int:
        return len(self._first) + len(self._rest)

    def add(self, item: Item, now_s: float) -> None:
        try:
            source = self.source(item)
        except Exception as error:
            self._failed(error)
            source = UNPLACED
        queue, count = self._waiting.get(source, (None, 0))
        if queue is None:
            queue = self._rest
            try:
                if source != UNPLACED and self.first(source):
                    queue = self._first
            except Exception as error:
                self._failed(error)
        self._waiting[source] = (queue, count + 1)
        queue.append((source, item, now_s))

    def _failed(self, error: Exception) -> None:
        if self.on_error is not None:
            self.on_error(f"ordering failed: {error!r}")

    def next(self, now_s: float) -> Item | None:
        """The item to deliver now, if any."""
        rest, first = self._rest, self._first
        if rest and (not first or now_s - rest[0][2] >= self.max_wait_s):
            queue = rest
        elif first:
            queue = first
            if rest and rest[0][2] <= first[0][2]:
                self.served_first += 1
        else:
            return None
        source, item, _ = queue.popleft()
        waiting, count = self._waiting[source]
        if count == 1:
            del self._waiting[source]
        else:
            self._waiting[source] = (waiting, count - 1)
        return item


class SampleDrain:
    """Subscriptions whose samples one thread delivers, in order within each one."""

    def __init__(
        self,
        session: zenoh.Session,
        name: str,
        log: logging.Logger,
        note_error: Callable[[str], None],
    ) -> None:
        self.session = session
        self.log = log
        self.note_error = note_error  # the status's last_error
        self._channels: list[
            tuple[zenoh.Subscriber, Deliver, int, Backlog[zenoh.Sample] | None]
        ] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"{name}-drain", daemon=True)
        self.ordering_failures = 0

    def subscribe(
        self,
        key_expr: str,
        deliver: Deliver,
        urgent: bool = False,
        first: tuple[Callable[[zenoh.Sample], str], Callable[[str], bool]] | None = None,
    ) -> None:
        """Take ``key_expr``'s samples to ``deliver``, in turn with the other subscriptions
        (``urgent``: up to :data:`URGENT_BATCH` a turn, not :data:`BATCH`); ``first``: a
        sample's source and whether a source's samples go first (:class:`Backlog`); before
        :meth:`start` only."""
        if self._thread.is_alive():
            raise RuntimeError("subscribe before the drain starts")
        subscriber = self.session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(CAPACITY))
        backlog = None if first is None else Backlog(*first, on_error=self._ordering_failed)
        self._channels.append((subscriber, deliver, URGENT_BATCH if urgent else BATCH, backlog))

    def _ordering_failed(self, text: str) -> None:
        """A bug in the ordering may fail at every sample: noted each time, logged at the
        first and every :data:`LOG_EVERY_NTH_FAILURE`-th."""
        self.note_error(text)
        self.ordering_failures += 1
        if self.ordering_failures % LOG_EVERY_NTH_FAILURE == 1:
            self.log.error(
                "a backlog could not order a sample (%d so far): %s", self.ordering_failures, text
            )

    @property
    def served_first(self) -> int:
        """Samples delivered ahead of others that came before them (``first``)."""
        return sum(backlog.served_first for *_, backlog in self._channels if backlog is not None)

    def start(self) -> None:
        if self._channels and not self._thread.is_alive():
            self._thread.start()

    def undeclare(self) -> None:
        """Stop delivering (a delivery under way ends first), then undeclare."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        for subscriber, *_ in self._channels:
            subscriber.undeclare()
        self._channels.clear()

    def _run(self) -> None:
        channels = [(sub.handler, *rest) for sub, *rest in self._channels]
        idle = IdleWait()
        while not self._stop.is_set():
            busy = False
            for channel, deliver, batch, backlog in channels:
                for _ in range(batch):
                    sample = channel.try_recv() if backlog is None else _through(backlog, channel)
                    if sample is None:
                        break
                    busy = True
                    try:
                        deliver(sample)
                    except Exception as error:  # the drain must outlive any one sample
                        self.note_error(f"{sample.key_expr}: delivery failed: {error!r}")
                        self.log.exception("delivering %s failed", sample.key_expr)
                    if self._stop.is_set():
                        return
            wait_s = idle.after(busy, time.monotonic())
            if wait_s is not None:
                self._stop.wait(wait_s)


def _through(
    backlog: Backlog[zenoh.Sample], channel: zenoh.handlers.Handler[zenoh.Sample]
) -> zenoh.Sample | None:
    """Take what the channel holds into the backlog (up to :data:`CAPACITY`, so that a full
    one still holds Zenoh back), then the sample to deliver now."""
    now_s = time.monotonic()
    while len(backlog) < CAPACITY and (sample := channel.try_recv()) is not None:
        backlog.add(sample, now_s)
    return backlog.next(now_s)
