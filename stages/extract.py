"""Stage ``extract``: SIFT on every frame into ``features/all/features.h5``.

Shared by all variants. Params: ``features``.
"""
from pathlib import Path

import numpy as np

from drivesfm import features
from drivesfm.io import atomic_path, read_image, write_json
from drivesfm.sequence import Sequence
from drivesfm.stage import progress, run, stage_times, timed

OUT = Path("features/all")


def main(params, args):
    sequence = Sequence.load("data/sequence")
    with atomic_path(OUT, is_dir=True) as tmp:
        with timed() as t:
            extractor = features.SiftExtractor(params.features)
            feats = {name: extractor(read_image(sequence.image_path(name)))
                     for name in progress(sequence.names, desc="extract", unit="frame")}
            features.write_features(tmp / "features.h5", feats, features.extraction_attrs(extractor.conf))
        counts = [len(f["keypoints"]) for f in feats.values()]
        write_json(tmp / "summary.json", {
            "num_keypoints_mean": float(np.mean(counts)), "num_keypoints_min": int(np.min(counts)),
            "wall_time_s": t["wall_time_s"], "stage_times": stage_times(extract=t["wall_time_s"]),
        })


if __name__ == "__main__":
    run(main)
