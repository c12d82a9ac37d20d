"""One robot's classification, joint state in, estimates out: the service without its I/O.

A :class:`RobotPipeline` holds what the service keeps per robot: the stream that cuts
windows (stream.py) from the model's inputs (raw torques, or the wrench at the object:
wrench.py), the arm's motion (common/motion.py), and the early decision already made for
the act under way. The service publishes what :meth:`RobotPipeline.push` returns; the
evaluation (tools/actions.py) scores the same objects, so a figure measured offline is the
service's behaviour.

**No receive estimate while the arm moves.** Onsets are taken only while the arm is
settled (no sustained motion, nor its settling time: common/motion.py). A window during
which it travelled, or one that ends while it moves by either criterion, is classified,
but an estimate of hold, pull or pull-up from it is withheld and counted: the arm's own
motion reads as a pull in the torques. Estimates of no-action, bump or push are published
as usual.
"""

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from common import gen3
from common.motion import ArmMotion, MotionRule
from common.vocabulary import RECEIVE_ACTIONS
from services.torque_classifier.model import MIN_PREFIX, Classifier, ModelConfig, confidence
from services.torque_classifier.onset import DEFAULT_RULE, AdaptiveRule, OnsetRule, rule_from_dict
from services.torque_classifier.prefixes import GrowingPrefix
from services.torque_classifier.stream import RobotStream, WindowReady
from services.torque_classifier.wrench import WrenchEstimator

INPUTS = ("torque", "wrench")
Network = Callable[[np.ndarray], np.ndarray]  # one (channels, L) window → its probabilities
# Onsets on a wrench topic (a wrist F/T sensor) are found on its own six channels; floors
# in N/s and N·m/s keep a quiet, quantised sensor from firing on one count.
WRENCH_TOPIC_RULE = AdaptiveRule(
    short_floor=(1.0,) * 3 + (0.1,) * 3, long_floor=(0.3,) * 3 + (0.03,) * 3
)


def model_rule(config: ModelConfig, scale: float = 1.0) -> OnsetRule | AdaptiveRule:
    """The onset rule a model's windows were cut with (older checkpoints: the default)."""
    rule = rule_from_dict(config.onset) if config.onset else DEFAULT_RULE
    return rule.scaled(scale)


def make_stream(
    config: ModelConfig,
    prefixes_from: int | None = None,
    onset_scale: float = 1.0,
    wrench_topic: bool = False,
) -> RobotStream:
    """The stream that cuts the windows ``config``'s model was trained on (from joint
    states, or with ``wrench_topic`` from a wrench already measured at the object)."""
    if config.inputs not in INPUTS:
        raise ValueError(f"model inputs {config.inputs!r} must be one of {INPUTS}")
    if wrench_topic:
        if config.inputs != "wrench":
            raise ValueError("a wrench topic needs a wrench model (inputs: wrench)")
        rule = WRENCH_TOPIC_RULE.scaled(onset_scale)
        return RobotStream(rule, config.rate_hz, config.window, prefixes_from)
    features = WrenchEstimator(config.grasp) if config.inputs == "wrench" else None
    return RobotStream(
        model_rule(config, onset_scale), config.rate_hz, config.window, prefixes_from, features
    )


@dataclass
class Estimate:
    """A classified window or prefix, ready to publish."""

    ready: WindowReady
    probabilities: np.ndarray
    labels: list[str]
    model: str

    @property
    def label(self) -> str:
        return self.labels[int(np.argmax(self.probabilities))]


@dataclass
class RobotPipeline:
    classifier: Classifier
    early: Classifier | None = None
    onset_scale: float = 1.0
    motion_rule: MotionRule = field(default_factory=MotionRule)
    wrench_topic: bool = False  # windows from push_wrench (an F/T sensor), not joint torques
    stream: RobotStream = field(init=False)
    motion: ArmMotion = field(init=False)
    decided_early: int | None = None  # the onset decided early
    withheld_moving: int = 0  # receive estimates withheld: the arm was not still
    # Told the milliseconds of each pass of a network (the service's inference figures).
    on_inference: Callable[[float], None] | None = None

    def __post_init__(self) -> None:
        if self.early is not None:
            if self.early.config.early_threshold is None:
                raise ValueError("the early model has no calibrated threshold")
            if self.early.config.inputs != self.classifier.config.inputs:
                raise ValueError("the early model must take the same inputs as the main one")
        prefixes = MIN_PREFIX if self.early is not None else None
        config = self.classifier.config
        self.stream = make_stream(config, prefixes, self.onset_scale, self.wrench_topic)
        self.motion = ArmMotion(self.motion_rule)
        self.kinematics = gen3.Gen3Kinematics(grasp=config.grasp) if self.wrench_topic else None
        # The early model on each act's prefix, its new columns only (prefixes.py).
        self.growing = (
            GrowingPrefix(self.early, config.window)
            if self.early is not None and self.early.config.layout == "channels"
            else None
        )
        self.position: np.ndarray | None = None

    @property
    def model_name(self) -> str:
        config = self.classifier.config
        return f"{config.name}-{config.layout}"

    @property
    def estimate_due(self) -> bool:
        """Whether this robot's next joint states may bring an estimate a release waits on:
        a window is open whose early decision is still to come or which is about to be
        complete, or the stream watches for an act held once the arm is still again (its
        drain delivers such robots' joint states first: common/drain.py's ``Backlog``)."""
        stream = self.stream
        start = stream.collect_start
        if start is not None:
            return self.decided_early != start or len(stream.collecting) >= stream.window - 2
        return stream.yields.watch is not None

    def restart(self) -> None:
        self.stream.restart()
        self.motion.reset()

    def new_handover(self) -> None:
        """The gripper grasped an object: the last act (on the last object) is over."""
        self.stream.forget_act()

    def push(
        self, stamp_ns: int, position: np.ndarray, velocity: np.ndarray, effort: np.ndarray
    ) -> list[Estimate]:
        """One joint state (stamps increasing) → the estimates to publish now."""
        return self.classify_all(self.windows(stamp_ns, position, velocity, effort))

    def windows(
        self, stamp_ns: int, position: np.ndarray, velocity: np.ndarray, effort: np.ndarray
    ) -> list[tuple[WindowReady, bool]]:
        """:meth:`push` without the model: the windows and prefixes one joint state
        completes, each with whether the arm was still then, for :meth:`classify` (which the
        service runs on a thread of its own)."""
        self.motion.push(stamp_ns, velocity)
        if self.wrench_topic:
            self.position = np.asarray(position, dtype=float)
            return []
        ready = self.stream.push(stamp_ns, effort, position, self._settled(stamp_ns))
        return self._with_stillness(stamp_ns, ready)

    def _with_stillness(
        self, stamp_ns: int, windows: list[WindowReady]
    ) -> list[tuple[WindowReady, bool]]:
        still = self.motion.still_at(stamp_ns) if windows else True
        return [(ready, still) for ready in windows]

    def classify_all(self, windows: list[tuple[WindowReady, bool]]) -> list[Estimate]:
        return [e for ready, still in windows if (e := self.classify(ready, still)) is not None]

    def push_wrench(self, stamp_ns: int, force: np.ndarray, torque: np.ndarray) -> list[Estimate]:
        """One wrench at the object (base frame; a wrist F/T sensor) → estimates to publish.
        It is turned into the handover frame at the newest joint state's pose."""
        if not self.wrench_topic or self.kinematics is None:
            raise ValueError("this pipeline takes its windows from joint states")
        if self.position is None:
            return []  # no pose yet: no handover frame, no window
        try:
            rotation = self.kinematics.handover_rotation(self.position)
        except ValueError:
            rotation = np.eye(3)
        sample = np.concatenate([rotation.T @ np.asarray(force), rotation.T @ np.asarray(torque)])
        ready = self.stream.push(stamp_ns, sample, None, self._settled(stamp_ns))
        return self.classify_all(self._with_stillness(stamp_ns, ready))

    def _settled(self, stamp_ns: int) -> bool:
        return self.motion.settled_at(stamp_ns)

    def classify(self, ready: WindowReady, still: bool) -> Estimate | None:
        """The estimate to publish for one window or prefix, if any (``still``: the arm was
        still as it ended)."""
        estimate = self._classify(ready)
        if estimate is None:
            return None
        if estimate.label in RECEIVE_ACTIONS and (ready.moved or not still):
            self.withheld_moving += 1
            return None
        return estimate

    def _classify(self, ready: WindowReady) -> Estimate | None:
        if ready.rule is not None:  # decided by a rule on the force (yielded.py)
            labels = self.classifier.config.labels
            probabilities = np.array([1.0 if label == ready.label else 0.0 for label in labels])
            return Estimate(ready, probabilities, labels, ready.rule)
        if ready.complete:
            labels = self.classifier.config.labels
            return self._estimate(_alone(self.classifier), labels, ready, self.model_name)
        assert self.early is not None and self.early.config.early_threshold is not None
        if self.decided_early == ready.onset_ns:
            return None
        config = self.early.config
        network = _alone(self.early) if self.growing is None else self.growing.probabilities
        estimate = self._estimate(network, config.labels, ready, config.name)
        sure = confidence(estimate.probabilities, config.labels, config.early_confidence)
        if sure < config.early_threshold:
            return None
        self.decided_early = ready.onset_ns
        return estimate

    def _estimate(
        self, network: Network, labels: list[str], ready: WindowReady, model: str
    ) -> Estimate:
        started = time.perf_counter()
        probabilities = network(ready.window)
        if self.on_inference is not None:
            self.on_inference((time.perf_counter() - started) * 1e3)
        probabilities = probabilities / probabilities.sum()  # sums to one exactly on the wire
        return Estimate(ready, probabilities, labels, model)


def _alone(classifier: Classifier) -> Network:
    return lambda window: classifier.probabilities(window[None])[0]
