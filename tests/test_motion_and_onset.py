"""The arm's motion, the adaptive onset rule and the wrench front end (pure, no Zenoh)."""

import numpy as np
import pytest

from common import gen3
from common.motion import ArmMotion, MotionRule
from services.torque_classifier.onset import AdaptiveOnset, AdaptiveRule, rule_from_dict
from services.torque_classifier.stream import RobotStream
from services.torque_classifier.wrench import WrenchEstimator

MS = 1_000_000
RULE = AdaptiveRule(short_floor=(0.3,) * 7, long_floor=(0.06,) * 7)


def _feed_motion(motion: ArmMotion, velocities: list[float], joint: int = 2) -> list[bool]:
    out = []
    for index, speed in enumerate(velocities):
        velocity = np.zeros(7)
        velocity[joint] = speed
        out.append(motion.push(index * 25 * MS, velocity))
    return out


class TestArmMotion:
    def test_a_sustained_velocity_is_motion_and_settling_follows_it(self) -> None:
        motion = ArmMotion(MotionRule(settle_s=0.5))
        moving = _feed_motion(motion, [0.0] * 10 + [0.2] * 20 + [0.0] * 40)
        assert not any(moving[:10]) and all(moving[10:30])
        stop = motion.moved_until_ns  # the mean over 200 ms falls below 0.05 rad/s …
        assert stop is not None and stop - 29 * 25 * MS <= 200 * MS  # … within the span
        assert not motion.still_at(stop + 400 * MS) and motion.still_at(stop + 500 * MS)
        assert motion.moves == 1

    def test_one_fast_sample_is_motion_but_does_not_open_a_settling_time(self) -> None:
        motion = ArmMotion()
        moving = _feed_motion(motion, [0.0] * 10 + [0.2, -0.2] + [0.0] * 10)
        assert moving[10] and not motion.travelling
        assert motion.settled_at(21 * 25 * MS) and motion.still_at(21 * 25 * MS)

    def test_noise_and_ringing_are_not_motion(self) -> None:
        rng = np.random.default_rng(0)
        motion = ArmMotion()
        for index in range(400):
            ring = 0.02 * np.sin(2 * np.pi * 10 * index / 40)  # 10 Hz, both ways
            assert not motion.push(index * 25 * MS, rng.normal(0, 0.002, 7) + ring)

    def test_the_problem_names_the_joint_and_its_speed(self) -> None:
        motion = ArmMotion()
        _feed_motion(motion, [0.0] * 4 + [0.3] * 10, joint=5)
        problem = motion.problem(13 * 25 * MS)
        assert problem is not None and "joint_6 at 0.300 rad/s" in problem

    def test_bad_rules_are_refused(self) -> None:
        with pytest.raises(ValueError):
            MotionRule(threshold_rad_s=0.0)
        with pytest.raises(ValueError):
            MotionRule(settle_s=-1.0)


class TestAdaptiveOnset:
    def _quiet(self, sigma: float, n: int, seed: int = 0) -> np.ndarray:
        return np.random.default_rng(seed).normal(0.0, sigma, (n, 7))

    @pytest.mark.parametrize("sigma", [0.02, 0.06, 0.1])
    def test_quiet_noise_at_any_level_does_not_fire_and_a_step_does(self, sigma: float) -> None:
        onset = AdaptiveOnset(RULE)
        quiet = self._quiet(sigma, 4000)
        assert sum(onset.push(sample) for sample in quiet) == 0
        step = quiet[-1] + np.array([0, 0, 0, 30 * sigma, 0, 0, 0])
        assert onset.push(step)

    def test_a_fixed_rule_calibrated_for_quiet_noise_fires_on_louder_noise(self) -> None:
        # Why the rule adapts: the committed fixed rule's thresholds are our simulator's noise.
        from services.torque_classifier.onset import DEFAULT_RULE, StreamingOnset

        fixed = StreamingOnset(DEFAULT_RULE)
        assert sum(fixed.push(sample) for sample in self._quiet(0.1, 4000)) > 0

    def test_no_onset_before_the_warmup_and_an_act_does_not_raise_the_bar(self) -> None:
        onset = AdaptiveOnset(RULE)
        samples = self._quiet(0.05, 40)
        samples[10:, 0] += 5.0  # a step inside the warm-up is not an onset
        assert not any(onset.push(sample) for sample in samples)
        before = onset.thresholds()[0].copy()
        onset.push(samples[-1] + 50.0)  # fires, and is not learnt
        assert np.allclose(onset.thresholds()[0], before)

    def test_a_knock_in_the_warmup_does_not_raise_the_bar(self) -> None:
        # An object settling in the hand in the stream's first second (t056's push in the
        # first sealed evaluation): a 2 N·m ring over six samples.
        onset = AdaptiveOnset(RULE)
        samples = self._quiet(0.03, 200)
        samples[14:20, 1] += [1.5, -1.0, -2.0, 0.5, 1.0, 0.3]
        assert not any(onset.push(sample) for sample in samples)
        short, _ = onset.thresholds()
        assert short[1] < 2 * short[0]  # the knocked joint's bar is its noise's, not the knock's
        push = samples[-1] + np.array([0, 0.6, 0, 0, 0, 0, 0])  # a push of 0.6 N·m in 25 ms
        assert onset.push(push)

    def test_the_rule_round_trips_through_a_checkpoint_dict(self) -> None:
        assert rule_from_dict(RULE.to_dict()) == RULE
        with pytest.raises(ValueError):
            AdaptiveRule(short_floor=(0.3,) * 7, long_floor=(0.06,) * 7, warmup=4)


class TestStream:
    def test_a_fast_sensor_is_averaged_onto_the_grid(self) -> None:
        rng = np.random.default_rng(1)
        stream = RobotStream(RULE)
        grid: list[np.ndarray] = []
        original = stream._grid_sample

        def keep(
            stamp: int,
            detected: np.ndarray,
            channels: np.ndarray,
            still: bool,
            position: np.ndarray | None = None,
        ):
            grid.append(detected)
            return original(stamp, detected, channels, still, position)

        stream._grid_sample = keep  # type: ignore[method-assign]
        for index in range(4000):  # 4 s at 1 kHz, noise 0.1 N·m
            stream.push(index * MS, rng.normal(0.0, 0.1, 7))
        spread = np.asarray(grid[1:]).std(axis=0)
        assert len(grid) == 160 and np.all(spread < 0.1 / np.sqrt(25) * 1.3)

    def test_no_window_opens_while_the_arm_is_not_settled(self) -> None:
        stream = RobotStream(RULE)
        effort = self_quiet = np.random.default_rng(2).normal(0, 0.02, (200, 7))
        effort[100:, 1] += 3.0
        ready = []
        for index, sample in enumerate(self_quiet):
            ready += stream.push(index * 25 * MS, sample, still=not 90 <= index <= 130)
        assert ready == [] and stream.unstill_samples == 41

    def test_the_wrench_stream_windows_six_channels_at_a_varied_pose(self) -> None:
        kinematics = gen3.Gen3Kinematics()
        q = np.asarray(gen3.Q_HANDOVER) + np.radians([20, -10, 15, 10, -20, 10, 40])
        frame = kinematics.handover_rotation(q)
        pull = frame @ np.array([10.0, 0.0, 0.0])  # 10 N toward the receiver
        jacobian = kinematics.linear_jacobian(q)
        rest = kinematics.gravity(q)
        stream = RobotStream(RULE, features=WrenchEstimator())
        rng = np.random.default_rng(3)
        ready = []
        for index in range(200):
            ramp = np.clip((index - 100) / 10, 0.0, 1.0)
            tau = rest - jacobian.T @ (ramp * pull) + rng.normal(0, 0.02, 7)
            ready += [r for r in stream.push(index * 25 * MS, tau, q) if r.complete]
        [window] = ready
        assert window.window.shape == (6, 40)
        force = window.window[:3, -1]
        assert abs(force[0] - 10.0) < 0.5 and np.all(np.abs(force[1:]) < 0.5)
