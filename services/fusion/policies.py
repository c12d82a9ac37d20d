"""The release policies as one table: what triggers each, what it pairs with, what it needs.

A policy is a row of :data:`POLICY_TABLE`. Its ``trigger`` is the modality whose input sets
a decision off; ``pairs_with``, if any, is the modality each trigger waits for (up to
``pair_wait_ms``, matched within ``slop_ms`` by approximate-time synchronisation) before it
is decided; ``needs`` are the services that must be alive for it to release. A modality is
a row of :data:`MODALITIES`: the topic its input arrives on, the kind of trigger it raises,
and the function that weighs it (:mod:`services.fusion.evidence`).

Adding a modality is one evidence function, its row in :data:`MODALITIES`, and the policy
rows that use it (docs/extending.md).
"""

from dataclasses import dataclass

from common.vocabulary import POLICIES, Policy
from services.fusion.evidence import (
    TriggerKind,
    Weigh,
    action_evidence,
    fingertips_evidence,
    force_evidence,
)

# Every policy needs the arm's clock and the hand's state.
BASE_SERVICES = frozenset({"robot_bridge", "gripper"})
# Fusion always listens to these: the robot's clock, and whether the hand holds the object.
BASE_TOPICS = frozenset({"joint_states", "gripper/state"})


@dataclass(frozen=True)
class Modality:
    topic: str  # where its input arrives (``handover/{robot}/{topic}``)
    trigger: TriggerKind  # the kind of trigger it raises, as the trigger of a policy
    weigh: Weigh


MODALITIES: dict[str, Modality] = {
    "action": Modality("action", TriggerKind.ACTION, action_evidence),
    "force": Modality("joint_states", TriggerKind.FORCE, force_evidence),
    "fingertips": Modality("fingertips", TriggerKind.VISION, fingertips_evidence),
}


@dataclass(frozen=True)
class PolicyRow:
    trigger: str  # the modality that sets a decision off
    pairs_with: str | None  # the modality each trigger waits for, or None
    needs: frozenset[str]  # the services that must be alive for a release

    def __post_init__(self) -> None:
        for name in self.weighs:
            if name not in MODALITIES:
                raise ValueError(f"unknown modality {name!r}; known: {sorted(MODALITIES)}")

    @property
    def weighs(self) -> tuple[str, ...]:
        """The modalities a decision weighs, in the order its reason states them."""
        return (self.trigger,) + ((self.pairs_with,) if self.pairs_with else ())

    def uses(self, modality: str) -> bool:
        return modality in self.weighs

    @property
    def decisive_topics(self) -> frozenset[str]:
        """The topics a decision waits on: its trigger's and its pair's."""
        return frozenset(MODALITIES[name].topic for name in self.weighs)

    @property
    def topics(self) -> frozenset[str]:
        return BASE_TOPICS | self.decisive_topics


POLICY_TABLE: dict[Policy, PolicyRow] = {
    Policy.TORQUE: PolicyRow("action", None, BASE_SERVICES | {"torque_classifier"}),
    Policy.VISION: PolicyRow("fingertips", None, BASE_SERVICES | {"fingertip_detector"}),
    Policy.FUSION: PolicyRow(
        "action", "fingertips", BASE_SERVICES | {"torque_classifier", "fingertip_detector"}
    ),
    Policy.FORCE: PolicyRow("force", None, BASE_SERVICES),
    Policy.FORCE_VISION: PolicyRow("force", "fingertips", BASE_SERVICES | {"fingertip_detector"}),
}
if set(POLICY_TABLE) != set(POLICIES):
    raise ImportError(f"policies without a row: {sorted(set(POLICIES) - set(POLICY_TABLE))}")


def required_services(policy: str) -> frozenset[str]:
    return POLICY_TABLE[Policy(policy)].needs
