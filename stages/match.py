"""Stage ``match@<variant>``: match the listed pairs, verify two-view geometry, widen weak links.

Reads the variant's keypoint set (``features/<keypoints>``) and pair list; matches
every listed pair, then (adaptive window, ``variants.<variant>.pairs.max_k``) adds
pairs for frames whose window is weak (:func:`drivesfm.pairs.widen_window`). Writes
``matches/<variant>/matches.h5`` (every pair matched) and ``summary.json`` with the
final pair count and the reach (window k) each frame got. A variant with
``pairs.revisits.enabled`` also searches verified revisits (:mod:`drivesfm.pairs.revisits`:
retrieval, verification by the same matcher, temporal consistency): the accepted pairs
join ``matches.h5``, every candidate (accepted, or rejected and why) is recorded in
``revisits.json`` and the counts in the summary's ``revisits``; other variants' outputs
are as without it.
Params: ``matching``, ``seed``, ``variants.<variant>.pairs`` (and ``executor``,
undeclared: where the listed pairs are matched changes no result).
"""
import time

import numpy as np

from drivesfm import artifacts, executor, matching, pairs
from drivesfm.pairs import revisits
from drivesfm.config import to_dict
from drivesfm.io import atomic_path
from drivesfm.sequence import Sequence
from drivesfm.stage import run, variant_arg


def main(params, args):
    name, variant = variant_arg(params, args)
    sequence = Sequence.load(artifacts.SEQUENCE, with_poses=False)
    feat_dir = artifacts.keypoints_dir(variant.keypoints)
    pair_list = artifacts.read_pairs(artifacts.pairs_dir(name) / artifacts.PAIRS)
    with atomic_path(artifacts.matches_dir(name), is_dir=True) as tmp, \
            executor.start(params.executor) as ex:
        feats = artifacts.read_features(feat_dir / artifacts.FEATURES, sequence.names)
        setup = executor.Setup(matching.worker_matcher, to_dict(params.matching),
                               sequence.camera.to_dict(), int(params.seed))
        results = dict(zip(pair_list, ex.imap(
            matching.match_pairs, [(a, feats[a], b, feats[b]) for a, b in pair_list], setup,
            desc=f"match {name}", unit="pair")))
        # widening visits the frames in order (each added pair counts for the next frames):
        # its few pairs are matched here, by a matcher of the same setup as the tasks
        matcher = executor.worker_state(setup, None)
        reach = pairs.widen_window(sequence.names, results,
                                   lambda a, b: matcher.match(a, feats[a], b, feats[b]), variant.pairs)
        found, steps = None, None
        if variant.pairs.revisits.enabled:
            start = time.perf_counter()
            def verify(candidates):
                return list(ex.imap(matching.match_pairs, [(a, feats[a], b, feats[b]) for a, b in candidates],
                                    setup, desc=f"revisits {name}", unit="pair"))
            accepted, found = revisits.find_revisits(
                sequence.names, [feats[n]["descriptors"] for n in sequence.names], verify,
                variant.pairs.revisits)
            results.update(accepted)
            artifacts.write_revisits(tmp / artifacts.REVISITS, found)
            steps = {"revisits_time_s": time.perf_counter() - start}
        artifacts.write_matches(tmp / artifacts.MATCHES, results, {"features": str(feat_dir)})
        verified = [len(r["matches"]) for r in results.values()]
        summary = {
            "num_pairs": len(results),
            "num_listed_pairs": len(pair_list),
            "num_verified_pairs": int(np.sum(np.array(verified) > 0)),
            "num_inlier_matches_mean": float(np.mean(verified)) if verified else 0.0,
            "features": str(feat_dir),
            "window_k": dict(zip(sequence.names, reach)) if variant.pairs.method == "window" else None,
            "num_widened_frames": int(np.sum(np.array(reach) > (variant.pairs.k or 0)))
            if variant.pairs.method == "window" else 0,
        }
        if found is not None:
            summary["revisits"] = {**revisits.counts(found),
                                   "pairs": [entry["pair"] for entry in found["accepted"]]}
        artifacts.write_summary(tmp, summary)
    return steps


if __name__ == "__main__":
    run(main, "match")
