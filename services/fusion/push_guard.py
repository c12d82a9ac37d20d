"""The push guard: no release on an action estimate while the receiver pushes (pure).

The torque classifier sees one act per window, and a window cut in the middle of an act
(a push that goes on after a bump's window, a second push, a push that drifts) is baselined
there and can read as anything, a pull or a hold among them. Whatever a window says, the
force at the object says whether the receiver pushes now: estimated from the joint torques
against their quiet baseline (the force policy's rule, :class:`services.fusion.force.ForceMonitor`,
on the same :class:`~services.fusion.force.QuietBaseline`; LAB.md §1), averaged over
``span_ms`` (tremor is 8–12 Hz), and turned into the handover frame (LAB.md §7: x toward
the receiver, z up). LAB.md §5's push goes back (−x) and/or down at 5–20 N; every receiving
act pulls toward the receiver or supports the object. So a release on an action estimate is
refused while the mean force goes back by more than ``threshold_n``, or goes down by more
than ``threshold_n`` without pulling by as much, or while no estimate exists yet (the
baseline is still being learnt: the first ~0.15 s of a handover).

A receiving estimate must also be **borne out** by the force since the act's onset, taken
against the baseline as it was at that onset (a gentle hold under ``quiet_n`` would
otherwise join the running baseline and vanish from it):

- a pull or pull-up pulls toward the receiver by ``pull_n`` (1 N), or by
  ``pull_after_push_n`` (2 N) where its onset comes within ``PUSHED_BEFORE_NS`` after a
  push held for ``PUSH_HELD_NS`` (a push let go reads as a pull);
- a hold carries ``hold_n`` (0.45 N, between a touch and §5's gentlest hold) over
  ``hold_span_ms`` (250 ms, so that §5's tremor mostly averages out), is weighed only once
  that much of it is in ("not held yet"), goes back by no more than ``hold_back_n`` inside
  §5's push cone (within 30° of level) and down by no more than ``hold_down_n``;
- a hold that its onset's baseline refuses as too weak, where a strong force (a bump or a
  push) came within ``STRONG_BEFORE_NS`` before the onset, is weighed again against the
  baseline of ``hold_lookback_ms`` before the onset: after a bump the onset can come late,
  when the running baseline already carries the hold;
- :meth:`PushGuard.pulled` names a no-action window that pulls (fusion's
  ``--pull-by-force-n``), by the same pull checks; :meth:`PushGuard.held` one that holds
  (``--hold-by-force``), by the hold checks, and fusion takes it for a hold only where no
  push was held near its onset (:meth:`PushGuard.pushed_near`).

These checks apply only once the handover's joint torques have changed at all: a client
that plays the arm with constant torques (PROTOCOL.md asks no more of a client that is not
a real arm) bears nothing out, and must not be refused for it.

**A wrist F/T sensor** (``source="wrench"``, fusion's ``--push-guard-source wrench``): the
same rules on the force that the sensor measures (``handover/{robot}/wrench``, ``Wrench/1``:
base axes, the weight of hand and object taken off), turned into the handover frame at the
arm's pose. The joint states then give only the pose, and a guard whose wrench stops coming
refuses ("missing").

The estimate needs the arm's kinematics (the Gen3's, common/gen3.py); the force map
(−(Jᵀ)⁺, turned into the handover frame) is computed again only when a joint moves by more
than ``REMAP_RAD``, so a still arm costs a 3 × 7 product per sample.

Why each threshold has its value, and the sealed rounds whose false releases or misses led
to each rule, is told in docs/fusion.md (the push guard and the bullets after it); what a
wrist sensor changed in the simulated lab (little: sealed round 10) in the README's wrench
entry.
"""

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from common.gen3 import Gen3Kinematics
from common.vocabulary import HOLDING_GRASPS
from services.fusion.force import CachedForceMap, ForceConfig, QuietBaseline

# A force under way ends only once it has stayed under ``quiet_n`` this long. LAB.md §5's
# tremor (8-12 Hz, up to 1 N) takes a gentle hold under it for a sample or two (a half
# period is at most 62 ms); ended there, the baseline's reference moved to the present,
# whose span held no quiet sample, and the hold's own samples became the new baseline: its
# force vanished, and its full window was refused as "missing" (sealed round 10's sq22
# hold, kept in both replays of it).
QUIET_END_NS = 100_000_000
# LAB.md §5's push: −x and/or down, ±30°. A force back that rises by at most this share of
# it lies in the push's cone; a hold tilted back further up than that is still a hold
# (sealed round 13 refused two, going back by 1.2 N while carrying 1 N up, when the rule
# asked only that a hold lift more than it went back).
PUSH_RISE = math.tan(math.radians(30))
PULLS = frozenset({"pull", "pull-up"})
TOWARD = 0.5  # cos 60°: a pull-up rises up to 60° (LAB.md §5)...
DOWN = 0.5  # sin 30°: ...and a pull dips 30° at most
# A push let go can read as a pull, its force since the onset still short of the baseline's
# (sealed round 15's bump then push: 1.01 N). Held this long, a force is a push, not a
# bump (30–150 ms, LAB.md §5); a pull whose onset comes within PUSHED_BEFORE_NS of one must
# pull by ``pull_after_push_n``.
PUSH_HELD_NS = 200_000_000
PUSHED_BEFORE_NS = 500_000_000
# A hold whose onset comes this soon after a strong force is weighed against the baseline of
# ``hold_lookback_ms`` before its onset too (a bump rings and settles for up to a second, and
# a hold after it begins 0.6–1.5 s after it ends; within SNAPSHOTS_NS, the baselines kept).
STRONG_BEFORE_NS = 3_000_000_000
SNAPSHOT_NS = 100_000_000  # the baseline is kept this often, to be had as of an act's onset
SNAPSHOTS_NS = 3_000_000_000  # for this long (an estimate comes within 1 s of its onset)


SOURCES = ("torques", "wrench")


def _push_direction(x: float, z: float, threshold_n: float) -> str | None:
    """ "back" or "down" where a force (handover frame) is a push by the push rule: back by
    more than ``threshold_n``, or down by more without pulling by as much; else None."""
    if -x > threshold_n:
        return "back"
    if -z > threshold_n and x < threshold_n:
        return "down"
    return None


class PushGuard:
    """Feed joint states (and, with ``source="wrench"``, the wrist sensor's wrenches) in
    stamp order; :meth:`problem` says why a release must wait."""

    def __init__(
        self,
        threshold_n: float,
        span_ms: float,
        force: ForceConfig,
        maps: dict[str, CachedForceMap],
        pull_n: float = 0.0,
        hold_n: float = 0.0,
        hold_span_ms: float = 250.0,
        source: str = "torques",
        hold_back_n: float = 0.0,
        pull_after_push_n: float = 0.0,
        hold_down_n: float = 0.0,
        hold_lookback_ms: float = 0.0,
    ) -> None:
        if source not in SOURCES:
            raise ValueError(f"the push guard's source {source!r} must be one of {SOURCES}")
        if threshold_n <= 0 or span_ms <= 0 or hold_span_ms <= 0:
            raise ValueError("the push guard's threshold and spans must be positive")
        if min(pull_n, hold_n, hold_back_n, pull_after_push_n, hold_down_n, hold_lookback_ms) < 0:
            raise ValueError(
                "the push guard's pull_n, hold_n, hold_back_n, pull_after_push_n, "
                "hold_down_n and hold_lookback_ms must be ≥ 0"
            )
        self.source = source
        self.threshold_n = threshold_n
        self.pull_n = pull_n
        self.hold_n = hold_n
        self.hold_back_n = hold_back_n
        self.pull_after_push_n = pull_after_push_n
        self.hold_down_n = hold_down_n
        self.hold_lookback_ns = round(hold_lookback_ms * 1e6)
        self.threshold_n2 = threshold_n**2
        self.span_ns = round(span_ms * 1e6)
        self.hold_span_ns = round(hold_span_ms * 1e6)
        self._kept_ns = max(self.span_ns, self.hold_span_ns)  # how far back ``recent`` goes
        self.maps = maps
        self.grasp = next(iter(maps))
        # ForceMonitor's rule, without its trigger: a sample under ``quiet_n`` is the arm
        # untouched and joins the baseline; while a force is on, the baseline is the one
        # from before it began, and it is on until it has been quiet for QUIET_END_NS
        # (ForceMonitor ends it at the first quiet sample).
        self.quiet_n2 = force.quiet_n**2
        self.baseline = QuietBaseline(force.baseline_ms, force.baseline_gap_ms)
        self.active_since: int | None = None
        self.quiet_since: int | None = None  # a force under way went quiet here
        # stamp, force, the input (τ, or the sensor's force in base axes)
        self.recent: deque[tuple[int, np.ndarray, np.ndarray]] = deque()
        self.snapshots: deque[tuple[int, np.ndarray]] = deque()  # stamp, baseline then
        self.live = False  # the input changed since the handover began
        self.pushed_at: int | None = None  # the last sample of a push held PUSH_HELD_NS
        self.strong_at: int | None = None  # the last sample of threshold_n or more, any way
        self._push_from: int | None = None  # the force has been a push since
        self._last_input: Sequence[float] | None = None
        self._last_position: Sequence[float] | None = None
        self._last_map = np.zeros((3, 7 if source == "torques" else 3))

    @classmethod
    def for_gen3(
        cls,
        threshold_n: float,
        span_ms: float,
        force: ForceConfig,
        pull_n: float = 0.0,
        hold_n: float = 0.0,
        hold_span_ms: float = 250.0,
        source: str = "torques",
        hold_back_n: float = 0.0,
        pull_after_push_n: float = 0.0,
        hold_down_n: float = 0.0,
        hold_lookback_ms: float = 0.0,
    ) -> "PushGuard":
        maps = {str(g): CachedForceMap(Gen3Kinematics(grasp=g)) for g in HOLDING_GRASPS}
        return cls(
            threshold_n,
            span_ms,
            force,
            maps,
            pull_n,
            hold_n,
            hold_span_ms,
            source,
            hold_back_n,
            pull_after_push_n,
            hold_down_n,
            hold_lookback_ms,
        )

    def set_grasp(self, grasp: str) -> None:
        if grasp in self.maps and grasp != self.grasp:
            self.grasp = grasp
            self.reset()

    def reset(self) -> None:
        self.baseline.clear()
        self.active_since = self.quiet_since = None
        self.recent.clear()
        self.snapshots.clear()
        self.live = False
        self.pushed_at = self._push_from = self.strong_at = None
        self._last_input = None

    def push(self, stamp_ns: int, position: Sequence[float], effort: Sequence[float]) -> None:
        """A joint state: the pose, and (source torques) the force from its torques."""
        self._last_position = position
        if self.source == "torques":
            self._add(stamp_ns, effort, self.maps[self.grasp].frame_map(position))

    def push_wrench(self, stamp_ns: int, force: Sequence[float]) -> None:
        """A wrist sensor's force at the object, base axes (source wrench; else ignored).
        Before any joint state there is no pose to turn it by, and it waits for one."""
        if self.source == "wrench" and self._last_position is not None:
            self._add(stamp_ns, force, self.maps[self.grasp].turn_map(self._last_position))

    def _add(self, stamp_ns: int, values: Sequence[float], force_map: np.ndarray) -> None:
        # Per sample and robot: as few numpy calls as the rule allows.
        self._last_map = force_map
        if not self.live:
            last = self._last_input
            self.live = last is not None and list(values) != list(last)
            self._last_input = values
        tau = np.asarray(values, dtype=float)
        reference = stamp_ns if self.active_since is None else self.active_since
        baseline = self.baseline.at(reference)
        if baseline is None:
            self.baseline.add(stamp_ns, tau)
            return
        if not self.snapshots or stamp_ns - self.snapshots[-1][0] >= SNAPSHOT_NS:
            self.snapshots.append((stamp_ns, baseline))
            while stamp_ns - self.snapshots[0][0] > SNAPSHOTS_NS:
                self.snapshots.popleft()
        force = force_map @ (tau - baseline)
        x, y, z = force.tolist()
        if _push_direction(x, z, self.threshold_n) is not None:
            if self._push_from is None:
                self._push_from = stamp_ns
            elif stamp_ns - self._push_from >= PUSH_HELD_NS:
                self.pushed_at = stamp_ns
        else:
            self._push_from = None
        magnitude2 = x * x + y * y + z * z
        if magnitude2 >= self.threshold_n2:
            self.strong_at = stamp_ns
        if magnitude2 < self.quiet_n2:
            self.baseline.add(stamp_ns, tau)
            if self.active_since is not None:
                if self.quiet_since is None:
                    self.quiet_since = stamp_ns
                if stamp_ns - self.quiet_since >= QUIET_END_NS:
                    self.active_since = self.quiet_since = None
        else:
            self.quiet_since = None
            if self.active_since is None:
                self.active_since = stamp_ns
        self.recent.append((stamp_ns, force, tau))
        while self.recent[0][0] < stamp_ns - self._kept_ns:
            self.recent.popleft()

    def mean_force(self, now_ns: int) -> np.ndarray | None:
        """The mean force over the span that ends at ``now_ns`` (handover frame, N)."""
        forces = [f for t, f, _ in self.recent if now_ns - self.span_ns <= t <= now_ns]
        return np.mean(forces, axis=0) if forces else None

    def force_since(
        self, now_ns: int, onset_ns: int, span_ns: int | None = None
    ) -> np.ndarray | None:
        """The mean force over ``span_ns`` (``span_ms``'s, unless given) that ends at
        ``now_ns``, against the baseline as it was at ``onset_ns`` (the last one kept before
        it; the oldest kept, if none is)."""
        start = now_ns - (self.span_ns if span_ns is None else span_ns)
        taus = [tau for t, _, tau in self.recent if start <= t <= now_ns]
        if not taus or not self.snapshots:
            return None
        baseline = self.snapshots[0][1]
        for stamp, kept in self.snapshots:
            if stamp > onset_ns:
                break
            baseline = kept
        return self._last_map @ (np.mean(taus, axis=0) - baseline)

    def problem(
        self, now_ns: int, label: str | None = None, onset_ns: int | None = None
    ) -> str | None:
        """Why a release on an estimate of ``label`` (its act's onset ``onset_ns``) must wait
        now, or None."""
        return self.verdict(now_ns, label, onset_ns)[0]

    def bearing(self, now_ns: int, label: str | None, onset_ns: int | None) -> str | None:
        """What bore a receiving estimate out, for its decision's reason (None: no check)."""
        return self.verdict(now_ns, label, onset_ns)[1]

    def verdict(
        self, now_ns: int, label: str | None = None, onset_ns: int | None = None
    ) -> tuple[str | None, str | None]:
        """:meth:`problem` and, where there is none, :meth:`bearing`: the force is taken once."""
        force = self.mean_force(now_ns)
        if force is None:
            if self.source == "wrench":
                return (
                    f"missing: no force at the object from the wrist sensor in the last "
                    f"{self.span_ns / 1e6:g} ms (or its baseline is being learnt)",
                    None,
                )
            return (
                "missing: no estimate of the force at the object yet "
                "(its baseline is being learnt)",
                None,
            )
        pushed_to = _push_direction(float(force[0]), float(force[2]), self.threshold_n)
        if pushed_to is not None:
            shown = f"({force[0]:+.1f}, {force[1]:+.1f}, {force[2]:+.1f}) N"
            return (
                f"pushed: the force at the object {shown} goes {pushed_to} by more than "
                f"{self.threshold_n:g} N",
                None,
            )
        borne = self._borne(now_ns, label, onset_ns)
        if borne is None:
            return None, None
        if label == "hold" and onset_ns is not None and now_ns - onset_ns < self.hold_span_ns:
            return (
                f"not held yet: a hold is weighed over {self.hold_span_ns / 1e6:g} ms of its "
                f"force, and this one began {(now_ns - onset_ns) / 1e6:.0f} ms ago"
            ), None
        since = _since(borne)
        if label in PULLS:
            needed, after = self.pull_n, ""
            if (
                self.pull_after_push_n > needed
                and onset_ns is not None
                and (when := self.pushed_near(onset_ns)) is not None
            ):
                needed = self.pull_after_push_n
                after = (
                    f" out of a push does (the receiver pushed until {when} its onset, and a "
                    "push let go reads as a pull)"
                )
            if float(borne[0]) < needed:
                return (
                    f"not pulled: the force at the object {since} pulls by less than "
                    f"{needed:g} N, which a {label}{after or ' does'}"
                ), None
        if label == "hold" and (not_held := self._not_held(borne, since)) is not None:
            if onset_ns is None or float(np.linalg.norm(borne)) >= self.hold_n:
                return not_held, None  # astray, not too weak: no second baseline for it
            return self._held_before(now_ns, onset_ns, not_held)
        return None, f"borne out: the force at the object {since}"

    def _not_held(self, borne: np.ndarray, since: str) -> str | None:
        """Why ``borne`` (a hold's force, handover frame) is not a hold's, or None."""
        if float(np.linalg.norm(borne)) < self.hold_n:
            return (
                f"not held: the force at the object {since} is under {self.hold_n:g} N, "
                "less than a hold carries"
            )
        back_borne, up_borne = -float(borne[0]), float(borne[2])
        limit = self.hold_back_n
        if limit > 0 and back_borne > limit and up_borne <= back_borne * PUSH_RISE:
            return (
                f"not held: the force at the object {since} goes back by more than "
                f"{limit:g} N, within 30° of level: a push's direction, not a hold's"
            )
        if self.hold_down_n > 0 and -up_borne > self.hold_down_n:
            return (
                f"not held: the force at the object {since} goes down by more than "
                f"{self.hold_down_n:g} N: a hold supports the object"
            )
        return None

    def _held_before(
        self, now_ns: int, onset_ns: int, not_held: str
    ) -> tuple[str | None, str | None]:
        """A hold refused on its onset's baseline, weighed again on the baseline of
        ``hold_lookback_ns`` before its onset where a strong force came within
        STRONG_BEFORE_NS before that onset (see the module's docstring)."""
        strong = self.strong_at
        if self.hold_lookback_ns <= 0 or strong is None:
            return not_held, None
        if not onset_ns - STRONG_BEFORE_NS <= strong <= onset_ns:
            return not_held, None
        earlier = self.force_since(now_ns, onset_ns - self.hold_lookback_ns, self.hold_span_ns)
        if earlier is None:
            return not_held, None
        lookback_ms = self.hold_lookback_ns / 1e6
        since = _since(earlier, f"against the baseline of {lookback_ms:g} ms before the onset")
        if (again := self._not_held(earlier, since)) is not None:
            return f"{not_held}; {again.removeprefix('not held: ')}", None
        gap_ms = (onset_ns - strong) / 1e6
        on_onset = not_held.removeprefix("not held: the force at the object ")
        return None, (
            f"borne out: the force at the object {since} (the onset came {gap_ms:.0f} ms "
            f"after a force of {self.threshold_n:g} N or more; on its own baseline, {on_onset})"
        )

    def pushed_near(self, onset_ns: int) -> str | None:
        """When the receiver last held a push (``PUSH_HELD_NS`` or more of one), where that
        was after ``onset_ns`` or up to ``PUSHED_BEFORE_NS`` before it ("120 ms before",
        "675 ms after"); else None. A push let go reads as a pull, and a push held on past
        a window's onset makes that window the push's."""
        pushed = self.pushed_at
        if pushed is None or pushed < onset_ns - PUSHED_BEFORE_NS:
            return None
        gap_ms = (onset_ns - pushed) / 1e6
        return f"{gap_ms:.0f} ms before" if gap_ms > 0 else f"{-gap_ms:.0f} ms after"

    def held(self, now_ns: int, onset_ns: int) -> str | None:
        """What bears a hold out since ``onset_ns``, where every hold check of
        :meth:`verdict` passes on an arm whose torques have changed; else None (no bearing
        comes where the check is off or the arm not live)."""
        problem, bearing = self.verdict(now_ns, "hold", onset_ns)
        return bearing if problem is None else None

    def pulled(self, now_ns: int, onset_ns: int, min_n: float) -> tuple[str, str] | None:
        """What a window read as no-action is on its force alone: ``(label, bearing)``, a
        pull (``pull-up`` if it goes more up than toward the receiver) where the force since
        ``onset_ns`` pulls by ``min_n`` or more, within 60° of toward the receiver and no more
        than 30° below level (LAB.md §5), and every pull check of :meth:`verdict` passes;
        else None (as where the arm is not live)."""
        if min_n <= 0:
            return None
        borne = self._borne(now_ns, "pull", onset_ns)
        if borne is None:
            return None
        toward, size = float(borne[0]), float(np.linalg.norm(borne))
        if toward < min_n or toward < TOWARD * size or -float(borne[2]) > DOWN * size:
            return None
        label = "pull-up" if float(borne[2]) > toward else "pull"
        problem, bearing = self.verdict(now_ns, label, onset_ns)
        return None if problem is not None or bearing is None else (label, bearing)

    def _borne(self, now_ns: int, label: str | None, onset_ns: int | None) -> np.ndarray | None:
        """The force since the onset that a ``label`` estimate is checked against, or None
        where no check applies (not a receiving label, the check off, the arm not live)."""
        if not self.live or onset_ns is None:
            return None
        if label in PULLS and self.pull_n > 0:
            return self.force_since(now_ns, onset_ns)
        if label == "hold" and self.hold_n > 0:
            return self.force_since(now_ns, onset_ns, self.hold_span_ns)
        return None


def _since(force: np.ndarray, reference: str = "since the onset") -> str:
    return f"({force[0]:+.2f}, {force[1]:+.2f}, {force[2]:+.2f}) N {reference}"
