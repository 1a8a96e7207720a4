"""Stage ``mask_keypoints``: drop keypoints on dynamic objects -> ``features/static``.

Reuses the shared extraction (``features/all``) and the ``segment`` masks; only
the masked variants depend on it. Records the number dropped per frame.
"""
from pathlib import Path

import numpy as np

from drivesfm import features
from drivesfm.io import atomic_path, read_image, read_json, write_json
from drivesfm.sequence import Sequence
from drivesfm.stage import run, stage_times, timed

OUT = Path("features/static")


def main(params, args):
    sequence = Sequence.load("data/sequence")
    upstream = [read_json("features/all/summary.json"), read_json("data/masks/summary.json")]
    with atomic_path(OUT, is_dir=True) as tmp:
        with timed() as t:
            feats = features.read_features("features/all/features.h5", sequence.names)
            dropped, kept = {}, {}
            for name in sequence.names:
                mask = read_image(Path("data/masks") / name) > 127
                kept[name], dropped[name] = features.drop_masked(feats[name], mask)
            features.write_features(tmp / "features.h5", kept, {"masked_by": "data/masks"})
        totals = np.array([len(f["keypoints"]) for f in feats.values()])
        drops = np.array(list(dropped.values()))
        write_json(tmp / "summary.json", {
            "dropped_per_frame": dropped,
            "dropped_mean": float(drops.mean()),
            "dropped_fraction": float(drops.sum() / max(totals.sum(), 1)),
            "wall_time_s": t["wall_time_s"],
            "stage_times": stage_times(*upstream, mask_keypoints=t["wall_time_s"]),
        })


if __name__ == "__main__":
    run(main)
