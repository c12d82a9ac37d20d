"""Action classification on the varied lab: what each family costs, models side by side,
and the sealed evaluation.

Parts (each prints its table and a ``RESULT`` line):

- ``lofo``: leave-one-family-out. For each family of sim/variation.py, a model trained on
  the training trials that had it off (``handover train torque --without-family``), scored
  on development trials (s01–s30) with that family alone on, beside the shipped model
  (trained on every family) on the same trials.
- ``compare``: on development trials with each family alone on and with all on: the shipped
  wrench FCN, the thesis's raw-torque FCN as committed (fcn.pt: one pose, a fixed onset
  rule), a raw-torque FCN trained on the varied trials (adaptive onset), and MiniRocket
  (aeon) on the wrench windows (window level: the held-out training subjects' windows).
- ``sealed``: the sealed population of the present round (tools/action_trials.py; round
  3: t601–t900; rounds 1 and 2 have been run) × six actions, one trial index per subject
  from its id, every family on, through the shipped models, once. It refuses to run on a
  working tree with changes (the report must name the commit that produced it) and writes
  ``docs/study/actions-sealed-<commit>/``. Run it once per model set; a figure from it
  is a result only if nothing was changed after it.
- ``fusion-sealed``: part A's fusion trials (tools/fusion_trials.py) on their own sealed
  population, f001–f170 × six actions (1020 trials), every family on, played in real time
  through the real torque_classifier, fingertip_detector and fusion processes, two robots at
  once (about 1 h 40 min here). The same rules as ``sealed``; it writes
  ``docs/study/fusion-sealed-<commit>/``.

Run: .venv/bin/python -m bench.bench_actions --part lofo|compare|sealed|fusion-sealed [--data …]
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench._harness import free_port, result, sealed_commit
from services.torque_classifier.service import (
    DEFAULT_EARLY_MODEL,
    DEFAULT_MODEL,
    THESIS_EARLY_MODEL,
    THESIS_MODEL,
)
from sim.variation import FAMILIES
from tools import action_trials, actions

ROOT = Path(__file__).resolve().parent.parent
COLUMNS = (
    "six-class [Wilson 95 %] | receive-vs-not | receive on nothing | receive moving | "
    "first receive, median ms"
)


def _train(data: Path, out: Path, inputs: str, early: bool, epochs: int, without: str | None):
    command = [
        sys.executable, "-m", "tools.cli", "train", "torque", "--data", str(data),
        "-o", str(out), "--inputs", inputs, "--epochs", str(epochs), "--threads", "2",
    ]  # fmt: skip
    if early:
        command += ["--early", "--early-confidence", "receive"]
    if without:
        command += ["--without-family", without]
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    model = out / "model.pt"
    if not model.is_file():
        raise RuntimeError(f"training wrote no model: {' '.join(command)}")
    return model


def _evaluate(families: str, model: Path, early: Path | None, subjects: int, indices: list[int]):
    keys = action_trials.population("dev", indices, families, subjects)
    _, summary = actions.evaluate(keys, model, early, workers=2)
    return summary


def _cells(summary: dict[str, Any]) -> str:
    six, receive = summary["six_class"], summary["receive_vs_not"]
    delay = summary["first_receive_ms"]["median"]
    wrong = summary["receive_estimates_on_acts_giving_nothing"]
    moving = summary["receive_estimates_while_moving"]
    return (
        f"{six['rate']:.3f} [{six['wilson95'][0]:.3f}, {six['wilson95'][1]:.3f}] | "
        f"{receive['rate']:.3f} [{receive['wilson95'][0]:.3f}, {receive['wilson95'][1]:.3f}] | "
        f"{wrong} | {moving} | {delay if delay is None else round(delay)}"
    )


def lofo(args: argparse.Namespace) -> None:
    started = time.monotonic()
    rows = [f"| family | model | {COLUMNS} |", "|---|---|---|---|---|---|---|"]
    costs = {}
    with tempfile.TemporaryDirectory() as folder:
        for family in FAMILIES:
            base = Path(folder) / family
            model = _train(args.data, base / "full", "wrench", False, args.epochs, family)
            early = _train(args.data, base / "early", "wrench", True, args.epochs, family)
            without = _evaluate(family, model, early, args.subjects, args.indices)
            shipped = _evaluate(
                family, DEFAULT_MODEL, DEFAULT_EARLY_MODEL, args.subjects, args.indices
            )
            rows.append(f"| {family} | trained without it | {_cells(without)} |")
            rows.append(f"| {family} | shipped (all families) | {_cells(shipped)} |")
            costs[family] = round(shipped["six_class"]["rate"] - without["six_class"]["rate"], 4)
            print("\n".join(rows[-2:]), flush=True)
    print("\n".join(rows))
    result(
        bench="bench_actions_lofo",
        minutes=round((time.monotonic() - started) / 60, 1),
        **{f"six_class_gain_{f}": v for f, v in costs.items()},
    )


def compare(args: argparse.Namespace) -> None:
    started = time.monotonic()
    models = {
        "wrench FCN (shipped)": (DEFAULT_MODEL, DEFAULT_EARLY_MODEL),
        "thesis raw-torque FCN (committed)": (THESIS_MODEL, THESIS_EARLY_MODEL),
    }
    with tempfile.TemporaryDirectory() as folder:
        if args.data is not None:
            base = Path(folder)
            models["raw-torque FCN, varied data"] = (
                _train(args.data, base / "torque", "torque", False, args.epochs, None),
                _train(args.data, base / "torque-early", "torque", True, args.epochs, None),
            )
        rows = [f"| families on | model | {COLUMNS} |", "|---|---|---|---|---|---|---|"]
        headline = {}
        for families in ["none", *FAMILIES, "all"]:
            for name, (model, early) in models.items():
                summary = _evaluate(families, model, early, args.subjects, args.indices)
                rows.append(f"| {families} | {name} | {_cells(summary)} |")
                print(rows[-1], flush=True)
                if families == "all":
                    headline[name] = summary["six_class"]["rate"]
    if args.data is not None:
        rows += ["", minirocket(args.data)]
    print("\n".join(rows))
    result(
        bench="bench_actions_compare",
        minutes=round((time.monotonic() - started) / 60, 1),
        **{k.split(" (")[0].replace(" ", "_"): v for k, v in headline.items()},
    )


def minirocket(data_path: Path) -> str:
    """MiniRocket on the wrench windows, the FCN's split (window level)."""
    from aeon.transformations.collection.convolution_based import MiniRocket
    from sklearn.linear_model import RidgeClassifierCV

    from services.torque_classifier.training import select_inputs

    data = select_inputs(dict(np.load(data_path)), "wrench")
    metrics = json.loads((DEFAULT_MODEL.parent / "wrench-metrics.json").read_text())
    subjects = metrics["subjects"]
    train = np.isin(data["subjects"], subjects["train"] + subjects["validation"])
    test = np.isin(data["subjects"], subjects["test"])
    windows, labels = data["windows"].astype(np.float64), data["labels"]
    rocket = MiniRocket(random_state=0)
    ridge = RidgeClassifierCV(alphas=np.logspace(-3, 3, 10))
    ridge.fit(rocket.fit_transform(windows[train]), labels[train])
    accuracy = float((ridge.predict(rocket.transform(windows[test])) == labels[test]).mean())
    return (
        f"Window level, held-out training subjects {subjects['test']} ({int(test.sum())} "
        f"windows): MiniRocket on the wrench windows {accuracy:.4f}; the wrench FCN "
        f"{metrics['test']['accuracy']:.4f}."
    )


def sealed(args: argparse.Namespace) -> None:
    commit, out = sealed_commit("actions")
    keys = action_trials.population("sealed", None, "all", args.subjects)
    subjects = action_trials.POPULATIONS["sealed"][: args.subjects]
    started = time.monotonic()
    scores, summary = actions.evaluate(keys, DEFAULT_MODEL, DEFAULT_EARLY_MODEL, workers=2)
    summary["commit"] = commit
    title = (
        f"Sealed evaluation at {commit[:7]}, round {action_trials.SEALED_ROUND}: "
        f"{subjects[0]}–{subjects[-1]}, every family on"
    )
    text = actions.report(summary, title, "python -m bench.bench_actions --part sealed")
    actions.write(out, scores, summary, text)
    print(text)
    result(
        bench="bench_actions_sealed",
        trials=summary["trials"],
        six_class=summary["six_class"]["rate"],
        receive=summary["receive_vs_not"]["rate"],
        receive_on_nothing=summary["receive_estimates_on_acts_giving_nothing"],
        receive_moving=summary["receive_estimates_while_moving"],
        first_receive_ms=summary["first_receive_ms"]["median"],
        minutes=round((time.monotonic() - started) / 60, 1),
    )


def fusion_sealed(args: argparse.Namespace) -> None:
    from tools import fusion_scoring, fusion_trials

    commit, out = sealed_commit("fusion")
    keys = action_trials.population("sealed-fusion", None, "all", args.subjects)
    subjects = action_trials.POPULATIONS["sealed-fusion"][: args.subjects]
    started = time.monotonic()
    logs = Path(tempfile.mkdtemp(prefix="fusion-sealed-logs-"))
    print(f"the services' logs: {logs}", flush=True)  # megabytes: kept out of docs/study
    results, context = fusion_trials.run(
        keys, logs, robots=args.robots, listen=f"tcp/127.0.0.1:{free_port()}"
    )
    summary = {**fusion_scoring.summarise(results), **context, "commit": commit}
    title = f"Part A's fusion trials, sealed, at {commit[:7]}: {subjects[0]}–{subjects[-1]}"
    text = fusion_scoring.report(
        summary, context, title, "python -m bench.bench_actions --part fusion-sealed"
    )
    fusion_scoring.write(out, results, summary, text)
    print(text)
    result(
        bench="bench_actions_fusion_sealed",
        trials=summary["trials"],
        success=summary["success"]["rate"],
        success_low=summary["success"]["wilson95"][0],
        false_releases=summary["false_releases"],
        release_ms=summary["release_after_onset_ms"]["median"],
        minutes=round((time.monotonic() - started) / 60, 1),
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument(
        "--part", choices=("lofo", "compare", "sealed", "fusion-sealed"), required=True
    )
    parser.add_argument("--robots", type=int, default=2, help="fusion-sealed: played at once")
    parser.add_argument("--data", type=Path, default=None, help="handover actions generate …")
    parser.add_argument("--subjects", type=int, default=None)
    parser.add_argument("--indices", default="0")
    parser.add_argument("--epochs", type=int, default=300)
    args = parser.parse_args()
    args.indices = actions.parse_indices(args.indices)
    if args.part == "lofo" and args.data is None:
        parser.error("--part lofo needs --data (the varied training set)")
    if args.part == "sealed":
        args.subjects = args.subjects or 300
    parts = {"lofo": lofo, "compare": compare, "sealed": sealed, "fusion-sealed": fusion_sealed}
    parts[args.part](args)


if __name__ == "__main__":
    main()
