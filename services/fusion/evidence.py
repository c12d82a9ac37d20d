"""What a decision rests on: its trigger, each modality's evidence, the decision (pure).

A *modality* is one kind of evidence fusion can weigh (an action estimate, a force
excursion, fingertips frames). Each has one function here that turns what a decision has
at hand (:class:`Weighing`) into an :class:`Evidence` record: the stream it stands for,
the stamp it rests on, its verdict (release or not), the finding the reason states, and
any problems with it (missing, contradictory). The state machine only combines records;
which modalities a policy weighs is its row in :mod:`services.fusion.policies`.
"""

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any

import msgspec

from common import schemas
from common.vocabulary import RECEIVE_ACTIONS
from services.fusion.config import FusionConfig
from services.fusion.force import ForceTrigger


class TriggerKind(StrEnum):
    """What set a decision off (``ReleaseDecision.trigger``)."""

    ACTION = "action"  # an action estimate
    FORCE = "force"  # a force excursion
    VISION = "vision"  # a run of grasped frames
    INPUT = "input"  # a refused input, while the robot acts on the object


# Triggers stamped on the robot's own clock: their stamp may stand in for "now".
ROBOT_CLOCK_TRIGGERS = frozenset({TriggerKind.ACTION, TriggerKind.FORCE})


class FrameSeen(msgspec.Struct, frozen=True, gc=False):
    """What fusion keeps of a fingertips frame: its stamp, its verdict, its fingertips.

    Frames wait in the synchroniser for a trigger to pair with, up to ``queue_size`` of them
    a robot (64: about 2 s of a 30 Hz camera), so a fusion of 200 robots keeps thousands.
    Kept whole, each frame is a Struct and 2 + 2n lists (its boxes and points), which
    Python's cycle collector walks at every collection while they live: at 200 robots a
    collection of its middle generation took 10 ms (p50, 46 in 45 s), a pause in which no
    sample is taken (docs/measured.md, "the cycle collector"). This record holds scalars
    only and is never tracked (``gc=False``: it refers to nothing a cycle could run through).
    """

    stamp_ns: int
    grasped: bool
    tips: int  # fingertips found (boxes)

    @classmethod
    def of(cls, frame: schemas.FingertipDetections) -> "FrameSeen":
        return cls(frame.stamp_ns, frame.grasped, len(frame.boxes))


@dataclass
class Trigger:
    """What set a decision off: an action estimate, a force excursion, a grasp seen."""

    kind: TriggerKind
    stamp_ns: int
    onset_ns: int
    action: schemas.ActionEstimate | None = None
    force: ForceTrigger | None = None
    frames: list[FrameSeen] = field(default_factory=list)
    # A kept bump's window read again: what bore out the hold after it (after_bump.py).
    held_after: str | None = None


@dataclass(frozen=True)
class Weighing:
    """What a decision has at hand when it weighs each modality."""

    trigger: Trigger
    frame: FrameSeen | None  # the frame paired with the trigger, if any
    unpaired: bool  # the trigger waited for its frame in vain
    last_frame: FrameSeen | None  # the newest frame received
    config: FusionConfig


@dataclass(frozen=True)
class Evidence:
    """One modality's part in a decision."""

    stream: str  # its name in ``evidence_stamps`` and ``ages_ms``
    stamp_ns: int | None  # None: missing
    verdict: bool | None  # True: it says release; None: nothing to weigh
    finding: str | None = None  # what the reason says it found
    problems: tuple[str, ...] = ()  # each blocks the release
    more_stamps: Mapping[str, int] = field(default_factory=dict)  # a run's first frame
    fields: Mapping[str, Any] = field(default_factory=dict)  # the Decision fields it sets

    def stamps(self) -> dict[str, int]:
        own = {} if self.stamp_ns is None else {self.stream: self.stamp_ns}
        return own | dict(self.more_stamps)


# A modality's weighing: None when the decision has nothing of it (no action in a trigger).
Weigh = Callable[[Weighing], Evidence | None]


@dataclass
class Decision:
    release: bool
    reason: str
    trigger: str
    onset_ns: int
    stamp_ns: int  # the robot's clock when decided
    latency_ms: float  # onset → decision, robot clock
    action: str | None = None
    grasped: bool | None = None
    evidence_stamps: dict[str, int] = field(default_factory=dict)
    ages_ms: dict[str, float] = field(default_factory=dict)
    force_n: list[float] | None = None
    handover: int = 0
    state: str = "holding"

    def fields(self) -> dict[str, Any]:
        """The ``ReleaseDecision`` payload fields (without robot and seq)."""
        return {
            "stamp_ns": self.stamp_ns,
            "release": self.release,
            "reason": self.reason,
            "action": self.action,
            "grasped": self.grasped,
            "evidence_stamps": self.evidence_stamps,
            "onset_ns": self.onset_ns,
            "latency_ms": round(self.latency_ms, 3),
            "trigger": str(self.trigger),
            "ages_ms": self.ages_ms,
            "force_n": self.force_n,
            "handover": self.handover,
            "state": str(self.state),
        }


def ms(ns: int) -> float:
    return round(ns / 1e6, 1)


def read_by_force(
    record: Evidence, action: schemas.ActionEstimate, label: str, bearing: str
) -> Evidence:
    """A full window read as no-action whose force since its onset is a ``label``'s (a hold,
    a pull or a pull-up), by every check the push guard makes of one (``bearing`` says
    what bore it out): a ``label``.

    The network reads LAB.md §5's gentlest holds (0.5 N) as no-action: of the sealed
    rounds' missed receiving acts, most. A pull that begins while a bump still rings can
    read so too. The force at the object tells them from no act at all, and the release
    still needs the grasp seen and the arm still."""
    p = action.probs.get(action.label, 0.0)
    finding = (
        f"action {action.label} (p={p:.2f}, full window, {action.model}) read as a {label} "
        f"by the force: {bearing.removeprefix('borne out: ')}"
    )
    # The decision's action is what it released on (LAB.md §6 releases on a receiving
    # act); the reason keeps the classifier's label.
    return replace(record, verdict=True, finding=finding, fields={"action": label})


def read_as_hold_after(
    record: Evidence, action: schemas.ActionEstimate, bearing: str, now_ns: int
) -> Evidence:
    """A kept full window read as a bump (or no-action), taken for the hold that followed it
    (services/fusion/after_bump.py; ``bearing`` says what bore the hold out). The evidence is
    the force now, so it is stamped now; the reason says when the window ended."""
    p = action.probs.get(action.label, 0.0)
    finding = (
        f"action {action.label} (p={p:.2f}, full window, {action.model}, ended "
        f"{ms(now_ns - action.window_end_ns):g} ms ago) followed by a hold, read by the force: "
        f"{bearing.removeprefix('borne out: ')}"
    )
    return replace(
        record, stamp_ns=now_ns, verdict=True, finding=finding, fields={"action": "hold"}
    )


def action_problem(action: schemas.ActionEstimate) -> str | None:
    """A contradiction inside one action estimate, if any."""
    if action.probs:
        best = max(action.probs, key=lambda label: action.probs[label])
        if best != action.label and action.probs[best] > action.probs.get(action.label, 0.0):
            return f"action says {action.label} but its probabilities favour {best}"
    return None


def frame_problem(frame: FrameSeen) -> str | None:
    """A contradiction inside one fingertips frame, if any."""
    if frame.grasped and frame.tips < 3:
        return f"fingertips say grasped with {frame.tips} fingertips (the rule needs 3)"
    return None


# ---- the modalities ---------------------------------------------------------------------
def action_evidence(weighing: Weighing) -> Evidence | None:
    """The receiver's act, as torque_classifier estimated it: a receive action releases."""
    action = weighing.trigger.action
    if action is None:
        return None
    kind = "full window" if action.complete else "early"
    p = action.probs.get(action.label, 0.0)
    receive = action.label in RECEIVE_ACTIONS
    finding = f"action {action.label} (p={p:.2f}, {kind}, {action.model})" + (
        "" if receive else " is not a receive action"
    )
    problem = action_problem(action)
    return Evidence(
        "action",
        action.stamp_ns,
        receive,
        finding,
        (f"contradictory: {problem}",) if problem else (),
        fields={"action": action.label},
    )


def force_evidence(weighing: Weighing) -> Evidence | None:
    """The force toward the receiver, estimated from the joint torques, held long enough."""
    force = weighing.trigger.force
    if force is None:
        return None
    threshold = weighing.config.force.threshold_n
    finding = (
        f"force toward the receiver {force.toward_n:.1f} N ≥ "
        f"{threshold:g} N for {ms(force.stamp_ns - force.onset_ns):g} ms"
    )
    return Evidence("force", force.stamp_ns, True, finding)


def fingertips_evidence(weighing: Weighing) -> Evidence:
    """The receiver's fingertips around the object: the trigger's run, or its paired frame."""
    trigger, frame = weighing.trigger, weighing.frame
    frames = list(trigger.frames) + ([frame] if frame is not None else [])
    if not frames:
        missing = "no fingertips frame"
        if weighing.unpaired:
            newest = weighing.last_frame
            near = (
                "none received"
                if newest is None
                else f"newest {ms(newest.stamp_ns - trigger.stamp_ns):+g} ms away"
            )
            missing += f" within {weighing.config.slop_ms:g} ms of the trigger ({near})"
        return Evidence("fingertips", None, None, problems=(f"missing: {missing}",))
    grasped = all(f.grasped for f in frames)
    tips = frames[-1].tips
    finding = (
        f"{'grasped' if grasped else 'not grasped'} ({tips} fingertips"
        + (f", {len(frames)} frames" if len(frames) > 1 else "")
        + (f", frame {ms(frame.stamp_ns - trigger.stamp_ns):+g} ms" if frame else "")
        + ")"
    )
    problems = next(
        ((f"contradictory: {p}",) for f in frames if (p := frame_problem(f)) is not None), ()
    )
    return Evidence(
        "fingertips",
        frames[-1].stamp_ns,
        grasped,
        finding,
        problems,
        more_stamps={"fingertips_first": frames[0].stamp_ns} if trigger.frames else {},
        fields={"grasped": grasped},
    )
