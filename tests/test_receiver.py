"""Every action's realised force profile stays inside LAB.md §5's ranges."""

import math

import numpy as np
import pytest

from sim import receiver

TIMES = np.arange(0.0, 4.5, 0.001)
SUBJECTS = receiver.DATASET_SUBJECTS + receiver.STUDY_SUBJECTS


def _profile(trial: receiver.Trial) -> np.ndarray:
    return np.array([trial.force(t) for t in TIMES])


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def _trials(action: str, per_subject: int = 3):
    for sid in SUBJECTS:
        for index in range(per_subject):
            yield receiver.plan_trial(receiver.subject(sid), action, index)


def test_dataset_and_study_subjects_are_disjoint_and_distinct() -> None:
    assert len(receiver.DATASET_SUBJECTS) == 10 and len(receiver.STUDY_SUBJECTS) == 30
    assert not set(receiver.DATASET_SUBJECTS) & set(receiver.STUDY_SUBJECTS)
    strengths = {round(receiver.subject(s).strength, 6) for s in SUBJECTS}
    assert len(strengths) == len(SUBJECTS)
    assert receiver.subject("s07") == receiver.subject("s07")  # seeded: the same person every time


def test_trials_of_a_subject_vary_and_repeat_by_index() -> None:
    who = receiver.subject("d03")
    peaks = {round(receiver.plan_trial(who, "pull", i).peak_n, 4) for i in range(20)}
    assert len(peaks) == 20
    assert receiver.plan_trial(who, "pull", 5) == receiver.plan_trial(who, "pull", 5)


def test_no_action_applies_nothing() -> None:
    for trial in _trials("no-action", 1):
        assert not _profile(trial).any()


def test_bump_is_a_brief_impulse_in_the_cone() -> None:
    axes = [np.array([-1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, -1.0, 0])]
    for trial in _trials("bump"):
        force = _profile(trial)
        magnitude = np.linalg.norm(force, axis=1)
        assert 10.0 * 0.99 <= magnitude.max() <= 40.0  # sampled at 1 kHz: may miss the crest
        active = TIMES[magnitude > 1e-9]
        assert 0.03 - 0.002 <= active[-1] - active[0] <= 0.15
        direction = force[magnitude.argmax()]
        assert min(_angle(direction, axis) for axis in axes) <= 60.0 + 1e-6
        assert not trial.takes_object


def test_push_goes_back_or_down_rises_and_is_held() -> None:
    for trial in _trials("push"):
        force = _profile(trial)
        magnitude = np.linalg.norm(force, axis=1)
        assert 5.0 - 1e-9 <= magnitude.max() <= 20.0 + 1e-9
        direction = np.asarray(trial.direction)
        assert direction[0] <= 1e-9 and direction[2] <= 1e-9  # toward the robot and/or down
        horizontal = math.degrees(math.atan2(abs(direction[1]), max(-direction[0], 1e-9)))
        assert horizontal <= 30.0 + 1e-6 or -direction[2] > 0.85
        rise = TIMES[magnitude >= 0.9999 * magnitude.max()][0] - trial.onset_s
        assert 0.2 - 0.01 <= rise <= 0.8 + 0.01
        assert (magnitude >= 0.99 * magnitude.max()).sum() * 0.001 >= 0.5
        assert trial.grasps and not trial.takes_object


def test_hold_supports_gently_with_tremor() -> None:
    for trial in _trials("hold"):
        force = _profile(trial)
        steady = force[trial.onset_s + trial.rise_s + 0.1 < TIMES]
        mean = steady.mean(axis=0)
        assert 0.5 <= trial.peak_n <= 3.0
        # The mean over whole and part tremor cycles: within 0.1 N of the steady force.
        assert abs(np.linalg.norm(mean) - trial.peak_n) < 0.1
        assert -0.1 <= mean[2] <= 0.5 * receiver.OBJECT_WEIGHT_N + 0.1  # supports, never pulls down
        assert 8.0 <= trial.tremor_hz <= 12.0 and 0.2 <= trial.tremor_amplitude <= 1.0
        ripple = np.linalg.norm(steady - mean, axis=1).max()
        assert 0.2 * 0.9 <= ripple <= 1.0 + 0.01
        spectrum = np.abs(np.fft.rfft((steady - mean) @ np.asarray(trial.tremor_direction)))
        frequencies = np.fft.rfftfreq(len(steady), 0.001)
        assert 8.0 - 0.5 <= frequencies[spectrum.argmax()] <= 12.0 + 0.5
        assert trial.takes_object


@pytest.mark.parametrize("action", ["pull", "pull-up"])
def test_pulls_go_toward_the_receiver(action: str) -> None:
    for trial in _trials(action):
        force = _profile(trial)
        magnitude = np.linalg.norm(force, axis=1)
        assert 5.0 - 1e-9 <= magnitude.max() <= 25.0 + 1e-9
        direction = np.asarray(trial.direction)
        azimuth = math.degrees(math.atan2(direction[1], direction[0]))
        elevation = math.degrees(math.asin(direction[2]))
        assert abs(azimuth) <= 30.0 + 1e-6
        if action == "pull":
            assert abs(elevation) <= 30.0
        else:
            assert 20.0 - 1e-6 <= elevation <= 60.0 + 1e-6
        rise = TIMES[magnitude >= 0.9999 * magnitude.max()][0] - trial.onset_s
        assert 0.2 - 0.01 <= rise <= 0.8 + 0.01
        assert trial.takes_object
