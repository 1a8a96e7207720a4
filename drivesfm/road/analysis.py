"""The road stage's analysis: the ``road`` config, the steps in order, and their result.

:func:`analyse` finds the road points (:mod:`.points`), the local planes (:mod:`.planes`),
the per-frame camera heights and the model's scale (:mod:`.scale`), the drift-corrected path
(:mod:`.drift`) and the road surface (:mod:`.surface`). A frame without road pixels or with
too few road points gets no height, a model with too few road points or frames gets no scale;
each says why (:data:`FRAME_KINDS`, :attr:`RoadResult.reason`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import drift
from ..artifacts import ROAD_COLUMNS
from ..cityscapes import class_names, train_ids_of
from ..config import ConfigError, boolean, choice, integer, merge, number
from ..io import InputError
from .drift import DriftResult, correct, local_heights, observed_road_points
from .planes import fit_local_plane, local_planes
from .points import Frames, RoadPoints, road_mask, road_points
from .scale import robust_scale, trajectory_scale
from .surface import Surface, road_surface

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
    # the focal length the heights are measured at: sequence (data/sequence/camera.json's, the
    # known camera) or model (the final model's own, as mapped and refined). A focal length f'
    # refined away from the true f stretches a forward-moving model's heights by f/f' against
    # its lengths (the global mapper's KITTI 07 camera: 685 px for 707), so each height is
    # taken back by f'/f; the two agree where the mapper held the camera (focal_ratio 1)
    "focal": "sequence",
    "seed": 0,
    "surface": {
        "enabled": True,
        "resolution_m": 0.05,  # orthophoto cell size
        "min_range_m": 2.0,    # ground distance from the camera's foot point
        "max_range_m": 20.0,
        "stride": 1,           # use every stride-th road pixel (rows and columns)
    },
    "drift": drift.default_conf,  # local scale from the camera height, drift-corrected path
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
    "focal": choice("sequence", "model"),
    "seed": integer(min=0),
    "surface": {
        "enabled": boolean(),
        "resolution_m": number(above=0),
        "min_range_m": number(min=0),
        "max_range_m": number(above=0),
        "stride": integer(min=1),
    },
    "drift": drift.rules,
}


def load_conf(conf=None, where: str = "road"):
    """The road config merged with :data:`default_conf` and checked (ranges: min < max)."""
    c = merge(default_conf, conf, where=where, rules=rules)
    if c.surface.max_range_m <= c.surface.min_range_m:
        raise ConfigError(f"{where}.surface.max_range_m: {c.surface.max_range_m} is not above "
                          f"{where}.surface.min_range_m = {c.surface.min_range_m}")
    return c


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
    surface: Surface | None = None
    surface_reason: str | None = None
    drift: DriftResult | None = None  # the drift-corrected path (None: not computed)
    drift_summary: dict = field(default_factory=lambda: {"applied": False, "reason": "not computed"})
    focal_ratio: dict[str, float] = field(default_factory=dict)  # registered frame -> model fy / reference fy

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
        ratios = list(self.focal_ratio.values())
        out["focal_ratio"] = {"min": min(ratios), "max": max(ratios)} if ratios else None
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


def focal_ratios(rec, names: list[str], reference, conf) -> dict[str, float]:
    """Per registered frame of ``names``: its model camera's fy / the reference camera's at the same
    image size (``reference``: a :class:`drivesfm.sequence.Camera`; 1 with ``focal: model`` or no
    reference). A model's heights times this ratio are its heights at the reference focal length."""
    if conf.focal == "model" or reference is None:
        return {n: 1.0 for n in names}
    by_name = {img.name: rec.cameras[img.camera_id] for img in rec.images.values() if img.has_pose}
    out = {}
    for n in names:
        cam = by_name[n]
        fy = float(cam.focal_length_y)
        out[n] = fy / reference.scaled(int(cam.width), int(cam.height)).fy
    return out


def model_scale(result: RoadResult, frames: Frames, planes: dict, conf) -> None:
    """Set ``result.scale`` and its statistics from the per-frame heights (at the reference focal length,
    ``result.focal_ratio``), or the reason there is none."""
    heights = {n: p[2] * result.focal_ratio[n] for n, p in planes.items()}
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
            row["height_m"] = row["height"] * result.focal_ratio[row["name"]] * result.scale


def drift_correction(result: RoadResult, rec, frames: Frames, pts: RoadPoints, is_road: np.ndarray,
                     planes: dict, rows: dict[str, dict], conf) -> None:
    """The scale-drift correction (:mod:`drivesfm.road.drift`) into ``result.drift`` and the per-frame
    rows (``local_points``, ``local_height``, ``local_scale``), or why there is none."""
    dc = conf.drift
    if not dc.enabled:
        result.drift_summary = {"applied": False, "reason": "switched off (road.drift.enabled)"}
        return
    if result.scale is None:
        result.drift_summary = {"applied": False, "reason": "no scale"}
        return
    observed = observed_road_points(rec, frames.names, pts.ids, is_road)
    heights, counts = local_heights(frames, observed, pts.xyz, conf, dc, fit_local_plane)
    road_heights = np.array([planes[n][2] * result.focal_ratio[n] if n in planes else np.nan for n in frames.names])
    corrected = correct(frames, road_heights, heights, counts, result.camera_height, result.scale, dc)
    result.drift = corrected
    result.drift_summary = corrected.summary(dc)
    for k, name in enumerate(frames.names):
        h = corrected.local_height[k]
        rows[name].update(local_points=int(counts[k]), local_height=float(h) if np.isfinite(h) else None,
                          local_scale=float(corrected.scale[k]))


def analyse(rec, labels: Callable[[str], np.ndarray] | dict, names: list[str], camera_height: float,
            conf=None, image: Callable[[str], np.ndarray] | None = None, reference_camera=None) -> RoadResult:
    """Road points, local planes, per-frame camera heights, scale and (optionally) the road surface.

    ``labels(name)``: the frame's Cityscapes trainId map; ``names``: all frames of the
    sequence in order; ``camera_height``: the known mounting height in metres;
    ``image(name)``: the frame's grayscale image, for the road surface (None: no surface).
    ``camera_height`` None: no metric scale, the rest (planes, heights in model units, their spread) still.
    ``reference_camera``: the sequence's camera (:class:`drivesfm.sequence.Camera`), whose focal length
    the heights are measured at (``focal: sequence``); None: the model's own.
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
                        num_points=len(pts.ids), num_road_points=int(is_road.sum()),
                        focal_ratio=focal_ratios(rec, frames.names, reference_camera, conf))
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
