"""A video file (dashcam, phone): the frames of a time range, at a frame step or a target rate.

Whatever OpenCV's FFmpeg backend reads (mp4/H.264, mkv, mov, avi). The file is decoded
from its first frame in order, never by seeking (a seek lands on a key frame, which
depends on the encoder), so the same file gives the same frames and the same bytes.
A frame's time is its presentation timestamp (seconds from the start of the file).
Frame selection: the frames with ``start <= t <= end``; then every ``stride``-th of
them, or with ``fps`` the first frame at or after each tick of a ``1/fps`` clock
started at the first selected frame (``fps`` wins over ``stride``). Camera, ground
truth and the stored frames: :mod:`drivesfm.datasets.own_drive`.
"""
from __future__ import annotations

from pathlib import Path

import cv2

from ..config import ConfigError, integer, number, optional, string
from ..io import InputError
from ..progress import progress
from . import own_drive

default_conf = {
    "name": "video",
    "path": None,          # the video file (required)
    "start": 0.0,          # seconds
    "end": None,           # seconds (inclusive); null: to the end of the file
    "stride": 1,           # every stride-th frame of the range
    "fps": None,           # target frame rate instead of stride
    **own_drive.common_conf,
}
rules = {
    "path": optional(string()),
    "start": number(min=0),
    "end": optional(number(min=0)),
    "stride": integer(min=1),
    "fps": optional(number(above=0)),
    **own_drive.common_rules,
}


def check_conf(conf, where: str = "dataset") -> None:
    if conf.end is not None and conf.end < conf.start:
        raise ConfigError(f"{where}.end: {conf.end} s is before {where}.start = {conf.start} s")
    own_drive.check_common(conf, where)


def describe(conf) -> str:
    """``video drive.mp4, 0-12.5 s, stride 2`` (see :func:`drivesfm.datasets.describe`)."""
    end = "end" if conf["end"] is None else f"{conf['end']:g}"
    stride = f", stride {conf['stride']}" if conf["stride"] != 1 else ""
    rate = f", {conf['fps']:g} fps" if conf["fps"] else stride
    return f"video {Path(str(conf['path'])).name}, {conf['start']:g}-{end} s{rate}"


class Selector:
    """Which decoded frames (by timestamp) the config keeps, in decoding order."""

    def __init__(self, conf):
        self.start, self.end, self.stride, self.fps = conf.start, conf.end, conf.stride, conf.fps
        self.in_range = 0
        self.next_tick = None

    def past_end(self, t: float) -> bool:
        return self.end is not None and t > self.end + 1e-6

    def keep(self, t: float) -> bool:
        if t < self.start - 1e-6 or self.past_end(t):
            return False
        self.in_range += 1
        if self.fps is None:
            return (self.in_range - 1) % self.stride == 0
        if self.next_tick is None or t >= self.next_tick - 1e-6:
            first = self.next_tick is None
            self.next_tick = (t if first else self.next_tick) + 1.0 / self.fps
            while self.next_tick <= t + 1e-6:
                self.next_tick += 1.0 / self.fps
            return True
        return False


def sources(conf) -> dict[str, Path | None]:
    """The video file and what :func:`own_drive.common_sources` names (see :mod:`drivesfm.inputs`)."""
    return {"video": None if conf.path is None else Path(conf.path), **own_drive.common_sources(conf)}


def materialize(conf, out_dir: Path, ex=None) -> dict:
    """``ex`` is unused: decoding is sequential."""
    if conf.path is None:
        raise ConfigError("dataset.path is not set: pass -S dataset.path=/path/to/drive.mp4")
    path = Path(conf.path)
    if not path.is_file():
        raise InputError(f"{path}: video file not found")
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        raise InputError(f"{path}: cannot open the video (not a video file, or a codec FFmpeg lacks)")
    rate = cap.get(cv2.CAP_PROP_FPS) or 0.0
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    sink = own_drive.FrameSink(conf, out_dir, str(path))
    select = Selector(conf)
    index = 0
    bar = progress(None, total=total or None, desc="decode video", unit="frame")
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            t = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
            if t <= 0 and index > 0 and rate > 0:  # containers without timestamps
                t = index / rate
            if select.past_end(t):
                break
            if select.keep(t):
                sink.add(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB), index, t, f"{path} frame {index}")
            index += 1
            bar.update()
    finally:
        bar.close()
        cap.release()
    if index == 0:
        raise InputError(f"{path}: the video has no decodable frame (empty or corrupt)")
    if not sink.names:
        raise InputError(f"{path}: no frame between {conf.start:g} s and "
                         f"{'the end' if conf.end is None else f'{conf.end:g} s'} "
                         f"(the video has {index} frames, {index / rate if rate else 0:.2f} s)")
    return sink.finish({"source": str(path), "video_fps": rate, "video_frames_decoded": index,
                        "start_s": conf.start, "end_s": conf.end, "stride": conf.stride, "fps": conf.fps})
