"""Faults in the live pipeline under ``handover up``: a fuzz campaign, every process killed
mid-action (the router too), and a clean stop afterwards with the recordings intact.

One stack for the module: router, world, robot_bridge, gripper, torque_classifier,
fingertip_detector, fusion (policy fusion) and a recorder, each its own supervised process.
"""

import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from common.mcap_io import read_recording, salvage_recording
from common.session import ZenohSettings, open_session
from tests.conftest import ROOT, free_port
from tools import chaos, fuzz
from tools.lab_client import Lab, wait_for_pipeline

ROBOT = "gen3"
RECORDED = ("handover/gen3/decision", "handover/gen3/gripper/**", "handover/gen3/action")
FUZZ_PER_KEY = 2_000  # the full campaign, 100 000 per key, is bench/bench_fuzz.py


@dataclass
class Stack:
    endpoint: str
    out: Path
    up: subprocess.Popen[bytes]
    log: Path


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    out = tmp_path_factory.mktemp("faults")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = out / "up.log"
    argv = [sys.executable, "-m", "tools.cli", "up", "--listen", endpoint]
    argv += ["--record", str(out / "recordings")]
    for key in RECORDED:
        argv += ["--record-key", key]
    with open(log, "wb") as sink:
        up = subprocess.Popen(argv, cwd=ROOT, stdout=sink, stderr=subprocess.STDOUT)
    try:
        yield Stack(endpoint, out, up, log)
    finally:
        if up.poll() is None:
            up.send_signal(signal.SIGTERM)
            up.wait(30)


def test_a_fault_is_over_when_a_next_pull_is_taken_and_none_lacked_a_services_input() -> None:
    fault = chaos.Fault("fingertip_detector", "bump", "s13", 1)
    missed = {"success": False, "reason": "keep: action no-action (p=0.97) is not a receive action"}
    learning = {"success": False, "reason": "keep: hold; missing: no estimate of the force at the "
                "object yet (its baseline is being learnt)"}  # fmt: skip
    taken = {"success": True, "reason": "release: action pull; inputs fresh (≤ 300 ms)"}
    fault.next_trials = [missed, learning, taken]
    assert fault.inputs_back and fault.next_trial is taken
    fault.next_trials = [{**taken, "reason": "release: pull; not alive: fingertip_detector"}]
    assert not fault.inputs_back
    fault.next_trials = [{**missed, "reason": "keep: missing: no fingertips frame"}, taken]
    assert not fault.inputs_back  # one pull decided without the detector's frames
    fault.next_trials = [missed, missed, missed]
    assert fault.inputs_back and not fault.next_trial["success"]


@pytest.mark.timeout(600)
def test_a_fuzz_campaign_on_every_input_key_is_refused_and_counted_and_never_releases(
    stack: Stack,
) -> None:
    session = open_session(ZenohSettings(connect=[stack.endpoint], connect_timeout_s=60))
    lab = Lab(session, ROBOT)
    try:
        wait_for_pipeline(lab, 180, chaos.SERVICES)
        lab.query(f"{lab.prefix}/sim/reset?grasp=pinch")
        lab.grasp("pinch")
        lab.wait_for_holding()  # holding: a release is one command away
        executed_before = (lab.status("gripper") or {})["executed"]
        seeds = fuzz.capture_seeds(session, ROBOT, 5.0)
        tally = fuzz.run_campaign(session, ROBOT, FUZZ_PER_KEY, seeds, seed=7)
        gripper = lab.status("gripper") or {}
    finally:
        lab.close()
        session.close()
    detail = {name: (s["sent"], s["rejected"]) for name, s in tally["services"].items()}
    assert tally["total"] == FUZZ_PER_KEY * len(fuzz.INPUT_TOPICS)
    assert tally["releases"] == [], tally["releases"]
    assert gripper["executed"] == executed_before and gripper["holding"]
    for name in ("robot_bridge", "gripper", "torque_classifier", "fingertip_detector", "fusion"):
        service = tally["services"][name]
        assert service["same_process"], f"{name} restarted: {detail}"
        if name != "robot_bridge":  # the bridge reads its robot, not these keys
            assert service["sent"] > 0, detail
        assert service["rejected"] == service["sent"], detail
    fusion = tally["services"]["fusion"]
    assert fusion["sent"] == 4 * FUZZ_PER_KEY  # joint states, gripper state, action, fingertips


@pytest.mark.timeout(900)
def test_every_process_killed_mid_action_keeps_the_object_safe_and_comes_back(
    stack: Stack,
) -> None:
    faults = chaos.run(stack.endpoint, ROBOT, list(chaos.VICTIMS_ALL), 1, stack.out / "chaos")
    summary = "\n".join(chaos.summary_lines(faults))
    print(summary)
    assert [f.victim for f in faults] == list(chaos.VICTIMS_ALL)
    assert {f.action in chaos.NON_RECEIVE for f in faults} == {True, False}  # both kinds
    for fault in faults:
        where = f"{fault.victim} during {fault.action}: {fault.faulted}\n{summary}"
        assert fault.killed_after_onset_s is not None, where
        assert fault.safe, where  # no release on a non-receiving act, never a drop
        # Restarted by `handover up`; the target is 5 s (bench/bench_faults.py measures it).
        assert fault.recovered_s is not None and fault.recovered_s < 15, where
        assert fault.inputs_back, f"{fault.next_trials}\n{where}"  # every service fresh again
        assert fault.next_trial.get("success"), f"{fault.next_trials}\n{where}"
    router = next(f for f in faults if f.victim == "router")
    assert router.router_back_s is not None and router.recovered_s is not None


def test_after_the_faults_the_stack_stops_cleanly_and_the_recordings_read_back(
    stack: Stack,
) -> None:
    assert stack.up.poll() is None, "handover up itself died"
    stack.up.send_signal(signal.SIGTERM)
    started = time.monotonic()
    assert stack.up.wait(30) == 0
    assert time.monotonic() - started < 10
    log = stack.log.read_text()
    assert "ignored SIGTERM" not in log, log[-3000:]
    files = sorted((stack.out / "recordings").glob("*.mcap"))
    assert len(files) >= 2, files  # the recorder was killed once and started a new file
    complete, salvaged = 0, 0
    for path in files:
        try:
            messages = list(read_recording(path))
            complete += 1
        except Exception:
            messages = salvage_recording(path).messages  # the file of the killed recorder
            salvaged += 1
        assert messages and {m.key for m in messages} >= {"handover/gen3/gripper/state"}
    assert complete >= 1 and salvaged <= 1
