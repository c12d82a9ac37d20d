"""Depth registered to colour: a depth image re-projected into the colour sensor's geometry.

Colour and depth come from two sensors (on the Gen3 the depth sensor sits about 19.5 mm
beside the colour one, HARDWARE.md §3), and PROTOCOL.md's ``camera/depth`` must be
registered to ``camera/color``. Each depth pixel is lifted to a point with the depth
sensor's intrinsics, moved by the depth-to-colour extrinsics (``p_colour = R · p_depth +
t``), and projected with the colour intrinsics. A depth pixel covers as many colour pixels
as the two focal lengths' ratio (the Gen3's colour at 1280 × 720 has about 3.6 for each of
its 480 × 270 depth pixels), so each is drawn as a square of that side; where two land on
one colour pixel the nearer wins, and colour pixels no depth pixel reaches stay 0 (no
depth). Pure numpy, no I/O; each calibration's per-pixel rays are computed once
(``bench/bench_registration.py`` times a frame).
"""

from dataclasses import dataclass
from functools import lru_cache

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


class DepthRegistration:
    """One calibration's registration, its per-pixel geometry computed once.

    Each depth pixel's ray through the depth lens, turned by the rotation, is the same for
    every frame, so a frame costs only its depths: the point is ``z · ray + t``. Colour's
    buffer is padded by a square's side, so a square needs no bounds check of its own.
    """

    def __init__(
        self, depth: Pinhole, color: Pinhole, rotation: np.ndarray, translation_m: np.ndarray
    ) -> None:
        self.depth, self.color = depth, color
        v, u = np.mgrid[0 : depth.height, 0 : depth.width]
        rays = np.stack(
            [(u.ravel() - depth.cx) / depth.fx, (v.ravel() - depth.cy) / depth.fy, np.ones(u.size)]
        )
        self.turned = np.asarray(rotation, float) @ rays  # 3 × pixels
        self.translation = np.asarray(translation_m, float).reshape(3, 1)
        self.side = max(1, int(np.ceil(max(color.fx / depth.fx, color.fy / depth.fy))))
        self.pad = self.side
        self.padded_width = color.width + 2 * self.pad
        offsets = np.arange(self.side) - self.side // 2
        self.steps = [int(dy * self.padded_width + dx) for dy in offsets for dx in offsets]

    def __call__(self, depth_mm: np.ndarray) -> np.ndarray:
        depth, color = self.depth, self.color
        if depth_mm.shape != (depth.height, depth.width):
            raise ValueError(
                f"a {depth_mm.shape} depth image for {depth.width}×{depth.height} intrinsics"
            )
        flat = depth_mm.ravel()
        seen = np.flatnonzero(flat)
        z = flat[seen] / 1000.0
        moved = self.turned[:, seen] * z + self.translation
        ahead = moved[2] > 1e-6
        moved = moved[:, ahead]
        cu = np.rint(moved[0] / moved[2] * color.fx + color.cx).astype(np.int64)
        cv = np.rint(moved[1] / moved[2] * color.fy + color.cy).astype(np.int64)
        # A square reaches at most side // 2 beyond its centre, and the padding is a side.
        inside = (cu >= -1) & (cu <= color.width) & (cv >= -1) & (cv <= color.height)
        mm = np.rint(moved[2, inside] * 1000.0).clip(1, 65535).astype(np.uint16)
        base = (cv[inside] + self.pad) * self.padded_width + (cu[inside] + self.pad)
        padded_height = color.height + 2 * self.pad
        out = np.full(padded_height * self.padded_width, np.iinfo(np.uint16).max, np.uint16)
        for step in self.steps:
            np.minimum.at(out, base + step, mm)  # the nearer wins
        out[out == np.iinfo(np.uint16).max] = 0
        grid = out.reshape(padded_height, self.padded_width)
        return grid[self.pad : self.pad + color.height, self.pad : self.pad + color.width].copy()


@lru_cache(maxsize=8)
def _registration(
    depth: Pinhole, color: Pinhole, rotation: bytes, translation_m: bytes
) -> DepthRegistration:
    return DepthRegistration(
        depth,
        color,
        np.frombuffer(rotation).reshape(3, 3),
        np.frombuffer(translation_m).reshape(3),
    )


def register_depth(
    depth_mm: np.ndarray,
    depth: Pinhole,
    color: Pinhole,
    rotation: np.ndarray,
    translation_m: np.ndarray,
) -> np.ndarray:
    """``depth_mm`` (depth's H × W, uint16, 0 = none) in ``color``'s H × W (uint16 mm); the
    calibration's geometry is kept for the next frames (the last few calibrations')."""
    rotation_bytes = np.ascontiguousarray(rotation, float).tobytes()
    translation_bytes = np.ascontiguousarray(translation_m, float).tobytes()
    return _registration(depth, color, rotation_bytes, translation_bytes)(depth_mm)
