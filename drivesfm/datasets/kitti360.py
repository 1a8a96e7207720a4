"""KITTI-360 (Liao et al., TPAMI 2022), perspective camera 0 or 1 of one drive.

Reads the official layout under ``root``::

    calibration/perspective.txt                              P_rect_00 / P_rect_01
    data_poses/<drive>/cam0_to_world.txt                     "<frame> + 16 numbers" (4x4)
    data_2d_raw/<drive>/image_0<camera>/data_rect/<frame:010d>.png
    data_2d_semantics/train/<drive>/image_0<camera>/semantic/<frame:010d>.png   optional

and materialises the selected frames into ``data/sequence``. Ground truth is the
rectified camera-0-to-world pose of ``cam0_to_world.txt`` (``poses.txt`` in the same
folder is the IMU's and is not used); for camera 1 it is shifted by the stereo
baseline. KITTI-360 has no pose for frames where the vehicle stands still: those
frames are still materialised (in ``frames.txt``) but are absent from ``poses.txt``.

``source: local`` reads an existing ``root``; ``source: url`` first downloads the
archives listed in ``archives`` into ``cache_dir`` (resumable, verified, see
:mod:`drivesfm.datasets.download`) and extracts only the needed members into ``root``
(default ``<cache_dir>/kitti360``). See docs/datasets.md.
"""
from __future__ import annotations

import copy
import hashlib
import logging
import os
import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from omegaconf import DictConfig

from ..cityscapes import label_ids_to_train_ids
from ..config import (ConfigError, Rule, boolean, choice, integer, list_of, merge, number, optional, string,
                      to_dict)
from ..io import InputError, check_png_complete, png_header, read_image, read_label_image, sha256_of, write_png
from ..progress import progress
from ..sequence import Camera, check_pose, read_number_lines, write_sequence_meta
from .download import DownloadError, NotAnArchive, extract_members, fetch, url_filename
from ..calibration import check_intrinsics, read_calib_matrix
from .kitti_odometry import frame_range

log = logging.getLogger(__name__)

DEFAULT_DRIVE = "2013_05_28_drive_0000_sync"

default_conf = {
    "name": "kitti360",
    "source": "local",  # local: read `root`; url: download `archives` first
    "root": None,  # folder with calibration/, data_poses/, data_2d_raw/ (url: default <cache_dir>/kitti360)
    "drive": DEFAULT_DRIVE,
    "camera": 0,  # 0 = image_00 (left), 1 = image_01 (right)
    "first": 2130,
    "last": 2540,  # inclusive
    "stride": 1,
    "frames": None,  # explicit list of frame numbers; replaces first/last/stride
    "labels": "auto",  # auto: use data_2d_semantics when present for every selected frame
    "link": False,  # hard-link images instead of copying when on the same filesystem
    "archives": [],  # source=url: [{url, sha256?, members?, into?, filename?}]
    "cache_dir": "data/downloads",  # source=url: where archives are downloaded
    # Camera 0 above the road (m), derived (no published value found): 0.650 m above the
    # GPS/IMU origin (calib_cam_to_pose.txt) + the OXTS height in KITTI's car, 0.93 m
    # (Velodyne at 1.73 m, IMU 0.80 m below it). Read by the road stage for the metric scale.
    "camera_height": 1.58,
}

#: Published results of the reference method on drive 0000, frames 2130-2540 (camera 0).
#: ``ate_m``: absolute trajectory error in metres; ``time_min``: run time in minutes.
REFERENCE_RESULTS = {
    "drive": DEFAULT_DRIVE,
    "camera": 0,
    "range": (2130, 2540),
    "stride": 1,
    "rows": {
        "baseline": {"ate_m": 22.7819, "time_min": 31.47},
        "temporal": {"ate_m": 0.6351, "time_min": 11.54},
        "semantic": {"ate_m": 0.4801, "time_min": 6.13},
    },
}

CALIBRATION = "calibration/perspective.txt"
ARCHIVE_KEYS = ("url", "sha256", "members", "into", "filename")
_FRAME_RE = re.compile(r"^(\d{10})\.png$")
_LABELS = {True: "true", False: "false", "true": "true", "false": "false", "auto": "auto"}

rules = {
    "source": choice("local", "url"),
    "root": optional(string()),
    "drive": string(pattern=r"[^/]+", what=f"a drive folder name such as {DEFAULT_DRIVE}"),
    "camera": choice(0, 1),
    "first": integer(min=0),
    "last": integer(min=0),
    "stride": integer(min=1),
    "camera_height": number(above=0),
    "frames": optional(list_of(integer(min=0), min_len=1)),
    "labels": Rule("auto, true or false", lambda v: v in ("auto", "true", "false"),
                   normalise=lambda v: _LABELS.get(v.strip().lower() if isinstance(v, str) else v, v)),
    "link": boolean(),
    "archives": list_of(),
    "cache_dir": string(),
}


# --------------------------------------------------------------------------- paths

def frame_name(frame: int) -> str:
    """KITTI-360's (and the materialised sequence's) file name of a frame."""
    return f"{frame:010d}.png"


def pose_file(drive: str) -> str:
    return f"data_poses/{drive}/cam0_to_world.txt"


def image_folder(drive: str, camera: int) -> str:
    return f"data_2d_raw/{drive}/image_{camera:02d}/data_rect"


def label_folder(drive: str, camera: int) -> str:
    return f"data_2d_semantics/train/{drive}/image_{camera:02d}/semantic"


def needed_files(conf, frames: list[int] | None = None, labels: bool | None = None) -> list[str]:
    """Paths (relative to ``root``) that a selection reads: calibration, poses, images, labels."""
    frames = select_frames(conf) if frames is None else frames
    labels = _labels_mode(conf) != "false" if labels is None else labels
    paths = [CALIBRATION, pose_file(conf.drive)]
    paths += [f"{image_folder(conf.drive, conf.camera)}/{frame_name(f)}" for f in frames]
    if labels:
        paths += [f"{label_folder(conf.drive, conf.camera)}/{frame_name(f)}" for f in frames]
    return paths


# --------------------------------------------------------------------------- config

def select_frames(conf) -> list[int]:
    """The selected frame numbers, ascending: ``frames`` if given, else first..last by stride."""
    if conf.frames is None:
        return frame_range(conf)
    return sorted(set(conf.frames))


def _labels_mode(conf) -> str:
    return _LABELS.get(conf.labels.strip().lower() if isinstance(conf.labels, str) else conf.labels,
                       conf.labels)


def check_conf(conf, where: str = "dataset") -> None:
    if conf.frames is None and conf.last < conf.first:
        raise ConfigError(f"{where}.last: {conf.last} is before {where}.first = {conf.first}")


def describe(conf) -> str:
    """``kitti360 <drive> image_00, frames 2130-2540`` (see :func:`drivesfm.datasets.describe`)."""
    if conf.get("frames"):
        frames = sorted(conf["frames"])
        span = f"{len(frames)} listed frames {frames[0]}-{frames[-1]}"
    else:
        span = f"frames {conf['first']}-{conf['last']}" + (
            f" stride {conf['stride']}" if conf["stride"] != 1 else "")
    return f"kitti360 {conf['drive']} image_{int(conf['camera']):02d}, {span}"


def reference_results(conf) -> dict | None:
    """The published reference values when ``conf`` selects the reference experiment, else None.

    ``conf`` is the dataset config (``params.dataset``; a whole params tree with a
    ``dataset`` key is accepted too). Missing keys take :data:`default_conf`. The
    reference is drive 2013_05_28_drive_0000_sync, camera 0, frames 2130-2540
    inclusive with stride 1 (or an explicit ``frames`` list equal to that).
    """
    if conf is None:
        return None
    d = to_dict(conf) if isinstance(conf, DictConfig) else dict(conf)
    if "dataset" in d and isinstance(d["dataset"], Mapping) and "name" not in d:
        d = dict(d["dataset"])
    if d.get("name", "kitti360") != "kitti360":
        return None
    try:
        c = merge(default_conf, d, where="dataset", rules=rules)
    except ConfigError:
        return None
    frames = select_frames(c)
    first, last = REFERENCE_RESULTS["range"]
    if (c.drive != REFERENCE_RESULTS["drive"] or c.camera != REFERENCE_RESULTS["camera"]
            or frames != list(range(first, last + 1, REFERENCE_RESULTS["stride"]))):
        return None
    return copy.deepcopy(REFERENCE_RESULTS)


# --------------------------------------------------------------------------- readers

def read_rect_projection(calib_path: Path, camera: int) -> np.ndarray:
    """The 3x4 ``P_rect_0<camera>`` matrix of ``calibration/perspective.txt``."""
    return read_calib_matrix(calib_path, f"P_rect_{camera:02d}")


def read_cam0_to_world(path: Path) -> dict[int, np.ndarray]:
    """``cam0_to_world.txt`` as {frame: 4x4 rectified camera-0-to-world}, each pose checked."""
    if not path.is_file():
        raise InputError(f"{path}: ground-truth pose file not found")
    poses: dict[int, np.ndarray] = {}
    for lineno, values in read_number_lines(path, 17):
        where = f"{path}:{lineno}"
        frame = values[0]
        if frame != round(frame) or frame < 0:
            raise InputError(f"{where}: the first column must be a frame number, got {frame:g}")
        if int(frame) in poses:
            raise InputError(f"{where}: frame {int(frame)} appears more than once")
        poses[int(frame)] = check_pose(values[1:].reshape(4, 4), where)
    if not poses:
        raise InputError(f"{path}: no poses")
    return poses


def list_frames(image_dir: Path) -> list[int]:
    """Frame numbers of the ``<10 digits>.png`` files in a folder, ascending."""
    frames = []
    with os.scandir(image_dir) as it:
        for entry in it:
            m = _FRAME_RE.match(entry.name)
            if m:
                frames.append(int(m.group(1)))
    return sorted(frames)


# --------------------------------------------------------------------------- materialize

def sources(conf) -> dict[str, Path | None]:
    """What a local root's selection reads (see :mod:`drivesfm.inputs`); a download reads none
    (its archives' checksums are params)."""
    if conf.source != "local" or conf.root is None:
        return {}
    root = Path(conf.root)
    found = {"calibration": root / CALIBRATION, "poses": root / pose_file(conf.drive),
             "frames": root / image_folder(conf.drive, conf.camera)}
    if _labels_mode(conf) != "false":
        found["labels"] = root / label_folder(conf.drive, conf.camera)
    return found


def selected_files(conf, name: str) -> list[str] | None:
    if name in ("frames", "labels"):
        return [frame_name(f) for f in select_frames(conf)]
    return None


def materialize(conf, out_dir: Path, ex=None) -> dict:
    """``ex`` is unused: the frames are read and written (I/O), not computed."""
    frames = select_frames(conf)
    extra: dict = {}
    if conf.source == "url":
        root, extra["archives"] = download_archives(conf, frames)
    else:
        if conf.root is None:
            raise ConfigError("dataset.root is not set: pass -S dataset.root=/path/to/KITTI-360 "
                              "(the folder with calibration/, data_poses/ and data_2d_raw/), "
                              "or use dataset.source=url with dataset.archives")
        root = Path(conf.root)
    return _materialize_root(conf, root, frames, Path(out_dir), extra)


def _materialize_root(conf, root: Path, frames: list[int], out_dir: Path, extra: dict) -> dict:
    drive, camera = conf.drive, conf.camera
    if not root.is_dir():
        raise InputError(f"{root}: dataset root folder not found")
    image_dir = root / image_folder(drive, camera)
    if not image_dir.is_dir():
        hint = ""
        for parent in (root / "data_2d_raw" / drive, root / "data_2d_raw"):
            if parent.is_dir():
                found = sorted(p.name for p in parent.iterdir() if p.is_dir())
                hint = f" ({parent} holds {found})"
                break
        raise InputError(f"{image_dir}: image folder not found{hint}")
    P = read_rect_projection(root / CALIBRATION, camera)
    pose_path = root / pose_file(drive)
    gt = read_cam0_to_world(pose_path)
    image_frames = list_frames(image_dir)
    _check_in_drive(frames, image_frames, sorted(gt), drive, image_dir, pose_path)
    available = set(image_frames)
    missing = [f for f in frames if f not in available]
    if missing:
        raise InputError(f"{image_dir / frame_name(missing[0])}: image not found "
                         f"({len(missing)} of the {len(frames)} selected frame(s) missing in "
                         f"{image_dir})")
    use_labels = _decide_labels(conf, root, frames)

    (out_dir / "images").mkdir()
    if use_labels:
        (out_dir / "labels").mkdir()
    link = bool(conf.link) and os.stat(image_dir).st_dev == os.stat(out_dir).st_dev
    checksums = {CALIBRATION: sha256_of(root / CALIBRATION), pose_file(drive): sha256_of(pose_path)}
    names, poses = [], {}
    size = None
    linked = 0
    for f in progress(frames, desc="copy frames", unit="frame"):
        name = frame_name(f)
        src = image_dir / name
        data = src.read_bytes()
        width, height, depth, colour = png_header(data, src)
        check_png_complete(data, src)
        if size is None:
            size = (width, height)
        elif (width, height) != size:
            raise InputError(f"{src}: image is {width}x{height}, the first selected frame is "
                             f"{size[0]}x{size[1]}")
        checksums[f"{image_folder(drive, camera)}/{name}"] = hashlib.sha256(data).hexdigest()
        dst = out_dir / "images" / name
        if depth != 8 or colour not in (0, 2):  # not 8-bit gray/RGB: re-encode (rare)
            write_png(dst, read_image(src, grayscale=colour in (0, 4)))
        elif link and _try_link(src, dst):
            linked += 1
        else:
            dst.write_bytes(data)
        if use_labels:
            checksums[f"{label_folder(drive, camera)}/{name}"] = _write_label(
                root / label_folder(drive, camera) / name, out_dir / "labels" / name, size)
        names.append(name)
        if f in gt:
            poses[name] = gt[f]
    if not poses:
        raise InputError(f"{pose_path}: none of the {len(frames)} selected frames "
                         f"({frames[0]}-{frames[-1]}) has a ground-truth pose")
    if len(poses) < len(names):
        log.warning("%d of %d selected frames have no ground-truth pose in %s (vehicle standing "
                    "still); they are kept but not evaluated", len(names) - len(poses),
                    len(names), pose_path)
    # Ground truth is camera 0's pose; camera 1 sits one (rectified) baseline to its right.
    if camera != 0:
        P0 = read_rect_projection(root / CALIBRATION, 0)
        offset = np.eye(4)
        offset[0, 3] = -(P[0, 3] - P0[0, 3]) / P[0, 0]
        poses = {n: T @ offset for n, T in poses.items()}
    check_intrinsics(P[:, :3], size[0], size[1], f"{root / CALIBRATION} (P_rect_{camera:02d})")
    cam = Camera(size[0], size[1], P[0, 0], P[1, 1], P[0, 2], P[1, 2])
    summary = {
        "num_frames": len(names),
        "num_frames_with_pose": len(poses),
        "source": str(root),
        "source_type": conf.source,
        "drive": drive,
        "camera": f"image_{camera:02d}",
        "frames": [frames[0], frames[-1]],
        "stride": conf.stride if conf.frames is None else None,
        "labels": use_labels,
        "linked": linked,
        **extra,
        "checksums": checksums,
    }
    write_sequence_meta(out_dir, names, cam, poses, summary)
    return summary


def _check_in_drive(frames: list[int], image_frames: list[int], pose_frames: list[int],
                    drive: str, image_dir: Path, pose_path: Path) -> None:
    """A frame is outside the drive when it lies beyond every image and every pose of it.

    The drive's extent is [lowest, highest] frame number over the images present
    in its image folder and the frames of its pose file together. Frames inside
    the extent but without an image are "missing"; frames without a pose are kept.
    """
    lo = min(image_frames[:1] + pose_frames[:1])
    hi = max(image_frames[-1:] + pose_frames[-1:])
    outside = [f for f in frames if f < lo or f > hi]
    if outside:
        img = (f"images {image_frames[0]}-{image_frames[-1]} in {image_dir}" if image_frames
               else f"no images in {image_dir}")
        raise InputError(f"frames {outside[0]}-{outside[-1]} ({len(outside)} of the "
                         f"{len(frames)} selected) are outside drive {drive}, which spans frames "
                         f"{lo}-{hi} ({img}; poses {pose_frames[0]}-{pose_frames[-1]} in "
                         f"{pose_path})")


def _decide_labels(conf, root: Path, frames: list[int]) -> bool:
    mode = _labels_mode(conf)
    if mode == "false":
        return False
    label_dir = root / label_folder(conf.drive, conf.camera)
    missing = [f for f in frames if not (label_dir / frame_name(f)).is_file()]
    if not missing:
        return True
    if mode == "true":
        raise InputError(f"{label_dir / frame_name(missing[0])}: label file not found "
                         f"({len(missing)} of the {len(frames)} selected frame(s) have no label; "
                         f"set dataset.labels=auto or false to run without)")
    if len(missing) < len(frames):
        log.warning("%s: %d of %d selected frames have no label; not using labels",
                    label_dir, len(missing), len(frames))
    return False


def _write_label(src: Path, dst: Path, size: tuple[int, int]) -> str:
    data = src.read_bytes()
    ids = read_label_image(src)
    if (ids.shape[1], ids.shape[0]) != size:
        raise InputError(f"{src}: label is {ids.shape[1]}x{ids.shape[0]}, "
                         f"the images are {size[0]}x{size[1]}")
    if ids.dtype != np.uint8:
        raise InputError(f"{src}: expected 8-bit Cityscapes label ids, found {ids.dtype}")
    write_png(dst, label_ids_to_train_ids(ids))
    return hashlib.sha256(data).hexdigest()


def _try_link(src: Path, dst: Path) -> bool:
    try:
        os.link(src, dst)
        return True
    except OSError as err:
        log.debug("cannot hard-link %s (%s); copying", src, err)
        return False


# --------------------------------------------------------------------------- source=url

def _archive_entries(conf) -> list[dict]:
    raw = to_dict(conf.archives) if isinstance(conf.archives, DictConfig) else conf.archives
    if raw is None or len(raw) == 0:
        raise ConfigError("dataset.archives is empty: with dataset.source=url list the archives "
                          "to download, e.g. [{url: ..., sha256: ..., members: [...]}]")
    entries, names = [], set()
    for i, a in enumerate(raw):
        a = to_dict(a) if isinstance(a, DictConfig) else a
        if not isinstance(a, Mapping) or not a.get("url"):
            raise ConfigError(f"dataset.archives[{i}]: expected a mapping with a url, got {a!r}")
        unknown = sorted(set(a) - set(ARCHIVE_KEYS))
        if unknown:
            raise ConfigError(f"dataset.archives[{i}]: unknown key(s) {unknown} "
                              f"(allowed keys: {', '.join(ARCHIVE_KEYS)})")
        entry = {"url": str(a["url"]), "sha256": a.get("sha256"),
                 "members": a.get("members"), "into": str(a.get("into") or "").strip("/"),
                 "filename": str(a.get("filename") or url_filename(str(a["url"])))}
        if entry["members"] is not None:
            entry["members"] = [str(m) for m in entry["members"]]
        if ".." in Path(entry["into"]).parts or "/" in entry["filename"]:
            raise ConfigError(f"dataset.archives[{i}]: into/filename must stay inside the folder")
        if entry["filename"] in names:
            raise ConfigError(f"dataset.archives[{i}]: two archives would be cached as "
                              f"{entry['filename']!r}; give one a distinct filename")
        names.add(entry["filename"])
        entries.append(entry)
    return entries


def download_archives(conf, frames: list[int]) -> tuple[Path, list[dict]]:
    """Download (resumably) and unpack the configured archives; returns (root, per-archive info).

    Each archive is cached as ``<cache_dir>/<filename>`` and its members are
    extracted into ``<root>/<into>``. Without ``members`` the archive contributes
    exactly the files this selection needs (:func:`needed_files`), so a whole drive's
    image archive yields only the selected frames.
    """
    entries = _archive_entries(conf)
    cache = Path(conf.cache_dir)
    root = Path(conf.root) if conf.root is not None else cache / "kitti360"
    needed = needed_files(conf, frames)
    info = []
    for entry in entries:
        archive = fetch(entry["url"], cache / entry["filename"], sha256=entry["sha256"])
        dest = root / entry["into"] if entry["into"] else root
        prefix = entry["into"] + "/" if entry["into"] else ""
        patterns = entry["members"] if entry["members"] is not None else [
            p[len(prefix):] for p in needed if p.startswith(prefix)]
        try:
            extracted = extract_members(archive, patterns, dest,
                                        require_all=entry["members"] is not None)
        except NotAnArchive as err:
            archive.unlink(missing_ok=True)
            raise DownloadError(f"{err}; the file was deleted, so the next run downloads it "
                                f"again from {entry['url']}") from None
        if entry["members"] is None and not extracted:
            raise InputError(f"{archive}: holds none of the files this selection needs "
                             f"(e.g. {patterns[:2]} under {dest}); check the archive's "
                             f"`into` folder or give `members`")
        log.info("%s: extracted %d member(s) into %s", archive, len(extracted), dest)
        info.append({"url": entry["url"], "file": str(archive),
                     "sha256": entry["sha256"], "extracted": len(extracted)})
    return root, info
