"""The force baseline: the receiver's force at the object from the joint torques (pure).

LAB.md §1: held still, the arm reports τ = g(q) − Jᵀ(q) F, so the force is estimated as
F ≈ −(Jᵀ)⁺ (τ − τ₀), with τ₀ the torques before the receiver acted (the mean over a window
that ends a little before the present, taken only while the arm is untouched: under
``quiet_n``, so neither a slow pull nor a long push becomes its own baseline). The
controller releases when the force toward the receiver (base +x) stays above a threshold
for a minimum time: the wrist force-sensor controllers of the literature that the thesis
compares against, with joint torques standing in for the sensor. :class:`CachedForceMap`
is the same estimate turned into the handover frame, kept while the arm stays put (the
push guard's, services/fusion/push_guard.py).
"""

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from common.flags import setting
from common.gen3 import Gen3Kinematics
from common.vocabulary import HOLDING_GRASPS

TOWARD_RECEIVER = np.array([1.0, 0.0, 0.0])  # base x points from the robot to the receiver
REMAP_RAD = 1e-3  # CachedForceMap maps again once a joint has moved this far


@dataclass(frozen=True)
class ForceConfig:
    threshold_n: float = setting(3.0, "force toward the receiver that releases (N)")
    quiet_n: float = setting(1.0, "below this the arm counts as untouched: the baseline follows")
    # Longer than LAB.md's longest bump (150 ms).
    min_duration_ms: float = setting(200.0, "how long the force must stay above (ms)")
    baseline_ms: float = setting(500.0, "the torque baseline's length (ms)")
    baseline_gap_ms: float = setting(100.0, "the baseline ends this long before the present (ms)")


@dataclass(frozen=True)
class ForceTrigger:
    """The force has stayed above the threshold for the minimum time."""

    onset_ns: int  # the first sample above the threshold
    stamp_ns: int  # the sample that completed the minimum time
    force_n: tuple[float, float, float]  # the estimate at ``stamp_ns`` (base frame)
    toward_n: float  # its component toward the receiver


class QuietBaseline:
    """τ₀: the mean of the quiet samples stamped within [r − gap − length, r − gap], r the
    reference (never going back), kept as a running sum: fusion asks for it at every joint
    state of every robot it serves."""

    def __init__(self, length_ms: float, gap_ms: float) -> None:
        self.gap_ns = round(gap_ms * 1e6)
        self.length_ns = round(length_ms * 1e6)
        self._window: deque[tuple[int, np.ndarray]] = deque()
        self._pending: deque[tuple[int, np.ndarray]] = deque()  # not yet ``gap`` old
        self._sum = np.zeros(0)
        self._slides = 0

    def clear(self) -> None:
        self._window.clear()
        self._pending.clear()
        self._sum = np.zeros(0)

    def add(self, stamp_ns: int, tau: np.ndarray) -> None:
        """A quiet sample (stamps increasing)."""
        self._pending.append((stamp_ns, tau))

    def at(self, reference_ns: int) -> np.ndarray | None:
        """The baseline for ``reference_ns``; None while fewer than two samples make it."""
        end = reference_ns - self.gap_ns
        start = end - self.length_ns
        while self._pending and self._pending[0][0] <= end:
            stamp, tau = self._pending.popleft()
            self._sum = tau.copy() if not self._window else self._sum + tau
            self._window.append((stamp, tau))
        while self._window and self._window[0][0] < start:
            self._sum = self._sum - self._window.popleft()[1]
        self._slides += 1
        if self._window and self._slides % 1000 == 0:  # rounding never accumulates
            self._sum = np.sum([tau for _, tau in self._window], axis=0)
        if len(self._window) < 2:
            return None
        return self._sum / len(self._window)


class ForceMonitor:
    """Feed joint states in stamp order; :meth:`push` returns a trigger once per excursion."""

    def __init__(self, config: ForceConfig, kinematics: dict[str, Gen3Kinematics]) -> None:
        self.config = config
        self.kinematics = kinematics  # by grasp: the bottle sits deeper in a pinch
        self.grasp = next(iter(kinematics))
        self._quiet = QuietBaseline(config.baseline_ms, config.baseline_gap_ms)
        self.active_since: int | None = None  # first sample of the current force, any way
        self.above_since: int | None = None  # first sample above the threshold toward them
        self.fired = False
        self.last_force: np.ndarray | None = None

    @classmethod
    def for_gen3(cls, config: ForceConfig) -> "ForceMonitor":
        return cls(config, {grasp: Gen3Kinematics(grasp=grasp) for grasp in HOLDING_GRASPS})

    def set_grasp(self, grasp: str) -> None:
        if grasp in self.kinematics and grasp != self.grasp:
            self.grasp = grasp
            self.reset()

    def reset(self) -> None:
        """Start afresh (a new handover, a stream gap): the baseline is rebuilt."""
        self._quiet.clear()
        self.active_since = self.above_since = None
        self.fired = False
        self.last_force = None

    def baseline(self, stamp_ns: int) -> np.ndarray | None:
        return self._quiet.at(stamp_ns)

    def push(
        self,
        stamp_ns: int,
        position: "Sequence[float] | np.ndarray",
        effort: "Sequence[float] | np.ndarray",
    ) -> ForceTrigger | None:
        effort = np.asarray(effort, dtype=float)
        # While any force is applied, the baseline stays the one from before it began: a
        # sustained push must not become the reference that its own end looks like a pull to.
        reference = stamp_ns if self.active_since is None else self.active_since
        baseline = self.baseline(reference)
        if baseline is None:
            self._quiet.add(stamp_ns, effort)
            return None
        force = self.kinematics[self.grasp].estimate_force(np.asarray(position), effort, baseline)
        self.last_force = force
        toward = float(force @ TOWARD_RECEIVER)
        if float(np.linalg.norm(force)) < self.config.quiet_n:
            self.active_since = self.above_since = None
            self.fired = False
            self._quiet.add(stamp_ns, effort)
            return None
        if self.active_since is None:
            self.active_since = stamp_ns
        if toward < self.config.threshold_n:
            self.above_since = None
            self.fired = False
            return None
        if self.above_since is None:
            self.above_since = stamp_ns
        held_ms = (stamp_ns - self.above_since) / 1e6
        if self.fired or held_ms < self.config.min_duration_ms:
            return None
        self.fired = True
        estimate = (float(force[0]), float(force[1]), float(force[2]))
        return ForceTrigger(self.above_since, stamp_ns, estimate, toward)


class CachedForceMap:
    """The map from Δτ to the force at the object in the handover frame (−Rᵀ (Jᵀ)⁺), and Rᵀ
    (base axes to the handover frame), kept while no joint has moved by more than
    ``REMAP_RAD``."""

    def __init__(self, kinematics: Gen3Kinematics) -> None:
        self.kinematics = kinematics
        self._q: list[float] | None = None
        self._map = np.zeros((3, 7))
        self._turn = np.eye(3)

    def turn_map(self, position: Sequence[float]) -> np.ndarray:
        """Rᵀ at ``position``: a force in base axes → the handover frame."""
        self.frame_map(position)
        return self._turn

    def frame_map(self, position: Sequence[float]) -> np.ndarray:
        # Per joint state and robot: a plain loop over seven floats beats numpy's overhead.
        values = position if isinstance(position, list) else [float(v) for v in position]
        cached = self._q
        if cached is not None and (
            values == cached
            or all(abs(a - b) <= REMAP_RAD for a, b in zip(values, cached, strict=True))
        ):
            return self._map
        q = np.asarray(values)
        force_map = -np.linalg.pinv(self.kinematics.linear_jacobian(q).T)
        try:
            frame = self.kinematics.handover_rotation(q)
        except ValueError:  # the tool axis is vertical: the base frame stands in
            frame = np.eye(3)
        self._q, self._map, self._turn = list(values), frame.T @ force_map, frame.T
        return self._map
