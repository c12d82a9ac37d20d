"""The vision grasp rule (LAB.md §6): pure functions, no I/O.

Fingertips are back-projected from their boxes with the registered depth: the median of
the valid depth inside the box (holes, i.e. zeros, ignored), NaN when there is none. The
held object lies between a front and a back plane, known from the hand's grasp geometry,
the camera's calibration and the object's size in the catalogue (:func:`object_planes`):
both are perpendicular to the tool axis, the direction in which the hand holds the object
out. The rule holds when at least
three fingertips lie between the planes, the thumb on one side of the object's axis and at
least two other fingertips on the other.
"""

from dataclasses import dataclass

import numpy as np

from common import gen3
from common.objects import DEFAULT_OBJECT, centre_tool, held_object

THUMB, FINGER = 1, 0  # detection classes
# Depth sees a fingertip's surface, up to a finger's thickness nearer than its centre line,
# and receivers' fingertips rest on the object's flanks: the planes are the object's faces
# moved out by this much (m).
FINGERTIP_MARGIN = 0.025


@dataclass(frozen=True)
class ObjectPlanes:
    """Where the held object is, in the camera frame (metres).

    ``centre`` is on the object's axis, ``normal`` (unit) points from the front plane to
    the back plane, which lie ``half_depth`` before and behind ``centre``; ``lateral``
    (unit, across the axis) tells the object's two sides apart.
    """

    centre: tuple[float, float, float]
    normal: tuple[float, float, float]
    lateral: tuple[float, float, float]
    half_depth: float

    def __post_init__(self) -> None:
        if not self.half_depth > 0:
            raise ValueError("the front plane must lie before the back plane (half_depth > 0)")
        for name in ("normal", "lateral"):
            if not np.isclose(np.linalg.norm(getattr(self, name)), 1.0, atol=1e-6):
                raise ValueError(f"`{name}` must be a unit vector")

    @classmethod
    def facing_camera(cls, front_z: float, back_z: float, axis_x: float) -> "ObjectPlanes":
        """Planes perpendicular to the optical axis, the object's axis at ``x = axis_x``."""
        if not front_z < back_z:
            raise ValueError("the front plane must lie before the back plane")
        centre = (axis_x, 0.0, (front_z + back_z) / 2)
        return cls(centre, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (back_z - front_z) / 2)


def object_planes(
    grasp: str, held: str = DEFAULT_OBJECT, margin: float = FINGERTIP_MARGIN
) -> ObjectPlanes:
    """The planes of the object ``held`` (a name in common/objects.py's catalogue) in the
    wrist camera's frame, for ``power`` or ``pinch``: its faces before and behind its centre
    along the tool axis, moved out by ``margin``."""
    if grasp not in gen3.GRASP_CENTRES_TOOL:
        raise ValueError(f"grasp {grasp!r} must be one of {sorted(gen3.GRASP_CENTRES_TOOL)}")
    to_camera = gen3.camera_rotation_tool().T
    item = held_object(held)
    centre = gen3.tool_to_camera(np.array(centre_tool(item, grasp)))
    normal = to_camera @ np.array([0.0, 0.0, 1.0])  # tool z: from the robot to the receiver
    lateral = to_camera @ np.array([1.0, 0.0, 0.0])  # tool x: across the fingers' plane
    half_depth = item.half_depth + margin
    return ObjectPlanes(tuple(centre), tuple(normal), tuple(lateral), half_depth)


def fingertip_points(
    boxes: np.ndarray,
    depth_mm: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    depth_scale: float = 0.001,
) -> np.ndarray:
    """(N, ≥4) boxes [x0, y0, x1, y1, …] in pixels → (N, 3) points in metres, NaN if no depth."""
    boxes = np.asarray(boxes, dtype=float).reshape(-1, np.shape(boxes)[-1] if len(boxes) else 4)
    height, width = depth_mm.shape
    points = np.full((len(boxes), 3), np.nan)
    for index, (x0, y0, x1, y1) in enumerate(boxes[:, :4]):
        left, top = max(int(np.floor(x0)), 0), max(int(np.floor(y0)), 0)
        right, bottom = min(int(np.ceil(x1)), width), min(int(np.ceil(y1)), height)
        patch = depth_mm[top:bottom, left:right]
        valid = patch[patch > 0]
        if valid.size == 0:
            continue
        z = float(np.median(valid)) * depth_scale
        u, v = (x0 + x1) / 2, (y0 + y1) / 2
        points[index] = ((u - cx) * z / fx, (v - cy) * z / fy, z)
    return points


def grasped(points: np.ndarray, classes: np.ndarray, planes: ObjectPlanes) -> bool:
    """True when ≥ 3 fingertips lie between the planes, thumb on one side, ≥ 2 on the other."""
    points, classes = np.asarray(points, dtype=float).reshape(-1, 3), np.asarray(classes)
    finite = np.isfinite(points).all(axis=1)
    offsets = np.where(finite[:, None], points, 0.0) - np.asarray(planes.centre)
    depth = offsets @ np.asarray(planes.normal)
    between = finite & (np.abs(depth) <= planes.half_depth)
    if between.sum() < 3:
        return False
    side = np.sign(offsets @ np.asarray(planes.lateral))
    thumbs = between & (classes == THUMB)
    others = between & (classes != THUMB)
    for thumb_side in (-1.0, 1.0):
        if (thumbs & (side == thumb_side)).any() and (others & (side == -thumb_side)).sum() >= 2:
            return True
    return False
