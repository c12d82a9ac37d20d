"""The force baseline's estimate against known wrenches, and its trigger rule."""

import numpy as np
import pytest

from common import gen3
from services.fusion.force import ForceConfig, ForceMonitor

MS = 1_000_000
Q_OTHER = np.radians([20.0, 30.0, 170.0, 250.0, 10.0, 40.0, 80.0])


@pytest.fixture(scope="module")
def kinematics() -> dict[str, gen3.Gen3Kinematics]:
    return {grasp: gen3.Gen3Kinematics(grasp=grasp) for grasp in ("pinch", "power")}


def torques(model: gen3.Gen3Kinematics, q: np.ndarray, force: np.ndarray) -> np.ndarray:
    """LAB.md §1: held still, τ = g(q) − Jᵀ(q) F for a force F at the object."""
    return model.gravity(q) - model.linear_jacobian(q).T @ force


@pytest.mark.parametrize("grasp", ["pinch", "power"])
@pytest.mark.parametrize("q", [np.asarray(gen3.Q_HANDOVER), Q_OTHER], ids=["handover", "other"])
def test_the_estimate_recovers_a_known_force(kinematics, grasp: str, q: np.ndarray) -> None:
    model = kinematics[grasp]
    rng = np.random.default_rng(7)
    for force in rng.uniform(-25, 25, size=(10, 3)):
        estimate = model.estimate_force(q, torques(model, q, force), model.gravity(q))
        assert np.allclose(estimate, force, atol=1e-6)


def feed(monitor: ForceMonitor, model, profile: list[tuple[float, np.ndarray]], t0: int = 0):
    """(duration ms, force) pieces at 40 Hz; returns the triggers and the last stamp."""
    q = np.asarray(gen3.Q_HANDOVER)
    fired, stamp = [], t0
    for duration_ms, force in profile:
        for _ in range(round(duration_ms / 25)):
            stamp += 25 * MS
            out = monitor.push(stamp, q, torques(model, q, np.asarray(force, dtype=float)))
            if out is not None:
                fired.append(out)
    return fired, stamp


REST = (0.0, 0.0, 0.0)


def test_a_pull_triggers_once_after_the_minimum_time(kinematics) -> None:
    monitor = ForceMonitor(ForceConfig(threshold_n=3.0, min_duration_ms=200), kinematics)
    monitor.set_grasp("pinch")
    fired, _ = feed(monitor, kinematics["pinch"], [(700, REST), (600, (8.0, 1.0, 2.0))])
    [trigger] = fired
    assert trigger.stamp_ns - trigger.onset_ns == 200 * MS
    assert trigger.toward_n == pytest.approx(8.0, abs=1e-6)
    assert np.allclose(trigger.force_n, (8.0, 1.0, 2.0), atol=1e-6)


@pytest.mark.parametrize(
    "profile",
    [
        [(700, REST), (150, (30.0, 0.0, 0.0)), (500, REST)],  # the longest bump of LAB.md
        [(700, REST), (900, (-15.0, 0.0, -8.0)), (800, REST)],  # a push, and its end
        [(700, REST), (900, (0.0, 20.0, 0.0)), (800, REST)],  # sideways
        [(700, REST), (900, (2.0, 0.0, 1.0))],  # below the threshold
    ],
    ids=["bump", "push-and-let-go", "sideways", "weak"],
)
def test_what_is_not_a_pull_never_triggers(kinematics, profile) -> None:
    monitor = ForceMonitor(ForceConfig(), kinematics)
    monitor.set_grasp("pinch")
    fired, _ = feed(monitor, kinematics["pinch"], profile)
    assert fired == []


def test_a_slow_pull_is_measured_from_the_baseline_before_it_began(kinematics) -> None:
    monitor = ForceMonitor(ForceConfig(threshold_n=3.0, min_duration_ms=200), kinematics)
    monitor.set_grasp("pinch")
    ramp = [(25, (x, 0.0, 0.0)) for x in np.linspace(0.1, 2.9, 30)]  # 0.75 s under 3 N
    fired, _ = feed(monitor, kinematics["pinch"], [(700, REST), *ramp, (400, (4.0, 0, 0))])
    [trigger] = fired
    assert trigger.toward_n == pytest.approx(4.0, abs=0.5)  # not 4 − (the ramp so far)


def test_the_grasp_selects_where_the_force_acts(kinematics) -> None:
    monitor = ForceMonitor(ForceConfig(), kinematics)
    monitor.set_grasp("power")
    fired, _ = feed(monitor, kinematics["power"], [(700, REST), (400, (6.0, 0, 0))])
    assert len(fired) == 1 and fired[0].toward_n == pytest.approx(6.0, abs=1e-6)
    monitor.set_grasp("pinch")  # a new grasp starts the baseline afresh
    assert monitor.baseline(10**12) is None


def test_the_kept_baseline_is_the_mean_of_the_quiet_samples_in_its_window(kinematics) -> None:
    """The running sum (kept for fusion's per-sample cost) against the plain definition:
    the mean of the quiet samples stamped within [t − 600 ms, t − 100 ms], t the reference
    (now, or the start of the force under way), over rests, pushes and pulls with jitter."""
    model = kinematics["pinch"]
    q = np.asarray(gen3.Q_HANDOVER)
    config = ForceConfig()
    monitor = ForceMonitor(config, kinematics)
    rng = np.random.default_rng(3)
    quiet: list[tuple[int, np.ndarray]] = []
    stamp = 0
    for piece in range(40):
        force = np.zeros(3) if piece % 2 == 0 else rng.uniform(-12, 12, 3)
        for _ in range(int(rng.integers(5, 40))):
            stamp += int(rng.integers(15, 35)) * MS
            effort = torques(model, q, force) + rng.normal(0, 0.03, 7)
            reference = stamp if monitor.active_since is None else monitor.active_since
            expected = [
                tau for t, tau in quiet if reference - 600 * MS <= t <= reference - 100 * MS
            ]
            before = monitor.baseline(reference)
            if len(expected) < 2:
                assert before is None
            else:
                assert before is not None and np.allclose(before, np.mean(expected, axis=0))
            monitor.push(stamp, q, effort)
            if monitor.active_since is None:
                quiet.append((stamp, np.asarray(effort)))
