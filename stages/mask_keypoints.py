"""Stage ``mask_keypoints``: drop keypoints on dynamic objects -> ``features/static``.

Reuses the shared extraction (``features/all``) and the ``segment`` masks; only
the masked variants depend on it. Records the number dropped per frame.
"""
import numpy as np

from drivesfm import artifacts, executor, features
from drivesfm.io import ImageFile, atomic_path
from drivesfm.sequence import read_frame_list
from drivesfm.stage import run


def main(params, args):
    names = read_frame_list(artifacts.FRAME_LIST)
    source = artifacts.keypoints_dir("all")
    with atomic_path(artifacts.keypoints_dir("static"), is_dir=True) as tmp, \
            executor.start(params.executor) as ex:
        feats = artifacts.read_features(source / artifacts.FEATURES, names)
        frames = executor.lazy(lambda name: (feats[name], ImageFile.read(artifacts.MASKS / name)), names)
        dropped, kept = {}, {}
        for name, (static, n) in zip(names, ex.imap(features.drop_masked_frames, frames)):
            kept[name], dropped[name] = static, n
        artifacts.write_features(tmp / artifacts.FEATURES, kept, {"masked_by": str(artifacts.MASKS)})
        totals = np.array([len(f["keypoints"]) for f in feats.values()])
        drops = np.array(list(dropped.values()))
        artifacts.write_summary(tmp, {
            "dropped_per_frame": dropped,
            "dropped_mean": float(drops.mean()),
            "dropped_fraction": float(drops.sum() / max(totals.sum(), 1)),
        })


if __name__ == "__main__":
    run(main, "mask_keypoints")
