"""Onset detection and windows: one definition for the dataset builder and the live service.

Torques are first resampled to the model's rate (40 Hz, the thesis's), so that the
derivative's noise does not depend on the input rate. Two slopes are watched on every joint:

- the **short** one, over 3 samples (75 ms), catches a bump, a push or a firm grip within
  75 ms;
- the **long** one, over 16 samples (400 ms), catches a gentle hold or a slow pull, whose
  torque creeps by half a newton-metre without ever changing fast.

Each joint has its own threshold on each slope: the joints' noise differs threefold (the
wrist's is the smallest). The thresholds are ``z`` (1.9) times the 99th percentile of that
slope over quiet trials (the no-action class), so that they follow the sensor at hand:
:func:`calibrate` computes them from a data set, and the rule travels inside the model's
checkpoint, so the live service cuts the windows the network was trained on. The rule
calibrated on the simulated lab's 1000 no-action trials is :data:`DEFAULT_RULE`.

The onset is the last sample before the change. For the short slope that is the span's first
sample. A long span starts up to 400 ms before the change, so its onset is moved forward to
the last sample of the span that is still within a quarter of the span's change from its
start, on the joints that fired. The window is the ``WINDOW`` samples from the onset on (1 s
at 40 Hz, LAB.md §6); the torque at the onset is its baseline.
"""

from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

RATE_HZ = 40.0
WINDOW = 40
SHORT = 3
LONG = 16
Z = 1.9
QUIET_QUANTILE = 99.0
CHANGE_SHARE = 0.25  # a long span's onset: the last sample within this share of its change
MEDIAN_SQUARE = 0.4549  # the median of a squared standard normal: median(x²) / this ≈ E[x²]
WARMUP_CLIP = 3.0  # a warm-up slope counts up to this many of its noise's deviations


@dataclass(frozen=True)
class OnsetRule:
    """Per-joint slope thresholds (N·m/s) over a short and a long span of samples."""

    short_eps: tuple[float, ...]
    long_eps: tuple[float, ...]
    short: int = SHORT
    long: int = LONG

    def __post_init__(self) -> None:
        if len(self.short_eps) != len(self.long_eps):
            raise ValueError("short_eps and long_eps need one threshold per joint each")
        if not 0 < self.short < self.long:
            raise ValueError(f"spans must satisfy 0 < short < long, got {self.short}, {self.long}")
        if min(self.short_eps + self.long_eps) <= 0:
            raise ValueError("onset thresholds must be positive")

    def scaled(self, factor: float) -> "OnsetRule":
        return OnsetRule(
            tuple(factor * e for e in self.short_eps),
            tuple(factor * e for e in self.long_eps),
            self.short,
            self.long,
        )

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "OnsetRule":
        return cls(
            tuple(float(e) for e in data["short_eps"]),
            tuple(float(e) for e in data["long_eps"]),
            int(data.get("short", SHORT)),
            int(data.get("long", LONG)),
        )


def resample(
    stamps_ns: np.ndarray, effort: np.ndarray, rate_hz: float = RATE_HZ, start_ns: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of ``effort`` (N × joints) onto a ``rate_hz`` grid of stamps."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if len(stamps) < 2:
        return stamps.copy(), np.asarray(effort, dtype=float).reshape(len(stamps), -1)
    period = round(1e9 / rate_hz)
    first = stamps[0] if start_ns is None else start_ns
    grid = np.arange(first, stamps[-1] + 1, period, dtype=np.int64)
    values = np.asarray(effort, dtype=float)
    relative = (stamps - stamps[0]).astype(float)
    out = np.column_stack(
        [
            np.interp((grid - stamps[0]).astype(float), relative, values[:, j])
            for j in range(values.shape[1])
        ]
    )
    return grid, out


def _slopes(values: np.ndarray, span: int, rate_hz: float) -> np.ndarray:
    """|slope| from sample r to r + span, per joint: (len − span) × joints."""
    return np.abs(values[span:] - values[:-span]) * rate_hz / span


def calibrate(
    quiet_trials: Iterable[np.ndarray],
    z: float = Z,
    rate_hz: float = RATE_HZ,
    short: int = SHORT,
    long: int = LONG,
) -> OnsetRule:
    """The rule from quiet trials (N × joints each, at ``rate_hz``): z × their slopes' p99."""
    trials = [np.asarray(t, dtype=float) for t in quiet_trials]
    trials = [t for t in trials if len(t) > long]
    if not trials:
        raise ValueError(f"calibration needs quiet trials longer than {long} samples")

    def threshold(span: int) -> tuple[float, ...]:
        slopes = np.concatenate([_slopes(t, span, rate_hz) for t in trials])
        return tuple(float(z * q) for q in np.percentile(slopes, QUIET_QUANTILE, axis=0))

    return OnsetRule(threshold(short), threshold(long), short, long)


# calibrate() on the simulated lab's 1000 no-action trials (handover collect --batch).
DEFAULT_RULE = OnsetRule(
    short_eps=(5.42, 5.43, 4.55, 4.54, 1.82, 1.80, 1.81),
    long_eps=(1.01, 1.03, 0.855, 0.851, 0.340, 0.340, 0.340),
)


def _long_onset(span: np.ndarray, fired: np.ndarray) -> int:
    """The last sample of a long span still near the span's first value, on fired joints."""
    change = np.abs(span - span[0])[:, fired]
    near = np.all(change <= CHANGE_SHARE * change[-1], axis=1)
    return int(np.nonzero(near)[0][-1])


def detect(values: np.ndarray, rule: OnsetRule, rate_hz: float = RATE_HZ) -> tuple[int, int] | None:
    """(onset, detection) for the earliest firing of either slope ending at the last sample.

    ``values`` holds the newest ``rule.long + 1`` samples (or fewer); the detection is the
    index of the sample that completed a span over its threshold, the last one.
    """
    last = len(values) - 1
    short_eps = np.asarray(rule.short_eps)
    if last >= rule.short:
        slope = np.abs(values[last] - values[last - rule.short]) * rate_hz / rule.short
        if np.any(slope > short_eps):
            return last - rule.short, last
    if last >= rule.long:
        start = last - rule.long
        slope = np.abs(values[last] - values[start]) * rate_hz / rule.long
        fired = slope > np.asarray(rule.long_eps)
        if np.any(fired):
            return start + _long_onset(values[start:], fired), last
    return None


def onset_index(
    effort: np.ndarray, rule: OnsetRule = DEFAULT_RULE, rate_hz: float = RATE_HZ, start: int = 0
) -> int | None:
    """The onset of the first change detected at or after sample ``start``, or None."""
    values = np.asarray(effort, dtype=float)
    for last in range(start, len(values)):
        found = detect(values[max(0, last - rule.long) : last + 1], rule, rate_hz)
        if found is not None:
            return found[0] + max(0, last - rule.long)
    return None


def window_at(effort: np.ndarray, onset: int, length: int = WINDOW) -> np.ndarray | None:
    """The ``length`` samples from ``onset`` on, baseline removed (joints × length), or None."""
    values = np.asarray(effort, dtype=float)
    if onset < 0 or onset + length > len(values):
        return None
    window = values[onset : onset + length] - values[onset]
    return window.T.copy()


class StreamingOnset:
    """The same rule on a live stream of samples at ``rate_hz``, one robot's."""

    def __init__(self, rule: OnsetRule = DEFAULT_RULE, rate_hz: float = RATE_HZ) -> None:
        self.rule = rule
        self.rate_hz = rate_hz
        self.recent: list[np.ndarray] = []

    def reset(self) -> None:
        self.recent = []

    def push(self, sample: np.ndarray) -> bool:
        """Add one resampled sample; True when it completes an onset.

        ``recent`` then holds the onset sample and the ones after it, up to this one.
        """
        self.recent.append(np.asarray(sample, dtype=float))
        del self.recent[: -(self.rule.long + 1)]
        found = detect(np.asarray(self.recent), self.rule, self.rate_hz)
        if found is None:
            return False
        del self.recent[: found[0]]
        return True


@dataclass(frozen=True)
class AdaptiveRule:
    """Thresholds that follow a running estimate of each channel's noise.

    Each slope's threshold is ``z`` times its root mean square over the quiet samples seen
    (an exponential average with a memory of ``memory`` samples), and never below the
    ``floor`` for that channel. Samples that fire, and those of an act being windowed, do
    not update the estimate, and each update is clipped at the present threshold, so an act
    cannot raise the bar it is judged by. No onset fires before ``warmup`` quiet samples
    have been seen since the stream (re)started. Until then there is no threshold to clip
    at, so each slope is clipped at three deviations of the noise that the median of the
    squares implies: a knock in the first second (an object settling in the hand, as in the
    first sealed evaluation) would otherwise raise the bar tenfold or more for seconds and hide
    the act, and plain noise keeps the estimate it had.
    """

    short_floor: tuple[float, ...]
    long_floor: tuple[float, ...]
    z: float = 5.0
    memory: int = 160
    warmup: int = 40
    short: int = SHORT
    long: int = LONG
    kind: str = "adaptive"

    def __post_init__(self) -> None:
        if len(self.short_floor) != len(self.long_floor):
            raise ValueError("short_floor and long_floor need one value per channel each")
        if not 0 < self.short < self.long:
            raise ValueError(f"spans must satisfy 0 < short < long, got {self.short}, {self.long}")
        if not (self.z > 0 and self.memory >= 1 and self.warmup >= self.long):
            raise ValueError("adaptive rule: z > 0, memory ≥ 1 and warmup ≥ the long span")
        if min(self.short_floor + self.long_floor) <= 0:
            raise ValueError("onset floors must be positive")

    def scaled(self, factor: float) -> "AdaptiveRule":
        return AdaptiveRule(
            tuple(factor * e for e in self.short_floor),
            tuple(factor * e for e in self.long_floor),
            self.z * factor,
            self.memory,
            self.warmup,
            self.short,
            self.long,
        )

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "AdaptiveRule":
        return cls(
            tuple(float(e) for e in data["short_floor"]),
            tuple(float(e) for e in data["long_floor"]),
            float(data.get("z", 5.0)),
            int(data.get("memory", 160)),
            int(data.get("warmup", 40)),
            int(data.get("short", SHORT)),
            int(data.get("long", LONG)),
        )


def rule_from_dict(data: dict[str, Any]) -> "OnsetRule | AdaptiveRule":
    """Either rule, as a checkpoint stores it."""
    if data.get("kind") == "adaptive":
        return AdaptiveRule.from_dict(data)
    return OnsetRule.from_dict(data)


class AdaptiveOnset:
    """:class:`AdaptiveRule` on a live stream; the interface of :class:`StreamingOnset`."""

    def __init__(self, rule: AdaptiveRule, rate_hz: float = RATE_HZ) -> None:
        self.rule = rule
        self.rate_hz = rate_hz
        self.recent: list[np.ndarray] = []
        self._short_floor = np.asarray(rule.short_floor, dtype=float)
        self._long_floor = np.asarray(rule.long_floor, dtype=float)
        self.forget()

    def forget(self) -> None:
        """Drop the noise estimate as well (a restarted stream may be another sensor)."""
        self.mean_square_short: np.ndarray | None = None
        self.mean_square_long: np.ndarray | None = None
        self.quiet_seen = 0
        self.warmup_short: list[np.ndarray] = []
        self.warmup_long: list[np.ndarray] = []
        self._warmup_pending = False  # slopes of the warm-up not yet in the mean squares
        self.recent = []

    def reset(self) -> None:
        """Start the samples afresh; the noise estimate is kept."""
        self.recent = []

    def thresholds(self) -> tuple[np.ndarray, np.ndarray]:
        rule = self.rule
        short_floor, long_floor = self._short_floor, self._long_floor
        if self._warmup_pending:
            # The warm-up's robust mean squares, computed when they are asked for: each is a
            # median over every slope so far, and computing it at each of the warm-up's
            # samples cost a stream that restarts often (the scale bench's, at each trial)
            # 13 % of a classifier's input thread; the figures are the same.
            self._warmup_pending = False
            if self.warmup_short:
                self.mean_square_short = _robust_mean_square(self.warmup_short)
            if self.warmup_long:
                self.mean_square_long = _robust_mean_square(self.warmup_long)
        if self.mean_square_short is None or self.mean_square_long is None:
            return short_floor, long_floor
        return (
            np.maximum(short_floor, rule.z * np.sqrt(self.mean_square_short)),
            np.maximum(long_floor, rule.z * np.sqrt(self.mean_square_long)),
        )

    @property
    def short_eps(self) -> np.ndarray:
        return self.thresholds()[0]

    def _learn(
        self,
        short: np.ndarray | None,
        long: np.ndarray | None,
        eps: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """``eps``: the thresholds now, if the caller has them (they are the same)."""
        self.quiet_seen += 1
        if self.quiet_seen <= self.rule.warmup:
            if short is not None:
                self.warmup_short.append(short)
                self._warmup_pending = True
            if long is not None:
                self.warmup_long.append(long)
                self._warmup_pending = True
            return
        short_eps, long_eps = self.thresholds() if eps is None else eps
        if self.warmup_short or self.warmup_long:
            self.warmup_short, self.warmup_long = [], []  # done with: free them once
        weight = max(1.0 / self.quiet_seen, 1.0 / self.rule.memory)
        if short is not None:
            value = np.minimum(short, short_eps)
            if self.mean_square_short is None:
                self.mean_square_short = value**2
            self.mean_square_short += weight * (value**2 - self.mean_square_short)
        if long is not None:
            value = np.minimum(long, long_eps)
            if self.mean_square_long is None:
                self.mean_square_long = value**2
            self.mean_square_long += weight * (value**2 - self.mean_square_long)

    def push(self, sample: np.ndarray, learn: bool = True) -> bool:
        """Add one resampled sample; True when it completes an onset (as StreamingOnset)."""
        # Per sample, for every robot a service serves: indexing the list of recent
        # samples, not an array made of it, and the thresholds computed once.
        rule = self.rule
        recent = self.recent
        value = np.asarray(sample, dtype=float)
        recent.append(value)
        if len(recent) > rule.long + 1:
            del recent[: len(recent) - (rule.long + 1)]
        last = len(recent) - 1
        short = (
            np.abs(value - recent[last - rule.short]) * self.rate_hz / rule.short
            if last >= rule.short
            else None
        )
        long = (
            np.abs(value - recent[last - rule.long]) * self.rate_hz / rule.long
            if last >= rule.long
            else None
        )
        eps = None  # the thresholds, needed once the warm-up is over
        if self.quiet_seen >= rule.warmup:
            eps = short_eps, long_eps = self.thresholds()
            if short is not None and (short > short_eps).any():
                del recent[: last - rule.short]
                return True
            if long is not None:
                fired = long > long_eps
                if fired.any():
                    start = last - rule.long
                    onset = _long_onset(np.asarray(recent[start:]), fired)
                    del recent[: start + onset]
                    return True
        if learn:
            self._learn(short, long, eps)
        return False


def _robust_mean_square(slopes: list[np.ndarray]) -> np.ndarray:
    """Per channel, the mean square of the slopes, each square clipped at ``WARMUP_CLIP``²
    times the mean square that the median of the squares implies (a knock is clipped,
    noise is not: a Gaussian's squares pass at 99.7 %)."""
    squares = np.square(np.asarray(slopes))
    robust = np.median(squares, axis=0) / MEDIAN_SQUARE
    return np.asarray(np.minimum(squares, WARMUP_CLIP**2 * robust).mean(axis=0))
