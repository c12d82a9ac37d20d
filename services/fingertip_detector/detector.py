"""A trained SSD as a function: an RGB frame in, fingertip boxes out (pixels).

Preprocessing is the one the network was trained with (:func:`to_input`): resize to the
network's input size, scale to roughly unit range. Rows are ``x0 y0 x1 y1 score class``
in the frame's pixels, ``class`` as in PROTOCOL.md's ``FingertipDetections`` (0 a finger,
1 the thumb), best score first.
"""

from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
import torch

from services.fingertip_detector.grasp_rule import fingertip_points, grasped, object_planes
from services.fingertip_detector.model import SSD, load
from services.fingertip_detector.ssd import detect

MODELS = Path(__file__).parent / "models"
DEFAULT_MODEL = MODELS / "ssd-light.pt"
# Chosen on the dataset's training subjects (bench_fingertips --part calibrate): a lower
# threshold finds the thumb more often, and the grasp rule, needing the thumb and two
# fingertips between the object's planes, keeps a stray low-score box from making a grasp.
SCORE_THRESHOLD = 0.25
NMS_THRESHOLD = 0.45
MAX_DETECTIONS = 10  # two hands' fingertips


DETECTORS = ("ssd", "mediapipe")


class Detector(Protocol):
    """What the service and the benchmarks drive: the SSD, or MediaPipe's landmarker."""

    name: str
    score_threshold: float

    def __call__(self, rgb: np.ndarray) -> np.ndarray: ...

    def batch(
        self, frames: list[np.ndarray], score_threshold: float | None = None
    ) -> list[np.ndarray]: ...


def load_detector(
    kind: str, model_path: Path = DEFAULT_MODEL, score_threshold: float | None = None
) -> Detector:
    """``ssd`` (the model at ``model_path``) or ``mediapipe`` (its models are in its wheel)."""
    detector: Detector
    if kind == "ssd":
        detector = FingertipDetector.load(model_path)
    elif kind == "mediapipe":
        from services.fingertip_detector.landmarker import LandmarkDetector

        detector = LandmarkDetector()
    else:
        raise ValueError(f"detector {kind!r} must be one of {', '.join(DETECTORS)}")
    if score_threshold is not None:
        detector.score_threshold = score_threshold
    return detector


def to_input(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """H × W × 3 uint8 RGB → 3 × h × w float32 at the network's ``size`` (w, h)."""
    resized = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    return ((resized.astype(np.float32) - 127.5) / 64.0).transpose(2, 0, 1)


def to_pixel_rows(rows: torch.Tensor, frame: np.ndarray) -> np.ndarray:
    """Rows of :func:`~.ssd.detect` (fractions, SSD classes) → pixels, PROTOCOL classes."""
    height, width = frame.shape[:2]
    out = rows.numpy().astype(np.float64)
    out[:, [0, 2]] *= width
    out[:, [1, 3]] *= height
    out[:, 5] -= 1  # SSD's class 1 (finger) is PROTOCOL's 0, thumb 2 → 1
    return out


class FingertipDetector:
    def __init__(
        self,
        model: SSD,
        name: str,
        score_threshold: float = SCORE_THRESHOLD,
        nms_threshold: float = NMS_THRESHOLD,
        max_detections: int = MAX_DETECTIONS,
    ) -> None:
        self.model = model.eval()
        self.name = name
        self.input_size = model.config.input_size
        self.score_threshold = score_threshold
        self.nms_threshold = nms_threshold
        self.max_detections = max_detections

    @classmethod
    def load(cls, path: Path = DEFAULT_MODEL, **thresholds: Any) -> "FingertipDetector":
        """The model saved at ``path``, named after its file."""
        if not Path(path).is_file():
            raise FileNotFoundError(f"no detector model at {path}")
        model, _ = load(Path(path))
        return cls(model, Path(path).stem, **thresholds)

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        return self.batch([rgb])[0]

    def batch(
        self, frames: list[np.ndarray], score_threshold: float | None = None
    ) -> list[np.ndarray]:
        if not frames:
            return []
        for frame in frames:
            if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
                raise ValueError(
                    f"expected H × W × 3 uint8 RGB frames, got {frame.shape} {frame.dtype}"
                )
        inputs = torch.from_numpy(np.stack([to_input(f, self.input_size) for f in frames]))
        with torch.inference_mode():
            offsets, logits = self.model(inputs)
            found = detect(
                offsets,
                logits,
                self.model.priors,
                self.score_threshold if score_threshold is None else score_threshold,
                self.nms_threshold,
                self.max_detections,
            )
        return [to_pixel_rows(rows, frame) for frame, rows in zip(frames, found, strict=True)]


def analyse_frame(
    detector: Detector,
    rgb: np.ndarray,
    depth_mm: np.ndarray | None,
    intrinsics: tuple[float, float, float, float] | None,
    grasp: str,
    depth_scale: float = 0.001,
    held: str = "bottle",
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Boxes, their 3D points and the grasp verdict of one registered RGB-D frame.

    Without depth or intrinsics (``None``) the points are NaN and the verdict is False: a
    grasp is never assumed from what cannot be measured.
    """
    boxes = detector(rgb)
    points, verdict = frame_points(boxes, depth_mm, intrinsics, grasp, depth_scale, held)
    return boxes, points, verdict


def frame_points(
    boxes: np.ndarray,
    depth_mm: np.ndarray | None,
    intrinsics: tuple[float, float, float, float] | None,
    grasp: str,
    depth_scale: float = 0.001,
    held: str | None = "bottle",
) -> tuple[np.ndarray, bool]:
    """The detections' 3D points and the grasp verdict (NaN and False without depth; False
    when the held object is not known, ``held`` None: its planes are not either)."""
    if depth_mm is None or intrinsics is None:
        return np.full((len(boxes), 3), np.nan), False
    points = fingertip_points(boxes, depth_mm, *intrinsics, depth_scale=depth_scale)
    if held is None:
        return points, False
    return points, grasped(points, boxes[:, 5].astype(int), object_planes(grasp, held))
