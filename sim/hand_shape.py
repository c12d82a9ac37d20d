"""How the receiver's hand varies from one trial to the next, changed at run time.

A :class:`HandShape` says how big the hand is (0.8–1.2×), how long and thick its fingers
are, which fingers are on the object (two to five digits with the thumb: a grasp style)
and where the thumb sits. A bump shows 0–2 fingertips (LAB.md §5): :func:`bump_shape`
curls the rest, the thumb with them. :func:`apply_hand_shape` writes it into a
:class:`~sim.lab.Lab`'s capsule hands without rebuilding the model: each finger's capsule
and tip site move, the palm grows with the hand. The fingers stay on the object's sides; a
finger that is not on the object is curled up inside the palm, out of sight (a stand-in:
the capsule hand has no joints). The default shape is the lab's hand as built, so a lab
that never draws one renders as before.
"""

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from sim.lab import RECEIVER_TIP_NAMES, Lab

SCALE_RANGE = (0.8, 1.2)
FINGER_LENGTH_RANGE = (0.9, 1.1)
THICKNESS_RANGE = (0.85, 1.15)
THUMB_DROP_RANGE = (0.0, 0.03)  # m: the thumb lower on the object than the index
# How many fingers besides the thumb are on the object, and how often: the index always,
# then the middle, ring and little finger in turn.
FINGERS_ON_CHOICES = (1, 2, 3, 4)
FINGERS_ON_WEIGHTS = (0.1, 0.2, 0.3, 0.4)


@dataclass(frozen=True)
class HandShape:
    scale: float = 1.0
    finger_length: float = 1.0
    thickness: float = 1.0
    fingers_on: int = 4  # besides the thumb: the index, then the middle, ring, little
    thumb_drop: float = 0.0
    thumb_on: bool = True

    def __post_init__(self) -> None:
        if not 0 <= self.fingers_on <= 4:
            raise ValueError(f"fingers_on {self.fingers_on} must lie in 0…4")
        if min(self.scale, self.finger_length, self.thickness) <= 0:
            raise ValueError("a hand's sizes must be positive")

    @property
    def digits(self) -> int:
        """Digits on the object, the thumb included (two to five in a grasp)."""
        return self.fingers_on + int(self.thumb_on)


def bump_shape(visible_fingers: int) -> HandShape:
    """A knock with the back of the fingers: ``visible_fingers`` (0–2) out, the rest curled."""
    return HandShape(fingers_on=visible_fingers, thumb_on=False)


def random_hand_shape(rng: np.random.Generator) -> HandShape:
    return HandShape(
        scale=float(rng.uniform(*SCALE_RANGE)),
        finger_length=float(rng.uniform(*FINGER_LENGTH_RANGE)),
        thickness=float(rng.uniform(*THICKNESS_RANGE)),
        fingers_on=int(rng.choice(FINGERS_ON_CHOICES, p=FINGERS_ON_WEIGHTS)),
        thumb_drop=float(rng.uniform(*THUMB_DROP_RANGE)),
    )


@dataclass(frozen=True)
class _Finger:
    geom: int
    site: int
    knuckle: np.ndarray  # the capsule's end at the palm (body frame)
    tip: np.ndarray  # its end at the fingertip
    radius: float


def _nominal(lab: Lab) -> dict[str, tuple[list[_Finger], int, np.ndarray, np.ndarray]]:
    """Each hand's fingers as built, and its palm (geom, size, position)."""
    cached = getattr(lab, "_hand_nominal", None)
    if cached is not None:
        return cached
    m = lab.model
    out = {}
    for hand in ("right", "left"):
        fingers = []
        for name in RECEIVER_TIP_NAMES:
            geom = m.geom(f"receiver_{hand}_{name}").id
            if m.geom_type[geom] != mujoco.mjtGeom.mjGEOM_CAPSULE:
                raise ValueError("hand shapes vary the capsule hand; the mesh hand is built once")
            site = m.site(f"receiver_{hand}_{name}_tip").id
            axis = np.zeros(9)
            mujoco.mju_quat2Mat(axis, m.geom_quat[geom])
            direction = axis.reshape(3, 3)[:, 2]
            half = m.geom_size[geom, 1]
            ends = (m.geom_pos[geom] - direction * half, m.geom_pos[geom] + direction * half)
            tip_end = int(np.argmin([np.linalg.norm(e - m.site_pos[site]) for e in ends]))
            fingers.append(
                _Finger(
                    geom,
                    site,
                    ends[1 - tip_end].copy(),
                    m.site_pos[site].copy(),
                    float(m.geom_size[geom, 0]),
                )
            )
        body = m.body(f"receiver_{hand}").id
        palm = next(
            g
            for g in range(m.ngeom)
            if m.geom_bodyid[g] == body and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
        )
        out[hand] = (fingers, palm, m.geom_size[palm].copy(), m.geom_pos[palm].copy())
    lab._hand_nominal = out  # type: ignore[attr-defined]
    return out


def _place_capsule(
    m: mujoco.MjModel, geom: int, start: np.ndarray, end: np.ndarray, radius: float
) -> None:
    axis = end - start
    length = float(np.linalg.norm(axis))
    m.geom_pos[geom] = (start + end) / 2
    m.geom_size[geom, 0] = radius
    m.geom_size[geom, 1] = max(length / 2, 1e-4)
    quat = np.zeros(4)
    mujoco.mju_quatZ2Vec(quat, axis / length if length > 0 else np.array([1.0, 0.0, 0.0]))
    m.geom_quat[geom] = quat


def apply_hand_shape(lab: Lab, shape: HandShape) -> None:
    """Shape both of ``lab``'s receiver hands as ``shape`` says; from the next step on."""
    m = lab.model
    for fingers, palm, palm_size, palm_pos in _nominal(lab).values():
        top = max(f.knuckle[2] for f in fingers)
        for index, finger in enumerate(fingers):
            radius = finger.radius * shape.scale * shape.thickness
            side = math.copysign(abs(finger.knuckle[1]) - finger.radius + radius, finger.knuckle[1])
            # Heights close up or spread about the index's with the hand's size.
            z = top - (top - finger.knuckle[2]) * shape.scale
            if index == 0:
                z -= shape.thumb_drop
            knuckle = np.array([finger.knuckle[0], side, z])
            reach = (finger.tip - finger.knuckle) * shape.scale * shape.finger_length
            tip = knuckle + np.array([reach[0], reach[1] * (side / finger.knuckle[1]), 0.0])
            if (index == 0 and not shape.thumb_on) or index > shape.fingers_on:
                # Curled up: a stub inside the palm's plate, so no pixel of it shows.
                inside = min(palm_size[0], palm_size[1]) * 0.6
                knuckle = np.array([palm_pos[0], finger.knuckle[1] * 0.3, z])
                tip = knuckle + np.array([0.0, 0.0, 1e-3])
                radius = inside
            _place_capsule(m, finger.geom, knuckle, tip, radius)
            m.site_pos[finger.site] = tip
        m.geom_size[palm] = palm_size * np.array([1.0, shape.scale, shape.scale])
        m.geom_pos[palm] = palm_pos * np.array([1.0, 1.0, shape.scale])
