"""What a detector's training run leaves for people: loss and PR curves, its model card."""

from pathlib import Path
from typing import Any

import numpy as np

from services.fingertip_detector.detector import SCORE_THRESHOLD


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_losses(history: list[dict[str, float]], path: Path, smooth: int = 25) -> None:
    plt = _pyplot()
    figure, axis = plt.subplots(figsize=(7, 4))
    kernel = np.ones(smooth) / smooth
    for key, label in (("loc", "localisation (smooth L1)"), ("conf", "confidence (cross-entropy)")):
        values = np.array([h[key] for h in history])
        if len(values) >= smooth:
            values = np.convolve(values, kernel, mode="valid")
        axis.plot(
            np.arange(len(values)) + (smooth - 1 if len(history) >= smooth else 0),
            values,
            label=label,
        )
    axis.set(
        xlabel="iteration", ylabel="loss per matched prior", title="multibox loss", yscale="log"
    )
    axis.grid(alpha=0.3)
    axis.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def plot_precision_recall(
    curves: dict[float, list[tuple[np.ndarray, np.ndarray]]], path: Path
) -> None:
    plt = _pyplot()
    figure, axes = plt.subplots(1, len(curves), figsize=(5 * len(curves), 4), squeeze=False)
    for axis, (threshold, per_class) in zip(axes[0], curves.items(), strict=True):
        for (precision, recall), name in zip(per_class, ("finger", "thumb"), strict=True):
            axis.plot(recall, precision, label=name)
        axis.set(
            xlabel="recall",
            ylabel="precision",
            title=f"IoU ≥ {threshold}",
            xlim=(0, 1.01),
            ylim=(0, 1.01),
        )
        axis.grid(alpha=0.3)
        axis.legend(loc="lower left")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def write_model_card(record: dict[str, Any], weights: Path, path: Path) -> None:
    """What a user must know before trusting the detector, from its own metrics."""
    config, hyper = record["config"], record["hyper_parameters"]
    size_kb = weights.stat().st_size / 1024
    stages = [*record.get("lineage", []), {**hyper, "input_size": config["input_size"]}]
    start = "continuing the earlier runs listed below" if hyper.get("init") else "from scratch"
    history = "\n".join(
        f"{n}. {h['iterations']} iterations at learning rate {h['lr']:g} (warm-up "
        f"{h.get('warmup', 0)}), input {h['input_size'][0]}×{h['input_size'][1]}, seed "
        f"{h.get('seed', 0)}"
        + (f", {h['train_s'] / 60:.0f} min" if "train_s" in h else "")
        + ("" if n > 1 else " (from scratch)" if not h.get("init") else "")
        for n, h in enumerate(stages, start=1)
    )
    rows = "\n".join(
        f"| {iou} | {record[f'mAP@{iou}']:.4f} | {record[f'AP@{iou}']['finger']:.4f} "
        f"| {record[f'AP@{iou}']['thumb']:.4f} | {thesis} |"
        for iou, thesis in ((0.5, 0.96), (0.7, 0.61))
    )
    split = record.get("split", "test")
    split_name = {"val": "validation", "test": "test"}.get(split, f"`{split}`")
    path.write_text(
        f"""# Fingertip detector: `{weights.name}`

SSD (single-shot multibox detector) with the **{config["backbone"]}** backbone, input
{config["input_size"][0]}×{config["input_size"][1]}, classes `finger` and `thumb`;
{size_kb:.0f} KiB of half-precision weights. Written by `handover train fingertips`.

## Data
{record["train_frames"]} training frames from `{record["data"]}`; evaluated on
{record["images"]} frames ({record["boxes"]} fingertip boxes) of **held-out subjects**, the
{split_name} split.
The frames come from the simulated lab's wrist camera with domain randomisation (skin
tones, sleeves, bottle colour and texture, backgrounds, lighting, occluders, exposure,
blur, noise): `handover dataset fingertips`.

## Results on the {split_name} split (VOC AP, all-point)

| IoU | mAP | finger | thumb | thesis (mAP) |
|---|---|---|---|---|
{rows}

Curves: `loss.png` (training loss), `pr.png` (precision–recall per class).

## Training
SGD, learning rate {hyper["lr"]:g} (warm-up {hyper["warmup"]} iterations, ×0.1 at 2/3 and
5/6 of the run), momentum {hyper["momentum"]:g}, weight decay {hyper["weight_decay"]:g},
batch {hyper["batch"]}, {hyper["iterations"]} iterations, seed {hyper["seed"]}; multibox
loss with 3:1 hard negative mining; photometric distortion, zoom-out, random crop, flip.
{record["train_s"] / 60:.1f} min of training on this machine's CPU, {start}.

The weights' training runs, in order:

{history}

## Limits
- Trained on simulated hands in one pose family. Real hands, gloves or
  unusual grips need real annotated frames (labelImg's VOC XML drops straight into the
  dataset folder) and a retrain.
- The smallest default box is {config["priors"]["min_sizes"][0]:g} px at the input size:
  fingertips much smaller than that (a hand far from the camera, mostly bumps and
  approaches) are the ones most often missed.
- The service's score threshold ({SCORE_THRESHOLD:g}, chosen on the training subjects with
  `bench_fingertips --part calibrate`) trades a missed fingertip (no release) for a false
  one; the grasp rule needs the thumb and two fingertips between the object's planes, so a
  single false box cannot make a grasp by itself.
"""
    )
