"""Stage ``map@<variant>``: incremental mapping -> ``models/<variant>``.

Maps with the (refined) keypoints of ``features/refined/<variant>``. Writes the
largest model as a COLMAP binary model in ``models/mapped/<variant>/sparse``
(absent when mapping failed: that is a result, reported by ``evaluate``) and
``summary.json`` with the number of models and registered frames.
Params: ``mapper``, ``seed``.
"""
from pathlib import Path

from drivesfm import features, mapping, matching
from drivesfm.io import atomic_path, read_json, write_json
from drivesfm.sequence import Sequence
from drivesfm.stage import run, stage_times, timed, variant_arg


def main(params, args):
    name, _ = variant_arg(params, args)
    sequence = Sequence.load("data/sequence")
    feat_dir, match_dir = Path("features/refined") / name, Path("matches") / name
    upstream = [read_json(feat_dir / "summary.json")]
    with atomic_path(Path("models/mapped") / name, is_dir=True) as tmp:
        with timed() as t:
            feats = features.read_features(feat_dir / "features.h5", sequence.names)
            matches = matching.read_matches(match_dir / "matches.h5")
            rec, stats = mapping.reconstruct(sequence.images_dir, sequence.names, sequence.camera,
                                             feats, matches, params.mapper, seed=params.seed)
            if rec is not None:
                (tmp / "sparse").mkdir()
                rec.write_binary(str(tmp / "sparse"))
        write_json(tmp / "summary.json", {
            **stats, "wall_time_s": t["wall_time_s"],
            "stage_times": stage_times(*upstream, map=t["wall_time_s"]),
        })


if __name__ == "__main__":
    run(main)
