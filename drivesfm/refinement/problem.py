"""A pinhole reconstruction as arrays, and back: the problem both bundle adjustments solve.

:func:`gather` reads a pycolmap reconstruction into a :class:`Problem` (poses as
cam_from_world rotations and camera centres, points, one row per observation);
:func:`project` is the pinhole projection of observations; :func:`write_back` puts
poses, points (and intrinsics) back. Only undistorted pinhole cameras (PINHOLE,
SIMPLE_PINHOLE) and one camera per frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..io import InputError
from .dense import FeaturePatches


@dataclass
class Problem:
    image_ids: list[int]
    names: list[str]
    cam_of_image: np.ndarray      # (I,) index into camera_ids
    camera_ids: list[int]
    cam_model: list[str]
    intr: np.ndarray              # (Q, 4) fx, fy, cx, cy
    R: np.ndarray                 # (I, 3, 3) cam_from_world rotation
    c: np.ndarray                 # (I, 3) camera centres
    point_ids: np.ndarray         # (P,)
    X: np.ndarray                 # (P, 3)
    obs_img: np.ndarray           # (M,) image index
    obs_pt: np.ndarray            # (M,) point index
    obs_xy: np.ndarray            # (M, 2) keypoint (COLMAP coords)
    obs_patch: np.ndarray         # (M,) patch row (-1: none)


_PINHOLES = ("PINHOLE", "SIMPLE_PINHOLE")


def gather(rec, features: FeaturePatches | None = None) -> Problem:
    """The registered images (sorted by name), their cameras, all 3D points and their observations;
    with ``features``, each observation's patch row (``obs_patch``, -1: none)."""
    image_ids = sorted(rec.reg_image_ids(), key=lambda i: rec.images[i].name)
    frames = {}
    for i in image_ids:
        frames.setdefault(rec.images[i].frame_id, []).append(i)
    if any(len(v) > 1 for v in frames.values()):
        raise InputError("bundle adjustment: rigs with several cameras per frame are not supported")
    names = [rec.images[i].name for i in image_ids]
    camera_ids = sorted({rec.images[i].camera_id for i in image_ids})
    cam_index = {c: k for k, c in enumerate(camera_ids)}
    intr, models = [], []
    for cid in camera_ids:
        cam = rec.cameras[cid]
        model = cam.model.name
        if model not in _PINHOLES:
            raise InputError(f"bundle adjustment: camera {cid} has model {model}; only "
                             f"{_PINHOLES} (undistorted images) are supported")
        p = np.asarray(cam.params, np.float64)
        intr.append(p if model == "PINHOLE" else np.array([p[0], p[0], p[1], p[2]]))
        models.append(model)
    R = np.empty((len(image_ids), 3, 3))
    c = np.empty((len(image_ids), 3))
    img_index = {}
    for k, i in enumerate(image_ids):
        pose = rec.images[i].cam_from_world()
        R[k] = pose.rotation.matrix()
        c[k] = -R[k].T @ np.asarray(pose.translation)
        img_index[i] = k
    xy_per_image = {}
    for k, i in enumerate(image_ids):
        pts = rec.images[i].points2D
        xy_per_image[i] = np.array([p.xy for p in pts], np.float64).reshape(-1, 2)
    point_ids = np.array(sorted(rec.points3D), np.int64)
    X = np.empty((len(point_ids), 3))
    oi, op, ok = [], [], []
    for j, pid in enumerate(point_ids):
        p3 = rec.points3D[int(pid)]
        X[j] = p3.xyz
        for el in p3.track.elements:
            if el.image_id in img_index:
                oi.append(img_index[el.image_id])
                op.append(j)
                ok.append(el.point2D_idx)
    obs_img, obs_pt, obs_kp = (np.array(v, np.int64) for v in (oi, op, ok))
    obs_xy = np.zeros((len(obs_img), 2))
    obs_patch = np.full(len(obs_img), -1, np.int64)
    for k, i in enumerate(image_ids):
        sel = np.flatnonzero(obs_img == k)
        obs_xy[sel] = xy_per_image[i][obs_kp[sel]]
        if features is not None:
            obs_patch[sel] = features.ids(names[k], obs_kp[sel])
    return Problem(image_ids, names, np.array([cam_index[rec.images[i].camera_id]
                                                for i in image_ids], np.int64),
                    camera_ids, models, np.array(intr).reshape(-1, 4), R, c, point_ids, X,
                    obs_img, obs_pt, obs_xy, obs_patch)


def observation_keypoints(rec) -> dict[str, np.ndarray]:
    """name -> (N, 2) all 2D points of each registered image (COLMAP coords)."""
    return {rec.images[i].name: np.array([p.xy for p in rec.images[i].points2D],
                                         np.float64).reshape(-1, 2)
            for i in rec.reg_image_ids()}


def observation_mask(rec) -> dict[str, np.ndarray]:
    """name -> indices of the 2D points that observe a 3D point."""
    out = {}
    for i in rec.reg_image_ids():
        im = rec.images[i]
        out[im.name] = np.array([k for k, p in enumerate(im.points2D) if p.has_point3D()],
                                np.int64)
    return out


def project(R, c, intr, X, obs_img, obs_pt, cam_of_image):
    """Per observation: pixel ``uv`` (M, 2), camera coordinates ``Xc`` and ``ok`` (in front of the camera)."""
    Xc = np.einsum("mij,mj->mi", R[obs_img], X[obs_pt] - c[obs_img])
    z = Xc[:, 2]
    ok = z > 1e-9
    zs = np.where(ok, z, 1.0)
    k = intr[cam_of_image[obs_img]]
    uv = np.stack([k[:, 0] * Xc[:, 0] / zs + k[:, 2], k[:, 1] * Xc[:, 1] / zs + k[:, 3]], 1)
    return uv, Xc, ok


def reprojection_errors(rec) -> np.ndarray:
    """Per observation |projection - keypoint| (px) of a pinhole reconstruction."""
    pb = gather(rec)
    uv, _, ok = project(pb.R, pb.c, pb.intr, pb.X, pb.obs_img, pb.obs_pt, pb.cam_of_image)
    e = np.linalg.norm(uv - pb.obs_xy, axis=1)
    e[~ok] = np.inf
    return e


def skew(v):
    """(M, 3, 3) cross-product matrices of the rows of ``v``."""
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], 1),
                     np.stack([v[:, 2], z, -v[:, 0]], 1),
                     np.stack([-v[:, 1], v[:, 0], z], 1)], 1)


def write_back(rec, pb: Problem, R, cc, X, points, intr=None, poses: bool = True) -> None:
    """Poses (with ``poses``), the 3D points ``points`` (indices into ``pb``'s) and, given,
    intrinsics ``intr`` into ``rec``; then its reprojection errors are updated."""
    import pycolmap

    if poses:
        for k, i in enumerate(pb.image_ids):
            im = rec.images[i]
            t = -R[k] @ cc[k]
            rec.frame(im.frame_id).set_cam_from_world(
                im.camera_id, pycolmap.Rigid3d(pycolmap.Rotation3d(R[k]), t))
    for j in points:
        rec.points3D[int(pb.point_ids[j])].xyz = X[j]
    if intr is not None:
        for q, cid in enumerate(pb.camera_ids):
            cam = rec.cameras[cid]
            k = intr[q]
            cam.params = list(k) if pb.cam_model[q] == "PINHOLE" else [k[0], k[2], k[3]]
    rec.update_point_3d_errors()
