"""Quality and speed of the dynamic masks of segmentation settings (backend, size, threshold, ...).

Usage (from the repository root):

    .venv/bin/python benchmarks/mask_quality.py [--settings penet,penet_608,...] [--list]
        [--synthetic-frames 8] [--timing-frames 10] [--details]

For every setting (a ``conf/segment`` preset plus overrides, see ``SETTINGS``) it prints:

- real frames, hand-checked boxes (``benchmarks/mask_boxes.json``, frames in
  ``../shared/data``, SHA-256 checked): the masked share of the pixels in "certainly
  static" boxes (sky, tree crowns, hedges, facades, road; a false positive), separately
  for the grayscale KITTI odometry frames and the colour KITTI-360 frames, and the
  masked share of the vehicle / person boxes (coverage), with the parked car of KITTI 06
  frame 000025 on its own;
- synthetic frames (the embedded generator, ground-truth labels): the exact masked share
  of the pixels labelled sky, vegetation, building or road, and of those labelled with a
  dynamic class;
- the IoU of the dynamic mask with that of P-ENet's float graph at full resolution
  (argmax; setting ``penet``), over the real frames;
- seconds per 1226x370 KITTI frame (wall and process CPU time; the machine's load average
  beside them): network, probability head, resizing and the temporal filter, not
  reading the file.

Masks are scored before dilation (the dilation adds the same few pixels to every setting).
Settings with a temporal filter see the frames' neighbours (KITTI odometry, synthetic);
the KITTI-360 frames are single frames, so their masks are not filtered. ``input`` gray
converts the colour KITTI-360 frames to grayscale first (as KITTI odometry's are).
"""
from __future__ import annotations

import argparse
import copy
import hashlib
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from machine import print_machine  # noqa: E402

from drivesfm.io import read_image  # noqa: E402
from drivesfm.segmentation import FrameSegmenter  # noqa: E402
from drivesfm.cityscapes import TRAIN_ID, train_ids_of  # noqa: E402
from drivesfm.segmentation.temporal import TemporalFilter  # noqa: E402

DATA = REPO / ".." / "shared" / "data"
BOXES = REPO / "benchmarks" / "mask_boxes.json"
TIMING = "kitti_odometry/sequences/07/image_0"
REFERENCE_CAR = ("kitti_odometry/sequences/06/image_0/000025.png", [815, 190, 1120, 340])
STATIC_CLASSES = ("sky", "vegetation", "building", "road")

# name -> (preset in conf/segment, overrides as dotted keys, input: color | gray)
_P = "penet"
S75, S50 = {"onnx.input_scale": 0.75}, {"onnx.input_scale": 0.5}
INT8 = {"onnx.fake_quant": "strip", "onnx.quantize": "static"}  # the penet preset's
FLOAT = {"onnx.fake_quant": "keep", "onnx.quantize": None}
T1 = {"temporal.window": 1, "temporal.min_support": 2}
# the preset before the exact speed options (same masks, slower): every upsampling in the graph,
# onnxruntime's spinning threads
BEFORE = {"onnx.sink_upsampling": False, "onnx.allow_spinning": True}
CT = {"onnx.conv_transpose_as_conv": True}
SETTINGS: dict[str, tuple[str, dict, str]] = {
    "espnet": ("espnetv2", {}, "color"),
    "espnet_t0.7": ("espnetv2", {"threshold": 0.7}, "color"),
    "espnet_temporal": ("espnetv2", T1, "color"),
    "penet_1520": (_P, {**FLOAT, "onnx.input_size": [1520, 440]}, "color"),  # issue 11's trial
    "penet": (_P, {**FLOAT, "onnx.input_scale": 1.0}, "color"),  # full resolution: 1224x368 for KITTI
    "penet_gray": (_P, {**FLOAT, "onnx.input_scale": 1.0}, "gray"),
    "penet_s0.75": (_P, {**FLOAT, **S75}, "color"),  # 920x280 for KITTI
    "penet_s0.5": (_P, {**FLOAT, **S50}, "color"),  # 616x184
    "penet_s0.375": (_P, {**FLOAT, "onnx.input_scale": 0.375}, "color"),  # 456x136
    "penet_s0.75_t0.5": (_P, {**FLOAT, **S75, "threshold": 0.5}, "color"),
    "penet_s0.75_t0.7": (_P, {**FLOAT, **S75, "threshold": 0.7}, "color"),
    "penet_s0.5_t0.3": (_P, {**FLOAT, **S50, "threshold": 0.3}, "color"),
    "penet_s0.5_t0.5": (_P, {**FLOAT, **S50, "threshold": 0.5}, "color"),
    "penet_s0.5_t0.7": (_P, {**FLOAT, **S50, "threshold": 0.7}, "color"),
    "penet_s0.75_temporal": (_P, {**FLOAT, **S75, **T1}, "color"),
    "penet_s0.75_temporal_pixel": (_P, {**FLOAT, **S75, "temporal.window": 1, "temporal.min_support": 1,
                                        "temporal.mode": "pixel"}, "color"),
    "penet_s0.75_strip": (_P, {**FLOAT, **S75, "onnx.fake_quant": "strip"}, "color"),
    "penet_s0.75_dyn8": (_P, {**FLOAT, **S75, "onnx.quantize": "dynamic"}, "color"),
    "penet_int8_before": (_P, {"onnx.input_scale": 1.0, **INT8, **BEFORE}, "color"),  # the preset until now
    "penet_int8": (_P, {"onnx.input_scale": 1.0, **INT8}, "color"),  # the preset
    "penet_int8_ct": (_P, {"onnx.input_scale": 1.0, **INT8, **CT}, "color"),
    "penet_int8_1thread": (_P, {"onnx.input_scale": 1.0, **INT8, "onnx.num_threads": 1}, "color"),
    "penet_int8_c1.0": (_P, {"onnx.input_scale": 1.0, **INT8, "onnx.calibration_scale": 1.0}, "color"),
    "penet_int8_t0.4": (_P, {"onnx.input_scale": 1.0, **INT8, "threshold": 0.4}, "color"),
    "penet_int8_t0.5": (_P, {"onnx.input_scale": 1.0, **INT8, "threshold": 0.5}, "color"),
    "penet_int8_temporal": (_P, {"onnx.input_scale": 1.0, **INT8, **T1}, "color"),
    "penet_s0.75_int8": (_P, {**S75, **INT8}, "color"),
    "penet_s0.6_int8": (_P, {"onnx.input_scale": 0.6, **INT8}, "color"),  # 736x224 for KITTI
    "penet_s0.5_int8": (_P, {**S50, **INT8}, "color"),
    "penet_s0.75_int8_ct": (_P, {**S75, **INT8, **CT}, "color"),
    "penet_s0.75_int8_t0.5": (_P, {**S75, **INT8, "threshold": 0.5}, "color"),
    "penet_s0.75_int8_temporal": (_P, {**S75, **INT8, **T1}, "color"),
    "penet_s0.75_int8_gray": (_P, {**S75, **INT8}, "gray"),
    "penet_s0.75_int8_basic": (_P, {**S75, **INT8, "onnx.graph_optimization": "basic"}, "color"),
    "penet_s0.75_int8_1thread": (_P, {**S75, **INT8, "onnx.num_threads": 1}, "color"),
}
REFERENCE = "penet"


#: The local ONNX files the settings run (beside the checkout, like the benchmark's frames): the presets
#: name a publisher's source (P-ENet, fetched and converted on first use) or no file at all (ESPNetv2).
MODELS = REPO / ".." / "shared" / "models"
LOCAL_MODEL = {"penet": MODELS / "penet_cityscapes_plain_dynHW.onnx",
               "espnetv2": MODELS / "espnetv2_s2.0_city1024x512w_1216x352.onnx"}


def setting_conf(name: str) -> tuple[dict, str]:
    from omegaconf import OmegaConf

    preset, overrides, mode = SETTINGS[name]
    conf = OmegaConf.to_container(OmegaConf.load(REPO / "conf" / "segment" / f"{preset}.yaml"))
    if conf["onnx"]["path"] is None:
        model = LOCAL_MODEL[preset]
        if not model.is_file():
            raise SystemExit(f"error: {model}: model of setting {name} not found")
        conf["onnx"].update(path=str(model.resolve()), sha256=None, source=None)
    conf["dilation"] = 0
    for key, value in overrides.items():
        node = conf
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = copy.deepcopy(value)
    return conf, mode


def load_boxes() -> list[dict]:
    doc = json.loads(BOXES.read_text())
    for frame in doc["frames"]:
        path = DATA / frame["frame"]
        if not path.is_file():
            raise SystemExit(f"error: {path}: frame of {BOXES.name} not found")
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        if digest != frame["sha256"]:
            raise SystemExit(f"error: {path}: SHA-256 {digest} differs from {BOXES.name} "
                             f"({frame['sha256']}): the boxes no longer fit this file")
    return doc["frames"]


def neighbour_paths(rel: str, window: int) -> list[Path]:
    """Frames within ``window`` of a KITTI odometry frame that exist in the extract."""
    path = DATA / rel
    if "kitti_odometry" not in rel or window < 1:
        return []
    idx = int(path.stem)
    out = [path.with_name(f"{j:06d}.png") for j in range(idx - window, idx + window + 1) if j != idx]
    return [p for p in out if p.is_file()]


def as_input(image: np.ndarray, mode: str) -> np.ndarray:
    if mode == "gray" and image.ndim == 3:
        import cv2

        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return image


def gray_of(image: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image


class Masker:
    """One setting: FrameSegmenter + temporal filter on images (not a materialised sequence)."""

    def __init__(self, name: str, calibration: list[np.ndarray]):
        conf, self.mode = setting_conf(name)
        os.chdir(REPO)  # model paths in conf/ are relative to the repository root
        self.seg = FrameSegmenter(conf, None, calibration=[as_input(c, self.mode) for c in calibration])
        self.temporal = TemporalFilter(self.seg.conf.temporal)

    def mask(self, image: np.ndarray, neighbours: list[np.ndarray]) -> np.ndarray:
        image = as_input(image, self.mode)
        _, mask = self.seg.segment_image(image)
        if self.temporal.enabled and neighbours:
            pairs = []
            for n in neighbours:
                n = as_input(n, self.mode)
                pairs.append((gray_of(n), self.seg.segment_image(n)[1]))
            mask = self.temporal.filter(gray_of(image), mask, pairs)
        return mask


def synthetic_frames(n: int, window: int):
    """(image, labels, neighbour images) of ``n`` frames spread over the default route."""
    from drivesfm.config import merge
    from drivesfm.datasets import synthetic

    scene = synthetic.Scene(merge(synthetic.default_conf, {}, where="dataset"))
    idx = np.linspace(window, len(scene) - 1 - window, n).round().astype(int)
    cache: dict[int, tuple] = {}

    def render(i):
        if i not in cache:
            img, lab, _ = scene.render(int(i))
            cache[i] = (img, lab)
        return cache[i]

    out = []
    for i in idx:
        img, lab = render(i)
        out.append((img, lab, [render(j)[0] for j in range(i - window, i + window + 1) if j != i]))
    return out


def share(mask: np.ndarray, box) -> tuple[int, int]:
    x0, y0, x1, y1 = box
    sub = mask[y0:y1, x0:x1]
    return int(sub.sum()), int(sub.size)


def evaluate(name, frames, images, synth, timing_images, reference_masks, details):
    masker_t = time.perf_counter()
    # static quantisation is calibrated on 8 frames of KITTI 07, as the segment stage does on
    # the sequence it segments
    calibration = [read_image(p, grayscale=False) for p in
                   sorted((DATA / TIMING).glob("*.png"))[5::20]]
    masker = Masker(name, calibration)
    init_s = time.perf_counter() - masker_t
    window = int(masker.seg.conf.temporal.window)
    tally = {k: [0, 0] for k in ("static_kitti", "static_k360", "vehicle", "person", "car25")}
    per_frame_masks = {}
    rows = []
    for f in frames:
        rel = f["frame"]
        nb = [read_image(p, grayscale=False) for p in neighbour_paths(rel, window)]
        mask = masker.mask(images[rel], nb)
        per_frame_masks[rel] = mask
        for b in f["boxes"]:
            hit, size = share(mask, b["box"])
            key = ("static_k360" if "kitti360" in rel else "static_kitti") if b["class"] == "static" \
                else b["class"]
            tally[key][0] += hit
            tally[key][1] += size
            if rel == REFERENCE_CAR[0] and b["box"] == REFERENCE_CAR[1]:
                tally["car25"] = [hit, size]
            rows.append((rel, b["class"], b["note"], hit / size))
    dyn_ids = train_ids_of(masker.seg.conf.classes)
    static_ids = np.array([TRAIN_ID[c] for c in STATIC_CLASSES])
    syn = [0, 0, 0, 0]
    for img, lab, nb in synth:
        m = masker.mask(img, nb if window else [])
        st, dy = np.isin(lab, static_ids), np.isin(lab, dyn_ids)
        syn[0] += int((m & st).sum())
        syn[1] += int(st.sum())
        syn[2] += int((m & dy).sum())
        syn[3] += int(dy.sum())
    iou = None
    if reference_masks is not None:
        inter = sum(int((per_frame_masks[k] & reference_masks[k]).sum()) for k in reference_masks)
        union = sum(int((per_frame_masks[k] | reference_masks[k]).sum()) for k in reference_masks)
        iou = inter / max(union, 1)
    # timing: the per-frame work of the segment stage on consecutive KITTI frames (with the
    # temporal filter: one flow per neighbour, here the previous 2 * window frames)
    gray_prev = []
    masker.mask(timing_images[0], [])
    wall, cpu = [], []
    for k, img in enumerate(timing_images[1:], 1):
        t, c = time.perf_counter(), time.process_time()
        _, mask = masker.seg.segment_image(as_input(img, masker.mode))
        if masker.temporal.enabled:  # one new flow per neighbour and frame in the stream
            gray = gray_of(img)
            masker.temporal.filter(gray, mask, gray_prev[-2 * window:])
            gray_prev.append((gray, mask))
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    pct = {k: (100.0 * v[0] / v[1] if v[1] else float("nan")) for k, v in tally.items()}
    result = {
        "setting": name, "static_kitti": pct["static_kitti"], "static_k360": pct["static_k360"],
        "vehicle": pct["vehicle"], "person": pct["person"], "car25": pct["car25"],
        "syn_static": 100.0 * syn[0] / max(syn[1], 1), "syn_dynamic": 100.0 * syn[2] / max(syn[3], 1),
        "iou_full": iou, "wall_s": float(np.median(wall)), "cpu_s": float(np.median(cpu)),
        "load": os.getloadavg()[0], "init_s": init_s,
    }
    if details:
        for rel, cls, note, s in rows:
            print(f"    {name:>24} {rel:<70} {cls:<8} {100 * s:5.1f} %  {note}")
    return result, per_frame_masks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", default=",".join(SETTINGS),
                        help="comma-separated names (see --list)")
    parser.add_argument("--list", action="store_true", help="print the settings and exit")
    parser.add_argument("--synthetic-frames", type=int, default=8)
    parser.add_argument("--timing-frames", type=int, default=10)
    parser.add_argument("--details", action="store_true", help="print every box's masked share")
    args = parser.parse_args()
    if args.list:
        for name, (preset, over, mode) in SETTINGS.items():
            print(f"{name:>26}: conf/segment/{preset}.yaml {over} input {mode}")
        return
    names = [s for s in args.settings.split(",") if s]
    unknown = [s for s in names if s not in SETTINGS]
    if unknown:
        raise SystemExit(f"error: unknown setting(s) {unknown}; see --list")
    if not DATA.is_dir():
        raise SystemExit(f"error: {DATA.resolve()}: shared data not found")
    print_machine()
    frames = load_boxes()
    images = {f["frame"]: read_image(DATA / f["frame"], grayscale=False) for f in frames}
    n_boxes = sum(len(f["boxes"]) for f in frames)
    print(f"boxes: {n_boxes} on {len(frames)} frames ({BOXES.relative_to(REPO)}); "
          f"synthetic: {args.synthetic_frames} frames of the default route")
    windows = {int(setting_conf(n)[0].get("temporal", {}).get("window", 0)) for n in names}
    synth = synthetic_frames(args.synthetic_frames, max(windows))
    timing_paths = sorted((DATA / TIMING).glob("*.png"))[:args.timing_frames + 1]
    timing_images = [read_image(p, grayscale=False) for p in timing_paths]
    reference = None
    if REFERENCE in SETTINGS:
        _, reference = evaluate(REFERENCE, frames, images, [], timing_images[:2], None, False)
    header = ("| setting | static FP KITTI % | static FP K360 % | vehicle cov. % | person cov. % | "
              "K06 25 car % | syn. static FP % | syn. dynamic cov. % | IoU vs full res | "
              "s/frame wall | s/frame CPU | load |")
    print()
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for name in names:
        r, _ = evaluate(name, frames, images, synth, timing_images, reference, args.details)
        iou = "—" if r["iou_full"] is None else f"{r['iou_full']:.3f}"
        print(f"| {name} | {r['static_kitti']:.2f} | {r['static_k360']:.2f} | {r['vehicle']:.1f} | "
              f"{r['person']:.1f} | {r['car25']:.1f} | {r['syn_static']:.2f} | {r['syn_dynamic']:.1f} | "
              f"{iou} | {r['wall_s']:.3f} | {r['cpu_s']:.3f} | {r['load']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
