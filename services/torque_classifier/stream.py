"""One robot's live torque stream: resampling, onset, window. Pure logic, no I/O.

Samples arrive at any rate from 40 Hz to 1 kHz, with jitter; they are interpolated onto
the model's 40 Hz grid. A gap longer than ``MAX_GAP_S`` restarts the stream (no window
spans a gap, and the onset rule starts afresh), so a pause or a restarted publisher never
yields a window stitched from two pieces.

Neither the end of an act nor its middle is a new act; the model was trained on windows
that start at rest. For ``ACT_S`` after a window ends:

- A change that brings the torque nearer to that window's baseline is no onset. A push
  that lets go, a bump that springs back, a hold that loosens: each moves the torque back
  towards where it was before the act began, and its window looks like a pull in the other
  direction.
- A change that starts while the torque is still away from that baseline (by more than
  ``AT_REST`` of the changes one short span flags) is the act going on, no onset either.
  A push held against the arm drifts as the arm yields, and a window cut in mid-push,
  baselined there, looks like a pull-up.
- A change that carries the torque on past the baseline is an onset, from the sample where
  it came back near the baseline: a pull after a push.

Distances are per joint in units of the change one short span flags (the onset rule's
short threshold times the span), so each joint counts by its own noise. After ``ACT_S``
anything goes again: a load that changed for good (the object taken, the arm moved) must
not hide the next act for long. Why each rule is there (the false releases that led to it)
is told in docs/incidents.md.
"""

from dataclasses import dataclass, field

import numpy as np

from services.torque_classifier.onset import (
    DEFAULT_RULE,
    RATE_HZ,
    WINDOW,
    OnsetRule,
    StreamingOnset,
)

MAX_GAP_S = 0.25
ACT_S = 2.0
AT_REST = 2.0


@dataclass
class WindowReady:
    onset_ns: int
    end_ns: int
    window: np.ndarray  # 7 × n, baseline (the torque at the onset) removed
    complete: bool = True  # False: a prefix, for an early decision


@dataclass
class RobotStream:
    rule: OnsetRule = DEFAULT_RULE
    rate_hz: float = RATE_HZ
    window: int = WINDOW
    prefixes_from: int | None = None  # also yield prefixes this long and longer
    onset: StreamingOnset = field(init=False)
    restarts: int = 0
    returns: int = 0  # changes back towards the last act's baseline, not counted as onsets
    continuations: int = 0  # changes while the last act's torque is still on, likewise

    def __post_init__(self) -> None:
        self.onset = StreamingOnset(self.rule, self.rate_hz)
        self.period_ns = round(1e9 / self.rate_hz)
        self.restart()
        self.restarts = 0

    def restart(self) -> None:
        self.last_stamp: int | None = None
        self.last_effort: np.ndarray | None = None
        self.next_grid: int | None = None
        self.collecting: list[np.ndarray] = []
        self.collect_start: int | None = None
        self.act_baseline: np.ndarray | None = None  # the torque before the last act
        self.act_end_ns = 0
        self.onset.reset()
        self.restarts += 1

    def push(self, stamp_ns: int, effort: np.ndarray) -> list[WindowReady]:
        """Add one sample (stamps strictly increasing); return windows completed by it."""
        effort = np.asarray(effort, dtype=float)
        if self.last_stamp is not None and stamp_ns - self.last_stamp > MAX_GAP_S * 1e9:
            self.restart()
        ready: list[WindowReady] = []
        if self.last_stamp is None:
            self.next_grid = stamp_ns
            self.last_stamp, self.last_effort = stamp_ns, effort
        assert self.next_grid is not None and self.last_effort is not None
        while self.next_grid <= stamp_ns:
            span = stamp_ns - self.last_stamp
            share = 1.0 if span == 0 else (self.next_grid - self.last_stamp) / span
            sample = self.last_effort + share * (effort - self.last_effort)
            done = self._grid_sample(self.next_grid, sample)
            if done is not None:
                ready.append(done)
            self.next_grid += self.period_ns
        self.last_stamp, self.last_effort = stamp_ns, effort
        return ready

    def _grid_sample(self, stamp_ns: int, sample: np.ndarray) -> WindowReady | None:
        if self.collect_start is None:
            if not self.onset.push(sample):
                return None
            if self._same_act(stamp_ns):
                self.onset.reset()
                self.onset.push(sample)
                return None
            # The onset was a few samples ago: the window starts there.
            self.collecting = list(self.onset.recent)
            self.collect_start = stamp_ns - (len(self.collecting) - 1) * self.period_ns
        else:
            self.collecting.append(sample)
        values = np.asarray(self.collecting)
        if len(values) < self.window:
            if self.prefixes_from is not None and len(values) >= self.prefixes_from:
                prefix = (values - values[0]).T.copy()
                return WindowReady(self.collect_start, stamp_ns, prefix, complete=False)
            return None
        start, self.collect_start, self.collecting = self.collect_start, None, []
        self.act_baseline, self.act_end_ns = values[0], stamp_ns
        self.onset.reset()  # the act in progress must not fire again at once
        return WindowReady(start, stamp_ns, (values - values[0]).T.copy())

    def _same_act(self, stamp_ns: int) -> bool:
        """Whether the change just detected is the last act's (a return or a continuation)."""
        if self.act_baseline is None or stamp_ns - self.act_end_ns > ACT_S * 1e9:
            return False
        scale = np.asarray(self.rule.short_eps) * self.rule.short / self.rate_hz
        before = np.linalg.norm((self.onset.recent[0] - self.act_baseline) / scale)
        after = np.linalg.norm((self.onset.recent[-1] - self.act_baseline) / scale)
        if after < before:
            self.returns += 1
        elif before > AT_REST:
            self.continuations += 1
        else:
            return False
        return True
