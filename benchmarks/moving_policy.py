"""How well policy ``moving`` tells moving objects from parked ones, against ground truth.

Usage (from the repository root, after ``dvc repro`` of a synthetic run):

    .venv/bin/python benchmarks/moving_policy.py [--run DIR] [--set KEY=VALUE ...]

Scores the keypoint states of ``features/moving/states.h5`` (stage ``moving_keypoints``)
against the synthetic generator's ``data/sequence/motion/`` images (0 not a
dynamic-class object, 1 parked or standing, 2 moving) at each keypoint's pixel of
``features/all``. ``--set`` (keys of ``segment.moving``, OmegaConf dot-list syntax) classifies the
keypoints anew with those settings on the run's masks and labels instead of reading the
stage's states, and prints the time it took. Prints the machine, the table of ground
truth against state, the share of the keypoints on moving objects that were dropped
(moving or unsure; issue target >= 90 %) and of those on parked objects that were kept
(target >= 80 %).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from machine import print_machine  # noqa: E402

GROUND_TRUTH = ("not dynamic-class", "parked/standing", "moving")


def keypoint_truth(motion: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
    """Ground-truth motion value at each keypoint (COLMAP coordinates: pixel centres at +0.5)."""
    h, w = motion.shape
    rows = np.clip(np.floor(keypoints[:, 1]).astype(int), 0, h - 1)
    cols = np.clip(np.floor(keypoints[:, 0]).astype(int), 0, w - 1)
    return motion[rows, cols]


def confusion(names, feats, states, motion_of) -> np.ndarray:
    """(3 ground-truth values) x (4 states) keypoint counts over all frames."""
    from drivesfm.segmentation import moving

    table = np.zeros((len(GROUND_TRUTH), len(moving.STATE_NAMES)), int)
    for name in names:
        truth = keypoint_truth(motion_of(name), feats[name]["keypoints"])
        np.add.at(table, (truth.astype(int), states[name].astype(int)), 1)
    return table


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", type=Path, default=REPO, help="run directory (a dvc repro of a synthetic config)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="classify anew with this segment.moving setting (repeatable)")
    args = ap.parse_args(argv)
    os.chdir(args.run)
    from omegaconf import OmegaConf

    from drivesfm import artifacts
    from drivesfm.io import read_label_image
    from drivesfm.segmentation import moving
    from drivesfm.sequence import Sequence

    print_machine()
    sequence = Sequence.load(artifacts.SEQUENCE, with_poses=False)
    if not sequence.has_motion:
        raise SystemExit(f"error: {sequence.motion_dir}: no motion ground truth (synthetic runs only)")
    names = sequence.names
    feats = artifacts.read_features(artifacts.keypoints_dir("all") / artifacts.FEATURES, names)
    params = OmegaConf.load("params.yaml")
    if args.set:
        conf = OmegaConf.merge(params.segment.moving, OmegaConf.from_dotlist(args.set))
        t = time.perf_counter()
        classifier = moving.MotionClassifier(conf, sequence.camera, params.matching, seed=int(params.seed))
        states = classifier.classify(names, feats, lambda n: (
            artifacts.read_mask(artifacts.MASKS / n), read_label_image(artifacts.LABELS / n)))
        print(f"classified {len(names)} frames in {time.perf_counter() - t:.1f} s with {args.set}")
    else:
        path = artifacts.keypoints_dir("moving") / artifacts.KEYPOINT_STATES
        states = artifacts.read_keypoint_states(path, names)
        print(f"states of {path} (segment.moving of params.yaml)")
    table = confusion(names, feats, states, lambda n: read_label_image(sequence.motion_path(n)))
    header = [moving.STATE_NAMES[i] for i in sorted(moving.STATE_NAMES)]
    print(f"\n| ground truth \\ state | {' | '.join(header)} |")
    print("|---" * (len(header) + 1) + "|")
    for label, row in zip(GROUND_TRUTH, table):
        print(f"| {label} | {' | '.join(str(v) for v in row)} |")
    moving_row, parked_row = table[2, moving.KEPT:], table[1, moving.KEPT:]
    dropped = 100.0 * moving_row[1:].sum() / max(moving_row.sum(), 1)
    kept = 100.0 * parked_row[0] / max(parked_row.sum(), 1)
    print(f"\nmoving objects: {dropped:.1f} % of {moving_row.sum()} dynamic-class keypoints dropped "
          f"(target >= 90 %); parked/standing: {kept:.1f} % of {parked_row.sum()} kept (target >= 80 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
