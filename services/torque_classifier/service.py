"""The torque_classifier service: joint states in, onset windows and actions out.

Joint states are cut into windows, and the windows classified, on the thread that delivers
them (with one subscription per topic, all robots' arrive on one thread: common/service.py,
common/drain.py). There is no thread of its own for the network, on purpose: torch gives
the GIL up in every operator and takes it back after, and beside a thread busy with joint
states each taking back waited up to the switch interval. At 100 robots one inference took
a median 0.8 ms on a classify thread, against 0.12 ms alone; its queue grew to 880 windows
and estimates came up to 0.4 s late, while the joint states it held the GIL from backed up
too (issue 18, docs/measured.md). On one thread the network's 0.6 ms is paid where it falls.
The early model, which classifies an act's prefix at every joint state until it is sure,
computes each prefix's new columns only (prefixes.py): about a third of a whole pass.

Of the joint states waiting, those of robots with an estimate due (a window open whose
early decision is still to come or that is about to be complete: ``RobotPipeline.
estimate_due``) are delivered first, each robot's in order, the others' within 25 ms
(common/drain.py's ``Backlog``). At 100 robots acting as a herd, 4 % of the joint states
were such robots', and they had waited behind the other 96 % for the whole backlog.
"""

import functools
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from common import schemas
from common.counters import RollingStats, Seen, StampRule
from common.motion import MotionRule
from common.service import Service
from common.session import ZenohSettings
from common.vocabulary import HOLDING_GRASPS
from services.torque_classifier.model import Classifier
from services.torque_classifier.pipeline import Estimate, RobotPipeline, model_rule
from services.torque_classifier.stream import WindowReady

MODELS = Path(__file__).resolve().parent / "models"
# The default: the wrench at the object, any pose (wrench.py, issue 16).
DEFAULT_MODEL = MODELS / "wrench.pt"
DEFAULT_EARLY_MODEL = MODELS / "wrench-early.pt"
DEFAULT_WRENCH_MODEL, DEFAULT_WRENCH_EARLY = DEFAULT_MODEL, DEFAULT_EARLY_MODEL
# The thesis's network on raw joint torques, one pose: --model models/fcn.pt.
THESIS_MODEL = MODELS / "fcn.pt"
THESIS_EARLY_MODEL = MODELS / "fcn-early.pt"


class TorqueClassifier(Service):
    def __init__(
        self,
        robots: list[str],
        settings: ZenohSettings,
        *,
        model_path: Path = DEFAULT_MODEL,
        early_model_path: Path | None = None,
        onset_scale: float = 1.0,
        motion_rule: MotionRule | None = None,
        wrench_topic: bool = False,
    ) -> None:
        super().__init__("torque_classifier", robots, settings)
        if not onset_scale > 0:
            raise ValueError(f"onset_scale must be positive, got {onset_scale}")
        self.classifier = Classifier.load(model_path)
        self.early = Classifier.load(early_model_path) if early_model_path else None
        if self.early is not None and self.early.config.early_threshold is None:
            raise ValueError(f"{early_model_path} is not an early-decision model")
        config = self.classifier.config
        self.model_name = f"{config.name}-{config.layout}"
        self.onset_rule = model_rule(config, onset_scale)
        self.inference_ms = RollingStats()  # each pass of a network, prefixes' included
        self.pipelines = {
            robot: RobotPipeline(
                self.classifier,
                self.early,
                onset_scale,
                motion_rule or MotionRule(),
                wrench_topic,
                on_inference=self.inference_ms.add,
            )
            for robot in robots
        }
        self.wrench_topic = wrench_topic
        self.locks = {robot: threading.Lock() for robot in robots}
        self.windows = 0
        self.early_decisions = 0
        self.holding = dict.fromkeys(robots, False)
        self.handovers = 0  # grasps that began a handover (each forgets the last act)

    def setup(self) -> None:
        self.window_pubs = {r: self.publisher(r, "torque/window") for r in self.robots}
        self.action_pubs = {r: self.publisher(r, "action") for r in self.robots}

        def each(handler: Any) -> dict[str, Any]:
            return {robot: functools.partial(handler, robot) for robot in self.robots}

        self.subscribe_topic(
            "joint_states",
            each(self._on_joint_state),
            stamp_rule=StampRule.UNCHECKED,
            first=None if self.wrench_topic else self._estimate_due,
        )
        if self.wrench_topic:
            self.subscribe_topic("wrench", each(self._on_wrench), stamp_rule=StampRule.SAMPLES)
        self.subscribe_topic("gripper/state", each(self._on_gripper))

    def _estimate_due(self, robot: str) -> bool:
        """Whether a robot's joint states go before others' in a backlog: an estimate a
        release may wait on is due (read without the robot's lock: it only orders them)."""
        return self.pipelines[robot].estimate_due

    def _on_gripper(self, robot: str, key: str, state: schemas.GripperState) -> None:
        """A grasp that begins to hold is a new handover: the stream forgets the last act."""
        holding = state.holding and state.grasp in HOLDING_GRASPS
        with self.locks[robot]:
            if holding and not self.holding[robot]:
                self.pipelines[robot].new_handover()
                self.handovers += 1
            self.holding[robot] = holding

    def _on_wrench(self, robot: str, key: str, wrench: schemas.Wrench) -> None:
        with self.locks[robot]:
            estimates = self.pipelines[robot].push_wrench(
                wrench.stamp_ns, np.asarray(wrench.force), np.asarray(wrench.torque)
            )
        for estimate in estimates:
            self._publish(robot, estimate)

    def _on_joint_state(self, robot: str, key: str, state: schemas.JointState) -> None:
        with self.locks[robot]:
            pipeline = self.pipelines[robot]
            seen = self.take_sample(key, state)
            if seen is None:
                return
            if seen is Seen.RESTARTED:
                self.log.info("%s: joint states restarted (seq 0, clock back)", robot)
                pipeline.restart()
            windows = pipeline.windows(
                state.stamp_ns,
                np.asarray(state.position),
                np.asarray(state.velocity),
                np.asarray(state.effort),
            )
        if windows:
            self._classify(robot, windows)

    def _classify(self, robot: str, windows: list[tuple[WindowReady, bool]]) -> None:
        """Classify and publish (outside the robot's lock: the gripper's handler, on its own
        thread with one robot, only ever needs the stream)."""
        try:
            estimates = self.pipelines[robot].classify_all(windows)
        except Exception as error:
            self.counters.note_error(f"{robot}: classification failed: {error!r}")
            self.log.exception("classification for %s failed", robot)
            return
        for estimate in estimates:
            self._publish(robot, estimate)

    def _publish(self, robot: str, estimate: Estimate) -> None:
        ready, probabilities, labels = estimate.ready, estimate.probabilities, estimate.labels
        if not self.wrench_topic:  # torque/window carries joint torques, which it has not
            self.window_pubs[robot].publish(
                stamp_ns=ready.end_ns,
                onset_ns=ready.onset_ns,
                rate_hz=self.classifier.config.rate_hz,
                joints=list(schemas.JOINT_NAMES),
                effort=ready.effort.tolist(),
                complete=ready.complete,
            )
        self.action_pubs[robot].publish(
            stamp_ns=ready.end_ns,
            onset_ns=ready.onset_ns,
            window_end_ns=ready.end_ns,
            label=estimate.label,
            probs=dict(zip(labels, map(float, probabilities), strict=True)),
            complete=ready.complete,
            model=self.model_name if ready.complete and ready.rule is None else estimate.model,
            latency_ms=max(0.0, (time.time_ns() - ready.end_ns) / 1e6),
        )
        if ready.complete:
            self.windows += 1
        else:
            self.early_decisions += 1
        self.log.info(
            "%s: %s (p=%.2f, %s) for the onset at %d",
            robot,
            estimate.label,
            float(probabilities.max()),
            "window" if ready.complete else "early",
            ready.onset_ns,
        )

    def status_extra(self) -> dict[str, Any]:
        pipelines = self.pipelines
        return {
            "model": self.model_name,
            "model_inputs": self.classifier.config.inputs,
            "wrench_topic": self.wrench_topic,
            "onset_rule": self.onset_rule.to_dict(),
            "windows": self.windows,
            "early_decisions": self.early_decisions,
            "handovers": self.handovers,
            "early_model": self.early is not None,
            "restarts": {r: p.stream.restarts for r, p in pipelines.items()},
            # grid points moved back to a joint state that came early (stream.py's REPHASE)
            "grid_rephased": {r: p.stream.rephased for r, p in pipelines.items()},
            # changes back towards the last act's baseline, not taken as onsets (stream.py)
            "onset_returns": {r: p.stream.returns for r, p in pipelines.items()},
            "onset_continuations": {r: p.stream.continuations for r, p in pipelines.items()},
            "onset_tails": {r: p.stream.tails for r, p in pipelines.items()},
            # windows cut for an act that began inside the last one and outlasted it
            "onset_outlasting": {r: p.stream.outlasting for r, p in pipelines.items()},
            # pulls named by the force once a wrist that yielded to a push stood still again
            "held_after_yield": {r: p.stream.yielded for r, p in pipelines.items()},
            # receive estimates withheld because the arm moved (pipeline.py)
            "withheld_moving": {r: p.withheld_moving for r, p in pipelines.items()},
            "arm_moving": {r: p.motion.moving for r, p in pipelines.items()},
            "inference_ms_p99": self.inference_ms.percentile(0.99),
            # joint states delivered ahead of others' that came before them: a robot's
            # whose estimate was due, in a backlog (common/drain.py)
            "served_first": self._sample_drain.served_first if self._sample_drain else 0,
        }
