"""Render time per frame of the synthetic dataset (drivesfm.datasets.synthetic).

Usage (from the repository root):

    .venv/bin/python benchmarks/synthetic_speed.py [--frames 12] [--num-frames N]
        [--width W --height H] [--supersample S] [--seed S]

Builds the default scene (or one with the given overrides), renders ``--frames``
frames spread evenly over the sequence and prints the scene set-up time and
seconds per frame (render + PNG encoding). Target: under 1 s/frame at the default
resolution on 2 CPU cores.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from machine import print_machine  # noqa: E402

from drivesfm.config import merge  # noqa: E402
from drivesfm.datasets import synthetic  # noqa: E402

TARGET_S = 1.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=12, help="frames to time")
    parser.add_argument("--num-frames", type=int, default=None, help="sequence length (default: config)")
    parser.add_argument("--width", type=int, default=None)
    parser.add_argument("--height", type=int, default=None)
    parser.add_argument("--supersample", type=int, default=None)
    parser.add_argument("--seed", type=int, default=None)
    args = parser.parse_args()
    overrides = {k: v for k, v in (("num_frames", args.num_frames), ("width", args.width),
                                   ("height", args.height), ("supersample", args.supersample),
                                   ("seed", args.seed)) if v is not None}
    conf = merge(synthetic.default_conf, overrides, where="dataset")

    print_machine()
    if hasattr(os, "getloadavg"):
        print("load average (1, 5, 15 min): " + ", ".join(f"{v:.2f}" for v in os.getloadavg()))

    t = time.perf_counter()
    scene = synthetic.Scene(conf)
    setup = time.perf_counter() - t
    print(f"config: {conf.num_frames} frames, {conf.width}x{conf.height}, supersample {conf.supersample}, "
          f"seed {conf.seed}; scene set-up {setup:.2f} s ({len(scene.world.static)} static primitives, "
          f"{len(scene.world.movers)} moving agents)")
    frames = np.unique(np.linspace(0, len(scene) - 1, max(1, args.frames)).round().astype(int))
    scene.render(int(frames[0]))  # warm-up (imports, caches)
    times, dyn = [], []
    for i in frames:
        t0 = time.perf_counter()
        img, labels, _ = scene.render(int(i))
        cv2.imencode(".png", img)
        cv2.imencode(".png", labels)
        times.append(time.perf_counter() - t0)
        dyn.append(scene.dynamic_fraction(labels))
    mean, median = statistics.mean(times), statistics.median(times)
    print(f"per frame ({len(frames)} frames): mean {mean:.3f} s, median {median:.3f} s, "
          f"min {min(times):.3f} s, max {max(times):.3f} s")
    print(f"dynamic pixels per frame: {100 * statistics.mean(dyn):.1f} % on average")
    print(f"target < {TARGET_S} s/frame: {'OK' if median < TARGET_S else 'OVER'} (median)")


if __name__ == "__main__":
    main()
