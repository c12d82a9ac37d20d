"""The adversarial scenarios: plans inside LAB.md §5's ranges, and the suite end to end."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from sim.receiver import DATASET_SUBJECTS, PEAK_RANGE, STUDY_SUBJECTS
from sim.scenarios import CATALOGUE, KEEP, NAMES, RELEASE, plan_scenario
from tools.scenarios import POPULATIONS, plan


def run_scenarios(*args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    """``handover scenarios ARGS`` in a process of its own, as a user runs it."""
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", "scenarios", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


PLANS = [
    plan_scenario(name, subject, i)
    for name in NAMES
    for subject in ("sc01", "sc17")
    for i in range(3)
]


def test_the_suite_has_every_scenario_the_issue_names() -> None:
    keep = {n for n in NAMES if CATALOGUE[n][0] == KEEP}
    release = {n for n in NAMES if CATALOGUE[n][0] == RELEASE}
    assert {"push-held", "push-again", "two-bumps", "bump-push", "nothing", "grasp-let-go"} <= keep
    assert {"bump-pull", "push-pull", "bump-hold", "bump-ringing-pull"} <= release


def test_a_scenario_is_the_same_plan_every_time_and_differs_by_subject_and_index() -> None:
    assert plan_scenario("push-pull", "sc03", 2) == plan_scenario("push-pull", "sc03", 2)
    assert plan_scenario("push-pull", "sc03", 2) != plan_scenario("push-pull", "sc03", 3)
    with pytest.raises(ValueError):
        plan_scenario("juggle", "sc01", 0)


@pytest.mark.parametrize("scenario", PLANS, ids=lambda s: f"{s.name}-{s.subject}-{s.index}")
def test_every_force_stays_inside_lab_md_ranges(scenario) -> None:
    times = np.arange(0.0, scenario.duration_s, 0.002)
    for part, wander in zip(scenario.parts, scenario.wanders, strict=True):
        if part.action in PEAK_RANGE and part.action != "bump":
            lo, hi = PEAK_RANGE[part.action]
            plateau = [
                t
                for t in times
                if part.onset_s + part.rise_s <= t < part.onset_s + part.rise_s + part.hold_s
            ]
            for t in plateau[::25]:
                force = part.force(t) if wander is None else wander.apply(part, t, part.force(t))
                assert lo - 1e-9 <= np.linalg.norm(force) <= hi + 1e-9
    assert all(np.all(np.isfinite(scenario.force(t))) for t in times[::50])


def test_release_scenarios_receive_last_and_keep_scenarios_never_take_the_object() -> None:
    for s in PLANS:
        takes = [p for p in s.parts if p.takes_object]
        if s.expect == RELEASE:
            assert s.receiving_onset_s == takes[-1].onset_s
            assert all(p.onset_s < s.receiving_onset_s for p in s.parts[:-1])
            assert s.duration_s > s.receiving_onset_s + 2.0
        else:
            assert not takes and s.receiving_onset_s is None


def test_the_held_pushes_last_three_to_six_seconds_and_the_grasp_carries_no_hold_force() -> None:
    for s in PLANS:
        if s.name == "push-held":
            assert 3.0 <= s.parts[0].hold_s <= 6.0 and s.wanders[0] is not None
        if s.name == "grasp-let-go":
            grasp = s.parts[0]
            assert grasp.peak_n < 0.5 and 0.3 <= grasp.hold_s <= 1.0 and grasp.tremor_amplitude > 0
            assert np.allclose(s.force(grasp.onset_s + grasp.rise_s + grasp.hold_s + 0.01), 0.0)
        if s.name == "bump-ringing-pull":
            bump, pull = s.parts
            assert 0.0 <= pull.onset_s - (bump.onset_s + bump.rise_s) <= 0.25


def test_the_populations_are_disjoint_from_every_other_one() -> None:
    dev, sealed = set(POPULATIONS["dev"]), set(POPULATIONS["sealed"])
    spent = set(POPULATIONS["spent"])
    assert not dev & sealed and not spent & (dev | sealed)
    assert {"sz01", "sy01", "sx01", "sw01", "sv01", "su01", "st01", "ss01", "sr01"} <= spent
    assert not (dev | sealed | spent) & (set(STUDY_SUBJECTS) | set(DATASET_SUBJECTS))
    runs = plan(26, "dev")
    assert [r.name for r in runs[:13]] == list(NAMES) and {r.subject for r in runs} <= dev


def test_a_spent_round_can_be_replayed_and_the_sealed_one_only_through_its_bench() -> None:
    from tools.scenarios import SEALED_ROUND, SEALED_ROUNDS, run_population

    last = f"round{SEALED_ROUND - 1}"
    assert POPULATIONS[last] == SEALED_ROUNDS[SEALED_ROUND - 1]
    assert set(POPULATIONS[last]) <= set(POPULATIONS["spent"])
    assert plan(520, last) == plan(520, last)  # its sealed run's plan, the same each time
    assert f"round{SEALED_ROUND}" not in POPULATIONS
    with pytest.raises(SystemExit):
        run_population(["--population", "sealed"], None)


def test_the_suite_runs_through_the_real_classifier_and_fusion(tmp_path) -> None:
    """One run of each scenario, 13 robots at once: real router, classifier and fusion."""
    out = tmp_path / "suite"
    done = run_scenarios(
        "--runs", str(len(NAMES)), "--robots", str(len(NAMES)), "--workers", "1",
        "--out", str(out), timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == len(NAMES) and set(summary["scenarios"]) == set(NAMES)
    rows = (out / "runs.csv").read_text().splitlines()
    assert len(rows) == 1 + len(NAMES)
    # The acts every earlier measurement kept, and the plain receiving acts: these must hold.
    for name in ("nothing", "push-held", "two-bumps"):
        assert summary["scenarios"][name]["outcomes"] == {"kept": 1}, summary["scenarios"][name]
    released = [summary["scenarios"][n]["correct"] for n in ("pull-up", "hold")]
    assert sum(released) >= 1, summary["scenarios"]
    assert "Traceback" not in done.stderr
    report = (out / "REPORT.md").read_text()
    assert "False releases" in report and "latency" in report
    assert "Object lost by the simulated grasp" in report
    lost = summary["object_lost"]
    assert 0 <= lost["missed"] + lost["released_before"] <= lost["runs"] <= len(NAMES)
    assert rows[0].endswith(",object_lost_s")
    assert not math.isnan(summary["false_release_rate"]["rate"])


def test_a_scenario_plays_in_the_lab_the_hand_following_each_act() -> None:
    from sim.lab import Lab
    from sim.trial import TrialRun

    scenario = plan_scenario("bump-pull", "sc02", 0)
    bump, pull = scenario.parts
    lab = Lab(camera_size=None)
    lab.reset(grasp="pinch")
    run = TrialRun(lab, scenario)
    assert run.duration_s == scenario.duration_s and run.trial is bump
    seen = set()
    while run.t < pull.onset_s + 0.3:
        run.tick()
        seen.add(run.trial.action)
        np.testing.assert_allclose(lab.receiver_force, scenario.force(run.t - 0.002), atol=1e-9)
    assert seen == {"bump", "pull"} and run.trial is pull
    assert run.phase() == "acting" and lab.receiver_holding


def test_the_played_arm_reports_its_own_pose_so_a_wrist_a_push_overpowers_shows_moving(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A push mostly down (dev sc30, push-pull 34) needs more of joint 6 than its 9 N·m:
    the wrist yields, and swings back when the push lets go. The player sends the arm's
    own positions and velocities, as a driver would, so the classifier's motion rule sees
    the swing; a still pose stamped on every sample hid it."""
    from common import gen3
    from common.motion import INSTANT_RAD_S
    from tools.scenario_play import JOINT_PERIOD_S, PRE_S, simulate_joint_states

    scenario = plan_scenario("push-pull", "sc30", 34)
    push = scenario.parts[0]
    [states] = simulate_joint_states([scenario], seed=7)
    assert states.position.shape == states.velocity.shape == states.effort.shape
    at_rest = round(PRE_S / JOINT_PERIOD_S) - 1
    np.testing.assert_allclose(states.position[at_rest], gen3.Q_HANDOVER, atol=5e-3)  # its sag
    assert np.abs(states.velocity[at_rest]).max() < INSTANT_RAD_S
    let_go = round((PRE_S + push.onset_s + push.rise_s + push.hold_s) / JOINT_PERIOD_S)
    swing = np.abs(states.velocity[let_go : let_go + 20]).max(axis=0)
    assert swing[5] > 10 * INSTANT_RAD_S and swing[:5].max() < swing[5], swing
    assert np.abs(states.effort[:, 5]).max() <= 9.0 + 0.5  # the servo at its limit
    assert states.object_lost_s is None  # the grasp held through the swing
    # Dev sc29 27's swing once shook the object out of the simulated pinch: the pads' force
    # at zero for one solver step, which the lab no longer takes for a lost grasp.
    [shaken] = simulate_joint_states([plan_scenario("push-pull", "sc29", 27)], seed=7)
    assert shaken.object_lost_s is None
    # A lost grasp is said with its time, and the report counts it: here a grasp that needs
    # more than the pads' resting force (about 26 N) loses the object at once.
    monkeypatch.setattr("sim.lab.GRASP_HOLD_MIN_N", 100.0)
    [lost] = simulate_joint_states([scenario], seed=7)
    assert lost.object_lost_s is not None and lost.object_lost_s < 0.05


def test_the_played_wrist_sensor_reads_the_force_at_the_object_as_the_bridge_publishes_it() -> None:
    """--wrist-sensor: the world's F/T sensor at the flange, read with each joint state and
    turned into Wrench/1's force by the bridge's code, after its tare; the joint states are
    the same as without it (the sensor's noise is a stream of its own)."""
    from tools.scenario_play import JOINT_PERIOD_S, PRE_S, TARE_SAMPLES, simulate_joint_states

    scenario = plan_scenario("grasp-let-go", "sc05", 1)  # a touch: under 0.4 N, no load
    [plain] = simulate_joint_states([scenario], seed=11)
    [sensed] = simulate_joint_states([scenario], seed=11, wrist_sensor=True)
    assert plain.wrench is None and sensed.wrench is not None
    np.testing.assert_array_equal(plain.effort, sensed.effort)
    np.testing.assert_array_equal(plain.position, sensed.position)
    wrench = sensed.wrench
    assert np.isnan(wrench[:TARE_SAMPLES]).all() and not np.isnan(wrench[TARE_SAMPLES:]).any()
    rest = round(PRE_S / JOINT_PERIOD_S)
    assert np.abs(wrench[TARE_SAMPLES:rest]).max() < 0.35  # the tare leaves the noise
    times = np.arange(len(wrench)) * JOINT_PERIOD_S - PRE_S
    applied = np.array([scenario.force(t) if t >= 0 else np.zeros(3) for t in times])
    # Over the push guard's 250 ms (10 samples), as it weighs a hold: within 0.2 N.
    means = [
        np.linalg.norm(wrench[k - 9 : k + 1].mean(0) - applied[k - 9 : k + 1].mean(0))
        for k in range(rest + 10, len(wrench))
    ]
    assert max(means) < 0.2, max(means)


def test_the_suite_with_a_wrist_sensor_gives_fusion_its_wrenches(tmp_path) -> None:
    out = tmp_path / "wrist"
    done = run_scenarios(
        "--wrist-sensor", "--workers", "1", "--scenarios", "push-held,grasp-let-go,hold",
        "--runs", "3", "--robots", "3", "--out", str(out), timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["wrist_sensor"] is True and summary["runs"] == 3
    assert summary["scenarios"]["push-held"]["outcomes"] == {"kept": 1}
    assert "a wrist F/T sensor read by the push guard" in (out / "REPORT.md").read_text()
    runs = (out / "runs.csv").read_text()
    assert "keep: action push" in runs  # the push was classified and weighed…
    assert "from the wrist sensor" not in runs  # …and the guard had the sensor's force
    assert "Traceback" not in done.stderr
    refused = run_scenarios("--wrist-sensor", "--detector", "real", timeout=60)
    assert refused.returncode == 2 and "needs --detector played" in refused.stderr


def test_a_scenario_plays_in_the_world_through_the_whole_pipeline(tmp_path) -> None:
    """--detector real: world, bridge, gripper, classifier, the real detector and fusion."""
    out = tmp_path / "world"
    done = run_scenarios(
        "--detector",
        "real",
        "--scenarios",
        "pull,nothing",  # a set-up after a release: it waits for the gripper to act on it
        "--runs",
        "2",
        "--out",
        str(out),
        timeout=400,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["detector"] == "real" and summary["runs"] == 2
    assert summary["scenarios"]["nothing"]["outcomes"] == {"kept": 1}
    assert set(summary["scenarios"]["pull"]["outcomes"]) <= {"released", "missed"}
    assert summary["world"] == {"setups_repeated": 0, "releases_not_acted_on": 0}
    assert "Traceback" not in done.stderr and "ZError" not in done.stderr
