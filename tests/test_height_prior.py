"""Bundle adjustment with a constant camera height (drivesfm.refinement.height_prior).

The scene is test_road's: the synthetic default world's 30 m straight, a model built
from the ground truth (rendered depth, 1 cm point noise) and moved by a known
similarity; ``drifted`` is that model with a 40 % scale drift injected along the
straight (points and centres warped, rotations kept), which plain BA cannot see.
"""
from __future__ import annotations

import numpy as np
import pytest

from drivesfm import refinement
from drivesfm.config import ConfigError
from drivesfm.evaluation import evaluate_trajectory
from drivesfm.poses import camera_poses
from drivesfm.refinement import height_prior
from test_road import drifted, scene  # noqa: F401  (module-scoped fixtures)


def ate(scene, rec) -> float:
    return evaluate_trajectory(scene["names"], scene["poses"], camera_poses(rec))["ate"]["rmse"]


def copy(rec):
    import pycolmap

    return pycolmap.Reconstruction(rec)


@pytest.fixture(scope="module")
def corrected(scene, drifted):  # noqa: F811
    rec = copy(drifted)
    stats = height_prior.height_prior_adjustment(rec, scene["labels"], None)
    return rec, stats


def test_removes_an_injected_scale_drift(scene, drifted, corrected):  # noqa: F811
    rec, stats = corrected
    before, after = ate(scene, drifted), ate(scene, rec)
    assert stats["applied"] and stats["num_frames_with_plane"] >= 25
    assert before > 0.15
    assert after < 0.25 * before
    # the camera heights above the frames' road planes agree again
    assert stats["height_spread_before"] > 0.05
    assert stats["height_spread_after"] < 0.3 * stats["height_spread_before"]
    # and the model still fits its keypoints
    assert stats["reprojection_error_after_px"] < 0.5


def test_undrifted_model_changes_little(scene):  # noqa: F811
    """The ground-truth model: what moves it is the 1 cm point noise and the camera's real 0.3 deg
    pitch/roll jitter, which the normal prior (0.1 deg) partly flattens: under 3 cm on the 30 m."""
    rec = copy(scene["rec"])
    before = ate(scene, rec)
    stats = height_prior.height_prior_adjustment(rec, scene["labels"], None)
    assert stats["applied"]
    assert ate(scene, rec) < before + 0.03


def test_same_input_same_result(scene, drifted, corrected):  # noqa: F811
    rec = copy(drifted)
    stats = height_prior.height_prior_adjustment(rec, scene["labels"], None)
    assert stats["final_cost"] == corrected[1]["final_cost"]
    a = {n: p for n, p in camera_poses(rec).items()}
    b = camera_poses(corrected[0])
    assert all(np.array_equal(a[n], b[n]) for n in a)


def test_a_banded_reduced_system_gives_the_dense_result(scene, drifted, corrected):  # noqa: F811
    """The reduced camera system solved as a band matrix (what routes of 2000 parameters and more
    get) takes the dense solve's steps: the same cost and poses to rounding."""
    rec = copy(drifted)
    stats = height_prior.height_prior_adjustment(rec, scene["labels"], {"banded_min_parameters": 1})
    assert corrected[1]["band_width"] is None   # this short street: dense by default
    assert 0 < stats["band_width"] < stats["num_images"] * 8 / 4
    assert stats["iterations"] == corrected[1]["iterations"]
    assert stats["final_cost"] == pytest.approx(corrected[1]["final_cost"], rel=1e-9)
    a, b = camera_poses(rec), camera_poses(corrected[0])
    assert max(np.abs(a[n] - b[n]).max() for n in a) < 1e-8


def test_without_road_nothing_changes_and_the_reason_is_given(scene, drifted):  # noqa: F811
    rec = copy(drifted)
    no_road = {n: np.full_like(v, 255) for n, v in scene["labels"].items()}
    stats = height_prior.height_prior_adjustment(rec, no_road, None)
    assert not stats["applied"] and "frames with a road plane" in stats["reason"]
    a, b = camera_poses(rec), camera_poses(drifted)
    assert all(np.array_equal(a[n], b[n]) for n in a)


def test_switched_off_or_without_labels(scene, drifted):  # noqa: F811
    rec = copy(drifted)
    assert height_prior.height_prior_adjustment(rec, scene["labels"], {"enabled": False}) == \
        {"applied": False, "reason": "disabled"}
    stats = refinement.refine_reconstruction(rec, scene["images"], {"BA": {"apply": False}})
    assert stats["height_prior"] == {"applied": False, "reason": "no road labels given"}
    stats = refinement.refine_reconstruction(rec, scene["images"], {"BA": {"apply": False}},
                                             labels=scene["labels"].__getitem__)
    assert stats["height_prior"]["applied"] and not stats["applied"]
    assert stats["conf"]["height_prior"]["height_sigma"] == height_prior.default_conf["height_sigma"]


def test_config_errors():
    with pytest.raises(ConfigError, match="refine.height_prior"):
        height_prior.load_conf({"sigma": 1.0})
    with pytest.raises(ConfigError, match="height_sigma"):
        height_prior.load_conf({"height_sigma": 0})
    with pytest.raises(ConfigError, match="height_loss"):
        height_prior.load_conf({"height_loss": {"name": "cauchy", "params": []}})


def test_frames_with_too_few_road_points_for_a_plane_still_hold_the_height(scene, drifted):  # noqa: F811
    """The first frames see the road only in a strip at the image bottom: too few points for a
    plane of their own. With ``frames_without_plane`` their few road points still carry the
    height residual (normal starting at the route's median); without it their scale is free."""
    from drivesfm.cityscapes import TRAIN_ID

    names = scene["names"]
    sparse = dict(scene["labels"])
    for n in names[:8]:
        lab = sparse[n].copy()
        h = lab.shape[0]
        lab[: int(0.93 * h)][lab[: int(0.93 * h)] == TRAIN_ID["road"]] = TRAIN_ID["building"]
        sparse[n] = lab
    runs = {}
    for on in (False, True):
        rec = copy(drifted)
        stats = height_prior.height_prior_adjustment(rec, sparse, {"frames_without_plane": on})
        assert stats["applied"]
        res = evaluate_trajectory(names, scene["poses"], camera_poses(rec))
        # position errors of the first frames under the whole route's alignment
        err = [np.linalg.norm(res["aligned"][n][:3, 3] - scene["poses"][n][:3, 3]) for n in names[:8]]
        runs[on] = (stats, float(np.sqrt(np.mean(np.square(err)))), res["ate"]["rmse"])
    (off, first_off, all_off), (on_, first_on, all_on) = runs[False], runs[True]
    assert on_["num_frames_with_plane"] == off["num_frames_with_plane"] <= len(names) - 8 + 1
    assert on_["num_frames_with_height_residuals"] > off["num_frames_with_height_residuals"]
    assert first_on < 0.85 * first_off, (first_on, first_off)  # measured: 0.016 against 0.020 m
    assert all_on < all_off


def perturbed(rec, eps: float, seed: int = 1):
    """A copy of ``rec`` with every camera centre and point coordinate times (1 + u), u uniform in
    [-eps, eps] (rotations kept): a change of its input at the level of float rounding."""
    import pycolmap

    out = copy(rec)
    rng = np.random.default_rng(seed)
    for i in sorted(out.reg_image_ids()):
        im = out.images[i]
        R = im.cam_from_world().rotation.matrix()
        c = -R.T @ np.asarray(im.cam_from_world().translation) * (1 + eps * rng.uniform(-1, 1, 3))
        out.frame(im.frame_id).set_cam_from_world(im.camera_id, pycolmap.Rigid3d(pycolmap.Rotation3d(R), -R @ c))
    for p in sorted(out.point3D_ids()):
        out.points3D[p].xyz = np.asarray(out.points3D[p].xyz) * (1 + eps * rng.uniform(-1, 1, 3))
    return out


def test_a_rounding_level_perturbation_gives_the_same_result(scene, drifted, corrected):  # noqa: F811
    """1e-6 relative on every centre and point: the adjustment converges (by its tolerance, not the
    iteration cap) to the same model, within 1e-4 of the route's length, and the same ATE within 0.1 %."""
    ref, ref_stats = corrected
    assert ref_stats["stop"] == "function_tolerance" and ref_stats["failed_solves"] == 0
    rec = perturbed(drifted, 1e-6)
    stats = height_prior.height_prior_adjustment(rec, scene["labels"], None)
    assert stats["stop"] == "function_tolerance"
    a, b = camera_poses(rec), camera_poses(ref)
    centres = np.array([b[n][:3, 3] for n in scene["names"]])
    length = np.linalg.norm(np.diff(centres, axis=0), axis=1).sum()
    moved = max(np.linalg.norm(a[n][:3, 3] - b[n][:3, 3]) for n in scene["names"])
    assert moved < 1e-4 * length, (moved, length)
    assert ate(scene, rec) == pytest.approx(ate(scene, ref), rel=1e-3)
