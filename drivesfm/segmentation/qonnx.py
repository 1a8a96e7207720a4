"""QONNX -> standard ONNX: the publisher's quantised graph made runnable by plain onnxruntime.

Networks exported with Brevitas in the QONNX format (e.g. P-ENet's
``hardware/models/p-enet_cityscapes.onnx``) carry ``Quant`` nodes of the
``onnx.brevitas`` / ``qonnx.custom_op.general`` domains, which onnxruntime cannot run,
a fixed input size, and their initialisers listed as graph inputs. :func:`convert`
rewrites them (the ``qonnx`` package's transformations do more, but pin an older onnx):

- a ``Quant`` of a constant (a weight) is evaluated here and becomes an initialiser;
- a ``Quant`` of an activation becomes the chain ``Div(s) -> Add(z) -> Round ->
  Clip(lo, hi) -> Sub(z) -> Mul(s)``: QONNX's definition with ``rounding_mode ROUND``
  (ties to even, as ONNX ``Round``), the integer range from ``bitwidth``, ``signed`` and
  ``narrow``. :func:`drivesfm.segmentation.graph.strip_fake_quant` recognises this chain;
- the input's and output's H and W become symbolic (``H``, ``W``), the stale shape
  annotations of the fixed size are dropped, and input and output are renamed (the
  presets' ``input_name``/``output_name``).

Only what a fully convolutional network needs is supported: a node whose result
depends on the fixed size (``Reshape``, ``Resize`` by ``sizes``, ...) or a ``Quant``
with a non-constant scale, zero point or bit width is an error naming it.
"""
from __future__ import annotations

from typing import Any

import numpy as np

QUANT_DOMAINS = ("onnx.brevitas", "qonnx.custom_op.general", "finn.custom_op.general")
#: Operators that give the same result at any H and W (nothing in them names a size).
_SIZE_FREE = {"Conv", "ConvTranspose", "BatchNormalization", "Relu", "LeakyRelu", "PRelu", "Sigmoid",
              "Tanh", "Clip", "Add", "Sub", "Mul", "Div", "Concat", "MaxPool", "AveragePool",
              "Identity", "Round", "Softmax", "ArgMax", "Resize", "Upsample", "Neg", "Max", "Min"}


class ConversionError(ValueError):
    """The QONNX graph uses something this rewrite does not support."""


def is_qonnx(model) -> bool:
    """Whether the graph has QONNX ``Quant`` nodes."""
    return any(n.op_type == "Quant" and n.domain in QUANT_DOMAINS for n in model.graph.node)


def integer_range(bitwidth: float, signed: bool, narrow: bool) -> tuple[float, float]:
    """QONNX's ``min_int``/``max_int`` of a ``Quant`` node."""
    b = int(bitwidth)
    if b != bitwidth or b < 1:
        raise ConversionError(f"Quant bit width {bitwidth} is not a positive integer")
    if signed:
        return float(-(2 ** (b - 1)) + int(narrow)), float(2 ** (b - 1) - 1)
    return 0.0, float(2 ** b - 1 - int(narrow))


def fake_quantize(x: np.ndarray, scale, zero_point, lo: float, hi: float) -> np.ndarray:
    """QONNX ``Quant`` (rounding ROUND) in float32, as the rewritten chain computes it."""
    f = np.float32
    q = np.clip(np.round(x.astype(f) / f(scale) + f(zero_point)), f(lo), f(hi)).astype(f)
    return ((q - f(zero_point)) * f(scale)).astype(f)


def _attrs(node) -> dict[str, Any]:
    from onnx import helper

    return {a.name: helper.get_attribute_value(a) for a in node.attribute}


def convert(model, input_name: str = "image", output_name: str = "logits",
            producer: str = "drivesfm") -> Any:
    """A standard-ONNX copy of a QONNX ``model`` with symbolic H and W (see module doc)."""
    import onnx
    from onnx import helper, numpy_helper

    src = model.graph
    if len(src.output) != 1:
        raise ConversionError(f"the graph has {len(src.output)} outputs, expected 1")
    inits = {t.name: numpy_helper.to_array(t) for t in src.initializer}
    inputs = [i for i in src.input if i.name not in inits]
    if len(inputs) != 1:
        raise ConversionError(f"the graph has {len(inputs)} non-constant inputs, expected 1")
    old_in, old_out = inputs[0].name, src.output[0].name
    rename = {old_in: input_name, old_out: output_name}

    def name(n: str) -> str:
        return rename.get(n, n)

    new_nodes, new_inits, count = [], {}, 0
    for node in src.node:
        if node.op_type == "Quant" and node.domain in QUANT_DOMAINS:
            a = _attrs(node)
            mode = a.get("rounding_mode", b"ROUND")
            mode = mode.decode() if isinstance(mode, bytes) else str(mode)
            if mode.upper() != "ROUND":
                raise ConversionError(f"Quant node {node.name!r}: rounding_mode {mode} is not supported")
            x, s, z, b = node.input
            missing = [n for n in (s, z, b) if n not in inits]
            if missing:
                raise ConversionError(f"Quant node {node.name!r}: {missing} not constant")
            if inits[b].size != 1:
                raise ConversionError(f"Quant node {node.name!r}: bit width is not a scalar")
            lo, hi = integer_range(float(inits[b].reshape(())), bool(a.get("signed", 1)),
                                   bool(a.get("narrow", 0)))
            out = name(node.output[0])
            if x in inits:  # a weight: quantised once, here
                new_inits[out] = fake_quantize(inits[x], inits[s], inits[z], lo, hi)
                continue
            count += 1
            p = f"qdq{count}_"
            for suffix, value in (("s", inits[s]), ("z", inits[z]), ("lo", lo), ("hi", hi)):
                new_inits[p + suffix] = np.asarray(value, np.float32)
            new_nodes += [
                helper.make_node("Div", [name(x), p + "s"], [p + "a"]),
                helper.make_node("Add", [p + "a", p + "z"], [p + "b"]),
                helper.make_node("Round", [p + "b"], [p + "c"]),
                helper.make_node("Clip", [p + "c", p + "lo", p + "hi"], [p + "d"]),
                helper.make_node("Sub", [p + "d", p + "z"], [p + "e"]),
                helper.make_node("Mul", [p + "e", p + "s"], [out])]
            continue
        if node.domain not in ("", "ai.onnx"):
            raise ConversionError(f"node {node.name!r}: operator {node.domain}.{node.op_type} "
                                  "is not standard ONNX")
        if node.op_type not in _SIZE_FREE:
            raise ConversionError(f"node {node.name!r}: {node.op_type} may depend on the fixed "
                                  "input size; not supported")
        if node.op_type in ("Resize", "Upsample") and len(node.input) > 3 and node.input[3]:
            raise ConversionError(f"node {node.name!r}: {node.op_type} by fixed output sizes")
        if node.op_type == "ConvTranspose" and "output_shape" in _attrs(node):
            raise ConversionError(f"node {node.name!r}: ConvTranspose with a fixed output_shape")
        copy = onnx.NodeProto()
        copy.CopyFrom(node)
        copy.input[:] = [name(i) for i in node.input]
        copy.output[:] = [name(o) for o in node.output]
        new_nodes.append(copy)
    if count == 0 and not new_inits:
        raise ConversionError("the graph has no QONNX Quant nodes")

    used = {i for n in new_nodes for i in n.input}
    initializers = [numpy_helper.from_array(v, k) for k, v in inits.items()
                    if k in used and k not in new_inits]
    initializers += [numpy_helper.from_array(v, k) for k, v in new_inits.items() if k in used]

    def io(value_info, new_name: str, channels: int | None):
        dims = [d.dim_value if d.HasField("dim_value") else None
                for d in value_info.type.tensor_type.shape.dim] or [None] * 4  # rank unknown
        if len(dims) != 4:
            raise ConversionError(f"{value_info.name!r} is not 4-D N×C×H×W (shape {dims})")
        return helper.make_tensor_value_info(new_name, value_info.type.tensor_type.elem_type or 1,
                                             [1, dims[1] or channels, "H", "W"])

    out_value = io(src.output[0], output_name, _channels(new_nodes, initializers, output_name))
    graph = helper.make_graph(new_nodes, src.name or "converted", [io(inputs[0], input_name, 3)],
                              [out_value], initializers)
    opsets = [o for o in model.opset_import if o.domain in ("", "ai.onnx")]
    result = helper.make_model(graph, opset_imports=opsets, producer_name=producer)
    result.ir_version = model.ir_version
    onnx.checker.check_model(result)
    return result


def _channels(nodes, initializers, output: str) -> int | None:
    """The output's channel count when the last layer's weights tell it (else None)."""
    from onnx import numpy_helper

    weights = {t.name: t for t in initializers}
    producers = {o: n for n in nodes for o in n.output}
    node = producers.get(output)
    while node is not None:
        if node.op_type in ("Conv", "ConvTranspose") and node.input[1] in weights:
            w = numpy_helper.to_array(weights[node.input[1]])
            group = next((a.i for a in node.attribute if a.name == "group"), 1)
            return int(w.shape[0] if node.op_type == "Conv" else w.shape[1] * group)
        node = producers.get(node.input[0]) if node.input else None
    return None
