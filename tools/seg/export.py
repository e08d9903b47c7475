"""ONNX export (one file, opset 17), the model card, and static int8 quantisation."""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tools.seg.onnx_graph import LOGITS_NAME, constant_upsampling

if TYPE_CHECKING:
    import torch

OPSET = 17
INPUT_NAME, OUTPUT_NAME = "image", LOGITS_NAME
OUTPUT_LAYOUT = "NCHW float32 logits"  # the app's softmax is faster than onnxruntime's


def export_onnx(net: torch.nn.Module, path: Path, tile_px: int) -> int:
    """Write `net` as one ONNX file: (N, 3, H, W) float32 -> (N, C, H, W) logits, its
    upsampling by constant factors; returns the number of px H and W must be multiples of."""
    import torch

    net.eval()
    dummy = torch.zeros(1, 3, tile_px, tile_px)
    torch.onnx.export(
        net, (dummy,), str(path), dynamo=False, opset_version=OPSET,
        input_names=[INPUT_NAME], output_names=[OUTPUT_NAME],
        dynamic_axes={INPUT_NAME: {0: "batch", 2: "height", 3: "width"},
                      OUTPUT_NAME: {0: "batch", 2: "height", 3: "width"}},
    )
    return constant_upsampling(path, path, tile_px, INPUT_NAME)


def write_card(path: Path, card: dict[str, object]) -> None:
    path.write_text(json.dumps(card, indent=2) + "\n")


def quantize_int8(fp32_path: Path, int8_path: Path, calibration: Sequence[np.ndarray]) -> None:
    """Static QDQ quantisation calibrated on normalised tiles: uint8 activations and
    per-channel int8 weights (U8S8, the fast kernels of onnxruntime on x86-64 with VNNI
    and on ARM; int8 activations ran at the speed of fp32 here)."""
    from onnxruntime.quantization import (
        CalibrationDataReader,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.it: Iterator[np.ndarray] = iter(calibration)

        def get_next(self) -> dict[str, np.ndarray] | None:
            x = next(self.it, None)
            return None if x is None else {INPUT_NAME: x[None].astype(np.float32)}

    pre = int8_path.with_suffix(".pre.onnx")
    quant_pre_process(str(fp32_path), str(pre), skip_symbolic_shape=True)
    try:
        quantize_static(str(pre), str(int8_path), Reader(), quant_format=QuantFormat.QDQ,
                        per_channel=True, activation_type=QuantType.QUInt8,
                        weight_type=QuantType.QInt8)
    finally:
        pre.unlink(missing_ok=True)
