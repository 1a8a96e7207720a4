"""Road plane, metric scale and road surface (drivesfm.road).

The scene is the synthetic default world (same seed and route) rendered at half
resolution for the frames of its 30 m straight back along street A. The model is
built from the ground truth: 3D points from the rendered depth, observed in the
next frames where they are visible, then the whole model (points and cameras) is
moved by a known similarity, so the true scale back to metres is known. The lane
line between the driving lane and the parking lane on that straight (world
y = +3 m, a solid 12 cm line) must come out straight in the orthophoto.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivesfm import artifacts, road
from drivesfm.config import ConfigError, merge
from drivesfm.datasets import synthetic

FRAMES = range(86, 116)          # camera on y = +1.5, x from about 10 down to -20, heading west
SIM3 = (0.37, Rotation.from_euler("xyz", [20, -35, 70], degrees=True).as_matrix(), np.array([4.0, -7.0, 2.5]))
LINE_Y, LINE_X = 3.0, (-18.0, 6.0)  # the solid line, away from zebra crossings and junctions


def to_model(X, s, R, t):
    return s * X @ R.T + t


def to_world(Y, s, R, t):
    return (Y - t) @ R / s


@pytest.fixture(scope="module")
def scene():
    """Rendered frames (images, labels, depth) of the straight, and the GT-built model."""
    import pycolmap

    conf = merge(synthetic.default_conf, {"width": 352, "height": 94, "supersample": 1})
    sc = synthetic.Scene(conf)
    names = [f"{i:06d}.png" for i in FRAMES]
    images, labels, depth = {}, {}, {}
    for i, n in zip(FRAMES, names):
        images[n], labels[n], depth[n] = sc.render(i)
    cam = sc.colmap_camera  # as the generator writes it to camera.json
    K = cam.K
    poses = {n: sc.poses[i] for i, n in zip(FRAMES, names)}
    rng = np.random.default_rng(0)
    s, R, t = SIM3
    rec = pycolmap.Reconstruction()
    pcam = pycolmap.Camera.create_from_model_name(1, "PINHOLE", cam.fx, cam.width, cam.height)
    pcam.params = [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]
    rec.add_camera_with_trivial_rig(pcam)
    # 3D points: a pixel grid of each frame, back-projected with the rendered depth
    obs = {n: [] for n in names}  # per image: (x, y, point index)
    points = []
    for a, n in enumerate(names):
        vv, uu = np.mgrid[2:cam.height:6, 2:cam.width:6]
        z = depth[n][vv, uu]
        ok = np.isfinite(z) & (z < 40)
        uv = np.stack([uu[ok] + 0.5, vv[ok] + 0.5], 1)
        Xc = np.linalg.solve(K, np.c_[uv, np.ones(len(uv))].T).T * z[ok][:, None]
        Xw = Xc @ poses[n][:3, :3].T + poses[n][:3, 3]
        for b in range(a, min(a + 3, len(names))):  # seen by this frame and the next two where visible
            m = names[b]
            Xb = (Xw - poses[m][:3, 3]) @ poses[m][:3, :3]
            px = Xb @ K.T
            xy = px[:, :2] / px[:, 2:]
            col, row = np.floor(xy[:, 0]).astype(int), np.floor(xy[:, 1]).astype(int)
            vis = (Xb[:, 2] > 0.5) & (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
            vis[vis] &= np.abs(depth[m][row[vis], col[vis]] - Xb[vis, 2]) < 0.02 * Xb[vis, 2]
            k = len(points) + np.nonzero(vis)[0]
            obs[m] += list(zip(xy[vis, 0], xy[vis, 1], k))
        points += list(Xw + rng.normal(0, 0.01, Xw.shape))  # 1 cm triangulation noise
    points = np.array(points)
    tracks = [pycolmap.Track() for _ in points]
    for image_id, n in enumerate(names, 1):
        im = pycolmap.Image(name=n, camera_id=1, image_id=image_id)
        im.points2D = pycolmap.Point2DList([pycolmap.Point2D(np.array([x, y], np.float64)) for x, y, _ in obs[n]])
        for j, (_, _, k) in enumerate(obs[n]):
            tracks[k].add_element(image_id, j)
        R_cw = poses[n][:3, :3].T @ R.T  # world' -> camera, for world' = s R world + t
        t_cw = -R_cw @ (s * R @ poses[n][:3, 3] + t)
        rec.add_image_with_trivial_frame(im, pycolmap.Rigid3d(pycolmap.Rotation3d(R_cw), t_cw))
    model_xyz = to_model(points, s, R, t)
    for k, tr in enumerate(tracks):
        if tr.length() >= 2:
            rec.add_point3D(model_xyz[k], tr)
    return {"rec": rec, "names": names, "images": images, "labels": labels, "poses": poses,
            "height": float(conf.camera_height)}


@pytest.fixture(scope="module")
def result(scene):
    return road.analyse(scene["rec"], scene["labels"], scene["names"], scene["height"],
                        image=scene["images"].__getitem__)


def test_scale_from_the_known_camera_height(result):
    assert result.reason is None and result.stats["scale_method"] == "trajectory"
    assert result.scale * SIM3[0] == pytest.approx(1.0, abs=0.01)  # the scale back to metres
    assert result.stats["scale_median"] * SIM3[0] == pytest.approx(1.0, abs=0.01)
    assert result.stats["scale_spread_pct"] < 2.0
    assert all(f["height"] is not None for f in result.frames)
    for f in result.frames:  # every frame's own height, in metres
        assert f["height_m"] == pytest.approx(1.6, abs=0.05)


def marking_cells(surface, to_world_xy, line_y=LINE_Y, line_x=LINE_X, step=1.0):
    """World (x, y) of the bright orthophoto cells within 40 cm of a line along x.

    Bright: above the midpoint of the asphalt (median) and the marking (99th
    percentile) of each ``step`` metres along the line (shadows change both).
    """
    xy = to_world_xy(surface.points())
    near = (np.abs(xy[:, 1] - line_y) < 0.4) & (xy[:, 0] > line_x[0]) & (xy[:, 0] < line_x[1])
    xy, val = xy[near], surface.intensity[near].astype(float)
    part = np.floor((xy[:, 0] - line_x[0]) / step).astype(int)
    bright = np.zeros(len(xy), bool)
    for k in np.unique(part):
        v = val[part == k]
        bright[part == k] = v > 0.5 * (np.median(v) + np.percentile(v, 99))
    return xy[bright]


def straightness(xy, line_x=LINE_X, band=0.1):
    """A line fitted to marking cells: its angle to x (deg), the fraction of cells within ``band``
    of it and their RMS distance (m), its y (m), and the covered fraction and longest gap (m) along it."""
    centre = xy.mean(0)
    for _ in range(2):  # fit, drop the few bright specks off the line, refit
        _, _, vt = np.linalg.svd(xy - centre, full_matrices=False)
        dist = np.abs((xy - centre) @ vt[1])
        on = dist < band
        centre = xy[on].mean(0)
    _, _, vt = np.linalg.svd(xy[on] - centre, full_matrices=False)
    dist = np.abs((xy - centre) @ vt[1])
    on = dist < band
    bins = np.unique(np.floor((xy[on, 0] - line_x[0]) / 0.5))
    edges = np.concatenate([[-1], bins, [(line_x[1] - line_x[0]) / 0.5]])
    return {"angle_deg": float(np.degrees(np.arccos(abs(vt[0, 0])))), "within": float(on.mean()),
            "rms": float(np.sqrt(np.mean(dist[on] ** 2))), "y": float(centre[1]),
            "covered": len(bins) / ((line_x[1] - line_x[0]) / 0.5), "max_gap": float((np.diff(edges).max() - 1) * 0.5)}


def test_lane_marking_comes_out_straight(result):
    """A straight 12 cm line: its cells fit a line within a few centimetres, without gaps."""
    xy = marking_cells(result.surface, lambda p: to_world(p / result.scale, *SIM3)[:, :2])
    line = straightness(xy)
    assert line["angle_deg"] < 0.5           # along the street
    assert line["within"] > 0.97             # nearly all bright cells within 10 cm of the line
    assert line["rms"] < 0.04                # a 12 cm wide line: 3.5 cm RMS if uniform
    assert abs(line["y"] - LINE_Y) < 0.05    # where it is painted
    assert line["covered"] > 0.9 and line["max_gap"] <= 1.0  # unbroken


def test_surface_is_in_metres_and_written_as_ply(result, tmp_path):
    from plyfile import PlyData

    surface = result.surface
    assert surface.resolution == 0.05
    img = surface.image()
    assert img.shape == surface.shape and (img > 0).sum() == len(surface.rows)
    artifacts.write_surface(tmp_path / "surface.ply", surface.points(), surface.intensity)
    vertex = PlyData.read(str(tmp_path / "surface.ply"))["vertex"]
    assert len(vertex) == len(surface.rows)
    xyz = np.stack([vertex["x"], vertex["y"], vertex["z"]], 1)
    assert np.allclose(xyz, surface.points(), atol=1e-3)
    assert np.array_equal(vertex["red"], surface.intensity) and np.array_equal(vertex["green"], vertex["blue"])
    back, intensity = artifacts.read_surface(tmp_path / "surface.ply")
    assert np.array_equal(back, xyz.astype(np.float64)) and np.array_equal(intensity, surface.intensity)
    # the dense points lie on the road: z = 0 in the world, within a few centimetres
    world = to_world(xyz / result.scale, *SIM3)
    assert np.percentile(np.abs(world[:, 2]), 95) < 0.05


def focal_stretched(rec, k: float):
    """The model a mapper finds with its focal length refined to f / k on a straight forward route:
    every offset from the camera path's line stretched by k (heights included), lengths along it
    kept, the camera's focal length divided by k. Each image's observations stay where they were."""
    import pycolmap

    out = pycolmap.Reconstruction(rec)
    centres = np.array([out.images[i].projection_center() for i in sorted(out.images)])
    c0, d = centres[0], centres[-1] - centres[0]
    d /= np.linalg.norm(d)

    def stretch(X):
        v = np.atleast_2d(X) - c0
        along = v @ d
        return c0 + along[:, None] * d + k * (v - along[:, None] * d)

    for p in out.points3D.values():
        p.xyz = stretch(p.xyz)[0]
    for img in out.images.values():
        R = img.cam_from_world().rotation.matrix()
        C = stretch(img.projection_center())[0]
        img.frame.rig_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(R), -R @ C)
    for cam in out.cameras.values():
        fx, fy, cx, cy = cam.params
        cam.params = [fx / k, fy / k, cx, cy]
    return out


def test_heights_are_taken_back_to_the_sequence_focal_length(scene, result):
    """A model whose focal length came out 10 % short has heights 10 % too tall against its lengths:
    at the sequence's focal length (``focal: sequence``, given the camera) the scale is the true one,
    at the model's own (``focal: model``) it is 10 % off."""
    from drivesfm.sequence import Camera

    k = 1.1
    rec = focal_stretched(scene["rec"], k)
    fx, fy, cx, cy = scene["rec"].cameras[1].params
    known = Camera(scene["rec"].cameras[1].width, scene["rec"].cameras[1].height, fx, fy, cx, cy)
    off = {"surface": {"enabled": False}, "drift": {"enabled": False}}
    taken_back = road.analyse(rec, scene["labels"], scene["names"], scene["height"], off, reference_camera=known)
    own = road.analyse(rec, scene["labels"], scene["names"], scene["height"], {**off, "focal": "model"},
                       reference_camera=known)
    assert taken_back.summary()["focal_ratio"] == pytest.approx({"min": 1 / k, "max": 1 / k})
    assert own.summary()["focal_ratio"] == {"min": 1.0, "max": 1.0}
    assert taken_back.scale / result.scale == pytest.approx(1.0, abs=0.005)
    assert own.scale / result.scale == pytest.approx(1 / k, abs=0.005)
    for f in taken_back.frames:  # metric heights at the known focal length
        assert f["height_m"] == pytest.approx(1.6, abs=0.05)


def test_same_seed_same_result(scene, result):
    again = road.analyse(scene["rec"], scene["labels"], scene["names"], scene["height"], {"surface": {"enabled": False}})
    assert again.scale == result.scale
    assert [f["height"] for f in again.frames] == [f["height"] for f in result.frames]
    assert again.surface is None and "switched off" in again.surface_reason


def test_frame_without_road_pixels_has_no_height_and_says_why(scene):
    labels = dict(scene["labels"])
    blind = scene["names"][10]
    labels[blind] = np.full_like(labels[blind], 2)  # all building
    res = road.analyse(scene["rec"], labels, scene["names"], scene["height"], {"surface": {"enabled": False}})
    frame = next(f for f in res.frames if f["name"] == blind)
    assert frame["height"] is None and frame["reason"] == "no road pixels in the frame"
    assert res.summary()["frames_without_height"] == {"no road pixels": 1}
    assert res.scale is not None  # the others still give a scale


def test_no_road_means_no_scale_and_a_reason(scene):
    labels = {n: np.full_like(lab, 2) for n, lab in scene["labels"].items()}
    res = road.analyse(scene["rec"], labels, scene["names"], scene["height"], image=scene["images"].__getitem__)
    assert res.scale is None and res.num_road_points == 0
    assert "0 road points in the model" in res.reason
    assert res.surface is None and res.surface_reason == "no scale"
    summary = res.summary()
    assert summary["scale"] is None and summary["reason"] == res.reason
    assert summary["num_frames_with_height"] == 0
    assert summary["frames_without_height"] == {"no road pixels": len(scene["names"])}


def test_too_few_road_points_or_frames_give_no_scale(scene):
    res = road.analyse(scene["rec"], scene["labels"], scene["names"], scene["height"],
                       {"min_road_points": 10 ** 7, "surface": {"enabled": False}})
    assert res.scale is None and "min 10000000" in res.reason
    res = road.analyse(scene["rec"], scene["labels"], scene["names"], scene["height"],
                       {"min_frames": 1000, "surface": {"enabled": False}})
    assert res.scale is None and "frames with a road plane (min 1000)" in res.reason


def test_unregistered_frames_are_listed_without_height(scene):
    names = ["000000.png", *scene["names"]]
    res = road.analyse(scene["rec"], scene["labels"], names, scene["height"], {"surface": {"enabled": False}})
    assert res.frames[0] == {**res.frames[0], "registered": False, "height": None, "reason": "not registered"}


def test_plane_fit_ignores_curbs_and_cars():
    """60 % road points 1.6 below the camera, tilted 3 deg; 40 % on curbs, car bodies and noise."""
    rng = np.random.default_rng(1)
    up = Rotation.from_euler("x", 3, degrees=True).apply([0, 0, 1.0])
    xy = rng.uniform([-5, -4], [15, 4], (600, 2))
    road_z = -(up[0] * xy[:, 0] + up[1] * xy[:, 1]) / up[2]
    pts = np.c_[xy, road_z + rng.normal(0, 0.01, len(xy))]
    pts[:120, 2] += 0.15                       # curb tops
    pts[120:240, 2] += rng.uniform(0.2, 1.2, 120)  # car bodies labelled road
    conf = merge(road.default_conf, {})
    centre = 1.6 * up  # the camera 1.6 above the tilted plane, along its normal
    plane = road.fit_local_plane(pts, centre, np.array([0, 0, 1.0]), conf, np.random.default_rng(0))
    assert "reason" not in plane
    assert plane["height"] == pytest.approx(1.6, rel=0.005)
    assert plane["tilt_deg"] == pytest.approx(3.0, abs=0.3)
    assert plane["num_inliers"] == pytest.approx(360, abs=15)


def test_trajectory_scale_follows_scale_drift():
    """A model whose scale drifts where the car is slow: the first 100 frames cover 10 m at 6 metres
    per model unit, the next 100 cover 90 m (then 40 m north) at about 5. Re-scaling each step by
    its frames' road scale gives back the metric path, so the trajectory scale is the Sim(3)
    scale; the median over frames is pulled towards the slow part."""
    from evo.core.geometry import umeyama_alignment

    x = np.r_[np.linspace(0, 10, 100), np.linspace(10.9, 100, 100)]
    metric = np.c_[np.minimum(x, 60), np.maximum(x - 60, 0), np.zeros_like(x)]  # 60 m east, 40 m north
    per_frame = np.r_[np.full(100, 6.0), np.linspace(5.2, 4.9, 100)]  # metres per model unit
    steps = np.diff(metric, axis=0) / (0.5 * (per_frame[1:] + per_frame[:-1]))[:, None]
    model = np.vstack([np.zeros((1, 3)), np.cumsum(steps, axis=0)]) + [3.0, -1.0, 2.0]
    _, _, sim3 = umeyama_alignment(model.T, metric.T, True)
    assert road.trajectory_scale(model, per_frame, 1) == pytest.approx(sim3, rel=1e-9)
    gaps = per_frame.copy()
    gaps[150:160] = np.nan  # frames without a height: interpolated
    assert road.trajectory_scale(model, gaps, 5) == pytest.approx(sim3, rel=1e-3)
    assert abs(np.median(per_frame) / sim3 - 1) > 0.05
    assert road.trajectory_scale(np.zeros((5, 3)), np.ones(5), 1) is None  # no extent: no scale


def test_config_errors(scene):
    rec, labels, names = scene["rec"], scene["labels"], scene["names"]
    with pytest.raises(ConfigError, match="windw"):
        road.analyse(rec, labels, names, 1.6, {"windw": 3})
    with pytest.raises(ConfigError, match="road.classes.*rood"):
        road.analyse(rec, labels, names, 1.6, {"classes": ["rood"]})
    with pytest.raises(ConfigError, match="camera_height"):
        road.analyse(rec, labels, names, 0.0)
    with pytest.raises(ConfigError, match="road.scale_method"):
        road.analyse(rec, labels, names, 1.6, {"scale_method": "mean"})


def test_per_frame_table_and_failed_mapping(result, scene):
    rows = result.frames_table()
    assert [r["name"] for r in rows] == scene["names"]
    assert all(set(r) == set(artifacts.ROAD_COLUMNS) for r in rows)
    assert all(r["u_m"] is not None and r["height_m"] is not None for r in rows)  # cameras in the top view
    failed = road.RoadResult.without_model(scene["names"], 1.6)
    assert failed.scale is None and failed.reason == "no reconstruction" and failed.surface is None
    assert failed.summary()["num_registered"] == 0
    assert all(r["reason"] == "not registered" for r in failed.frames_table())
    with pytest.raises(ConfigError, match="dataset.camera_height.*-1"):
        road.RoadResult.without_model(scene["names"], -1.0)
    assert road.RoadResult.without_model(scene["names"], None).summary()["camera_height_m"] is None


def test_without_a_camera_height_planes_and_spread_but_no_scale(result, scene):
    """An own drive whose camera height is not known: the same planes and relative heights, no metric
    scale, no surface and no drift correction, each saying why."""
    unknown = road.analyse(scene["rec"], scene["labels"], scene["names"], None,
                           image=lambda n: scene["images"][n])
    assert unknown.scale is None and unknown.reason == road.NO_CAMERA_HEIGHT
    assert unknown.surface is None and unknown.surface_reason == "no scale"
    assert unknown.drift_summary == {"applied": False, "reason": "no scale"}
    known, free = result.summary(), unknown.summary()
    assert free["num_frames_with_height"] == known["num_frames_with_height"] > 0
    assert free["scale_spread_pct"] == pytest.approx(known["scale_spread_pct"])
    assert all(r["height_m"] is None for r in unknown.frames_table())


def test_model_image_outside_the_sequence_is_named(scene):
    from drivesfm.io import InputError

    with pytest.raises(InputError, match="not frames of the sequence, first 000086.png"):
        road.analyse(scene["rec"], scene["labels"], scene["names"][1:], 1.6)


# ------------------------------------------------------------------------- scale drift

DRIFT = 0.4  # the model's scale grows by 40 % from the first frame of the straight to the last


def drift_warp(X):
    """World -> drifted world: at x the local scale is f(x) = 1 + DRIFT (10 - x) / 30, the road (z = 0)
    stays a plane and the camera's height above it becomes 1.6 f(x)."""
    x, y, z = X[..., 0], X[..., 1], X[..., 2]
    f = 1 + DRIFT * (10 - x) / 30
    g = (x - 10) - DRIFT / 60 * (10 - x) ** 2  # the integral of f from 10 to x
    return np.stack([g, f * y, f * z], axis=-1)


@pytest.fixture(scope="module")
def drifted(scene):
    """The scene's model with the drift injected (points and camera centres; rotations kept)."""
    import pycolmap

    rec = pycolmap.Reconstruction(scene["rec"])
    for pid in rec.point3D_ids():
        rec.points3D[pid].xyz = to_model(drift_warp(to_world(rec.points3D[pid].xyz[None], *SIM3)), *SIM3)[0]
    for img in rec.images.values():
        centre = to_model(drift_warp(to_world(img.projection_center()[None], *SIM3)), *SIM3)[0]
        R_cw = img.cam_from_world().rotation.matrix()
        rec.frames[img.frame_id].rig_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(R_cw), -R_cw @ centre)
    return rec


def test_drift_correction_removes_an_injected_scale_drift(scene, drifted):
    """A 40 % scale drift along the straight: the SfM path at one scale is off by decimetres after
    Sim(3); re-scaled frame by frame with the camera height it is the metric path again, at the right
    scale without ground truth. 30 frames only: the smoothing is shortened (smoothness 10)."""
    from drivesfm.evaluation import drift_corrected_ate, evaluate_trajectory
    from drivesfm.poses import camera_poses

    names, gt = scene["names"], scene["poses"]
    res = road.analyse(drifted, scene["labels"], names, scene["height"],
                       {"surface": {"enabled": False}, "drift": {"smoothness": 10.0}})
    before = evaluate_trajectory(names, gt, camera_poses(drifted), road_scale=res.scale)["ate_by_alignment"]
    after = drift_corrected_ate(names, gt, res.drift_poses())
    summary = res.summary()["drift"]
    assert summary["applied"] and summary["num_frames_with_local_height"] == len(names)
    assert summary["level"] == pytest.approx(1.0, abs=0.01)  # the road is flat: both heights agree
    assert before["sim3"]["rmse"] > 0.15 and before["se3_road_scale"]["rmse"] > 0.3
    assert after["sim3"] < 0.1 * before["sim3"]["rmse"]
    assert after["se3"] < 0.08 and abs(after["scale_error_pct"]) < 0.5
    # the per-frame scale follows the injected one: metres per model unit 1 / (SIM3 scale * f(x))
    x = np.array([gt[n][0, 3] for n in names])
    truth = 1 / (SIM3[0] * (1 + DRIFT * (10 - x) / 30))
    local = np.array([f["local_scale"] for f in res.frames])
    np.testing.assert_allclose(local, truth, rtol=0.04)  # the smoothing flattens the ends a little
    assert np.median(np.abs(local / truth - 1)) < 0.01
    assert np.ptp(local / truth) < 0.25 * np.ptp(truth / truth[0])  # most of the drift is followed
    # the corrected camera heights are the known one, every frame
    rows = res.frames_table()
    assert all(r["local_height"] * r["local_scale"] == pytest.approx(1.6, rel=0.03) for r in rows)


def test_drift_correction_without_drift_changes_little(result):
    """The undrifted model: the per-frame scales stay within 1 % of the global one."""
    d = result.summary()["drift"]
    assert d["applied"] and d["scale_min_rel"] > 0.99 and d["scale_max_rel"] < 1.01


def test_too_few_road_points_keep_the_global_scale_and_count_the_frames(scene, drifted):
    from drivesfm.poses import camera_poses

    names = scene["names"]
    res = road.analyse(drifted, scene["labels"], names, scene["height"],
                       {"surface": {"enabled": False}, "drift": {"min_points": 10 ** 6}})
    d = res.summary()["drift"]
    assert not d["applied"] and "0 frames with a local road height (min 5)" in d["reason"]
    assert d["num_frames_without_local_height"] == len(names) and d["num_frames_with_local_height"] == 0
    model = camera_poses(drifted)
    corrected = res.drift_poses()  # the model's path at the global road scale, rotations unchanged
    for n in names:
        np.testing.assert_allclose(corrected[n][:3, 3], model[n][:3, 3] * res.scale, atol=1e-9)
        np.testing.assert_allclose(corrected[n][:3, :3], model[n][:3, :3], atol=1e-12)
    assert all(r["local_scale"] == res.scale and r["local_height"] is None for r in res.frames_table())


def test_frames_without_a_local_height_take_their_neighbours_scale(scene, drifted):
    """Frames blind to the road (all labelled building) in the middle: counted, and their scale lies
    between the scales on either side, not at the global one."""
    labels = dict(scene["labels"])
    blind = scene["names"][12:18]
    for n in blind:
        labels[n] = np.full_like(labels[n], 2)
    res = road.analyse(drifted, labels, scene["names"], scene["height"],
                       {"surface": {"enabled": False}, "drift": {"window": 0, "smoothness": 10.0}})
    d = res.summary()["drift"]
    rows = {r["name"]: r for r in res.frames_table()}
    # a blind frame still observes the road points of the frames before it (their other observations
    # are on road), so the first ones keep a height; the later ones see too few
    without = [n for n in scene["names"] if rows[n]["local_height"] is None]
    assert d["applied"] and d["num_frames_without_local_height"] == len(without) >= 3
    assert set(without) <= set(blind) and all(rows[n]["local_points"] < 30 for n in without)
    k0, k1 = scene["names"].index(without[0]) - 1, scene["names"].index(without[-1]) + 1
    before, after = rows[scene["names"][k0]]["local_scale"], rows[scene["names"][k1]]["local_scale"]
    inside = [rows[n]["local_scale"] for n in without]
    assert all(min(before, after) - 1e-12 <= s <= max(before, after) + 1e-12 for s in inside)
    assert np.ptp(inside) > 0.1 * abs(after - before)  # interpolated, not one flat value


def test_drift_switched_off_or_without_a_scale(scene):
    res = road.analyse(scene["rec"], scene["labels"], scene["names"], scene["height"],
                       {"surface": {"enabled": False}, "drift": {"enabled": False}})
    assert res.drift_poses() == {} and res.summary()["drift"] == {
        "applied": False, "reason": "switched off (road.drift.enabled)"}
    assert all(r["local_scale"] is None for r in res.frames_table())
    res = road.analyse(scene["rec"], scene["labels"], scene["names"], scene["height"],
                       {"min_road_points": 10 ** 7, "surface": {"enabled": False}})
    assert res.drift_poses() == {} and res.summary()["drift"]["reason"] == "no scale"
    assert road.RoadResult.without_model(scene["names"], 1.6).summary()["drift"]["applied"] is False


def test_drift_config_errors(scene):
    rec, labels, names = scene["rec"], scene["labels"], scene["names"]
    with pytest.raises(ConfigError, match=r"road.drift: unknown key 'windw'"):
        road.analyse(rec, labels, names, 1.6, {"drift": {"windw": 3}})
    with pytest.raises(ConfigError, match="road.drift.huber"):
        road.analyse(rec, labels, names, 1.6, {"drift": {"huber": 0}})
    with pytest.raises(ConfigError, match="road.drift.min_points"):
        road.analyse(rec, labels, names, 1.6, {"drift": {"min_points": 2}})


def test_nearest_per_cell_keeps_the_nearest_sample_of_each_cell_first_on_ties():
    from drivesfm.road.surface import _nearest_per_cell

    rng = np.random.default_rng(3)
    cell = rng.integers(0, 50, 2000)
    rng_m = rng.integers(0, 20, 2000).astype(np.float32) / 4  # many exact ties
    value = np.arange(2000)
    got = _nearest_per_cell(cell, rng_m, value)
    order = np.lexsort((rng_m, cell))  # the reference rule
    first = np.r_[True, cell[order][1:] != cell[order][:-1]]
    for a, b in zip(got, (cell[order][first], rng_m[order][first], value[order][first])):
        np.testing.assert_array_equal(a, b)
    neg = _nearest_per_cell(cell - 10, rng_m, value)  # negative cells: the general path
    np.testing.assert_array_equal(neg[2], got[2])
