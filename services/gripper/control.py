"""The SDH's grasp rule and the command gate: pure logic, no I/O.

Grasp controllers (thesis Tables 3.1, 3.2; LAB.md §2) are proportional controllers on
tactile pressure, one gain per finger joint, halting inside a threshold. Pressures are in
percent of the pads' full scale (0–4095 ↔ 0–250 kPa), the mean over a pad's loaded taxels
(those above 2 % of full scale);
gains and thresholds are the thesis's values as printed (×100), read as joint speed
in rad/s per percent of pressure error (times ``GAIN_SCALE``). The power grasp closes each
finger's proximal joint until it halts, then its distal joint; the pinch grasp couples the
two joints of a finger, moving them in opposite directions on the distal pad's error. The
thesis prints the pinch gains as −k, +k in the SDH's joint convention; with both joints
positive when flexing (as here and in the SDH's protocol), the motion that keeps the pinch
and raises the pressure closes the proximal joint and opens the distal one, which is what
the coupler does, at the distal gain's magnitude.

The gate decides whether a ``GripperCommand`` may be carried out: it must be fresh, and a
release (or an open while holding) must name a release decision the gripper has seen.
"""

from dataclasses import dataclass, field

import numpy as np

from common.vocabulary import Grasp

TACTILE_FULL_SCALE = 4095
# Finger joints (axes 1…6): proximal, distal of fingers 1, 2, 3.
OPEN_POSE_DEG = np.array([0.0, -20.0, -20.0, -20.0, -20.0, -20.0, -20.0])
# The SDH refuses a whole `p=` line if any axis is out of range (E3): targets are clamped.
AXIS_MIN_DEG = np.array([0.0] + [-90.0] * 6)
AXIS_MAX_DEG = np.array([90.0] * 7)


def clamp_targets(degrees: np.ndarray) -> np.ndarray:
    """Targets inside the SDH's axis ranges (measured angles can sit just outside them)."""
    return np.clip(np.asarray(degrees, dtype=float), AXIS_MIN_DEG, AXIS_MAX_DEG)


RELEASE_SPEED_DEG_S = 30.0
HOLDING_MIN_PERCENT = 2.0  # a pad this loaded means the hand holds the object
LOADED_FLOOR = 0.02 * TACTILE_FULL_SCALE  # taxels below this carry no contact


@dataclass(frozen=True)
class GraspGains:
    name: str
    kp: tuple[float, ...]  # rad/s per % of error, ×100 as in the thesis
    p_ref: tuple[float, ...]  # %
    threshold: tuple[float, ...]  # %
    coupled: bool  # pinch: the distal error drives both joints of a finger


POWER = GraspGains(
    Grasp.POWER, (0.005, 0.01, 0.005, 0.01, 0.005, 0.01), (12.0,) * 6, (1.0,) * 6, coupled=False
)
PINCH = GraspGains(
    Grasp.PINCH,
    (-0.005, 0.005, -0.01, 0.01, -0.01, 0.01),
    (0.0, 30.0, 0.0, 10.0, 0.0, 10.0),
    (0.0, 2.0, 0.0, 1.0, 0.0, 1.0),
    coupled=True,
)
# The thesis gives no unit for its gains. Read as rad/s per % of pressure error, scaled by
# this factor, an unloaded power-grasp distal joint closes at about 0.5 rad/s and settles
# within a second of contact; the ratios between joints and grasps are the thesis's.
GAIN_SCALE = 4.0


def pad_pressure_percent(pads: np.ndarray) -> np.ndarray:
    """Mean pressure over each pad's loaded taxels, % of full scale (6 values)."""
    pads = np.asarray(pads, dtype=float).reshape(6, -1)
    loaded = pads > LOADED_FLOOR
    counts = loaded.sum(axis=1)
    sums = np.where(loaded, pads, 0.0).sum(axis=1)
    return np.where(counts > 0, sums / np.maximum(counts, 1), 0.0) / TACTILE_FULL_SCALE * 100


def is_holding(pads: np.ndarray) -> bool:
    return bool(pad_pressure_percent(pads).max() >= HOLDING_MIN_PERCENT)


@dataclass
class GraspController:
    """One grasp: call :meth:`step` with the pads and the finger angles until ``done``."""

    gains: GraspGains
    halted: list[bool] = field(default_factory=lambda: [False] * 6)

    @property
    def done(self) -> bool:
        return all(self.halted)

    def step(self, pads: np.ndarray, setpoint_deg: np.ndarray, dt: float) -> np.ndarray:
        """The next set points (°, 7 axes) from the current ones; the base rotation stays."""
        pressure = pad_pressure_percent(pads)
        targets = np.array(setpoint_deg, dtype=float)
        gains = self.gains
        for finger in range(3):
            proximal, distal = 2 * finger, 2 * finger + 1
            if gains.coupled:
                error = gains.p_ref[distal] - pressure[distal]
                halt = abs(error) <= gains.threshold[distal]
                self.halted[proximal] = self.halted[distal] = halt
                if not halt:
                    # The coupler: the proximal joint closes as the distal one opens by as
                    # much, so the fingertip keeps its orientation and moves into the object.
                    speed = GAIN_SCALE * abs(gains.kp[distal]) * error
                    targets[1 + proximal] += np.degrees(speed * dt)
                    targets[1 + distal] -= np.degrees(speed * dt)
                continue
            # Power: the proximal joint first, then the distal one.
            for joint in (proximal, distal):
                error = gains.p_ref[joint] - pressure[joint]
                self.halted[joint] = abs(error) <= gains.threshold[joint]
                if joint == distal and not self.halted[proximal] and pressure[proximal] == 0:
                    # The proximal phalanx cannot reach the object: the distal one wraps it.
                    self.halted[proximal] = True
                if not self.halted[joint]:
                    speed = GAIN_SCALE * gains.kp[joint] * error
                    targets[1 + joint] += np.degrees(speed * dt)
                    break
        return clamp_targets(targets)


@dataclass
class CommandGate:
    """Which commands the gripper may carry out (the fail-safe of every release)."""

    max_age_ns: int = 500_000_000
    max_future_ns: int = 200_000_000
    decision_memory: int = 64
    decision_wait_ns: int = 250_000_000
    releases: dict[int, int] = field(default_factory=dict)  # decision seq → when received

    def note_decision(self, seq: int, release: bool, received_ns: int) -> None:
        """A decision seen, with when it arrived here (the gripper's own clock).

        Its age is judged by arrival, not by its stamp: a decision is stamped on the robot's
        clock (its evidence's), which the controller has already held to its freshness
        limit, and which need not be this host's.
        """
        # A controller that restarts numbers its decisions from 0 again: the newest
        # decision of a seq is the one that counts, a keep included.
        self.releases.pop(seq, None)
        if release:
            self.releases[seq] = received_ns
            while len(self.releases) > self.decision_memory:
                self.releases.pop(next(iter(self.releases)))

    def refuse(
        self, command: str, decision_seq: int, stamp_ns: int, now_ns: int, holding: bool
    ) -> str | None:
        """None if the command may run, else why not."""
        if stamp_ns < now_ns - self.max_age_ns:
            return f"stale: {(now_ns - stamp_ns) / 1e6:.0f} ms old"
        if stamp_ns > now_ns + self.max_future_ns:
            return f"stamped {(stamp_ns - now_ns) / 1e6:.0f} ms in the future"
        lets_go = command == "release" or (command == "open" and holding)
        if lets_go:
            if decision_seq < 0:
                return f"{command} names no release decision"
            decided = self.releases.get(decision_seq)
            if decided is None:
                return f"{command} names decision {decision_seq}, which is not a known release"
            if decided < now_ns - self.max_age_ns:
                return f"decision {decision_seq} is stale"
        return None

    def awaits_decision(self, command: str, decision_seq: int, now_ns: int) -> bool:
        """A release naming a decision not seen yet (or only an old one of that seq).

        Decisions and commands travel on different keys, so a command can overtake the
        decision it names; the gripper holds such a command for ``decision_wait_ns``.
        """
        if command not in ("release", "open") or decision_seq < 0:
            return False
        noted = self.releases.get(decision_seq)
        return noted is None or noted < now_ns - self.max_age_ns
