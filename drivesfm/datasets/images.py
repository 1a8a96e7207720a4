"""A folder of frames (png, jpg): sorted by name, or in the order of a list file.

PNGs that need no change (no undistortion, no resize, the same colour) are stored as
they are, byte for byte; other frames are decoded and stored as PNG. Timestamps, when
given, are one per frame: a file of ``<seconds>`` lines in frame order, or of
``<file name> <seconds>`` lines. ``labels``, optional: a folder of per-pixel Cityscapes
trainIds (8-bit PNG, one per frame, the frame's name with ``.png``), e.g. annotations or
another network's output; ``segment=labels`` then masks with them instead of a network.
Camera, ground truth and the stored frames: :mod:`drivesfm.datasets.own_drive`.
"""
from __future__ import annotations

import fnmatch
from pathlib import Path

import numpy as np

from ..config import ConfigError, list_of, optional, string
from ..io import InputError
from ..progress import progress
from ..sequence import parse_numbers
from . import own_drive

default_conf = {
    "name": "images",
    "path": None,                                  # the folder of frames (required)
    "list": None,                                  # file of frame names (relative to path), in order
    "patterns": ["*.png", "*.jpg", "*.jpeg"],      # without a list: files matching these, sorted by name
    "timestamps": None,                            # file: "<seconds>" or "<name> <seconds>" per line
    # folder of per-pixel Cityscapes trainId PNGs named as the frames (with .png): segment=labels uses them
    "labels": None,
    **own_drive.common_conf,
}
rules = {
    "path": optional(string()),
    "list": optional(string()),
    "patterns": list_of(string(), min_len=1),
    "timestamps": optional(string()),
    "labels": optional(string()),
    **own_drive.common_rules,
}


def check_conf(conf, where: str = "dataset") -> None:
    own_drive.check_common(conf, where)


def describe(conf) -> str:
    """``images /data/drive (list frames.txt)`` (see :func:`drivesfm.datasets.describe`)."""
    listed = f" (list {Path(str(conf['list'])).name})" if conf["list"] else ""
    return f"images {conf['path']}{listed}"


def frame_files(conf) -> list[Path]:
    """The frames in temporal order: the list file's, or the matching files sorted by name."""
    folder = Path(conf.path)
    if not folder.is_dir():
        raise InputError(f"{folder}: image folder not found")
    if conf.list is not None:
        list_path = Path(conf.list)
        if not list_path.is_file():
            raise InputError(f"{list_path}: frame list not found")
        names = [ln.strip() for ln in list_path.read_text().splitlines() if ln.strip()]
        files = [folder / n for n in names]
        missing = [f for f in files if not f.is_file()]
        if missing:
            raise InputError(f"{list_path}: {len(missing)} listed frame(s) not in {folder}, "
                             f"first {missing[0].name}")
    else:
        files = sorted(p for p in folder.iterdir() if p.is_file() and any(
            fnmatch.fnmatch(p.name.lower(), pat.lower()) for pat in conf.patterns))
    if not files:
        raise InputError(f"{folder}: no frames (no file matches {', '.join(conf.patterns)})")
    return files


def read_timestamps(path: Path, files: list[Path]) -> np.ndarray:
    """Each frame's timestamp from ``<seconds>`` or ``<name> <seconds>`` lines."""
    if not path.is_file():
        raise InputError(f"{path}: timestamps file not found")
    lines = [(i, ln.split()) for i, ln in enumerate(path.read_text().splitlines(), 1) if ln.strip()]
    if lines and len(lines[0][1]) == 2:
        by_name = {}
        for i, fields in lines:
            if len(fields) != 2:
                raise InputError(f"{path}:{i}: expected '<name> <seconds>', found {len(fields)} fields")
            by_name[fields[0]] = parse_numbers(fields[1:], 1, f"{path}:{i}")[0]
        missing = [f.name for f in files if f.name not in by_name]
        if missing:
            raise InputError(f"{path}: no timestamp for {len(missing)} frame(s), first {missing[0]}")
        times = np.array([by_name[f.name] for f in files])
    else:
        if len(lines) != len(files):
            raise InputError(f"{path}: {len(lines)} timestamps for {len(files)} frames; the file does not "
                             "match the frames")
        times = np.array([parse_numbers(fields, 1, f"{path}:{i}")[0] for i, fields in lines])
    if np.any(np.diff(times) <= 0):
        bad = int(np.flatnonzero(np.diff(times) <= 0)[0]) + 1
        raise InputError(f"{path}: timestamps must increase in frame order ({files[bad].name})")
    return times


def sources(conf) -> dict[str, Path | None]:
    """The frame folder, the optional list, timestamps and labels, and the common sources."""
    optional_paths = {"list": conf.list, "timestamps": conf.timestamps, "labels": conf.labels}
    return {"frames": None if conf.path is None else Path(conf.path),
            **{name: Path(str(p)) for name, p in optional_paths.items() if p is not None},
            **own_drive.common_sources(conf)}


def selected_files(conf, name: str) -> list[str] | None:
    """The frames (listed, or matching the patterns) and their label files."""
    if name not in ("frames", "labels"):
        return None
    try:
        files = frame_files(conf)
    except InputError:
        return []  # download names what is wrong
    folder = Path(conf.path)
    if name == "frames":
        return [str(f.relative_to(folder)) if f.is_relative_to(folder) else f.name for f in files]
    return [f.stem + ".png" for f in files]


def materialize(conf, out_dir: Path, ex=None) -> dict:
    """``ex`` is unused: the frames are read and written (I/O), not computed."""
    if conf.path is None:
        raise ConfigError("dataset.path is not set: pass -S dataset.path=/path/to/frames")
    files = frame_files(conf)
    times = read_timestamps(Path(conf.timestamps), files) if conf.timestamps is not None else None
    sink = own_drive.FrameSink(conf, out_dir, str(conf.path))
    labels = None if conf.labels is None else Path(conf.labels)
    if labels is not None and not labels.is_dir():
        raise InputError(f"{labels}: label folder not found (dataset.labels)")
    for i, f in enumerate(progress(files, desc="read frames", unit="frame")):
        sink.add_file(f, i, None if times is None else float(times[i]))
        if labels is not None:
            sink.add_labels(labels / (f.stem + ".png"))
    return sink.finish({"source": str(Path(conf.path)), "files": [files[0].name, files[-1].name]})
