"""Whether the arm is moving, from the joint velocities it reports. Pure logic, no I/O.

Shared by the torque classifier (no receive estimate while the arm moves) and fusion (no
release while it moves), so that both read motion the same way. The arm moves when, on any
joint, the mean of its reported velocity over the last ``span_s`` exceeds
``threshold_rad_s`` (the ringing after a knock swings both ways and averages out), or one
sample exceeds ``instant_rad_s`` (a move's start: its mean lags by a tenth of a second,
while its acceleration already shows in the torques). A move between poses (LAB.md §7:
about 2 s, smooth, tenths of a radian per second) is motion within a few samples. Only the
sustained criterion opens the settling time and stops onsets being taken
(:meth:`ArmMotion.settled_at`): a knock rings the arm without taking it anywhere. After a
move the arm is still settling for ``settle_s``: its servos ring, and the torques carry the
deceleration.

A receiver's pull deflects a position-controlled arm by milliradians (under 0.02 rad/s in
the simulated lab); a knock, or a push strong enough to overpower a wrist actuator, moves
the arm as well, and is then motion too: neither gives the object.
"""

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

THRESHOLD_RAD_S = 0.05
SPAN_S = 0.2
SETTLE_S = 0.5
# Any one sample this fast is motion at once: a move's start shows in the velocity long
# before its mean over the span reaches the threshold.
INSTANT_RAD_S = 0.03


@dataclass(frozen=True)
class MotionRule:
    threshold_rad_s: float = THRESHOLD_RAD_S
    span_s: float = SPAN_S
    settle_s: float = SETTLE_S
    instant_rad_s: float = INSTANT_RAD_S

    def __post_init__(self) -> None:
        positive = self.threshold_rad_s > 0 and self.span_s > 0 and self.instant_rad_s > 0
        if not (positive and self.settle_s >= 0):
            raise ValueError(
                "motion rule: thresholds and span must be positive, settle not negative; "
                f"got {self.threshold_rad_s}, {self.instant_rad_s}, {self.span_s}, "
                f"{self.settle_s}"
            )


class ArmMotion:
    """One arm's motion, fed its joint states in stamp order."""

    def __init__(self, rule: MotionRule | None = None) -> None:
        self.rule = rule or MotionRule()
        self._span_ns = round(self.rule.span_s * 1e9)
        self._settle_ns = round(self.rule.settle_s * 1e9)
        self.reset()

    def reset(self) -> None:
        self._recent: deque[tuple[int, list[float]]] = deque()
        self._sum: list[float] | None = None
        self.last_stamp_ns: int | None = None
        self.moved_until_ns: int | None = None  # the last stamp at which it was moving
        self.mean_velocity: list[float] | None = None
        self.last_velocity: list[float] | None = None
        self.moves = 0  # moves seen (each start of a sustained motion)
        self._moving = False
        self._travelling = False

    def push(self, stamp_ns: int, velocity: Iterable[float] | np.ndarray) -> bool:
        """Add one joint state; True while the arm moves."""
        # Per joint state of every robot a service serves: plain floats, as numpy's call
        # overhead on seven values was most of this (bench/bench_per_sample.py). The sums
        # are the same float64 additions in the same order, so the rule reads the same.
        value = (
            velocity.tolist() if isinstance(velocity, np.ndarray) else [float(v) for v in velocity]
        )
        if self.last_stamp_ns is not None and stamp_ns <= self.last_stamp_ns:
            return self._moving  # out of order or repeated: already counted
        if self._sum is None or len(self._sum) != len(value):
            self._recent.clear()
            self._sum = [0.0] * len(value)
        self._recent.append((stamp_ns, value))
        total = [a + b for a, b in zip(self._sum, value, strict=True)]
        while self._recent and self._recent[0][0] <= stamp_ns - self._span_ns:
            old = self._recent.popleft()[1]
            total = [a - b for a, b in zip(total, old, strict=True)]
        self._sum = total
        self.last_stamp_ns = stamp_ns
        count = len(self._recent)
        self.mean_velocity = mean = [v / count for v in total]
        self.last_velocity = value
        threshold = self.rule.threshold_rad_s
        travelling = any(v > threshold or -v > threshold for v in mean)
        if travelling and not self._travelling:
            self.moves += 1
        self._travelling = travelling
        instant = self.rule.instant_rad_s
        self._moving = travelling or any(v > instant or -v > instant for v in value)
        if travelling:
            self.moved_until_ns = stamp_ns
        return self._moving

    @property
    def moving(self) -> bool:
        """Either criterion: a sustained motion, or one fast sample."""
        return self._moving

    @property
    def travelling(self) -> bool:
        """The sustained criterion alone: the arm goes somewhere (a move, a yielding joint)."""
        return self._travelling

    def still_at(self, stamp_ns: int) -> bool:
        """Neither moving nor within the settling time after a sustained motion."""
        if self._moving:
            return False
        return self.moved_until_ns is None or stamp_ns - self.moved_until_ns >= self._settle_ns

    def settled_at(self, stamp_ns: int) -> bool:
        """Not travelling, nor settling after travel; a fast sample alone does not count
        (a knock rings the arm without taking it anywhere: the act goes on being watched)."""
        if self._travelling:
            return False
        return self.moved_until_ns is None or stamp_ns - self.moved_until_ns >= self._settle_ns

    def problem(self, stamp_ns: int) -> str | None:
        """Why the arm is not still at ``stamp_ns``, in words; None when it is."""
        if self._moving and self.mean_velocity is not None and self.last_velocity is not None:
            speeds = [abs(v) for v in self.last_velocity]
            joint = speeds.index(max(speeds))
            return (
                f"moving: the arm moves (joint_{joint + 1} at "
                f"{abs(self.last_velocity[joint]):.3f} rad/s, "
                f"{abs(self.mean_velocity[joint]):.3f} over {self.rule.span_s * 1e3:g} ms; "
                f"limits {self.rule.instant_rad_s:g} and {self.rule.threshold_rad_s:g})"
            )
        if not self.still_at(stamp_ns):
            assert self.moved_until_ns is not None
            since = (stamp_ns - self.moved_until_ns) / 1e6
            return (
                f"moving: the arm stopped {since:.0f} ms ago and is settling "
                f"({self.rule.settle_s * 1e3:g} ms)"
            )
        return None
