"""Stage ``match@<variant>``: match exactly the listed pairs, verify two-view geometry.

Reads the variant's keypoint set (``features/<keypoints>``) and pair list;
writes ``matches/<variant>/matches.h5``. Params: ``matching``, ``seed``.
"""
from pathlib import Path

import numpy as np

from drivesfm import features, matching, pairs
from drivesfm.io import atomic_path, read_json, write_json
from drivesfm.sequence import Sequence
from drivesfm.stage import progress, run, stage_times, timed, variant_arg


def main(params, args):
    name, variant = variant_arg(params, args)
    sequence = Sequence.load("data/sequence")
    feat_dir = Path("features") / variant.keypoints
    pair_dir = Path("pairs") / name
    upstream = [read_json(feat_dir / "summary.json"), read_json(pair_dir / "summary.json")]
    pair_list = pairs.read_pairs(pair_dir / "pairs.txt")
    with atomic_path(Path("matches") / name, is_dir=True) as tmp:
        with timed() as t:
            feats = features.read_features(feat_dir / "features.h5", sequence.names)
            matcher = matching.PairMatcher(params.matching, sequence.camera, seed=params.seed)
            results = {(a, b): matcher.match(a, feats[a], b, feats[b])
                       for a, b in progress(pair_list, desc=f"match {name}", unit="pair")}
            matching.write_matches(tmp / "matches.h5", results, {"features": str(feat_dir)})
        verified = [len(r["matches"]) for r in results.values()]
        write_json(tmp / "summary.json", {
            "num_pairs": len(pair_list),
            "num_verified_pairs": int(np.sum(np.array(verified) > 0)),
            "num_inlier_matches_mean": float(np.mean(verified)) if verified else 0.0,
            "features": str(feat_dir),
            "wall_time_s": t["wall_time_s"],
            "stage_times": stage_times(*upstream, match=t["wall_time_s"]),
        })


if __name__ == "__main__":
    run(main)
