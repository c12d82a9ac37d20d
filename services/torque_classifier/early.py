"""Early decisions: classify the window's prefix as it grows, decide once confident.

The thesis waits a full second after the onset (a limitation it names). This model is the
same FCN trained on random prefixes of the window (its global average pooling takes any
length), per-joint layout only. At each new sample after ``MIN_PREFIX`` it classifies the
prefix; the first prefix whose top probability reaches the threshold is the decision, and
if none does, the full window decides. The threshold is calibrated on the validation
subjects: the lowest one whose decisions there are at least ``TARGET_ACCURACY`` right,
which gives the earliest decisions at that accuracy.
"""

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.vocabulary import RECEIVE_ACTIONS
from services.torque_classifier.model import MIN_PREFIX, Classifier, arrange, build, confidence
from services.torque_classifier.training import evaluate, fit, prepare

TARGET_ACCURACY = 0.985  # on validation, so that held-out subjects keep ≥ 97 %
TARGET_RECEIVE = 0.997  # receive-vs-not on validation, for the "receive" confidence
THRESHOLDS = np.round(np.arange(0.50, 0.9995, 0.005), 4)


def crop_to_random_prefix(batch: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    length = int(torch.randint(MIN_PREFIX, batch.shape[-1] + 1, (1,), generator=generator))
    return batch[..., :length]


def prefix_probabilities(classifier: Classifier, windows: np.ndarray) -> np.ndarray:
    """(N, 7, L) → (L + 1, N, classes): probabilities of every prefix length (0 unused)."""
    length = windows.shape[2]
    out = np.zeros((length + 1, len(windows), len(classifier.config.labels)))
    for k in range(MIN_PREFIX, length + 1):
        out[k] = classifier.probabilities(windows[:, :, :k])
    return out


def decide(
    probabilities: np.ndarray,
    threshold: float,
    labels: list[str] | None = None,
    kind: str = "top",
) -> tuple[np.ndarray, np.ndarray]:
    """First confident prefix per window: (length used, label); the full window if none."""
    length = probabilities.shape[0] - 1
    sure = confidence(probabilities[MIN_PREFIX:], labels or [], kind)
    confident = sure >= threshold  # (L - MIN + 1, N)
    first = np.where(confident.any(axis=0), confident.argmax(axis=0) + MIN_PREFIX, length)
    decided = probabilities[first, np.arange(probabilities.shape[1])].argmax(axis=1)
    return first, decided


def calibrate(
    probabilities: np.ndarray, labels: np.ndarray, names: list[str] | None = None, kind: str = "top"
) -> float:
    """The lowest threshold whose decisions reach the target (else the highest): the top
    class right ``TARGET_ACCURACY`` of the time, or (``receive``) receive-vs-not right
    ``TARGET_RECEIVE`` of the time."""
    receive = np.array([n in RECEIVE_ACTIONS for n in names or []])
    for threshold in THRESHOLDS:
        _, decided = decide(probabilities, threshold, names, kind)
        if kind == "top" and (decided == labels).mean() >= TARGET_ACCURACY:
            return float(threshold)
        if kind == "receive" and (receive[decided] == receive[labels]).mean() >= TARGET_RECEIVE:
            return float(threshold)
    return float(THRESHOLDS[-1])


def report(
    classifier: Classifier, windows: np.ndarray, labels: np.ndarray, period_ms: float
) -> dict[str, Any]:
    probabilities = prefix_probabilities(classifier, windows)
    threshold = classifier.config.early_threshold or 1.0
    config = classifier.config
    used, decided = decide(probabilities, threshold, config.labels, config.early_confidence)
    by_time = [
        {
            "after_ms": round(k * period_ms),
            "accuracy": round(float((probabilities[k].argmax(1) == labels).mean()), 4),
        }
        for k in range(MIN_PREFIX, windows.shape[2] + 1)
    ]
    return {
        "threshold": threshold,
        "decision_accuracy": round(float((decided == labels).mean()), 4),
        "decision_ms_median": float(np.median(used) * period_ms),
        "decision_ms_p90": float(np.percentile(used, 90) * period_ms),
        "decided_early": round(float((used < windows.shape[2]).mean()), 4),
        "accuracy_by_prefix": by_time,
        "decision_ms": (used * period_ms).tolist(),
    }


def plot(result: dict[str, Any], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    table = result["accuracy_by_prefix"]
    left.plot([r["after_ms"] for r in table], [r["accuracy"] for r in table], marker=".")
    left.axhline(0.97, color="grey", linestyle=":", label="97 %")
    left.set(
        xlabel="prefix after the onset (ms)",
        ylabel="accuracy (held-out subjects)",
        title="accuracy against decision time",
        ylim=(0, 1.01),
    )
    left.legend()
    left.grid(alpha=0.3)
    right.hist(result["decision_ms"], bins=range(0, 1050, 25), color="tab:orange")
    right.axvline(
        result["decision_ms_median"],
        color="black",
        linestyle="--",
        label=f"median {result['decision_ms_median']:.0f} ms",
    )
    right.set(
        xlabel="decision time after the onset (ms)",
        ylabel="windows",
        title=f"confident at p ≥ {result['threshold']:.3f}: accuracy "
        f"{result['decision_accuracy']:.3f}",
    )
    right.legend()
    figure.tight_layout()
    figure.savefig(out / "early_decision.png", dpi=110)
    plt.close(figure)


def train_early(
    data: dict[str, np.ndarray],
    out: Path,
    *,
    epochs: int = 500,
    batch: int = 32,
    learning_rate: float = 1e-4,
    seed: int = 0,
    test_subjects: list[str] | None = None,
    validation_share: float = 0.2,
    threads: int = 1,
    quiet: bool = False,
    inputs: str = "torque",
    confidence_kind: str = "top",
) -> dict[str, Any]:
    name = "fcn-early" if inputs == "torque" else f"fcn-{inputs}-early"
    split = prepare(
        data,
        test_subjects,
        validation_share,
        seed,
        threads,
        layout="channels",
        name=name,
        inputs=inputs,
        early_confidence=confidence_kind,
    )
    windows, labels, pick, config = split.windows, split.labels, split.pick, split.config
    training, validation, test = split.training, split.validation, split.test
    model = build(config)
    check = "validation" if pick["validation"].any() else "train"
    half = windows.shape[2] // 2  # select on the half-second prefix: early and whole both count
    out.mkdir(parents=True, exist_ok=True)

    def keep(_epoch: int) -> None:
        Classifier(model, config).save(out / "model.pt")

    history = fit(
        model,
        arrange(windows[pick["train"]], config),
        torch.from_numpy(labels[pick["train"]]),
        arrange(windows[pick[check]][:, :, :half], config),
        torch.from_numpy(labels[pick[check]]),
        epochs=epochs,
        batch=batch,
        learning_rate=learning_rate,
        seed=seed,
        on_best=keep,
        augment=crop_to_random_prefix,
        quiet=quiet,
    )
    classifier = Classifier.load(out / "model.pt")
    check_probabilities = prefix_probabilities(classifier, windows[pick[check]])
    classifier.config.early_threshold = calibrate(
        check_probabilities, labels[pick[check]], config.labels, confidence_kind
    )
    classifier.save(out / "model.pt")
    period_ms = 1000.0 / config.rate_hz
    result = report(classifier, windows[pick["test"]], labels[pick["test"]], period_ms)
    result["full_window"] = evaluate(classifier, windows[pick["test"]], labels[pick["test"]])
    metrics = {
        "test_early": result,
        "subjects": {"train": training, "validation": validation, "test": test},
        "config": asdict(classifier.config),
        "history": history,
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    plot(result, out)
    (out / "EARLY_CARD.md").write_text(card_section(metrics))
    return metrics


def card_section(metrics: dict[str, Any]) -> str:
    """The model card's early-decision section, from the early model's metrics."""
    result = metrics["test_early"]
    table = "\n".join(
        f"| {row['after_ms']} | {row['accuracy']:.4f} |"
        for row in result["accuracy_by_prefix"]
        if row["after_ms"] in (100, 150, 200, 250, 300, 400, 500, 750, 1000)
    )
    config = metrics["config"]
    receive = config.get("early_confidence", "top") == "receive"
    name = "fcn-early.pt" if config.get("inputs", "torque") == "torque" else "wrench-early.pt"
    judged = (
        "receive confidence (the larger of P(hold, pull or pull-up) and its complement)"
        if receive
        else "top probability"
    )
    target = f"receive-vs-not ≥ {TARGET_RECEIVE:.1%}" if receive else f"≥ {TARGET_ACCURACY:.1%}"
    return f"""
## Early decision (`{name}`)

The same network trained on random prefixes of the window (from {MIN_PREFIX} samples,
100 ms). Live, the first prefix whose {judged} reaches **{result["threshold"]:.3f}**
(calibrated on the validation subjects for {target} there) decides; if none
does, the full window decides. On the held-out subjects
({", ".join(metrics["subjects"]["test"])}): decisions **{result["decision_accuracy"]:.4f}**
right, a median **{result["decision_ms_median"]:.0f} ms** after the onset (p90
{result["decision_ms_p90"]:.0f} ms), {result["decided_early"]:.1%} of them before the full
second; on the full window the same model scores {result["full_window"]["accuracy"]:.4f}.

| prefix after the onset (ms) | accuracy |
|---|---|
{table}
"""
