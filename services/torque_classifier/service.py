"""The torque_classifier service: joint states in, onset windows and actions out."""

import functools
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from common import keys, schemas
from common.service import RollingStats, Service
from common.session import ZenohSettings
from services.torque_classifier.model import MIN_PREFIX, Classifier
from services.torque_classifier.stream import RobotStream, WindowReady

DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "fcn.pt"
DEFAULT_EARLY_MODEL = DEFAULT_MODEL.with_name("fcn-early.pt")


class TorqueClassifier(Service):
    def __init__(
        self,
        robots: list[str],
        settings: ZenohSettings,
        *,
        model_path: Path = DEFAULT_MODEL,
        early_model_path: Path | None = None,
        onset_scale: float = 1.0,
    ) -> None:
        super().__init__("torque_classifier", robots, settings)
        from services.torque_classifier.onset import DEFAULT_RULE, OnsetRule

        if not onset_scale > 0:
            raise ValueError(f"onset_scale must be positive, got {onset_scale}")
        self.classifier = Classifier.load(model_path)
        self.early = Classifier.load(early_model_path) if early_model_path else None
        if self.early is not None and self.early.config.early_threshold is None:
            raise ValueError(f"{early_model_path} is not an early-decision model")
        config = self.classifier.config
        self.model_name = f"{config.name}-{config.layout}"
        # The rule the model's training windows were cut with; older checkpoints: the default.
        rule = OnsetRule.from_dict(config.onset) if config.onset else DEFAULT_RULE
        self.onset_rule = rule.scaled(onset_scale)
        prefixes = MIN_PREFIX if self.early is not None else None
        self.streams = {
            robot: RobotStream(self.onset_rule, config.rate_hz, config.window, prefixes)
            for robot in robots
        }
        self.locks = {robot: threading.Lock() for robot in robots}
        self.decided_early: dict[str, int] = {}  # robot → the onset decided early
        self.windows = 0
        self.early_decisions = 0
        self.inference_ms = RollingStats()

    def setup(self) -> None:
        self.window_pubs = {r: self.publisher(r, "torque/window") for r in self.robots}
        self.action_pubs = {r: self.publisher(r, "action") for r in self.robots}
        for robot in self.robots:
            self.subscribe(
                keys.topic_key(robot, "joint_states"),
                functools.partial(self._on_joint_state, robot),
                check_stamps=False,
            )

    def _on_joint_state(self, robot: str, key: str, state: schemas.JointState) -> None:
        with self.locks[robot]:
            stream = self.streams[robot]
            problem, restarted = self.stamps.check_or_restart(key, state.stamp_ns, state.seq)
            if problem is not None:
                self.reject(key, "stamp", problem)
                return
            if restarted:
                self.log.info("%s: joint states restarted (seq 0, clock back)", robot)
                stream.restart()
            ready = stream.push(state.stamp_ns, np.asarray(state.effort))
        for window in ready:
            self._classify(robot, window)

    def _classify(self, robot: str, ready: WindowReady) -> None:
        if not ready.complete:
            self._classify_early(robot, ready)
            return
        probabilities = self._probabilities(self.classifier, ready.window)
        self._publish(robot, ready, probabilities, self.classifier, self.model_name)
        self.windows += 1

    def _classify_early(self, robot: str, ready: WindowReady) -> None:
        assert self.early is not None and self.early.config.early_threshold is not None
        if self.decided_early.get(robot) == ready.onset_ns:
            return
        probabilities = self._probabilities(self.early, ready.window)
        if probabilities.max() < self.early.config.early_threshold:
            return
        self.decided_early[robot] = ready.onset_ns
        self._publish(robot, ready, probabilities, self.early, "fcn-early")
        self.early_decisions += 1

    def _probabilities(self, classifier: Classifier, window: np.ndarray) -> np.ndarray:
        started = time.perf_counter()
        probabilities = classifier.probabilities(window[None])[0]
        self.inference_ms.add((time.perf_counter() - started) * 1e3)
        return probabilities / probabilities.sum()  # sums to one exactly on the wire

    def _publish(
        self,
        robot: str,
        ready: WindowReady,
        probabilities: np.ndarray,
        classifier: Classifier,
        model: str,
    ) -> None:
        labels = classifier.config.labels
        best = int(np.argmax(probabilities))
        self.window_pubs[robot].publish(
            stamp_ns=ready.end_ns,
            onset_ns=ready.onset_ns,
            rate_hz=classifier.config.rate_hz,
            joints=list(schemas.JOINT_NAMES),
            effort=ready.window.tolist(),
            complete=ready.complete,
        )
        self.action_pubs[robot].publish(
            stamp_ns=ready.end_ns,
            onset_ns=ready.onset_ns,
            window_end_ns=ready.end_ns,
            label=labels[best],
            probs=dict(zip(labels, map(float, probabilities), strict=True)),
            complete=ready.complete,
            model=model,
            latency_ms=max(0.0, (time.time_ns() - ready.end_ns) / 1e6),
        )
        kind = "window" if ready.complete else "early"
        self.log.info(
            "%s: %s (p=%.2f, %s) for the onset at %d",
            robot,
            labels[best],
            probabilities[best],
            kind,
            ready.onset_ns,
        )

    def status_extra(self) -> dict[str, Any]:
        return {
            "model": self.model_name,
            "onset_rule": self.onset_rule.to_dict(),
            "windows": self.windows,
            "early_decisions": self.early_decisions,
            "early_model": self.early is not None,
            "restarts": {r: s.restarts for r, s in self.streams.items()},
            # changes back towards the last act's baseline, not taken as onsets (stream.py)
            "onset_returns": {r: s.returns for r, s in self.streams.items()},
            "onset_continuations": {r: s.continuations for r, s in self.streams.items()},
            "inference_ms_p99": self.inference_ms.percentile(0.99),
        }
