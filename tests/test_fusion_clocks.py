"""The release machine's clock checks: late inputs, skewed and drifting clocks (pure)."""

import json
import re
from pathlib import Path

import pytest

from services.fusion.__main__ import parse
from services.fusion.machine import FusionConfig
from tests.fusion_rig import MS, ROOT, T0, Rig, rig_onset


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


def _actions(rig: Rig) -> list:
    return [d for d in rig.decisions if d.trigger == "action"]


def test_an_estimate_ahead_of_fusions_queued_joint_states_waits_for_them_and_releases() -> None:
    # Many robots acting at once: fusion takes the estimate before the joint states queued
    # beside it, so the window's end is 125 ms ahead of the newest joint state it has taken.
    rig = Rig("torque").holding()
    end = rig.t + 125 * MS
    assert rig.action("pull", onset_ms=rig_onset(rig) + 125, stamp=end) == []
    rig.advance(50)  # still 75 ms ahead: more than the slop (50 ms)
    assert _actions(rig) == []
    rig.advance(25)
    [decision] = _actions(rig)
    assert decision.release, decision.reason
    assert "waited 75 ms for the robot's clock" in decision.reason
    assert decision.stamp_ns == end  # decided on the window's end, now within the slop
    assert decision.ages_ms["action"] == pytest.approx(75)  # the wait counts as age


def test_an_estimate_whose_joint_states_do_not_come_within_the_freshness_limit_keeps() -> None:
    rig = Rig("torque").holding()
    assert rig.action("pull", onset_ms=rig_onset(rig) + 200, stamp=rig.t + 200 * MS) == []
    rig.arrival += 250 * MS  # fusion takes no joint state for 250 ms
    rig.advance(75)  # the third comes 325 ms after the estimate: past the 300 ms limit
    [decision] = _actions(rig)
    assert not decision.release
    assert "clock: action is stamped 125 ms ahead of the robot's clock" in decision.reason


def test_evidence_far_ahead_of_the_robot_clock_is_a_clock_fault_and_waits_for_nothing() -> None:
    rig = Rig("torque").holding()
    [decision] = rig.action("pull", onset_ms=rig_onset(rig) + 400, stamp=rig.t + 400 * MS)
    assert not decision.release and "stamped 400 ms ahead" in decision.reason


def test_an_estimate_waiting_for_the_clock_is_dropped_when_its_handover_ends() -> None:
    rig = Rig("torque").holding()
    assert rig.action("pull", onset_ms=rig_onset(rig) + 150, stamp=rig.t + 150 * MS) == []
    rig.gripper("releasing", holding=False)  # taken out of the hand another way
    rig.advance(25)
    rig.gripper("pinch", holding=True)  # the next handover
    rig.advance(200)
    assert _actions(rig) == [] and rig.machine.clock_wait.waiting == []
