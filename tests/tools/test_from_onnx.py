"""A training run can start from an exported ONNX model: its fused weights load back into
the network, which then computes what the file computes (needs the `train` extra)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

torch = pytest.importorskip("torch")

from tools.seg.export import export_onnx  # noqa: E402
from tools.seg.from_onnx import (  # noqa: E402
    FusedWeightsError,
    freeze_batchnorm,
    load_fused_onnx,
    unet_from_onnx,
)
from tools.seg.unet import UNet  # noqa: E402


def _trained_like(classes: int, seed: int) -> UNet:
    """A lite UNet with random weights and random batch-norm statistics and scales."""
    torch.manual_seed(seed)
    net = UNet(classes, "lite")
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.normal_(0, 0.5)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.normal_(0, 0.2)
    return net.eval()


def test_loaded_network_matches_onnxruntime_and_stays_so_in_training(tmp_path: Path) -> None:
    path = tmp_path / "seg.onnx"
    export_onnx(_trained_like(11, 0), path, 64)
    x = np.random.default_rng(1).normal(size=(2, 3, 96, 96)).astype(np.float32)
    expected = ort.InferenceSession(str(path)).run(None, {"image": x})[0]

    net = UNet(11, "lite")
    assert load_fused_onnx(net, path, torch.zeros(1, 3, 64, 64)) == 23
    net.train()
    freeze_batchnorm(net)  # the frozen statistics are the fused identity
    with torch.no_grad():
        got = net(torch.from_numpy(x)).numpy()
    assert np.abs(got - expected).max() < 1e-4 * max(1.0, float(np.abs(expected).max()))
    assert all(not m.training for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d))


def test_another_architecture_is_refused_by_name(tmp_path: Path) -> None:
    path = tmp_path / "seg.onnx"
    export_onnx(_trained_like(11, 0), path, 64)
    with pytest.raises(FusedWeightsError, match=r"seg.onnx: convolution 22 has weight shape"):
        load_fused_onnx(UNet(1, "lite"), path, torch.zeros(1, 3, 64, 64))
    with pytest.raises(FusedWeightsError, match="another architecture"):
        load_fused_onnx(UNet(11, "resnet18"), path, torch.zeros(1, 3, 64, 64))


def test_the_encoder_is_read_from_the_file(tmp_path: Path) -> None:
    path = tmp_path / "seg.onnx"
    export_onnx(_trained_like(11, 0), path, 64)
    net = unet_from_onnx(path, 11, torch.zeros(1, 3, 64, 64))
    assert net.encoder_name == "lite"
    with pytest.raises(FusedWeightsError, match="no UNet of 1 classes"):
        unet_from_onnx(path, 1, torch.zeros(1, 3, 64, 64))
