"""Graph edits of an exported segmentation model: the final softmax removed, weights kept."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx  # the train extra's; the test extra has it too
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from tools.seg.onnx_graph import strip_final_softmax


def tiny_model(path: Path, axis: int = 1) -> None:
    """A 1x1 convolution (3 -> 4 classes) and a softmax over `axis`."""
    w = numpy_helper.from_array(
        np.random.default_rng(0).standard_normal((4, 3, 1, 1)).astype(np.float32), "w")
    graph = helper.make_graph(
        [helper.make_node("Conv", ["image", "w"], ["scores"]),
         helper.make_node("Softmax", ["scores"], ["likelihoods"], axis=axis)],
        "tiny", [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, 8, 8])],
        [helper.make_tensor_value_info("likelihoods", TensorProto.FLOAT, [1, 4, 8, 8])],
        [w])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))


def run(path: Path, x: np.ndarray) -> tuple[str, np.ndarray]:
    s = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return s.get_outputs()[0].name, s.run(None, {"image": x})[0]


def test_the_stripped_graph_gives_the_logits_of_the_same_weights(tmp_path: Path) -> None:
    tiny_model(tmp_path / "a.onnx")
    strip_final_softmax(tmp_path / "a.onnx", tmp_path / "b.onnx")
    x = np.random.default_rng(1).standard_normal((1, 3, 8, 8)).astype(np.float32)
    _, lik = run(tmp_path / "a.onnx", x)
    name, logits = run(tmp_path / "b.onnx", x)
    assert name == "logits"
    soft = np.exp(logits - logits.max(1, keepdims=True))
    assert np.allclose(soft / soft.sum(1, keepdims=True), lik, atol=1e-6)


def test_a_softmax_over_another_axis_or_none_is_refused(tmp_path: Path) -> None:
    tiny_model(tmp_path / "a.onnx", axis=2)
    with pytest.raises(ValueError, match="over axis 2"):
        strip_final_softmax(tmp_path / "a.onnx", tmp_path / "b.onnx")
    tiny_model(tmp_path / "c.onnx")
    strip_final_softmax(tmp_path / "c.onnx", tmp_path / "d.onnx")
    with pytest.raises(ValueError, match="not made by a Softmax"):
        strip_final_softmax(tmp_path / "d.onnx", tmp_path / "e.onnx")
