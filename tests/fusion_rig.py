"""The fusion tests' rig: a release machine with its inputs, on one clock (pure, no Zenoh)."""

from pathlib import Path

import numpy as np

from common import gen3, schemas, vocabulary
from services.fusion.force import ForceConfig, ForceMonitor
from services.fusion.machine import FusionConfig, ReleaseMachine

T0 = 1_800_000_000_000_000_000
MS = 1_000_000
ALL = ("robot_bridge", "gripper", "torque_classifier", "fingertip_detector")
ROOT = Path(__file__).resolve().parent.parent


class Rig:
    """A machine with its inputs: the robot's clock and arrivals advance together."""

    def __init__(self, policy: str = "fusion", **config: object) -> None:
        force = None
        if policy in ("force", "force+vision"):
            force = ForceMonitor.for_gen3(ForceConfig())
        self.machine = ReleaseMachine(FusionConfig(policy=policy, **config), force)  # type: ignore[arg-type]
        self.t = T0  # robot clock
        self.arrival = 5_000 * MS  # the caller's monotonic clock
        self.seq = 0
        self.decisions: list = []
        for service in ALL:
            self.machine.liveliness(service, True)

    def _head(self, stamp: int | None = None) -> dict:
        self.seq += 1
        return {"stamp_ns": self.t if stamp is None else stamp, "seq": self.seq, "robot": "gen3"}

    def joint(
        self,
        effort: list[float] | None = None,
        position: list[float] | None = None,
        velocity: list[float] | None = None,
    ):
        message = schemas.JointState(
            **self._head(),
            name=list(schemas.JOINT_NAMES),
            position=list(position or gen3.Q_HANDOVER),
            velocity=list(velocity or [0.0] * 7),
            effort=list(effort or [0.0] * 7),
        )
        self.decisions += self.machine.joint_state(message, self.arrival)

    def gripper(self, grasp: str = "pinch", holding: bool = True) -> None:
        state = schemas.GripperState(**self._head(), joints=[0.0] * 7, grasp=grasp, holding=holding)
        self.decisions += self.machine.gripper(state, self.arrival)

    def advance(
        self, ms: float, effort: list[float] | None = None, wrench: list[float] | None = None
    ) -> None:
        """Time passes: joint states at 40 Hz and gripper states at 50 Hz keep coming (and
        a wrist sensor's force at the object, base axes, with each joint state if given)."""
        steps = max(1, round(ms / 25))
        for _ in range(steps):
            self.t += 25 * MS
            self.arrival += 25 * MS
            self.joint(effort)
            if wrench is not None:
                message = schemas.Wrench(
                    **self._head(), force=wrench, torque=[0.0] * 3, source="ft_sensor"
                )
                self.decisions += self.machine.wrench(message, self.arrival)
            if self.machine.gripper_state is not None:
                last = self.machine.gripper_state
                self.gripper(last.grasp, last.holding)

    def action(self, label: str, onset_ms: float, complete: bool = True, stamp=None, probs=None):
        probs = probs or {x: (0.95 if x == label else 0.01) for x in vocabulary.ACTION_LABELS}
        total = sum(probs.values())
        probs = {k: v / total for k, v in probs.items()}
        end = self.t if stamp is None else stamp
        message = schemas.ActionEstimate(
            **self._head(end),
            onset_ns=T0 + round(onset_ms * MS),
            window_end_ns=end,
            label=label,
            probs=probs,
            complete=complete,
            model="fcn",
            latency_ms=1.0,
        )
        out = self.machine.action(message, self.arrival)
        self.decisions += out
        return out

    def frame(self, grasped: bool, tips: int = 3, stamp: int | None = None):
        boxes = [[10.0, 10.0, 20.0, 20.0, 0.9, float(i == 0)] for i in range(tips)]
        frame_stamp = self.t if stamp is None else stamp
        message = schemas.FingertipDetections(
            **self._head(frame_stamp),
            frame_stamp_ns=frame_stamp,
            boxes=boxes,
            points=[[0.0, 0.0, 0.3]] * tips,
            grasped=grasped,
            model="ssd",
        )
        out = self.machine.fingertips(message, self.arrival)
        self.decisions += out
        return out

    def holding(self, effort: list[float] | None = None) -> "Rig":
        self.advance(100, effort)
        self.gripper("pinch", True)
        self.advance(600, effort)  # the force baseline fills
        assert self.machine.state == "holding"
        return self


def rig_onset(rig: Rig) -> float:
    return (rig.t - T0) / MS - 200


def pull_at_the_object(rig: Rig, force_x: float, ms: float, direction=(1.0, 0.0, 0.0)) -> None:
    kinematics = gen3.Gen3Kinematics(grasp="pinch")
    q = np.asarray(gen3.Q_HANDOVER)
    tau_rest = kinematics.gravity(q)
    force = force_x * np.asarray(direction) / np.linalg.norm(direction)
    tau = tau_rest - kinematics.linear_jacobian(q).T @ force
    rig.advance(ms, effort=list(tau))


def pushed_torques(force: tuple[float, float, float]) -> list[float]:
    """The joint torques at rest (zero) with ``force`` at the object: τ = −Jᵀ F (LAB.md §1)."""
    jacobian = gen3.Gen3Kinematics(grasp="pinch").linear_jacobian(np.asarray(gen3.Q_HANDOVER))
    return list(-jacobian.T @ np.asarray(force))
