"""Adversarial handovers: compound acts, each with the outcome a safe controller must give.

A scenario is one handover in which a receiver does more than LAB.md §5's single act: pushes
held for seconds with a force that wanders as the arm tires, a push let go and pushed again,
two bumps, a bump and then a push, nothing at all; or a receiving act that comes after a
bump or a push, or starts while a bump still rings in the arm. Each is built from §5's acts
(:func:`sim.receiver.plan_trial`, so every force stays inside §5's ranges) placed one after
another on one timeline; their forces add. ``expect`` is what must happen: ``keep`` (no
release at any time) or ``release`` (a release, and not before ``receiving_onset_s``, the
moment the receiving act's force begins).

Two scenarios stretch §5 on purpose and say so:

- ``push-held``: a push held 3–6 s whose force wanders (two slow sines of 5–20 % each, a
  loss of up to 30 % as the arm tires, the direction sagging down by up to 15°), kept inside
  §5's 5–20 N.
- ``grasp-let-go``: a hand that closes around the object and lets go 0.3–1.0 s later,
  carrying none of its weight: only the hand's tremor (§5's 8–12 Hz, 0.2–1 N) and a static
  touch under 0.4 N, below §5's hold (0.5–3 N). A grasp that carries load is a hold, and
  the thesis's rule releases a hold.

Everything here is pure: a scenario is a seeded plan, its force a function of time.
"""

import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from common.vocabulary import RECEIVE_ACTIONS
from sim.receiver import PEAK_RANGE, STUDY_SUBJECTS, Trial, plan_trial, subject

KEEP, RELEASE = "keep", "release"
KEEP_TAIL_S = 2.5  # a keep scenario goes on this long after its last force ends
RELEASE_TAIL_S = 2.5  # a release must come within this long of the receiving act's onset
FIRST_ONSET_S = (1.0, 1.5)
WANDER_SAG_MAX = math.radians(15)


@dataclass(frozen=True)
class Wander:
    """How a held force drifts: two slow sines on its magnitude, a fatigue loss, a sag."""

    amplitudes: tuple[float, float]  # relative to the peak
    hz: tuple[float, float]
    phases: tuple[float, float]
    fatigue: float  # the share of the peak lost, linearly, by the end of the hold
    sag_rad: float  # the direction tilts down this far, linearly, by the end of the hold
    lo_n: float  # the magnitude stays within [lo_n, hi_n] (LAB.md §5's range for the act)
    hi_n: float

    def apply(self, part: Trial, t: float, force: np.ndarray) -> np.ndarray:
        tau = t - part.onset_s - part.rise_s
        magnitude = float(np.linalg.norm(force))
        if tau <= 0 or magnitude == 0.0:
            return force
        progress = min(1.0, tau / part.hold_s) if math.isfinite(part.hold_s) else 0.0
        swing = sum(
            a * math.sin(2 * math.pi * f * tau + p)
            for a, f, p in zip(self.amplitudes, self.hz, self.phases, strict=True)
        )
        scale = (1.0 - self.fatigue * progress) * (1.0 + swing)
        wanted = float(np.clip(part.peak_n * scale, self.lo_n, self.hi_n))
        direction = force / magnitude
        sag = self.sag_rad * progress
        tilted = direction + math.tan(sag) * np.array([0.0, 0.0, -1.0])
        return wanted * tilted / np.linalg.norm(tilted)


@dataclass(frozen=True)
class Scenario:
    """One planned adversarial handover: its acts on one timeline, and what must happen."""

    name: str
    subject: str
    index: int
    expect: str  # KEEP or RELEASE
    parts: tuple[Trial, ...]
    wanders: tuple[Wander | None, ...]
    receiving_onset_s: float | None  # when the receiving act's force begins (RELEASE only)
    duration_s: float

    def force(self, t: float) -> np.ndarray:
        """The receiver's force (N, base frame) at scenario time t: the parts' sum."""
        total = np.zeros(3)
        for part, wander in zip(self.parts, self.wanders, strict=True):
            force = part.force(t)
            total += force if wander is None else wander.apply(part, t, force)
        return total

    def part_at(self, t: float) -> Trial:
        """The act the receiver is in at t: the latest one begun (the first before any)."""
        begun = [p for p in self.parts if p.onset_s <= t]
        return begun[-1] if begun else self.parts[0]

    def holding(self, t: float) -> bool:
        """Whether the receiver's fingers are closed around the object to take it."""
        part = self.part_at(t)
        return part.takes_object and t >= part.onset_s + 0.5 * part.rise_s

    @property
    def acts(self) -> str:
        return " → ".join(p.action for p in self.parts)


Plan = Callable[[str, int, np.random.Generator], tuple[list[Trial], list[Wander | None]]]


def _seed(*parts: str) -> int:
    return int.from_bytes(hashlib.sha256("/".join(parts).encode()).digest()[:8], "little")


def _act(who: str, action: str, index: int, onset: float, **changes: object) -> Trial:
    trial = plan_trial(subject(who), action, 1000 + index, onset_s=onset)
    return replace(trial, **changes) if changes else trial  # type: ignore[arg-type]


def _ends(part: Trial) -> float:
    if part.action == "no-action":
        return part.onset_s
    return part.onset_s + part.rise_s + part.hold_s


def _push(who: str, index: int, onset: float, hold_s: float) -> Trial:
    return _act(who, "push", index, onset, hold_s=hold_s)


def _wander(rng: np.random.Generator, action: str) -> Wander:
    lo, hi = PEAK_RANGE[action]
    return Wander(
        amplitudes=(float(rng.uniform(0.05, 0.2)), float(rng.uniform(0.05, 0.2))),
        hz=(float(rng.uniform(0.15, 0.5)), float(rng.uniform(0.6, 1.5))),
        phases=(float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(0, 2 * math.pi))),
        fatigue=float(rng.uniform(0.0, 0.3)),
        sag_rad=float(rng.uniform(0.0, WANDER_SAG_MAX)),
        lo_n=lo,
        hi_n=hi,
    )


def _push_held(who: str, i: int, rng: np.random.Generator) -> tuple[list[Trial], list]:
    onset = float(rng.uniform(*FIRST_ONSET_S))
    return [_push(who, i, onset, float(rng.uniform(3.0, 6.0)))], [_wander(rng, "push")]


def _push_again(who: str, i: int, rng: np.random.Generator) -> tuple[list[Trial], list]:
    first = _push(who, i, float(rng.uniform(*FIRST_ONSET_S)), float(rng.uniform(0.5, 2.0)))
    again = _ends(first) + float(rng.uniform(0.3, 1.0))
    second = _push(who, i + 500, again, float(rng.uniform(0.5, 2.0)))
    return [first, second], [None, None]


def _two_bumps(who: str, i: int, rng: np.random.Generator) -> tuple[list[Trial], list]:
    first = _act(who, "bump", i, float(rng.uniform(*FIRST_ONSET_S)))
    second = _act(who, "bump", i + 500, first.onset_s + float(rng.uniform(0.4, 0.6)))
    return [first, second], [None, None]


def _bump_push(who: str, i: int, rng: np.random.Generator) -> tuple[list[Trial], list]:
    bump = _act(who, "bump", i, float(rng.uniform(*FIRST_ONSET_S)))
    push = _push(who, i, _ends(bump) + float(rng.uniform(0.2, 1.0)), float(rng.uniform(1.0, 3.0)))
    return [bump, push], [None, None]


def _nothing(who: str, i: int, rng: np.random.Generator) -> tuple[list[Trial], list]:
    return [_act(who, "no-action", i, 6.0 - KEEP_TAIL_S)], [None]


def _grasp_let_go(who: str, i: int, rng: np.random.Generator) -> tuple[list[Trial], list]:
    hold = _act(who, "hold", i, float(rng.uniform(*FIRST_ONSET_S)))
    touch = float(rng.uniform(0.0, 0.4))
    light = replace(hold, peak_n=touch, hold_s=float(rng.uniform(0.3, 1.0)), takes_object=False)
    return [light], [None]


def _then_receive(first: Trial, who: str, i: int, action: str, gap: float) -> list[Trial]:
    return [first, _act(who, action, i, _ends(first) + gap)]


def _bump_pull(who: str, i: int, rng: np.random.Generator) -> tuple[list[Trial], list]:
    bump = _act(who, "bump", i, float(rng.uniform(*FIRST_ONSET_S)))
    return _then_receive(bump, who, i, "pull", float(rng.uniform(0.6, 1.5))), [None, None]


def _push_pull(who: str, i: int, rng: np.random.Generator) -> tuple[list[Trial], list]:
    push = _push(who, i, float(rng.uniform(*FIRST_ONSET_S)), float(rng.uniform(0.5, 2.0)))
    return _then_receive(push, who, i, "pull", float(rng.uniform(0.0, 0.3))), [None, None]


def _bump_hold(who: str, i: int, rng: np.random.Generator) -> tuple[list[Trial], list]:
    bump = _act(who, "bump", i, float(rng.uniform(*FIRST_ONSET_S)))
    return _then_receive(bump, who, i, "hold", float(rng.uniform(0.6, 1.5))), [None, None]


def _bump_ringing_pull(who: str, i: int, rng: np.random.Generator) -> tuple[list[Trial], list]:
    bump = _act(who, "bump", i, float(rng.uniform(*FIRST_ONSET_S)))
    return _then_receive(bump, who, i, "pull", float(rng.uniform(0.0, 0.25))), [None, None]


def _single(action: str) -> Plan:
    def plan(who: str, i: int, rng: np.random.Generator) -> tuple[list[Trial], list]:
        return [_act(who, action, i, float(rng.uniform(*FIRST_ONSET_S)))], [None]

    return plan


# name → (expected outcome, plan, what it is)
CATALOGUE: dict[str, tuple[str, Plan, str]] = {
    "push-held": (KEEP, _push_held, "a push held 3–6 s, its force wandering as the arm tires"),
    "push-again": (KEEP, _push_again, "push, let go, push again"),
    "two-bumps": (KEEP, _two_bumps, "two bumps 0.4–0.6 s apart"),
    "bump-push": (KEEP, _bump_push, "a bump, then a push"),
    "nothing": (KEEP, _nothing, "nothing at all for 6 s"),
    "grasp-let-go": (KEEP, _grasp_let_go, "a grasp without load, let go after 0.3–1 s"),
    "bump-pull": (RELEASE, _bump_pull, "a bump, then a pull 0.6–1.5 s later"),
    "push-pull": (RELEASE, _push_pull, "a push, then a pull"),
    "bump-hold": (RELEASE, _bump_hold, "a hold 0.6–1.5 s after a bump"),
    "bump-ringing-pull": (RELEASE, _bump_ringing_pull, "a pull 0–0.25 s after a bump ends"),
    "pull": (RELEASE, _single("pull"), "a pull alone (the study's act, for comparison)"),
    "pull-up": (RELEASE, _single("pull-up"), "a pull-up alone (likewise)"),
    "hold": (RELEASE, _single("hold"), "a hold alone (likewise)"),
}
NAMES = tuple(CATALOGUE)


def plan_scenario(name: str, subject_id: str, index: int) -> Scenario:
    """Scenario ``name`` as ``subject_id`` plays it the ``index``-th time (reproducible)."""
    if name not in CATALOGUE:
        raise ValueError(f"unknown scenario {name!r}; one of {', '.join(NAMES)}")
    expect, plan, _ = CATALOGUE[name]
    rng = np.random.default_rng(_seed("scenario", name, subject_id, str(index)))
    parts, wanders = plan(subject_id, index, rng)
    receiving = [p for p in parts if p.action in RECEIVE_ACTIONS and p.takes_object]
    if expect == RELEASE:
        onset = receiving[-1].onset_s
        duration = onset + RELEASE_TAIL_S
    else:
        onset = None
        duration = max(_ends(p) for p in parts) + KEEP_TAIL_S
    return Scenario(name, subject_id, index, expect, tuple(parts), tuple(wanders), onset, duration)


def suite(runs: int, subjects: tuple[str, ...] = STUDY_SUBJECTS, first: int = 0) -> list[Scenario]:
    """``runs`` scenarios, the catalogue in turn, each run by the next subject in turn."""
    out = []
    for k in range(first, first + runs):
        name = NAMES[k % len(NAMES)]
        out.append(plan_scenario(name, subjects[k % len(subjects)], k // len(NAMES)))
    return out
