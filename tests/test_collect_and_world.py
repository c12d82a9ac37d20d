"""The collect tool (batch and live) and the world's trial interface and ground truth."""

import subprocess
import sys
import threading
import time

import pytest
import zenoh

from common import schemas
from common.mcap_io import read_metadata, read_recording
from tests.conftest import ROOT, alive_tokens, query_json, wait_for


def test_batch_collection_writes_one_labelled_file_per_trial(tmp_path) -> None:
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.cli",
            "collect",
            "--batch",
            "--subjects",
            "d01,d02",
            "--actions",
            "pull,bump,no-action",
            "--trials",
            "2",
            "--workers",
            "2",
            "-o",
            str(tmp_path),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    files = sorted(tmp_path.rglob("*.mcap"))
    assert len(files) == 2 * 3 * 2
    pull = tmp_path / "pull" / "d02_pull_001.mcap"
    meta = read_metadata(pull)
    assert meta["subject"] == "d02" and meta["action"] == "pull" and meta["trial"] == "1"
    assert meta["source"] == "sim-batch" and int(meta["onset_ns"]) > 0
    messages = list(read_recording(pull))
    assert len(messages) == 180  # 4.5 s at 40 Hz
    states = [schemas.decode(m.payload, schemas.JointState) for m in messages]
    assert [s.seq for s in states] == list(range(180))
    onset = int(meta["onset_ns"])
    before = [s.effort[3] for s in states if s.stamp_ns < onset - 100_000_000]
    after = [s.effort[3] for s in states if s.stamp_ns > onset + 900_000_000]
    assert abs(sum(after) / len(after) - sum(before) / len(before)) > 1.0  # the pull shows
    assert read_metadata(tmp_path / "no-action" / "d01_no-action_000.mcap")["onset_ns"] == ""


def test_the_world_refuses_bad_trials_and_publishes_truth(router, client, spawn) -> None:
    spawn("world", "--connect", router, "--camera", "none")
    wait_for(lambda: alive_tokens(client, "handover/gen3/alive/world"), 20)
    bad = query_json(client, "handover/gen3/sim/trial?subject=s01;action=wave")
    assert bad["ok"] is False and "action" in bad["error"]
    assert query_json(client, "handover/gen3/sim/trial?action=pull")["ok"] is False
    truths: list[schemas.GroundTruth] = []
    lock = threading.Lock()

    def on_truth(sample: zenoh.Sample) -> None:
        with lock:
            truths.append(schemas.decode(sample.payload.to_bytes(), schemas.GroundTruth))

    subscriber = client.declare_subscriber("handover/gen3/sim/truth", on_truth)
    started = query_json(client, "handover/gen3/sim/trial?subject=s09&action=push&index=3")
    assert started["ok"] and started["subject"] == "s09"  # '&' works as well as ';'
    time.sleep(3.2)
    subscriber.undeclare()
    phases = [t.phase for t in truths]
    assert {"approach", "acting"} <= set(phases)
    acting = [t for t in truths if t.phase == "acting"]
    assert all(t.onset_ns == started["onset_ns"] and t.action == "push" for t in acting)
    assert all(t.object == "robot" for t in truths)  # a push does not take it
    rate = (len(truths) - 1) / ((truths[-1].stamp_ns - truths[0].stamp_ns) / 1e9)
    assert rate >= 10.0


@pytest.mark.parametrize("action", ["hold"])
def test_live_collection_through_the_world(router, client, spawn, tmp_path, action) -> None:
    spawn("world", "--connect", router, "--camera", "none")
    spawn("robot_bridge", "--connect", router)
    wait_for(lambda: alive_tokens(client, "handover/gen3/alive/robot_bridge"), 20)
    wait_for(lambda: alive_tokens(client, "handover/gen3/alive/world"), 20)
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.cli",
            "collect",
            "--action",
            action,
            "--subject",
            "s11",
            "--trials",
            "2",
            "--connect",
            router,
            "-o",
            str(tmp_path),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    for index in (0, 1):
        path = tmp_path / action / f"s11_{action}_{index:03d}.mcap"
        meta = read_metadata(path)
        assert (meta["subject"], meta["action"], meta["trial"]) == ("s11", action, str(index))
        messages = list(read_recording(path))
        joints = [m for m in messages if m.key == "handover/gen3/joint_states"]
        assert len(joints) == pytest.approx(4.5 * 40, rel=0.05)
        truth = [m for m in messages if m.key == "handover/gen3/sim/truth"]
        assert truth and int(meta["onset_ns"]) > joints[0].publish_time_ns


def test_batch_trials_depend_on_nothing_but_the_trial(tmp_path) -> None:
    """The same trial gives the same bytes, whichever worker ran what before it."""
    from common.mcap_io import read_recording

    runs = []
    for name, order, workers in (("a", "d01,d02", "1"), ("b", "d02,d01", "2")):
        subprocess.run(
            [
                sys.executable,
                "-m",
                "tools.cli",
                "collect",
                "--batch",
                "--subjects",
                order,
                "--actions",
                "hold,bump",
                "--trials",
                "2",
                "--workers",
                workers,
                "-o",
                str(tmp_path / name),
            ],
            cwd=ROOT,
            check=True,
            capture_output=True,
            timeout=300,
        )
        runs.append(tmp_path / name)
    files = sorted(p.relative_to(runs[0]) for p in runs[0].rglob("*.mcap"))
    assert len(files) == 8
    for relative in files:
        first = [m.payload for m in read_recording(runs[0] / relative)]
        second = [m.payload for m in read_recording(runs[1] / relative)]
        assert first == second, relative


@pytest.mark.timeout(180)
def test_a_world_short_of_cpu_reanchors_its_clock_before_a_reset_answers(
    router, client, spawn
) -> None:
    # One core shared with a busy loop: the world falls behind the wall clock, and spends
    # ever longer catching up. A reset re-anchors its clock to ours; were that left until
    # the catching up was done, a trial would start on the old anchor and see the clock
    # jump ahead, mid-act, by the whole lag.
    hog = subprocess.Popen(["taskset", "-c", "0", sys.executable, "-c", "while True: pass"])
    try:
        spawn("world", "--connect", router, prefix=["taskset", "-c", "0"])
        wait_for(lambda: alive_tokens(client, "handover/gen3/alive/world"), 60)

        def lag_s() -> float:
            now = query_json(client, "handover/gen3/sim/result", timeout=5)["now_ns"]
            return (time.time_ns() - now) / 1e9

        wait_for(lambda: lag_s() > 1.0, 60, every=0.5)  # behind
        for index in range(2):
            reset = query_json(client, "handover/gen3/sim/reset?grasp=pinch", timeout=10)
            assert reset and reset["ok"], reset
            trial = query_json(
                client, f"handover/gen3/sim/trial?subject=s04;action=pull;index={index}"
            )
            assert trial and trial["ok"], trial
            since = time.time_ns()
            for _ in range(10):
                time.sleep(0.3)
                result = query_json(client, "handover/gen3/sim/result", timeout=5)
                ran, waited = result["now_ns"] - trial["start_ns"], time.time_ns() - since
                assert ran <= waited + 0.1e9, f"the clock jumped {(ran - waited) / 1e9:.2f} s"
    finally:
        hog.kill()
        hog.wait()
