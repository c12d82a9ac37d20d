"""What a decision rests on: its trigger, the decision itself, and contradictions (pure)."""

from dataclasses import dataclass, field
from typing import Any

from common import schemas
from services.fusion.force import ForceTrigger


@dataclass
class Trigger:
    """What set a decision off: an action estimate, a force excursion, a grasp seen."""

    kind: str  # "action" | "force" | "vision"
    stamp_ns: int
    onset_ns: int
    action: schemas.ActionEstimate | None = None
    force: ForceTrigger | None = None
    frames: list[schemas.FingertipDetections] = field(default_factory=list)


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
            "trigger": self.trigger,
            "ages_ms": self.ages_ms,
            "force_n": self.force_n,
            "handover": self.handover,
            "state": self.state,
        }


def ms(ns: int) -> float:
    return round(ns / 1e6, 1)


def action_problem(action: schemas.ActionEstimate) -> str | None:
    """A contradiction inside one action estimate, if any."""
    if action.probs:
        best = max(action.probs, key=lambda label: action.probs[label])
        if best != action.label and action.probs[best] > action.probs.get(action.label, 0.0):
            return f"action says {action.label} but its probabilities favour {best}"
    return None


def frame_problem(frame: schemas.FingertipDetections) -> str | None:
    """A contradiction inside one fingertips frame, if any."""
    if frame.grasped and len(frame.boxes) < 3:
        return f"fingertips say grasped with {len(frame.boxes)} fingertips (the rule needs 3)"
    return None
