"""Mapping with pycolmap from our features and verified matches.

A COLMAP database is built in a scratch folder (the caller's ``work_dir``, e.g.
inside the stage's temporary output, or a temporary directory) from the features
and verified matches (one shared PINHOLE camera with the known intrinsics, held fixed),
then one of three mappers runs (``strategy``): the sequence-aware incremental mapper
(``sequential``, drivesfm.mapping.sequential, chunked on long routes), COLMAP's
incremental pipeline with initialisation settings that work for forward motion
(``colmap``), or COLMAP's global mapper (``global``, drivesfm.mapping.global_). The
largest model is kept and written as a COLMAP binary model.

The package: this dispatcher (``reconstruct``, the mapper config ``default_conf``/``rules``/
``load_conf``), ``colmap`` (the database and pycolmap's options, a leaf; ``build_database`` and
``pipeline_options`` are re-exported here), and the mappers ``sequential``, ``chunked`` and
``global_``.
"""
from __future__ import annotations

import logging
import tempfile
from pathlib import Path

from ..config import choice, integer, merge, number
from ..sequence import Camera
from . import chunked, global_, sequential
from .colmap import build_database, pipeline_options

log = logging.getLogger(__name__)

default_conf = {
    # sequential: frames registered in temporal order (drivesfm.mapping.sequential);
    # colmap: COLMAP's own incremental pipeline (unordered next-image selection);
    # global: COLMAP's global mapper (GLOMAP) on the same database (drivesfm.mapping.global_).
    "strategy": "sequential",
    # COLMAP's defaults (0.95, 16 deg) find no initial pair on forward-moving
    # driving footage: the baseline between frames is along the viewing direction.
    "init_max_forward_motion": 1.0,
    "init_min_tri_angle": 4.0,
    "init_min_num_inliers": 100,
    "init_num_trials": 200,
    "abs_pose_min_num_inliers": 30,
    "abs_pose_max_error": 12.0,
    "filter_max_reproj_error": 4.0,
    "filter_min_tri_angle": 1.5,  # degrees: points seen under a smaller angle are dropped
    "tri_min_angle": 1.5,         # degrees: smallest triangulation angle of a new point
    "min_num_matches": 15,
    "min_model_size": 3,
    "multiple_models": True,
    "max_num_models": 50,
    "ba_local_num_images": 6,
    "ba_global_max_num_iterations": 50,
    # a global BA when the model has grown by these ratios since the last one (COLMAP's
    # rule; mapper.sequential.global_ba_every replaces it), each up to max_refinements
    # rounds of BA, retriangulation and filtering
    "ba_global_frames_ratio": 1.1,
    "ba_global_points_ratio": 1.1,
    "ba_global_max_refinements": 5,
    # Ceres' function tolerance: a global BA stops when an iteration gains less than this
    # fraction of the cost (COLMAP's 0 runs every one of its max_num_iterations; 1e-6 was
    # 40 % faster but cost the 411-frame route's masked variants 18-35 %, docs/architecture.md)
    "ba_global_function_tolerance": 0.0,
    "ba_local_max_num_iterations": 25,
    "refine_intrinsics": False,
    # One thread: with two, COLMAP's mapper gave different models on repeated runs
    # (KITTI 06: ATE 0.0352 vs 0.0425 m); with one, identical results at about the same speed.
    "num_threads": 1,
    "sequential": sequential.default_conf,
    # a route longer than chunks.length frames is mapped in overlapping chunks, then merged
    # (drivesfm.mapping.chunked; sequential strategy only)
    "chunks": chunked.default_conf,
    # options of the global strategy (drivesfm.mapping.global_); it shares num_threads,
    # min_num_matches, min_model_size and refine_intrinsics with the incremental mappers
    "global_mapper": global_.default_conf,
}
rules = {
    "strategy": choice("sequential", "colmap", "global"),
    "global_mapper": global_.rules,
    "sequential": sequential.rules,
    "chunks": chunked.rules,
    "filter_min_tri_angle": number(min=0),
    "tri_min_angle": number(min=0),
    "init_max_forward_motion": number(above=0, max=1),
    "init_min_tri_angle": number(above=0),
    "init_min_num_inliers": integer(min=1),
    "init_num_trials": integer(min=1),
    "abs_pose_min_num_inliers": integer(min=1),
    "abs_pose_max_error": number(above=0),
    "filter_max_reproj_error": number(above=0),
    "min_num_matches": integer(min=1),
    "min_model_size": integer(min=1),
    "max_num_models": integer(min=1),
    "ba_local_num_images": integer(min=2),
    "ba_global_max_num_iterations": integer(min=0),
    "ba_global_frames_ratio": number(above=1),
    "ba_global_points_ratio": number(above=1),
    "ba_global_max_refinements": integer(min=1),
    "ba_global_function_tolerance": number(min=0),
    "ba_local_max_num_iterations": integer(min=0),
    "num_threads": integer(min=-1),
}


def load_conf(conf=None, where: str = "mapper"):
    """The mapper config merged with the defaults and checked (keys, and chunks' length vs overlap)."""
    c = merge(default_conf, conf, where=where, rules=rules)
    chunked.check(c.chunks, where=f"{where}.chunks")
    return c


def reconstruct(image_dir: Path, names: list[str], camera: Camera, features: dict[str, dict],
                matches: dict[tuple[str, str], dict], conf=None, seed: int = 0,
                work_dir: Path | None = None, executor=None):
    """Run incremental mapping; returns (largest pycolmap.Reconstruction or None, stats dict).

    The COLMAP database and the mapper's models go to ``work_dir`` (created; the caller
    removes it), or to a temporary directory removed on return. ``executor`` (a local pool)
    maps the chunks of a long route side by side (:mod:`.chunked`); it changes no result.
    """
    conf = load_conf(conf)
    if work_dir is None:
        with tempfile.TemporaryDirectory(prefix="drivesfm-map-") as tmp:
            return reconstruct(image_dir, names, camera, features, matches, conf, seed, Path(tmp), executor)
    import pycolmap

    pycolmap.set_random_seed(int(seed))
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    db_path = work_dir / "database.db"
    shared_focal = conf.strategy == "global" and conf.global_mapper.shared_focal
    ids = build_database(db_path, image_dir, names, camera, features, matches, shared_focal)
    if conf.strategy == "global":
        pose_counts = None
        if conf.global_mapper.relative_poses == "estimate":
            pose_counts = global_.write_relative_poses(db_path, camera, features, matches, ids, seed)
        models, extra = global_.run(db_path, image_dir, names, conf, seed, work_dir,
                                    known_params=(camera.fx, camera.fy, camera.cx, camera.cy))
        if pose_counts is not None:
            extra["global"]["pairs"] = pose_counts
        if chunked.uses_chunks(len(names), conf.chunks):
            # rotation averaging and global positioning need the whole view graph at once;
            # chunks mapped apart and merged would throw away what makes the mapper global
            log.info("global strategy: %d frames mapped at once; mapper.chunks (length %d) applies to "
                     "the sequential strategy only", len(names), int(conf.chunks.length))
            extra["global"]["chunks"] = "not used: the global mapper maps the whole route at once"
    elif conf.strategy == "colmap":
        models = list(pycolmap.incremental_mapping(db_path, image_dir, work_dir / "models",
                                                   pipeline_options(conf, seed)).values())
        extra = {}
    elif chunked.uses_chunks(len(names), conf.chunks):
        models, extra = chunked.reconstruct_chunked(db_path, [ids[n] for n in names], names,
                                                    conf, seed, work_dir / "chunks", executor)
    else:  # sequential, one model over the route
        with pycolmap.Database.open(db_path) as db:
            cache_opts = pycolmap.DatabaseCacheOptions()
            cache_opts.min_num_matches = int(conf.min_num_matches)
            cache = pycolmap.DatabaseCache.create(db, cache_opts)
        mapper = sequential.SequentialMapper(cache, [ids[n] for n in names],
                                             pipeline_options(conf, seed), conf.sequential)
        models, extra = mapper.run()
    sizes = sorted((rec.num_reg_images() for rec in models), reverse=True)
    stats = {"strategy": conf.strategy, "num_models": len(models), "model_sizes": sizes,
             "num_images": len(names), "num_registered": sizes[0] if sizes else 0, **extra}
    if not models:
        log.warning("mapping produced no model")
        return None, stats
    best = max(models, key=lambda r: (r.num_reg_images(), r.num_points3D()))
    stats["num_points3D"] = best.num_points3D()
    stats["mean_reprojection_error_px"] = best.compute_mean_reprojection_error()
    stats["mean_track_length"] = best.compute_mean_track_length()
    return best, stats

