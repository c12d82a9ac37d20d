"""Depth registered to colour (services/robot_bridge/registration.py), one frame's cost.

The Gen3's 480 × 270 depth into its colour at each size the module streams, with Kinova's
calibration, on a scene of a plane and a nearer box (every pixel with depth, an occluding
edge). The first call of a calibration computes its rays; the median is of the frames
after it.

Run: .venv/bin/python -m bench.bench_registration
"""

import time

import numpy as np

from bench._harness import result
from services.robot_bridge.registration import (
    GEN3_COLOR,
    GEN3_DEPTH,
    GEN3_DEPTH_TO_COLOR,
    register_depth,
)

SIZES = ((320, 240), (640, 480), (1280, 720), (1920, 1080))
FRAMES = 15


def _scene() -> np.ndarray:
    rng = np.random.default_rng(0)
    depth = np.full((GEN3_DEPTH.height, GEN3_DEPTH.width), 900, np.uint16)
    depth[90:190, 150:300] = 450  # a box in front of the plane
    return (depth + rng.integers(0, 6, depth.shape)).astype(np.uint16)


def main() -> None:
    depth_mm = _scene()
    figures: dict[str, float] = {}
    print(f"{'colour':>10}{'first ms':>10}{'median ms':>11}{'p90 ms':>8}{'frames/s':>10}")
    for width, height in SIZES:
        color = GEN3_COLOR.scaled_to(width, height)
        started = time.perf_counter()
        register_depth(depth_mm, GEN3_DEPTH, color, *GEN3_DEPTH_TO_COLOR)
        first = (time.perf_counter() - started) * 1000
        times = []
        for _ in range(FRAMES):
            started = time.perf_counter()
            register_depth(depth_mm, GEN3_DEPTH, color, *GEN3_DEPTH_TO_COLOR)
            times.append((time.perf_counter() - started) * 1000)
        median, p90 = float(np.median(times)), float(np.percentile(times, 90))
        print(f"{width}x{height:<5}{first:>10.1f}{median:>11.1f}{p90:>8.1f}{1000 / median:>10.0f}")
        figures[f"ms_{width}x{height}"] = round(median, 1)
    result(**figures)


if __name__ == "__main__":
    main()
