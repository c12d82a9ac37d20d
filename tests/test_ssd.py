"""The SSD's box arithmetic, matching, loss, NMS and AP, each against a reference."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from services.fingertip_detector import voc
from services.fingertip_detector.data import augment, load_split
from services.fingertip_detector.evaluate import (
    GroundTruth,
    average_precision,
    mean_average_precision,
)
from services.fingertip_detector.model import SSD, DetectorConfig, load, save
from services.fingertip_detector.ssd import (
    PriorConfig,
    centres,
    corners,
    decode,
    detect,
    encode,
    iou,
    make_priors,
    match,
    multibox_loss,
    nms,
)
from services.fingertip_detector.train import fit, predict

TINY = DetectorConfig(
    input_size=(160, 96),
    widths=(8, 16, 16, 32),
    priors=PriorConfig((10.0, 24.0, 48.0, 80.0), (18.0, 40.0, 70.0, 110.0), ((2.0,),) * 4),
)


def _random_boxes(rng: np.random.Generator, count: int) -> torch.Tensor:
    low = rng.uniform(0.0, 0.8, (count, 2))
    size = rng.uniform(0.02, 0.2, (count, 2))
    return torch.tensor(
        np.concatenate([low, np.minimum(low + size, 1.0)], axis=1), dtype=torch.float32
    )


def test_encoding_and_decoding_round_trip() -> None:
    rng = np.random.default_rng(0)
    boxes = _random_boxes(rng, 200)
    priors = centres(_random_boxes(rng, 200))
    assert decode(encode(boxes, priors), priors) == pytest.approx(boxes, abs=1e-5)
    assert corners(centres(boxes)) == pytest.approx(boxes, abs=1e-6)
    # A box that is its prior encodes to zero offsets.
    assert encode(corners(priors), priors) == pytest.approx(torch.zeros(200, 4), abs=1e-4)


def test_priors_tile_each_feature_map() -> None:
    config = PriorConfig((10.0,), (20.0,), ((2.0, 3.0),))
    priors = make_priors(config, [(2, 3)], (60, 40))
    assert priors.shape == (2 * 3 * 6, 4)
    assert priors[0, :2].tolist() == pytest.approx([1 / 6, 1 / 4])
    assert priors[0, 2:].tolist() == pytest.approx([10 / 60, 10 / 40])
    assert priors[1, 2:].tolist() == pytest.approx([np.sqrt(200) / 60, np.sqrt(200) / 40])
    assert (priors[2, 2] * 60) / (priors[2, 3] * 40) == pytest.approx(2.0)
    # SSD300 has its 8732 default boxes.
    assert SSD(DetectorConfig.vgg16()).priors.shape == (8732, 4)


def test_iou_against_a_hand_computed_case() -> None:
    a = torch.tensor([[0.0, 0.0, 2.0, 2.0]])
    b = torch.tensor([[1.0, 1.0, 3.0, 3.0], [2.0, 2.0, 3.0, 3.0], [0.0, 0.0, 2.0, 2.0]])
    assert iou(a, b)[0].tolist() == pytest.approx([1 / 7, 0.0, 1.0])


def test_matching_takes_overlaps_and_each_box_best_prior() -> None:
    priors = centres(
        torch.tensor(
            [
                [0.0, 0.0, 0.2, 0.2],  # IoU 1 with box 0
                [0.02, 0.02, 0.22, 0.22],  # IoU ≈ 0.68 with box 0
                [0.5, 0.5, 0.9, 0.9],  # IoU ≈ 0.1 with box 1, but its best prior
                [0.0, 0.6, 0.1, 0.7],  # nothing
            ]
        )
    )
    boxes = torch.tensor([[0.0, 0.0, 0.2, 0.2], [0.5, 0.5, 0.62, 0.62]])
    offsets, classes = match(boxes, torch.tensor([1, 2]), priors)
    assert classes.tolist() == [1, 1, 2, 0]
    assert decode(offsets[:3], priors[:3]) == pytest.approx(boxes[[0, 0, 1]], abs=1e-5)
    empty_offsets, empty_classes = match(
        torch.zeros(0, 4), torch.zeros(0, dtype=torch.long), priors
    )
    assert empty_classes.tolist() == [0, 0, 0, 0] and empty_offsets.abs().sum() == 0


def test_hard_negative_mining_keeps_three_negatives_per_positive() -> None:
    torch.manual_seed(0)
    priors = 40
    classes = torch.zeros(1, priors, dtype=torch.long)
    classes[0, :2] = 1
    logits = torch.zeros(1, priors, 3)
    logits[0, 2:, 1] = torch.linspace(0, 5, priors - 2)  # later priors: worse negatives
    _, confidence = multibox_loss(
        torch.zeros(1, priors, 4), logits, torch.zeros(1, priors, 4), classes, 3, 0
    )
    per_prior = torch.nn.functional.cross_entropy(logits[0], classes[0], reduction="none")
    hardest = per_prior[2:].sort(descending=True).values[:6].sum()  # 3 × 2 positives
    assert float(confidence) == pytest.approx(float((per_prior[:2].sum() + hardest) / 2))


def _reference_nms(boxes: np.ndarray, scores: np.ndarray, threshold: float) -> list[int]:
    order = list(np.argsort(-scores, kind="stable"))
    keep = []
    while order:
        best = order.pop(0)
        keep.append(best)
        order = [
            i
            for i in order
            if float(iou(torch.tensor(boxes[[best]]), torch.tensor(boxes[[i]]))[0, 0]) <= threshold
        ]
    return keep


def test_nms_matches_a_reference_and_opencv() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        count = int(rng.integers(1, 60))
        boxes = (_random_boxes(rng, count) * 400).numpy()
        scores = rng.uniform(0, 1, count).astype(np.float32)
        kept = nms(torch.tensor(boxes), torch.tensor(scores), 0.45).tolist()
        assert kept == _reference_nms(boxes, scores, 0.45)
        rects = [[float(x0), float(y0), float(x1 - x0), float(y1 - y0)] for x0, y0, x1, y1 in boxes]
        opencv = cv2.dnn.NMSBoxes(rects, scores.tolist(), 0.0, 0.45)
        assert sorted(kept) == sorted(np.asarray(opencv).reshape(-1).tolist())
    assert nms(torch.zeros(0, 4), torch.zeros(0), 0.5).tolist() == []


def test_average_precision_on_constructed_rankings() -> None:
    assert average_precision(np.array([1.0, 1.0]), np.array([0.5, 1.0])) == pytest.approx(1.0)
    # Hit, miss, hit over two positives: VOC's envelope gives 0.5·1 + 0.5·(2/3).
    assert average_precision(
        np.array([1.0, 0.5, 2 / 3]), np.array([0.5, 0.5, 1.0])
    ) == pytest.approx(0.5 + 0.5 * 2 / 3)
    truth = GroundTruth(
        np.array([[10, 10, 30, 30], [50, 50, 70, 70.0]]), np.array([0, 1]), np.zeros(2, bool)
    )
    perfect = [np.array([[10, 10, 30, 30, 0.9, 0], [50, 50, 70, 70, 0.8, 1]])]
    assert mean_average_precision(perfect, [truth], 0.5)[0] == pytest.approx(1.0)
    shifted = [np.array([[14, 14, 34, 34, 0.9, 0], [50, 50, 70, 70, 0.8, 1]])]  # IoU ≈ 0.47
    assert mean_average_precision(shifted, [truth], 0.5)[1] == pytest.approx([0.0, 1.0])


def _tiny_voc(root: Path, count: int, seed: int = 0) -> None:
    """Frames with bright discs as 'fingertips' and a square as the 'thumb'."""
    rng = np.random.default_rng(seed)
    for folder in ("JPEGImages", "Annotations", "ImageSets/Main"):
        (root / folder).mkdir(parents=True, exist_ok=True)
    names = []
    for index in range(count):
        image = np.full((120, 200, 3), rng.integers(0, 90, 3), np.uint8)
        boxes = []
        for kind in ("finger", "finger", "thumb"):
            x, y = int(rng.integers(20, 180)), int(rng.integers(20, 100))
            r = int(rng.integers(7, 12))
            if kind == "thumb":
                cv2.rectangle(image, (x - r, y - r), (x + r, y + r), (40, 220, 40), -1)
            else:
                cv2.circle(image, (x, y), r, (230, 200, 160), -1)
            boxes.append(voc.Box(kind, x - r + 1, y - r + 1, x + r + 1, y + r + 1))
        name = f"tiny_{index:03d}"
        cv2.imwrite(str(root / "JPEGImages" / f"{name}.jpg"), image)
        voc.write(
            voc.Annotation(f"{name}.jpg", 200, 120, boxes=boxes),
            root / "Annotations" / f"{name}.xml",
        )
        names.append(name)
    (root / "ImageSets" / "Main" / "train.txt").write_text("\n".join(names) + "\n")


def test_augmentation_keeps_boxes_on_their_objects(tmp_path: Path) -> None:
    _tiny_voc(tmp_path, 4)
    sample = load_split(tmp_path, "train")[0]
    rng = np.random.default_rng(1)
    for _ in range(30):
        image, boxes, classes = augment(sample, rng)
        height, width = image.shape[:2]
        assert len(boxes) == len(classes)
        assert (boxes[:, [0, 2]] >= 0).all() and (boxes[:, [2]] <= width).all()
        assert (boxes[:, [1, 3]] >= 0).all() and (boxes[:, [3]] <= height).all()


def test_the_loss_falls_on_a_tiny_set_and_the_model_saves(tmp_path: Path) -> None:
    _tiny_voc(tmp_path / "voc", 24)
    samples = load_split(tmp_path / "voc", "train")
    model = SSD(TINY)
    history = fit(model, samples, iterations=60, batch=8, lr=0.05, warmup=10, progress=False)
    first = np.mean([h["loc"] + h["conf"] for h in history[:10]])
    last = np.mean([h["loc"] + h["conf"] for h in history[-10:]])
    assert last < 0.6 * first
    save(model, tmp_path / "tiny.pt")
    loaded, _ = load(tmp_path / "tiny.pt")
    images = torch.randn(2, 3, 96, 160)
    with torch.inference_mode():
        a, b = model(images), loaded(images)
    # Saved as half precision: the same network to within fp16 rounding.
    assert a[1].softmax(-1) == pytest.approx(b[1].softmax(-1), abs=0.02)
    found = predict(loaded, samples[:2])
    assert all(rows.shape[1] == 6 for rows in found)


def test_handover_train_fingertips_learns_from_several_folders_and_measures_on_their_val(
    tmp_path: Path,
) -> None:
    from services.fingertip_detector.train import main

    _tiny_voc(tmp_path / "sim", 8)
    listing = tmp_path / "sim" / "ImageSets" / "Main"
    names = listing.joinpath("train.txt").read_text().split()
    listing.joinpath("train.txt").write_text("\n".join(names[:6]) + "\n")
    listing.joinpath("val.txt").write_text("\n".join(names[6:]) + "\n")
    _tiny_voc(tmp_path / "photos", 5, seed=1)  # a lab's own frames: a train split only
    out = tmp_path / "run"
    arguments = ["--data", str(tmp_path / "sim"), "--data", str(tmp_path / "photos")]
    assert main([*arguments, "--out", str(out), "--iterations", "2", "--batch", "4"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["train_frames"] == 6 + 5 and metrics["images"] == 2
    # A folder with a validation split but no train.txt would train on its validation frames.
    (tmp_path / "photos" / "ImageSets" / "Main" / "train.txt").unlink()
    (tmp_path / "photos" / "ImageSets" / "Main" / "val.txt").write_text("tiny_000\n")
    with pytest.raises(SystemExit):
        main([*arguments, "--out", str(out), "--iterations", "2", "--batch", "4"])


def test_detect_returns_per_class_nms_rows() -> None:
    priors = centres(
        torch.tensor([[0.1, 0.1, 0.3, 0.3], [0.11, 0.11, 0.31, 0.31], [0.6, 0.6, 0.8, 0.8]])
    )
    logits = torch.tensor([[[0.0, 5.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 6.0]]])
    rows = detect(torch.zeros(1, 3, 4), logits, priors, 0.3, 0.45)[0]
    assert rows[:, 5].tolist() == [2.0, 1.0]  # the thumb scores higher; the overlap is gone
    assert rows[1, :4] == pytest.approx(torch.tensor([0.1, 0.1, 0.3, 0.3]))


def test_the_thesis_vgg16_ssd300_runs_forward() -> None:
    model = SSD(DetectorConfig.vgg16()).eval()
    with torch.inference_mode():
        offsets, logits = model(torch.zeros(1, 3, 300, 300))
    assert offsets.shape == (1, 8732, 4) and logits.shape == (1, 8732, 3)


def test_handover_train_fingertips_writes_weights_metrics_curves_and_card(tmp_path: Path) -> None:
    from services.fingertip_detector.detector import FingertipDetector
    from services.fingertip_detector.train import main

    _tiny_voc(tmp_path / "voc", 12)
    listing = tmp_path / "voc" / "ImageSets" / "Main"
    names = listing.joinpath("train.txt").read_text().split()
    listing.joinpath("train.txt").write_text("\n".join(names[:8]) + "\n")
    listing.joinpath("test.txt").write_text("\n".join(names[8:]) + "\n")
    out = tmp_path / "run"
    arguments = ["--data", str(tmp_path / "voc"), "--out", str(out), "--iterations", "20"]
    # Without a validation split the run refuses, rather than measure itself on the test.
    with pytest.raises(SystemExit):
        main([*arguments, "--batch", "4"])
    listing.joinpath("val.txt").write_text("\n".join(names[6:8]) + "\n")
    assert main([*arguments, "--batch", "4", "--lr", "0.01"]) == 0
    for name in ("ssd-light.pt", "metrics.json", "loss.png", "pr.png", "MODEL_CARD.md"):
        assert (out / name).stat().st_size > 0, name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["split"] == "val" and metrics["images"] == 2
    card = (out / "MODEL_CARD.md").read_text()
    assert "validation" in card and "| 0.7 |" in card
    detector = FingertipDetector.load(out / "ssd-light.pt")
    rows = detector(np.zeros((120, 200, 3), np.uint8))
    assert rows.shape[1] == 6
    # Fine-tuning starts from saved weights (a lab's photos on top of the committed model).
    tuned = tmp_path / "tuned"
    arguments = ["--data", str(tmp_path / "voc"), "--out", str(tuned), "--iterations", "2"]
    assert main([*arguments, "--batch", "4", "--init", str(out / "ssd-light.pt")]) == 0
    card = (tuned / "MODEL_CARD.md").read_text()
    assert "continuing the earlier runs" in card and "1. 20 iterations" in card
