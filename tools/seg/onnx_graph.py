"""Edits of an exported segmentation graph that keep its weights (needs the `onnx` package,
in the `train` extra)."""

from __future__ import annotations

from pathlib import Path

LOGITS_NAME = "logits"


def strip_final_softmax(src: Path, dst: Path, output_name: str = LOGITS_NAME) -> None:
    """Write `src` without the softmax over the class axis that makes its only output: the
    graph then gives the logits, as `output_name`. ValueError when the output is not made
    by such a softmax."""
    import onnx

    model = onnx.load(str(src))
    graph = model.graph
    if len(graph.output) != 1:
        raise ValueError(f"{src}: expected one output, found {len(graph.output)}")
    out = graph.output[0]
    producers = [n for n in graph.node if out.name in n.output]
    if len(producers) != 1 or producers[0].op_type != "Softmax":
        raise ValueError(f"{src}: output {out.name!r} is not made by a Softmax node")
    softmax = producers[0]
    axis = next((a.i for a in softmax.attribute if a.name == "axis"), -1)
    if axis != 1:
        raise ValueError(f"{src}: the final softmax is over axis {axis}, not the class axis 1")
    logits = softmax.input[0]
    graph.node.remove(softmax)
    for node in graph.node:  # the logits tensor takes the output's new name
        node.output[:] = [output_name if o == logits else o for o in node.output]
        node.input[:] = [output_name if i == logits else i for i in node.input]
    out.name = output_name
    onnx.checker.check_model(model)
    onnx.save(model, str(dst))
