"""Segmentation time per frame of the ONNX backend at KITTI size (1226x370).

Usage (from the repository root):

    .venv/bin/python benchmarks/segment_speed.py [--config conf/segment/penet.yaml]
        [--frames 10] [--threads 2] [--no-fuse-argmax] [--set onnx.input_scale=0.75 ...]

``--set KEY=VALUE`` overrides a key of the preset (YAML value), e.g. ``onnx.input_scale=0.75``,
``onnx.sink_upsampling=false``, ``onnx.allow_spinning=true``. Prints wall and process CPU time
per frame (on a shared machine the CPU time is the steadier figure) and the load average.

Uses the real KITTI frames in ../shared/data/kitti_odometry/sequences/06/image_0 when
present, else a random 1226x370 image. Target: at most 0.3 s/frame on 2 CPU threads.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from machine import print_machine  # noqa: E402

from drivesfm.io import read_image  # noqa: E402
from drivesfm.segmentation import dynamic_mask  # noqa: E402
from drivesfm.segmentation.onnx_model import OnnxSegmenter, resize_nearest  # noqa: E402

FRAMES = REPO / ".." / "shared" / "data" / "kitti_odometry" / "sequences" / "06" / "image_0"
TARGET_S = 0.3


def load_frames(n: int) -> tuple[list[np.ndarray], str]:
    files = sorted(FRAMES.glob("*.png")) if FRAMES.is_dir() else []
    if files:
        files = [files[i % len(files)] for i in range(n + 1)]
        return [read_image(f, grayscale=True) for f in files], f"KITTI 06 image_0 ({FRAMES.resolve()})"
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (370, 1226), dtype=np.uint8) for _ in range(n + 1)], "random 1226x370"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(REPO / "conf" / "segment" / "penet.yaml"))
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--no-fuse-argmax", action="store_true")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override preset keys, e.g. onnx.input_scale=0.75")
    args = parser.parse_args()

    from omegaconf import OmegaConf

    cfg = OmegaConf.load(Path(args.config).resolve())
    for item in args.set:
        key, _, value = item.partition("=")
        OmegaConf.update(cfg, key, yaml.safe_load(value), force_add=False)
    os.chdir(REPO)  # model paths in conf/ are relative to the repository root
    onnx_conf = OmegaConf.to_container(cfg.onnx, resolve=True)
    onnx_conf["num_threads"] = args.threads
    if args.no_fuse_argmax:
        onnx_conf["fuse_argmax"] = False

    print_machine()
    import onnxruntime

    frames, source = load_frames(args.frames)
    t = time.perf_counter()
    seg = OnnxSegmenter(onnx_conf, calibration=frames[:8])  # calibrates quantize: static
    print(f"onnxruntime {onnxruntime.__version__}, providers {seg.providers}, "
          f"threads {args.threads}, fuse_argmax {seg.conf.fuse_argmax}")
    print(f"model {seg.path} input {seg.input_name} {seg.model_input_hw}; "
          f"init {time.perf_counter() - t:.2f} s")
    print("settings: " + ", ".join(f"{k} {onnx_conf.get(k, seg.conf.get(k))}" for k in (
        "input_scale", "fake_quant", "quantize", "calibration_scale", "sink_upsampling", "conv_transpose_as_conv",
        "allow_spinning", "graph_optimization")) + (f"; rewrites {seg.rewrites}" if seg.rewrites else ""))

    print(f"frames: {source}, size {frames[0].shape[1]}x{frames[0].shape[0]}, "
          f"1 warm-up + {args.frames} timed")
    seg(frames[0])
    total, pre, net, post, cpu = [], [], [], [], []
    dyn = []
    for img in frames[1:]:
        c0 = time.process_time()
        t0 = time.perf_counter()
        x = seg.preprocess(img)
        t1 = time.perf_counter()
        raw = seg.predict(x)
        t2 = time.perf_counter()
        ids = seg.to_train_ids(raw)
        if ids.shape != img.shape[:2]:
            ids = resize_nearest(ids, *img.shape[:2])
        t3 = time.perf_counter()
        cpu.append(time.process_time() - c0)
        total.append(t3 - t0)
        pre.append(t1 - t0)
        net.append(t2 - t1)
        post.append(t3 - t2)
        dyn.append(dynamic_mask(ids, cfg.classes, 0).mean())
    mean, median = statistics.mean(total), statistics.median(total)
    print(f"per frame: mean {mean:.3f} s, median {median:.3f} s, min {min(total):.3f} s, "
          f"max {max(total):.3f} s")
    print(f"  CPU per frame: median {statistics.median(cpu):.3f} s; load average {os.getloadavg()[0]:.2f}")
    print(f"  preprocess {statistics.median(pre) * 1e3:.1f} ms, network {statistics.median(net) * 1e3:.1f} ms, "
          f"labels+resize {statistics.median(post) * 1e3:.1f} ms (medians)")
    print(f"  dynamic pixels per frame: {100 * statistics.mean(dyn):.1f} % on average")
    verdict = "OK" if median <= TARGET_S else "OVER"
    cpu_verdict = "OK" if statistics.median(cpu) <= TARGET_S else "OVER"
    print(f"target <= {TARGET_S} s/frame: {verdict} (median wall), {cpu_verdict} (median CPU time; wall "
          "times here include waiting for a core on a shared machine)")


if __name__ == "__main__":
    main()
