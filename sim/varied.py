"""A trial in a varied lab (sim/variation.py): the lab built, the arm moved, the sensor read.

:func:`run_varied_trial` plays one receiver's act in a :class:`~sim.lab.Lab` changed as a
:class:`~sim.variation.Variation` says: the world's link masses and centres of mass off the
controller's model, each joint's servo tuned to its drawn mode, the object's mass and size,
the arm brought to its pose by a min-jerk move while the recording runs (after a second
held still at the pose it comes from), the receiver's
force at its grasp point and in the handover frame. The physics is stepped every 2 ms and
captured; the torque sensor of :class:`~sim.variation.Sensing` then reads that capture at
its own rate, latency, jitter, drops, gains, bias, noise and quantum. With no family on it
is the nominal lab, sampled at 40 Hz with the nominal sensor.

Times in a :class:`Recording` are seconds from its first sample; the truth (the arm's move,
the act's onset and end) is on the same clock. The recording starts once the hand's fingers
have come to rest on the object (:func:`settle_grasp`): a lab hands over an object its hand
has long held, while the reset's 0.6 s left a finger on a box or a book still creeping, and
sometimes snapping round it a second later, which the torques read as a knock.
"""

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from common import gen3
from sim.lab import Lab
from sim.receiver import Trial
from sim.trial import TICK_S, TRIAL_S, TrialRun
from sim.variation import Sensing, Variation

SCORED_AFTER_ACT_S = 2.0  # a trial runs until its act has ended plus this
PRE_ROLL_S = 1.0  # a moving trial's arm is still this long before its move
ARM_BODIES = tuple(gen3.INERTIALS)  # base … bracelet, as the world names its bodies
BIAS_PERIOD_S = (70.0, 90.0)
FINGERS_AT_REST_RAD_S = 0.05  # every finger joint slower than this …
FINGERS_REST_S = 0.2  # … this long: the grasp has settled
GRASP_SETTLE_MAX_S = 5.0


@dataclass
class Recording:
    """The sensor's stream of one trial and what truly happened in it."""

    stamps_s: np.ndarray  # (N,), strictly increasing
    position: np.ndarray  # (N, 7) rad
    velocity: np.ndarray  # (N, 7) rad/s
    effort: np.ndarray  # (N, 7) N·m
    action: str
    onset_s: float | None  # the receiver's first contact (None: no act)
    act_end_s: float  # when their force ends (the trial's end for a sustained act)
    motion_end_s: float  # when the arm's move ended (0: it did not move)
    motion_start_s: float  # when it began (0: it did not move)
    duration_s: float
    object_holder: str  # where the object is at the end
    # The wrist camera's frames, when the trial was run with one (``camera_rate_hz``):
    # their times on the same clock, each (RGB H × W × 3, registered depth H × W in mm).
    frame_times_s: list[float] = field(default_factory=list)
    frames: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)


class VariedLab:
    """A :class:`Lab` whose model can be varied and restored, trial after trial."""

    def __init__(self, seed: int = 0, camera_size: tuple[int, int] | None = None) -> None:
        self.lab = Lab(seed=seed, camera_size=camera_size)
        self.kinematics = gen3.Gen3Kinematics()
        m = self.lab.model
        self.arm_bodies = np.array([m.body(name).id for name in ARM_BODIES])
        self.tool_body = m.body("tool").id
        self.nominal = {
            "body_mass": m.body_mass.copy(),
            "body_ipos": m.body_ipos.copy(),
            "body_inertia": m.body_inertia.copy(),
            "geom_size": m.geom_size.copy(),
            "gainprm": m.actuator_gainprm.copy(),
            "biasprm": m.actuator_biasprm.copy(),
        }

    def apply(self, variation: Variation) -> None:
        """The model as ``variation`` has it (from the nominal one, whatever ran before)."""
        lab, m = self.lab, self.lab.model
        m.body_mass[:] = self.nominal["body_mass"]
        m.body_ipos[:] = self.nominal["body_ipos"]
        m.body_inertia[:] = self.nominal["body_inertia"]
        m.geom_size[:] = self.nominal["geom_size"]
        m.actuator_gainprm[:] = self.nominal["gainprm"]
        m.actuator_biasprm[:] = self.nominal["biasprm"]
        for body, mass, com in zip(
            self.arm_bodies, variation.link_mass_scale, variation.link_com_scale, strict=True
        ):
            m.body_mass[body] *= mass
            m.body_inertia[body] *= mass
            m.body_ipos[body] *= com
        m.body_mass[self.tool_body] *= variation.hand_mass_scale
        m.body_inertia[self.tool_body] *= variation.hand_mass_scale
        bottle, radius, height = lab.bottle_body, gen3.BOTTLE_RADIUS, variation.object_height
        mass = variation.object_mass
        m.geom_size[lab.bottle_geom, 1] = height / 2
        m.body_mass[bottle] = mass
        lateral = mass * (3 * radius**2 + height**2) / 12
        m.body_inertia[bottle] = (lateral, lateral, mass * radius**2 / 2)
        if variation.mode_hz is not None and variation.damping_ratio is not None:
            inertia = self._joint_inertia(np.asarray(variation.q), variation)
            omega = 2 * math.pi * np.asarray(variation.mode_hz)
            kp = inertia * omega**2
            kv = 2 * np.asarray(variation.damping_ratio) * np.sqrt(kp * inertia)
            m.actuator_gainprm[:7, 0] = kp
            m.actuator_biasprm[:7, 1] = -kp
            m.actuator_biasprm[:7, 2] = -kv
        mujoco.mj_setConst(m, lab.data)

    def _joint_inertia(self, q: np.ndarray, variation: Variation) -> np.ndarray:
        """Each joint's inertia at ``q``, loaded as in this trial, with its armature."""
        import pinocchio

        pin = self.kinematics
        mass = pinocchio.crba(pin.model, pin.data, pin._q(q))
        armature = self.lab.model.dof_armature[self.lab.arm_dof]
        scale = variation.object_mass / gen3.BOTTLE_MASS  # the object's share, roughly
        return np.diag(mass) * (0.8 + 0.2 * scale) + armature


def _min_jerk(share: float) -> float:
    s = min(max(share, 0.0), 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


def trial_length_s(trial: Trial) -> float:
    """An act that ends is watched until 2 s after; others for LAB.md's 4.5 s at least."""
    if trial.action == "no-action":
        return TRIAL_S
    if math.isfinite(trial.hold_s):
        return max(TRIAL_S, trial.onset_s + trial.rise_s + trial.hold_s + SCORED_AFTER_ACT_S)
    return max(TRIAL_S, trial.onset_s + trial.rise_s + SCORED_AFTER_ACT_S)


def run_varied_trial(
    varied: VariedLab,
    trial: Trial,
    variation: Variation,
    seed: int,
    grasp: str = "power",
    camera_rate_hz: float = 0.0,
) -> Recording:
    """Play ``trial`` in the lab ``variation`` makes; ``seed`` fixes the sensor's noise.

    ``camera_rate_hz``: also render the wrist camera this often (the lab needs a camera);
    the frames see the arm's move and the receiver's hand as the physics has them."""
    varied.apply(variation)
    lab = varied.lab
    start_q = variation.q_from if variation.moves else variation.q
    lab.reset(keep_clock=False, grasp=grasp, q=np.asarray(start_q))
    settle_grasp(lab)
    frame = varied.kinematics.handover_rotation(np.asarray(variation.q))
    height = min(variation.contact_bottle[2], variation.object_height / 2)
    point = np.array([variation.contact_bottle[0], variation.contact_bottle[1], height])
    times: list[float] = []
    rows: list[np.ndarray] = []
    frame_times: list[float] = []
    frames: list[tuple[np.ndarray, np.ndarray]] = []
    origin = lab.time

    def capture() -> None:
        now = lab.time - origin
        if camera_rate_hz > 0 and (
            not frame_times or now >= frame_times[-1] + 1 / camera_rate_hz - 1e-9
        ):
            mujoco.mj_kinematics(lab.model, lab.data)
            frames.append(lab.render())
            frame_times.append(now)
        times.append(now)
        rows.append(
            np.concatenate(
                [lab.joint_positions(), lab.joint_velocities(), lab.joint_torques(noisy=False)]
            )
        )

    if variation.moves:
        # The arm held still a while before, as a running service has seen it.
        while lab.time - origin < PRE_ROLL_S - 1e-9:
            capture()
            lab.step(TICK_S)
        q_from, q_to = np.asarray(variation.q_from), np.asarray(variation.q)
        move_end = PRE_ROLL_S + variation.move_s
        while lab.time - origin < move_end - 1e-9:
            capture()
            elapsed = lab.time - origin - PRE_ROLL_S
            share = _min_jerk((elapsed + TICK_S) / variation.move_s)
            lab.command_arm(q_from + share * (q_to - q_from))
            lab.step(TICK_S)
        lab.command_arm(q_to)
    motion_end = lab.time - origin
    run = TrialRun(lab, trial, frame)
    length = trial_length_s(trial)
    lab.receiver_point[:] = point
    while run.t < length - 1e-9:
        capture()
        run.tick(TICK_S)
        lab.receiver_point[:] = point
    capture()
    clean = np.asarray(rows)
    stamps, position, velocity, effort = read_sensor(
        np.asarray(times), clean[:, :7], clean[:, 7:14], clean[:, 14:], variation.sensing, seed
    )
    onset = None if trial.action == "no-action" else motion_end + trial.onset_s
    return Recording(
        stamps_s=stamps,
        position=position,
        velocity=velocity,
        effort=effort,
        action=trial.action,
        onset_s=onset,
        act_end_s=motion_end + min(run.force_ends_s, length) if onset is not None else 0.0,
        motion_end_s=motion_end if variation.moves else 0.0,
        motion_start_s=PRE_ROLL_S if variation.moves else 0.0,
        duration_s=float(times[-1]),
        object_holder=lab.object_holder,
        frame_times_s=frame_times,
        frames=frames,
    )


def settle_grasp(lab: Lab) -> float:
    """Step until the fingers have rested ``FINGERS_REST_S`` (at most
    ``GRASP_SETTLE_MAX_S``); return the seconds it took."""
    start = lab.time
    rest_since: float | None = None
    while lab.time - start < GRASP_SETTLE_MAX_S:
        if np.abs(lab.finger_velocities()).max() < FINGERS_AT_REST_RAD_S:
            rest_since = lab.time if rest_since is None else rest_since
            if lab.time - rest_since >= FINGERS_REST_S - 1e-9:
                break
        else:
            rest_since = None
        lab.step(TICK_S)
    return lab.time - start


def read_sensor(
    times: np.ndarray,
    position: np.ndarray,
    velocity: np.ndarray,
    torque: np.ndarray,
    sensing: Sensing,
    seed: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What the arm reports of the captured physics: (stamps, positions, velocities, efforts).

    Samples come every 1 / rate with jitter, some lost; each torque is the physics'
    ``latency`` before its stamp, times the joint's gain, plus a slow bias drift (two sines
    per joint, 70–90 s periods) and white noise, rounded to the quantum.
    """
    rng = np.random.default_rng(seed)
    period = 1.0 / sensing.rate_hz
    nominal = np.arange(0.0, times[-1] + 1e-9, period)
    jitter = rng.uniform(-0.5, 0.5, len(nominal)) * sensing.jitter * period
    stamps = np.clip(nominal + jitter, 0.0, times[-1])
    keep = rng.uniform(0, 1, len(stamps)) >= sensing.drop
    keep[0] = True
    stamps = stamps[keep]
    stamps = stamps[np.concatenate([[True], np.diff(stamps) > 1e-6])]

    def at(values: np.ndarray, when: np.ndarray) -> np.ndarray:
        when = np.clip(when, 0.0, times[-1])
        return np.column_stack([np.interp(when, times, values[:, j]) for j in range(7)])

    phase = rng.uniform(0, 2 * math.pi, (7, 2))
    periods = rng.uniform(*BIAS_PERIOD_S, (7, 2))
    bias_scale = rng.uniform(0.3, 1.0, 7) * np.asarray(sensing.bias_nm)
    t = stamps[:, None]
    drift = np.sin(2 * math.pi * t / periods[:, 0] + phase[:, 0])
    drift = drift + 0.5 * np.sin(2 * math.pi * t / periods[:, 1] + phase[:, 1])
    effort = at(torque, stamps - sensing.latency_s) * np.asarray(sensing.gains)
    effort = effort + bias_scale * drift / 1.5
    effort = effort + rng.normal(0.0, 1.0, effort.shape) * np.asarray(sensing.noise_nm)
    if sensing.quantum_nm > 0:
        effort = np.round(effort / sensing.quantum_nm) * sensing.quantum_nm
    moving = at(velocity, stamps - sensing.latency_s)
    moving = moving + rng.normal(0.0, sensing.velocity_noise or 0.0, moving.shape)
    return stamps, at(position, stamps - sensing.latency_s), moving, effort
