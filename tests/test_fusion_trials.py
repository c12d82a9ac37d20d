"""Part A's fusion trials: the scoring rule, and trials played through the real services."""

import numpy as np

from tests.conftest import free_port
from tools import fusion_trials
from tools.action_trials import TrialKey
from tools.fusion_scoring import PlayableTrial, judge, summarise


def _trial(action: str, onset_s: float | None = 3.0, moves: bool = True) -> PlayableTrial:
    empty = np.zeros((0, 7))
    return PlayableTrial(
        name=f"dev/s01/{action}/0",
        action=action,
        onset_s=onset_s,
        act_end_s=4.0,
        motion_start_s=1.0 if moves else 0.0,
        motion_end_s=2.5 if moves else 0.0,
        duration_s=6.0,
        stamps_s=np.zeros(0),
        position=empty,
        velocity=empty,
        effort=empty,
        frame_times_s=[],
        jpegs=[],
        depths=[],
        size=(424, 240),
        intrinsics=(216.5, 216.5, 211.5, 119.5),
    )


def test_a_receiving_act_released_after_its_onset_succeeds() -> None:
    assert judge(_trial("pull"), 3.2) == (True, False, False)


def test_a_receiving_act_kept_fails_without_being_a_false_release() -> None:
    assert judge(_trial("hold"), None) == (False, False, False)


def test_a_release_before_the_receivers_touch_is_a_false_release() -> None:
    assert judge(_trial("pull-up"), 2.9) == (False, True, False)


def test_a_release_while_the_arm_moves_is_a_false_release_said_so() -> None:
    assert judge(_trial("pull", onset_s=2.0), 2.2) == (False, True, True)


def test_an_act_that_gives_nothing_must_be_kept() -> None:
    assert judge(_trial("push"), None) == (True, False, False)
    assert judge(_trial("bump"), 3.5) == (False, True, False)
    assert judge(_trial("no-action", onset_s=None, moves=False), 3.5) == (False, True, False)


def test_played_trials_are_decided_by_the_real_services(tmp_path) -> None:
    keys = [TrialKey("dev", "s01", action, 0, ()) for action in ("pull", "push", "hold")]
    results, context = fusion_trials.run(
        keys, tmp_path, robots=2, listen=f"tcp/127.0.0.1:{free_port()}"
    )
    by_action = {r.action: r for r in results}
    assert sorted(by_action) == ["hold", "pull", "push"]
    summary = summarise(results)
    logs = {p.name: p.read_text()[-2000:] for p in tmp_path.glob("*.log")}
    assert summary["false_releases"] == 0, (results, logs)
    assert not by_action["push"].released, by_action["push"]
    for action in ("pull", "hold"):
        played = by_action[action]
        assert played.success and played.release_reason.startswith("release"), (played, logs)
        assert 0 < played.release_after_onset_ms < 1500
    services = context["services"]
    assert services["fingertip_detector"]["frames"] > 0
    assert services["torque_classifier"]["rejected"] == 0
    assert services["fusion"]["rejected"] == 0
