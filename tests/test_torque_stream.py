"""torque_classifier: onset detection, windows, resampling, one robot's stream."""

import numpy as np
import pytest

from services.torque_classifier.onset import (
    DEFAULT_RULE,
    RATE_HZ,
    WINDOW,
    OnsetRule,
    StreamingOnset,
    calibrate,
    onset_index,
    resample,
    window_at,
)
from services.torque_classifier.outlast import outlasting_onset
from services.torque_classifier.stream import ACT_S, MAX_GAP_S, REPHASE, RobotStream
from tests.conftest import quiet_torques


class TestOnset:
    def test_a_step_is_found_just_before_it_happens(self) -> None:
        effort = quiet_torques()
        effort[70:, 1] += 2.0
        onset = onset_index(effort)
        assert 67 <= onset <= 69  # the last quiet sample: the step is inside the window
        assert window_at(effort, onset)[1, -1] == pytest.approx(2.0, abs=0.3)

    def test_a_steep_ramp_is_found_soon_after_it_starts(self) -> None:
        effort = quiet_torques()
        effort[70:, 3] += np.minimum(np.arange(110) * 0.25, 10.0)  # 10 N·m/s
        assert 66 <= onset_index(effort) <= 71

    def test_a_slow_drift_is_no_onset(self) -> None:
        effort = quiet_torques()
        # 0.25 N·m/s: ten times the fastest bias drift of the simulated sensors
        effort[:, 0] += np.arange(180) * 0.25 / RATE_HZ
        assert onset_index(effort) is None

    def test_a_gentle_creep_is_found_by_the_long_slope_near_its_start(self) -> None:
        effort = quiet_torques(seed=1)
        # A gentle hold: 0.6 N·m over 400 ms (1.5 N·m/s), never fast enough for 75 ms.
        effort[70:, 3] += np.minimum(np.arange(110) / 16, 1.0) * 0.6
        short_only = OnsetRule(DEFAULT_RULE.short_eps, (1e9,) * 7)
        assert onset_index(effort, short_only) is None
        onset = onset_index(effort)
        assert onset is not None and 66 <= onset <= 74  # moved to the start of the change

    def test_sensor_noise_alone_rarely_fires(self) -> None:
        fired = sum(onset_index(quiet_torques(seed=seed)) is not None for seed in range(200))
        assert fired <= 10  # ≤ 5 % of 4.5 s trials

    def test_the_thresholds_scale(self) -> None:
        effort = quiet_torques()
        effort[70:, 1] += np.minimum(np.arange(110) * 0.1, 3.0)  # 4 N·m/s
        assert onset_index(effort) is not None
        assert onset_index(effort, DEFAULT_RULE.scaled(6.0)) is None

    def test_calibration_follows_each_joints_noise(self) -> None:
        rule = calibrate([quiet_torques(seed=seed) for seed in range(40)])
        short, long = np.asarray(rule.short_eps), np.asarray(rule.long_eps)
        assert np.all(short > long)  # noise averages out over the longer span
        assert short[0] / short[5] == pytest.approx(3.0, rel=0.15)  # 0.06 against 0.02 N·m
        assert OnsetRule.from_dict(rule.to_dict()) == rule
        fired = sum(
            onset_index(quiet_torques(seed=seed), rule) is not None for seed in range(100, 300)
        )
        assert fired <= 10

    def test_calibration_needs_quiet_trials(self) -> None:
        with pytest.raises(ValueError, match="quiet trials"):
            calibrate([np.zeros((10, 7))])

    def test_streaming_and_offline_agree(self) -> None:
        effort = quiet_torques(seed=3)
        effort[90:, 5] += 1.5
        streaming = StreamingOnset()
        fired = [i for i, sample in enumerate(effort) if streaming.push(sample)]
        onset = onset_index(effort)
        assert 87 <= onset <= 89 and fired[0] == onset + 3  # known live 75 ms later


class TestWindows:
    def test_window_is_relative_to_the_onset(self) -> None:
        effort = np.arange(100 * 7, dtype=float).reshape(100, 7)
        window = window_at(effort, 10)
        assert window.shape == (7, WINDOW)
        assert np.allclose(window[:, 0], 0.0)
        assert np.allclose(window[:, 5], effort[15] - effort[10])

    @pytest.mark.parametrize("onset", [0, 60])
    def test_windows_at_the_edges(self, onset: int) -> None:
        effort = np.ones((100, 7))
        assert window_at(effort, onset) is not None
        assert window_at(effort, 61) is None  # runs past the recording
        assert window_at(effort, -1) is None

    @pytest.mark.parametrize("rate", [40.0, 100.0, 250.0, 1000.0])
    def test_resampling_any_rate_to_the_models(self, rate: float) -> None:
        stamps = (np.arange(int(4.5 * rate)) * 1e9 / rate).astype(np.int64)
        signal = np.sin(stamps / 1e9)[:, None] * np.arange(1, 8)
        grid, values = resample(stamps, signal)
        assert np.allclose(np.diff(grid), 1e9 / RATE_HZ)
        assert np.allclose(values, np.sin(grid / 1e9)[:, None] * np.arange(1, 8), atol=1e-3)


class TestRobotStream:
    def _feed(self, stream: RobotStream, stamps: np.ndarray, effort: np.ndarray) -> list:
        ready = []
        for stamp, sample in zip(stamps, effort, strict=True):
            ready += stream.push(int(stamp), sample)
        return ready

    @pytest.mark.parametrize("rate", [40.0, 60.0, 1000.0])
    def test_one_window_per_act_at_any_rate(self, rate: float) -> None:
        stamps = (1_000_000_000 + np.arange(int(4.5 * rate)) * 1e9 / rate).astype(np.int64)
        effort = np.zeros((len(stamps), 7))
        effort[stamps >= 2_000_000_000, 3] += 3.0  # a step at 1.0 s after the start
        jitter = np.random.default_rng(0).integers(-200_000, 200_000, len(stamps))
        stamps = np.sort(stamps + np.where(rate > 100, jitter, 0))
        ready = self._feed(RobotStream(), stamps, effort)
        assert len(ready) == 1
        # The first 75 ms span holding the step starts up to 3 samples before it (and the
        # grid's one move back, at 60 Hz: REPHASE).
        moved_back = REPHASE * 25_000_000 if rate == 60.0 else 1e6
        assert 0 < 2_000_000_000 - ready[0].onset_ns <= 3 * 1e9 / RATE_HZ + moved_back
        assert ready[0].window.shape == (7, WINDOW)
        assert ready[0].window[3, 0] == 0.0 and ready[0].window[3, -1] == pytest.approx(3.0)
        # A second, less at most the grid's one move back to the source's phase (REPHASE).
        span = ready[0].end_ns - ready[0].onset_ns
        assert (WINDOW - 1 - REPHASE) * 25_000_000 <= span <= (WINDOW - 1) * 25_000_000

    @pytest.mark.parametrize(
        "early_ms, how", [(0.0, "own"), (3.0, "snap"), (10.0, "rephase"), (15.0, "wait")]
    )
    def test_a_40_hz_sample_before_its_grid_point_completes_it_at_once_up_to_half_a_period(
        self, early_ms: float, how: str
    ) -> None:
        # A 40 Hz driver whose samples come before the grid (set by its first sample, which
        # came late): up to a quarter period early, each completes its own grid point; up to
        # half a period, the first moves the grid back to the driver's phase, and the rest
        # come on it; earlier ones wait for the sample after, to interpolate.
        period = 25_000_000
        stamps = 1_000_000_000 + np.arange(180) * period - round(early_ms * 1e6)
        stamps[0] = 1_000_000_000
        effort = np.zeros((180, 7))
        effort[80:, 3] += 3.0  # a step at 2.0 s
        stream, completed_by = RobotStream(), []
        for stamp, sample in zip(stamps, effort, strict=True):
            completed_by += [(r, int(stamp)) for r in stream.push(int(stamp), sample)]
        [(window, stamp)] = completed_by
        assert window.complete and window.window[3, -1] == pytest.approx(3.0)
        lag = stamp - window.end_ns  # how long after its end the window came out
        expected = {"own": 0, "snap": -round(early_ms * 1e6), "rephase": 0}
        assert lag == expected.get(how, period - round(early_ms * 1e6))
        assert stream.rephased == (how == "rephase")

    def _act_and_after(self, after: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A push (+3 N·m on joint_4 at 1.0 s, 40 Hz), then ``after`` from 2.1 s on."""
        stamps = np.arange(180) * 25_000_000
        effort = quiet_torques(seed=5)
        effort[40:84, 3] += 3.0
        effort[84:, 3] += after[: 180 - 84]
        return stamps, effort

    def test_an_act_letting_go_is_no_new_onset(self) -> None:
        stream = RobotStream()
        ready = self._feed(stream, *self._act_and_after(np.zeros(96)))
        onsets = [r.onset_ns // 25_000_000 for r in ready if r.complete]
        assert len(onsets) == 1 and 37 <= onsets[0] <= 39
        assert stream.returns >= 1

    def test_a_let_go_in_steps_that_rings_just_past_the_baseline_is_no_new_onset(self) -> None:
        # Four pushes of the first sealed evaluation: the let-go came in three or four
        # steps, the last one ringing a little past where the push began, and the window
        # cut there was a hold (a receive estimate on a push).
        after = np.zeros(96)
        after[:12] = np.repeat([3.0, 2.0, 1.0, 0.25], 3)
        after[12:18] = [-0.5, -0.45, -0.3, -0.15, -0.05, 0.0]
        stream = RobotStream()
        ready = [r for r in self._feed(stream, *self._act_and_after(after)) if r.complete]
        assert len(ready) == 1
        assert stream.returns >= 1 and stream.tails >= 1

    def test_a_pull_after_a_push_is_an_onset_once_past_the_baseline(self) -> None:
        # From +3 N·m down through the baseline to −3 N·m at 10 N·m/s.
        ramp = np.maximum(3.0 - np.arange(1, 97) * 0.25, -3.0)
        stream = RobotStream()
        ready = [r for r in self._feed(stream, *self._act_and_after(ramp)) if r.complete]
        assert len(ready) == 2 and stream.returns >= 1
        crossing_ns = (84 + 12) * 25_000_000  # 3.0 − 12 × 0.25 = 0
        assert abs(ready[1].onset_ns - crossing_ns) <= 3 * 25_000_000
        # The pull, from where it turned away: the first span just past the baseline may
        # be taken for the let-go's tail (ringing past it), so the window can start up to a
        # span later, 0.75 N·m into the pull (and noise on top).
        assert ready[1].window[3, -1] < -1.5

    def test_a_held_act_that_drifts_is_no_new_onset(self) -> None:
        # The push held on; 0.3 s after its window the wrist swings 1.7 N·m over 0.3 s, as
        # the arm yields (s23's push in the study, where it was cut as a new act).
        drift = np.zeros(96)
        drift[12:24] = np.linspace(0.0, -1.7, 12)
        drift[24:] = -1.7
        stamps, effort = self._act_and_after(np.full(96, 3.0))
        effort[84:, 4] += drift[: 180 - 84]
        stream = RobotStream()
        ready = [r for r in self._feed(stream, stamps, effort) if r.complete]
        assert len(ready) == 1 and stream.continuations >= 1

    def test_a_new_act_from_rest_soon_after_a_bump_is_an_onset(self) -> None:
        stamps = np.arange(240) * 25_000_000
        effort = quiet_torques(240, seed=7)
        effort[40:44, 1] += np.array([4.0, 8.0, 4.0, 0.0])  # a 100 ms knock, sprung back
        effort[100:, 3] += np.minimum(np.arange(140) * 0.2, 4.0)  # a pull 0.5 s after its window
        stream = RobotStream()
        ready = [r for r in self._feed(stream, stamps, effort) if r.complete]
        assert len(ready) == 2 and 96 <= ready[1].onset_ns // 25_000_000 <= 100
        assert ready[1].window[3, -1] > 3.5

    @staticmethod
    def _at_the_object(position: np.ndarray, effort: np.ndarray) -> np.ndarray:
        """Features whose force at the object is the first three joints' torques (N)."""
        return np.concatenate([effort[:3], np.zeros(3)])

    def _feed_at_the_object(self, stream: RobotStream, effort: np.ndarray) -> list:
        position = np.zeros(7)
        return [
            r
            for k, sample in enumerate(effort)
            for r in stream.push(k * 25_000_000, sample, position)
            if r.complete
        ]

    def test_a_pull_that_begins_while_a_bump_rings_gets_a_window_from_its_onset(self) -> None:
        # Issue 18's bump-ringing-pull: the pull begins inside the bump's window, so no onset
        # of its own ever fires; the bump's window ends with the pull held, and the stream
        # goes on with a window from where the pull began.
        effort = quiet_torques(240, seed=11)
        effort[40:44, 0] += np.array([6.0, 12.0, 6.0, -2.0])  # a 100 ms knock, sprung back
        effort[50:, 0] += np.minimum(np.arange(190) * 1.0, 8.0)  # a pull 0.15 s after it
        stream = RobotStream(features=self._at_the_object)
        ready = self._feed_at_the_object(stream, effort)
        assert len(ready) == 2 and stream.outlasting == 1
        assert 37 <= ready[0].onset_ns // 25_000_000 <= 40
        assert 49 <= ready[1].onset_ns // 25_000_000 <= 51
        assert ready[1].window[0, -1] > 6.0  # baselined where the pull begins

    def test_a_hold_rising_as_a_bumps_window_ends_gets_a_window_once_it_is_held(self) -> None:
        # Issue 18's bump-hold: a gentle hold (1.5 N) begins 0.7 s into the bump's window
        # and is still rising when it ends; its window comes once the hold is steady.
        # The object is 0.1 m from the joints here: a hold too gentle for the onset rule.
        effort = quiet_torques(240, seed=14) / 10
        effort[40:44, 1] += np.array([0.6, 1.2, 0.6, -0.2])
        effort[68:, 2] += np.minimum(np.arange(172) * 0.0125, 0.15)
        stream = RobotStream(features=lambda q, tau: 10 * self._at_the_object(q, tau))
        ready = self._feed_at_the_object(stream, effort)
        assert len(ready) == 2 and stream.outlasting == 1
        assert 67 <= ready[1].onset_ns // 25_000_000 <= 71
        assert ready[1].window[2, -1] > 1.0

    def test_a_new_handover_ends_the_search_for_an_act_that_outlasts_a_window(self) -> None:
        # The same bump and pull, with a new grasp as the bump's window ends: the pull's
        # force belongs to the last object, and no window is cut from inside the old one.
        effort = quiet_torques(240, seed=11)
        effort[40:44, 0] += np.array([6.0, 12.0, 6.0, -2.0])
        effort[50:, 0] += np.minimum(np.arange(190) * 1.0, 8.0)
        stream = RobotStream(features=self._at_the_object)
        ready = []
        for k, sample in enumerate(effort):
            if k == 77:  # the bump's window ended at the sample before
                stream.forget_act()
            ready += [r for r in stream.push(k * 25_000_000, sample, np.zeros(7)) if r.complete]
        assert len(ready) == 1 and stream.outlasting == 0

    @pytest.mark.parametrize(
        ("after", "found"),
        [
            (8.0, True),  # a pull held after the push let go: an act of its own
            (0.4, False),  # what a let-go leaves, under a hold's 0.5 N: nothing
            (-8.0, False),  # the push never let go: the window's own act
        ],
    )
    def test_an_act_outlasts_a_window_only_after_one_came_and_went(
        self, after: float, found: bool
    ) -> None:
        force = np.zeros((40, 3))
        force[2:14, 0] = -8.0  # a push, toward the robot
        force[14:20, 0] = -8.0 if after < 0 else 0.0  # let go (or not)
        force[20:, 0] = np.minimum(np.arange(20) * 2.0, after) if after > 0 else after
        begun = outlasting_onset(force, earliest=0)
        assert (begun is not None) == found
        if found:
            assert begun == 20

    def test_a_window_cut_at_a_let_go_has_no_act_that_outlasts_it(self) -> None:
        # Development's push-again: a window opened as a push down (−25 N) let go, with a
        # knock; held against the window's start, the let-go looks like a hold (+25 N up).
        force = np.zeros((40, 3))
        force[:, 2] = 25.0
        force[0, 2] = 0.0
        force[1:5, 2] = [63.0, 66.0, 48.0, 69.0]
        force[5:8, 2] = [0.3, -5.0, 12.0]
        force -= [0.0, 0.0, 25.0]  # as measured: from −25 N, back to the rest at 0
        rest = np.zeros(3)
        assert outlasting_onset(force, earliest=0) == 6  # by the window alone, an act
        assert outlasting_onset(force, earliest=0, rest=rest) is None

    @pytest.mark.parametrize("held", [8.0, -8.0])
    def test_an_act_held_from_its_windows_start_gets_no_second_window(self, held: float) -> None:
        # A pull held on (or a push), rising from the window's start: the window's own act.
        effort = quiet_torques(240, seed=12)
        effort[40:, 0] += np.sign(held) * np.minimum(np.arange(200) * 1.0, abs(held))
        stream = RobotStream(features=self._at_the_object)
        assert len(self._feed_at_the_object(stream, effort)) == 1
        assert stream.outlasting == 0

    def test_a_bump_that_rings_out_gets_no_second_window(self) -> None:
        effort = quiet_torques(240, seed=13)
        ring = 6.0 * np.exp(-np.arange(40) / 6.0) * np.cos(np.arange(40) * 1.3)
        effort[40:80, 0] += ring
        stream = RobotStream(features=self._at_the_object)
        assert len(self._feed_at_the_object(stream, effort)) == 1
        assert stream.outlasting == 0

    def test_the_last_act_is_forgotten_after_act_s(self) -> None:
        # A load that changed for good (the object taken): +3 N·m from 1.0 s on. A change
        # from that level, once ACT_S has passed since its window, is an act again.
        later = 80 + int(ACT_S * RATE_HZ) + 10  # the window ended at sample 79
        length = later + 100
        stamps = np.arange(length) * 25_000_000
        effort = quiet_torques(length, seed=3)
        effort[40:, 3] += 3.0
        effort[later:, 3] += np.minimum(np.arange(length - later) * 0.2, 3.0)
        stream = RobotStream()
        ready = [r for r in self._feed(stream, stamps, effort) if r.complete]
        assert len(ready) == 2 and abs(ready[1].onset_ns // 25_000_000 - later) <= 3

    def test_a_gap_restarts_the_stream(self) -> None:
        stream = RobotStream()
        stamps = np.arange(40) * 25_000_000
        self._feed(stream, stamps, np.zeros((40, 7)))
        later = stamps[-1] + int(MAX_GAP_S * 1e9) + 100_000_000
        # After the gap the torque is 5 N·m higher: a jump across a gap is no onset.
        ready = self._feed(stream, later + np.arange(80) * 25_000_000, np.full((80, 7), 5.0))
        assert ready == [] and stream.restarts == 1
