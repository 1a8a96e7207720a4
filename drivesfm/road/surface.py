"""The road surface: a metric top-view mosaic of the road pixels on their local planes.

With a scale only: each frame's road pixels are intersected with its local plane (rays within
``surface.min_range_m`` .. ``max_range_m`` of the camera's foot point) and mosaicked top-down
on a ``surface.resolution_m`` grid, keeping per cell the sample seen from closest. The result
is an orthophoto in metres and the same cells as a 3D point cloud in the model frame scaled
to metres.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .points import Frames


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

