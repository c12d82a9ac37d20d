"""One robot's live torque stream: resampling, onset, window. Pure logic, no I/O.

Samples arrive at any rate from 40 Hz to 1 kHz, with jitter. Each sample of the model's
40 Hz grid is the mean of the raw samples of the 25 ms up to it, when there are two or
more (above 40 Hz: a 1 kHz sensor's noise comes down fivefold), and otherwise the linear
interpolation between its neighbours. A sample of a source at about the grid's own rate (at
most one other in the period) that comes up to ``SNAP`` of a period before its grid point
completes that point at once, as if it had come on it: interpolating would wait a whole
period for the sample after it (a 40 Hz arm's estimates came a median 21.6 ms after their
window's end so, docs/measured.md). One that comes earlier, up to ``REPHASE`` of a period,
moves the grid back to its stamp, so that the grid keeps to the source's phase (by that
much in all, so that a faster source cannot pull the grid ever back). A gap longer than
``MAX_GAP_S`` restarts the stream (no window spans a gap, and the onset rule starts afresh),
so a pause or a restarted publisher never yields a window stitched from two pieces.

Neither the end of an act nor its middle is a new act; the model was trained on windows
that start at rest. For ``ACT_S`` after a window ends:

- A change that brings the torque nearer to that window's baseline is no onset. A push
  that lets go, a bump that springs back, a hold that loosens: each moves the torque back
  towards where it was before the act began, and its window looks like a pull in the other
  direction.
- A change that starts while the torque is still away from that baseline (by more than
  ``AT_REST`` of the changes one short span flags) on the act's side of it is the act going
  on, no onset either.
  A push held against the arm drifts as the arm yields, and a window cut in mid-push,
  baselined there, looks like a pull-up. Which side is the act's is told by the force at
  the object where the stream has it (``features``: the wrench model, the default): there
  a push and a pull are opposite. In the joint torques' own units they need not be: a push
  mostly down and a pull toward the receiver pointed the same way there, and the pull
  after such a push was its "continuation" with no window of its own (issue 18's
  ``push-pull``: 13 of 40 released in development, 28 of 40 by the force).
- A change within ``TAIL_S`` of a return that ends near the baseline, within ``PAST`` of
  those changes, is the act's tail: a let-go that rings or drifts a little past where it
  began. Four pushes of the first sealed evaluation let go in three or four steps that way,
  the last one just past the baseline, and the window cut there was a hold. So is one that
  starts already past the baseline and moves on by no more than ``PAST - AT_REST``: a
  let-go that overshot by five units (t060, replayed after that run). (A change from rest
  with no return before it is an act, however gentle its first span.)
- A change that carries the torque on past the baseline, beyond ``PAST``, is an onset from
  near where it turned: a pull after a push. Its first span past the baseline may be taken
  for a tail, so its window can start a span (75 ms) late. A change that goes on away from
  the baseline on the far side of it (against the act's own direction) is no continuation:
  it is that pull.

An act can also begin inside another's window and outlast it (a pull that starts while
a bump still rings): it fires no onset of its own, and gets its window from the force at
the object where the stream has it (outlast.py). And an act can begin while the arm moves:
a push mostly down overpowers the wrist, which swings back as it lets go, and a pull that
starts in the swing fires no onset. Once the arm is settled again at the pose it left, the
force at the object against the rest before the push names it (yielded.py).

A new handover ends the act at once too (:meth:`RobotStream.forget_act`, called when the
gripper grasps an object again): the last act's baseline belonged to the object handed over,
and a baseline cut in mid-act would otherwise mask every act of the next handover for
``ACT_S`` as its "continuation" (the adversarial scenarios found single pulls missed so).

Distances are per joint in units of the change one short span flags (the onset rule's
short threshold times the span), so each joint counts by its own noise. After ``ACT_S``
(8 s: a push may be held 6 s before it lets go) anything goes again: a load that changed for
good (the object taken) must not hide the next act for long. A move of the arm ends the act
at once: the load is another one at the new pose. Why each rule is there (the false
releases that led to it) is told in docs/incidents.md.

What is windowed is the model's input: the joint torques themselves (the thesis's
network), or what ``features`` makes of each resampled (position, effort) pair, the wrench
at the object (wrench.py). While the arm is not still (``still=False``: it moves between
poses, or settles after a move; common/motion.py) no onset is taken and the onset rule
learns nothing, so the arm's own motion never opens a window once it shows in the
velocities. A window open when the arm starts to travel goes on, marked ``moved``: a move's
acceleration shows in the torques a tenth of a second or more before its velocity does, and
a push may overpower a wrist actuator. The models learn the first as no-action.
"""

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from services.torque_classifier.onset import (
    DEFAULT_RULE,
    RATE_HZ,
    WINDOW,
    AdaptiveOnset,
    AdaptiveRule,
    OnsetRule,
    StreamingOnset,
)
from services.torque_classifier.outlast import Outlasting
from services.torque_classifier.yielded import RULE, YieldWatcher

MAX_GAP_S = 0.25
# How early, in grid periods, a sample of a source at about the grid's rate may come and be
# taken as its grid point's value: a 40 Hz driver's stamps jitter by a few ms, and a
# quarter period (6.25 ms) moves a value by at most a quarter of one step.
SNAP = 0.25
# One that comes earlier still, up to this, moves the grid back to its own stamp: the
# source's phase is not where the grid's first sample put it (jitter caught that one late).
# Waiting instead for the sample after it cost a whole period: with a fleet's stamps
# jittering by 10 ms, one window in ten ended 17-25 ms before the joint state that
# completed it, and its decision came that much later (issue 18, docs/measured.md). The
# grid moves back by no more than this in all until the stream restarts: a jittering 40 Hz
# source needs its jitter's range once, while a faster one (60 Hz) would otherwise pull the
# grid back again and again, and its windows would span less than their second.
REPHASE = 0.5
ACT_S = 8.0  # a push may be held 6 s before it lets go (LAB.md §7's acts)
AT_REST = 2.0
PAST = 4.0
TAIL_S = 0.25
FORCE = 3  # the force's channels lead the wrench features (wrench.py's CHANNELS)


def unwrapped(position: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """``position`` (rad) within half a turn of ``previous``, each joint's.

    A joint at ±π (the Gen3's joint 3 at the handover pose) reads −π and +π by turns. The
    grid's samples mix neighbouring raw ones (interpolation, a bin's mean), and −π with +π
    gave 0: the force at the object computed there was a jolt that was nobody's, and a
    ROS 2 arm's hold, its 100 Hz stamps decimated to 20 and 30 ms apart, was read as a bump
    (the emulated hardware profile, 2026-12-22). Every use of a position is periodic or a
    difference (the wrench's kinematics, the yield watch), so a continuous angle serves.
    """
    return previous + np.remainder(position - previous + np.pi, 2 * np.pi) - np.pi


@dataclass
class WindowReady:
    onset_ns: int
    end_ns: int
    window: np.ndarray  # the model's channels × n, baseline (the value at the onset) removed
    complete: bool = True  # False: a prefix, for an early decision
    moved: bool = False  # the arm was not still during it
    torques: np.ndarray | None = None  # 7 × n joint torques, likewise (the wrench model's)
    rule: str | None = None  # decided by this rule, not the network (yielded.py)
    label: str | None = None  # the rule's verdict

    @property
    def effort(self) -> np.ndarray:
        """The joint torques of the window, as ``torque/window`` carries them."""
        return self.window if self.torques is None else self.torques


Features = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass
class RobotStream:
    rule: OnsetRule | AdaptiveRule = DEFAULT_RULE
    rate_hz: float = RATE_HZ
    window: int = WINDOW
    prefixes_from: int | None = None  # also yield prefixes this long and longer
    features: Features | None = None  # (position, effort) → the model's channels
    onset: StreamingOnset | AdaptiveOnset = field(init=False)
    restarts: int = 0
    returns: int = 0  # changes back towards the last act's baseline, not counted as onsets
    continuations: int = 0  # changes while the last act's torque is still on, likewise
    tails: int = 0  # changes that end near the last act's baseline (a let-go's overshoot)
    unstill_samples: int = 0  # grid samples at which no onset was taken: the arm not still
    forgotten: int = 0  # acts forgotten at a new handover
    rephased: int = 0  # grid points moved back to a sample that came early (REPHASE)
    outlasting: int = 0  # windows followed by one from an act that began inside them
    yielded: int = 0  # receiving acts found held once the arm stood still again (yielded.py)

    def __post_init__(self) -> None:
        self.onset = (
            AdaptiveOnset(self.rule, self.rate_hz)
            if isinstance(self.rule, AdaptiveRule)
            else StreamingOnset(self.rule, self.rate_hz)
        )
        self.period_ns = round(1e9 / self.rate_hz)
        self.restart()
        self.restarts = 0

    def restart(self) -> None:
        self.last_stamp: int | None = None
        self.last_effort: np.ndarray | None = None
        self.next_grid: int | None = None
        self.grid_shift_ns = 0  # how far back REPHASE moved the grid since the restart
        # The raw samples since the last grid sample: two or more are averaged (a fast
        # sensor's noise comes down by the root of their count); fewer, interpolated.
        self.bin_sum: np.ndarray | None = None
        self.bin_count = 0
        self.collecting: list[np.ndarray] = []
        self.history: list[np.ndarray] = []  # the model's channels, as onset.recent's samples
        self.collecting_torques: list[np.ndarray] = []
        self.collect_start: int | None = None
        self.act_baseline: np.ndarray | None = None  # the torque before the last act
        self.act_peak: np.ndarray | None = None  # its farthest excursion from that baseline
        # With features (the wrench at the object): the force before the last act, and the
        # force at its peak less that, the sides of which the same-act rule goes by.
        self.act_force_baseline: np.ndarray | None = None
        self.act_force_peak: np.ndarray | None = None
        self.act_end_ns = 0
        self.returned_ns: int | None = None  # the last change back towards that baseline
        self.collect_moved = False
        # The model's channels and the torques before the acts of the last window (the
        # rest, not where a window cut in mid-act starts), for outlast.py.
        self.window_rest: tuple[np.ndarray, np.ndarray] | None = None
        self.window_rest_position: np.ndarray | None = None
        self.outlast = Outlasting(self.window, self.period_ns)
        self.yields = YieldWatcher()
        if isinstance(self.onset, AdaptiveOnset):
            self.onset.forget()
        else:
            self.onset.reset()
        self.restarts += 1

    def forget_act(self) -> None:
        """A new handover: no change from here on is the last act's (its window, if one is
        being collected, goes on)."""
        self.act_baseline = None
        self.act_peak = None
        self.act_force_baseline = None
        self.act_force_peak = None
        self.act_end_ns = 0
        self.returned_ns = None
        self.window_rest = None
        self.outlast.clear()
        self.yields.clear()
        self.forgotten += 1

    def push(
        self,
        stamp_ns: int,
        effort: np.ndarray,
        position: np.ndarray | None = None,
        still: bool = True,
    ) -> list[WindowReady]:
        """Add one sample (stamps strictly increasing); return windows completed by it.

        ``position`` is needed when the stream has ``features``; ``still`` is False while
        the arm moves or settles.
        """
        effort = np.asarray(effort, dtype=float)
        if self.features is not None and position is None:
            raise ValueError("this stream's features need the joint positions")
        if self.last_stamp is not None and stamp_ns - self.last_stamp > MAX_GAP_S * 1e9:
            self.restart()
        if self.features is not None:
            position = np.asarray(position, dtype=float)
            if self.last_effort is not None:
                position = unwrapped(position, self.last_effort[: len(position)])
            effort = np.concatenate([position, effort])
        ready: list[WindowReady] = []
        if self.last_stamp is None:
            self.next_grid = stamp_ns
            self.last_stamp, self.last_effort = stamp_ns, effort
        assert self.next_grid is not None and self.last_effort is not None
        binned = False
        reach = stamp_ns  # the grid points this sample completes lie at or before it
        early = self.next_grid - stamp_ns
        if self.bin_count <= 1 and early > 0:
            if early <= SNAP * self.period_ns:
                reach = self.next_grid
            elif self.grid_shift_ns + early <= REPHASE * self.period_ns:
                self.next_grid = stamp_ns  # still after the last grid point: REPHASE < 1
                self.grid_shift_ns += early
                self.rephased += 1
        while self.next_grid <= reach:
            if reach == self.next_grid:
                self._bin(effort)
                binned = True
            sample: np.ndarray
            if self.bin_sum is not None and self.bin_count >= 2:
                sample = self.bin_sum / self.bin_count
            else:
                span = reach - self.last_stamp
                share = 1.0 if span == 0 else (self.next_grid - self.last_stamp) / span
                sample = np.asarray(self.last_effort + share * (effort - self.last_effort))
            self.bin_sum, self.bin_count = None, 0
            position = None
            if self.features is None:
                detected = channels = sample
            else:
                half = len(sample) // 2
                position, detected = sample[:half], sample[half:]
                channels = self.features(position, detected)
            done = self._grid_sample(self.next_grid, detected, channels, still, position)
            if done is not None:
                ready.append(done)
            self.next_grid += self.period_ns
        if not binned:
            self._bin(effort)
        self.last_stamp, self.last_effort = stamp_ns, effort
        return ready

    def _bin(self, values: np.ndarray) -> None:
        self.bin_sum = values.copy() if self.bin_sum is None else self.bin_sum + values
        self.bin_count += 1

    def _grid_sample(
        self,
        stamp_ns: int,
        detected: np.ndarray,
        channels: np.ndarray,
        still: bool,
        position: np.ndarray | None = None,
    ) -> WindowReady | None:
        """``detected``: the joint torques the onset is found on; ``channels``: the model's;
        ``position``: the joint positions, where the stream has features."""
        if position is not None:
            held = self._watch_yield(stamp_ns, detected, channels, still, position)
            if held is not None:
                return held
        if self.collect_start is None:
            self.history.append(channels)
            del self.history[: -(self.rule.long + 1)]
            if not still:
                # No slope may span the arm's motion, and the motion is not noise to learn.
                self.unstill_samples += 1
                self.onset.reset()
                self.act_baseline = None
                self.outlast.clear()
                return None
            if not self._follow_on(detected, channels):
                if not self.onset.push(detected):
                    return None
                same = self._same_act(stamp_ns)
                if same == "tail":
                    # The span is kept: a change going on past the baseline (a pull after
                    # a push) fires again at the next sample, from near where it turned.
                    return None
                if same:
                    self.onset.reset()
                    self.onset.push(detected)
                    return None
                # The onset was a few samples ago: the window starts there.
                self.outlast.clear()
                self.collecting = self.history[-len(self.onset.recent) :]
                self.collecting_torques = list(self.onset.recent)
                self.collect_start = stamp_ns - (len(self.collecting) - 1) * self.period_ns
                self.collect_moved = False
                ended_ns = stamp_ns - self.act_end_ns
                if self.act_baseline is None or self.window_rest is None or ended_ns > ACT_S * 1e9:
                    # Rest before this act; one that follows another goes back to the
                    # other's (an act cut at a let-go starts in mid-act).
                    self.window_rest = (self.collecting[0], self.onset.recent[0])
                    self.window_rest_position = position
                self.act_baseline = self.onset.recent[0]
                self.act_force_baseline = (
                    self.collecting[0][:FORCE] if self.features is not None else None
                )
        else:
            self.collecting.append(channels)
            self.collecting_torques.append(detected)
            self.collect_moved = self.collect_moved or not still
        assert self.collect_start is not None  # set by the onset or the follow-on above
        values = np.asarray(self.collecting)
        torques = None
        if self.features is not None:
            raw = np.asarray(self.collecting_torques)
            torques = (raw - raw[0]).T.copy()
        if len(values) < self.window:
            if self.prefixes_from is not None and len(values) >= self.prefixes_from:
                prefix = (values - values[0]).T.copy()
                return WindowReady(
                    self.collect_start,
                    stamp_ns,
                    prefix,
                    complete=False,
                    moved=self.collect_moved,
                    torques=torques,
                )
            return None
        start, self.collect_start, self.collecting = self.collect_start, None, []
        self.act_end_ns = stamp_ns
        peak_at = self._peak_index(np.asarray(self.collecting_torques))
        self.act_peak = (
            None if peak_at is None else self.collecting_torques[peak_at] - self.act_baseline
        )
        # Against the act's baseline: the window's start, or for an act that outlasted the
        # last window, the rest before that one (outlast.py).
        self.act_force_peak = (
            values[peak_at, :FORCE] - self.act_force_baseline
            if self.act_force_baseline is not None and peak_at is not None
            else None
        )
        self.history = []
        self.onset.reset()  # the act in progress must not fire again at once
        window = (values - values[0]).T.copy()
        if self.features is not None:
            self.outlast.finished(start, list(values), self.collecting_torques, self.window_rest)
        return WindowReady(start, stamp_ns, window, moved=self.collect_moved, torques=torques)

    def _watch_yield(
        self,
        stamp_ns: int,
        detected: np.ndarray,
        channels: np.ndarray,
        still: bool,
        position: np.ndarray,
    ) -> WindowReady | None:
        """A receiving act held once the arm, having yielded during an act, is still again
        at the pose it left (yielded.py)."""
        if not still:
            recent = self.act_baseline is not None and stamp_ns - self.act_end_ns <= ACT_S * 1e9
            under_way = self.collect_start is not None or recent
            self.yields.unstill(under_way, self.window_rest, self.window_rest_position)
            return None
        collecting = self.collect_start is not None
        found = self.yields.settled(stamp_ns, channels, detected, position, collecting)
        if found is None:
            return None
        self.yielded += 1
        self.onset.reset()
        self.history = []
        self.outlast.clear()
        # Later changes are this act's, against the rest it is held from.
        self.act_end_ns = stamp_ns
        self.act_baseline = found.rest_torques
        self.act_force_baseline = found.rest_force
        self.act_force_peak = found.force_n
        self.act_peak = found.torques[:, -1]
        return WindowReady(
            found.onset_ns,
            stamp_ns,
            found.channels,
            torques=found.torques,
            rule=RULE,
            label=found.label,
        )

    def _follow_on(self, detected: np.ndarray, channels: np.ndarray) -> bool:
        """Whether an act that began inside the last window and outlasts it is found now;
        if so, its window is being collected from where it began (outlast.py)."""
        if self.features is None:
            return False
        found = self.outlast.push(channels, detected)
        if found is None:
            return False
        self.outlasting += 1
        self.collecting, self.collecting_torques = found.channels, found.torques
        self.collect_start = found.onset_ns
        self.collect_moved = False
        self.act_baseline = found.rest_torques
        self.act_force_baseline = found.rest_channels[:FORCE]
        self.onset.reset()
        return True

    def _same_act(self, stamp_ns: int) -> str | None:
        """Whether the change just detected is the last act's: how (``return``,
        ``continuation``, ``tail``), or None for a new act."""
        if self.act_baseline is None or stamp_ns - self.act_end_ns > ACT_S * 1e9:
            return None
        scale = self._scale()
        start = (self.onset.recent[0] - self.act_baseline) / scale
        before = np.linalg.norm(start)
        after = np.linalg.norm((self.onset.recent[-1] - self.act_baseline) / scale)
        act_side = self._on_act_side(start, scale)
        if after < before:
            self.returns += 1
            self.returned_ns = stamp_ns
            return "return"
        if before > AT_REST and act_side:
            self.continuations += 1
            return "continuation"
        returning = self.returned_ns is not None and stamp_ns - self.returned_ns <= TAIL_S * 1e9
        # Near the baseline, or already past it and going on by less than a fresh act's span.
        if returning and (after <= PAST or after - before <= PAST - AT_REST):
            self.tails += 1
            return "tail"
        return None

    def _scale(self) -> np.ndarray:
        """The change one short span flags, per channel: the unit of the same-act rule."""
        return np.asarray(self.onset_short_eps()) * self.rule.short / self.rate_hz

    def _on_act_side(self, start: np.ndarray, scale: np.ndarray) -> bool:
        """Whether the change starts on the last act's side of its baseline: by the force
        at the object where the stream has it (push and pull are opposite there), else by
        the joint torques in same-act units."""
        if self.act_force_peak is not None and self.act_force_baseline is not None:
            force = self.history[-len(self.onset.recent)][:FORCE] - self.act_force_baseline
            return float(force @ self.act_force_peak) > 0
        return self.act_peak is None or float(start @ (self.act_peak / scale)) > 0

    def _peak_index(self, torques: np.ndarray) -> int | None:
        """The window's sample farthest from its baseline, in same-act units."""
        if self.act_baseline is None or len(torques) == 0:
            return None
        excursions = (torques - self.act_baseline) / self._scale()
        return int(np.argmax(np.linalg.norm(excursions, axis=1)))

    def onset_short_eps(self) -> np.ndarray:
        """The short slope's thresholds now (fixed, or the adaptive rule's present ones)."""
        if isinstance(self.onset, AdaptiveOnset):
            return self.onset.short_eps
        return np.asarray(self.onset.rule.short_eps)
