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
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from services.torque_classifier.model import LAYOUTS, Classifier, ModelConfig, arrange, build
from services.torque_classifier.report import plot_training, write_model_card

RECEIVE = ("hold", "pull", "pull-up")


def split_subjects(
    subjects: np.ndarray, test: list[str] | None, validation_share: float, seed: int
) -> tuple[list[str], list[str], list[str]]:
    everyone = sorted(set(subjects.tolist()))
    test = test or everyone[-2:]
    unknown = set(test) - set(everyone)
    if unknown:
        raise ValueError(f"test subjects {sorted(unknown)} are not in the dataset")
    rest = [s for s in everyone if s not in test]
    rng = np.random.default_rng(seed)
    count = max(1, round(validation_share * len(rest))) if len(rest) > 1 else 0
    validation = sorted(rng.choice(rest, size=count, replace=False).tolist()) if count else []
    training = [s for s in rest if s not in validation]
    return training, validation, sorted(test)


def evaluate(classifier: Classifier, windows: np.ndarray, labels: np.ndarray) -> dict[str, Any]:
    names = classifier.config.labels
    predicted = classifier.probabilities(windows).argmax(axis=1)
    confusion = np.zeros((len(names), len(names)), dtype=int)
    for truth, guess in zip(labels, predicted, strict=True):
        confusion[truth, guess] += 1
    per_class = {}
    for index, name in enumerate(names):
        true_positive = confusion[index, index]
        precision = true_positive / max(confusion[:, index].sum(), 1)
        recall = true_positive / max(confusion[index].sum(), 1)
        per_class[name] = {
            "precision": round(float(precision), 4),
            "recall": round(float(recall), 4),
            "support": int(confusion[index].sum()),
        }
    receive = np.array([names[i] in RECEIVE for i in range(len(names))])
    return {
        "accuracy": round(float((predicted == labels).mean()), 4),
        "receive_accuracy": round(float((receive[predicted] == receive[labels]).mean()), 4),
        "per_class": per_class,
        "confusion": confusion.tolist(),
        "windows": len(labels),
    }


@dataclass
class Split:
    """A data set cut by subject, and the model configuration its training part implies."""

    windows: np.ndarray
    labels: np.ndarray
    pick: dict[str, np.ndarray]
    training: list[str]
    validation: list[str]
    test: list[str]
    config: ModelConfig


def prepare(
    data: dict[str, np.ndarray],
    test_subjects: list[str] | None,
    validation_share: float,
    seed: int,
    threads: int,
    **config: Any,
) -> Split:
    """Seed torch, split by subject, and scale each joint by its training spread."""
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(threads)
    windows, labels, subjects = data["windows"], data["labels"], data["subjects"]
    training, validation, test = split_subjects(subjects, test_subjects, validation_share, seed)
    groups = (("train", training), ("validation", validation), ("test", test))
    pick = {name: np.isin(subjects, group) for name, group in groups}
    model_config = ModelConfig(
        labels=[str(n) for n in data["label_names"]],
        joint_scale=(windows[pick["train"]].std(axis=(0, 2)) + 1e-3).tolist(),
        rate_hz=float(data.get("rate_hz", 40.0)),
        window=windows.shape[2],
        onset=json.loads(str(data["onset_rule"])) if "onset_rule" in data else None,
        **config,
    )
    return Split(windows, labels, pick, training, validation, test, model_config)


def fit(
    model: nn.Module,
    x_train: torch.Tensor,
    y_train: torch.Tensor,
    x_check: torch.Tensor,
    y_check: torch.Tensor,
    *,
    epochs: int,
    batch: int,
    learning_rate: float,
    seed: int,
    select: str = "validation",
    plateau: tuple[float, int, float] | None = None,
    on_best: Any = None,
    on_epoch: Any = None,
    augment: Any = None,
    quiet: bool = False,
) -> list[dict[str, float]]:
    """The training loop every model here uses: Adam, cross-entropy, seeded shuffles.

    ``select`` keeps the epoch with the best ``validation`` accuracy (ties: lower loss) or
    the lowest ``train_loss`` (Fawaz et al.'s rule); ``on_best(epoch)`` is called for it.
    ``plateau`` = (factor, patience, minimum) halves the learning rate when the training
    loss stalls, as Fawaz et al. did. ``augment(batch, generator)`` may transform each
    training batch (the early-decision model crops it to a random prefix).
    """
    if select not in ("validation", "train_loss"):
        raise ValueError("select must be validation or train_loss")
    optimiser = torch.optim.Adam(model.parameters(), lr=learning_rate)
    scheduler = (
        torch.optim.lr_scheduler.ReduceLROnPlateau(
            optimiser, factor=plateau[0], patience=plateau[1], min_lr=plateau[2]
        )
        if plateau
        else None
    )
    loss_function = nn.CrossEntropyLoss()
    generator = torch.Generator().manual_seed(seed)
    history: list[dict[str, float]] = []
    best: tuple[float, float] | None = None
    for epoch in tqdm(range(1, epochs + 1), desc="epochs", unit="epoch", disable=quiet):
        model.train()
        order = torch.randperm(len(x_train), generator=generator)
        total, correct, seen = 0.0, 0, 0
        for start in range(0, len(order), batch):
            index = order[start : start + batch]
            if len(index) < 2:  # batch norm needs two
                continue
            optimiser.zero_grad()
            inputs = x_train[index] if augment is None else augment(x_train[index], generator)
            logits = model(inputs)
            loss = loss_function(logits, y_train[index])
            loss.backward()
            optimiser.step()
            total += loss.item() * len(index)
            correct += int((logits.argmax(1) == y_train[index]).sum())
            seen += len(index)
        model.eval()
        with torch.no_grad():
            logits = model(x_check)
            check_loss = float(loss_function(logits, y_check))
            check_accuracy = float((logits.argmax(1) == y_check).float().mean())
        train_loss = total / max(seen, 1)
        if scheduler is not None:
            scheduler.step(train_loss)
        history.append(
            {
                "epoch": epoch,
                "train_loss": train_loss,
                "train_accuracy": correct / max(seen, 1),
                "validation_loss": check_loss,
                "validation_accuracy": check_accuracy,
            }
        )
        score = (check_accuracy, -check_loss) if select == "validation" else (-train_loss, 0.0)
        if best is None or score > best:
            best = score
            if on_best is not None:
                on_best(epoch)
        if on_epoch is not None:
            on_epoch(epoch)
    return history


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
    args = parser.parse_args(argv)
    data = dict(np.load(args.data, allow_pickle=False))
    test_subjects = args.test_subjects.split(",") if args.test_subjects else None
    if args.early:
        from services.torque_classifier.early import train_early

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
