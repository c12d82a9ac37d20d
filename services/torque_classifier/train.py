"""``handover train torque``: the FCN on onset windows, subjects left out, reproducibly.

Defaults are the thesis's (Table 3.4): Adam, learning rate 1e-4, batch 32, 500 epochs,
sparse categorical cross-entropy, a validation split of 0.2. Splits are by subject, never
within one: ``--test-subjects`` (default the last two) are held out for the report, and a
fifth of the remaining subjects validates (the epoch with the best validation accuracy is
kept). Seeded and deterministic on the CPU. Writes ``model.pt``, ``checkpoints/``,
``metrics.json``, ``training_curve.png``, ``confusion.png`` and ``MODEL_CARD.md``.
"""

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from services.torque_classifier.early import train_early
from services.torque_classifier.model import LAYOUTS, Classifier, arrange, build
from services.torque_classifier.report import plot_training, write_model_card
from services.torque_classifier.training import evaluate, fit, prepare, select_inputs


def train(
    data: dict[str, np.ndarray],
    out: Path,
    *,
    layout: str = "channels",
    epochs: int = 500,
    batch: int = 32,
    learning_rate: float = 1e-4,
    seed: int = 0,
    test_subjects: list[str] | None = None,
    validation_share: float = 0.2,
    checkpoint_every: int = 100,
    threads: int = 1,
    filters: tuple[int, ...] = (64, 64, 64),
    kernels: tuple[int, ...] = (3, 3, 3),
    quiet: bool = False,
    inputs: str = "torque",
) -> dict[str, Any]:
    """Train, keep the best validation epoch, report on the held-out subjects."""
    split = prepare(
        data,
        test_subjects,
        validation_share,
        seed,
        threads,
        layout=layout,
        filters=filters,
        kernels=kernels,
        inputs=inputs,
        name="fcn" if inputs == "torque" else f"fcn-{inputs}",
    )
    windows, labels, pick, config = split.windows, split.labels, split.pick, split.config
    training, validation, test = split.training, split.validation, split.test
    names = config.labels
    model = build(config)
    check = "validation" if pick["validation"].any() else "train"
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    best_epoch = [0]

    def keep_best(epoch: int) -> None:
        best_epoch[0] = epoch
        Classifier(model, config).save(out / "model.pt")

    def checkpoint(epoch: int) -> None:
        if epoch % checkpoint_every == 0 or epoch == epochs:
            Classifier(model, config).save(out / "checkpoints" / f"epoch_{epoch:04d}.pt")

    started = time.monotonic()
    history = fit(
        model,
        arrange(windows[pick["train"]], config),
        torch.from_numpy(labels[pick["train"]]),
        arrange(windows[pick[check]], config),
        torch.from_numpy(labels[pick[check]]),
        epochs=epochs,
        batch=batch,
        learning_rate=learning_rate,
        seed=seed,
        on_best=keep_best,
        on_epoch=checkpoint,
        quiet=quiet,
    )
    elapsed = time.monotonic() - started
    classifier = Classifier.load(out / "model.pt")
    result = evaluate(classifier, windows[pick["test"]], labels[pick["test"]])
    metrics = {
        "test": result,
        "best_validation_accuracy": history[best_epoch[0] - 1]["validation_accuracy"],
        "best_epoch": best_epoch[0],
        "subjects": {"train": training, "validation": validation, "test": test},
        "config": asdict(config),
        "hyper_parameters": {
            "epochs": epochs,
            "batch": batch,
            "learning_rate": learning_rate,
            "seed": seed,
            "optimiser": "Adam",
            "threads": threads,
        },
        "training_s": round(elapsed, 1),
        "history": history,
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    plot_training(history, result, names, out)
    write_model_card(metrics, out / "MODEL_CARD.md", data)
    return metrics


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="handover train torque",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--data", type=Path, required=True, help="from `handover dataset torque`")
    parser.add_argument("-o", "--out", type=Path, required=True)
    parser.add_argument("--layout", choices=LAYOUTS, default="channels")
    parser.add_argument("--epochs", type=int, default=500)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--lr", type=float, default=1e-4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--test-subjects", help="comma separated (default: the last two)")
    parser.add_argument("--validation", type=float, default=0.2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--early", action="store_true", help="the early-decision model")
    parser.add_argument(
        "--inputs",
        choices=("torque", "wrench"),
        default="torque",
        help="which input space of a varied-lab set (handover actions generate) to train on",
    )
    parser.add_argument(
        "--early-confidence",
        choices=("top", "receive"),
        default="top",
        help="what an early decision's confidence is: the top class, or receive-vs-not",
    )
    parser.add_argument(
        "--without-family",
        help="leave out the trials that had this family on (leave-one-family-out)",
    )
    args = parser.parse_args(argv)
    data = select_inputs(
        dict(np.load(args.data, allow_pickle=False)), args.inputs, args.without_family
    )
    test_subjects = args.test_subjects.split(",") if args.test_subjects else None
    if args.early:
        early = train_early(
            data,
            args.out,
            epochs=args.epochs,
            batch=args.batch,
            learning_rate=args.lr,
            seed=args.seed,
            threads=args.threads,
            test_subjects=test_subjects,
            validation_share=args.validation,
            inputs=args.inputs,
            confidence_kind=args.early_confidence,
        )
        report = early["test_early"]
        print(
            f"early decisions on {early['subjects']['test']}: accuracy "
            f"{report['decision_accuracy']:.4f}, median {report['decision_ms_median']:.0f} ms "
            f"after the onset (p90 {report['decision_ms_p90']:.0f} ms), threshold "
            f"{report['threshold']:.3f}; full window {report['full_window']['accuracy']:.4f}"
        )
        return 0
    metrics = train(
        data,
        args.out,
        layout=args.layout,
        epochs=args.epochs,
        batch=args.batch,
        learning_rate=args.lr,
        seed=args.seed,
        threads=args.threads,
        test_subjects=args.test_subjects.split(",") if args.test_subjects else None,
        validation_share=args.validation,
        inputs=args.inputs,
    )
    test = metrics["test"]
    print(
        f"held-out subjects {metrics['subjects']['test']}: accuracy {test['accuracy']:.4f}, "
        f"receive-vs-not {test['receive_accuracy']:.4f} ({test['windows']} windows); "
        f"best epoch {metrics['best_epoch']}; {metrics['training_s']} s → {args.out}"
    )
    for name, scores in test["per_class"].items():
        print(f"  {name:10s} precision {scores['precision']:.3f} recall {scores['recall']:.3f}")
    return 0
