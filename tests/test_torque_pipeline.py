"""torque_classifier: recorded and played acts through one robot's whole pipeline."""

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from services.torque_classifier.onset import (
    DEFAULT_RULE,
    WINDOW,
    OnsetRule,
)
from services.torque_classifier.stream import RobotStream

DATA = Path(__file__).resolve().parent / "data"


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
