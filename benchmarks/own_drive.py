"""Your own drive, measured: KITTI frames as a video file and as a plain folder, with and without intrinsics.

Usage (from the repository root):

    .venv/bin/python benchmarks/own_drive.py [--kitti 07:0-159] [--kitti-root DIR] [--crf 18]
        [--routes png video images images_uncalibrated] [--workdir DIR] [--keep] [--set KEY=VALUE ...]

The same KITTI odometry frames through four routes, each the ``+temporal+semantic``
variant stage by stage (``benchmarks/pipeline_speed.py``'s ``measure``: the DVC stages'
own ``main`` functions in a fresh subprocess):

- ``png``: ``dataset=kitti_odometry``, the reference;
- ``video``: the frames encoded into an H.264 mp4 (``--crf``, libx264 of the pinned
  imageio-ffmpeg; OpenCV's MPEG-4 part 2 where it is missing) read as ``dataset=video`` with
  the KITTI calibration file and ground truth (frames stored grayscale, as KITTI's);
- ``images``: the PNG folder as ``dataset=images`` with the calibration file: its frames,
  camera and ground truth must be byte-identical to the ``png`` route's, so the ATE too;
- ``images_uncalibrated``: the folder with no intrinsics at all: the focal length is
  self-calibrated from the frames (``drivesfm.calibration``).

Prints per route the focal length used, registered frames and models, the ATE (Sim(3)) and
its ratio to the ``png`` route's, and the wall time. The segmentation model is the P-ENet
preset's (``--model`` for a local file, default the one beside this checkout when present).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from machine import print_machine  # noqa: E402
from pipeline_speed import KITTI_ROOT, PENET, measure, totals  # noqa: E402

ROUTES = ("png", "video", "images", "images_uncalibrated")


def encode_video(frames: list[Path], out: Path, fps: float, crf: int) -> str:
    """``frames`` (PNG) into ``out``: H.264 with imageio-ffmpeg's ffmpeg, else OpenCV's mp4v. Returns the codec."""
    try:
        import imageio_ffmpeg

        listing = out.with_suffix(".txt")
        listing.write_text("".join(f"file '{f}'\nduration {1 / fps}\n" for f in frames))
        subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-y",
                        "-f", "concat", "-safe", "0", "-i", str(listing), "-r", str(fps), "-c:v", "libx264",
                        "-crf", str(crf), "-pix_fmt", "yuv420p", str(out)], check=True)
        return f"H.264 (libx264, crf {crf})"
    except ImportError:
        import cv2

        first = cv2.imread(str(frames[0]))
        writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), fps, first.shape[1::-1])
        for f in frames:
            writer.write(cv2.imread(str(f)))
        writer.release()
        return "MPEG-4 part 2 (OpenCV mp4v)"


def folder_digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(q for q in folder.rglob("*") if q.is_file()):
        h.update(str(p.relative_to(folder)).encode() + p.read_bytes())
    return h.hexdigest()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kitti", default="07:0-159", metavar="SEQ:FIRST-LAST")
    parser.add_argument("--kitti-root", type=Path, default=KITTI_ROOT)
    parser.add_argument("--model", type=Path, default=PENET if PENET.is_file() else None,
                        help="segment.onnx.path (default: the preset's source, fetched into the cache)")
    parser.add_argument("--crf", type=int, default=18, help="H.264 quality (lower is better; 23 is x264's default)")
    parser.add_argument("--routes", nargs="*", default=list(ROUTES), choices=ROUTES)
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="Hydra overrides, every route")
    parser.add_argument("--workdir", type=Path)
    parser.add_argument("--keep", action="store_true")
    args = parser.parse_args()
    seq, _, span = args.kitti.partition(":")
    first, last = (int(x) for x in span.split("-"))
    root = args.kitti_root.resolve()
    image_dir = root / "sequences" / seq / "image_0"
    calib, poses = root / "sequences" / seq / "calib.txt", root / "poses" / f"{seq}.txt"
    frames = [image_dir / f"{i:06d}.png" for i in range(first, last + 1)]
    if not all(f.is_file() for f in frames):
        raise SystemExit(f"error: {image_dir}: frames {first}-{last} not all present")
    print_machine()
    tmp = tempfile.TemporaryDirectory(prefix="own-drive-") if args.workdir is None else None
    workdir = Path(tmp.name) if tmp else args.workdir
    workdir.mkdir(parents=True, exist_ok=True)
    model = [f"segment.onnx.path={args.model.resolve()}"] if args.model else []
    # a folder of exactly the selected frames, for the images routes (KITTI's folder may hold more)
    folder = workdir / "frames"
    if not folder.is_dir():
        folder.mkdir()
        for f in frames:
            (folder / f.name).symlink_to(f)
    common = ["dataset.camera_height=1.65", f"dataset.ground_truth.path={poses}",
              f"dataset.ground_truth.offset={first}", *model, *args.set]
    video, codec = workdir / f"kitti{seq}.mp4", None
    if "video" in args.routes:
        codec = encode_video(frames, video, 10.0, args.crf)
        print(f"video: {codec}, {video.stat().st_size / 1e6:.1f} MB for {len(frames)} frames")
    overrides = {
        "png": ["dataset=kitti_odometry", f"dataset.root={root}", f"dataset.sequence='{seq}'",
                f"dataset.first={first}", f"dataset.last={last}", *model, *args.set],
        "video": ["dataset=video", f"dataset.path={video}", "dataset.grayscale=true",
                  f"dataset.camera.file={calib}", *common],
        "images": ["dataset=images", f"dataset.path={folder}", f"dataset.camera.file={calib}", *common],
        "images_uncalibrated": ["dataset=images", f"dataset.path={folder}", *common],
    }
    results = {}
    try:
        for route in args.routes:
            results[route] = measure(route, overrides[route], workdir, False, True)
            ws = workdir / route
            results[route]["camera"] = json.loads((ws / "data" / "sequence" / "camera.json").read_text())
            results[route]["frames_digest"] = folder_digest(ws / "data" / "sequence" / "images")
            results[route]["features_digest"] = folder_digest(ws / "features" / "all")
            if not args.keep and route != "png":
                shutil.rmtree(ws)
    finally:
        if tmp:
            tmp.cleanup()
    ref = results.get("png")
    print(f"\nKITTI {seq} frames {first}-{last}, +temporal+semantic" + (f"; video {codec}" if codec else ""))
    print("| route | fx (px) | registered | models | ATE (m) | ATE / png | wall (s) | frames = png | features = png |")
    print("|---|---|---|---|---|---|---|---|---|")
    for route, r in results.items():
        ratio = f"{r['ate_rmse_m'] / ref['ate_rmse_m']:.3f}" if ref and r["ate_rmse_m"] and ref["ate_rmse_m"] else "—"
        same = (lambda k: ("yes" if r[k] == ref[k] else "no") if ref else "—")
        print(f"| {route} | {r['camera']['params'][0]:.2f} | {r['num_registered']}/{r['num_frames']} | "
              f"{r['num_models']} | {r['ate_rmse_m']:.4f} | {ratio} | {totals(r)[0]:.0f} | "
              f"{same('frames_digest')} | {same('features_digest')} |")


if __name__ == "__main__":
    main()
