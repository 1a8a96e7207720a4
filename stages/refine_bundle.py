"""Stage ``refine_bundle@<variant>``: featuremetric bundle adjustment after mapping.

Refines the 3D points and camera poses of ``models/mapped/<variant>`` against a
reference feature per track; writes ``models/refined/<variant>`` (COLMAP binary
model + ``summary.json`` with the reprojection error before and after). With
refinement off, or no model, the input passes through. Params: ``refine``.
"""
from pathlib import Path

from drivesfm import refinement
from drivesfm.io import atomic_path, read_image, read_json, write_json
from drivesfm.sequence import Sequence
from drivesfm.stage import run, stage_times, timed, variant_arg


def main(params, args):
    import pycolmap

    name, _ = variant_arg(params, args)
    sequence = Sequence.load("data/sequence")
    model_dir = Path("models/mapped") / name
    upstream = [read_json(model_dir / "summary.json")]
    with atomic_path(Path("models/refined") / name, is_dir=True) as tmp:
        with timed() as t:
            stats = {"applied": False, "reason": "no reconstruction"}
            if (model_dir / "sparse").is_dir():
                rec = pycolmap.Reconstruction(str(model_dir / "sparse"))
                stats = refinement.refine_reconstruction(
                    rec, lambda n: read_image(sequence.image_path(n)), params.refine)
                (tmp / "sparse").mkdir()
                rec.write_binary(str(tmp / "sparse"))
        write_json(tmp / "summary.json", {
            **stats, "wall_time_s": t["wall_time_s"],
            "stage_times": stage_times(*upstream, refine_bundle=t["wall_time_s"]),
        })


if __name__ == "__main__":
    run(main)
