"""KITTI odometry benchmark (``data_odometry_gray`` + ``data_odometry_poses`` layout).

Reads ``sequences/<seq>/image_<camera>/NNNNNN.png``, the ``P<camera>`` line of
``sequences/<seq>/calib.txt`` and ``poses/<seq>.txt`` (3x4 camera-to-world of
camera 0 per line) for a frame range, and copies them into ``data/sequence``.

``segment_camera`` picks another camera for segmentation (KITTI's colour cameras 2
and 3 are in ``data_odometry_color``): its frames go to ``seg_images/``. All four
cameras are rectified onto one image plane with the same intrinsics, so a mask of
camera 2 is used at the same pixels in camera 0's images; the two are 0.06 m apart,
so near objects are shifted by about ``fx * 0.06 / depth`` pixels (4 px at 10 m).
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from ..config import ConfigError, Rule, integer, number, optional, string
from ..calibration import check_intrinsics, read_calib_matrix
from ..io import InputError, read_image
from ..sequence import Camera, write_sequence_meta
from .ground_truth import read_kitti_poses
from ..progress import progress

default_conf = {
    "name": "kitti_odometry",
    "root": None,  # folder holding sequences/ and poses/
    "sequence": "06",
    "camera": 0,
    "first": 0,
    "last": 50,  # inclusive
    "stride": 1,
    "segment_camera": None,  # None = the SfM camera; e.g. 2 = the left colour camera (image_2)
    # Camera 0 above the road (m): KITTI sensor setup (cvlibs.net/datasets/kitti/setup.php;
    # Geiger et al., IJRR 2013, Fig. 3). Read by the road stage for the metric scale.
    "camera_height": 1.65,
}


def _sequence_name(value):
    """KITTI sequences are two-digit folder names: ``6`` (as Hydra reads ``06``) becomes ``"06"``."""
    if isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= 99:
        return f"{value:02d}"
    return value


rules = {
    "root": optional(string()),
    "sequence": Rule("a two-digit sequence such as 06", lambda v: isinstance(v, str) and
                     len(v) == 2 and v.isdigit(), normalise=_sequence_name),
    "camera": integer(min=0, max=3),
    "first": integer(min=0),
    "last": integer(min=0),
    "stride": integer(min=1),
    "camera_height": number(above=0),
}


def check_conf(conf, where: str = "dataset") -> None:
    if conf.last < conf.first:
        raise ConfigError(f"{where}.last: {conf.last} is before {where}.first = {conf.first}")


def describe(conf) -> str:
    """``kitti_odometry 06 image_0, frames 0-50`` (see :func:`drivesfm.datasets.describe`)."""
    stride = f" stride {conf['stride']}" if conf["stride"] != 1 else ""
    return (f"kitti_odometry {_sequence_name(conf['sequence'])} image_{conf['camera']}, "
            f"frames {conf['first']}-{conf['last']}{stride}")


def read_projection(calib_path: Path, camera: int) -> np.ndarray:
    """The 3x4 ``P<camera>`` matrix of a KITTI odometry ``calib.txt``."""
    return read_calib_matrix(calib_path, f"P{camera}")


def frame_range(conf) -> list[int]:
    return list(range(conf.first, conf.last + 1, conf.stride))


def sources(conf) -> dict[str, Path | None]:
    """The folders and files :func:`materialize` reads (see :mod:`drivesfm.inputs`)."""
    if conf.root is None:
        return {}
    root, seq_dir = Path(conf.root), Path(conf.root) / "sequences" / conf.sequence
    found = {"frames": seq_dir / f"image_{conf.camera}", "calibration": seq_dir / "calib.txt",
             "poses": root / "poses" / f"{conf.sequence}.txt"}
    if conf.segment_camera is not None and int(conf.segment_camera) != int(conf.camera):
        found["segment_frames"] = seq_dir / f"image_{conf.segment_camera}"
    return found


def selected_files(conf, name: str) -> list[str] | None:
    """The selected frames of the image folders."""
    return [f"{f:06d}.png" for f in frame_range(conf)] if name in ("frames", "segment_frames") else None


def materialize(conf, out_dir: Path, ex=None) -> dict:
    """``ex`` is unused: the frames are read and written (I/O), not computed."""
    if conf.root is None:
        raise ConfigError("dataset.root is not set: pass -S dataset.root=/path/to/kitti_odometry "
                          "(the folder with sequences/ and poses/)")
    root = Path(conf.root)
    seq_dir = root / "sequences" / conf.sequence
    image_dir = seq_dir / f"image_{conf.camera}"
    if not image_dir.is_dir():
        raise InputError(f"{image_dir}: image folder not found")
    P = read_projection(seq_dir / "calib.txt", conf.camera)
    all_poses = read_kitti_poses(root / "poses" / f"{conf.sequence}.txt")
    frames = frame_range(conf)
    missing = [f for f in frames if not (image_dir / f"{f:06d}.png").is_file()]
    if missing:
        raise InputError(f"{image_dir}: {len(missing)} selected frame(s) missing, "
                         f"first {missing[0]:06d}.png")
    seg_dir = None
    if conf.segment_camera is not None and int(conf.segment_camera) != int(conf.camera):
        seg_dir = seq_dir / f"image_{conf.segment_camera}"
        if not seg_dir.is_dir():
            raise InputError(f"{seg_dir}: image folder of dataset.segment_camera = "
                             f"{conf.segment_camera} not found (colour frames come from "
                             "data_odometry_color)")
        Pseg = read_projection(seq_dir / "calib.txt", int(conf.segment_camera))
        if not np.allclose(Pseg[:, :3], P[:, :3], rtol=1e-4, atol=1e-3):
            raise InputError(f"{seq_dir / 'calib.txt'}: P{conf.segment_camera} and P{conf.camera} "
                             "have different intrinsics; masks of one cannot be used in the other")
        missing = [f for f in frames if not (seg_dir / f"{f:06d}.png").is_file()]
        if missing:
            raise InputError(f"{seg_dir}: {len(missing)} selected frame(s) missing, "
                             f"first {missing[0]:06d}.png")
    if frames[-1] >= len(all_poses):
        raise InputError(f"{root / 'poses' / (conf.sequence + '.txt')}: has {len(all_poses)} poses, "
                         f"frame {frames[-1]} requested")
    (out_dir / "images").mkdir()
    if seg_dir is not None:
        (out_dir / "seg_images").mkdir()
    names, poses = [], {}
    height = width = None
    for f in progress(frames, desc="copy frames", unit="frame"):
        name = f"{f:06d}.png"
        src = image_dir / name
        img = read_image(src)  # validates the file decodes
        if height is not None and img.shape[:2] != (height, width):
            raise InputError(f"{src}: image is {img.shape[1]}x{img.shape[0]}, the first selected "
                             f"frame {frames[0]:06d}.png is {width}x{height}")
        height, width = img.shape[:2]
        shutil.copyfile(src, out_dir / "images" / name)
        if seg_dir is not None:
            seg = read_image(seg_dir / name, grayscale=False)
            if seg.shape[:2] != img.shape[:2]:
                raise InputError(f"{seg_dir / name}: {seg.shape[1]}x{seg.shape[0]}, but camera "
                                 f"{conf.camera}'s frame is {img.shape[1]}x{img.shape[0]}")
            shutil.copyfile(seg_dir / name, out_dir / "seg_images" / name)
        names.append(name)
        poses[name] = all_poses[f]
    # Ground truth is camera 0's pose; for another camera shift by its baseline.
    if conf.camera != 0:
        P0 = read_projection(seq_dir / "calib.txt", 0)
        offset = np.eye(4)
        offset[0, 3] = -(P[0, 3] - P0[0, 3]) / P[0, 0]
        poses = {n: T @ offset for n, T in poses.items()}
    check_intrinsics(P[:, :3], width, height, str(seq_dir / "calib.txt") + f" (P{conf.camera})")
    camera = Camera(width, height, P[0, 0], P[1, 1], P[0, 2], P[1, 2])
    summary = {"num_frames": len(names), "source": str(root), "frames": [frames[0], frames[-1]],
               "stride": conf.stride,
               "segment_camera": conf.camera if seg_dir is None else int(conf.segment_camera)}
    write_sequence_meta(out_dir, names, camera, poses, summary)
    return summary
