"""Onset detection and windows: one definition for the dataset builder and the live service.

Torques are first resampled to the model's rate (40 Hz, the thesis's), so that the
derivative's noise does not depend on the input rate. The onset is the first sample from which
the mean of the next ``SMOOTH`` derivatives (the slope over 75 ms) exceeds ε on any joint:
the last sample before the change, known live 75 ms later (ε = 5 N·m/s by
default: in the simulated lab the pre-contact noise stays below about 4.2 N·m/s in 95 % of
trials, a hold's contact rises above 5.3 N·m/s in 95 %). The window is the ``WINDOW``
samples from the onset on (1 s at 40 Hz, LAB.md §6); the torque at the onset is its baseline.
"""

from dataclasses import dataclass

import numpy as np

RATE_HZ = 40.0
WINDOW = 40
SMOOTH = 3
EPSILON_NM_S = 5.0


def resample(
    stamps_ns: np.ndarray, effort: np.ndarray, rate_hz: float = RATE_HZ, start_ns: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of ``effort`` (N × 7) onto a ``rate_hz`` grid of stamps."""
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


def onset_index(
    effort: np.ndarray, epsilon: float = EPSILON_NM_S, rate_hz: float = RATE_HZ, start: int = 0
) -> int | None:
    """The first sample (at or after ``start``) where the smoothed derivative exceeds ε."""
    values = np.asarray(effort, dtype=float)
    if len(values) <= SMOOTH:
        return None
    # The mean of SMOOTH derivatives is the slope from sample r to r + SMOOTH. The onset is r,
    # the last sample before the change, so the baseline holds none of it.
    slope = np.abs(values[SMOOTH:] - values[:-SMOOTH]) * rate_hz / SMOOTH
    over = np.nonzero(slope.max(axis=1) > epsilon)[0]
    over = over[over >= start]
    return None if len(over) == 0 else int(over[0])


def window_at(effort: np.ndarray, onset: int, length: int = WINDOW) -> np.ndarray | None:
    """The ``length`` samples from ``onset`` on, baseline removed (7 × length), or None."""
    values = np.asarray(effort, dtype=float)
    if onset < 0 or onset + length > len(values):
        return None
    window = values[onset : onset + length] - values[onset]
    return window.T.copy()


@dataclass
class StreamingOnset:
    """The same rule on a live stream of 40 Hz samples, one robot's."""

    epsilon: float = EPSILON_NM_S
    rate_hz: float = RATE_HZ

    def __post_init__(self) -> None:
        self.recent: list[np.ndarray] = []

    def reset(self) -> None:
        self.recent = []

    def push(self, sample: np.ndarray) -> bool:
        """Add one resampled sample; True when the onset was ``SMOOTH`` samples ago.

        ``recent`` then holds the onset sample and the ones after it.
        """
        self.recent.append(np.asarray(sample, dtype=float))
        del self.recent[: -(SMOOTH + 1)]
        if len(self.recent) <= SMOOTH:
            return False
        slope = np.abs(self.recent[-1] - self.recent[0]) * self.rate_hz / SMOOTH
        return bool(slope.max() > self.epsilon)
