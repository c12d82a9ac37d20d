"""The release machine on the force at the object: the force policy, the push guard's
refusals and what it bears out, no-action windows read by their force (pure, no Zenoh)."""

import math

import numpy as np
import pytest

from common import gen3
from tests.fusion_rig import MS, T0, Rig, pull_at_the_object, pushed_torques, rig_onset


@pytest.fixture(scope="module")
def rest_torques() -> list[float]:
    return list(gen3.Gen3Kinematics(grasp="pinch").gravity(np.asarray(gen3.Q_HANDOVER)))


def test_force_releases_after_the_minimum_time_toward_the_receiver(rest_torques) -> None:
    rig = Rig("force")
    rig.advance(100, effort=rest_torques)
    rig.gripper("pinch", True)
    rig.advance(700, effort=rest_torques)
    pull_at_the_object(rig, 6.0, 150)
    assert rig.decisions == []  # above threshold, not yet for 200 ms
    pull_at_the_object(rig, 6.0, 100)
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
    pull_at_the_object(rig, 20.0, ms, direction)
    rig.advance(400, effort=rest_torques)
    assert rig.decisions == []


def test_force_and_vision_needs_the_grasp_too(rest_torques) -> None:
    rig = Rig("force+vision")
    rig.advance(100, effort=rest_torques)
    rig.gripper("pinch", True)
    rig.advance(700, effort=rest_torques)
    rig.frame(grasped=False, tips=1)
    pull_at_the_object(rig, 8.0, 200)
    rig.frame(grasped=False, tips=1)
    pull_at_the_object(rig, 8.0, 400)
    [decision] = [d for d in rig.decisions if d.trigger == "force"]
    assert not decision.release and decision.grasped is False


@pytest.mark.parametrize("policy", ["fusion", "torque"])
def test_a_pull_estimate_while_the_receiver_pushes_or_has_let_go_is_kept_and_says_why(
    policy,
) -> None:
    rig = Rig(policy).holding()
    rig.advance(300, effort=pushed_torques((-8.0, 0.0, -2.0)))  # a push, held
    rig.frame(True)
    [decision] = [d for d in rig.action("pull-up", onset_ms=rig_onset(rig)) if d.action]
    assert not decision.release and rig.machine.state == "holding"
    assert "pushed: the force at the object" in decision.reason and "goes back" in decision.reason
    rig.advance(300)  # the push let go: a pull read in its let-go is not borne out
    rig.frame(True)
    [decision] = [d for d in rig.action("pull", onset_ms=rig_onset(rig)) if d.action]
    assert not decision.release and "not pulled: the force at the object" in decision.reason
    rig.advance(300, effort=pushed_torques((6.0, 0.0, 1.0)))  # then a pull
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
    rig.advance(300, effort=pushed_torques((0.05, 0.0, 0.1)))  # a touch, nothing carried
    rig.frame(True)
    # A hold is weighed over 250 ms of it: these estimates come 300 ms after their onsets.
    [decision] = [d for d in rig.action("hold", onset_ms=rig_onset(rig) - 100) if d.action]
    assert not decision.release and "not held: the force at the object" in decision.reason
    rig.advance(300, effort=pushed_torques((0.2, 0.3, 1.2)))  # a hold carrying the bottle
    rig.frame(True)
    [decision] = [d for d in rig.action("hold", onset_ms=rig_onset(rig) - 100) if d.action]
    assert decision.release, decision.reason


def test_a_full_window_read_as_no_action_whose_force_is_a_holds_is_released_as_a_hold() -> None:
    rig = Rig("fusion").holding()
    carried = pushed_torques((0.2, 0.3, 1.2))  # a hold carrying the bottle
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
    off.advance(300, effort=pushed_torques((0.2, 0.3, 1.2)))
    off.frame(True)
    [kept] = [d for d in off.action("no-action", rig_onset(off) - 100) if d.action]
    assert not kept.release and "is not a receive action" in kept.reason


def test_a_no_action_window_cut_inside_a_held_push_is_not_read_as_a_hold_by_its_force() -> None:
    """Sealed round 25's false release: a push held 3–6 s, its drift cut as a new window 3 s
    in; the window read as no-action, and its force since that onset, once the push was let
    go, was small and level enough for a hold (0.60 N)."""
    rig = Rig("fusion").holding()
    pushing = pushed_torques((-8.0, 0.0, -2.0))
    rig.advance(1000, effort=pushing)  # a push, held
    onset = (rig.t - T0) / MS - 100  # a new window, cut inside it
    rig.advance(300, effort=pushing)
    rig.advance(600, effort=pushed_torques((0.2, -0.4, 0.4)))  # let go, a little force left
    rig.frame(True)
    [decision] = [d for d in rig.action("no-action", onset) if d.action]
    assert not decision.release and rig.machine.state == "holding"
    assert "is not a receive action; not read as a hold by the force: the receiver pushed " in (
        decision.reason
    )
    assert "ms after its onset" in decision.reason
    # The same force from an onset with no push near it is a hold's.
    rig = Rig("fusion").holding()
    rig.advance(300, effort=pushed_torques((0.2, -0.4, 0.4)))
    rig.frame(True)
    [decision] = [d for d in rig.action("no-action", rig_onset(rig) - 100) if d.action]
    assert decision.release and decision.action == "hold", decision.reason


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
    rig.advance(300, effort=pushed_torques(force))
    rig.frame(True)
    onset = rig_onset(rig) - 100
    assert not any(d.release for d in rig.action("no-action", onset, complete=False))
    rig.advance(25, effort=pushed_torques(force))
    rig.frame(True)
    [decision] = [d for d in rig.action("no-action", onset) if d.action]
    assert decision.release, decision.reason
    assert decision.action == label
    assert f"action no-action (p=0.95, full window, fcn) read as a {label} by the force: " in (
        decision.reason
    )
    off = Rig("fusion", hold_by_force=holds, pull_by_force_n=0.0).holding()
    off.advance(300, effort=pushed_torques(force))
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
    rig.advance(300, effort=pushed_torques(force))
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
    rig.advance(300, effort=pushed_torques(force))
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
    rig.advance(200, effort=pushed_torques((0.2, 0.3, 1.2)))
    rig.frame(True)
    [decision] = [d for d in rig.action("hold", onset_ms=rig_onset(rig)) if d.action]
    assert not decision.release and "not held yet: a hold is weighed over 250 ms" in decision.reason


@pytest.mark.parametrize("lets_go", [True, False], ids=["touch let go", "hold carried"])
def test_a_hold_is_released_on_its_full_window_and_a_touch_let_go_by_then_is_kept(
    lets_go: bool,
) -> None:
    carried = pushed_torques((0.2, 0.3, 1.2))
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
    rig.advance(400, effort=pushed_torques((0.2, 0.3, 1.2)))
    rig.frame(True)
    [early] = [d for d in rig.action("hold", onset_ms=onset, complete=False) if d.action]
    assert early.release and "early" in early.reason, early.reason


def test_with_a_wrist_sensor_a_hold_is_weighed_on_the_force_it_measures_not_the_torques() -> None:
    rig = Rig("fusion", push_guard_source="wrench").holding()
    rig.advance(400, wrench=[0.0, 0.0, 0.0])  # untouched: the baseline fills
    carried = pushed_torques((0.2, 0.3, 1.2))  # torques that would bear a hold out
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
    rig.advance(300, effort=pushed_torques((5.0, 0.0, 1.0)))
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert not decision.release and "missing: no force at the object from the wrist" in (
        decision.reason
    )


def test_the_push_guard_can_be_turned_off_and_never_guards_the_force_or_vision_policies() -> None:
    rig = Rig("torque", push_guard_n=0.0).holding()
    rig.advance(300, effort=pushed_torques((-8.0, 0.0, -2.0)))
    [decision] = rig.action("pull", onset_ms=rig_onset(rig))
    assert decision.release
    for policy in ("vision", "force", "force+vision"):
        assert Rig(policy).machine.push_guard is None


def _bump_then(rig: Rig, strong_ms: float, after: tuple[float, float, float], frames: bool):
    """A strong force for ``strong_ms`` (a bump, or longer), then ``after`` from 600 ms after
    the onset on (or from the strong force's end), with a grasped frame every 25 ms if
    ``frames``; the bump's full window, read as a bump, 1 s after its onset; 2 s in all.
    Returns the decisions made after that window's."""
    onset = (rig.t - T0) / MS
    strong, carried = pushed_torques((-8.0, 0.0, -2.0)), pushed_torques(after)

    def until(ms: float) -> None:
        while (rig.t - T0) / MS < onset + ms:
            elapsed = (rig.t - T0) / MS - onset
            rig.advance(
                25, effort=strong if elapsed < strong_ms else None if elapsed < 600 else carried
            )
            if frames:
                rig.frame(True)

    until(1000)
    [window] = rig.action("bump", onset)
    assert not window.release and "is not a receive action" in window.reason
    before = len(rig.decisions)
    until(2000)
    return rig.decisions[before:]


@pytest.mark.parametrize("policy", ["torque", "fusion"])
def test_a_hold_after_a_bump_with_only_the_bumps_window_is_released_as_a_hold(policy) -> None:
    rig = Rig(policy).holding()
    [decision] = _bump_then(rig, 100, (0.5, 0.3, 0.2), frames=policy == "fusion")
    assert decision.release, decision.reason
    assert decision.action == "hold" and decision.trigger == "action"
    assert "action bump (p=0.95, full window, fcn, ended " in decision.reason
    assert "followed by a hold, read by the force: the force at the object (+0.50, +0.30, " in (
        decision.reason
    )
    # The bump's window is kept 1 s after its onset; the hold is then weighed for 500 ms on end.
    assert 1500 <= decision.latency_ms <= 1575


@pytest.mark.parametrize(
    ("strong_ms", "after", "config"),
    [
        (900, (0.5, 0.3, 0.2), {}),  # strong for longer than a bump: a push, let go
        (100, (0.2, 0.2, 0.1), {}),  # a force under the 0.45 N a hold carries
        (100, (-1.5, 0.0, 0.3), {}),  # back, within 30° of level: a push's direction
        (100, (0.5, 0.3, 0.2), {"hold_after_bump_ms": 0}),  # turned off
    ],
    ids=["held too long", "too weak", "going back", "off"],
)
def test_no_hold_is_read_after_a_push_nor_from_a_force_that_is_no_holds(
    strong_ms, after, config
) -> None:
    rig = Rig("torque", **config).holding()
    assert _bump_then(rig, strong_ms, after, frames=False) == []


def test_a_hold_read_after_a_bump_still_needs_the_grasp_seen() -> None:
    rig = Rig("fusion").holding()
    onset = (rig.t - T0) / MS
    rig.advance(100, effort=pushed_torques((-8.0, 0.0, -2.0)))
    carried = pushed_torques((0.5, 0.3, 0.2))
    rig.advance(900, effort=carried)
    rig.action("bump", onset)
    for _ in range(40):
        rig.advance(25, effort=carried)
        rig.frame(False, tips=0)
    [decision] = [d for d in rig.decisions if "followed by a hold" in d.reason]
    assert not decision.release and "not grasped" in decision.reason
