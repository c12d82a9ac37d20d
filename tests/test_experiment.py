"""``handover experiment`` end to end: one subject's part A through the real pipeline.

Router, world, robot_bridge, gripper, torque_classifier, fingertip_detector and one fusion
per policy run as separate processes; every trial is recorded. One trial's recording is
then replayed into fresh fusion processes: the same decisions come out, twice alike.
"""

import argparse
import csv
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import pytest
import zenoh

from common import keys, schemas
from common.mcap_io import read_metadata, read_recording
from tests.conftest import ROOT, free_port, query_json, recorded_gripper_stamps, wait_for

ROBOT = "gen3"


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("study")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.cli",
            "experiment",
            "--part",
            "a",
            "--subjects",
            "1",
            "--listen",
            endpoint,
            "--out",
            str(out),
            "--log-level",
            "warning",
        ],
        cwd=ROOT,
        text=True,
        capture_output=True,
        timeout=900,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    # Every service's log goes to this stderr: a clean run ends without a traceback.
    for marker in ("Traceback", "ZError"):
        assert marker not in result.stderr, result.stderr[-3000:]
    assert "| **total** | 6 |" in result.stdout and str(out) in result.stdout
    return out


@pytest.mark.timeout(900)
def test_one_subject_part_a_is_scored_reported_and_recorded(study: Path) -> None:
    with open(study / "trials.csv") as file:
        rows = list(csv.DictReader(file))
    policies = ("torque", "vision", "fusion", "force", "force+vision")
    assert [r["policy"] for r in rows] == [p for p in policies for _ in range(6)]
    fusion = [r for r in rows if r["policy"] == "fusion"]
    assert all(r["success"] == "True" for r in fusion), [(r["action"], r["reason"]) for r in fusion]
    for row in rows:
        if row["action"] not in ("no-action", "bump", "push"):
            continue
        if row["action"] == "push" and row["policy"] == "vision":
            assert row["released"] == "True"  # vision alone cannot tell a push (LAB.md §5)
        elif row["policy"] in ("fusion", "force+vision"):
            # No false release for these two in any study run (docs/measured.md); force alone
            # released 2 of 30 pushes in the 30-subject study.
            assert row["released"] == "False", (row["policy"], row["action"], row["reason"])
    report = (study / "report.md").read_text()
    assert "thesis fusion s/f" in report and "| push | 1 |" in report
    # The study's camera sees each trial in its own random look, as the detector's data do.
    assert "The lab: bottle, pinch grasp, looks random." in report
    assert (study / "report.png").stat().st_size > 10_000
    summary = json.loads((study / "summary.json").read_text())
    assert summary["success"]["fusion"] == 6 and summary["false_releases"]["fusion"] == 0
    assert summary["conditions"] == "bottle, pinch grasp, looks random"
    for row in rows:
        path = study / row["policy"].replace("+", "_") / f"s01_{row['action']}_000.mcap"
        meta = read_metadata(path)
        assert meta is not None and meta["policy"] == row["policy"]
        assert meta["success"] == row["success"]
    pull = study / "fusion" / "s01_pull_000.mcap"
    recorded = {m.key for m in read_recording(pull)}
    for topic in ("joint_states", "action", "fingertips", "gripper/state", "decision"):
        assert keys.topic_key(ROBOT, topic) in recorded


def _replay_into_fusion(spawn, router: str, client: zenoh.Session, path: Path) -> list[dict]:
    proc = spawn("fusion", "--connect", router, "--robot", ROBOT, "--policy", "fusion")
    wait_for(lambda: query_json(client, keys.status_key(ROBOT, "fusion")), 30)
    decisions: list[schemas.ReleaseDecision] = []
    sub = client.declare_subscriber(
        keys.topic_key(ROBOT, "decision"),
        lambda s: decisions.append(schemas.decode(s.payload.to_bytes(), schemas.ReleaseDecision)),
    )
    time.sleep(0.3)
    inputs = [
        keys.topic_key(ROBOT, t) for t in ("joint_states", "action", "fingertips", "gripper/state")
    ]
    replay = spawn(
        "replay", str(path), "--connect", router, *[a for k in inputs for a in ("--key", k)]
    )
    assert replay.popen.wait(60) == 0, replay.output()
    time.sleep(0.5)
    sub.undeclare()
    proc.terminate(5)
    return [{k: v for k, v in msgspec.to_builtins(d).items() if k != "seq"} for d in decisions]


FORCE_QUOTED = re.compile(r"\(([-+]\d+\.\d+), ([-+]\d+\.\d+), ([-+]\d+\.\d+)\) N")


def _quoted_force(decision: dict) -> list[float] | None:
    """The force at the object a decision's reason quotes, taken out of the reason."""
    found = FORCE_QUOTED.search(decision["reason"])
    if found is None:
        return None
    decision["reason"] = FORCE_QUOTED.sub("(force) N", decision["reason"])
    return [float(value) for value in found.groups()]


@pytest.mark.timeout(900)
def test_replaying_a_trial_into_fusion_gives_its_decisions(study, router, client, spawn) -> None:
    path = study / "fusion" / "s01_pull_000.mcap"
    live = [
        schemas.decode(m.payload, schemas.ReleaseDecision)
        for m in read_recording(path)
        if m.key == keys.topic_key(ROBOT, "decision")
    ]
    tokens = [
        client.liveliness().declare_token(keys.alive_key(ROBOT, service))
        for service in ("robot_bridge", "gripper", "torque_classifier", "fingertip_detector")
    ]
    first = _replay_into_fusion(spawn, router, client, path)
    second = _replay_into_fusion(spawn, router, client, path)
    for token in tokens:
        token.undeclare()
    # The gripper's state is stamped on its own clock and names the newest one fusion had: a
    # replay's pacing can deliver one more of them (8 ms later here) before the decision. It must
    # be a state the trial recorded; everything else of the decision must repeat exactly.
    recorded = recorded_gripper_stamps(path)
    for decision in first + second:
        assert decision["evidence_stamps"].pop("gripper/state") in recorded
    # That state also restarts the force baseline (a grasp named anew), so where the baseline
    # began can move by a joint state or two, and the force a reason quotes by hundredths of a
    # newton (+2.37 and +2.39 N in one CI run): within 0.1 N, the rest of the reason exactly.
    for one, other in zip(first, second, strict=True):
        forces = [_quoted_force(d) for d in (one, other)]
        assert (forces[0] is None) == (forces[1] is None), (one["reason"], other["reason"])
        if forces[0] is not None and forces[1] is not None:
            assert max(abs(a - b) for a, b in zip(*forces, strict=True)) <= 0.1, forces
    assert first == second
    assert [(d["release"], d["action"], d["grasped"], d["onset_ns"]) for d in first] == [
        (d.release, d.action, d.grasped, d.onset_ns) for d in live
    ]
    assert first[0]["release"] and first[0]["action"] == "pull"


def _processes_naming(word: str) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        try:
            if entry.name.isdigit() and word.encode() in (entry / "cmdline").read_bytes():
                found.append(int(entry.name))
        except OSError:
            continue
    return found


@pytest.mark.timeout(300)
def test_sigterm_ends_the_study_stops_its_services_and_keeps_what_ran(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "study"
    argv = [sys.executable, "-m", "tools.cli", "experiment", "--part", "a", "--subjects", "1"]
    argv += ["--policies", "torque", "--listen", endpoint, "--out", str(out)]
    log = tmp_path / "stderr.log"  # a file: the services' warnings must not fill a pipe
    with open(log, "w") as stderr_file:
        proc = subprocess.Popen(
            [*argv, "--log-level", "warning"],
            cwd=ROOT,
            text=True,
            stdout=subprocess.PIPE,
            stderr=stderr_file,
        )
    try:
        assert proc.stdout is not None
        for line in proc.stdout:  # the first trial done
            if line.startswith("[   1/6]"):
                break
        else:
            pytest.fail(log.read_text()[-3000:])
        # SIGTERM in the middle of the second trial, once its recording is open.
        wait_for(lambda: len(list(out.rglob("*.mcap"))) == 2, 60)
        assert len(_processes_naming(endpoint)) >= 6  # router, world, the services, fusion
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 128 + signal.SIGTERM
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "SIGTERM: stopped after" in log.read_text(), log.read_text()[-3000:]
    wait_for(lambda: not _processes_naming(endpoint), 10)
    with open(out / "trials.csv") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 1 and (out / "report.md").is_file()
    recordings = sorted(out.rglob("*.mcap"))
    assert len(recordings) == 2  # the trial cut short is closed as a valid file too
    for path in recordings:
        assert any(m.key.endswith("/joint_states") for m in read_recording(path)), path


def test_the_study_refuses_a_grasp_its_object_is_not_held_in() -> None:
    argv = [sys.executable, "-m", "tools.cli", "experiment", "--object", "book", "--grasp", "power"]
    result = subprocess.run(argv, cwd=ROOT, text=True, capture_output=True, timeout=60)
    assert result.returncode == 2
    assert "the book is held in pinch only, not power" in result.stderr


def test_the_study_tells_the_world_and_the_gripper_its_looks_hands_and_object() -> None:
    from tools.experiment import pipeline_options

    args = argparse.Namespace(looks="plain", object="mug", vary_hands=True)
    assert pipeline_options(args) == {
        "world": ["--looks", "plain", "--object", "mug", "--vary-hands"],
        "gripper": ["--object", "mug"],
    }
