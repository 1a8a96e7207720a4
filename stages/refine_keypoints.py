"""Stage ``refine_keypoints@<variant>``: featuremetric keypoint adjustment before mapping.

Moves the variant's keypoints so that their dense features agree along the
verified matches; writes ``features/refined/<variant>/features.h5`` (same
format, refined ``keypoints``). With refinement off the keypoints pass through
unchanged. Params: ``refine``.
"""
from pathlib import Path

from drivesfm import features, matching, refinement
from drivesfm.io import atomic_path, read_image, read_json, write_json
from drivesfm.sequence import Sequence
from drivesfm.stage import run, stage_times, timed, variant_arg


def main(params, args):
    name, variant = variant_arg(params, args)
    sequence = Sequence.load("data/sequence")
    feat_dir, match_dir = Path("features") / variant.keypoints, Path("matches") / name
    upstream = [read_json(match_dir / "summary.json")]
    with atomic_path(Path("features/refined") / name, is_dir=True) as tmp:
        with timed() as t:
            feats = features.read_features(feat_dir / "features.h5", sequence.names)
            verified = {p: r for p, r in matching.read_matches(match_dir / "matches.h5").items()
                        if len(r["matches"])}
            keypoints, stats = refinement.refine_keypoints(
                lambda n: read_image(sequence.image_path(n)),
                {n: f["keypoints"] for n, f in feats.items()},
                {p: r["matches"] for p, r in verified.items()},
                {p: r["scores"] for p, r in verified.items()},
                params.refine)
            for n, f in feats.items():
                f["keypoints"] = keypoints[n]
            features.write_features(tmp / "features.h5", feats,
                                    {"refined_from": str(feat_dir), "coordinates": "colmap"})
        write_json(tmp / "summary.json", {
            **stats, "wall_time_s": t["wall_time_s"],
            "stage_times": stage_times(*upstream, refine_keypoints=t["wall_time_s"]),
        })


if __name__ == "__main__":
    run(main)
