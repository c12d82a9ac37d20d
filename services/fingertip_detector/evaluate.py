"""VOC-style average precision of fingertip detections (all-point interpolation).

A detection is a true positive when it overlaps a not-yet-claimed ground-truth box of its
class by at least the IoU threshold, taken in descending score order over the whole set;
ground-truth boxes marked ``difficult`` neither count as misses nor make false positives.
mAP is the mean over the classes (finger, thumb).
"""

from dataclasses import dataclass

import numpy as np


@dataclass
class GroundTruth:
    boxes: np.ndarray  # (N, 4) pixels
    classes: np.ndarray  # (N,) 0 finger, 1 thumb
    difficult: np.ndarray  # (N,) bool


def _iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    low = np.maximum(box[:2], boxes[:, :2])
    high = np.minimum(box[2:4], boxes[:, 2:4])
    inter = np.clip(high - low, 0, None).prod(axis=1)
    area = (box[2] - box[0]) * (box[3] - box[1])
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    return inter / np.maximum(area + areas - inter, 1e-12)


def precision_recall(
    detections: list[np.ndarray], truths: list[GroundTruth], label: int, threshold: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """Precision and recall along the ranked detections of ``label``, and their AP."""
    positives = sum(int(((t.classes == label) & ~t.difficult).sum()) for t in truths)
    ranked = [
        (row[4], image, row[:4])
        for image, rows in enumerate(detections)
        for row in rows
        if int(row[5]) == label
    ]
    ranked.sort(key=lambda item: -item[0])
    claimed = [np.zeros(len(t.boxes), dtype=bool) for t in truths]
    hits = np.zeros(len(ranked))
    misses = np.zeros(len(ranked))
    for rank, (_, image, box) in enumerate(ranked):
        truth = truths[image]
        mine = np.nonzero(truth.classes == label)[0]
        if len(mine) == 0:
            misses[rank] = 1
            continue
        overlaps = _iou(box, truth.boxes[mine])
        best = int(overlaps.argmax())
        index = mine[best]
        if overlaps[best] < threshold:
            misses[rank] = 1
        elif truth.difficult[index]:
            continue
        elif not claimed[image][index]:
            claimed[image][index] = True
            hits[rank] = 1
        else:
            misses[rank] = 1
    true_positives, false_positives = np.cumsum(hits), np.cumsum(misses)
    recall = true_positives / max(positives, 1)
    precision = true_positives / np.maximum(true_positives + false_positives, 1e-12)
    return precision, recall, average_precision(precision, recall)


def average_precision(precision: np.ndarray, recall: np.ndarray) -> float:
    """Area under the precision envelope (VOC 2010 onward)."""
    if len(precision) == 0:
        return 0.0
    recall = np.concatenate([[0.0], recall, [1.0]])
    precision = np.concatenate([[0.0], precision, [0.0]])
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    steps = np.nonzero(recall[1:] != recall[:-1])[0]
    return float(((recall[steps + 1] - recall[steps]) * precision[steps + 1]).sum())


def mean_average_precision(
    detections: list[np.ndarray], truths: list[GroundTruth], threshold: float, labels: int = 2
) -> tuple[float, list[float]]:
    aps = [precision_recall(detections, truths, label, threshold)[2] for label in range(labels)]
    return float(np.mean(aps)), aps
