"""The torque classifier's training library: subject splits, the training loop, evaluation.

Shared by ``handover train torque`` (:mod:`services.torque_classifier.train`), the
early-decision model (:mod:`services.torque_classifier.early`) and the UCR benchmark. The
live service never imports it (nor torch's optimisers or tqdm): inference needs only
:mod:`services.torque_classifier.model`.
"""

import json
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from common.vocabulary import RECEIVE_ACTIONS
from services.torque_classifier.model import Classifier, ModelConfig


def select_inputs(
    data: dict[str, np.ndarray], inputs: str = "torque", without_family: str | None = None
) -> dict[str, np.ndarray]:
    """A data set as training takes it (``windows``, ``labels``, ``subjects``, …).

    A varied-lab set (``handover actions generate``) holds both input spaces under prefixed
    names (``wrench_windows``, ``torque_windows``, …) and the families each trial had on;
    ``without_family`` keeps only the trials that had that family off. A set from
    ``handover dataset torque`` is taken as it is (joint torques, no families).
    """
    if f"{inputs}_windows" not in data:
        if inputs != "torque" or without_family is not None:
            raise ValueError(f"this data set has no {inputs} windows nor families")
        return data
    pick = np.ones(len(data[f"{inputs}_labels"]), dtype=bool)
    if without_family is not None:
        names = [str(f) for f in data["families"]]
        if without_family not in names:
            raise ValueError(f"family {without_family!r} is not one of {names}")
        pick = ~data[f"{inputs}_families"][:, names.index(without_family)]
    return {
        "windows": data[f"{inputs}_windows"][pick],
        "labels": data[f"{inputs}_labels"][pick],
        "subjects": data[f"{inputs}_subjects"][pick],
        "label_names": data["label_names"],
        "rate_hz": np.asarray(data.get("rate_hz", 40.0)),
        "onset_rule": data[f"{inputs}_onset_rule"],
    }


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
    receive = np.array([names[i] in RECEIVE_ACTIONS for i in range(len(names))])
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
