"""What a training run leaves for people: its curves, its confusion matrix, its model card."""

from pathlib import Path
from typing import Any

import numpy as np


def onset_rule(data: dict[str, Any]) -> str:
    """The data set's onset rule in words, for the card."""
    import json

    if "onset_rule" not in data:
        return "ε = 5 N·m/s over 75 ms on every joint (a data set built before per-joint rules)"
    rule = json.loads(str(data["onset_rule"]))
    if rule.get("kind") == "adaptive":
        return (
            f"adaptive (onset.py's AdaptiveRule on the joint torques): z = {rule['z']} times "
            f"each slope's running RMS over {rule['memory']} quiet samples, floors "
            f"{rule['short_floor'][0]} and {rule['long_floor'][0]} N·m/s"
        )
    source = str(data.get("onset_rule_source", "calibrated"))
    short = ", ".join(f"{e:.2f}" for e in rule["short_eps"])
    long = ", ".join(f"{e:.2f}" for e in rule["long_eps"])
    return (
        f"({source}): per-joint slope thresholds over {rule['short']} samples {short} N·m/s, "
        f"over {rule['long']} samples {long} N·m/s"
    )


def plot_training(history: list[dict], result: dict, labels: list[str], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (loss_axis, accuracy_axis) = plt.subplots(1, 2, figsize=(10, 4))
    epochs = [h["epoch"] for h in history]
    loss_axis.plot(epochs, [h["train_loss"] for h in history], label="training")
    loss_axis.plot(epochs, [h["validation_loss"] for h in history], label="validation")
    loss_axis.set(xlabel="epoch", ylabel="cross-entropy", title="loss")
    accuracy_axis.plot(epochs, [h["train_accuracy"] for h in history], label="training")
    accuracy_axis.plot(epochs, [h["validation_accuracy"] for h in history], label="validation")
    accuracy_axis.set(xlabel="epoch", ylabel="accuracy", title="accuracy", ylim=(0, 1.01))
    for axis in (loss_axis, accuracy_axis):
        axis.legend()
        axis.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(out / "training_curve.png", dpi=110)
    plt.close(figure)
    confusion = np.asarray(result["confusion"])
    figure, axis = plt.subplots(figsize=(6, 5))
    axis.imshow(confusion, cmap="Blues")
    for (row, column), count in np.ndenumerate(confusion):
        axis.text(
            column,
            row,
            str(count),
            ha="center",
            va="center",
            color="white" if count > confusion.max() / 2 else "black",
        )
    axis.set(
        xticks=range(len(labels)),
        yticks=range(len(labels)),
        xlabel="predicted",
        ylabel="true",
        title=f"held-out subjects: accuracy {result['accuracy']:.3f}",
    )
    axis.set_xticklabels(labels, rotation=30)
    axis.set_yticklabels(labels)
    figure.tight_layout()
    figure.savefig(out / "confusion.png", dpi=110)
    plt.close(figure)


def write_model_card(metrics: dict[str, Any], path: Path, data: dict[str, np.ndarray]) -> None:
    """What a user must know before trusting the model, from its own metrics."""
    test, config = metrics["test"], metrics["config"]
    rows = "\n".join(
        f"| {name} | {scores['precision']:.3f} | {scores['recall']:.3f} | {scores['support']} |"
        for name, scores in test["per_class"].items()
    )
    hyper = metrics["hyper_parameters"]
    wrench = config.get("inputs", "torque") == "wrench"
    what = (
        "the wrench the receiver applies at the object (6 channels: force and moment in the "
        "handover frame, estimated through pinocchio at the live pose: `wrench.py`)"
        if wrench
        else "joint torques (7 channels)"
    )
    source = (
        "varied-lab trials (`handover actions generate`: the dataset subjects d01–d10, every "
        "family of sim/variation.py on in 60 % of the trials, each drawn per trial)"
        if wrench or "families" in data
        else "the simulated lab's batch collection (`handover collect --batch`: LAB.md §6's 10 "
        "dataset subjects × 6 actions × 100 trials)"
    )
    limits = (
        "Trained on the simulated lab only, varied as sim/variation.py says (poses, contact, "
        "acts, structure, sensing, model mismatch, objects); a real arm's data may differ in "
        "ways those families do not cover. Windows come only from detected onsets."
        if wrench
        else "Trained and tested in the handover configuration only, in the simulated lab, with "
        "the power grasp of the training data; a real arm's torques, another pose or another "
        "object need data of their own. Windows come only from detected onsets: an act too "
        "gentle to cross the onset rule's thresholds yields no window at all."
    )
    path.write_text(f"""# Model card: {config["name"]} ({config["layout"]} layout)

The thesis's FCN (LAB.md §6) classifying the receiver's action from 1 s of {what}.

- **Input**: 1 s after the onset at {config["rate_hz"]:.0f} Hz ({config["window"]} samples ×
  {len(config["joint_scale"])} channels), the value at the onset removed, each channel divided
  by its training spread ({", ".join(f"{v:.3f}" for v in config["joint_scale"])}); layout
  `{config["layout"]}`.
- **Data**: {len(data["labels"])} windows from {source}, onset rule {onset_rule(data)}. Data
  seed: nothing but names (a subject's traits, a trial's act, its lab and its sensors' noise
  all come from SHA-256 of names), so the same command gives the same bytes.
- **Subjects**: trained on {", ".join(metrics["subjects"]["train"])}; validated on
  {", ".join(metrics["subjects"]["validation"])} (epoch {metrics["best_epoch"]} kept); tested on
  {", ".join(metrics["subjects"]["test"])}, whom it never saw.
- **Training**: Adam, learning rate {hyper["learning_rate"]}, batch {hyper["batch"]},
  {hyper["epochs"]} epochs, seed {hyper["seed"]}, {hyper["threads"]} thread(s), deterministic;
  {metrics["training_s"]:.0f} s.

## Held-out subjects

Accuracy **{test["accuracy"]:.4f}** over {test["windows"]} windows; receive (hold, pull,
pull-up) versus don't-receive **{test["receive_accuracy"]:.4f}**.

| class | precision | recall | windows |
|---|---|---|---|
{rows}

## Limits

{limits}
""")
