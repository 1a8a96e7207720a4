"""Featuremetric bundle adjustment (BA) of a pycolmap reconstruction, after mapping.

Strategy ``feature_reference`` (as Pixel-Perfect SfM): every track gets one
reference feature, the robust mean of the dense features at its 2D observations
(iteratively reweighted with the reference loss, Cauchy by default). Then 3D
points and camera poses (intrinsics too, if asked) minimise

    sum_obs rho(|f_obs(pi(K, R_i (X_j - c_i))) - ref_j|^2)

with ``f_obs`` the interpolated feature patch of the observation's keypoint.

An observation that leaves the interpolable part of its keypoint's patch (or goes
behind the camera) gets the largest cost and no gradient; point steps are shortened
so that, linearised, none does. ``prior_weight`` optionally adds the squared
reprojection error to the keypoints.

Solver: Levenberg-Marquardt with analytic Jacobians, all residuals at once, and the
Schur complement on the points (3x3 blocks), leaving a small dense system in the
camera parameters. Poses are parametrised by a left rotation increment and the
camera centre. Gauge: the first registered image (by name) is fixed, and of the
second one the centre coordinate along which it is farthest from the first
(fixes the scale). Only undistorted pinhole cameras (PINHOLE, SIMPLE_PINHOLE).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..config import choice, integer, merge, number, optional
from .dense import FeaturePatches
from .levenberg import SchurSolver, Step, minimise
from .losses import check_loss, loss_rules, make_loss
from .problem import (Problem, gather, observation_keypoints, observation_mask, project,  # noqa: F401
                      reprojection_errors, skew, write_back)

log = logging.getLogger(__name__)

default_conf: dict[str, Any] = {
    "apply": True,
    "strategy": "feature_reference",
    "loss": {"name": "cauchy", "params": [0.25]},
    "max_iterations": 100,
    "function_tolerance": 1.0e-3,     # stop when a step (or the model) gains < this * cost
    "parameter_tolerance": 1.0e-8,    # Ceres semantics: |dx| <= tol * (|x| + tol)
    "refine_extrinsics": True,
    "refine_intrinsics": False,       # fx, fy, cx, cy (f, cx, cy for SIMPLE_PINHOLE)
    "min_track_length": 2,            # observations with a feature patch
    "prior_weight": 0.01,             # weight of the reprojection error to the keypoints (1/px^2); 0 = pixsfm
    "references": {
        "loss": {"name": "cauchy", "params": [0.25]},
        "iters": 100,
    },
    # from this many camera parameters on, the reduced camera system is solved as a band
    # matrix when its band is narrow (levenberg.SchurSolver; null: always dense)
    "banded_min_parameters": 2000,
}


rules = {
    "strategy": choice("feature_reference"),
    "loss": loss_rules,
    "max_iterations": integer(min=0),
    "function_tolerance": number(min=0),
    "parameter_tolerance": number(min=0),
    "min_track_length": integer(min=2),
    "prior_weight": number(min=0),
    "references": {"loss": loss_rules, "iters": integer(min=1)},
    "banded_min_parameters": optional(integer(min=1)),
}


def load_conf(conf: Mapping[str, Any] | None = None, where: str = "refine.BA") -> Any:
    c = merge(default_conf, conf, where=where, rules=rules)
    check_loss(c.loss, f"{where}.loss")
    check_loss(c.references.loss, f"{where}.references.loss")
    return c


# --------------------------------------------------------------------------------------
# References
# --------------------------------------------------------------------------------------

def robust_mean(f: np.ndarray, group: np.ndarray, num_groups: int, loss_conf, iters: int = 100,
                tol: float = 1e-6) -> np.ndarray:
    """Per group, the mean of ``f`` rows iteratively reweighted with ``rho'(|f - mean|^2)``.

    Groups without rows get zeros.
    """
    loss = make_loss(loss_conf)
    order = np.argsort(group, kind="stable")
    g_sorted = group[order]
    f = f[order].astype(np.float64)
    present, starts = np.unique(g_sorted, return_index=True)

    def wmean(w):
        num = np.add.reduceat(w[:, None] * f, starts, axis=0)
        den = np.add.reduceat(w, starts)
        return num / np.maximum(den, 1e-300)[:, None]

    ref = wmean(np.ones(len(f)))
    row = np.repeat(np.arange(len(present)), np.diff(np.append(starts, len(f))))
    for _ in range(int(iters)):
        r = f - ref[row]
        _, w = loss(np.einsum("mc,mc->m", r, r))
        new = wmean(w)
        delta = np.abs(new - ref).max() if len(new) else 0.0
        ref = new
        if delta < tol:
            break
    out = np.zeros((num_groups, f.shape[1]))
    out[present] = ref
    return out


# --------------------------------------------------------------------------------------
# Bundle adjustment
# --------------------------------------------------------------------------------------

@dataclass
class _Observations:
    """The observations BA uses: with a patch, on points observed by >= min_track_length of them."""

    img: np.ndarray        # (M,) image index
    pt: np.ndarray         # (M,) index into the used points
    patch: np.ndarray      # (M,) patch row
    xy: np.ndarray         # (M, 2) keypoint (COLMAP coords)
    points: np.ndarray     # (P,) indices of the used points into the problem's points

    def __len__(self) -> int:
        return len(self.img)


def _select_observations(pb: Problem, min_track_length: int) -> _Observations:
    use = pb.obs_patch >= 0
    cnt = np.bincount(pb.obs_pt[use], minlength=len(pb.point_ids))
    use &= cnt[pb.obs_pt] >= min_track_length
    pts_used = np.flatnonzero(cnt >= min_track_length)
    pt_map = np.full(len(pb.point_ids), -1, np.int64)
    pt_map[pts_used] = np.arange(len(pts_used))
    return _Observations(pb.obs_img[use], pt_map[pb.obs_pt[use]], pb.obs_patch[use], pb.obs_xy[use],
                         pts_used)


@dataclass
class _Layout:
    """Parameter layout of the reduced (camera) system.

    ``pose_idx`` (I, 6) and ``intr_idx`` (Q, 4): global index of each camera-side
    parameter (rotation 3, centre 3; fx, fy, cx, cy), -1 where fixed; ``ridx``
    (M, nc): per observation the indices of its parameters, ``dummy`` (= ``nr``)
    where fixed. Gauge: the first image is fixed, and the centre coordinate of the
    second along which it is farthest from the first.
    """

    pose_idx: np.ndarray
    intr_idx: np.ndarray
    ridx: np.ndarray
    nr: int

    @property
    def dummy(self) -> int:
        return self.nr


def _parameter_layout(pb: Problem, obs: _Observations, c) -> _Layout:
    n_img, n_cam = len(pb.image_ids), len(pb.camera_ids)
    pose_idx = np.full((n_img, 6), -1, np.int64)
    nr = 0
    if c.refine_extrinsics:
        pose_idx = np.arange(n_img * 6).reshape(n_img, 6).copy()
        pose_idx[0] = -1
        axis = int(np.argmax(np.abs(pb.c[1] - pb.c[0])))
        pose_idx[1, 3 + axis] = -1
        flat = pose_idx.ravel()
        free = flat >= 0
        flat[free] = np.arange(free.sum())
        pose_idx = flat.reshape(n_img, 6)
        nr = int(free.sum())
    intr_idx = np.full((n_cam, 4), -1, np.int64)
    if c.refine_intrinsics:
        for q, model in enumerate(pb.cam_model):
            if model == "PINHOLE":
                intr_idx[q] = nr + np.arange(4)
                nr += 4
            else:  # one focal length: fx and fy share the index
                intr_idx[q] = nr + np.array([0, 0, 1, 2])
                nr += 3
    cols = ([0, 1, 2, 3, 4, 5] if c.refine_extrinsics else []) + \
        ([6, 7, 8, 9] if c.refine_intrinsics else [])
    ridx = np.concatenate([pose_idx[obs.img], intr_idx[pb.cam_of_image[obs.img]]], 1)[:, cols]
    return _Layout(pose_idx, intr_idx, np.where(ridx >= 0, ridx, nr), nr)


class _Residuals:
    """Featuremetric residuals (and the keypoint prior) of the used observations, and their linearisation."""

    def __init__(self, pb: Problem, obs: _Observations, features: FeaturePatches, ref: np.ndarray,
                 loss, prior_weight: float, c):
        self.obs, self.features, self.ref, self.loss = obs, features, ref, loss
        self.cam_of_image, self.mu, self.c = pb.cam_of_image, prior_weight, c

    def evaluate(self, R, cc, intr, Xu):
        """(cost, state) at the given parameters; state feeds :meth:`linearise`."""
        o, mu = self.obs, self.mu
        uv, Xc, ok = project(R, cc, intr, Xu, o.img, o.pt, self.cam_of_image)
        f, df, inside = self.features.interpolate(o.patch, uv)
        r = f.astype(np.float64) - self.ref[o.pt]
        # behind the camera, or beyond the part of the patch that can be interpolated:
        # the largest cost and no gradient, so that a step cannot carry an observation
        # off its keypoint's patch (where the feature would be constant) unnoticed
        ok &= inside
        s = np.einsum("mc,mc->m", r, r)
        s = np.where(ok, s, np.maximum(s, 4.0))   # 4 = largest |f - ref|^2 of unit features
        rho, drho = self.loss(s)
        cost = 0.5 * rho.sum()
        if mu > 0:
            e = np.where(ok[:, None], uv - o.xy, 0.0)
            cost += 0.5 * mu * float((e * e).sum())
        return cost, (uv, Xc, ok, r, df, drho)

    def linearise(self, state, R, intr):
        """Image-space Gauss-Newton blocks (huv, guv) and the projection Jacobians (a_r, a_x)."""
        uv, Xc, ok, r, df, drho = state
        o, mu, c = self.obs, self.mu, self.c
        n_obs = len(o)
        w = np.where(ok, drho, 0.0)
        j0 = np.ascontiguousarray(df[:, :, 0], np.float64)     # (M, C) d f / d u
        j1 = np.ascontiguousarray(df[:, :, 1], np.float64)     # (M, C) d f / d v
        h01 = np.einsum("mc,mc->m", j0, j1)
        huv = w[:, None, None] * np.stack([np.einsum("mc,mc->m", j0, j0), h01,
                                           h01, np.einsum("mc,mc->m", j1, j1)], 1).reshape(-1, 2, 2)
        guv = w[:, None] * np.stack([np.einsum("mc,mc->m", j0, r), np.einsum("mc,mc->m", j1, r)], 1)
        if mu > 0:
            huv = huv + mu * ok[:, None, None] * np.eye(2)
            guv = guv + mu * np.where(ok[:, None], uv - o.xy, 0.0)
        k = intr[self.cam_of_image[o.img]]
        z = np.where(ok, Xc[:, 2], 1.0)
        x, y = Xc[:, 0] / z, Xc[:, 1] / z
        zero = np.zeros(n_obs)
        dpi = np.stack([np.stack([k[:, 0] / z, zero, -k[:, 0] * x / z], 1),
                        np.stack([zero, k[:, 1] / z, -k[:, 1] * y / z], 1)], 1)  # (M,2,3)
        a_x = dpi @ R[o.img]                                    # d uv / d X
        parts = []
        if c.refine_extrinsics:
            parts += [-dpi @ skew(Xc), -a_x]                   # d uv / d (omega, centre)
        if c.refine_intrinsics:
            one = np.ones(n_obs)
            parts.append(np.stack([np.stack([x, zero, one, zero], 1),
                                   np.stack([zero, y, zero, one], 1)], 1))
        a_r = np.concatenate(parts, 2) if parts else np.zeros((n_obs, 2, 0))
        return huv, guv, a_r, a_x


def _apply_step(dr, dx, R, cc, intr, Xu, layout: _Layout, c):
    R2, c2, k2 = R, cc, intr
    full = np.concatenate([dr, [0.0]])
    if c.refine_extrinsics:
        from scipy.spatial.transform import Rotation

        dp = full[np.where(layout.pose_idx >= 0, layout.pose_idx, layout.dummy)]
        R2 = Rotation.from_rotvec(dp[:, :3]).as_matrix() @ R
        c2 = cc + dp[:, 3:]
    if c.refine_intrinsics:
        k2 = intr + full[np.where(layout.intr_idx >= 0, layout.intr_idx, layout.dummy)]
    return R2, c2, k2, Xu + dx


def _shorten_point_steps(dx, duv_r, duv_x, state, obs: _Observations, features: FeaturePatches,
                         n_pts: int):
    """Shorten the step of a point that would carry one of its observations off the patch.

    To 90 % of the way to the edge, linearised: a projection onto the box in which the
    features are defined, instead of a rejected step. Returns the new (dx, duv_x).
    """
    sc_obs = features.scales[obs.patch].astype(np.float64)
    org_obs = features.origins[obs.patch].astype(np.float64)
    lo_loc, hi_loc = (1.0, features.patch_size - 2.0) if features.interpolation == "bicubic" \
        else (0.0, features.patch_size - 1.0)
    uv_now, ok_now = state[0], state[2]
    loc = uv_now * sc_obs - 0.5 - org_obs
    room_hi = (hi_loc - loc) / sc_obs
    room_lo = (loc - lo_loc) / sc_obs
    d = duv_r + duv_x
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(d > 0, room_hi / d, np.where(d < 0, room_lo / -d, np.inf))
    frac = np.where(ok_now[:, None], frac, np.inf).min(1)
    t_pt = np.ones(n_pts)
    np.minimum.at(t_pt, obs.pt, np.clip(0.9 * frac, 0.0, 1.0))
    return dx * t_pt[:, None], duv_x * t_pt[obs.pt, None]


class _FeaturemetricProblem:
    """The featuremetric cost as :func:`drivesfm.refinement.levenberg.minimise` sees it:
    parameters ``(R, cc, intr, Xu)``; point steps shortened to stay on their patches."""

    def __init__(self, residuals: _Residuals, solver: SchurSolver, layout: _Layout, obs: _Observations,
                 features: FeaturePatches, c):
        self.residuals, self.solver, self.layout, self.obs, self.features, self.c = \
            residuals, solver, layout, obs, features, c

    def evaluate(self, params):
        return self.residuals.evaluate(*params)

    def linearise(self, params, state):
        R, _, intr, _ = params
        huv, guv, a_r, a_x = self.residuals.linearise(state, R, intr)
        return (huv, guv, a_r, a_x) + self.solver.normal_equations(huv, guv, a_r, a_x)

    def propose(self, params, state, lin, lam) -> Step | None:
        R, cc, intr, Xu = params
        huv, guv, a_r, a_x, S, g_r, V, g_x, hrx = lin
        solved = self.solver.solve(S, g_r, V, g_x, hrx, lam)
        if solved is None:
            return None
        dr, dx = solved
        full = np.concatenate([dr, [0.0]])
        duv_r = (a_r @ full[self.layout.ridx][:, :, None])[..., 0]
        duv_x = (a_x @ dx[self.obs.pt][:, :, None])[..., 0]
        dx, duv_x = _shorten_point_steps(dx, duv_r, duv_x, state, self.obs, self.features, len(Xu))
        # decrease predicted by the Gauss-Newton model, from the image-space linearisation
        duv = duv_r + duv_x
        quad = np.einsum("mk,mk->", duv, (huv @ duv[:, :, None])[..., 0])
        pred = -(np.einsum("mk,mk->", guv, duv) + 0.5 * quad)
        return Step(_apply_step(dr, dx, R, cc, intr, Xu, self.layout, self.c), float(pred),
                    float(np.sqrt((dr ** 2).sum() + (dx ** 2).sum())),
                    float(np.sqrt((Xu ** 2).sum() + (cc ** 2).sum())))


def bundle_adjustment(rec, features: FeaturePatches, conf: Mapping[str, Any] | None = None) -> dict:
    """Featuremetric BA of ``rec`` in place; returns statistics.

    ``features`` must hold patches for the 2D points that observe 3D points (see
    :func:`drivesfm.refinement.refine_reconstruction`, which extracts them). Poses and
    points (and intrinsics if ``refine_intrinsics``) are written back into ``rec``.
    """
    c = load_conf(conf)
    t0 = time.perf_counter()
    pb = gather(rec, features)
    uv0, _, ok0 = project(pb.R, pb.c, pb.intr, pb.X, pb.obs_img, pb.obs_pt, pb.cam_of_image)
    err0 = np.linalg.norm(uv0 - pb.obs_xy, axis=1)[ok0]
    stats = {"num_images": len(pb.image_ids), "num_points": int(len(pb.point_ids)),
             "num_observations": int(len(pb.obs_img)),
             "reprojection_error_before_px": float(err0.mean()) if len(err0) else float("nan")}
    obs = _select_observations(pb, int(c.min_track_length))
    n_obs, n_pts, n_img = len(obs), len(obs.points), len(pb.image_ids)
    stats["num_observations_used"] = int(n_obs)
    stats["num_points_used"] = int(n_pts)
    if n_obs == 0 or n_img < 2:
        stats.update({"reprojection_error_after_px": stats["reprojection_error_before_px"],
                      "iterations": 0, "initial_cost": 0.0, "final_cost": 0.0,
                      "time_s": time.perf_counter() - t0})
        return stats

    # reference features: robust mean at the keypoint observations
    t_ref = time.perf_counter()
    f_obs, _, _ = features.interpolate(obs.patch, obs.xy, grad=False)
    ref = robust_mean(f_obs, obs.pt, n_pts, c.references.loss, int(c.references.iters), tol=1e-4)
    stats["reference_time_s"] = time.perf_counter() - t_ref

    layout = _parameter_layout(pb, obs, c)
    residuals = _Residuals(pb, obs, features, ref, make_loss(c.loss), float(c.prior_weight), c)
    solver = SchurSolver(obs, layout, n_pts, c.banded_min_parameters)
    problem = _FeaturemetricProblem(residuals, solver, layout, obs, features, c)
    X = pb.X.copy()
    run = minimise(problem, (pb.R.copy(), pb.c.copy(), pb.intr.copy(), X[obs.points].copy()),
                   int(c.max_iterations), float(c.function_tolerance), float(c.parameter_tolerance), name="BA")
    R, cc, intr, Xu = run.params

    X[obs.points] = Xu
    write_back(rec, pb, R, cc, X, obs.points, intr=intr if c.refine_intrinsics else None,
               poses=bool(c.refine_extrinsics))
    uv1, _, ok1 = project(R, cc, intr, X, pb.obs_img, pb.obs_pt, pb.cam_of_image)
    err1 = np.linalg.norm(uv1 - pb.obs_xy, axis=1)[ok1]
    stats.update({
        "reprojection_error_after_px": float(err1.mean()) if len(err1) else float("nan"),
        "median_reprojection_error_before_px": float(np.median(err0)) if len(err0) else float("nan"),
        "median_reprojection_error_after_px": float(np.median(err1)) if len(err1) else float("nan"),
        "num_observations_off_patch": int((~run.state[2]).sum()),   # ignored by the cost
        "num_observations_behind_camera": int((~ok1).sum()),
        "initial_cost": float(run.initial_cost), "final_cost": float(run.final_cost),
        "iterations": int(run.iterations), "accepted_steps": run.accepted_steps,
        "stop": run.stop, "failed_solves": int(run.failed_solves),
        "band_width": solver.band_width,
        "time_s": time.perf_counter() - t0,
    })
    log.info("BA: %d images, %d points, %d obs; reprojection error %.3f -> %.3f px; "
             "cost %.4g -> %.4g; %d iterations, %.2f s", n_img, n_pts, n_obs,
             stats["reprojection_error_before_px"], stats["reprojection_error_after_px"],
             run.initial_cost, run.final_cost, stats["iterations"], stats["time_s"])
    return stats
