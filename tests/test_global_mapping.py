"""The global strategy (``mapper.strategy: global``, COLMAP's global mapper on our database).

On the street of tests/street_scene.py: every frame in one model, accurate, the focal
length (one, shared by x and y) refined from the known one (or held, or put back); the relative poses written for it agree with the ground truth; two
runs give the same poses; a route the global mapper cannot map is a reported result
(no model, its reason), not a crash; a route longer than ``mapper.chunks.length`` is
mapped at once (chunks are the sequential strategy's) and the summary says so. End to end: the tiny synthetic sequence through the
stages with ``mapper=global`` (map, refine_bundle, road, evaluate) to finite metrics.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from drivesfm import evaluation, mapping, refinement
from drivesfm.config import compose_yaml, to_dict
from drivesfm.io import write_png
from drivesfm.poses import camera_poses
from street_scene import CAMERA, observations, street, window_matches

REPO = Path(__file__).resolve().parents[1]
NUM_FRAMES, K = 20, 4
GLOBAL = {"strategy": "global"}


def compose(*overrides):
    return yaml.safe_load(compose_yaml(list(overrides), config_dir=REPO / "conf"))


@pytest.fixture(scope="module")
def short_street(tmp_path_factory):
    points, poses = street(NUM_FRAMES, points_per_m=12.0)
    names = sorted(poses)
    feats, point_of = observations(points, poses)
    matches = window_matches(names, point_of, K)
    image_dir = tmp_path_factory.mktemp("street")
    for name in names:
        write_png(image_dir / name, np.zeros((CAMERA.height, CAMERA.width), np.uint8))
    return image_dir, names, poses, feats, matches


@pytest.fixture(scope="module")
def mapped(short_street):
    image_dir, names, poses, feats, matches = short_street
    return mapping.reconstruct(image_dir, names, CAMERA, feats, matches, GLOBAL)


def test_global_preset_is_the_default_config_with_the_global_strategy():
    default, preset = compose()["mapper"], compose("mapper=global")["mapper"]
    # ... and the global model's refinement: the camera height held loosely, whatever refine preset
    for refine in ([], ["refine=low_memory"]):
        base = to_dict(refinement.load_conf(compose(*refine)["refine"]))
        glob = to_dict(refinement.load_conf(compose("mapper=global", *refine)["refine"]))
        assert base["height_prior"]["height_sigma"] == 0.05 and glob["height_prior"]["height_sigma"] == 0.2
        glob["height_prior"]["height_sigma"] = 0.05
        assert glob == base, refine
    assert compose("mapper=global", "refine.height_prior.height_sigma=0.1")["refine"]["height_prior"][
        "height_sigma"] == 0.1
    assert set(preset) == set(mapping.default_conf)
    assert preset["strategy"] == "global" and default["strategy"] == "sequential"
    assert {**preset, "strategy": "sequential"} == default
    assert preset["global_mapper"] == mapping.global_.default_conf
    assert mapping.load_conf(preset).strategy == "global"


def test_global_mapper_registers_the_street_in_one_model(short_street, mapped):
    image_dir, names, poses, feats, matches = short_street
    rec, stats = mapped
    assert stats["strategy"] == "global"
    assert stats["num_models"] == 1 and stats["num_registered"] == NUM_FRAMES, stats
    assert stats["unregistered_frames"] == []
    pairs = sum(len(m["matches"]) > 0 for m in matches.values())
    assert stats["global"]["pairs"]["posed"] == pairs and stats["global"]["pairs"]["unposed"] == 0
    result = evaluation.evaluate_trajectory(names, poses, camera_poses(rec))
    assert result["num_evaluated"] == NUM_FRAMES
    assert result["ate"]["rmse"] < 0.05, result["ate"]  # metres, on a 20 m route
    # one focal length (fx = fy here), refined from the known one; the principal point held
    cam = next(iter(rec.cameras.values()))
    assert cam.model.name == "SIMPLE_PINHOLE"
    np.testing.assert_allclose(cam.params[1:], [CAMERA.cx, CAMERA.cy])
    np.testing.assert_allclose(cam.params[0], CAMERA.fx, rtol=0.02)
    assert stats["global"]["cameras"] == [[round(float(v), 3) for v in cam.params]]


@pytest.mark.parametrize("keys", [{"refine_focal_length": False, "shared_focal": False},
                                  {"restore_camera": True, "shared_focal": False}])
def test_the_known_camera_held_or_put_back(short_street, keys):
    image_dir, names, poses, feats, matches = short_street
    rec, stats = mapping.reconstruct(image_dir, names, CAMERA, feats, matches,
                                     {**GLOBAL, "global_mapper": keys})
    assert stats["num_registered"] == NUM_FRAMES
    cam = next(iter(rec.cameras.values()))
    np.testing.assert_allclose(cam.params, [CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy])
    assert stats["global"].get("restored_camera", False) == keys.get("restore_camera", False)
    result = evaluation.evaluate_trajectory(names, poses, camera_poses(rec))
    assert result["ate"]["rmse"] < 0.05, result["ate"]


def test_shared_focal_keeps_one_focal_length_and_restore_puts_it_back(short_street):
    image_dir, names, poses, feats, matches = short_street
    rec, stats = mapping.reconstruct(image_dir, names, CAMERA, feats, matches,
                                     {**GLOBAL, "global_mapper": {"restore_camera": True}})
    assert stats["num_registered"] == NUM_FRAMES
    cam = next(iter(rec.cameras.values()))
    assert cam.model.name == "SIMPLE_PINHOLE" and len(stats["global"]["cameras"][0]) == 3
    np.testing.assert_allclose(cam.params, [CAMERA.fx, CAMERA.cx, CAMERA.cy])  # put back
    result = evaluation.evaluate_trajectory(names, poses, camera_poses(rec))
    assert result["ate"]["rmse"] < 0.05, result["ate"]


def test_relative_poses_written_for_the_global_mapper_match_the_ground_truth(short_street, tmp_path):
    import pycolmap

    image_dir, names, poses, feats, matches = short_street
    ids = mapping.build_database(tmp_path / "db.db", image_dir, names, CAMERA, feats, matches)
    counts = mapping.global_.write_relative_poses(tmp_path / "db.db", CAMERA, feats, matches, ids, seed=0)
    assert counts["posed"] == len(matches) and counts["unposed"] == 0
    with pycolmap.Database.open(tmp_path / "db.db") as db:
        for a, b in [(names[0], names[1]), (names[5], names[9])]:
            geom = db.read_two_view_geometry(ids[a], ids[b])
            assert geom.cam2_from_cam1 is not None
            np.testing.assert_array_equal(np.asarray(geom.inlier_matches), matches[(a, b)]["matches"])
            R_true = poses[b][:3, :3].T @ poses[a][:3, :3]  # cam b from cam a
            R = geom.cam2_from_cam1.rotation.matrix()
            angle = np.degrees(np.arccos(np.clip((np.trace(R_true.T @ R) - 1) / 2, -1, 1)))
            assert angle < 0.5, (a, b, angle)


def test_a_route_longer_than_a_chunk_is_mapped_at_once_and_the_summary_says_so(short_street, mapped):
    image_dir, names, poses, feats, matches = short_street
    assert "chunks" not in mapped[1]["global"]  # 20 frames, chunks of 200: nothing to say
    chunks = {"length": 12, "overlap": 4}  # the sequential strategy would map 2 chunks here
    rec, stats = mapping.reconstruct(image_dir, names, CAMERA, feats, matches, {**GLOBAL, "chunks": chunks})
    assert stats["num_models"] == 1 and stats["num_registered"] == NUM_FRAMES
    assert "num_chunks" not in stats and stats["global"]["chunks"].startswith("not used")
    a, b = camera_poses(mapped[0]), camera_poses(rec)
    for name in a:  # the same model as without the chunk settings
        np.testing.assert_array_equal(a[name], b[name])


def test_global_mapper_is_deterministic(short_street, mapped):
    image_dir, names, poses, feats, matches = short_street
    again, _ = mapping.reconstruct(image_dir, names, CAMERA, feats, matches, GLOBAL)
    a, b = camera_poses(mapped[0]), camera_poses(again)
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])


def test_a_failed_global_mapping_is_reported_not_raised(short_street):
    image_dir, names, poses, feats, matches = short_street
    # only the first two frames are matched: no model of min_model_size (3) frames
    only = {(names[0], names[1]): matches[(names[0], names[1])]}
    rec, stats = mapping.reconstruct(image_dir, names, CAMERA, feats, only, GLOBAL)
    assert rec is None
    assert stats["num_registered"] == 0 and stats["num_models"] == 0
    assert stats["global"]["error"]
    assert stats["unregistered_frames"] == list(range(NUM_FRAMES))


def test_global_strategy_runs_the_tiny_sequence_end_to_end(tmp_path):
    """The tiny synthetic sequence through the stages of one masked variant with ``mapper=global``."""
    overrides = ["dataset.num_frames=14", "+dataset.width=352", "+dataset.height=94", "mapper=global",
                 "executor.workers=1"]
    (tmp_path / "params.yaml").write_text(compose_yaml(overrides, config_dir=REPO / "conf"))
    env = {**os.environ, "DRIVESFM_PROGRESS": "0", "GLOG_minloglevel": "2",
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    for name in ["download", "segment_model", "segment", "extract", "mask_keypoints", "pair", "match",
                 "refine_keypoints", "map", "refine_bundle", "road", "evaluate"]:
        args = ["semantic"] if name in {"pair", "match", "refine_keypoints", "map", "refine_bundle", "road",
                                        "evaluate"} else []
        proc = subprocess.run([sys.executable, "-m", f"stages.{name}", *args], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, f"{name}: {proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    summary = json.loads((tmp_path / "models" / "mapped" / "semantic" / "summary.json").read_text())
    assert summary["strategy"] == "global" and summary["num_registered"] == 14, summary
    metrics = json.loads((tmp_path / "metrics" / "semantic.json").read_text())
    assert metrics["num_registered"] == 14
    assert np.isfinite(metrics["ate_rmse_m"]) and np.isfinite(metrics["ate_rmse_m_before_ba"])
