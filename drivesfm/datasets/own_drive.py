"""What ``video`` and ``images`` share: a user's own frames written into the sequence layout.

Both read frames from somewhere (a video file, a folder), then this module does the
rest the same way: optional undistortion and downscaling, one size for every frame,
the camera (given, from a field of view, or self-calibrated: :mod:`drivesfm.calibration`),
optional ground truth (:mod:`drivesfm.datasets.ground_truth`), the frames' timestamps
(``times.txt``), and the sequence's metadata. Nothing of it needs ground truth or a
calibration: what cannot be measured without them is left out of the report, not faked.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .. import calibration
from ..config import ConfigError, boolean, integer, number, optional
from ..io import InputError, encode_png, png_header, read_image, read_label_image
from ..sequence import write_sequence_meta
from . import ground_truth

#: Keys that ``video`` and ``images`` both have (each module adds its source keys).
common_conf = {
    "resize_max": None,       # px: frames whose longer side exceeds this are downscaled to it
    "grayscale": False,       # true: frames stored as 8-bit grayscale (SIFT sees grayscale anyway)
    "camera": calibration.default_conf,
    # metres from the road to the camera centre: the road stage's metric scale; null: scale unknown
    "camera_height": None,
    "ground_truth": ground_truth.default_conf,
}
common_rules = {
    "resize_max": optional(integer(min=16)),
    "grayscale": boolean(),
    "camera": calibration.rules,
    "camera_height": optional(number(above=0)),
    "ground_truth": ground_truth.rules,
}


def check_common(conf, where: str) -> None:
    calibration.check_conf(conf.camera, f"{where}.camera")
    gt = conf.ground_truth
    if gt.times is not None and gt.format != "kitti":
        raise ConfigError(f"{where}.ground_truth.times: only for format kitti (TUM files carry their timestamps)")


def common_sources(conf) -> dict[str, Path | None]:
    """The calibration file and ground truth that ``video`` and ``images`` read, when set."""
    paths = {"calibration": conf.camera.file, "ground_truth": conf.ground_truth.path,
             "ground_truth_times": conf.ground_truth.times}
    return {name: Path(str(p)) for name, p in paths.items() if p is not None}


class FrameSink:
    """Writes frames as ``images/NNNNNN.png`` in order; every frame must have the first one's size."""

    def __init__(self, conf, out_dir: Path, where: str):
        self.conf, self.where = conf, where
        self.images = Path(out_dir) / "images"
        self.images.mkdir()
        self.out_dir = Path(out_dir)
        self.names: list[str] = []
        self.source_index: list[int] = []
        self.times: list[float | None] = []
        self.src_size = self.size = None
        self.source_camera = None
        self.undistort = None

    def _setup(self, width: int, height: int) -> None:
        self.src_size = (width, height)
        self.source_camera = calibration.source_camera(self.conf.camera, width, height)
        if self.source_camera.distortion is not None:
            self.undistort = calibration.Undistorter(self.source_camera.K, self.source_camera.distortion,
                                                     width, height)
        scale = 1.0
        if self.conf.resize_max is not None and max(width, height) > self.conf.resize_max:
            scale = self.conf.resize_max / max(width, height)
        self.size = (max(1, round(width * scale)), max(1, round(height * scale)))

    @property
    def transforms(self) -> bool:
        """Whether frames are changed (undistorted or resized), not stored as read."""
        return self.undistort is not None or self.size != self.src_size

    def _check_size(self, width: int, height: int, what: str) -> None:
        if self.src_size is None:
            self._setup(width, height)
        elif (width, height) != self.src_size:
            raise InputError(f"{what}: frame is {width}x{height}, the first frame ({self.first}) is "
                             f"{self.src_size[0]}x{self.src_size[1]}: all frames must have one size")

    def _next_name(self, source_index: int, time: float | None, what: str) -> str:
        if not self.names:
            self.first = what
        name = f"{len(self.names):06d}.png"
        self.names.append(name)
        self.source_index.append(int(source_index))
        self.times.append(time)
        return name

    def add(self, img: np.ndarray, source_index: int, time: float | None, what: str) -> None:
        """A decoded 8-bit frame (grayscale, or RGB order)."""
        self._check_size(img.shape[1], img.shape[0], what)
        name = self._next_name(source_index, time, what)
        if self.undistort is not None:
            img = self.undistort(img)
        if self.size != self.src_size:
            img = cv2.resize(img, self.size, interpolation=cv2.INTER_AREA)
        if self.conf.grayscale and img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        (self.images / name).write_bytes(encode_png(img))

    def add_file(self, path: Path, source_index: int, time: float | None) -> None:
        """An image file: a PNG stored as it is when nothing changes it (the same bytes), else re-encoded."""
        data = path.read_bytes()
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
        if img is None:
            raise InputError(f"{path}: cannot decode image (corrupt or unsupported format)")
        if img.dtype != np.uint8:
            raise InputError(f"{path}: {img.dtype} image; frames must be 8-bit")
        if img.ndim == 3 and img.shape[2] == 4:
            img = img[..., :3]
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        self._check_size(img.shape[1], img.shape[0], str(path))
        if self._storable(data, path):
            name = self._next_name(source_index, time, str(path))
            (self.images / name).write_bytes(data)
        else:
            self.add(img, source_index, time, str(path))

    def _storable(self, data: bytes, path: Path) -> bool:
        """An 8-bit grayscale PNG (or RGB, unless ``grayscale``) that no transform changes."""
        if data[:8] != b"\x89PNG\r\n\x1a\n" or self.transforms:
            return False
        _, _, depth, colour = png_header(data, path)
        return depth == 8 and (colour == 0 or (colour == 2 and not self.conf.grayscale))

    def add_labels(self, path: Path) -> None:
        """The last added frame's per-pixel Cityscapes trainIds (8-bit PNG), warped as the frame was."""
        labels = read_label_image(path)
        if labels.shape[1::-1] != self.src_size:
            raise InputError(f"{path}: labels are {labels.shape[1]}x{labels.shape[0]}, the frame is "
                             f"{self.src_size[0]}x{self.src_size[1]}")
        if self.undistort is not None:
            labels = self.undistort(labels, nearest=True)
        if self.size != self.src_size:
            labels = cv2.resize(labels, self.size, interpolation=cv2.INTER_NEAREST)
        folder = self.out_dir / "labels"
        folder.mkdir(exist_ok=True)
        (folder / self.names[-1]).write_bytes(encode_png(labels))

    def finish(self, summary: dict) -> dict:
        """Camera, ground truth, timestamps and metadata; returns the sequence summary."""
        if not self.names:
            raise InputError(f"{self.where}: no frames selected")
        width, height = self.size
        cam = self.source_camera
        info = {"source": cam.source}
        if cam.K is not None:
            K = self.undistort.K_new if self.undistort is not None else cam.K
            K = calibration.SourceCamera(K, None, cam.source).at_size(width, height, *self.src_size).K
        else:
            est = calibration.estimate_focal(lambda i: read_image(self.images / self.names[i]), len(self.names),
                                             width, height, self.conf.camera.self_calibration, self.where)
            K = np.array([[est["focal"], 0, width / 2], [0, est["focal"], height / 2], [0, 0, 1.0]])
            info.update({k: est[k] for k in ("focal", "num_pairs", "num_pairs_tried", "contrast")})
        camera = calibration.pinhole(K, width, height)
        known_times = all(t is not None for t in self.times)
        times = np.array(self.times, dtype=float) if known_times else None
        poses = ground_truth.frame_poses(self.conf.ground_truth, self.names, self.source_index, times)
        if times is not None:
            (self.out_dir / "times.txt").write_text(
                "".join(f"{n} {t:.6f}\n" for n, t in zip(self.names, times)))
        summary = {**summary, "num_frames": len(self.names), "num_frames_with_pose": len(poses),
                   "source_frames": [self.source_index[0], self.source_index[-1]],
                   "source_size": list(self.src_size), "size": [width, height],
                   "camera_source": info, "undistorted": self.undistort is not None,
                   "ground_truth": self.conf.ground_truth.path is not None}
        write_sequence_meta(self.out_dir, self.names, camera, poses, summary)
        return summary

