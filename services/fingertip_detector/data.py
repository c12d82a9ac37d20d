"""Training data from a Pascal VOC folder, and SSD's augmentations.

The folder is the layout ``handover dataset fingertips`` writes and labelImg users keep:
``JPEGImages/``, ``Annotations/`` and ``ImageSets/Main/{split}.txt``; a split file that is
missing means every annotation. Boxes are kept in continuous pixel coordinates: VOC's
1-based inclusive ``xmin`` is ``x0 = xmin − 1``, its ``xmax`` is ``x1``.
Augmentations (SSD's): photometric distortion, zoom out onto a larger canvas, a random
crop that keeps the boxes whose centres it contains, and a horizontal flip.
"""

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from services.fingertip_detector import voc
from services.fingertip_detector.evaluate import GroundTruth

NAMES = {"finger": 0, "thumb": 1}  # VOC names → detection classes (PROTOCOL.md)


@dataclass
class Sample:
    name: str
    image: np.ndarray  # H × W × 3 uint8 RGB
    boxes: np.ndarray  # (N, 4) float pixels
    classes: np.ndarray  # (N,) int
    difficult: np.ndarray  # (N,) bool

    def truth(self) -> GroundTruth:
        return GroundTruth(self.boxes, self.classes, self.difficult)


def split_names(root: Path, split: str) -> list[str]:
    listing = root / "ImageSets" / "Main" / f"{split}.txt"
    if listing.is_file():
        return [line.strip() for line in listing.read_text().splitlines() if line.strip()]
    return sorted(path.stem for path in (root / "Annotations").glob("*.xml"))


def load_split(root: Path, split: str, limit: int | None = None) -> list[Sample]:
    """The samples of ``split``; unknown class names and unreadable images fail clearly."""
    names = split_names(root, split)
    if not names:
        raise FileNotFoundError(f"{root}: no annotations for split {split!r}")
    samples = []
    for name in names[:limit]:
        annotation = voc.read(root / "Annotations" / f"{name}.xml")
        image_path = root / "JPEGImages" / (annotation.filename or f"{name}.jpg")
        image = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
        if image is None:
            raise FileNotFoundError(f"{image_path}: missing or not an image")
        unknown = {box.name for box in annotation.boxes} - set(NAMES)
        if unknown:
            raise ValueError(
                f"{name}: unknown class names {sorted(unknown)}; expected {sorted(NAMES)}"
            )
        boxes = np.array(
            [[b.xmin - 1, b.ymin - 1, b.xmax, b.ymax] for b in annotation.boxes], dtype=np.float32
        ).reshape(-1, 4)
        samples.append(
            Sample(
                name,
                image[:, :, ::-1].copy(),
                boxes,
                np.array([NAMES[b.name] for b in annotation.boxes], dtype=np.int64),
                np.array([b.difficult for b in annotation.boxes], dtype=bool),
            )
        )
    return samples


def _photometric(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    out: np.ndarray = image.astype(np.float32)
    if rng.uniform() < 0.5:
        out += rng.uniform(-32, 32)
    if rng.uniform() < 0.5:
        out *= rng.uniform(0.6, 1.4)
    out = np.clip(out, 0, 255).astype(np.uint8)
    if rng.uniform() < 0.5:
        hsv = cv2.cvtColor(out, cv2.COLOR_RGB2HSV).astype(np.float32)
        hsv[:, :, 0] = (hsv[:, :, 0] + rng.uniform(-9, 9)) % 180
        hsv[:, :, 1] = np.clip(hsv[:, :, 1] * rng.uniform(0.6, 1.4), 0, 255)
        out = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)
    return out


def augment(sample: Sample, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A randomly distorted, zoomed, cropped and flipped copy: image, boxes, classes."""
    image = _photometric(sample.image, rng)
    boxes, classes = sample.boxes.copy(), sample.classes.copy()
    height, width = image.shape[:2]
    if rng.uniform() < 0.3:  # zoom out: the hand further away
        scale = rng.uniform(1.0, 1.6)
        canvas = np.empty((int(height * scale), int(width * scale), 3), np.uint8)
        canvas[:] = image.reshape(-1, 3).mean(axis=0).astype(np.uint8)
        top = int(rng.integers(0, canvas.shape[0] - height + 1))
        left = int(rng.integers(0, canvas.shape[1] - width + 1))
        canvas[top : top + height, left : left + width] = image
        image, boxes = canvas, boxes + np.array([left, top, left, top], np.float32)
        height, width = image.shape[:2]
    if rng.uniform() < 0.5:  # crop: the hand nearer, or partly out of the picture
        crop_w = int(width * rng.uniform(0.55, 1.0))
        crop_h = int(
            np.clip(crop_w * height / width * rng.uniform(0.8, 1.25), 0.3 * height, height)
        )
        left = int(rng.integers(0, width - crop_w + 1))
        top = int(rng.integers(0, height - crop_h + 1))
        centre = (boxes[:, :2] + boxes[:, 2:]) / 2
        inside = (
            (centre[:, 0] > left)
            & (centre[:, 0] < left + crop_w)
            & (centre[:, 1] > top)
            & (centre[:, 1] < top + crop_h)
        )
        boxes, classes = (
            boxes[inside] - np.array([left, top, left, top], np.float32),
            classes[inside],
        )
        boxes = np.clip(boxes, 0, [crop_w, crop_h, crop_w, crop_h]).astype(np.float32)
        image = image[top : top + crop_h, left : left + crop_w]
        height, width = crop_h, crop_w
    if rng.uniform() < 0.5:
        image = image[:, ::-1]
        boxes = np.stack(
            [width - boxes[:, 2], boxes[:, 1], width - boxes[:, 0], boxes[:, 3]], axis=1
        )
    return np.ascontiguousarray(image), boxes.reshape(-1, 4).astype(np.float32), classes
