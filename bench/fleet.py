"""A fleet of simulated robots for the soak and scale benchmarks, played from one process.

Each robot runs trials back to back, as the study does: its gripper reports a grasp
(``closing``, then ``pinch`` holding), the arm's joint torques of a simulated receiver's
act follow at 40 Hz (study subjects, all six actions, simulated in batch by the lab's physics
before the run, stamped as they go out, as a driver stamps them; each act is a fresh draw,
subject and index, and the robots take them in turn from one pool, so none is played twice
unless the pool runs out, which ``replayed`` counts), the
fingertip detector's frames at 30 Hz (grasped from 0.2 s before a receiving act's contact),
and, once a release decision for the robot arrives, the hand opens (``releasing``, then
``released``, no longer holding). The robot's arm, gripper and detector hold their
liveliness tokens. Real ``torque_classifier`` and ``fusion`` processes decide; the fleet
scores each trial: a receiving act must be released, any other must not.

One process plays every robot so that a benchmark's figures are the services', not a
fleet of drivers competing for the same cores.
"""

import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from common import gen3, keys, schemas, vocabulary

RECEIVE = frozenset({"hold", "pull", "pull-up"})
JOINT_PERIOD_S = 0.025
GRIPPER_PERIOD_S = 0.1  # PROTOCOL.md: ≥ 10 Hz
FRAME_PERIOD_S = 1 / 30
GAP_S = 0.5  # between trials: the hand closes on the next object
# Each act opens with the arm held still this long. The joint states pause in the gap, so
# the classifier's stream restarts at every trial and needs a second of quiet to learn the
# noise (onset.py's warm-up) before it can see an act: a real arm's stream never pauses.
PRE_ROLL_S = 1.5
# fusion as the benchmarks run it. The fleet stamps on the wall clock, as a real arm's
# driver does, so fusion gets the real arm's clock drift (compose.hardware.yaml): with the
# simulated lab's default (1.0), or the 0.05 the hardware file had, a fusion that falls
# behind its input takes the growing delay for a slow robot clock and releases on evidence
# seconds old (80 and 16 false releases at 200 robots on a slow machine, 2026-12-17).
FUSION_FLAGS = ("--policy", "fusion", "--clock-drift", "0.001")


@dataclass(frozen=True)
class Act:
    action: str
    onset_s: float
    # N × 7 at 40 Hz, from the reset (PRE_ROLL_S held still) to 1.2 s after the onset
    torques: np.ndarray


def simulate_acts(
    count: int, actions: tuple[str, ...] = vocabulary.ACTION_LABELS, workers: int = 1
) -> list[Act]:
    """``count`` acts, every one its own draw: subject ``i mod 30``, index ``i div 30``."""
    if workers > 1:
        import multiprocessing

        jobs = [(list(range(w, count, workers)), actions) for w in range(workers)]
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            shares = pool.starmap(_simulate_indices, jobs)
        merged: dict[int, Act] = {}
        for (indices, _), share in zip(jobs, shares, strict=True):
            merged.update(zip(indices, share, strict=True))
        return [merged[i] for i in range(count)]
    return _simulate_indices(list(range(count)), actions)


def _simulate_indices(indices: list[int], actions: tuple[str, ...]) -> list[Act]:
    from sim.lab import Lab
    from sim.receiver import STUDY_SUBJECTS, plan_trial, subject
    from sim.trial import TICK_S, TrialRun

    lab = Lab(camera_size=None)
    out = []
    for i in indices:
        action = actions[i % len(actions)]
        trial = plan_trial(subject(STUDY_SUBJECTS[i % 30]), action, i // 30)
        lab.reset(keep_clock=False, grasp="pinch")
        samples = []
        for _ in range(round(PRE_ROLL_S / JOINT_PERIOD_S)):
            samples.append(lab.joint_torques())
            lab.step(JOINT_PERIOD_S)
        run, next_sample = TrialRun(lab, trial), 0.0
        while run.t < trial.onset_s + 1.2:
            if run.t >= next_sample - 1e-9:
                samples.append(lab.joint_torques())
                next_sample += JOINT_PERIOD_S
            run.tick(TICK_S)
        out.append(Act(action, PRE_ROLL_S + trial.onset_s, np.asarray(samples)))
    return out


@dataclass
class Trial:
    robot: str
    act: Act
    started_wall_ns: int
    released: bool = False
    release_overhead_ms: float | None = None  # decision arrival − newest evidence stamp
    # Decision arrival − when its newest evidence was sent: a frame goes out 20 ms after its
    # stamp (the detector's latency, which the fleet plays), so a decision that waited for
    # its frame counts from the frame's sending, not from the instant it shows.
    release_added_ms: float | None = None
    keeps: list[str] = field(default_factory=list)  # the reasons of its decisions to keep

    @property
    def correct(self) -> bool:
        return self.released == (self.act.action in RECEIVE)


@dataclass
class RobotPlay:
    robot: str
    trial: Trial | None = None
    started: float = 0.0  # monotonic, of the current phase
    phase: str = "gap"
    sample: int = 0
    next_gripper: float = 0.0
    next_frame: float = 0.0
    estimates: int = 0  # action estimates sent this trial (when the fleet classifies)
    frames_sent: dict[int, int] = field(default_factory=dict)  # this trial's: stamp → sent
    done: list[Trial] = field(default_factory=list)
    seq: dict[str, int] = field(default_factory=dict)


class Fleet:
    def __init__(
        self,
        session: zenoh.Session,
        robots: list[str],
        acts: list[Act],
        *,
        classify: bool = False,
        tick_s: float = 0.002,
    ) -> None:
        self.session = session
        self.acts = acts
        # classify: the fleet also plays the torque classifier (its estimates 250 ms and
        # 1 s after the true onset), so that fusion can be measured on its own.
        self.classify = classify
        self.tick_s = tick_s
        self.plays = {r: RobotPlay(r) for r in robots}
        self.next_act = 0  # the pool's next act, for whichever robot begins a trial
        self.replayed = 0  # trials that had to play an act again: the pool ran out
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.decisions = 0
        self.late_ticks = 0  # the fleet itself fell behind its schedule (it must not)
        self.publishers: dict[tuple[str, str], zenoh.Publisher] = {}
        self.tokens = [
            session.liveliness().declare_token(keys.alive_key(r, s))
            for r in robots
            for s in ("robot_bridge", "gripper", "fingertip_detector")
            + (("torque_classifier",) if classify else ())
        ]
        self.subscriber = session.declare_subscriber("handover/*/decision", self._on_decision)

    def _on_decision(self, sample: zenoh.Sample) -> None:
        arrived = time.time_ns()
        decision = schemas.decode(sample.payload.to_bytes(), schemas.ReleaseDecision)
        with self.lock:
            self.decisions += 1
            play = self.plays.get(decision.robot)
            trial = play.trial if play else None
            if trial is not None and not decision.release and not trial.released:
                trial.keeps.append(decision.reason)
            if not decision.release or trial is None or trial.released:
                return
            evidence = {k: s for k, s in decision.evidence_stamps.items() if k != "gripper/state"}
            trial.released = True
            trial.release_overhead_ms = (arrived - max(evidence.values())) / 1e6
            sent = [
                play.frames_sent.get(s, s) if k == "fingertips" else s for k, s in evidence.items()
            ]
            trial.release_added_ms = (arrived - max(sent)) / 1e6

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

    def _gripper(self, play: RobotPlay, grasp: str, holding: bool) -> None:
        self._put(play, "gripper/state", schemas.GripperState, joints=[0.0] * 7, grasp=grasp,
                  holding=holding)  # fmt: skip

    def _step(self, play: RobotPlay, now: float) -> None:
        elapsed = now - play.started
        if play.phase == "gap":
            if elapsed >= GAP_S:
                act = self.acts[self.next_act % len(self.acts)]
                self.replayed += self.next_act >= len(self.acts)
                self.next_act += 1
                with self.lock:
                    play.trial = Trial(play.robot, act, time.time_ns())
                play.phase, play.started, play.sample = "act", now, 0
                play.next_gripper = play.next_frame = 0.0
                play.estimates = 0
                play.frames_sent = {}
                self._gripper(play, "closing", True)
            elif elapsed >= play.next_gripper:
                self._gripper(play, "released", False)
                play.next_gripper += GRIPPER_PERIOD_S
            return
        trial = play.trial
        assert trial is not None
        act = trial.act
        with self.lock:
            released = trial.released
        if elapsed >= play.next_gripper:
            grasp = "releasing" if released else "pinch"
            self._gripper(play, grasp, not released)
            play.next_gripper += GRIPPER_PERIOD_S
        if elapsed >= play.next_frame + 0.02:  # the detector's output, 20 ms after the frame
            grasped = act.action in RECEIVE and play.next_frame >= act.onset_s - 0.2
            tips = 4 if grasped else 0
            stamp = trial.started_wall_ns + round(play.next_frame * 1e9)
            self._put(
                play,
                "fingertips",
                schemas.FingertipDetections,
                stamp_ns=stamp,
                frame_stamp_ns=stamp,
                boxes=[[5.0, 5.0, 9.0, 9.0, 0.9, float(j == 0)] for j in range(tips)],
                points=[[0.0, 0.0, 0.3]] * tips,
                grasped=grasped,
                model="fleet",
            )
            play.frames_sent[stamp] = time.time_ns()
            play.next_frame += FRAME_PERIOD_S
        if self.classify and play.estimates < 2:
            at = act.onset_s + (0.25 if play.estimates == 0 else 1.0)
            if elapsed >= at:
                self._estimate(play, trial, complete=play.estimates == 1)
                play.estimates += 1
        due = play.sample * JOINT_PERIOD_S
        if elapsed >= due:
            if play.sample < len(act.torques):
                if elapsed - due > 0.1:
                    self.late_ticks += 1
                self._put(
                    play,
                    "joint_states",
                    schemas.JointState,
                    name=list(schemas.JOINT_NAMES),
                    # The pose the torques were simulated at: the wrench model reads it.
                    position=list(gen3.Q_HANDOVER),
                    velocity=[0.0] * 7,
                    effort=act.torques[play.sample].tolist(),
                )
                play.sample += 1
            elif elapsed >= due + 0.3:  # late decisions of the act's last window
                play.done.append(trial)
                with self.lock:
                    play.trial = None
                play.phase, play.started, play.next_gripper = "gap", now, 0.0

    def _estimate(self, play: RobotPlay, trial: Trial, complete: bool) -> None:
        probs = {label: 0.002 for label in vocabulary.ACTION_LABELS}
        probs[trial.act.action] = 1 - 0.002 * (len(probs) - 1)
        now = time.time_ns()
        self._put(
            play,
            "action",
            schemas.ActionEstimate,
            stamp_ns=now,
            onset_ns=trial.started_wall_ns + round(trial.act.onset_s * 1e9),
            window_end_ns=now,
            label=trial.act.action,
            probs=probs,
            complete=complete,
            model="fleet",
            latency_ms=0.0,
        )

    def run(self, duration_s: float, stagger_s: float = GAP_S) -> None:
        """Play for ``duration_s``. The robots' first trials begin evenly over ``stagger_s``.
        Over half a second (the default), their receivers act within about 2 s of each
        other (the acts' onsets differ), trial after trial: a herd, since the trials' lengths
        differ too little to part them in a minute. Over a trial's cycle (:meth:`cycle_s`),
        they act at independent moments, as the receivers of robots in separate cells
        would."""
        started = time.monotonic()
        for index, play in enumerate(self.plays.values()):  # staggered starts
            play.started = started + index * stagger_s / len(self.plays)
        while not self.stop.is_set() and time.monotonic() - started < duration_s:
            now = time.monotonic()
            for play in self.plays.values():
                if now >= play.started:
                    self._step(play, now)
            time.sleep(self.tick_s)
        # Let the trials under way finish, so that every scored trial is complete.
        while any(p.phase == "act" for p in self.plays.values()):
            now = time.monotonic()
            for play in self.plays.values():
                if play.phase == "act":
                    self._step(play, now)
            time.sleep(self.tick_s)

    def cycle_s(self) -> float:
        """A trial's mean length, gap included: the stagger at which robots act apart."""
        act_s = float(np.mean([len(act.torques) for act in self.acts])) * JOINT_PERIOD_S
        return GAP_S + act_s + 0.3  # the last sample, then 0.3 s for late decisions

    def trials(self) -> list[Trial]:
        return [t for p in self.plays.values() for t in p.done]

    def close(self) -> None:
        self.subscriber.undeclare()
        for token in self.tokens:
            token.undeclare()
        for publisher in self.publishers.values():
            publisher.undeclare()


def rss_mb(pid: int) -> float | None:
    """Resident memory of a process, MB (from /proc)."""
    try:
        lines = Path(f"/proc/{pid}/status").read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return None


def cpu_s(pid: int) -> float | None:
    """CPU time a process has used so far, user and system, s (from /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
