"""``handover train fingertips``: train the SSD on a VOC folder, evaluate it, write its card.

Defaults are the thesis's (LAB.md §6, Table 3.5): SGD, learning rate 1e-3, momentum 0.9,
weight decay 5e-4, batch 32, 24k iterations, random crop and flip, multibox loss; the
learning rate drops tenfold at 2/3 and 5/6 of the run as in SSD. The light backbone is the
default (``--backbone vgg16`` for the thesis's). Evaluation is on the held-out split
(``test``): VOC AP at IoU 0.5 and 0.7, with precision–recall curves.

Writes to ``--out``: the weights (``ssd-<backbone>.pt``), ``metrics.json``, ``loss.png``,
``pr.png`` and ``MODEL_CARD.md``.
"""

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from services.fingertip_detector import model as ssd_model
from services.fingertip_detector.data import Sample, augment, load_split
from services.fingertip_detector.detector import FingertipDetector, to_input
from services.fingertip_detector.evaluate import mean_average_precision, precision_recall
from services.fingertip_detector.report import plot_losses, plot_precision_recall, write_model_card
from services.fingertip_detector.ssd import match, multibox_loss

THESIS = {"lr": 1e-3, "momentum": 0.9, "weight_decay": 5e-4, "batch": 32, "iterations": 24000}


def make_batch(
    samples: list[Sample], model: ssd_model.SSD, rng: np.random.Generator, augmenting: bool = True
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    size = model.config.input_size
    images, offsets, classes = [], [], []
    for sample in samples:
        if augmenting:
            image, boxes, labels = augment(sample, rng)
        else:
            image, boxes, labels = sample.image, sample.boxes, sample.classes
        height, width = image.shape[:2]
        images.append(to_input(image, size))
        scaled = torch.from_numpy(boxes / np.array([width, height, width, height], np.float32))
        target_offsets, target_classes = match(scaled, torch.from_numpy(labels) + 1, model.priors)
        offsets.append(target_offsets)
        classes.append(target_classes)
    return torch.from_numpy(np.stack(images)), torch.stack(offsets), torch.stack(classes)


def fit(
    model: ssd_model.SSD,
    samples: list[Sample],
    iterations: int,
    batch: int = int(THESIS["batch"]),
    lr: float = THESIS["lr"],
    momentum: float = THESIS["momentum"],
    weight_decay: float = THESIS["weight_decay"],
    warmup: int = 0,
    seed: int = 0,
    progress: bool = True,
) -> list[dict[str, float]]:
    """SGD on the multibox loss; returns the loss history (one entry per iteration)."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    optimiser = torch.optim.SGD(
        model.parameters(), lr=lr, momentum=momentum, weight_decay=weight_decay
    )
    milestones = (round(iterations * 2 / 3), round(iterations * 5 / 6))
    history = []
    model.train()
    bar = tqdm(range(iterations), disable=not progress, unit="it")
    for iteration in bar:
        scale = 0.1 ** sum(iteration >= m for m in milestones)
        if warmup and iteration < warmup:
            scale *= (iteration + 1) / warmup
        for group in optimiser.param_groups:
            group["lr"] = lr * scale
        chosen = rng.choice(len(samples), size=min(batch, len(samples)), replace=False)
        images, target_offsets, target_classes = make_batch(
            [samples[i] for i in chosen], model, rng
        )
        offsets, logits = model(images)
        localisation, confidence = multibox_loss(offsets, logits, target_offsets, target_classes)
        loss = localisation + confidence
        if not torch.isfinite(loss):
            raise FloatingPointError(f"the loss diverged at iteration {iteration}; lower --lr")
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        history.append({"loc": localisation.item(), "conf": confidence.item(), "lr": lr * scale})
        if iteration % 10 == 0:
            bar.set_postfix(loc=f"{history[-1]['loc']:.3f}", conf=f"{history[-1]['conf']:.3f}")
    model.eval()
    return history


def predict(model: ssd_model.SSD, samples: list[Sample], batch: int = 32) -> list[np.ndarray]:
    """Detections at a low score threshold (as AP needs), in pixels, PROTOCOL classes."""
    detector = FingertipDetector(model, "evaluated", score_threshold=0.01, max_detections=50)
    out = []
    for start in range(0, len(samples), batch):
        out += detector.batch([s.image for s in samples[start : start + batch]])
    return out


def evaluate(model: ssd_model.SSD, samples: list[Sample]) -> dict[str, Any]:
    detections = predict(model, samples)
    truths = [s.truth() for s in samples]
    metrics: dict[str, Any] = {
        "images": len(samples),
        "boxes": int(sum(len(s.boxes) for s in samples)),
    }
    curves = {}
    for threshold in (0.5, 0.7):
        mean, per_class = mean_average_precision(detections, truths, threshold)
        metrics[f"mAP@{threshold}"] = round(mean, 4)
        metrics[f"AP@{threshold}"] = {
            "finger": round(per_class[0], 4),
            "thumb": round(per_class[1], 4),
        }
        curves[threshold] = [
            precision_recall(detections, truths, label, threshold)[:2] for label in (0, 1)
        ]
    metrics["curves"] = curves
    return metrics


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT") from None
    if width < 32 or height < 32:
        raise argparse.ArgumentTypeError(f"{text!r}: at least 32×32")
    return width, height


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="handover train fingertips", description=__doc__)
    parser.add_argument(
        "--data",
        type=Path,
        action="append",
        required=True,
        help="a VOC folder; again for more (the simulated frames and a lab's photos): "
        "training takes every folder's train split, measuring every folder's --eval-split",
    )
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "models")
    parser.add_argument("--backbone", choices=("light", "vgg16"), default="light")
    parser.add_argument("--iterations", type=int, default=THESIS["iterations"])
    parser.add_argument("--batch", type=int, default=THESIS["batch"])
    parser.add_argument("--lr", type=float, default=THESIS["lr"])
    parser.add_argument("--momentum", type=float, default=THESIS["momentum"])
    parser.add_argument("--weight-decay", type=float, default=THESIS["weight_decay"])
    parser.add_argument("--warmup", type=int, default=0, help="iterations of linear warm-up")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: all cores)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--limit", type=int, default=None, help="use only this many training frames"
    )
    parser.add_argument(
        "--input-size",
        type=_size,
        default=None,
        help="WIDTHxHEIGHT the network sees (default: the backbone's, or --init's)",
    )
    parser.add_argument(
        "--init",
        type=Path,
        default=None,
        help="start from these weights (e.g. the committed model, to fine-tune on a lab's photos)",
    )
    parser.add_argument(
        "--eval-split",
        default="val",
        help="the split the run is measured on (default val; the test split is measured once, "
        "sealed, by bench.bench_fingertips)",
    )
    args = parser.parse_args(argv)
    measured = [
        folder
        for folder in args.data
        if (folder / "ImageSets" / "Main" / f"{args.eval_split}.txt").is_file()
    ]
    if not measured:
        parser.error(
            f"{', '.join(map(str, args.data))}: no {args.eval_split!r} split "
            f"(ImageSets/Main/{args.eval_split}.txt): write one (handover dataset fingertips "
            "--val-subjects), or name another with --eval-split"
        )
    for folder in measured:
        if not (folder / "ImageSets" / "Main" / "train.txt").is_file():
            # Without train.txt a folder trains on every annotation, its evaluation split's too.
            parser.error(f"{folder} has a {args.eval_split!r} split but no train.txt")
    if args.threads:
        torch.set_num_threads(args.threads)
    config = (
        ssd_model.DetectorConfig() if args.backbone == "light" else ssd_model.DetectorConfig.vgg16()
    )
    train_samples = [s for folder in args.data for s in load_split(folder, "train")][: args.limit]
    eval_samples = [s for folder in measured for s in load_split(folder, args.eval_split)]
    print(f"{len(train_samples)} training frames, {len(eval_samples)} {args.eval_split} frames")
    lineage: list[dict[str, Any]] = []  # the training runs these weights went through before
    if args.init is not None:
        initial, init_extra = ssd_model.load(args.init)
        config = initial.config
        lineage = [
            *init_extra.get("lineage", []),
            {**init_extra.get("hyper_parameters", {}), "input_size": list(config.input_size)},
        ]
    if args.input_size is not None:
        config = dataclasses.replace(config, input_size=args.input_size)
    network = ssd_model.SSD(config)
    if args.init is not None:
        # The network is fully convolutional and its default boxes are fractions of the
        # image: the same weights serve another input size.
        network.load_state_dict(initial.state_dict())
    started = time.perf_counter()
    history = fit(
        network,
        train_samples,
        args.iterations,
        args.batch,
        args.lr,
        args.momentum,
        args.weight_decay,
        args.warmup,
        args.seed,
    )
    train_s = time.perf_counter() - started
    metrics = {"split": args.eval_split, **evaluate(network, eval_samples)}
    curves = metrics.pop("curves")
    args.out.mkdir(parents=True, exist_ok=True)
    weights = args.out / f"ssd-{config.backbone}.pt"
    hyper = {
        k: getattr(args, k)
        for k in ("iterations", "batch", "lr", "momentum", "weight_decay", "warmup", "seed")
    }
    hyper["init"] = str(args.init) if args.init else None
    hyper["train_s"] = round(train_s, 1)
    record = {
        **metrics,
        "train_frames": len(train_samples),
        "train_s": round(train_s, 1),
        "hyper_parameters": hyper,
        "data": ", ".join(map(str, args.data)),
        "config": config.to_dict(),
        "lineage": lineage,
        "final_loss": {k: float(np.mean([h[k] for h in history[-50:]])) for k in ("loc", "conf")},
    }
    extra = {"metrics": metrics, "hyper_parameters": hyper, "lineage": lineage}
    ssd_model.save(network, weights, extra)
    (args.out / "metrics.json").write_text(json.dumps(record, indent=2) + "\n")
    plot_losses(history, args.out / "loss.png")
    plot_precision_recall(curves, args.out / "pr.png")
    write_model_card(record, weights, args.out / "MODEL_CARD.md")
    FingertipDetector.load(weights)  # the saved file loads
    print(json.dumps({k: record[k] for k in ("mAP@0.5", "mAP@0.7", "AP@0.5", "AP@0.7", "train_s")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
