"""The human-shaped receiver's hand: closed meshes, fingers that wrap the object, a grasp."""

import math

import numpy as np
import pytest

from sim.hand import PHALANGES, Mesh, MeshProportions, right_hand, tapered_capsule, wrap_joints


def _volume(mesh: Mesh) -> float:
    """Signed volume: positive when every face winds counter-clockwise seen from outside."""
    a, b, c = (mesh.vertices[mesh.faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6)


def test_a_capsule_is_closed_and_faces_outward() -> None:
    radius, length = 0.01, 0.05
    capsule = tapered_capsule(np.zeros(3), np.array([length, 0.0, 0.0]), radius, radius)
    exact = math.pi * radius**2 * length + 4 / 3 * math.pi * radius**3
    assert _volume(capsule) == pytest.approx(exact, rel=0.05)
    edges = np.sort(np.concatenate([capsule.faces[:, [0, 1]], capsule.faces[:, [1, 2]],
                                    capsule.faces[:, [2, 0]]]), axis=1)  # fmt: skip
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()  # watertight: every edge joins two faces
    assert _volume(capsule.mirrored_y()) == pytest.approx(_volume(capsule))


def test_a_tapered_capsule_is_thinner_at_its_tip() -> None:
    capsule = tapered_capsule(np.zeros(3), np.array([0.0, 0.0, 0.04]), 0.01, 0.006)
    top = capsule.vertices[capsule.vertices[:, 2] > 0.04]
    bottom = capsule.vertices[capsule.vertices[:, 2] < 0.0]
    assert np.abs(top[:, :2]).max() < np.abs(bottom[:, :2]).max()
    assert _volume(capsule) > 0


def test_the_joints_of_a_wrapping_finger_lie_on_the_circle_a_phalanx_apart() -> None:
    lengths = (0.044, 0.025, 0.021)
    joints = wrap_joints(-math.radians(140), 0.042, 0.05, np.array([-0.05, 0.0]), lengths)
    assert len(joints) == 4
    assert math.degrees(math.atan2(joints[-1][1], joints[-1][0] + 0.05)) == pytest.approx(-140)
    radii = np.linalg.norm(joints[:, :2] - (-0.05, 0.0), axis=1)
    assert radii == pytest.approx(0.042)
    assert np.linalg.norm(np.diff(joints, axis=0), axis=1) == pytest.approx(lengths)
    assert (joints[:, 2] == 0.05).all() and (joints[:, 1] < 0).all()  # the −y side
    with pytest.raises(ValueError, match="cannot wrap"):
        wrap_joints(0.5, 0.01, 0.0, np.zeros(2), (0.03,))


@pytest.mark.parametrize("scale", [0.8, 1.0, 1.2])
def test_the_fingers_close_around_the_object_with_the_thumb_on_the_other_side(scale) -> None:
    heights = dict(zip(PHALANGES, (0.075, 0.07, 0.05, 0.03, 0.01), strict=True))
    axis, radius = np.array([-0.05, 0.0]), 0.0325
    hand = right_hand(heights, axis, radius, MeshProportions(scale=scale))
    for name, tip in hand.tips.items():
        offset = tip[:2] - axis
        assert np.linalg.norm(offset) > radius  # outside the object, touching it
        assert offset[0] < 0  # wrapped round to the camera's side of the object's axis
        assert (offset[1] > 0) == (name == "thumb")
    for mesh in (*hand.fingers.values(), hand.palm):
        assert _volume(mesh) > 0


def test_the_mesh_hand_in_the_lab_is_boxed_and_makes_the_grasp() -> None:
    from services.fingertip_detector.grasp_rule import (
        FINGER,
        THUMB,
        fingertip_points,
        grasped,
        object_planes,
    )
    from sim.frames import FrameSource
    from sim.receiver import plan_trial, subject

    source = FrameSource(hand_model="mesh")
    try:
        intrinsics = source.lab.intrinsics()
        for subject_id in ("s01", "s03"):  # a right and a left hand
            trial = plan_trial(subject(subject_id), "hold", 0)
            (frame,) = source.trial_frames(trial, [trial.onset_s + 0.3])
            assert len(frame.fingertips) >= 3
            boxes = np.array(
                [[*t.box, 1.0, THUMB if t.name == "thumb" else FINGER] for t in frame.fingertips]
            )
            points = fingertip_points(
                boxes, frame.depth, intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
            )
            assert grasped(points, boxes[:, 5].astype(int), object_planes("power")), subject_id
    finally:
        source.close()
