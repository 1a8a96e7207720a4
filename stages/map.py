"""Stage ``map@<variant>``: mapping (``mapper.strategy``: sequential, colmap or global) -> ``models/mapped/<variant>``.

Maps with the (refined) keypoints of ``features/refined/<variant>``. Writes the
largest model as a COLMAP binary model in ``models/mapped/<variant>/sparse``
(absent when mapping failed: that is a result, reported by ``evaluate``) and
``summary.json`` with the number of models and registered frames. COLMAP's
scratch database lives inside the temporary output, so nothing is left in /tmp.
Params: ``mapper``, ``seed`` (and ``executor``, undeclared: a local pool maps a long route's
chunks side by side, which changes no result; on Dask the chunks are mapped in this process,
as the workers may not see its scratch database).
"""
import shutil

from drivesfm import artifacts, executor, mapping
from drivesfm.io import atomic_path
from drivesfm.sequence import Sequence
from drivesfm.stage import run, variant_arg


def main(params, args):
    name, _ = variant_arg(params, args)
    sequence = Sequence.load(artifacts.SEQUENCE, with_poses=False)
    pool = {"backend": "local", "chunk_size": 1,   # one route chunk per task
            "workers": params.executor.workers if params.executor.backend == "local" else 1}
    with atomic_path(artifacts.mapped_dir(name), is_dir=True) as tmp, executor.start(pool) as ex:
        feats = artifacts.read_features(artifacts.refined_keypoints_dir(name) / artifacts.FEATURES,
                                        sequence.names)
        matches = artifacts.read_matches(artifacts.matches_dir(name) / artifacts.MATCHES)
        scratch = tmp / "colmap"
        rec, stats = mapping.reconstruct(sequence.images_dir, sequence.names, sequence.camera,
                                         feats, matches, params.mapper, seed=params.seed,
                                         work_dir=scratch, executor=ex)
        shutil.rmtree(scratch)
        if rec is not None:
            artifacts.write_model(tmp, rec)
        artifacts.write_summary(tmp, stats)


if __name__ == "__main__":
    run(main, "map")
