"""The local road plane under each registered frame.

Each road point belongs to its nearest registered camera. The plane under frame ``i`` is
fitted to the road points of the frames ``i - window`` .. ``i + window`` (registered frames
in sequence order), so hills and cambers do not break it: RANSAC (all hypotheses at once,
vectorised), then least squares on the inliers, twice. Distances are relative to the camera
height, so no threshold depends on the model's arbitrary unit. The plane's normal must lie
within ``max_tilt_deg`` of the camera's vertical.
"""
from __future__ import annotations

import math

import numpy as np

from .points import Frames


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
