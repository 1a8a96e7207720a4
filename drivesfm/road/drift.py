"""Scale-drift correction of the camera path from the camera's height above the road, frame by frame.

A monocular model's scale drifts along the route (slow turns, weak parallax). The
road stage (:mod:`drivesfm.road`) turns the known mounting height into one metric
scale for the whole model; here the same prior is applied locally:

1. **Local height.** Frame ``k``'s road plane is fitted to the road points that the
   frames ``k - window`` .. ``k + window`` observe (their tracks, not the nearest
   camera): those points were triangulated from these very frames, so their scale
   is the frames' own. (Points assigned to their nearest camera, as the road stage's
   planes are, were seen from frames about 10 to 15 frames earlier, so a height from
   them lags the drift by that much.) The plane fit is the road stage's
   (:func:`drivesfm.road.planes.fit_local_plane`: RANSAC then least squares, its thresholds,
   tilt limit and seed); fewer than ``min_points`` observed road points: no local height.
2. **Level.** These planes lie mostly ahead of the camera, so their heights are
   extrapolated back under it and carry a small common bias; their level is set to
   the road stage's planes under the camera: each local height is multiplied by the
   median ratio of the road stage's height to the local one over the frames that
   have both (``level`` in the summary).
3. **Smoothing.** The per-frame scale ``camera_height / local height`` (metres per
   model unit) is smoothed in log space by regularised robust least squares:
   ``sum_k huber(x_k - log s_k) + smoothness * sum_k (x_{k+1} - x_k)^2
   + prior * sum_k (x_k - log s_road)^2``, solved by iteratively reweighted least
   squares (``iterations``) with the Huber threshold ``huber`` (a fraction of the
   scale). Frames without a local height have no data term: their scale follows
   from their neighbours, and the weak ``prior`` pulls it towards the road stage's
   global scale far from any measurement; a route with fewer than ``min_frames``
   local heights keeps the global scale everywhere.
4. **Re-integration.** Each step between consecutive registered cameras is scaled
   by the mean of its ends' scales and the steps are chained from the first camera
   (at the global scale); rotations are unchanged. The result is the corrected
   camera path in metres, in the model's frame.

It uses the camera-height prior and no ground truth. The SfM trajectory stays the
primary result; this is an additional, clearly labelled estimate.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import boolean, integer, number

default_conf = {
    "enabled": True,
    "window": 5,          # frames each side whose observed road points fit a frame's local plane
    "min_points": 30,     # fewer observed road points: that frame has no local height
    "min_frames": 5,      # fewer frames with a local height (and a road-stage height): no correction
    "smoothness": 200.0,  # weight of the squared log-scale change between consecutive frames
    "huber": 0.03,        # robust threshold on the log scale (about 3 %)
    "prior": 0.001,       # weight pulling each frame's log scale to the road stage's global scale
    "iterations": 10,     # reweighting rounds of the robust fit
}
rules = {
    "enabled": boolean(),
    "window": integer(min=0),
    "min_points": integer(min=3),  # a plane needs three points
    "min_frames": integer(min=1),
    "smoothness": number(min=0),
    "huber": number(above=0),
    "prior": number(above=0),      # keeps the system definite where no frame has a height
    "iterations": integer(min=1),
}


@dataclass
class DriftResult:
    """Per registered frame (in sequence order) the local height, the smoothed scale and the corrected
    camera centre (metres); ``applied`` False with a ``reason`` when every frame kept the global scale
    (the path is then the model's at that scale)."""

    names: list[str]
    local_points: np.ndarray   # (F,) road points observed by the frame's window
    local_height: np.ndarray   # (F,) model units, NaN where none (after the level)
    scale: np.ndarray          # (F,) metres per model unit used for the frame
    centres_m: np.ndarray      # (F, 3) corrected camera centres (metres, model frame)
    R: np.ndarray              # (F, 3, 3) the model's camera-to-world rotations (unchanged)
    global_scale: float
    applied: bool
    reason: str | None = None
    stats: dict = field(default_factory=dict)

    def poses(self) -> dict[str, np.ndarray]:
        """The corrected camera-to-world poses: the model's rotations, the corrected centres (metres)."""
        out = {}
        for k, name in enumerate(self.names):
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = self.R[k], self.centres_m[k]
            out[name] = T
        return out

    def summary(self, conf) -> dict:
        has = np.isfinite(self.local_height)
        rel = self.scale / self.global_scale if len(self.scale) else np.zeros(0)
        return {"applied": self.applied, "reason": self.reason, "num_frames": len(self.names),
                "num_frames_with_local_height": int(has.sum()),
                "num_frames_without_local_height": int((~has).sum()),
                "global_scale": self.global_scale,
                "scale_min_rel": float(rel.min()) if len(rel) else None,
                "scale_max_rel": float(rel.max()) if len(rel) else None,
                **self.stats, "config": {k: conf[k] for k in default_conf}}


def observed_road_points(rec, names: list[str], point_ids: np.ndarray, is_road: np.ndarray) -> list[np.ndarray]:
    """Per frame of ``names`` the indices (into ``point_ids``) of the road points it observes, sorted."""
    road_ids = point_ids[is_road]
    by_name = {img.name: img for img in rec.images.values() if img.has_pose}
    out = []
    for name in names:
        ids = np.array(sorted({p.point3D_id for p in by_name[name].get_observation_points2D()}), dtype=np.int64)
        ids = ids[np.isin(ids, road_ids)]
        out.append(np.searchsorted(point_ids, ids))
    return out


def local_heights(frames, observed: list[np.ndarray], xyz: np.ndarray, road_conf, conf,
                  fit_plane) -> tuple[np.ndarray, np.ndarray]:
    """(height (F,) model units or NaN, observed road points (F,)) of each registered frame above the
    plane through the road points its window observes (``fit_plane``: :func:`.planes.fit_local_plane`)."""
    w, F = int(conf.window), len(frames.names)
    heights, counts = np.full(F, np.nan), np.zeros(F, np.int64)
    for k in range(F):
        idx = np.unique(np.concatenate(observed[max(0, k - w):k + w + 1])) if F else np.zeros(0, np.int64)
        counts[k] = len(idx)
        if len(idx) < int(conf.min_points):
            continue
        plane = fit_plane(xyz[idx], frames.centres[k], frames.up[k], road_conf,
                          np.random.default_rng([int(road_conf.seed), k]))
        if "reason" not in plane:
            heights[k] = plane["height"]
    return heights, counts


def smooth_scale(per_frame: np.ndarray, global_scale: float, smoothness: float, huber: float, prior: float,
                 iterations: int = 10) -> np.ndarray:
    """Robust, regularised per-frame scale (see the module doc, step 3); NaN entries have no data term."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    n = len(per_frame)
    if n == 0:
        return np.zeros(0)
    ok = np.isfinite(per_frame) & (per_frame > 0)
    y = np.log(np.where(ok, per_frame, 1.0))
    y0 = np.log(global_scale)
    if n > 1:
        D = sp.diags([-np.ones(n - 1), np.ones(n - 1)], [0, 1], shape=(n - 1, n))
        P = float(smoothness) * (D.T @ D)
    else:
        P = sp.csr_matrix((1, 1))
    w = ok.astype(float)
    x = np.full(n, y0)
    for _ in range(int(iterations)):
        A = (sp.diags(w + float(prior)) + P).tocsc()
        x = np.atleast_1d(spsolve(A, w * y + float(prior) * y0))
        r = np.abs(x - y)
        w = np.where(ok, np.where(r <= huber, 1.0, huber / np.maximum(r, 1e-12)), 0.0)
    return np.exp(x)


def integrate(centres: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Camera centres re-chained with per-frame scales: each step times its ends' mean scale, from the
    first camera at its own scale (metres)."""
    centres = np.asarray(centres, float).reshape(-1, 3)
    if not len(centres):
        return centres.copy()
    steps = np.diff(centres, axis=0) * (0.5 * (scale[1:] + scale[:-1]))[:, None]
    return np.vstack([centres[:1] * scale[0], centres[:1] * scale[0] + np.cumsum(steps, axis=0)])


def correct(frames, road_heights: np.ndarray, heights: np.ndarray, counts: np.ndarray, camera_height: float,
            global_scale: float, conf) -> DriftResult:
    """The drift-corrected path from the local heights (``heights``, model units, NaN where none) and the
    road stage's heights under the cameras (``road_heights``, for the level) at ``global_scale``."""
    F = len(frames.names)
    flat = np.full(F, float(global_scale))

    def kept(reason: str) -> DriftResult:
        return DriftResult(list(frames.names), counts, np.full(F, np.nan), flat,
                           integrate(frames.centres, flat), frames.R, float(global_scale), False, reason)

    both = np.isfinite(heights) & np.isfinite(road_heights)
    if both.sum() < int(conf.min_frames):
        out = kept(f"{int(both.sum())} frames with a local road height (min {int(conf.min_frames)}): "
                   "the global scale is kept")
        out.local_height = heights
        return out
    level = float(np.median(road_heights[both] / heights[both]))
    levelled = heights * level
    scale = smooth_scale(camera_height / levelled, global_scale, float(conf.smoothness), float(conf.huber),
                         float(conf.prior), int(conf.iterations))
    has = np.isfinite(levelled)
    resid = np.log(camera_height / levelled[has]) - np.log(scale[has])
    stats = {"level": level, "residual_spread_pct": float(100 * 1.4826 * np.median(np.abs(resid)))}
    return DriftResult(list(frames.names), counts, levelled, scale, integrate(frames.centres, scale),
                       frames.R, float(global_scale), True, None, stats)
