"""The external wrench at the object, in the handover frame, from joint states. Pure logic.

Held still, the arm reports τ = g(q) − Jᵀ(q) w (LAB.md §1), with J the 6 × 7 Jacobian of
the object's centre and w the receiver's force and moment there. So w ≈ −(Jᵀ)⁺ (τ − g(q)),
from pinocchio at the live pose. Turned into the handover frame (x toward the receiver along
the tool axis made level, z up: LAB.md §7), a pull reads the same at any pose the arm
holds, which raw joint torques do not: the thesis's network learnt one pose's Jacobian.

What g(q) gets wrong (an object heavier than the model's, link masses off) is a constant
at a held pose, and every window is taken relative to its onset, so it cancels. The force
part does not depend on where on the object the model puts its centre; the moment part is
taken about the model's grasp centre.

The Jacobian, its pseudo-inverse and g(q) are kept while the pose stays within
``REUSE_RAD`` of where they were computed: a receiver deflects a held arm by milliradians,
and the gravity change over 0.2 mrad is far below the sensors' noise.
"""

import numpy as np

from common import gen3

CHANNELS = ("force_x", "force_y", "force_z", "moment_x", "moment_y", "moment_z")
REUSE_RAD = 2e-4


class WrenchEstimator:
    """τ and q → the receiver's wrench at the object (N, N·m), handover-frame axes."""

    def __init__(self, grasp: str = "power") -> None:
        self.kinematics = gen3.Gen3Kinematics(grasp=grasp)
        self._q: np.ndarray | None = None
        self._q_bytes = b""
        self._gravity = np.zeros(7)
        self._solve = np.zeros((6, 7))
        self.recomputed = 0
        self.vertical = 0  # poses with no handover direction, taken in the base frame

    def _update(self, q: np.ndarray) -> None:
        kinematics = self.kinematics
        jacobian = kinematics.object_jacobian(q)
        try:
            rotation = kinematics.handover_rotation(q)
        except ValueError:  # the tool points straight up or down: no level direction
            rotation = np.eye(3)
            self.vertical += 1
        turn = np.zeros((6, 6))
        turn[:3, :3] = turn[3:, 3:] = rotation.T
        self._solve = -turn @ np.linalg.pinv(jacobian.T)
        self._gravity = kinematics.gravity(q)
        self._q = q.copy()
        self._q_bytes = self._q.tobytes()
        self.recomputed += 1

    def __call__(self, position: np.ndarray, effort: np.ndarray) -> np.ndarray:
        q = np.asarray(position, dtype=float)
        # The same pose again (an arm at rest, every sample): no arithmetic to find it out.
        same = self._q is not None and q.tobytes() == self._q_bytes
        if not same and (self._q is None or np.max(np.abs(q - self._q)) > REUSE_RAD):
            self._update(q)
        return self._solve @ (np.asarray(effort, dtype=float) - self._gravity)
