"""Cityscapes semantic segmentation with an ONNX network run by onnxruntime.

The network is described by configuration (:data:`default_conf`), not code: its
file, input/output names, input size, preprocessing, output kind and label set.
Everything that can be checked is checked in :class:`OnnxSegmenter.__init__`,
before any frame is processed; each error names the model file and the problem.

The segmenter maps an image (H×W grayscale or H×W×3 RGB, uint8, as returned by
:func:`drivesfm.io.read_image`) to a uint8 Cityscapes trainId map of the same
size (255 = void) and, when asked for (``probability_of``), to the per-pixel
softmax probability of a set of classes (the dynamic ones), computed in the graph
and upsampled bilinearly to the image size. Choosing the dynamic classes and
dilating the mask is done by :mod:`drivesfm.segmentation`. Speed options
(graph optimisation level, stripping fake quantisation, onnxruntime quantisation,
threads, input size) are configuration keys; :mod:`.graph` has the rewrites. See
``docs/segmentation.md`` for the model contract.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import cv2
import numpy as np

from ..config import ConfigError, Section, merge, to_dict
from ..cityscapes import LABEL_ID_TO_TRAIN_ID, TRAIN_ID_NAMES, VOID
from ..io import InputError, sha256_of
from . import graph, model_source

log = logging.getLogger("drivesfm.segmentation")

#: Defaults of the ONNX segmenter; user config is merged on top (unknown keys are errors).
default_conf: dict[str, Any] = {
    "path": None,            # model file (.onnx); relative paths are taken from the working directory
    "sha256": None,          # expected SHA-256 of the file at `path`, or None to skip the check
    # the publisher's file when `path` is null: {url, sha256, format}, fetched into the user
    # cache, converted from QONNX if need be (model_source.py)
    "source": None,
    "input_name": None,      # None = the model's first (non-initializer) input
    "input_size": None,      # [W, H] to resize to; None = the model's fixed size, or per image if dynamic
    "size_multiple": 1,      # dynamic dims: W and H must be multiples of this (image rounded to nearest)
    "input_scale": 1.0,      # dynamic dims without input_size: image size times this, then rounded
    "color": "rgb",          # channel order the network expects: rgb | bgr
    "scale": 1.0 / 255.0,    # x = (pixel * scale - mean) / std, per channel
    "mean": [0.485, 0.456, 0.406],
    "std": [0.229, 0.224, 0.225],
    "output": "logits",      # logits (N×C×H×W, argmax over C) | labels (N×H×W or N×1×H×W integer map)
    "output_name": None,     # None = the model's first output
    "label_set": "trainid",  # trainid (Cityscapes trainIds 0..18) | labelid (label ids 0..33 -> trainIds)
    "num_classes": None,     # logits channels the model must have; None = 19 (trainid) or 34 (labelid)
    "fuse_argmax": True,     # logits: append an ArgMax node to the graph (much faster than numpy)
    "graph_optimization": "all",  # onnxruntime graph optimisation: all | extended | basic | disable
    "fake_quant": "keep",    # keep | strip: replace QAT fake-quantisation chains by a Clip (graph.py)
    # move nearest-neighbour upsamplings past the per-pixel layers after them; one that reaches
    # the output is left to the label resize (exact: same labels; graph.sink_upsampling)
    "sink_upsampling": False,
    "conv_transpose_as_conv": False,  # 1x1 ConvTranspose -> Conv, so that quantize: static quantises it
    "quantize": None,        # None | dynamic | static: onnxruntime 8-bit quantisation at load time
    "calibration_frames": 8,  # static quantisation: frames (spread over the sequence) that calibrate it
    "calibration_scale": 0.5,  # ... downscaled by this first (dynamic inputs; calibration cost ~ pixels)
    "num_threads": 2,        # onnxruntime intra-op threads (0 = all cores)
    # idle intra-op threads busy-wait for work (onnxruntime's default): a little lower latency on
    # an idle machine, CPU burnt and slower frames on a shared one (session.intra_op.allow_spinning)
    "allow_spinning": False,
    "providers": "cpu",      # cpu | cuda (cuda falls back to cpu with a warning when unavailable)
}

rules = {"source": Section(model_source.default_conf, model_source.rules)}

_LABEL_SETS = {"trainid": len(TRAIN_ID_NAMES), "labelid": 34}
_OPT_LEVELS = ("all", "extended", "basic", "disable")
_ONNX_FLOAT = 1  # onnx.TensorProto.FLOAT
_ONNX_INT_TYPES = {2, 3, 4, 5, 6, 7, 12, 13}  # uint8 int8 uint16 int16 int32 int64 uint32 uint64
_PROBE_SIZE = 64  # side of the zero image used to probe outputs whose shape is not declared


def _dims(value_info) -> list[int | None] | None:
    """Declared dims of a tensor (None for symbolic/unknown ones), or None if the rank is unknown."""
    tensor_type = value_info.type.tensor_type
    if not tensor_type.HasField("shape"):
        return None
    return [d.dim_value if d.HasField("dim_value") else None for d in tensor_type.shape.dim]


def _nearest_multiple(x: float, n: int) -> int:
    return max(n, int(x / n + 0.5) * n)  # halves round up


@dataclass(frozen=True)
class PreparedGraph:
    """The graph a segmenter runs, after its rewrites, quantisation and fused heads: built (and
    calibrated) once by :meth:`OnnxSegmenter.prepared` and handed to the other processes that
    label frames, which then skip the ~6 s of CPU that calibration and quantisation cost each."""

    model: bytes                     # the serialised ModelProto
    stripped: int                    # fake-quantisation chains stripped (for describe)
    rewrites: dict = field(default_factory=dict)
    fused: bool = False


class OnnxSegmenter:
    """Cityscapes segmentation network in an ONNX file; ``seg(image)`` -> uint8 trainId map."""

    default_conf = default_conf

    def __init__(self, conf: Mapping[str, Any] | None = None, probability_of=None,
                 calibration: list[np.ndarray] | None = None, prepared: PreparedGraph | None = None):
        """``probability_of``: trainIds whose softmax probabilities are summed into the
        second result of :meth:`segment` (None: labels only). ``calibration``: images
        (as given to ``__call__``) that calibrate ``quantize: static``. ``prepared``: the
        graph another segmenter of the same ``conf`` prepared (:meth:`prepared`); the file is
        still checked and inspected, the rewrites and the calibration are not redone."""
        self.conf = merge(default_conf, conf, where="segment.onnx", rules=rules)
        c = self.conf
        self._expected_sha256 = c.sha256
        if c.path is None or str(c.path) == "":
            if c.source is None:
                raise ConfigError("segment.onnx.path: no model file given (nor a segment.onnx.source)")
            self._check_conf()
            resolved = model_source.resolve(c)  # the cache, or a download and conversion
            self.path, self._expected_sha256 = resolved.path, resolved.sha256
        else:
            self.path = Path(str(c.path))
            self._check_conf()
        self._check_file()

        import onnx

        try:
            model = onnx.load(str(self.path))
        except Exception as err:  # noqa: BLE001 - any parse failure is a bad file
            raise InputError(f"{self.path}: cannot load ONNX model ({type(err).__name__}: {err})") from None
        self._inspect(model)
        self._prob_channels = self._probability_channels(probability_of)
        if prepared is None:
            model = self._prepare(model, calibration)
        else:
            model = onnx.load_from_string(prepared.model)
            self.stripped, self.rewrites, self._fused = prepared.stripped, dict(prepared.rewrites), prepared.fused
        self._graph = PreparedGraph(model.SerializeToString(), self.stripped, dict(self.rewrites), self._fused)
        self.session = self._make_session(model)
        if self._needs_probe:
            self._probe()

    # ------------------------------------------------------------------ validation
    def _err(self, msg: str) -> ConfigError:
        return ConfigError(f"{self.path}: {msg}")

    def _check_conf(self) -> None:
        c = self.conf
        if c.color not in ("rgb", "bgr"):
            raise ConfigError(f"segment.onnx.color must be 'rgb' or 'bgr', got {c.color!r}")
        if c.output not in ("logits", "labels"):
            raise ConfigError(f"segment.onnx.output must be 'logits' or 'labels', got {c.output!r}")
        if c.label_set not in _LABEL_SETS:
            raise ConfigError(f"segment.onnx.label_set must be one of {list(_LABEL_SETS)}, "
                              f"got {c.label_set!r}")
        if c.graph_optimization not in _OPT_LEVELS:
            raise ConfigError(f"segment.onnx.graph_optimization must be one of {list(_OPT_LEVELS)}, "
                              f"got {c.graph_optimization!r}")
        if c.fake_quant not in ("keep", "strip"):
            raise ConfigError(f"segment.onnx.fake_quant must be 'keep' or 'strip', got {c.fake_quant!r}")
        if c.quantize not in (None, "dynamic", "static"):
            raise ConfigError(f"segment.onnx.quantize must be null, 'dynamic' or 'static', "
                              f"got {c.quantize!r}")
        if not isinstance(c.calibration_scale, (int, float)) or not 0 < float(c.calibration_scale) <= 1:
            raise ConfigError(f"segment.onnx.calibration_scale must be in (0, 1], got {c.calibration_scale!r}")
        for key in ("sink_upsampling", "conv_transpose_as_conv", "allow_spinning"):
            if not isinstance(c[key], bool):
                raise ConfigError(f"segment.onnx.{key} must be true or false, got {c[key]!r}")
        if not isinstance(c.calibration_frames, int) or c.calibration_frames < 1:
            raise ConfigError(f"segment.onnx.calibration_frames must be an integer >= 1, "
                              f"got {c.calibration_frames!r}")
        if str(c.providers).lower() not in ("cpu", "cuda"):
            raise ConfigError(f"segment.onnx.providers must be 'cpu' or 'cuda', got {c.providers!r}")
        if not isinstance(c.num_threads, int) or c.num_threads < 0:
            raise ConfigError(f"segment.onnx.num_threads must be an integer >= 0 (0 = all cores), "
                              f"got {c.num_threads!r}")
        if not isinstance(c.input_scale, (int, float)) or not 0 < float(c.input_scale) <= 4:
            raise ConfigError(f"segment.onnx.input_scale must be a number in (0, 4], got {c.input_scale!r}")
        if not isinstance(c.size_multiple, int) or c.size_multiple < 1:
            raise ConfigError(f"segment.onnx.size_multiple must be an integer >= 1, got {c.size_multiple!r}")
        if c.input_size is not None:
            size = list(c.input_size)
            if len(size) != 2 or not all(isinstance(v, int) and v > 0 for v in size):
                raise ConfigError(f"segment.onnx.input_size must be [W, H] with positive integers, "
                                  f"got {size}")
        for key in ("mean", "std"):
            vals = list(c[key])
            if len(vals) not in (1, 3) or not all(isinstance(v, (int, float)) for v in vals):
                raise ConfigError(f"segment.onnx.{key} must be 1 or 3 numbers, got {vals}")
        if any(float(v) == 0.0 for v in c.std):
            raise ConfigError(f"segment.onnx.std must not contain 0, got {list(c.std)}")
        if not isinstance(c.scale, (int, float)) or float(c.scale) == 0.0:
            raise ConfigError(f"segment.onnx.scale must be a non-zero number, got {c.scale!r}")
        minimum = _LABEL_SETS[c.label_set]
        self.num_classes = minimum if c.num_classes is None else c.num_classes
        if not isinstance(self.num_classes, int) or self.num_classes < minimum:
            raise ConfigError(f"segment.onnx.num_classes must be an integer >= {minimum} for "
                              f"label_set {c.label_set!r} (channels beyond are void), "
                              f"got {c.num_classes!r}")
        # x = pixel * gain + offset, with gain = scale / std and offset = -mean / std
        std = np.broadcast_to(np.asarray(c.std, dtype=np.float64), 3)
        mean = np.broadcast_to(np.asarray(c.mean, dtype=np.float64), 3)
        self._gain = (float(c.scale) / std).astype(np.float32)
        self._offset = (-mean / std).astype(np.float32)
        # source channel (of an RGB image) for each network input channel
        self._channel_order = (0, 1, 2) if c.color == "rgb" else (2, 1, 0)

    def _check_file(self) -> None:
        if not self.path.is_file():
            raise InputError(f"{self.path}: ONNX model file not found (segment.onnx.path, "
                             f"relative to {Path.cwd()})")
        expected = self._expected_sha256
        if expected is not None and str(expected).strip():
            expected = str(expected).strip().lower()
            actual = sha256_of(self.path)
            if actual != expected:
                raise InputError(f"{self.path}: SHA-256 mismatch (expected {expected}, "
                                 f"actual {actual}): wrong or corrupt model file")

    def _inspect(self, model) -> None:
        """Check the declared input and output against the configuration."""
        c = self.conf
        graph = model.graph
        initializers = {t.name for t in graph.initializer}
        inputs = [i for i in graph.input if i.name not in initializers]
        outputs = list(graph.output)
        if not inputs or not outputs:
            raise InputError(f"{self.path}: model has no inputs or no outputs")
        self.input_name = self._pick(inputs, c.input_name, "input")
        self.output_name = self._pick(outputs, c.output_name, "output")
        inp = next(i for i in inputs if i.name == self.input_name)
        out = next(o for o in outputs if o.name == self.output_name)

        # ---- input: float32 N×3×H×W, N = 1 or dynamic
        elem = inp.type.tensor_type.elem_type
        if elem != _ONNX_FLOAT:
            raise InputError(f"{self.path}: input {self.input_name!r} must be float32, "
                             f"model declares ONNX element type {elem}")
        dims = _dims(inp)
        if dims is None:
            dims = [None, None, None, None]
        if len(dims) != 4:
            raise InputError(f"{self.path}: input {self.input_name!r} must be 4-D N×3×H×W, "
                             f"model declares shape {dims}")
        if dims[0] not in (None, 1):
            raise InputError(f"{self.path}: input {self.input_name!r} has fixed batch size {dims[0]}, "
                             f"expected 1 or dynamic")
        if dims[1] not in (None, 3):
            raise InputError(f"{self.path}: input {self.input_name!r} has {dims[1]} channels, "
                             f"expected 3 (grayscale images are replicated to 3 channels)")
        model_hw = (dims[2], dims[3])
        self.model_input_hw = model_hw
        n = c.size_multiple
        if c.input_size is not None:
            w, h = (int(v) for v in c.input_size)
            for name, want, have in (("height", h, model_hw[0]), ("width", w, model_hw[1])):
                if have is not None and have != want:
                    raise self._err(f"configured input_size [W, H] = [{w}, {h}] but the model's "
                                    f"input {self.input_name!r} has fixed {name} {have} "
                                    f"(model input H×W = {_fmt_hw(model_hw)})")
                if have is None and want % n:
                    raise self._err(f"configured input_size [W, H] = [{w}, {h}]: {name} {want} is "
                                    f"not a multiple of size_multiple = {n} (dynamic model input)")
            self.fixed_hw: tuple[int | None, int | None] = (h, w)
        else:
            self.fixed_hw = model_hw

        # ---- output
        odims = _dims(out)
        elem = out.type.tensor_type.elem_type
        self._needs_probe = False
        if c.output == "logits":
            if elem != _ONNX_FLOAT and elem not in (10, 11):  # float16, double
                raise InputError(f"{self.path}: logits output {self.output_name!r} must be floating "
                                 f"point, model declares ONNX element type {elem}")
        else:
            if elem not in _ONNX_INT_TYPES and elem not in (_ONNX_FLOAT, 10, 11):
                raise InputError(f"{self.path}: labels output {self.output_name!r} must be numeric, "
                                 f"model declares ONNX element type {elem}")
        if odims is None or (len(odims) == 4 and odims[1] is None):
            self._needs_probe = True  # rank or channel count not declared: run a probe image
        else:
            self._check_output_shape(odims)

    def _pick(self, tensors, name, what: str) -> str:
        names = [t.name for t in tensors]
        if name is None:
            return names[0]
        if name not in names:
            raise self._err(f"{what}_name {name!r} is not a model {what}; model {what}s: {names}")
        return str(name)

    def _check_output_shape(self, shape) -> None:
        """Check the output rank and channel count (declared or probed shape)."""
        c = self.conf
        shape = list(shape)
        if c.output == "logits":
            if len(shape) != 4:
                raise InputError(f"{self.path}: logits output {self.output_name!r} must be 4-D "
                                 f"N×C×H×W, model gives shape {shape}")
            if shape[1] != self.num_classes:
                raise self._err(f"logits output {self.output_name!r} has {shape[1]} channels but "
                                f"label_set {c.label_set!r} with num_classes = {self.num_classes} "
                                f"expects {self.num_classes} (set segment.onnx.num_classes if the "
                                f"extra channels are void classes)")
        else:
            if len(shape) not in (3, 4) or (len(shape) == 4 and shape[1] != 1):
                raise self._err(f"labels output {self.output_name!r} must be N×H×W or N×1×H×W, "
                                f"model gives shape {shape} (is it logits? set output: logits)")

    # ------------------------------------------------------------------ session
    def _probability_channels(self, train_ids) -> np.ndarray | None:
        """Logit channels whose softmax probabilities make the requested class probability."""
        if train_ids is None:
            return None
        if self.conf.output != "logits":
            raise self._err("a class probability (segment.threshold) needs a logits output, "
                            "the configured output is 'labels'")
        wanted = np.asarray(train_ids, dtype=np.int64)
        if self.conf.label_set == "trainid":
            channels = wanted
        else:  # label ids whose trainId is wanted
            channels = np.nonzero(np.isin(LABEL_ID_TO_TRAIN_ID[:34], wanted))[0]
        return channels[channels < self.num_classes].astype(np.int64)

    def _prepare(self, model, calibration):
        """The configured rewrites, quantisation and fused heads, in that order."""
        c = self.conf
        self.stripped = 0
        if c.fake_quant == "strip":
            model, self.stripped = graph.strip_fake_quant(model)
        self.rewrites = {}
        if c.sink_upsampling:
            model, moved, removed = graph.sink_upsampling(model)
            self.rewrites.update(upsampling_moved_past=moved, output_upsampling_removed=removed)
        if c.conv_transpose_as_conv:
            model, self.rewrites["conv_transpose_as_conv"] = graph.conv_transpose_as_conv(model)
        if c.quantize is not None:
            model = self._quantize(model, calibration)
        self._fused = False
        if c.output == "logits" and c.fuse_argmax:
            model = self._fuse_heads(model)
            self._fused = True
        return model

    def prepared(self) -> PreparedGraph:
        """The graph this segmenter runs, for another one of the same config (``prepared=``)."""
        return self._graph

    def _quantize(self, model, calibration):
        c = self.conf
        tensors = None
        if c.quantize == "static":
            if not calibration:
                raise ConfigError(f"segment.onnx.quantize: static needs calibration frames "
                                  f"(none given for {self.path})")
            k = float(c.calibration_scale)
            tensors = [self.preprocess(img if k == 1.0 or None not in self.fixed_hw else cv2.resize(
                img, (max(1, round(img.shape[1] * k)), max(1, round(img.shape[0] * k))),
                interpolation=cv2.INTER_AREA)) for img in calibration]
        try:
            return graph.quantize(model, c.quantize, self.input_name, tensors)
        except Exception as err:  # noqa: BLE001 - onnxruntime's quantiser fails on some graphs
            raise InputError(f"{self.path}: onnxruntime cannot quantise the model "
                             f"({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''})"
                             ) from None

    def _fuse_heads(self, model):
        """Graph outputs: argmax over channels, the logits shape (for checks) and, if asked,
        the summed softmax probability of ``self._prob_channels``."""
        from onnx import helper, numpy_helper

        out = next(o for o in model.graph.output if o.name == self.output_name)
        labels, shape = f"{self.output_name}__argmax", f"{self.output_name}__shape"
        model.graph.node.extend([
            helper.make_node("ArgMax", [self.output_name], [labels], axis=1, keepdims=0),
            helper.make_node("Shape", [self.output_name], [shape]),
        ])
        odims = _dims(out) or [None] * 4
        hw = [odims[0], odims[2], odims[3]] if len(odims) == 4 else None
        del model.graph.output[:]
        model.graph.output.extend([
            helper.make_tensor_value_info(labels, 7, hw),
            helper.make_tensor_value_info(shape, 7, [4]),
        ])
        if self._prob_channels is not None:
            # sum_{c in D} exp(l_c - m) / sum_c exp(l_c - m), m = max_c l_c: a channel-axis
            # Softmax is several times slower in onnxruntime than these element-wise ops
            n = self.output_name
            idx, axes = f"{n}__channels", f"{n}__axes"
            model.graph.initializer.extend([
                numpy_helper.from_array(self._prob_channels, idx),
                numpy_helper.from_array(np.array([1], np.int64), axes)])
            opset = graph.opset_of(model)

            def reduce(op, x, y, keepdims, axes_input_since):  # axes became an input in opset 13/18
                if opset >= axes_input_since:
                    return helper.make_node(op, [x, axes], [y], keepdims=keepdims)
                return helper.make_node(op, [x], [y], axes=[1], keepdims=keepdims)

            model.graph.node.extend([
                reduce("ReduceMax", n, f"{n}__max", 1, 18),
                helper.make_node("Sub", [n, f"{n}__max"], [f"{n}__shifted"]),
                helper.make_node("Exp", [f"{n}__shifted"], [f"{n}__exp"]),
                reduce("ReduceSum", f"{n}__exp", f"{n}__total", 0, 13),
                helper.make_node("Gather", [f"{n}__exp", idx], [f"{n}__picked"], axis=1),
                reduce("ReduceSum", f"{n}__picked", f"{n}__part", 0, 13),
                helper.make_node("Div", [f"{n}__part", f"{n}__total"], [f"{n}__prob"]),
            ])
            model.graph.output.append(helper.make_tensor_value_info(f"{n}__prob", 1, hw))
        return model

    def _make_session(self, model):
        import onnxruntime as ort

        c = self.conf
        opts = ort.SessionOptions()
        opts.graph_optimization_level = {
            "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
            "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
            "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
            "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL}[c.graph_optimization]
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.intra_op_num_threads = int(c.num_threads)
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if c.allow_spinning else "0")
        available = ort.get_available_providers()
        providers = ["CPUExecutionProvider"]
        if str(c.providers).lower() == "cuda":
            if "CUDAExecutionProvider" in available:
                providers = ["CUDAExecutionProvider", "CPUExecutionProvider"]
            else:
                log.warning("%s: providers 'cuda' requested but onnxruntime has no "
                            "CUDAExecutionProvider (available: %s); running on CPU",
                            self.path, available)
        try:
            session = ort.InferenceSession(model.SerializeToString(), opts, providers=providers)
        except Exception as err:  # noqa: BLE001 - invalid graph, unsupported op, ...
            raise InputError(f"{self.path}: onnxruntime cannot load the model "
                             f"({type(err).__name__}: {str(err).splitlines()[0]})") from None
        self.providers = session.get_providers()
        return session

    def _probe(self) -> None:
        """Run a zero image once to learn the output shape the model does not declare."""
        h, w = self.model_hw_for(_PROBE_SIZE, _PROBE_SIZE)
        x = np.zeros((1, 3, h, w), dtype=np.float32)
        try:
            outs = self.session.run(None, {self.input_name: x})
        except Exception as err:  # noqa: BLE001
            raise InputError(f"{self.path}: model fails on a {w}x{h} probe input "
                             f"({type(err).__name__}: {str(err).splitlines()[0]})") from None
        shape = outs[1].tolist() if self._fused else self._raw_output(outs).shape
        self._check_output_shape(shape)

    # ------------------------------------------------------------------ inference
    def model_hw_for(self, height: int, width: int) -> tuple[int, int]:
        """The network input (H, W) used for an image of the given size."""
        n, k = self.conf.size_multiple, float(self.conf.input_scale)
        fh, fw = self.fixed_hw
        return (fh if fh is not None else _nearest_multiple(height * k, n),
                fw if fw is not None else _nearest_multiple(width * k, n))

    def preprocess(self, image: np.ndarray) -> np.ndarray:
        """Image (H×W, H×W×1 or H×W×3 RGB, uint8) -> network input (1×3×h×w float32)."""
        image = np.asarray(image)
        if image.dtype != np.uint8:
            raise InputError(f"segmentation input must be a uint8 image, got dtype {image.dtype}")
        if image.ndim == 3 and image.shape[2] == 1:
            image = image[:, :, 0]
        if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
            raise InputError(f"segmentation input must be H×W grayscale or H×W×3 RGB, "
                             f"got shape {image.shape}")
        h, w = self.model_hw_for(*image.shape[:2])
        if image.shape[:2] != (h, w):
            image = cv2.resize(image, (w, h), interpolation=cv2.INTER_LINEAR)
        x = np.empty((1, 3, h, w), dtype=np.float32)
        for dst in range(3):
            src = image if image.ndim == 2 else image[:, :, self._channel_order[dst]]
            np.multiply(src, self._gain[dst], out=x[0, dst], dtype=np.float32)
            x[0, dst] += self._offset[dst]
        return x

    def _raw_output(self, outs) -> np.ndarray:
        names = [o.name for o in self.session.get_outputs()]
        return outs[names.index(self.output_name)]

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Network input -> h'×w' label map in the model's label set (int64, before mapping)."""
        return self.predict_with_probability(x)[0]

    def predict_with_probability(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Network input -> (h'×w' label map in the model's label set, h'×w' float32 summed
        probability of ``probability_of`` or None)."""
        if self._fused:
            outs = self.session.run(None, {self.input_name: x})
            labels, shape = outs[0], outs[1]
            if shape[1] != self.num_classes:
                raise InputError(f"{self.path}: logits output {self.output_name!r} has {shape[1]} "
                                 f"channels, expected num_classes = {self.num_classes}")
            return labels[0], (outs[2][0] if self._prob_channels is not None else None)
        out = self.session.run([self.output_name], {self.input_name: x})[0]
        if self.conf.output == "logits":
            if out.ndim != 4 or out.shape[1] != self.num_classes:
                raise InputError(f"{self.path}: logits output {self.output_name!r} has shape "
                                 f"{out.shape}, expected N×{self.num_classes}×H×W")
            prob = None
            if self._prob_channels is not None:
                z = np.exp(out[0] - out[0].max(axis=0, keepdims=True))
                prob = (z[self._prob_channels].sum(axis=0) / z.sum(axis=0)).astype(np.float32)
            return out[0].argmax(axis=0), prob
        out = out[0, 0] if out.ndim == 4 else out[0]
        if out.dtype.kind == "f":
            out = np.rint(out)
        return out, None

    def to_train_ids(self, labels: np.ndarray) -> np.ndarray:
        """Model labels (trainIds or label ids) -> uint8 trainIds, 255 for void/out of range."""
        labels = np.asarray(labels)
        if self.conf.label_set == "trainid":
            valid = (labels >= 0) & (labels < len(TRAIN_ID_NAMES))  # extra channels are void
            return np.where(valid, labels, VOID).astype(np.uint8)
        valid = (labels >= 0) & (labels < VOID)  # label ids; 255 and out of range are void
        return LABEL_ID_TO_TRAIN_ID[np.where(valid, labels, VOID).astype(np.uint8)]

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """Segment one image: uint8 trainId map (H×W, 255 = void) at the image's size."""
        return self.segment(image)[0]

    def segment(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """uint8 trainId map and (if ``probability_of`` was given) the float32 class
        probability, both at the image's size (labels nearest, probability bilinear)."""
        image = np.asarray(image)
        height, width = image.shape[:2]
        raw, prob = self.predict_with_probability(self.preprocess(image))
        train_ids = self.to_train_ids(raw)
        if train_ids.shape != (height, width):
            train_ids = resize_nearest(train_ids, height, width)
        if prob is not None and prob.shape != (height, width):
            prob = cv2.resize(np.ascontiguousarray(prob, dtype=np.float32), (width, height),
                              interpolation=cv2.INTER_LINEAR)
        return train_ids, prob

    def describe(self) -> dict:
        """Resolved configuration and what was found in the model (for stage logs/artifacts).

        ``path`` is the configured file, or the source's URL for a cached model (where the
        user's cache is changes no result); ``model_sha256`` the file that was loaded."""
        path = str(self.conf.path) if self.conf.path else self.conf.source.url
        return {**to_dict(self.conf), "path": path, "model_sha256": self._expected_sha256,
                "input_name": self.input_name, "output_name": self.output_name,
                "model_input_hw": list(self.model_input_hw), "active_providers": self.providers,
                "fake_quant_chains_stripped": self.stripped, **self.rewrites}


def resize_nearest(labels: np.ndarray, height: int, width: int) -> np.ndarray:
    """Nearest-neighbour resize with pixel-centre alignment: dst (y, x) takes src
    (floor((y + 0.5) * h / height), floor((x + 0.5) * w / width)). Label values are never mixed."""
    h, w = labels.shape[:2]
    ys = np.minimum(((np.arange(height) + 0.5) * (h / height)).astype(np.intp), h - 1)
    xs = np.minimum(((np.arange(width) + 0.5) * (w / width)).astype(np.intp), w - 1)
    return labels[ys[:, None], xs[None, :]]


def _fmt_hw(hw) -> str:
    return "×".join("?" if d is None else str(d) for d in hw)
