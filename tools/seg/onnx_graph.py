"""Edits of an exported segmentation graph that keep its weights (needs the `onnx` package,
in the `train` extra)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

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


def constant_upsampling(src: Path, dst: Path, tile_px: int, input_name: str = "image") -> int:
    """Write `src` with each Resize scaled by constant factors instead of sizes computed at
    run time from other tensors' shapes (the exporter's `size=skip.shape`), identity
    Resizes removed and the shape arithmetic dropped; the same weights and, on inputs whose
    sides are multiples of the returned number of px, the same outputs. Those shape reads
    kept quantised tensors from staying int8 and float ones in onnxruntime's blocked layout.
    The factors are read from a (1, 3, tile_px, tile_px) run; ValueError when one is not a
    whole number, or differs between height and width."""
    import onnx
    import onnxruntime as ort
    from onnx import helper, numpy_helper

    model = onnx.load(str(src))
    graph = model.graph
    resizes = [n for n in graph.node if n.op_type == "Resize" and len(n.input) > 3
               and n.input[3]]
    if not resizes:
        onnx.save(model, str(dst))
        return _side_multiple(graph)
    probe = onnx.ModelProto()
    probe.CopyFrom(model)
    del probe.graph.output[:]
    names = [t for n in resizes for t in (n.input[0], n.output[0])]
    probe.graph.output.extend(helper.make_empty_tensor_value_info(t) for t in names)
    _drop_unused(probe.graph)
    session = ort.InferenceSession(probe.SerializeToString(), providers=["CPUExecutionProvider"])
    shapes = dict(zip(names, (a.shape for a in session.run(
        names, {input_name: np.zeros((1, 3, tile_px, tile_px), np.float32)})), strict=True))
    renamed: dict[str, str] = {}
    for node in resizes:
        before, after = shapes[node.input[0]], shapes[node.output[0]]
        factors = [b / a for a, b in zip(before, after, strict=True)]
        if factors[:2] != [1.0, 1.0] or factors[2] != factors[3] or not factors[2].is_integer():
            raise ValueError(f"{src}: Resize {node.name!r} maps {before} to {after}, not a"
                             " whole factor alike in height and width")
        if factors[2] == 1.0:  # the identity: its consumers read its input
            renamed[node.output[0]] = node.input[0]
            graph.node.remove(node)
            continue
        scales = f"{node.name}_scales"
        graph.initializer.append(numpy_helper.from_array(np.array(factors, np.float32), scales))
        node.input[:] = [node.input[0], "", scales]
    for node in graph.node:
        node.input[:] = [renamed.get(i, i) for i in node.input]
    _drop_unused(graph)
    onnx.checker.check_model(model)
    onnx.save(model, str(dst))
    return _side_multiple(graph)


def _side_multiple(graph) -> int:
    """The product of the graph's constant Resize factors: input sides must divide by it."""
    from onnx import numpy_helper

    inits = {i.name: i for i in graph.initializer}
    multiple = 1
    for node in graph.node:
        if node.op_type == "Resize" and len(node.input) > 2 and node.input[2] in inits:
            multiple *= int(numpy_helper.to_array(inits[node.input[2]])[2])
    return multiple


def _drop_unused(graph) -> None:
    """Remove the nodes and initialisers nothing reads (the graph's outputs count)."""
    outputs = {o.name for o in graph.output}
    while True:
        read = {i for n in graph.node for i in n.input} | outputs
        dead = [n for n in graph.node if not any(o in read for o in n.output)]
        if not dead:
            break
        for node in dead:
            graph.node.remove(node)
    read = {i for n in graph.node for i in n.input}
    for init in [i for i in graph.initializer if i.name not in read]:
        graph.initializer.remove(init)
