"""The segmentation model fetched from its publisher: download, verify, convert QONNX, cache.

A local HTTP server (127.0.0.1, started here) serves a small QONNX graph built here, or,
where ``../shared`` has it, the publisher's P-ENet file itself; no test needs the network.
"""
from __future__ import annotations

import hashlib
import json
import threading
from pathlib import Path

import numpy as np
import pytest

from drivesfm.config import ConfigError
from drivesfm.io import InputError
from drivesfm.segmentation import graph, model_source, network_needed, qonnx
from http_server import Server

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO / ".." / "shared"
UPSTREAM = SHARED / "models" / "upstream" / "p-enet_cityscapes.onnx"
PLAIN = SHARED / "models" / "penet_cityscapes_plain_dynHW.onnx"
KITTI07 = SHARED / "data" / "kitti_odometry" / "sequences" / "07" / "image_0"


# --------------------------------------------------------------------------- a QONNX graph
def tiny_qonnx(seed: int = 0) -> bytes:
    """Conv (4-bit signed narrow weights) -> Relu -> 8-bit unsigned Quant -> 1x1 Conv -> Quant,
    with a fixed 1x3x8x8 input and the initialisers listed as inputs, as Brevitas exports."""
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(seed)
    consts = {"w1": rng.normal(0, 0.5, (4, 3, 3, 3)).astype(np.float32),
              "w1_s": np.full((4, 1, 1, 1), 0.12, np.float32), "z": np.array(0.0, np.float32),
              "b4": np.array(4.0, np.float32), "b8": np.array(8.0, np.float32),
              "a_s": np.array(0.05, np.float32), "w2": rng.normal(0, 0.5, (19, 4, 1, 1)).astype(np.float32),
              "w2_s": np.array(0.1, np.float32), "o_s": np.array(0.07, np.float32)}
    q = dict(domain="onnx.brevitas", rounding_mode="ROUND")
    nodes = [helper.make_node("Quant", ["w1", "w1_s", "z", "b4"], ["w1q"], signed=1, narrow=1, **q),
             helper.make_node("Conv", ["x.7", "w1q"], ["c1"], pads=[1, 1, 1, 1]),
             helper.make_node("Relu", ["c1"], ["r1"]),
             helper.make_node("Quant", ["r1", "a_s", "z", "b8"], ["a1"], signed=0, narrow=0, **q),
             helper.make_node("Quant", ["w2", "w2_s", "z", "b8"], ["w2q"], signed=1, narrow=1, **q),
             helper.make_node("Conv", ["a1", "w2q"], ["c2"]),
             helper.make_node("Quant", ["c2", "o_s", "z", "b8"], ["out"], signed=1, narrow=0, **q)]
    inits = [numpy_helper.from_array(v, k) for k, v in consts.items()]
    inputs = [helper.make_tensor_value_info("x.7", TensorProto.FLOAT, [1, 3, 8, 8])] + [
        helper.make_tensor_value_info(k, TensorProto.FLOAT, list(v.shape)) for k, v in consts.items()]
    g = helper.make_graph(nodes, "tiny", inputs, [helper.make_tensor_value_info("out", TensorProto.FLOAT, ["n", "c", "h", "w"])],
                          inits)
    model = helper.make_model(g, opset_imports=[helper.make_opsetid("", 14), helper.make_opsetid("onnx.brevitas", 1)])
    model.ir_version = 7
    return model.SerializeToString(), consts


def conv(x, w, pad):
    """NCHW convolution, stride 1, in numpy."""
    from numpy.lib.stride_tricks import sliding_window_view

    x = np.pad(x, ((0, 0), (0, 0), (pad, pad), (pad, pad)))
    k = w.shape[-1]
    win = sliding_window_view(x, (k, k), axis=(2, 3))  # 1 C H W k k
    return np.einsum("nchwij,ocij->nohw", win, w.astype(np.float64)).astype(np.float32)


def tiny_reference(x, c):
    """The tiny graph in numpy, with QONNX's Quant definition."""
    fq = qonnx.fake_quantize
    w1 = fq(c["w1"], c["w1_s"], 0, -7, 7)
    a1 = fq(np.maximum(conv(x, w1, 1), 0), c["a_s"], 0, 0, 255)
    out = conv(a1, fq(c["w2"], c["w2_s"], 0, -127, 127), 0)
    return fq(out, c["o_s"], 0, -128, 127)


def run_onnx(model, x):
    import onnxruntime as ort

    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return sess.run(None, {"image": x})[0]


def test_integer_ranges_follow_qonnx():
    assert qonnx.integer_range(8, signed=True, narrow=False) == (-128, 127)
    assert qonnx.integer_range(8, signed=True, narrow=True) == (-127, 127)
    assert qonnx.integer_range(4, signed=False, narrow=False) == (0, 15)
    assert qonnx.integer_range(4, signed=False, narrow=True) == (0, 14)
    with pytest.raises(qonnx.ConversionError):
        qonnx.integer_range(2.5, True, False)


def test_conversion_matches_qonnx_semantics_at_any_size():
    import onnx

    data, consts = tiny_qonnx()
    model = onnx.load_from_string(data)
    assert qonnx.is_qonnx(model)
    plain = qonnx.convert(model)
    assert not qonnx.is_qonnx(plain) and [i.name for i in plain.graph.input] == ["image"]
    assert [d.dim_param or d.dim_value for d in plain.graph.input[0].type.tensor_type.shape.dim] == [1, 3, "H", "W"]
    assert [d.dim_param or d.dim_value for d in plain.graph.output[0].type.tensor_type.shape.dim] == [1, 19, "H", "W"]
    rng = np.random.default_rng(1)
    for h, w in ((8, 8), (16, 24)):  # the fixed size, and another one
        x = rng.normal(0, 1, (1, 3, h, w)).astype(np.float32)
        got = run_onnx(plain, x)
        want = tiny_reference(x, consts)
        # on the same grid; a value at a rounding tie (summation order) may take the next step
        diff = np.abs(got - want)
        assert got.shape == (1, 19, h, w) and diff.max() <= consts["o_s"] + 1e-5
        assert np.mean(diff > 1e-5) < 0.01
    # activation Quants became the chain that strip_fake_quant recognises
    assert graph.strip_fake_quant(plain)[1] == 2


def test_conversion_refuses_a_size_dependent_graph():
    import onnx
    from onnx import helper

    model = onnx.load_from_string(tiny_qonnx()[0])
    model.graph.node.append(helper.make_node("Reshape", ["out", "w2_s"], ["flat"]))
    model.graph.output[0].name = "flat"
    with pytest.raises(qonnx.ConversionError, match="Reshape"):
        qonnx.convert(model)


@pytest.fixture
def server(monkeypatch, tmp_path):
    for var in ("http_proxy", "HTTP_PROXY", "https_proxy", "HTTPS_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv(model_source.CACHE_ENV, str(tmp_path / "cache"))
    s = Server()
    yield s
    s.stop()


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def onnx_conf(url: str, digest: str, fmt: str = "qonnx") -> dict:
    return {"path": None, "source": {"url": url, "sha256": digest, "format": fmt}}


def resolve(conf, **kw):
    return model_source.resolve(conf, progress=False, retries=kw.pop("retries", 0), retry_wait=0, **kw)


def cached_files(tmp_path) -> list[str]:
    return sorted(p.name for p in (tmp_path / "cache").rglob("*") if p.is_file())


def test_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv(model_source.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert model_source.cache_dir() == tmp_path / "xdg" / "drivesfm" / "models"
    monkeypatch.setenv(model_source.CACHE_ENV, str(tmp_path / "mine"))
    assert model_source.cache_dir() == tmp_path / "mine"


def test_fetch_convert_then_the_cache_answers_without_a_request(server, tmp_path):
    data, _ = tiny_qonnx()
    url = server.url + "/m/tiny.onnx"
    server.files["/m/tiny.onnx"] = data
    first = resolve(onnx_conf(url, sha(data)))
    assert len(server.requests) == 1 and first.path.name == "tiny.plain.onnx"
    record = json.loads(first.path.with_suffix(".json").read_text())
    assert record["sha256"] == first.sha256 == sha(first.path.read_bytes())
    assert record["source_sha256"] == sha(data)
    again = resolve(onnx_conf(url, sha(data)))
    assert again == first and len(server.requests) == 1  # no request reached the server
    # a corrupted conversion is redone from the verified download, still without a request
    first.path.write_bytes(b"garbage")
    assert resolve(onnx_conf(url, sha(data))).sha256 == first.sha256 and len(server.requests) == 1


def test_wrong_sha256_is_an_error_and_nothing_is_cached(server, tmp_path):
    data, _ = tiny_qonnx()
    server.files["/tiny.onnx"] = data
    wrong = "0" * 64
    with pytest.raises(InputError) as err:
        resolve(onnx_conf(server.url + "/tiny.onnx", wrong))
    msg = str(err.value)
    assert "sha256 mismatch" in msg and wrong in msg and "\n" not in msg
    assert cached_files(tmp_path) == []


def test_truncated_download_is_kept_as_part_only_then_resumed(server, tmp_path):
    data, _ = tiny_qonnx()
    server.files["/tiny.onnx"] = data
    server.cut_after = [100]
    conf = onnx_conf(server.url + "/tiny.onnx", sha(data))
    with pytest.raises(InputError, match="100 bytes kept, the next run resumes"):
        resolve(conf)
    assert cached_files(tmp_path) == ["tiny.onnx.part"]  # no model file that does not verify
    got = resolve(conf)
    assert server.requests[-1] == ("/tiny.onnx", "bytes=100-") and got.path.is_file()


def test_server_gone_mid_file_then_back_resumes(server, tmp_path):
    data, _ = tiny_qonnx()
    server.files["/tiny.onnx"] = data
    server.cut_after = [len(data) // 2]
    conf = onnx_conf(server.url + "/tiny.onnx", sha(data))
    port = server.port
    # cut mid-file and the server gone: the retry finds nothing listening
    original = server.httpd.RequestHandlerClass.do_GET

    def then_stop(handler):
        original(handler)
        threading.Thread(target=server.stop, daemon=True).start()

    server.httpd.RequestHandlerClass.do_GET = then_stop
    with pytest.raises(InputError) as err:
        resolve(conf, retries=2)
    msg = str(err.value)
    assert conf["source"]["url"] in msg and sha(data) in msg and "by hand" in msg and "\n" not in msg
    assert cached_files(tmp_path) == ["tiny.onnx.part"]
    back = Server(port)  # the server is back on the same address
    back.files["/tiny.onnx"] = data
    try:
        got = resolve(conf)
        assert back.requests == [("/tiny.onnx", f"bytes={len(data) // 2}-")]
        assert got.path.name == "tiny.plain.onnx"
    finally:
        back.stop()


def test_a_file_that_is_not_onnx_is_an_error_and_removed(server, tmp_path):
    page = b"<!doctype html><html>rate limited</html>"
    server.files["/tiny.onnx"] = page
    with pytest.raises(InputError, match="not an ONNX model"):
        resolve(onnx_conf(server.url + "/tiny.onnx", sha(page)))
    assert cached_files(tmp_path) == []


def test_offline_error_names_url_sha256_and_where_to_put_the_file(server, tmp_path):
    data, _ = tiny_qonnx()
    conf = onnx_conf(server.url + "/tiny.onnx", sha(data))
    with pytest.raises(InputError) as err:
        resolve(conf, offline=True)
    where = model_source.files(model_source.load_source(conf["source"]))[0]
    msg = str(err.value)
    assert conf["source"]["url"] in msg and sha(data) in msg and str(where) in msg and "\n" not in msg
    assert server.requests == []
    where.parent.mkdir(parents=True)
    where.write_bytes(data)  # put there by hand: no network needed
    assert resolve(conf, offline=True).path.is_file() and server.requests == []


def test_a_local_path_wins_and_needs_no_network(server, tmp_path):
    data, _ = tiny_qonnx()
    import onnx

    local = tmp_path / "plain.onnx"
    onnx.save(qonnx.convert(onnx.load_from_string(data)), str(local))
    got = resolve({"path": str(local), "sha256": None, "source": onnx_conf(server.url + "/x.onnx", "1" * 64)["source"]})
    assert got.path == local and server.requests == []
    with pytest.raises(InputError, match="SHA-256 mismatch"):
        resolve({"path": str(local), "sha256": "2" * 64})
    with pytest.raises(ConfigError, match="no model"):
        resolve({"path": None, "source": None})


def test_only_variants_that_use_the_masks_need_the_network():
    conf = {"backend": "onnx", "onnx": {"path": None}}
    plain = {"baseline": {"keypoints": "all"}, "temporal": {"keypoints": "all"}}
    assert network_needed(conf, plain)[0] is False
    assert network_needed(conf, {**plain, "semantic": {"keypoints": "static"}})[0] is True
    assert network_needed({**conf, "network": "always"}, plain)[0] is True
    assert network_needed({"backend": "labels"}, {"semantic": {"keypoints": "static"}})[0] is False


# --------------------------------------------------------------------------- the publisher's P-ENet
needs_upstream = pytest.mark.skipif(not (UPSTREAM.is_file() and PLAIN.is_file()),
                                    reason="../shared/models P-ENet files absent")


@needs_upstream
def test_the_publishers_penet_converts_to_the_reference_plain_model(server, tmp_path):
    import onnx
    import yaml
    from onnx import numpy_helper

    preset = yaml.safe_load((REPO / "conf" / "segment" / "penet.yaml").read_text())
    source = preset["onnx"]["source"]
    assert source["url"].endswith("/5a1b61632dae281f8297115181b4ab997e47039e/hardware/models/p-enet_cityscapes.onnx")
    assert source["sha256"] == sha(UPSTREAM.read_bytes()) and source["format"] == "qonnx"
    server.files["/p-enet_cityscapes.onnx"] = UPSTREAM.read_bytes()
    got = resolve({**preset["onnx"], "source": {**source, "url": server.url + "/p-enet_cityscapes.onnx"}})
    ours, ref = onnx.load(str(got.path)), onnx.load(str(PLAIN))
    assert [(n.op_type, list(n.input), list(n.output)) for n in ours.graph.node] == \
           [(n.op_type, list(n.input), list(n.output)) for n in ref.graph.node]
    a = {t.name: numpy_helper.to_array(t) for t in ours.graph.initializer}
    b = {t.name: numpy_helper.to_array(t) for t in ref.graph.initializer}
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    x = np.random.default_rng(0).normal(0, 1, (1, 3, 96, 320)).astype(np.float32)
    np.testing.assert_array_equal(run_onnx(ours, x), run_onnx(ref, x))


@pytest.mark.slow
@pytest.mark.skipif(not (UPSTREAM.is_file() and PLAIN.is_file() and KITTI07.is_dir()),
                    reason="../shared P-ENet files or KITTI 07 frames absent")
def test_penet_preset_labels_equal_the_reference_on_kitti07(server, tmp_path):
    """The preset as configured (strip, sink-upsampling, static int8) on 10 KITTI 07 frames."""
    import yaml

    from drivesfm.io import read_image
    from drivesfm.segmentation import FrameSegmenter

    preset = yaml.safe_load((REPO / "conf" / "segment" / "penet.yaml").read_text())
    server.files["/p.onnx"] = UPSTREAM.read_bytes()
    fetched = {**preset, "onnx": {**preset["onnx"], "source": {**preset["onnx"]["source"],
                                                               "url": server.url + "/p.onnx"}}}
    reference = {**preset, "onnx": {**preset["onnx"], "path": str(PLAIN), "source": None}}
    frames = sorted(KITTI07.glob("*.png"))[:160:16]
    images = [read_image(p, grayscale=False) for p in frames]
    calibration = images[:8]
    seg_a = FrameSegmenter(fetched, None, calibration=calibration)
    seg_b = FrameSegmenter(reference, None, calibration=calibration)
    same = [np.mean(seg_a.segment_image(im)[0] == seg_b.segment_image(im)[0]) for im in images]
    print(f"\nlabels equal on {np.mean(same):.4%} of the pixels of {len(same)} KITTI 07 frames")
    assert len(same) == 10 and np.mean(same) >= 0.999, same
