"""Featuremetric refinement (after Pixel-Perfect SfM): keypoint adjustment before mapping,
bundle adjustment after.

API for the stage scripts
=========================

Configuration (``params.refine``; presets in ``conf/refine/{default,low_memory,off}.yaml``)::

    from drivesfm import refinement
    conf = refinement.load_conf(params.refine)     # strict: unknown keys raise ConfigError

Before mapping (keypoint adjustment; coordinates in the COLMAP convention, pixel
(0, 0) has its centre at (0.5, 0.5))::

    keypoints, ka_stats = refinement.refine_keypoints(
        images,      # name -> uint8 (H, W) array, or a path (read lazily), or a callable name -> array
        keypoints,   # name -> (N, 2) float32
        matches,     # (name0, name1) -> (M, 2) int keypoint indices (verified), or
                     # drivesfm.artifacts.read_matches() output {pair: {"matches", "scores"}}
        scores,      # (name0, name1) -> (M,) float32 in [0, 1] (match confidence), or None
        conf,
        executor)    # optional drivesfm.executor.Executor for the dense features (default: in process)
    # -> keypoints: name -> (N, 2) float32, same shapes and order; ka_stats: dict (JSON-ready)

After mapping (bundle adjustment, in place on a pycolmap.Reconstruction whose 2D
points are the keypoints the mapper was given)::

    ba_stats = refinement.refine_reconstruction(rec, images, conf, executor,
                                                labels=labels, road_conf=params.road)
    # rec: poses and 3D points updated (intrinsics only with BA.refine_intrinsics)
    # ba_stats["reprojection_error_before_px"], ["reprojection_error_after_px"], ...
    # ba_stats["height_prior"]: the constant-camera-height BA that follows (labels:
    # name -> Cityscapes trainIds; without them it is skipped and says so)

Both return ``{"applied": False, ...}`` and change nothing when ``enabled`` (or
``KA.apply`` / ``BA.apply``) is false. Both extract the dense features they need
(patches only around the keypoints that are matched, resp. observe a 3D point).
Statistics keys ending in ``time_s`` are wall times (the stages move them to
``timings/``).

A KA stage, for example::

    feats = drivesfm.artifacts.read_features(features_h5)
    kps, stats = refinement.refine_keypoints(
        {n: seq.image_path(n) for n in seq.names}, {n: f["keypoints"] for n, f in feats.items()},
        drivesfm.artifacts.read_matches(matches_h5), None, params.refine)
    # write feats with the new keypoints; write_json(metrics, stats)

and a BA stage: ``rec = pycolmap.Reconstruction(model_dir)``, ``refine_reconstruction(rec,
{n: seq.image_path(n) ...}, params.refine)``, ``rec.write(out_dir)``. Featuremetric BA
lowers the trajectory error but can raise the geometric reprojection error to the
keypoints (it aligns features, not keypoints): see docs/refinement.md.

Lower level (modules): ``refinement.dense`` (``DenseExtractor``, ``extract_features``,
``FeaturePatches.interpolate``), ``refinement.keypoint_adjustment`` (``build_tracks``,
``keypoint_adjustment``), ``refinement.bundle_adjustment`` (``bundle_adjustment``),
``refinement.height_prior`` (``height_prior_adjustment``), and what both BAs share:
``refinement.problem`` (``gather``, ``project``, ``write_back``, ``reprojection_errors``) and
``refinement.levenberg`` (``minimise``, the one Levenberg-Marquardt loop, and ``SchurSolver``).
Results are deterministic: no random initialisation anywhere.
"""
from __future__ import annotations

import time
from typing import Any, Callable, Mapping

import numpy as np

from ..config import boolean, merge, to_dict
from . import bundle_adjustment, dense, height_prior, keypoint_adjustment
from . import bundle_adjustment as _ba
from . import dense as _dense
from . import height_prior as _hp
from . import keypoint_adjustment as _ka
from .problem import observation_keypoints, observation_mask, reprojection_errors
from .dense import DenseExtractor, FeaturePatches, extract_features
from .keypoint_adjustment import Tracks, build_tracks

__all__ = [
    "default_conf", "load_conf", "refine_keypoints", "refine_reconstruction", "matched_keypoints",
    "DenseExtractor", "FeaturePatches", "extract_features", "Tracks", "build_tracks",
    "reprojection_errors", "observation_keypoints", "observation_mask",
    "dense", "keypoint_adjustment", "bundle_adjustment", "height_prior",
]

default_conf: dict[str, Any] = {
    "enabled": True,
    "dense_features": _dense.default_conf,
    "KA": _ka.default_conf,
    "height_prior": _hp.default_conf,
    "BA": _ba.default_conf,
}
rules = {
    "enabled": boolean(),
    "dense_features": _dense.rules,
    "KA": _ka.rules,
    "height_prior": _hp.rules,
    "BA": _ba.rules,
}


def load_conf(conf: Mapping[str, Any] | None = None, where: str = "refine"):
    """The full refinement config: defaults merged with ``conf``, every part validated."""
    c = merge(default_conf, conf, where=where, rules=rules)
    c.dense_features = _dense.load_conf(c.dense_features, where=f"{where}.dense_features")
    c.KA = _ka.load_conf(c.KA, where=f"{where}.KA")
    c.height_prior = _hp.load_conf(c.height_prior, where=f"{where}.height_prior")
    c.BA = _ba.load_conf(c.BA, where=f"{where}.BA")
    return c


def matched_keypoints(matches: Mapping[tuple[str, str], np.ndarray]) -> dict[str, np.ndarray]:
    """name -> sorted unique indices of keypoints that appear in at least one match."""
    per: dict[str, list[np.ndarray]] = {}
    for (a, b), m in matches.items():
        m = np.asarray(m).reshape(-1, 2)
        per.setdefault(a, []).append(m[:, 0])
        per.setdefault(b, []).append(m[:, 1])
    return {n: np.unique(np.concatenate(v).astype(np.int64)) for n, v in per.items()}


def _split_matches(matches, scores):
    """Accept ``drivesfm.artifacts.read_matches`` output ({pair: {"matches", "scores"}}) too."""
    if matches and isinstance(next(iter(matches.values())), Mapping):
        if scores is None:
            scores = {p: r["scores"] for p, r in matches.items() if "scores" in r}
        matches = {p: r["matches"] for p, r in matches.items()}
    return matches, scores


def _used_conf(c, *steps: str) -> dict:
    """The part of the refinement config that one stage's steps read (its declared params)."""
    return {"enabled": c.enabled, "dense_features": to_dict(c.dense_features),
            **{step: to_dict(c[step]) for step in steps}}


def refine_keypoints(images: Mapping[str, Any] | Callable[[str], np.ndarray],
                     keypoints: Mapping[str, np.ndarray],
                     matches: Mapping[tuple[str, str], np.ndarray],
                     scores: Mapping[tuple[str, str], np.ndarray] | None = None,
                     conf: Mapping[str, Any] | None = None, executor=None):
    """Keypoint adjustment: ``(keypoints, stats)``; dense features as tasks of ``executor``."""
    c = load_conf(conf)
    matches, scores = _split_matches(matches, scores)
    out = {n: np.array(k, np.float32, copy=True).reshape(-1, 2) for n, k in keypoints.items()}
    if not (c.enabled and c.KA.apply):
        return out, {"applied": False}
    t0 = time.perf_counter()
    stats: dict[str, Any] = {"applied": True}
    features = extract_features(images, keypoints, c.dense_features, keep=matched_keypoints(matches),
                                executor=executor)
    stats["dense_time_s"] = time.perf_counter() - t0
    stats["features_mb"] = features.nbytes / 2**20
    stats["num_patches"] = len(features)
    out, ka_stats = _ka.keypoint_adjustment(keypoints, matches, features, c.KA, scores=scores)
    stats.update(ka_stats)
    stats["total_time_s"] = time.perf_counter() - t0
    stats["conf"] = _used_conf(c, "KA")
    return out, stats


def refine_reconstruction(rec, images: Mapping[str, Any] | Callable[[str], np.ndarray],
                          conf: Mapping[str, Any] | None = None, executor=None,
                          labels: Callable[[str], np.ndarray] | Mapping[str, np.ndarray] | None = None,
                          road_conf: Mapping[str, Any] | None = None) -> dict:
    """Bundle adjustment of ``rec`` in place, after mapping; returns statistics.

    First the featuremetric BA (``BA.apply``): dense features are extracted around every
    2D point of ``rec`` that observes a 3D point, as tasks of ``executor``
    (:mod:`drivesfm.executor`; default: in this process). Then, with
    ``height_prior.enabled`` and ``labels`` (image name -> Cityscapes trainIds), the
    geometric BA with a constant camera height (:mod:`.height_prior`; ``road_conf``: the
    road stage's settings that say which points are road), under ``"height_prior"`` in
    the statistics: it holds the scale along the route, which the featuremetric BA
    (scale fixed by two cameras only) leaves where mapping put it.
    """
    c = load_conf(conf)
    if not c.enabled:
        return {"applied": False}
    t0 = time.perf_counter()
    stats: dict[str, Any] = {"applied": bool(c.BA.apply)}
    if c.BA.apply:
        features = extract_features(images, observation_keypoints(rec), c.dense_features,
                                    keep=observation_mask(rec), executor=executor)
        stats["dense_time_s"] = time.perf_counter() - t0
        stats["features_mb"] = features.nbytes / 2**20
        stats.update(_ba.bundle_adjustment(rec, features, c.BA))
    if c.height_prior.enabled:
        if labels is None:
            stats["height_prior"] = {"applied": False, "reason": "no road labels given"}
        else:
            stats["height_prior"] = _hp.height_prior_adjustment(rec, labels, c.height_prior, road_conf)
    stats["total_time_s"] = time.perf_counter() - t0
    stats["conf"] = _used_conf(c, "BA", "height_prior")
    return stats
