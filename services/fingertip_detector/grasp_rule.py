"""The vision grasp rule (LAB.md §6): pure functions, no I/O.

Fingertips are back-projected from their boxes with the registered depth: the median of
the valid depth inside the box (holes, i.e. zeros, ignored), NaN when there is none. The
object lies between a front and a back plane, both perpendicular to the camera's optical
axis, known from the hand's grasp geometry, and its axis projects to a line ``x = axis_x``
in the camera frame. The rule holds when at least three fingertips lie between the
planes, the thumb on one side of the axis and at least two other fingertips on the other.
"""

from dataclasses import dataclass

import numpy as np

THUMB, FINGER = 1, 0  # detection classes


@dataclass(frozen=True)
class ObjectPlanes:
    """Where the held object is, in the camera frame (metres)."""

    front_z: float  # depth of the plane through the object's near face
    back_z: float  # depth of the plane through its far face
    axis_x: float  # the object's axis, as x in the camera frame at its depth

    def __post_init__(self) -> None:
        if not self.front_z < self.back_z:
            raise ValueError("the front plane must lie before the back plane")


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
    between = np.isfinite(points).all(axis=1)
    between &= (points[:, 2] >= planes.front_z) & (points[:, 2] <= planes.back_z)
    if between.sum() < 3:
        return False
    side = np.sign(points[:, 0] - planes.axis_x)
    thumbs = between & (classes == THUMB)
    others = between & (classes != THUMB)
    for thumb_side in (-1.0, 1.0):
        if (thumbs & (side == thumb_side)).any() and (others & (side == -thumb_side)).sum() >= 2:
            return True
    return False
