"""Depth registered to colour: a depth image re-projected into the colour sensor's geometry.

Colour and depth come from two sensors (on the Gen3 the depth sensor sits about 19.5 mm
beside the colour one, HARDWARE.md §3), and PROTOCOL.md's ``camera/depth`` must be
registered to ``camera/color``. Each depth pixel is lifted to a point with the depth
sensor's intrinsics, moved by the depth-to-colour extrinsics (``p_colour = R · p_depth +
t``), and projected with the colour intrinsics. A depth pixel covers as many colour pixels
as the two focal lengths' ratio (the Gen3's colour at 1280 × 720 has about 3.6 for each of
its 480 × 270 depth pixels), so each is drawn as a square of that side; where two land on
one colour pixel the nearer wins, and colour pixels no depth pixel reaches stay 0 (no
depth). Pure numpy, no I/O.
"""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Pinhole:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def scaled_to(self, width: int, height: int) -> "Pinhole":
        """The same lens at another resolution (a stream sent smaller than calibrated)."""
        sx, sy = width / self.width, height / self.height
        return Pinhole(width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy)


# Kinova's published calibration of the Gen3's vision module (HARDWARE.md §3), and the
# offset of its depth sensor in the colour sensor's optical frame as the ROS drivers'
# static transform gives it: for when the arm's own (Kortex VisionConfig) cannot be read.
GEN3_DEPTH = Pinhole(480, 270, 360.013, 360.013, 243.872, 137.922)
GEN3_COLOR = Pinhole(1280, 720, 1297.67, 1298.63, 620.91, 238.28)
GEN3_DEPTH_TO_COLOR = (np.eye(3), np.array([-0.0195, -0.005, 0.0]))


def register_depth(
    depth_mm: np.ndarray,
    depth: Pinhole,
    color: Pinhole,
    rotation: np.ndarray,
    translation_m: np.ndarray,
) -> np.ndarray:
    """``depth_mm`` (depth's H × W, uint16, 0 = none) in ``color``'s H × W (uint16 mm)."""
    if depth_mm.shape != (depth.height, depth.width):
        raise ValueError(
            f"a {depth_mm.shape} depth image for {depth.width}×{depth.height} intrinsics"
        )
    v, u = np.nonzero(depth_mm)
    z = depth_mm[v, u].astype(np.float64) / 1000.0
    points = np.stack([(u - depth.cx) * z / depth.fx, (v - depth.cy) * z / depth.fy, z])
    moved = np.asarray(rotation, float) @ points + np.asarray(translation_m, float)[:, None]
    ahead = moved[2] > 1e-6
    moved = moved[:, ahead]
    cu = np.rint(moved[0] / moved[2] * color.fx + color.cx).astype(np.int64)
    cv = np.rint(moved[1] / moved[2] * color.fy + color.cy).astype(np.int64)
    inside = (cu >= -1) & (cu <= color.width) & (cv >= -1) & (cv <= color.height)
    mm = np.rint(moved[2, inside] * 1000.0).clip(1, 65535).astype(np.uint16)
    cu, cv = cu[inside], cv[inside]
    side = max(1, int(np.ceil(max(color.fx / depth.fx, color.fy / depth.fy))))
    offsets = np.arange(side) - side // 2
    out = np.full(color.height * color.width, np.iinfo(np.uint16).max, np.uint16)
    for dy in offsets:
        for dx in offsets:
            x, y = cu + dx, cv + dy
            keep = (x >= 0) & (x < color.width) & (y >= 0) & (y < color.height)
            np.minimum.at(out, y[keep] * color.width + x[keep], mm[keep])  # the nearer wins
    out[out == np.iinfo(np.uint16).max] = 0
    return out.reshape(color.height, color.width)
