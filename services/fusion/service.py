"""The fusion service: the Zenoh edge of the release state machine."""

import functools
import threading
import time
from typing import Any

import zenoh

from common import keys, schemas
from common.counters import RollingStats, Seen, StampRule
from common.service import Service
from common.session import ZenohSettings
from services.fusion.config import FusionConfig
from services.fusion.evidence import Decision
from services.fusion.force import ForceMonitor
from services.fusion.machine import ReleaseMachine
from services.fusion.policies import POLICY_TABLE

# The streams of samples, one per instant; joint states are checked by ``_feed`` itself, to
# let a restarted robot's clock through.
STAMP_RULES = {"joint_states": StampRule.UNCHECKED, "wrench": StampRule.SAMPLES}


class Fusion(Service):
    def __init__(self, robots: list[str], settings: ZenohSettings, config: FusionConfig) -> None:
        super().__init__("fusion", robots, settings)
        self.config = config
        self.row = row = POLICY_TABLE[config.policy]
        self.machines = {
            robot: ReleaseMachine(
                config,
                ForceMonitor.for_gen3(config.force) if row.uses("force") else None,
            )
            for robot in robots
        }
        self.locks = {robot: threading.Lock() for robot in robots}
        self.joint_keys = {robot: keys.topic_key(robot, "joint_states") for robot in robots}
        self.last_reason: dict[str, str] = {}
        self.overhead_ms = RollingStats()  # publication − newest evidence stamp (wall clock)
        self.processing_ms = RollingStats()  # publication − arrival of the input that decided
        self.streams = set(row.topics)
        if config.push_guard_source == "wrench" and any(
            m.push_guard for m in self.machines.values()
        ):
            self.streams.add("wrench")

    def setup(self) -> None:
        self.decision_pubs = {r: self.publisher(r, "decision") for r in self.robots}
        self.command_pubs = {r: self.publisher(r, "gripper/command") for r in self.robots}
        inputs = {  # topic → the machine's method that takes it
            "gripper/state": "gripper",
            "joint_states": "joint_state",
            "action": "action",
            "fingertips": "fingertips",
            "wrench": "wrench",
        }
        for topic in sorted(self.streams):
            handlers = {
                robot: functools.partial(self._feed, robot, getattr(machine, inputs[topic]))
                for robot, machine in self.machines.items()
            }
            self.subscribe_topic(
                topic,
                handlers,
                stamp_rule=STAMP_RULES.get(topic, StampRule.EVENTS),
                urgent=topic in self.row.decisive_topics,
            )
        for robot in self.robots:
            self.liveliness_subscriber(
                f"{keys.robot_prefix(robot)}/alive/*",
                functools.partial(self._on_alive, robot),
            )

    def _on_alive(self, robot: str, sample: zenoh.Sample) -> None:
        service = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.locks[robot]:
            self.machines[robot].liveliness(service, sample.kind == zenoh.SampleKind.PUT)

    def _feed(self, robot: str, handler: Any, _key: str, message: schemas.Message) -> None:
        arrival = time.monotonic_ns()
        with self.locks[robot]:
            if isinstance(message, schemas.JointState):
                key = self.joint_keys[robot]
                seen = self.take_sample(key, message)
                if seen is None:
                    return
                if seen is Seen.RESTARTED:
                    self.machines[robot].now_ns = None  # a new robot clock
                    self.machines[robot].delivery.reset()
            decisions = handler(message, arrival)
            for decision in decisions:
                self._publish(robot, decision, arrival)

    def reject(self, key: str, category: str, reason: str) -> None:
        super().reject(key, category, reason)
        parts = key.split("/")
        robot, stream = (parts[1], "/".join(parts[2:])) if len(parts) > 2 else ("", "")
        if robot not in self.machines or stream not in self.streams:
            return
        arrival = time.monotonic_ns()
        with self.locks[robot]:
            for decision in self.machines[robot].malformed(
                stream, f"{category}: {reason}", arrival
            ):
                self._publish(robot, decision, arrival)

    def _publish(self, robot: str, decision: Decision, arrival_ns: int) -> None:
        message = self.decision_pubs[robot].publish(policy=self.config.policy, **decision.fields())
        if decision.release:
            self.command_pubs[robot].publish(
                stamp_ns=time.time_ns(),
                command="release",
                decision_seq=message.seq,
                issuer=f"fusion/{self.config.policy}",
            )
        published_wall, published = time.time_ns(), time.monotonic_ns()
        evidence = [s for k, s in decision.evidence_stamps.items() if k != "gripper/state"]
        self.overhead_ms.add((published_wall - max(evidence)) / 1e6)
        self.processing_ms.add((published - arrival_ns) / 1e6)
        self.last_reason[robot] = decision.reason
        log = self.log.info if decision.release or decision.trigger != "input" else self.log.debug
        log(
            "%s: decision %d (handover %d): %s",
            robot,
            message.seq,
            decision.handover,
            decision.reason,
        )

    def status_extra(self) -> dict[str, Any]:
        return {
            "policy": self.config.policy,
            "push_guard_source": self.config.push_guard_source,
            "state": {r: m.state for r, m in self.machines.items()},
            "handover": {r: m.handover for r, m in self.machines.items()},
            "decisions": {r: dict(m.counts) for r, m in self.machines.items()},
            "alive": {r: sorted(m.alive) for r, m in self.machines.items()},
            "last_reason": dict(self.last_reason),
            "camera_skew_ms": {r: m.camera_skew_ms() for r, m in self.machines.items()},
            "overhead_ms_p50": self.overhead_ms.percentile(0.5),
            "overhead_ms_p99": self.overhead_ms.percentile(0.99),
            "processing_ms_p99": self.processing_ms.percentile(0.99),
        }
