"""The embedded synthetic driving sequence (drivesfm.datasets.synthetic).

Determinism and the on-disk layout on a tiny config; ground-truth consistency
(labels and depth at projected static 3D points); the full 411-frame route; the
dynamic-pixel fraction and SIFT behaviour of the default config.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from omegaconf import OmegaConf

from drivesfm import datasets
from drivesfm.config import ConfigError, merge
from drivesfm.datasets import synthetic
from drivesfm.datasets.synthetic.materials import FACADE, ground_albedo
from drivesfm.cityscapes import TRAIN_ID, TRAIN_ID_NAMES
from drivesfm.sequence import Sequence

TINY = {"num_frames": 6, "width": 240, "height": 64}


def scene(**overrides) -> synthetic.Scene:
    return synthetic.Scene(merge(synthetic.default_conf, overrides, where="dataset"))


def write(tmp_path, name, ex=None, **overrides):
    out = tmp_path / name
    out.mkdir()
    summary = datasets.materialize(OmegaConf.create({"name": "synthetic", **overrides}), out, ex=ex)
    return out, summary


def read_all(root):
    return {p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "summary.json"}


# ------------------------------------------------------------------------------ layout
def test_default_conf_and_layout(tmp_path):
    conf = synthetic.default_conf
    assert conf["name"] == "synthetic"
    for key in ("seed", "num_frames", "frame_spacing", "width", "height", "camera_height",
                "moving_vehicles_per_100m", "pedestrians_per_100m"):
        assert key in conf
    out, summary = write(tmp_path, "seq", seed=3, **TINY)
    seq = Sequence.load(out)
    assert seq.names == [f"{i:06d}.png" for i in range(6)]
    assert (seq.camera.width, seq.camera.height) == (240, 64)
    assert seq.camera.fx == pytest.approx(552.554261 * 240 / 1408)
    # COLMAP's pixel convention: the ray caster's principal point plus half a pixel
    assert seq.camera.cy == pytest.approx(238.769549 * 64 / 376 + 0.5)
    assert seq.camera == scene(seed=3, **TINY).colmap_camera
    assert set(seq.poses) == set(seq.names) and seq.has_labels
    img = cv2.imread(str(seq.image_path(seq.names[0])), cv2.IMREAD_UNCHANGED)
    lab = cv2.imread(str(seq.label_path(seq.names[0])), cv2.IMREAD_UNCHANGED)
    assert img.shape == lab.shape == (64, 240) and img.dtype == lab.dtype == np.uint8
    assert set(np.unique(lab)) <= set(range(len(TRAIN_ID_NAMES)))
    assert summary["dataset"] == "synthetic" and summary["num_frames"] == 6
    assert len(summary["dynamic_fractions"]) == 6
    assert 0 <= summary["dynamic_fraction_mean"] <= 1
    assert summary["route_length_m"] == pytest.approx(5 * 0.75, rel=0.02)
    assert summary["render_per_frame_time_s"] > 0


def test_bad_config_is_reported():
    with pytest.raises(ConfigError, match="num_frames"):
        scene(num_frames=0)
    with pytest.raises(ConfigError):
        merge(synthetic.default_conf, {"num_frame": 3}, where="dataset")


# ------------------------------------------------------------------------------ determinism
def test_same_seed_same_bytes_other_seed_other_images(tmp_path):
    a, _ = write(tmp_path, "a", seed=3, **TINY)
    b, _ = write(tmp_path, "b", seed=3, **TINY)
    c, _ = write(tmp_path, "c", seed=4, **TINY)
    fa, fb, fc = read_all(a), read_all(b), read_all(c)
    assert fa.keys() == fb.keys() and any(k.startswith("images/") for k in fa)
    assert all(fa[k] == fb[k] for k in fa), [k for k in fa if fa[k] != fb[k]]
    images = [k for k in fa if k.startswith("images/")]
    assert all(fa[k] != fc[k] for k in images)


def test_frames_rendered_on_worker_processes_are_the_same_bytes(tmp_path):
    from drivesfm import executor

    with executor.start({"workers": 2, "chunk_size": 2}) as ex:
        pooled, _ = write(tmp_path, "pooled", ex=ex, seed=3, **TINY)
    here, _ = write(tmp_path, "here", seed=3, **TINY)
    fp, fh = read_all(pooled), read_all(here)
    assert fp.keys() == fh.keys() and all(fp[k] == fh[k] for k in fp), [k for k in fp if fp[k] != fh[k]]


# ------------------------------------------------------------------------------ geometry
def project(sc, i, X):
    """Pixel (col, row) and camera depth of world points X (N, 3) in frame i."""
    T = sc.poses[i]
    Xc = (X - T[:3, 3]) @ T[:3, :3]
    K = sc.camera.K
    uv = (Xc @ K.T)[:, :2] / Xc[:, 2:3]
    return uv, Xc[:, 2]


def visible(sc, depth, uv, z, margin=2):
    h, w = depth.shape
    j, i = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    inside = (z > 1) & (j >= margin) & (i >= margin) & (j < w - margin) & (i < h - margin)
    j, i = np.clip(j, 0, w - 1), np.clip(i, 0, h - 1)
    unoccluded = inside & (np.abs(depth[i, j] - z) < 0.02 * z)
    return i, j, unoccluded


def test_building_faces_project_onto_building_labels():
    sc = scene(num_frames=150, width=352, height=94)
    st = sc.world.static
    facades = np.nonzero(st.material == FACADE)[0]
    # centres of the four vertical faces of every building box
    offs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], float)
    local = offs[None] * st.half[facades, None, :] * 0.999
    X = (st.center[facades, None, :] + np.einsum("pij,pkj->pki", st.rot[facades], local)).reshape(-1, 3)
    n = 0
    for i in (0, 40, 75, 110, 149):
        _, lab, depth = sc.render(i)
        uv, z = project(sc, i, X)
        r, c, ok = visible(sc, depth, uv, z)  # the face centre is the surface seen at its pixel
        assert (lab[r[ok], c[ok]] == TRAIN_ID["building"]).all()
        n += ok.sum()
    assert n >= 25


@pytest.mark.parametrize("supersample", [1, 2])
def test_ground_pixels_agree_with_pose_intrinsics_and_ground_model(supersample):
    """Back-project every pixel centre onto z = 0 with the GT pose and K: where the
    rendered depth is that ground depth, the label is the ground model's class there."""
    sc = scene(num_frames=150, width=352, height=94, supersample=supersample)
    h, w = sc.camera.height, sc.camera.width
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([jj, ii, np.ones_like(jj)], axis=-1).reshape(-1, 3) @ np.linalg.inv(sc.camera.K).T
    n = 0
    for i in (0, 40, 75, 110, 149):
        _, lab, depth = sc.render(i)
        T = sc.poses[i]
        d = rays @ T[:3, :3].T
        down = d[:, 2] < -1e-3
        tg = -T[2, 3] / d[down, 2]  # camera depth of the ground point (rays have camera z = 1)
        xy = T[:2, 3] + tg[:, None] * d[down, :2]
        expected = ground_albedo(xy[:, 0].astype(np.float32), xy[:, 1].astype(np.float32),
                                 np.full(len(xy), 1e-3, np.float32), sc.world.ground)[1]
        got_depth, got_lab = depth.reshape(-1)[down], lab.reshape(-1)[down]
        tol = 1e-4 if supersample == 1 else 0.05
        ground = np.abs(got_depth - tg) < tol * tg
        agree = (got_lab[ground] == expected[ground]).mean()
        assert agree > (0.999 if supersample == 1 else 0.95)  # ss=2: boundary pixels take the majority
        n += ground.sum()
    assert n > 15000


# ------------------------------------------------------------------------------ route
def headings(poses):
    fwd = poses[:, :3, 2]
    return np.degrees(np.unwrap(np.arctan2(fwd[:, 1], fwd[:, 0])))


@pytest.mark.parametrize("num_frames", [411, 150])
def test_route(num_frames):
    sc = scene(num_frames=num_frames)
    P = sc.poses
    c = P[:, :3, 3]
    steps = np.linalg.norm(np.diff(c[:, :2], axis=0), axis=1)
    length = steps.sum()
    assert length == pytest.approx((num_frames - 1) * 0.75, rel=0.01)
    if num_frames == 411:
        assert 300 <= length <= 320
    assert steps.mean() == pytest.approx(0.75, abs=0.01)
    assert steps.min() > 0.2 and steps.max() < 1.5
    assert np.allclose(c[:, 2], 1.6, atol=0.05)
    # camera looks forward, tilted down like KITTI-360 cam 0 (5.9 deg), image y axis down
    elevation = np.degrees(np.arcsin(P[:, 2, 2]))
    assert np.median(elevation) == pytest.approx(-5.9, abs=0.3)
    assert np.abs(elevation + 5.9).max() < 2.0
    assert (P[:, 2, 1] < -0.98).all()
    h = headings(P)
    h = h - h[0]
    # U-turn: the heading reverses, and the camera comes back along the first street,
    # within a lane or two of where it was, looking the other way
    back = np.nonzero(np.abs(h - 180) < 6)[0]
    assert len(back) > 10
    d = np.linalg.norm(c[back, None, :2] - c[None, :back[0], :2], axis=-1)
    close = d.min(axis=1) < 4.0
    assert close.sum() > 5
    # ... then a 90 degree left turn
    assert h[-1] == pytest.approx(270, abs=8)
    turn_start = back[-1]
    assert h[turn_start:].max() - h[turn_start] == pytest.approx(90, abs=8)
    # the first frames are a straight
    assert np.abs(h[:10]).max() < 3


# ------------------------------------------------------------------------------ content
def test_dynamic_fraction_of_default_config():
    sc = scene()
    frames = np.linspace(0, len(sc) - 1, 12).round().astype(int)
    fractions = [sc.dynamic_fraction(sc.render(int(i))[1]) for i in frames]
    assert 0.10 <= np.mean(fractions) <= 0.30
    assert max(fractions) < 0.6


def test_sift_keypoints_and_verified_matches():
    pycolmap = pytest.importorskip("pycolmap")
    sc = scene()
    cam = sc.camera
    pcam = pycolmap.Camera(model="PINHOLE", width=cam.width, height=cam.height,
                           params=[cam.fx, cam.fy, cam.cx, cam.cy])
    matcher = pycolmap.FeatureMatcher.create(pycolmap.FeatureMatchingOptions(), pycolmap.Device.cpu)

    def extractor(first_octave):
        o = pycolmap.FeatureExtractionOptions()
        o.sift.max_num_features = 2048
        o.sift.first_octave = first_octave
        o.num_threads = 2
        return pycolmap.FeatureExtractor.create(o, pycolmap.Device.cpu)

    ext0, ext1 = extractor(0), extractor(-1)
    for i in (20, 100):
        imgs = [sc.render(j)[0] for j in (i, i + 1)]
        # first_octave 0 (the pipeline's setting): about as many keypoints as real KITTI-360
        # frames resized to 704x188 (300-430); first_octave -1 (COLMAP's default): > 800
        # (real: 990-1570)
        assert all(len(ext0.extract_from_uint8_array(im)[0]) >= 250 for im in imgs)
        feats = [ext1.extract_from_uint8_array(im) for im in imgs]
        assert all(len(kp) >= 800 for kp, _ in feats)
        (kp1, d1), (kp2, d2) = feats
        matches = matcher.match(kp1, d1, kp2, d2)
        p1 = pycolmap.keypoints_to_matrix(kp1)[:, :2].astype(np.float64)
        p2 = pycolmap.keypoints_to_matrix(kp2)[:, :2].astype(np.float64)
        geom = pycolmap.estimate_calibrated_two_view_geometry(pcam, p1, pcam, p2, matches,
                                                              pycolmap.TwoViewGeometryOptions())
        assert len(geom.inlier_matches) >= 100


# ------------------------------------------------------------------------------ what moves
def test_motion_map_tells_moving_from_parked():
    from drivesfm.sequence import MOTION_MOVING, MOTION_PARKED, MOTION_STATIC

    sc = scene(num_frames=150, width=352, height=94)
    assert any(m.kind == "lead" and m.moves for m in sc.world.movers)
    standing = [m for m in sc.world.movers if m.kind == "person" and not m.walking]
    assert standing and not any(m.moves for m in standing)
    seen = {MOTION_PARKED: 0, MOTION_MOVING: 0}
    for i in (5, 60):
        img, lab, depth, motion = sc.render(i, motion=True)
        img2, lab2, _ = sc.render(i)
        np.testing.assert_array_equal(img, img2)  # asking for motion changes nothing else
        np.testing.assert_array_equal(lab, lab2)
        dynamic = np.isin(lab, sc.dynamic_ids)
        assert motion.dtype == np.uint8 and set(np.unique(motion)) <= {0, 1, 2}
        np.testing.assert_array_equal(motion != MOTION_STATIC, dynamic)
        for k in seen:
            seen[k] += int((motion == k).sum())
    assert seen[MOTION_PARKED] > 100 and seen[MOTION_MOVING] > 100
    # the lead car drives ahead on the route: the image centre below the horizon moves
    _, _, _, motion = sc.render(5, motion=True)
    h, w = motion.shape
    assert (motion[h // 2:, w // 3: 2 * w // 3] == MOTION_MOVING).any()


def test_materialised_sequence_has_motion(tmp_path):
    out, summary = write(tmp_path, "seq", seed=3, **TINY)
    seq = Sequence.load(out)
    assert seq.has_motion and 0 <= summary["moving_fraction_mean"] <= summary["dynamic_fraction_mean"]
    motion = cv2.imread(str(seq.motion_path(seq.names[0])), cv2.IMREAD_UNCHANGED)
    lab = cv2.imread(str(seq.label_path(seq.names[0])), cv2.IMREAD_UNCHANGED)
    assert motion.shape == lab.shape
