"""Kortex feedback → JointState fields: the one mapping every arm source uses.

Kortex reports actuator positions in degrees in [0, 360), velocities in degrees per second
and torques in N·m, positive about each joint's axis (LAB.md §1's sign convention). Joint
angles are wrapped into (−π, π], as the rest of the system expects.
"""

import math
from collections.abc import Sequence
from typing import Any

from common.schemas import JOINT_NAMES


class FeedbackError(ValueError):
    """Feedback that cannot be a Gen3's: wrong actuator count, a missing or bad value."""


def _field(actuator: Any, name: str) -> float:
    value = actuator.get(name) if isinstance(actuator, dict) else getattr(actuator, name, None)
    if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
        raise FeedbackError(f"actuator {name} is {value!r}")
    return float(value)


def wrap(angle: float) -> float:
    """An angle in (−π, π]."""
    wrapped = math.remainder(angle, 2 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def joint_state_fields(actuators: Sequence[Any]) -> dict[str, list]:
    """``name``, ``position`` (rad), ``velocity`` (rad/s), ``effort`` (N·m) of 7 actuators.

    ``actuators`` are Kortex ``ActuatorFeedback`` messages or maps with the same fields.
    """
    if len(actuators) != len(JOINT_NAMES):
        raise FeedbackError(f"{len(actuators)} actuators; a Gen3 has {len(JOINT_NAMES)}")
    return {
        "name": list(JOINT_NAMES),
        "position": [wrap(math.radians(_field(a, "position"))) for a in actuators],
        "velocity": [math.radians(_field(a, "velocity")) for a in actuators],
        "effort": [_field(a, "torque") for a in actuators],
    }


class RateLimiter:
    """Passes samples spaced by ``1/rate`` on their own stamps (decimation, no timer)."""

    def __init__(self, rate_hz: float) -> None:
        if not 0 < rate_hz <= 1000:
            raise ValueError("the joint-state rate must be in (0, 1000] Hz")
        self.period_ns = round(1e9 / rate_hz)
        self.next_ns: int | None = None

    def admit(self, stamp_ns: int) -> bool:
        # Half a source period of slack, so a 1 kHz source yields exactly 1 kHz.
        slack = min(self.period_ns // 2, 500_000)
        if self.next_ns is None or stamp_ns > self.next_ns + 10 * self.period_ns:
            self.next_ns = stamp_ns + self.period_ns  # first sample, or after a gap
            return True
        if stamp_ns + slack >= self.next_ns:
            self.next_ns += self.period_ns
            return True
        return False
