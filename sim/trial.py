"""A receiver's act played out in the lab: their hand's path, their force, the truth.

:class:`TrialRun` advances one trial in small ticks, so the same code serves the real-time
world (one tick per loop) and batch generation (:func:`run_batch_trial`, as fast as the
physics goes, no Zenoh). Trial time 0 is when the trial starts; the receiver's contact (the
true onset) comes 1.0–1.8 s later; a trial lasts 4.5 s (LAB.md §6).

A :class:`sim.scenarios.Scenario` (acts one after another, issue 18) plays the same way: its
force is the sum of its acts', the hand follows the act under way (a bump's hand shape for
a bump, the trial's for a grasp), and it lasts the scenario's own duration.
"""

import itertools
import math
from dataclasses import dataclass

import numpy as np

from sim.hand_shape import HandShape, apply_hand_shape, bump_shape
from sim.lab import Lab
from sim.receiver import Trial
from sim.scenarios import Scenario
from sim.scene import palm_offset

TRIAL_S = 4.5
TICK_S = 0.002  # the receiver's force is updated this often (tremor ≤ 12 Hz, bumps ≥ 30 ms)
APPROACH_S = 0.7
AWAY = np.array([0.45, 0.0, -0.15])  # where the hand comes from, relative to its grasp pose


def _force_ends(trial: Trial) -> float:
    if trial.action == "no-action":
        return trial.onset_s
    return trial.onset_s + trial.rise_s + trial.hold_s


def _yaw_rotation(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class Sample:
    t: float
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


class TrialRun:
    """Drives one trial in a :class:`Lab` that was just reset."""

    def __init__(
        self,
        lab: Lab,
        trial: Trial | Scenario,
        frame: np.ndarray | None = None,
        hand_shape: HandShape | None = None,
    ) -> None:
        """``frame``: the handover frame's axes in the base frame (a varied pose, LAB.md §7);
        the receiver's directions and where they stand are taken in it. ``hand_shape``: how
        the receiver's (capsule) hand is shaped, the lab's as built unless given; a bump
        always shows its 0–2 fingertips (LAB.md §5)."""
        self.lab = lab
        self.scenario = trial if isinstance(trial, Scenario) else None
        self.trial: Trial = trial.parts[0] if isinstance(trial, Scenario) else trial
        self.hand_shape = hand_shape
        self._shape_hand()
        self.duration_s = TRIAL_S if self.scenario is None else self.scenario.duration_s
        self.start_time = lab.time
        self.frame = np.eye(3) if frame is None else np.asarray(frame, dtype=float)
        # Where the receiver's hand goes: the handover frame turned so that its z is the held
        # object's axis. A receiver takes the object as it is held out, their hand around its
        # axis however the pose tilts it; at LAB.md's pose it stands upright (the identity).
        self.hand_frame = np.eye(3) if frame is None else self._object_frame()
        self.grasp_offset = self._grasp_offset()
        self.taken_at: float | None = None
        self._taken_palm: np.ndarray | None = None

    def _grasp_offset(self) -> np.ndarray:
        return _yaw_rotation(self.trial.approach_yaw) @ np.array(
            [palm_offset(self.lab.held), 0.0, 0.0]
        )

    def _shape_hand(self) -> None:
        if self.lab.hand_model == "capsules":
            shape = self.hand_shape
            if self.trial.action == "bump":
                shape = bump_shape(self.trial.bump_visible_fingers)
            apply_hand_shape(self.lab, shape or HandShape())

    def _follow_scenario(self) -> None:
        """The act under way becomes the trial the hand follows."""
        if self.scenario is None:
            return
        t, parts = self.t, self.scenario.parts
        part = parts[0]
        for before, after in itertools.pairwise(parts):
            # The one hand turns to the next act once the last one's force is over, as it
            # approaches (a pull 50 ms after a bump: the hand that bumped grasps).
            if t >= max(after.onset_s - APPROACH_S, _force_ends(before)):
                part = after
        if part is not self.trial:
            self.trial = part
            if self.lab.object_holder == "robot":
                self._taken_palm = None
            self.grasp_offset = self._grasp_offset()
            self._shape_hand()

    def _object_frame(self) -> np.ndarray:
        axis = self.lab.data.xmat[self.lab.bottle_body].reshape(3, 3)[:, 2].copy()
        toward = self.frame[:, 0] - axis * float(self.frame[:, 0] @ axis)
        toward /= np.linalg.norm(toward)  # the object's axis is never the tool's (≥ 60° off)
        return np.column_stack([toward, np.cross(axis, toward), axis])

    @property
    def t(self) -> float:
        return self.lab.time - self.start_time

    @property
    def force_ends_s(self) -> float:
        trial = self.trial
        if trial.action == "no-action":
            return trial.onset_s
        hold = trial.hold_s if math.isfinite(trial.hold_s) else self.duration_s
        return trial.onset_s + trial.rise_s + hold

    def phase(self) -> str:
        t, trial = self.t, self.trial
        if trial.action == "no-action":
            return "idle" if t < self.duration_s else "done"
        if t < trial.onset_s - APPROACH_S:
            return "idle"
        if t < trial.onset_s:
            return "approach"
        if t < self.force_ends_s and self.lab.object_holder == "robot":
            return "acting"
        return "done"

    def _place_hand(self) -> None:
        lab, trial, t = self.lab, self.trial, self.t
        if trial.action == "no-action":
            lab.park_receiver()
            return
        if self.lab.object_holder == "human":
            # Having taken it, the receiver draws the object toward themself.
            if self._taken_palm is None:
                self._taken_palm = lab.data.mocap_pos[lab.palm_mocap].copy()
                self.taken_at = t
            away = min(1.0, (t - (self.taken_at or t)) / 1.0)
            drawn = self.frame @ np.array([0.25, 0, 0.05])
            lab.data.mocap_pos[lab.palm_mocap] = self._taken_palm + away * drawn
            return
        if trial.action == "bump":
            direction = np.asarray(trial.direction)
            # The hand sweeps along the force's direction and touches the bottle at onset.
            progress = (t - trial.onset_s) / max(trial.rise_s, 1e-3)
            start = -direction * (lab.held.half_depth + 0.03)
            offset = start + direction * 0.12 * progress + np.array([0.0, 0.0, -0.02])
            yaw = math.atan2(-direction[1], -direction[0]) + math.pi
            if abs(t - trial.onset_s) > 0.4:
                lab.park_receiver()
            else:
                lab.place_receiver(self.hand_frame @ offset, yaw, trial.hand, self.hand_frame)
            return
        approach = np.clip((t - (trial.onset_s - APPROACH_S)) / APPROACH_S, 0.0, 1.0)
        if math.isfinite(trial.hold_s):  # an act that lets go (a push): the hand goes away
            approach = min(
                approach, float(np.clip(1.0 - (t - _force_ends(trial)) / APPROACH_S, 0, 1))
            )
        if approach <= 0.0:
            lab.park_receiver()
            return
        eased = 0.5 - 0.5 * math.cos(math.pi * approach)
        offset = self.grasp_offset + (1.0 - eased) * (_yaw_rotation(trial.approach_yaw) @ AWAY)
        lab.place_receiver(
            self.hand_frame @ offset, trial.approach_yaw, trial.hand, self.hand_frame
        )

    def tick(self, dt: float = TICK_S) -> None:
        """Advance the trial by ``dt`` seconds."""
        lab = self.lab
        self._follow_scenario()
        trial = self.trial
        self._place_hand()
        if self.scenario is not None:
            lab.receiver_force[:] = self.frame @ self.scenario.force(self.t)
            lab.receiver_holding = self.scenario.holding(self.t)
        else:
            lab.receiver_force[:] = self.frame @ trial.force(self.t)
            # Their fingers are closed around it once the force has half risen.
            lab.receiver_holding = bool(
                trial.takes_object and self.t >= trial.onset_s + 0.5 * trial.rise_s
            )
        lab.step(dt)

    def onset_time(self) -> float | None:
        """Lab time of the true onset, once it has happened."""
        first = self.scenario.parts[0] if self.scenario is not None else self.trial
        if first.action == "no-action" or self.t < first.onset_s:
            return None
        return self.start_time + first.onset_s

    def fingertips_camera(self) -> np.ndarray:
        """The receiver's fingertips in the camera frame (empty when the hand is away)."""
        if self.phase() == "idle" and self.lab.object_holder == "robot":
            return np.zeros((0, 3))
        return self.lab.to_camera(self.lab.receiver_fingertips_world())


def run_batch_trial(
    lab: Lab, trial: Trial, rate_hz: float = 40.0, seed: int | None = None
) -> list[Sample]:
    """One whole trial as fast as the physics runs, sampled at ``rate_hz`` (no camera).

    With ``seed``, the sensors' noise restarts from it, so the trial's readings depend on
    nothing but the trial (not on what the lab ran before).
    """
    lab.reset(keep_clock=False)
    if seed is not None:
        lab.reseed(seed)
    run = TrialRun(lab, trial)
    samples: list[Sample] = []
    period = 1.0 / rate_hz
    next_sample = 0.0
    while run.t < TRIAL_S - 1e-9:
        if run.t >= next_sample - 1e-9:
            samples.append(
                Sample(run.t, lab.joint_positions(), lab.joint_velocities(), lab.joint_torques())
            )
            next_sample += period
        run.tick(min(TICK_S, period))
    return samples
