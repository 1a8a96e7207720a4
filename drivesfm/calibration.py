"""The camera of a user's own frames: given, from a field of view, or its focal length estimated from the frames.

A dashcam or phone video rarely comes with a calibration. Three ways in, in this order:

1. ``intrinsics`` ``[fx, fy, cx, cy]`` (pixels of the source frames), or a calibration
   ``file`` (a KITTI ``calib.txt``, whose ``file_key`` line gives ``P``; or a text file of
   ``fx fy cx cy`` and optionally the distortion);
2. ``fov_deg``: the horizontal field of view; ``fx = fy = (W/2) / tan(fov/2)``, principal
   point at the image centre;
3. nothing: **self-calibration** (:func:`estimate_focal`). The fundamental matrix of
   two views of a camera with known intrinsics ``K`` gives an essential matrix
   ``E = K^T F K`` whose two non-zero singular values are equal (Mendonça & Cipolla,
   CVPR 1999). With the principal point at the centre, the focal length is the one
   that makes the fundamental matrices of many frame pairs most nearly essential. The
   cost is flat for a pair without rotation (pure forward motion), so the route must
   turn somewhere; a flat cost over all pairs is an error that says what to give instead.

``distortion`` (OpenCV's ``k1 k2 p1 p2 [k3]``) is removed when the frames are
materialised (:class:`Undistorter`): the sequence's camera is always an undistorted
pinhole. Mapping and bundle adjustment may refine the focal further
(``mapper.refine_intrinsics``); the report gives the final value.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .config import ConfigError, Rule, integer, list_of, number, optional, string
from .io import InputError
from .progress import progress
from .sequence import Camera, parse_numbers

self_calibration_conf = {
    "max_frames": 80,          # frames read for the estimate, spread over the sequence
    "gaps": [2, 4, 8],         # frame pairs (i, i + gap): longer baselines, more rotation
    "max_features": 1024,      # SIFT keypoints per frame
    "ratio": 0.8,              # Lowe's ratio test
    "ransac_px": 1.0,          # fundamental-matrix RANSAC threshold (px)
    "min_inliers": 50,         # a pair's fundamental matrix counts with this many inliers
    "min_pairs": 10,
    "focal_range": [0.3, 3.0],  # searched focal lengths, times the image width
    "min_contrast": 0.02,      # the cost at f/2 and 2f must exceed its minimum by this (relative)
    "seed": 0,                 # OpenCV's RANSAC sampling
}

default_conf = {
    "intrinsics": None,        # [fx, fy, cx, cy] in pixels of the source frames
    "distortion": None,        # OpenCV [k1, k2, p1, p2] or [k1, k2, p1, p2, k3], with intrinsics or file
    "fov_deg": None,           # horizontal field of view (degrees), when fx is not known
    "file": None,              # calibration file (KITTI calib.txt, or "fx fy cx cy [k1 k2 p1 p2 [k3]]")
    "file_key": "P0",          # the line of a KITTI calib.txt
    "self_calibration": self_calibration_conf,
}

def _num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


rules = {
    "intrinsics": optional(Rule("[fx, fy, cx, cy] with fx, fy > 0", lambda v: isinstance(v, (list, tuple))
                                and len(v) == 4 and all(_num(x) for x in v) and v[0] > 0 and v[1] > 0)),
    "distortion": optional(Rule("a list of 4 or 5 numbers (k1 k2 p1 p2 [k3])", lambda v: isinstance(
        v, (list, tuple)) and len(v) in (4, 5) and all(_num(x) for x in v))),
    "fov_deg": optional(Rule("a number of degrees in (10, 170)", lambda v: _num(v) and 10 < v < 170)),
    "file": optional(string()),
    "file_key": string(r"P[0-9]", "a KITTI projection key such as P0"),
    "self_calibration": {
        "max_frames": integer(min=4),
        "gaps": list_of(integer(min=1), min_len=1),
        "max_features": integer(min=50),
        "ratio": number(above=0, max=1),
        "ransac_px": number(above=0),
        "min_inliers": integer(min=8),
        "min_pairs": integer(min=1),
        "focal_range": Rule("[low, high] with 0 < low < high", lambda v: isinstance(v, (list, tuple)) and
                            len(v) == 2 and all(_num(x) for x in v) and 0 < v[0] < v[1]),
        "min_contrast": number(min=0),
        "seed": integer(min=0),
    },
}


def check_conf(conf, where: str = "dataset.camera") -> None:
    given = [k for k in ("intrinsics", "file", "fov_deg") if conf.get(k) is not None]
    if len(given) > 1:
        raise ConfigError(f"{where}: give one of intrinsics, file and fov_deg, not {' and '.join(given)}")
    if conf.get("distortion") is not None and not given:
        raise ConfigError(f"{where}.distortion: needs the intrinsics it belongs to "
                          f"({where}.intrinsics, {where}.file or {where}.fov_deg)")


@dataclass
class SourceCamera:
    """What is known of the source frames' camera before any frame is read."""

    K: np.ndarray | None          # 3x3, or None: estimate the focal from the frames
    distortion: np.ndarray | None  # OpenCV coefficients, or None
    source: str                   # intrinsics | file | fov | self-calibration

    def at_size(self, width: int, height: int, src_width: int, src_height: int) -> "SourceCamera":
        """The same camera for frames resized from ``src`` to ``width`` x ``height``."""
        if self.K is None or (width, height) == (src_width, src_height):
            return self
        S = np.diag([width / src_width, height / src_height, 1.0])
        return SourceCamera(S @ self.K, self.distortion, self.source)


def read_calib_matrix(calib_path: Path, key: str) -> np.ndarray:
    """The 3x4 matrix on the ``<key>:`` line of a KITTI calibration file."""
    if not calib_path.is_file():
        raise InputError(f"{calib_path}: calibration file not found")
    for lineno, line in enumerate(calib_path.read_text().splitlines(), 1):
        if line.startswith(f"{key}:"):
            return parse_numbers(line[len(key) + 1:].split(), 12, f"{calib_path}:{lineno}").reshape(3, 4)
    raise InputError(f"{calib_path}: no {key}: line")


def read_calibration_file(path: Path, key: str) -> tuple[np.ndarray, np.ndarray | None]:
    """(K, distortion or None) from a KITTI ``calib.txt`` (the ``key`` line) or a plain numbers file."""
    if not path.is_file():
        raise InputError(f"{path}: calibration file not found")
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    if any(":" in ln for ln in lines):
        return read_calib_matrix(path, key)[:, :3].copy(), None
    values = " ".join(lines).split()
    if len(values) not in (4, 8, 9):
        raise InputError(f"{path}: expected fx fy cx cy and optionally k1 k2 p1 p2 [k3] "
                         f"(4, 8 or 9 numbers), found {len(values)}")
    v = parse_numbers(values, len(values), str(path))
    K = np.array([[v[0], 0, v[2]], [0, v[1], v[3]], [0, 0, 1.0]])
    return K, (v[4:] if len(v) > 4 else None)


def check_intrinsics(K: np.ndarray, width: int, height: int, where: str) -> None:
    """fx, fy > 0 and the principal point inside the image: anything else is a wrong calibration."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (np.all(np.isfinite(K)) and fx > 0 and fy > 0):
        raise InputError(f"{where}: focal lengths must be positive, got fx={fx:g}, fy={fy:g}")
    if not (0 <= cx <= width and 0 <= cy <= height):
        raise InputError(f"{where}: principal point ({cx:g}, {cy:g}) lies outside the "
                         f"{width}x{height} image")


def source_camera(conf, width: int, height: int, where: str = "dataset.camera") -> SourceCamera:
    """The camera of ``width`` x ``height`` source frames as the config gives it (checked)."""
    dist = None if conf.distortion is None else np.asarray(list(conf.distortion), dtype=float)
    if conf.intrinsics is not None:
        fx, fy, cx, cy = (float(x) for x in conf.intrinsics)
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        check_intrinsics(K, width, height, f"{where}.intrinsics")
        return SourceCamera(K, dist, "intrinsics")
    if conf.file is not None:
        K, file_dist = read_calibration_file(Path(conf.file), conf.file_key)
        check_intrinsics(K, width, height, conf.file)
        return SourceCamera(K, dist if dist is not None else file_dist, "file")
    if conf.fov_deg is not None:
        f = (width / 2) / math.tan(math.radians(float(conf.fov_deg)) / 2)
        return SourceCamera(np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]]), dist, "fov")
    return SourceCamera(None, None, "self-calibration")


class Undistorter:
    """Removes lens distortion: frames are remapped onto the pinhole camera whose whole image is valid."""

    def __init__(self, K: np.ndarray, distortion: np.ndarray, width: int, height: int):
        self.K_new, _ = cv2.getOptimalNewCameraMatrix(K, distortion, (width, height), 0.0, (width, height))
        self.maps = cv2.initUndistortRectifyMap(K, distortion, None, self.K_new, (width, height), cv2.CV_32FC1)

    def __call__(self, img: np.ndarray, nearest: bool = False) -> np.ndarray:
        """``nearest``: for label images (no blending of class ids)."""
        return cv2.remap(img, *self.maps, interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)


def essential_residuals(F: np.ndarray, focals: np.ndarray, cx: float, cy: float) -> np.ndarray:
    """(len(focals), len(F)): (s1 - s2) / (s1 + s2) of ``K^T F K`` for each focal and fundamental matrix."""
    K = np.zeros((len(focals), 1, 3, 3))
    K[..., 0, 0] = K[..., 1, 1] = focals[:, None]
    K[..., 0, 2], K[..., 1, 2], K[..., 2, 2] = cx, cy, 1.0
    E = np.swapaxes(K, -1, -2) @ F[None] @ K
    s = np.linalg.svd(E, compute_uv=False)
    return (s[..., 0] - s[..., 1]) / (s[..., 0] + s[..., 1])


def focal_from_fundamentals(F: np.ndarray, weights: np.ndarray, width: int, height: int,
                            focal_range=(0.3, 3.0), min_contrast: float = 0.02) -> dict:
    """The focal length minimising the weighted mean essential residual of fundamental matrices ``F``.

    A log-spaced grid over ``focal_range`` x width, then a bounded 1-D search around its best cell.
    Raises InputError when the cost does not single out a focal length (``min_contrast``).
    """
    from scipy.optimize import minimize_scalar

    cx, cy = width / 2, height / 2
    w = np.asarray(weights, dtype=float) / np.sum(weights)

    def cost(focals):
        return essential_residuals(F, np.atleast_1d(focals), cx, cy) @ w

    grid = np.exp(np.linspace(math.log(focal_range[0] * width), math.log(focal_range[1] * width), 400))
    costs = cost(grid)
    i = int(np.argmin(costs))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    best = minimize_scalar(lambda f: float(cost(f)[0]), bounds=(lo, hi), method="bounded",
                           options={"xatol": 1e-3})
    f = float(best.x)
    c0 = float(best.fun)
    side = float(min(cost(f / 2)[0], cost(2 * f)[0]))
    contrast = (side - c0) / max(side, 1e-12)
    return {"focal": f, "cost": c0, "contrast": contrast, "at_range_end": i in (0, len(grid) - 1),
            "ok": contrast >= min_contrast and i not in (0, len(grid) - 1)}


def estimate_focal(read_frame, num_frames: int, width: int, height: int, conf, where: str) -> dict:
    """Self-calibrate the focal length from frames ``read_frame(i)`` (8-bit, ``i < num_frames``).

    Frame pairs ``(i, i + gap)`` spread over the sequence; SIFT, ratio test, fundamental
    matrix by RANSAC; then :func:`focal_from_fundamentals`. Deterministic: OpenCV's RNG is
    seeded with ``conf.seed``. ``where`` names the frames in errors.
    """
    gaps = sorted({g for g in conf.gaps if g < num_frames})
    if not gaps:
        raise InputError(f"{where}: {num_frames} frame(s) are too few to estimate the focal length; "
                         "give dataset.camera.fov_deg or dataset.camera.intrinsics")
    max_gap = gaps[-1]
    per_anchor = 1 + len(gaps)
    num_anchors = max(1, min(num_frames - gaps[0], conf.max_frames // per_anchor))
    anchors = np.unique(np.linspace(0, num_frames - 1 - gaps[0], num_anchors).round().astype(int))
    pairs = [(int(a), int(a) + g) for a in anchors for g in gaps if a + g < num_frames]
    frames = sorted({i for p in pairs for i in p})
    sift = cv2.SIFT_create(nfeatures=int(conf.max_features))
    feats = {}
    for i in progress(frames, desc="self-calibration: features", unit="frame"):
        img = read_frame(i)
        gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        kps, desc = sift.detectAndCompute(gray, None)
        feats[i] = (np.float32([k.pt for k in kps]).reshape(-1, 2), desc)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    cv2.setRNGSeed(int(conf.seed))
    Fs, weights = [], []
    for i, j in pairs:
        (p1, d1), (p2, d2) = feats[i], feats[j]
        if d1 is None or d2 is None or len(p1) < 8 or len(p2) < 8:
            continue
        knn = matcher.knnMatch(d1, d2, k=2)
        good = [m[0] for m in knn if len(m) == 2 and m[0].distance < conf.ratio * m[1].distance]
        if len(good) < conf.min_inliers:
            continue
        x1 = p1[[m.queryIdx for m in good]]
        x2 = p2[[m.trainIdx for m in good]]
        F, inliers = cv2.findFundamentalMat(x1, x2, cv2.FM_RANSAC, float(conf.ransac_px), 0.999, 10000)
        if F is None or F.shape != (3, 3) or inliers is None or int(inliers.sum()) < conf.min_inliers:
            continue
        Fs.append(F / np.linalg.norm(F))
        weights.append(int(inliers.sum()))
    if len(Fs) < conf.min_pairs:
        raise InputError(f"{where}: only {len(Fs)} of {len(pairs)} frame pairs gave a fundamental matrix "
                         f"(dataset.camera.self_calibration.min_pairs = {conf.min_pairs}); the focal length "
                         "cannot be estimated: give dataset.camera.fov_deg or dataset.camera.intrinsics")
    result = focal_from_fundamentals(np.stack(Fs), np.array(weights), width, height,
                                     tuple(conf.focal_range), float(conf.min_contrast))
    if not result["ok"]:
        raise InputError(f"{where}: the frames do not determine the focal length (the route barely turns: "
                         f"cost contrast {result['contrast']:.3g} < "
                         f"dataset.camera.self_calibration.min_contrast = {conf.min_contrast}); "
                         "give dataset.camera.fov_deg or dataset.camera.intrinsics")
    return {"focal": result["focal"], "num_pairs": len(Fs), "num_pairs_tried": len(pairs),
            "cost": result["cost"], "contrast": result["contrast"], "max_gap": max_gap}


def pinhole(K: np.ndarray, width: int, height: int) -> Camera:
    return Camera(int(width), int(height), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
