"""Adversarial scenarios played against the real torque_classifier and fusion.

The scenarios' joint states (the arm's own positions, velocities and torques) are simulated
in batch by the lab's physics (sim/lab.py), one lab per robot so that its sensors' noise and
drift run on from one scenario to the next, then played live over Zenoh, as a driver would:
stamped as they go out, at 40 Hz, and never pausing (between handovers the arm stands still
and its stream goes on). One process plays every robot (:class:`Player`): its arm, its
gripper (``released``, then ``closing`` and ``pinch`` when the next handover begins,
``releasing`` once a release arrives) and a fingertip detector that sees a wrapped hand in
every frame. That is the worst case for vision: during a push the receiver's hand is on the
object too, so the torque side alone must keep the object.

A run is scored from the decisions that fusion publishes: ``keep`` scenarios must see no
release from the moment the hand grasps the object to the end; ``release`` scenarios a
release no earlier than the first sample of the receiving act's force, within
``RELEASE_TAIL_S`` of it. A run is cut shortly after its release, as a handover ends there.
"""

import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, TypeVar

import numpy as np
import zenoh

from common import keys, schemas
from sim.scenarios import KEEP, Scenario

if TYPE_CHECKING:
    from services.robot_bridge.ft_sensor import WristWrench
    from sim.lab import Lab

JOINT_PERIOD_S = 0.025
GRIPPER_PERIOD_S = 0.1  # PROTOCOL.md: ≥ 10 Hz
FRAME_PERIOD_S = 1 / 30
GAP_S = 0.5  # the hand is open between handovers (fusion is idle)
PRE_S = 2.0  # rest before each scenario's own timeline: the gap, then the grasp settles
AFTER_RELEASE_S = 0.3  # a run goes on this long after its release, the hand opening
PLAYED_SERVICES = ("robot_bridge", "gripper", "fingertip_detector")
TARE_SAMPLES = 60  # 1.5 s of the first scenario's rest (the bridge's own default is 100)
M = TypeVar("M", schemas.ActionEstimate, schemas.ReleaseDecision)


@dataclass(frozen=True)
class JointSeries:
    """One scenario's joint states as the simulated arm reports them (N × 7 each, 40 Hz)."""

    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    # When the simulated grasp lost the object (scenario time, s): the pads' force fell
    # under the grasp's minimum, as in a swing of a wrist that a push overpowered.
    object_lost_s: float | None = None
    # A wrist F/T sensor's force at the object with each joint state (N × 3, base axes), as
    # the bridge publishes it (Wrench/1): only when simulated with ``wrist_sensor``.
    wrench: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.effort)


def simulate_joint_states(
    scenarios: list[Scenario], seed: int, wrist_sensor: bool = False
) -> list[JointSeries]:
    """The joint states of each scenario in turn, ``PRE_S`` of rest first.

    Positions and velocities are the simulated arm's own, as a driver reports them: a
    push strong enough to overpower the wrist (9 N·m) swings it, and the swing back when
    the push lets go shows in the velocities, which the classifier's motion rule reads.

    ``wrist_sensor``: also the world's F/T sensor at the flange (sim/lab.py, on a noise
    stream of its own, so the joint states are the same either way), read with each joint
    state and turned into ``Wrench/1``'s force by the bridge's own code
    (services/robot_bridge/ft_sensor.py). Its tare is taken as the bridge takes it at
    start-up, on readings at rest: the first scenario's first ``TARE_SAMPLES`` (its rest
    is ``PRE_S``), which carry no wrench (NaN), as the bridge publishes none before its tare.
    """
    from services.robot_bridge.ft_sensor import WristWrench
    from sim.lab import Lab
    from sim.trial import TICK_S

    lab = Lab(camera_size=None, seed=seed)
    wrist = WristWrench(grasp="pinch", tare_samples=TARE_SAMPLES) if wrist_sensor else None
    out = []
    for scenario in scenarios:
        lab.reset(grasp="pinch")
        samples: list[tuple[np.ndarray, ...]] = []
        for _ in range(round(PRE_S / JOINT_PERIOD_S)):
            samples.append(_joint_state(lab, wrist))
            lab.step(JOINT_PERIOD_S)
        start, next_sample = lab.time, 0.0
        lost: float | None = None
        while (t := lab.time - start) < scenario.duration_s - 1e-9:
            if t >= next_sample - 1e-9:
                samples.append(_joint_state(lab, wrist))
                next_sample += JOINT_PERIOD_S
            lab.receiver_force[:] = scenario.force(t)
            lab.receiver_holding = scenario.holding(t)
            lab.step(TICK_S)
            if lost is None and lab.object_holder != "robot":
                lost = round(t, 3)
        columns = [np.asarray(column) for column in zip(*samples, strict=True)]
        wrench = columns[3] if wrist is not None else None
        out.append(JointSeries(columns[0], columns[1], columns[2], lost, wrench))
    return out


def _joint_state(lab: "Lab", wrist: "WristWrench | None") -> tuple[np.ndarray, ...]:
    position = lab.joint_positions()
    state = (position, lab.joint_velocities(), lab.joint_torques())
    if wrist is None:
        return state
    wrench = wrist(position, *lab.wrist_wrench())
    return (*state, np.full(3, np.nan) if wrench is None else wrench[0])


def simulate_torques(scenarios: list[Scenario], seed: int) -> list[np.ndarray]:
    """The joint torques alone (N × 7, 40 Hz) of :func:`simulate_joint_states`."""
    return [series.effort for series in simulate_joint_states(scenarios, seed)]


def _simulate_job(job: tuple[list[Scenario], int, bool]) -> list[JointSeries]:
    return simulate_joint_states(*job)


class Scored(ABC):
    """A run's score from its scenario, its first release and its receiving act's onset (on
    one clock): the played runs' wall clock, the world's runs' stamps."""

    scenario: Scenario

    @abstractmethod
    def times_ns(self) -> tuple[int | None, int | None]:
        """(first release, receiving onset)."""

    @property
    def outcome(self) -> str:
        """``kept``, ``released``, ``false release``, ``early release`` or ``missed``."""
        release, onset = self.times_ns()
        if self.scenario.expect == KEEP:
            return "false release" if release is not None else "kept"
        if release is None:
            return "missed"
        return "early release" if onset is None or release < onset else "released"

    @property
    def correct(self) -> bool:
        return self.outcome in ("kept", "released")

    @property
    def object_lost_s(self) -> float | None:
        """When the simulated grasp lost the object, where the run knows it."""
        return None

    @property
    def latency_ms(self) -> float | None:
        release, onset = self.times_ns()
        if self.outcome != "released" or release is None or onset is None:
            return None
        return (release - onset) / 1e6


@dataclass
class Run(Scored):
    robot: str
    scenario: Scenario
    states: JointSeries
    handover_wall_ns: int | None = None  # the gripper reported its grasp
    onset_wall_ns: int | None = None  # the receiving act's first sample went out
    release_wall_ns: int | None = None
    release_reason: str = ""
    releases: int = 0
    keeps: list[str] = field(default_factory=list)  # reasons of its action decisions that kept
    started_wall_ns: int = 0  # its first sample went out
    estimates: list[str] = field(default_factory=list)  # the classifier's, as "t label p"

    def times_ns(self) -> tuple[int | None, int | None]:
        return self.release_wall_ns, self.onset_wall_ns

    @property
    def object_lost_s(self) -> float | None:
        return self.states.object_lost_s


@dataclass
class RobotPlay:
    robot: str
    runs: list[Run]
    current: int = 0
    started: float = 0.0  # monotonic time of the current run's first sample
    sample: int = 0
    next_gripper: float = 0.0
    next_frame: float = 0.0
    grasp_sent: bool = False
    released_at: float | None = None  # monotonic
    seq: dict[str, int] = field(default_factory=dict)

    @property
    def run(self) -> Run | None:
        return self.runs[self.current] if self.current < len(self.runs) else None


class Player:
    def __init__(self, session: zenoh.Session, plays: list[RobotPlay], tick_s: float = 0.002):
        self.session = session
        self.plays = {p.robot: p for p in plays}
        self.tick_s = tick_s
        self.lock = threading.Lock()
        self.late_samples = 0  # samples that went out over 50 ms late: the player fell behind
        self.publishers: dict[tuple[str, str], zenoh.Publisher] = {}
        self.tokens = [
            session.liveliness().declare_token(keys.alive_key(p.robot, s))
            for p in plays
            for s in PLAYED_SERVICES
        ]
        self.subscriber = session.declare_subscriber(f"{keys.ROOT}/*/decision", self._on_decision)
        self.estimates = session.declare_subscriber(f"{keys.ROOT}/*/action", self._on_estimate)

    def _received(self, sample: zenoh.Sample, kind: type[M]) -> tuple[M, RobotPlay] | None:
        """The message and the robot it names, if it decodes and the robot is played."""
        try:
            message = schemas.decode(sample.payload.to_bytes(), kind)
        except schemas.SchemaError:
            return None
        play = self.plays.get(message.robot)
        return None if play is None else (message, play)

    def _on_estimate(self, sample: zenoh.Sample) -> None:
        """Kept for the report: what the classifier said, on the run's own timeline."""
        if (received := self._received(sample, schemas.ActionEstimate)) is None:
            return
        estimate, play = received
        with self.lock:
            run = play.run
            if run is None or not run.started_wall_ns:
                return
            onset = (estimate.onset_ns - run.started_wall_ns) / 1e9 - PRE_S
            kind = "window" if estimate.complete else "early"
            p = estimate.probs.get(estimate.label, 0.0)
            run.estimates.append(f"{onset:+.2f}s {estimate.label} {p:.2f} {kind}")

    def _on_decision(self, sample: zenoh.Sample) -> None:
        arrived = time.time_ns()
        if (received := self._received(sample, schemas.ReleaseDecision)) is None:
            return
        decision, play = received
        with self.lock:
            run = play.run
            if run is None or run.handover_wall_ns is None:
                return
            if not decision.release:
                if decision.action is not None:
                    run.keeps.append(decision.reason)
                return
            run.releases += 1
            if run.release_wall_ns is None:
                run.release_wall_ns = arrived
                run.release_reason = decision.reason
                play.released_at = time.monotonic()

    def _put(self, play: RobotPlay, topic: str, message_type: type, **fields: object) -> None:
        key = (play.robot, topic)
        publisher = self.publishers.get(key)
        if publisher is None:
            publisher = self.session.declare_publisher(keys.topic_key(play.robot, topic))
            self.publishers[key] = publisher
        seq = play.seq.get(topic, 0)
        play.seq[topic] = seq + 1
        fields.setdefault("stamp_ns", time.time_ns())
        publisher.put(schemas.encode(message_type(seq=seq, robot=play.robot, **fields)))

    def _gripper(self, play: RobotPlay, elapsed: float, run: Run) -> None:
        if elapsed < GAP_S:
            grasp, holding = "released", False
        elif play.released_at is not None:
            grasp, holding = "releasing", False
        elif not play.grasp_sent:
            grasp, holding = "closing", True
        else:
            grasp, holding = "pinch", True
        self._put(play, "gripper/state", schemas.GripperState, joints=[0.0] * 7, grasp=grasp,
                  holding=holding)  # fmt: skip
        if grasp == "closing":
            play.grasp_sent = True
        elif grasp == "pinch" and run.handover_wall_ns is None:
            with self.lock:
                run.handover_wall_ns = time.time_ns()

    def _frame(self, play: RobotPlay) -> None:
        # The detector's output, 20 ms after its frame: stamped, as PROTOCOL.md asks, with
        # the frame's acquisition time, not the time it is published.
        stamp = time.time_ns() - 20_000_000
        self._put(
            play,
            "fingertips",
            schemas.FingertipDetections,
            stamp_ns=stamp,
            frame_stamp_ns=stamp,
            boxes=[[5.0, 5.0, 9.0, 9.0, 0.9, float(j == 0)] for j in range(4)],
            points=[[0.0, 0.0, 0.3]] * 4,
            grasped=True,
            model="scenario-player",
        )

    def _step(self, play: RobotPlay, now: float) -> None:
        run = play.run
        if run is None:
            return
        elapsed = now - play.started
        if elapsed >= play.next_gripper:
            self._gripper(play, elapsed, run)
            play.next_gripper += GRIPPER_PERIOD_S
        if elapsed >= play.next_frame:
            self._frame(play)
            play.next_frame += FRAME_PERIOD_S
        due = play.sample * JOINT_PERIOD_S
        cut = play.released_at is not None and now - play.released_at >= AFTER_RELEASE_S
        if elapsed >= due:
            if play.sample >= len(run.states) or cut:
                self._next_run(play, now)
                return
            if elapsed - due > 0.05:
                self.late_samples += 1
            if play.sample == 0:
                with self.lock:
                    run.started_wall_ns = time.time_ns()
            onset = run.scenario.receiving_onset_s
            if onset is not None and run.onset_wall_ns is None and due >= PRE_S + onset - 1e-9:
                with self.lock:
                    run.onset_wall_ns = time.time_ns()
            stamp = time.time_ns()
            self._put(
                play,
                "joint_states",
                schemas.JointState,
                stamp_ns=stamp,
                name=list(schemas.JOINT_NAMES),
                position=run.states.position[play.sample].tolist(),
                velocity=run.states.velocity[play.sample].tolist(),
                effort=run.states.effort[play.sample].tolist(),
            )
            wrench = run.states.wrench
            if wrench is not None and not np.isnan(wrench[play.sample, 0]):
                self._put(play, "wrench", schemas.Wrench, stamp_ns=stamp,
                          force=wrench[play.sample].tolist(), torque=[0.0] * 3,
                          source="ft_sensor")  # fmt: skip
            play.sample += 1

    def _next_run(self, play: RobotPlay, now: float) -> None:
        with self.lock:
            play.current += 1
            play.released_at = None
        play.started, play.sample = now, 0
        play.next_gripper = play.next_frame = 0.0
        play.grasp_sent = False

    def run(self, stop: threading.Event) -> None:
        started = time.monotonic()
        for index, play in enumerate(self.plays.values()):  # staggered starts
            play.started = started + index * JOINT_PERIOD_S / len(self.plays)
        while not stop.is_set() and any(p.run is not None for p in self.plays.values()):
            now = time.monotonic()
            for play in self.plays.values():
                if now >= play.started:
                    self._step(play, now)
            time.sleep(self.tick_s)

    def runs(self) -> list[Run]:
        return [r for p in self.plays.values() for r in p.runs[: p.current]]

    def close(self) -> None:
        self.subscriber.undeclare()
        self.estimates.undeclare()
        for token in self.tokens:
            token.undeclare()
        for publisher in self.publishers.values():
            publisher.undeclare()
