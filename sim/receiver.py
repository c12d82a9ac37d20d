"""The simulated receiver: seeded subjects and the six actions of LAB.md §5 as force profiles.

A subject is a profile drawn once from its id (strength, preferred directions, rise time,
tremor, hand, where they stand); each trial varies around it, always inside LAB.md §5's
ranges. The 10 dataset subjects (``d01``…``d10``) and the 30 study subjects (``s01``…``s30``)
are disjoint by construction. Everything here is pure: a profile is evaluated at a time.
"""

import hashlib
import math
from dataclasses import dataclass, field

import numpy as np

from common import gen3, vocabulary

ACTIONS = vocabulary.ACTION_LABELS
DATASET_SUBJECTS = tuple(f"d{i:02d}" for i in range(1, 11))
STUDY_SUBJECTS = tuple(f"s{i:02d}" for i in range(1, 31))
OBJECT_WEIGHT_N = gen3.BOTTLE_MASS * 9.81

# LAB.md §5 ranges: peak force (N), rise (s), and their directions.
PEAK_RANGE = {
    "bump": (10.0, 40.0),
    "push": (5.0, 20.0),
    "pull": (5.0, 25.0),
    "pull-up": (5.0, 25.0),
}
HOLD_FORCE_RANGE = (0.5, 3.0)
TREMOR_HZ_RANGE = (8.0, 12.0)
TREMOR_AMPLITUDE_RANGE = (0.2, 1.0)
RISE_RANGE = (0.2, 0.8)
BUMP_DURATION_RANGE = (0.03, 0.15)
PUSH_HOLD_MIN_S = 0.5
PUSH_HOLD_MAX_S = 6.0  # the longest push in the varied acts (issue 16)


def _seed(*parts: str) -> int:
    return int.from_bytes(hashlib.sha256("/".join(parts).encode()).digest()[:8], "little")


@dataclass(frozen=True)
class Subject:
    """Personal traits, fixed for a subject id."""

    id: str
    strength: float  # 0…1: where in each force range this person tends to act
    rise_s: float  # preferred rise time
    pull_azimuth: float  # preferred deviation of a pull from +x (rad)
    pull_up_elevation: float  # preferred upward tilt of a pull-up (rad)
    push_elevation: float  # 0 = straight back (−x), π/2 = straight down
    tremor_hz: float
    tremor_amplitude: float
    hold_support: float  # fraction of the object's weight carried when holding (0…0.5)
    hand: str  # "right" or "left"
    approach_yaw: float  # where they stand, as the palm's yaw about the bottle (rad)


def subject(subject_id: str) -> Subject:
    rng = np.random.default_rng(_seed("subject", subject_id))
    return Subject(
        id=subject_id,
        strength=float(rng.beta(2.0, 2.0)),
        rise_s=float(rng.uniform(0.3, 0.7)),
        pull_azimuth=float(rng.uniform(-0.35, 0.35)),
        pull_up_elevation=float(rng.uniform(math.radians(28), math.radians(52))),
        push_elevation=float(rng.uniform(0.0, math.pi / 2)),
        tremor_hz=float(rng.uniform(8.5, 11.5)),
        tremor_amplitude=float(rng.uniform(0.3, 0.9)),
        hold_support=float(rng.uniform(0.0, 0.5)),
        hand=str(rng.choice(["right", "left"])),
        approach_yaw=float(rng.uniform(-0.4, 0.4)),
    )


def _unit(azimuth: float, elevation: float, base: np.ndarray) -> np.ndarray:
    """``base`` (a horizontal unit vector) turned by azimuth about z, then tilted up."""
    c, s = math.cos(azimuth), math.sin(azimuth)
    horizontal = np.array([c * base[0] - s * base[1], s * base[0] + c * base[1], 0.0])
    return math.cos(elevation) * horizontal + np.array([0.0, 0.0, math.sin(elevation)])


def _within(rng: np.random.Generator, centre: float, spread: float, lo: float, hi: float) -> float:
    return float(np.clip(centre + rng.normal(0.0, spread), lo, hi))


@dataclass(frozen=True)
class Trial:
    """One act: when it starts, which force it applies, and what the camera will see."""

    subject: str
    action: str
    onset_s: float  # contact (and force) begins, seconds after the trial starts
    direction: tuple[float, float, float]
    peak_n: float
    rise_s: float  # bump: its whole duration
    hold_s: float  # how long the force is held after rising (inf = until the trial ends)
    tremor_hz: float = 0.0
    tremor_amplitude: float = 0.0
    tremor_direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    tremor_phase: float = 0.0
    grasps: bool = False  # wraps the hand around the object (thumb one side, fingers other)
    takes_object: bool = False  # would keep the object if the robot let go
    hand: str = "right"
    approach_yaw: float = 0.0
    bump_visible_fingers: int = 0
    extras: dict[str, float] = field(default_factory=dict)

    def force(self, t: float) -> np.ndarray:
        """The force (N, base frame) the receiver applies at the object at trial time t."""
        tau = t - self.onset_s
        if self.action == "no-action" or tau < 0:
            return np.zeros(3)
        direction = np.asarray(self.direction)
        if self.action == "bump":
            if tau > self.rise_s:
                return np.zeros(3)
            return self.peak_n * math.sin(math.pi * tau / self.rise_s) * direction
        if tau > self.rise_s + self.hold_s:
            return np.zeros(3)
        # A smooth (raised-cosine) rise, then a plateau.
        ramp = 1.0 if tau >= self.rise_s else 0.5 - 0.5 * math.cos(math.pi * tau / self.rise_s)
        force = self.peak_n * ramp * direction
        if self.tremor_amplitude > 0:
            wave = math.sin(2 * math.pi * self.tremor_hz * tau + self.tremor_phase)
            force = force + ramp * self.tremor_amplitude * wave * np.asarray(self.tremor_direction)
        return force


def plan_trial(
    who: Subject,
    action: str,
    trial_index: int,
    onset_s: float | None = None,
    full_ranges: bool = False,
) -> Trial:
    """A trial of ``who`` performing ``action``; the same (subject, action, index) repeats.

    ``full_ranges`` (the ``acts`` family of sim/variation.py) draws from LAB.md §5's whole
    ranges rather than around the subject's habits: any rise, pulls up to ±30° in
    elevation, pushes that let go after 0.5–6 s. Its draws come from a generator of their
    own, so the default trials stay what they were.
    """
    if action not in ACTIONS:
        raise ValueError(f"unknown action {action!r}; one of {ACTIONS}")
    rng = np.random.default_rng(_seed("trial", who.id, action, str(trial_index)))
    wide = np.random.default_rng(_seed("trial-full", who.id, action, str(trial_index)))
    onset = float(rng.uniform(1.0, 1.8)) if onset_s is None else onset_s
    common = {
        "subject": who.id,
        "action": action,
        "onset_s": onset,
        "hand": who.hand,
        "approach_yaw": _within(rng, who.approach_yaw, 0.1, -0.5, 0.5),
    }
    rise = _within(rng, who.rise_s, 0.12, *RISE_RANGE)
    if full_ranges:
        rise = float(wide.uniform(*RISE_RANGE))
    if action == "no-action":
        return Trial(**common, direction=(0.0, 0.0, 0.0), peak_n=0.0, rise_s=0.0, hold_s=0.0)
    if action in PEAK_RANGE:
        lo, hi = PEAK_RANGE[action]
        peak = lo + (hi - lo) * _within(rng, who.strength, 0.18, 0.0, 1.0)
    if action == "bump":
        base = [np.array([-1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, -1.0, 0.0])]
        axis = base[int(rng.integers(0, 3))]
        # Uniform inside a ±60° cone around the axis.
        cone = math.radians(60)
        polar = math.acos(1 - rng.uniform(0, 1) * (1 - math.cos(cone)))
        spin = rng.uniform(0, 2 * math.pi)
        helper = np.array([0.0, 0.0, 1.0])
        u = np.cross(axis, helper)
        u /= np.linalg.norm(u)
        v = np.cross(axis, u)
        direction = math.cos(polar) * axis + math.sin(polar) * (
            math.cos(spin) * u + math.sin(spin) * v
        )
        return Trial(
            **common,
            direction=tuple(direction),
            peak_n=peak,
            rise_s=float(rng.uniform(*BUMP_DURATION_RANGE)),
            hold_s=0.0,
            bump_visible_fingers=int(rng.integers(0, 3)),
        )
    if action == "push":
        elevation = _within(rng, who.push_elevation, 0.2, 0.0, math.pi / 2)
        azimuth = float(rng.uniform(-math.radians(30), math.radians(30)))
        direction = _unit(azimuth, -elevation, np.array([-1.0, 0.0, 0.0]))
        return Trial(
            **common,
            direction=tuple(direction),
            peak_n=peak,
            rise_s=rise,
            hold_s=(
                float(wide.uniform(PUSH_HOLD_MIN_S, PUSH_HOLD_MAX_S)) if full_ranges else math.inf
            ),
            grasps=True,
        )
    if action == "hold":
        support = _within(rng, who.hold_support, 0.08, 0.0, 0.5) * OBJECT_WEIGHT_N
        lateral = rng.normal(0.0, 0.4, 3) * np.array([1.0, 1.0, 0.0])
        vector = np.array([0.0, 0.0, support]) + lateral
        magnitude = float(np.clip(np.linalg.norm(vector), *HOLD_FORCE_RANGE))
        direction = vector / max(np.linalg.norm(vector), 1e-9)
        if np.linalg.norm(vector) < 1e-6:
            direction = np.array([0.0, 0.0, 1.0])
        tremor_direction = rng.normal(0.0, 1.0, 3)
        tremor_direction /= np.linalg.norm(tremor_direction)
        return Trial(
            **common,
            direction=tuple(direction),
            peak_n=magnitude,
            rise_s=_within(rng, 0.25, 0.05, 0.15, 0.4),
            hold_s=math.inf,
            tremor_hz=_within(rng, who.tremor_hz, 0.4, *TREMOR_HZ_RANGE),
            tremor_amplitude=_within(rng, who.tremor_amplitude, 0.1, *TREMOR_AMPLITUDE_RANGE),
            tremor_direction=tuple(tremor_direction),
            tremor_phase=float(rng.uniform(0, 2 * math.pi)),
            grasps=True,
            takes_object=True,
        )
    azimuth = _within(rng, who.pull_azimuth, 0.12, -math.radians(30), math.radians(30))
    if action == "pull":
        elevation = float(rng.uniform(-0.15, 0.15))
        if full_ranges:
            elevation = float(wide.uniform(-math.radians(30), math.radians(30)))
    else:
        elevation = _within(rng, who.pull_up_elevation, 0.1, math.radians(20), math.radians(60))
    direction = _unit(azimuth, elevation, np.array([1.0, 0.0, 0.0]))
    return Trial(
        **common,
        direction=tuple(direction),
        peak_n=peak,
        rise_s=rise,
        hold_s=math.inf,
        grasps=True,
        takes_object=True,
    )
