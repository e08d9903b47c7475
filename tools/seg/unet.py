"""UNet with a ResNet encoder on plain torch (torchvision is not usable beside torch here)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F


@dataclass(frozen=True)
class EncoderSpec:
    """A ResNet encoder: blocks and widths per stage, and the stem."""

    blocks: tuple[int, int, int, int]
    widths: tuple[int, int, int, int]
    stem_width: int
    stem_stride: int
    stem_pool: bool


ENCODERS = {
    # the paper's backbone (about 98 MB as fp32 ONNX with its decoder)
    "resnet34": EncoderSpec((3, 4, 6, 3), (64, 128, 256, 512), 64, 2, True),
    "resnet18": EncoderSpec((2, 2, 2, 2), (64, 128, 256, 512), 64, 2, True),
    # for the Pi and for CPU training: narrow, half-resolution stem, no pooling
    "lite": EncoderSpec((1, 1, 2, 1), (16, 32, 64, 128), 16, 2, False),
}


def _conv_bn(cin: int, cout: int, stride: int = 1, k: int = 3) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class BasicBlock(nn.Module):
    """ResNet basic block: two 3x3 convolutions with a residual connection."""

    def __init__(self, cin: int, cout: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.down = None
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False),
                                      nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)), inplace=True)
        y = self.bn2(self.conv2(y))
        return F.relu(y + (x if self.down is None else self.down(x)), inplace=True)


class ResNetEncoder(nn.Module):
    def __init__(self, spec: EncoderSpec, in_channels: int = 3) -> None:
        super().__init__()
        k = 7 if spec.stem_stride == 2 else 3
        self.stem = _conv_bn(in_channels, spec.stem_width, spec.stem_stride, k)
        self.pool = nn.MaxPool2d(3, 2, 1) if spec.stem_pool else nn.Identity()
        stages, cin = [], spec.stem_width
        for i, (n, w) in enumerate(zip(spec.blocks, spec.widths, strict=True)):
            blocks = [BasicBlock(cin, w, 1 if i == 0 else 2)]
            blocks += [BasicBlock(w, w, 1) for _ in range(n - 1)]
            stages.append(nn.Sequential(*blocks))
            cin = w
        self.stages = nn.ModuleList(stages)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.stem(x)
        feats = [x]
        x = self.pool(x)
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        return feats  # stem, stage1..stage4


class UNet(nn.Module):
    """UNet decoder over a ResNet encoder; logits at the input's resolution."""

    def __init__(self, num_classes: int, encoder: str = "lite", in_channels: int = 3) -> None:
        super().__init__()
        if encoder not in ENCODERS:
            raise ValueError(f"unknown encoder {encoder!r} (choose from {', '.join(ENCODERS)})")
        spec = ENCODERS[encoder]
        self.encoder_name = encoder
        self.encoder = ResNetEncoder(spec, in_channels)
        skips = [spec.stem_width, *spec.widths]
        decoders, cin = [], skips[-1]
        for skip in reversed(skips[:-1]):
            out = max(skip, 16)
            decoders.append(nn.Sequential(_conv_bn(cin + skip, out), _conv_bn(out, out)))
            cin = out
        self.decoders = nn.ModuleList(decoders)
        self.head = nn.Conv2d(cin, num_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.decode(self.encoder(x), x.shape[-2:])

    def decode(self, feats: list[torch.Tensor], size: torch.Size) -> torch.Tensor:
        """Logits at `size` from the encoder's features (stem, stage 1..4)."""
        y = feats[-1]
        for dec, skip in zip(self.decoders, reversed(feats[:-1]), strict=True):
            y = F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            y = dec(torch.cat([y, skip], dim=1))
        if y.shape[-2:] != size:
            y = F.interpolate(y, size=size, mode="bilinear", align_corners=False)
        return self.head(y)
