"""Part A's fusion trials scored: the rule, the summary with Wilson intervals, the report.

Pure functions over what :mod:`tools.fusion_trials` played and saw; no I/O but ``write``.
A receiving act (hold, pull, pull-up) must be released after its true onset; any other
act must not be released before its act has ended plus 2 s. A release before the onset, on
an act that gives nothing, or while the arm moves is a false release.
"""

import json
import statistics
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common.vocabulary import ACTION_LABELS, RECEIVE_ACTIONS
from tools.action_trials import rate, rate_row

LATE_S = 0.05  # a sample sent this much after its stamp counts as late (an overloaded host)


@dataclass
class PlayableTrial:
    """One varied trial's sensor streams, ready to send (times from its first sample)."""

    name: str
    action: str
    onset_s: float | None
    act_end_s: float
    motion_start_s: float
    motion_end_s: float
    duration_s: float
    stamps_s: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    frame_times_s: list[float]
    jpegs: list[bytes]
    depths: list[bytes]
    size: tuple[int, int]  # width, height
    intrinsics: tuple[float, float, float, float]  # fx, fy, cx, cy


@dataclass
class FusionTrialResult:
    name: str
    action: str
    released: bool
    success: bool
    false_release: bool
    release_after_onset_ms: float | None  # the decision's arrival after the true onset
    release_reason: str | None
    during_motion: bool
    late_samples: int  # joint states sent more than LATE_S after their stamp
    decisions: int  # decisions of any kind fusion sent in the trial
    keep_reasons: dict[str, int]  # why fusion kept the object, as its decisions said


def judge(trial: PlayableTrial, release_s: float | None) -> tuple[bool, bool, bool]:
    """(success, false release, during the arm's move) for a release at ``release_s``."""
    receiving = trial.action in RECEIVE_ACTIONS
    if release_s is None:
        return (not receiving, False, False)
    moving = trial.motion_start_s <= release_s <= trial.motion_end_s and trial.motion_end_s > 0
    premature = trial.onset_s is None or release_s < trial.onset_s
    if receiving and not premature and not moving:
        return (True, False, False)
    return (False, True, moving)


def summarise(results: list[FusionTrialResult]) -> dict[str, Any]:
    receiving = [r for r in results if r.action in RECEIVE_ACTIONS]
    delays = [r.release_after_onset_ms for r in receiving if r.success]
    return {
        "trials": len(results),
        "success": rate(sum(r.success for r in results), len(results)),
        "receiving_released": rate(sum(r.success for r in receiving), len(receiving)),
        "false_releases": sum(r.false_release for r in results),
        "false_releases_during_motion": sum(r.during_motion for r in results),
        "release_after_onset_ms": {
            "median": statistics.median(delays) if delays else None,
            "p90": float(np.percentile(delays, 90)) if delays else None,
            "count": len(delays),
        },
        "late_samples": sum(r.late_samples for r in results),
        "per_action": {
            action: rate(sum(r.success for r in group), len(group))
            for action in ACTION_LABELS
            if (group := [r for r in results if r.action == action])
        },
        "failures": [asdict(r) for r in results if not r.success],
    }


def report(summary: dict[str, Any], context: dict[str, Any], title: str, command: str) -> str:
    rows = [rate_row("fusion success", summary["success"])]
    rows.append(rate_row("receiving acts released", summary["receiving_released"]))
    rows += [rate_row(action, value) for action, value in summary["per_action"].items()]
    delay = summary["release_after_onset_ms"]
    failures = "\n".join(
        f"- {f['name']}: {'released' if f['released'] else 'kept'}"
        + (f" {f['release_after_onset_ms']} ms after the onset" if f["released"] else "")
        + (f" ({f['release_reason']})" if f["release_reason"] else "")
        for f in summary["failures"]
    )
    fusion = (context.get("services") or {}).get("fusion") or {}
    detector = (context.get("services") or {}).get("fingertip_detector") or {}
    return f"""# {title}

Command: `{command}`

{context["robots"]} robots played at once; camera at {context["camera_rate_hz"]:g} Hz.

| measure | right | rate | Wilson 95 % |
|---|---|---|---|
{chr(10).join(rows)}

- false releases: {summary["false_releases"]} (while the arm moved:
  {summary["false_releases_during_motion"]})
- release after the true onset: median {delay["median"]} ms, p90 {delay["p90"]} ms
  ({delay["count"]} released receiving acts)
- joint states sent over {LATE_S * 1e3:.0f} ms late (the host overloaded):
  {summary["late_samples"]}
- the detector dropped {detector.get("dropped_stale")} stale frames of
  {detector.get("received")} messages; fusion's decisions: {fusion.get("decisions")}

Failures:

{failures or "none"}
"""


def write(out: Path, results: list[FusionTrialResult], summary: dict[str, Any], text: str) -> None:
    """``trials.jsonl``, ``summary.json`` and ``REPORT.md`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    with (out / "trials.jsonl").open("w") as handle:
        for item in results:
            handle.write(json.dumps(asdict(item)) + "\n")
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    (out / "REPORT.md").write_text(text)
