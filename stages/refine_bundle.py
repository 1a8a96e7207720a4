"""Stage ``refine_bundle@<variant>``: bundle adjustment after mapping.

Refines the 3D points and camera poses of ``models/mapped/<variant>``: first with the
reprojection error and a constant camera height above the road (``refine.height_prior``;
road points from the segment stage's ``data/masks/labels`` and the road stage's point
rule), then against a reference feature per track (featuremetric BA). Writes
``models/refined/<variant>`` (COLMAP binary model + ``summary.json`` with the reprojection
error before and after, and the height prior's statistics). With refinement off, or no
model, the input passes through.
Params: ``refine.enabled``, ``refine.dense_features``, ``refine.height_prior``, ``refine.BA``,
the road point rule ``road.classes``, ``road.erode``, ``road.road_fraction``, ``road.ransac``,
``road.max_tilt_deg``, ``road.seed`` (and ``executor``, undeclared: where the dense features
are computed changes no result).
"""
from drivesfm import artifacts, executor, refinement, timing
from drivesfm.io import atomic_path, read_label_image
from drivesfm.sequence import Sequence
from drivesfm.stage import run, variant_arg


def main(params, args):
    name, _ = variant_arg(params, args)
    sequence = Sequence.load(artifacts.SEQUENCE, with_poses=False)
    with atomic_path(artifacts.refined_dir(name), is_dir=True) as tmp, \
            executor.start(params.executor) as ex:
        stats = {"applied": False, "reason": "no reconstruction"}
        rec = artifacts.read_model(artifacts.mapped_dir(name))
        if rec is not None:
            stats = refinement.refine_reconstruction(
                rec, {n: sequence.image_path(n) for n in sequence.names}, params.refine, ex,
                labels=lambda n: read_label_image(artifacts.LABELS / n), road_conf=params.road)
            artifacts.write_model(tmp, rec)
        summary, times = timing.split(stats)
        artifacts.write_summary(tmp, summary)
    return times


if __name__ == "__main__":
    run(main, "refine_bundle")
