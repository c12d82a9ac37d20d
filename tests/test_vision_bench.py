"""Issue 17's test of the fingertip detector (bench/bench_vision_sealed.py), in small.

The development population's protocol at one subject and the held-out object, through the
real data-set command, the committed model and the simulated lab; and the sealed
population's refusals, which keep it measured once and whole.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT


def _bench(*arguments: str) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "bench.bench_vision_sealed", *arguments]
    return subprocess.run(command, cwd=ROOT, text=True, capture_output=True, timeout=600)


@pytest.mark.timeout(600)
def test_a_small_development_run_measures_frames_trials_and_speed(tmp_path: Path) -> None:
    run = _bench(
        "--population",
        "dev",
        "--frame-subjects",
        "1",
        "--trial-subjects",
        "1",
        "--objects",
        "book",
        "--out",
        str(tmp_path),
    )
    assert run.returncode == 0, run.stderr[-3000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    frames, trials = summary["frames"], summary["trials"]
    # 1 subject × 6 acts × 4 trials × 4 frames of the book, which no model trained on.
    assert frames["images"] == 96 and frames["book"]["images"] == 96
    assert 0.0 <= frames["all"]["map70"] <= frames["all"]["map50"] <= 1.0
    book = trials["book"]
    assert book["trials"] == 6 and book["false_grasps"] == 0  # no grasp seen on a bump
    assert book["without_two_digit"]["trials"] == 6 - book["two_digit_trials"]
    assert trials["speed"]["frames"] == 6 * 8 and trials["speed"]["fps_one_core"] > 0
    report = (tmp_path / "REPORT.md").read_text()
    assert "| book | 96 |" in report and "Development population" in report
    assert "RESULT part=trials population=dev object=book" in run.stdout


@pytest.mark.parametrize(
    "arguments",
    [
        ("--frame-subjects", "3"),
        ("--objects", "bottle,can"),
    ],
)
def test_the_sealed_population_runs_only_whole(arguments: tuple[str, ...]) -> None:
    run = _bench("--population", "sealed", *arguments)
    assert run.returncode == 2
    assert "the sealed population runs whole" in run.stderr
