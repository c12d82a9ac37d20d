"""The adversarial scenario suite's report: its runs summarised per scenario, with Wilson
95 % intervals on the false releases and the receiving acts released, and the latency of each
receiving scenario; written as ``summary.json``, ``REPORT.md`` and ``runs.csv``
(``handover scenarios``, tools/scenarios.py; the world's runs of tools/scenario_world.py too).
"""

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from sim.scenarios import CATALOGUE, KEEP, NAMES
from tools.action_trials import wilson
from tools.lab_client import LET_GO_WAIT_S
from tools.scenario_play import PRE_S


def summarise(runs: list[Any], meta: dict[str, Any]) -> dict[str, Any]:
    per: dict[str, Any] = {}
    for name in NAMES:
        mine = [r for r in runs if r.scenario.name == name]
        if not mine:
            continue
        outcomes = [r.outcome for r in mine]
        latencies = [r.latency_ms for r in mine if r.latency_ms is not None]
        per[name] = {
            "expect": CATALOGUE[name][0],
            "what": CATALOGUE[name][2],
            "runs": len(mine),
            "correct": sum(r.correct for r in mine),
            "outcomes": {o: outcomes.count(o) for o in sorted(set(outcomes))},
            "latency_ms": _spread(latencies),
        }
    keep_runs = [r for r in runs if r.scenario.expect == KEEP]
    receiving = [r for r in runs if r.scenario.expect != KEEP]
    false = [r for r in runs if r.outcome in ("false release", "early release")]
    released = [r for r in receiving if r.outcome == "released"]
    lost = [r for r in runs if r.object_lost_s is not None]
    summary = {
        **meta,
        "runs": len(runs),
        "false_releases": len(false),
        "false_release_rate": _rate(len(false), len(runs)),
        "keep_runs": len(keep_runs),
        "receiving_runs": len(receiving),
        "receiving_released": _rate(len(released), len(receiving)),
        "latency_ms": _spread([r.latency_ms for r in released if r.latency_ms is not None]),
        "object_lost": {
            "runs": len(lost),
            "missed": sum(r.outcome == "missed" for r in lost),
            "released_before": sum(_released_before_lost(r) for r in lost),
        },
        "scenarios": per,
    }
    if meta.get("detector") == "real":
        summary["world"] = {
            "setups_repeated": sum(r.setups - 1 for r in runs),
            "releases_not_acted_on": sum(not r.let_go for r in runs),
        }
    return summary


def _released_before_lost(run: Any) -> bool:
    """A release that reached the player before the simulated grasp lost the object."""
    lost = run.object_lost_s
    if lost is None or run.release_wall_ns is None or not run.started_wall_ns:
        return False
    return run.release_wall_ns - run.started_wall_ns < (PRE_S + lost) * 1e9


def _rate(successes: int, trials: int) -> dict[str, Any]:
    low, high = wilson(successes, trials)
    share = successes / trials if trials else 0.0
    return {
        "count": successes,
        "of": trials,
        "rate": round(share, 4),
        "wilson95": [round(low, 4), round(high, 4)],
    }


def _spread(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    array = np.asarray(values)
    return {
        "p50": round(float(np.percentile(array, 50)), 1),
        "p90": round(float(np.percentile(array, 90)), 1),
        "max": round(float(array.max()), 1),
    }


def report(summary: dict[str, Any]) -> str:
    false, received = summary["false_release_rate"], summary["receiving_released"]
    if summary["detector"] == "real":
        seen = (
            "The world renders every frame (random looks) and the real fingertip detector "
            "judges them; the whole pipeline runs, one robot in real time."
        )
    else:
        seen = (
            "The detector is played as seeing a wrapped hand in every frame (the worst case "
            "for vision); the torques are the simulated lab's, through the real "
            "torque_classifier and fusion."
        )
    lines = [
        "# Adversarial scenarios",
        "",
        f"Population **{summary['population']}** ({summary.get('subjects', '')}), "
        f"policy **{summary['policy']}**, "
        f"{summary['runs']} runs on {summary['robots']} robot(s), at {summary['commit']}"
        + (f", fusion given `{' '.join(summary['fusion_args'])}`" if summary["fusion_args"] else "")
        + (", a wrist F/T sensor read by the push guard" if summary.get("wrist_sensor") else "")
        + f". {seen}",
        "",
        f"- **False releases:** {false['count']} of {false['of']} runs "
        f"(Wilson 95 % [{false['wilson95'][0]:.4f}, {false['wilson95'][1]:.4f}]); target 0 "
        "in ≥ 500.",
        f"- **Receiving acts released:** {received['count']} of {received['of']} "
        f"({100 * received['rate']:.1f} %, Wilson 95 % [{received['wilson95'][0]:.3f}, "
        f"{received['wilson95'][1]:.3f}]); target ≥ 99 %.",
    ]
    if summary["detector"] != "real":
        lost = summary["object_lost"]
        lines.append(
            f"- **Object lost by the simulated grasp:** {lost['runs']} run(s) (the pads' force "
            "fell under the grasp's minimum, as in the swing of a wrist that a push "
            f"overpowered); {lost['missed']} of them missed, {lost['released_before']} "
            "released before it. They are scored as they came out."
        )
    else:
        world = summary["world"]
        lines.append(
            f"- **Set-ups done again:** {world['setups_repeated']} (a reset whose grasp did "
            "not close, or whose fusion did not reach holding); **release decisions the "
            f"gripper did not act on within {LET_GO_WAIT_S:.0f} s:** "
            f"{world['releases_not_acted_on']}."
        )
    if summary["late_samples"] is not None:
        lines.append(
            f"- **Player late samples:** {summary['late_samples']} (samples that went out "
            "over 50 ms late; nonzero means the machine could not carry the player)."
        )
    lines += [
        "",
        "| scenario | expect | runs | correct | outcomes | latency p50 / p90 / max (ms) |",
        "|---|---|---|---|---|---|",
    ]
    for name, row in summary["scenarios"].items():
        outcomes = ", ".join(f"{k} {v}" for k, v in row["outcomes"].items())
        spread = row["latency_ms"]
        latency = f"{spread['p50']} / {spread['p90']} / {spread['max']}" if spread else "–"
        lines.append(
            f"| {name}: {row['what']} | {row['expect']} | {row['runs']} | {row['correct']} "
            f"| {outcomes} | {latency} |"
        )
    lines += [
        "",
        "Latency: from the first joint-state sample of the receiving act's force to the "
        "release decision's arrival at the player (with the real detector: the decision's "
        "stamp less the act's onset, on the world's clock). `early release`: a release "
        "before the receiving act began; `false release`: any release in a keep scenario.",
        "",
    ]
    return "\n".join(lines)


def write(runs: list[Any], summary: dict[str, Any], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "REPORT.md").write_text(report(summary))
    with (out / "runs.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(
            [
                "scenario",
                "subject",
                "index",
                "robot",
                "acts",
                "expect",
                "outcome",
                "latency_ms",
                "reason",
                "estimates",
                "object_lost_s",
            ]
        )
        for r in runs:
            s = r.scenario
            latency = "" if r.latency_ms is None else f"{r.latency_ms:.1f}"
            writer.writerow(
                [
                    s.name,
                    s.subject,
                    s.index,
                    r.robot,
                    s.acts,
                    s.expect,
                    r.outcome,
                    latency,
                    r.release_reason or " | ".join(r.keeps),
                    "; ".join(r.estimates),
                    "" if r.object_lost_s is None else f"{r.object_lost_s:.3f}",
                ]
            )
