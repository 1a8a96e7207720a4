"""Policy `moving` (drivesfm.segmentation.moving) on a toy street with exact geometry.

A camera drives forward past a ground plane, two facades, a parked car, a lead car
driving ahead at the camera's speed (the case the epipolar test cannot see), and a car
crossing the street. Keypoints are exact projections with unique descriptors.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from drivesfm.config import ConfigError
from drivesfm.segmentation import moving
from drivesfm.cityscapes import TRAIN_ID
from drivesfm.sequence import Camera

CAM = Camera(640, 240, 400.0, 400.0, 320.0, 110.0)
N_FRAMES, STEP = 8, 1.0  # camera moves 1 m per frame along +z (OpenCV axes: y down)
N_GROUND = 1200


def box_points(rng, n, x, y, z):
    return np.stack([rng.uniform(*x, n), rng.uniform(*y, n), rng.uniform(*z, n)], axis=1)


def scene(seed=0):
    rng = np.random.default_rng(seed)
    ground = box_points(rng, N_GROUND, (-6, 6), (1.5, 1.5), (3, 60))
    facades = np.concatenate([box_points(rng, 250, (-7, -7), (-6, 1.5), (5, 60)),
                              box_points(rng, 250, (7, 7), (-6, 1.5), (5, 60))])
    static = np.concatenate([ground, facades])
    objects = {  # name: (points in the object frame at frame 0, per-frame displacement)
        "parked": (box_points(rng, 150, (2.5, 4.3), (0.1, 1.45), (16, 20)), np.zeros(3)),
        "lead": (box_points(rng, 150, (-0.9, 0.9), (0.1, 1.45), (11, 12.5)), np.array([0, 0, STEP])),
        "crossing": (box_points(rng, 150, (-4, -2), (0.1, 1.45), (26, 30)), np.array([0.8, 0, 0])),
    }
    desc = {k: rng.integers(0, 255, (len(p), 128), dtype=np.uint8)
            for k, p in [("static", static)] + [(k, v[0]) for k, v in objects.items()]}
    return static, objects, desc


def project(X, frame):
    Xc = X - np.array([0, 0, STEP * frame])
    uv = Xc[:, :2] / Xc[:, 2:3] * CAM.fx + np.array([CAM.cx, CAM.cy])
    ok = (Xc[:, 2] > 1) & (uv[:, 0] >= 0) & (uv[:, 0] < CAM.width) & (uv[:, 1] >= 0) & (uv[:, 1] < CAM.height)
    return uv, ok


def frames(seed=0):
    static, objects, desc = scene(seed)
    names = [f"{i:06d}.png" for i in range(N_FRAMES)]
    feats, masks, labels, truth = {}, {}, {}, {}
    for i, name in enumerate(names):
        kps, ds, who = [], [], []
        mask = np.zeros((CAM.height, CAM.width), np.uint8)
        label = np.full((CAM.height, CAM.width), TRAIN_ID["building"], np.uint8)
        uv, ok = project(static[:N_GROUND], i)
        for x, y in uv[ok].astype(int):  # the ground points are road
            label[max(y - 1, 0):y + 2, max(x - 1, 0):x + 2] = TRAIN_ID["road"]

        def add(kind, uv, ok):
            kps.append(uv[ok])
            ds.append(desc[kind][ok])
            who.extend([kind] * int(ok.sum()))

        add("static", *project(static, i))
        for k, (pts, step) in objects.items():
            uv, ok = project(pts + i * step, i)
            if ok.sum() < 3:
                continue
            add(k, uv, ok)
            hull = cv2.convexHull(uv[ok].astype(np.float32)).astype(np.int32)
            cv2.fillConvexPoly(mask, hull, 1)
        mask = cv2.dilate(mask, np.ones((5, 5), np.uint8)) > 0
        feats[name] = {"keypoints": np.concatenate(kps).astype(np.float32),
                       "descriptors": np.concatenate(ds)}
        masks[name], labels[name], truth[name] = mask, label, np.array(who)
    return names, feats, (lambda n: (masks[n], labels[n])), truth


def test_parked_car_kept_lead_and_crossing_cars_dropped():
    names, feats, load, truth = frames()
    states = moving.MotionClassifier({"window": 2}, CAM, seed=0).classify(names, feats, load)
    share = {}
    for kind in ("parked", "lead", "crossing"):
        s = np.concatenate([states[n][truth[n] == kind] for n in names])
        share[kind] = {st: float((s == st).mean()) for st in (moving.KEPT, moving.MOVING, moving.UNSURE)}
    on_mask = np.concatenate([moving.on_mask(feats[n]["keypoints"], load(n)[0]) for n in names])
    all_states = np.concatenate([states[n] for n in names])
    np.testing.assert_array_equal(all_states != moving.STATIC, on_mask)  # classified = on the mask
    assert share["parked"][moving.KEPT] > 0.8, share
    assert share["lead"][moving.KEPT] < 0.1 and share["crossing"][moving.KEPT] < 0.1, share
    assert share["lead"][moving.MOVING] > 0.8 and share["crossing"][moving.MOVING] > 0.8, share
    counts = moving.counts(states[names[3]])
    assert sum(counts.values()) == len(states[names[3]])
    assert counts["kept_static"] > 0 and counts["dropped_moving"] > 0


def test_epipolar_alone_cannot_see_the_lead_car():
    """Without the ground-contact depth test the lead car passes as static."""
    names, feats, load, truth = frames()
    states = moving.MotionClassifier({"window": 2, "depth_check": False}, CAM).classify(names, feats, load)
    lead = np.concatenate([states[n][truth[n] == "lead"] for n in names])
    crossing = np.concatenate([states[n][truth[n] == "crossing"] for n in names])
    assert (lead == moving.KEPT).mean() > 0.8
    assert (crossing == moving.MOVING).mean() > 0.6  # motion across the epipolar lines is seen


def test_too_few_votes_is_unsure():
    names, feats, load, truth = frames()
    conf = {"window": 1, "min_votes": 3, "pool_radius_px": 0, "track_weight": 0.0}
    states = moving.MotionClassifier(conf, CAM).classify(names, feats, load)
    dyn = np.concatenate([states[n][truth[n] != "static"] for n in names])
    assert (dyn == moving.UNSURE).all()  # a window of 1 gives at most 2 votes of its own
    # pooling the votes of nearby keypoints on the same object decides them
    states = moving.MotionClassifier({**conf, "pool_radius_px": 40}, CAM).classify(names, feats, load)
    dyn = np.concatenate([states[n][truth[n] != "static"] for n in names])
    assert (dyn != moving.UNSURE).mean() > 0.5


def test_track_votes_decide_for_the_frames_that_cannot_tell():
    names, feats, load, truth = frames()
    conf = {"window": 1, "min_votes": 3, "pool_radius_px": 0}
    # alone, a window of 1 gives at most 2 votes: every dynamic keypoint is unsure (above);
    # along its track (the object's keypoints matched through the 8 frames) it has enough
    states = moving.MotionClassifier({**conf, "track_weight": 1.0}, CAM).classify(names, feats, load)
    share = {k: np.concatenate([states[n][truth[n] == k] for n in names]) for k in ("parked", "lead", "crossing")}
    assert (share["parked"] == moving.KEPT).mean() > 0.8
    assert (share["lead"] == moving.MOVING).mean() > 0.8 and (share["crossing"] == moving.MOVING).mean() > 0.8


def test_pool_tracks_adds_the_rest_of_the_track_by_weight():
    agree = [np.array([1, 0, 0]), np.array([0, 2])]
    total = [np.array([1, 1, 0]), np.array([3, 2])]
    links = [(0, 1, np.array([[0, 1], [2, 1]]))]  # frame 0's keypoints 0 and 2 are frame 1's keypoint 1
    a, t = moving.pool_tracks(agree, total, links, 1.0)
    np.testing.assert_array_equal(a[0], [3, 0, 3])  # track {0:0, 0:2, 1:1}: 1 + 0 + 2 agreeing
    np.testing.assert_array_equal(t[0], [3, 1, 3])
    np.testing.assert_array_equal(a[1], [0, 3])
    a, t = moving.pool_tracks(agree, total, links, 0.5)
    np.testing.assert_array_equal(a[0], [2, 0, 1.5])  # own + half of the others'
    a, t = moving.pool_tracks(agree, total, [], 0.5)  # no tracks: own votes
    np.testing.assert_array_equal(a[1], [0, 2])
    with pytest.raises(ConfigError, match="track_weight"):
        moving.load_conf({"track_weight": 1.5})


def test_geometry_helpers():
    rng = np.random.default_rng(3)
    X = rng.uniform([-5, -2, 4], [5, 2, 40], (50, 3))
    R = cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))[0]
    t = np.array([0.1, 0.0, 1.0]) / np.linalg.norm([0.1, 0.0, 1.0])
    x1 = X / X[:, 2:3]
    X2 = X @ R.T + t
    x2 = X2 / X2[:, 2:3]
    rho, lever = moving.inverse_depth(R, t, x1, x2)
    np.testing.assert_allclose(rho, 1 / X[:, 2], rtol=1e-9)
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R
    assert moving.sampson_px(E, x1, x2, 500.0).max() < 1e-9
    x2_off = x2 + np.array([0.0, 0.01, 0.0])  # 5 px off the epipolar line (mostly)
    assert np.median(moving.sampson_px(E, x1, x2_off, 500.0)) > 1.0
    far = moving.inverse_depth(R, t, x1, (x1 @ R.T) / (x1 @ R.T)[:, 2:3])[0]  # no parallax
    np.testing.assert_allclose(far, 0, atol=1e-12)
    # inverse depth of a plane is linear in normalised coordinates; outliers are trimmed
    ground = rng.uniform([-5, 1.5, 4], [5, 1.5, 40], (80, 3))
    xg = ground / ground[:, 2:3]
    rho_g = 1 / ground[:, 2]
    rho_g[:8] *= 3.0  # 10 % outliers (e.g. a mislabelled pole)
    w = moving.fit_inverse_depth_plane(xg, rho_g)
    np.testing.assert_allclose(xg[8:] @ w, 1 / ground[8:, 2], rtol=1e-6)
    mask = np.zeros((5, 3), bool)
    mask[1:3, 1] = True
    free = moving.first_free_row_below(mask)
    assert free[1, 1] == 3 and free[0, 1] == 0 and free[2, 1] == 3 and free[4, 0] == 4


def test_bad_config_is_named():
    for conf, key in [({"window": 0}, "window"), ({"depth_ratio_range": [1.0, 2.0]}, "depth_ratio_range"),
                      ({"contact_band_px": [3]}, "contact_band_px"), ({"min_votes": 0}, "min_votes"),
                      ({"min_agreement": 1.5}, "min_agreement"), ({"windw": 2}, "windw")]:
        with pytest.raises(ConfigError, match=key):
            moving.load_conf(conf)


def test_the_stage_classifies_nothing_when_no_variant_uses_the_policy(tmp_path, monkeypatch):
    """Issue 24: moving_keypoints ran (and failed on bad input) with the moving variant dropped."""
    import json

    from stages import moving_keypoints
    from drivesfm.config import compose_yaml
    from drivesfm.params import validate_params
    from omegaconf import OmegaConf

    repo = Path(__file__).resolve().parents[1]
    params = validate_params(OmegaConf.create(compose_yaml(["~variants.moving"], config_dir=repo / "conf")))
    monkeypatch.chdir(tmp_path)  # no data/sequence here: reading anything would fail
    assert moving_keypoints.main(params, []) is None
    summary = json.loads((tmp_path / "features" / "moving" / "summary.json").read_text())
    assert summary == {"policy": "moving", "classified": False, "reason": "no variant has keypoints: moving"}
