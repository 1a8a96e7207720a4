"""Stage ``moving_keypoints``: policy ``moving`` -> ``features/moving``.

Classifies every dynamic-class keypoint of ``features/all`` (on the ``segment`` masks)
as agreeing with the static scene in its temporal window (kept), moving (dropped) or
unsure (dropped), see :mod:`drivesfm.segmentation.moving`. Writes ``features.h5`` (the
static-class keypoints and the kept ones), ``states.h5`` (per image, one int8 state per
keypoint of ``features/all``: 0 static class, 1 kept, 2 moving, 3 unsure) and
``summary.json`` (counts per frame). When no variant has ``keypoints: moving`` nothing is
classified: the folder holds only a ``summary.json`` that says so (no stage reads it then).
Params: ``segment.moving``, ``matching``, ``seed``, ``keypoint_sets`` (computed from the
variants when conf/ is composed: whether one uses the policy; the variants themselves, which
hold ``temporal.k``, are read only to check that it is current).
"""
import logging

from drivesfm import artifacts, features, variants
from drivesfm.config import ConfigError, to_dict
from drivesfm.io import atomic_path, read_label_image
from drivesfm.segmentation import moving
from drivesfm.sequence import Sequence
from drivesfm.stage import run

log = logging.getLogger("drivesfm")


def main(params, args):
    sets = list(params.keypoint_sets)
    if sets != variants.keypoint_sets(params.variants):
        raise ConfigError(f"params.yaml: keypoint_sets {sets} are not the variants' "
                          f"{variants.keypoint_sets(params.variants)}: recompose it with `make params`")
    if "moving" not in sets:
        log.info("moving_keypoints: no variant has keypoints: moving; nothing to classify")
        with atomic_path(artifacts.keypoints_dir("moving"), is_dir=True) as tmp:
            artifacts.write_summary(tmp, {"policy": "moving", "classified": False,
                                          "reason": "no variant has keypoints: moving"})
        return None
    sequence = Sequence.load(artifacts.SEQUENCE, with_poses=False)
    names = sequence.names
    with atomic_path(artifacts.keypoints_dir("moving"), is_dir=True) as tmp:
        feats = artifacts.read_features(artifacts.keypoints_dir("all") / artifacts.FEATURES, names)
        classifier = moving.MotionClassifier(params.segment.moving, sequence.camera,
                                             params.matching, seed=params.seed)
        states = classifier.classify(names, feats, lambda n: (
            artifacts.read_mask(artifacts.MASKS / n), read_label_image(artifacts.LABELS / n)))
        kept = {n: features.select(feats[n], states[n] <= moving.KEPT) for n in names}
        artifacts.write_features(tmp / artifacts.FEATURES, kept,
                                 {"masked_by": str(artifacts.MASKS), "policy": "moving"})
        artifacts.write_keypoint_states(tmp / artifacts.KEYPOINT_STATES, states,
                                         [moving.STATE_NAMES[i] for i in sorted(moving.STATE_NAMES)])
        per_frame = {n: moving.counts(states[n]) for n in names}
        totals = {k: int(sum(c[k] for c in per_frame.values())) for k in next(iter(per_frame.values()))}
        artifacts.write_summary(tmp, {
            "policy": "moving", "config": to_dict(classifier.conf),
            "counts_per_frame": per_frame, "counts_total": totals,
            "dropped_fraction": float((totals["dropped_moving"] + totals["dropped_unsure"])
                                      / max(sum(totals.values()), 1)),
        })


if __name__ == "__main__":
    run(main, "moving_keypoints")
