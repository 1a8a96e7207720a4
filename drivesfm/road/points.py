"""The road points of a model, and its registered frames in sequence order.

A 3D point of the final model is a road point when more than ``road_fraction`` of its
observations fall on road pixels (Cityscapes ``classes``, the label mask shrunk by ``erode``
pixels so that curbs, car bottoms and label edges do not count).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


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
