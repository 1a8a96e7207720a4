"""Optional ground truth of a user's own frames: KITTI or TUM pose files, matched to the frames.

- ``kitti``: 12 numbers a line (3x4 camera-to-world, row-major). Without ``times`` the
  pose of source frame ``n`` is line ``n + offset`` (``n``: the frame's index in the video,
  or in the sorted folder); with ``times`` (one timestamp a line, KITTI's ``times.txt``)
  poses are matched to the frames' timestamps like TUM's.
- ``tum``: ``timestamp tx ty tz qx qy qz qw`` a line; each frame takes the pose whose
  timestamp is nearest to its own (plus ``time_offset``), within ``max_time_diff`` seconds.

Frames without a pose stay without one (the report counts them); ground truth that
matches no frame at all, or a ``times`` file whose length differs from the poses', is an
error that names the file.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import choice, integer, number, optional, string
from ..io import InputError
from ..sequence import check_pose, parse_numbers, read_number_lines

default_conf = {
    "path": None,            # pose file; null: no ground truth (the report shows what needs none)
    "format": "kitti",       # kitti | tum
    "times": None,           # kitti only: one timestamp per pose line (KITTI's times.txt)
    "offset": 0,             # kitti without times: line of source frame n is n + offset
    "time_offset": 0.0,      # seconds added to the frames' timestamps before matching
    "max_time_diff": 0.02,   # seconds: a frame farther than this from every pose has none
}
rules = {
    "path": optional(string()),
    "format": choice("kitti", "tum"),
    "times": optional(string()),
    "offset": integer(min=0),
    "time_offset": number(),
    "max_time_diff": number(above=0),
}


def read_kitti_poses(path: Path) -> np.ndarray:
    """All poses of a KITTI pose file as (N, 4, 4), each checked (finite, rigid)."""
    if not path.is_file():
        raise InputError(f"{path}: ground-truth pose file not found")
    lines = read_number_lines(path, 12)
    T = np.tile(np.eye(4), (len(lines), 1, 1))
    for i, (lineno, values) in enumerate(lines):
        T[i, :3, :4] = values.reshape(3, 4)
        check_pose(T[i], f"{path}:{lineno}")
    return T


def read_tum_poses(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(timestamps, (N, 4, 4) camera-to-world) of a TUM trajectory file (``#`` lines are comments)."""
    if not path.is_file():
        raise InputError(f"{path}: ground-truth pose file not found")
    lines = [(i, ln) for i, ln in enumerate(path.read_text().splitlines(), 1)
             if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InputError(f"{path}: no poses")
    rows = np.array([parse_numbers(ln.replace(",", " ").split(), 8, f"{path}:{i}") for i, ln in lines])
    quat = rows[:, 4:8]
    norms = np.linalg.norm(quat, axis=1)
    bad = np.flatnonzero(~np.isfinite(norms) | (np.abs(norms - 1) > 1e-2))
    if len(bad):
        raise InputError(f"{path}:{lines[bad[0]][0]}: quaternion qx qy qz qw is not of unit length")
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    from scipy.spatial.transform import Rotation  # here: every stage validates params through this module

    T[:, :3, :3] = Rotation.from_quat(quat).as_matrix()
    T[:, :3, 3] = rows[:, 1:4]
    return rows[:, 0], T


def read_times(path: Path, expected: int | None = None, what: str = "timestamps") -> np.ndarray:
    """One timestamp (seconds) a line; ``expected``: the number of lines it must have."""
    times = np.array([v[0] for _, v in read_number_lines(path, 1)])
    if expected is not None and len(times) != expected:
        raise InputError(f"{path}: {len(times)} {what}, expected {expected}")
    return times


def match_by_time(frame_times: np.ndarray, pose_times: np.ndarray, max_diff: float) -> np.ndarray:
    """Index of the nearest pose for each frame time, -1 where none is within ``max_diff``."""
    order = np.argsort(pose_times, kind="stable")
    sorted_t = pose_times[order]
    j = np.clip(np.searchsorted(sorted_t, frame_times), 1, len(sorted_t) - 1) if len(sorted_t) > 1 else \
        np.zeros(len(frame_times), int)
    left = np.maximum(j - 1, 0)
    pick = np.where(np.abs(sorted_t[left] - frame_times) <= np.abs(sorted_t[j] - frame_times), left, j)
    out = order[pick]
    out[np.abs(pose_times[out] - frame_times) > max_diff] = -1
    return out


def frame_poses(conf, names: list[str], source_index: list[int], times: np.ndarray | None) -> dict:
    """Ground-truth pose per frame name (frames without one are absent); ``{}`` without ``conf.path``.

    ``source_index``: each frame's index in its source (video frame number, or position in
    the sorted folder); ``times``: each frame's timestamp in seconds, or None.
    """
    if conf.path is None:
        return {}
    path = Path(conf.path)
    if conf.format == "kitti":
        poses = read_kitti_poses(path)
        if conf.times is None:
            lines = np.asarray(source_index) + int(conf.offset)
            if lines.max() >= len(poses):
                raise InputError(f"{path}: has {len(poses)} poses, but frame {names[int(np.argmax(lines))]} "
                                 f"needs line {int(lines.max()) + 1} (dataset.ground_truth.offset = "
                                 f"{conf.offset}); the file does not match the frames")
            return {n: poses[i] for n, i in zip(names, lines)}
        pose_times = read_times(Path(conf.times), len(poses), "timestamps for the poses of " + str(path))
    else:
        pose_times, poses = read_tum_poses(path)
    if times is None:
        raise InputError(f"{path}: matching poses by timestamp needs the frames' timestamps "
                         "(dataset.timestamps)")
    idx = match_by_time(np.asarray(times) + float(conf.time_offset), pose_times, float(conf.max_time_diff))
    if not np.any(idx >= 0):
        raise InputError(f"{path}: no pose within {conf.max_time_diff} s of any frame (frames "
                         f"{times[0]:.3f}-{times[-1]:.3f} s, poses {pose_times.min():.3f}-"
                         f"{pose_times.max():.3f} s; dataset.ground_truth.time_offset shifts the frames)")
    return {n: poses[i] for n, i in zip(names, idx) if i >= 0}
