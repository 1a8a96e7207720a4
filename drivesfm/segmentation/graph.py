"""ONNX graph rewrites that make a segmentation network cheaper to run on a CPU.

- :func:`strip_fake_quant`: networks trained with quantisation-aware training and
  exported from QONNX/Brevitas carry, after every activation, a float "fake
  quantisation" chain ``Div(s) -> Add(z) -> Round -> Clip(lo, hi) -> Sub(z) -> Mul(s)``.
  It costs six element-wise passes over each activation. Stripping replaces the chain
  by ``Clip(s * (lo - z), s * (hi - z))``: the activation keeps its clipping range but
  is no longer rounded to the quantisation grid (onnxruntime fuses the Clip into the
  preceding convolution).
- :func:`quantize`: onnxruntime's own 8-bit quantisation (``onnxruntime.quantization``),
  ``dynamic`` (weights only, activations quantised at run time) or ``static``
  (activation ranges calibrated on given input tensors, MinMax, QOperator format).

- :func:`sink_upsampling`: a nearest-neighbour upsampling by an integer factor commutes
  with every layer that acts on each pixel alone (1x1 convolution, batch norm, ReLU,
  clipping, arithmetic with constants); moved past them, those layers run on 1/s² of
  the pixels, and one that reaches the output is left to the caller's label resize.
  Exact in floating point: the same labels.
- :func:`conv_transpose_as_conv`: a 1x1, stride-1 ConvTranspose is a Conv with
  transposed weights; as a Conv, ``quantize: static`` quantises it (exact in float).

The first two change the network's output slightly; ``benchmarks/mask_quality.py`` measures
what that does to the masks.
"""
from __future__ import annotations

import logging
import tempfile
from pathlib import Path
from typing import Iterable

import numpy as np

log = logging.getLogger("drivesfm.segmentation")

_CHAIN = ("Div", "Add", "Round", "Clip", "Sub", "Mul")


def _scalar(inits: dict, name: str) -> float | None:
    value = inits.get(name)
    if value is None or value.size != 1:
        return None
    return float(value.reshape(()))


def strip_fake_quant(model) -> tuple[object, int]:
    """Replace every fake-quantisation chain (see module doc) by a Clip; returns (model, count).

    A chain is only replaced when its constants are scalar initializers and every
    intermediate result feeds exactly the next node of the chain.
    """
    from onnx import helper, numpy_helper

    graph = model.graph
    inits = {t.name: numpy_helper.to_array(t) for t in graph.initializer}
    consumers: dict[str, list] = {}
    for node in graph.node:
        for name in node.input:
            consumers.setdefault(name, []).append(node)
    graph_outputs = {o.name for o in graph.output}

    def chain_from(node):
        chain = [node]
        for op in _CHAIN[1:]:
            out = chain[-1].output[0]
            nxt = consumers.get(out, [])
            if out in graph_outputs or len(nxt) != 1 or nxt[0].op_type != op:
                return None
            chain.append(nxt[0])
        return chain

    new_nodes, removed, new_inits, count = [], set(), [], 0
    for node in graph.node:
        if id(node) in removed:
            continue
        chain = chain_from(node) if node.op_type == "Div" else None
        if chain is not None:
            div, add, _, clip, sub, mul = chain
            s, z = _scalar(inits, div.input[1]), _scalar(inits, add.input[1])
            lo = _scalar(inits, clip.input[1]) if len(clip.input) > 1 else None
            hi = _scalar(inits, clip.input[2]) if len(clip.input) > 2 else None
            ok = (None not in (s, z, lo, hi) and s > 0 and sub.input[1] == add.input[1]
                  and mul.input[1] == div.input[1] and sub.input[0] == clip.output[0]
                  and mul.input[0] == sub.output[0])
            if ok:
                count += 1
                lo_name, hi_name = f"fq_strip_{count}_lo", f"fq_strip_{count}_hi"
                new_inits += [numpy_helper.from_array(np.array(s * (lo - z), np.float32), lo_name),
                              numpy_helper.from_array(np.array(s * (hi - z), np.float32), hi_name)]
                new_nodes.append(helper.make_node("Clip", [div.input[0], lo_name, hi_name],
                                                  [mul.output[0]], name=f"fq_strip_{count}"))
                removed.update(id(n) for n in chain)
                continue
        new_nodes.append(node)
    del graph.node[:]
    graph.node.extend(new_nodes)
    graph.initializer.extend(new_inits)
    if count:
        used = {name for n in graph.node for name in n.input}
        keep = [t for t in graph.initializer if t.name in used]
        del graph.initializer[:]
        graph.initializer.extend(keep)
    return model, count


def quantize(model, mode: str, input_name: str, calibration: Iterable[np.ndarray] | None = None):
    """8-bit onnxruntime quantisation of ``model`` (``dynamic`` or ``static``); returns the new model.

    ``static`` needs ``calibration``: network input tensors (1x3xHxW float32) whose
    activation ranges (MinMax) set the quantisation parameters. Deterministic for a
    given model and calibration set.
    """
    import onnx
    from onnxruntime.quantization import (CalibrationDataReader, QuantFormat, QuantType,
                                          quantize_dynamic, quantize_static)
    from onnxruntime.quantization.shape_inference import quant_pre_process

    with tempfile.TemporaryDirectory(prefix="drivesfm-quant-") as tmp:
        src, pre, dst = (Path(tmp) / n for n in ("model.onnx", "pre.onnx", "quant.onnx"))
        onnx.save(model, str(src))
        # BatchNorm folding and shape inference first, as onnxruntime recommends
        quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
        if mode == "dynamic":
            quantize_dynamic(str(pre), str(dst), weight_type=QuantType.QUInt8)
        elif mode == "static":
            tensors = list(calibration or [])
            if not tensors:
                raise ValueError("static quantisation needs calibration inputs")

            class Reader(CalibrationDataReader):
                def __init__(self):
                    self._it = iter(tensors)

                def get_next(self):
                    x = next(self._it, None)
                    return None if x is None else {input_name: x}

            quantize_static(str(pre), str(dst), Reader(), quant_format=QuantFormat.QOperator,
                            activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                            per_channel=False)
        else:
            raise ValueError(f"unknown quantisation mode {mode!r}")
        return onnx.load(str(dst))


def opset_of(model) -> int:
    """The model's default-domain opset version."""
    return max((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), default=0)


# --------------------------------------------------------------------------- upsampling and 1x1 layers

#: Ops that act on each pixel alone (their other inputs constant): they commute with a
#: nearest-neighbour upsampling.
_UNARY_POINTWISE = {"Relu", "Clip", "Round", "Identity", "LeakyRelu", "Sigmoid", "Tanh", "Floor", "Ceil",
                    "BatchNormalization"}
_BINARY_POINTWISE = {"Add", "Sub", "Mul", "Div"}


def _constants(graph) -> dict:
    """Initializers and Constant-node outputs by name (numpy arrays)."""
    from onnx import numpy_helper

    out = {t.name: numpy_helper.to_array(t) for t in graph.initializer}
    for node in graph.node:
        if node.op_type == "Constant" and node.attribute and node.attribute[0].name == "value":
            out[node.output[0]] = numpy_helper.to_array(node.attribute[0].t)
    return out


def _attrs(node) -> dict:
    from onnx import helper

    return {a.name: helper.get_attribute_value(a) for a in node.attribute}


def _is_1x1(node) -> bool:
    """A Conv / ConvTranspose that is a per-pixel linear map (1x1 kernel, stride 1, no padding)."""
    a = _attrs(node)
    return (list(a.get("kernel_shape", [])) == [1, 1] and all(v == 1 for v in a.get("strides", [1, 1]))
            and all(v == 0 for v in a.get("pads", [0, 0, 0, 0])) and all(v == 1 for v in a.get("dilations", [1, 1]))
            and a.get("auto_pad", b"NOTSET") in (b"NOTSET", "NOTSET", b"VALID", "VALID")
            and all(v == 0 for v in a.get("output_padding", [0, 0])) and "output_shape" not in a)


def _nearest_scale(node, consts) -> int | None:
    """The integer spatial factor of a nearest-neighbour Resize that maps output pixel d to input
    pixel floor(d / s) (N and C not resized), else None."""
    a = _attrs(node)
    mode = a.get("mode", b"nearest")
    mode = mode.decode() if isinstance(mode, bytes) else mode
    ctm = a.get("coordinate_transformation_mode", b"half_pixel")
    ctm = ctm.decode() if isinstance(ctm, bytes) else ctm
    nearest = a.get("nearest_mode", b"round_prefer_floor")
    nearest = nearest.decode() if isinstance(nearest, bytes) else nearest
    if mode != "nearest" or len(node.input) < 3 or node.input[2] not in consts:
        return None
    if (len(node.input) > 3 and node.input[3]) or a.get("axes") is not None:
        return None
    # half_pixel with rounding: src = (d + 0.5) / s - 0.5 = k + (r + 0.5) / s - 0.5 rounds to k = floor(d / s)
    if not ((ctm == "asymmetric" and nearest == "floor")
            or (ctm in ("half_pixel", "pytorch_half_pixel") and nearest in ("round_prefer_floor",
                                                                              "round_prefer_ceil"))):
        return None
    scales = np.asarray(consts[node.input[2]], dtype=np.float64).ravel()
    if scales.size != 4 or scales[0] != 1 or scales[1] != 1 or scales[2] != scales[3]:
        return None
    s = scales[2]
    return int(s) if s == int(s) and s >= 1 else None


def _pointwise(node, data: str, consts) -> bool:
    """Whether ``node`` acts on each pixel of its input ``data`` alone."""
    if node.op_type in _UNARY_POINTWISE:
        return node.input[0] == data and all(i in consts or not i for i in node.input[1:])
    if node.op_type in _BINARY_POINTWISE:
        others = [i for i in node.input if i != data]
        return (len(others) == 1 and others[0] in consts
                and (consts[others[0]].ndim < 2 or consts[others[0]].shape[-2:] == (1, 1)))
    if node.op_type == "Conv":
        return node.input[0] == data and _is_1x1(node)
    return False


def sink_upsampling(model) -> tuple[object, int, int]:
    """Move every nearest-neighbour upsampling past the per-pixel layers after it; returns
    (model, layers moved past, upsamplings removed at a graph output).

    A nearest-neighbour Resize by an integer factor s copies each pixel into an s×s block;
    a layer that acts on each pixel alone (1x1 convolution, batch norm, ReLU, clipping,
    arithmetic with constants) gives the same result before or after it, at 1/s² of the
    cost. An upsampling that reaches a graph output this way is removed: the output comes
    at the coarse resolution and the caller upsamples it (the segmenter's nearest-neighbour
    label resize gives exactly the same labels, its argmax and the quantisation ranges of the
    moved layers are unchanged). Exact in floating point.
    """
    graph = model.graph
    consts = _constants(graph)
    outputs = {o.name: o for o in graph.output}
    moved = removed = 0
    for resize in [n for n in graph.node if n.op_type == "Resize"]:
        if _nearest_scale(resize, consts) is None:
            continue
        while True:
            out = resize.output[0]
            users = [n for n in graph.node if out in n.input]
            if out in outputs:
                if users:
                    break
                # the coarse tensor becomes the graph output under the same name
                producer = next(n for n in graph.node if resize.input[0] in n.output)
                idx = list(producer.output).index(resize.input[0])
                if any(resize.input[0] in n.input for n in graph.node if n is not resize):
                    break
                producer.output[idx] = out
                graph.node.remove(resize)
                for d, axis in zip(outputs[out].type.tensor_type.shape.dim[2:], ("h", "w")):
                    d.Clear()
                    d.dim_param = f"coarse_{axis}"
                removed += 1
                break
            if len(users) != 1 or not _pointwise(users[0], out, consts):
                break
            user = users[0]
            # x -> Resize -> y -> user -> z   becomes   x -> user -> y -> Resize -> z
            x, y, z = resize.input[0], out, user.output[0]
            for i, name in enumerate(user.input):
                if name == y:
                    user.input[i] = x
            user.output[0] = y
            resize.input[0] = y
            resize.output[0] = z
            moved += 1
    if removed:  # the removed upsamplings' scales: no longer used
        used = {i for n in graph.node for i in n.input} | set(outputs) | {i.name for i in graph.input}
        keep = [n for n in graph.node if n.op_type != "Constant" or any(o in used for o in n.output)]
        if len(keep) < len(graph.node):
            copies = [type(n)() for n in keep]
            for c, n in zip(copies, keep):
                c.CopyFrom(n)
            del graph.node[:]
            graph.node.extend(copies)
        inits = [t for t in graph.initializer if t.name in used]
        del graph.initializer[:]
        graph.initializer.extend(inits)
    if moved or removed:
        _topological_sort(graph)
        del graph.value_info[:]  # intermediate shapes changed: let shape inference redo them
    return model, moved, removed


def _topological_sort(graph) -> None:
    """Reorder the nodes so that each comes after the producers of its inputs (stable)."""
    ready = {i.name for i in graph.input} | {t.name for t in graph.initializer} | {""}
    pending, order = list(graph.node), []
    while pending:
        rest = []
        for node in pending:
            if all(i in ready for i in node.input):
                order.append(node)
                ready.update(node.output)
            else:
                rest.append(node)
        if len(rest) == len(pending):
            raise ValueError("graph has a cycle or an undefined input")
        pending = rest
    copies = [type(n)() for n in order]
    for c, n in zip(copies, order):
        c.CopyFrom(n)
    del graph.node[:]
    graph.node.extend(copies)


def conv_transpose_as_conv(model) -> tuple[object, int]:
    """Replace every 1x1, stride-1, unpadded ConvTranspose by the Conv it equals (weights
    ``[Cin, Cout, 1, 1]`` transposed to ``[Cout, Cin, 1, 1]``, group 1); returns (model, count).

    Exact in floating point. It matters for ``quantize: static``: onnxruntime's QOperator
    quantisation leaves ConvTranspose (and the batch norm after it) in float, with a
    dequantisation and quantisation around it, while it quantises a Conv and folds its
    batch norm.
    """
    from onnx import helper, numpy_helper

    graph = model.graph
    consts = {t.name: t for t in graph.initializer}
    nodes, count = [], 0
    for node in graph.node:
        a = _attrs(node)
        if node.op_type == "ConvTranspose" and _is_1x1(node) and a.get("group", 1) == 1:
            count += 1
            w = node.input[1]
            if w in consts:
                name = f"{w}__as_conv"
                graph.initializer.append(numpy_helper.from_array(
                    np.ascontiguousarray(numpy_helper.to_array(consts[w]).transpose(1, 0, 2, 3)), name))
            else:  # a computed weight (e.g. a fake-quantisation chain): transpose it in the graph
                name = f"{w}__as_conv"
                nodes.append(helper.make_node("Transpose", [w], [name], perm=[1, 0, 2, 3],
                                              name=f"{node.name}__weight_transpose"))
            nodes.append(helper.make_node("Conv", [node.input[0], name, *node.input[2:]], list(node.output),
                                          name=f"{node.name}__as_conv", kernel_shape=[1, 1]))
            continue
        nodes.append(node)
    if count:
        del graph.node[:]
        graph.node.extend(nodes)
        used = {i for n in graph.node for i in n.input}
        keep = [t for t in graph.initializer if t.name in used]
        del graph.initializer[:]
        graph.initializer.extend(keep)
    return model, count
