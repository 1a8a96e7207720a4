"""Moving vs movable: which dynamic-class keypoints agree with the static scene.

The reference method drops every keypoint on a dynamic class (policy ``all``). A
parked car is a dynamic *class* but static *structure*, often the best textured and
closest one. Policy ``moving`` keeps a dynamic-class keypoint when its matches in the
temporal window agree with the camera motion that the static-class keypoints give,
and drops it when they do not, or when too few of them can tell ("unsure").

For every frame pair (i, j) with ``0 < |i - j| <= window``:

1. all keypoints of i and j are matched (mutual nearest neighbours with the ratio
   test, :func:`drivesfm.matching.mutual_nearest_neighbours`, the ``matching``
   config); the matches between static-class keypoints give the relative pose and its
   inliers (pycolmap's LO-RANSAC, ``matching.verification``'s threshold and trials);
2. a matched dynamic-class keypoint of i **disagrees** when its Sampson distance to
   the epipolar geometry exceeds ``max_epipolar_px`` + ``max_epipolar_fraction`` times
   its image motion (pose errors grow with the motion);
3. otherwise its inverse depth along the epipolar line is compared with that of the
   ground where the object stands. The static inliers labelled ``ground_classes``
   (road, sidewalk; labels of the ``segment`` stage) give the ground plane: for a plane,
   inverse depth is linear in the normalised image coordinates (rho = w . x), fitted
   robustly (least squares, trimmed at 3 MADs). The object's contact point is the first
   unmasked pixel below the keypoint in its image column. An object that moves along
   the camera's direction of travel -- a lead car, oncoming traffic, people walking
   along the street -- keeps a perfect epipolar residual but sits at the wrong depth
   for where it touches the ground: it **disagrees** when the ratio of its inverse depth
   to the ground's leaves ``depth_ratio_range``, and **agrees** otherwise. The range is
   asymmetric: a static object's points lie at or behind its contact point (ratio up to
   1, plus noise), and well behind it (ratio down to 0.4) where a nearer object hides
   its contact (a row of parked cars).
   The pair abstains for the keypoint when the parallax that the ground depth would
   give there is under ``min_parallax_px`` or no ground plane could be fitted (fewer
   than ``min_ground_points`` ground inliers). Where the object reaches the bottom of
   the image (its contact is not visible: a parked car beside the camera) the epipolar
   test alone decides. ``depth_check: false`` uses the epipolar test alone everywhere
   (it cannot see objects moving along the direction of travel);
4. a pair whose static matches give no pose (fewer than ``min_static_matches`` inliers,
   or a median parallax of the static inliers under ``min_parallax_px``: the camera at
   rest or only rotating) abstains for all its keypoints.

With ``track_weight`` w > 0, a keypoint's votes become its own plus w times those of
the other keypoints of its track (the connected components of the dynamic-dynamic
matches of the window's pairs): a moving object moves in every frame, but a pair sees it
only where it has parallax and leaves the epipolar line, so the frames that can tell
vote for those that cannot.

A dynamic-class keypoint with at least ``min_votes`` votes is kept when at least
``min_agreement`` of them agree, else dropped as moving. A
keypoint with fewer votes (often: not matched in enough neighbours) takes the pooled
votes of the keypoints on the same connected component of the mask within
``pool_radius_px`` (an object moves as a whole; the radius keeps a passing car from
voting for the parked cars it overlaps in the image), and only what is still short of
``min_votes`` is dropped as unsure. Everything is vectorised over keypoints; the pairs run in order,
so the result is deterministic for a seed (RANSAC).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..config import ConfigError, merge
from ..features import on_mask
from ..matching import default_conf as matching_default_conf
from ..matching import Descriptors, mutual_nearest_neighbours
from ..sequence import Camera
from ..cityscapes import train_ids_of

#: Per-keypoint states written by the moving stage.
STATIC, KEPT, MOVING, UNSURE = 0, 1, 2, 3
STATE_NAMES = {STATIC: "static class", KEPT: "kept (agrees with the static scene)",
               MOVING: "dropped: moving", UNSURE: "dropped: unsure"}

default_conf = {
    "window": 2,                 # neighbours on each side whose matches vote
    "max_epipolar_px": 2.0,      # Sampson distance above which a match disagrees, plus
    "max_epipolar_fraction": 0.03,  # this share of the match's image motion (pose errors grow with it)
    "depth_check": True,         # compare with the surface below (False: epipolar test only)
    # allowed inverse depth / ground inverse depth at the contact point: an object's points lie
    # at or behind its contact (ratio <= 1; noise); far below 1 where a nearer object hides it
    "depth_ratio_range": [0.4, 1.3],
    "ground_classes": ["road", "sidewalk"],  # labels of the static inliers that fit the ground
    "min_ground_points": 8,      # ground inliers needed to fit the ground plane
    "min_parallax_px": 1.5,      # expected parallax of the reference; below: abstain
    "min_static_matches": 30,    # static-class matches needed to estimate the pose
    "min_votes": 2,              # votes needed to decide; fewer -> unsure
    "min_agreement": 0.5,        # share of agreeing votes that keeps a keypoint
    "pool_radius_px": 40.0,      # keypoints with too few votes pool those of the same mask
                                 # component within this radius (0: no pooling)
    "track_weight": 0.0,         # share of its track's votes a keypoint adds to its own
                                 # (0: own votes only; 1: every keypoint of a track votes alike)
}


def load_conf(conf=None):
    c = merge(default_conf, conf, where="segment.moving")
    if not isinstance(c.window, int) or c.window < 1:
        raise ConfigError(f"segment.moving.window must be an integer >= 1, got {c.window!r}")
    for key in ("max_epipolar_px", "min_parallax_px"):
        if float(c[key]) <= 0:
            raise ConfigError(f"segment.moving.{key} must be > 0, got {c[key]!r}")
    lo_hi = list(c.depth_ratio_range)
    if len(lo_hi) != 2 or not 0 < float(lo_hi[0]) < 1.0 < float(lo_hi[1]):
        raise ConfigError(f"segment.moving.depth_ratio_range must be [low < 1, high > 1], got {lo_hi}")
    try:
        train_ids_of(c.ground_classes)
    except ValueError as err:
        raise ConfigError(f"segment.moving.ground_classes: {err}") from None
    for key in ("min_ground_points", "min_static_matches", "min_votes"):
        if not isinstance(c[key], int) or c[key] < 1:
            raise ConfigError(f"segment.moving.{key} must be an integer >= 1, got {c[key]!r}")
    if float(c.pool_radius_px) < 0:
        raise ConfigError(f"segment.moving.pool_radius_px must be >= 0, got {c.pool_radius_px!r}")
    if not 0.0 <= float(c.track_weight) <= 1.0:
        raise ConfigError(f"segment.moving.track_weight must be in [0, 1], got {c.track_weight!r}")
    if not 0.0 < float(c.min_agreement) <= 1.0:
        raise ConfigError(f"segment.moving.min_agreement must be in (0, 1], got {c.min_agreement!r}")
    return c


def first_free_row_below(mask: np.ndarray) -> np.ndarray:
    """(H, W) int: for every pixel, the first row at or below it where ``mask`` is false (H if none)."""
    h = mask.shape[0]
    rows = np.where(mask, h, np.arange(h)[:, None]).astype(np.int32)
    return np.minimum.accumulate(rows[::-1], axis=0)[::-1]


def fit_inverse_depth_plane(x: np.ndarray, rho: np.ndarray, iterations: int = 3) -> np.ndarray | None:
    """w with rho ~= x . w for points of a plane (x: (N, 3) normalised coordinates), by least
    squares trimmed at 3 MADs of the residuals (``iterations`` refits); None if degenerate."""
    keep = np.isfinite(rho)
    w = None
    for _ in range(iterations + 1):
        if keep.sum() < 3:
            return None
        w, *_ = np.linalg.lstsq(x[keep], rho[keep], rcond=None)
        res = np.abs(x @ w - rho)
        mad = np.median(res[keep])
        keep = np.isfinite(rho) & (res <= 3.0 * 1.4826 * mad + 1e-12)
    return w


def sampson_px(E: np.ndarray, x1: np.ndarray, x2: np.ndarray, focal: float) -> np.ndarray:
    """Sampson distance (pixels, via ``focal``) of normalised matches x1 -> x2 (N, 3) under E."""
    Ex1 = x1 @ E.T
    Etx2 = x2 @ E
    num = np.einsum("ij,ij->i", x2, Ex1) ** 2
    den = Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2
    return focal * np.sqrt(num / np.maximum(den, 1e-300))


def inverse_depth(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Inverse depth rho in camera 1 (for |t| = 1) of normalised matches, and the lever.

    The point x1 / rho projects to pi(R x1 + rho t) in camera 2; rho minimises the
    algebraic distance to x2 (linear least squares, so points at infinity give 0 and
    points behind the camera negative values). ``lever`` is the image-plane length of
    d pi / d rho: the parallax (normalised units) per unit of inverse depth.
    """
    a = x1 @ R.T
    u, v = x2[:, 0], x2[:, 1]
    ra = np.stack([a[:, 0] - u * a[:, 2], a[:, 1] - v * a[:, 2]], axis=1)
    rb = np.stack([t[0] - u * t[2], t[1] - v * t[2]], axis=1)
    lever2 = np.einsum("ij,ij->i", rb, rb)
    rho = -np.einsum("ij,ij->i", ra, rb) / np.maximum(lever2, 1e-300)
    lever = np.sqrt(lever2) / np.maximum(np.abs(a[:, 2] + rho * t[2]), 1e-12)
    return rho, lever


@dataclass
class Frame:
    keypoints: np.ndarray  # (N, 2) COLMAP coordinates
    descriptors: Descriptors  # SIFT descriptors, matched with CPU-independent decisions
    dynamic: np.ndarray  # (N,) bool: on the dynamic mask
    ground: np.ndarray  # (N,) bool: labelled with a ground class
    component: np.ndarray  # (N,) int: connected component of the mask under the keypoint (0: none)
    free_below: np.ndarray  # first_free_row_below(mask)
    normalised: np.ndarray  # (N, 3) K^-1 [x, y, 1]


class MotionClassifier:
    """Classifies the dynamic-class keypoints of a sequence; see the module doc."""

    def __init__(self, conf, camera: Camera, matching_conf=None, seed: int = 0):
        import pycolmap

        from ..matching import pycolmap_camera

        self.conf = load_conf(conf)
        self.match_conf = merge(matching_default_conf, matching_conf, where="matching")
        self.camera = camera
        self._pcam = pycolmap_camera(camera)
        v = self.match_conf.verification
        ransac = pycolmap.RANSACOptions()
        ransac.max_error = float(v.max_error)
        ransac.confidence = float(v.confidence)
        ransac.min_num_trials = int(v.min_num_trials)
        ransac.max_num_trials = int(v.max_num_trials)
        ransac.min_inlier_ratio = float(v.min_inlier_ratio)
        ransac.random_seed = int(seed)
        self._ransac = ransac
        self._Kinv = np.linalg.inv(camera.K)
        self._focal = 0.5 * (camera.fx + camera.fy)
        self._ground_ids = train_ids_of(self.conf.ground_classes)

    def frame(self, feats: dict, mask: np.ndarray, labels: np.ndarray) -> Frame:
        """A frame's keypoints prepared for the tests (``mask``: dynamic, ``labels``: trainIds)."""
        kp = np.asarray(feats["keypoints"], np.float64)
        xyz = np.concatenate([kp, np.ones((len(kp), 1))], axis=1) @ self._Kinv.T
        ground = np.isin(labels, self._ground_ids)
        _, comp = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
        h, w = mask.shape
        rows = np.clip(np.floor(kp[:, 1]).astype(int), 0, h - 1)
        cols = np.clip(np.floor(kp[:, 0]).astype(int), 0, w - 1)
        return Frame(kp, Descriptors.of(feats["descriptors"]), on_mask(kp, mask),
                     on_mask(kp, ground) & ~on_mask(kp, mask), comp[rows, cols].astype(np.int64),
                     first_free_row_below(mask), xyz)

    def relative_pose(self, f0: Frame, f1: Frame, matches: np.ndarray):
        """(R, t, inlier matches) of cam1_from_cam0 from the static-static matches, or None.

        pycolmap's LO-RANSAC relative pose (tangent Sampson error); None when too few
        inliers or when the static inliers show less than ``min_parallax_px`` of parallax
        (camera at rest or turning on the spot: no depth to compare)."""
        import pycolmap

        static = matches[~f0.dynamic[matches[:, 0]] & ~f1.dynamic[matches[:, 1]]]
        if len(static) < self.conf.min_static_matches:
            return None
        found = pycolmap.estimate_relative_pose(self._pcam, f0.keypoints[static[:, 0]], self._pcam,
                                                f1.keypoints[static[:, 1]], self._ransac)
        if found is None or int(found["num_inliers"]) < self.conf.min_static_matches:
            return None
        inliers = static[np.asarray(found["inlier_mask"], bool).reshape(-1)]
        T = np.asarray(found["cam2_from_cam1"].matrix(), np.float64)
        R, t = T[:, :3], T[:, 3]
        norm = np.linalg.norm(t)
        if not np.isfinite(norm) or norm < 1e-12:
            return None
        t = t / norm
        rho, lever = inverse_depth(R, t, f0.normalised[inliers[:, 0]], f1.normalised[inliers[:, 1]])
        if np.median(self._focal * np.abs(rho) * lever) < float(self.conf.min_parallax_px):
            return None
        return R, t, inliers

    def votes(self, f0: Frame, f1: Frame, matches: np.ndarray, pose) -> tuple[np.ndarray, np.ndarray]:
        """(keypoint indices in f0, vote +1 agree / -1 disagree / 0 abstain) for the matched
        dynamic keypoints of f0 under ``pose`` = (R, t, static inliers) of f1 from f0."""
        c = self.conf
        dyn = matches[f0.dynamic[matches[:, 0]]]
        if not len(dyn):
            return np.zeros(0, np.int64), np.zeros(0, np.int8)
        R, t, inliers = pose
        E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R
        focal = self._focal
        x0, x1 = f0.normalised[dyn[:, 0]], f1.normalised[dyn[:, 1]]
        epi = sampson_px(E, x0, x1, focal)
        rho, lever = inverse_depth(R, t, x0, x1)
        # reference: the ground plane's inverse depth at the object's contact point
        ref = np.full(len(dyn), np.nan)
        unseen = np.zeros(len(dyn), bool)  # the object reaches the image bottom: no contact point
        ground = inliers[f0.ground[inliers[:, 0]]]
        if len(ground) >= c.min_ground_points:
            g0 = f0.normalised[ground[:, 0]]
            plane = fit_inverse_depth_plane(g0, inverse_depth(R, t, g0, f1.normalised[ground[:, 1]])[0])
            if plane is not None:
                h, w = f0.free_below.shape
                u = f0.keypoints[dyn[:, 0], 0]
                kx = np.clip(np.floor(u).astype(int), 0, w - 1)
                ky = np.clip(np.floor(f0.keypoints[dyn[:, 0], 1]).astype(int), 0, h - 1)
                row = f0.free_below[ky, kx]  # first unmasked row under the keypoint
                contact = np.stack([u, row + 0.5, np.ones(len(u))], axis=1) @ self._Kinv.T
                unseen = row >= h
                ref = np.where(unseen, np.nan, contact @ plane)
        expected_px = focal * np.abs(ref) * lever
        decisive = np.isfinite(ref) & (ref > 0) & (expected_px >= float(c.min_parallax_px))
        ratio = np.where(decisive, rho / np.where(decisive, ref, 1.0), np.nan)
        lo, hi = (float(v) for v in c.depth_ratio_range)
        depth_ok = (ratio >= lo) & (ratio <= hi)
        vote = np.ones(len(dyn), np.int8)
        if c.depth_check:
            vote[decisive & ~depth_ok] = -1
            # no ground plane, or too little parallax: abstain; where the contact is not
            # visible, the epipolar test alone decides
            vote[~decisive & ~unseen] = 0
        motion = np.linalg.norm(f1.keypoints[dyn[:, 1]] - f0.keypoints[dyn[:, 0]], axis=1)
        vote[epi > float(c.max_epipolar_px) + float(c.max_epipolar_fraction) * motion] = -1
        return dyn[:, 0], vote

    def classify(self, names: list[str], feats: dict[str, dict], load) -> dict[str, np.ndarray]:
        """Per frame, an int8 state (STATIC, KEPT, MOVING, UNSURE) for each keypoint of ``feats``.

        ``load(name)`` gives a frame's (bool dynamic mask, uint8 trainId labels) at image
        size; frames are prepared lazily and dropped once no later pair needs them.
        """
        c = self.conf

        def get(n):
            return self.frame(feats[n], *load(n))

        agree = {n: np.zeros(len(feats[n]["keypoints"]), np.int32) for n in names}
        total = {n: np.zeros(len(feats[n]["keypoints"]), np.int32) for n in names}
        dynamic, components = {}, {}
        links: list[tuple[int, int, np.ndarray]] = []  # (i, j, dynamic-dynamic matches)
        cache: dict[int, Frame] = {}
        for i in range(len(names)):
            if i not in cache:
                cache[i] = get(names[i])
            dynamic[names[i]], components[names[i]] = cache[i].dynamic, cache[i].component
            for j in range(i + 1, min(i + c.window, len(names) - 1) + 1):
                if j not in cache:
                    cache[j] = get(names[j])
                f0, f1 = cache[i], cache[j]
                if not (f0.dynamic.any() or f1.dynamic.any()):
                    continue
                m = mutual_nearest_neighbours(f0.descriptors, f1.descriptors, self.match_conf.max_ratio,
                                              self.match_conf.max_distance, self.match_conf.cross_check)
                if c.track_weight > 0:
                    links.append((i, j, m[f0.dynamic[m[:, 0]] & f1.dynamic[m[:, 1]]]))
                pose = self.relative_pose(f0, f1, m) if len(m) else None
                if pose is None:
                    continue
                R, t, inl = pose
                backward = (R.T, -R.T @ t, inl[:, ::-1])  # cam_i from cam_j
                for name, fa, fb, mm, p in ((names[i], f0, f1, m, pose),
                                            (names[j], f1, f0, m[:, ::-1], backward)):
                    idx, vote = self.votes(fa, fb, mm, p)
                    np.add.at(agree[name], idx, (vote > 0).astype(np.int32))
                    np.add.at(total[name], idx, (vote != 0).astype(np.int32))
            cache.pop(i, None)
        if c.track_weight > 0:
            agree, total = pool_tracks([agree[n] for n in names], [total[n] for n in names], links,
                                       float(c.track_weight))
            agree, total = dict(zip(names, agree)), dict(zip(names, total))
        return {n: self.decide(dynamic[n], components[n], feats[n]["keypoints"], agree[n], total[n])
                for n in names}

    def decide(self, dynamic: np.ndarray, component: np.ndarray, keypoints: np.ndarray,
               agree: np.ndarray, total: np.ndarray) -> np.ndarray:
        """States from the votes: a keypoint with ``min_votes`` votes decides by its own; with
        ``pool_radius_px`` > 0 the others take the pooled votes of the keypoints on the same
        mask component within that radius."""
        c = self.conf
        agree, total = agree.astype(np.float64), total.astype(np.float64)
        own = total >= c.min_votes
        radius = float(c.pool_radius_px)
        todo = np.nonzero(dynamic & ~own)[0]
        voters = np.nonzero(dynamic & (total > 0))[0]
        if radius > 0 and len(todo) and len(voters):
            kp = np.asarray(keypoints, np.float64)
            d2 = ((kp[todo, None, :] - kp[None, voters, :]) ** 2).sum(axis=2)
            near = (d2 <= radius * radius) & (component[todo, None] == component[None, voters])
            agree, total = agree.copy(), total.copy()
            agree[todo] = near.astype(np.float64) @ agree[voters]
            total[todo] = near.astype(np.float64) @ total[voters]
        decided = dynamic & (total >= c.min_votes)
        keep = decided & (agree >= float(c.min_agreement) * np.maximum(total, 1))
        s = np.full(len(dynamic), STATIC, np.int8)
        s[dynamic] = UNSURE
        s[decided] = MOVING
        s[keep] = KEPT
        return s


def pool_tracks(agree: list[np.ndarray], total: list[np.ndarray], links, weight: float):
    """Votes of each keypoint plus ``weight`` times those of the rest of its track.

    ``links``: (i, j, matches) of dynamic-class keypoints between frames i and j; the
    connected components of these matches are the tracks. A moving object moves in
    every frame, but a pair sees it only where it has parallax and leaves the epipolar
    line: pooling along the track lets the frames that can tell decide for those that
    cannot. Returns float arrays per frame.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    offsets = np.cumsum([0] + [len(a) for a in agree])
    a = np.concatenate(agree).astype(np.float64)
    t = np.concatenate(total).astype(np.float64)
    edges = [np.stack([m[:, 0] + offsets[i], m[:, 1] + offsets[j]], axis=1) for i, j, m in links if len(m)]
    if edges:
        e = np.concatenate(edges)
        n = int(offsets[-1])
        graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
        _, track = connected_components(graph, directed=False)
        a = a + weight * (np.bincount(track, a)[track] - a)
        t = t + weight * (np.bincount(track, t)[track] - t)
    return ([a[offsets[k]:offsets[k + 1]] for k in range(len(agree))],
            [t[offsets[k]:offsets[k + 1]] for k in range(len(agree))])


def counts(states: np.ndarray) -> dict[str, int]:
    """Per-frame summary: kept-static, dropped-moving and dropped-unsure dynamic-class keypoints."""
    return {"static_class": int((states == STATIC).sum()), "kept_static": int((states == KEPT).sum()),
            "dropped_moving": int((states == MOVING).sum()),
            "dropped_unsure": int((states == UNSURE).sum())}
