"""Heatmap UNet with a domain classifier behind a gradient-reversal layer (DANN)."""

from __future__ import annotations

import torch
from torch import nn

from tools.seg.unet import ENCODERS, UNet


class _ReverseGrad(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, lam: float) -> torch.Tensor:  # type: ignore[override]
        ctx.lam = lam
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):  # type: ignore[override]
        return -ctx.lam * grad, None


def reverse_grad(x: torch.Tensor, lam: float) -> torch.Tensor:
    """Identity forward; the gradient times -lam backward."""
    return _ReverseGrad.apply(x, lam)


class HeatmapDANN(nn.Module):
    """Leaf-centre heatmap logits and a domain logit from the encoder's deepest features."""

    def __init__(self, encoder: str = "lite") -> None:
        super().__init__()
        self.unet = UNet(1, encoder)
        width = ENCODERS[encoder].widths[-1]
        self.domain = nn.Sequential(nn.Conv2d(width, 64, 3, padding=1), nn.ReLU(inplace=True),
                                    nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(64, 1))

    def forward(self, x: torch.Tensor, lam: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
        feats = self.unet.encoder(x)
        heat = self.unet.decode(feats, x.shape[-2:])
        return heat, self.domain(reverse_grad(feats[-1], lam))


class HeatmapExport(nn.Module):
    """The exported graph: normalised RGB crop in, heatmap 0..1 out."""

    def __init__(self, net: HeatmapDANN) -> None:
        super().__init__()
        self.unet = net.unet

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.unet(x))
