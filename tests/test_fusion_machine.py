"""The release state machine, path by path, fail-safes included (pure, no Zenoh)."""

import gc

import pytest

from common import vocabulary
from services.fusion.machine import FusionConfig, ReleaseMachine, Stream, required_services
from services.fusion.policies import POLICY_TABLE
from tests.fusion_rig import MS, T0, Rig, rig_onset


def test_a_handover_begins_when_the_gripper_holds_a_grasp() -> None:
    rig = Rig("torque")
    rig.advance(100)
    assert rig.machine.state == "idle"
    rig.gripper("released", holding=True)  # the world put it back, the gripper never grasped
    assert rig.machine.state == "idle"
    rig.gripper("closing", holding=True)
    assert rig.machine.state == "idle"
    rig.gripper("pinch", holding=True)
    assert rig.machine.state == "holding" and rig.machine.handover == 1


def test_torque_releases_on_a_pull_once_per_handover() -> None:
    rig = Rig("torque").holding()
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert decision.release and rig.machine.state == "released"
    assert decision.reason.startswith("release: action pull")
    assert decision.evidence_stamps["action"] == rig.t and decision.handover == 1
    rig.advance(50)
    [again] = rig.action("hold", onset_ms=rig_onset(rig) + 10)
    assert not again.release and "one release per handover" in again.reason
    rig.gripper("releasing", holding=True)
    assert rig.machine.state == "idle"
    rig.advance(50)
    rig.gripper("pinch", holding=True)
    assert rig.machine.state == "holding" and rig.machine.handover == 2


def test_no_release_while_the_arm_moves_and_the_reason_names_the_joint() -> None:
    rig = Rig("torque").holding()
    for _ in range(4):  # the arm is carried to another pose: joint 3 at 0.3 rad/s
        rig.t += 25 * MS
        rig.arrival += 25 * MS
        rig.joint(velocity=[0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0])
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert not decision.release
    assert "moving: the arm moves (joint_3 at 0.300 rad/s" in decision.reason


def test_no_release_while_the_arm_settles_after_a_move_then_a_pull_releases() -> None:
    rig = Rig("torque").holding()
    for _ in range(12):
        rig.t += 25 * MS
        rig.arrival += 25 * MS
        rig.joint(velocity=[0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    rig.advance(200)  # stopped, still settling (500 ms)
    [settling] = rig.action("pull", onset_ms=rig_onset(rig))
    assert not settling.release and "is settling" in settling.reason
    rig.advance(500)
    [decision] = rig.action("pull", onset_ms=rig_onset(rig) + 1)
    assert decision.release, decision.reason


@pytest.mark.parametrize("label", ["no-action", "bump", "push"])
def test_torque_keeps_on_actions_that_are_not_receiving(label: str) -> None:
    rig = Rig("torque").holding()
    [decision] = rig.action(label, onset_ms=rig_onset(rig))
    assert not decision.release and "is not a receive action" in decision.reason
    assert rig.machine.state == "holding"


def test_an_early_keep_waits_for_the_full_window_which_may_release() -> None:
    rig = Rig("torque").holding()
    onset = rig_onset(rig)
    [early] = rig.action("bump", onset_ms=onset, complete=False)
    assert not early.release and rig.machine.state == "acting"
    rig.advance(800)
    [full] = rig.action("pull", onset_ms=onset, complete=True)
    assert full.release and "full window" in full.reason


def test_without_early_decisions_only_full_windows_count() -> None:
    rig = Rig("torque", early=False).holding()
    assert rig.action("pull", onset_ms=rig_onset(rig), complete=False) == []
    assert rig.machine.state == "holding"


def test_an_act_with_a_final_keep_is_not_decided_again() -> None:
    rig = Rig("torque").holding()
    onset = rig_onset(rig)
    rig.action("push", onset_ms=onset)
    assert rig.action("pull", onset_ms=onset) == []


def test_an_onset_before_the_handover_began_is_refused() -> None:
    rig = Rig("torque").holding()
    [decision] = rig.action("pull", onset_ms=-5_000)
    assert not decision.release and "before this handover" in decision.reason


def test_fusion_needs_the_action_and_a_grasped_frame_within_the_slop() -> None:
    rig = Rig("fusion").holding()
    rig.frame(grasped=True, stamp=rig.t - 20 * MS)
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert decision.release and decision.grasped is True and decision.action == "pull"
    assert decision.evidence_stamps["fingertips"] == rig.t - 20 * MS
    assert "grasped (3 fingertips" in decision.reason


def test_fusion_waits_for_a_frame_that_comes_after_the_action() -> None:
    rig = Rig("fusion").holding()
    window_end = rig.t
    assert rig.action("hold", onset_ms=rig_onset(rig)) == []  # the detector lags
    rig.advance(25)
    [decision] = rig.frame(grasped=True, stamp=window_end + 10 * MS)
    assert decision.release


@pytest.mark.parametrize(
    ("label", "grasped", "release"),
    [
        ("pull", False, False),
        ("push", True, False),
        ("bump", False, False),
        ("pull-up", True, True),
    ],
)
def test_fusion_is_the_and_of_both(label: str, grasped: bool, release: bool) -> None:
    rig = Rig("fusion").holding()
    rig.frame(grasped=grasped, tips=3 if grasped else 2)
    [decision] = rig.action(label, onset_ms=rig_onset(rig))
    assert decision.release is release and decision.grasped is grasped


def test_fusion_keeps_when_no_frame_comes_within_the_slop() -> None:
    rig = Rig("fusion").holding()
    rig.frame(grasped=True, stamp=rig.t - 80 * MS)  # too old to pair
    assert rig.action("pull", onset_ms=rig_onset(rig)) == []
    rig.advance(400)  # the pairing wait (300 ms) passes on the robot's clock
    [decision] = [d for d in rig.decisions if d.trigger == "action"]
    assert not decision.release
    assert "missing: no fingertips frame within 50 ms of the trigger (newest -80 ms away)" in (
        decision.reason
    )


def test_stale_evidence_keeps() -> None:
    rig = Rig("torque").holding()
    [decision] = rig.action("pull", onset_ms=rig_onset(rig) - 400, stamp=rig.t - 400 * MS)
    assert not decision.release and "stale: action is 400 ms old (max 300)" in decision.reason


def test_evidence_stamped_ahead_of_the_robot_clock_keeps() -> None:
    rig = Rig("torque").holding()
    ahead = rig.t + 2_000 * MS  # a classifier on a host whose clock is 2 s ahead
    [decision] = rig.action("pull", onset_ms=rig_onset(rig) + 2_000, stamp=ahead)
    assert not decision.release and "ahead of the robot's clock" in decision.reason


def _frames_on_a_clock(rig: Rig, offset_ms: float, count: int = 12) -> None:
    """Grasped frames at 30 Hz, each arriving 30 ms after its exposure on the camera's clock."""
    for _ in range(count):
        rig.advance(33)
        rig.frame(grasped=True, stamp=rig.t + round((offset_ms - 30) * MS))


@pytest.mark.parametrize(("offset_ms", "side"), [(2000, "ahead of"), (-2000, "behind")])
def test_a_camera_clock_skewed_by_seconds_is_never_paired(offset_ms: float, side: str) -> None:
    rig = Rig("fusion").holding()
    _frames_on_a_clock(rig, offset_ms)
    assert rig.machine.camera_skew_ms() == pytest.approx(offset_ms - 30, abs=30)
    assert rig.machine.counts["skewed_frames"] >= 8
    # A frame stamped right beside the trigger, on the skewed clock's own terms, still
    # cannot pair: nothing from that camera is trusted while the skew lasts.
    rig.frame(grasped=True, stamp=rig.t)
    assert rig.action("pull", onset_ms=rig_onset(rig)) == []
    rig.advance(400)
    [decision] = [d for d in rig.decisions if d.trigger == "action"]
    assert not decision.release and rig.machine.state == "holding"
    assert f"ms {side} the robot's (max ±500 ms); its frames are not paired" in decision.reason


def test_frames_a_detector_latency_behind_are_no_skew_and_a_fixed_clock_pairs_again() -> None:
    rig = Rig("fusion").holding()
    _frames_on_a_clock(rig, 0)
    assert -80 < rig.machine.camera_skew_ms() < 0 and rig.machine.counts["skewed_frames"] == 0
    rig = Rig("fusion").holding()
    _frames_on_a_clock(rig, 2000)
    _frames_on_a_clock(rig, 0)  # the camera host's clock was corrected (NTP stepped it)
    rig.frame(grasped=True, stamp=rig.t)
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert decision.release, decision.reason


@pytest.mark.parametrize("service", ["torque_classifier", "fingertip_detector", "gripper"])
def test_a_service_that_is_not_alive_blocks_a_release(service: str) -> None:
    rig = Rig("fusion").holding()
    rig.machine.liveliness(service, False)
    rig.frame(grasped=True)
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert not decision.release and f"not alive: {service}" in decision.reason


def test_a_gripper_that_went_quiet_blocks_a_release() -> None:
    rig = Rig("torque").holding()
    state = rig.machine.gripper_state
    rig.machine.gripper_state = None  # advance() keeps the gripper talking; silence it
    rig.advance(600)
    rig.machine.gripper_state = state
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert not decision.release and "stale: no gripper state for" in decision.reason


def test_joint_states_that_stopped_block_a_release() -> None:
    rig = Rig("torque").holding()
    rig.arrival += 800 * MS  # nothing from the arm for 0.8 s
    rig.gripper("pinch", True)
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert not decision.release and "stale: no joint state for 800 ms" in decision.reason


def test_without_any_joint_state_nothing_is_released() -> None:
    rig = Rig("torque")
    rig.gripper("pinch", True)
    [decision] = rig.action("pull", onset_ms=-100)
    assert not decision.release and "missing: no joint states" in decision.reason


def test_contradictory_inputs_keep() -> None:
    rig = Rig("fusion").holding()
    rig.frame(grasped=True)
    probs = {x: 0.0 for x in vocabulary.ACTION_LABELS} | {"push": 0.9, "pull": 0.1}
    [decision] = rig.action("pull", onset_ms=rig_onset(rig), probs=probs)
    assert not decision.release and "contradictory: action says pull" in decision.reason
    rig = Rig("fusion").holding()
    rig.frame(grasped=True, tips=2)
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert not decision.release and "contradictory: fingertips say grasped with 2" in (
        decision.reason
    )


def test_a_malformed_input_is_explained_once_per_handover() -> None:
    rig = Rig("fusion").holding()
    [decision] = rig.machine.malformed("action", "shape: effort is 6 × 40", rig.arrival)
    assert not decision.release and "a malformed action was refused" in decision.reason
    assert rig.machine.malformed("action", "again", rig.arrival) == []
    assert rig.machine.state == "holding"


def test_vision_releases_on_consecutive_grasped_frames_only() -> None:
    rig = Rig("vision").holding()
    for grasped in (True, True, False, True, True):
        rig.advance(33)
        assert rig.frame(grasped=grasped) == []
    rig.advance(33)
    [decision] = rig.frame(grasped=True)
    assert decision.release and decision.trigger == "vision" and "3 frames" in decision.reason
    assert decision.action is None and decision.latency_ms == pytest.approx(
        50, abs=1
    )  # 3 frames, 25 ms apart


def test_a_frame_seen_again_counts_once_in_the_run_of_grasped_frames() -> None:
    # A detection on the last one's stamp is taken (PROTOCOL.md refuses only stamps that
    # go back), but it is that frame seen again: three messages of two frames are no run.
    rig = Rig("vision").holding()
    rig.advance(33)
    assert rig.frame(grasped=True) == []
    assert rig.frame(grasped=True) == []  # the same frame's stamp
    rig.advance(33)
    assert rig.frame(grasped=True) == []
    assert rig.frame(grasped=True) == []
    rig.advance(33)
    [decision] = rig.frame(grasped=True)
    assert decision.release and "3 frames" in decision.reason


def test_frames_waiting_for_a_trigger_are_kept_where_the_cycle_collector_never_walks() -> None:
    rig = Rig().holding()
    for _ in range(rig.machine.config.queue_size + 10):
        rig.advance(33)
        rig.frame(grasped=True, tips=5)
    waiting = rig.machine.sync.pending(Stream.FRAME)
    assert len(waiting) == rig.machine.config.queue_size
    kept = [frame for _, frame in waiting] + [rig.machine.last_frame]
    assert not any(gc.is_tracked(frame) for frame in kept)
    assert {(frame.grasped, frame.tips) for frame in kept} == {(True, 5)}
    # … and a frame so kept still pairs and says what it saw.
    [decision] = rig.action("pull", onset_ms=(rig.t - T0) / MS - 300)
    assert decision.release and "grasped (5 fingertips" in decision.reason


def test_a_release_the_gripper_never_carried_out_times_out() -> None:
    rig = Rig("torque").holding()
    rig.action("pull", onset_ms=rig_onset(rig))
    rig.advance(3_100)  # the gripper kept reporting the grasp
    assert rig.machine.state == "holding" and rig.machine.counts["unexecuted_release"] == 1


def test_losing_the_object_ends_the_handover() -> None:
    rig = Rig("torque").holding()
    rig.gripper("pinch", holding=False)  # dropped, or taken by force
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert not decision.release and "not holding the object" in decision.reason


def test_each_policy_depends_on_its_own_services() -> None:
    assert required_services("torque") == {"robot_bridge", "gripper", "torque_classifier"}
    assert required_services("vision") == {"robot_bridge", "gripper", "fingertip_detector"}
    assert required_services("force") == {"robot_bridge", "gripper"}
    assert "torque_classifier" not in required_services("force+vision")
    with pytest.raises(ValueError):
        FusionConfig(policy="magic")
    with pytest.raises(ValueError):
        ReleaseMachine(FusionConfig(policy="force"))


def test_the_topics_a_decision_waits_on_are_its_triggers_and_its_pairs() -> None:
    decisive = {policy: row.decisive_topics for policy, row in POLICY_TABLE.items()}
    assert decisive == {
        "torque": {"action"},
        "vision": {"fingertips"},
        "fusion": {"action", "fingertips"},
        "force": {"joint_states"},
        "force+vision": {"joint_states", "fingertips"},
    }


def test_an_early_keep_whose_full_window_never_comes_returns_to_holding() -> None:
    rig = Rig("torque").holding()
    rig.action("bump", onset_ms=rig_onset(rig), complete=False)
    assert rig.machine.state == "acting"
    rig.advance(1_400)  # the stream broke off: no full window
    assert rig.machine.state == "holding"


def test_the_joint_state_that_closed_the_window_may_come_after_the_action() -> None:
    rig = Rig("torque").holding()
    window_end = rig.t + 25 * MS  # that joint state is still on its way
    [decision] = rig.action("pull", onset_ms=rig_onset(rig), stamp=window_end)
    assert decision.release and decision.stamp_ns == window_end
    assert decision.evidence_stamps["joint_states"] == window_end and decision.ages_ms == {
        "action": 0.0
    }


def test_two_decisions_on_one_joint_state_are_stamped_apart_so_neither_is_refused() -> None:
    rig = Rig("torque").holding()
    onset = rig_onset(rig)
    [bump] = rig.action("bump", onset)
    [pull] = rig.action("pull", onset + 150, complete=False)  # the same joint state
    assert not bump.release and pull.release
    assert pull.stamp_ns == bump.stamp_ns + 1 and bump.stamp_ns == rig.t
    later = Rig("torque").holding()
    [first] = later.action("bump", rig_onset(later))
    later.t -= 5_000 * MS  # a robot clock that restarted (as the service tells the machine)
    later.machine.now_ns = None
    later.advance(100)
    [second] = later.action("bump", rig_onset(later))
    assert second.stamp_ns == later.t < first.stamp_ns  # its own stamps are kept
