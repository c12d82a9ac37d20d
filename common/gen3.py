"""The Kinova Gen3 of LAB.md §1 as data, and models built from it.

One table feeds both the simulated arm (``sim/``, MuJoCo) and the force estimate of the
release controller (pinocchio), so that the two can never disagree about the arm. The SDH
and the bottle it holds (LAB.md §2, §3) are rigid payloads on the tool frame.
"""

import math
from dataclasses import dataclass

import numpy as np

PI = math.pi


@dataclass(frozen=True)
class Joint:
    name: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    limit: float | None  # ± rad; None = continuous
    effort: float  # N·m


@dataclass(frozen=True)
class Inertial:
    com: tuple[float, float, float]
    mass: float
    diagonal: tuple[float, float, float]


JOINTS: tuple[Joint, ...] = (
    Joint("joint_1", "base", "shoulder", (0, 0, 0.15643), (PI, 0, 0), None, 39),
    Joint("joint_2", "shoulder", "half_arm_1", (0, 0.005375, -0.12838), (PI / 2, 0, 0), 2.41, 39),
    Joint(
        "joint_3", "half_arm_1", "half_arm_2", (0, -0.21038, -0.006375), (-PI / 2, 0, 0), None, 39
    ),
    Joint("joint_4", "half_arm_2", "forearm", (0, 0.006375, -0.21038), (PI / 2, 0, 0), 2.66, 39),
    Joint("joint_5", "forearm", "wrist_1", (0, -0.20843, -0.006375), (-PI / 2, 0, 0), None, 9),
    Joint("joint_6", "wrist_1", "wrist_2", (0, 0.00017505, -0.10593), (PI / 2, 0, 0), 2.23, 9),
    Joint("joint_7", "wrist_2", "bracelet", (0, -0.10593, -0.00017505), (-PI / 2, 0, 0), None, 9),
)
TOOL_XYZ = (0.0, 0.0, -0.061525)
TOOL_RPY = (PI, 0.0, 0.0)

INERTIALS: dict[str, Inertial] = {
    "base": Inertial((-0.000648, -0.000166, 0.084487), 1.697, (0.004622, 0.004495, 0.002079)),
    "shoulder": Inertial((-0.000023, -0.010364, -0.07336), 1.3773, (0.00457, 0.004831, 0.001409)),
    "half_arm_1": Inertial(
        (-0.000044, -0.09958, -0.013278), 1.1636, (0.011088, 0.001072, 0.011255)
    ),
    "half_arm_2": Inertial(
        (-0.000044, -0.006641, -0.117892), 1.1636, (0.010932, 0.011127, 0.001043)
    ),
    "forearm": Inertial((-0.000018, -0.075478, -0.015006), 0.9302, (0.008147, 0.000631, 0.008316)),
    "wrist_1": Inertial((0.000001, -0.009432, -0.063883), 0.6781, (0.001596, 0.001607, 0.000399)),
    "wrist_2": Inertial((0.000001, -0.045483, -0.00965), 0.6781, (0.001641, 0.00041, 0.001641)),
    "bracelet": Inertial((-0.000093, 0.000132, -0.022905), 0.364, (0.000214, 0.000223, 0.00024)),
}

# Kinova's "Home" pose, the handover configuration of LAB.md §1, wrapped into (−π, π] as the
# arm reports it: 230° on joint 4 is −130°, inside its ±2.66 rad limit.
Q_HANDOVER = tuple(
    math.remainder(math.radians(d), 2 * PI) for d in (0.0, 15.0, 180.0, 230.0, 0.0, 55.0, 90.0)
)

# LAB.md §2, §3: the SDH on the tool frame and the bottle centred in its grasp (tool frame).
HAND_MASS = 1.95
HAND_COM = (0.0, 0.0, 0.05)
HAND_DIAGONAL = (0.004, 0.004, 0.003)
BOTTLE_MASS = 0.5
BOTTLE_RADIUS = 0.0325
BOTTLE_HEIGHT = 0.200
# The bottle's axis is vertical in the handover pose; its centre lies on the tool axis, where
# each grasp holds it: wrapped by both phalanges (power), or between the distal pads (pinch).
GRASP_CENTRES_TOOL = {"power": (0.0, 0.0, 0.155), "pinch": (0.0, 0.0, 0.212)}
BOTTLE_CENTRE_TOOL = GRASP_CENTRES_TOOL["power"]

# LAB.md §4: the wrist camera's extrinsic calibration. It sits 11 cm above the tool axis
# (tool y is up in the handover pose), looks along tool z toward the receiver, pitched down
# by 30°, with a 58° vertical field of view. The same numbers place the simulated camera.
CAMERA_POS_TOOL = (0.0, 0.11, 0.0)
CAMERA_TILT_DEG = 30.0
CAMERA_FOVY_DEG = 58.0


def camera_rotation_tool() -> np.ndarray:
    """The camera's optical frame (x right, y down, z forward) as columns in the tool frame."""
    tilt = math.radians(CAMERA_TILT_DEG)
    c, s = math.cos(tilt), math.sin(tilt)
    return np.array([[-1.0, 0.0, 0.0], [0.0, -c, -s], [0.0, -s, c]]).T


def tool_to_camera(points_tool: np.ndarray) -> np.ndarray:
    """Points (…, 3) in the tool frame → the camera's optical frame."""
    return (
        np.asarray(points_tool, dtype=float) - np.asarray(CAMERA_POS_TOOL)
    ) @ camera_rotation_tool()


def _origin(xyz: tuple[float, ...], rpy: tuple[float, ...]) -> str:
    return f'<origin xyz="{" ".join(map(repr, xyz))}" rpy="{" ".join(map(repr, rpy))}"/>'


def _inertial_urdf(inertial: Inertial) -> str:
    ixx, iyy, izz = inertial.diagonal
    return (
        f'<inertial>{_origin(inertial.com, (0, 0, 0))}<mass value="{inertial.mass}"/>'
        f'<inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" ixy="0" ixz="0" iyz="0"/></inertial>'
    )


def urdf(
    payload_mass: float = HAND_MASS,
    with_bottle: bool = True,
    grasp: str = "power",
    bottle_mass: float = BOTTLE_MASS,
) -> str:
    """The arm, the hand and (optionally) the bottle as one URDF, for pinocchio."""
    links = [f'<link name="{name}">{_inertial_urdf(i)}</link>' for name, i in INERTIALS.items()]
    joints = []
    for joint in JOINTS:
        kind = "continuous" if joint.limit is None else "revolute"
        limit = (
            f'<limit effort="{joint.effort}" velocity="1.4"/>'
            if joint.limit is None
            else f'<limit lower="{-joint.limit}" upper="{joint.limit}" effort="{joint.effort}" '
            'velocity="1.4"/>'
        )
        joints.append(
            f'<joint name="{joint.name}" type="{kind}"><parent link="{joint.parent}"/>'
            f'<child link="{joint.child}"/>{_origin(joint.xyz, joint.rpy)}'
            f'<axis xyz="0 0 1"/>{limit}</joint>'
        )
    hand = Inertial(HAND_COM, payload_mass, HAND_DIAGONAL)
    links.append(f'<link name="tool">{_inertial_urdf(hand)}</link>')
    joints.append(
        '<joint name="tool_fixed" type="fixed"><parent link="bracelet"/><child link="tool"/>'
        f"{_origin(TOOL_XYZ, TOOL_RPY)}</joint>"
    )
    if with_bottle:
        r, h = BOTTLE_RADIUS, BOTTLE_HEIGHT
        lateral = bottle_mass * (3 * r * r + h * h) / 12
        bottle = Inertial((0, 0, 0), bottle_mass, (lateral, lateral, bottle_mass * r * r / 2))
        links.append(f'<link name="bottle">{_inertial_urdf(bottle)}</link>')
        joints.append(
            '<joint name="bottle_fixed" type="fixed"><parent link="tool"/><child link="bottle"/>'
            f"{_origin(GRASP_CENTRES_TOOL[grasp], (0, 0, 0))}</joint>"
        )
    return f'<robot name="gen3">{"".join(links)}{"".join(joints)}</robot>'


class Gen3Kinematics:
    """Gravity, Jacobians and force estimates from pinocchio, built from the tables above."""

    def __init__(
        self,
        with_bottle: bool = True,
        grasp: str = "power",
        payload_mass: float = HAND_MASS,
        bottle_mass: float = BOTTLE_MASS,
    ) -> None:
        import pinocchio

        if grasp not in GRASP_CENTRES_TOOL:
            raise ValueError(f"grasp {grasp!r} must be one of {sorted(GRASP_CENTRES_TOOL)}")
        self._pin = pinocchio
        self.model = pinocchio.buildModelFromXML(
            urdf(payload_mass, with_bottle=with_bottle, grasp=grasp, bottle_mass=bottle_mass)
        )
        self.data = self.model.createData()
        frame = "bottle" if with_bottle else "tool"
        self.object_frame = self.model.getFrameId(frame)
        self.tool_frame = self.model.getFrameId("tool")

    def _q(self, q: np.ndarray) -> np.ndarray:
        # Continuous joints are (cos, sin) pairs in pinocchio's configuration vector.
        return self._pin.neutral(self.model) if q is None else self._to_config(q)

    def _to_config(self, q: np.ndarray) -> np.ndarray:
        config = []
        for joint, angle in zip(JOINTS, q, strict=True):
            config += [math.cos(angle), math.sin(angle)] if joint.limit is None else [angle]
        return np.asarray(config)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g(q): the torques that hold the arm, hand and bottle still (N·m)."""
        return np.asarray(self._pin.computeGeneralizedGravity(self.model, self.data, self._q(q)))

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """RNEA: the joint torques for motion (q, v, a) of arm, hand and bottle (N·m)."""
        return np.asarray(
            self._pin.rnea(self.model, self.data, self._q(q), np.asarray(v), np.asarray(a))
        )

    def linear_jacobian(self, q: np.ndarray, point_world: np.ndarray | None = None) -> np.ndarray:
        """3 × 7 Jacobian of the bottle's centre (or of ``point_world`` on the bottle)."""
        pin = self._pin
        config = self._q(q)
        pin.computeJointJacobians(self.model, self.data, config)
        pin.updateFramePlacements(self.model, self.data)
        jacobian = pin.getFrameJacobian(
            self.model, self.data, self.object_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        linear, angular = jacobian[:3], jacobian[3:]
        if point_world is not None:
            offset = np.asarray(point_world) - self.data.oMf[self.object_frame].translation
            linear = linear - np.cross(offset, angular.T).T  # v_p = v_o + ω × r
        return np.asarray(linear)

    def object_jacobian(self, q: np.ndarray) -> np.ndarray:
        """6 × 7 Jacobian (linear, then angular) of the object's centre, base-frame axes."""
        pin = self._pin
        config = self._q(q)
        pin.computeJointJacobians(self.model, self.data, config)
        pin.updateFramePlacements(self.model, self.data)
        return np.asarray(
            pin.getFrameJacobian(
                self.model, self.data, self.object_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
            )
        )

    def object_position(self, q: np.ndarray) -> np.ndarray:
        self._pin.framesForwardKinematics(self.model, self.data, self._q(q))
        return np.asarray(self.data.oMf[self.object_frame].translation)

    def tool_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._pin.framesForwardKinematics(self.model, self.data, self._q(q))
        placement = self.data.oMf[self.tool_frame]
        return np.asarray(placement.translation), np.asarray(placement.rotation)

    def handover_rotation(self, q: np.ndarray) -> np.ndarray:
        """The handover frame at ``q`` (LAB.md §7), its axes as columns in the base frame:
        x the tool axis made level (toward the receiver), z up, y = z × x."""
        _, rotation = self.tool_pose(q)
        axis = rotation[:, 2].copy()
        axis[2] = 0.0
        norm = float(np.linalg.norm(axis))
        if norm < 1e-6:
            raise ValueError("the tool axis is vertical: the pose has no handover direction")
        x = axis / norm
        z = np.array([0.0, 0.0, 1.0])
        return np.column_stack([x, np.cross(z, x), z])

    def estimate_force(self, q: np.ndarray, tau: np.ndarray, tau_before: np.ndarray) -> np.ndarray:
        """F ≈ −(Jᵀ)⁺ (τ − τ₀): the force the receiver applies at the object (LAB.md §1)."""
        jacobian = self.linear_jacobian(q)
        return -np.linalg.pinv(jacobian.T) @ (np.asarray(tau) - np.asarray(tau_before))
