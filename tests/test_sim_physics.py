"""The simulated lab against independent physics: pinocchio, geometry, LAB.md's ranges."""

import math

import numpy as np
import pytest

from common import gen3
from sim import receiver
from sim.lab import GRASP_HOLD_MIN_N, GRASP_LOSS_S, Lab
from sim.trial import TrialRun


@pytest.fixture(scope="module")
def lab() -> Lab:
    return Lab(seed=1)


@pytest.fixture(scope="module")
def kinematics() -> gen3.Gen3Kinematics:
    return gen3.Gen3Kinematics()


def test_the_arm_rests_at_the_handover_pose_with_a_small_deflection(lab: Lab) -> None:
    lab.reset()
    error = lab.joint_positions() - np.asarray(gen3.Q_HANDOVER)
    assert np.abs(error).max() < 0.005  # rad: stiff position mode, the bottle's load only


def test_gravity_torques_agree_with_pinocchio(lab: Lab, kinematics: gen3.Gen3Kinematics) -> None:
    lab.reset()
    lab.step(0.5)
    measured = lab.joint_torques(noisy=False)
    q = lab.joint_positions()
    expected = kinematics.inverse_dynamics(q, np.zeros(7), np.zeros(7))  # RNEA at rest
    assert np.allclose(expected, kinematics.gravity(q))
    loaded = np.abs(expected) > 1.0
    assert loaded.sum() >= 3
    assert np.allclose(measured[loaded], expected[loaded], rtol=0.05)
    assert np.abs(measured[~loaded] - expected[~loaded]).max() < 0.1


@pytest.mark.parametrize("grasp", ["power", "pinch"])
@pytest.mark.parametrize("force", [(10.0, 0.0, 0.0), (0.0, -8.0, 0.0), (6.0, 4.0, 12.0)])
def test_a_known_force_changes_torques_by_minus_jt_f(
    lab: Lab, force: tuple[float, float, float], grasp: str
) -> None:
    kinematics = gen3.Gen3Kinematics(grasp=grasp)
    lab.reset(grasp=grasp)
    before = lab.joint_torques(noisy=False)
    lab.receiver_force[:] = force
    lab.step(1.5)
    change = lab.joint_torques(noisy=False) - before
    expected = -kinematics.linear_jacobian(lab.joint_positions()).T @ np.asarray(force)
    assert np.linalg.norm(change - expected) <= 0.05 * np.linalg.norm(expected)
    estimate = kinematics.estimate_force(lab.joint_positions(), before + change, before)
    assert np.linalg.norm(estimate - np.asarray(force)) <= 0.05 * np.linalg.norm(force)


def test_torque_sensing_has_noise_and_a_slow_bias(lab: Lab) -> None:
    lab.reset()
    quiet = np.array([lab.joint_torques(noisy=False) for _ in range(200)])
    noisy = np.array([lab.joint_torques() for _ in range(200)])
    assert np.allclose(quiet.std(axis=0), 0)
    assert (noisy.std(axis=0) > 0.01).all()
    assert (noisy.std(axis=0) < 0.1).all()


def _open_fingers(lab: Lab, speed: float = 0.5, seconds: float = 1.5) -> None:
    """Open at a constant speed, as the SDH releases."""
    start = lab.finger_positions()
    steps = int(seconds / 0.01)
    for i in range(1, steps + 1):
        target = start.copy()
        target[1:] = start[1:] - speed * 0.01 * i
        lab.set_finger_targets(np.maximum(target, -0.6))
        lab.step(0.01)


def test_release_to_a_holding_receiver_leaves_the_bottle_with_them(lab: Lab) -> None:
    lab.reset()
    trial = receiver.plan_trial(receiver.subject("s01"), "hold", 0)
    run = TrialRun(lab, trial)
    while run.t < trial.onset_s + 0.6:
        run.tick()
    assert lab.object_holder == "robot" and lab.receiver_holding
    _open_fingers(lab)
    for _ in range(500):
        run.tick()
    assert lab.object_holder == "human"
    assert lab.data.xpos[lab.bottle_body][2] > 0.3  # still up in the receiver's hand


def test_release_without_a_receiver_drops_the_bottle(lab: Lab) -> None:
    lab.reset()
    _open_fingers(lab)
    assert lab.object_holder in ("falling", "dropped")
    lab.step(1.5)
    assert lab.object_holder == "dropped"
    assert lab.data.xpos[lab.bottle_body][2] < 0.2


def test_a_push_does_not_take_the_bottle(lab: Lab) -> None:
    lab.reset()
    trial = receiver.plan_trial(receiver.subject("s02"), "push", 0)
    run = TrialRun(lab, trial)
    while run.t < trial.onset_s + 1.0:
        run.tick()
    _open_fingers(lab)
    lab.step(1.5)
    assert lab.object_holder == "dropped"


def test_a_dip_of_the_pads_force_shorter_than_the_loss_time_keeps_the_grasp(
    lab: Lab, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The solver's pad forces chatter to zero for a 1 ms step or two while a push swings the
    # wrist; a grasp is lost only once they stay under the minimum for GRASP_LOSS_S.
    lab.reset()
    measured = lab.pad_normal_force
    assert measured() > 10 * GRASP_HOLD_MIN_N
    dip_ends = lab.time + 0.008  # spans a check (every 5 ms) and ends inside GRASP_LOSS_S
    monkeypatch.setattr(lab, "pad_normal_force", lambda: 0.0 if lab.time < dip_ends else measured())
    for _ in range(50):
        lab.step(0.001)
    assert lab.object_holder == "robot"
    fell_at = lab.time
    monkeypatch.setattr(lab, "pad_normal_force", lambda: 0.0)
    while lab.object_holder == "robot" and lab.time < fell_at + 0.1:
        lab.step(0.001)
    assert lab.object_holder == "falling"
    assert lab.time - fell_at >= GRASP_LOSS_S - 1e-9
    assert lab.released_at is not None and lab.released_at - fell_at < 0.006  # the first check


def test_tactile_pads_read_the_grasp(lab: Lab) -> None:
    lab.reset()
    pads = lab.tactile()
    assert pads.shape == (6, 13, 6) and pads.dtype.kind == "i"
    assert pads.min() >= 0 and pads.max() <= 4095
    assert (pads[1::2].max(axis=(1, 2)) > 200).all()  # every distal pad presses on the bottle
    _open_fingers(lab)
    assert lab.tactile().max() == 0


def test_depth_of_the_bottle_front_face_matches_the_geometry() -> None:
    lab = Lab(camera_size=(424, 240))
    try:
        colour, depth = lab.render()
        assert colour.shape == (240, 424, 3) and depth.dtype == np.uint16
        intrinsics = lab.intrinsics()
        position, rotation = lab.camera_pose()
        centre = lab.data.xpos[lab.bottle_body]
        checked = 0
        for height in (0.03, 0.06, 0.09):  # the free upper half of the bottle
            point = centre + np.array([0.0, 0.0, height])
            u, v = _project(rotation.T @ (point - position), intrinsics)
            ray = rotation @ np.array(
                [(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, 1.0]
            )
            hit = _ray_cylinder(position, ray, centre, gen3.BOTTLE_RADIUS)
            expected_mm = (rotation.T @ (hit - position))[2] * 1000
            assert abs(depth[round(v), round(u)] - expected_mm) < 10.0
            checked += 1
        assert checked == 3
    finally:
        lab.close()


def _project(point_camera: np.ndarray, k) -> tuple[float, float]:
    x, y, z = point_camera
    return k.fx * x / z + k.cx, k.fy * y / z + k.cy


def _ray_cylinder(origin, ray, centre, radius) -> np.ndarray:
    """First hit of a ray with the vertical cylinder through ``centre``."""
    o, d = (origin - centre)[:2], ray[:2]
    a, b, c = d @ d, 2 * o @ d, o @ o - radius**2
    t = (-b - math.sqrt(b * b - 4 * a * c)) / (2 * a)
    return origin + t * ray
