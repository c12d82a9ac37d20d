"""``handover actions``: action classification on the varied lab, for training and scoring.

- ``generate``: varied trials of a population → one labelled window per trial, in both
  input spaces (the wrench at the object and the raw joint torques), with each trial's
  families, as an ``.npz`` that ``handover train torque`` takes (``--inputs``).
- ``evaluate``: a model (and its early-decision model) on a population with named families
  on, through the service's own pipeline (services/torque_classifier/pipeline.py), scored
  per trial: six-class, receive-vs-not, receive estimates on acts that give nothing or
  while the arm moves, and the first receive estimate's delay after the true onset. Rates
  are printed with their Wilson 95 % intervals; ``-o`` writes ``trials.jsonl``,
  ``summary.json`` and ``REPORT.md``.
- ``fusion``: part A's fusion trials on the same population, played in real time over Zenoh
  through real torque_classifier, fingertip_detector and fusion processes
  (:mod:`tools.fusion_trials`); ``-o`` is required and receives the same three files and
  the services' logs.

``generate`` and ``evaluate`` run their trials in worker processes, faster than real time,
without Zenoh.
"""

import argparse
import json
import multiprocessing
import sys
import threading
import time
from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from common.motion import SETTLE_S
from common.process import install_stop_signals
from common.vocabulary import ACTION_LABELS, RECEIVE_ACTIONS
from sim.variation import FAMILIES
from tools import action_trials
from tools.action_trials import ONSET_RULE, TrialKey, TrialScore, rate, rate_row


def parse_indices(text: str) -> list[int] | None:
    """``0-49``, ``0,3`` …; ``sealed``: each subject at its sealed trial index (None)."""
    if text.strip() == "sealed":
        return None
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            first, last = part.split("-")
            out += range(int(first), int(last) + 1)
        elif part.strip():
            out.append(int(part))
    return out


def _pool(workers: int) -> Any:
    return multiprocessing.get_context("fork").Pool(workers)


# ---- generate -------------------------------------------------------------------------------
def generate(keys: list[TrialKey], out: Path, workers: int) -> dict[str, Any]:
    started = time.monotonic()
    with _pool(workers) as pool:
        rows = list(pool.imap(action_trials.training_windows, keys, chunksize=4))
    label_names = list(ACTION_LABELS)
    data: dict[str, Any] = {"label_names": np.array(label_names), "rate_hz": 40.0}
    missing: dict[str, Counter[str]] = {}
    for inputs in ("wrench", "torque"):
        missing[inputs] = Counter(row["label"] for row in rows if row[inputs] is None)
        items = [(row, row[inputs], row["label"]) for row in rows if row[inputs] is not None]
        items += [
            (row, row[f"{inputs}_motion"], "no-action")
            for row in rows
            if row[f"{inputs}_motion"] is not None
        ]
        data[f"{inputs}_windows"] = np.stack([w for _, w, _ in items]).astype(np.float32)
        data[f"{inputs}_labels"] = np.array([label_names.index(label) for *_, label in items])
        data[f"{inputs}_subjects"] = np.array([row["key"]["subject"] for row, *_ in items])
        data[f"{inputs}_families"] = np.array(
            [[f in row["key"]["families"] for f in FAMILIES] for row, *_ in items]
        )
        data[f"{inputs}_trials"] = np.array([TrialKey(**row["key"]).name for row, *_ in items])
        data[f"{inputs}_motion"] = np.array(
            [window is row[f"{inputs}_motion"] for row, window, _ in items]
        )
        data[f"{inputs}_onset_rule"] = json.dumps(ONSET_RULE.to_dict())
    data["families"] = np.array(FAMILIES)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **data)
    summary = {
        "trials": len(rows),
        "windows": {k: len(data[f"{k}_labels"]) for k in ("wrench", "torque")},
        "without_window": {k: dict(v) for k, v in missing.items()},
        "seconds": round(time.monotonic() - started, 1),
    }
    print(json.dumps(summary))
    return summary


# ---- evaluate -------------------------------------------------------------------------------
def _score(task: tuple[TrialKey, str, str | None]) -> TrialScore:
    key, model, early = task
    return action_trials.score(key, model, early, SETTLE_S)


def evaluate(
    keys: list[TrialKey], model: Path, early: Path | None, workers: int
) -> tuple[list[TrialScore], dict[str, Any]]:
    started = time.monotonic()
    tasks = [(key, str(model), str(early) if early else None) for key in keys]
    with _pool(workers) as pool:
        scores = list(pool.imap(_score, tasks, chunksize=4))
    summary = summarise(scores)
    summary["seconds"] = round(time.monotonic() - started, 1)
    summary["model"] = str(model)
    summary["early_model"] = str(early) if early else None
    return scores, summary


def summarise(scores: list[TrialScore]) -> dict[str, Any]:
    receiving = [s for s in scores if s.action in RECEIVE_ACTIONS]
    giving_nothing = [s for s in scores if s.action not in RECEIVE_ACTIONS]
    delays = [s.first_receive_ms for s in receiving if s.first_receive_ms is not None]
    per_action = {
        action: {
            "six_class": rate(sum(s.six_class_right for s in group), len(group)),
            "receive": rate(sum(s.receive_right for s in group), len(group)),
            "taken_for": dict(Counter(s.six_class for s in group)),
        }
        for action in ACTION_LABELS
        if (group := [s for s in scores if s.action == action])
    }
    return {
        "trials": len(scores),
        "six_class": rate(sum(s.six_class_right for s in scores), len(scores)),
        "receive_vs_not": rate(sum(s.receive_right for s in scores), len(scores)),
        "receive_estimates_on_acts_giving_nothing": sum(s.false_receives for s in giving_nothing),
        "trials_giving_nothing_with_a_receive": sum(s.false_receives > 0 for s in giving_nothing),
        "premature_receives_on_receiving_acts": sum(s.false_receives for s in receiving),
        "receive_estimates_while_moving": sum(s.receives_in_motion for s in scores),
        "receive_estimates_withheld_moving": sum(s.withheld_moving for s in scores),
        "first_receive_ms": {
            "median": float(np.median(delays)) if delays else None,
            "p90": float(np.percentile(delays, 90)) if delays else None,
            "count": len(delays),
        },
        "per_action": per_action,
    }


def report(summary: dict[str, Any], title: str, command: str) -> str:
    rows = [
        rate_row("six-class", summary["six_class"]),
        rate_row("receive-vs-not", summary["receive_vs_not"]),
    ]
    rows += [
        rate_row(f"{action}: six-class", value["six_class"])
        for action, value in summary["per_action"].items()
    ]
    delay = summary["first_receive_ms"]
    taken = {action: value["taken_for"] for action, value in summary["per_action"].items()}
    return f"""# {title}

Command: `{command}`

| measure | right | rate | Wilson 95 % |
|---|---|---|---|
{chr(10).join(rows)}

- receive estimates on acts that give nothing: {summary["receive_estimates_on_acts_giving_nothing"]}
  (in {summary["trials_giving_nothing_with_a_receive"]} trials); before the act on receiving
  trials: {summary["premature_receives_on_receiving_acts"]}
- receive estimates while the arm moved or settled: {summary["receive_estimates_while_moving"]}
  (withheld by the motion rule: {summary["receive_estimates_withheld_moving"]})
- first receive estimate after the true onset: median {delay["median"]} ms, p90
  {delay["p90"]} ms ({delay["count"]} receiving trials)
- what each action was taken for: {json.dumps(taken)}
"""


def write(out: Path, scores: list[TrialScore], summary: dict[str, Any], text: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with (out / "trials.jsonl").open("w") as handle:
        for item in scores:
            handle.write(json.dumps(asdict(item)) + "\n")
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    (out / "REPORT.md").write_text(text)


def run_fusion(keys: list[TrialKey], args: argparse.Namespace, title: str, command: str) -> int:
    """Part A's fusion trials (tools/fusion_trials.py); its report printed and written."""
    from tools import fusion_scoring, fusion_trials

    stop = threading.Event()
    install_stop_signals(stop)  # the trials under way end; the report covers those done
    results, context = fusion_trials.run(
        keys, args.out, robots=args.robots, camera_rate_hz=args.camera_rate,
        listen=args.listen, workers=args.workers, stop=stop,
    )  # fmt: skip
    summary = fusion_scoring.summarise(results)
    text = fusion_scoring.report(summary, context, title, command)
    print(text)
    fusion_scoring.write(args.out, results, {**summary, **context}, text)
    return 0 if len(results) == len(keys) else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="handover actions", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="verb", required=True)
    for verb in ("generate", "evaluate", "fusion"):
        p = sub.add_parser(verb)
        p.add_argument("--population", choices=sorted(action_trials.POPULATIONS))
        p.add_argument(
            "--indices",
            default="0",
            help="trial indices, e.g. 0-49 or 0,3; sealed: each subject's sealed index",
        )
        p.add_argument("--families", default="mix" if verb == "generate" else "all")
        p.add_argument("--subjects", type=int, default=None, help="only the first N subjects")
        p.add_argument("--workers", type=int, default=2)
        p.add_argument("-o", "--out", type=Path, required=verb != "evaluate")
    sub.choices["generate"].set_defaults(population="train")
    sub.choices["evaluate"].set_defaults(population="dev")
    sub.choices["evaluate"].add_argument("--model", type=Path, required=True)
    sub.choices["evaluate"].add_argument("--early-model", type=Path, default=None)
    fusion = sub.choices["fusion"]
    fusion.set_defaults(population="dev", workers=1)
    fusion.add_argument("--robots", type=int, default=2, help="played at once")
    fusion.add_argument("--camera-rate", type=float, default=15.0, help="frames a second")
    fusion.add_argument("--listen", default="tcp/127.0.0.1:7447", help="its own router's")
    args = parser.parse_args(argv)
    if args.population in action_trials.SEALED_POPULATIONS:
        parser.error(f"the {args.population} population runs only through bench/bench_actions.py")
    keys = action_trials.population(
        args.population, parse_indices(args.indices), args.families, args.subjects
    )
    if args.verb == "generate":
        generate(keys, args.out, args.workers)
        return 0
    command = "handover actions " + " ".join(sys.argv[2:] if argv is None else argv)
    if args.verb == "fusion":
        return run_fusion(keys, args, f"{args.population}, families {args.families}", command)
    scores, summary = evaluate(keys, args.model, args.early_model, args.workers)
    text = report(summary, f"{args.population}, families {args.families}", command)
    print(text)
    if args.out:
        write(args.out, scores, summary, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
