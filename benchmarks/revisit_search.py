"""The revisit search (drivesfm.pairs.revisits) on one sequence: candidates, verified, accepted, and where they are.

Usage (from the repository root):

    .venv/bin/python benchmarks/revisit_search.py --sequence data/sequence --features features/static/features.h5
    .venv/bin/python benchmarks/revisit_search.py --kitti ../shared/data/kitti_odometry --kitti-sequence 07 \\
        --first 0 --last 159           # materialised to a temporary folder, SIFT features/all extracted here

Runs what ``match@revisits`` runs beyond the window: the VLAD retrieval, the verification of
every candidate with the project's matcher (``matching``, ``seed`` of params.yaml) and the
consistency rule, with the ``revisits`` variant's settings from ``conf/`` (``--set key=value``
overrides a key of ``pairs.revisits``). Prints the machine, the counts, and each accepted pair
and each verified-but-inconsistent candidate with the ground-truth distance of the two camera
centres and the angle between their viewing directions (a true revisit is a few metres apart
and looks the same way), and the time.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from omegaconf import OmegaConf

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from machine import print_machine  # noqa: E402

from drivesfm import artifacts, datasets  # noqa: E402
from drivesfm.pairs import revisits  # noqa: E402
from drivesfm.config import compose_yaml  # noqa: E402
from drivesfm.features import SiftExtractor  # noqa: E402
from drivesfm.io import ImageFile  # noqa: E402
from drivesfm.matching import PairMatcher  # noqa: E402
from drivesfm.sequence import Sequence  # noqa: E402


def where(entry: dict, poses: dict) -> str:
    a, b = entry["pair"]
    if a not in poses or b not in poses:
        return "no ground truth"
    Ta, Tb = poses[a], poses[b]
    dist = float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3]))
    cos = float(np.clip(Ta[:3, 2] @ Tb[:3, 2], -1, 1))
    return f"{dist:6.1f} m apart, views {np.degrees(np.arccos(cos)):5.1f} deg apart"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sequence", type=Path, help="a materialised sequence (data/sequence layout)")
    ap.add_argument("--features", type=Path, help="its features.h5 (default: extract SIFT here)")
    ap.add_argument("--kitti", type=Path, help="KITTI odometry root (instead of --sequence)")
    ap.add_argument("--kitti-sequence", default="07")
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--last", type=int, default=159)
    ap.add_argument("--set", action="append", default=[], help="key=value of pairs.revisits")
    ap.add_argument("--record", type=Path, help="write the search's record (revisits.json) here")
    args = ap.parse_args()
    print_machine()
    params = yaml.safe_load(compose_yaml(config_dir=REPO / "conf"))
    conf = dict(params["variants"]["revisits"]["pairs"]["revisits"])
    for item in args.set:
        key, value = item.split("=", 1)
        conf[key] = yaml.safe_load(value)
    conf = revisits.load_conf(conf)
    with tempfile.TemporaryDirectory() as tmp:
        root = args.sequence
        if args.kitti is not None:
            root = Path(tmp) / "sequence"
            root.mkdir()
            datasets.materialize(OmegaConf.create({"name": "kitti_odometry", "root": str(args.kitti),
                                                   "sequence": args.kitti_sequence, "first": args.first,
                                                   "last": args.last}), root)
        seq = Sequence.load(root)
        t0 = time.perf_counter()
        if args.features is not None:
            feats = artifacts.read_features(args.features, seq.names)
            source = str(args.features)
        else:
            sift = SiftExtractor(params["features"])
            feats = {n: sift(ImageFile.read(seq.image_path(n)).decode()) for n in seq.names}
            source = "SIFT here (features/all, no masking)"
        t_features = time.perf_counter() - t0
    matcher = PairMatcher(params["matching"], seq.camera, seed=int(params["seed"]))

    def verify(candidates):
        return [matcher.match(a, feats[a], b, feats[b]) for a, b in candidates]

    t0 = time.perf_counter()
    _, record = revisits.find_revisits(seq.names, [feats[n]["descriptors"] for n in seq.names], verify, conf)
    t_search = time.perf_counter() - t0
    if args.record is not None:
        artifacts.write_revisits(args.record, record)
    print(f"\nframes: {len(seq.names)} ({seq.names[0]} .. {seq.names[-1]}); features: {source}, "
          f"{np.mean([len(f['keypoints']) for f in feats.values()]):.0f} per frame")
    print("settings:", dict(record["settings"]))
    print("counts:", revisits.counts(record))
    print(f"time: features {t_features:.1f} s, search {t_search:.1f} s")
    print("\naccepted:")
    for e in record["accepted"]:
        print(f"  {e['frames']} inliers {e['num_inliers']:4d} support {e['support']} {e['direction']:8s} "
              f"{where(e, seq.poses)}, halfway frame's inliers {e['midway_inliers']}")
    for reason in ("consistency", "midway"):
        print(f"verified, rejected for {reason}:")
        for e in (r for r in record["rejected"] if r["reason"] == reason):
            print(f"  {e['frames']} inliers {e['num_inliers']:4d} support {e['support']} {e['direction']:8s} "
                  f"{where(e, seq.poses)}" + (f", halfway frame's inliers {e['midway_inliers']}"
                                              if e["midway_inliers"] is not None else ""))
    inl = sorted((r["num_inliers"] for r in record["rejected"] if r["reason"] == "verification"), reverse=True)
    print(f"rejected for verification: {len(inl)}; their most inliers: {inl[:10]}")


if __name__ == "__main__":
    main()
