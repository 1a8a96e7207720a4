"""Trajectory accuracy with evo: ATE under three alignments, and per-frame translation RPE.

A monocular reconstruction has an arbitrary scale. The ATE is taken after

- ``sim3``: Umeyama's Sim(3) alignment to the ground truth (evo's ``align=True,
  correct_scale=True``), the scale fitted to the ground truth;
- ``se3_road_scale``: the estimate scaled by a scale found without ground truth
  (the road plane and the camera's known height, :mod:`drivesfm.road`), then a rigid
  SE(3) alignment (``correct_scale=False``): what a user without ground truth gets;
- ``se3_path_length``: scaled so that its path length equals the ground truth's,
  then SE(3): the reference experiment's protocol.

``evaluation.alignment`` picks the headline (``ate``, the aligned trajectory and the
per-frame errors); all three are in ``ate_by_alignment``. :func:`drift_corrected_ate` is an
additional number, never the headline: the ATE of the road stage's drift-corrected path
(the camera path re-scaled frame by frame with the camera-height prior,
:mod:`drivesfm.road.drift`), already in metres. The scale errors are given
against the Sim(3) scale. RPE is Sim(3)-aligned. Only frames that are both registered
and have a ground-truth pose enter the metrics; the counts are reported beside them,
because an ATE over half the frames is not comparable with one over all.
"""
from __future__ import annotations

import numpy as np

from .config import choice, integer, merge, number

#: The ATE alignments, in the order the report lists them.
ALIGNMENTS = ("sim3", "se3_road_scale", "se3_path_length")

default_conf = {
    "min_frames": 3,  # fewer registered frames with ground truth: no ATE (reported as null)
    "rpe_delta": 1,  # frames between the two poses of a relative error
    "alignment": "sim3",  # the headline ATE: sim3 | se3_road_scale | se3_path_length
    # a break in the final model's path (drivesfm.poses.motion_breaks, no ground truth needed):
    # a turn above this between consecutive frames (driving at 10 Hz: at most 5.3 deg per frame
    # on the routes here), or a step this many times its neighbours' (at most 5.6 in any model
    # that mapped; 12-89 where a global model broke)
    "max_turn_deg": 20.0,
    "max_step_ratio": 10.0,
}
rules = {
    "min_frames": integer(min=3),  # Sim(3) alignment needs three positions
    "rpe_delta": integer(min=1),
    "alignment": choice(*ALIGNMENTS),
    "max_turn_deg": number(above=0),
    "max_step_ratio": number(above=1),
}


def load_conf(conf=None, where: str = "evaluation"):
    """The evaluation config merged with :data:`default_conf` and checked."""
    return merge(default_conf, conf, where=where, rules=rules)


def _nan_stats() -> dict:
    return {k: float("nan") for k in ("rmse", "mean", "median", "max")}


def _ape(ref, est_poses: list[np.ndarray], scale: float | None):
    """evo APE of ``est_poses``: Sim(3)-aligned when ``scale`` is None, else scaled then SE(3)-aligned.

    Returns (evo result, the aligned copy of the estimate), or None when no alignment exists
    (positions on one line or one point: Umeyama's covariance is rank-deficient).
    """
    from evo.core import metrics
    from evo.core.geometry import GeometryException
    from evo.core.trajectory import PosePath3D
    from evo.main_ape import ape

    # evo aligns the estimate it is given in place: keep that copy as the aligned trajectory.
    aligned = PosePath3D(poses_se3=est_poses)
    if scale is not None:
        aligned.scale(scale)
    try:
        result = ape(ref, aligned, metrics.PoseRelation.translation_part, align=True,
                     correct_scale=scale is None)
    except GeometryException:
        return None
    return result, aligned


def _stats(result) -> dict:
    return {k: float(result.stats[k]) for k in ("rmse", "mean", "median", "max")}


def evaluate_trajectory(names: list[str], gt: dict[str, np.ndarray], est: dict[str, np.ndarray],
                        conf=None, road_scale: float | None = None) -> dict:
    """ATE/RPE of ``est`` against ``gt`` (both name -> 4x4 camera-to-world) over ``names``.

    ``road_scale``: a metric scale for ``est`` found without ground truth (None: none,
    the ``se3_road_scale`` ATE is NaN). Returns a JSON-ready dict with the metrics,
    the counts, the scales, the aligned estimate and per-frame errors of the headline
    alignment (``conf.alignment``).
    """
    from evo.core import metrics
    from evo.core.trajectory import PosePath3D
    from evo.main_rpe import rpe

    conf = load_conf(conf)
    common = [n for n in names if n in gt and n in est]
    out = {
        "num_frames": len(names),
        "num_registered": sum(n in est for n in names),
        "num_with_gt": sum(n in gt for n in names),
        "num_evaluated": len(common),
    }
    out["registered_ratio"] = out["num_registered"] / max(len(names), 1)
    nan = float("nan")
    out.update({"alignment": str(conf.alignment), "road_scale": nan if road_scale is None else float(road_scale),
                "road_scale_error_pct": nan, "path_length_scale": nan, "path_length_scale_error_pct": nan})
    if len(common) < conf.min_frames:
        return {**out, "ate": _nan_stats(), "rpe_translation": _nan_stats(), "scale": nan,
                "ate_by_alignment": {a: _nan_stats() for a in ALIGNMENTS}, "frames": [], "aligned": {}}
    ref = PosePath3D(poses_se3=[gt[n] for n in common])
    est_poses = [est[n] for n in common]
    sim3_result = _ape(ref, est_poses, None)
    if sim3_result is None:  # e.g. every evaluated camera on one straight line: no Sim(3)
        return {**out, "ate": _nan_stats(), "rpe_translation": _nan_stats(), "scale": nan,
                "ate_by_alignment": {a: _nan_stats() for a in ALIGNMENTS}, "frames": [], "aligned": {},
                "reason": "no Sim(3) alignment: the evaluated camera positions are (nearly) collinear"}
    results = {"sim3": sim3_result}
    sim3 = results["sim3"][0].np_arrays["alignment_transformation_sim3"]
    out["scale"] = float(np.cbrt(np.linalg.det(sim3[:3, :3])))
    est_length = PosePath3D(poses_se3=est_poses).path_length
    if est_length > 0:
        out["path_length_scale"] = float(ref.path_length / est_length)
        out["path_length_scale_error_pct"] = 100.0 * (out["path_length_scale"] / out["scale"] - 1.0)
        results["se3_path_length"] = _ape(ref, est_poses, out["path_length_scale"])
        if results["se3_path_length"] is None:
            del results["se3_path_length"]
    if road_scale is not None and np.isfinite(road_scale) and road_scale > 0:
        out["road_scale_error_pct"] = 100.0 * (float(road_scale) / out["scale"] - 1.0)
        results["se3_road_scale"] = _ape(ref, est_poses, float(road_scale))
        if results["se3_road_scale"] is None:
            del results["se3_road_scale"]
    out["ate_by_alignment"] = {a: _stats(results[a][0]) if a in results else _nan_stats() for a in ALIGNMENTS}
    out["ate"] = out["ate_by_alignment"][conf.alignment]
    if conf.alignment in results:
        result, aligned = results[conf.alignment]
        ate_errors = np.asarray(result.np_arrays["error_array"], dtype=float)
        out["aligned"] = {n: aligned.poses_se3[i] for i, n in enumerate(common)}
    else:  # no such scale: no headline ATE and no aligned trajectory
        ate_errors = np.full(len(common), nan)
        out["aligned"] = {}
    # Relative error between consecutive evaluated frames, in the aligned metric frame.
    delta = int(conf.rpe_delta)
    if len(common) > delta:
        traj = PosePath3D(poses_se3=[est[n] for n in common])
        rel = rpe(ref, traj, metrics.PoseRelation.translation_part, delta=delta,
                  delta_unit=metrics.Unit.frames, all_pairs=False, align=True, correct_scale=True)
        rpe_errors = np.asarray(rel.np_arrays["error_array"], dtype=float)
        out["rpe_translation"] = {k: float(rel.stats[k]) for k in ("rmse", "mean", "median", "max")}
    else:
        rpe_errors = np.zeros(0)
        out["rpe_translation"] = _nan_stats()
    out["frames"] = [
        {"name": n, "ate_m": float(ate_errors[i]),
         "rpe_m": float(rpe_errors[i - delta]) if i >= delta and i - delta < len(rpe_errors) else float("nan")}
        for i, n in enumerate(common)
    ]
    return out


def drift_corrected_ate(names: list[str], gt: dict[str, np.ndarray], corrected: dict[str, np.ndarray],
                        conf=None) -> dict:
    """ATE RMSE of the drift-corrected path (metres, name -> 4x4): after Sim(3) (``sim3``) and after a
    rigid SE(3) alignment at its own metric scale (``se3``), the error of that scale against the Sim(3)
    one (%), and the frames evaluated; NaN where too few frames (e.g. no corrected path)."""
    r = evaluate_trajectory(names, gt, corrected, conf, road_scale=1.0)
    scale = r["scale"]
    return {"sim3": r["ate_by_alignment"]["sim3"]["rmse"], "se3": r["ate_by_alignment"]["se3_road_scale"]["rmse"],
            "scale_error_pct": 100.0 * (1.0 / scale - 1.0) if np.isfinite(scale) and scale > 0 else float("nan"),
            "num_evaluated": r["num_evaluated"]}


def top_view_axes(poses: np.ndarray) -> np.ndarray:
    """Two unit vectors spanning the ground plane of camera-to-world ``poses`` (N, 4, 4).

    Up is the mean of the cameras' -y axes (image rows point down in every dataset
    here), so a straight route still gives a top view. The first axis is the first
    camera's viewing direction projected on the ground, the second points to its
    left: a top view seen from above, the route starting towards +x.
    """
    poses = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
    if len(poses) == 0:
        return np.eye(3)[[0, 2]]
    up = -poses[:, :3, 1].mean(axis=0)
    up /= max(np.linalg.norm(up), 1e-12)
    forward = poses[0, :3, 2] - up * (poses[0, :3, 2] @ up)
    if np.linalg.norm(forward) < 1e-6:  # looking straight down: any ground direction will do
        forward = np.eye(3)[np.argmin(np.abs(up))] - up * up[np.argmin(np.abs(up))]
    forward /= np.linalg.norm(forward)
    return np.stack([forward, np.cross(up, forward)])


def top_view(positions: np.ndarray, axes: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(N, 2) top-view coordinates (metres along ``axes``) of (N, 3) positions."""
    return (np.asarray(positions, float).reshape(-1, 3) - origin) @ axes.T


def top_view_rows(names: list[str], gt: dict[str, np.ndarray], aligned: dict[str, np.ndarray]) -> list[dict]:
    """Rows ``frame, name, path, x_m, y_m`` of the ground truth and the aligned estimate, top view."""
    index = {n: i for i, n in enumerate(names)}
    gt_names = [n for n in names if n in gt]
    if not gt_names:
        return []
    gt_poses = np.array([gt[n] for n in gt_names])
    axes, origin = top_view_axes(gt_poses), gt_poses[0, :3, 3]
    rows = []
    for path, poses in (("ground truth", gt), ("estimate", aligned)):
        shown = [n for n in names if n in poses]
        xy = top_view(np.array([poses[n][:3, 3] for n in shown]), axes, origin)
        rows += [{"frame": index[n], "name": n, "path": path, "x_m": float(x), "y_m": float(y)}
                 for n, (x, y) in zip(shown, xy)]
    return rows


# ---------------------------------------------------------------------------- without ground truth

def scaled_poses(est: dict[str, np.ndarray], scale: float | None) -> dict[str, np.ndarray]:
    """Camera-to-world poses with their positions multiplied by ``scale`` (None: unchanged, model units)."""
    if scale is None or not np.isfinite(scale):
        return {n: np.array(T, dtype=float) for n, T in est.items()}
    out = {}
    for n, T in est.items():
        T = np.array(T, dtype=float)
        T[:3, 3] *= scale
        out[n] = T
    return out


def path_length(names: list[str], poses: dict[str, np.ndarray]) -> float:
    """Length of the camera path through the posed frames of ``names``, in order (NaN: fewer than two)."""
    from evo.core.trajectory import PosePath3D

    shown = [poses[n] for n in names if n in poses]
    return float(PosePath3D(poses_se3=shown).path_length) if len(shown) > 1 else float("nan")


def cross_ate(names: list[str], trajectories: dict[str, dict[str, np.ndarray]], min_frames: int = 3) -> dict:
    """ATE RMSE of each trajectory against each other one, after Sim(3): ``{(reference, other): rmse}``.

    In the reference's units, over the frames both registered; NaN with fewer than ``min_frames``.
    Without ground truth it says how far the variants are from each other: small values mean
    they agree, not that they are right.
    """
    out = {}
    for ref_name, ref in trajectories.items():
        for other_name, other in trajectories.items():
            if other_name == ref_name:
                continue
            common = {n: ref[n] for n in names if n in ref and n in other}
            r = evaluate_trajectory(names, common, other, {"min_frames": max(int(min_frames), 3)})
            out[(ref_name, other_name)] = r["ate_by_alignment"]["sim3"]["rmse"]
    return out


def estimate_top_view_rows(names: list[str], est: dict[str, np.ndarray]) -> list[dict]:
    """Rows ``frame, name, path, x_m, y_m`` of an estimate alone (no ground truth), in its own top view."""
    shown = [n for n in names if n in est]
    if not shown:
        return []
    index = {n: i for i, n in enumerate(names)}
    poses = np.array([est[n] for n in shown])
    xy = top_view(poses[:, :3, 3], top_view_axes(poses), poses[0, :3, 3])
    return [{"frame": index[n], "name": n, "path": "estimate", "x_m": float(x), "y_m": float(y)}
            for n, (x, y) in zip(shown, xy)]
