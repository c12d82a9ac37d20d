"""torque_classifier: onset, windows, resampling, bag import, model, training, service."""

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from common.mcap_io import read_metadata
from common.vocabulary import ACTION_LABELS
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

DATA = Path(__file__).resolve().parent / "data"

# The simulated lab's sensor noise per joint (sim/lab.py): the wrist's is a third of the rest.
NOISE_NM = np.array([0.06, 0.06, 0.05, 0.05, 0.02, 0.02, 0.02])


def _quiet(samples: int = 180, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, NOISE_NM, (samples, 7))


class TestOnset:
    def test_a_step_is_found_just_before_it_happens(self) -> None:
        effort = _quiet()
        effort[70:, 1] += 2.0
        onset = onset_index(effort)
        assert 67 <= onset <= 69  # the last quiet sample: the step is inside the window
        assert window_at(effort, onset)[1, -1] == pytest.approx(2.0, abs=0.3)

    def test_a_steep_ramp_is_found_soon_after_it_starts(self) -> None:
        effort = _quiet()
        effort[70:, 3] += np.minimum(np.arange(110) * 0.25, 10.0)  # 10 N·m/s
        assert 66 <= onset_index(effort) <= 71

    def test_a_slow_drift_is_no_onset(self) -> None:
        effort = _quiet()
        # 0.25 N·m/s: ten times the fastest bias drift of the simulated sensors
        effort[:, 0] += np.arange(180) * 0.25 / RATE_HZ
        assert onset_index(effort) is None

    def test_a_gentle_creep_is_found_by_the_long_slope_near_its_start(self) -> None:
        effort = _quiet(seed=1)
        # A gentle hold: 0.6 N·m over 400 ms (1.5 N·m/s), never fast enough for 75 ms.
        effort[70:, 3] += np.minimum(np.arange(110) / 16, 1.0) * 0.6
        short_only = OnsetRule(DEFAULT_RULE.short_eps, (1e9,) * 7)
        assert onset_index(effort, short_only) is None
        onset = onset_index(effort)
        assert onset is not None and 66 <= onset <= 74  # moved to the start of the change

    def test_sensor_noise_alone_rarely_fires(self) -> None:
        fired = sum(onset_index(_quiet(seed=seed)) is not None for seed in range(200))
        assert fired <= 10  # ≤ 5 % of 4.5 s trials

    def test_the_thresholds_scale(self) -> None:
        effort = _quiet()
        effort[70:, 1] += np.minimum(np.arange(110) * 0.1, 3.0)  # 4 N·m/s
        assert onset_index(effort) is not None
        assert onset_index(effort, DEFAULT_RULE.scaled(6.0)) is None

    def test_calibration_follows_each_joints_noise(self) -> None:
        rule = calibrate([_quiet(seed=seed) for seed in range(40)])
        short, long = np.asarray(rule.short_eps), np.asarray(rule.long_eps)
        assert np.all(short > long)  # noise averages out over the longer span
        assert short[0] / short[5] == pytest.approx(3.0, rel=0.15)  # 0.06 against 0.02 N·m
        assert OnsetRule.from_dict(rule.to_dict()) == rule
        fired = sum(onset_index(_quiet(seed=seed), rule) is not None for seed in range(100, 300))
        assert fired <= 10

    def test_calibration_needs_quiet_trials(self) -> None:
        with pytest.raises(ValueError, match="quiet trials"):
            calibrate([np.zeros((10, 7))])

    def test_streaming_and_offline_agree(self) -> None:
        effort = _quiet(seed=3)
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
        effort = _quiet(seed=5)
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
        effort = _quiet(240, seed=7)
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
        effort = _quiet(240, seed=11)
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
        effort = _quiet(240, seed=14) / 10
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
        effort = _quiet(240, seed=11)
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
        effort = _quiet(240, seed=12)
        effort[40:, 0] += np.sign(held) * np.minimum(np.arange(200) * 1.0, abs(held))
        stream = RobotStream(features=self._at_the_object)
        assert len(self._feed_at_the_object(stream, effort)) == 1
        assert stream.outlasting == 0

    def test_a_bump_that_rings_out_gets_no_second_window(self) -> None:
        effort = _quiet(240, seed=13)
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
        effort = _quiet(length, seed=3)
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


def _write_bag(path, kind: str, effort: np.ndarray, rate: float = 40.0) -> None:
    """A thesis-lab style trial: sensor_msgs/JointState on /joint_states, written by rosbags."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.ROS2_HUMBLE)
    joint_state = store.types["sensor_msgs/msg/JointState"]
    header, stamp = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    if kind == "ros1":
        from rosbags.rosbag1 import Writer

        writer, serialize = Writer(path), store.serialize_ros1
    else:
        from rosbags.rosbag2 import Writer

        writer, serialize = Writer(path, version=8), store.serialize_cdr
    # The gripper's joints on the same topic, as a combined robot description may publish.
    names = ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6", "joint_7"]
    with writer:
        connection = writer.add_connection(
            "/joint_states", joint_state.__msgtype__, typestore=store
        )
        for index, row in enumerate(effort):
            t = 1_600_000_000_000_000_000 + int(index * 1e9 / rate)
            order = names[::-1]  # out of order by name: the builder must map by name
            message = joint_state(
                header=(
                    header(seq=index, stamp=stamp(sec=t // 10**9, nanosec=t % 10**9), frame_id="")
                    if kind == "ros1"
                    else header(stamp=stamp(sec=t // 10**9, nanosec=t % 10**9), frame_id="")
                ),
                name=order,
                position=np.zeros(7),
                velocity=np.zeros(7),
                effort=np.array([row[names.index(n)] for n in order]),
            )
            writer.write(connection, t, serialize(message, joint_state.__msgtype__))


@pytest.mark.parametrize("kind", ["ros1", "ros2"])
def test_a_bag_written_by_rosbags_becomes_a_labelled_window(tmp_path, kind: str) -> None:
    from services.torque_classifier.dataset import build

    effort = _quiet()
    effort[80:, 3] += np.minimum(np.arange(100) * 0.5, 6.0)
    folder = tmp_path / "pull"
    folder.mkdir()
    path = folder / ("s07_trial_12.bag" if kind == "ros1" else "s07_trial_12")
    _write_bag(path, kind, effort)
    dataset = build([tmp_path])
    assert len(dataset.rows) == 1, dataset.skipped
    row = dataset.rows[0]
    assert (row["subject"], row["action"], row["trial"]) == ("s07", "pull", 12)
    assert dataset.windows[0].shape == (7, WINDOW)
    assert dataset.windows[0][3, -1] > 5.0  # joint_4's pull, mapped by name


def test_labels_from_names_and_unlabelled_files(tmp_path) -> None:
    from services.torque_classifier.dataset import build, label_from_path

    assert label_from_path(tmp_path / "subject3_pull-up_07.bag") == ("subject3", "pull-up", 7)
    assert label_from_path(tmp_path / "hold" / "s12_t4.bag") == ("s12", "hold", 4)
    (tmp_path / "mystery.bag").write_bytes(b"not a bag")
    dataset = build([tmp_path])
    assert dataset.rows == [] and "no action label" in dataset.skipped[0]["reason"]


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    """2 subjects × 6 actions × 4 trials through collect --batch and dataset torque."""
    import subprocess
    import sys

    from tests.conftest import ROOT

    root = tmp_path_factory.mktemp("torque")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.cli",
            "collect",
            "--batch",
            "--subjects",
            "d01,d02,d03",
            "--trials",
            "4",
            "--workers",
            "2",
            "-o",
            str(root / "trials"),
        ],
        cwd=ROOT,
        check=True,
        capture_output=True,
        timeout=300,
    )
    subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.cli",
            "dataset",
            "torque",
            "--from",
            str(root / "trials"),
            "-o",
            str(root / "windows.npz"),
        ],
        cwd=ROOT,
        check=True,
        capture_output=True,
        timeout=300,
    )
    return root


def test_the_dataset_holds_every_trial_or_says_why_not(small_dataset) -> None:
    import json

    data = np.load(small_dataset / "windows.npz")
    skipped = json.loads(str(data["skipped"]))
    left_out = [s for s in skipped if not s["reason"].endswith("kept")]
    assert len(data["labels"]) + len(left_out) == 3 * 6 * 4
    assert data["windows"].shape[1:] == (7, WINDOW)
    assert set(data["subjects"].tolist()) == {"d01", "d02", "d03"}
    assert np.allclose(data["windows"][:, :, 0], 0.0)  # baseline removed
    errors = data["onset_error_ms"][~np.isnan(data["onset_error_ms"])]
    assert np.median(np.abs(errors)) < 150


def test_training_is_reproducible_and_reports(small_dataset, tmp_path) -> None:
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.train import train

    data = dict(np.load(small_dataset / "windows.npz"))
    first = train(data, tmp_path / "a", epochs=60, test_subjects=["d03"], quiet=True)
    second = train(data, tmp_path / "b", epochs=60, test_subjects=["d03"], quiet=True)
    assert first["history"] == second["history"]
    assert first["test"] == second["test"]
    # It learns: 60 epochs on the 48 windows of d01 and d02 tell d03's acts apart well above
    # the chance of one in six (0.667 when this was written; 15 epochs gave 0.29).
    assert first["test"]["accuracy"] >= 0.5, first["test"]
    assert first["subjects"]["test"] == ["d03"]
    assert "d03" not in first["subjects"]["train"] + first["subjects"]["validation"]
    for name in ("model.pt", "metrics.json", "training_curve.png", "confusion.png"):
        assert (tmp_path / "a" / name).stat().st_size > 0
    assert (tmp_path / "a" / "checkpoints" / "epoch_0060.pt").is_file()
    assert set(first["test"]["per_class"]) == {
        "no-action",
        "bump",
        "push",
        "hold",
        "pull",
        "pull-up",
    }
    # Save and load give the same answers.
    model = Classifier.load(tmp_path / "a" / "model.pt")
    again = Classifier.load(tmp_path / "a" / "model.pt")
    assert np.array_equal(
        model.probabilities(data["windows"][:10]), again.probabilities(data["windows"][:10])
    )


@pytest.mark.parametrize("layout", ["thesis", "channels"])
def test_both_input_layouts_train(small_dataset, tmp_path, layout: str) -> None:
    from services.torque_classifier.train import train

    data = dict(np.load(small_dataset / "windows.npz"))
    metrics = train(data, tmp_path, layout=layout, epochs=2, test_subjects=["d03"], quiet=True)
    assert metrics["config"]["layout"] == layout


def test_the_service_classifies_replayed_trials_for_two_robots(
    small_dataset, tmp_path, router, client, spawn
) -> None:
    import threading
    import time

    import msgpack

    from common import schemas
    from services.torque_classifier.train import train
    from tests.conftest import alive_tokens, query_json, wait_for

    data = dict(np.load(small_dataset / "windows.npz"))
    train(data, tmp_path / "model", epochs=5, test_subjects=["d03"], quiet=True)
    spawn(
        "torque_classifier",
        "--robot",
        "gen3,gen3b",
        "--connect",
        router,
        "--model",
        str(tmp_path / "model" / "model.pt"),
        "--no-early",
    )
    wait_for(lambda: alive_tokens(client, "handover/gen3b/alive/torque_classifier"), 30)
    got: dict[str, list] = {}
    lock = threading.Lock()

    def on_sample(sample) -> None:
        message = schemas.decode(sample.payload.to_bytes())  # everything published validates
        with lock:
            got.setdefault(str(sample.key_expr), []).append(message)

    subscriber = client.declare_subscriber("handover/*/action", on_sample)
    windows = client.declare_subscriber("handover/*/torque/window", on_sample)
    trial = small_dataset / "trials" / "pull" / "d01_pull_000.mcap"
    for robot in ("gen3", "gen3b"):
        replay = spawn(
            "replay",
            str(trial),
            "--connect",
            router,
            "--speed",
            "3",
            "--robot",
            robot,
            "--settle",
            "0.3",
        )
        assert replay.popen.wait(60) == 0, replay.output()
    # Bad input after the trial: NaN, another schema, a repeated and an earlier stamp.
    good = msgpack.unpackb(
        schemas.encode(
            schemas.JointState(
                stamp_ns=1_700_000_099_000_000_000,
                seq=9000,
                robot="gen3",
                name=list(schemas.JOINT_NAMES),
                position=[0.0] * 7,
                velocity=[0.0] * 7,
                effort=[0.0] * 7,
            )
        )
    )
    key = "handover/gen3/joint_states"
    client.put(key, msgpack.packb({**good, "effort": [float("nan")] * 7}))
    client.put(
        key,
        schemas.encode(
            schemas.GripperCommand(
                stamp_ns=1, seq=0, robot="gen3", command="hold", decision_seq=-1, issuer="x"
            )
        ),
    )
    client.put(key, msgpack.packb(good))
    client.put(key, msgpack.packb(good))  # the same stamp again
    client.put(key, msgpack.packb({**good, "stamp_ns": good["stamp_ns"] - 10_000_000}))
    wait_for(lambda: len(got.get("handover/gen3b/action", [])) >= 1, 10)
    time.sleep(0.5)
    subscriber.undeclare()
    windows.undeclare()
    status = query_json(client, "handover/gen3/status/torque_classifier")
    assert status["rejected_by_reason"] == {"non-finite": 1, "schema": 1, "stamp": 2}
    meta = read_metadata(trial)
    for robot in ("gen3", "gen3b"):
        (estimate,) = got[f"handover/{robot}/action"]
        (window,) = got[f"handover/{robot}/torque/window"]
        assert estimate.robot == robot and estimate.complete and window.complete
        assert abs(estimate.onset_ns - int(meta["onset_ns"])) < 300_000_000
        assert estimate.window_end_ns - estimate.onset_ns == pytest.approx(39 * 25_000_000)
        assert window.onset_ns == estimate.onset_ns and len(window.effort[0]) == WINDOW
        assert sum(estimate.probs.values()) == pytest.approx(1.0)


def test_the_service_publishes_an_early_estimate_before_the_window(
    small_dataset, tmp_path, router, client, spawn
) -> None:
    import threading

    from common import schemas
    from services.torque_classifier.early import MIN_PREFIX, train_early
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.train import train
    from tests.conftest import alive_tokens, wait_for

    data = dict(np.load(small_dataset / "windows.npz"))
    train(data, tmp_path / "full", epochs=3, test_subjects=["d03"], quiet=True)
    train_early(data, tmp_path / "early", epochs=3, test_subjects=["d03"], quiet=True)
    early = Classifier.load(tmp_path / "early" / "model.pt")
    assert early.config.early_threshold is not None
    early.config.early_threshold = 0.0  # confident at once: decides on the first prefix
    early.save(tmp_path / "early" / "eager.pt")
    spawn(
        "torque_classifier",
        "--connect",
        router,
        "--model",
        str(tmp_path / "full" / "model.pt"),
        "--early-model",
        str(tmp_path / "early" / "eager.pt"),
    )
    wait_for(lambda: alive_tokens(client, "handover/gen3/alive/torque_classifier"), 30)
    got: list = []
    lock = threading.Lock()

    def on_sample(sample) -> None:
        with lock:
            got.append(schemas.decode(sample.payload.to_bytes()))

    subscribers = [
        client.declare_subscriber(k, on_sample)
        for k in ("handover/gen3/action", "handover/gen3/torque/window")
    ]
    trial = small_dataset / "trials" / "push" / "d02_push_001.mcap"
    replay = spawn("replay", str(trial), "--connect", router, "--speed", "3", "--settle", "0.3")
    assert replay.popen.wait(60) == 0
    wait_for(lambda: sum(isinstance(m, schemas.ActionEstimate) for m in got) >= 2, 10)
    for subscriber in subscribers:
        subscriber.undeclare()
    estimates = [m for m in got if isinstance(m, schemas.ActionEstimate)]
    windows = [m for m in got if isinstance(m, schemas.TorqueWindow)]
    by_onset: dict[int, list] = {}
    for estimate in estimates:
        by_onset.setdefault(estimate.onset_ns, []).append(estimate)
    for onset, pair in by_onset.items():
        # Per onset: one early decision, then the full second's.
        assert [e.complete for e in pair] == [False, True], onset
        assert pair[0].model == "fcn-early" and pair[0].window_end_ns < pair[1].window_end_ns
    early_window = next(w for w in windows if not w.complete)
    assert len(early_window.effort[0]) == MIN_PREFIX


@pytest.mark.parametrize(
    ("model", "early", "card", "channels"),
    [
        ("wrench.pt", "wrench-early.pt", "WRENCH_MODEL_CARD.md", 6),
        ("fcn.pt", "fcn-early.pt", "MODEL_CARD.md", 7),
    ],
)
def test_the_committed_models_load_and_describe_themselves(
    model: str, early: str, card: str, channels: int
) -> None:
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.service import MODELS

    full, quick = Classifier.load(MODELS / model), Classifier.load(MODELS / early)
    assert full.config.labels == quick.config.labels == list(ACTION_LABELS)
    assert full.config.layout == "channels" and full.config.early_threshold is None
    assert quick.config.early_threshold is not None and 0.5 <= quick.config.early_threshold < 1
    assert full.config.inputs == quick.config.inputs == ("wrench" if channels == 6 else "torque")
    assert (MODELS / card).read_text().count("Held-out subjects") == 1
    window = np.zeros((1, channels, WINDOW))
    assert full.probabilities(window).sum() == pytest.approx(1.0)


@pytest.mark.parametrize("model", ["wrench.pt", "wrench-early.pt", "fcn.pt", "fcn-early.pt"])
def test_inference_gives_the_networks_own_probabilities_bit_for_bit(model: str) -> None:
    """The classifier infers through torch's functional operations, not the modules: the
    same numbers as the trained network's forward, for every prefix an early model sees."""
    import torch

    from services.torque_classifier.model import MIN_PREFIX, Classifier, arrange
    from services.torque_classifier.service import MODELS

    classifier = Classifier.load(MODELS / model)
    channels = len(classifier.config.joint_scale)
    rng = np.random.default_rng(7)
    for length in range(MIN_PREFIX, WINDOW + 1):
        for count in (1, 16):
            windows = rng.normal(0.0, 3.0, (count, channels, length))
            with torch.no_grad():
                logits = classifier.model(arrange(windows, classifier.config))
                expected = torch.softmax(logits, dim=-1).numpy().astype(float)
            assert np.array_equal(classifier.probabilities(windows), expected)


@pytest.mark.parametrize("model", ["wrench-early.pt", "fcn-early.pt"])
def test_a_growing_prefix_gets_the_networks_probabilities_from_its_new_columns_alone(
    model: str,
) -> None:
    """The early model on an act's prefix, one sample more at each joint state: only the
    columns the new sample reaches are computed, and each prefix's probabilities are the
    network's to float rounding. A prefix that does not extend the last (a new act, a
    shorter one, a re-cut start) is computed whole, and is right too."""
    from services.torque_classifier.model import MIN_PREFIX, Classifier
    from services.torque_classifier.prefixes import GrowingPrefix
    from services.torque_classifier.service import MODELS

    classifier = Classifier.load(MODELS / model)
    growing = GrowingPrefix(classifier, WINDOW)
    rng = np.random.default_rng(5)
    channels = len(classifier.config.joint_scale)
    acts = []
    for _ in range(6):
        act = np.cumsum(rng.normal(0.0, 1.0, (channels, WINDOW)), axis=1)
        acts.append(act - act[:, :1])
    acts[3] = acts[2] + np.where(np.arange(WINDOW) >= 20, 0.5, 0.0)  # differs from column 20
    prefixes = [act[:, :length] for act in acts for length in range(MIN_PREFIX, WINDOW + 1)]
    prefixes += [acts[0][:, :10], acts[0][:, :11], acts[1][:, :30]]  # back, then on
    for prefix in prefixes:
        alone = classifier.probabilities(prefix[None])[0]
        np.testing.assert_allclose(growing.probabilities(prefix), alone, atol=1e-5)
    assert growing.whole == len(acts) + 2


def test_a_growing_prefix_refuses_what_it_cannot_hold() -> None:
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.prefixes import GrowingPrefix
    from services.torque_classifier.service import MODELS

    early = Classifier.load(MODELS / "wrench-early.pt")
    with pytest.raises(ValueError, match="a prefix of 41 samples"):
        GrowingPrefix(early, WINDOW).probabilities(np.zeros((6, WINDOW + 1)))
    early.config.layout = "thesis"
    with pytest.raises(ValueError, match="channels layout"):
        GrowingPrefix(early, WINDOW)


def test_a_pipeline_with_a_growing_prefix_decides_as_the_network_does() -> None:
    """Scenario streams through two pipelines, the early model's passes made whole through
    torch in one and from the growing prefix in the other: the same estimates."""
    from common import gen3
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.pipeline import RobotPipeline
    from services.torque_classifier.service import DEFAULT_EARLY_MODEL, DEFAULT_MODEL
    from sim.scenarios import plan_scenario
    from tools.scenario_play import JOINT_PERIOD_S, simulate_torques

    main, early = Classifier.load(DEFAULT_MODEL), Classifier.load(DEFAULT_EARLY_MODEL)
    names = ("pull", "bump-hold", "push-held", "bump-ringing-pull")
    streams = simulate_torques([plan_scenario(n, "sc07", k) for k, n in enumerate(names)], 31)
    position, still = np.asarray(gen3.Q_HANDOVER), np.zeros(7)
    period_ns = round(JOINT_PERIOD_S * 1e9)
    growing, whole = RobotPipeline(main, early), RobotPipeline(main, early)
    whole.growing = None
    assert growing.growing is not None
    for torques in streams:
        for pipeline in (growing, whole):
            pipeline.restart()
        for k, effort in enumerate(torques):
            args = (k * period_ns, position, still, effort)
            got, expected = growing.push(*args), whole.push(*args)
            assert [(e.label, e.ready.onset_ns, e.ready.complete) for e in got] == [
                (e.label, e.ready.onset_ns, e.ready.complete) for e in expected
            ]
            for a, b in zip(got, expected, strict=True):
                np.testing.assert_allclose(a.probabilities, b.probabilities, atol=1e-5)
    assert growing.decided_early is not None  # early decisions among them


def test_stamps_going_back_are_rejected_unless_the_stream_restarted() -> None:
    from common import schemas
    from common.session import ZenohSettings
    from services.torque_classifier.service import TorqueClassifier

    service = TorqueClassifier(["gen3"], ZenohSettings())  # no session: input logic only
    key = "handover/gen3/joint_states"

    def state(stamp_ns: int, seq: int) -> schemas.JointState:
        return schemas.JointState(
            stamp_ns=stamp_ns,
            seq=seq,
            robot="gen3",
            name=list(schemas.JOINT_NAMES),
            position=[0.0] * 7,
            velocity=[0.0] * 7,
            effort=[0.0] * 7,
        )

    base = 1_700_000_000_000_000_000
    for seq in range(3):
        service._on_joint_state("gen3", key, state(base + seq * 25_000_000, seq + 10))
    service._on_joint_state("gen3", key, state(base, 13))  # back, seq running on
    service._on_joint_state("gen3", key, state(base + 50_000_000, 14))  # a repeat
    assert service.counters.snapshot()["rejected_by_reason"] == {"stamp": 2}
    restarts = service.pipelines["gen3"].stream.restarts
    service._on_joint_state("gen3", key, state(base - 5_000_000_000, 0))  # a new publisher
    assert service.pipelines["gen3"].stream.restarts == restarts + 1
    service._on_joint_state("gen3", key, state(base - 4_975_000_000, 1))
    assert service.counters.snapshot()["rejected"] == 2


def test_the_studys_held_push_that_drifted_is_one_act_and_a_push() -> None:
    """s23's push of the 30-subject study, as the arm reported it (40 Hz, N·m).

    The push held on and drifted a second in; the window cut there, baselined in mid-push,
    was a pull-up to the model (0.99) and the torque policy let the bottle fall. Now the
    drift belongs to the push, whose one window the model calls a push.
    """
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.service import THESIS_MODEL

    recorded = np.load(DATA / "s23_push_torques.npz")
    model = Classifier.load(THESIS_MODEL)
    rule = OnsetRule.from_dict(model.config.onset) if model.config.onset else DEFAULT_RULE
    stream = RobotStream(rule)
    ready = []
    for stamp, effort in zip(recorded["stamps_ns"], recorded["effort"], strict=True):
        ready += [r for r in stream.push(int(stamp), effort) if r.complete]
    assert len(ready) == 1 and stream.continuations >= 1
    assert abs(ready[0].onset_ns - int(recorded["onset_ns"])) < 100_000_000
    probabilities = model.probabilities(np.stack([r.window for r in ready]))
    assert model.config.labels[int(np.argmax(probabilities[0]))] == "push"


def _played_through_the_pipeline(
    torques: np.ndarray,
    handovers_ns: set[int],
    stamp_of: Callable[[int], int] | None = None,
    position_of: Callable[[int], np.ndarray] | None = None,
) -> tuple:
    """The committed models' estimates of ``torques`` (40 Hz, a still arm at the handover
    pose), a new handover begun at each of ``handovers_ns``; and the pipeline. ``stamp_of``
    and ``position_of``: sample k's stamp and joint positions, if not its grid time and the
    pose."""
    from common import gen3
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.pipeline import RobotPipeline
    from services.torque_classifier.service import DEFAULT_EARLY_MODEL, DEFAULT_MODEL
    from tools.scenario_play import JOINT_PERIOD_S

    pipeline = RobotPipeline(Classifier.load(DEFAULT_MODEL), Classifier.load(DEFAULT_EARLY_MODEL))
    pose, still = np.asarray(gen3.Q_HANDOVER), np.zeros(7)
    period_ns = round(JOINT_PERIOD_S * 1e9)
    estimates = []
    for k, effort in enumerate(torques):
        if k * period_ns in handovers_ns:
            pipeline.new_handover()  # what the service does on the gripper's new grasp
        stamp = k * period_ns if stamp_of is None else stamp_of(k)
        position = pose if position_of is None else position_of(k)
        estimates += pipeline.push(stamp, position, still, effort)
    return estimates, pipeline


def test_a_new_handover_ends_the_last_act_so_the_next_handovers_pull_is_seen() -> None:
    """Two handovers back to back on a still arm that never stops streaming (issue 18).

    The first ends with a pull still on (no release came); the second is a plain pull.
    The grasp that begins the second handover ends the first act, so the pull is an act of
    its own, not the "continuation" of a baseline cut in mid-act a few seconds before.
    """
    from sim.scenarios import plan_scenario
    from tools.scenario_play import GAP_S, JOINT_PERIOD_S, PRE_S, simulate_torques

    first, second = plan_scenario("push-pull", "sc04", 2), plan_scenario("pull", "sc20", 3)
    torques = simulate_torques([first, second], seed=7919 * 2)
    second_start_ns = len(torques[0]) * round(JOINT_PERIOD_S * 1e9)
    estimates, pipeline = _played_through_the_pipeline(
        np.concatenate(torques), {second_start_ns + round(GAP_S * 1e9)}
    )
    assert second.receiving_onset_s is not None
    onset_ns = second_start_ns + round((PRE_S + second.receiving_onset_s) * 1e9)
    pulls = [e for e in estimates if abs(e.ready.onset_ns - onset_ns) < 300_000_000]
    assert pulls and pulls[0].label == "pull", [(e.label, e.ready.onset_ns) for e in estimates]
    assert pipeline.stream.forgotten == 1


def test_a_pull_after_a_push_down_is_told_from_the_push_by_the_force_at_the_object() -> None:
    """A push mostly down, let go, then a pull toward the receiver (dev scenario sc04).

    In the joint torques' own units the push's excursion and the pull's point the same
    way, so the pull was taken for the push going on (a "continuation") and never got a
    window. At the object they are opposite, which the stream now goes by.
    """
    from sim.scenarios import plan_scenario
    from tools.scenario_play import PRE_S, simulate_torques

    scenario = plan_scenario("push-pull", "sc04", 0)
    [torques] = simulate_torques([scenario], seed=7)
    estimates, _ = _played_through_the_pipeline(torques, {round(PRE_S * 1e9)})
    assert scenario.receiving_onset_s is not None
    onset_ns = round((PRE_S + scenario.receiving_onset_s) * 1e9)
    labels = [(e.label, e.ready.onset_ns - onset_ns) for e in estimates]
    pulls = [e for e in estimates if e.label in ("pull", "pull-up") and e.ready.onset_ns > onset_ns]
    assert pulls and pulls[0].ready.onset_ns - onset_ns < 300_000_000, labels
    assert all(e.label == "push" for e in estimates if e.ready.onset_ns < onset_ns), labels


def test_a_pipeline_is_due_an_estimate_only_while_a_release_may_wait_on_its_joint_states() -> None:
    """What its drain serves first (common/drain.py's Backlog): a robot whose early decision
    is still to come, or whose window is about to be complete. A robot that is not due
    brings no estimate but the first look at a window its joint state opens."""
    from common import gen3
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.pipeline import RobotPipeline
    from services.torque_classifier.service import DEFAULT_EARLY_MODEL, DEFAULT_MODEL
    from sim.scenarios import plan_scenario
    from tools.scenario_play import JOINT_PERIOD_S, simulate_torques

    pipeline = RobotPipeline(Classifier.load(DEFAULT_MODEL), Classifier.load(DEFAULT_EARLY_MODEL))
    names = ("pull", "bump-hold", "push-held", "bump-ringing-pull", "push-pull")
    streams = simulate_torques([plan_scenario(n, "sc07", k) for k, n in enumerate(names)], 31)
    position, still = np.asarray(gen3.Q_HANDOVER), np.zeros(7)
    period_ns = round(JOINT_PERIOD_S * 1e9)
    due_pushes = pushes = from_due = 0
    for torques in streams:
        pipeline.restart()
        assert not pipeline.estimate_due
        for k, effort in enumerate(torques):
            due, opened_before = pipeline.estimate_due, pipeline.stream.collect_start
            estimates = pipeline.push(k * period_ns, position, still, effort)
            pushes += 1
            due_pushes += due
            if due:
                from_due += len(estimates)
                continue
            for estimate in estimates:  # a window opened by this very joint state
                assert opened_before is None and not estimate.ready.complete
                assert estimate.ready.onset_ns > k * period_ns - period_ns * WINDOW
    assert from_due > 0
    assert due_pushes < 0.5 * pushes  # most of a stream is rest or an act decided


def test_a_joint_at_plus_or_minus_pi_is_unwrapped_before_neighbouring_samples_are_mixed() -> None:
    from services.torque_classifier.stream import unwrapped

    previous = np.array([-np.pi, 0.5, 3.1])
    got = unwrapped(np.array([np.pi - 1e-4, 0.6, -3.1]), previous)
    assert np.allclose(got, [-np.pi - 1e-4, 0.6, 2 * np.pi - 3.1])


@pytest.mark.parametrize("action", ["hold", "pull", "pull-up"])
def test_an_act_reads_the_same_when_the_arm_gives_joint_3_as_minus_and_plus_pi_by_turns(
    action: str,
) -> None:
    """The Gen3's joint 3 sits at ±π at the handover pose, and a ROS 2 arm at 100 Hz kept at
    40 Hz comes 30 and 20 ms apart, so the grid mixes neighbouring samples. −π mixed with +π
    gave 0, a jolt of the force at the object: the emulated hardware profile's holds were
    read as bumps (2026-12-22), and here all three acts of each kind were misread. Read so,
    every act now gets the estimates it gets from a joint that stays at −π."""
    from common import gen3
    from sim.scenarios import plan_scenario
    from tools.scenario_play import JOINT_PERIOD_S, simulate_torques

    [torques] = simulate_torques([plan_scenario(action, "sc01", 0)], seed=11)
    period_ns = round(JOINT_PERIOD_S * 1e9)
    pose = np.asarray(gen3.Q_HANDOVER, dtype=float)
    assert abs(abs(pose[2]) - np.pi) < 1e-6  # the pose this is about

    def estimates(flipping: bool) -> list[tuple[str, int]]:
        def position_of(k: int) -> np.ndarray:
            position = pose.copy()
            if flipping:
                position[2] = np.pi if k % 3 == 0 else -np.pi
            return position

        found, _ = _played_through_the_pipeline(
            torques,
            {0},
            stamp_of=lambda k: k * period_ns + 5_000_000 * (k % 2),  # 100 Hz kept at 40 Hz
            position_of=position_of,
        )
        return [(e.label, e.ready.onset_ns) for e in found]

    steady = estimates(flipping=False)
    assert steady and steady[0][0] == action, steady
    assert estimates(flipping=True) == steady
