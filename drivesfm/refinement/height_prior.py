"""Bundle adjustment with a constant camera height: the road holds the model's scale along the route.

A monocular model's scale drifts along a long route (weak parallax, slow turns): the
reprojection error barely changes when a stretch of the model is shrunk or stretched, so
nothing in plain BA holds it. A driving camera, though, is bolted to the car at a fixed
height above the road. Here that rigidity becomes residuals of one joint BA:

1. **Road observations.** A 3D point is a road point when more than ``road_fraction`` of
   its observations fall on road pixels (the road stage's rule and settings:
   :func:`drivesfm.road.road_points`). Each observation of a road point closer to its
   camera than ``max_depth`` camera heights is a road observation.
2. **Each frame's road normal** in its camera's coordinates, fitted (RANSAC, then least
   squares: :func:`drivesfm.road.fit_local_plane`) to its road observations; a frame with
   fewer than ``min_points`` of them, or no plane, has no height residual. The normals
   are parameters (``refine_normals``), held near the route's median normal by
   ``normal_sigma_deg`` (the camera's mounting): fixed at their own fits they carry the
   fits' noise into the cameras' tilt (docs/refinement.md has the comparison).
3. **The height** ``H`` every camera should have above its road: the median of the
   frames' fitted heights, in model units. So the prior says *the camera height is
   constant*, not what it is in metres: the model's overall scale stays where mapping
   put it (the road stage turns it into metres afterwards).
4. **Joint least squares** over all poses (the first image fixed: the gauge) and all 3D
   points (with two or more observations) of

       sum_obs rho_r(|pi(R_i (X_j - c_i)) - x_obs|^2 / sigma_px^2)
     + sum_road rho_h(((n_i . R_i (X_j - c_i) + H) / (height_sigma H))^2)
     + sum_i |n_i - n_median|^2 / normal_sigma^2

   by Levenberg-Marquardt with analytic Jacobians and the Schur complement on the points
   (:mod:`drivesfm.refinement.levenberg`, the featuremetric BA's solver;
   a height residual is a one-row observation of the same camera and point; a frame's
   normal adds 2 parameters to its 6). No scale is fixed: ``H`` holds it.

It runs after the featuremetric BA (``refine.height_prior``; stage ``refine_bundle``), so
its result is the final model: run before it, the featuremetric BA (whose gauge fixes the
scale by two cameras only) gave part of the gain back (KITTI 06: 0.020 m after the height
prior, 0.024-0.029 m after both). It uses the segmentation's road labels and no ground
truth.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Callable, Mapping

import numpy as np

from ..config import boolean, integer, merge, number, optional
from .levenberg import SchurSolver, Step, minimise
from .losses import check_loss, loss_rules, make_loss
from .problem import gather, project, skew, write_back

log = logging.getLogger(__name__)

default_conf: dict[str, Any] = {
    "enabled": True,
    "height_sigma": 0.05,       # spread of a road point's height, as a fraction of the camera height
    "height_loss": {"name": "cauchy", "params": [2.0]},       # on the normalised height residual
    "reprojection_sigma_px": 1.0,
    "reprojection_loss": {"name": "cauchy", "params": [2.0]},  # on the normalised reprojection error
    "refine_normals": True,     # each frame's road normal is a parameter (else fixed at its first fit)
    "normal_sigma_deg": 0.1,    # prior: each frame's normal stays near the route's median normal (null: no prior)
    "max_depth": 15.0,          # road observations farther than this many camera heights are not used
    "min_points": 30,           # fewer road observations: no plane of the frame's own
    "min_frames": 5,            # fewer frames with a road plane: no adjustment
    # frames with road observations but no plane of their own (fewer than min_points, or the
    # fit failed) get height residuals too, their normal starting at the route's median
    # (False: such frames have no height residual)
    "frames_without_plane": True,
    # most runs converge in 24-35 iterations; the slow tail beyond 30 moved ATE by < 0.6 mm
    "max_iterations": 30,
    "function_tolerance": 1.0e-6,
    # from this many pose and normal parameters on, the reduced camera system is solved as a
    # band matrix (levenberg.SchurSolver; null: always dense)
    "banded_min_parameters": 2000,
}
rules = {
    "enabled": boolean(),
    "height_sigma": number(above=0),
    "height_loss": loss_rules,
    "reprojection_sigma_px": number(above=0),
    "reprojection_loss": loss_rules,
    "refine_normals": boolean(),
    "normal_sigma_deg": optional(number(above=0)),
    "max_depth": number(above=0),
    "min_points": integer(min=3),
    "min_frames": integer(min=3),
    "frames_without_plane": boolean(),
    "max_iterations": integer(min=0),
    "function_tolerance": number(min=0),
    "banded_min_parameters": optional(integer(min=1)),
}


def load_conf(conf: Mapping[str, Any] | None = None, where: str = "refine.height_prior") -> Any:
    c = merge(default_conf, conf, where=where, rules=rules)
    check_loss(c.height_loss, f"{where}.height_loss")
    check_loss(c.reprojection_loss, f"{where}.reprojection_loss")
    return c


def _road_flags(rec, pb, labels, road_conf) -> np.ndarray:
    """Per 3D point of ``pb``: whether it is a road point (the road stage's rule)."""
    from .. import road
    from ..cityscapes import train_ids_of

    ids = train_ids_of(road_conf.classes)
    get = labels.__getitem__ if isinstance(labels, Mapping) else labels
    masks = {n: road.road_mask(get(n), ids, int(road_conf.erode)) for n in pb.names}
    pts = road.road_points(rec, masks)
    is_road = pts.is_road(float(road_conf.road_fraction))
    index = np.searchsorted(pts.ids, pb.point_ids)
    return is_road[index]


def _frame_planes(Xc: np.ndarray, img: np.ndarray, n_img: int, road_conf, c) -> tuple[np.ndarray, np.ndarray]:
    """Per image: unit road normal in camera coordinates (NaN: none) and height above the plane."""
    from ..road import fit_local_plane

    normals = np.full((n_img, 3), np.nan)
    heights = np.full(n_img, np.nan)
    up = np.array([0.0, -1.0, 0.0])   # camera vertical: image y points down
    rng = np.random.default_rng(int(road_conf.seed))
    order = np.argsort(img, kind="stable")
    starts = np.searchsorted(img[order], np.arange(n_img + 1))
    for i in range(n_img):
        rows = order[starts[i]:starts[i + 1]]
        if len(rows) < int(c.min_points):
            continue
        plane = fit_local_plane(Xc[rows], np.zeros(3), up, road_conf, rng)
        if "reason" in plane:
            continue
        normals[i], heights[i] = plane["normal"], plane["offset"]
    return normals, heights


def _tangents(N: np.ndarray) -> np.ndarray:
    """(I, 3, 2): two unit vectors orthogonal to each normal (the normal's 2-DOF increment)."""
    a = np.where(np.abs(N[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t1 = np.cross(N, a)
    t1 /= np.maximum(np.linalg.norm(t1, axis=1, keepdims=True), 1e-300)
    t2 = np.cross(N, t1)
    return np.stack([t1, t2], 2)


class _Residuals:
    """Reprojection residuals of all observations and height residuals of the road observations.

    Parameters: rotations ``R``, centres ``cc``, points ``X`` and the frames' road normals
    ``N`` (camera coordinates; rows of frames without a plane unused).
    """

    def __init__(self, pb, road_img, road_pt, height, c):
        self.pb, self.c = pb, c
        self.h_img, self.h_pt = road_img, road_pt
        self.H = float(height)
        self.sig_px = float(c.reprojection_sigma_px)
        self.sig_h = float(c.height_sigma) * self.H
        self.loss_r, self.loss_h = make_loss(c.reprojection_loss), make_loss(c.height_loss)

    def evaluate(self, R, cc, X, N):
        pb = self.pb
        uv, Xc, ok = project(R, cc, pb.intr, X, pb.obs_img, pb.obs_pt, pb.cam_of_image)
        e = np.where(ok[:, None], uv - pb.obs_xy, 0.0) / self.sig_px
        s = np.where(ok, np.einsum("mk,mk->m", e, e), 1e6)   # behind the camera: saturated cost
        rho, drho = self.loss_r(s)
        hXc = np.einsum("mij,mj->mi", R[self.h_img], X[self.h_pt] - cc[self.h_img])
        hr = (np.einsum("mi,mi->m", N[self.h_img], hXc) + self.H) / self.sig_h
        rho_h, drho_h = self.loss_h(hr * hr)
        cost = 0.5 * (float(rho.sum()) + float(rho_h.sum()))
        return cost, (uv, Xc, ok, drho, hXc, hr, drho_h)

    def linearise(self, state, R, N, tangents):
        """Per observation (reprojection, then height as a one-row observation): huv, guv, a_r, a_x.

        Camera-side columns: rotation increment (3), centre (3), normal increment (2; zero
        for reprojections).
        """
        pb = self.pb
        uv, Xc, ok, drho, hXc, hr, drho_h = state
        m = len(uv)
        w = np.where(ok, drho, 0.0) / self.sig_px ** 2
        huv_r = w[:, None, None] * np.eye(2)
        guv_r = w[:, None] * np.where(ok[:, None], uv - pb.obs_xy, 0.0)
        k = pb.intr[pb.cam_of_image[pb.obs_img]]
        z = np.where(ok, Xc[:, 2], 1.0)
        x, y = Xc[:, 0] / z, Xc[:, 1] / z
        zero = np.zeros(m)
        dpi = np.stack([np.stack([k[:, 0] / z, zero, -k[:, 0] * x / z], 1),
                        np.stack([zero, k[:, 1] / z, -k[:, 1] * y / z], 1)], 1)
        ax_r = dpi @ R[pb.obs_img]
        ar_r = np.concatenate([-dpi @ skew(Xc), -ax_r, np.zeros((m, 2, 2))], 2)
        # height residual r = (n . Xc + H) / sig_h; Xc = R (X - c), left rotation increment,
        # n = normalise(n + T delta)
        nrow = N[self.h_img][:, None, :] / self.sig_h                      # (Mh, 1, 3)
        ax_h1 = nrow @ R[self.h_img]                                       # d r / d X
        dn = (hXc[:, None, :] @ tangents[self.h_img]) / self.sig_h         # d r / d delta (Mh, 1, 2)
        ar_h1 = np.concatenate([-nrow @ skew(hXc), -ax_h1, dn], 2)
        mh = len(hr)
        ar_h = np.concatenate([ar_h1, np.zeros((mh, 1, 8))], 1)
        ax_h = np.concatenate([ax_h1, np.zeros((mh, 1, 3))], 1)
        huv_h = np.zeros((mh, 2, 2))
        huv_h[:, 0, 0] = drho_h
        guv_h = np.stack([drho_h * hr, np.zeros(mh)], 1)
        return (np.concatenate([huv_r, huv_h]), np.concatenate([guv_r, guv_h]),
                np.concatenate([ar_r, ar_h]), np.concatenate([ax_r, ax_h]))


@dataclass
class _Layout:
    """Camera-side parameters: ``pose_idx`` (I, 6) and ``normal_idx`` (I, 2), -1 where fixed;
    ``ridx`` (observations, 8) their indices per observation, ``nr`` where fixed."""

    pose_idx: np.ndarray
    normal_idx: np.ndarray
    ridx: np.ndarray
    nr: int

    @property
    def dummy(self) -> int:
        return self.nr


def _layout(n_img: int, obs_img: np.ndarray, h_img: np.ndarray, with_plane: np.ndarray,
            refine_normals: bool) -> _Layout:
    """Poses free except the first image's (no scale gauge: the height prior fixes the scale);
    the normals of the frames with a plane free when ``refine_normals``."""
    pose_idx = np.arange(n_img * 6, dtype=np.int64).reshape(n_img, 6) - 6
    pose_idx[0] = -1
    nr = 6 * (n_img - 1)
    normal_idx = np.full((n_img, 2), -1, np.int64)
    if refine_normals:
        k = int(with_plane.sum())
        normal_idx[with_plane] = nr + np.arange(2 * k).reshape(k, 2)
        nr += 2 * k
    ridx = np.concatenate([np.c_[pose_idx[obs_img], np.full((len(obs_img), 2), -1)],
                           np.c_[pose_idx[h_img], normal_idx[h_img]]])
    return _Layout(pose_idx, normal_idx, np.where(ridx >= 0, ridx, nr), nr)


def _relative_spread(h: np.ndarray) -> float:
    h = h[np.isfinite(h)]
    if len(h) == 0:
        return float("nan")
    med = float(np.median(h))
    return float(1.4826 * np.median(np.abs(h - med)) / med)


class _HeightPriorProblem:
    """The height-prior cost as :func:`drivesfm.refinement.levenberg.minimise` sees it:
    parameters ``(R, cc, X, N)``, plus the normals' prior ``0.5 w_n |n - n_median|^2``."""

    def __init__(self, residuals: _Residuals, layout: _Layout, n_median: np.ndarray, w_n: float,
                 banded_min_size: int | None = None):
        self.residuals, self.layout, self.n_median, self.w_n = residuals, layout, n_median, w_n
        self.obs_pt = np.concatenate([residuals.pb.obs_pt, residuals.h_pt])
        self.solver = SchurSolver(SimpleNamespace(pt=self.obs_pt), layout, len(residuals.pb.point_ids),
                                  banded_min_size)
        self.rows_n = np.flatnonzero(layout.normal_idx[:, 0] >= 0)

    def evaluate(self, params):
        cost, state = self.residuals.evaluate(*params)
        d = params[3][self.rows_n] - self.n_median
        return cost + 0.5 * self.w_n * float((d * d).sum()), state

    def linearise(self, params, state):
        R, _, _, N = params
        tangents = _tangents(N)
        huv, guv, a_r, a_x = self.residuals.linearise(state, R, N, tangents)
        S, g_r, V, g_x, hrx = self.solver.normal_equations(huv, guv, a_r, a_x)
        # the normal prior: 0.5 w_n |n - n_median|^2, d n / d delta = tangents
        idx = self.layout.normal_idx[self.rows_n]
        g_n = self.w_n * np.einsum("kij,ki->kj", tangents[self.rows_n], N[self.rows_n] - self.n_median)
        self.solver.add_diagonal(S, idx.ravel(), self.w_n)
        np.add.at(g_r, idx.ravel(), g_n.ravel())
        return huv, guv, a_r, a_x, S, g_r, V, g_x, hrx, idx, g_n, tangents

    def propose(self, params, state, lin, lam) -> Step | None:
        from scipy.spatial.transform import Rotation

        R, cc, X, N = params
        layout = self.layout
        huv, guv, a_r, a_x, S, g_r, V, g_x, hrx, idx, g_n, tangents = lin
        solved = self.solver.solve(S, g_r, V, g_x, hrx, lam)
        if solved is None:
            return None
        dr, dx = solved
        full = np.concatenate([dr, [0.0]])
        duv = (a_r @ full[layout.ridx][:, :, None])[..., 0] + (a_x @ dx[self.obs_pt][:, :, None])[..., 0]
        d_n = full[idx]
        pred = -(np.einsum("mk,mk->", guv, duv) + 0.5 * np.einsum("mk,mk->", duv, (huv @ duv[:, :, None])[..., 0])
                 + float((g_n * d_n).sum()) + 0.5 * self.w_n * float((d_n * d_n).sum()))
        dp = full[np.where(layout.pose_idx >= 0, layout.pose_idx, layout.dummy)]
        dn = full[np.where(layout.normal_idx >= 0, layout.normal_idx, layout.dummy)]
        N2 = N + (tangents @ dn[:, :, None])[..., 0]
        N2 /= np.linalg.norm(N2, axis=1, keepdims=True)
        cand = (Rotation.from_rotvec(dp[:, :3]).as_matrix() @ R, cc + dp[:, 3:], X + dx, N2)
        return Step(cand, float(pred), float(np.sqrt((dr ** 2).sum() + (dx ** 2).sum())),
                    float(np.sqrt((X ** 2).sum() + (cc ** 2).sum())))


@dataclass
class _RoadSetup:
    """What the adjustment holds the model to: the height residuals' observations, the
    frames' starting normals, the height ``H`` and the route's median normal."""

    road_obs: np.ndarray        # observations (rows of the problem's) of road points
    h_img: np.ndarray           # height residuals: image and point of each
    h_pt: np.ndarray
    used: np.ndarray            # (I,) frames with height residuals
    normals: np.ndarray         # (I, 3) starting normal of each frame
    height: float
    n_median: np.ndarray


def _road_setup(rec, pb, labels, rc, c, stats: dict) -> _RoadSetup | None:
    """Road observations, per-frame planes and the height; None (and ``stats["reason"]``)
    when fewer than ``min_frames`` frames have a plane."""
    n_img = len(pb.image_ids)
    is_road = _road_flags(rec, pb, labels, rc)
    road_obs = np.flatnonzero(is_road[pb.obs_pt])
    Xc = np.einsum("mij,mj->mi", pb.R[pb.obs_img[road_obs]], pb.X[pb.obs_pt[road_obs]] - pb.c[pb.obs_img[road_obs]])
    normals, heights = _frame_planes(Xc, pb.obs_img[road_obs], n_img, rc, c)
    with_plane = np.isfinite(heights)
    stats.update({"num_road_points": int(is_road.sum()), "num_frames_with_plane": int(with_plane.sum())})
    if with_plane.sum() < int(c.min_frames):
        stats["reason"] = f"{int(with_plane.sum())} frames with a road plane (fewer than {int(c.min_frames)})"
        return None
    H = float(np.median(heights[with_plane]))
    n_mean = np.median(normals[with_plane], axis=0)
    n_mean /= np.linalg.norm(n_mean)
    used = with_plane.copy()  # frames with height residuals
    if c.frames_without_plane:
        used |= np.bincount(pb.obs_img[road_obs], minlength=n_img) > 0
    # road observations of the used frames, in front of the camera and near enough
    depth = Xc[:, 2]
    keep = used[pb.obs_img[road_obs]] & (depth > 0) & (depth <= float(c.max_depth) * H)
    h_img, h_pt = pb.obs_img[road_obs][keep], pb.obs_pt[road_obs][keep]
    stats.update({"height": H, "num_height_residuals": int(len(h_img)),
                  "num_frames_with_height_residuals": int(used.sum()),
                  "height_spread_before": _relative_spread(heights)})
    N = np.where(with_plane[:, None], normals, n_mean if c.frames_without_plane else np.array([[0.0, -1.0, 0.0]]))
    return _RoadSetup(road_obs, h_img, h_pt, used, N, H, n_mean)


def height_prior_adjustment(rec, labels: Callable[[str], np.ndarray] | Mapping[str, np.ndarray], conf: Mapping[str, Any] | None,
                            road_conf: Mapping[str, Any] | None = None) -> dict:
    """BA of ``rec`` (in place) with the reprojection error and a constant camera height; statistics.

    ``labels``: image name -> Cityscapes trainId map (a callable or a mapping); ``road_conf``: the road stage's
    settings (``classes``, ``erode``, ``road_fraction``, the plane fit's ``ransac``,
    ``max_tilt_deg``, ``seed``). Returns ``{"applied": False, "reason": ...}`` and leaves
    ``rec`` unchanged when there is not enough road to hold the scale.
    """
    from .. import road

    c = load_conf(conf)
    rc = road.load_conf(road_conf)
    t0 = time.perf_counter()
    if not c.enabled:
        return {"applied": False, "reason": "disabled"}
    pb = gather(rec)
    n_img = len(pb.image_ids)
    stats: dict[str, Any] = {"applied": False, "num_images": n_img, "num_points": int(len(pb.point_ids)),
                             "num_observations": int(len(pb.obs_img))}
    if n_img < 3:
        stats["reason"] = f"{n_img} registered images"
        return stats
    setup = _road_setup(rec, pb, labels, rc, c, stats)
    if setup is None:
        return stats
    residuals = _Residuals(pb, setup.h_img, setup.h_pt, setup.height, c)
    layout = _layout(n_img, pb.obs_img, setup.h_img, setup.used, bool(c.refine_normals))
    w_n = 0.0 if (c.normal_sigma_deg is None or not c.refine_normals) else float(np.radians(c.normal_sigma_deg)) ** -2
    problem = _HeightPriorProblem(residuals, layout, setup.n_median, w_n, c.banded_min_parameters)
    err0 = _reprojection(pb, pb.R, pb.c, pb.X)
    run = minimise(problem, (pb.R.copy(), pb.c.copy(), pb.X.copy(), setup.normals), int(c.max_iterations),
                   float(c.function_tolerance), name="height-prior BA")
    if run.stop != "function_tolerance":   # the result is where the loop stopped, not a minimum
        log.warning("height-prior BA stopped by %s after %d iterations (%d damped systems not "
                    "positive definite)", run.stop, run.iterations, run.failed_solves)
    R, cc, X, _ = run.params
    write_back(rec, pb, R, cc, X, np.arange(len(pb.point_ids)))
    ro = setup.road_obs
    Xc1 = np.einsum("mij,mj->mi", R[pb.obs_img[ro]], X[pb.obs_pt[ro]] - cc[pb.obs_img[ro]])
    _, heights1 = _frame_planes(Xc1, pb.obs_img[ro], n_img, rc, c)
    err1 = _reprojection(pb, R, cc, X)
    stats.update({
        "applied": True,
        "height_spread_after": _relative_spread(heights1),
        "reprojection_error_before_px": err0, "reprojection_error_after_px": err1,
        "initial_cost": run.initial_cost, "final_cost": run.final_cost,
        "iterations": int(run.iterations), "accepted_steps": int(run.accepted_steps),
        "stop": run.stop, "failed_solves": int(run.failed_solves),
        "band_width": problem.solver.band_width,
        "time_s": time.perf_counter() - t0,
    })
    log.info("height-prior BA: %d images, %d height residuals; camera-height spread %.1f %% -> %.1f %%; "
             "reprojection error %.3f -> %.3f px; %d iterations, %.1f s", n_img, len(setup.h_img),
             100 * stats["height_spread_before"], 100 * stats["height_spread_after"], err0, err1,
             stats["iterations"], stats["time_s"])
    return stats


def _reprojection(pb, R, cc, X) -> float:
    uv, _, ok = project(R, cc, pb.intr, X, pb.obs_img, pb.obs_pt, pb.cam_of_image)
    e = np.linalg.norm(uv - pb.obs_xy, axis=1)[ok]
    return float(e.mean()) if len(e) else float("nan")
