"""Plain pycolmap on the same frames: the tool a user would pick instead of this pipeline.

Usage (from the repository root, after ``dvc repro`` or on any materialised sequence):

    .venv/bin/python benchmarks/colmap_anchor.py [--sequence data/sequence] [--overlap 5]
        [--max-features 8192] [--first-octave -1] [--seed 0]

Runs COLMAP's own SIFT extraction (``pycolmap.extract_features``), its sequential
matcher with ``overlap`` = K and quadratic overlap off (the same +-K window as the
``window`` pairs here), then both of pycolmap's mappers on that one database: the
incremental mapper with the driving initialisation settings this project uses
(``init_max_forward_motion`` 1.0, ``init_min_tri_angle`` 4) and the global mapper
(``pycolmap.global_mapping``, GLOMAP, ``GlobalPipelineOptions()`` as they come, which
refine the focal length from the known one; ``--global-fixed-intrinsics`` holds it), the
incremental one with the known intrinsics held fixed, both with the seed and the thread
count given; then
evaluates each one's largest model with the project's evaluation (Sim(3)-aligned ATE,
evo). Prints the machine, and per mapper ATE, registered frames, models and the time of
each step (extraction and matching are shared; ``--mappers`` picks one of them). Everything else is COLMAP's default
(8192 features, ``first_octave`` -1); ``--max-features 2048 --first-octave 0`` gives
the project's extraction settings for a like-for-like comparison.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from machine import print_machine  # noqa: E402

from drivesfm import evaluation  # noqa: E402
from drivesfm.poses import camera_poses  # noqa: E402
from drivesfm.sequence import Sequence  # noqa: E402


MAPPERS = ("incremental", "global")


def global_options(seed: int, num_threads: int, fix_intrinsics: bool = False):
    """``GlobalPipelineOptions()`` as they come (its BA refines the focal length from the camera's
    prior), but the seed, the threads and the CPU; ``fix_intrinsics`` holds the camera."""
    import pycolmap

    opts = pycolmap.GlobalPipelineOptions()
    opts.num_threads = int(num_threads)
    opts.random_seed = int(seed)
    m = opts.mapper
    m.num_threads, m.random_seed = int(num_threads), int(seed)
    m.global_positioning.use_gpu = False
    ba = m.bundle_adjustment
    if fix_intrinsics:
        ba.refine_focal_length = ba.refine_principal_point = ba.refine_extra_params = False
    ba.ceres.use_gpu = False
    return opts


def _evaluate(sequence: Sequence, models: dict) -> dict:
    best = max(models.values(), key=lambda r: r.num_reg_images(), default=None)
    poses = camera_poses(best) if best is not None else {}
    result = evaluation.evaluate_trajectory(sequence.names, sequence.poses, poses)
    return {"ate_rmse_m": result["ate"]["rmse"], "rpe_trans_rmse_m": result["rpe_translation"]["rmse"],
            "num_registered": result["num_registered"], "num_frames": result["num_frames"],
            "num_models": len(models)}


def run_anchor(sequence: Sequence, overlap: int = 5, max_features: int = 8192, first_octave: int = -1,
               seed: int = 0, num_threads: int = 1, mappers=MAPPERS, global_fixed_intrinsics: bool = False) -> dict:
    """Plain pycolmap (extract, sequential match, then each mapper) on ``sequence``; metrics and times.

    The incremental mapper's metrics are the top-level keys (``times_s``: extract, match,
    map); with ``"global"`` in ``mappers`` the global mapper's are under ``"global"`` (its
    ``times_s``: the shared extract and match, and its own map). A global mapping that
    raises is a result: no model, the error recorded.
    """
    import pycolmap

    pycolmap.set_random_seed(seed)
    cam = sequence.camera
    times = {}
    with tempfile.TemporaryDirectory(prefix="colmap-anchor-") as tmp:
        db = Path(tmp) / "database.db"
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "PINHOLE"
        reader.camera_params = ",".join(f"{p:.10g}" for p in (cam.fx, cam.fy, cam.cx, cam.cy))
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.use_gpu = False
        extraction.sift.max_num_features = int(max_features)
        extraction.sift.first_octave = int(first_octave)
        t = time.perf_counter()
        pycolmap.extract_features(db, sequence.images_dir, sequence.names, pycolmap.CameraMode.SINGLE,
                                  reader, extraction, pycolmap.Device.cpu)
        times["extract"] = time.perf_counter() - t
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = int(overlap)
        pairing.quadratic_overlap = False
        verification = pycolmap.TwoViewGeometryOptions()
        verification.ransac.random_seed = int(seed)
        matching = pycolmap.FeatureMatchingOptions()
        matching.use_gpu = False
        t = time.perf_counter()
        pycolmap.match_sequential(db, matching, pairing, verification, pycolmap.Device.cpu)
        times["match"] = time.perf_counter() - t
        shared = dict(times)
        out = {}
        if "global" in mappers:
            t = time.perf_counter()
            try:
                models = pycolmap.global_mapping(db, sequence.images_dir, Path(tmp) / "global",
                                                 global_options(seed, num_threads, global_fixed_intrinsics))
                error = None
            except Exception as exc:  # a failed global mapping is a result
                models, error = {}, f"{type(exc).__name__}: {exc}"
            g_times = {**shared, "map": time.perf_counter() - t}
            out["global"] = {**_evaluate(sequence, models), "times_s": g_times, "total_s": sum(g_times.values()),
                             **({"error": error} if error else {})}
            if "incremental" not in mappers:
                return {**out["global"], "mapper": "global"}
        opts = pycolmap.IncrementalPipelineOptions()
        opts.num_threads = int(num_threads)
        opts.random_seed = int(seed)
        opts.extract_colors = False
        opts.ba_refine_focal_length = False
        opts.ba_refine_principal_point = False
        opts.ba_refine_extra_params = False
        opts.mapper.init_max_forward_motion = 1.0
        opts.mapper.init_min_tri_angle = 4.0
        opts.mapper.num_threads = int(num_threads)
        opts.mapper.random_seed = int(seed)
        t = time.perf_counter()
        models = pycolmap.incremental_mapping(db, sequence.images_dir, Path(tmp) / "models", opts)
        times["map"] = time.perf_counter() - t
        return {**_evaluate(sequence, models), "mapper": "incremental", "times_s": times,
                "total_s": sum(times.values()), **out}


def format_result(label: str, r: dict) -> str:
    times = ", ".join(f"{k} {v:.1f} s" for k, v in r["times_s"].items())
    return (f"{label}: ATE {r['ate_rmse_m']:.4f} m, RPE {r['rpe_trans_rmse_m']:.4f} m, registered "
            f"{r['num_registered']}/{r['num_frames']} in {r['num_models']} model(s); {times}; total "
            f"{r['total_s']:.1f} s = {r['total_s'] / max(r['num_frames'], 1):.3f} s/frame")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequence", default="data/sequence", help="a materialised sequence folder")
    parser.add_argument("--overlap", type=int, default=5, help="sequential window K (default 5)")
    parser.add_argument("--max-features", type=int, default=8192, help="SIFT cap (COLMAP default 8192)")
    parser.add_argument("--first-octave", type=int, default=-1, help="SIFT first octave (COLMAP default -1)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="COLMAP threads (1: deterministic)")
    parser.add_argument("--mappers", nargs="+", choices=MAPPERS, default=list(MAPPERS))
    parser.add_argument("--global-fixed-intrinsics", action="store_true",
                        help="hold the camera in the global mapper's BA (COLMAP refines the focal length)")
    args = parser.parse_args()
    print_machine()
    sequence = Sequence.load(args.sequence)
    print(f"sequence: {args.sequence}, {len(sequence.names)} frames, {sequence.camera.width}x"
          f"{sequence.camera.height}")
    r = run_anchor(sequence, args.overlap, args.max_features, args.first_octave, args.seed, args.threads,
                   args.mappers, args.global_fixed_intrinsics)
    setting = f"SIFT {args.max_features}, first_octave {args.first_octave}, sequential overlap {args.overlap}"
    for res in [r] + ([r["global"]] if "global" in r else []):
        mapper = res.get("mapper", "global")
        label = "incremental_mapping" if mapper == "incremental" else "global_mapping"
        print(format_result(f"plain pycolmap {label} ({setting})", res)
              + (f"; error: {res['error']}" if res.get("error") else ""))


if __name__ == "__main__":
    main()
