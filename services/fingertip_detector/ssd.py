"""The Single Shot MultiBox Detector's box arithmetic (Liu et al. 2016), in plain torch.

Default boxes ("priors") tile every feature map the backbone yields; a ground-truth box is
matched to every prior it overlaps by IoU ≥ 0.5 and to the one prior that overlaps it best;
the network predicts, per prior, class scores and the box as offsets from the prior
(:func:`encode`, :func:`decode`, with SSD's variances). Training uses the multibox loss:
softmax cross-entropy on the matched priors and on the hardest negatives, three of them per
positive, plus smooth-L1 on the offsets of the matched ones. At inference, per class,
scores above a threshold go through non-maximum suppression (:func:`nms`).

Boxes are ``(x0, y0, x1, y1)`` and priors ``(cx, cy, w, h)``, both as fractions of the
image's width and height. Class 0 is the background.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch.nn import functional

VARIANCES = (0.1, 0.2)


@dataclass(frozen=True)
class PriorConfig:
    """Default boxes per feature map, sizes in input pixels (SSD's min/max size form).

    At every cell: a square of ``min_size``, a square of √(min·max), and ``min_size``
    boxes of each aspect ratio r and 1/r.
    """

    min_sizes: tuple[float, ...]
    max_sizes: tuple[float, ...]
    aspect_ratios: tuple[tuple[float, ...], ...]

    def __post_init__(self) -> None:
        if not len(self.min_sizes) == len(self.max_sizes) == len(self.aspect_ratios):
            raise ValueError("one min size, max size and aspect-ratio list per feature map")

    def per_cell(self) -> list[int]:
        return [2 + 2 * len(ratios) for ratios in self.aspect_ratios]


def make_priors(
    config: PriorConfig,
    feature_shapes: Sequence[tuple[int, int]],
    image_size: tuple[int, int],
) -> torch.Tensor:
    """(P, 4) priors (cx, cy, w, h), in the order the detection heads emit them."""
    if len(feature_shapes) != len(config.min_sizes):
        raise ValueError(
            f"{len(feature_shapes)} feature maps but priors for {len(config.min_sizes)}"
        )
    width, height = image_size
    priors = []
    for (rows, cols), small, large, ratios in zip(
        feature_shapes, config.min_sizes, config.max_sizes, config.aspect_ratios, strict=True
    ):
        shapes = [(small, small), (math.sqrt(small * large),) * 2]
        for ratio in ratios:
            root = math.sqrt(ratio)
            shapes += [(small * root, small / root), (small / root, small * root)]
        ys, xs = torch.meshgrid(
            (torch.arange(rows, dtype=torch.float32) + 0.5) / rows,
            (torch.arange(cols, dtype=torch.float32) + 0.5) / cols,
            indexing="ij",
        )
        centres = torch.stack([xs, ys], dim=-1).reshape(-1, 1, 2).expand(-1, len(shapes), 2)
        sizes = torch.tensor([(w / width, h / height) for w, h in shapes], dtype=torch.float32)
        sizes = sizes.reshape(1, -1, 2).expand(rows * cols, -1, 2)
        priors.append(torch.cat([centres, sizes], dim=-1).reshape(-1, 4))
    return torch.cat(priors).clamp(0.0, 1.0)


def corners(centre_form: torch.Tensor) -> torch.Tensor:
    cxcy, wh = centre_form[..., :2], centre_form[..., 2:]
    return torch.cat([cxcy - wh / 2, cxcy + wh / 2], dim=-1)


def centres(corner_form: torch.Tensor) -> torch.Tensor:
    low, high = corner_form[..., :2], corner_form[..., 2:]
    return torch.cat([(low + high) / 2, high - low], dim=-1)


def iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise IoU of corner-form boxes: (A, 4) × (B, 4) → (A, B)."""
    low = torch.maximum(a[:, None, :2], b[None, :, :2])
    high = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (high - low).clamp(min=0).prod(dim=-1)
    area_a = (a[:, 2:] - a[:, :2]).clamp(min=0).prod(dim=-1)
    area_b = (b[:, 2:] - b[:, :2]).clamp(min=0).prod(dim=-1)
    union = area_a[:, None] + area_b[None, :] - inter
    return inter / union.clamp(min=1e-12)


def encode(boxes: torch.Tensor, priors: torch.Tensor) -> torch.Tensor:
    """Corner-form boxes matched to priors → the offsets the network learns."""
    matched = centres(boxes)
    offset = (matched[:, :2] - priors[:, :2]) / (VARIANCES[0] * priors[:, 2:])
    scale = torch.log(matched[:, 2:].clamp(min=1e-6) / priors[:, 2:]) / VARIANCES[1]
    return torch.cat([offset, scale], dim=1)


def decode(offsets: torch.Tensor, priors: torch.Tensor) -> torch.Tensor:
    """Offsets (…, P, 4) → corner-form boxes."""
    cxcy = priors[..., :2] + offsets[..., :2] * VARIANCES[0] * priors[..., 2:]
    wh = priors[..., 2:] * torch.exp(offsets[..., 2:] * VARIANCES[1])
    return torch.cat([cxcy - wh / 2, cxcy + wh / 2], dim=-1)


def match(
    boxes: torch.Tensor, labels: torch.Tensor, priors: torch.Tensor, threshold: float = 0.5
) -> tuple[torch.Tensor, torch.Tensor]:
    """Targets for one image: (P, 4) offsets and (P,) classes, 0 where a prior is background.

    Every prior overlapping a box by ``threshold`` or more takes the box it overlaps most;
    every box also takes its best prior, however small the overlap, so no box goes unlearnt.
    """
    count = len(priors)
    if len(boxes) == 0:
        return torch.zeros(count, 4), torch.zeros(count, dtype=torch.long)
    overlaps = iou(boxes, corners(priors))  # (B, P)
    best_box_overlap, best_box = overlaps.max(dim=0)
    best_prior = overlaps.argmax(dim=1)
    for box_index, prior_index in enumerate(best_prior.tolist()):
        best_box[prior_index] = box_index
        best_box_overlap[prior_index] = 2.0
    classes = labels[best_box].clone()
    classes[best_box_overlap < threshold] = 0
    return encode(boxes[best_box], priors), classes


def multibox_loss(
    predicted_offsets: torch.Tensor,
    predicted_logits: torch.Tensor,
    target_offsets: torch.Tensor,
    target_classes: torch.Tensor,
    negatives_per_positive: int = 3,
    min_negatives: int = 8,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(localisation, confidence) losses of a batch, each divided by its matched priors.

    Hard negative mining keeps, per image, the background priors with the highest
    confidence loss, ``negatives_per_positive`` per matched prior, but at least
    ``min_negatives`` so that frames without fingertips still teach the background.
    """
    positive = target_classes > 0
    matched = positive.sum().clamp(min=1).float()
    localisation = functional.smooth_l1_loss(
        predicted_offsets[positive], target_offsets[positive], reduction="sum"
    )
    per_prior = functional.cross_entropy(
        predicted_logits.reshape(-1, predicted_logits.shape[-1]),
        target_classes.reshape(-1),
        reduction="none",
    ).reshape(target_classes.shape)
    with torch.no_grad():
        ranking = per_prior.clone()
        ranking[positive] = -1.0
        order = ranking.argsort(dim=1, descending=True).argsort(dim=1)
        wanted = (negatives_per_positive * positive.sum(dim=1, keepdim=True)).clamp(
            min=min_negatives
        )
        wanted = wanted.clamp(max=positive.shape[1] - 1)
        negative = (order < wanted) & ~positive
    confidence = per_prior[positive | negative].sum()
    return localisation / matched, confidence / matched


def nms(boxes: torch.Tensor, scores: torch.Tensor, threshold: float) -> torch.Tensor:
    """Greedy non-maximum suppression: indices kept, best score first."""
    if len(boxes) == 0:
        return torch.zeros(0, dtype=torch.long)
    order = scores.argsort(descending=True)
    overlaps = iou(boxes[order], boxes[order])
    suppressed = torch.zeros(len(order), dtype=torch.bool)
    keep = []
    for rank in range(len(order)):
        if suppressed[rank]:
            continue
        keep.append(rank)
        suppressed |= overlaps[rank] > threshold
    return order[torch.tensor(keep, dtype=torch.long)]


def detect(
    offsets: torch.Tensor,
    logits: torch.Tensor,
    priors: torch.Tensor,
    score_threshold: float = 0.3,
    nms_threshold: float = 0.45,
    top_k: int = 50,
) -> list[torch.Tensor]:
    """Per image, (N, 6) rows ``x0 y0 x1 y1 score class`` (fractions; class ≥ 1), best first."""
    boxes = decode(offsets, priors).clamp(0.0, 1.0)
    probabilities = logits.softmax(dim=-1)
    out = []
    for image_boxes, image_probabilities in zip(boxes, probabilities, strict=True):
        found = []
        for label in range(1, image_probabilities.shape[-1]):
            scores = image_probabilities[:, label]
            candidates = (scores > score_threshold).nonzero().squeeze(1)
            if len(candidates) == 0:
                continue
            candidates = candidates[scores[candidates].argsort(descending=True)[: top_k * 4]]
            kept = candidates[nms(image_boxes[candidates], scores[candidates], nms_threshold)]
            found.append(
                torch.cat(
                    [
                        image_boxes[kept],
                        scores[kept, None],
                        torch.full((len(kept), 1), float(label)),
                    ],
                    dim=1,
                )
            )
        rows = torch.cat(found) if found else torch.zeros(0, 6)
        out.append(rows[rows[:, 4].argsort(descending=True)[:top_k]])
    return out
