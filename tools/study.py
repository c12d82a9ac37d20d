"""Scoring and reporting of ``handover experiment`` (pure apart from writing the report).

Success follows LAB.md §5: no-action, bump and push succeed when the robot never released;
hold, pull and pull-up when it released and the receiver has the object (not dropped).
Part A's table has the thesis's layout (Table 4.2: s/f per action and controller, then
totals and rates, Table 4.3) with the thesis's figures beside ours. Part B compares the
objective measures of T, T+V, F and F+V pairwise over subjects (each subject's mean),
with the paired t-test and the Wilcoxon signed-rank test, as the thesis's Tables 4.5–4.6.
"""

import csv
import json
import statistics
from pathlib import Path
from typing import Any

from common import schemas, vocabulary

PART_A_POLICIES = vocabulary.POLICIES
RECEIVE = vocabulary.RECEIVE_ACTIONS
# Thesis Table 4.2 (successes of 30 per action); force controllers were not in part A.
THESIS_PART_A = {
    "torque": {"no-action": 30, "bump": 25, "push": 27, "hold": 24, "pull": 28, "pull-up": 28},
    "vision": {"no-action": 30, "bump": 28, "push": 0, "hold": 28, "pull": 30, "pull-up": 26},
    "fusion": {"no-action": 30, "bump": 30, "push": 29, "hold": 29, "pull": 30, "pull-up": 29},
}
SHORT = {"torque": "T", "fusion": "T+V", "force": "F", "force+vision": "F+V", "vision": "V"}
PAIRS = (
    ("torque", "fusion"),
    ("force", "force+vision"),
    ("force", "torque"),
    ("force+vision", "fusion"),
)
MEASURES = {
    "latency_ms": "decision latency from the true onset (ms)",
    "peak_force_n": "receiver's peak force before release (N)",
    "pull_impulse_ns": "pull impulse before release (N·s)",
}


def score(
    policy: str,
    subject: str,
    action: str,
    index: int,
    info: dict[str, Any],
    result: dict[str, Any],
    decisions: list[schemas.ReleaseDecision],
) -> dict[str, Any]:
    # A release decision counts even if the hand had not let go when the trial was scored.
    released = result.get("released_ns") is not None or any(d.release for d in decisions)
    holder = result.get("object", "robot")
    success = released and holder == "human" if action in RECEIVE else not released
    outcome = {"robot": "kept", "human": "taken", "falling": "dropped", "dropped": "dropped"}
    first_release = next((d for d in decisions if d.release), None)
    shown = first_release or (decisions[-1] if decisions else None)
    onset = info.get("onset_ns")
    latency = None
    if first_release is not None and onset is not None:
        latency = round((first_release.stamp_ns - onset) / 1e6, 1)
    return {
        "policy": policy,
        "subject": subject,
        "action": action,
        "index": index,
        "success": success,
        "released": released,
        "outcome": outcome.get(holder, holder),
        "latency_ms": latency,
        "policy_latency_ms": first_release.latency_ms if first_release else None,
        "peak_force_n": result.get("peak_force_n"),
        "pull_impulse_ns": result.get("pull_impulse_ns"),
        "decisions": len(decisions),
        # Before the true onset (negative) says an onset was found where the subject had not
        # yet acted: the window read then is not the act's.
        "decided_after_onset_ms": (
            round((shown.stamp_ns - onset) / 1e6, 1)
            if shown is not None and onset is not None
            else None
        ),
        "reason": shown.reason if shown is not None else "no decision published",
    }


def progress_line(row: dict[str, Any], done: int, total: int) -> str:
    mark = "ok  " if row["success"] else "FAIL"
    latency = f"{row['latency_ms']:.0f} ms" if row["latency_ms"] is not None else "-"
    return (
        f"[{done:4d}/{total}] {mark} {row['policy']:<12} {row['subject']} {row['action']:<9} "
        f"{row['outcome']:<7} {latency:>7}  {row['reason'][:90]}"
    )


def note_fusion_status(rows: list[dict[str, Any]], policy: str, status: dict[str, Any]) -> None:
    """Keep fusion's own overhead figures with the policy's last trial."""
    for row in reversed(rows):
        if row["policy"] == policy:
            row["fusion_overhead_ms_p99"] = status.get("overhead_ms_p99")
            row["fusion_processing_ms_p99"] = status.get("processing_ms_p99")
            return


def _tally(rows: list[dict[str, Any]], policy: str, action: str) -> tuple[int, int]:
    mine = [r for r in rows if r["policy"] == policy and r["action"] == action]
    wins = sum(r["success"] for r in mine)
    return wins, len(mine) - wins


def part_a_table(rows: list[dict[str, Any]], policies: list[str]) -> str:
    head = "| action | trials | " + " | ".join(f"{p} s/f" for p in policies)
    thesis = [p for p in policies if p in THESIS_PART_A]
    head += "".join(f" | thesis {p} s/f" for p in thesis) + " |"
    lines = [head, "|" + "---|" * (2 + len(policies) + len(thesis))]
    for action in vocabulary.ACTION_LABELS:
        trials = len([r for r in rows if r["action"] == action and r["policy"] == policies[0]])
        cells = ["{}/{}".format(*_tally(rows, p, action)) for p in policies]
        cells += [f"{THESIS_PART_A[p][action]}/{30 - THESIS_PART_A[p][action]}" for p in thesis]
        lines.append(f"| {action} | {trials} | " + " | ".join(cells) + " |")
    totals = []
    for p in policies:
        mine = [r for r in rows if r["policy"] == p]
        wins = sum(r["success"] for r in mine)
        totals.append(f"**{wins} ({100 * wins / max(len(mine), 1):.1f} %)**")
    totals += [
        f"{sum(THESIS_PART_A[p].values())} ({100 * sum(THESIS_PART_A[p].values()) / 180:.0f} %)"
        for p in thesis
    ]
    trials = len([r for r in rows if r["policy"] == policies[0]])
    lines.append(f"| **total** | {trials} | " + " | ".join(totals) + " |")
    return "\n".join(lines)


def _latency_summary(rows: list[dict[str, Any]], policies: list[str]) -> str:
    lines = [
        "| policy | releases | latency from true onset: median | p90 | max | "
        "false releases (no-action, bump, push) |",
        "|---|---|---|---|---|---|",
    ]
    for p in policies:
        mine = [r for r in rows if r["policy"] == p]
        values = sorted(r["latency_ms"] for r in mine if r["latency_ms"] is not None)
        false = sum(r["released"] for r in mine if r["action"] not in RECEIVE)
        if values:
            median = statistics.median(values)
            p90 = values[min(len(values) - 1, int(0.9 * len(values)))]
            figures = f"{median:.0f} ms | {p90:.0f} ms | {values[-1]:.0f} ms"
        else:
            figures = "- | - | -"
        lines.append(f"| {p} | {len(values)} | {figures} | {false} |")
    return "\n".join(lines)


def _per_subject(rows: list[dict[str, Any]], policy: str, measure: str) -> dict[str, float]:
    values: dict[str, list[float]] = {}
    for r in rows:
        if r["policy"] == policy and r[measure] is not None and r["released"]:
            values.setdefault(r["subject"], []).append(float(r[measure]))
    return {s: statistics.fmean(v) for s, v in values.items()}


def part_b_tables(rows: list[dict[str, Any]], policies: list[str]) -> str:
    from scipy import stats

    out = []
    for measure, words in MEASURES.items():
        out += [
            f"### {words}",
            "",
            "| controller | Min | 1st Qu. | Median | Mean | 3rd Qu. | Max |",
            "|---|---|---|---|---|---|---|",
        ]
        for p in policies:
            values = sorted(
                float(r[measure])
                for r in rows
                if r["policy"] == p and r[measure] is not None and r["released"]
            )
            if len(values) < 2:
                out.append(f"| {SHORT.get(p, p)} | " + " | ".join(["-"] * 6) + " |")
                continue
            q1, q2, q3 = statistics.quantiles(values, n=4)
            cells = [values[0], q1, q2, statistics.fmean(values), q3, values[-1]]
            out.append(f"| {SHORT.get(p, p)} | " + " | ".join(f"{v:.3g}" for v in cells) + " |")
        out += [
            "",
            "| pair | subjects | mean difference | paired t | p (t-test) | "
            "Wilcoxon V | p (Wilcoxon) |",
            "|---|---|---|---|---|---|---|",
        ]
        for a, b in PAIRS:
            if a not in policies or b not in policies:
                continue
            first, second = _per_subject(rows, a, measure), _per_subject(rows, b, measure)
            common = sorted(set(first) & set(second))
            x = [first[s] for s in common]
            y = [second[s] for s in common]
            label = f"{SHORT[a]} vs {SHORT[b]}"
            if len(common) < 2 or all(abs(u - v) < 1e-12 for u, v in zip(x, y, strict=True)):
                out.append(f"| {label} | {len(common)} | - | - | - | - | - |")
                continue
            t = stats.ttest_rel(x, y)
            w = stats.wilcoxon(x, y)
            diff = statistics.fmean(u - v for u, v in zip(x, y, strict=True))
            out.append(
                f"| {label} | {len(common)} | {diff:.3g} | {t.statistic:.3f} | "
                f"{t.pvalue:.3g} | {w.statistic:.1f} | {w.pvalue:.3g} |"
            )
        out.append("")
    success = [
        "| controller | receivings | released and taken | dropped | kept |",
        "|---|---|---|---|---|",
    ]
    for p in policies:
        mine = [r for r in rows if r["policy"] == p]
        success.append(
            f"| {SHORT.get(p, p)} | {len(mine)} | {sum(r['outcome'] == 'taken' for r in mine)}"
            f" | {sum(r['outcome'] == 'dropped' for r in mine)}"
            f" | {sum(r['outcome'] == 'kept' for r in mine)} |"
        )
    return "\n".join([*success, "", *out])


def plot(out: Path, part: str, rows: list[dict[str, Any]], policies: list[str]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = out / "report.png"
    if part == "a":
        figure, axis = plt.subplots(figsize=(9, 4))
        width = 0.8 / len(policies)
        for i, p in enumerate(policies):
            rates = []
            for action in vocabulary.ACTION_LABELS:
                wins, fails = _tally(rows, p, action)
                rates.append(100 * wins / max(wins + fails, 1))
            positions = [j + i * width for j in range(len(vocabulary.ACTION_LABELS))]
            axis.bar(positions, rates, width, label=p)
        axis.set_xticks([j + 0.4 - width / 2 for j in range(len(vocabulary.ACTION_LABELS))])
        axis.set_xticklabels(vocabulary.ACTION_LABELS)
        axis.set_ylabel("success (%)")
        axis.set_ylim(0, 105)
        axis.legend(loc="lower left", fontsize=8)
        axis.set_title("Part A: success per action and policy")
    else:
        figure, axes = plt.subplots(1, len(MEASURES), figsize=(12, 4))
        for axis, (measure, words) in zip(axes, MEASURES.items(), strict=True):
            data = [
                [
                    float(r[measure])
                    for r in rows
                    if r["policy"] == p and r[measure] is not None and r["released"]
                ]
                or [0.0]
                for p in policies
            ]
            axis.boxplot(data, tick_labels=[SHORT.get(p, p) for p in policies])
            axis.set_title(words, fontsize=9)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


OVERHEAD_NOTE = (
    "Fusion's own timing, p99 over its decisions. *Processing* is fusion's work: from the "
    "arrival of the input that decided to the decision's publication; it is the pipeline's "
    "figure. *Stamp → decision* runs from the newest evidence's acquisition stamp to the "
    "publication, on the wall clock: it adds the classifier's and the detector's work and "
    "the transport, and here also the simulated world's lag. The world stamps its sensors "
    "on its own clock, anchored to the wall clock at each reset, and on a machine short of "
    "CPU it runs below real time within a trial, so its stamps fall behind the wall clock by "
    "hundreds of milliseconds: that lag is the world's, not the pipeline's. The pipeline's "
    "own stamp → decision figure, with sensors on time, is `bench/bench_fusion.py`'s "
    "(p99 5.2 ms on this machine; docs/measured.md)."
)


def write_report(
    out: Path,
    part: str,
    rows: list[dict[str, Any]],
    policies: list[str],
    elapsed_s: float,
    conditions: str = "",
) -> str:
    """Write report.md, trials.csv, summary.json and the plot; ``conditions`` (the lab's
    looks, hands and object) heads the report. Returns the report's body."""
    columns = list(rows[0]) if rows else ["policy"]
    extra = sorted({k for r in rows for k in r} - set(columns))
    with open(out / "trials.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=columns + extra)
        writer.writeheader()
        writer.writerows(rows)
    subjects = len({r["subject"] for r in rows})
    if part == "a":
        body = (
            f"## Part A: {subjects} subjects × 6 actions per policy\n\n"
            + part_a_table(rows, policies)
            + "\n\n"
            + _latency_summary(rows, policies)
        )
    else:
        body = f"## Part B: {subjects} subjects, receivings per policy\n\n" + part_b_tables(
            rows, policies
        )
    overhead = {
        r["policy"]: (r.get("fusion_overhead_ms_p99"), r.get("fusion_processing_ms_p99"))
        for r in rows
        if "fusion_overhead_ms_p99" in r
    }
    lines = [f"| {p} | {o} ms | {q} ms |" for p, (o, q) in overhead.items()]
    if lines:
        body += (
            "\n\n"
            + OVERHEAD_NOTE
            + (
                "\n\n| policy | stamp → decision p99 | processing p99 |\n|---|---|---|\n"
                + "\n".join(lines)
            )
        )
    plot_path = plot(out, part, rows, policies)
    text = (
        f"# handover experiment, part {part.upper()}\n\n{len(rows)} trials in "
        f"{elapsed_s / 60:.1f} min. Success per LAB.md §5. Recordings: one MCAP per trial "
        f"under `<policy>/`. Plot: `{plot_path.name}`. Every trial: `trials.csv`.\n\n"
        + (f"The lab: {conditions}.\n\n" if conditions else "")
        + f"{body}\n"
    )
    (out / "report.md").write_text(text)
    (out / "summary.json").write_text(
        json.dumps(
            {
                "part": part,
                "trials": len(rows),
                "elapsed_s": round(elapsed_s, 1),
                "conditions": conditions,
                "success": {
                    p: sum(r["success"] for r in rows if r["policy"] == p) for p in policies
                },
                "false_releases": {
                    p: sum(
                        r["released"]
                        for r in rows
                        if r["policy"] == p and r["action"] not in RECEIVE
                    )
                    for p in policies
                },
            },
            indent=1,
        )
    )
    return body
