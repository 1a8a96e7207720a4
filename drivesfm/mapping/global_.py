"""Global mapping (``mapper.strategy: global``): pycolmap 4's global mapper (GLOMAP inside COLMAP).

It runs on the variant's own COLMAP database (its keypoints, its window or exhaustive
pairs, its masks, its verified matches; :func:`drivesfm.mapping.colmap.build_database`), with
the shared PINHOLE camera's known intrinsics as the start (its BA refines the focal
length by default, ``refine_focal_length``: measured, holding it cost 3x), seeded. The global mapper needs a relative pose per
image pair for its rotation averaging and its view-graph filter; the matches artifact
keeps the verified inliers only, so (``relative_poses: estimate``, the default) the
pair's geometry is fitted again on its own inliers (seeded RANSAC, essential matrix or
homography as the matcher decided, then the pose, as COLMAP's matchers write it), and
written with the inlier matches unchanged; ``relative_poses: colmap`` leaves the
geometries without a pose and lets COLMAP decompose them
(``GlobalPipelineOptions.decompose_relative_pose``). Measured in docs/architecture.md
(section Global mapping).

The options exposed are the ones that decide the result on driving sequences; the rest
are COLMAP's defaults. A global mapping that fails (no model, or an exception from
COLMAP) is a result: no model, its reason in the statistics.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..config import choice, integer, number

log = logging.getLogger(__name__)

default_conf = {
    # estimate: fit each pair's relative pose on its verified inliers before mapping;
    # colmap: write the inliers only and let COLMAP decompose the pose
    "relative_poses": "estimate",
    # rotation averaging: pairs whose relative rotation disagrees with the averaged
    # rotations by more than this are dropped from the view graph (COLMAP's 10)
    "max_rotation_error_deg": 10.0,
    # tracks: how many views a track needs to enter global positioning / BA (COLMAP's 3)
    "track_min_num_views": 3,
    # global positioning: scale of its robust loss (COLMAP's 0.1)
    "positioning_loss_scale": 0.1,
    # rounds of bundle adjustment and filtering after positioning (COLMAP's 3)
    "ba_num_iterations": 3,
    # filters between the rounds (COLMAP's 1.0 deg, 0.01, 1.0 deg)
    "max_angular_reproj_error_deg": 1.0,
    "max_normalized_reproj_error": 0.01,
    "min_tri_angle_deg": 1.0,
    # retriangulation after the BA rounds (COLMAP: on; off measured better on KITTI 07, 0.187 -> 0.133 m)
    "retriangulation": False,
    # the global BA refines the focal length (COLMAP's default), starting from the known one;
    # held fixed, the global models of KITTI 07 were 3x worse (docs/architecture.md)
    "refine_focal_length": True,
    "refine_principal_point": False,
    # write the model with the known intrinsics put back (poses and points as mapped): the
    # refined focal length (KITTI 07: fx 685, fy 676 px for 707) stretches the model's
    # heights against its lengths, 6 % off the road scale; put back, the road scale is right
    # (-2.1 %) but the refined trajectory worse (0.208 against 0.190 m, docs/architecture.md)
    "restore_camera": False,
    # one focal length for x and y (a SIMPLE_PINHOLE camera where fx = fy): refined separately,
    # KITTI's fy ended 12 % (06) and 4.5 % (07) short, fx 1 % and 3 %; shared: 0.7 % and 3.2 %,
    # road scale -12.9 -> -1.7 % (06) and -6.3 -> -5.0 % (07), ATE lower on both (docs/architecture.md)
    "shared_focal": True,
}
rules = {
    "relative_poses": choice("estimate", "colmap"),
    "max_rotation_error_deg": number(above=0),
    "track_min_num_views": integer(min=2),
    "positioning_loss_scale": number(above=0),
    "ba_num_iterations": integer(min=0),
    "max_angular_reproj_error_deg": number(above=0),
    "max_normalized_reproj_error": number(above=0),
    "min_tri_angle_deg": number(min=0),
}


def pipeline_options(conf, seed: int, image_names: list[str] | None = None):
    """``pycolmap.GlobalPipelineOptions`` from the mapper config ``conf`` (its ``global_mapper``
    keys, and ``num_threads``, ``min_num_matches``, ``min_model_size``; ``refine_intrinsics``
    refines focal length and principal point whatever ``global_mapper`` says)."""
    import pycolmap

    g = conf.global_mapper
    threads, seed = int(conf.num_threads), int(seed)
    opts = pycolmap.GlobalPipelineOptions()
    opts.num_threads = threads
    opts.random_seed = seed
    opts.min_num_matches = int(conf.min_num_matches)
    opts.min_model_size = int(conf.min_model_size)
    opts.multiple_models = True
    opts.decompose_relative_pose = g.relative_poses == "colmap"
    if image_names:
        opts.image_names = list(image_names)
    m = opts.mapper
    m.num_threads, m.random_seed = threads, seed
    m.rotation_averaging.random_seed = seed
    m.rotation_averaging.max_rotation_error_deg = float(g.max_rotation_error_deg)
    gp = m.global_positioning
    gp.random_seed = seed
    gp.use_gpu = False
    gp.loss_function_scale = float(g.positioning_loss_scale)
    gp.min_num_view_per_track = int(g.track_min_num_views)
    m.track_min_num_views_per_track = int(g.track_min_num_views)
    ba = m.bundle_adjustment
    ba.refine_focal_length = bool(conf.refine_intrinsics or g.refine_focal_length)
    ba.refine_principal_point = bool(conf.refine_intrinsics or g.refine_principal_point)
    ba.refine_extra_params = False
    ba.ceres.use_gpu = False
    ba.ceres.solver_options.num_threads = threads
    m.ba_num_iterations = int(g.ba_num_iterations)
    m.max_angular_reproj_error_deg = float(g.max_angular_reproj_error_deg)
    m.max_normalized_reproj_error = float(g.max_normalized_reproj_error)
    m.min_tri_angle_deg = float(g.min_tri_angle_deg)
    m.skip_retriangulation = not bool(g.retriangulation)
    m.retriangulation.random_seed = seed
    return opts


def write_relative_poses(db_path: Path, camera, features: dict[str, dict], matches: dict, ids: dict[str, int],
                         seed: int = 0) -> dict:
    """Fit each written pair's geometry again on its verified inliers and store its relative pose.

    The RANSAC is COLMAP's calibrated two-view estimation, seeded, run on the inliers alone
    (so it picks the essential matrix or a homography as the matcher did); the inlier
    matches written stay the matcher's. Returns counts: pairs posed, pairs left without a
    pose (their geometry could not be fitted again: the global mapper then ignores them).
    """
    import pycolmap

    cam = pycolmap.Camera.create_from_model_name(0, "PINHOLE", float(camera.fx), int(camera.width),
                                                 int(camera.height))
    cam.params = [camera.fx, camera.fy, camera.cx, camera.cy]
    opts = pycolmap.TwoViewGeometryOptions()
    opts.ransac.random_seed = int(seed)
    opts.ransac.min_num_trials = 10
    opts.min_num_inliers = 8
    counts = {"posed": 0, "unposed": 0, "configs": {}}
    with pycolmap.Database.open(db_path) as db:
        for (a, b) in sorted(matches):
            m = np.ascontiguousarray(matches[(a, b)]["matches"], dtype=np.uint32).reshape(-1, 2)
            if len(m) == 0:
                continue
            xy0 = features[a]["keypoints"][m[:, 0]].astype(np.float64)
            xy1 = features[b]["keypoints"][m[:, 1]].astype(np.float64)
            idx = np.repeat(np.arange(len(m), dtype=np.uint32)[:, None], 2, axis=1)
            fit = pycolmap.estimate_calibrated_two_view_geometry(cam, xy0, cam, xy1, idx, opts)
            # the pose from the refit's inliers (indices into xy0/xy1); E or H as the refit chose
            ok = (fit.config not in (pycolmap.TwoViewGeometryConfiguration.UNDEFINED,
                                     pycolmap.TwoViewGeometryConfiguration.DEGENERATE)
                  and pycolmap.estimate_two_view_geometry_pose(cam, xy0, cam, xy1, fit)
                  and fit.cam2_from_cam1 is not None)
            if ok:
                geom = fit
                counts["posed"] += 1
                name = pycolmap.TwoViewGeometryConfiguration(fit.config).name
                counts["configs"][name] = counts["configs"].get(name, 0) + 1
            else:  # no pose: written as before (CALIBRATED, inliers only)
                geom = pycolmap.TwoViewGeometry()
                geom.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
                counts["unposed"] += 1
            geom.inlier_matches = m  # the matcher's inliers, keypoint indices
            db.update_two_view_geometry(ids[a], ids[b], geom)
    return counts


def run(db_path: Path, image_dir: Path, names: list[str], conf, seed: int, work_dir: Path,
        known_params=None):
    """The global mapper on the database; returns (models, statistics for the map summary).

    ``known_params``: the camera's known (fx, fy, cx, cy), put back with ``restore_camera``."""
    import pycolmap

    extra = {"global": {"relative_poses": conf.global_mapper.relative_poses}}
    out = Path(work_dir) / "global"
    out.mkdir(parents=True, exist_ok=True)
    try:
        models = list(pycolmap.global_mapping(db_path, image_dir, out,
                                              pipeline_options(conf, seed)).values())
    except Exception as exc:  # COLMAP raises on degenerate view graphs: a result, not a crash
        log.warning("global mapping failed: %s", exc)
        extra["global"]["error"] = f"{type(exc).__name__}: {exc}"
        models = []
    if not models:
        extra["global"].setdefault("error", "the global mapper returned no model")
    registered = set()
    if models:
        best = max(models, key=lambda r: (r.num_reg_images(), r.num_points3D()))
        registered = {img.name for img in best.images.values() if img.has_pose}
        extra["global"]["cameras"] = [[round(float(v), 3) for v in c.params] for c in best.cameras.values()]
        if conf.global_mapper.restore_camera and known_params is not None:
            for model in models:
                for cam in model.cameras.values():
                    cam.params = list(known_params) if len(cam.params) == 4 else \
                        [(known_params[0] + known_params[1]) / 2, *known_params[2:]]
                model.update_point_3d_errors()
            extra["global"]["restored_camera"] = True
    extra["unregistered_frames"] = [i for i, n in enumerate(names) if n not in registered]
    return models, extra
