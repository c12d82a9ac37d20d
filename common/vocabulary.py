"""The names the services share: each set defined once, here, and imported everywhere.

Each is a :class:`~enum.StrEnum`, so a member *is* its wire string: it compares, hashes,
formats and encodes exactly as the text PROTOCOL.md gives (``Action.PULL_UP == "pull-up"``).
Code that reads a payload may therefore test ``message.label in RECEIVE_ACTIONS`` on the
plain string the decoder hands back.
"""

from enum import StrEnum


class Action(StrEnum):
    """The receiver's acts the torque classifier tells apart (the thesis's six classes)."""

    NO_ACTION = "no-action"
    BUMP = "bump"
    PUSH = "push"
    HOLD = "hold"
    PULL = "pull"
    PULL_UP = "pull-up"


# In the classifier's output order: a model's label index is a position in this tuple.
ACTION_LABELS: tuple[Action, ...] = tuple(Action)
# The acts that mean "I have it, let go"; the others (no act, a bump, a push) never release.
RECEIVE_ACTIONS: frozenset[Action] = frozenset({Action.HOLD, Action.PULL, Action.PULL_UP})


class Grasp(StrEnum):
    """What the gripper reports its hand is doing (``GripperState.grasp``)."""

    OPEN = "open"
    CLOSING = "closing"
    POWER = "power"
    PINCH = "pinch"
    RELEASING = "releasing"
    RELEASED = "released"


# The grasps that hold an object: the ones a handover starts from and a force model exists for.
HOLDING_GRASPS: tuple[Grasp, ...] = (Grasp.POWER, Grasp.PINCH)


class Policy(StrEnum):
    """The release policies fusion can run (``ReleaseDecision.policy``)."""

    TORQUE = "torque"
    VISION = "vision"
    FUSION = "fusion"
    FORCE = "force"
    FORCE_VISION = "force+vision"


POLICIES: tuple[Policy, ...] = tuple(Policy)
