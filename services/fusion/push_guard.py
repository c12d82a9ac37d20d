"""The push guard: no release on an action estimate while the receiver pushes (pure).

The torque classifier sees one act per window, and a window cut in the middle of an act
(a push that goes on after a bump's window, a second push, a push that drifts) is baselined
there and can read as anything, a pull or a hold among them. The adversarial scenarios
(sim/scenarios.py) found it so: a bump followed by a push, and a push let go and pushed
again, were released as pull-ups and holds. Whatever a window says, the force at the object
says whether the receiver pushes now: estimated from the joint torques against their quiet
baseline (the force policy's rule, :class:`services.fusion.force.ForceMonitor`, on the same
:class:`~services.fusion.force.QuietBaseline`; LAB.md §1), averaged over
``span_ms`` (tremor is 8–12 Hz), and turned into the handover frame (LAB.md §7: x toward
the receiver, z up). LAB.md §5's push goes back (−x) and/or down at 5–20 N; every
receiving act pulls toward the receiver (+x, a pull ±30° in elevation: at least 4.3 N of
it at 5 N) or supports the object (a hold: up to 3 N, mostly up). So a release on an
action estimate is refused while the mean force goes back by more than ``threshold_n``, or
goes down by more than ``threshold_n`` without pulling by as much, or while no estimate
exists yet (the baseline is still being learnt: the first ~0.15 s of a handover).

The estimate needs the arm's kinematics (the Gen3's, common/gen3.py); the force map
(−(Jᵀ)⁺, turned into the handover frame) is computed again only when a joint moves by more
than ``REMAP_RAD``, so a still arm costs a 3 × 7 product per sample: about 7 µs a joint
state on this machine, against 15 µs for the rest of the state machine.
"""

from collections import deque
from collections.abc import Sequence

import numpy as np

from common.gen3 import Gen3Kinematics
from common.vocabulary import HOLDING_GRASPS
from services.fusion.force import ForceConfig, QuietBaseline

REMAP_RAD = 1e-3
PULLS = frozenset({"pull", "pull-up"})


class CachedForceMap:
    """The map from Δτ to the force at the object in the handover frame (−Rᵀ (Jᵀ)⁺), kept
    while no joint has moved by more than ``REMAP_RAD``."""

    def __init__(self, kinematics: Gen3Kinematics) -> None:
        self.kinematics = kinematics
        self._q: list[float] | None = None
        self._map = np.zeros((3, 7))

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
        self._q, self._map = list(values), frame.T @ force_map
        return self._map


class PushGuard:
    """Feed joint states in stamp order; :meth:`problem` says why a release must wait."""

    def __init__(
        self,
        threshold_n: float,
        span_ms: float,
        force: ForceConfig,
        maps: dict[str, CachedForceMap],
        pull_n: float = 0.0,
    ) -> None:
        if threshold_n <= 0 or span_ms <= 0 or pull_n < 0:
            raise ValueError("the push guard's threshold and span must be positive, pull_n ≥ 0")
        self.threshold_n = threshold_n
        self.pull_n = pull_n
        self.span_ns = round(span_ms * 1e6)
        self.maps = maps
        self.grasp = next(iter(maps))
        # ForceMonitor's rule, without its trigger: a sample under ``quiet_n`` is the arm
        # untouched and joins the baseline; while a force is on, the baseline is the one
        # from before it began.
        self.quiet_n2 = force.quiet_n**2
        self.baseline = QuietBaseline(force.baseline_ms, force.baseline_gap_ms)
        self.active_since: int | None = None
        self.recent: deque[tuple[int, np.ndarray]] = deque()

    @classmethod
    def for_gen3(
        cls, threshold_n: float, span_ms: float, force: ForceConfig, pull_n: float = 0.0
    ) -> "PushGuard":
        maps = {str(g): CachedForceMap(Gen3Kinematics(grasp=g)) for g in HOLDING_GRASPS}
        return cls(threshold_n, span_ms, force, maps, pull_n)

    def set_grasp(self, grasp: str) -> None:
        if grasp in self.maps and grasp != self.grasp:
            self.grasp = grasp
            self.reset()

    def reset(self) -> None:
        self.baseline.clear()
        self.active_since = None
        self.recent.clear()

    def push(self, stamp_ns: int, position: Sequence[float], effort: Sequence[float]) -> None:
        # Per joint state and robot: as few numpy calls as the rule allows.
        force_map = self.maps[self.grasp].frame_map(position)
        tau = np.asarray(effort, dtype=float)
        reference = stamp_ns if self.active_since is None else self.active_since
        baseline = self.baseline.at(reference)
        if baseline is None:
            self.baseline.add(stamp_ns, tau)
            return
        force = force_map @ (tau - baseline)
        x, y, z = force.tolist()
        if x * x + y * y + z * z < self.quiet_n2:
            self.active_since = None
            self.baseline.add(stamp_ns, tau)
        elif self.active_since is None:
            self.active_since = stamp_ns
        self.recent.append((stamp_ns, force))
        while self.recent[0][0] < stamp_ns - self.span_ns:
            self.recent.popleft()

    def mean_force(self, now_ns: int) -> np.ndarray | None:
        """The mean force over the span that ends at ``now_ns`` (handover frame, N)."""
        forces = [f for t, f in self.recent if now_ns - self.span_ns <= t <= now_ns]
        return np.mean(forces, axis=0) if forces else None

    def problem(self, now_ns: int, label: str | None = None) -> str | None:
        """Why a release on an estimate of ``label`` must wait now, or None."""
        force = self.mean_force(now_ns)
        if force is None:
            return (
                "missing: no estimate of the force at the object yet (its baseline is being learnt)"
            )
        back, down, threshold = -float(force[0]), -float(force[2]), self.threshold_n
        shown = f"({force[0]:+.1f}, {force[1]:+.1f}, {force[2]:+.1f}) N"
        if back > threshold:
            return f"pushed: the force at the object {shown} goes back by more than {threshold:g} N"
        if down > threshold and -back < threshold:
            return f"pushed: the force at the object {shown} goes down by more than {threshold:g} N"
        if self.pull_n > 0 and label in PULLS and float(force[0]) < self.pull_n:
            return (
                f"not pulled: the force at the object {shown} pulls by less than "
                f"{self.pull_n:g} N, which a {label} does"
            )
        return None
