"""A human-shaped receiver's hand as MuJoCo meshes, closed around the held object.

The capsule hand of :mod:`sim.scene` (rods on a flat plate) does not look like a hand:
MediaPipe's hand landmarker, which learnt from photographs, finds it in about one frame in
ten. This one is built like a hand: a palm with the metacarpals' arch and the thenar and
hypothenar pads, fingers of three tapered phalanges (two for the thumb, on its metacarpal)
with knuckles where they meet, nails, a wrist and the forearm under the sleeve.

It is generated, not drawn: each phalanx is a tapered capsule (a sphere swept from one
joint to the next, its radius changing linearly) triangulated here, and each finger is one
mesh, so that the renderer's segmentation still tells the fingers apart and the fingertip
sites stay where the annotator and the grasp rule expect them. The fingers wrap around a
cylinder about the object's axis, each joint on it, the chords of the phalanges ending at
the tip; so a finger's tip is where the capsule hand's is and the hand closes the same way.

The palm frame is the capsule hand's: x away from the robot, z up, the object's axis at
x = −``palm_offset``; a right hand has its thumb on +y, a left hand is the mirror image.
"""

import math
from dataclasses import dataclass

import numpy as np

# Phalanx lengths of an adult hand (m), proximal to distal (after Buryanov & Kotiuk 2010,
# rounded); the thumb's are its proximal and distal phalanges.
PHALANGES = {
    "thumb": (0.034, 0.028),
    "finger1": (0.044, 0.025, 0.021),  # index
    "finger2": (0.048, 0.029, 0.022),  # middle
    "finger3": (0.045, 0.028, 0.022),  # ring
    "finger4": (0.036, 0.020, 0.019),  # little
}
# Radii at the joints, proximal (knuckle) to tip (m).
JOINT_RADII = {
    "thumb": (0.0105, 0.0095, 0.0088),
    "finger1": (0.0098, 0.0088, 0.0080, 0.0072),
    "finger2": (0.0100, 0.0090, 0.0082, 0.0074),
    "finger3": (0.0094, 0.0085, 0.0077, 0.0070),
    "finger4": (0.0085, 0.0076, 0.0069, 0.0063),
}
RINGS, SEGMENTS = 10, 16  # a capsule's sampling along its axis and around it


@dataclass(frozen=True)
class Mesh:
    vertices: np.ndarray  # (V, 3)
    faces: np.ndarray  # (F, 3) int, counter-clockwise seen from outside

    def mirrored_y(self) -> "Mesh":
        """The left hand's mesh from the right's: y flipped, windings reversed."""
        return Mesh(self.vertices * np.array([1.0, -1.0, 1.0]), self.faces[:, ::-1].copy())

    def mjcf(self, name: str) -> str:
        vertices = " ".join(f"{v:.5f}" for v in self.vertices.ravel())
        faces = " ".join(str(int(f)) for f in self.faces.ravel())
        return f'<mesh name="{name}" vertex="{vertices}" face="{faces}"/>'


def merge(meshes: list[Mesh]) -> Mesh:
    vertices, faces, offset = [], [], 0
    for mesh in meshes:
        vertices.append(mesh.vertices)
        faces.append(mesh.faces + offset)
        offset += len(mesh.vertices)
    return Mesh(np.concatenate(vertices), np.concatenate(faces))


def _frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to ``axis`` and to each other."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    first = np.cross(axis, helper)
    first /= np.linalg.norm(first)
    return first, np.cross(axis, first)


def tapered_capsule(start: np.ndarray, end: np.ndarray, r0: float, r1: float) -> Mesh:
    """A sphere of radius r0 at ``start`` swept to one of r1 at ``end``, closed at both ends."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    axis = end - start
    length = float(np.linalg.norm(axis))
    if length <= 0 or r0 <= 0 or r1 <= 0:
        raise ValueError("a capsule needs a positive length and radii")
    axis /= length
    u, v = _frame(axis)
    # Rings from the start pole over the side to the end pole: latitude angles on each cap,
    # a ring at each end of the cone between them (the cone's slope shifts where they meet).
    slope = math.asin(max(-1.0, min(1.0, (r0 - r1) / length)))
    lats = [(-math.pi / 2 + (math.pi / 2 + slope) * k / RINGS, 0) for k in range(1, RINGS + 1)]
    lats += [(slope + (math.pi / 2 - slope) * k / RINGS, 1) for k in range(RINGS)]
    angles = np.linspace(0.0, 2 * math.pi, SEGMENTS, endpoint=False)
    around = np.outer(np.cos(angles), u) + np.outer(np.sin(angles), v)
    vertices = [start - axis * r0]
    for latitude, which in lats:
        centre, radius = (start, r0) if which == 0 else (end, r1)
        vertices.extend(centre + radius * (math.sin(latitude) * axis + math.cos(latitude) * around))
    vertices.append(end + axis * r1)
    faces = []
    ring_count = len(lats)
    for s in range(SEGMENTS):
        faces.append((0, 1 + (s + 1) % SEGMENTS, 1 + s))
    for ring in range(ring_count - 1):
        a, b = 1 + ring * SEGMENTS, 1 + (ring + 1) * SEGMENTS
        for s in range(SEGMENTS):
            n = (s + 1) % SEGMENTS
            faces.append((a + s, a + n, b + n))
            faces.append((a + s, b + n, b + s))
    top, last = len(vertices) - 1, 1 + (ring_count - 1) * SEGMENTS
    for s in range(SEGMENTS):
        faces.append((top, last + s, last + (s + 1) % SEGMENTS))
    return Mesh(np.array(vertices), np.array(faces, dtype=int))


def rounded_box(centre: np.ndarray, half: tuple[float, float, float], power: float = 4.0) -> Mesh:
    """A superellipsoid: a box with rounded edges, for the palm's pads and the wrist."""
    lats = np.linspace(-math.pi / 2, math.pi / 2, 14)[1:-1]
    lons = np.linspace(-math.pi, math.pi, 24, endpoint=False)

    def signed(value: float, exponent: float) -> float:
        return math.copysign(abs(value) ** exponent, value)

    e = 2.0 / power
    centre = np.asarray(centre, dtype=float)
    vertices = [centre + np.array([0.0, 0.0, -half[2]])]
    for lat in lats:
        for lon in lons:
            x = half[0] * signed(math.cos(lat), e) * signed(math.cos(lon), e)
            y = half[1] * signed(math.cos(lat), e) * signed(math.sin(lon), e)
            z = half[2] * signed(math.sin(lat), e)
            vertices.append(centre + np.array([x, y, z]))
    vertices.append(centre + np.array([0.0, 0.0, half[2]]))
    n = len(lons)
    faces = [(0, 1 + (s + 1) % n, 1 + s) for s in range(n)]
    for ring in range(len(lats) - 1):
        a, b = 1 + ring * n, 1 + (ring + 1) * n
        for s in range(n):
            t = (s + 1) % n
            faces += [(a + s, a + t, b + t), (a + s, b + t, b + s)]
    top, last = len(vertices) - 1, 1 + (len(lats) - 1) * n
    faces += [(top, last + s, last + (s + 1) % n) for s in range(n)]
    return Mesh(np.array(vertices), np.array(faces, dtype=int))


def wrap_joints(
    tip_angle: float, radius: float, z: float, axis_xy: np.ndarray, lengths: tuple[float, ...]
) -> np.ndarray:
    """Joint centres from the knuckle to the tip, on the circle of ``radius`` about the
    vertical axis at ``axis_xy``, consecutive ones ``lengths`` apart (chords), the tip at
    ``tip_angle``.

    Angles are about z from +x (behind the object, where the palm is); a positive angle runs
    to +y. From the tip the phalanges run back toward the palm, each joint touching the
    object: the fingers close around it this way.
    """
    angle, direction = tip_angle, -math.copysign(1.0, tip_angle)
    joints = []
    for length in (0.0, *reversed(lengths)):
        if length >= 2 * radius:
            raise ValueError("a phalanx longer than the circle's diameter cannot wrap")
        angle += direction * 2 * math.asin(length / (2 * radius))
        joints.append([*(axis_xy + radius * np.array([math.cos(angle), math.sin(angle)])), z])
    return np.array(joints[::-1])


@dataclass(frozen=True)
class MeshProportions:
    """How big the mesh hand is (1.0 is the tables' adult hand); sim/hand_shape.py varies
    the capsule hand at run time."""

    scale: float = 1.0
    finger_length: float = 1.0  # on top of scale
    thickness: float = 1.0


def finger_mesh(joints: np.ndarray, radii: tuple[float, ...]) -> Mesh:
    return merge(
        [
            tapered_capsule(joints[k], joints[k + 1], radii[k], radii[k + 1])
            for k in range(len(joints) - 1)
        ]
    )


@dataclass(frozen=True)
class HandMeshes:
    """A right hand's parts (palm frame); ``fingers`` keyed as :data:`PHALANGES`."""

    fingers: dict[str, Mesh]
    tips: dict[str, np.ndarray]
    palm: Mesh
    nails: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]  # centre, half-sizes, x axis


# Where the fingertips come to rest on the object's circle (rad from behind it, where the
# palm is): the fingers' on −y, the thumb's on +y, both on the camera's side of the axis
# and clear of its midline, so that the thumb and the fingers lie on opposite sides.
TIP_ANGLE = {"thumb": math.radians(128.0), "finger": -math.radians(140.0)}
CONTACT_GAP = 0.001


def right_hand(
    heights: dict[str, float],
    axis_xy: np.ndarray,
    object_radius: float,
    shape: MeshProportions = MeshProportions(),
) -> HandMeshes:
    """The hand closed around a vertical cylinder of ``object_radius`` at ``axis_xy``
    (palm frame), each finger at its height in ``heights``; the tips are the last joints."""
    fingers, tips, nails, joints_of = {}, {}, {}, {}
    for name, lengths in PHALANGES.items():
        scaled = tuple(length * shape.scale * shape.finger_length for length in lengths)
        radii = tuple(r * shape.scale * shape.thickness for r in JOINT_RADII[name])
        radius = object_radius + float(np.mean(radii)) + CONTACT_GAP
        tip_angle = TIP_ANGLE["thumb" if name == "thumb" else "finger"]
        joints = wrap_joints(tip_angle, radius, heights[name], axis_xy, scaled)
        joints_of[name] = joints
        fingers[name] = finger_mesh(joints, radii)
        tips[name] = joints[-1]
        tip, below = joints[-1], joints[-2]
        along = (tip - below) / np.linalg.norm(tip - below)
        outward = np.array([*(tip[:2] - axis_xy), 0.0])
        outward -= along * float(outward @ along)
        outward /= np.linalg.norm(outward)
        # The nail: on the distal phalanx's back (away from the object), short of the tip.
        nail_centre = tip - along * radii[-1] * 0.8 + outward * radii[-1] * 0.8
        nails[name] = (
            nail_centre,
            np.array([radii[-1] * 1.05, radii[-1] * 0.78, radii[-1] * 0.25]),
            along,
        )
    palm = _palm(joints_of, axis_xy, object_radius, shape)
    return HandMeshes(fingers, tips, palm, nails)


def _palm(
    joints: dict[str, np.ndarray], axis_xy: np.ndarray, object_radius: float, shape: MeshProportions
) -> Mesh:
    """The palm behind the object: metacarpals from the wrist's side to each knuckle, the
    thenar under the thumb, the heel of the hand, and the wrist."""
    s, t = shape.scale, shape.thickness
    back = axis_xy[0] + object_radius + 0.014 * s * t  # the palm's centre plane
    heights = [joints[n][0][2] for n in PHALANGES if n != "thumb"]
    low, high = min(heights), max(heights)
    parts = []
    for name in ("finger1", "finger2", "finger3", "finger4"):
        knuckle = joints[name][0]
        start = np.array([back + 0.004 * s, 0.03 * s, (knuckle[2] + (low + high) / 2) / 2])
        parts.append(tapered_capsule(start, knuckle, 0.012 * s * t, 0.0105 * s * t))
    thumb = joints["thumb"][0]
    thenar = np.array([back + 0.004 * s, 0.022 * s, thumb[2] - 0.045 * s])
    parts.append(tapered_capsule(thenar, thumb, 0.019 * s * t, 0.0115 * s * t))
    middle = (low + high) / 2
    parts.append(
        rounded_box(
            np.array([back, 0.008 * s, middle - 0.004 * s]),
            (0.013 * s * t, 0.036 * s, (high - low) / 2 + 0.022 * s),
        )
    )
    wrist = np.array([back + 0.012 * s, 0.012 * s, low - 0.03 * s])
    parts.append(
        tapered_capsule(
            wrist, wrist + np.array([0.06, 0.0, -0.06]) * s, 0.03 * s * t, 0.034 * s * t
        )
    )
    return merge(parts)


def _vec(values: np.ndarray) -> str:
    return " ".join(f"{v:.5f}" for v in values)


def hand_mjcf(
    hand: str,
    heights: dict[str, float],
    axis_xy: np.ndarray,
    object_radius: float,
    shape: MeshProportions = MeshProportions(),
) -> tuple[str, str]:
    """(assets, geoms and sites) of the receiver's ``hand`` ("right" or "left") for the body
    ``receiver_{hand}``: one mesh per finger named ``receiver_{hand}_{finger}``, its tip
    site ``…_tip``, the palm, the nails and the sleeve."""
    right = right_hand(heights, axis_xy, object_radius, shape)
    mirror = 1.0 if hand == "right" else -1.0
    flip = np.array([1.0, mirror, 1.0])

    def oriented(mesh: Mesh) -> Mesh:
        return mesh if hand == "right" else mesh.mirrored_y()

    prefix = f"receiver_{hand}"
    assets = [oriented(right.palm).mjcf(f"{prefix}_palm_mesh")]
    assets += [oriented(m).mjcf(f"{prefix}_{n}_mesh") for n, m in right.fingers.items()]
    body = [f'<geom name="{prefix}_palm" type="mesh" mesh="{prefix}_palm_mesh" material="skin"/>']
    for name in PHALANGES:
        body.append(
            f'<geom name="{prefix}_{name}" type="mesh" mesh="{prefix}_{name}_mesh" '
            'material="skin"/>'
            f'<site name="{prefix}_{name}_tip" pos="{_vec(right.tips[name] * flip)}" size="0.006"/>'
        )
        centre, half, along = right.nails[name]
        outward = np.array([*(right.tips[name][:2] - axis_xy), 0.0])
        lateral = np.cross(outward, along)
        lateral /= np.linalg.norm(lateral)
        body.append(
            f'<geom type="ellipsoid" size="{_vec(half)}" pos="{_vec(centre * flip)}" '
            f'xyaxes="{_vec(along * flip)} {_vec(lateral * flip)}" material="nail"/>'
        )
    s = shape.scale
    cuff = np.array([axis_xy[0] + object_radius + 0.075 * s, 0.012 * mirror * s, -0.04 * s])
    elbow = np.array([axis_xy[0] + 0.32, 0.012 * mirror * s, -0.3])
    body.append(
        f'<geom type="capsule" fromto="{_vec(cuff)} {_vec(elbow)}" size="{0.04 * s:.4f}" '
        'material="sleeve"/>'
    )
    return "".join(assets), "".join(body)
