"""ONNX segmentation backend: preprocessing, outputs, label sets, sizes, validation, real model.

Tiny models are built with ``onnx.helper``: their outputs are known functions of the
preprocessed input (they invert the configured normalisation), so the label maps the
segmenter returns can be checked exactly.
"""
from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from drivesfm.config import ConfigError  # noqa: E402
from drivesfm.io import InputError  # noqa: E402
from drivesfm import cityscapes  # noqa: E402
from drivesfm.segmentation import dynamic_mask  # noqa: E402
from drivesfm.segmentation.onnx_model import OnnxSegmenter, default_conf  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO / ".." / "shared"
ESPNET = SHARED / "models" / "espnetv2_s2.0_city1024x512w_1216x352.onnx"
FRAME = SHARED / "data" / "kitti_odometry" / "sequences" / "06" / "image_0" / "000025.png"

MEAN = [0.485, 0.456, 0.406]
STD = [0.229, 0.224, 0.225]
SCALE = 1 / 255


# ----------------------------------------------------------------------------- model builders
def _save(path: Path, nodes, inputs, outputs, initializers=()) -> Path:
    graph = helper.make_graph(nodes, "test", inputs, outputs, initializer=list(initializers))
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def _init(name, array):
    return numpy_helper.from_array(np.asarray(array, dtype=np.float32), name)


def labels_model(path, channel=0, in_shape=(1, 3, 4, 8), rank=4, dtype=TensorProto.INT64,
                 mean=MEAN, std=STD, scale=SCALE):
    """labels = round(pixel value of input channel ``channel``): inverts the normalisation."""
    w = np.zeros((1, 3, 1, 1))
    w[0, channel] = std[channel] / scale
    b = [mean[channel] / scale]
    n, _, h, wd = in_shape
    nodes = [helper.make_node("Conv", ["image", "w", "b"], ["v"]),
             helper.make_node("Round", ["v"], ["r"])]
    if rank == 3:
        nodes += [helper.make_node("Squeeze", ["r", "axes"], ["s"]),
                  helper.make_node("Cast", ["s"], ["labels"], to=dtype)]
        out_shape = [n, h, wd]
        inits = [_init("w", w), _init("b", b), numpy_helper.from_array(np.array([1], np.int64), "axes")]
    else:
        nodes += [helper.make_node("Cast", ["r"], ["labels"], to=dtype)]
        out_shape = [n, 1, h, wd]
        inits = [_init("w", w), _init("b", b)]
    return _save(path, nodes, [helper.make_tensor_value_info("image", TensorProto.FLOAT, in_shape)],
                 [helper.make_tensor_value_info("labels", dtype, out_shape)], inits)


def logits_model(path, channels, channel=0, in_shape=(1, 3, 4, 8), out_channels_dim=None):
    """logits_k = k*v - k^2/2 with v the pixel value of ``channel``: argmax = round(v) in [0, K-1]."""
    k = np.arange(channels, dtype=np.float64)
    w = np.zeros((channels, 3, 1, 1))
    w[:, channel, 0, 0] = k * STD[channel] / SCALE
    b = k * MEAN[channel] / SCALE - k * k / 2
    n, _, h, wd = in_shape
    cdim = channels if out_channels_dim is None else out_channels_dim
    return _save(path, [helper.make_node("Conv", ["image", "w", "b"], ["logits"])],
                 [helper.make_tensor_value_info("image", TensorProto.FLOAT, in_shape)],
                 [helper.make_tensor_value_info("logits", TensorProto.FLOAT, [n, cdim, h, wd])],
                 [_init("w", w), _init("b", b)])


def pattern_model(path, pattern, in_shape=(1, 3, 4, 6)):
    """Outputs a fixed label map (1×h×w int64) whatever the input."""
    pattern = np.asarray(pattern, dtype=np.int64)[None]
    nodes = [helper.make_node("ReduceMax", ["image"], ["m"], keepdims=0),
             helper.make_node("Mul", ["m", "zero"], ["z"]),
             helper.make_node("Cast", ["z"], ["zi"], to=TensorProto.INT64),
             helper.make_node("Add", ["pattern", "zi"], ["labels"])]
    inits = [_init("zero", 0.0), numpy_helper.from_array(pattern, "pattern")]
    return _save(path, nodes, [helper.make_tensor_value_info("image", TensorProto.FLOAT, in_shape)],
                 [helper.make_tensor_value_info("labels", TensorProto.INT64, list(pattern.shape))],
                 inits)


def conf(path, **kw):
    return {"path": str(path), **kw}


def rgb(h, w, r, g, b):
    img = np.empty((h, w, 3), np.uint8)
    img[..., 0], img[..., 1], img[..., 2] = r, g, b
    return img


# ----------------------------------------------------------------------------- preprocessing
def test_preprocess_values_rgb_bgr_gray(tmp_path):
    path = labels_model(tmp_path / "m.onnx", in_shape=(1, 3, 3, 4))
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (3, 4, 3), dtype=np.uint8)
    ref = (img.astype(np.float64) * SCALE - np.array(MEAN)) / np.array(STD)  # H×W×3
    x = OnnxSegmenter(conf(path, output="labels")).preprocess(img)
    assert x.shape == (1, 3, 3, 4) and x.dtype == np.float32 and x.flags.c_contiguous
    np.testing.assert_allclose(x[0], ref.transpose(2, 0, 1), rtol=0, atol=2e-6)

    x = OnnxSegmenter(conf(path, output="labels", color="bgr")).preprocess(img)
    ref_bgr = (img[..., ::-1].astype(np.float64) * SCALE - np.array(MEAN)) / np.array(STD)
    np.testing.assert_allclose(x[0], ref_bgr.transpose(2, 0, 1), rtol=0, atol=2e-6)

    gray = img[..., 1]
    x = OnnxSegmenter(conf(path, output="labels", scale=0.5, mean=[1.0, 2.0, 3.0], std=[2.0, 4.0, 8.0])).preprocess(gray)
    for c, (m, s) in enumerate([(1, 2), (2, 4), (3, 8)]):
        np.testing.assert_allclose(x[0, c], (gray * 0.5 - m) / s, rtol=0, atol=1e-6)
    # H×W×1 is grayscale too
    seg = OnnxSegmenter(conf(path, output="labels", scale=0.5, mean=[1.0, 2.0, 3.0], std=[2.0, 4.0, 8.0]))
    np.testing.assert_array_equal(seg.preprocess(gray[..., None]), x)


def test_colour_order_and_normalisation_end_to_end(tmp_path):
    img = rgb(4, 8, 5, 7, 9)  # pole, traffic sign, vegetation
    for channel, color, expected in [(0, "rgb", 5), (2, "rgb", 9), (0, "bgr", 9), (1, "bgr", 7)]:
        seg = OnnxSegmenter(conf(labels_model(tmp_path / f"m{channel}.onnx", channel=channel),
                                 color=color, output="labels"))
        out = seg(img)
        assert out.dtype == np.uint8 and out.shape == (4, 8)
        assert (out == expected).all(), (channel, color, np.unique(out))
    # a different normalisation in the config than the model inverts gives other labels
    seg = OnnxSegmenter(conf(tmp_path / "m0.onnx", output="labels", mean=[0, 0, 0], std=[1, 1, 1]))
    assert not (seg(img) == 5).any()
    # grayscale is replicated: every channel sees the gray value
    gray = np.full((4, 8), 13, np.uint8)
    for channel in (0, 2):
        seg = OnnxSegmenter(conf(tmp_path / f"m{channel}.onnx", output="labels"))
        assert (seg(gray) == 13).all()


# ----------------------------------------------------------------------------- outputs and label sets
def test_logits_trainid_with_void_channel(tmp_path):
    path = logits_model(tmp_path / "l.onnx", channels=20)
    values = np.array([[0, 11, 13, 18, 19, 200, 255, 5]], np.uint8).repeat(4, axis=0)
    expected = np.array([[0, 11, 13, 18, 255, 255, 255, 5]], np.uint8).repeat(4, axis=0)
    for fuse in (True, False):
        seg = OnnxSegmenter(conf(path, num_classes=20, fuse_argmax=fuse))
        np.testing.assert_array_equal(seg(values), expected)


def test_logits_labelid_mapped_to_train_ids(tmp_path):
    path = logits_model(tmp_path / "l.onnx", channels=34)
    values = np.array([[0, 6, 7, 8, 24, 26, 33, 60]], np.uint8).repeat(4, axis=0)
    expected = np.array([[255, 255, 0, 1, 11, 13, 18, 18]], np.uint8).repeat(4, axis=0)  # 60 -> ch 33
    for fuse in (True, False):
        seg = OnnxSegmenter(conf(path, label_set="labelid", fuse_argmax=fuse))
        np.testing.assert_array_equal(seg(values), expected)


@pytest.mark.parametrize("rank,dtype", [(4, TensorProto.INT64), (3, TensorProto.INT64),
                                        (3, TensorProto.INT32), (4, TensorProto.UINT8)])
def test_labels_output_both_label_sets(tmp_path, rank, dtype):
    path = labels_model(tmp_path / "m.onnx", rank=rank, dtype=dtype)
    values = np.array([[0, 7, 11, 13, 19, 26, 33, 40]], np.uint8).repeat(4, axis=0)
    train = OnnxSegmenter(conf(path, output="labels", label_set="trainid"))(values)
    np.testing.assert_array_equal(train[0], [0, 7, 11, 13, 255, 255, 255, 255])
    label = OnnxSegmenter(conf(path, output="labels", label_set="labelid"))(values)
    np.testing.assert_array_equal(label[0], [255, 0, 2, 4, 6, 13, 18, 255])  # 19 = traffic light


# ----------------------------------------------------------------------------- sizes
def test_fixed_size_resize_and_nearest_back(tmp_path):
    # 2x2 blocks: bilinear 2x downscale is exact, nearest 2x upscale repeats each label
    small = np.array([[0, 11, 13, 2], [8, 10, 12, 18]], np.uint8)
    img = small.repeat(2, 0).repeat(2, 1)  # 4×8 -> model 2×4
    path = labels_model(tmp_path / "m.onnx", in_shape=(1, 3, 2, 4))
    seg = OnnxSegmenter(conf(path, output="labels"))
    assert seg.model_hw_for(4, 8) == (2, 4)
    np.testing.assert_array_equal(seg(img), img)
    # the configured size may repeat the model's fixed one
    np.testing.assert_array_equal(OnnxSegmenter(conf(path, output="labels", input_size=[4, 2]))(img), img)


def test_labels_resized_back_with_nearest_neighbour(tmp_path):
    pattern = np.arange(24).reshape(4, 6) % 19
    seg = OnnxSegmenter(conf(pattern_model(tmp_path / "p.onnx", pattern), output="labels"))
    for h, w in [(7, 11), (4, 6), (13, 5), (2, 3)]:
        out = seg(np.zeros((h, w), np.uint8))
        ys = np.minimum(((np.arange(h) + 0.5) * 4 / h).astype(int), 3)  # pixel-centre sampling
        xs = np.minimum(((np.arange(w) + 0.5) * 6 / w).astype(int), 5)
        np.testing.assert_array_equal(out, pattern[ys][:, xs].astype(np.uint8))


def test_dynamic_size_rounded_to_multiple(tmp_path):
    path = labels_model(tmp_path / "d.onnx", in_shape=("N", 3, "H", "W"))
    seg = OnnxSegmenter(conf(path, output="labels", size_multiple=8))
    assert seg.model_hw_for(21, 30) == (24, 32)
    assert seg.model_hw_for(3, 100) == (8, 104)
    assert seg.preprocess(np.zeros((21, 30), np.uint8)).shape == (1, 3, 24, 32)
    img = np.zeros((24, 32), np.uint8)
    img[:, 16:] = 13
    np.testing.assert_array_equal(seg(img), img)  # exact multiple: no resize at all
    out = seg(rgb(21, 30, 11, 0, 0))
    assert out.shape == (21, 30) and (out == 11).all()
    # input_scale shrinks the network input before rounding (the coarse output is resized back)
    seg = OnnxSegmenter(conf(path, output="labels", size_multiple=8, input_scale=0.5))
    assert seg.model_hw_for(370, 1226) == (184, 616)
    assert seg(np.full((370, 1226), 13, np.uint8)).shape == (370, 1226)
    with pytest.raises(ConfigError, match="input_scale"):
        OnnxSegmenter(conf(path, output="labels", input_scale=0))
    # a configured size on a dynamic model must respect the multiple
    seg = OnnxSegmenter(conf(path, output="labels", size_multiple=8, input_size=[40, 16]))
    assert seg.preprocess(np.zeros((21, 30), np.uint8)).shape == (1, 3, 16, 40)
    assert seg(np.full((21, 30), 13, np.uint8)).shape == (21, 30)


def test_dynamic_mask_dilation_end_to_end(tmp_path):
    seg = OnnxSegmenter(conf(labels_model(tmp_path / "d.onnx", in_shape=(1, 3, "H", "W")),
                             output="labels"))
    img = np.zeros((9, 9), np.uint8)  # road
    img[4, 4] = 13  # car
    img[0, 8] = 11  # person
    img[8, 0] = 10  # sky
    labels = seg(img)
    np.testing.assert_array_equal(labels, img)
    mask = dynamic_mask(labels, cityscapes.DEFAULT_DYNAMIC_CLASSES, 0)
    assert mask.dtype == bool and mask.sum() == 2 and mask[4, 4] and mask[0, 8]
    mask = dynamic_mask(labels, cityscapes.DEFAULT_DYNAMIC_CLASSES, 1)
    expected = np.zeros((9, 9), bool)
    expected[3:6, 4] = expected[4, 3:6] = True  # 3x3 disc = cross
    expected[0, 7:9] = expected[0:2, 8] = True
    np.testing.assert_array_equal(mask, expected)
    mask = dynamic_mask(labels, ["car"], 2)
    yy, xx = np.mgrid[:9, :9]
    disc = (yy - 4) ** 2 + (xx - 4) ** 2 <= 4
    assert not mask[0, 8] and (mask >= disc).all() and not mask[~((abs(yy - 4) <= 2) & (abs(xx - 4) <= 2))].any()


# ----------------------------------------------------------------------------- validation in __init__
def test_missing_model_file(tmp_path):
    with pytest.raises(InputError, match=r"nope\.onnx: ONNX model file not found"):
        OnnxSegmenter(conf(tmp_path / "nope.onnx"))
    with pytest.raises(ConfigError, match="no model file"):
        OnnxSegmenter({})


def test_sha256_checked(tmp_path):
    path = labels_model(tmp_path / "m.onnx")
    actual = hashlib.sha256(path.read_bytes()).hexdigest()
    OnnxSegmenter(conf(path, output="labels", sha256=actual.upper()))
    wrong = "0" * 64
    with pytest.raises(InputError) as err:
        OnnxSegmenter(conf(path, output="labels", sha256=wrong))
    msg = str(err.value)
    assert str(path) in msg and "SHA-256 mismatch" in msg and wrong in msg and actual in msg


def test_input_size_not_accepted(tmp_path):
    fixed = labels_model(tmp_path / "f.onnx", in_shape=(1, 3, 4, 8))
    with pytest.raises(ConfigError) as err:
        OnnxSegmenter(conf(fixed, output="labels", input_size=[16, 4]))
    assert "f.onnx" in str(err.value) and "fixed width 8" in str(err.value) and "[16, 4]" in str(err.value)
    dynamic = labels_model(tmp_path / "d.onnx", in_shape=(1, 3, "H", "W"))
    with pytest.raises(ConfigError) as err:
        OnnxSegmenter(conf(dynamic, output="labels", input_size=[32, 20], size_multiple=8))
    assert "d.onnx" in str(err.value) and "height 20 is not a multiple of size_multiple = 8" in str(err.value)
    with pytest.raises(ConfigError, match="input_size must be"):
        OnnxSegmenter(conf(dynamic, output="labels", input_size=[32]))


def test_channel_count_mismatch(tmp_path):
    path = logits_model(tmp_path / "l20.onnx", channels=20)
    with pytest.raises(ConfigError) as err:
        OnnxSegmenter(conf(path))  # trainid expects 19 unless num_classes says otherwise
    assert "l20.onnx" in str(err.value) and "20 channels" in str(err.value) and "num_classes = 19" in str(err.value)
    with pytest.raises(ConfigError, match="34"):
        OnnxSegmenter(conf(path, label_set="labelid"))
    with pytest.raises(ConfigError, match="num_classes must be an integer >= 19"):
        OnnxSegmenter(conf(path, num_classes=12))
    # channel count not declared in the graph: found by a probe run in __init__
    sym = logits_model(tmp_path / "sym.onnx", channels=20, in_shape=(1, 3, "H", "W"),
                       out_channels_dim="C")
    with pytest.raises(ConfigError, match="sym.onnx.*20 channels"):
        OnnxSegmenter(conf(sym, size_multiple=16))
    assert OnnxSegmenter(conf(sym, num_classes=20))(np.full((5, 7), 13, np.uint8)).max() == 13
    # a labels config on a logits model
    with pytest.raises(ConfigError, match="labels output"):
        OnnxSegmenter(conf(path, output="labels"))


def test_bad_config_and_bad_file(tmp_path):
    path = labels_model(tmp_path / "m.onnx")
    with pytest.raises(ConfigError, match="colour|color"):
        OnnxSegmenter(conf(path, color="rgba"))
    with pytest.raises(ConfigError, match="allowed keys"):
        OnnxSegmenter(conf(path, treads=2))
    with pytest.raises(ConfigError, match="output_name 'probs' is not a model output.*labels"):
        OnnxSegmenter(conf(path, output="labels", output_name="probs"))
    with pytest.raises(ConfigError, match="std must not contain 0"):
        OnnxSegmenter(conf(path, std=[1, 0, 1]))
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a protobuf at all")
    with pytest.raises(InputError, match="bad.onnx: cannot load ONNX model"):
        OnnxSegmenter(conf(bad))
    seg = OnnxSegmenter(conf(path, output="labels"))
    with pytest.raises(InputError, match="uint8"):
        seg(np.zeros((4, 8), np.float32))
    with pytest.raises(InputError, match="shape"):
        seg(np.zeros((4, 8, 4), np.uint8))


def test_cuda_falls_back_to_cpu_with_warning(tmp_path, caplog):
    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("CUDA is available here")
    with caplog.at_level(logging.WARNING, logger="drivesfm"):
        seg = OnnxSegmenter(conf(labels_model(tmp_path / "m.onnx"), output="labels", providers="cuda"))
    assert seg.providers == ["CPUExecutionProvider"]
    assert any("CUDAExecutionProvider" in r.getMessage() for r in caplog.records)


def test_default_conf_keys():
    assert set(default_conf) == {
        "path", "sha256", "input_name", "input_size", "size_multiple", "color", "scale", "mean",
        "std", "output", "output_name", "label_set", "num_classes", "fuse_argmax", "num_threads",
        "providers", "graph_optimization", "fake_quant", "quantize", "calibration_frames", "input_scale", "calibration_scale",
        "sink_upsampling", "conv_transpose_as_conv", "allow_spinning", "source"}
    assert default_conf["source"] is None  # a local path unless a preset names its publisher
    assert default_conf["num_threads"] == 2 and default_conf["providers"] == "cpu"
    assert default_conf["fake_quant"] == "keep" and default_conf["quantize"] is None


# ----------------------------------------------------------------------------- probability, speed options
def _softmax_sum(logits, channels):
    z = np.exp(logits - logits.max(axis=0, keepdims=True))
    return z[channels].sum(axis=0) / z.sum(axis=0)


@pytest.mark.parametrize("label_set,channels", [("trainid", 20), ("labelid", 34)])
def test_class_probability_head_equals_numpy_softmax(tmp_path, label_set, channels):
    path = logits_model(tmp_path / "l.onnx", channels=channels, in_shape=(1, 3, "H", "W"))
    rng = np.random.default_rng(1)
    img = rng.integers(0, 40, (6, 10), dtype=np.uint8)
    cars = cityscapes.train_ids_of(["car", "person"])
    ref = OnnxSegmenter(conf(path, num_classes=channels, label_set=label_set, fuse_argmax=False))
    logits = ref.session.run(None, {"image": ref.preprocess(img)})[0][0].astype(np.float64)
    picked = cars if label_set == "trainid" else np.nonzero(
        np.isin(cityscapes.LABEL_ID_TO_TRAIN_ID[:34], cars))[0]
    expected = _softmax_sum(logits, picked)
    for fuse in (True, False):
        seg = OnnxSegmenter(conf(path, num_classes=channels, label_set=label_set, fuse_argmax=fuse),
                            probability_of=cars)
        labels, prob = seg.segment(img)
        assert prob.shape == img.shape and prob.dtype == np.float32
        np.testing.assert_allclose(prob, expected, atol=1e-5)
        np.testing.assert_array_equal(labels, ref(img))
    # the probability is upsampled bilinearly to the image size (labels: nearest)
    seg = OnnxSegmenter(conf(path, num_classes=channels, label_set=label_set, size_multiple=2,
                             input_size=[4, 2]), probability_of=cars)
    _, prob = seg.segment(img)
    assert prob.shape == img.shape and 0 <= prob.min() and prob.max() <= 1


def test_probability_needs_logits(tmp_path):
    path = labels_model(tmp_path / "m.onnx")
    with pytest.raises(ConfigError, match="logits output"):
        OnnxSegmenter(conf(path, output="labels"), probability_of=[13])


def _fake_quant_model(path, scale=0.5, hi=3.0):
    """x -> Relu -> Div(s) -> Add(0) -> Round -> Clip(0, hi) -> Sub(0) -> Mul(s): QAT fake quantisation."""
    nodes = [helper.make_node("Relu", ["x"], ["r"]),
             helper.make_node("Div", ["r", "s"], ["a"]), helper.make_node("Add", ["a", "z"], ["b"]),
             helper.make_node("Round", ["b"], ["c"]), helper.make_node("Clip", ["c", "lo", "hi"], ["d"]),
             helper.make_node("Sub", ["d", "z"], ["e"]), helper.make_node("Mul", ["e", "s"], ["y"])]
    inits = [_init("s", scale), _init("z", 0.0), _init("lo", 0.0), _init("hi", hi)]
    return _save(path, nodes, [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 4])],
                 [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 4])], inits)


def test_strip_fake_quant_keeps_the_clipping_range_drops_the_rounding(tmp_path):
    from drivesfm.segmentation import graph

    model = onnx.load(str(_fake_quant_model(tmp_path / "fq.onnx")))
    stripped, count = graph.strip_fake_quant(onnx.load(str(tmp_path / "fq.onnx")))
    assert count == 1 and [n.op_type for n in stripped.graph.node] == ["Relu", "Clip"]
    x = np.array([[-1.0, 0.3, 0.8, 5.0]], np.float32)
    run = lambda m: ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"]).run(
        None, {"x": x})[0]
    np.testing.assert_allclose(run(model), [[0.0, 0.5, 1.0, 1.5]])  # rounded to 0.5 steps, max 3 * 0.5
    np.testing.assert_allclose(run(stripped), [[0.0, 0.3, 0.8, 1.5]])
    # a chain whose constants are not scalars is left alone
    model = onnx.load(str(tmp_path / "fq.onnx"))
    model.graph.initializer[0].CopyFrom(_init("s", [0.5, 0.5, 0.5, 0.5]))
    assert graph.strip_fake_quant(model)[1] == 0


def colour_model(path):
    """19 logits: road = red, sidewalk = green, car = blue channel (normalised input); others -5."""
    w = np.zeros((19, 3, 1, 1))
    w[0, 0] = w[1, 1] = w[13, 2] = 1.0
    b = np.full(19, -5.0)
    b[[0, 1, 13]] = 0.0
    return _save(path, [helper.make_node("Conv", ["image", "w", "b"], ["logits"])],
                 [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "H", "W"])],
                 [helper.make_tensor_value_info("logits", TensorProto.FLOAT, [1, 19, "H", "W"])],
                 [_init("w", w), _init("b", b)])


@pytest.mark.parametrize("mode", ["dynamic", "static"])
def test_onnxruntime_quantisation_keeps_clear_labels(tmp_path, mode):
    path = colour_model(tmp_path / "c.onnx")
    img = np.zeros((4, 6, 3), np.uint8)
    img[:, :2, 0] = img[:, 2:4, 1] = img[:, 4:, 2] = 255  # red | green | blue
    expected = np.array([0, 0, 1, 1, 13, 13], np.uint8)[None].repeat(4, axis=0)
    seg = OnnxSegmenter(conf(path, quantize=mode), calibration=[img, img[:, ::-1]])
    np.testing.assert_array_equal(seg(img), expected)
    _, prob = OnnxSegmenter(conf(path, quantize=mode), probability_of=[13],
                            calibration=[img]).segment(img)
    assert (prob[:, 4:] > 0.9).all() and (prob[:, :4] < 0.1).all()
    if mode == "static":
        with pytest.raises(ConfigError, match="calibration"):
            OnnxSegmenter(conf(path, quantize="static"))


def test_a_prepared_graph_labels_as_its_calibrated_segmenter(tmp_path):
    """The graph one segmenter rewrote and calibrated (the segment stage's process) runs in
    another (a worker) without calibration frames: the same graph bytes, labels and description."""
    path = colour_model(tmp_path / "c.onnx")
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (8, 12, 3), dtype=np.uint8) for _ in range(3)]
    c = conf(path, quantize="static", fake_quant="strip", sink_upsampling=True)
    calibrated = OnnxSegmenter(c, probability_of=[13], calibration=frames)
    prepared = calibrated.prepared()
    worker = OnnxSegmenter(c, probability_of=[13], prepared=prepared)  # no calibration frames
    assert worker.prepared().model == prepared.model
    for img in frames:
        (la, pa), (lb, pb) = calibrated.segment(img), worker.segment(img)
        np.testing.assert_array_equal(la, lb)
        np.testing.assert_array_equal(pa, pb)
    assert worker.describe() == calibrated.describe()


def test_speed_options_are_validated(tmp_path):
    path = logits_model(tmp_path / "l.onnx", channels=19)
    for key, value in [("graph_optimization", "max"), ("fake_quant", "drop"), ("quantize", "int4"),
                       ("calibration_frames", 0), ("num_threads", -1), ("sink_upsampling", "yes"),
                       ("conv_transpose_as_conv", 1), ("allow_spinning", "no")]:
        with pytest.raises(ConfigError, match=key):
            OnnxSegmenter(conf(path, **{key: value}))
    for level in ("all", "extended", "basic", "disable"):
        values = np.array([[0, 11, 13, 18, 1, 2, 3, 4]], np.uint8).repeat(4, axis=0)
        np.testing.assert_array_equal(OnnxSegmenter(conf(path, graph_optimization=level))(values), values)


def upsampling_model(path, mode=b"asymmetric", nearest=b"floor", scale=2.0, transpose=True):
    """Conv 3x3 -> nearest Resize x2 -> 1x1 Conv -> BatchNorm -> Relu -> Add(const) -> 19 logits;
    with a 1x1 ConvTranspose before the Resize (a decoder of the P-ENet kind) if ``transpose``."""
    rng = np.random.default_rng(0)
    convt = [helper.make_node("ConvTranspose", ["a", "wt"], ["t"], kernel_shape=[1, 1])] if transpose \
        else [helper.make_node("Identity", ["a"], ["t"])]
    nodes = [helper.make_node("Conv", ["image", "w0"], ["a"], kernel_shape=[3, 3], pads=[1, 1, 1, 1]),
             *convt,
             helper.make_node("Resize", ["t", "", "scales"], ["u"], mode="nearest",
                              coordinate_transformation_mode=mode, nearest_mode=nearest),
             helper.make_node("Conv", ["u", "w1", "b1"], ["c"], kernel_shape=[1, 1]),
             helper.make_node("BatchNormalization", ["c", "g", "beta", "mu", "var"], ["n"]),
             helper.make_node("Relu", ["n"], ["r"]),
             helper.make_node("Add", ["r", "k"], ["logits"])]
    inits = [_init("w0", rng.normal(size=(8, 3, 3, 3))), *([_init("wt", rng.normal(size=(8, 6, 1, 1)))] * transpose),
             _init("scales", [1, 1, scale, scale]), _init("w1", rng.normal(size=(19, 6 if transpose else 8, 1, 1))),
             _init("b1", rng.normal(size=19)), _init("g", rng.uniform(0.5, 2, 19)), _init("beta", rng.normal(size=19)),
             _init("mu", rng.normal(size=19)), _init("var", rng.uniform(0.5, 2, 19)),
             _init("k", rng.normal(size=(1, 19, 1, 1)))]
    return _save(path, nodes, [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "H", "W"])],
                 [helper.make_tensor_value_info("logits", TensorProto.FLOAT, [1, 19, "H2", "W2"])], inits)


@pytest.mark.parametrize("mode,nearest", [(b"asymmetric", b"floor"), (b"half_pixel", b"round_prefer_floor")])
def test_sink_upsampling_gives_the_same_labels(tmp_path, mode, nearest):
    from drivesfm.segmentation import graph

    path = upsampling_model(tmp_path / "u.onnx", mode, nearest)
    model, moved, removed = graph.sink_upsampling(onnx.load(str(path)))
    assert (moved, removed) == (4, 1)  # past the Conv, BatchNorm, Relu and Add, then dropped at the output
    assert "Resize" not in [n.op_type for n in model.graph.node]
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (13, 21, 3), dtype=np.uint8)  # odd sizes: the label resize does the rest
    base = OnnxSegmenter(conf(path))
    fast = OnnxSegmenter(conf(path, sink_upsampling=True))
    assert fast.describe()["output_upsampling_removed"] == 1
    x = base.preprocess(img)
    assert base.predict(x).shape == (26, 42) and fast.predict(x).shape == (13, 21)
    # quantised: the moved layers' ranges are those of the coarse tensors (here without the
    # float ConvTranspose, before which onnxruntime's int8 kernels can round otherwise)
    plain = upsampling_model(tmp_path / "p.onnx", mode, nearest, transpose=False)
    small = OnnxSegmenter(conf(plain, sink_upsampling=True, quantize="static"), calibration=[img])
    full = OnnxSegmenter(conf(plain, quantize="static"), calibration=[img])
    for image in (img, rng.integers(0, 256, (10, 24, 3), dtype=np.uint8)):
        np.testing.assert_array_equal(fast(image), base(image))
        np.testing.assert_array_equal(small(image), full(image))
    # a fractional factor or a bilinear upsampling is left alone
    for bad in (upsampling_model(tmp_path / "f.onnx", scale=1.5),):
        assert graph.sink_upsampling(onnx.load(str(bad)))[1:] == (0, 0)
    m = onnx.load(str(path))
    next(n for n in m.graph.node if n.op_type == "Resize").attribute[-1].CopyFrom(
        helper.make_attribute("mode", "linear"))
    assert graph.sink_upsampling(m)[1:] == (0, 0)


def test_conv_transpose_as_conv_is_the_same_layer(tmp_path):
    from drivesfm.segmentation import graph

    path = upsampling_model(tmp_path / "u.onnx")
    model, count = graph.conv_transpose_as_conv(onnx.load(str(path)))
    assert count == 1 and "ConvTranspose" not in [n.op_type for n in model.graph.node]
    x = np.random.default_rng(2).normal(size=(1, 3, 6, 10)).astype(np.float32)
    run = lambda m: ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"]).run(
        None, {"image": x})[0]
    np.testing.assert_allclose(run(model), run(onnx.load(str(path))), rtol=1e-5, atol=1e-5)
    img = np.random.default_rng(3).integers(0, 256, (12, 20, 3), dtype=np.uint8)
    np.testing.assert_array_equal(OnnxSegmenter(conf(path, conv_transpose_as_conv=True))(img),
                                  OnnxSegmenter(conf(path))(img))


# ----------------------------------------------------------------------------- real model
def test_espnetv2_yaml_matches_shared_checksum():
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(REPO / "conf" / "segment" / "espnetv2.yaml")
    assert cfg.backend == "onnx" and list(cfg.classes) == list(cityscapes.DEFAULT_DYNAMIC_CLASSES)
    assert set(cfg.onnx) == set(default_conf)
    sums = SHARED / "models" / "SHA256SUMS"
    if not sums.is_file():
        pytest.skip(f"{sums} not present")
    table = dict(reversed(line.split()) for line in sums.read_text().splitlines() if line.strip())
    assert cfg.onnx.path is None and cfg.onnx.source is None  # no publisher's ONNX file to fetch
    assert cfg.onnx.sha256 == table[ESPNET.name]


@pytest.mark.skipif(not (ESPNET.is_file() and FRAME.is_file()),
                    reason="shared ESPNetv2 model or KITTI frame not present")
def test_espnetv2_masks_parked_car(monkeypatch):
    from omegaconf import OmegaConf

    from drivesfm.io import read_image

    cfg = OmegaConf.load(REPO / "conf" / "segment" / "espnetv2.yaml")
    cfg.onnx.path = str(ESPNET)  # the preset names no file: the user gives theirs
    seg = OnnxSegmenter(cfg.onnx)
    image = read_image(FRAME, grayscale=True)
    assert image.shape == (370, 1226)
    labels = seg(image)
    assert labels.shape == image.shape and labels.dtype == np.uint8
    mask = dynamic_mask(labels, cfg.classes, 0)
    car = mask[190:340, 815:1120].mean()
    road = mask[250:370, 450:750].mean()
    sky = mask[0:100, 150:650].mean()
    print(f"\nESPNetv2 on {FRAME.name}: car box {car:.1%} dynamic, road {road:.1%}, sky {sky:.1%}")
    assert car >= 0.80 and road <= 0.05 and sky <= 0.05
    assert (labels[250:370, 450:750] == cityscapes.TRAIN_ID["road"]).mean() > 0.5
    # dilation grows the mask
    assert dynamic_mask(labels, cfg.classes, cfg.dilation).sum() > mask.sum()


# ----------------------------------------------------------------------------- segmentation camera
def _kitti_root(tmp_path, colour=True, p2_fx=700.0):
    """A KITTI odometry folder: grayscale camera 0 and (optionally) colour camera 2, 3 frames."""
    import cv2

    root = tmp_path / "kitti"
    seq = root / "sequences" / "00"
    (seq / "image_0").mkdir(parents=True)
    (root / "poses").mkdir()
    for i in range(3):
        gray = np.full((16, 24), 40, np.uint8)
        cv2.imwrite(str(seq / "image_0" / f"{i:06d}.png"), gray)
        if colour:
            (seq / "image_2").mkdir(exist_ok=True)
            bgr = np.zeros((16, 24, 3), np.uint8)
            bgr[:, :12, 2] = 13  # red = 13 (car) on the left half, as RGB channel 0
            bgr[:, 12:, 2] = 10  # sky on the right half
            cv2.imwrite(str(seq / "image_2" / f"{i:06d}.png"), bgr)
    (seq / "calib.txt").write_text(
        "P0: 700 0 12 0 0 700 8 0 0 0 1 0\n"
        f"P2: {p2_fx} 0 12 42.0 0 700 8 0.2 0 0 1 0.003\n")
    (root / "poses" / "00.txt").write_text("\n".join("1 0 0 0 0 1 0 0 0 0 1 %d" % i for i in range(3)) + "\n")
    return root


def test_colour_segmentation_camera_feeds_the_network(tmp_path):
    from omegaconf import OmegaConf

    from drivesfm import datasets
    from drivesfm.segmentation import FrameSegmenter
    from drivesfm.sequence import Sequence

    out = tmp_path / "seq"
    out.mkdir()
    datasets.materialize(OmegaConf.create({"name": "kitti_odometry", "root": str(_kitti_root(tmp_path)),
                                           "sequence": "00", "first": 0, "last": 2,
                                           "segment_camera": 2}), out)
    seq = Sequence.load(out)
    assert seq.has_seg_images and seq.seg_image_path("000001.png").parent.name == "seg_images"
    assert seq.image_path("000001.png").parent.name == "images"
    model = labels_model(tmp_path / "red.onnx", channel=0, in_shape=(1, 3, "H", "W"))
    seg = FrameSegmenter({"backend": "onnx", "onnx": {"path": str(model), "output": "labels"}}, seq)
    labels, mask = seg("000001.png")
    # the network saw the colour camera's red channel, not the uniform grayscale frame
    assert (labels[:, :12] == 13).all() and (labels[:, 12:] == 10).all()
    assert mask[:, :12].all() and not mask[:, 12:].any()
    # without segment_camera the SfM camera's frames are segmented
    out2 = tmp_path / "seq2"
    out2.mkdir()
    datasets.materialize(OmegaConf.create({"name": "kitti_odometry", "root": str(_kitti_root(tmp_path / "b")),
                                           "sequence": "00", "first": 0, "last": 2}), out2)
    seq2 = Sequence.load(out2)
    assert not seq2.has_seg_images
    labels2, _ = FrameSegmenter({"backend": "onnx", "onnx": {"path": str(model), "output": "labels"}},
                                seq2)("000001.png")
    assert (labels2 == 255).all()  # gray value 40 is no trainId


def test_segmentation_camera_errors_name_the_problem(tmp_path):
    from omegaconf import OmegaConf

    from drivesfm import datasets

    def run(root, name):
        out = tmp_path / f"out_{name}"
        out.mkdir()
        datasets.materialize(OmegaConf.create({"name": "kitti_odometry", "root": str(root), "sequence": "00",
                                               "first": 0, "last": 2, "segment_camera": 2}), out)

    with pytest.raises(InputError, match="image_2.*segment_camera"):
        run(_kitti_root(tmp_path / "a", colour=False), "a")
    with pytest.raises(InputError, match="different intrinsics"):
        run(_kitti_root(tmp_path / "b", p2_fx=650.0), "b")


# ----------------------------------------------------------------------------- P-ENet, boxes
PENET = SHARED / "models" / "penet_cityscapes_plain_dynHW.onnx"
BOXES = REPO / "benchmarks" / "mask_boxes.json"


def test_penet_yaml_matches_shared_checksum():
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(REPO / "conf" / "segment" / "penet.yaml")
    assert cfg.backend == "onnx" and set(cfg.onnx) == set(default_conf)
    assert cfg.onnx.path is None and cfg.onnx.source.format == "qonnx"  # the publisher's file
    upstream = SHARED / "models" / "upstream" / "p-enet_cityscapes.onnx"
    if not upstream.is_file():
        pytest.skip(f"{upstream} not present")
    assert cfg.onnx.source.sha256 == hashlib.sha256(upstream.read_bytes()).hexdigest()


def test_mask_boxes_are_well_formed_and_fit_the_shared_frames():
    import json

    doc = json.loads(BOXES.read_text())
    classes_seen = set()
    for frame in doc["frames"]:
        assert len(frame["sha256"]) == 64 and frame["boxes"]
        for b in frame["boxes"]:
            x0, y0, x1, y1 = b["box"]
            assert 0 <= x0 < x1 and 0 <= y0 < y1 and b["note"]
            classes_seen.add(b["class"])
        path = SHARED / "data" / frame["frame"]
        if path.is_file():
            assert hashlib.sha256(path.read_bytes()).hexdigest() == frame["sha256"], path
            h, w = __import__("cv2").imread(str(path), 0).shape
            assert all(b["box"][2] <= w and b["box"][3] <= h for b in frame["boxes"])
    assert classes_seen == {"vehicle", "person", "static"}
    reference = [b for f in doc["frames"] if f["frame"].endswith("06/image_0/000025.png")
                 for b in f["boxes"] if b["box"] == [815, 190, 1120, 340]]
    assert len(reference) == 1 and reference[0]["class"] == "vehicle"  # the parked car of the issue


@pytest.mark.slow
@pytest.mark.skipif(not (PENET.is_file() and FRAME.is_file()), reason="shared P-ENet or KITTI frame absent")
def test_penet_preset_masks_cars_not_trees(monkeypatch):
    """The preset as configured (int8, calibrated on the frames) on two real KITTI frames."""
    import json

    from omegaconf import OmegaConf

    from drivesfm.io import read_image
    from drivesfm.segmentation import FrameSegmenter

    cfg = OmegaConf.to_container(OmegaConf.load(REPO / "conf" / "segment" / "penet.yaml"))
    cfg["onnx"].update(path=str(PENET), source=None)  # the reference conversion, no download
    doc = json.loads(BOXES.read_text())
    frames = [f for f in doc["frames"] if f["frame"].endswith(("06/image_0/000025.png", "07/image_0/000150.png"))]
    images = [read_image(SHARED / "data" / f["frame"], grayscale=True) for f in frames]
    seg = FrameSegmenter(cfg, None, calibration=images)
    for f, image in zip(frames, images):
        _, mask = seg.segment_image(image)
        for b in f["boxes"]:
            x0, y0, x1, y1 = b["box"]
            share = mask[y0:y1, x0:x1].mean()
            if b["class"] == "static":
                assert share < 0.05, (f["frame"], b["note"], share)
            elif b["note"].startswith(("parked car, right", "dark parked car")):
                assert share > 0.6, (f["frame"], b["note"], share)
