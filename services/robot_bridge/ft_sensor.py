"""A wrist force/torque sensor's reading → ``Wrench/1``: the receiver's force and moment at the
object's centre, base-frame axes, without the hand's and the object's weight. Pure logic.

The sensor is taken to sit at the Gen3's tool frame (``common.gen3``: its origin at the
flange, z along the tool axis) and to report the wrench the hand side applies to it, in its
own axes (ATI's, Robotiq's and Bota's convention; a ``WrenchStamped`` in the sensor's
frame). With R the sensor's rotation at the live pose, b its bias, W = (0, 0, −m g) the
weight of hand and object at their centre of mass c, S the sensor's origin and O the
object's centre:

    f = R (f_s − b_f),   τ = R (τ_s − b_τ)
    F = f − W,           M_O = τ − (c − S) × W − (O − S) × F

A broadcaster that has turned the wrench into the base frame already (``in_base``) gives R = I;
the points still come from the pose. The bias (the sensor's offset, most of its drift) is
the mean, over the first ``tare_samples`` readings, of what each reading exceeds the
modelled load by: nothing may touch the object while the bridge starts (docs/hardware.md's
checklist). What the model gets wrong about the load (an object heavier than the model's)
is a constant at a held pose; the tare takes it at the tare's pose, and every window the
classifier cuts is taken relative to its onset, as with the estimate from joint torques.
"""

import numpy as np

from common import gen3

GRAVITY = 9.81
TARE_SAMPLES = 100


class WristWrench:
    """Sensor readings and joint positions → the receiver's wrench at the object."""

    def __init__(
        self,
        in_base: bool = False,
        grasp: str = "power",
        tare_samples: int = TARE_SAMPLES,
        kinematics: gen3.Gen3Kinematics | None = None,
    ) -> None:
        if tare_samples < 1:
            raise ValueError("the tare takes at least one reading")
        self.in_base = in_base
        self.tare_samples = tare_samples
        self.kinematics = kinematics or gen3.Gen3Kinematics(grasp=grasp)
        mass = gen3.HAND_MASS + gen3.BOTTLE_MASS
        self.object_tool = np.asarray(gen3.GRASP_CENTRES_TOOL[grasp])
        self.mass_centre_tool = (
            gen3.HAND_MASS * np.asarray(gen3.HAND_COM) + gen3.BOTTLE_MASS * self.object_tool
        ) / mass
        self.weight = np.array([0.0, 0.0, -mass * GRAVITY])
        self._tare: list[np.ndarray] = []
        self.bias: np.ndarray | None = None

    @property
    def tared(self) -> bool:
        return self.bias is not None

    def _pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(R of the reading's axes, S, c, O) in the base frame at joint positions q (rad)."""
        origin, rotation = self.kinematics.tool_pose(q)
        mass_centre = origin + rotation @ self.mass_centre_tool
        centre = origin + rotation @ self.object_tool
        return (np.eye(3) if self.in_base else rotation), origin, mass_centre, centre

    def load_reading(self, q: np.ndarray) -> np.ndarray:
        """What an unbiased sensor reads at q with nothing touching: the weight alone (6,)."""
        axes, origin, mass_centre, _ = self._pose(q)
        moment = np.cross(mass_centre - origin, self.weight)
        return np.concatenate([axes.T @ self.weight, axes.T @ moment])

    def __call__(
        self, q: np.ndarray, force: np.ndarray, torque: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """One reading at joint positions q → (F, M_O) in the base frame, or None while the
        bias is still being taken."""
        q = np.asarray(q, dtype=float)
        reading = np.concatenate([np.asarray(force, float), np.asarray(torque, float)])
        if reading.shape != (6,) or not np.all(np.isfinite(reading)):
            raise ValueError(f"a wrench is 3 forces and 3 moments, all finite, not {reading}")
        if self.bias is None:
            self._tare.append(reading - self.load_reading(q))
            if len(self._tare) >= self.tare_samples:
                self.bias = np.mean(self._tare, axis=0)
                self._tare = []
            return None
        axes, origin, mass_centre, centre = self._pose(q)
        unbiased = reading - self.bias
        force_base = axes @ unbiased[:3]
        moment_base = axes @ unbiased[3:]
        applied = force_base - self.weight
        moment = (
            moment_base
            - np.cross(mass_centre - origin, self.weight)
            - np.cross(centre - origin, applied)
        )
        return applied, moment
