"""The push guard: no release on an action estimate while the receiver pushes (pure)."""

import math

import numpy as np
import pytest

from common import gen3
from services.fusion.force import ForceConfig
from services.fusion.push_guard import PushGuard

MS = 1_000_000
Q = np.asarray(gen3.Q_HANDOVER, dtype=float)
TAU0 = np.array([0.3, -12.0, 0.4, -5.0, 0.1, -2.0, 0.05])


def torques_for(force: np.ndarray, grasp: str = "pinch") -> np.ndarray:
    """τ = τ₀ − Jᵀ F (LAB.md §1): what the arm reads with ``force`` at the object."""
    jacobian = gen3.Gen3Kinematics(grasp=grasp).linear_jacobian(Q)
    return TAU0 - jacobian.T @ force


def fed(
    force: tuple[float, float, float], pull_n: float = 0.0, quiet_ms: int = 800
) -> tuple[PushGuard, int]:
    """A guard that saw the arm untouched for ``quiet_ms``, then ``force`` for 300 ms; and
    the stamp of its newest sample."""
    guard = PushGuard.for_gen3(3.0, 100.0, ForceConfig(), pull_n)
    guard.set_grasp("pinch")
    t = 0
    for _ in range(quiet_ms // 25):
        guard.push(t, Q, TAU0)
        t += 25 * MS
    loaded = torques_for(np.asarray(force, dtype=float))
    for _ in range(12):
        guard.push(t, Q, loaded)
        t += 25 * MS
    return guard, t - 25 * MS


def test_a_push_back_toward_the_robot_blocks_a_release() -> None:
    guard, now = fed((-6.0, 0.5, -1.0))
    problem = guard.problem(now, "pull-up")
    assert problem is not None and problem.startswith("pushed") and "back" in problem


def test_a_push_straight_down_blocks_a_release() -> None:
    guard, now = fed((0.0, 0.0, -5.0))
    problem = guard.problem(now, "hold")
    assert problem is not None and "down" in problem


@pytest.mark.parametrize(
    "force",
    [
        (
            5.0 * math.cos(math.radians(30)),
            0.0,
            -5.0 * math.sin(math.radians(30)),
        ),  # a pull 30° down
        (8.0, 2.0, 4.0),  # a pull-up
        (0.2, -0.3, 1.5),  # a hold carrying part of the weight
        (0.0, 0.0, 0.0),  # flat torques, as a client that plays the arm may send
    ],
)
def test_receiving_forces_and_flat_torques_do_not_block(force: tuple[float, float, float]) -> None:
    guard, now = fed(force)
    assert guard.problem(now, "pull") is None


def test_the_estimate_is_the_force_applied_in_the_handover_frame() -> None:
    guard, now = fed((-6.0, 0.5, -1.0))
    mean = guard.mean_force(now)
    assert mean is not None
    np.testing.assert_allclose(mean, [-6.0, 0.5, -1.0], atol=0.05)


def test_without_a_baseline_a_release_waits() -> None:
    guard = PushGuard.for_gen3(3.0, 100.0, ForceConfig())
    guard.push(0, Q, TAU0)
    problem = guard.problem(0, "pull")
    assert problem is not None and problem.startswith("missing")


def test_the_pull_check_is_off_by_default_and_refuses_an_unborne_pull_when_on() -> None:
    flat, now = fed((0.0, 0.0, 0.0))
    assert flat.problem(now, "pull") is None
    strict, now = fed((0.3, 0.0, 0.0), pull_n=1.0)
    problem = strict.problem(now, "pull")
    assert problem is not None and problem.startswith("not pulled")
    assert strict.problem(now, "hold") is None
    pulled, later = fed((4.0, 0.0, 0.5), pull_n=1.0)
    assert pulled.problem(later, "pull-up") is None


def test_a_new_handover_forgets_the_force() -> None:
    guard, now = fed((-6.0, 0.0, 0.0))
    guard.reset()
    assert guard.mean_force(now) is None


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError):
        PushGuard.for_gen3(0.0, 100.0, ForceConfig())
    with pytest.raises(ValueError):
        PushGuard.for_gen3(3.0, 100.0, ForceConfig(), pull_n=-1.0)
