"""The varied lab (sim/variation.py, sim/varied.py) and the pipeline on it: real physics."""

import math

import numpy as np
import pytest

from common import gen3
from common.vocabulary import RECEIVE_ACTIONS
from services.torque_classifier.model import Classifier
from services.torque_classifier.pipeline import RobotPipeline
from services.torque_classifier.service import DEFAULT_EARLY_MODEL, DEFAULT_MODEL, THESIS_MODEL
from sim.receiver import plan_trial, subject
from sim.variation import (
    FAMILIES,
    POSE_OFFSET_DEG,
    TOOL_TILT_MAX_DEG,
    Variation,
    draw,
    holdable,
    parse_families,
    tool_axis_elevation,
)
from sim.varied import VariedLab, run_varied_trial
from tools import action_trials
from tools.action_trials import wilson


@pytest.fixture(scope="module")
def varied() -> VariedLab:
    return VariedLab()


def test_no_family_is_the_nominal_lab_and_a_draw_repeats(varied: VariedLab) -> None:
    assert draw(frozenset(), "x", varied.kinematics) == Variation()
    everything = frozenset(FAMILIES)
    assert draw(everything, "k1", varied.kinematics) == draw(everything, "k1", varied.kinematics)
    assert draw(everything, "k1", varied.kinematics) != draw(everything, "k2", varied.kinematics)
    assert parse_families("all") == everything and parse_families("none") == frozenset()
    with pytest.raises(ValueError):
        parse_families("pose,weather")


def test_drawn_poses_are_handover_poses_the_arm_can_hold(varied: VariedLab) -> None:
    nominal = np.asarray(gen3.Q_HANDOVER)
    for index in range(20):
        v = draw(frozenset(FAMILIES), f"pose{index}", varied.kinematics)
        for q in (np.asarray(v.q), np.asarray(v.q_from)):
            assert np.all(np.abs(np.degrees(q - nominal)) <= np.asarray(POSE_OFFSET_DEG) + 1e-9)
            assert abs(tool_axis_elevation(varied.kinematics, q)) <= math.radians(TOOL_TILT_MAX_DEG)
            assert holdable(q, gen3.HAND_MASS * v.hand_mass_scale, v.object_mass)
        assert 0.1 <= v.object_mass <= 1.5 and 1.6 <= v.move_s <= 2.4
        assert 40 <= v.sensing.rate_hz <= 1000 and all(abs(g - 1) <= 0.05 for g in v.sensing.gains)
        assert all(6 <= f <= 14 for f in v.mode_hz or ()) and v.full_acts


def test_a_moving_trial_records_the_move_and_the_arm_holds_the_object(varied: VariedLab) -> None:
    v = draw(frozenset({"pose", "objects"}), "move", varied.kinematics)
    trial = plan_trial(subject("s01"), "no-action", 0)
    recording = run_varied_trial(varied, trial, v, seed=1)
    during = recording.stamps_s < recording.motion_end_s
    assert recording.motion_end_s == pytest.approx(1.0 + v.move_s, abs=0.01)
    assert np.abs(recording.velocity[during]).max() > 0.1
    assert np.abs(recording.velocity[recording.stamps_s > recording.motion_end_s + 1]).max() < 0.01
    assert np.allclose(recording.position[-1], v.q, atol=0.02)
    assert recording.object_holder == "robot"


def _axis_in_tool(varied: VariedLab) -> np.ndarray:
    lab = varied.lab
    tool = lab.data.xmat[lab.model.body("tool").id].reshape(3, 3)
    return tool.T @ lab.data.xmat[lab.bottle_body].reshape(3, 3)[:, 2]


def test_the_object_turns_with_the_hand_at_any_pose(varied: VariedLab) -> None:
    """The reset once stood the bottle upright in the world whatever the pose: at a varied
    pose it sat a median 41° (up to 84°) askew in the fingers."""
    varied.apply(Variation())
    varied.lab.reset(keep_clock=False)
    held = _axis_in_tool(varied)
    for index in range(8):
        v = draw(frozenset({"pose"}), f"turn{index}", varied.kinematics)
        varied.apply(v)
        varied.lab.reset(keep_clock=False, q=np.asarray(v.q))
        assert np.degrees(np.arccos(min(1.0, float(_axis_in_tool(varied) @ held)))) < 1.0
        assert varied.lab.object_holder == "robot"


def test_the_receivers_hand_closes_round_the_object_at_any_pose(varied: VariedLab) -> None:
    """The grasp rule on the true fingertips, as it holds at LAB.md's pose (the hand follows
    the object's axis, not the world's vertical)."""
    from services.fingertip_detector.grasp_rule import grasped, object_planes
    from sim.trial import TrialRun
    from sim.varied import settle_grasp

    classes = np.array([1, 0, 0, 0, 0])  # thumb first
    for index in range(6):
        v = draw(frozenset({"pose"}), f"hand{index}", varied.kinematics)
        trial = plan_trial(subject(f"s{index + 1:02d}"), "hold", 0)
        varied.apply(v)
        varied.lab.reset(keep_clock=False, q=np.asarray(v.q))
        settle_grasp(varied.lab)
        run = TrialRun(varied.lab, trial, varied.kinematics.handover_rotation(np.asarray(v.q)))
        while run.t < trial.onset_s + 0.3:
            run.tick()
        assert grasped(run.fingertips_camera(), classes, object_planes("power")), index


def test_a_pull_in_the_handover_frame_pulls_toward_the_receiver(varied: VariedLab) -> None:
    v = draw(frozenset({"pose"}), "frame", varied.kinematics)
    trial = plan_trial(subject("s02"), "pull", 0)
    recording = run_varied_trial(varied, trial, v, seed=2)
    from services.torque_classifier.wrench import WrenchEstimator

    estimate = WrenchEstimator()
    late = recording.stamps_s > recording.onset_s + trial.rise_s + 0.2
    before = (recording.stamps_s > recording.motion_end_s + 0.5) & (
        recording.stamps_s < recording.onset_s
    )
    rest = np.mean(
        [
            estimate(q, t)
            for q, t in zip(recording.position[before], recording.effort[before], strict=True)
        ],
        axis=0,
    )
    pulled = np.mean(
        [
            estimate(q, t)
            for q, t in zip(recording.position[late], recording.effort[late], strict=True)
        ],
        axis=0,
    )
    change = (pulled - rest)[:3]
    expected = trial.peak_n * np.asarray(trial.direction)
    assert np.linalg.norm(change - expected) < 0.15 * trial.peak_n


def test_the_arm_moving_between_poses_never_gives_a_receive_estimate() -> None:
    classifier = Classifier.load(DEFAULT_MODEL)
    early = Classifier.load(DEFAULT_EARLY_MODEL)
    for index in range(3):
        key = action_trials.TrialKey("dev", f"s0{index + 1}", "no-action", 0, ("pose",))
        recording = action_trials.record(key)
        pipeline = RobotPipeline(classifier, early)
        labels = []
        for stamp, q, v, tau in zip(
            action_trials.stamps_ns(recording),
            recording.position,
            recording.velocity,
            recording.effort,
            strict=True,
        ):
            labels += [e.label for e in pipeline.push(int(stamp), q, v, tau)]
        assert not set(labels) & set(RECEIVE_ACTIONS), labels


def test_wilson_intervals_match_the_textbook() -> None:
    low, high = wilson(180, 180)
    assert low == pytest.approx(0.9791, abs=1e-4) and high == 1.0
    low, high = wilson(50, 100)
    assert low == pytest.approx(0.4038, abs=1e-4) and high == pytest.approx(0.5962, abs=1e-4)


def test_a_wrist_ft_sensors_wrench_topic_gives_the_same_estimates_path() -> None:
    """--wrench-topic: windows from Wrench/1 samples, turned into the handover frame at the
    joint states' pose; a pull toward the receiver at a varied pose is a receiving act."""
    from services.torque_classifier.service import DEFAULT_WRENCH_EARLY, DEFAULT_WRENCH_MODEL

    classifier = Classifier.load(DEFAULT_WRENCH_MODEL)
    pipeline = RobotPipeline(classifier, Classifier.load(DEFAULT_WRENCH_EARLY), wrench_topic=True)
    kinematics = gen3.Gen3Kinematics()
    q = np.asarray(gen3.Q_HANDOVER) + np.radians([25, -10, -20, 10, 15, -10, 30])
    frame = kinematics.handover_rotation(q)
    rng = np.random.default_rng(4)
    labels = []
    for index in range(200):  # 5 s at 40 Hz: a pull of 12 N from 2.5 s, risen in 0.4 s
        stamp = 1_000_000_000 + index * 25_000_000
        pipeline.push(stamp, q, np.zeros(7), np.zeros(7))
        ramp = float(np.clip((index - 100) / 16, 0.0, 1.0))
        ramp = 0.5 - 0.5 * np.cos(np.pi * ramp)
        force = frame @ np.array([12.0 * ramp, 0.0, 1.5 * ramp]) + rng.normal(0, 0.1, 3)
        labels += [e.label for e in pipeline.push_wrench(stamp, force, rng.normal(0, 0.01, 3))]
    assert labels and labels[0] in RECEIVE_ACTIONS, labels
    with pytest.raises(ValueError):
        RobotPipeline(Classifier.load(THESIS_MODEL), wrench_topic=True)


def test_the_short_evaluation_scores_the_committed_models_and_writes_its_report(
    tmp_path,
) -> None:
    """The CI-sized version of bench_actions: 2 development subjects × 6 actions, every
    family on, through the service's pipeline; the sealed population is refused here."""
    import json

    from tools import actions

    out = tmp_path / "dev"
    argv = ["evaluate", "--population", "dev", "--subjects", "2", "--families", "all"]
    model = ["--model", str(DEFAULT_MODEL), "--early-model", str(DEFAULT_EARLY_MODEL)]
    assert actions.main([*argv, *model, "-o", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["trials"] == 12 and len((out / "trials.jsonl").read_text().splitlines()) == 12
    low, high = summary["six_class"]["wilson95"]
    assert 0.0 <= low <= summary["six_class"]["rate"] <= high <= 1.0
    assert summary["receive_estimates_while_moving"] == 0
    assert "Wilson 95 %" in (out / "REPORT.md").read_text()
    with pytest.raises(SystemExit):
        actions.main(["evaluate", "--population", "sealed", *model])


def test_a_trial_starts_once_the_fingers_rest_on_the_object() -> None:
    """t283's hold of the first sealed round: after the reset's 0.6 s a finger on the book
    was still closing, and snapped round it 0.9 s later (an early "hold" at the move). The
    book sat askew in the hand then; now that it turns with the hand, its fingers rest in
    time, and a finger still moving is made here by setting it going."""
    from sim.varied import FINGERS_AT_REST_RAD_S, settle_grasp

    key = action_trials.population("spent", None, "all", subjects=283)[-3]
    assert (key.subject, key.action) == ("t283", "hold")
    varied = VariedLab()
    variation = draw(frozenset(key.families), key.name, varied.kinematics)
    varied.apply(variation)
    lab = varied.lab
    lab.reset(keep_clock=False, q=np.asarray(variation.q_from))
    assert settle_grasp(lab) < 0.25  # at rest already: the rest time and no more
    lab.data.qvel[lab.sdh_dof[0]] = 2.0
    assert np.abs(lab.finger_velocities()).max() > FINGERS_AT_REST_RAD_S
    took = settle_grasp(lab)
    assert 0.2 < took < 5.0
    assert np.abs(lab.finger_velocities()).max() < FINGERS_AT_REST_RAD_S
    assert lab.object_holder == "robot"


def test_each_sealed_round_draws_fresh_subjects_and_a_spent_one_replays_its_trials() -> None:
    from tools import action_trials
    from tools.actions import parse_indices

    named = [set(action_trials.POPULATIONS[name]) for name in ("train", "dev", "spent")]
    sealed = set(action_trials.POPULATIONS["sealed"])
    assert all(sealed.isdisjoint(other) for other in named) and len(sealed) == 300
    fusion = set(action_trials.POPULATIONS["sealed-fusion"])
    assert all(fusion.isdisjoint(other) for other in [*named, sealed]) and len(fusion) == 170
    assert action_trials.POPULATIONS["spent"][:1] == ("t001",)
    # A spent trial is the sealed run's own: same name, so the same lab, act and noise.
    spent = action_trials.population("spent", parse_indices("sealed"), "all", subjects=2)
    index = action_trials.sealed_indices("t001")[0]
    assert spent[0].name == f"sealed/t001/no-action/{index}" and len(spent) == 12
    assert spent[0].families == tuple(sorted(FAMILIES))


def test_generated_windows_train_a_wrench_model_that_the_pipeline_takes(tmp_path) -> None:
    from services.torque_classifier.train import main as train_main
    from tools import actions

    data = tmp_path / "varied.npz"
    assert actions.main(["generate", "--subjects", "2", "--indices", "0", "-o", str(data)]) == 0
    stored = np.load(data)
    assert stored["wrench_windows"].shape[1:] == (6, 40)
    assert stored["torque_windows"].shape[1:] == (7, 40)
    assert stored["wrench_families"].shape[1] == len(FAMILIES)
    out = tmp_path / "model"
    argv = ["--data", str(data), "--inputs", "wrench", "-o", str(out), "--epochs", "2"]
    assert train_main([*argv, "--test-subjects", "d02", "--validation", "0"]) == 0
    classifier = Classifier.load(out / "model.pt")
    assert classifier.config.inputs == "wrench" and classifier.config.onset["kind"] == "adaptive"
    RobotPipeline(classifier)  # the stream it needs is built from the checkpoint alone
