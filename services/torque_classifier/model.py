"""The thesis's fully convolutional network (LAB.md §6) in torch, with its input layouts.

Three blocks of Conv1d (64 filters, kernel 3) → batch norm → ReLU, global average pooling,
then a linear layer to the six classes (softmax in the loss). Inputs are 1 s windows with
the torque at the onset removed, scaled per joint by the training set's spread, laid out
as the thesis did (``thesis``: one channel of 280, the seven joints concatenated) or with a
channel per joint (``channels``: 7 × 40). A checkpoint holds the weights and everything
needed to use them (layout, scales, labels, rate, window), so a service needs nothing else.
"""

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional

from common.vocabulary import RECEIVE_ACTIONS

LAYOUTS = ("thesis", "channels")
CONFIDENCES = ("top", "receive")
# The shortest prefix an early-decision model classifies: 100 ms at 40 Hz.
MIN_PREFIX = 4


@dataclass
class ModelConfig:
    layout: str = "channels"
    labels: list[str] = field(default_factory=list)
    joint_scale: list[float] = field(default_factory=lambda: [1.0] * 7)
    rate_hz: float = 40.0
    window: int = 40
    filters: tuple[int, ...] = (64, 64, 64)
    kernels: tuple[int, ...] = (3, 3, 3)
    name: str = "fcn"
    early_threshold: float | None = None  # an early-decision model's calibrated confidence
    # What that confidence is: "top", the top class's probability; "receive", the larger of
    # P(hold, pull or pull-up) and its complement, what a release rests on (early.py).
    early_confidence: str = "top"
    onset: dict | None = None  # the OnsetRule its windows were cut with (onset.py)
    inputs: str = "torque"  # what its channels are: joint torques, or the wrench (wrench.py)
    grasp: str = "power"  # where the wrench's moments are taken (gen3.GRASP_CENTRES_TOOL)

    def __post_init__(self) -> None:
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout {self.layout!r} must be one of {LAYOUTS}")
        if self.early_confidence not in CONFIDENCES:
            raise ValueError(f"early_confidence must be one of {CONFIDENCES}")


def confidence(probabilities: np.ndarray, labels: list[str], kind: str) -> np.ndarray:
    """(…, classes) probabilities → (…) the confidence an early decision is judged by."""
    if kind == "top":
        return probabilities.max(axis=-1)
    receive = np.array([label in RECEIVE_ACTIONS for label in labels])
    share = probabilities[..., receive].sum(axis=-1)
    return np.maximum(share, 1.0 - share)


class FCN(nn.Module):
    def __init__(
        self,
        in_channels: int,
        classes: int,
        filters: tuple[int, ...] = (64, 64, 64),
        kernels: tuple[int, ...] = (3, 3, 3),
    ) -> None:
        super().__init__()
        blocks: list[nn.Module] = []
        channels = in_channels
        for width, kernel in zip(filters, kernels, strict=True):
            blocks += [
                nn.Conv1d(channels, width, kernel, padding="same"),
                nn.BatchNorm1d(width),
                nn.ReLU(),
            ]
            channels = width
        self.features = nn.Sequential(*blocks)
        self.head = nn.Linear(channels, classes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x).mean(dim=-1))

    def infer(self, x: torch.Tensor) -> torch.Tensor:
        """``forward`` as the model in eval mode computes it, through torch's functional
        operations on the same parameters: the same kernels in the same order, so the same
        logits bit for bit, without the module calls around them. For an early model, which
        classifies its prefix at every joint state of an act, the 13 module calls were about
        a third of one window's inference (bench/bench_torque.py)."""
        blocks = iter(self.features)
        for conv, norm, _relu in zip(blocks, blocks, blocks, strict=True):
            assert isinstance(conv, nn.Conv1d) and isinstance(norm, nn.BatchNorm1d)
            x = functional.conv1d(x, conv.weight, conv.bias, padding=conv.padding)
            x = functional.batch_norm(
                x, norm.running_mean, norm.running_var, norm.weight, norm.bias, False, 0.0, norm.eps
            )
            x = functional.relu(x)
        return functional.linear(x.mean(dim=-1), self.head.weight, self.head.bias)


def arrange(windows: np.ndarray, config: ModelConfig) -> torch.Tensor:
    """(N, channels, L) baseline-free windows → the network's input for the configured layout."""
    values = (
        np.asarray(windows, dtype=np.float32)
        / np.asarray(config.joint_scale, dtype=np.float32)[:, None]
    )
    if config.layout == "thesis":
        values = values.reshape(len(values), 1, -1)  # joint_1's 40 samples, then joint_2's …
    return torch.from_numpy(np.ascontiguousarray(values))


def build(config: ModelConfig) -> FCN:
    channels = 1 if config.layout == "thesis" else len(config.joint_scale)
    return FCN(channels, len(config.labels), tuple(config.filters), tuple(config.kernels))


class Classifier:
    """A trained model ready to classify windows."""

    def __init__(self, model: FCN, config: ModelConfig) -> None:
        self.model = model.eval()
        self.config = config

    def probabilities(self, windows: np.ndarray) -> np.ndarray:
        """(N, 7, L) windows → (N, classes) probabilities."""
        x = arrange(windows, self.config)
        with torch.inference_mode():
            logits = self.model.infer(x)
            return torch.softmax(logits, dim=-1).numpy().astype(float)

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"config": asdict(self.config), "state_dict": self.model.state_dict()}, path)

    @classmethod
    def load(cls, path: Path) -> "Classifier":
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
        raw = dict(checkpoint["config"])
        raw["filters"], raw["kernels"] = tuple(raw["filters"]), tuple(raw["kernels"])
        config = ModelConfig(**raw)
        model = build(config)
        model.load_state_dict(checkpoint["state_dict"])
        return cls(model, config)

    def describe(self) -> str:
        return json.dumps(asdict(self.config))
