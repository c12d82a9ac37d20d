"""The release state machine, path by path, fail-safes included (pure, no Zenoh)."""

import gc
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from common import gen3, schemas, vocabulary
from services.fusion.__main__ import parse
from services.fusion.force import ForceConfig, ForceMonitor
from services.fusion.machine import FusionConfig, ReleaseMachine, Stream, required_services
from services.fusion.policies import POLICY_TABLE

T0 = 1_800_000_000_000_000_000
MS = 1_000_000
ALL = ("robot_bridge", "gripper", "torque_classifier", "fingertip_detector")
ROOT = Path(__file__).resolve().parent.parent


class Rig:
    """A machine with its inputs: the robot's clock and arrivals advance together."""

    def __init__(self, policy: str = "fusion", **config: object) -> None:
        force = None
        if policy in ("force", "force+vision"):
            force = ForceMonitor.for_gen3(ForceConfig())
        self.machine = ReleaseMachine(FusionConfig(policy=policy, **config), force)  # type: ignore[arg-type]
        self.t = T0  # robot clock
        self.arrival = 5_000 * MS  # the caller's monotonic clock
        self.seq = 0
        self.decisions: list = []
        for service in ALL:
            self.machine.liveliness(service, True)

    def _head(self, stamp: int | None = None) -> dict:
        self.seq += 1
        return {"stamp_ns": self.t if stamp is None else stamp, "seq": self.seq, "robot": "gen3"}

    def joint(
        self,
        effort: list[float] | None = None,
        position: list[float] | None = None,
        velocity: list[float] | None = None,
    ):
        message = schemas.JointState(
            **self._head(),
            name=list(schemas.JOINT_NAMES),
            position=list(position or gen3.Q_HANDOVER),
            velocity=list(velocity or [0.0] * 7),
            effort=list(effort or [0.0] * 7),
        )
        self.decisions += self.machine.joint_state(message, self.arrival)

    def gripper(self, grasp: str = "pinch", holding: bool = True) -> None:
        state = schemas.GripperState(**self._head(), joints=[0.0] * 7, grasp=grasp, holding=holding)
        self.decisions += self.machine.gripper(state, self.arrival)

    def advance(
        self, ms: float, effort: list[float] | None = None, wrench: list[float] | None = None
    ) -> None:
        """Time passes: joint states at 40 Hz and gripper states at 50 Hz keep coming (and
        a wrist sensor's force at the object, base axes, with each joint state if given)."""
        steps = max(1, round(ms / 25))
        for _ in range(steps):
            self.t += 25 * MS
            self.arrival += 25 * MS
            self.joint(effort)
            if wrench is not None:
                message = schemas.Wrench(
                    **self._head(), force=wrench, torque=[0.0] * 3, source="ft_sensor"
                )
                self.decisions += self.machine.wrench(message, self.arrival)
            if self.machine.gripper_state is not None:
                last = self.machine.gripper_state
                self.gripper(last.grasp, last.holding)

    def action(self, label: str, onset_ms: float, complete: bool = True, stamp=None, probs=None):
        probs = probs or {x: (0.95 if x == label else 0.01) for x in vocabulary.ACTION_LABELS}
        total = sum(probs.values())
        probs = {k: v / total for k, v in probs.items()}
        end = self.t if stamp is None else stamp
        message = schemas.ActionEstimate(
            **self._head(end),
            onset_ns=T0 + round(onset_ms * MS),
            window_end_ns=end,
            label=label,
            probs=probs,
            complete=complete,
            model="fcn",
            latency_ms=1.0,
        )
        out = self.machine.action(message, self.arrival)
        self.decisions += out
        return out

    def frame(self, grasped: bool, tips: int = 3, stamp: int | None = None):
        boxes = [[10.0, 10.0, 20.0, 20.0, 0.9, float(i == 0)] for i in range(tips)]
        frame_stamp = self.t if stamp is None else stamp
        message = schemas.FingertipDetections(
            **self._head(frame_stamp),
            frame_stamp_ns=frame_stamp,
            boxes=boxes,
            points=[[0.0, 0.0, 0.3]] * tips,
            grasped=grasped,
            model="ssd",
        )
        out = self.machine.fingertips(message, self.arrival)
        self.decisions += out
        return out

    def holding(self, effort: list[float] | None = None) -> "Rig":
        self.advance(100, effort)
        self.gripper("pinch", True)
        self.advance(600, effort)  # the force baseline fills
        assert self.machine.state == "holding"
        return self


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


def rig_onset(rig: Rig) -> float:
    return (rig.t - T0) / MS - 200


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


def _pull(rig: Rig, force_x: float, ms: float, direction=(1.0, 0.0, 0.0)) -> None:
    kinematics = gen3.Gen3Kinematics(grasp="pinch")
    q = np.asarray(gen3.Q_HANDOVER)
    tau_rest = kinematics.gravity(q)
    force = force_x * np.asarray(direction) / np.linalg.norm(direction)
    tau = tau_rest - kinematics.linear_jacobian(q).T @ force
    rig.advance(ms, effort=list(tau))


@pytest.fixture(scope="module")
def rest_torques() -> list[float]:
    return list(gen3.Gen3Kinematics(grasp="pinch").gravity(np.asarray(gen3.Q_HANDOVER)))


def test_force_releases_after_the_minimum_time_toward_the_receiver(rest_torques) -> None:
    rig = Rig("force")
    rig.advance(100, effort=rest_torques)
    rig.gripper("pinch", True)
    rig.advance(700, effort=rest_torques)
    _pull(rig, 6.0, 150)
    assert rig.decisions == []  # above threshold, not yet for 200 ms
    _pull(rig, 6.0, 100)
    [decision] = rig.decisions
    assert decision.release and decision.trigger == "force"
    assert decision.force_n is not None and math.isclose(decision.force_n[0], 6.0, abs_tol=0.05)
    assert "force toward the receiver 6.0 N" in decision.reason


@pytest.mark.parametrize(
    ("direction", "ms"), [((-1.0, 0.0, -0.5), 800), ((1.0, 0.0, 0.0), 125), ((0.0, 1.0, 0), 800)]
)
def test_force_keeps_on_pushes_short_bumps_and_sideways(rest_torques, direction, ms) -> None:
    rig = Rig("force")
    rig.advance(100, effort=rest_torques)
    rig.gripper("pinch", True)
    rig.advance(700, effort=rest_torques)
    _pull(rig, 20.0, ms, direction)
    rig.advance(400, effort=rest_torques)
    assert rig.decisions == []


def test_force_and_vision_needs_the_grasp_too(rest_torques) -> None:
    rig = Rig("force+vision")
    rig.advance(100, effort=rest_torques)
    rig.gripper("pinch", True)
    rig.advance(700, effort=rest_torques)
    rig.frame(grasped=False, tips=1)
    _pull(rig, 8.0, 200)
    rig.frame(grasped=False, tips=1)
    _pull(rig, 8.0, 400)
    [decision] = [d for d in rig.decisions if d.trigger == "force"]
    assert not decision.release and decision.grasped is False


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


def test_a_burst_after_a_stalled_link_is_late_however_fresh_it_looks() -> None:
    rig = Rig("torque").holding()
    # The link stalls for 2 s, then the arm's joint states of those 2 s arrive at once:
    # each one fresh on the robot's clock, every one of them seconds late.
    stalled_at = rig.arrival
    rig.arrival += 2_000 * MS
    for _ in range(40):
        rig.t += 25 * MS
        rig.joint()
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert not decision.release
    assert "late: the robot's clock is" in decision.reason and "behind its usual" in decision.reason
    # Once the live samples come again, on time, releases are possible again.
    rig.arrival = stalled_at + 2_000 * MS
    rig.t = T0 + (rig.arrival - 5_000 * MS) + 700 * MS  # the robot's clock, live
    for _ in range(8):
        rig.advance(25)
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert decision.release, decision.reason


def test_a_robot_clock_falling_behind_slowly_is_not_late() -> None:
    rig = Rig("torque").holding()
    for _ in range(200):  # 5 s of a simulated world at 0.8 × real time
        rig.t += 20 * MS
        rig.arrival += 25 * MS
        rig.joint()
        rig.gripper("pinch", True)
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert decision.release, decision.reason


def test_a_starved_simulated_world_far_below_real_time_is_not_late() -> None:
    # The whole pipeline on 2 cores: the world gets 0.3 × real time, its samples come
    # unevenly (gaps up to the stall limit), and its clock ends 3.5 s behind ours.
    rig = Rig("torque").holding()
    for step in range(200):
        gap = 100 if step % 10 == 0 else 25
        rig.t += round(0.3 * gap * MS)
        rig.arrival += gap * MS
        rig.joint()
        rig.gripper("pinch", True)
    assert rig.arrival - rig.t - (5_000 * MS - T0) > 3_000 * MS
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert decision.release, decision.reason


def test_a_backlog_growing_on_a_real_time_arm_is_late() -> None:
    # A real arm's clock keeps real time (compose.hardware.yaml: --clock-drift 0.001), so a
    # delivery that grows while samples keep coming is a queue on the link: 0.2 s/s here.
    rig = Rig("torque", clock_drift=0.001).holding()
    for _ in range(120):
        rig.t += 20 * MS
        rig.arrival += 25 * MS
        rig.joint()
        rig.gripper("pinch", True)
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert not decision.release and "late: the robot's clock is" in decision.reason


def test_on_the_real_arm_a_fusion_that_falls_slowly_behind_its_input_is_late() -> None:
    # An overloaded fusion (200 robots on 2 cores, bench_scale, 2026-12-17) fell behind its
    # queue by about 36 ms a second and released on evidence 1.6 s old under 0.05 of drift.
    hardware = parse(_compose_command(ROOT / "compose.hardware.yaml", "fusion")[1:])[2]
    rig = Rig("torque", clock_drift=hardware.clock_drift).holding()
    for _ in range(400):
        rig.t += 25 * MS
        rig.arrival += round(25.9 * MS)
        rig.joint()
        rig.gripper("pinch", True)
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert not decision.release and "late: the robot's clock is" in decision.reason


def test_a_link_that_dropped_what_it_could_not_carry_is_not_late_after_the_gap() -> None:
    # A cut that loses the samples instead of holding them (Zenoh's behaviour): after the
    # gap, what comes is live, stamped as it arrives.
    rig = Rig("torque").holding()
    rig.t += 2_000 * MS
    rig.arrival += 2_000 * MS
    rig.advance(200)
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert decision.release, decision.reason


def test_the_clock_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="clock_drift"):
        FusionConfig(clock_drift=1.5)
    with pytest.raises(ValueError, match="stall_gap_ms"):
        FusionConfig(stall_gap_ms=-1)


def _compose_command(path: Path, service: str) -> list[str]:
    """A service's ``command:`` in a compose file (a flow sequence of quoted strings)."""
    text = path.read_text()
    block = re.search(rf"^  {service}:\n((?:    .*\n|\n)*)", text, re.M)
    assert block, f"no {service} in {path}"
    command = re.search(r"^    command: (\[.*\])$", block.group(1), re.M)
    assert command, f"no command for {service} in {path}"
    return [re.sub(r"\$\{\w+:-([^}]*)\}", r"\1", part) for part in json.loads(command.group(1))]


def test_on_the_real_arm_fusion_runs_with_a_strict_clock_and_in_the_lab_with_a_lenient_one() -> (
    None
):
    hardware = _compose_command(ROOT / "compose.hardware.yaml", "fusion")
    simulated = _compose_command(ROOT / "compose.yaml", "fusion")
    assert hardware[0] == simulated[0] == "fusion"
    assert parse(hardware[1:])[2].clock_drift == 0.001
    assert parse(simulated[1:])[2].clock_drift == 1.0


def _pushed_torques(force: tuple[float, float, float]) -> list[float]:
    """The joint torques at rest (zero) with ``force`` at the object: τ = −Jᵀ F (LAB.md §1)."""
    jacobian = gen3.Gen3Kinematics(grasp="pinch").linear_jacobian(np.asarray(gen3.Q_HANDOVER))
    return list(-jacobian.T @ np.asarray(force))


@pytest.mark.parametrize("policy", ["fusion", "torque"])
def test_a_pull_estimate_while_the_receiver_pushes_or_has_let_go_is_kept_and_says_why(
    policy,
) -> None:
    rig = Rig(policy).holding()
    rig.advance(300, effort=_pushed_torques((-8.0, 0.0, -2.0)))  # a push, held
    rig.frame(True)
    [decision] = [d for d in rig.action("pull-up", onset_ms=rig_onset(rig)) if d.action]
    assert not decision.release and rig.machine.state == "holding"
    assert "pushed: the force at the object" in decision.reason and "goes back" in decision.reason
    rig.advance(300)  # the push let go: a pull read in its let-go is not borne out
    rig.frame(True)
    [decision] = [d for d in rig.action("pull", onset_ms=rig_onset(rig)) if d.action]
    assert not decision.release and "not pulled: the force at the object" in decision.reason
    rig.advance(300, effort=_pushed_torques((6.0, 0.0, 1.0)))  # then a pull
    rig.frame(True)
    [decision] = [d for d in rig.action("pull", onset_ms=rig_onset(rig)) if d.action]
    assert decision.release


@pytest.mark.parametrize("label", ["hold", "pull", "pull-up"])
def test_a_client_that_plays_the_arm_with_constant_torques_is_not_refused_for_them(label) -> None:
    """PROTOCOL.md asks a client for the measured torques, not that they change: constant
    torques bear nothing out, and the borne-out checks must not stand in the way."""
    constant = [1.5, -2.0, 0.3, 4.0, 0.1, 0.2, 0.0]
    rig = Rig("fusion").holding(constant)
    rig.advance(600, effort=constant)
    rig.frame(True)
    [decision] = [d for d in rig.action(label, onset_ms=rig_onset(rig)) if d.action]
    assert decision.release, decision.reason


def test_a_hold_estimate_without_a_hold_carried_is_kept_and_says_why() -> None:
    rig = Rig("fusion").holding()
    rig.advance(300, effort=_pushed_torques((0.05, 0.0, 0.1)))  # a touch, nothing carried
    rig.frame(True)
    # A hold is weighed over 250 ms of it: these estimates come 300 ms after their onsets.
    [decision] = [d for d in rig.action("hold", onset_ms=rig_onset(rig) - 100) if d.action]
    assert not decision.release and "not held: the force at the object" in decision.reason
    rig.advance(300, effort=_pushed_torques((0.2, 0.3, 1.2)))  # a hold carrying the bottle
    rig.frame(True)
    [decision] = [d for d in rig.action("hold", onset_ms=rig_onset(rig) - 100) if d.action]
    assert decision.release, decision.reason


def test_a_full_window_read_as_no_action_whose_force_is_a_holds_is_released_as_a_hold() -> None:
    rig = Rig("fusion").holding()
    carried = _pushed_torques((0.2, 0.3, 1.2))  # a hold carrying the bottle
    rig.advance(300, effort=carried)
    rig.frame(True)
    onset = rig_onset(rig) - 100
    assert not any(d.release for d in rig.action("no-action", onset, complete=False))
    rig.advance(25, effort=carried)
    rig.frame(True)
    [decision] = [d for d in rig.action("no-action", onset) if d.action]
    assert decision.release, decision.reason
    assert decision.action == "hold"  # what it released on; the reason keeps the estimate
    assert "action no-action (p=0.95, full window, fcn) read as a hold by the force: the " in (
        decision.reason
    )
    assert "+1.20) N since the onset" in decision.reason
    off = Rig("fusion", hold_by_force=False).holding()
    off.advance(300, effort=_pushed_torques((0.2, 0.3, 1.2)))
    off.frame(True)
    [kept] = [d for d in off.action("no-action", rig_onset(off) - 100) if d.action]
    assert not kept.release and "is not a receive action" in kept.reason


@pytest.mark.parametrize(
    ("force", "label", "holds"),
    [((7.5, -2.0, -0.8), "pull", True), ((4.0, 0.3, 5.0), "pull-up", False)],
    ids=["pull", "pull-up, no hold by force"],  # a force that rises passes as a hold first
)
def test_a_full_window_read_as_no_action_whose_force_pulls_is_released_as_that_pull(
    force, label, holds
) -> None:
    """A pull that begins while a bump still rings can read as no-action (p = 0.98); its
    force since the onset pulls by several newtons, where no keep run's no-action window
    pulled by more than 0.37 N."""
    rig = Rig("fusion", hold_by_force=holds).holding()
    rig.advance(300, effort=_pushed_torques(force))
    rig.frame(True)
    onset = rig_onset(rig) - 100
    assert not any(d.release for d in rig.action("no-action", onset, complete=False))
    rig.advance(25, effort=_pushed_torques(force))
    rig.frame(True)
    [decision] = [d for d in rig.action("no-action", onset) if d.action]
    assert decision.release, decision.reason
    assert decision.action == label
    assert f"action no-action (p=0.95, full window, fcn) read as a {label} by the force: " in (
        decision.reason
    )
    off = Rig("fusion", hold_by_force=holds, pull_by_force_n=0.0).holding()
    off.advance(300, effort=_pushed_torques(force))
    off.frame(True)
    [kept] = [d for d in off.action("no-action", rig_onset(off) - 100) if d.action]
    assert not kept.release and "is not a receive action" in kept.reason


@pytest.mark.parametrize(
    "force",
    [(2.5, 0.0, -0.5), (3.5, 6.5, -0.5), (3.5, 0.0, -3.5)],
    ids=["under 3 N", "more than 60° off toward", "more than 30° down"],
)
def test_a_no_action_window_that_pulls_too_little_or_astray_is_kept(force) -> None:
    """Each goes down by more than a hold may (0.3 N): no hold either."""
    rig = Rig("fusion").holding()
    rig.advance(300, effort=_pushed_torques(force))
    rig.frame(True)
    [decision] = [d for d in rig.action("no-action", rig_onset(rig) - 100) if d.action]
    assert not decision.release
    assert "read as a pull" not in decision.reason


@pytest.mark.parametrize(
    "force",
    [(0.05, 0.0, 0.1), (-1.3, 0.0, 0.1), (-0.15, 0.07, -1.8), (0.0, 0.0, -5.0)],
    ids=["nothing carried", "pressed back", "pressed down", "pushed down"],
)
def test_a_no_action_window_without_a_holds_force_is_kept(force) -> None:
    rig = Rig("fusion").holding()
    rig.advance(300, effort=_pushed_torques(force))
    rig.frame(True)
    [decision] = [d for d in rig.action("no-action", rig_onset(rig) - 100) if d.action]
    assert not decision.release and "is not a receive action" in decision.reason


def test_a_client_that_plays_the_arm_with_constant_torques_gets_no_hold_from_no_action() -> None:
    constant = [1.5, -2.0, 0.3, 4.0, 0.1, 0.2, 0.0]
    rig = Rig("fusion").holding(constant)
    rig.advance(600, effort=constant)
    rig.frame(True)
    [decision] = [d for d in rig.action("no-action", onset_ms=rig_onset(rig)) if d.action]
    assert not decision.release, decision.reason


def test_an_early_hold_estimate_waits_for_a_full_span_of_the_hold_and_says_so() -> None:
    rig = Rig("fusion").holding()
    rig.advance(200, effort=_pushed_torques((0.2, 0.3, 1.2)))
    rig.frame(True)
    [decision] = [d for d in rig.action("hold", onset_ms=rig_onset(rig)) if d.action]
    assert not decision.release and "not held yet: a hold is weighed over 250 ms" in decision.reason


@pytest.mark.parametrize("lets_go", [True, False], ids=["touch let go", "hold carried"])
def test_a_hold_is_released_on_its_full_window_and_a_touch_let_go_by_then_is_kept(
    lets_go: bool,
) -> None:
    carried = _pushed_torques((0.2, 0.3, 1.2))
    rig = Rig("fusion").holding()
    onset = (rig.t - T0) / MS
    rig.advance(400, effort=carried)  # borne out over 250 ms already
    rig.frame(True)
    assert rig.action("hold", onset_ms=onset, complete=False) == []
    assert rig.machine.counts["early_holds_waited"] == 1
    assert rig.machine.state == "holding"
    rig.advance(600, effort=None if lets_go else carried)
    rig.frame(True)
    [full] = [d for d in rig.action("hold", onset_ms=onset) if d.action]
    assert full.release != lets_go, full.reason
    assert "full window" in full.reason
    if lets_go:
        assert "not held: the force at the object" in full.reason


def test_with_early_holds_an_early_hold_estimate_borne_out_releases() -> None:
    rig = Rig("fusion", early_holds=True).holding()
    onset = (rig.t - T0) / MS
    rig.advance(400, effort=_pushed_torques((0.2, 0.3, 1.2)))
    rig.frame(True)
    [early] = [d for d in rig.action("hold", onset_ms=onset, complete=False) if d.action]
    assert early.release and "early" in early.reason, early.reason


def test_with_a_wrist_sensor_a_hold_is_weighed_on_the_force_it_measures_not_the_torques() -> None:
    rig = Rig("fusion", push_guard_source="wrench").holding()
    rig.advance(400, wrench=[0.0, 0.0, 0.0])  # untouched: the baseline fills
    carried = _pushed_torques((0.2, 0.3, 1.2))  # torques that would bear a hold out
    rig.advance(300, effort=carried, wrench=[0.05, 0.0, 0.1])  # the sensor: a touch
    rig.frame(True)
    [decision] = [d for d in rig.action("hold", onset_ms=rig_onset(rig) - 100) if d.action]
    assert not decision.release and "not held: the force at the object" in decision.reason
    rig.advance(300, wrench=[0.2, 0.3, 1.2])  # the sensor: the bottle carried
    rig.frame(True)
    [decision] = [d for d in rig.action("hold", onset_ms=rig_onset(rig) - 100) if d.action]
    assert decision.release, decision.reason


def test_with_a_wrist_sensor_that_sends_nothing_no_estimate_releases() -> None:
    rig = Rig("torque", push_guard_source="wrench").holding()
    rig.advance(300, effort=_pushed_torques((5.0, 0.0, 1.0)))
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert not decision.release and "missing: no force at the object from the wrist" in (
        decision.reason
    )


def test_the_push_guard_can_be_turned_off_and_never_guards_the_force_or_vision_policies() -> None:
    rig = Rig("torque", push_guard_n=0.0).holding()
    rig.advance(300, effort=_pushed_torques((-8.0, 0.0, -2.0)))
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert decision.release
    for policy in ("vision", "force", "force+vision"):
        assert Rig(policy).machine.push_guard is None
