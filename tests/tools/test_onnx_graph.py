"""Graph edits of an exported segmentation model that keep its weights: the final softmax
removed, upsampling by constant factors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx  # the train extra's; the test extra has it too
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from tools.seg.onnx_graph import constant_upsampling, strip_final_softmax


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


def shape_sized_unet(path: Path, out_px: int | None = None) -> None:
    """A two-level UNet as the exporter writes `F.interpolate(y, size=skip.shape[-2:])`: a
    stride-2 convolution, a Resize whose sizes are read from the input's shape, an identity
    Resize sized by its own input, a concat with the input and a 1x1 head. `out_px`: size
    the upsampling to a fixed side instead (a factor that is not whole)."""
    rng = np.random.default_rng(0)
    init = [numpy_helper.from_array(rng.standard_normal(s).astype(np.float32), n)
            for n, s in (("w_down", (4, 3, 3, 3)), ("w_head", (5, 7, 1, 1)))]
    init += [numpy_helper.from_array(np.array(v, np.int64), n) for n, v in
             (("i0", [0]), ("i2", [2]), ("i4", [4]))]
    nodes = [helper.make_node("Conv", ["image", "w_down"], ["down"], strides=[2, 2],
                              pads=[1, 1, 1, 1]),
             helper.make_node("Shape", ["down"], ["down_shape"]),
             helper.make_node("Slice", ["down_shape", "i0", "i2"], ["nc"]),
             helper.make_node("Shape", ["image"], ["image_shape"]),
             helper.make_node("Slice", ["image_shape", "i2", "i4"], ["hw"])]
    if out_px is not None:
        init.append(numpy_helper.from_array(np.array([out_px, out_px], np.int64), "fixed"))
        nodes[-1] = helper.make_node("Identity", ["fixed"], ["hw"])
    nodes += [helper.make_node("Concat", ["nc", "hw"], ["sizes"], axis=0),
              helper.make_node("Resize", ["down", "", "", "sizes"], ["up"], mode="linear"),
              helper.make_node("Shape", ["up"], ["up_shape"]),
              helper.make_node("Resize", ["up", "", "", "up_shape"], ["same"], mode="linear"),
              helper.make_node("Concat", ["same", "image"], ["cat"], axis=1),
              helper.make_node("Conv", ["cat", "w_head"], ["logits"])]
    graph = helper.make_graph(
        nodes, "unet", [helper.make_tensor_value_info("image", TensorProto.FLOAT,
                                                      ["n", 3, "h", "w"])],
        [helper.make_tensor_value_info("logits", TensorProto.FLOAT, ["n", 5, "h", "w"])], init)
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))


def test_upsampling_by_constant_factors_gives_the_same_logits(tmp_path: Path) -> None:
    shape_sized_unet(tmp_path / "a.onnx")
    assert constant_upsampling(tmp_path / "a.onnx", tmp_path / "b.onnx", 16) == 2
    x = np.random.default_rng(1).standard_normal((2, 3, 24, 32)).astype(np.float32)
    assert np.allclose(run(tmp_path / "a.onnx", x)[1], run(tmp_path / "b.onnx", x)[1],
                       atol=1e-5)
    ops = [n.op_type for n in onnx.load(str(tmp_path / "b.onnx")).graph.node]
    assert ops.count("Resize") == 1 and "Shape" not in ops and "Slice" not in ops
    # a graph already edited is left as it is
    assert constant_upsampling(tmp_path / "b.onnx", tmp_path / "c.onnx", 16) == 2
    assert (tmp_path / "b.onnx").read_bytes() == (tmp_path / "c.onnx").read_bytes()


def test_upsampling_to_a_fixed_size_is_refused(tmp_path: Path) -> None:
    shape_sized_unet(tmp_path / "a.onnx", out_px=12)  # 8 px up to 12: a factor of 1.5
    with pytest.raises(ValueError, match="not a whole factor"):
        constant_upsampling(tmp_path / "a.onnx", tmp_path / "b.onnx", 16)
