"""Part A's fusion trials on the varied lab, through the real services over Zenoh.

Each trial of a population (the keys, labs and sensors of :mod:`tools.action_trials`, the
very trials ``handover actions evaluate`` scores) is first run in the varied lab in a worker
process, with the wrist camera rendered every ``1 / camera_rate_hz``. That is the physics up
to the decision, in open loop: the lab's hand does not open when fusion says so, and nothing
after a decision is scored. The trial is then played in real time as one robot's PROTOCOL.md
topics: ``joint_states`` at the sensor's own stamps (its rate, jitter and drops), the
camera's ``camera/color`` (JPEG), ``camera/depth`` and ``camera/info``, and ``gripper/state``
at 10 Hz holding a power grasp, with the liveliness tokens of the robot's bridge and gripper.
Real ``torque_classifier``, ``fingertip_detector`` and ``fusion --policy fusion`` processes
decide. Several robots play at once, each its own trials one after another, with
:data:`GAP_S` between them in which the hand is empty (fusion's handover ends; the joint
states pause, so the classifier's stream starts afresh, as each offline trial does).

A trial is scored as LAB.md §5 has it. A receiving act (hold, pull, pull-up) must be
released after its true onset. Any other act must not be released before its act has ended
plus 2 s. A release before the onset, on an act that gives nothing, or while the arm moves
is a false release.
"""

import contextlib
import json
import multiprocessing
import os
import queue
import subprocess
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import zenoh

from common import keys, schemas
from common.session import ZenohSettings, flush_session, open_session
from sim.variation import draw
from tools.action_trials import TrialKey
from tools.fusion_scoring import LATE_S, FusionTrialResult, PlayableTrial, judge
from tools.launcher import handover_command

GAP_S = 0.6  # between two trials of a robot: the hand is empty
GRIPPER_PERIOD_S = 0.1  # PROTOCOL.md: at least 10 Hz
INFO_PERIOD_S = 1.0  # camera/info: 1 Hz, as the bridge sends it
GRACE_S = 0.4  # after a trial's last sample: decisions still in flight are counted
JPEG_QUALITY = 90
SERVICES = ("torque_classifier", "fingertip_detector", "fusion")
PREPARE_TIMEOUT_S = 120.0  # every robot idle this long: the workers are stuck


_varied: Any = None


def prepare(task: tuple[TrialKey, float]) -> PlayableTrial:
    """The trial run in this process's varied lab, its frames encoded as a camera sends them."""
    global _varied
    from sim.receiver import plan_trial, subject
    from sim.varied import VariedLab, run_varied_trial

    key, camera_rate_hz = task
    if _varied is None:
        _varied = VariedLab(camera_size=(424, 240))
    variation = draw(frozenset(key.families), key.name, _varied.kinematics)
    trial = plan_trial(subject(key.subject), key.action, key.index, full_ranges=variation.full_acts)
    recording = run_varied_trial(_varied, trial, variation, key.seed, camera_rate_hz=camera_rate_hz)
    intrinsics = _varied.lab.intrinsics()
    jpegs = [
        cv2.imencode(".jpg", colour[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])[
            1
        ].tobytes()
        for colour, _ in recording.frames
    ]
    return PlayableTrial(
        name=key.name,
        action=key.action,
        onset_s=recording.onset_s,
        act_end_s=recording.act_end_s,
        motion_start_s=recording.motion_start_s,
        motion_end_s=recording.motion_end_s,
        duration_s=recording.duration_s,
        stamps_s=recording.stamps_s,
        position=recording.position,
        velocity=recording.velocity,
        effort=recording.effort,
        frame_times_s=list(recording.frame_times_s),
        jpegs=jpegs,
        depths=[depth.astype("<u2").tobytes() for _, depth in recording.frames],
        size=(intrinsics.width, intrinsics.height),
        intrinsics=(intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy),
    )


@dataclass
class _Robot:
    name: str
    trial: PlayableTrial | None = None
    phase: str = "idle"  # idle (waiting for a trial), gap, act
    started: float = 0.0  # monotonic, of the phase
    wall_start_ns: int = 0  # the act's time 0 on the wall clock
    sample: int = 0
    frame: int = 0
    next_gripper: float = 0.0
    next_info: float = 0.0
    release_ns: int | None = None
    release_reason: str | None = None
    decisions: int = 0
    keep_reasons: Counter[str] = field(default_factory=Counter)
    late: int = 0
    seq: Counter[str] = field(default_factory=Counter)


class Player:
    """Plays trials from ``source`` on ``robots`` until it runs dry; scores each."""

    def __init__(
        self, session: zenoh.Session, robots: list[str], source: "queue.Queue[Any]"
    ) -> None:
        self.session = session
        self.robots = {name: _Robot(name) for name in robots}
        self.source = source
        self.results: list[FusionTrialResult] = []
        self.lock = threading.Lock()
        self.exhausted = False
        self.publishers: dict[tuple[str, str], zenoh.Publisher] = {}
        self.tokens = [
            session.liveliness().declare_token(keys.alive_key(r, s))
            for r in robots
            for s in ("robot_bridge", "gripper")
        ]
        self.subscriber = session.declare_subscriber(f"{keys.ROOT}/*/decision", self._on_decision)

    def _on_decision(self, sample: zenoh.Sample) -> None:
        arrived = time.time_ns()
        decision = schemas.decode(sample.payload.to_bytes(), schemas.ReleaseDecision)
        with self.lock:
            robot = self.robots.get(decision.robot)
            if robot is None or robot.phase != "act":
                return
            robot.decisions += 1
            if not decision.release:
                robot.keep_reasons[decision.reason] += 1
            elif robot.release_ns is None:
                robot.release_ns, robot.release_reason = arrived, decision.reason

    def _put(self, robot: _Robot, topic: str, **fields: Any) -> None:
        publisher = self.publishers.get((robot.name, topic))
        if publisher is None:
            publisher = self.session.declare_publisher(
                keys.topic_key(robot.name, topic),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            self.publishers[(robot.name, topic)] = publisher
        message = keys.TOPICS[topic](robot=robot.name, seq=robot.seq[topic], **fields)
        robot.seq[topic] += 1
        publisher.put(schemas.encode(message))

    def _gripper(self, robot: _Robot, grasp: str, holding: bool) -> None:
        self._put(robot, "gripper/state", stamp_ns=time.time_ns(), joints=[0.0] * 7,
                  grasp=grasp, holding=holding)  # fmt: skip

    def _start(self, robot: _Robot, now: float) -> None:
        robot.phase, robot.started = "act", now
        robot.wall_start_ns = time.time_ns()
        robot.sample = robot.frame = robot.decisions = robot.late = 0
        robot.next_gripper = robot.next_info = 0.0
        robot.release_ns = robot.release_reason = None
        robot.keep_reasons = Counter()
        self._gripper(robot, "closing", True)

    def _finish(self, robot: _Robot, now: float) -> None:
        trial = robot.trial
        assert trial is not None
        release_s = (
            None if robot.release_ns is None else (robot.release_ns - robot.wall_start_ns) / 1e9
        )
        success, false_release, moving = judge(trial, release_s)
        after = (
            None
            if release_s is None or trial.onset_s is None
            else round((release_s - trial.onset_s) * 1e3, 1)
        )
        self.results.append(
            FusionTrialResult(
                trial.name,
                trial.action,
                release_s is not None,
                success,
                false_release,
                after,
                robot.release_reason,
                moving,
                robot.late,
                robot.decisions,
                dict(robot.keep_reasons),
            )
        )
        robot.trial, robot.phase, robot.started, robot.next_gripper = None, "gap", now, 0.0

    def _step(self, robot: _Robot, now: float) -> None:
        elapsed = now - robot.started
        if robot.phase == "idle":
            if self.exhausted:
                return
            try:
                item = self.source.get_nowait()
            except queue.Empty:
                return
            if item is None:
                self.exhausted = True
                return
            robot.trial, robot.phase, robot.started, robot.next_gripper = item, "gap", now, 0.0
            return
        if robot.phase == "gap":
            if elapsed >= GAP_S and robot.trial is not None:
                self._start(robot, now)
            elif elapsed >= GAP_S:
                robot.phase = "idle"
            elif elapsed >= robot.next_gripper:
                self._gripper(robot, "released", False)
                robot.next_gripper += GRIPPER_PERIOD_S
            return
        trial = robot.trial
        assert trial is not None
        with self.lock:
            released = robot.release_ns is not None
        if elapsed >= robot.next_gripper:
            self._gripper(robot, "releasing" if released else "power", not released)
            robot.next_gripper += GRIPPER_PERIOD_S
        if elapsed >= robot.next_info:
            fx, fy, cx, cy = trial.intrinsics
            self._put(robot, "camera/info", stamp_ns=time.time_ns(), width=trial.size[0],
                      height=trial.size[1], fx=fx, fy=fy, cx=cx, cy=cy, depth_scale=0.001,
                      frame="camera_color_optical")  # fmt: skip
            robot.next_info += INFO_PERIOD_S
        while robot.frame < len(trial.jpegs) and elapsed >= trial.frame_times_s[robot.frame]:
            stamp = robot.wall_start_ns + round(trial.frame_times_s[robot.frame] * 1e9)
            width, height = trial.size
            self._put(robot, "camera/color", stamp_ns=stamp, format="jpeg", width=width,
                      height=height, data=trial.jpegs[robot.frame])  # fmt: skip
            self._put(robot, "camera/depth", stamp_ns=stamp, width=width, height=height,
                      encoding="16UC1", data=trial.depths[robot.frame])  # fmt: skip
            robot.frame += 1
        while robot.sample < len(trial.stamps_s) and elapsed >= trial.stamps_s[robot.sample]:
            i = robot.sample
            if elapsed - trial.stamps_s[i] > LATE_S:
                robot.late += 1
            self._put(
                robot,
                "joint_states",
                stamp_ns=robot.wall_start_ns + round(trial.stamps_s[i] * 1e9),
                name=list(schemas.JOINT_NAMES),
                position=trial.position[i].tolist(),
                velocity=trial.velocity[i].tolist(),
                effort=trial.effort[i].tolist(),
            )
            robot.sample += 1
        if released or elapsed >= trial.duration_s + GRACE_S:
            # A release ends the handover; its grace lets a decision already sent arrive.
            with self.lock:
                self._finish(robot, now)

    def run(self, stop: threading.Event, tick_s: float = 0.001) -> None:
        starts = {name: i * GAP_S / len(self.robots) for i, name in enumerate(self.robots)}
        began = last_busy = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            busy = False
            for name, robot in self.robots.items():
                if now - began >= starts[name]:
                    self._step(robot, now)
                busy = busy or robot.phase != "idle"
            if self.exhausted and not busy:
                return
            if busy:
                last_busy = now
            elif now - last_busy > PREPARE_TIMEOUT_S:
                raise TimeoutError(f"no trial was prepared in {PREPARE_TIMEOUT_S:.0f} s")
            time.sleep(tick_s)

    def close(self) -> None:
        self.subscriber.undeclare()
        flush_session(self.session)
        for token in self.tokens:
            token.undeclare()
        for publisher in self.publishers.values():
            publisher.undeclare()


def _behind_the_players() -> None:
    """Preparing a trial must not starve the one being played: its samples would go late."""
    os.nice(10)


def _feed(keys_: list[TrialKey], camera_rate_hz: float, workers: int, out: "queue.Queue[Any]",
          stop: threading.Event, errors: list[BaseException]) -> None:  # fmt: skip
    """Prepare the trials in worker processes, a few ahead of the players.

    The workers are spawned, not forked: a fork of a process that has rendered, or runs
    Zenoh's and torch's threads, can inherit a lock held by a thread that is not there, and
    hang (it did in the test suite's process).
    """
    try:
        context = multiprocessing.get_context("spawn")
        with context.Pool(workers, initializer=_behind_the_players) as pool:
            for trial in pool.imap(prepare, [(k, camera_rate_hz) for k in keys_]):
                while not stop.is_set():
                    try:
                        out.put(trial, timeout=0.5)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    break
    except Exception as error:  # the run stops and says why, rather than waiting forever
        errors.append(error)
    finally:
        with contextlib.suppress(queue.Full):  # the players have stopped taking trials
            out.put(None, timeout=5.0)


def _status(session: zenoh.Session, robot: str, service: str) -> dict[str, Any] | None:
    for reply in session.get(keys.status_key(robot, service), timeout=2.0):
        if reply.ok is not None:
            return dict(json.loads(reply.ok.payload.to_bytes()))
    return None


def run(
    keys_: list[TrialKey],
    log_dir: Path,
    *,
    robots: int = 2,
    camera_rate_hz: float = 15.0,
    listen: str = "tcp/127.0.0.1:7447",
    workers: int = 1,
    stop: threading.Event | None = None,
) -> tuple[list[FusionTrialResult], dict[str, Any]]:
    """Start the services (their logs in ``log_dir``), play every trial, stop them; the
    results and the services' status at the end."""
    stop = stop or threading.Event()
    log_dir.mkdir(parents=True, exist_ok=True)
    names = [f"p{i:02d}" for i in range(1, robots + 1)]
    robot_arg = ",".join(names)
    commands = {
        "router": handover_command("router", "--listen", listen),
        "torque_classifier": handover_command("torque_classifier", "--robot", robot_arg),
        "fingertip_detector": handover_command("fingertip_detector", "--robot", robot_arg),
        "fusion": handover_command("fusion", "--robot", robot_arg, "--policy", "fusion"),
    }
    procs: dict[str, subprocess.Popen[bytes]] = {}
    logs = []
    try:
        for name, argv in commands.items():
            if name != "router":
                argv += ["--connect", listen]
            log = (log_dir / f"{name}.log").open("wb")
            logs.append(log)
            procs[name] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
            if name == "router":
                time.sleep(1.0)
        session = open_session(ZenohSettings(connect=[listen], connect_timeout_s=30))
        try:
            deadline = time.monotonic() + 90
            while not all(_status(session, names[0], s) for s in SERVICES):
                if time.monotonic() > deadline or any(p.poll() is not None for p in procs.values()):
                    raise RuntimeError(f"the services did not come up; see {log_dir}/*.log")
                time.sleep(0.5)
            trials: queue.Queue[Any] = queue.Queue(maxsize=robots + 2)
            feeding = threading.Event()  # set: the feeder stops (the run ended or failed)
            errors: list[BaseException] = []
            feeder = threading.Thread(
                target=_feed,
                args=(keys_, camera_rate_hz, workers, trials, feeding, errors),
                daemon=True,
            )
            feeder.start()
            player = Player(session, names, trials)
            try:
                player.run(stop)
                statuses = {s: _status(session, names[0], s) for s in SERVICES}
            finally:
                feeding.set()
                player.close()
                feeder.join(30)
            if errors:
                raise RuntimeError(f"preparing the trials failed: {errors[0]!r}") from errors[0]
        finally:
            session.close()
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.terminate()
        for proc in procs.values():
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
        for log in logs:
            log.close()
    return player.results, {
        "services": statuses,
        "robots": robots,
        "camera_rate_hz": camera_rate_hz,
    }
