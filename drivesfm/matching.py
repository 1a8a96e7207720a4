"""Descriptor matching of listed pairs and two-view geometric verification (pycolmap).

A pair's result is its verified (inlier) keypoint index pairs, their scores
(cosine similarity of the matched descriptors, a match confidence in [0, 1] used
as weight by keypoint refinement), the number of putative matches and COLMAP's
two-view configuration (e.g. CALIBRATED, DEGENERATE) and the pair's parallax
(``tri_angle``: median triangulation angle of the inliers in degrees, NaN when
unverified). Pairs that fail
verification keep zero matches, so ``matches.h5``
(:func:`drivesfm.artifacts.write_matches`) lists exactly the pairs asked for.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import integer, merge, number
from .sequence import Camera

default_conf = {
    "max_ratio": 0.8,
    "max_distance": 0.7,
    "cross_check": True,
    "verification": {
        "min_num_inliers": 15,
        "max_error": 4.0,  # RANSAC threshold, pixels
        "confidence": 0.999,
        "min_num_trials": 100,
        "max_num_trials": 10000,
        "min_inlier_ratio": 0.25,
    },
}
rules = {
    "max_ratio": number(above=0, max=1),
    "max_distance": number(above=0),
    "verification": {
        "min_num_inliers": integer(min=1),
        "max_error": number(above=0),
        "confidence": number(above=0, max=1),
        "min_num_trials": integer(min=1),
        "max_num_trials": integer(min=1),
        "min_inlier_ratio": number(min=0, max=1),
    },
}


def pycolmap_camera(camera: Camera):
    """The known PINHOLE camera as pycolmap's, for its calibrated two-view estimators."""
    import pycolmap

    return pycolmap.Camera(model="PINHOLE", width=camera.width, height=camera.height,
                           params=[camera.fx, camera.fy, camera.cx, camera.cy])


def unit_descriptors(desc: np.ndarray) -> np.ndarray:
    """uint8 SIFT descriptors as float32 unit vectors (for retrieval; matching uses :class:`Descriptors`)."""
    unit = desc.astype(np.float32)
    unit /= np.maximum(np.linalg.norm(unit, axis=1, keepdims=True), 1e-6)
    return unit


@dataclass(frozen=True)
class Descriptors:
    """uint8 SIFT descriptors held as float32 integers, with their inverse norms.

    Why not unit vectors: a product of unit vectors is rounded in an order that depends on
    the BLAS kernel (AVX2, AVX-512 ...), so a nearest-neighbour or ratio decision can flip
    from one CPU to another. Products of the integer values are exact in float32 whatever
    the order (128 x 255 x 255 < 2^24), and the cosine is then two correctly rounded
    multiplications: the same bits on every x86-64 machine.
    """

    values: np.ndarray    # (N, 128) float32, integer-valued
    inv_norm: np.ndarray  # (N,) float32

    @classmethod
    def of(cls, desc: np.ndarray) -> "Descriptors":
        values = np.asarray(desc, dtype=np.uint8).astype(np.float32)
        squares = (values * values).sum(axis=1)  # exact: integers below 2^24
        return cls(values, (np.float32(1.0) / np.maximum(np.sqrt(squares), np.float32(1e-6))).astype(np.float32))

    def __len__(self) -> int:
        return len(self.values)

    def cosine(self, other: "Descriptors") -> np.ndarray:
        """(N, M) cosine similarities, the same bits on any CPU."""
        sim = self.values @ other.values.T
        sim *= self.inv_norm[:, None]
        sim *= other.inv_norm[None, :]
        return sim

    def pair_cosine(self, other: "Descriptors", pairs: np.ndarray) -> np.ndarray:
        """Cosine of the descriptor pairs ``pairs`` (K, 2), exact as :meth:`cosine`."""
        dots = np.einsum("ij,ij->i", self.values[pairs[:, 0]].astype(np.int64),
                         other.values[pairs[:, 1]].astype(np.int64)).astype(np.float32)
        return dots * self.inv_norm[pairs[:, 0]] * other.inv_norm[pairs[:, 1]]


def mutual_nearest_neighbours(d0: Descriptors, d1: Descriptors, max_ratio: float = 0.8,
                              max_distance: float = 0.7, cross_check: bool = True) -> np.ndarray:
    """COLMAP's SIFT matching rule, vectorised, with CPU-independent decisions (:class:`Descriptors`).

    A match (i, j) needs j to be i's nearest neighbour with distance below
    ``max_distance`` and below ``max_ratio`` times the second-nearest distance
    (Lowe's ratio test), and, with ``cross_check``, i to be j's nearest neighbour.
    (pycolmap's CPU matcher applies the same rule but is several times slower here.)
    """
    if len(d0) < 2 or len(d1) < 2:
        return np.zeros((0, 2), np.int64)
    sim = d0.cosine(d1)
    rows = np.arange(len(d0))
    best = np.argmax(sim, axis=1)
    s1 = sim[rows, best]
    sim[rows, best] = -np.inf
    s2 = sim.max(axis=1)
    sim[rows, best] = s1
    d1_ = np.sqrt(np.maximum(2.0 - 2.0 * s1, 0.0))
    d2_ = np.sqrt(np.maximum(2.0 - 2.0 * s2, 0.0))
    idx = np.nonzero((d1_ < max_distance) & (d1_ < max_ratio * d2_))[0]
    if cross_check and len(idx):  # only the survivors' columns: a full column argmax costs half the matmul
        idx = idx[np.argmax(sim[:, best[idx]], axis=0) == idx]
    return np.stack([idx, best[idx]], axis=1)


class PairMatcher:
    """Mutual nearest-neighbour SIFT matching with ratio test, then calibrated RANSAC (pycolmap)."""

    def __init__(self, conf, camera: Camera, seed: int = 0):
        import pycolmap

        self.conf = merge(default_conf, conf, where="matching", rules=rules)
        v = self.conf.verification
        topts = pycolmap.TwoViewGeometryOptions()
        topts.min_num_inliers = int(v.min_num_inliers)
        topts.ransac.max_error = float(v.max_error)
        topts.ransac.confidence = float(v.confidence)
        topts.ransac.min_num_trials = int(v.min_num_trials)
        topts.ransac.max_num_trials = int(v.max_num_trials)
        topts.ransac.min_inlier_ratio = float(v.min_inlier_ratio)
        topts.ransac.random_seed = int(seed)
        self._two_view_opts = topts
        self._camera = pycolmap_camera(camera)

    def match(self, name0: str, feats0: dict, name1: str, feats1: dict,
              prepared: dict | None = None) -> dict:
        """One pair; ``prepared``: a dict that keeps each image's :class:`Descriptors` between calls."""
        import pycolmap

        prepared = {} if prepared is None else prepared
        xy0, u0 = _prepare(prepared, name0, feats0)
        xy1, u1 = _prepare(prepared, name1, feats1)
        c = self.conf
        putative = mutual_nearest_neighbours(u0, u1, c.max_ratio, c.max_distance, c.cross_check)
        empty = {"matches": np.zeros((0, 2), np.int32), "scores": np.zeros(0, np.float32),
                 "num_putative": int(len(putative)), "tri_angle": float("nan")}
        if len(putative) < self._two_view_opts.min_num_inliers:
            return {**empty, "config": "UNDEFINED"}
        geom = pycolmap.estimate_calibrated_two_view_geometry(
            self._camera, xy0, self._camera, xy1, putative.astype(np.uint32), self._two_view_opts)
        inliers = np.asarray(geom.inlier_matches, dtype=np.int64).reshape(-1, 2)
        config = pycolmap.TwoViewGeometryConfiguration(geom.config).name
        if len(inliers) < self._two_view_opts.min_num_inliers:
            return {**empty, "config": config}
        scores = u0.pair_cosine(u1, inliers).clip(0, 1)
        # Median triangulation angle of the inliers: the pair's parallax (what the adaptive
        # window and COLMAP's initial-pair check measure a baseline by).
        tri_angle = float("nan")
        if pycolmap.estimate_two_view_geometry_pose(self._camera, xy0, self._camera, xy1, geom):
            tri_angle = float(np.degrees(geom.tri_angle))
        return {"matches": inliers.astype(np.int32), "scores": scores.astype(np.float32),
                "config": config, "num_putative": int(len(putative)), "tri_angle": tri_angle}


def _prepare(prepared: dict, name: str, feats: dict) -> tuple[np.ndarray, Descriptors]:
    if name not in prepared:
        prepared[name] = (feats["keypoints"].astype(np.float64), Descriptors.of(feats["descriptors"]))
    return prepared[name]


def worker_matcher(conf: dict, camera: dict, seed: int, threads: int | None = None) -> PairMatcher:
    """An executor worker's matcher (:mod:`drivesfm.executor`; BLAS threads are set per process)."""
    return PairMatcher(conf, Camera.from_dict(camera), seed=seed)


def match_pairs(matcher: PairMatcher, pairs: list[tuple[str, dict, str, dict]]) -> list[dict]:
    """Chunk function: :meth:`PairMatcher.match` of each ``(name0, feats0, name1, feats1)``.

    Every pair is verified with the same RANSAC seed, so a pair's result does not depend
    on the chunk it is in or on the pairs before it.
    """
    prepared: dict = {}
    return [matcher.match(a, fa, b, fb, prepared) for a, fa, b, fb in pairs]
