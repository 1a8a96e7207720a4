"""A variant's evaluation, assembled: ``metrics/<variant>.json`` and the ``eval/<variant>/`` files.

:func:`evaluate_variant` reads what the variant's stages left (models, road, summaries,
timings), evaluates the final and the as-mapped model against the ground truth
(:mod:`drivesfm.evaluation`) and returns the metrics (one flat dict, the DVC metrics
file) with the per-frame and top-view tables; :func:`write_evaluation` writes them.
Without ground truth the trajectory is the estimate in its model frame, in metres at
the road scale when there is one (else model units).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import pandas as pd

from . import artifacts, evaluation, timing, variants
from .io import atomic_path, write_json
from .poses import camera_poses, motion_breaks
from .sequence import Sequence, read_poses, write_poses

FRAME_COLUMNS = ["frame", "name", "error", "error_m"]
TOP_VIEW_COLUMNS = ["frame", "name", "path", "x_m", "y_m"]


@dataclass
class VariantEvaluation:
    metrics: dict
    trajectory: dict        # name -> 4x4 camera-to-world, written to eval/<variant>/trajectory.txt
    frames: pd.DataFrame    # FRAME_COLUMNS
    top_view: pd.DataFrame  # TOP_VIEW_COLUMNS


def load_model(folder):
    """(camera poses by name, COLMAP mean reprojection error, the first camera's focal lengths) of a
    model; empty, NaN and None if mapping failed."""
    rec = artifacts.read_model(folder)
    if rec is None:
        return {}, float("nan"), None
    focal = [float(f) for f in next(iter(rec.cameras.values())).params[:2]] if rec.cameras else None
    return camera_poses(rec), rec.compute_mean_reprojection_error(), focal


def _pct(fraction):
    return None if fraction is None else 100.0 * fraction


def evaluate_variant(name: str, variant: Mapping[str, Any], conf: Mapping[str, Any]) -> VariantEvaluation:
    """Variant ``name`` (its config ``variant``) evaluated under ``conf`` (``params.evaluation``)."""
    sequence = Sequence.load(artifacts.SEQUENCE)
    summaries = {"mapped": artifacts.read_summary(artifacts.mapped_dir(name)),
                 "refined": artifacts.read_summary(artifacts.refined_dir(name)),
                 "ka": artifacts.read_summary(artifacts.refined_keypoints_dir(name)),
                 "pairing": artifacts.read_summary(artifacts.pairs_dir(name)),
                 "matched": artifacts.read_summary(artifacts.matches_dir(name)),
                 "road": artifacts.read_summary(artifacts.road_dir(name))}
    road = summaries["road"]
    final = load_model(artifacts.refined_dir(name))
    mapped_poses, mapped_error, _ = load_model(artifacts.mapped_dir(name))
    result = evaluation.evaluate_trajectory(sequence.names, sequence.poses, final[0], conf, road_scale=road["scale"])
    before_ba = evaluation.evaluate_trajectory(sequence.names, sequence.poses, mapped_poses,
                                               {**conf, "alignment": "sim3"})
    corrected = evaluation.drift_corrected_ate(
        sequence.names, sequence.poses, read_poses(artifacts.road_dir(name) / artifacts.ROAD_TRAJECTORY), conf)
    with_gt = bool(sequence.poses)
    at_road_scale = evaluation.scaled_poses(final[0], road["scale"])
    times = timing.stage_times(variants.method_stages(name, variant))
    checked = evaluation.load_conf(conf)
    breaks = motion_breaks(sequence.names, final[0], float(checked.max_step_ratio), float(checked.max_turn_deg))
    metrics = assemble_metrics(name, variant.label, sequence, summaries, final, mapped_error, result,
                               before_ba, corrected, times, at_road_scale, breaks)
    index = {n: i for i, n in enumerate(sequence.names)}
    frames = pd.DataFrame([{"frame": index[f["name"]], "name": f["name"], "error": error, "error_m": f[key]}
                           for key, error in (("ate_m", "ATE"), ("rpe_m", "RPE"))
                           for f in result["frames"]], columns=FRAME_COLUMNS)
    top_rows = (evaluation.top_view_rows(sequence.names, sequence.poses, result["aligned"]) if with_gt
                else evaluation.estimate_top_view_rows(sequence.names, at_road_scale))
    return VariantEvaluation(metrics, result["aligned"] if with_gt else at_road_scale, frames,
                             pd.DataFrame(top_rows, columns=TOP_VIEW_COLUMNS))


def assemble_metrics(name: str, label: str, sequence: Sequence, summaries: dict, final: tuple,
                     mapped_error: float, result: dict, before_ba: dict, corrected: dict,
                     times: dict, at_road_scale: dict, breaks: list[dict]) -> dict:
    """The flat metrics dict of one variant (the keys of ``metrics/<variant>.json``); ``breaks``: the
    final model's :func:`drivesfm.poses.motion_breaks`."""
    mapped, refined, ka = summaries["mapped"], summaries["refined"], summaries["ka"]
    pairing, matched, road = summaries["pairing"], summaries["matched"], summaries["road"]
    final_poses, final_error, final_focal = final
    height = refined.get("height_prior") or {}
    drift = road.get("drift") or {}
    ate = result["ate_by_alignment"]
    with_gt = bool(sequence.poses)
    known = [t for t in times.values() if t is not None]
    return {
        "variant": name, "label": label, "ground_truth": with_gt,
        # the trajectory in eval/<variant>/trajectory.txt: aligned to the ground truth, or the estimate
        "trajectory_frame": "ground truth" if with_gt else "model",
        "path_length": evaluation.path_length(sequence.names, at_road_scale),
        "path_length_units": "model units" if road["scale"] is None else "m",
        "focal_px": final_focal,
        "ate_rmse_m": result["ate"]["rmse"], "ate_mean_m": result["ate"]["mean"],
        "ate_median_m": result["ate"]["median"], "ate_max_m": result["ate"]["max"],
        "rpe_trans_rmse_m": result["rpe_translation"]["rmse"],
        "rpe_trans_mean_m": result["rpe_translation"]["mean"],
        "scale": result["scale"],
        "alignment": result["alignment"],
        "ate_sim3_rmse_m": ate["sim3"]["rmse"],
        "ate_se3_road_scale_rmse_m": ate["se3_road_scale"]["rmse"],
        "ate_se3_path_length_rmse_m": ate["se3_path_length"]["rmse"],
        "road_scale": road["scale"], "road_scale_reason": road["reason"],
        "road_scale_spread_pct": road.get("scale_spread_pct"),
        "road_scale_error_pct": result["road_scale_error_pct"],
        "road_frames_with_height": road["num_frames_with_height"], "num_road_points": road["num_road_points"],
        # the camera height the road planes give at the ground truth's (Sim(3)) scale
        "road_camera_height_at_sim3_m": road.get("median_height", float("nan")) * result["scale"],
        # not the SfM result: the path re-scaled frame by frame with the camera-height prior (road.drift)
        "ate_drift_corrected_sim3_rmse_m": corrected["sim3"],
        "ate_drift_corrected_se3_rmse_m": corrected["se3"],
        "drift_corrected_scale_error_pct": corrected["scale_error_pct"],
        "drift_corrected": bool(drift.get("applied")), "drift_reason": drift.get("reason"),
        "drift_frames_with_local_height": drift.get("num_frames_with_local_height"),
        "path_length_scale": result["path_length_scale"],
        "path_length_scale_error_pct": result["path_length_scale_error_pct"],
        "num_frames": result["num_frames"], "num_registered": result["num_registered"],
        "num_with_gt": result["num_with_gt"], "num_evaluated": result["num_evaluated"],
        "registered_ratio": result["registered_ratio"],
        # which frames are missing, and which of them had no verified match at all (black, featureless)
        "unregistered_frames": [n for n in sequence.names if n not in final_poses],
        "unmatched_frames": [sequence.names[i] for i in mapped.get("unmatchable_frames", [])],
        # steps of the final path no driving camera makes (evaluation.max_turn_deg, max_step_ratio)
        "num_motion_breaks": len(breaks), "motion_breaks": breaks,
        "ate_rmse_m_before_ba": before_ba["ate"]["rmse"],
        "reprojection_error_px": final_error,
        "reprojection_error_mapped_px": mapped_error,
        "reprojection_error_before_ba_px": refined.get("reprojection_error_before_px"),
        "reprojection_error_after_ba_px": refined.get("reprojection_error_after_px"),
        "keypoint_adjustment": bool(ka.get("applied")), "bundle_adjustment": bool(refined.get("applied")),
        "height_prior": bool(height.get("applied")),
        # robust spread (1.4826 MAD / median) of the frames' camera heights above their road planes
        "camera_height_spread_mapped_pct": _pct(height.get("height_spread_before")),
        "camera_height_spread_adjusted_pct": _pct(height.get("height_spread_after")),
        "num_models": mapped["num_models"], "num_pairs": matched["num_pairs"],
        "pairs_method": pairing.get("method"), "window_k": pairing.get("k"),
        "num_widened_frames": matched.get("num_widened_frames", 0),
        # verified revisit pairs added beyond the window (null: the variant searches none)
        "num_revisit_pairs": (matched.get("revisits") or {}).get("num_accepted"),
        "time_min": sum(known) / 60.0 if len(known) == len(times) else None,
        "stage_times_s": times,
    }


def write_evaluation(name: str, result: VariantEvaluation) -> None:
    """``eval/<name>/`` (trajectory and the two plots) and ``metrics/<name>.json``, each atomically."""
    out = artifacts.eval_dir(name)
    with atomic_path(out / artifacts.EVAL_TRAJECTORY) as tmp:
        write_poses(tmp, result.trajectory)
    with atomic_path(out / artifacts.EVAL_FRAMES) as tmp:
        result.frames.to_csv(tmp, index=False)
    with atomic_path(out / artifacts.EVAL_TOP_VIEW) as tmp:
        result.top_view.to_csv(tmp, index=False)
    write_json(artifacts.metrics_path(name), result.metrics)
