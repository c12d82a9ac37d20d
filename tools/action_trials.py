"""Populations of varied trials, their windows for training, and their scores.

One trial is (population, subject, action, index): its variation (sim/variation.py) and its
sensor's seed are drawn from that key, so a trial is the same on every machine and in any
worker. Populations, disjoint by their subjects' ids:

- ``train``: d01–d10, the torque dataset's subjects (LAB.md §6), to train on;
- ``dev``: s01–s30, the study's subjects, to develop against (their figures are
  development figures: the code has been changed while looking at them);
- ``sealed``: the present round's subjects (round 3: t601–t900), never looked at while
  developing. A sealed figure is one run of every one of its trials at a named commit
  (``bench/bench_actions.py --part sealed``), each subject at its own trial index;
- ``spent``: the subjects of the sealed rounds already run (round 1: t001–t300, at
  4faf5ea; round 2: t301–t600, at f6bc90e), the very trials those runs scored. They became
  development data once reported: the stream's fixes before round 2 were traced on round 1;
- ``sealed-fusion``: f001–f170, part A's own sealed subjects for the fusion trials played
  through the services (tools/fusion_trials.py), each at its sealed index: 1020 trials.

``mix`` families (training): each family is on with probability 0.6, drawn per trial, so
that a model can be trained with any one family left out (leave-one-family-out) from the
same trials. Evaluation runs with named families on (``all``, one family, ``none``).
"""

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from common.motion import ArmMotion, MotionRule
from common.vocabulary import ACTION_LABELS, RECEIVE_ACTIONS
from services.torque_classifier.onset import WINDOW, AdaptiveRule, resample, window_at
from services.torque_classifier.pipeline import RobotPipeline
from services.torque_classifier.stream import RobotStream
from services.torque_classifier.wrench import WrenchEstimator
from sim.variation import FAMILIES, draw, family_key

# Each sealed run draws its own subjects; a run spends them. The spent ones may be looked
# at afterwards (as development data, population ``spent``), never reported again.
SEALED_ROUNDS = {
    1: tuple(f"t{i:03d}" for i in range(1, 301)),  # run once at 4faf5ea
    2: tuple(f"t{i:03d}" for i in range(301, 601)),  # run once at f6bc90e
    3: tuple(f"t{i:03d}" for i in range(601, 901)),
}
SEALED_ROUND = 3  # the round the next sealed run draws
POPULATIONS = {
    "train": tuple(f"d{i:02d}" for i in range(1, 11)),
    "dev": tuple(f"s{i:02d}" for i in range(1, 31)),
    "spent": tuple(s for r in range(1, SEALED_ROUND) for s in SEALED_ROUNDS[r]),
    "sealed": SEALED_ROUNDS[SEALED_ROUND],
    # Part A's fusion trials (tools/fusion_trials.py) draw their own sealed subjects.
    "sealed-fusion": tuple(f"f{i:03d}" for i in range(1, 171)),
}
SEALED_POPULATIONS = ("sealed", "sealed-fusion")
MIX_SHARE = 0.6
BASE_NS = 1_700_000_000_000_000_000
# An estimate belongs to the act when its onset lies from this long before the true onset…
MATCH_BEFORE_S = 0.3
# …to the act's end plus the scoring margin.
SCORED_AFTER_S = 2.0
NO_ACTION_WINDOW_S = 1.5  # where a quiet trial's training window starts (LAB.md §6)

# The adaptive rule every model's windows are cut with, on the joint torques (stream.py).
# Its floors (N·m/s) keep a quiet, quantised sensor from firing on one count of 0.02 N·m.
ONSET_RULE = AdaptiveRule(short_floor=(0.3,) * 7, long_floor=(0.06,) * 7)


@dataclass(frozen=True)
class TrialKey:
    population: str
    subject: str
    action: str
    index: int
    families: tuple[str, ...]  # on in this trial

    @property
    def name(self) -> str:
        return f"{self.population}/{self.subject}/{self.action}/{self.index}"

    @property
    def seed(self) -> int:
        return family_key("sensor", self.name)


def mixed_families(population: str, subject: str, action: str, index: int) -> tuple[str, ...]:
    rng = np.random.default_rng(family_key("mix", population, subject, action, str(index)))
    return tuple(f for f in FAMILIES if rng.uniform() < MIX_SHARE)


def population(
    name: str, indices: range | list[int] | None, families: str, subjects: int | None = None
) -> list[TrialKey]:
    """Every (subject, action, index) of a population with ``families`` on: ``mix``, or a
    fixed set (``all``, ``none``, ``pose``, ``pose,sensing`` …). ``indices`` None: each
    subject at its sealed trial index (:func:`sealed_indices`)."""
    from sim.variation import parse_families

    if name not in POPULATIONS:
        raise ValueError(f"population {name!r} must be one of {sorted(POPULATIONS)}")
    fixed = None if families == "mix" else tuple(sorted(parse_families(families)))
    # A spent sealed trial is the very trial its sealed run scored: its name draws its lab.
    drawn = "sealed" if name == "spent" else name
    keys = []
    for subject in POPULATIONS[name][:subjects]:
        for action in ACTION_LABELS:
            for index in sealed_indices(subject) if indices is None else indices:
                on = fixed if fixed is not None else mixed_families(drawn, subject, action, index)
                keys.append(TrialKey(drawn, subject, action, index, on))
    return keys


def sealed_indices(subject: str) -> list[int]:
    """Each sealed subject's trial index: one of 0–4, from its id (several indices overall)."""
    return [family_key("sealed-index", subject) % 5]


# ---- rates ----------------------------------------------------------------------------------
Z95 = 1.959963984540054


def wilson(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial rate (95 % by default)."""
    if trials <= 0:
        return (0.0, 1.0)
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return (max(0.0, centre - half), min(1.0, centre + half))


def rate(successes: int, trials: int) -> dict[str, Any]:
    low, high = wilson(successes, trials)
    return {
        "successes": successes,
        "trials": trials,
        "rate": round(successes / trials, 4) if trials else None,
        "wilson95": [round(low, 4), round(high, 4)],
    }


def rate_row(name: str, value: dict[str, Any]) -> str:
    """A Markdown table row of a :func:`rate`: name, right / trials, rate, Wilson 95 %."""
    low, high = value["wilson95"]
    return (
        f"| {name} | {value['successes']} / {value['trials']} | {value['rate']:.4f} | "
        f"{low:.4f}–{high:.4f} |"
    )


# ---- one trial in a worker ------------------------------------------------------------------
_varied: Any = None


def record(key: TrialKey) -> Any:
    """The trial's :class:`~sim.varied.Recording` (the lab is built once per process)."""
    global _varied
    from sim.receiver import plan_trial, subject
    from sim.varied import VariedLab, run_varied_trial

    if _varied is None:
        _varied = VariedLab()
    variation = draw(frozenset(key.families), key.name, _varied.kinematics)
    trial = plan_trial(subject(key.subject), key.action, key.index, full_ranges=variation.full_acts)
    return run_varied_trial(_varied, trial, variation, key.seed)


def stamps_ns(recording: Any) -> np.ndarray:
    return BASE_NS + np.rint(recording.stamps_s * 1e9).astype(np.int64)


def training_windows(key: TrialKey, motion_rule: MotionRule | None = None) -> dict[str, Any]:
    """The trial's labelled windows in each input space (wrench, torque): the act's (or a
    quiet one), and a window cut by the start of the arm's move, labelled no-action."""
    recording = record(key)
    stamps = stamps_ns(recording)
    out: dict[str, Any] = {"key": asdict(key), "label": key.action}
    for inputs in ("wrench", "torque"):
        features = WrenchEstimator() if inputs == "wrench" else None
        stream = RobotStream(ONSET_RULE, features=features)
        motion = ArmMotion(motion_rule)
        windows = []
        for stamp, q, v, tau in zip(
            stamps, recording.position, recording.velocity, recording.effort, strict=True
        ):
            motion.push(int(stamp), v)
            settled = motion.settled_at(int(stamp))
            windows += [r for r in stream.push(int(stamp), tau, q, settled) if r.complete]
        out[inputs] = _pick(windows, recording, features)
        moving = [r for r in windows if r.moved and _before_act(r, recording)]
        out[f"{inputs}_motion"] = moving[0].window if moving else None
    return out


def _before_act(ready: Any, recording: Any) -> bool:
    start = (ready.onset_ns - BASE_NS) / 1e9
    return recording.onset_s is None or start < recording.onset_s - MATCH_BEFORE_S


def _pick(windows: list[Any], recording: Any, features: Any) -> np.ndarray | None:
    onset = recording.onset_s
    if onset is not None:
        for ready in windows:
            start = (ready.onset_ns - BASE_NS) / 1e9
            if onset - MATCH_BEFORE_S <= start <= onset + 0.6:
                return ready.window
        return None
    quiet = [r for r in windows if not r.moved]
    if quiet:
        return quiet[0].window  # the noise fired: that is what a quiet arm looks like
    grid, values = resample(stamps_ns(recording), _inputs(recording, features))
    start = recording.motion_end_s + NO_ACTION_WINDOW_S
    index = int(np.searchsorted((grid - BASE_NS) / 1e9, start))
    return window_at(values, index, WINDOW)


def _inputs(recording: Any, features: Any) -> np.ndarray:
    if features is None:
        return recording.effort
    pairs = zip(recording.position, recording.effort, strict=True)
    return np.array([features(q, tau) for q, tau in pairs])


# ---- scoring --------------------------------------------------------------------------------
@dataclass
class TrialScore:
    key: dict[str, Any]
    action: str
    onset_s: float | None
    act_end_s: float
    motion_end_s: float
    motion_start_s: float = 0.0
    estimates: list[dict[str, Any]] = field(default_factory=list)
    withheld_moving: int = 0
    six_class: str = "no-action"  # what the trial was taken for
    received: bool = False
    first_receive_ms: float | None = None
    false_receives: int = 0  # receive estimates on a non-receiving act
    receives_in_motion: int = 0  # receive estimates while the arm moved or settled

    @property
    def six_class_right(self) -> bool:
        return self.six_class == self.action

    @property
    def receive_right(self) -> bool:
        return self.received == (self.action in RECEIVE_ACTIONS) and self.false_receives == 0


_pipeline_models: dict[str, Any] = {}


def score(key: TrialKey, model: str, early: str | None, settle_s: float) -> TrialScore:
    """Run the trial through the service's own pipeline (pipeline.py) and score it."""
    from services.torque_classifier.model import Classifier

    name = f"{model}|{early}"
    if name not in _pipeline_models:
        import torch

        torch.set_num_threads(1)
        _pipeline_models[name] = (
            Classifier.load(model),
            Classifier.load(early) if early else None,
        )
    classifier, early_classifier = _pipeline_models[name]
    pipeline = RobotPipeline(classifier, early_classifier)
    recording = record(key)
    stamps = stamps_ns(recording)
    result = TrialScore(
        asdict(key),
        key.action,
        recording.onset_s,
        recording.act_end_s,
        recording.motion_end_s,
        recording.motion_start_s,
    )
    for stamp, q, v, tau in zip(
        stamps, recording.position, recording.velocity, recording.effort, strict=True
    ):
        for estimate in pipeline.push(int(stamp), q, v, tau):
            result.estimates.append(
                {
                    "end_s": round((estimate.ready.end_ns - BASE_NS) / 1e9, 4),
                    "onset_s": round((estimate.ready.onset_ns - BASE_NS) / 1e9, 4),
                    "label": estimate.label,
                    "p": round(float(estimate.probabilities.max()), 4),
                    "complete": estimate.ready.complete,
                }
            )
    result.withheld_moving = pipeline.withheld_moving
    _judge(result, settle_s)
    return result


def _judge(result: TrialScore, settle_s: float) -> None:
    """Score the estimates of one trial.

    An estimate belongs to the act when it is published (its window's end) from the true
    onset to the act's end plus 2 s (on a quiet trial, any time); what the trial was taken
    for is the first of them that names an act (early or full: what fusion acts on), and
    no-action when none does. A receive estimate
    is false on an act that gives nothing, and on a receiving act when it comes before the
    act began. One published while the arm moved (from the move's start to its end plus the
    settling time) counts apart, whatever the act.
    """
    receiving = result.action in RECEIVE_ACTIONS
    moving = (result.motion_start_s, result.motion_end_s + settle_s)
    start = -math.inf if result.onset_s is None else result.onset_s
    end = math.inf if result.onset_s is None else result.act_end_s + SCORED_AFTER_S
    for estimate in result.estimates:
        receive = estimate["label"] in RECEIVE_ACTIONS
        published = estimate["end_s"]
        if receive and result.motion_end_s > 0 and moving[0] <= published <= moving[1]:
            result.receives_in_motion += 1
        if receive and (not receiving or published < start):
            result.false_receives += 1  # on an act that gives nothing, or before the act
        if receive and receiving and start <= published <= end and not result.received:
            result.received = True
            assert result.onset_s is not None
            result.first_receive_ms = round((published - result.onset_s) * 1e3, 1)
    taken = [
        e for e in result.estimates if e["label"] != "no-action" and start <= e["end_s"] <= end
    ]
    result.six_class = taken[0]["label"] if taken else "no-action"
