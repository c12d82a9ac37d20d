"""SSD networks: a backbone that yields feature maps at several scales, and the heads.

Two backbones: ``light``, a small stack of 3×3 conv + batch norm + ReLU built to run at
camera rate on one CPU core (the default), and ``vgg16``, the thesis's SSD300 base (VGG-16
through conv5_3, the dilated conv6 and 1×1 conv7 in place of the fully connected layers,
then SSD's extra layers; conv4_3 goes through SSD's learnt L2 normalisation). A
:class:`DetectorConfig` fully describes a network; checkpoints carry it, so a saved model
loads without knowing how it was trained.
"""

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from services.fingertip_detector.ssd import PriorConfig, make_priors

CLASSES = ("background", "finger", "thumb")  # class index = position; detections use i − 1

LIGHT_PRIORS = PriorConfig(
    min_sizes=(12.0, 30.0, 60.0, 110.0),
    max_sizes=(22.0, 52.0, 100.0, 170.0),
    aspect_ratios=((2.0,), (2.0,), (2.0,), (2.0,)),
)
SSD300_PRIORS = PriorConfig(
    min_sizes=(30.0, 60.0, 111.0, 162.0, 213.0, 264.0),
    max_sizes=(60.0, 111.0, 162.0, 213.0, 264.0, 315.0),
    aspect_ratios=((2.0,), (2.0, 3.0), (2.0, 3.0), (2.0, 3.0), (2.0,), (2.0,)),
)


@dataclass(frozen=True)
class DetectorConfig:
    backbone: str = "light"  # "light" or "vgg16"
    input_size: tuple[int, int] = (320, 192)  # width, height the network sees
    widths: tuple[int, ...] = (16, 32, 64, 128)  # light backbone only
    priors: PriorConfig = field(default_factory=lambda: LIGHT_PRIORS)
    classes: tuple[str, ...] = CLASSES

    @classmethod
    def vgg16(cls) -> "DetectorConfig":
        return cls(backbone="vgg16", input_size=(300, 300), priors=SSD300_PRIORS)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "DetectorConfig":
        priors = data["priors"]
        return cls(
            backbone=data["backbone"],
            input_size=tuple(data["input_size"]),
            widths=tuple(data["widths"]),
            priors=PriorConfig(
                tuple(priors["min_sizes"]),
                tuple(priors["max_sizes"]),
                tuple(tuple(r) for r in priors["aspect_ratios"]),
            ),
            classes=tuple(data["classes"]),
        )


def _conv(inputs: int, outputs: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(inputs, outputs, 3, stride, 1, bias=False),
        nn.BatchNorm2d(outputs),
        nn.ReLU(inplace=True),
    )


class LightBackbone(nn.Module):
    """Feature maps at strides 8, 16, 32 and 64."""

    def __init__(self, widths: tuple[int, ...]) -> None:
        super().__init__()
        a, b, c, d = widths
        self.stem = nn.Sequential(
            _conv(3, a, 2), _conv(a, b, 2), _conv(b, b), _conv(b, c, 2), _conv(c, c)
        )
        self.stage2 = nn.Sequential(_conv(c, d, 2), _conv(d, d))
        self.stage3 = _conv(d, d, 2)
        self.stage4 = _conv(d, d, 2)
        self.channels = (c, d, d, d)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        f1 = self.stem(x)
        f2 = self.stage2(f1)
        f3 = self.stage3(f2)
        return [f1, f2, f3, self.stage4(f3)]


class L2Norm(nn.Module):
    """SSD's channel-wise L2 normalisation with a learnt scale (initially 20)."""

    def __init__(self, channels: int, scale: float = 20.0) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.full((channels,), scale))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x / x.norm(dim=1, keepdim=True).clamp(min=1e-10) * self.weight[None, :, None, None]


class VGG16Backbone(nn.Module):
    """SSD300's VGG-16 base and extra layers: conv4_3, conv7, conv8_2 … conv11_2."""

    def __init__(self) -> None:
        super().__init__()

        def block(inputs: int, outputs: int, convs: int) -> list[nn.Module]:
            layers: list[nn.Module] = []
            for index in range(convs):
                layers += [
                    nn.Conv2d(inputs if index == 0 else outputs, outputs, 3, padding=1),
                    nn.ReLU(True),
                ]
            return layers

        pool = nn.MaxPool2d(2, 2, ceil_mode=True)
        self.to_conv4_3 = nn.Sequential(
            *block(3, 64, 2),
            pool,
            *block(64, 128, 2),
            pool,
            *block(128, 256, 3),
            nn.MaxPool2d(2, 2, ceil_mode=True),
            *block(256, 512, 3),
        )
        self.to_conv7 = nn.Sequential(
            nn.MaxPool2d(2, 2, ceil_mode=True),
            *block(512, 512, 3),
            nn.MaxPool2d(3, 1, 1),
            nn.Conv2d(512, 1024, 3, padding=6, dilation=6),
            nn.ReLU(True),
            nn.Conv2d(1024, 1024, 1),
            nn.ReLU(True),
        )
        self.l2norm = L2Norm(512)

        def extra(
            inputs: int, middle: int, outputs: int, stride: int, padding: int
        ) -> nn.Sequential:
            return nn.Sequential(
                nn.Conv2d(inputs, middle, 1),
                nn.ReLU(True),
                nn.Conv2d(middle, outputs, 3, stride, padding),
                nn.ReLU(True),
            )

        self.extras = nn.ModuleList(
            [
                extra(1024, 256, 512, 2, 1),
                extra(512, 128, 256, 2, 1),
                extra(256, 128, 256, 1, 0),
                extra(256, 128, 256, 1, 0),
            ]
        )
        self.channels = (512, 1024, 512, 256, 256, 256)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        conv4_3 = self.to_conv4_3(x)
        features = [self.l2norm(conv4_3)]
        x = self.to_conv7(conv4_3)
        features.append(x)
        for layer in self.extras:
            x = layer(x)
            features.append(x)
        return features


class SSD(nn.Module):
    """Backbone plus one 3×3 conv per feature map for offsets and one for class scores."""

    priors: torch.Tensor  # a buffer: it moves and saves with the model, never trains

    def __init__(self, config: DetectorConfig) -> None:
        super().__init__()
        self.config = config
        if config.backbone == "light":
            self.backbone: nn.Module = LightBackbone(config.widths)
        elif config.backbone == "vgg16":
            self.backbone = VGG16Backbone()
        else:
            raise ValueError(f"backbone {config.backbone!r} must be 'light' or 'vgg16'")
        per_cell = config.priors.per_cell()
        channels = self.backbone.channels
        if len(per_cell) != len(channels):
            raise ValueError(f"the {config.backbone} backbone has {len(channels)} feature maps")
        classes = len(config.classes)
        self.loc = nn.ModuleList(
            nn.Conv2d(c, n * 4, 3, padding=1) for c, n in zip(channels, per_cell, strict=True)
        )
        self.conf = nn.ModuleList(
            nn.Conv2d(c, n * classes, 3, padding=1) for c, n in zip(channels, per_cell, strict=True)
        )
        self.register_buffer(
            "priors",
            make_priors(config.priors, self.feature_shapes(), config.input_size),
            persistent=False,
        )

    def feature_shapes(self) -> list[tuple[int, int]]:
        width, height = self.config.input_size
        training = self.training
        self.eval()
        with torch.no_grad():
            shapes = [tuple(f.shape[-2:]) for f in self.backbone(torch.zeros(1, 3, height, width))]
        self.train(training)
        return shapes

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 3, H, W) normalised images → offsets (B, P, 4) and logits (B, P, classes)."""
        batch = images.shape[0]
        offsets, logits = [], []
        for feature, loc, conf in zip(self.backbone(images), self.loc, self.conf, strict=True):
            offsets.append(loc(feature).permute(0, 2, 3, 1).reshape(batch, -1, 4))
            logits.append(
                conf(feature).permute(0, 2, 3, 1).reshape(batch, -1, len(self.config.classes))
            )
        return torch.cat(offsets, 1), torch.cat(logits, 1)


def save(model: SSD, path: Path, extra: dict[str, Any] | None = None) -> None:
    state = {k: v.half() if v.is_floating_point() else v for k, v in model.state_dict().items()}
    torch.save({"config": model.config.to_dict(), "state": state, "extra": extra or {}}, path)


def load(path: Path) -> tuple[SSD, dict[str, Any]]:
    """A saved model, in eval mode, and the extras saved with it."""
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    model = SSD(DetectorConfig.from_dict(checkpoint["config"]))
    model.load_state_dict(
        {k: v.float() if v.is_floating_point() else v for k, v in checkpoint["state"].items()}
    )
    return model.eval(), checkpoint.get("extra", {})
