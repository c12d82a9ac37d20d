"""A receiving act that began while the arm had yielded to a push (yielded.py)."""

import numpy as np
import pytest

from services.torque_classifier.yielded import (
    HELD,
    PULL_N,
    RETURN_RAD,
    RULE,
    YieldWatch,
    held_pull,
)

REST_POSE = np.linspace(0.1, 0.7, 7)


def _held(force: tuple[float, float, float], ripple: float = 0.0) -> np.ndarray:
    wave = ripple * np.sin(np.linspace(0, 4 * np.pi, HELD))[:, None]
    return np.asarray(force, dtype=float) + wave * np.array([1.0, 0.0, 0.0])


class TestHeldPull:
    def test_a_pull_toward_the_receiver_held_is_a_pull(self) -> None:
        assert held_pull(_held((10.0, 3.0, 0.5))) == "pull"

    def test_a_force_more_up_than_toward_the_receiver_is_a_pull_up(self) -> None:
        assert held_pull(_held((5.0, 0.0, 6.0))) == "pull-up"

    def test_a_push_let_go_back_to_its_rest_is_nothing(self) -> None:
        assert held_pull(_held((0.3, -0.2, 0.4))) is None

    def test_a_push_still_on_pushes_back_or_down_and_is_nothing(self) -> None:
        assert held_pull(_held((-9.0, 0.0, -4.0))) is None
        assert held_pull(_held((0.5, 0.0, -12.0))) is None

    def test_a_force_under_the_threshold_is_nothing(self) -> None:
        assert held_pull(_held((PULL_N - 0.2, 0.0, 0.0))) is None

    def test_a_force_that_rings_through_zero_is_not_held(self) -> None:
        assert held_pull(_held((4.0, 0.0, 0.0), ripple=4.5)) is None

    def test_a_mostly_sideways_force_is_nothing(self) -> None:
        assert held_pull(_held((2.0, 8.0, 0.0))) is None


def _watch() -> YieldWatch:
    rest = np.zeros(6)
    return YieldWatch(rest, np.full(7, 0.5), REST_POSE)


def _feed(watch: YieldWatch, force: tuple[float, float, float], pose: np.ndarray) -> list:
    found = []
    for k in range(HELD + 5):
        channels = np.concatenate([force, np.zeros(3)])
        found.append(watch.push(k * 25_000_000, channels, np.full(7, 1.0), pose))
    return found


class TestYieldWatch:
    def test_a_pull_held_back_at_the_pose_it_left_is_found_after_the_held_span(self) -> None:
        found = _feed(_watch(), (9.0, 2.0, 0.0), REST_POSE + RETURN_RAD / 4)
        assert all(f is None for f in found[: HELD - 1])
        held = found[HELD - 1]
        assert held is not None and held.label == "pull" and held.onset_ns == 0
        np.testing.assert_allclose(held.force_n, (9.0, 2.0, 0.0))
        assert held.channels.shape == (6, HELD) and held.torques.shape == (7, HELD)
        np.testing.assert_allclose(held.torques, 0.5)  # against the rest's torques
        assert all(f is None for f in found[HELD:])  # once only

    def test_at_another_pose_nothing_is_found_as_its_load_is_not_the_rests(self) -> None:
        moved = REST_POSE.copy()
        moved[3] += 2 * RETURN_RAD
        assert all(f is None for f in _feed(_watch(), (9.0, 2.0, 0.0), moved))

    def test_nothing_in_the_first_settled_samples_ends_the_watch(self) -> None:
        watch = _watch()
        assert all(f is None for f in _feed(watch, (0.2, 0.0, 0.1), REST_POSE))
        assert watch.done


def _through_the_pipeline(name: str, subject: str, index: int) -> tuple[list, object, float]:
    """A dev scenario's simulated joint states, the arm's own pose and velocities, through
    the committed models; its estimates (onsets in the scenario's time) and the pipeline."""
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.pipeline import RobotPipeline
    from services.torque_classifier.service import DEFAULT_EARLY_MODEL, DEFAULT_MODEL
    from sim.scenarios import plan_scenario
    from tools.scenario_play import JOINT_PERIOD_S, PRE_S, simulate_joint_states

    scenario = plan_scenario(name, subject, index)
    [states] = simulate_joint_states([scenario], seed=7)
    pipeline = RobotPipeline(Classifier.load(DEFAULT_MODEL), Classifier.load(DEFAULT_EARLY_MODEL))
    period_ns = round(JOINT_PERIOD_S * 1e9)
    estimates = []
    for k in range(len(states)):
        if k == round(0.5 / JOINT_PERIOD_S):
            pipeline.new_handover()  # the gripper's grasp, in the gap before the scenario
        for estimate in pipeline.push(
            k * period_ns, states.position[k], states.velocity[k], states.effort[k]
        ):
            estimates.append((estimate.ready.onset_ns / 1e9 - PRE_S, estimate))
    onset = scenario.receiving_onset_s
    return estimates, pipeline, -1.0 if onset is None else onset


@pytest.mark.timeout(120)
def test_a_pull_that_starts_as_an_overpowered_wrist_swings_back_is_found_once_it_is_still() -> None:
    """Dev push-pull sc30 34: a 9.5 N push mostly down swings the wrist, and the pull
    begins 0.27 s after the let-go. No onset is taken while the arm moves; once it stands
    still again the pull is held, and the rule names it."""
    estimates, pipeline, onset = _through_the_pipeline("push-pull", "sc30", 34)
    labels = [(round(t, 2), e.label, e.model) for t, e in estimates]
    receiving = [(t, e) for t, e in estimates if e.label in ("hold", "pull", "pull-up")]
    assert receiving, labels
    first_t, first = receiving[0]
    assert first.label == "pull" and first.model == RULE and first_t > onset, labels
    assert first_t + HELD * 0.025 < onset + 2.5, labels  # within the scenario's release tail
    assert pipeline.stream.yielded == 1


@pytest.mark.timeout(120)
def test_a_push_that_overpowers_the_wrist_let_go_and_pushed_again_gives_no_receive_estimate() -> (
    None
):
    """Dev push-again sc28 2: two pushes mostly down, each swinging the wrist; after each
    let-go the arm comes back to rest, which is no pull."""
    estimates, pipeline, _ = _through_the_pipeline("push-again", "sc28", 2)
    labels = [(round(t, 2), e.label, e.model) for t, e in estimates]
    assert not [e for _, e in estimates if e.label in ("hold", "pull", "pull-up")], labels
    assert pipeline.stream.yielded == 0
