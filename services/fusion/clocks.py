"""Whose clock to trust, and when: the camera host's skew, the arm's delivery (pure, no I/O).

Evidence is judged on the robot's clock (the newest joint-state stamp). Two things can make
that clock lie about freshness:

- :class:`CameraSkew`: frames come from the camera host's clock. Compared with the robot's
  clock at each frame's arrival (the newest joint-state stamp carried forward by the time
  since it arrived), a frame on the same clock is a detector's latency behind, tens of ms;
  a camera host whose clock is off shows as seconds. The median over recent frames decides.
- :class:`DeliveryFloor`: joint states that arrive in a burst after a stalled link look
  fresh on the robot's clock, every one of them late. Arrival − stamp at its least is the
  link's usual delivery; a sample above it by more than the freshness limit is late. A
  stall shows as a gap in arrivals followed by samples stamped long before they came. A
  robot clock that runs slow shows as a delivery that grows while samples keep coming:
  a simulated world on a loaded CPU falls behind the wall clock without anything being
  late. So the floor rises by ``drift`` seconds per second of arrivals, but across a gap
  it counts no more than ``max_gap_ns`` of it.

And one thing can make evidence look ahead of that clock without any clock being wrong:

- :class:`ClockWait`: fusion takes a decision's inputs (estimates, frames) before the joint
  states queued beside them (they are urgent: common/drain.py's turns). When many robots
  act at once, an estimate comes ahead of the joint state its window ended on, by as much
  as fusion's queue of joint states: 50–310 ms at 200 robots acting together (bench_scale,
  2026-12-25), where every such decision was a keep ("stamped … ahead of the robot's
  clock") and up to 180 of 966 receiving acts were missed. A decision whose evidence is
  ahead by more than the slop, and no more than the freshness limit, waits for the robot's
  clock to come within the slop of it; the wait (time of arrival) counts toward the
  evidence's age, so the evidence it is decided on is no older than any other. Further
  ahead is a clock fault, decided at once; so is a wait that has run past the limit.
"""

import statistics
from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")


class CameraSkew:
    def __init__(self, frames: int, max_skew_ms: float) -> None:
        self.max_skew_ms = max_skew_ms
        self.skews_ns: deque[int] = deque(maxlen=frames)

    def note(self, frame_stamp_ns: int, robot_time_ns: int) -> None:
        self.skews_ns.append(frame_stamp_ns - robot_time_ns)

    def skew_ms(self) -> float | None:
        """The camera's clock minus the robot's, median over the recent frames."""
        if not self.skews_ns:
            return None
        return round(statistics.median(self.skews_ns) / 1e6, 1)

    def problem(self) -> str | None:
        skew = self.skew_ms()
        if skew is None or abs(skew) <= self.max_skew_ms:
            return None
        side = "ahead of" if skew > 0 else "behind"
        return (
            f"clock: the camera's clock is {abs(skew):g} ms {side} the robot's "
            f"(max ±{self.max_skew_ms:g} ms); its frames are not paired"
        )


class DeliveryFloor:
    def __init__(self, drift: float, max_gap_ns: int) -> None:
        self.drift = drift
        self.max_gap_ns = max_gap_ns
        self.floor_ns: int | None = None
        self._arrival_ns = 0

    def note(self, stamp_ns: int, arrival_ns: int) -> None:
        delivery = arrival_ns - stamp_ns
        if self.floor_ns is None:
            self.floor_ns = delivery
        else:
            flowing = min(max(arrival_ns - self._arrival_ns, 0), self.max_gap_ns)
            self.floor_ns = min(round(self.floor_ns + self.drift * flowing), delivery)
        self._arrival_ns = arrival_ns

    def reset(self) -> None:
        """A new robot clock (a restarted stream): its delivery is learnt afresh."""
        self.floor_ns = None

    def lateness_ns(self, robot_time_ns: int, arrival_ns: int) -> int:
        """How much later than usual the robot's clock ``robot_time_ns`` is, seen now."""
        if self.floor_ns is None:
            return 0
        return (arrival_ns - robot_time_ns) - self.floor_ns


@dataclass(frozen=True)
class Waiting(Generic[T]):
    stamp_ns: int  # the newest stamp of its evidence, on the robot's clock
    arrival_ns: int  # when it was ready to decide
    item: T


class ClockWait(Generic[T]):
    """Decisions waiting for the robot's clock to reach their evidence (see above)."""

    def __init__(self, slop_ns: int, limit_ns: int) -> None:
        self.slop_ns = slop_ns
        self.limit_ns = limit_ns
        self.waiting: list[Waiting[T]] = []

    def waits(self, now_ns: int | None, stamp_ns: int) -> bool:
        """Whether evidence stamped ``stamp_ns`` waits for the clock (else: decide now)."""
        if now_ns is None:
            return False  # no clock at all: the decision says so
        ahead = stamp_ns - now_ns
        return self.slop_ns < ahead <= self.limit_ns

    def add(self, stamp_ns: int, arrival_ns: int, item: T) -> None:
        self.waiting.append(Waiting(stamp_ns, arrival_ns, item))

    def due(self, now_ns: int, arrival_ns: int) -> list[tuple[T, int]]:
        """Those the clock has come within the slop of, or that waited past the limit, in
        the order they came, each with how long it waited (ns of arrival time)."""
        due: list[Waiting[T]] = []
        still: list[Waiting[T]] = []
        for w in self.waiting:
            reached = w.stamp_ns - now_ns <= self.slop_ns
            (due if reached or arrival_ns - w.arrival_ns > self.limit_ns else still).append(w)
        self.waiting = still
        return [(w.item, arrival_ns - w.arrival_ns) for w in due]

    def clear(self) -> None:
        self.waiting.clear()
