"""The one on-disk layout that every dataset is materialised into (``data/sequence``).

::

    data/sequence/
      frames.txt      image names in temporal order, one per line
      images/<name>   8-bit PNG (grayscale or RGB)
      labels/<name>   optional, uint8 Cityscapes trainIds (255 = void/unlabelled)
      seg_images/<name>  optional, the frames of the segmentation camera when it is not the
                      SfM camera (e.g. KITTI's colour camera 2 beside grayscale camera 0):
                      same size and pixel grid (rectified), 8-bit RGB or grayscale
      motion/<name>   optional ground truth of what moves (synthetic only), uint8:
                      0 = not a dynamic-class object, 1 = dynamic-class object that does not
                      move (parked vehicle, standing pedestrian), 2 = moving object
      camera.json     {"model": "PINHOLE", "width", "height", "params": [fx, fy, cx, cy]}
      poses.txt       ground truth, "<name> r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz"
                      (camera-to-world, KITTI row-major 3x4); frames without a pose are absent
      summary.json    dataset name, source, frame count (deterministic: no wall times)

Names are zero-padded frame numbers, so lexical order is temporal order. Every
frame has the camera's size, and every pose is finite and rigid (a rotation and a
translation): :func:`check_sequence` runs at the end of ``download`` for every
dataset, and :func:`read_poses` checks each line it reads.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .io import InputError, png_size, read_json, write_json

#: Values of the optional ``motion/<name>`` ground-truth images.
MOTION_STATIC, MOTION_PARKED, MOTION_MOVING = 0, 1, 2


@dataclass
class Camera:
    """A pinhole camera: the only model the driving datasets here need (rectified images)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def to_dict(self) -> dict:
        return {"model": "PINHOLE", "width": self.width, "height": self.height,
                "params": [self.fx, self.fy, self.cx, self.cy]}

    @classmethod
    def from_dict(cls, d: dict, where: str = "camera") -> "Camera":
        if d.get("model") != "PINHOLE" or len(d.get("params", [])) != 4:
            raise InputError(f"{where}: expected a PINHOLE camera with 4 params, got {d}")
        fx, fy, cx, cy = (float(p) for p in d["params"])
        return cls(int(d["width"]), int(d["height"]), fx, fy, cx, cy)

    def scaled(self, width: int, height: int) -> "Camera":
        sx, sy = width / self.width, height / self.height
        return Camera(width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy)


@dataclass
class Sequence:
    """A materialised sequence: ordered frame names, camera, ground-truth poses."""

    root: Path
    names: list[str]
    camera: Camera
    poses: dict[str, np.ndarray] = field(default_factory=dict)  # name -> 4x4 cam-to-world

    @property
    def images_dir(self) -> Path:
        return self.root / "images"

    @property
    def labels_dir(self) -> Path:
        return self.root / "labels"

    @property
    def has_labels(self) -> bool:
        return self.labels_dir.is_dir()

    @property
    def seg_images_dir(self) -> Path:
        return self.root / "seg_images"

    @property
    def has_seg_images(self) -> bool:
        return self.seg_images_dir.is_dir()

    @property
    def motion_dir(self) -> Path:
        return self.root / "motion"

    @property
    def has_motion(self) -> bool:
        return self.motion_dir.is_dir()

    def image_path(self, name: str) -> Path:
        return self.images_dir / name

    def seg_image_path(self, name: str) -> Path:
        """The frame the segmentation network sees: the segmentation camera's, else the SfM one."""
        return (self.seg_images_dir if self.has_seg_images else self.images_dir) / name

    def motion_path(self, name: str) -> Path:
        return self.motion_dir / name

    def label_path(self, name: str) -> Path:
        return self.labels_dir / name

    @classmethod
    def load(cls, root: str | Path, with_poses: bool = True) -> "Sequence":
        """The sequence in ``root``; ``with_poses=False`` leaves the ground truth unread."""
        root = Path(root)
        names = read_frame_list(root / "frames.txt")
        camera = Camera.from_dict(read_json(root / "camera.json"), where=str(root / "camera.json"))
        poses_path = root / "poses.txt"
        poses = read_poses(poses_path) if with_poses and poses_path.is_file() else {}
        return cls(root, names, camera, poses)


def read_frame_list(path: str | Path) -> list[str]:
    """The frame names of ``frames.txt``, in temporal order."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: frame list not found (did the download stage run?)")
    names = [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]
    if not names:
        raise InputError(f"{path}: no frames listed")
    return names


def parse_numbers(fields: list[str], expected: int, where: str) -> np.ndarray:
    """``expected`` numbers from text fields; InputError names ``where`` (file:line) otherwise."""
    if len(fields) != expected:
        raise InputError(f"{where}: expected {expected} numbers, found {len(fields)}")
    try:
        return np.array([float(v) for v in fields])
    except ValueError:
        bad = next(v for v in fields if not _is_float(v))
        raise InputError(f"{where}: {bad!r} is not a number") from None


def _is_float(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def read_number_lines(path: str | Path, expected: int) -> list[tuple[int, np.ndarray]]:
    """(line number, values) of every non-empty line of a whitespace-separated number table."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file not found")
    return [(lineno, parse_numbers(line.split(), expected, f"{path}:{lineno}"))
            for lineno, line in enumerate(path.read_text().splitlines(), 1) if line.strip()]


def check_pose(T: np.ndarray, where: str, tol: float = 1e-3) -> np.ndarray:
    """A 4x4 camera-to-world pose that is finite and rigid; InputError names ``where`` otherwise."""
    T = np.asarray(T, dtype=float)
    if not np.all(np.isfinite(T)):
        raise InputError(f"{where}: pose has non-finite values (NaN or inf)")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > tol or np.linalg.det(R) < 0:
        raise InputError(f"{where}: pose rotation is not a rotation matrix (orthonormal, det +1)")
    if np.abs(T[3] - [0, 0, 0, 1]).max() > tol:
        raise InputError(f"{where}: pose's last row is not 0 0 0 1")
    return T


def read_poses(path: str | Path) -> dict[str, np.ndarray]:
    """Read ``<name> + 12 numbers`` lines into 4x4 camera-to-world matrices (checked)."""
    path = Path(path)
    poses: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        where = f"{path}:{lineno}"
        if len(parts) != 13:
            raise InputError(f"{where}: expected a name and 12 numbers, got {len(parts)} fields")
        T = np.eye(4)
        T[:3, :4] = parse_numbers(parts[1:], 12, where).reshape(3, 4)
        poses[parts[0]] = check_pose(T, where)
    return poses


def write_poses(path: str | Path, poses: dict[str, np.ndarray]) -> None:
    """Write poses in the ``<name> + 12 numbers`` format (not atomic: use inside an atomic dir)."""
    lines = []
    for name, T in poses.items():
        vals = " ".join(f"{v:.9g}" for v in np.asarray(T)[:3, :4].reshape(-1))
        lines.append(f"{name} {vals}")
    Path(path).write_text("\n".join(lines) + "\n")


def write_sequence_meta(root: str | Path, names: list[str], camera: Camera,
                        poses: dict[str, np.ndarray], summary: dict) -> None:
    """Write frames.txt, camera.json, poses.txt and summary.json into ``root``."""
    root = Path(root)
    (root / "frames.txt").write_text("\n".join(names) + "\n")
    write_json(root / "camera.json", camera.to_dict())
    write_poses(root / "poses.txt", poses)
    write_json(root / "summary.json", summary)


def check_sequence(root: str | Path, where: str = "data/sequence") -> None:
    """Every listed frame exists with the camera's size, labels too; poses finite and rigid.

    ``where`` names the sequence in messages (``root`` may be a temporary folder).
    """
    seq = Sequence.load(root)
    size = (seq.camera.width, seq.camera.height)
    c = seq.camera
    if not (c.fx > 0 and c.fy > 0 and np.isfinite([c.fx, c.fy, c.cx, c.cy]).all()):
        raise InputError(f"{where}/camera.json: focal lengths must be positive, got fx={c.fx:g}, fy={c.fy:g}")
    if not (0 <= c.cx <= c.width and 0 <= c.cy <= c.height):
        raise InputError(f"{where}/camera.json: principal point ({c.cx:g}, {c.cy:g}) lies outside the "
                         f"{c.width}x{c.height} image")
    for name in seq.names:
        for folder in ("images",) + (("labels",) if seq.has_labels else ()):
            path = seq.root / folder / name
            if not path.is_file():
                raise InputError(f"{where}/{folder}/{name}: listed in frames.txt but missing")
            found = png_size(path, f"{where}/{folder}/{name}")
            if found != size:
                raise InputError(f"{where}/{folder}/{name}: frame is {found[0]}x{found[1]}, the "
                                 f"camera (and first frame) is {size[0]}x{size[1]}")
    unknown = sorted(set(seq.poses) - set(seq.names))
    if unknown:
        raise InputError(f"{where}/poses.txt: pose for {unknown[0]!r}, which is not in frames.txt")
