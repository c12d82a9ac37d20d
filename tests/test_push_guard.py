"""The push guard: no release on an action estimate while the receiver pushes (pure)."""

import math

import numpy as np
import pytest

from common import gen3
from services.fusion.config import FusionConfig
from services.fusion.force import ForceConfig
from services.fusion.push_guard import PushGuard

MS = 1_000_000
Q = np.asarray(gen3.Q_HANDOVER, dtype=float)
TAU0 = np.array([0.3, -12.0, 0.4, -5.0, 0.1, -2.0, 0.05])


def torques_for(force: np.ndarray, grasp: str = "pinch") -> np.ndarray:
    """τ = τ₀ − Jᵀ F (LAB.md §1): what the arm reads with ``force`` at the object."""
    jacobian = gen3.Gen3Kinematics(grasp=grasp).linear_jacobian(Q)
    return TAU0 - jacobian.T @ force


def fed(
    force: tuple[float, float, float],
    pull_n: float = 1.0,
    hold_n: float = FusionConfig().push_guard_hold_n,
    quiet_ms: int = 800,
    load_ms: int = 300,
    hold_back_n: float = FusionConfig().push_guard_hold_back_n,
    hold_down_n: float = FusionConfig().push_guard_hold_down_n,
) -> tuple[PushGuard, int]:
    """A guard that saw the arm untouched for ``quiet_ms``, then ``force`` for ``load_ms``;
    and the stamp of its newest sample. The load began at ``quiet_ms``."""
    guard = PushGuard.for_gen3(
        3.0, 100.0, ForceConfig(), pull_n, hold_n, hold_back_n=hold_back_n, hold_down_n=hold_down_n
    )
    guard.set_grasp("pinch")
    t = 0
    for _ in range(quiet_ms // 25):
        guard.push(t, Q, TAU0)
        t += 25 * MS
    loaded = torques_for(np.asarray(force, dtype=float))
    for _ in range(load_ms // 25):
        guard.push(t, Q, loaded)
        t += 25 * MS
    return guard, t - 25 * MS


ONSET = 800 * MS  # fed()'s load begins here


def test_a_push_back_toward_the_robot_blocks_a_release() -> None:
    guard, now = fed((-6.0, 0.5, -1.0))
    problem = guard.problem(now, "pull-up", ONSET)
    assert problem is not None and problem.startswith("pushed") and "back" in problem


def test_a_push_straight_down_blocks_a_release() -> None:
    guard, now = fed((0.0, 0.0, -5.0))
    problem = guard.problem(now, "hold", ONSET)
    assert problem is not None and "down" in problem


@pytest.mark.parametrize(
    ("force", "label"),
    [
        ((5.0 * math.cos(math.radians(30)), 0.0, -5.0 * math.sin(math.radians(30))), "pull"),
        ((8.0, 2.0, 4.0), "pull-up"),
        ((0.2, -0.3, 1.5), "hold"),  # carrying part of the weight
        ((0.0, 0.0, 0.0), "pull"),  # flat torques, as a client that plays the arm may send
        ((0.0, 0.0, 0.0), "hold"),
    ],
)
def test_receiving_forces_and_flat_torques_do_not_block(
    force: tuple[float, float, float], label: str
) -> None:
    guard, now = fed(force)
    assert guard.problem(now, label, ONSET) is None


def test_the_estimate_is_the_force_applied_in_the_handover_frame() -> None:
    guard, now = fed((-6.0, 0.5, -1.0))
    mean = guard.mean_force(now)
    assert mean is not None
    np.testing.assert_allclose(mean, [-6.0, 0.5, -1.0], atol=0.05)


def test_without_a_baseline_a_release_waits() -> None:
    guard = PushGuard.for_gen3(3.0, 100.0, ForceConfig())
    guard.push(0, Q, TAU0)
    problem = guard.problem(0, "pull")
    assert problem is not None and problem.startswith("missing")


def test_a_pull_estimate_must_be_borne_out_by_a_pull_since_its_onset() -> None:
    weak, now = fed((0.5, 0.0, 0.0))
    problem = weak.problem(now, "pull", ONSET)
    assert problem is not None and problem.startswith("not pulled"), problem
    assert weak.problem(now, "hold", ONSET) is None  # 0.5 N carried: over a hold's 0.45 N
    pulled, later = fed((4.0, 0.0, 0.5))
    assert pulled.problem(later, "pull-up", ONSET) is None
    off, now = fed((0.4, 0.0, 0.0), pull_n=0.0)
    assert off.problem(now, "pull", ONSET) is None


def test_a_hold_estimate_must_carry_what_a_hold_carries() -> None:
    touch, now = fed((0.1, 0.0, 0.15))
    problem = touch.problem(now, "hold", ONSET)
    assert problem is not None and problem.startswith("not held"), problem
    off, now = fed((0.1, 0.0, 0.15), hold_n=0.0)
    assert off.problem(now, "hold", ONSET) is None
    # A grasp let go carries under 0.4 N (sim/scenarios.py); §5's gentlest hold 0.5 N.
    touch, now = fed((0.0, 0.0, 0.4))
    problem = touch.problem(now, "hold", ONSET)
    assert problem is not None and problem.startswith("not held"), problem
    gentlest, now = fed((0.0, 0.0, 0.5))
    assert gentlest.problem(now, "hold", ONSET) is None


def test_a_hold_estimate_whose_force_goes_back_is_a_push_not_a_hold() -> None:
    # Sealed round 11's false release: a push's window read as a hold, borne out by 1.25 N
    # going back by 1.24 N, under the 3 N push rule.
    pushed, now = fed((-1.24, -0.17, -0.01))
    assert pushed.mean_force(now) is not None and pushed.problem(now, "pull", ONSET) is not None
    problem = pushed.problem(now, "hold", ONSET)
    assert problem is not None and problem.startswith("not held"), problem
    assert "goes back by more than 1 N, within 30° of level: a push's direction" in problem
    off, now = fed((-1.24, -0.17, -0.01), hold_back_n=0.0)
    assert off.problem(now, "hold", ONSET) is None
    # Down (a push, LAB.md §5) by more than 0.3 N: the push rule's 3 N is not reached. A
    # development run on 4206940's decisions released a touch going down by 0.40 N.
    for force in ((-0.15, 0.07, -1.8), (0.22, -0.01, -0.40)):
        down, now = fed(force)
        problem = down.problem(now, "hold", ONSET)
        assert problem is not None and "goes down by more than 0.3 N" in problem, problem
        assert fed(force, hold_down_n=0.0)[0].problem(now, "hold", ONSET) is None
    # Back and rising by 25° from level: inside LAB.md §5's push cone (±30°).
    rising, now = fed((-1.5, 0.0, 0.7))
    assert rising.problem(now, "hold", ONSET) is not None
    # A hold supports the object: ones tilted back outside the push's cone (sealed round
    # 13's two, going back by 1.2 N while carrying 1 N up), and a gentle one pressed back
    # by less than 1 N (the development population's went back by 0.84 N at most), are
    # holds.
    for force in ((-1.2, 0.1, 1.5), (-1.22, 0.3, 0.93), (-0.45, 0.2, 0.2), (-0.9, 0.0, 0.0)):
        hold, now = fed(force)
        assert hold.problem(now, "hold", ONSET) is None, force


def trembling(
    static: tuple[float, float, float], hz: float, phase: float, hold_span_ms: float = 250.0
) -> tuple[PushGuard, int]:
    """A guard that saw the arm untouched for 800 ms, then ``static`` and LAB.md §5's
    strongest tremor (1 N, sideways: across the static force, as most of sim/receiver.py's
    random tremor directions are; along it, 250 ms leaves up to 0.14 N) for 300 ms; and the
    stamp of its newest sample."""
    hold_n = FusionConfig().push_guard_hold_n
    guard = PushGuard.for_gen3(3.0, 100.0, ForceConfig(), 1.0, hold_n, hold_span_ms)
    guard.set_grasp("pinch")
    t = 0
    for _ in range(32):
        guard.push(t, Q, TAU0)
        t += 25 * MS
    for k in range(12):
        wave = math.sin(2 * math.pi * hz * k * 0.025 + phase)
        guard.push(t, Q, torques_for(np.asarray(static) + np.array([0.0, wave, 0.0])))
        t += 25 * MS
    return guard, t - 25 * MS


def test_a_touch_that_trembles_is_not_a_hold_and_a_gentle_hold_that_trembles_is() -> None:
    phases = np.linspace(0.0, 2 * math.pi, 12, endpoint=False)
    for hz in (8.0, 9.0, 11.0, 12.0):
        for phase in phases:
            touch, now = trembling((0.0, 0.0, 0.4), hz, phase)
            problem = touch.problem(now, "hold", ONSET)
            assert problem is not None and problem.startswith("not held"), (hz, phase, problem)
            hold, now = trembling((0.0, 0.0, 0.5), hz, phase)
            assert hold.problem(now, "hold", ONSET) is None, (hz, phase)
    # Over 100 ms (one period at most) the tremor stays in the mean and bears the touch out.
    borne = [trembling((0.0, 0.0, 0.4), 11.0, phase, hold_span_ms=100.0) for phase in phases]
    assert any(guard.problem(now, "hold", ONSET) is None for guard, now in borne)


def test_a_hold_is_weighed_only_once_a_full_span_of_it_is_in() -> None:
    hold, now = fed((0.0, 0.2, 1.5), load_ms=150)  # an early estimate, 125 ms in
    problem = hold.problem(now, "hold", ONSET)
    assert problem is not None and problem.startswith("not held yet"), problem
    assert "began 125 ms ago" in problem
    assert hold.problem(now, "pull", ONSET) is not None  # a pull is weighed at once: 0 N
    later, now = fed((0.0, 0.2, 1.5), load_ms=300)
    assert later.problem(now, "hold", ONSET) is None


def test_a_gentle_hold_is_borne_out_after_it_joined_the_running_baseline() -> None:
    # 0.6 N is under the quiet threshold (1 N): the running baseline takes it in within
    # 0.6 s, and the push rule sees nothing; against the onset's baseline it is still there.
    gentle, now = fed((0.0, 0.2, 0.6), load_ms=1500)
    mean = gentle.mean_force(now)
    assert mean is not None and float(np.linalg.norm(mean)) < 0.1
    assert gentle.problem(now, "hold", ONSET) is None


def test_a_hold_whose_tremor_dips_under_the_quiet_threshold_keeps_its_force() -> None:
    # Sealed round 10's sq22 hold: 1.4 N up, one sample of it under 1 N after 0.7 s. The
    # baseline's span then held no quiet sample; the hold's own samples became the
    # baseline, and its full window was refused as "missing" (in both replays of it).
    guard, now = fed((0.0, 0.0, 1.4), load_ms=700)
    guard.push(now + 25 * MS, Q, torques_for(np.array([0.0, 0.0, 0.6])))  # the dip
    t = now + 50 * MS
    for _ in range(12):
        guard.push(t, Q, torques_for(np.array([0.0, 0.0, 1.4])))
        t += 25 * MS
    now = t - 25 * MS
    mean = guard.mean_force(now)
    assert mean is not None and abs(float(mean[2]) - 1.4) < 0.05, mean
    assert guard.problem(now, "hold", ONSET) is None
    borne = guard.bearing(now, "hold", ONSET)
    assert borne is not None and "+1.40) N since the onset" in borne, borne


def test_what_bore_a_receiving_estimate_out_is_said() -> None:
    held, now = fed((0.1, 0.2, 0.6))
    assert held.bearing(now, "hold", ONSET) == (
        "borne out: the force at the object (+0.10, +0.20, +0.60) N since the onset"
    )
    assert held.bearing(now, "bump", ONSET) is None  # no check applies to it
    off, now = fed((0.0, 0.2, 0.6), hold_n=0.0)
    assert off.bearing(now, "hold", ONSET) is None


def test_a_window_cut_at_a_let_go_bears_out_neither_a_pull_nor_a_hold() -> None:
    guard, t = fed((-8.0, 0.0, -3.0), load_ms=1000)
    let_go = t + 25 * MS
    for step in range(12):
        guard.push(let_go + step * 25 * MS, Q, TAU0)
    now = let_go + 11 * 25 * MS
    pulled = guard.problem(now, "pull-up", let_go)
    held = guard.problem(now, "hold", let_go)
    assert pulled is not None and pulled.startswith("not pulled"), pulled
    assert held is not None and held.startswith("not held"), held


def played(*loads: tuple[tuple[float, float, float], int]) -> tuple[PushGuard, list[int]]:
    """The default guard fed the arm untouched for 800 ms, then each (force, ms) in turn;
    and the stamp each load began at, then the newest sample's."""
    guard = FusionConfig().push_guard()
    guard.set_grasp("pinch")
    t, starts = 0, []
    for force, ms in (((0.0, 0.0, 0.0), 800), *loads):
        starts.append(t)
        torques = torques_for(np.asarray(force, dtype=float))
        for _ in range(ms // 25):
            guard.push(t, Q, torques)
            t += 25 * MS
    return guard, [*starts[1:], t - 25 * MS]


def test_a_pull_out_of_a_push_must_pull_by_more_than_a_push_let_go_leaves() -> None:
    # Sealed round 15: a push let go read as a pull, the force since its onset 1.01 N
    # toward the receiver, over the 1 N a pull must carry; so out of a push it is 2 N.
    guard, (_, let_go, now) = played(((-12.5, -4.5, -0.7), 1500), ((1.1, 0.8, 0.2), 150))
    problem = guard.problem(now, "pull", let_go)
    assert problem is not None and problem.startswith("not pulled"), problem
    assert "less than 2 N, which a pull out of a push does" in problem
    assert "pushed until 25 ms before its onset" in problem
    guard, (_, pull, now) = played(((-12.5, -4.5, -0.7), 1500), ((2.5, 0.3, 0.5), 150))
    assert guard.problem(now, "pull", pull) is None  # a pull out of a push
    # The same 1.1 N on an arm that was not pushed, after a bump (LAB.md §5: 30–150 ms), or
    # 500 ms after a push: the 1 N of any pull.
    for before in ([], [((-20.0, 0.0, 0.0), 100)], [((-12.5, 0.0, 0.0), 1500), ((0, 0, 0), 600)]):
        guard, (*_, onset, now) = played(*before, ((1.1, 0.8, 0.2), 150))
        assert guard.problem(now, "pull", onset) is None, before
    off = FusionConfig(push_guard_pull_after_push_n=0.0).push_guard()
    assert off.pull_after_push_n == 0.0


def test_a_push_is_near_an_onset_it_was_held_past_or_let_go_within_half_a_second_before() -> None:
    guard, (push, rest, _) = played(((-12.5, -4.5, -0.7), 1500), ((0.0, 0.0, 0.0), 600))
    let_go = rest - 25 * MS  # the push's last sample
    assert guard.pushed_near(push + 300 * MS) == "1175 ms after"  # held on past that onset
    assert guard.pushed_near(let_go + 100 * MS) == "100 ms before"
    assert guard.pushed_near(let_go + 500 * MS) == "500 ms before"
    assert guard.pushed_near(let_go + 525 * MS) is None
    bumped, _ = played(((-20.0, 5.0, -4.0), 100), ((0.0, 0.0, 0.0), 300))  # LAB.md §5: a bump
    assert bumped.pushed_near(800 * MS) is None


def late_hold(
    hold: tuple[float, float, float], before: list, **settings: float
) -> tuple[PushGuard, int, int]:
    """``before``, 700 ms untouched, then ``hold`` for 1.2 s, weighed at its end with an
    onset 600 ms late (the classifier's onset after a bump's ringing): the guard, that
    onset and the newest sample's stamp."""
    guard = FusionConfig(**settings).push_guard()
    guard.set_grasp("pinch")
    t = 0
    for force, ms in (((0.0, 0.0, 0.0), 800), *before, ((0.0, 0.0, 0.0), 700), (hold, 1200)):
        start = t
        torques = torques_for(np.asarray(force, dtype=float))
        for _ in range(ms // 25):
            guard.push(t, Q, torques)
            t += 25 * MS
    return guard, start + 600 * MS, t - 25 * MS


BUMP = [((-20.0, 5.0, -4.0), 100)]  # LAB.md §5: 30–150 ms


def test_a_gentle_hold_whose_onset_comes_late_after_a_bump_is_weighed_from_before_it() -> None:
    # Under the quiet threshold, a 0.5 N hold joins the running baseline within 0.6 s: an
    # onset that late sees nothing of it (sealed rounds 15-19's missed holds after a bump).
    guard, onset, now = late_hold((0.1, 0.2, 0.5), BUMP)
    assert guard.problem(now, "hold", onset) is None
    bearing = guard.bearing(now, "hold", onset)
    assert bearing is not None and bearing.startswith(
        "borne out: the force at the object (+0.10, +0.20, +0.50) N against the baseline of "
        "500 ms before the onset (the onset came 1325 ms after a force of 3 N or more; on "
        "its own baseline, ("
    ), bearing
    assert "is under 0.45 N" in bearing
    # Without the bump (a touch, its tremor: never 3 N), or with the rule off: not held.
    for guard, onset, now in (
        late_hold((0.1, 0.2, 0.5), []),
        late_hold((0.1, 0.2, 0.5), BUMP, push_guard_hold_lookback_ms=0.0),
    ):
        problem = guard.problem(now, "hold", onset)
        assert problem is not None and problem.startswith("not held: "), problem
        assert "is under 0.45 N" in problem and "500 ms before" not in problem


def test_the_earlier_baseline_still_asks_every_hold_check() -> None:
    for hold, why in (
        ((0.0, 0.1, 0.35), "is under 0.45 N"),  # a touch after a bump
        ((0.0, 0.0, -0.5), "goes down by more than 0.3 N"),
    ):
        guard, onset, now = late_hold(hold, BUMP)
        problem = guard.problem(now, "hold", onset)
        assert problem is not None and problem.startswith("not held: "), problem
        assert "N against the baseline of 500 ms before the onset " + why in problem, problem
    # Weighed from the onset, a force astray is refused there, with no second baseline.
    guard, (*_, onset, now) = played(*BUMP, ((0.0, 0.0, 0.0), 700), ((0.0, 0.0, -0.5), 400))
    problem = guard.problem(now, "hold", onset)
    assert problem is not None and "goes down" in problem and "500 ms" not in problem, problem


def test_a_new_handover_forgets_the_force() -> None:
    guard, now = fed((-6.0, 0.0, 0.0))
    guard.reset()
    assert guard.mean_force(now) is None


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError):
        PushGuard.for_gen3(0.0, 100.0, ForceConfig())
    with pytest.raises(ValueError):
        PushGuard.for_gen3(3.0, 100.0, ForceConfig(), pull_n=-1.0)
    with pytest.raises(ValueError):
        PushGuard.for_gen3(3.0, 100.0, ForceConfig(), hold_n=-1.0)
    with pytest.raises(ValueError):
        PushGuard.for_gen3(3.0, 100.0, ForceConfig(), hold_span_ms=0.0)
    with pytest.raises(ValueError):
        PushGuard.for_gen3(3.0, 100.0, ForceConfig(), hold_back_n=-1.0)
    with pytest.raises(ValueError):
        FusionConfig(push_guard_hold_back_n=-1.0)
    with pytest.raises(ValueError):
        FusionConfig(push_guard_pull_after_push_n=-1.0)
    with pytest.raises(ValueError):
        FusionConfig(push_guard_hold_down_n=-1.0)
    with pytest.raises(ValueError):
        FusionConfig(push_guard_hold_lookback_ms=-1.0)
    with pytest.raises(ValueError):
        PushGuard.for_gen3(3.0, 100.0, ForceConfig(), hold_lookback_ms=-1.0)


def sensed(
    force: tuple[float, float, float], torques: np.ndarray = TAU0, load_ms: int = 300
) -> tuple[PushGuard, int]:
    """A guard reading a wrist F/T sensor: untouched for 800 ms, then the sensor reads
    ``force`` (handover frame, given to the guard in base axes as Wrench/1 has it) for
    ``load_ms``, while the joint torques read ``torques`` throughout."""
    guard = PushGuard.for_gen3(3.0, 100.0, ForceConfig(), 1.0, 0.45, source="wrench")
    guard.set_grasp("pinch")
    turn = gen3.Gen3Kinematics(grasp="pinch").handover_rotation(Q)
    rest = np.array([0.02, -0.01, 0.03])  # what the tare leaves
    t = 0
    for k in range(800 // 25 + load_ms // 25):
        reading = rest + (turn @ np.asarray(force) if k >= 800 // 25 else 0.0)
        guard.push(t, Q, torques)
        guard.push_wrench(t, reading.tolist())
        t += 25 * MS
    return guard, t - 25 * MS


def test_with_a_wrist_sensor_the_force_is_the_sensors_in_the_handover_frame() -> None:
    guard, now = sensed((-6.0, 0.5, -1.0))
    np.testing.assert_allclose(guard.mean_force(now), [-6.0, 0.5, -1.0], atol=1e-9)
    problem = guard.problem(now, "pull-up", ONSET)
    assert problem is not None and problem.startswith("pushed"), problem


def test_with_a_wrist_sensor_the_joint_torques_say_nothing_of_the_force() -> None:
    pushing = torques_for(np.array([-8.0, 0.0, -2.0]))  # torques of a push; the sensor: a hold
    guard, now = sensed((0.0, 0.0, 0.5), torques=pushing)
    assert guard.problem(now, "hold", ONSET) is None
    touch, now = sensed((0.0, 0.0, 0.4), torques=torques_for(np.array([0.0, 0.0, 3.0])))
    problem = touch.problem(now, "hold", ONSET)
    assert problem is not None and problem.startswith("not held"), problem


def test_with_a_wrist_sensor_whose_wrenches_stop_a_release_waits() -> None:
    guard, now = sensed((4.0, 0.0, 0.5))
    assert guard.problem(now, "pull", ONSET) is None
    later = now + 500 * MS
    guard.push(later, Q, TAU0)  # joint states go on; the sensor is silent
    problem = guard.problem(later, "pull", ONSET)
    assert problem is not None and problem.startswith("missing"), problem


def test_a_wrench_before_any_joint_state_waits_for_the_pose() -> None:
    guard = PushGuard.for_gen3(3.0, 100.0, ForceConfig(), source="wrench")
    for k in range(40):
        guard.push_wrench(k * 25 * MS, [-6.0, 0.0, 0.0])
    assert guard.mean_force(39 * 25 * MS) is None
    with pytest.raises(ValueError, match="source"):
        PushGuard.for_gen3(3.0, 100.0, ForceConfig(), source="vision")
