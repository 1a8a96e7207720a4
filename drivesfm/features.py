"""SIFT keypoints with pycolmap, stored hloc-style in HDF5.

``features.h5`` holds one group per image name with

- ``keypoints``   (N, 2) float32, COLMAP convention: (0, 0) is the top-left corner
  of the top-left pixel, so pixel centres are at +0.5;
- ``scales``, ``orientations`` (N,) float32;
- ``descriptors`` (N, 128) uint8 (COLMAP's 512 * L1-root-SIFT, clipped);

and the attribute ``image_size`` = (width, height). The file's root attributes
record the extraction config.
"""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from .config import merge, to_dict
from .io import InputError, atomic_path

default_conf = {
    "max_num_features": 2048,
    # 0 works on the original resolution; COLMAP's default -1 upsamples 2x and is
    # 3-8x slower for little gain on driving footage (see docs/architecture.md).
    "first_octave": 0,
    "num_octaves": 4,
    "octave_resolution": 3,
    "peak_threshold": 0.0066667,
    "edge_threshold": 10.0,
    "upright": False,
    "num_threads": 2,
}


class SiftExtractor:
    """pycolmap's CPU SIFT configured from ``default_conf`` keys."""

    def __init__(self, conf=None):
        import pycolmap

        self.conf = merge(default_conf, conf, where="features")
        opts = pycolmap.FeatureExtractionOptions()
        opts.num_threads = int(self.conf.num_threads)
        opts.use_gpu = False
        sift = opts.sift
        sift.max_num_features = int(self.conf.max_num_features)
        sift.first_octave = int(self.conf.first_octave)
        sift.num_octaves = int(self.conf.num_octaves)
        sift.octave_resolution = int(self.conf.octave_resolution)
        sift.peak_threshold = float(self.conf.peak_threshold)
        sift.edge_threshold = float(self.conf.edge_threshold)
        sift.upright = bool(self.conf.upright)
        self._sift = pycolmap.Sift(opts, pycolmap.Device.cpu)

    def __call__(self, image: np.ndarray) -> dict[str, np.ndarray]:
        """Keypoints and descriptors of a grayscale uint8 image."""
        if image.ndim != 2 or image.dtype != np.uint8:
            raise ValueError(f"SIFT expects a grayscale uint8 image, got {image.dtype} {image.shape}")
        kps, desc = self._sift.extract(np.ascontiguousarray(image))
        desc_u8 = np.clip(np.round(desc * 512.0), 0, 255).astype(np.uint8)
        return {
            "keypoints": kps[:, :2].astype(np.float32),
            "scales": kps[:, 2].astype(np.float32),
            "orientations": kps[:, 3].astype(np.float32),
            "descriptors": desc_u8,
            "image_size": np.array([image.shape[1], image.shape[0]], dtype=np.int32),
        }


FEATURE_KEYS = ("keypoints", "scales", "orientations", "descriptors")


def write_features(path: str | Path, features: dict[str, dict], attrs: dict | None = None) -> None:
    """Write ``{name: {keypoints, scales, orientations, descriptors, image_size}}`` atomically."""
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            for key, value in (attrs or {}).items():
                f.attrs[key] = value if not isinstance(value, dict) else json.dumps(value)
            for name, feats in features.items():
                g = f.create_group(name)
                for key in FEATURE_KEYS:
                    g.create_dataset(key, data=feats[key])
                g.attrs["image_size"] = feats["image_size"]


def read_features(path: str | Path, names: list[str] | None = None) -> dict[str, dict]:
    """Read features of all (or the given) images; InputError names a missing image."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: features file not found")
    out = {}
    with h5py.File(path, "r") as f:
        for name in names if names is not None else list(f.keys()):
            if name not in f:
                raise InputError(f"{path}: no features for image {name!r}")
            g = f[name]
            out[name] = {key: g[key][()] for key in FEATURE_KEYS}
            out[name]["image_size"] = np.asarray(g.attrs["image_size"])
    return out


def select(feats: dict, keep: np.ndarray) -> dict:
    """The subset of one image's features where ``keep`` is true."""
    out = {key: feats[key][keep] for key in FEATURE_KEYS}
    out["image_size"] = feats["image_size"]
    return out


def on_mask(keypoints: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Which keypoints (COLMAP coordinates) fall on a true pixel of ``mask`` (H, W bool)."""
    h, w = mask.shape
    # COLMAP coordinates: pixel (r, c) covers [c, c+1) x [r, r+1).
    cols = np.clip(np.floor(keypoints[:, 0]).astype(int), 0, w - 1)
    rows = np.clip(np.floor(keypoints[:, 1]).astype(int), 0, h - 1)
    return mask[rows, cols]


def drop_masked(feats: dict, mask: np.ndarray) -> tuple[dict, int]:
    """Drop keypoints that fall on ``mask``; returns the kept features and the count dropped."""
    dropped = on_mask(feats["keypoints"], mask)
    return select(feats, ~dropped), int(dropped.sum())


def extraction_attrs(conf) -> dict:
    return {"config": json.dumps(to_dict(conf)), "coordinates": "colmap"}
