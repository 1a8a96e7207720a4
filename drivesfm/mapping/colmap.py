"""The COLMAP side of mapping: the database built from our features and verified matches, and
pycolmap's incremental pipeline options from the mapper config.

A leaf of drivesfm.mapping: the dispatcher (``__init__``) and the chunked mapper import it; it
imports none of the package's modules, so no mapper needs the dispatcher back.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..sequence import Camera


def build_database(db_path: Path, image_dir: Path, names: list[str], camera: Camera,
                   features: dict[str, dict], matches: dict[tuple[str, str], dict],
                   shared_focal: bool = False) -> dict[str, int]:
    """Create a COLMAP database; returns image name -> image id.

    ``shared_focal``: a SIMPLE_PINHOLE camera (one focal length, the mean of fx and fy) where
    fx and fy agree to 0.1 %, so that a mapper refining the focal length keeps square pixels."""
    import pycolmap

    pycolmap.Database.open(db_path).close()  # creates the schema
    reader = pycolmap.ImageReaderOptions()
    if shared_focal and abs(camera.fx - camera.fy) <= 1e-3 * camera.fx:
        reader.camera_model = "SIMPLE_PINHOLE"
        reader.camera_params = ",".join(f"{p:.10g}" for p in ((camera.fx + camera.fy) / 2, camera.cx, camera.cy))
    else:
        reader.camera_model = "PINHOLE"
        reader.camera_params = ",".join(f"{p:.10g}" for p in (camera.fx, camera.fy, camera.cx, camera.cy))
    pycolmap.import_images(db_path, image_dir, pycolmap.CameraMode.SINGLE, names, reader)
    with pycolmap.Database.open(db_path) as db:
        ids = {img.name: img.image_id for img in db.read_all_images()}
        for cam in db.read_all_cameras():
            cam.has_prior_focal_length = True
            db.update_camera(cam)
        for name in names:
            db.write_keypoints(ids[name], features[name]["keypoints"].astype(np.float32))
        for (a, b), res in matches.items():
            m = np.ascontiguousarray(res["matches"], dtype=np.uint32).reshape(-1, 2)
            if len(m) == 0:
                continue
            db.write_matches(ids[a], ids[b], m)
            geom = pycolmap.TwoViewGeometry()
            geom.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
            geom.inlier_matches = m
            db.write_two_view_geometry(ids[a], ids[b], geom)
    return ids


def pipeline_options(conf, seed: int):
    import pycolmap

    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = int(conf.num_threads)
    opts.random_seed = int(seed)
    opts.min_num_matches = int(conf.min_num_matches)
    opts.min_model_size = int(conf.min_model_size)
    opts.multiple_models = bool(conf.multiple_models)
    opts.max_num_models = int(conf.max_num_models)
    opts.init_num_trials = int(conf.init_num_trials)
    opts.extract_colors = False
    opts.ba_refine_focal_length = bool(conf.refine_intrinsics)
    opts.ba_refine_principal_point = bool(conf.refine_intrinsics)
    opts.ba_refine_extra_params = False
    opts.ba_global_max_num_iterations = int(conf.ba_global_max_num_iterations)
    opts.ba_global_frames_ratio = float(conf.ba_global_frames_ratio)
    opts.ba_global_points_ratio = float(conf.ba_global_points_ratio)
    opts.ba_global_max_refinements = int(conf.ba_global_max_refinements)
    opts.ba_global_function_tolerance = float(conf.ba_global_function_tolerance)
    opts.ba_local_max_num_iterations = int(conf.ba_local_max_num_iterations)
    m = opts.mapper
    m.init_max_forward_motion = float(conf.init_max_forward_motion)
    m.init_min_tri_angle = float(conf.init_min_tri_angle)
    m.init_min_num_inliers = int(conf.init_min_num_inliers)
    m.abs_pose_min_num_inliers = int(conf.abs_pose_min_num_inliers)
    m.abs_pose_max_error = float(conf.abs_pose_max_error)
    m.abs_pose_refine_focal_length = bool(conf.refine_intrinsics)
    m.abs_pose_refine_extra_params = False
    m.filter_max_reproj_error = float(conf.filter_max_reproj_error)
    m.filter_min_tri_angle = float(conf.filter_min_tri_angle)
    opts.triangulation.min_angle = float(conf.tri_min_angle)
    m.ba_local_num_images = int(conf.ba_local_num_images)
    m.num_threads = int(conf.num_threads)
    m.random_seed = int(seed)
    opts.triangulation.random_seed = int(seed)
    return opts
