"""Metric scale from the road and the camera's mounting height, and the dense road surface.

A monocular model has no scale, but a driving camera sits at a fixed, published
height above the road, and the semantic labels say where the road is:

1. **Road points.** A 3D point of the final model is a road point when more than
   ``road_fraction`` of its observations fall on road pixels (Cityscapes ``classes``,
   the label mask shrunk by ``erode`` pixels so that curbs, car bottoms and label
   edges do not count).
2. **Local planes.** Each road point belongs to its nearest registered camera. The
   plane under frame ``i`` is fitted to the road points of the frames ``i - window``
   .. ``i + window`` (registered frames in sequence order), so hills and cambers
   do not break it: RANSAC (all hypotheses at once, vectorised), then least squares
   on the inliers, twice. Distances are relative to the camera height, so no
   threshold depends on the model's arbitrary unit. The plane's normal must lie
   within ``max_tilt_deg`` of the camera's vertical.
3. **Camera height** above its local plane per registered frame (model units); each
   frame's scale is ``camera_height`` / its height. The model's **scale** (``scale_method``)
   is ``median``: ``camera_height`` / the median height, or ``trajectory`` (default): the
   scale that best maps the camera path onto the path re-scaled frame by frame with
   those scales (:func:`trajectory_scale`), which stays right when the model's scale
   drifts along the route. Both are reported, with the robust spread of the per-frame
   scales (1.4826 MAD, and the interquartile range) as the uncertainty.
   A frame without road pixels or with too few road points gets no height, a model
   with too few road points or frames gets no scale; each says why.
4. **Scale drift** (with a scale, ``drift.enabled``): the camera height frame by frame, from the
   road points each frame's neighbours observe, smoothed, re-scales the steps of the camera
   path into a drift-corrected metric trajectory (:mod:`drivesfm.scale_drift`).
5. **Road surface** (with a scale only): each frame's road pixels are intersected
   with its local plane (rays within ``surface.min_range_m`` .. ``max_range_m`` of the
   camera's foot point) and mosaicked top-down on a ``surface.resolution_m`` grid,
   keeping per cell the sample seen from closest. The result is an orthophoto in
   metres and the same cells as a 3D point cloud in the model frame scaled to metres.

Everything here is deterministic for a given ``seed``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import cv2
import numpy as np

from . import scale_drift
from .artifacts import ROAD_COLUMNS
from .cityscapes import class_names, train_ids_of
from .config import ConfigError, boolean, choice, integer, merge, number
from .io import InputError

default_conf = {
    "classes": ["road"],      # Cityscapes classes of the road surface; add "sidewalk" to use it too
    "erode": 2,               # pixels: the road mask is shrunk by this before observations are tested
    "road_fraction": 0.5,     # a road point has more than this fraction of its observations on road
    "window": 10,             # frames each side of a frame whose road points fit its plane
    "min_points": 30,         # fewer road points in a window: no plane for that frame
    "ransac": {
        "iterations": 300,
        "threshold": 0.05,    # inlier distance, as a fraction of the camera's height above the plane
        "min_inlier_ratio": 0.5,
    },
    "max_tilt_deg": 20.0,     # angle between plane normal and camera vertical (-y axis)
    "min_frames": 5,          # fewer frames with a height: no scale
    "scale_method": "trajectory",  # trajectory: fit the path re-scaled frame by frame; median: of the heights
    "min_road_points": 100,   # fewer road points in the whole model: no scale
    "seed": 0,
    "surface": {
        "enabled": True,
        "resolution_m": 0.05,  # orthophoto cell size
        "min_range_m": 2.0,    # ground distance from the camera's foot point
        "max_range_m": 20.0,
        "stride": 1,           # use every stride-th road pixel (rows and columns)
    },
    "drift": scale_drift.default_conf,  # local scale from the camera height, drift-corrected path
}
rules = {
    "classes": class_names(min_len=1),
    "erode": integer(min=0),
    "road_fraction": number(min=0, max=1),
    "window": integer(min=0),
    "min_points": integer(min=3),  # a plane needs three points
    "ransac": {
        "iterations": integer(min=1),
        "threshold": number(above=0),
        "min_inlier_ratio": number(min=0, max=1),
    },
    "max_tilt_deg": number(min=0, max=90),
    "min_frames": integer(min=1),
    "scale_method": choice("trajectory", "median"),
    "min_road_points": integer(min=0),
    "seed": integer(min=0),
    "surface": {
        "enabled": boolean(),
        "resolution_m": number(above=0),
        "min_range_m": number(min=0),
        "max_range_m": number(above=0),
        "stride": integer(min=1),
    },
    "drift": scale_drift.rules,
}


def load_conf(conf=None, where: str = "road"):
    """The road config merged with :data:`default_conf` and checked (ranges: min < max)."""
    c = merge(default_conf, conf, where=where, rules=rules)
    if c.surface.max_range_m <= c.surface.min_range_m:
        raise ConfigError(f"{where}.surface.max_range_m: {c.surface.max_range_m} is not above "
                          f"{where}.surface.min_range_m = {c.surface.min_range_m}")
    return c


@dataclass
class RoadPoints:
    """The 3D points of a model with their road vote."""

    ids: np.ndarray            # (P,) point3D ids
    xyz: np.ndarray            # (P, 3)
    num_obs: np.ndarray        # (P,) observations in registered images
    road_fraction: np.ndarray  # (P,) fraction of those on road pixels

    def is_road(self, fraction: float) -> np.ndarray:
        return self.road_fraction > fraction


@dataclass
class Frames:
    """Registered frames in sequence (name) order."""

    names: list[str]
    centres: np.ndarray  # (F, 3) camera centres in the model frame
    R: np.ndarray        # (F, 3, 3) camera-to-world rotations
    up: np.ndarray       # (F, 3) the camera's vertical (-y axis) in the model frame

    @classmethod
    def from_reconstruction(cls, rec) -> "Frames":
        items = sorted((img.name, img) for img in rec.images.values() if img.has_pose)
        names = [n for n, _ in items]
        R = np.array([img.cam_from_world().rotation.matrix().T for _, img in items]).reshape(-1, 3, 3)
        centres = np.array([img.projection_center() for _, img in items]).reshape(-1, 3)
        return cls(names, centres, R, -R[:, :, 1])


def unregistered_row(name: str) -> dict:
    """A frame's row of the per-frame table before (or without) registration."""
    return {"name": name, "registered": False, "road_pixels": 0, "window_points": 0, "inliers": 0,
            "height": None, "tilt_deg": None, "kind": "not registered", "reason": "not registered"}


#: Why a frame has no camera height (``kind`` in the per-frame table).
FRAME_KINDS = ("not registered", "no road pixels", "few road points", "no plane", "tilted plane",
               "camera below plane")


@dataclass
class RoadResult:
    """Everything the road analysis found; ``scale`` is None with a ``reason`` when there is none."""

    camera_height: float | None        # None: not known (dataset.camera_height null), no metric scale
    frames: list[dict]                 # per frame in sequence order (registered or not)
    num_points: int                    # 3D points in the model
    num_road_points: int
    scale: float | None = None
    reason: str | None = None
    stats: dict = field(default_factory=dict)
    surface: "Surface | None" = None
    surface_reason: str | None = None
    drift: "scale_drift.DriftResult | None" = None  # the drift-corrected path (None: not computed)
    drift_summary: dict = field(default_factory=lambda: {"applied": False, "reason": "not computed"})

    @classmethod
    def without_model(cls, names: list[str], camera_height: float, reason: str = "no reconstruction"):
        """The result for a variant whose mapping failed: no frame, no scale."""
        return cls(check_camera_height(camera_height, allow_none=True), [unregistered_row(n) for n in names],
                   0, 0, reason=reason, surface_reason="no scale",
                   drift_summary={"applied": False, "reason": "no scale"})

    def frames_table(self) -> list[dict]:
        """One row per frame with every column of ``frames.csv`` (:data:`drivesfm.artifacts.ROAD_COLUMNS`;
        None where not applicable)."""
        return [{c: f.get(c) for c in ROAD_COLUMNS} for f in self.frames]

    def summary(self) -> dict:
        """JSON-ready summary (without the per-frame table and the surface arrays)."""
        out = {"camera_height_m": self.camera_height, "scale": self.scale, "reason": self.reason,
               "num_points3D": self.num_points, "num_road_points": self.num_road_points,
               "num_frames": len(self.frames),
               "num_registered": sum(f["registered"] for f in self.frames),
               "num_frames_with_height": sum(f["height"] is not None for f in self.frames),
               **self.stats}
        kinds = [f["kind"] for f in self.frames if f["height"] is None]
        out["frames_without_height"] = {k: kinds.count(k) for k in FRAME_KINDS if k in kinds}
        out["surface"] = self.surface.describe() if self.surface is not None else None
        out["surface_reason"] = self.surface_reason
        out["drift"] = self.drift_summary
        return out

    def drift_poses(self) -> dict[str, np.ndarray]:
        """The drift-corrected camera-to-world poses in metres (model frame): at the global road scale
        where too few frames have a local height; empty without a road scale or with the correction off."""
        return self.drift.poses() if self.drift is not None else {}


#: The road stage's reason for no scale when the camera height is not known.
NO_CAMERA_HEIGHT = "dataset.camera_height not set: metric scale unknown (model units)"


def check_camera_height(value, allow_none: bool = False) -> float | None:
    """The known camera height in metres; ConfigError naming the key when it is missing or not positive.

    ``allow_none``: None passes (a user's own drive whose camera height is not known)."""
    if value is None and allow_none:
        return None
    try:
        height = float(value)
    except (TypeError, ValueError):
        height = math.nan
    if not height > 0:
        raise ConfigError(f"dataset.camera_height must be a positive number of metres, got {value!r}")
    return height


def road_mask(labels: np.ndarray, train_ids: np.ndarray, erode: int) -> np.ndarray:
    """Boolean road mask of a trainId map, shrunk by ``erode`` pixels (disc)."""
    mask = np.isin(labels, train_ids)
    if erode > 0 and mask.any():
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * erode + 1, 2 * erode + 1))
        mask = cv2.erode(mask.astype(np.uint8), kernel, borderType=cv2.BORDER_REPLICATE) > 0
    return mask


def road_points(rec, masks: dict[str, np.ndarray]) -> RoadPoints:
    """Each 3D point's fraction of observations (in registered images) on the given road masks.

    ``masks``: image name -> boolean road mask; keypoints are in COLMAP coordinates
    (pixel centres at +0.5), so pixel (row, col) = floor(y), floor(x).
    """
    obs_ids, obs_road = [], []
    for img in rec.images.values():
        if not img.has_pose:
            continue
        pts = img.get_observation_points2D()
        if len(pts) == 0:
            continue
        xy = np.array([p.xy for p in pts], dtype=np.float64).reshape(-1, 2)
        ids = np.array([p.point3D_id for p in pts], dtype=np.int64)
        mask = masks[img.name]
        col = np.clip(np.floor(xy[:, 0]).astype(np.int64), 0, mask.shape[1] - 1)
        row = np.clip(np.floor(xy[:, 1]).astype(np.int64), 0, mask.shape[0] - 1)
        obs_ids.append(ids)
        obs_road.append(mask[row, col])
    point_ids = np.array(sorted(rec.point3D_ids()), dtype=np.int64)
    xyz = np.array([rec.points3D[int(i)].xyz for i in point_ids], dtype=np.float64).reshape(-1, 3)
    if not obs_ids:
        zeros = np.zeros(len(point_ids))
        return RoadPoints(point_ids, xyz, zeros.astype(np.int64), zeros)
    ids = np.concatenate(obs_ids)
    on = np.concatenate(obs_road).astype(np.float64)
    index = np.searchsorted(point_ids, ids)
    num = np.bincount(index, minlength=len(point_ids))
    road = np.bincount(index, weights=on, minlength=len(point_ids))
    fraction = np.divide(road, num, out=np.zeros(len(point_ids)), where=num > 0)
    return RoadPoints(point_ids, xyz, num, fraction)


def fit_plane_lsq(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane (unit normal n, offset d with n.x + d = 0) through points."""
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    n = vt[2]
    return n, float(-n @ centroid)


def _oriented(n: np.ndarray, d: float, up: np.ndarray) -> tuple[np.ndarray, float]:
    return (n, d) if n @ up >= 0 else (-n, -d)


def fit_local_plane(points: np.ndarray, centre: np.ndarray, up: np.ndarray, conf,
                    rng: np.random.Generator) -> dict:
    """Robust plane under a camera: RANSAC (vectorised), then least squares on the inliers.

    Inliers are points closer to the plane than ``ransac.threshold`` times the
    camera's height above it. Returns a dict with ``normal``, ``offset``,
    ``height`` (model units) and counts, or ``reason`` when no plane is accepted.
    """
    rc = conf.ransac
    m = len(points)
    cos_tilt = math.cos(math.radians(conf.max_tilt_deg))
    sample = rng.integers(0, m, size=(int(rc.iterations), 3))
    p0, p1, p2 = points[sample[:, 0]], points[sample[:, 1]], points[sample[:, 2]]
    normals = np.cross(p1 - p0, p2 - p0)
    length = np.linalg.norm(normals, axis=1)
    ok = length > 1e-12
    normals = np.divide(normals, length[:, None], out=np.zeros_like(normals), where=ok[:, None])
    normals *= np.where(normals @ up < 0, -1.0, 1.0)[:, None]
    offsets = -np.einsum("ij,ij->i", normals, p0)
    heights = normals @ centre + offsets
    ok &= (normals @ up >= cos_tilt) & (heights > 0)
    if not ok.any():
        return {"kind": "no plane", "reason": f"no plane hypothesis within {conf.max_tilt_deg:g} deg of the "
                                              f"camera vertical below the camera"}
    dist = np.abs(points @ normals[ok].T + offsets[ok])  # (m, hypotheses)
    counts = (dist <= float(rc.threshold) * heights[ok]).sum(axis=0)
    best = int(np.argmax(counts))
    inliers = dist[:, best] <= float(rc.threshold) * heights[ok][best]
    n, d = normals[ok][best], offsets[ok][best]
    for _ in range(2):
        if inliers.sum() < 3:
            break
        n, d = _oriented(*fit_plane_lsq(points[inliers]), up)
        h = float(n @ centre + d)
        if h <= 0:
            return {"kind": "camera below plane", "reason": "camera below the fitted road plane"}
        inliers = np.abs(points @ n + d) <= float(rc.threshold) * h
    h = float(n @ centre + d)
    num_in = int(inliers.sum())
    tilt = math.degrees(math.acos(float(np.clip(n @ up, -1.0, 1.0))))
    out = {"normal": n, "offset": d, "height": h, "num_inliers": num_in, "inlier_ratio": num_in / m,
           "tilt_deg": tilt,
           "residual_rel": float(np.sqrt(np.mean((points[inliers] @ n + d) ** 2)) / h) if num_in else math.nan}
    if num_in / m < float(rc.min_inlier_ratio):
        out["kind"], out["reason"] = "no plane", (f"no dominant plane: {num_in} of {m} road points within "
                                                  f"{100 * float(rc.threshold):g} % of the camera height")
    elif tilt > conf.max_tilt_deg:
        out["kind"], out["reason"] = "tilted plane", f"plane tilted {tilt:.1f} deg from the camera vertical"
    elif h <= 0:
        out["kind"], out["reason"] = "camera below plane", "camera below the fitted road plane"
    return out


def robust_scale(heights: np.ndarray, camera_height: float) -> dict:
    """scale = known height / median height, and the spread of the per-frame scales."""
    median = float(np.median(heights))
    per_frame = camera_height / heights
    mad = float(np.median(np.abs(per_frame - np.median(per_frame))))
    q25, q75 = (float(q) for q in np.percentile(per_frame, [25, 75]))
    scale = camera_height / median
    return {"scale_median": scale, "median_height": median,
            "scale_mad_std": 1.4826 * mad, "scale_spread_pct": 100 * 1.4826 * mad / scale,
            "scale_q25": q25, "scale_q75": q75}


def trajectory_scale(centres: np.ndarray, per_frame: np.ndarray, smooth: int) -> float | None:
    """The scale that best maps the model's camera path onto the path re-scaled frame by frame.

    ``centres``: (F, 3) camera centres in path order; ``per_frame``: (F,) metres per model
    unit from each frame's height (NaN where it has none: interpolated along the path),
    median-filtered over ``smooth`` frames. Each step between consecutive cameras is scaled
    by its ends' mean and the steps are chained into a metric path; Umeyama's Sim(3) from
    the model path to it (evo) gives the scale. A monocular model's scale drifts along the
    route: this is the one scale that puts the cameras where the road says they are, in the
    least-squares sense, which the median of the per-frame scales is not. None when the path
    has no extent or no frame has a scale.
    """
    from evo.core.geometry import umeyama_alignment
    from scipy.ndimage import median_filter

    ok = np.isfinite(per_frame)
    if len(centres) < 2 or not ok.any() or np.ptp(centres, axis=0).max() <= 0:
        return None
    index = np.arange(len(per_frame))
    s = median_filter(np.interp(index, index[ok], per_frame[ok]), size=max(int(smooth), 1), mode="nearest")
    steps = np.diff(centres, axis=0) * (0.5 * (s[1:] + s[:-1]))[:, None]
    metric = np.vstack([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
    _, _, scale = umeyama_alignment(centres.T, metric.T, True)
    return float(scale) if np.isfinite(scale) and scale > 0 else None


def local_planes(frames: Frames, road_xyz: np.ndarray, rows: dict[str, dict], conf) -> dict:
    """The road plane under every registered frame that has one: name -> (normal, offset, height).

    Each road point belongs to its nearest camera; frame k's plane is fitted to the points
    of frames k - window .. k + window. ``rows[name]`` (the per-frame table, with
    ``road_pixels``) is filled with counts, the height, or the kind and reason of its absence.
    """
    from scipy.spatial import cKDTree

    planes: dict[str, tuple[np.ndarray, float, float]] = {}
    if not len(road_xyz):
        for name in frames.names:
            rows[name]["kind"], rows[name]["reason"] = (
                ("no road pixels", "no road pixels in the frame") if rows[name]["road_pixels"] == 0
                else ("few road points", "no road points in the model"))
        return planes
    nearest = cKDTree(frames.centres).query(road_xyz)[1]
    order = np.argsort(nearest, kind="stable")
    sorted_nearest = nearest[order]
    w, min_points = int(conf.window), int(conf.min_points)
    for k, name in enumerate(frames.names):
        row = rows[name]
        if row["road_pixels"] == 0:
            row["kind"], row["reason"] = "no road pixels", "no road pixels in the frame"
            continue
        lo, hi = np.searchsorted(sorted_nearest, [k - w, k + w + 1])
        window = road_xyz[order[lo:hi]]
        row["window_points"] = len(window)
        if len(window) < min_points:
            row["kind"], row["reason"] = "few road points", f"{len(window)} road points near the frame (min {min_points})"
            continue
        plane = fit_local_plane(window, frames.centres[k], frames.up[k], conf,
                                np.random.default_rng([int(conf.seed), k]))
        row["inliers"], row["tilt_deg"] = plane.get("num_inliers", 0), plane.get("tilt_deg")
        if "reason" in plane:
            row["kind"], row["reason"] = plane["kind"], plane["reason"]
            continue
        row["height"] = plane["height"]
        planes[name] = (plane["normal"], plane["offset"], plane["height"])
    return planes


def model_scale(result: RoadResult, frames: Frames, planes: dict, conf) -> None:
    """Set ``result.scale`` and its statistics from the per-frame heights, or the reason there is none."""
    heights = {n: p[2] for n, p in planes.items()}
    unknown = "" if result.camera_height is not None else f"{NO_CAMERA_HEIGHT}; and "
    if result.num_road_points < int(conf.min_road_points):
        result.reason = (f"{unknown}{result.num_road_points} road points in the model "
                         f"(min {int(conf.min_road_points)})")
        return
    if len(heights) < int(conf.min_frames):
        result.reason = f"{unknown}{len(heights)} frames with a road plane (min {int(conf.min_frames)})"
        return
    # without a known height the statistics are in units of the median height (spread, drift trend)
    H = result.camera_height if result.camera_height is not None else 1.0
    result.stats = robust_scale(np.array(list(heights.values())), H)
    per_frame = np.array([H / heights[n] if n in heights else np.nan for n in frames.names])
    result.stats["scale_trajectory"] = trajectory_scale(frames.centres, per_frame, 2 * int(conf.window) + 1)
    result.stats["scale_method"] = str(conf.scale_method)
    if result.camera_height is None:
        result.reason = NO_CAMERA_HEIGHT
        return
    result.scale = result.stats[f"scale_{conf.scale_method}"]
    if result.scale is None:
        result.reason = "the camera path has no extent (no trajectory scale)"
        return
    for row in result.frames:
        if row["height"] is not None:
            row["height_m"] = row["height"] * result.scale


def drift_correction(result: RoadResult, rec, frames: Frames, pts: RoadPoints, is_road: np.ndarray,
                     planes: dict, rows: dict[str, dict], conf) -> None:
    """The scale-drift correction (:mod:`drivesfm.scale_drift`) into ``result.drift`` and the per-frame
    rows (``local_points``, ``local_height``, ``local_scale``), or why there is none."""
    dc = conf.drift
    if not dc.enabled:
        result.drift_summary = {"applied": False, "reason": "switched off (road.drift.enabled)"}
        return
    if result.scale is None:
        result.drift_summary = {"applied": False, "reason": "no scale"}
        return
    observed = scale_drift.observed_road_points(rec, frames.names, pts.ids, is_road)
    heights, counts = scale_drift.local_heights(frames, observed, pts.xyz, conf, dc, fit_local_plane)
    road_heights = np.array([planes[n][2] if n in planes else np.nan for n in frames.names])
    drift = scale_drift.correct(frames, road_heights, heights, counts, result.camera_height, result.scale, dc)
    result.drift = drift
    result.drift_summary = drift.summary(dc)
    for k, name in enumerate(frames.names):
        h = drift.local_height[k]
        rows[name].update(local_points=int(counts[k]), local_height=float(h) if np.isfinite(h) else None,
                          local_scale=float(drift.scale[k]))


def analyse(rec, labels: Callable[[str], np.ndarray] | dict, names: list[str], camera_height: float,
            conf=None, image: Callable[[str], np.ndarray] | None = None) -> RoadResult:
    """Road points, local planes, per-frame camera heights, scale and (optionally) the road surface.

    ``labels(name)``: the frame's Cityscapes trainId map; ``names``: all frames of the
    sequence in order; ``camera_height``: the known mounting height in metres;
    ``image(name)``: the frame's grayscale image, for the road surface (None: no surface).
    ``camera_height`` None: no metric scale, the rest (planes, heights in model units, their spread) still.
    """
    conf = load_conf(conf)
    camera_height = check_camera_height(camera_height, allow_none=True)
    train_ids = train_ids_of(conf.classes)
    get_labels = labels.__getitem__ if isinstance(labels, dict) else labels
    frames = Frames.from_reconstruction(rec)
    unknown = sorted(set(frames.names) - set(names))
    if unknown:
        raise InputError(f"the model has {len(unknown)} image(s) that are not frames of the sequence, "
                         f"first {unknown[0]}")
    rows = {n: unregistered_row(n) for n in names}
    masks = {}
    for name in frames.names:
        lab = get_labels(name)
        rows[name].update(registered=True, road_pixels=int(np.isin(lab, train_ids).sum()), kind=None, reason=None)
        masks[name] = road_mask(lab, train_ids, int(conf.erode))
    pts = road_points(rec, masks)
    is_road = pts.is_road(float(conf.road_fraction))
    planes = local_planes(frames, pts.xyz[is_road], rows, conf)
    result = RoadResult(camera_height=camera_height, frames=[rows[n] for n in names],
                        num_points=len(pts.ids), num_road_points=int(is_road.sum()))
    model_scale(result, frames, planes, conf)
    drift_correction(result, rec, frames, pts, is_road, planes, rows, conf)
    if not conf.surface.enabled:
        result.surface_reason = "switched off (road.surface.enabled)"
    elif result.scale is None:
        result.surface_reason = "no scale"
    elif image is None:
        result.surface_reason = "no images given"
    else:
        result.surface = road_surface(frames, planes, masks, image, rec.cameras, result.scale, conf.surface,
                                      {img.name: img.camera_id for img in rec.images.values()})
        if result.surface is None:
            result.surface_reason = "no frame with a road plane"
        else:  # where each camera is in the top view
            for k, name in enumerate(frames.names):
                rows[name]["u_m"], rows[name]["v_m"] = (float(x) for x in result.surface.path_uv[k])
    return result


# ------------------------------------------------------------------------------------ surface

@dataclass
class Surface:
    """A top-view mosaic of the road in metres: covered cells of a grid, and their 3D points.

    Cell (row, col) covers ``u in [u0 + col*res, u0 + (col+1)*res)`` and
    ``v in [v1 - (row+1)*res, v1 - row*res)`` (v grows upwards in the picture). A point
    ``(u, v, z)`` of the top-view frame is ``origin + u*axes[0] + v*axes[1] + z*axes[2]``
    in the model frame scaled to metres (``scale`` x model units).
    """

    rows: np.ndarray        # (N,) int32 covered cells
    cols: np.ndarray
    intensity: np.ndarray   # (N,) uint8 image intensity of the sample seen from closest
    z: np.ndarray           # (N,) float32 its height along axes[2] (m)
    shape: tuple[int, int]  # (H, W) of the grid
    origin: np.ndarray      # (3,) metres, model frame scaled
    axes: np.ndarray        # (3, 3) rows: u, v, up (unit vectors)
    u0: float
    v1: float
    resolution: float
    scale: float
    path_uv: np.ndarray     # (F, 2) registered camera centres in the top view (m)

    def describe(self) -> dict:
        return {"width_px": self.shape[1], "height_px": self.shape[0], "resolution_m": self.resolution,
                "extent_m": self.extent(), "origin_m": self.origin.tolist(), "axes": self.axes.tolist(),
                "num_cells": int(len(self.rows))}

    def image(self) -> np.ndarray:
        """The orthophoto (H, W) uint8; 0 where no road was seen."""
        out = np.zeros(self.shape, np.uint8)
        out[self.rows, self.cols] = self.intensity
        return out

    def cell_uv(self) -> np.ndarray:
        """(N, 2) top-view coordinates (m) of the covered cells' centres."""
        return np.stack([self.u0 + (self.cols + 0.5) * self.resolution,
                         self.v1 - (self.rows + 0.5) * self.resolution], axis=1)

    def points(self) -> np.ndarray:
        """(N, 3) metric model-frame positions of the covered cells (centre, sampled height)."""
        uv = self.cell_uv()
        return (self.origin + uv[:, :1] * self.axes[0] + uv[:, 1:] * self.axes[1]
                + self.z[:, None].astype(np.float64) * self.axes[2])

    def uv(self, xyz_m: np.ndarray) -> np.ndarray:
        """Top-view (u, v) of metric model-frame points."""
        return (np.asarray(xyz_m) - self.origin) @ self.axes[:2].T

    def extent(self) -> list[float]:
        """[left, right, bottom, top] in metres (matplotlib's imshow extent)."""
        H, W = self.shape
        return [self.u0, self.u0 + W * self.resolution, self.v1 - H * self.resolution, self.v1]


def top_view_frame(centres: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Rows (u, v, up): up = mean road normal; u = main direction of the path on the road."""
    up = normals.mean(axis=0)
    up /= np.linalg.norm(up)
    flat = centres - np.outer(centres @ up, up)
    flat -= flat.mean(axis=0)
    u = np.linalg.svd(flat, full_matrices=False)[2][0] if len(flat) > 1 else np.zeros(3)
    u -= (u @ up) * up
    if np.linalg.norm(u) < 1e-9:  # a single frame: any horizontal direction
        u = np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.cross(up, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    if len(flat) > 1 and (flat[-1] - flat[0]) @ u < 0:  # the route runs left to right
        u = -u
    return np.stack([u, np.cross(up, u), up])


def plane_samples(camera, R: np.ndarray, centre: np.ndarray, normal: np.ndarray, offset: float,
                  mask: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray, tuple]:
    """Ray-plane intersections of the masked pixels: (points (N, 3), ground range (N,), (rows, cols))."""
    rows, cols = np.nonzero(mask[::stride, ::stride])
    rows, cols = rows * stride, cols * stride
    xy = np.stack([cols + 0.5, rows + 0.5], axis=1).astype(np.float64)  # COLMAP pixel centres
    rays = camera.cam_ray_from_img(xy) @ R.T  # world directions
    h = float(normal @ centre + offset)
    down = rays @ normal
    hit = down < -1e-9
    t = -h / down[hit]
    points = centre + t[:, None] * rays[hit]
    ground = np.linalg.norm(points - (centre - h * normal), axis=1)
    return points, ground, (rows[hit], cols[hit])


def _nearest_per_cell(cell: np.ndarray, rng_m: np.ndarray, *values: np.ndarray) -> tuple:
    """Keep, per cell, the sample with the smallest range (ties: first)."""
    rng_m = np.asarray(rng_m, np.float32)
    if len(cell) and 0 <= cell.min() and cell.max() < 2 ** 31 and rng_m.min() >= 0:
        # one stable sort of (cell, range) packed in an int64 (a non-negative float32's bits
        # sort like its value): the order of np.lexsort((rng_m, cell)), about twice as fast
        key = (cell.astype(np.int64) << 32) | rng_m.view(np.uint32).astype(np.int64)
        order = np.argsort(key, kind="stable")
    else:
        order = np.lexsort((rng_m, cell))
    first = np.ones(len(order), bool)
    first[1:] = cell[order][1:] != cell[order][:-1]
    pick = order[first]
    return (cell[pick], rng_m[pick], *(v[pick] for v in values))


def road_surface(frames: Frames, planes: dict, masks: dict, image: Callable[[str], np.ndarray],
                 cameras, scale: float, conf, camera_ids: dict[str, int]) -> Surface | None:
    """Mosaic the road pixels of every frame with a plane onto a metric top-view grid."""
    keys = [k for k, n in enumerate(frames.names) if n in planes]
    if not keys:
        return None
    res, stride = float(conf.resolution_m), int(conf.stride)
    normals = np.array([planes[frames.names[k]][0] for k in keys])
    axes = top_view_frame(frames.centres * scale, normals)
    origin = frames.centres[keys[0]] * scale
    path_uv = (frames.centres * scale - origin) @ axes[:2].T
    # A virtual grid over the path's extent plus the largest range; only covered cells are kept.
    margin = float(conf.max_range_m) + res
    u0 = float(np.floor((path_uv[:, 0].min() - margin) / res) * res)
    v1 = float(np.ceil((path_uv[:, 1].max() + margin) / res) * res)
    W = int(np.ceil((path_uv[:, 0].max() + margin - u0) / res))
    H = int(np.ceil((v1 - path_uv[:, 1].min() + margin) / res))
    state = (np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.uint8), np.zeros(0, np.float32))
    pending = []
    for i, k in enumerate(keys):
        name = frames.names[k]
        normal, offset, _ = planes[name]
        pts, ground, (rows, cols) = plane_samples(cameras[camera_ids[name]], frames.R[k], frames.centres[k],
                                                  normal, offset, masks[name], stride)
        ground_m = ground * scale
        keep = (ground_m >= conf.min_range_m) & (ground_m <= conf.max_range_m)
        uvz = (pts[keep] * scale - origin) @ axes.T
        col = np.floor((uvz[:, 0] - u0) / res).astype(np.int64)
        row = np.floor((v1 - uvz[:, 1]) / res).astype(np.int64)
        inside = (col >= 0) & (col < W) & (row >= 0) & (row < H)
        val = image(name)[rows[keep][inside], cols[keep][inside]]
        pending.append(_nearest_per_cell(row[inside] * W + col[inside], ground_m[keep][inside].astype(np.float32),
                                         np.maximum(val, 1).astype(np.uint8),  # 0 means "no data"
                                         uvz[inside, 2].astype(np.float32)))
        if len(pending) == 16 or i == len(keys) - 1:
            state = _nearest_per_cell(*(np.concatenate(parts) for parts in zip(state, *pending)))
            pending = []
    cell, _, intensity, z = state
    rows, cols = cell // W, cell % W
    if len(cell):  # crop the grid to the covered cells
        r0, c0 = int(rows.min()), int(cols.min())
        rows, cols = rows - r0, cols - c0
        u0, v1 = u0 + c0 * res, v1 - r0 * res
        H, W = int(rows.max()) + 1, int(cols.max()) + 1
    return Surface(rows.astype(np.int32), cols.astype(np.int32), intensity, z, (H, W), origin, axes,
                   u0, v1, res, scale, path_uv)

