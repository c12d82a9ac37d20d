"""Depth registered to colour (services/robot_bridge/registration.py), on geometry whose answer
is known: a wall, a near square, a depth sensor beside the colour one, Kinova's calibration.
"""

import numpy as np
import pytest

from services.robot_bridge.registration import (
    GEN3_COLOR,
    GEN3_DEPTH,
    GEN3_DEPTH_TO_COLOR,
    Pinhole,
    register_depth,
)

SAME = Pinhole(424, 240, 300.0, 300.0, 211.5, 119.5)
NO_MOVE = (np.eye(3), np.zeros(3))


def _scene(size: Pinhole = SAME) -> np.ndarray:
    """A wall at 1 m and a square at 0.5 m in the middle of the depth image."""
    depth = np.full((size.height, size.width), 1000, np.uint16)
    depth[
        size.height // 2 - 30 : size.height // 2 + 30, size.width // 2 - 40 : size.width // 2 + 40
    ] = 500
    return depth


def _near_columns(image: np.ndarray, row: int) -> tuple[int, int]:
    near = np.flatnonzero((image[row] > 0) & (image[row] < 750))
    return int(near[0]), int(near[-1])


def test_sensors_that_coincide_leave_the_image_as_it_is() -> None:
    depth = _scene()
    assert np.array_equal(register_depth(depth, SAME, SAME, *NO_MOVE), depth)


def test_a_depth_sensor_beside_the_colour_one_shifts_near_things_more_than_far_ones() -> None:
    depth = _scene()
    beside = register_depth(depth, SAME, SAME, np.eye(3), np.array([-0.0195, 0.0, 0.0]))
    left, right = _near_columns(depth, 120)
    moved_left, moved_right = _near_columns(beside, 120)
    # fx · 19.5 mm / 0.5 m = 11.7 px for the square; 5.85 px for the wall behind it.
    assert moved_left - left == pytest.approx(
        -11.7, abs=1
    ) and moved_right - right == pytest.approx(-11.7, abs=1)
    assert (beside[120, -5:] == 0).all()  # the wall's right edge, seen by no depth pixel
    assert (beside[120, 300:400] == 1000).all()


def test_the_nearer_surface_wins_a_pixel_both_reach() -> None:
    depth = _scene()
    beside = register_depth(depth, SAME, SAME, np.eye(3), np.array([0.0195, 0.0, 0.0]))
    # Moved right, the square covers the wall beside it: those pixels read the square.
    right = _near_columns(beside, 120)[1]
    assert beside[120, right] == 500 and beside[120, right + 2] == 1000
    assert right - _near_columns(depth, 120)[1] == pytest.approx(11.7, abs=1)


def test_the_gen3s_depth_at_480x270_fills_its_colour_at_1280x720() -> None:
    depth = np.full((270, 480), 1000, np.uint16)  # a wall at 1 m
    registered = register_depth(depth, GEN3_DEPTH, GEN3_COLOR, *GEN3_DEPTH_TO_COLOR)
    assert registered.shape == (720, 1280)
    filled = registered > 0
    assert set(np.unique(registered[filled])) <= {999, 1000, 1001}
    # Colour sees more than depth does (fx 1297.7 / 1280 px against 360 / 480 px): only the
    # part depth covers is filled, and there without holes from the resolution change.
    rows, cols = np.nonzero(filled)
    inner = registered[rows.min() + 2 : rows.max() - 2, cols.min() + 2 : cols.max() - 2]
    assert (inner > 0).all()


def test_a_stream_smaller_than_its_calibration_scales_its_intrinsics() -> None:
    half = GEN3_COLOR.scaled_to(640, 360)
    assert (half.fx, half.fy, half.cx, half.cy) == pytest.approx(
        (648.835, 649.315, 310.455, 119.14)
    )


def test_a_depth_image_of_another_size_than_its_intrinsics_is_refused() -> None:
    with pytest.raises(ValueError, match="480×270"):
        register_depth(np.zeros((240, 424), np.uint16), GEN3_DEPTH, GEN3_COLOR, *NO_MOVE)
