"""A user's own drive: ``dataset=video`` and ``dataset=images``, the camera (given, field of view,
self-calibrated, undistorted), optional ground truth (KITTI, TUM), and every bad input named."""
from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from omegaconf import OmegaConf
from scipy.spatial.transform import Rotation

from drivesfm import calibration, datasets
from drivesfm.config import ConfigError
from drivesfm.io import InputError, sha256_of
from drivesfm.sequence import Sequence
from drivesfm.params import validate_params

from conftest import KITTI_ODOMETRY

W, H = 160, 96


def frames(n: int, seed: int = 0, size=(W, H)) -> list[np.ndarray]:
    """Textured RGB frames that drift sideways (enough structure for decoding checks)."""
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.integers(0, 255, (size[1], size[0] * 2, 3), dtype=np.uint8), (5, 5), 0)
    return [np.ascontiguousarray(base[:, 2 * i:2 * i + size[0]]) for i in range(n)]


def write_video(path, imgs, fps=10.0, fourcc="mp4v"):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, imgs[0].shape[1::-1])
    assert writer.isOpened()
    for img in imgs:
        writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def write_folder(folder, imgs, ext=".png"):
    folder.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(imgs):
        cv2.imwrite(str(folder / f"frame_{i:04d}{ext}"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return folder


def materialize(conf: dict, out):
    out.mkdir()
    return datasets.materialize(OmegaConf.create(conf), out)


CAMERA = {"intrinsics": [150.0, 150.0, 80.0, 48.0]}


# ------------------------------------------------------------------------------------- video

def test_video_range_stride_and_rate_select_frames_by_timestamp(tmp_path):
    video = write_video(tmp_path / "drive.mp4", frames(30))  # 3 s at 10 fps
    s = materialize({"name": "video", "path": str(video), "camera": CAMERA}, tmp_path / "all")
    assert s["num_frames"] == 30 and s["video_fps"] == 10.0
    s = materialize({"name": "video", "path": str(video), "start": 1.0, "end": 2.0, "stride": 2,
                     "camera": CAMERA}, tmp_path / "range")
    seq = Sequence.load(tmp_path / "range")
    times = [float(ln.split()[1]) for ln in (tmp_path / "range" / "times.txt").read_text().splitlines()]
    assert s["source_frames"] == [10, 20] and np.allclose(times, [1.0, 1.2, 1.4, 1.6, 1.8, 2.0])
    assert seq.names == [f"{i:06d}.png" for i in range(6)]
    materialize({"name": "video", "path": str(video), "fps": 4.0, "camera": CAMERA}, tmp_path / "rate")
    times = [float(ln.split()[1]) for ln in (tmp_path / "rate" / "times.txt").read_text().splitlines()]
    assert np.allclose(times, [0.0, 0.3, 0.5, 0.8, 1.0, 1.3, 1.5, 1.8, 2.0, 2.3, 2.5, 2.8])


def test_h264_video_decodes_every_frame_in_order(tmp_path):
    """H.264, what dashcams and phones record, through libx264 (imageio-ffmpeg's ffmpeg)."""
    import subprocess

    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    src = write_folder(tmp_path / "png", frames(15))
    video = tmp_path / "drive.mp4"
    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-framerate", "10", "-i",
                    str(src / "frame_%04d.png"), "-c:v", "libx264", "-crf", "18", "-pix_fmt", "yuv420p",
                    str(video)], check=True)
    s = materialize({"name": "video", "path": str(video), "camera": CAMERA, "stride": 2}, tmp_path / "a")
    assert s["num_frames"] == 8 and s["source_frames"] == [0, 14]
    decoded = cv2.imread(str(tmp_path / "a" / "images" / "000007.png"), cv2.IMREAD_GRAYSCALE).astype(int)
    errors = [np.abs(decoded - cv2.imread(str(src / f"frame_{i:04d}.png"), cv2.IMREAD_GRAYSCALE)).mean()
              for i in range(15)]
    assert int(np.argmin(errors)) == 14  # lossy, but the 15th frame


def test_video_decoding_is_deterministic_and_resizes_with_the_camera(tmp_path):
    video = write_video(tmp_path / "drive.mp4", frames(12))
    conf = {"name": "video", "path": str(video), "resize_max": 80, "grayscale": True, "camera": CAMERA}
    materialize(conf, tmp_path / "a")
    materialize(conf, tmp_path / "b")
    for name in Sequence.load(tmp_path / "a").names:
        assert (tmp_path / "a" / "images" / name).read_bytes() == (tmp_path / "b" / "images" / name).read_bytes()
    cam = Sequence.load(tmp_path / "a").camera
    assert (cam.width, cam.height) == (80, 48) and cam.fx == 75.0 and cam.cx == 40.0
    img = cv2.imread(str(tmp_path / "a" / "images" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert img.shape == (48, 80)


@pytest.mark.parametrize("content, message", [
    (None, "video file not found"),
    (b"", "cannot open the video"),
    (b"this is not a video at all" * 100, "cannot open the video"),
])
def test_unreadable_video_is_named(tmp_path, content, message):
    path = tmp_path / "drive.mp4"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(InputError, match=f"{path}: {message}"):
        materialize({"name": "video", "path": str(path), "camera": CAMERA}, tmp_path / "out")
    assert not any((tmp_path / "out").iterdir())


def test_a_range_without_frames_is_named(tmp_path):
    video = write_video(tmp_path / "drive.mp4", frames(10))
    with pytest.raises(InputError, match=r"drive.mp4: no frame between 5 s and the end \(the video has 10 frames"):
        materialize({"name": "video", "path": str(video), "start": 5.0, "camera": CAMERA}, tmp_path / "out")


def test_the_download_stage_leaves_nothing_on_bad_video(tmp_path):
    """Through the stage: one line naming the file, a non-zero exit, no data/sequence."""
    import subprocess
    import sys

    from drivesfm.config import compose_yaml
    from conftest import REPO

    (tmp_path / "bad.mp4").write_bytes(b"\0" * 1000)
    params = tmp_path / "params.yaml"
    params.write_text(compose_yaml(["dataset=video", f"dataset.path={tmp_path / 'bad.mp4'}",
                                    "dataset.camera.fov_deg=90"], config_dir=REPO / "conf"))
    proc = subprocess.run([sys.executable, "-m", "stages.download"], cwd=tmp_path, capture_output=True,
                          text=True, env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(REPO),
                                          "DRIVESFM_PARAMS": str(params), "DRIVESFM_PROGRESS": "0"})
    assert proc.returncode != 0
    assert f"{tmp_path / 'bad.mp4'}: cannot open the video" in proc.stderr
    assert not (tmp_path / "data" / "sequence").exists()
    assert not list(tmp_path.rglob(".sequence.*"))


# ------------------------------------------------------------------------------------ images

def test_png_folder_is_stored_byte_for_byte_and_jpgs_are_decoded(tmp_path):
    src = write_folder(tmp_path / "png", frames(5))
    materialize({"name": "images", "path": str(src), "camera": CAMERA}, tmp_path / "a")
    for i, f in enumerate(sorted(src.iterdir())):
        assert (tmp_path / "a" / "images" / f"{i:06d}.png").read_bytes() == f.read_bytes()
    jpg = write_folder(tmp_path / "jpg", frames(5), ext=".jpg")
    materialize({"name": "images", "path": str(jpg), "camera": CAMERA}, tmp_path / "b")
    img = cv2.imread(str(tmp_path / "b" / "images" / "000004.png"))
    ref = cv2.imread(str(jpg / "frame_0004.jpg"))
    assert np.array_equal(img, ref)


def test_labels_follow_their_frames_through_resize(tmp_path):
    src = write_folder(tmp_path / "f", frames(3))
    labels = tmp_path / "labels"
    labels.mkdir()
    for i in range(3):
        lab = np.full((H, W), 255, np.uint8)
        lab[H // 2:, :] = 0  # road in the lower half
        lab[:10, :20] = 13 + i  # a car
        cv2.imwrite(str(labels / f"frame_{i:04d}.png"), lab)
    materialize({"name": "images", "path": str(src), "labels": str(labels), "resize_max": 80,
                 "camera": CAMERA}, tmp_path / "a")
    seq = Sequence.load(tmp_path / "a")
    assert seq.has_labels
    lab = cv2.imread(str(seq.label_path("000002.png")), cv2.IMREAD_UNCHANGED)
    assert lab.shape == (48, 80) and set(np.unique(lab)) == {0, 15, 255}  # nearest: no blended ids
    cv2.imwrite(str(labels / "frame_0001.png"), np.zeros((10, 10), np.uint8))
    with pytest.raises(InputError, match=r"frame_0001.png: labels are 10x10, the frame is 160x96"):
        materialize({"name": "images", "path": str(src), "labels": str(labels), "camera": CAMERA}, tmp_path / "b")


def test_list_file_orders_frames_and_timestamps_are_checked(tmp_path):
    src = write_folder(tmp_path / "f", frames(4))
    (tmp_path / "list.txt").write_text("frame_0003.png\nframe_0001.png\n")
    s = materialize({"name": "images", "path": str(src), "list": str(tmp_path / "list.txt"),
                     "camera": CAMERA}, tmp_path / "a")
    assert s["files"] == ["frame_0003.png", "frame_0001.png"]
    assert (tmp_path / "a" / "images" / "000000.png").read_bytes() == (src / "frame_0003.png").read_bytes()
    (tmp_path / "times.txt").write_text("0.0\n0.1\n0.2\n")
    with pytest.raises(InputError, match=r"times.txt: 3 timestamps for 4 frames"):
        materialize({"name": "images", "path": str(src), "timestamps": str(tmp_path / "times.txt"),
                     "camera": CAMERA}, tmp_path / "b")
    (tmp_path / "named.txt").write_text("frame_0000.png 1.0\nframe_0001.png 1.1\nframe_0002.png 1.2\n")
    with pytest.raises(InputError, match="named.txt: no timestamp for 1 frame"):
        materialize({"name": "images", "path": str(src), "timestamps": str(tmp_path / "named.txt"),
                     "camera": CAMERA}, tmp_path / "c")


def test_frames_of_mixed_sizes_are_named(tmp_path):
    src = write_folder(tmp_path / "f", frames(3))
    cv2.imwrite(str(src / "frame_0002.png"), np.zeros((50, 60, 3), np.uint8))
    with pytest.raises(InputError, match=r"frame_0002.png: frame is 60x50, the first frame .*frame_0000.png"
                                         r"\) is 160x96"):
        materialize({"name": "images", "path": str(src), "camera": CAMERA}, tmp_path / "a")


def test_empty_folder_and_missing_list_entries_are_named(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="empty: no frames"):
        materialize({"name": "images", "path": str(tmp_path / "empty"), "camera": CAMERA}, tmp_path / "a")
    src = write_folder(tmp_path / "f", frames(2))
    (tmp_path / "list.txt").write_text("frame_0000.png\nmissing.png\n")
    with pytest.raises(InputError, match="list.txt: 1 listed frame.* first missing.png"):
        materialize({"name": "images", "path": str(src), "list": str(tmp_path / "list.txt"),
                     "camera": CAMERA}, tmp_path / "b")


# ------------------------------------------------------------------------------- ground truth

def poses_along_x(n):
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = np.arange(n) * 0.5
    return T


def test_kitti_ground_truth_by_line_and_offset(tmp_path):
    src = write_folder(tmp_path / "f", frames(4))
    T = poses_along_x(10)
    (tmp_path / "gt.txt").write_text("".join(" ".join(f"{v:g}" for v in t[:3].ravel()) + "\n" for t in T))
    conf = {"name": "images", "path": str(src), "camera": CAMERA,
            "ground_truth": {"path": str(tmp_path / "gt.txt"), "offset": 3}}
    materialize(conf, tmp_path / "a")
    seq = Sequence.load(tmp_path / "a")
    assert len(seq.poses) == 4 and seq.poses["000000.png"][0, 3] == 1.5
    conf["ground_truth"]["offset"] = 7
    with pytest.raises(InputError, match=r"gt.txt: has 10 poses, but frame 000003.png needs line 11"):
        materialize(conf, tmp_path / "b")


def test_tum_ground_truth_is_matched_by_timestamp(tmp_path):
    src = write_folder(tmp_path / "f", frames(4))
    (tmp_path / "times.txt").write_text("".join(f"{100 + 0.1 * i:.3f}\n" for i in range(4)))
    q = Rotation.from_euler("y", 10, degrees=True).as_quat()
    # poses at 20 Hz, the last frame (100.3 s) beyond the end of the ground truth
    lines = ["# timestamp tx ty tz qx qy qz qw"] + [
        f"{99.9 + 0.05 * k:.3f} {k * 0.25:.3f} 0 0 {q[0]} {q[1]} {q[2]} {q[3]}" for k in range(8)]
    (tmp_path / "gt.tum").write_text("\n".join(lines) + "\n")
    conf = {"name": "images", "path": str(src), "camera": CAMERA, "timestamps": str(tmp_path / "times.txt"),
            "ground_truth": {"path": str(tmp_path / "gt.tum"), "format": "tum"}}
    s = materialize(conf, tmp_path / "a")
    seq = Sequence.load(tmp_path / "a")
    assert s["num_frames_with_pose"] == 3 and sorted(seq.poses) == ["000000.png", "000001.png", "000002.png"]
    assert np.isclose(seq.poses["000001.png"][0, 3], 1.0)  # 100.1 s = pose 4
    assert np.allclose(seq.poses["000001.png"][:3, :3], Rotation.from_quat(q).as_matrix(), atol=1e-6)
    conf["ground_truth"]["time_offset"] = 50.0
    with pytest.raises(InputError, match=r"gt.tum: no pose within 0.02 s of any frame"):
        materialize(conf, tmp_path / "b")
    del conf["timestamps"]
    conf["ground_truth"]["time_offset"] = 0.0
    with pytest.raises(InputError, match="needs the frames' timestamps"):
        materialize(conf, tmp_path / "c")


# ------------------------------------------------------------------------------------- camera

def base_params(**dataset):
    from drivesfm.config import compose_yaml
    from conftest import REPO

    params = OmegaConf.create(compose_yaml(["dataset=images"], config_dir=REPO / "conf"))
    params.dataset.path = "frames"
    for k, v in dataset.items():
        OmegaConf.update(params, f"dataset.{k}", v, merge=False)
    return params


@pytest.mark.parametrize("key, value, message", [
    ("camera.intrinsics", [0.0, 100.0, 50.0, 40.0], r"dataset.camera.intrinsics: expected \[fx, fy, cx, cy\]"),
    ("camera.intrinsics", [100.0, 100.0, 50.0], r"dataset.camera.intrinsics: expected"),
    ("camera.fov_deg", 175, r"dataset.camera.fov_deg: expected a number of degrees in \(10, 170\)"),
    ("camera.fov_deg", 5.0, r"dataset.camera.fov_deg: expected a number of degrees in \(10, 170\)"),
    ("camera.distortion", [0.1], r"dataset.camera.distortion: expected a list of 4 or 5 numbers"),
    ("camera_height", -1.0, r"dataset.camera_height: expected a number > 0"),
    ("ground_truth.format", "euroc", r"dataset.ground_truth.format: expected one of kitti, tum"),
])
def test_nonsense_camera_values_fail_at_the_door(key, value, message):
    with pytest.raises(ConfigError, match=message):
        validate_params(base_params(**{key: value}))


def test_conflicting_camera_sources_fail_at_the_door():
    with pytest.raises(ConfigError, match="dataset.camera: give one of intrinsics, file and fov_deg"):
        validate_params(base_params(**{"camera.fov_deg": 90.0, "camera.intrinsics": [100.0, 100.0, 50.0, 40.0]}))
    with pytest.raises(ConfigError, match="dataset.camera.distortion: needs the intrinsics"):
        validate_params(base_params(**{"camera.distortion": [0.1, 0.0, 0.0, 0.0]}))


def test_principal_point_outside_the_image_is_named(tmp_path):
    src = write_folder(tmp_path / "f", frames(2))
    with pytest.raises(InputError, match=r"dataset.camera.intrinsics: principal point \(500, 48\) lies outside"):
        materialize({"name": "images", "path": str(src), "camera": {"intrinsics": [150.0, 150.0, 500.0, 48.0]}},
                    tmp_path / "a")
    (tmp_path / "calib.txt").write_text("P0: 0 0 0 0 0 0 0 0 0 0 0 0\n")
    with pytest.raises(InputError, match=r"calib.txt: focal lengths must be positive"):
        materialize({"name": "images", "path": str(src), "camera": {"file": str(tmp_path / "calib.txt")}},
                    tmp_path / "b")


def test_field_of_view_and_calibration_file_give_the_pinhole(tmp_path):
    src = write_folder(tmp_path / "f", frames(2))
    materialize({"name": "images", "path": str(src), "camera": {"fov_deg": 90.0}}, tmp_path / "a")
    cam = Sequence.load(tmp_path / "a").camera
    assert math.isclose(cam.fx, W / 2) and (cam.cx, cam.cy) == (W / 2, H / 2)
    (tmp_path / "calib.txt").write_text("P0: 140 0 81 0 0 141 47 0 0 0 1 0\nP1: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    materialize({"name": "images", "path": str(src), "camera": {"file": str(tmp_path / "calib.txt")}},
                tmp_path / "b")
    assert json.loads((tmp_path / "b" / "camera.json").read_text())["params"] == [140, 141, 81, 47]


def test_distortion_is_removed_before_extraction(tmp_path):
    """Dots drawn where a distorted lens images a grid land, after undistortion, where the
    sequence's pinhole camera projects them."""
    K = np.array([[120.0, 0, 80], [0, 120, 48], [0, 0, 1]])
    dist = np.array([-0.25, 0.06, 0.001, -0.001])
    gx, gy = np.meshgrid(np.linspace(-0.5, 0.5, 7), np.linspace(-0.3, 0.3, 5))
    X = np.stack([gx.ravel(), gy.ravel(), np.ones(gx.size)], 1)
    img = np.zeros((H, W), np.uint8)
    uv, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, dist)
    for u, v in uv.reshape(-1, 2):
        cv2.circle(img, (int(round(u * 8)), int(round(v * 8))), 12, 255, -1, shift=3)
    folder = tmp_path / "f"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), img)
    materialize({"name": "images", "path": str(folder),
                 "camera": {"intrinsics": [120.0, 120.0, 80.0, 48.0], "distortion": dist.tolist()}}, tmp_path / "s")
    seq = Sequence.load(tmp_path / "s")
    out = cv2.imread(str(seq.image_path("000000.png")), cv2.IMREAD_UNCHANGED)
    n, _, stats, centroids = cv2.connectedComponentsWithStats((out > 100).astype(np.uint8))
    expected = (seq.camera.K @ X.T).T
    expected = expected[:, :2] / expected[:, 2:]
    found = centroids[1:]
    d = np.linalg.norm(found[:, None] - expected[None], axis=2).min(axis=1)
    assert n - 1 == len(X) and d.max() < 1.0, d.max()  # (a dot's centroid moves a little as it is warped)
    # without the undistortion the corner dots would be pixels away from there
    assert np.linalg.norm(uv.reshape(-1, 2) - expected, axis=1).max() > 3.0
    summary = json.loads((tmp_path / "s" / "summary.json").read_text())
    assert summary["undistorted"] is True


def test_focal_from_fundamental_matrices_of_a_turning_camera():
    f, cx, cy = 700.0, 600.0, 180.0
    K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]])
    Kinv = np.linalg.inv(K)
    rng = np.random.default_rng(0)
    Fs = []
    for _ in range(20):
        R = Rotation.from_rotvec(rng.normal(0, 0.05, 3)).as_matrix()
        t = np.array([0.1, 0.0, 1.0]) + rng.normal(0, 0.05, 3)
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        F = Kinv.T @ tx @ R @ Kinv
        Fs.append(F / np.linalg.norm(F))
    r = calibration.focal_from_fundamentals(np.stack(Fs), np.ones(20), 2 * cx, 2 * cy)
    assert r["ok"] and abs(r["focal"] / f - 1) < 1e-3
    # pure translation: E = [t]x for any focal, nothing singles one out
    pure = [Kinv.T @ np.array([[0, -1.0, 0], [1.0, 0, -0.1], [0, 0.1, 0]]) @ Kinv for _ in range(5)]
    assert not calibration.focal_from_fundamentals(np.stack(pure), np.ones(5), 2 * cx, 2 * cy)["ok"]


def test_self_calibration_without_structure_fails_saying_what_to_give(tmp_path):
    folder = tmp_path / "f"
    folder.mkdir()
    for i in range(12):
        cv2.imwrite(str(folder / f"{i:02d}.png"), np.full((H, W), 90, np.uint8))
    with pytest.raises(InputError, match="focal length cannot be estimated: give dataset.camera.fov_deg"):
        materialize({"name": "images", "path": str(folder)}, tmp_path / "a")


KITTI07 = KITTI_ODOMETRY / "sequences" / "07"
needs_kitti07 = pytest.mark.skipif(not (KITTI07 / "image_0" / "000159.png").is_file(),
                                   reason="KITTI 07 frames not available (../shared/data/kitti_odometry)")


@needs_kitti07
def test_self_calibration_finds_kittis_focal_length(tmp_path):
    """KITTI 07 frames 0-159 (a 96 degree turn) without any intrinsics: fx within 3 % of 707.09."""
    s = materialize({"name": "images", "path": str(KITTI07 / "image_0")}, tmp_path / "a")
    cam = Sequence.load(tmp_path / "a").camera
    assert s["camera_source"]["source"] == "self-calibration"
    assert abs(cam.fx / 707.0912 - 1) < 0.03 and cam.fx == cam.fy


@needs_kitti07
def test_images_with_a_calibration_file_equal_the_kitti_loader(tmp_path):
    """The same frames through `images` + calib.txt + poses and through `kitti_odometry`: the same
    frame bytes, camera and ground truth, so every stage from `extract` on sees the same input."""
    ref = materialize({"name": "kitti_odometry", "root": str(KITTI_ODOMETRY), "sequence": "07",
                       "first": 0, "last": 159}, tmp_path / "kitti")
    own = materialize({"name": "images", "path": str(KITTI07 / "image_0"),
                       "camera": {"file": str(KITTI07 / "calib.txt")}, "camera_height": 1.65,
                       "ground_truth": {"path": str(KITTI_ODOMETRY / "poses" / "07.txt")}}, tmp_path / "own")
    assert ref["num_frames"] == own["num_frames"] == 160
    for name in ("frames.txt", "camera.json", "poses.txt"):
        assert (tmp_path / "kitti" / name).read_bytes() == (tmp_path / "own" / name).read_bytes(), name
    names = Sequence.load(tmp_path / "own").names
    assert all(sha256_of(tmp_path / "kitti" / "images" / n) == sha256_of(tmp_path / "own" / "images" / n)
               for n in names)


def test_undistorter_keeps_the_whole_image_valid():
    K = np.array([[120.0, 0, 80], [0, 120, 48], [0, 0, 1]])
    und = calibration.Undistorter(K, np.array([-0.3, 0.1, 0, 0]), W, H)
    out = und(np.full((H, W), 200, np.uint8))
    assert out.min() == 200  # no black border: alpha 0 keeps only valid pixels


def test_describe_names_own_sources():
    assert datasets.describe({"name": "video", "path": "/x/drive.mp4", "end": 12.5, "stride": 2}) == \
        "video drive.mp4, 0-12.5 s, stride 2"
    assert datasets.describe({"name": "images", "path": "/x/frames"}) == "images /x/frames"

