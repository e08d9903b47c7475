"""Start a training run from a shipped ONNX model instead of a torch checkpoint.

The exporter folds each batch norm into the convolution before it, so an exported UNet
holds one weight and one bias per convolution. `load_fused_onnx` writes them back into a
freshly built network of the same architecture: each convolution takes its fused weight,
its batch norm becomes the identity plus the fused bias (mean 0, variance 1 - eps, scale 1).
The network then computes what the ONNX file computes, provided its batch norms run on
their stored statistics: `freeze_batchnorm` keeps them so while the rest trains.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from tools.seg.unet import ENCODERS, UNet


class FusedWeightsError(ValueError):
    """The ONNX file's convolutions do not match the network's."""


def _convs_in_run_order(net: nn.Module, example: torch.Tensor
                        ) -> list[tuple[nn.Conv2d, nn.BatchNorm2d | None]]:
    """Every convolution in the order a forward pass runs it, with the batch norm that
    takes its output directly (None where none does)."""
    order: list[tuple[nn.Conv2d, nn.BatchNorm2d | None]] = []
    last_out: dict[str, torch.Tensor] = {}

    def on_conv(module: nn.Module, _inp: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
        order.append((module, None))  # type: ignore[arg-type]
        last_out["conv"] = out

    def on_bn(module: nn.Module, inp: tuple[torch.Tensor, ...], _out: torch.Tensor) -> None:
        if order and order[-1][1] is None and inp[0] is last_out.get("conv"):
            order[-1] = (order[-1][0], module)  # type: ignore[assignment]

    hooks = [m.register_forward_hook(on_conv) for m in net.modules() if isinstance(m, nn.Conv2d)]
    hooks += [m.register_forward_hook(on_bn) for m in net.modules()
              if isinstance(m, nn.BatchNorm2d)]
    was_training = net.training
    try:
        net.eval()
        with torch.no_grad():
            net(example)
    finally:
        for h in hooks:
            h.remove()
        net.train(was_training)
    return order


def _onnx_conv_weights(path: Path) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """(weight, bias or None) of every Conv node of the ONNX graph, in graph order."""
    import onnx
    from onnx import numpy_helper

    graph = onnx.load(str(path)).graph
    init = {i.name: numpy_helper.to_array(i) for i in graph.initializer}
    out = []
    for node in graph.node:
        if node.op_type != "Conv":
            continue
        if node.input[1] not in init:
            raise FusedWeightsError(f"{path}: Conv node {node.name!r} has no stored weight")
        bias = init.get(node.input[2]) if len(node.input) > 2 else None
        out.append((init[node.input[1]], bias))
    return out


def load_fused_onnx(net: nn.Module, path: Path, example: torch.Tensor) -> int:
    """Load the ONNX file's fused convolution weights into `net` (see the module's
    docstring); the number of convolutions loaded. FusedWeightsError naming the first
    mismatch when the file's convolutions are not the network's, in count or shape."""
    ours = _convs_in_run_order(net, example)
    theirs = _onnx_conv_weights(path)
    if len(ours) != len(theirs):
        raise FusedWeightsError(f"{path}: {len(theirs)} convolutions, the network has"
                                f" {len(ours)}: another architecture")
    with torch.no_grad():
        for i, ((conv, bn), (weight, bias)) in enumerate(zip(ours, theirs, strict=True)):
            if tuple(weight.shape) != tuple(conv.weight.shape):
                raise FusedWeightsError(f"{path}: convolution {i} has weight shape"
                                        f" {tuple(weight.shape)}, the network's is"
                                        f" {tuple(conv.weight.shape)}")
            conv.weight.copy_(torch.from_numpy(np.array(weight)))
            b = torch.zeros(weight.shape[0]) if bias is None else torch.from_numpy(np.array(bias))
            if bn is None:
                if conv.bias is None:
                    if bias is not None and np.any(bias != 0):
                        raise FusedWeightsError(f"{path}: convolution {i} has a bias the"
                                                " network has no place for")
                else:
                    conv.bias.copy_(b)
                continue
            if conv.bias is not None:
                conv.bias.zero_()
            bn.weight.fill_(1.0)
            bn.bias.copy_(b)
            bn.running_mean.zero_()
            bn.running_var.fill_(1.0 - bn.eps)
    return len(ours)


def unet_from_onnx(path: Path, n_classes: int, example: torch.Tensor) -> UNet:
    """A UNet of whichever encoder the exported file's convolutions fit, its weights loaded
    (`load_fused_onnx`); FusedWeightsError when none fits."""
    for encoder in ENCODERS:
        net = UNet(n_classes, encoder)
        try:
            load_fused_onnx(net, path, example)
        except FusedWeightsError:
            continue
        return net
    raise FusedWeightsError(f"{path}: no UNet of {n_classes} classes with a"
                            f" {' / '.join(ENCODERS)} encoder has its convolutions")


def freeze_batchnorm(net: nn.Module) -> None:
    """Put every batch norm of `net` on its stored statistics (eval mode); its scale and
    shift still train. Call after every `net.train()`."""
    for m in net.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.eval()
