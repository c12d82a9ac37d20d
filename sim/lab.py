"""The physics of the simulated lab: one MuJoCo world and what its sensors read.

The arm is held in joint position control, stiff as Kinova's position mode (set points are
offset by the gravity sag so that it rests at the handover pose). The joint torque sensors
read the actuator torques, τ = g(q) − Jᵀ F at rest (LAB.md §1), plus white noise and a slow
bias drift. The bottle is held by a weld standing for static friction while the SDH's pads
press on it; when the pads let go (their force under the grasp's minimum for
``GRASP_LOSS_S``), the bottle goes to the receiver if they are holding it, and otherwise
falls.
"""

import json
import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from common import gen3
from common.objects import DEFAULT_OBJECT, centre_tool, held_object
from sim.scene import (
    PAD_LENGTH,
    PAD_NAMES,
    PAD_WIDTH,
    RECEIVER_PARKED,
    SDH_JOINTS,
    Appearance,
    lab_xml,
)

RECEIVER_TIP_NAMES = ("thumb", "finger1", "finger2", "finger3", "finger4")

TORQUE_NOISE_NM = (0.06, 0.06, 0.05, 0.05, 0.02, 0.02, 0.02)
# A wrist F/T sensor's noise (an ATI Axia80's order: 0.1 N, 5 mN·m).
WRIST_FORCE_NOISE_N, WRIST_TORQUE_NOISE_NM = 0.1, 0.005
TORQUE_BIAS_NM = (0.25, 0.25, 0.2, 0.2, 0.06, 0.06, 0.06)  # bias drift amplitude
TORQUE_BIAS_PERIOD_S = (70.0, 90.0)
TAXEL_ROWS, TAXEL_COLS = 13, 6
FULL_SCALE_PA = 250e3
# The grasp holds while the pads press with at least this much normal force in total...
GRASP_HOLD_MIN_N = 1.0
# ...or have pressed with it within this long. While a push swings the wrist at 4-5 rad/s
# the solver's pad forces chatter to zero for one or two 1 ms steps at a time, the bottle
# still welded in the hand; a free bottle falls 0.02 mm in such a step, so a dip that
# short is no lost grasp. An opening hand's pads stay under the minimum for good.
GRASP_LOSS_S = 0.01
# Fingers closed onto the bottle (rad): flexion at contact of (proximal, distal) per grasp,
# and how far the set points lead them (the squeeze).
GRASP_POSES = {
    "power": {"proximal": -0.012, "distal": 1.118},
    "pinch": {"proximal": 0.0, "distal": 0.0},
}
# (proximal, distal) lead per finger. The pinch's are where the thesis's pinch controller
# (Table 3.2, distal pads at 30 / 10 / 10 %) settles from contact in this lab, so a reset
# leaves the hand as a finished grasp does and a grasp command has next to nothing to do.
GRASP_SQUEEZE_RAD = {
    "power": {"f1": (0.025, 0.025), "f2": (0.025, 0.025), "f3": (0.025, 0.025)},
    "pinch": {"f1": (0.306, -0.306), "f2": (0.0925, -0.0925), "f3": (0.0925, -0.0925)},
}
# Where the thesis's grasp controllers halt on each object other than the bottle, in this
# lab, from the hand open: set points and finger positions (degrees, axes 0…6), as
# `python -m tools.calibrate_grasps` writes them. A reset leaves the hand there, as it does
# at GRASP_POSES (+ GRASP_SQUEEZE_RAD) on the bottle.
GRASPS_FILE = Path(__file__).with_name("grasps.json")
OBJECT_GRASPS: dict[str, dict[str, dict[str, list[float]]]] = json.loads(GRASPS_FILE.read_text())


# Whether the pads still hold the bottle is checked this often (physics steps): the SDH
# takes about a second to open, so 5 ms is fine-grained and spares most of the checks.
HOLDER_CHECK_STEPS = 5


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


class Lab:
    """One simulated lab: arm, hand, the held object (the bottle unless ``held`` names
    another of common/objects.py's catalogue), receiver's hand and wrist camera."""

    def __init__(
        self,
        appearance: Appearance | None = None,
        seed: int = 0,
        timestep: float = 0.001,
        camera_size: tuple[int, int] | None = None,
        hand_model: str = "capsules",
        held: str = DEFAULT_OBJECT,
    ) -> None:
        self.held = held_object(held)
        self.hand_model = hand_model
        self.model = mujoco.MjModel.from_xml_string(lab_xml(appearance, timestep, hand_model, held))
        self.floor_rest_z = self.held.height / 2 + 0.01
        self.data = mujoco.MjData(self.model)
        self.reseed(seed)
        m = self.model
        self.arm_qpos = np.array([m.joint(j.name).qposadr[0] for j in gen3.JOINTS])
        self.arm_dof = np.array([m.joint(j.name).dofadr[0] for j in gen3.JOINTS])
        self.sdh_qpos = np.array([m.joint(name).qposadr[0] for name in SDH_JOINTS])
        self.sdh_dof = np.array([m.joint(name).dofadr[0] for name in SDH_JOINTS])
        self.sdh_actuators = np.array([m.actuator(name).id for name in SDH_JOINTS])
        self.bottle_body = m.body("bottle").id
        self.bottle_geom = m.geom("bottle").id
        self.bottle_qpos = m.joint("bottle").qposadr[0]
        self.pad_geoms = np.array([m.geom(name).id for name in PAD_NAMES])
        self.hands = {
            hand: {
                "body": m.body(f"receiver_{hand}").id,
                "mocap": m.body_mocapid[m.body(f"receiver_{hand}").id],
                "weld": m.equality(f"receiver_{hand}_grasp").id,
                "tips": [m.site(f"receiver_{hand}_{n}_tip").id for n in RECEIVER_TIP_NAMES],
            }
            for hand in ("right", "left")
        }
        self.hand = "right"  # the receiver's hand in use
        self.robot_weld = m.equality("robot_grasp").id
        self.grasp = "power"
        self.receiver_force = np.zeros(3)
        # Where the force acts, from the object's centre in its own frame (a moment with it).
        self.receiver_point = np.zeros(3)
        self.receiver_holding = False  # the receiver's hand is closed around the bottle
        self.object_holder = "robot"  # "robot" | "human" | "falling" | "dropped"
        self.released_at: float | None = None
        self.armed_at = math.inf
        self._since_check = 0
        self._weak_since: float | None = None  # when the pads' force fell under the minimum
        self.renderer: mujoco.Renderer | None = None
        self.camera_size = camera_size
        self._tool_body = m.body("tool").id
        self._wrist_adr = [int(m.sensor(name).adr[0]) for name in ("wrist_force", "wrist_torque")]
        self._tool_at_handover: np.ndarray | None = None
        self.reset()

    def reseed(self, seed: int) -> None:
        """The sensors' noise and bias drift from ``seed``: the same seed, the same readings."""
        self.rng = np.random.default_rng(seed)
        self._noise_epoch = self.data.time if hasattr(self, "data") else 0.0
        self._phase = self.rng.uniform(0, 2 * math.pi, (7, 2))
        self._periods = self.rng.uniform(*TORQUE_BIAS_PERIOD_S, (7, 2))
        self._bias_scale = self.rng.uniform(0.3, 1.0, 7) * np.asarray(TORQUE_BIAS_NM)
        # A stream of its own: the F/T's noise leaves the torques' readings as they were.
        self.wrist_rng = np.random.default_rng([seed, 1])

    # ---- state ------------------------------------------------------------------------------
    def reset(
        self,
        settle_s: float = 0.6,
        step: bool = True,
        grasp: str | None = None,
        keep_clock: bool = True,
        q: tuple[float, ...] | np.ndarray = gen3.Q_HANDOVER,
    ) -> None:
        """Arm at the handover pose, the bottle grasped, the receiver away.

        The grasp settles for ``settle_s``: here and now when ``step``, else in the caller's
        own stepping (a real-time world), the pads' hold being judged only afterwards. The
        lab's clock never goes back: a reset continues from the time it happened (unless not
        ``keep_clock``: batch trials start at 0, so nothing depends on what ran before). ``grasp``
        is how the hand holds it: ``power`` (both phalanges wrap it) or ``pinch`` (it sits
        further out, between the distal pads). ``q`` is the pose to hold (LAB.md §1's
        handover pose unless a varied lab says otherwise). Without ``grasp``, the first the
        held object takes (the power grasp, but for a book).
        """
        grasp = grasp or self.held.grasps[0]
        if grasp not in GRASP_POSES:
            raise ValueError(f"grasp {grasp!r} must be one of {sorted(GRASP_POSES)}")
        if grasp not in self.held.grasps:
            raise ValueError(f"the {self.held.name} is held in a {' or '.join(self.held.grasps)}")
        if self.held.name != DEFAULT_OBJECT and grasp not in OBJECT_GRASPS.get(self.held.name, {}):
            raise ValueError(f"no {grasp} grasp calibrated for the {self.held.name}")
        self.grasp = grasp
        m, d = self.model, self.data
        now = d.time if keep_clock else 0.0
        mujoco.mj_resetData(m, d)
        d.time = now
        d.qpos[self.arm_qpos] = q
        self.set_finger_targets(self.grasp_targets())
        d.qpos[self.sdh_qpos] = self.grasp_targets(squeeze=False)
        mujoco.mj_forward(m, d)
        centre = d.site(f"grasp_centre_{grasp}").xpos.copy()
        shift = np.subtract(centre_tool(self.held, grasp), gen3.GRASP_CENTRES_TOOL[grasp])
        if shift.any():  # a deep object sits further out, a short one higher (objects.py)
            centre += d.xmat[self._tool_body].reshape(3, 3) @ shift
        d.qpos[self.bottle_qpos : self.bottle_qpos + 3] = centre
        d.qpos[self.bottle_qpos + 3 : self.bottle_qpos + 7] = self._held_orientation(q)
        d.eq_active[self.robot_weld] = 1
        for hand in self.hands.values():
            d.eq_active[hand["weld"]] = 0
        self._set_weld_to_current(self.robot_weld, m.body("tool").id)
        self.park_receiver()
        self._hold_arm_at(np.asarray(q, dtype=float))
        self.receiver_force[:] = 0
        self.receiver_point[:] = 0
        self.receiver_holding = False
        self.object_holder = "robot"
        self.released_at = None
        self._weak_since = None
        self.armed_at = d.time + settle_s  # the pads are still closing while the arm settles
        if step:
            self.step(settle_s)

    def _held_orientation(self, q: tuple[float, ...] | np.ndarray) -> np.ndarray:
        """The bottle's orientation (world quaternion) as the hand holds it at ``q``.

        At LAB.md's pose it stands upright; at any other pose it turns with the hand, as a
        gripped object does (the tool's rotation from LAB.md's pose applied to it). The
        tool's kinematics must be current for ``q``.
        """
        upright = np.array([1.0, 0.0, 0.0, 0.0])
        if np.array_equal(np.asarray(q, dtype=float), np.asarray(gen3.Q_HANDOVER)):
            return upright
        if self._tool_at_handover is None:
            saved = self.data.qpos.copy()
            self.data.qpos[self.arm_qpos] = gen3.Q_HANDOVER
            mujoco.mj_kinematics(self.model, self.data)
            self._tool_at_handover = self.data.xquat[self._tool_body].copy()
            self.data.qpos[:] = saved
            mujoco.mj_kinematics(self.model, self.data)
        inverse = np.zeros(4)
        mujoco.mju_negQuat(inverse, self._tool_at_handover)
        held = np.zeros(4)
        mujoco.mju_mulQuat(held, self.data.xquat[self._tool_body].copy(), inverse)
        return held

    def _set_weld_to_current(self, weld: int, body: int) -> None:
        """Make ``weld`` hold the bottle where it now is relative to ``body``."""
        d = self.data
        mujoco.mj_kinematics(self.model, d)
        pos_b, quat_b = d.xpos[body], d.xquat[body]
        pos_o, quat_o = d.xpos[self.bottle_body], d.xquat[self.bottle_body]
        inverse = np.zeros(4)
        mujoco.mju_negQuat(inverse, quat_b)
        relative_pos = np.zeros(3)
        mujoco.mju_rotVecQuat(relative_pos, pos_o - pos_b, inverse)
        relative_quat = np.zeros(4)
        mujoco.mju_mulQuat(relative_quat, inverse, quat_o)
        data = self.model.eq_data[weld]
        data[0:3] = 0.0  # anchor at body2's origin
        data[3:6] = relative_pos
        data[6:10] = relative_quat
        data[10] = 1.0

    def _hold_arm_at(self, q: np.ndarray) -> None:
        """Position set points that rest the loaded arm at ``q`` (the sag is fed forward)."""
        m, d = self.model, self.data
        d.qpos[self.arm_qpos] = q
        d.qvel[:] = 0
        mujoco.mj_forward(m, d)
        gravity = d.qfrc_bias[self.arm_dof].copy()
        kp = m.actuator_gainprm[: len(q), 0]
        d.ctrl[: len(q)] = q + gravity / kp

    def command_arm(self, q: np.ndarray) -> None:
        """Set points that track ``q`` in motion (the sag at the present pose fed forward)."""
        kp = self.model.actuator_gainprm[: len(q), 0]
        self.data.ctrl[: len(q)] = q + self.data.qfrc_bias[self.arm_dof] / kp

    def grasp_targets(self, squeeze: bool = True) -> np.ndarray:
        """The finger set points that hold the object in the current grasp (``squeeze``:
        as the grasp controller leaves them; else where the pads touch)."""
        if self.held.name != DEFAULT_OBJECT:
            halted = OBJECT_GRASPS[self.held.name][self.grasp]
            return np.radians(halted["setpoint" if squeeze else "position"])
        pose, lead = GRASP_POSES[self.grasp], GRASP_SQUEEZE_RAD[self.grasp]
        targets = np.zeros(len(SDH_JOINTS))
        for index, name in enumerate(SDH_JOINTS):
            for which, part in enumerate(("proximal", "distal")):
                if name.endswith(part):
                    finger = name.split("_")[1]
                    targets[index] = pose[part] + (lead[finger][which] if squeeze else 0.0)
        return targets

    def set_finger_targets(self, targets: np.ndarray) -> None:
        self.data.ctrl[self.sdh_actuators] = targets

    def finger_positions(self) -> np.ndarray:
        return self.data.qpos[self.sdh_qpos].copy()

    def finger_velocities(self) -> np.ndarray:
        return self.data.qvel[self.sdh_dof].copy()

    @property
    def settled(self) -> bool:
        return self.data.time >= self.armed_at

    @property
    def time(self) -> float:
        return float(self.data.time)

    # ---- the receiver -----------------------------------------------------------------------
    @property
    def palm_mocap(self) -> int:
        return self.hands[self.hand]["mocap"]

    def park_receiver(self) -> None:
        for index, hand in enumerate(self.hands.values()):
            x, y, z = RECEIVER_PARKED
            self.data.mocap_pos[hand["mocap"]] = (x, y if index == 0 else -y, z)

    def place_receiver(
        self, offset: np.ndarray, yaw: float, hand: str = "right", up: np.ndarray | None = None
    ) -> None:
        """Put the palm of ``hand`` at the bottle plus ``offset`` (world), yawed by ``yaw``
        about z, or about the z of ``up`` (a rotation, world from hand-upright) when given."""
        self.park_receiver()
        self.hand = hand
        centre = self.data.xpos[self.bottle_body]
        self.data.mocap_pos[self.palm_mocap] = centre + offset
        quat = np.zeros(4)
        mujoco.mju_euler2Quat(quat, np.array([0.0, 0.0, yaw]), "xyz")
        if up is not None:
            turned = np.zeros(4)
            mujoco.mju_mat2Quat(turned, np.ascontiguousarray(up, dtype=float).ravel())
            mujoco.mju_mulQuat(quat, turned, quat.copy())
        self.data.mocap_quat[self.palm_mocap] = quat

    def receiver_fingertips_world(self) -> np.ndarray:
        """Thumb first, then index to little finger."""
        return self.data.site_xpos[self.hands[self.hand]["tips"]].copy()

    # ---- stepping ---------------------------------------------------------------------------
    def step(self, seconds: float) -> None:
        steps = max(1, round(seconds / self.model.opt.timestep))
        d = self.data
        # Once the receiver holds the bottle (or it falls) their force no longer reaches the arm.
        acting = self.object_holder == "robot"
        d.xfrc_applied[self.bottle_body, :3] = self.receiver_force if acting else 0.0
        if acting and self.receiver_point.any():
            lever = d.xmat[self.bottle_body].reshape(3, 3) @ self.receiver_point
            d.xfrc_applied[self.bottle_body, 3:] = np.cross(lever, self.receiver_force)
        else:
            d.xfrc_applied[self.bottle_body, 3:] = 0.0
        # The holder is checked every HOLDER_CHECK_STEPS physics steps however long a step is
        # asked for, and after every one while the pads' force is under the minimum: a hand
        # opened and stepped a second at once is found open within GRASP_LOSS_S.
        while steps > 0:
            due = 1 if self._weak_since is not None else HOLDER_CHECK_STEPS - self._since_check
            chunk = max(1, min(steps, due))
            mujoco.mj_step(self.model, d, nstep=chunk)
            steps -= chunk
            self._since_check += chunk
            if self._since_check >= HOLDER_CHECK_STEPS or self._weak_since is not None:
                self._since_check = 0
                holder = self.object_holder
                self._update_holder()
                if holder == "robot" and self.object_holder != "robot":
                    d.xfrc_applied[self.bottle_body, :] = 0.0

    def _update_holder(self) -> None:
        d = self.data
        if self._grasp_lost():
            d.eq_active[self.robot_weld] = 0
            self.released_at = self._weak_since
            self._weak_since = None
            if self.receiver_holding:
                hand = self.hands[self.hand]
                self._set_weld_to_current(hand["weld"], hand["body"])
                d.eq_active[hand["weld"]] = 1
                self.object_holder = "human"
            else:
                self.object_holder = "falling"
        if self.object_holder == "falling":
            z = d.xpos[self.bottle_body][2]
            if z < self.floor_rest_z + 0.02 and np.linalg.norm(d.cvel[self.bottle_body][3:]) < 0.05:
                self.object_holder = "dropped"

    def _grasp_lost(self) -> bool:
        """Whether the pads' force has stayed under the grasp's minimum for GRASP_LOSS_S, at
        every check since it fell there (checked after each step while it is low)."""
        if self.data.time < self.armed_at or self.object_holder != "robot":
            return False
        if self.pad_normal_force() >= GRASP_HOLD_MIN_N:
            self._weak_since = None
            return False
        if self._weak_since is None:
            self._weak_since = self.time
        return self.time - self._weak_since >= GRASP_LOSS_S - 1e-9

    # ---- sensors ----------------------------------------------------------------------------
    def joint_torques(self, noisy: bool = True) -> np.ndarray:
        """What the Gen3's torque sensors read now (N·m, LAB.md §1 sign convention)."""
        torque = self.data.qfrc_actuator[self.arm_dof].copy()
        if noisy:
            t = self.time - self._noise_epoch
            drift = np.sin(2 * math.pi * t / self._periods[:, 0] + self._phase[:, 0])
            drift += 0.5 * np.sin(2 * math.pi * t / self._periods[:, 1] + self._phase[:, 1])
            torque += self._bias_scale * drift / 1.5
            torque += self.rng.normal(0.0, TORQUE_NOISE_NM)
        return torque

    def wrist_wrench(self, noisy: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """A wrist F/T sensor at the flange (the tool frame's origin and axes): the force and
        moment the hand side applies to it. MuJoCo's sensor gives the parent's on the child,
        so the sign is turned."""
        data, (at_force, at_torque) = self.data.sensordata, self._wrist_adr
        force = -data[at_force : at_force + 3]
        torque = -data[at_torque : at_torque + 3]
        if noisy:
            force += self.wrist_rng.normal(0.0, WRIST_FORCE_NOISE_N, 3)
            torque += self.wrist_rng.normal(0.0, WRIST_TORQUE_NOISE_NM, 3)
        return force, torque

    def joint_positions(self) -> np.ndarray:
        return self.data.qpos[self.arm_qpos].copy()

    def joint_velocities(self) -> np.ndarray:
        return self.data.qvel[self.arm_dof].copy()

    def pad_contacts(self) -> list[tuple[int, np.ndarray, float]]:
        """(pad index, contact point in the pad's frame, normal force N) per contact."""
        out = []
        d = self.data
        force = np.zeros(6)
        for index in range(d.ncon):
            contact = d.contact[index]
            geoms = (contact.geom1, contact.geom2)
            if self.bottle_geom not in geoms:
                continue
            other = geoms[1] if geoms[0] == self.bottle_geom else geoms[0]
            hits = np.nonzero(self.pad_geoms == other)[0]
            if not len(hits):
                continue
            mujoco.mj_contactForce(self.model, d, index, force)
            pad = int(hits[0])
            rotation = d.geom_xmat[other].reshape(3, 3)
            local = rotation.T @ (contact.pos - d.geom_xpos[other])
            out.append((pad, local, float(abs(force[0]))))
        return out

    def pad_normal_force(self) -> float:
        """Total normal force of the pads on the bottle (N), from the solver's forces."""
        d = self.data
        if d.ncon == 0:
            return 0.0
        contacts = d.contact
        geom1, geom2 = contacts.geom1[: d.ncon], contacts.geom2[: d.ncon]
        on_pad = (np.isin(geom1, self.pad_geoms) & (geom2 == self.bottle_geom)) | (
            np.isin(geom2, self.pad_geoms) & (geom1 == self.bottle_geom)
        )
        addresses = contacts.efc_address[: d.ncon][on_pad]
        # With elliptic cones the first row of a contact's block is its normal force.
        return float(np.abs(d.efc_force[addresses[addresses >= 0]]).sum())

    def tactile(self) -> np.ndarray:
        """6 × 13 × 6 raw 12-bit taxel values from the contact pressure on each pad."""
        pads = np.zeros((6, TAXEL_ROWS, TAXEL_COLS))
        for pad, local, normal in self.pad_contacts():
            length = PAD_LENGTH["proximal" if pad % 2 == 0 else "distal"]
            taxel_area = (length / TAXEL_ROWS) * (PAD_WIDTH / TAXEL_COLS)
            row = (local[2] / length + 0.5) * TAXEL_ROWS - 0.5
            col = (local[1] / PAD_WIDTH + 0.5) * TAXEL_COLS - 0.5
            rows = np.arange(TAXEL_ROWS)[:, None]
            cols = np.arange(TAXEL_COLS)[None, :]
            # A contact patch of about two taxels, the force spread over it.
            weight = np.exp(-((rows - row) ** 2 + (cols - col) ** 2) / (2 * 0.8**2))
            total = weight.sum()
            if total > 0:
                pads[pad] += normal * weight / total / taxel_area
        return np.clip(np.rint(pads / FULL_SCALE_PA * 4095), 0, 4095).astype(np.int64)

    # ---- camera -----------------------------------------------------------------------------
    def intrinsics(self) -> Intrinsics:
        if self.camera_size is None:
            raise RuntimeError("this lab was made without a camera (camera_size=None)")
        width, height = self.camera_size
        fovy = math.radians(self.model.cam("wrist").fovy[0])
        fy = height / 2 / math.tan(fovy / 2)
        return Intrinsics(width, height, fy, fy, (width - 1) / 2, (height - 1) / 2)

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """Colour (H × W × 3 uint8) and registered depth (H × W uint16, millimetres)."""
        if self.camera_size is None:
            raise RuntimeError("this lab was made without a camera (camera_size=None)")
        width, height = self.camera_size
        if self.renderer is None:
            self.renderer = mujoco.Renderer(self.model, height, width)
            self._depth_renderer = mujoco.Renderer(self.model, height, width)
            self._depth_renderer.enable_depth_rendering()
        self.renderer.update_scene(self.data, "wrist")
        colour = self.renderer.render()
        self._depth_renderer.update_scene(self.data, "wrist")
        depth_m = self._depth_renderer.render()
        depth = np.where(depth_m < 10.0, np.rint(depth_m * 1000.0), 0).astype(np.uint16)
        return colour, depth

    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The camera's position and its optical frame (x right, y down, z forward)."""
        camera = self.data.cam("wrist")
        rotation = camera.xmat.reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        return camera.xpos.copy(), rotation

    def to_camera(self, points_world: np.ndarray) -> np.ndarray:
        position, rotation = self.camera_pose()
        return (np.asarray(points_world) - position) @ rotation

    def close(self) -> None:
        for renderer in (self.renderer, getattr(self, "_depth_renderer", None)):
            if renderer is not None:
                renderer.close()
        self.renderer = None
