"""The study's scoring (LAB.md §5) and its report layouts, on hand-made trials."""

import json
import random
from pathlib import Path

import pytest

from common import schemas, vocabulary
from tools import study


def _decision(release: bool, stamp_ns: int) -> schemas.ReleaseDecision:
    return schemas.ReleaseDecision(
        stamp_ns=stamp_ns,
        seq=0,
        robot="gen3",
        release=release,
        policy="fusion",
        reason="release: test" if release else "keep: test",
        action="pull",
        grasped=True,
        evidence_stamps={},
        onset_ns=1,
        latency_ms=1.0,
    )


@pytest.mark.parametrize(
    ("action", "released_ns", "holder", "decided", "success"),
    [
        ("push", None, "robot", False, True),
        ("push", 5, "falling", True, False),
        ("bump", None, "robot", True, False),  # decided to release, the hand had not opened
        ("pull", 5, "human", True, True),
        ("pull", 5, "dropped", True, False),
        ("hold", None, "robot", False, False),
    ],
)
def test_success_follows_lab_md(action, released_ns, holder, decided, success) -> None:
    info = {"onset_ns": 1_000_000_000}
    result = {
        "released_ns": released_ns,
        "object": holder,
        "peak_force_n": 4.0,
        "pull_impulse_ns": 0.5,
    }
    decisions = [_decision(decided, 1_250_000_000)]
    row = study.score("fusion", "s01", action, 0, info, result, decisions)
    assert row["success"] is success
    if decided:
        assert row["latency_ms"] == 250.0


def _rows(policies, subjects=3, actions=vocabulary.ACTION_LABELS, seed=0):
    rng = random.Random(seed)
    rows = []
    for policy in policies:
        for subject in [f"s{i:02d}" for i in range(1, subjects + 1)]:
            for index, action in enumerate(actions):
                released = action in study.RECEIVE
                rows.append(
                    {
                        "policy": policy,
                        "subject": subject,
                        "action": action,
                        "index": index,
                        "success": rng.random() > 0.1,
                        "released": released,
                        "outcome": "taken" if released else "kept",
                        "latency_ms": rng.uniform(100, 600) if released else None,
                        "policy_latency_ms": None,
                        "peak_force_n": rng.uniform(2, 9),
                        "pull_impulse_ns": rng.uniform(0, 4),
                        "decisions": 1,
                        "reason": "x",
                    }
                )
    return rows


def test_part_a_report_has_the_thesis_layout(tmp_path: Path) -> None:
    policies = ["torque", "vision", "fusion", "force", "force+vision"]
    rows = _rows(policies)
    body = study.write_report(tmp_path, "a", rows, policies, 60.0)
    header = body.splitlines()[2]
    assert header.startswith("| action | trials | torque s/f | vision s/f | fusion s/f")
    assert "thesis fusion s/f" in header and "| push | 3 |" in body
    assert "| **total** | 18 |" in body and "177 (98 %)" in body
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["trials"] == 90 and set(summary["success"]) == set(policies)
    assert (tmp_path / "trials.csv").read_text().count("\n") == 91


def test_part_b_report_compares_the_four_pairs(tmp_path: Path) -> None:
    policies = ["torque", "fusion", "force", "force+vision"]
    rows = _rows(policies, subjects=6, actions=("pull", "pull-up", "hold", "pull", "pull-up"))
    body = study.write_report(tmp_path, "b", rows, policies, 60.0)
    for pair in ("T vs T+V", "F vs F+V", "F vs T", "F+V vs T+V"):
        assert body.count(f"| {pair} | 6 |") == 3  # one row per measure
    assert "| controller | Min | 1st Qu. | Median | Mean | 3rd Qu. | Max |" in body
    assert (tmp_path / "report.png").stat().st_size > 10_000


def test_the_report_says_which_timing_is_the_pipelines_and_which_the_worlds_lag(
    tmp_path: Path,
) -> None:
    policies = ["fusion"]
    rows = _rows(policies)
    rows[-1] |= {"fusion_overhead_ms_p99": 412.0, "fusion_processing_ms_p99": 1.9}
    body = study.write_report(tmp_path, "a", rows, policies, 60.0, "bottle, pinch grasp")
    assert "| fusion | 412.0 ms | 1.9 ms |" in body
    assert "that lag is the world's, not the pipeline's" in body
    assert "bench/bench_fusion.py" in body
    assert "The lab: bottle, pinch grasp." in (tmp_path / "report.md").read_text()
