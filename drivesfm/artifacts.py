"""The pipeline's artifacts: where every stage output lives, and the paired read/write of each.

Paths are relative to the repository root (where DVC runs the stages) and match
``dvc.yaml``. Formats (documented in docs/architecture.md):

- ``data/sequence/``: :mod:`drivesfm.sequence` (frames, camera, ground truth);
- ``data/masks/<name>``: 8-bit PNG, 255 on dynamic objects, 0 elsewhere; read back
  as ``> 127`` (:func:`write_mask`, :func:`read_mask`);
- ``features.h5``: one group per image with ``keypoints`` (N, 2) float32 in COLMAP
  coordinates (the top-left image corner is (0, 0), pixel centres at +0.5),
  ``scales``, ``orientations`` (N,) float32, ``descriptors`` (N, 128) uint8 and the
  attribute ``image_size`` = (width, height); root attributes describe the file;
- ``pairs.txt``: one ``name0 name1`` per line, name0 the earlier frame;
- ``matches.h5``: one table of the listed pairs, ordered by (name0, name1), with
  columns ``images`` (K,) image names, ``pairs`` (P, 2) int32 indices into ``images``,
  ``offsets`` (P + 1,) int64 (pair p's matches are rows ``offsets[p]:offsets[p+1]``),
  ``matches`` (M, 2) int32 verified keypoint indices, ``scores`` (M,) float32
  descriptor cosine similarity, ``num_putative`` (P,) int32, ``config`` (P,) COLMAP's
  two-view configuration and ``tri_angle`` (P,) float64 (median triangulation angle of
  the inliers, degrees); pairs that failed verification have zero matches; root
  attribute ``format`` = :data:`MATCHES_FORMAT`. (A table, not a group per pair: an
  exhaustive 150-frame run has 11,175 pairs, which h5py reads group by group in 10 s
  and as columns in milliseconds. Files of the earlier group-per-pair layout, without
  ``format``, are still read.)
- ``matches/<variant>/revisits.json`` (variants with ``pairs.revisits.enabled``): the
  revisit search's settings, counts, and every candidate, ``accepted`` or ``rejected``
  with its reason (:func:`drivesfm.pairs.revisits.find_revisits`; :func:`write_revisits`);
- ``models/*/<variant>/sparse/``: a COLMAP binary model, absent when mapping failed;
- ``road/<variant>/``: ``frames.csv`` (one row per frame, :data:`ROAD_COLUMNS`: its
  camera height above the local road plane, or why it has none), and with a scale
  ``orthophoto.png`` (8-bit top view of the road, 0 = not seen) and ``surface.ply``
  (binary PLY, one vertex per orthophoto cell: ``x, y, z`` float32 metres in the model
  frame, grey ``red = green = blue`` uint8) (:func:`write_road_frames`,
  :func:`write_surface` and their readers);
- ``summary.json`` in every stage folder: deterministic facts about the output
  (counts, settings), no wall times: those are in ``timings/`` (:mod:`drivesfm.timing`).
"""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from .io import ImageFile, InputError, atomic_path, encode_png, read_json, write_json

SEQUENCE = Path("data/sequence")
FRAME_LIST = SEQUENCE / "frames.txt"  # the frame names, in order (drivesfm.sequence)
MASKS = Path("data/masks")
LABELS = MASKS / "labels"  # the segment stage's per-frame Cityscapes trainIds
METRICS = Path("metrics")
TIMINGS = Path("timings")
REPORT = Path("reports/report.md")
FIGURES = Path("reports/figures")

#: Every folder a stage writes into (the debris of a killed stage is looked for there).
ARTIFACT_ROOTS = ("data", "features", "pairs", "matches", "models", "road", "eval", "metrics", "timings",
                  "reports")

SUMMARY = "summary.json"
FEATURES = "features.h5"
PAIRS = "pairs.txt"
MATCHES = "matches.h5"
REVISITS = "revisits.json"  # matches/<variant>/: the revisit candidates, accepted and rejected
MODEL = "sparse"
ROAD_FRAMES = "frames.csv"
ORTHOPHOTO = "orthophoto.png"
SURFACE = "surface.ply"
ROAD_TRAJECTORY = "trajectory.txt"  # road/<variant>/: the drift-corrected path (poses.txt format), metres
KEYPOINT_STATES = "states.h5"  # features/moving: a policy-`moving` state per keypoint of features/all
# eval/<variant>/: the final estimate under the headline alignment (poses.txt format), and the two DVC
# plots: per-frame ATE and RPE, top-view positions of the ground truth and that estimate
EVAL_TRAJECTORY = "trajectory.txt"
EVAL_FRAMES = "frames.csv"
EVAL_TOP_VIEW = "top_view.csv"


def keypoints_dir(keypoints: str) -> Path:
    """``features/all`` (every SIFT keypoint) or ``features/static`` (dynamic ones dropped)."""
    return Path("features") / keypoints


def refined_keypoints_dir(variant: str) -> Path:
    return Path("features/refined") / variant


def pairs_dir(variant: str) -> Path:
    return Path("pairs") / variant


def matches_dir(variant: str) -> Path:
    return Path("matches") / variant


def mapped_dir(variant: str) -> Path:
    return Path("models/mapped") / variant


def refined_dir(variant: str) -> Path:
    return Path("models/refined") / variant


def road_dir(variant: str) -> Path:
    return Path("road") / variant


def eval_dir(variant: str) -> Path:
    return Path("eval") / variant


def metrics_path(variant: str) -> Path:
    return METRICS / f"{variant}.json"


def timing_path(stage: str) -> Path:
    return TIMINGS / f"{stage}.json"


# --------------------------------------------------------------------------- summaries

def read_summary(folder: str | Path) -> dict:
    return read_json(Path(folder) / SUMMARY)


def write_summary(folder: str | Path, summary: dict) -> None:
    write_json(Path(folder) / SUMMARY, summary)


# --------------------------------------------------------------------------- masks

def encode_mask(mask: np.ndarray) -> bytes:
    """A boolean mask as the bytes of an 8-bit PNG (255 = masked)."""
    return encode_png(mask.astype(np.uint8) * 255)


def write_mask(path: str | Path, mask: np.ndarray) -> None:
    """A boolean mask as an 8-bit PNG (255 = masked). Not atomic: use inside an atomic dir."""
    Path(path).write_bytes(encode_mask(mask))


def decode_mask(file: ImageFile) -> np.ndarray:
    """A mask PNG's bytes as a boolean array (pixels above 127)."""
    return file.decode() > 127


def read_mask(path: str | Path) -> np.ndarray:
    """A mask PNG as a boolean array (pixels above 127)."""
    return decode_mask(ImageFile.read(path))


# --------------------------------------------------------------------------- features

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


def write_keypoint_states(path: str | Path, states: dict[str, np.ndarray], state_names) -> None:
    """Per image, one int8 state per keypoint of ``features/all`` (``state_names[i]``: state i)."""
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["states"] = json.dumps(list(state_names))
            for name, st in states.items():
                f.create_dataset(name, data=np.asarray(st, dtype=np.int8))


def read_keypoint_states(path: str | Path, names: list[str]) -> dict[str, np.ndarray]:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: keypoint states file not found")
    with h5py.File(path, "r") as f:
        missing = [n for n in names if n not in f]
        if missing:
            raise InputError(f"{path}: no keypoint states for image {missing[0]!r}")
        return {n: f[n][()] for n in names}


# --------------------------------------------------------------------------- pairs

def write_pairs(path: str | Path, pairs: list[tuple[str, str]]) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text("".join(f"{a} {b}\n" for a, b in pairs))


def read_pairs(path: str | Path) -> list[tuple[str, str]]:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: pair list not found")
    pairs = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 2:
            raise InputError(f"{path}:{lineno}: expected 'name0 name1', got {line!r}")
        pairs.append((parts[0], parts[1]))
    return pairs


# --------------------------------------------------------------------------- matches

MATCHES_FORMAT = "drivesfm.matches/2"


def write_matches(path: str | Path, results: dict[tuple[str, str], dict],
                  attrs: dict | None = None) -> None:
    """Write ``{(name0, name1): {matches, scores, num_putative, config, tri_angle}}`` atomically."""
    keys = sorted(results)
    images = sorted({n for pair in keys for n in pair})
    index = {n: i for i, n in enumerate(images)}
    counts = [len(results[k]["matches"]) for k in keys]
    offsets = np.concatenate([[0], np.cumsum(counts, dtype=np.int64)]).astype(np.int64)
    def column(key, dtype, width):
        parts = [np.asarray(results[k][key], dtype).reshape(-1, *width) for k in keys]
        return np.concatenate(parts) if parts else np.zeros((0, *width), dtype)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            for key, value in (attrs or {}).items():
                f.attrs[key] = value
            f.attrs["format"] = MATCHES_FORMAT
            f.create_dataset("images", data=np.array(images, dtype=object), dtype=h5py.string_dtype())
            f.create_dataset("pairs", data=np.array([[index[a], index[b]] for a, b in keys],
                                                    np.int32).reshape(-1, 2))
            f.create_dataset("offsets", data=offsets)
            f.create_dataset("matches", data=column("matches", np.int32, (2,)))
            f.create_dataset("scores", data=column("scores", np.float32, ()))
            f.create_dataset("num_putative", data=np.array([results[k]["num_putative"] for k in keys], np.int32))
            f.create_dataset("config", data=np.array([results[k]["config"] for k in keys], dtype=object),
                             dtype=h5py.string_dtype())
            f.create_dataset("tri_angle", data=np.array([results[k].get("tri_angle", np.nan) for k in keys],
                                                        np.float64))


def read_matches(path: str | Path) -> dict[tuple[str, str], dict]:
    """All pairs of a matches file: {(name0, name1): {matches, scores, num_putative, config, tri_angle}}."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: matches file not found")
    with h5py.File(path, "r") as f:
        if "format" not in f.attrs:
            return _read_matches_groups(f)
        if f.attrs["format"] != MATCHES_FORMAT:
            raise InputError(f"{path}: matches format {f.attrs['format']!r}, this version reads "
                             f"{MATCHES_FORMAT!r}")
        images = [n.decode() if isinstance(n, bytes) else str(n) for n in f["images"][()]]
        pairs, offsets = f["pairs"][()], f["offsets"][()]
        matches, scores = f["matches"][()], f["scores"][()]
        putative, angle = f["num_putative"][()], f["tri_angle"][()]
        config = [c.decode() if isinstance(c, bytes) else str(c) for c in f["config"][()]]
    if len(offsets) != len(pairs) + 1 or offsets[-1] != len(matches):
        raise InputError(f"{path}: inconsistent matches table ({len(pairs)} pairs, "
                         f"{len(offsets)} offsets, {len(matches)} matches)")
    return {(images[a], images[b]): {"matches": matches[offsets[p]:offsets[p + 1]],
                                     "scores": scores[offsets[p]:offsets[p + 1]],
                                     "num_putative": int(putative[p]), "config": config[p],
                                     "tri_angle": float(angle[p])}
            for p, (a, b) in enumerate(pairs)}


def _read_matches_groups(f) -> dict[tuple[str, str], dict]:
    """The layout of earlier versions (a group ``<name0>/<name1>`` per pair, the values as
    attributes), which DVC does not re-create when only the format changed: still read."""
    out = {}
    for a in f:
        for b in f[a]:
            g = f[a][b]
            out[(a, b)] = {"matches": g["matches"][()], "scores": g["scores"][()],
                           "num_putative": int(g.attrs["num_putative"]), "config": str(g.attrs["config"]),
                           "tri_angle": float(g.attrs.get("tri_angle", np.nan))}
    return out


def write_revisits(path: str | Path, record: dict) -> None:
    """The revisit search's record (:func:`drivesfm.pairs.revisits.find_revisits`). Not atomic: use
    inside an atomic dir."""
    write_json(path, record)


def read_revisits(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: revisit record not found")
    return read_json(path)


# --------------------------------------------------------------------------- models

def write_model(folder: str | Path, rec) -> None:
    """A pycolmap.Reconstruction as a COLMAP binary model in ``<folder>/sparse`` (inside an atomic dir)."""
    sparse = Path(folder) / MODEL
    sparse.mkdir()
    rec.write_binary(str(sparse))


def read_model(folder: str | Path):
    """The model in ``<folder>/sparse`` as a pycolmap.Reconstruction, or None (mapping failed)."""
    import pycolmap

    sparse = Path(folder) / MODEL
    if not sparse.is_dir():
        return None
    return pycolmap.Reconstruction(str(sparse))


# --------------------------------------------------------------------------- road

#: Columns of ``road/<variant>/frames.csv``: per frame whether it is registered, its road
#: pixels, the road points near it and the plane's inliers, the plane's tilt (deg), the
#: camera height above it (model units, and metres at the road scale), the camera's
#: top-view position on the orthophoto (m), and why there is no height (``kind``, ``reason``); then
#: the scale-drift correction's road points observed by the frame's window, its local height
#: (model units, levelled) and the smoothed scale used for the frame (metres per model unit).
ROAD_COLUMNS = ("name", "registered", "road_pixels", "window_points", "inliers", "tilt_deg", "height",
                "height_m", "u_m", "v_m", "kind", "reason", "local_points", "local_height", "local_scale")


def write_road_frames(path: str | Path, rows: list[dict]) -> None:
    """The per-frame road table (missing columns empty). Not atomic: use inside an atomic dir."""
    import pandas as pd

    pd.DataFrame([{c: r.get(c) for c in ROAD_COLUMNS} for r in rows], columns=list(ROAD_COLUMNS)).to_csv(
        path, index=False)


def read_road_frames(path: str | Path):
    """``road/<variant>/frames.csv`` as a pandas DataFrame."""
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: road table not found")
    return pd.read_csv(path)


def write_surface(path: str | Path, xyz: np.ndarray, intensity: np.ndarray) -> None:
    """Road-surface cells as a binary PLY point cloud. Not atomic: use inside an atomic dir."""
    from plyfile import PlyData, PlyElement

    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    vertex = np.empty(len(xyz), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"),
                                       ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    vertex["x"], vertex["y"], vertex["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    vertex["red"] = vertex["green"] = vertex["blue"] = intensity
    PlyData([PlyElement.describe(vertex, "vertex")], text=False).write(str(path))


def read_surface(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 3) float64 metres, grey intensity (N,) uint8) of a ``surface.ply``."""
    from plyfile import PlyData

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: road surface not found")
    vertex = PlyData.read(str(path))["vertex"]
    xyz = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1).astype(np.float64)
    return xyz, np.asarray(vertex["red"], dtype=np.uint8)
